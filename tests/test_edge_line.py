"""Facet edges with a thin line along them (detect.edge_line) on profiles with known edges."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import erf

from detect.corners import _turns_near
from detect.edge_fit import EdgeFitConfig, fit_edge_models
from detect.edge_line import EdgeLineConfig, line_candidates, line_side_edges

S = np.arange(-8.0, 8.01, 0.5)  # s positive out of the facet; 0 is the prediction


def _profile(edges, levels, sigma=0.6):
    out = np.full_like(S, levels[0])
    for edge, before, after in zip(edges, levels[:-1], levels[1:], strict=True):
        out += (after - before) * 0.5 * (1.0 + erf((S - edge) / (sigma * np.sqrt(2.0))))
    return out


def _edge(edges, levels, rng, n=10, noise=0.002):
    return np.array([_profile(edges, levels) + rng.normal(0.0, noise, S.shape) for _ in range(n)])


def _encoded(linear):
    return 255.0 * np.clip(linear, 0, None) ** (1 / 2.2)


# et150-orbit view 13's rim: the facet (169 encoded), a dark line just outside (154), and
# brighter ground beyond (182). The true edge is the line's inner side, at -0.8.
RIM = ((-0.8, 1.0), (0.405, 0.330, 0.476))


def test_a_dark_line_outside_the_rim_puts_the_edge_at_its_inner_side():
    rng = np.random.default_rng(4)
    y = _edge(*RIM, rng)
    step = fit_edge_models(y, S, np.full(10, 0.5), None, None, EdgeFitConfig())
    assert np.median(step.edge_px) > 0.5  # a step takes the line's stronger, outer side
    assert _turns_near(_encoded(y), S, step.edge_px, EdgeLineConfig()).all()
    taken, dropped, edge = line_side_edges(y, S, step.edge_px, np.zeros(10, int), EdgeFitConfig())
    assert taken.sum() >= 8 and not (taken & dropped).any()
    assert abs(np.median(edge[taken]) - RIM[0][0]) < 0.1


def test_a_line_inside_the_facet_gives_the_outer_side_when_the_prediction_says_so():
    # The receiver's reflection just inside the rim: the facet edge is the outer side,
    # and the prediction lies there (the inner side is 2 px away).
    rng = np.random.default_rng(5)
    y = _edge((-2.0, 0.1), (0.36, 0.20, 0.36), rng)
    start = np.full(10, -1.8)  # a step fit's reading: the strong inner side
    taken, _, edge = line_side_edges(y, S, start, np.zeros(10, int), EdgeFitConfig())
    assert taken.sum() >= 8
    assert abs(np.median(edge[taken]) - 0.1) < 0.1


def test_a_clean_step_is_no_candidate_and_switched_off_nothing_is():
    rng = np.random.default_rng(6)
    y = _edge((0.2,), (0.36, 0.10), rng)
    step = fit_edge_models(y, S, np.zeros(10), None, None, EdgeFitConfig())
    turns = _turns_near(_encoded(y), S, step.edge_px, EdgeLineConfig())
    assert not turns.any()
    assert len(line_candidates(turns, np.zeros(10, int))) == 0
    line = _edge(*RIM, rng)
    ids = np.repeat([0, 1], 10)
    turns = np.concatenate([turns, np.ones(10, bool)])
    np.testing.assert_array_equal(line_candidates(turns, ids), np.arange(10, 20))
    assert len(line_candidates(turns, ids, EdgeLineConfig(enabled=False))) == 0
    assert line.shape == (10, len(S))


def test_settings_are_checked():
    with pytest.raises(ValueError, match="line_width_px"):
        EdgeLineConfig(line_width_px=(3.0, 1.0))
    with pytest.raises(ValueError, match="vote_share"):
        EdgeLineConfig(vote_share=1.5)
