"""The camera pose from a coarse prior: chamfer matching of the design's facet edges.

A consumer drone's pose prior puts the collector metres and degrees from where it is;
the facet grid repeats every column, so the search is global in image translation first
(every shift scored at once by FFT) from a few starts turned about and moved along the
optical axis, then local in the six pose parameters. The column offset is left to
recon.column_check: at this scale a grid shifted by a column fits about as well.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import least_squares

from detect.preprocess import edge_distance_map
from recon.camera import Camera
from recon.design import TroughDesign
from recon.predict import edge_points_world
from recon.transforms import Rigid3


@dataclass(frozen=True)
class CoarseConfig:
    """Coarse pose search settings (pixels of the reduced image)."""

    cap_px: float = 12.0  # distance-map cap: edges farther count as missing
    wide_cap_px: float = 30.0  # ... in the first, wide-basin stage
    points_per_edge: int = 8
    roll_deg: tuple[float, ...] = (-4.0, 0.0, 4.0)  # starts turned about the axis
    along_m: tuple[float, ...] = (-0.57, 0.0, 0.57)  # starts moved along the trough (m)
    scales: tuple[float, ...] = (0.87, 1.0, 1.15)  # ... and moved along it (prior height)
    search_px: int = 500  # long side of the picture the translation search runs on
    refine_best: int = 3  # best translation-search starts refined in six parameters
    # A turned start refined to a worse mean distance than this is not trusted, and the
    # translation search's shift is read as a camera moved instead (good fits: 0.3-2.3 px,
    # lost ones 3.4-5.6 px on et150-lawnmower).
    second_reading_cost_px: float = 2.5
    across_m: tuple[float, ...] = (-2.5, 2.5)  # starts moved across the trough when none fits


@dataclass(frozen=True)
class CoarsePose:
    """Result of the coarse search; ``pose`` is None on failure, with ``message`` saying why."""

    pose: Rigid3 | None
    cost: float
    message: str = ""


@dataclass(frozen=True)
class _DistanceMap:
    """A capped distance map with its gradient, stacked so that one remap samples both.

    Attributes
    ----------
    stack : (h, w, 3) float32 ndarray
        Distance (px, at most ``cap_px``), and its derivatives along u and v (px per px).
    cap_px : float
        What a point outside the picture pays.
    """

    stack: np.ndarray
    cap_px: float

    @classmethod
    def of(cls, dist: np.ndarray, cap_px: float) -> _DistanceMap:
        """Give the map of ``dist`` (h, w) capped at ``cap_px``."""
        capped = np.minimum(dist, np.float32(cap_px))
        # Central differences: bilinear sampling of them is the slope the least squares
        # sees between pixel centres, to within the map's own staircase.
        du = cv2.Sobel(capped, cv2.CV_32F, 1, 0, ksize=1, scale=0.5)
        dv = cv2.Sobel(capped, cv2.CV_32F, 0, 1, ksize=1, scale=0.5)
        return cls(cv2.merge([capped, du, dv]), float(cap_px))

    def sample(self, uv_px: np.ndarray) -> np.ndarray:
        """Give distance and gradient at pixels ``uv_px`` (N, 2), shape (N, 3); points
        outside the picture get the cap and no slope."""
        h, w = self.stack.shape[:2]
        inside = _inside(uv_px, w, h)
        out = np.zeros((len(uv_px), 3), np.float64)
        out[:, 0] = self.cap_px
        if inside.any():
            m = uv_px[inside].astype(np.float32).reshape(1, -1, 2)
            out[inside] = cv2.remap(self.stack, m[..., 0], m[..., 1], cv2.INTER_LINEAR)[0]
        return out


def _inside(uv_px: np.ndarray, w: int, h: int) -> np.ndarray:
    """Tell which pixels (N, 2) fall in a (h, w) picture, shape (N,) bool."""
    u, v = uv_px[:, 0], uv_px[:, 1]
    return (u >= 0) & (v >= 0) & (u <= w - 1) & (v <= h - 1)


@functools.lru_cache(maxsize=16)
def _radius_limit(camera: Camera, reach: float) -> float:
    # Undistorts the image border and solves for the fold: costly, and asked for at every
    # residual evaluation (the roots alone were a twentieth of a hard image's detection).
    return min(camera.max_normalised_radius() * 1.02 * reach, 0.95 * camera.fold_radius())


def _project(camera: Camera, pose: Rigid3, points: np.ndarray, reach: float = 1.0) -> np.ndarray:
    """Give the pixels of ``points`` (N, 3); far off (-1e6) outside ``reach`` x the view.

    ``reach`` > 1 keeps points just beyond the picture (a search that moves the model must
    see them) while staying clear of the radius where the lens model folds back.
    """
    return _project_cam(camera, pose.apply(points), reach)


def _project_cam(camera: Camera, points_cam: np.ndarray, reach: float = 1.0) -> np.ndarray:
    """Give the pixels (N, 2) of camera-frame points (N, 3), as :func:`_project`."""
    z = points_cam[:, 2]
    front = z > 1e-9
    radius = np.hypot(points_cam[:, 0], points_cam[:, 1]) / np.where(front, z, 1.0)
    ok = front & (radius <= _radius_limit(camera, reach))
    uv = np.full((len(points_cam), 2), -1e6)
    uv[ok] = camera.project(points_cam[ok])
    return uv


def _pixel_jacobian(camera: Camera, points_cam: np.ndarray) -> np.ndarray:
    """Give d(pixel)/d(camera-frame point) of points in front, shape (N, 2, 3)."""
    x, y, z = points_cam[:, 0], points_cam[:, 1], points_cam[:, 2]
    xy = np.stack([x / z, y / z], axis=1)
    # d(x/z, y/z)/d(X, Y, Z), then the lens (Camera's own derivative of its distortion).
    d_norm = np.zeros((len(z), 2, 3))
    d_norm[:, 0, 0] = d_norm[:, 1, 1] = 1.0 / z
    d_norm[:, :, 2] = -xy / z[:, None]
    d_dist = camera._distort_jacobian(xy) * np.array([camera.fx, camera.fy])[None, :, None]
    return d_dist @ d_norm


def _left_jacobian(rotvec: np.ndarray) -> np.ndarray:
    """Give SO(3)'s left Jacobian (3, 3): exp(w + d) = exp(J d) exp(w) to first order."""
    theta = float(np.linalg.norm(rotvec))
    k = np.array(
        [[0.0, -rotvec[2], rotvec[1]], [rotvec[2], 0.0, -rotvec[0]], [-rotvec[1], rotvec[0], 0.0]]
    )
    if theta < 1e-6:
        return np.eye(3) + 0.5 * k
    return (
        np.eye(3)
        + (1.0 - np.cos(theta)) / theta**2 * k
        + (theta - np.sin(theta)) / theta**3 * (k @ k)
    )


