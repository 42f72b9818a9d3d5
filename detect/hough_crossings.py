"""The crossings of two families of gap curves, measured again from the pixels about each.

The curves' tangents are crossed where they meet, and each crossing is measured from
the line pixels in a window about it: in so small a window both gaps are straight (the
arc across the trough too), and each gap's pixels are told apart by their direction.
"""

from __future__ import annotations

import cv2
import numpy as np

from detect.hough_config import HoughGridConfig
from detect.hough_lines import line_normals, wrap_half


def cross_lines(line_a: np.ndarray, line_b: np.ndarray) -> np.ndarray:
    """Give the crossing points (n, m, 2) of every line of (n, 2) with every line of (m, 2)."""
    na, nb = line_normals(line_a), line_normals(line_b)
    det = na[:, None, 0] * nb[None, :, 1] - na[:, None, 1] * nb[None, :, 0]
    det = np.where(np.abs(det) < 1e-9, 1e-9, det)
    ra, rb = line_a[:, None, 0], line_b[None, :, 0]
    u = (ra * nb[None, :, 1] - rb * na[:, None, 1]) / det
    v = (rb * na[:, None, 0] - ra * nb[None, :, 0]) / det
    return np.stack([u, v], axis=-1)


def _spacing(points_px: np.ndarray) -> np.ndarray:
    """Give, per crossing of an (n, m, 2) lattice, the distance to its nearest neighbour
    along either family (the lattice is locally this fine), shape (n, m)."""
    big = np.full(points_px.shape[:2], np.inf)
    for axis in (0, 1):
        step = np.linalg.norm(np.diff(points_px, axis=axis), axis=-1)
        lo = [slice(None)] * 2
        hi = [slice(None)] * 2
        lo[axis], hi[axis] = slice(1, None), slice(None, -1)
        big[tuple(lo)] = np.minimum(big[tuple(lo)], step)
        big[tuple(hi)] = np.minimum(big[tuple(hi)], step)
    return big


def _local_line(
    uv_px: np.ndarray, normal_rad: np.ndarray, line: np.ndarray, config: HoughGridConfig
) -> np.ndarray | None:
    """Give the line (rho_px, theta_rad) fitted to a window's pixels (k, 2) of one line's
    direction, or None when too few."""
    turn = np.abs(wrap_half(normal_rad - line[1]))
    mine = turn <= np.deg2rad(config.normal_tolerance_deg)
    if mine.sum() < config.min_arm_px:
        return None
    vu, vv, u0, v0 = cv2.fitLine(
        uv_px[mine].astype(np.float32), cv2.DIST_L2, 0, 0.01, 0.01
    ).reshape(-1)
    normal = np.array([-vv, vu], float)
    return np.array([normal @ np.array([u0, v0]), np.arctan2(normal[1], normal[0])])


def _refine_crossing(
    start_px: np.ndarray, radius_px: float, lines: tuple[np.ndarray, np.ndarray],
    edges: np.ndarray, normal_rad: np.ndarray, config: HoughGridConfig,
) -> np.ndarray | None:  # fmt: skip
    """Give a crossing measured from the edge pixels within ``radius_px`` of ``start_px``.

    In so small a window the two gaps are straight (the arc across the trough too), and
    the pixels of each are told apart by their edge direction. None when either line has
    too few pixels there: the lines do not cross on the grid.
    """
    h, w = edges.shape
    point = start_px
    for _ in range(2):
        u0, v0 = (int(np.floor(c - radius_px)) for c in point)
        u1, v1 = (int(np.ceil(c + radius_px)) + 1 for c in point)
        u0, v0, u1, v1 = max(u0, 0), max(v0, 0), min(u1, w), min(v1, h)
        if u1 <= u0 or v1 <= v0:
            return None
        vv, uu = np.nonzero(edges[v0:v1, u0:u1])
        uv = np.stack([uu + u0, vv + v0], 1).astype(np.float64)
        # Pixels at the junction itself have no one direction; they are left out.
        reach = np.linalg.norm(uv - point, axis=1)
        inside = (reach <= radius_px) & (reach >= config.junction_px)
        uv, ang = uv[inside], normal_rad[vv[inside] + v0, uu[inside] + u0]
        local = [_local_line(uv, ang, line, config) for line in lines]
        if local[0] is None or local[1] is None:
            return None
        new = cross_lines(local[0][None], local[1][None])[0, 0]
        if np.linalg.norm(new - start_px) > radius_px:
            return None
        point = new
    return point


