"""A facet edge with a thin line along it: which side of the line is the edge.

At the rim the facet meets whatever lies beyond (ground, the frame), and a thin line can
run along the edge on either side of it: a shaded strip just outside (et150-orbit view 13:
a 2 px dark line between the facet and brighter ground), or the receiver's reflection in
the last millimetres of the mirror just inside. A blurred step fitted across it takes the
line's stronger side: the outer one in view 13, 2 px off, which cost those corners or kept
them wrong. Here the edges whose profiles turn back within a line's width of the step are
fitted again as a line (three levels, its two sides free), and the facet's edge is the
line's inner side, where the facet's own level ends, unless the outer side lies clearly
nearer the prediction (by the last measuring pass good to a fraction of a pixel).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from detect.edge_fit import EdgeFitConfig
from detect.two_tone import fit_steps


@dataclass(frozen=True)
class EdgeLineConfig:
    """When an edge is read as the side of a thin line along it."""

    enabled: bool = True
    # Edges with this share of their profiles turning back just beyond the step (a line
    # along the edge) are fitted again.
    edge_share: float = 0.5
    # A profile's line fit is clear if it leaves under this share of a step fit's RMS on
    # the same samples, the line is this wide (px) and its level lies this many of the
    # fit's RMS beyond both sides. An edge is read as a line's side if ``edge_share`` of
    # its fits are clear.
    max_rms_share: float = 0.35
    line_width_px: tuple[float, float] = (0.7, 4.0)
    min_line_step: float = 4.0
    outer_nearer_px: float = 1.0  # the outer side is the edge only if this much nearer
    max_move_px: float = 2.5  # a line whose nearer side is farther from the step is not it
    drop_unclear: bool = True  # an edge read as a line drops its profiles that do not show it
    vote_share: float = 0.5  # of an edge's line fits clear, to read it as a line's side
    iterations: int = 30

    def __post_init__(self) -> None:
        lo, hi = self.line_width_px
        shares = (self.edge_share, self.vote_share, self.max_rms_share)
        if not all(0.0 < v <= 1.0 for v in shares) or not 0.0 <= lo < hi or self.iterations < 1:
            raise ValueError(
                "edge_line: edge_share, vote_share and max_rms_share must be in (0, 1], "
                "line_width_px an increasing pair from 0, iterations at least 1"
            )


def line_candidates(
    suspect: np.ndarray, edge_id: np.ndarray, config: EdgeLineConfig = EdgeLineConfig()
) -> np.ndarray:
    """Give the step profiles (indices) of the edges to fit again as a line's side.

    ``suspect`` (M,) marks profiles that turn back just beyond their step (the step fit
    stopped short there); ``edge_id`` (M,) says which facet edge each crosses. An edge is
    fitted again if ``edge_share`` of its profiles are suspect.
    """
    if not config.enabled or not suspect.any():
        return np.zeros(0, int)
    _, inverse = np.unique(edge_id, return_inverse=True)
    share = np.bincount(inverse, suspect) / np.bincount(inverse)
    return np.flatnonzero(share[inverse] >= config.edge_share)


def line_side_edges(
    y: np.ndarray,
    s_px: np.ndarray,
    edge_px: np.ndarray,
    edge_id: np.ndarray,
    fit_config: EdgeFitConfig,
    config: EdgeLineConfig = EdgeLineConfig(),
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Give which of the candidates are read as a line's side, which are dropped, and where.

    Parameters
    ----------
    y : (M, S) ndarray
        The candidates' linear intensities at ``s_px`` (S,), s positive out of the facet
        (0: the prediction).
    edge_px : (M,) ndarray
        Their step fits' edges.
    edge_id : (M,) int ndarray
        Which facet edge each crosses.
    fit_config : EdgeFitConfig
        The step fit's settings (its window, blur and iterations serve again).
    config : EdgeLineConfig

    Returns
    -------
    taken, dropped : (M,) bool ndarray
        Profiles of edges read as a line's side: with a clear line fit, and without.
    edge_px : (M,) ndarray
        The chosen side where taken (NaN elsewhere).
    """
    m = len(edge_px)
    taken, dropped, out = np.zeros(m, bool), np.zeros(m, bool), np.full(m, np.nan)
    if m == 0:
        return taken, dropped, out
    lo, hi = config.line_width_px
    # The samples within a line's width and a window of the edge, in every fit.
    reach = hi + fit_config.window_px
    w = (np.abs(s_px[None, :] - edge_px[:, None]) <= reach) & np.isfinite(y)
    yy = np.nan_to_num(y)
    ss = np.broadcast_to(s_px, y.shape)
    start = np.stack([edge_px, np.zeros(m)], axis=1)
    _, r_step, _ = fit_steps(yy, w, ss, start, config.iterations)
    rms_step = np.sqrt((r_step**2).sum(axis=1) / np.maximum(w.sum(axis=1), 1))
    # The line from three starts (about the step, before it, beyond it), in one batch:
    # row by row the same fits, at three quarters of the cost of one call each.
    sides = np.array([(-1.0, 1.0), (-2.0, 0.0), (0.0, 2.0)])  # (K, 2): line's sides
    k = len(sides)
    edges = (edge_px[None, :, None] + sides[:, None, :]).reshape(k * m, 2)
    start = np.concatenate([edges, np.zeros((k * m, 1))], axis=1)
    tile = (k, 1)
    fits = fit_steps(
        np.tile(yy, tile), np.tile(w, tile), np.tile(ss, tile), start, config.iterations
    )
    best = None
    for i in range(k):
        theta, r, levels = (v[i * m : (i + 1) * m] for v in fits)
        rms = np.sqrt((r**2).sum(axis=1) / np.maximum(w.sum(axis=1), 1))
        sigma = np.exp(theta[:, 2])
        margin = config.min_line_step * rms
        width = theta[:, 1] - theta[:, 0]
        clear = (
            np.isfinite(theta).all(axis=1)
            & (np.abs(theta[:, :2] - edge_px[:, None]).min(axis=1) <= config.max_move_px)
            & (sigma >= fit_config.sigma_range_px[0])
            & (sigma <= fit_config.sigma_range_px[1])
            & (rms < config.max_rms_share * rms_step)
            & (width >= lo)
            & (width <= hi)
            & (
                (levels[:, 1] < np.minimum(levels[:, 0], levels[:, 2]) - margin)
                | (levels[:, 1] > np.maximum(levels[:, 0], levels[:, 2]) + margin)
            )
        )
        score = np.where(clear, rms, np.inf)
        found = (theta[:, 0], theta[:, 1], clear, score)
        if best is None:
            best = list(found)
        else:
            take = score < best[3]
            best = [np.where(take, v, b) for v, b in zip(found, best, strict=True)]
    inner, outer, clear, _ = best
    _, groups = np.unique(edge_id, return_inverse=True)
    votes = np.bincount(groups, clear)
    counts = np.bincount(groups)
    for group in np.flatnonzero(votes >= config.vote_share * counts):
        rows = np.flatnonzero(groups == group)
        good = rows[clear[rows]]
        # The inner side (the facet's level ends there), unless the outer one lies clearly
        # nearer the prediction (s = 0), by the edge's profiles together.
        far_in, far_out = abs(np.median(inner[good])), abs(np.median(outer[good]))
        side = outer if far_out + config.outer_nearer_px < far_in else inner
        taken[good] = True
        dropped[rows[~clear[rows]]] = True
        out[good] = side[good]
    return taken, dropped, out
