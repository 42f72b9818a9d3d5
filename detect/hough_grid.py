"""The facet-gap lattice of one image with no pose prior: Canny, Hough lines, intersections.

The reference study's second way of finding points of interest (NREL 2023): denoise and
binarise the picture, take its edges, find straight lines by the Hough transform, sort
them into the two directions of the facet grid and intersect them. Everything here is in
pixels of the reduced image (:class:`detect.preprocess.GreyImage`); 3D and the design are
recon's (``recon.no_prior`` labels the lattice and solves the pose).

The picture is undistorted first: the gaps along the trough are straight in 3D and only
an undistorted picture shows them straight, as the Hough transform needs. The gaps across
the trough follow the parabola and are arcs in any picture; their Hough line is a chord,
so each line is followed along its pixels as a quadratic, and every crossing is measured
again from the pixels about it (a short arc is straight to a fraction of a pixel).

The picture is read three ways (mirrors brighter than the ground, darker, and the thin
gaps alone); :func:`find_grids` gives the lattice of each, :func:`find_grid` the one
whose lines cross most often.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import ClassVar

import cv2
import numpy as np

from detect.preprocess import noise_sigma
from detect.settings import FromTable

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class HoughGridConfig(FromTable):
    """Settings of the lattice search, in pixels of the reduced image."""

    TABLE: ClassVar[str] = "hough grid config"

    blur_sigma_px: float = 1.0  # Gaussian blur before binarising (sensor noise)
    blackhat_px: int = 7  # black-hat kernel: dark lines narrower than this are gaps
    min_blackhat: float = 1.0  # grey levels: weaker dark lines are not gaps
    min_piece_px: int = 15  # shorter pieces of dark line are specks, not gaps
    open_px: int = 3  # opening of the facet mask: specks of ground and noise go
    close_px: int = 31  # closing over the widest gap: the collector's silhouette
    min_votes_share: float = 0.04  # Hough votes, as a share of the image's long side
    theta_step_deg: float = 0.5  # Hough angle resolution
    max_lines: int = 300  # strongest Hough lines kept
    max_family_spread_deg: float = 30.0  # farther from its family's direction: not a grid line
    min_family_angle_deg: float = 30.0  # the two families' directions differ at least this
    merge_px: float = 8.0  # lines closer (gap flanks, Hough duplicates) are one line ...
    merge_share: float = 0.15  # ... and so are lines closer than this share of the spacing
    band_px: float = 3.0  # edge pixels this near a line are refitted to it
    bend_rounds: int = 4  # rounds of following an arc from its Hough line
    window_share: float = 0.3  # crossing window radius, share of the local line spacing
    window_max_px: float = 60.0  # ... at most
    normal_tolerance_deg: float = 20.0  # edge pixels turned more from a line are not its
    junction_px: float = 5.0  # edge pixels this near a crossing are not fitted
    min_arm_px: int = 8  # edge pixels per line in a crossing's window, to keep the crossing
    min_lines: int = 2  # per family, for a grid
    min_contrast_sigmas: float = 6.0  # mirrors and ground differ by this many noise sigmas


@dataclass(frozen=True)
class HoughGrid:
    """The lattice of facet-gap lines found in one image.

    Attributes
    ----------
    lines : tuple of two (n_k, 2) ndarrays
        Per family, the lines as (rho_px, theta_rad), ``u cos(theta) + v sin(theta) = rho``
        in undistorted reduced pixels, ordered across the family. Family 0 runs closer to
        the image's u axis than family 1.
    uv_px : (M, 2) ndarray
        The crossings in raw (distorted) reduced pixels.
    uv_undistorted_px : (M, 2) ndarray
        The same, undistorted (the camera matrix unchanged).
    lattice_ij : (M, 2) int ndarray
        Index of each crossing's line in family 0 and in family 1.
    message : str
        Why there is no grid; empty when there is one.
    bends : tuple of two (n_k, 3) ndarrays
        Per line, the quadratic (b2, b1, b0) of the curve's offset along the normal from
        the line, in px, as a function of the distance t (px) along the line from its foot
        point ``rho (cos theta, sin theta)``: the gaps across the trough are arcs.
    lines_px : (h, w) uint8 ndarray or None
        The picture of gap centre lines and outline (undistorted) the lattice was found
        in: 255 on lines.
    """

    lines: tuple[np.ndarray, np.ndarray]
    uv_px: np.ndarray
    uv_undistorted_px: np.ndarray
    lattice_ij: np.ndarray
    message: str = ""
    bends: tuple[np.ndarray, np.ndarray] = (np.zeros((0, 3)), np.zeros((0, 3)))
    lines_px: np.ndarray | None = field(default=None, repr=False)

    @property
    def found(self) -> bool:
        """Tell whether a grid was found."""
        return not self.message

    def __len__(self) -> int:
        return len(self.uv_px)


def _no_grid(message: str) -> HoughGrid:
    empty = np.zeros((0, 2))
    return HoughGrid((empty, empty), empty, empty, np.zeros((0, 2), np.int64), message)


def _undistort(
    reduced: np.ndarray, camera_matrix: np.ndarray, dist_coeffs: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Give the picture undistorted (same camera matrix) and the mask of pixels it covers.

    Returns
    -------
    undistorted : (h, w) uint8 ndarray
    valid : (h, w) bool ndarray
        Pixels whose source lies in the picture, less a margin: the fill beyond its border
        would give Canny an edge along the border.
    """
    h, w = reduced.shape
    map_u, map_v = cv2.initUndistortRectifyMap(
        camera_matrix, dist_coeffs, None, camera_matrix, (w, h), cv2.CV_32FC1
    )
    undistorted = cv2.remap(reduced, map_u, map_v, cv2.INTER_LINEAR, borderValue=0)
    inside = cv2.remap(
        np.full((h, w), 255, np.uint8), map_u, map_v, cv2.INTER_NEAREST, borderValue=0
    )
    valid = cv2.erode(inside, np.ones((7, 7), np.uint8), borderType=cv2.BORDER_CONSTANT) > 0
    return undistorted, valid


