"""The facet-gap lines of one lines picture: Hough peaks, two families, one curve per gap.

The standard Hough transform gives peaks of the gaps' centre lines (and of their
flanks, duplicates and clutter); they are split into the grid's two directions, merged to
one line per gap, refitted to the pixels near them, and each followed as a quadratic
(the gaps across the trough are arcs of the parabola in any picture). Lines are
(rho_px, theta_rad) with ``u cos(theta) + v sin(theta) = rho``.
"""

from __future__ import annotations

import cv2
import numpy as np

from detect.hough_config import HoughGridConfig


def hough_lines(edges: np.ndarray, config: HoughGridConfig) -> np.ndarray:
    """Give the strongest Hough lines, (n, 2) of (rho_px, theta_rad).

    The standard (rho, theta) transform, not the probabilistic one: a gap line is cut at
    every crossing and by occluders, and the standard transform sums all its collinear
    pieces into one peak of the whole line; its (rho, theta) form is also what the
    families are clustered and merged in.
    """
    votes = max(10, int(config.min_votes_share * max(edges.shape)))
    found = cv2.HoughLines(edges, 1.0, np.deg2rad(config.theta_step_deg), votes)
    if found is None:
        return np.zeros((0, 2))
    return found.reshape(-1, 2)[: config.max_lines].astype(np.float64)


def split_families(
    lines: np.ndarray, config: HoughGridConfig
) -> tuple[np.ndarray, np.ndarray] | str:
    """Split lines (n, 2) into the two directions of the grid, or say why not.

    Directions are binned by degree modulo 180 (a line at theta and theta + pi is the
    same), so the grid may be turned any way in the picture; the histogram is smoothed
    over a few degrees, as perspective spreads a family (its lines meet at a vanishing
    point). The first direction is the strongest peak, the second the strongest at least
    ``min_family_angle_deg`` from it: a crowd of shadow or receiver lines in one direction
    cannot split it in two, as a two-centre k-means did (et150-hard: families 9 deg apart).

    Returns
    -------
    two (n_k,) int ndarrays
        Indices of the lines of family 0 (nearer the u axis) and family 1.
    """
    if len(lines) < 2 * config.min_lines:
        return f"{len(lines)} straight lines found (a grid needs {2 * config.min_lines})"
    degrees = np.round(np.rad2deg(lines[:, 1]) % 180.0).astype(int) % 180
    hist = np.bincount(degrees, minlength=180).astype(float)
    smooth = sum(np.roll(hist, k) for k in range(-3, 4))
    first = int(np.argmax(smooth))
    apart = np.abs((np.arange(180) - first + 90) % 180 - 90)
    second = int(np.argmax(np.where(apart >= config.min_family_angle_deg, smooth, -1.0)))
    if apart[second] < config.min_family_angle_deg or smooth[second] <= 0:
        return "one line direction only: no crossing grid"
    centre_rad = np.deg2rad([first, second])
    off = np.abs(wrap_half(lines[:, 1][:, None] - centre_rad[None, :]))
    label = np.argmin(off, axis=1)
    keep = off[np.arange(len(lines)), label] <= np.deg2rad(config.max_family_spread_deg)
    # Family 0 runs nearer the u axis: its normal is nearer the v axis (theta near pi/2).
    order = np.argsort(-np.abs(np.sin(centre_rad)))
    out = tuple(np.flatnonzero(keep & (label == k)) for k in order)
    if min(len(f) for f in out) < config.min_lines:
        return f"{len(out[0])} and {len(out[1])} lines in the two directions: no grid"
    return out[0], out[1]


def wrap_half(angle_rad: np.ndarray | float) -> np.ndarray:
    """Give angles wrapped to [-pi/2, pi/2) (lines: theta and theta + pi are the same)."""
    return (np.asarray(angle_rad) + np.pi / 2) % np.pi - np.pi / 2


def line_normals(lines: np.ndarray) -> np.ndarray:
    return np.stack([np.cos(lines[:, 1]), np.sin(lines[:, 1])], 1)