def _residual_jacobian(
    camera: Camera, points_cam: np.ndarray, dmap: _DistanceMap, x: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Give the capped distances (N,) of camera-frame points (N, 3) moved by the update
    ``x`` (rotation vector, rad; translation, m; applied in the camera frame), and their
    derivatives with respect to ``x``, shape (N, 6)."""
    turned = points_cam @ Rigid3.from_rotvec(x[:3], np.zeros(3)).rotation.T
    moved = turned + x[3:]
    uv = _project_cam(camera, moved)
    sampled = dmap.sample(uv)
    jac = np.zeros((len(moved), 6))
    seen = uv[:, 0] > -1e5
    if seen.any():
        # Chain rule: map slope (px/px) . pixel Jacobian (px/m) . point Jacobian (m/update);
        # a rotation d moves a point p by -[p]x J d, so its row is (p x g) J.
        grad_cam = np.einsum("ni,nij->nj", sampled[seen, 1:], _pixel_jacobian(camera, moved[seen]))
        jac[seen, :3] = np.cross(turned[seen], grad_cam) @ _left_jacobian(x[:3])
        jac[seen, 3:] = grad_cam
    return sampled[:, 0], jac


def _refine(
    camera: Camera, pose: Rigid3, points: np.ndarray, dmap: _DistanceMap
) -> tuple[Rigid3, float]:
    """Give ``pose`` moved to bring its model points onto the map's features, with
    :func:`_score`'s cost; the update's Jacobian is analytic (the map's slope chained
    with the projection's)."""
    # Only the points inside the picture at the start are fitted. Points that enter it
    # later would pay less than the cap on any clutter, and the fit would shrink the
    # model (raise the camera) to gather them; points far out of view cost time only.
    h, w = dmap.stack.shape[:2]
    inside = _inside(_project(camera, pose, points), w, h)
    fitted = points[inside] if inside.sum() >= 20 else points
    points_cam = pose.apply(fitted)
    res = least_squares(
        lambda x: _residual_jacobian(camera, points_cam, dmap, x)[0], np.zeros(6),
        jac=lambda x: _residual_jacobian(camera, points_cam, dmap, x)[1],
        method="trf", loss="soft_l1", f_scale=dmap.cap_px / 6.0,
        x_scale=np.r_[np.full(3, 1e-3), np.full(3, 1e-2)], max_nfev=60,
    )  # fmt: skip
    out = Rigid3.from_rotvec(res.x[:3], res.x[3:]) * pose
    return out, _score(camera, out, points, dmap)


def _score(camera: Camera, pose: Rigid3, points: np.ndarray, dmap: _DistanceMap) -> float:
    """Give the mean capped distance (px) of the model points inside the picture.

    Points outside are not scored, as in the translation search, so poses that show
    different parts of a long collector compare fairly.
    """
    uv = _project(camera, pose, points)
    h, w = dmap.stack.shape[:2]
    inside = _inside(uv, w, h)
    if inside.sum() < 20:
        return float("inf")
    return float(np.mean(dmap.sample(uv[inside])[:, 0]))


def _box_count(
    impulse: np.ndarray, rows: tuple[int, int], cols: tuple[int, int], shape: tuple[int, ...]
) -> np.ndarray:
    """Give, for every shift (dy, dx) of ``impulse`` (h, w), the sum of its pixels that land
    in the box ``rows`` x ``cols`` (half-open, window pixels), shape ``shape``.

    The correlation of the picture's box with the model, from the model's summed-area
    table: the same counts as a second DFT correlation, at a small part of its cost.
    """
    h, w = impulse.shape
    if rows[1] <= rows[0] or cols[1] <= cols[0]:
        return np.zeros(shape[:2], np.float32)
    # Counts are whole numbers far below 2^24: float32 holds them exactly.
    table = np.zeros((h + 1, w + 1), np.float32)
    np.cumsum(impulse, axis=0, out=table[1:, 1:])
    np.cumsum(table[1:, 1:], axis=1, out=table[1:, 1:])
    dy = np.arange(shape[0])
    dx = np.arange(shape[1])
    y_lo, y_hi = np.clip(rows[0] - dy, 0, h), np.clip(rows[1] - dy, 0, h)
    x_lo, x_hi = np.clip(cols[0] - dx, 0, w), np.clip(cols[1] - dx, 0, w)
    # Rows first, then columns: two small gathers each instead of four large ones.
    band = table[y_hi] - table[y_lo]
    return band[:, x_hi] - band[:, x_lo]


def _shift_search(
    camera: Camera, pose: Rigid3, points: np.ndarray, dist: np.ndarray, cap: float,
    min_inside: float = 0.3, max_shift: float = 0.5,
) -> tuple[list[Rigid3], float]:  # fmt: skip
    """Give ``pose`` turned, and moved, so that its edge model best matches in image
    translation, with the match's cost.

    The best image shift is read two ways: the camera turned (a gimbal error) and the
    camera moved parallel to the image at the model's median depth (a GNSS error);
    ``[pose]`` alone when nothing matches.

    Every shift is scored at once (OpenCV's DFT correlation, several times faster than
    scipy's); the cost is the mean capped distance over the model points.
    """
    uv = _project(camera, pose, points, reach=1.4)
    h, w = dist.shape
    ok = (uv[:, 0] > -w / 2) & (uv[:, 0] < 1.5 * w) & (uv[:, 1] > -h / 2) & (uv[:, 1] < 1.5 * h)
    if ok.sum() < 10:
        return [pose], float(cap)
    pts = np.round(uv[ok]).astype(int)
    origin = pts.min(axis=0)
    pts -= origin
    size = pts.max(axis=0) + 1
    impulse = np.zeros((size[1], size[0]), np.float32)
    np.add.at(impulse, (pts[:, 1], pts[:, 0]), 1.0)
    # Cost of shift d = sum over points of dist[p + d], for shifts up to max_shift of the
    # picture (the prior is good to a third of it): the correlation runs on the model's
    # box grown by that much, filled with the cap outside the picture.
    mx, my = int(max_shift * w), int(max_shift * h)
    x0, y0 = int(origin[0]) - mx, int(origin[1]) - my
    big_w, big_h = int(size[0]) + 2 * mx, int(size[1]) + 2 * my
    window = np.full((big_h, big_w), cap, np.float32)
    xa, xb = max(x0, 0), min(x0 + big_w, w)
    ya, yb = max(y0, 0), min(y0 + big_h, h)
    if xb > xa and yb > ya:
        window[ya - y0 : yb - y0, xa - x0 : xb - x0] = dist[ya:yb, xa:xb]
    total = cv2.matchTemplate(window, impulse, cv2.TM_CCORR)
    # Only points inside the picture are scored, by their mean distance: a plain sum
    # favours shifts that crowd the model's dense far end into the picture (clutter
    # there is close to any point), and carries a long collector off along itself.
    count = _box_count(impulse, (ya - y0, yb - y0), (xa - x0, xb - x0), total.shape)
    n = float(impulse.sum())
    mean = (total - cap * (n - count)) / np.maximum(count, 1.0)
    if count.max() <= 0:
        return [pose], float(cap)
    mean[count < min_inside * count.max()] = np.inf
    iy, ix = np.unravel_index(np.argmin(mean), mean.shape)
    du = ix - mx
    dv = iy - my
    # Turn the camera so that the image moves by (du, dv) at the principal point.
    rot = Rigid3.from_rotvec(np.array([-dv / camera.fy, du / camera.fx, 0.0]), np.zeros(3))
    turned = Rigid3(rot.rotation, np.zeros(3)) * pose
    # The same image shift is a drone off its GNSS position as well: moved parallel to the
    # image at the trough's depth, the rim and the vertex shift by different amounts.
    depth = float(np.median(pose.apply(points)[ok][:, 2]))
    moved = Rigid3(np.eye(3), np.array([du / camera.fx, dv / camera.fy, 0.0]) * depth) * pose
    return [turned, moved], float(mean[iy, ix])


def _starts(
    prior: Rigid3, points: np.ndarray, config: CoarseConfig, across_m: float = 0.0
) -> list[Rigid3]:
    """Give the prior turned about the optical axis and moved along it (the FFT search
    covers image translation only; heading and height errors change the picture's scale
    and rotation), with the camera moved ``across_m`` across the trough."""
    depth = float(np.median(prior.apply(points)[:, 2]))
    out = []
    for dy in config.along_m if across_m == 0.0 else (0.0,):
        # Moving the camera along the trough changes the parallax of an oblique view,
        # which no image translation reproduces; whole columns are the column test's.
        base = prior * Rigid3(np.eye(3), np.array([-across_m, -dy, 0.0]))
        for roll in config.roll_deg:
            turn = Rigid3.from_rotvec(np.array([0.0, 0.0, np.radians(roll)]), np.zeros(3))
            for scale in config.scales:
                move = Rigid3(np.eye(3), np.array([0.0, 0.0, depth * (1.0 / scale - 1.0)]))
                out.append(move * turn * base)
    return out


def coarse_pose(
    reduced: np.ndarray,
    factor: float,
    camera: Camera,
    design: TroughDesign,
    prior: Rigid3,
    config: CoarseConfig = CoarseConfig(),
) -> CoarsePose:
    """Give the camera pose that lines the design's facet edges up with the image's.

    Parameters
    ----------
    reduced : (h, w) uint8 ndarray
        The grey image reduced by ``factor``.
    camera : Camera
        Of the full-resolution image.
    prior : Rigid3
        ``cam_from_world`` from the drone.
    """
    cam_r = camera.scaled(factor)
    dist = edge_distance_map(reduced, config.wide_cap_px)
    points = edge_points_world(design, config.points_per_edge)
    # The translation search runs on a picture about 500 px long (at most half the reduced
    # one): several times cheaper, and the wide cap gives it a basin a rotated or
    # rescaled model still falls into.
    sf = min(0.5, config.search_px / max(reduced.shape))
    half = cv2.resize(dist, None, fx=sf, fy=sf, interpolation=cv2.INTER_AREA) * sf
    cam_h = camera.scaled(factor * sf)
    cap_h = config.wide_cap_px * sf
    wide = _DistanceMap.of(dist, config.wide_cap_px)
    narrow = _DistanceMap.of(dist, config.cap_px)
    best: tuple[Rigid3, float] | None = None
    # The prior as it is first; starts moved across the trough only when none fits (the
    # rim's parallax against the vertex grows with the GNSS error across it: et150-lawnmower
    # view 8, 3.7 m off, fitted from neither reading).
    for across in (0.0, *config.across_m):
        if best is not None and best[1] <= config.second_reading_cost_px:
            break
        scored = [
            _shift_search(cam_h, start, points, half, cap_h)
            for start in _starts(prior, points, config, across)
        ]
        scored.sort(key=lambda r: r[1])
        # The turned reading first (it fits a gimbal error, and every good view so far);
        # the moved one (a GNSS error of metres seen from 10 m) only when no turned start
        # fits.
        for reading in range(2):
            if reading > 0 and best is not None and best[1] <= config.second_reading_cost_px:
                break
            for candidates, _ in scored[: config.refine_best if across == 0.0 else 1]:
                if reading >= len(candidates):
                    continue
                start = candidates[reading]
                pose, _ = _refine(cam_r, start, points, wide)
                pose, cost = _refine(cam_r, pose, points, narrow)
                if best is None or cost < best[1]:
                    best = (pose, cost)
    if best is None:
        return CoarsePose(None, float("inf"), "no start for the coarse search")
    # The grid repeats along the trough: which column offset is right is decided later,
    # from sub-pixel corners (recon.column_check), not from this coarse edge match.
    return CoarsePose(best[0], best[1], "")