def _robust_spread(values: np.ndarray) -> tuple[float, float]:
    median = float(np.median(values))
    return median, 1.4826 * float(np.median(np.abs(values - median)))


def facet_masks(
    undistorted: np.ndarray, config: HoughGridConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Give the binarised pictures the edges are taken from: facets 255, all else 0.

    Each step of the reference study's denoising is there for a reason:

    - grey (the input): the gaps are dark in every colour channel; colour adds nothing.
    - Gaussian blur: sensor noise would give Canny speckle edges in the plain mirror faces
      and split Otsu's classes.
    - Otsu binarisation of the blurred picture: mirrors against ground and gaps, with no
      hand-set threshold (the mirrors' brightness depends on what they reflect).
    - black-hat (closing minus picture) above its noise: the gaps between facets
      are lines darker than the mirrors on both sides and often too thin (a centimetre at
      15 m is under a reduced pixel) for the plain threshold to split the facets; black-hat
      keeps exactly such thin dark lines and drops slow brightness changes (reflections,
      vignetting). Pieces shorter than ``min_piece_px`` are dropped (specks of an edge's
      pixel staircase, texture); the rest are cut out of the mirror mask.
    - morphological opening: removes specks of bright ground and noise that would give
      short edges; it leaves the gap cuts (they are dark) as they are. A closing is not
      used: it would fill the gaps.

    Parameters
    ----------
    undistorted : (h, w) uint8 ndarray

    Returns
    -------
    three (h, w) uint8 ndarrays or None
        The mirrors read as the brighter class and as the darker one, and the thin dark
        lines; None when the two classes barely differ (no mirrors against ground).
    """
    blurred = cv2.GaussianBlur(undistorted, (0, 0), config.blur_sigma_px)
    level, bright = cv2.threshold(blurred, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
    # Otsu splits any picture in two, plain noise too: the classes must stand apart by
    # many times the pixel noise to be mirrors and ground.
    contrast = float(blurred[blurred > level].mean() - blurred[blurred <= level].mean())
    if contrast < config.min_contrast_sigmas * noise_sigma(undistorted):
        return None
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (config.blackhat_px, config.blackhat_px))
    # In floating point: the faint gaps are a grey level or two deep at the reduced scale.
    smooth = cv2.GaussianBlur(undistorted.astype(np.float32), (0, 0), config.blur_sigma_px)
    blackhat = cv2.morphologyEx(smooth, cv2.MORPH_BLACKHAT, kernel)
    # The level is the response's noise over the plain areas that fill most of the
    # picture, not an Otsu split of the response: where a receiver or a shadow edge is in
    # view, Otsu's level lies above the faint gaps (et150-orbit: 18 against gaps of 1-15).
    median, spread = _robust_spread(blackhat[::4, ::4].astype(np.float32))
    level = max(config.min_blackhat, median + 6.0 * spread)
    gaps = _long_only((blackhat > level).astype(np.uint8) * 255, config.min_piece_px) > 0
    opening = cv2.getStructuringElement(cv2.MORPH_RECT, (config.open_px, config.open_px))
    # Mirrors are brighter than the ground when they reflect the sky and darker when they
    # reflect the ground or lie in shade: both readings are given.
    masks = tuple(
        cv2.morphologyEx(np.where(gaps, 0, cls).astype(np.uint8), cv2.MORPH_OPEN, opening)
        for cls in (bright, 255 - bright)
    )
    return masks[0], masks[1], gaps.astype(np.uint8) * 255


def _long_only(lines: np.ndarray, min_length_px: int) -> np.ndarray:
    """Give the thin-line mask without pieces shorter than ``min_length_px`` (specks of
    the edges' pixel staircase and of texture: gaps are long)."""
    _, label, stats, _ = cv2.connectedComponentsWithStats(lines, connectivity=8)
    size = np.maximum(stats[:, cv2.CC_STAT_WIDTH], stats[:, cv2.CC_STAT_HEIGHT])
    keep = size >= min_length_px
    keep[0] = False
    return np.where(keep[label], 255, 0).astype(np.uint8)


def _centre_lines(
    mask: np.ndarray, thin: np.ndarray, valid: np.ndarray, config: HoughGridConfig
) -> np.ndarray:
    """Give the gap centre lines and the collector's outline, one pixel wide.

    A gap has two flanks, and Canny on the mask gives both: the centre line is wanted.
    The mask closed over the widest gap is the collector's silhouette: Canny on it gives
    its outer edges (once each), and the gaps inside it, thinned, their centre lines. The
    thin dark lines are thinned wherever they are: where mirrors are part bright and part
    dark, the gaps between them lie in neither class's silhouette.

    Returns
    -------
    (h, w) uint8 ndarray
        255 on lines inside ``valid``.
    """
    size = config.close_px
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))
    silhouette = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, kernel)
    outline = cv2.Canny(silhouette, 50, 150)
    gaps = cv2.bitwise_or(cv2.bitwise_and(silhouette, cv2.bitwise_not(mask)), thin)
    lines = cv2.bitwise_or(outline, cv2.ximgproc.thinning(gaps))
    lines[~valid] = 0
    return lines