def _tangents(lines: np.ndarray, bends: np.ndarray, uv_px: np.ndarray) -> np.ndarray:
    """Give each curve's tangent line (rho, theta) level with points (k, m, 2) along it,
    shape (k, m, 2) (curve k at points [k, :])."""
    n = line_normals(lines)[:, None, :]
    d = np.stack([-n[..., 1], n[..., 0]], axis=-1)
    t = np.einsum("kmi,kmi->km", uv_px - lines[:, None, :1] * n, d)
    b2, b1, b0 = (bends[:, i : i + 1] for i in range(3))
    off = (b2 * t + b1) * t + b0
    slope = 2.0 * b2 * t + b1
    point = lines[:, None, :1] * n + t[..., None] * d + off[..., None] * n
    normal = n - slope[..., None] * d
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
    rho = np.einsum("kmi,kmi->km", point, normal)
    return np.stack([rho, np.arctan2(normal[..., 1], normal[..., 0])], axis=-1)


def _cross_curves(
    lines: tuple[np.ndarray, np.ndarray], bends: tuple[np.ndarray, np.ndarray], rounds: int = 5
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Give every crossing (n, m, 2) of the curves of two families, by crossing their
    tangents where they last met, and the tangents there, (n, m, 2) each."""
    point = cross_lines(*lines)
    for _ in range(rounds):
        ta = _tangents(lines[0], bends[0], point)
        tb = np.swapaxes(_tangents(lines[1], bends[1], np.swapaxes(point, 0, 1)), 0, 1)
        point = _cross_pairs(ta, tb)
    return point, ta, tb


def _cross_pairs(line_a: np.ndarray, line_b: np.ndarray) -> np.ndarray:
    """Give the crossing of each line pair, lines (..., 2) each, shape (..., 2)."""
    shape = line_a.shape[:-1]
    flat = cross_lines(line_a.reshape(-1, 2), line_b.reshape(-1, 2))
    idx = np.arange(flat.shape[0])
    return flat[idx, idx].reshape(*shape, 2)


def lattice_crossings(
    lines: tuple[np.ndarray, np.ndarray], bends: tuple[np.ndarray, np.ndarray],
    edges: np.ndarray, normal_rad: np.ndarray, valid: np.ndarray, config: HoughGridConfig,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Give the crossings on the grid, (M, 2) undistorted px, and their lattice ids (M, 2)."""
    coarse, tangent_a, tangent_b = _cross_curves(lines, bends)
    # At least window_min_px: two curves of one arc (Hough peaks on its halves) can still
    # cross each other at a crossing, and a window as small as their spacing holds no
    # pixels at all.
    radius = np.clip(
        config.window_share * _spacing(coarse), config.window_min_px, config.window_max_px
    )
    h, w = edges.shape
    uv, ij = [], []
    for i, j in np.ndindex(coarse.shape[:2]):
        start = coarse[i, j]
        if not (np.all(np.isfinite(start)) and 0 <= start[0] < w and 0 <= start[1] < h):
            continue
        if not valid[int(start[1]), int(start[0])]:
            continue
        point = _refine_crossing(
            start, float(radius[i, j]), (tangent_a[i, j], tangent_b[i, j]), edges, normal_rad,
            config,
        )  # fmt: skip
        if point is not None:
            uv.append(point)
            ij.append((i, j))
    return np.array(uv, float).reshape(-1, 2), np.array(ij, np.int64).reshape(-1, 2)
