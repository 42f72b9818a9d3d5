"""A narrow gap seen in two tones: a dark line beside a lit band.

Through a row gap the frame under the facets can be lit: the gap then shows a lit band
against one facet and a dark line against the other (et150-orbit view 5: a 1.5 px dark
line and a 3.5 px band 30 levels above the facets, in a 5 px gap). The gap model of
detect.edge_fit has one level between the facets; fitted to two tones it puts the gap on
the dark line and this facet's edge 1.5 to 2 px off, and the corner is lost, or kept
wrong. Here such a gap is fitted again with two levels inside it (four in all, the third
edge between the tones free), where the one-level fit leaves much more residual than the
others of its image, and an edge is read in two tones where that explains its profiles
clearly better. A bright reflection on the facet beside a dark gap fits two tones as well
(et150-lawnmower view 3): it is told apart by the edge, which then lies farther from the
prediction than the one-level fit's, the gap being only the dark part.

The fit is variable projection as in detect.edge_fit: for given edges and blur the four
levels follow from a linear least-squares solve, and Levenberg-Marquardt moves the three
edges and the blur (forward differences: only the few profiles that need it are fitted).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from scipy.special import erf


@dataclass(frozen=True)
class TwoToneConfig:
    """When and how a narrow gap is fitted in two tones."""

    enabled: bool = True
    # Which gaps are fitted again: as wide as this by the design (narrower ones hold no two
    # tones apart), on an edge with this share of its profiles suspect: their one-level
    # fit was not taken, or left this many times the median RMS of the image's (a good
    # fit is at the noise).
    min_gap_px: float = 3.5
    edge_share: float = 0.5
    suspect_rms_ratio: float = 2.0
    # A profile's two-tone fit is clear if it leaves under this share of the one-level
    # fit's RMS, each tone is this wide, one tone lies this many of its RMS below both
    # facets and the other above, the gap is the design's width to this, and the edge
    # lies nearer the prediction than the one-level fit's. An edge is read in two tones if
    # ``edge_share`` of its fits are clear.
    max_rms_share: float = 0.35
    min_tone_px: float = 0.7
    min_tone_step: float = 4.0
    max_width_error_px: float = 1.0
    iterations: int = 12
    max_move_px: float = 2.5  # a fit whose edge moves farther from its start is not taken
    sigma_range_px: tuple[float, float] = (0.3, 3.0)  # nor one whose blur falls outside


@dataclass(frozen=True)
class TwoToneFit:
    """Two-tone fits of some profiles, shape (M,).

    Attributes
    ----------
    edge_px, mid_px, far_edge_px : (M,) ndarray
        This facet's edge, the edge between the tones, the gap's far edge (s coordinates).
    sigma_px, rms : (M,) ndarray
        Fitted blur; RMS residual in linear intensity.
    levels : (M, 4) ndarray
        This facet, the near tone, the far tone, the next facet (linear).
    ok : (M,) bool ndarray
        A fit that converged within its bounds.
    """

    edge_px: np.ndarray
    mid_px: np.ndarray
    far_edge_px: np.ndarray
    sigma_px: np.ndarray
    rms: np.ndarray
    levels: np.ndarray
    ok: np.ndarray


def step_levels(
    y: np.ndarray, w: np.ndarray, s: np.ndarray, theta: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Give the weighted residuals (M, W) and levels (M, E + 1) of blurred steps.

    ``theta`` (M, E + 1) holds E ascending edges and the log of the blur (1 sigma); the
    model is E + 1 levels between them, solved by linear least squares; ``y``, ``w``, ``s``
    (M, W) are the intensities, weights (0 or 1) and positions.
    """
    n_edges = theta.shape[1] - 1
    sigma = np.exp(theta[:, -1:]) * np.sqrt(2.0)
    phi = [0.5 * (1.0 + erf((s - theta[:, k : k + 1]) / sigma)) for k in range(n_edges)]
    parts = [1.0 - phi[0]] + [phi[k] - phi[k + 1] for k in range(n_edges - 1)] + [phi[-1]]
    basis = np.stack(parts, axis=2) * w[:, :, None]
    normal = np.einsum("mwi,mwj->mij", basis, basis) + 1e-9 * np.eye(n_edges + 1)
    levels = np.linalg.solve(normal, np.einsum("mwi,mw->mi", basis, y * w)[..., None])[..., 0]
    return np.einsum("mwi,mi->mw", basis, levels) - y * w, levels