def _orientation(lines: np.ndarray) -> np.ndarray:
    """Give each pixel's line normal angle (rad, (-pi/2, pi/2]) from the structure tensor.

    The tensor of the lines picture blurred gives edges and thin ridges alike the
    direction across them (a ridge's own gradient vanishes on its crest).
    """
    smooth = cv2.GaussianBlur(lines.astype(np.float32), (0, 0), 1.0)
    gu = cv2.Sobel(smooth, cv2.CV_32F, 1, 0)
    gv = cv2.Sobel(smooth, cv2.CV_32F, 0, 1)
    juu = cv2.GaussianBlur(gu * gu, (0, 0), 2.0)
    jvv = cv2.GaussianBlur(gv * gv, (0, 0), 2.0)
    juv = cv2.GaussianBlur(gu * gv, (0, 0), 2.0)
    return 0.5 * np.arctan2(2.0 * juv, juu - jvv)


def _hough(edges: np.ndarray, config: HoughGridConfig) -> np.ndarray:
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


def _families(lines: np.ndarray, config: HoughGridConfig) -> tuple[np.ndarray, np.ndarray] | str:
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
    off = np.abs(_wrap_half(lines[:, 1][:, None] - centre_rad[None, :]))
    label = np.argmin(off, axis=1)
    keep = off[np.arange(len(lines)), label] <= np.deg2rad(config.max_family_spread_deg)
    # Family 0 runs nearer the u axis: its normal is nearer the v axis (theta near pi/2).
    order = np.argsort(-np.abs(np.sin(centre_rad)))
    out = tuple(np.flatnonzero(keep & (label == k)) for k in order)
    if min(len(f) for f in out) < config.min_lines:
        return f"{len(out[0])} and {len(out[1])} lines in the two directions: no grid"
    return out[0], out[1]


def _wrap_half(angle_rad: np.ndarray | float) -> np.ndarray:
    """Give angles wrapped to [-pi/2, pi/2) (lines: theta and theta + pi are the same)."""
    return (np.asarray(angle_rad) + np.pi / 2) % np.pi - np.pi / 2


def _normals(lines: np.ndarray) -> np.ndarray:
    return np.stack([np.cos(lines[:, 1]), np.sin(lines[:, 1])], 1)


