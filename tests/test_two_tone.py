"""Narrow gaps in two tones (detect.two_tone) on profiles with known edges."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import erf

from detect.edge_fit import EdgeFitConfig, fit_edge_models
from detect.two_tone import TwoToneConfig, fit_two_tone, two_tone_edges

S = np.arange(-5.0, 10.0, 0.5)  # s positive out of the facet


def _profile(edges, levels, sigma=0.7):
    """Give the linear profile of levels between blurred steps at ``edges`` on S."""
    out = np.full_like(S, levels[0])
    for edge, before, after in zip(edges, levels[:-1], levels[1:], strict=True):
        out += (after - before) * 0.5 * (1.0 + erf((S - edge) / (sigma * np.sqrt(2.0))))
    return out


# et150-orbit view 5's row gap: facet, a dark line, a band lit by the frame, next facet.
TWO_TONE = ((0.0, 1.4, 4.2), (0.30, 0.15, 0.47, 0.30))
ONE_TONE = ((0.0, 4.0), (0.30, 0.10, 0.30))


def test_noise_free_two_tone_gap_gives_its_edges_and_one_level_does_not():
    y = _profile(*TWO_TONE)[None]
    fit = fit_two_tone(y, np.ones_like(y), S[None], np.array([0.9]), np.array([4.9]))
    assert fit.ok[0]
    np.testing.assert_allclose([fit.edge_px[0], fit.mid_px[0], fit.far_edge_px[0]],
                               TWO_TONE[0], atol=1e-3)  # fmt: skip
    np.testing.assert_allclose(fit.levels[0], TWO_TONE[1], atol=1e-4)
    one = fit_edge_models(y, S, np.array([0.9]), np.array([4.9]), None, EdgeFitConfig())
    assert abs(one.edge_px[0]) > 0.5  # the one-level gap sits on the dark line


def _batch(rng, noise=0.003):
    """Give 8 edges of 10 profiles: 7 one-tone gaps, the last in two tones."""
    ys, ids = [], []
    for edge in range(8):
        for _ in range(10):
            shape = TWO_TONE if edge == 7 else ONE_TONE
            ys.append(_profile(*shape) + rng.normal(0.0, noise, S.shape))
            ids.append(edge)
    y = np.array(ys)
    starts = np.full(len(y), 0.2)
    fars = starts + 4.0
    one = fit_edge_models(y, S, starts, fars, None, EdgeFitConfig())
    return y, np.array(ids), starts, fars, one


def test_only_the_two_tone_edge_is_read_again_and_its_edge_is_right():
    y, ids, starts, fars, one = _batch(np.random.default_rng(2))
    taken, dropped, edge = two_tone_edges(
        y, np.ones_like(y), np.broadcast_to(S, y.shape), starts, fars, one.edge_px, one.rms,
        one.ok, ids,
    )  # fmt: skip
    assert not taken[ids < 7].any() and not dropped.any()
    assert taken[ids == 7].sum() >= 8
    # One profile's edge at 1 % noise scatters by about 0.15 px; the line through ten
    # is what the corner gets.
    assert np.median(np.abs(edge[taken])) < 0.15 and np.all(np.abs(edge[taken]) < 0.5)
    assert abs(np.mean(edge[taken])) < 0.1
    assert np.median(np.abs(one.edge_px[ids == 7])) > 0.5  # what it replaced
    # Switched off, nothing changes.
    off = two_tone_edges(
        y, np.ones_like(y), np.broadcast_to(S, y.shape), starts, fars, one.edge_px, one.rms,
        one.ok, ids, TwoToneConfig(enabled=False),
    )  # fmt: skip
    assert not off[0].any()


def test_a_bright_reflection_beside_a_dark_gap_is_not_read_as_two_tones():
    # The facet's own bright stripe, then a dark gap of the design's width: the one-level
    # fit is right (edge at 0), the two-tone reading would put the edge at the stripe.
    rng = np.random.default_rng(3)
    shape = ((-2.0, 0.0, 4.0), (0.30, 0.60, 0.10, 0.30))
    ys = [_profile(*ONE_TONE) + rng.normal(0.0, 0.003, S.shape) for _ in range(70)]
    ys += [_profile(*shape) + rng.normal(0.0, 0.003, S.shape) for _ in range(10)]
    y = np.array(ys)
    ids = np.arange(len(y)) // 10
    starts = np.full(len(y), 0.2)
    one = fit_edge_models(y, S, starts, starts + 4.0, None, EdgeFitConfig())
    assert np.all(np.abs(one.edge_px[ids == 7]) < 0.5)  # the stripe pulls it 0.35 px
    stripe = fit_two_tone(y[ids == 7], np.ones((10, len(S))), np.broadcast_to(S, (10, len(S))),
                          starts[:10], starts[:10] + 4.0)  # fmt: skip
    assert np.median(stripe.edge_px) < -1.0  # the reading refused: edge at the stripe
    taken, _, _ = two_tone_edges(
        y, np.ones_like(y), np.broadcast_to(S, y.shape), starts, starts + 4.0, one.edge_px,
        one.rms, one.ok, ids,
    )  # fmt: skip
    assert not taken.any()


def test_settings_are_checked():
    with pytest.raises(ValueError, match="edge_share"):
        TwoToneConfig(edge_share=0.0)
    with pytest.raises(ValueError, match="iterations"):
        TwoToneConfig(quick_iterations=0)