def fit_steps(
    y: np.ndarray, w: np.ndarray, s: np.ndarray, theta: np.ndarray, iterations: int
) -> np.ndarray:
    """Give theta (M, E + 1) of :func:`step_levels` after Levenberg-Marquardt from ``theta``.

    Forward differences (the few profiles fitted so do not need more); steps of at most
    half a pixel, the edges kept in order.
    """
    theta = theta.copy()
    n = theta.shape[1]
    damping = np.full(len(theta), 1e-3)
    r, _ = step_levels(y, w, s, theta)
    cost = (r**2).sum(axis=1)
    step = 1e-4
    for _ in range(iterations):
        jac = np.empty((*r.shape, n))
        for k in range(n):
            moved = theta.copy()
            moved[:, k] += step
            jac[..., k] = (step_levels(y, w, s, moved)[0] - r) / step
        jtj = np.einsum("mwi,mwj->mij", jac, jac)
        jtr = np.einsum("mwi,mw->mi", jac, r)
        diag = np.einsum("mii->mi", jtj)
        a = jtj + damping[:, None, None] * (diag[:, :, None] * np.eye(n) + 1e-12 * np.eye(n))
        delta = -np.linalg.solve(a, jtr[..., None])[..., 0]
        trial = theta + np.clip(delta, -0.5, 0.5)
        # The edges kept in order: the last not before the first, the others between.
        trial[:, n - 2] = np.maximum(trial[:, n - 2], trial[:, 0])
        trial[:, 1 : n - 2] = np.clip(trial[:, 1 : n - 2], trial[:, :1], trial[:, n - 2 : n - 1])
        r_t, _ = step_levels(y, w, s, trial)
        cost_t = (r_t**2).sum(axis=1)
        better = cost_t < cost
        theta[better], r[better], cost[better] = trial[better], r_t[better], cost_t[better]
        damping = np.where(better, damping * 0.3, damping * 10.0)
    return theta


def fit_two_tone(
    y: np.ndarray,
    w: np.ndarray,
    s: np.ndarray,
    edge0_px: np.ndarray,
    far0_px: np.ndarray,
    config: TwoToneConfig = TwoToneConfig(),
) -> TwoToneFit:
    """Give each profile's gap fitted in two tones, the best of nine starts.

    Parameters
    ----------
    y, w, s : (M, W) ndarray
        Linear intensities, weights (0 or 1) and positions (s positive out of the facet).
    edge0_px, far0_px : (M,) ndarray
        Starting edges of the gap (this facet's, the far one).
    config : TwoToneConfig
    """
    y = np.nan_to_num(np.asarray(y, float))
    w = np.asarray(w, float) * np.isfinite(np.asarray(y, float))
    best = None
    # The one-level fit's start sits on the dark tone's centroid: the edge may lie a pixel
    # either way of it, and the tones' border anywhere inside.
    for shift, share in itertools.product((-1.0, 0.0, 1.0), (0.25, 0.5, 0.75)):
        edge = np.minimum(edge0_px + shift, far0_px - 2.0 * config.min_tone_px)
        mid = edge + share * (far0_px - edge)
        start = np.stack([edge, mid, far0_px, np.zeros_like(mid)], axis=1)
        theta = fit_steps(y, w, s, start, config.iterations)
        r, levels = step_levels(y, w, s, theta)
        cost = (r**2).sum(axis=1)
        if best is None:
            best = [theta, levels, cost]
        else:
            take = cost < best[2]
            best[0][take], best[1][take], best[2][take] = theta[take], levels[take], cost[take]
    theta, levels, cost = best
    n = np.maximum(w.sum(axis=1), 1.0)
    rms = np.sqrt(cost / n)
    sigma = np.exp(theta[:, 3])
    ok = (
        np.isfinite(theta).all(axis=1)
        & (np.abs(theta[:, 0] - edge0_px) <= config.max_move_px)
        & (sigma >= config.sigma_range_px[0])
        & (sigma <= config.sigma_range_px[1])
        & (n >= 8)
    )
    return TwoToneFit(theta[:, 0], theta[:, 1], theta[:, 2], sigma, rms, levels, ok)