def _oriented(lines: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Give lines (n, 2) with their normals turned to the side of ``reference`` (2,)."""
    flip = _normals(lines) @ reference < 0
    out = lines.copy()
    out[flip, 0] *= -1.0
    out[flip, 1] -= np.pi
    return out


def _positions(lines: np.ndarray, centre_px: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """Give where lines (n, 2) cross the line through ``centre_px`` along ``normal``.

    The lines of a family meet at a vanishing point; along a line across them, through
    the grid, they come in their lattice order.
    """
    n = _normals(lines)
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
    return np.abs(uv_px @ _normals(lines).T - lines[:, 0])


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
    turn = np.abs(_wrap_half(edge_normal_rad - np.arctan2(mean[1], mean[0])))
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
    n = _normals(line[None])[0]
    d = np.array([-n[1], n[0]])
    return (uv_px - line[0] * n) @ d, uv_px @ n - line[0]


def _bend(
    line: np.ndarray, edge_uv_px: np.ndarray, edge_normal_rad: np.ndarray,
    config: HoughGridConfig,
) -> np.ndarray:  # fmt: skip
    """Give the quadratic (b2, b1, b0) of a gap's offset from its straight line along it.

    A gap across the trough follows the parabola and is an arc in any picture; its
    Hough line is a chord. The arc is followed from the line: the pixels within
    ``band_px`` of the curve so far, in its direction, fitted again, a few times (a gap
    along the trough stays straight: its quadratic term comes out near zero).
    """
    along, off = _frame(line, edge_uv_px)
    coef = np.zeros(3)
    for _ in range(config.bend_rounds):
        slope = np.polyval(np.polyder(coef), along)
        turn = np.abs(_wrap_half(edge_normal_rad - (line[1] - np.arctan(slope))))
        near = (np.abs(off - np.polyval(coef, along)) <= config.band_px) & (
            turn <= np.deg2rad(config.normal_tolerance_deg)
        )
        if near.sum() < 3 * config.min_arm_px:
            break
        coef = np.polyfit(along[near], off[near], 2)
    return coef


def _family_lines(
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
        n = _normals(line[None])[0]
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


def _cross(line_a: np.ndarray, line_b: np.ndarray) -> np.ndarray:
    """Give the crossing points (n, m, 2) of every line of (n, 2) with every line of (m, 2)."""
    na, nb = _normals(line_a), _normals(line_b)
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
    turn = np.abs(_wrap_half(normal_rad - line[1]))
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
        new = _cross(local[0][None], local[1][None])[0, 0]
        if np.linalg.norm(new - start_px) > radius_px:
            return None
        point = new
    return point


def _tangents(lines: np.ndarray, bends: np.ndarray, uv_px: np.ndarray) -> np.ndarray:
    """Give each curve's tangent line (rho, theta) level with points (k, m, 2) along it,
    shape (k, m, 2) (curve k at points [k, :])."""
    n = _normals(lines)[:, None, :]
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
    point = _cross(*lines)
    for _ in range(rounds):
        ta = _tangents(lines[0], bends[0], point)
        tb = np.swapaxes(_tangents(lines[1], bends[1], np.swapaxes(point, 0, 1)), 0, 1)
        point = _cross_pairs(ta, tb)
    return point, ta, tb


def _cross_pairs(line_a: np.ndarray, line_b: np.ndarray) -> np.ndarray:
    """Give the crossing of each line pair, lines (..., 2) each, shape (..., 2)."""
    shape = line_a.shape[:-1]
    flat = _cross(line_a.reshape(-1, 2), line_b.reshape(-1, 2))
    idx = np.arange(flat.shape[0])
    return flat[idx, idx].reshape(*shape, 2)


def _crossings(
    lines: tuple[np.ndarray, np.ndarray], bends: tuple[np.ndarray, np.ndarray],
    edges: np.ndarray, normal_rad: np.ndarray, valid: np.ndarray, config: HoughGridConfig,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Give the crossings on the grid, (M, 2) undistorted px, and their lattice ids (M, 2)."""
    coarse, tangent_a, tangent_b = _cross_curves(lines, bends)
    radius = np.minimum(config.window_share * _spacing(coarse), config.window_max_px)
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


def _distort(
    uv_undistorted_px: np.ndarray, camera_matrix: np.ndarray, dist_coeffs: np.ndarray
) -> np.ndarray:
    """Give raw pixels (M, 2) of undistorted ones (M, 2) (same camera matrix)."""
    if len(uv_undistorted_px) == 0:
        return uv_undistorted_px.copy()
    xy = cv2.undistortPoints(  # with no distortion: pixels to normalised coordinates
        uv_undistorted_px.reshape(-1, 1, 2), camera_matrix, None
    ).reshape(-1, 2)
    rays = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
    uv, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), camera_matrix, dist_coeffs)
    return uv.reshape(-1, 2)