def _oriented(lines: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Give lines (n, 2) with their normals turned to the side of ``reference`` (2,)."""
    flip = line_normals(lines) @ reference < 0
    out = lines.copy()
    out[flip, 0] *= -1.0
    out[flip, 1] -= np.pi
    return out


def _positions(lines: np.ndarray, centre_px: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """Give where lines (n, 2) cross the line through ``centre_px`` along ``normal``.

    The lines of a family meet at a vanishing point; along a line across them, through
    the grid, they come in their lattice order.
    """
    n = line_normals(lines)
    return (lines[:, 0] - n @ centre_px) / (n @ normal)


def _mean_normal(lines: np.ndarray) -> np.ndarray:
    angle = 0.5 * np.arctan2(np.sin(2 * lines[:, 1]).sum(), np.cos(2 * lines[:, 1]).sum())
    return np.array([np.cos(angle), np.sin(angle)])


def _cluster(positions_px: np.ndarray, config: HoughGridConfig) -> np.ndarray:
    """Give a cluster label per sorted position (n,): one per gap line.

    A gap has two flanks and the Hough transform gives each a few neighbouring peaks; a
    curved gap gives peaks along its arc. Consecutive lines closer than ``merge_px``, or
    than ``merge_share`` of the lattice spacing (the median of the larger steps), are one.
    """
    steps = np.diff(positions_px)
    large = steps[steps > config.merge_px]
    spacing = float(np.median(large)) if len(large) else 0.0
    split = steps > max(config.merge_px, config.merge_share * spacing)
    return np.concatenate([[0], np.cumsum(split)])


def _distance(lines: np.ndarray, uv_px: np.ndarray) -> np.ndarray:
    """Give the distance (m, n) from each point (m, 2) to each line (n, 2)."""
    return np.abs(uv_px @ line_normals(lines).T - lines[:, 0])


def _refit(
    members: np.ndarray, edge_uv_px: np.ndarray, edge_normal_rad: np.ndarray,
    config: HoughGridConfig,
) -> np.ndarray | None:  # fmt: skip
    """Give one line (rho_px, theta_rad) fitted to the edge pixels of a cluster's lines.

    Where a gap still shows two flanks (wider than the closing), both are fitted
    together: their line is the gap's centre line. Pixels turned away from the cluster's
    direction (crossing gaps) are not.
    """
    near = (_distance(members, edge_uv_px) <= config.band_px).any(axis=1)
    mean = _mean_normal(members)
    turn = np.abs(wrap_half(edge_normal_rad - np.arctan2(mean[1], mean[0])))
    near &= turn <= np.deg2rad(config.normal_tolerance_deg)
    if near.sum() < 2 * config.min_arm_px:
        return None
    vu, vv, u0, v0 = cv2.fitLine(
        edge_uv_px[near].astype(np.float32), cv2.DIST_L2, 0, 0.01, 0.01
    ).reshape(-1)
    normal = np.array([-vv, vu], float)
    if normal @ mean < 0:
        normal = -normal
    return np.array([normal @ np.array([u0, v0]), np.arctan2(normal[1], normal[0])])


def _frame(line: np.ndarray, uv_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Give points' (N, 2) distance along a line from its foot point, and across it."""
    n = line_normals(line[None])[0]
    d = np.array([-n[1], n[0]])
    return (uv_px - line[0] * n) @ d, uv_px @ n - line[0]


def _bend(
    line: np.ndarray, edge_uv_px: np.ndarray, edge_normal_rad: np.ndarray,
    config: HoughGridConfig,
) -> np.ndarray:  # fmt: skip
    """Give the quadratic (b2, b1, b0) of a gap's offset from its straight line along it.

    A gap across the trough follows the parabola and is an arc in any picture; its
    Hough line is a chord. The arc is followed from the line: the pixels within
    ``band_px`` of the curve so far, in its direction, fitted again, a few times, while
    more pixels lie on the new curve than on the one before (a gap along the trough stays
    straight: its quadratic term comes out near zero).
    """
    along, off = _frame(line, edge_uv_px)
    coef = np.zeros(3)
    best, best_support = coef, -1
    for _ in range(config.bend_rounds + 1):
        slope = np.polyval(np.polyder(coef), along)
        turn = np.abs(wrap_half(edge_normal_rad - (line[1] - np.arctan(slope))))
        near = (np.abs(off - np.polyval(coef, along)) <= config.band_px) & (
            turn <= np.deg2rad(config.normal_tolerance_deg)
        )
        # A curve is kept only if more pixels lie on it than on the curve before: a
        # quadratic fitted to a short run of pixels (or to a neighbouring line's) swings
        # far off beyond them, and its crossings there are nowhere near a gap.
        if near.sum() <= best_support:
            break
        best, best_support = coef, int(near.sum())
        if near.sum() < 3 * config.min_arm_px:
            break
        coef = np.polyfit(along[near], off[near], 2)
    return best


def family_lines(
    lines: np.ndarray, edge_uv_px: np.ndarray, edge_normal_rad: np.ndarray,
    config: HoughGridConfig,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Give a family's gap centre lines (k, 2) and their bends (k, 3), duplicates merged,
    ordered across the family."""
    normal = _mean_normal(lines)
    lines = _oriented(lines, normal)
    centre = edge_uv_px.mean(axis=0)
    pos = _positions(lines, centre, normal)
    order = np.argsort(pos)
    label = _cluster(pos[order], config)
    out = []
    for k in range(label[-1] + 1):
        fitted = _refit(lines[order][label == k], edge_uv_px, edge_normal_rad, config)
        if fitted is not None:
            out.append(fitted)
    if not out:
        return np.zeros((0, 2)), np.zeros((0, 3))
    merged = _oriented(np.array(out), normal)
    bends = np.array([_bend(line, edge_uv_px, edge_normal_rad, config) for line in merged])
    # Where the curve crosses the line through the grid's centre, across the family.
    foot = _frame_points(merged, bends, centre)
    keep = _distinct(foot, config.merge_px)
    along = (foot[keep] - centre) @ normal
    order = np.argsort(along)
    return merged[keep][order], bends[keep][order]


def _frame_points(lines: np.ndarray, bends: np.ndarray, near_px: np.ndarray) -> np.ndarray:
    """Give each curve's point (k, 2) level with ``near_px`` (2,) along its line."""
    out = []
    for line, coef in zip(lines, bends, strict=True):
        n = line_normals(line[None])[0]
        d = np.array([-n[1], n[0]])
        t, _ = _frame(line, near_px[None])
        out.append(line[0] * n + t[0] * d + np.polyval(coef, t[0]) * n)
    return np.array(out).reshape(-1, 2)


def _distinct(points_px: np.ndarray, merge_px: float) -> np.ndarray:
    """Give which points (k, 2) to keep: the first of any closer than ``merge_px`` (two
    Hough clusters on the halves of one arc become one curve)."""
    keep = np.ones(len(points_px), bool)
    for i in range(len(points_px)):
        if keep[i]:
            close = np.linalg.norm(points_px[i + 1 :] - points_px[i], axis=1) < merge_px
            keep[i + 1 :] &= ~close
    return keep