def two_tone_edges(
    y: np.ndarray,
    w: np.ndarray,
    s: np.ndarray,
    edge0_px: np.ndarray,
    far0_px: np.ndarray,
    edge_px: np.ndarray,
    rms: np.ndarray,
    ok: np.ndarray,
    edge_id: np.ndarray,
    config: TwoToneConfig = TwoToneConfig(),
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Give which profiles' one-level gap fits a two-tone fit replaces, and its edges.

    An edge (its profiles share ``edge_id``) is read in two tones or not at all: mixed,
    its line would be fitted through two models' edges.

    Parameters
    ----------
    y, w, s : (M, W) ndarray
        The profiles as the one-level fit saw them.
    edge0_px, far0_px : (M,) ndarray
        The one-level fit's starting edges (the two-tone fit starts there too).
    edge_px, rms, ok : (M,) ndarray
        The one-level fits' edge (s = 0 is the prediction), RMS residual and whether they
        were taken. A fit not taken, or
        leaving ``suspect_rms_ratio`` times the median RMS of those taken, is suspect.
    edge_id : (M,) int ndarray
        Which facet edge each profile crosses.
    config : TwoToneConfig

    Returns
    -------
    taken : (M,) bool ndarray
        Profiles of edges read in two tones whose two-tone fit converged.
    dropped : (M,) bool ndarray
        Profiles of those edges whose two-tone fit did not: neither model is kept.
    edge_px : (M,) ndarray
        This facet's edge from the two-tone fit where taken (NaN elsewhere).
    """
    m = len(rms)
    taken, dropped, out = np.zeros(m, bool), np.zeros(m, bool), np.full(m, np.nan)
    if not config.enabled or ok.sum() < 4:
        return taken, dropped, out
    usual = np.median(rms[ok])
    wide = far0_px - edge0_px >= config.min_gap_px
    suspect = wide & np.isfinite(rms) & (~ok | (rms > config.suspect_rms_ratio * usual))
    _, inverse = np.unique(edge_id, return_inverse=True)
    share = np.bincount(inverse, suspect) / np.bincount(inverse)
    tried = np.flatnonzero(wide & (share[inverse] >= config.edge_share))
    if len(tried) == 0:
        return taken, dropped, out
    fit = fit_two_tone(y[tried], w[tried], s[tried], edge0_px[tried], far0_px[tried], config)
    # Two tones the way a lit frame shows them: one darker than both facets, one lighter.
    facets = fit.levels[:, [0, 3]]
    tone_lo = fit.levels[:, 1:3].min(axis=1)
    tone_hi = fit.levels[:, 1:3].max(axis=1)
    margin = config.min_tone_step * fit.rms
    width = fit.far_edge_px - fit.edge_px
    design = far0_px[tried] - edge0_px[tried]
    clear = (
        fit.ok
        & (tone_lo < facets.min(axis=1) - margin)
        & (tone_hi > facets.max(axis=1) + margin)
        & (fit.rms < config.max_rms_share * rms[tried])
        & (fit.mid_px - fit.edge_px >= config.min_tone_px)
        & (fit.far_edge_px - fit.mid_px >= config.min_tone_px)
        # A bright reflection on the facet beside a dark gap fits as two tones too, but
        # the "gap" is then wider than the design's.
        & (np.abs(width - design) <= config.max_width_error_px)
        # ... and the lit band beside the edge is then read as the gap's: the two-tone
        # edge must lie nearer the prediction than the one-level one.
        & (np.abs(fit.edge_px) < np.where(ok[tried], np.abs(edge_px[tried]), np.inf))
    )
    votes = np.bincount(inverse[tried], clear, minlength=len(share))
    counts = np.bincount(inverse[tried], minlength=len(share))
    two_tone = votes >= config.edge_share * np.maximum(counts, 1)
    chosen = two_tone[inverse[tried]] & (counts[inverse[tried]] > 0)
    taken[tried[chosen & fit.ok]] = True
    dropped[tried[chosen & ~fit.ok]] = True
    out[tried[chosen & fit.ok]] = fit.edge_px[chosen & fit.ok]
    return taken, dropped, out