def _grid_of(
    edges: np.ndarray, valid: np.ndarray, config: HoughGridConfig
) -> (
    tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray], np.ndarray, np.ndarray]
    | str
):
    """Give the line families of one lines picture, their bends, and their crossings
    (undistorted px, (M, 2), and lattice ids, (M, 2)), or why there are none."""
    normal_rad = _orientation(edges)
    raw_lines = _hough(edges, config)
    families = _families(raw_lines, config)
    if isinstance(families, str):
        return families
    ev, eu = np.nonzero(edges)
    edge_uv = np.stack([eu, ev], 1).astype(np.float64)
    edge_normal = normal_rad[ev, eu]
    fam = [_family_lines(raw_lines[f], edge_uv, edge_normal, config) for f in families]
    lines, bends = (fam[0][0], fam[1][0]), (fam[0][1], fam[1][1])
    if min(len(f) for f in lines) < config.min_lines:
        return f"{len(lines[0])} and {len(lines[1])} gap lines"
    uv_und, ij = _crossings(lines, bends, edges, normal_rad, valid, config)
    if len(uv_und) == 0:
        return "the gap lines do not cross on edges"
    return lines, bends, uv_und, ij


def find_grids(
    reduced: np.ndarray,
    camera_matrix: np.ndarray,
    dist_coeffs: np.ndarray,
    config: HoughGridConfig = HoughGridConfig(),
) -> list[HoughGrid]:
    """Give the facet-gap lattices of a picture, one per reading of it: two line families
    and their crossings each.

    Parameters
    ----------
    reduced : (h, w) uint8 ndarray
        The grey picture reduced for the coarse search (``GreyImage.reduced``).
    camera_matrix : (3, 3) ndarray
        Of the reduced picture (full-resolution one scaled: ``u_r = (u + 0.5) f - 0.5``).
    dist_coeffs : (5,) ndarray
        OpenCV's (k1, k2, p1, p2, k3).
    config : HoughGridConfig

    Returns
    -------
    list of HoughGrid
        A grid with a message saying why, and nothing in it, where a reading has none.
    """
    reduced = np.asarray(reduced)
    if reduced.ndim != 2 or reduced.dtype != np.uint8:
        raise ValueError(f"expected an (h, w) uint8 picture, got {reduced.shape} {reduced.dtype}")
    camera_matrix = np.asarray(camera_matrix, np.float64).reshape(3, 3)
    dist_coeffs = np.asarray(dist_coeffs, np.float64).reshape(-1)
    undistorted, valid = _undistort(reduced, camera_matrix, dist_coeffs)
    masks = facet_masks(undistorted, config)
    if masks is None:
        return [_no_grid("no facet grid: no contrast between mirrors and ground")]
    # Three readings: the mirrors brighter than the ground, darker, and the thin gaps
    # alone (no outline: where shadows and the ground's edges clutter it, the gaps
    # inside the collector are the grid).
    readings = [_centre_lines(mask, masks[2], valid, config) for mask in masks[:2]]
    readings.append(np.where(valid, cv2.ximgproc.thinning(masks[2]), 0).astype(np.uint8))
    out = []
    for lines_px in readings:
        found = _grid_of(lines_px, valid, config)
        if isinstance(found, str):
            out.append(_no_grid(f"no facet grid: {found}"))
            continue
        lines, bends, uv_und, ij = found
        log.debug("hough grid: %d x %d lines, %d crossings", *map(len, lines), len(ij))
        uv = _distort(uv_und, camera_matrix, dist_coeffs)
        out.append(HoughGrid(lines, uv, uv_und, ij, bends=bends, lines_px=lines_px))
    return out


def find_grid(
    reduced: np.ndarray,
    camera_matrix: np.ndarray,
    dist_coeffs: np.ndarray,
    config: HoughGridConfig = HoughGridConfig(),
) -> HoughGrid:
    """Give the facet-gap lattice of a picture: of :func:`find_grids`, the reading whose
    lines cross most often (the first one's message when none has a grid)."""
    grids = find_grids(reduced, camera_matrix, dist_coeffs, config)
    found = [g for g in grids if g.found]
    return max(found, key=len) if found else grids[0]
