"""The camera pose from a coarse prior: chamfer matching of the design's facet edges.

A consumer drone's pose prior puts the collector metres and degrees from where it is;
the facet grid repeats every column, so the search is global in image translation first
(every shift scored at once by FFT) from starts turned about and moved along the optical
axis over the prior's depth error, each reading of it refined quickly on a small
picture, and the best few refined in the six pose parameters on the reduced image.

Edges along the trough axis are matched against image features along it, the others
against the rest: clouds reflected in the mirrors are drawn out along the axis and would
otherwise hold a shrunken model anywhere on the mirror. The column offset is left to
recon.column_check: at this scale a grid shifted by a column fits about as well.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from detect.preprocess import edge_distance_map
from recon.camera import Camera
from recon.design import TroughDesign
from recon.predict import edge_points_world
from recon.transforms import Rigid3


@dataclass(frozen=True)
class CoarseConfig:
    """Coarse pose search settings (pixels of the reduced image)."""

    cap_px: float = 12.0  # distance-map cap: edges farther count as missing
    wide_cap_px: float = 30.0  # ... in the translation search and its quick refinement
    points_per_edge: int = 8
    along_tol_deg: float = 30.0  # an image feature this close to the axis runs along it
    prior_sigma_m: float = 3.0  # what the prior's position is trusted to, per axis
    # Starts moved along the optical axis cover the prior's depth error to this many
    # sigmas, in steps of this scale of the picture (steps of 1.25 lost et150-hard view 12).
    depth_sigmas: float = 2.0
    scale_step: float = 1.15
    roll_deg: tuple[float, ...] = (-4.5, -1.5, 1.5, 4.5)  # starts turned about the optical axis
    search_px: int = 250  # long side of the picture the translation search runs on
    quick_points_per_edge: int = 3  # model of the quick refinement on that picture
    quick_steps: int = 6  # its iterations
    refine_best: int = 3  # best quick refinements refined in full on the reduced image
    same_px: float = 2.0  # ... once per basin: starts this close (median px) share one
    # A fit with this share of its model points within on_edge_px of their features ends
    # the search at the prior's own scale (the best fit there on 39 views of the presets:
    # 0.47-0.91 when right, at most 0.65 when wrong).
    confident_share: float = 0.72
    on_edge_px: float = 1.5
    # A pose this far from the prior (in sigmas, squared) pays this much (px) on its mean
    # distance: a model shrunk into the clutter of clouds reflected in the mirrors can fit
    # as well as the true one (without: et150-hard view 4 lost, 13/16 views against 14/16).
    prior_weight_px: float = 0.1


@dataclass(frozen=True)
class CoarsePose:
    """Result of the coarse search; ``pose`` is None on failure, with ``message`` saying why.

    ``cost`` is the mean capped distance (reduced px) of the model points in the picture,
    the along-axis and the other points weighed alike.
    """

    pose: Rigid3 | None
    cost: float
    message: str = ""


@dataclass(frozen=True)
class _Model:
    """The chamfer model: points along the design's facet edges, and which run along the
    trough axis (they are matched against along-axis image features only).

    Attributes
    ----------
    points_m : (N, 3) ndarray
        In the trough frame.
    along : (N,) bool ndarray
        On an edge along the axis (constant x); the others are on edges across it.
    """

    points_m: np.ndarray
    along: np.ndarray

    @classmethod
    def of(cls, design: TroughDesign, per_edge: int) -> _Model:
        """Give the model of ``design`` with ``per_edge`` points on every facet edge."""
        points = edge_points_world(design, per_edge)
        along = np.isclose(points[:, :1], design.x_edges_m.reshape(1, -1)).any(axis=1)
        return cls(points, along)

    def take(self, mask: np.ndarray) -> _Model:
        """Give the model of the points where ``mask`` (N,) holds."""
        return _Model(self.points_m[mask], self.along[mask])


@dataclass(frozen=True)
class _DistanceMap:
    """The two capped distance maps: to along-axis features, and to the others.

    Attributes
    ----------
    maps : (2, h, w) float32 ndarray
        Distances (px), as from detect.preprocess.edge_distance_map.
    """

    maps: np.ndarray

    @property
    def size(self) -> tuple[int, int]:
        """Give the maps' (w, h) in pixels."""
        return self.maps.shape[2], self.maps.shape[1]

    def sample(self, uv_px: np.ndarray, along: np.ndarray, cap_px: float) -> np.ndarray:
        """Give distance and gradient (px per px along u and v) at pixels ``uv_px`` (N, 2),
        shape (N, 3), from the along-axis map where ``along`` (N,) holds; capped at
        ``cap_px`` (no slope there), which points outside the picture pay."""
        inside = _inside(uv_px, *self.size)
        out = np.zeros((len(uv_px), 3), np.float64)
        for k, mine in enumerate((along, ~along)):
            pick = inside & mine
            if not pick.any():
                continue
            # The point and its four neighbours a pixel away in one remap: central
            # differences of the bilinear map, the slope the least squares sees. One
            # channel at a time: OpenCV interpolates a single float channel exactly, and
            # several on a 1/32 px grid.
            uv = uv_px[pick].astype(np.float32)[None] + _NEIGHBOURS_PX[:, None]
            d = cv2.remap(self.maps[k], uv[..., 0], uv[..., 1], cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_REPLICATE)  # fmt: skip
            out[pick] = np.stack([d[0], 0.5 * (d[1] - d[2]), 0.5 * (d[3] - d[4])], axis=1)
        capped = ~inside | (out[:, 0] >= cap_px)
        out[capped] = (cap_px, 0.0, 0.0)
        return out


# Offsets (px) of a point and its neighbours for the map's central differences.
_NEIGHBOURS_PX = np.array([[0, 0], [1, 0], [-1, 0], [0, 1], [0, -1]], np.float32)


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


def _skew(v: np.ndarray) -> np.ndarray:
    """Give the (3, 3) matrix of the cross product with ``v`` (3,)."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _rotation(rotvec: np.ndarray) -> np.ndarray:
    """Give the (3, 3) rotation of a rotation vector (rad), by Rodrigues' formula (a
    tenth of scipy's cost, asked for at every residual evaluation)."""
    theta = float(np.linalg.norm(rotvec))
    k = _skew(rotvec)
    if theta < 1e-8:
        return np.eye(3) + k
    return np.eye(3) + np.sin(theta) / theta * k + (1.0 - np.cos(theta)) / theta**2 * (k @ k)


def _left_jacobian(rotvec: np.ndarray) -> np.ndarray:
    """Give SO(3)'s left Jacobian (3, 3): exp(w + d) = exp(J d) exp(w) to first order."""
    theta = float(np.linalg.norm(rotvec))
    k = _skew(rotvec)
    if theta < 1e-6:
        return np.eye(3) + 0.5 * k
    return (
        np.eye(3)
        + (1.0 - np.cos(theta)) / theta**2 * k
        + (theta - np.sin(theta)) / theta**3 * (k @ k)
    )


def _residual_jacobian(
    camera: Camera, points_cam: np.ndarray, along: np.ndarray, dmap: _DistanceMap,
    cap_px: float, x: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Give the capped distances (N,) of camera-frame model points (N, 3) moved by the
    update ``x`` (rotation vector, rad; translation, m; applied in the camera frame), and
    their derivatives with respect to ``x``, shape (N, 6); ``along`` (N,) as _Model's.

    Written out rather than through Camera.project: it runs a few hundred times per
    image on a few hundred points, where numpy's per-call overhead is most of the cost.
    """
    turned = points_cam @ _rotation(x[:3]).T
    moved = turned + x[3:]
    z = moved[:, 2]
    front = z > 1e-9
    z = np.where(front, z, 1.0)
    xy = moved[:, :2] / z[:, None]
    # Points out of the lens model's reach are out of the picture (see _project).
    seen = front & (np.hypot(xy[:, 0], xy[:, 1]) <= _radius_limit(camera, 1.0))
    focal = np.array([camera.fx, camera.fy])
    uv = camera.distort(xy) * focal + np.array([camera.cx, camera.cy])
    uv[~seen] = -1e6
    sampled = dmap.sample(uv, along, cap_px)
    # Chain rule: map slope (px/px) . lens (px per normalised unit) . perspective division
    # (per m) gives the slope against the point; a rotation d moves a point p by
    # -[p]x J d, so its row is (p x g) J.
    g = sampled[:, 1:] * focal
    lens = camera._distort_jacobian(xy)
    gx = g[:, 0] * lens[:, 0, 0] + g[:, 1] * lens[:, 1, 0]
    gy = g[:, 0] * lens[:, 0, 1] + g[:, 1] * lens[:, 1, 1]
    grad = np.stack([gx / z, gy / z, -(gx * xy[:, 0] + gy * xy[:, 1]) / z], axis=1)
    grad[~seen] = 0.0
    jac = np.empty((len(moved), 6))
    p = turned
    cross = np.stack(
        [
            p[:, 1] * grad[:, 2] - p[:, 2] * grad[:, 1],
            p[:, 2] * grad[:, 0] - p[:, 0] * grad[:, 2],
            p[:, 0] * grad[:, 1] - p[:, 1] * grad[:, 0],
        ],
        axis=1,
    )
    jac[:, :3] = cross @ _left_jacobian(x[:3])
    jac[:, 3:] = grad
    return sampled[:, 0], jac


def _levenberg_marquardt(
    evaluate: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]], scale: float,
    iterations: int,
) -> np.ndarray:  # fmt: skip
    """Give the update (6,) that minimises the soft-L1 cost of ``evaluate``'s residuals.

    ``evaluate(x)`` gives the residuals (N,) and their Jacobian (N, 6); ``scale`` is where
    the loss turns from quadratic to linear (px). Each iteration reweights the normal
    equations by the loss (iteratively reweighted least squares) and damps them on their
    diagonal, so the units of rotation and translation need no scaling. scipy's
    least_squares does the same at several times the overhead per step, for the few
    hundred points here.
    """

    def cost(r: np.ndarray) -> float:
        return float(np.sum(np.sqrt(1.0 + (r / scale) ** 2) - 1.0))

    x = np.zeros(6)
    r, jac = evaluate(x)
    current = cost(r)
    damping = 1e-3
    for _ in range(iterations):
        weight = 1.0 / np.sqrt(1.0 + (r / scale) ** 2)
        normal = jac.T @ (weight[:, None] * jac)
        gradient = jac.T @ (weight * r)
        diagonal = np.diag(normal) + 1e-12
        step = -np.linalg.solve(normal + damping * np.diag(diagonal), gradient)
        r_new, jac_new = evaluate(x + step)
        new = cost(r_new)
        if new < current:
            x, r, jac = x + step, r_new, jac_new
            converged = current - new < 1e-6 * current
            current = new
            damping = max(damping / 3.0, 1e-7)
            if converged:
                break
        else:
            damping *= 4.0
            if damping > 1e6:
                break
    return x


def _refine(
    camera: Camera, pose: Rigid3, model: _Model, dmap: _DistanceMap, cap_px: float,
    iterations: int = 30,
) -> tuple[Rigid3, float]:  # fmt: skip
    """Give ``pose`` moved to bring the model onto the maps' features, with
    :func:`_score`'s cost; the update's Jacobian is analytic (the map's slope chained
    with the projection's)."""
    # Only the points inside the picture at the start are fitted. Points that enter it
    # later would pay less than the cap on any clutter, and the fit would shrink the
    # model (raise the camera) to gather them; points far out of view cost time only.
    inside = _inside(_project(camera, pose, model.points_m), *dmap.size)
    fitted = model.take(inside) if inside.sum() >= 20 else model
    points_cam = pose.apply(fitted.points_m)
    x = _levenberg_marquardt(
        lambda x: _residual_jacobian(camera, points_cam, fitted.along, dmap, cap_px, x),
        cap_px / 6.0, iterations,
    )  # fmt: skip
    out = Rigid3.from_rotvec(x[:3], x[3:]) * pose
    return out, _score(camera, out, model, dmap, cap_px)


def _score(camera: Camera, pose: Rigid3, model: _Model, dmap: _DistanceMap, cap_px: float) -> float:
    """Give the mean capped distance (px) of the model points inside the picture, the
    along-axis and the other points weighed alike.

    Points outside are not scored, as in the translation search, so poses that show
    different parts of a long collector compare fairly.
    """
    uv = _project(camera, pose, model.points_m)
    inside = _inside(uv, *dmap.size)
    if inside.sum() < 20:
        return float("inf")
    along = model.along[inside]
    dist = dmap.sample(uv[inside], along, cap_px)[:, 0]
    # Each kind of edge counts half: clutter along the axis holds the along-axis points
    # of any pose on the mirror, and they outnumber the others.
    means = [float(np.mean(dist[mine])) for mine in (along, ~along) if mine.any()]
    return float(np.mean(means))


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
    camera: Camera, pose: Rigid3, model: _Model, dist: np.ndarray, cap: float,
    min_inside: float = 0.3, max_shift: float = 0.5,
) -> tuple[list[Rigid3], float]:  # fmt: skip
    """Give ``pose`` turned, and moved, so that its edge model best matches the maps
    ``dist`` (2, h, w; along-axis features, others) in image translation, with the
    match's cost.

    The best image shift is read two ways: the camera turned (a gimbal error) and the
    camera moved parallel to the image at the model's median depth (a GNSS error);
    ``[pose]`` alone when nothing matches.

    Every shift is scored at once (OpenCV's DFT correlation, several times faster than
    scipy's); the cost is the mean capped distance over the model points.
    """
    uv = _project(camera, pose, model.points_m, reach=1.4)
    h, w = dist.shape[1:]
    ok = (uv[:, 0] > -w / 2) & (uv[:, 0] < 1.5 * w) & (uv[:, 1] > -h / 2) & (uv[:, 1] < 1.5 * h)
    if ok.sum() < 10:
        return [pose], float(cap)
    pts = np.round(uv[ok]).astype(int)
    origin = pts.min(axis=0)
    pts -= origin
    size = pts.max(axis=0) + 1
    # One impulse picture per map: along-axis points against along-axis features.
    impulses = np.zeros((2, size[1], size[0]), np.float32)
    np.add.at(impulses, (np.where(model.along[ok], 0, 1), pts[:, 1], pts[:, 0]), 1.0)
    # Cost of shift d = sum over points of dist[p + d], for shifts up to max_shift of the
    # picture (the prior is good to a third of it): the correlation runs on the model's
    # box grown by that much, filled with the cap outside the picture.
    mx, my = int(max_shift * w), int(max_shift * h)
    x0, y0 = int(origin[0]) - mx, int(origin[1]) - my
    big_w, big_h = int(size[0]) + 2 * mx, int(size[1]) + 2 * my
    window = np.full((2, big_h, big_w), cap, np.float32)
    xa, xb = max(x0, 0), min(x0 + big_w, w)
    ya, yb = max(y0, 0), min(y0 + big_h, h)
    if xb > xa and yb > ya:
        window[:, ya - y0 : yb - y0, xa - x0 : xb - x0] = dist[:, ya:yb, xa:xb]
    total = sum(cv2.matchTemplate(window[k], impulses[k], cv2.TM_CCORR) for k in range(2))
    impulse = impulses.sum(axis=0)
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
    depth = float(np.median(pose.apply(model.points_m[ok])[:, 2]))
    moved = Rigid3(np.eye(3), np.array([du / camera.fx, dv / camera.fy, 0.0]) * depth) * pose
    return [turned, moved], float(mean[iy, ix])


def _starts(prior: Rigid3, model: _Model, config: CoarseConfig) -> list[Rigid3]:
    """Give the prior turned about the optical axis and moved along it (the FFT search
    covers image translation only; heading and height errors change the picture's scale
    and rotation), nearest the prior first."""
    depth = float(np.median(prior.apply(model.points_m)[:, 2]))
    reach = config.depth_sigmas * config.prior_sigma_m
    # Scales of the picture from the camera moved back by ``reach`` to moved in by it (at
    # most to twice or half the depth), in even steps of log scale.
    lo = np.log(depth / min(depth + reach, 2.0 * depth)) / np.log(config.scale_step)
    hi = np.log(depth / max(depth - reach, 0.5 * depth)) / np.log(config.scale_step)
    steps = sorted(range(round(lo), round(hi) + 1), key=abs)
    out = []
    for k in steps:
        move = Rigid3(np.eye(3), np.array([0.0, 0.0, depth * (config.scale_step**-k - 1.0)]))
        for roll in sorted(config.roll_deg, key=abs):
            turn = Rigid3.from_rotvec(np.array([0.0, 0.0, np.radians(roll)]), np.zeros(3))
            out.append(move * turn * prior)
    return out


def _apart_px(camera: Camera, a: Rigid3, b: Rigid3, model: _Model) -> float:
    """Give the median distance (px) between the model points drawn from ``a`` and ``b``,
    over those ``a`` puts in the picture (infinite when there are none)."""
    uv_a = _project(camera, a, model.points_m)
    uv_b = _project(camera, b, model.points_m)
    shown = _inside(uv_a, camera.width, camera.height)
    if not shown.any():
        return float("inf")
    return float(np.median(np.linalg.norm(uv_a[shown] - uv_b[shown], axis=1)))


def _prior_cost(pose: Rigid3, prior: Rigid3, config: CoarseConfig) -> float:
    """Give what ``pose`` pays (px) for its camera centre's distance from the prior's."""
    off = np.linalg.norm(pose.centre() - prior.centre()) / config.prior_sigma_m
    return config.prior_weight_px * float(off) ** 2


@dataclass
class _Search:
    """The pictures, models and cameras of one coarse search, and its refined poses."""

    prior: Rigid3
    config: CoarseConfig
    model: _Model
    quick_model: _Model
    cam_r: Camera  # of the reduced image
    dmap: _DistanceMap  # ... its maps
    cam_h: Camera  # of the translation search's picture
    half: _DistanceMap  # ... its maps
    scale: float  # its pixels per reduced pixel
    refined: list[tuple[Rigid3, Rigid3, float]]  # start, refined pose, cost (px)

    def quick(self, starts: list[Rigid3]) -> list[tuple[float, Rigid3]]:
        """Give every translation reading of ``starts`` refined quickly on the search's
        picture, with its cost (reduced px, with the prior's term)."""
        cap = self.config.wide_cap_px * self.scale
        out = []
        for start in starts:
            readings, _ = _shift_search(self.cam_h, start, self.model, self.half.maps, cap)
            for reading in readings:
                pose, cost = _refine(
                    self.cam_h, reading, self.quick_model, self.half, cap, self.config.quick_steps
                )
                out.append((cost / self.scale + _prior_cost(pose, self.prior, self.config), pose))
        return out

    def refine(self, start: Rigid3) -> tuple[Rigid3, float] | None:
        """Give ``start`` refined on the reduced image with its cost (px); None when a
        start already refined lies in the same basin."""
        if any(
            _apart_px(self.cam_r, start, seen, self.model) < self.config.same_px
            for seen, _, _ in self.refined
        ):
            return None
        pose, cost = _refine(self.cam_r, start, self.model, self.dmap, self.config.cap_px)
        self.refined.append((start, pose, cost))
        return pose, cost

    def share(self, pose: Rigid3) -> float:
        """Give the share of the model points in the picture that lie on their features."""
        uv = _project(self.cam_r, pose, self.model.points_m)
        inside = _inside(uv, *self.dmap.size)
        if not inside.any():
            return 0.0
        dist = self.dmap.sample(uv[inside], self.model.along[inside], self.config.cap_px)
        return float(np.mean(dist[:, 0] < self.config.on_edge_px))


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
    factor : float
        Reduced pixels per full-resolution pixel (detect.preprocess.GreyImage.factor).
    camera : Camera
        Of the full-resolution image.
    design : TroughDesign
        Whose facet edges are matched.
    prior : Rigid3
        ``cam_from_world`` from the drone.
    config : CoarseConfig

    Returns
    -------
    CoarsePose
        ``cam_from_world``, possibly a whole number of columns off along the trough, and
        its cost (mean capped distance of the model points in the picture, reduced px);
        ``pose`` None with a message when no start shows the model.
    """
    cam_r = camera.scaled(factor)
    # The trough axis's vanishing point from the prior: its few degrees off turn the
    # axis's direction in the picture by about as much, well inside the tolerance.
    vanishing = cam_r.matrix() @ prior.rotation[:, 1]
    dist = edge_distance_map(reduced, config.wide_cap_px, vanishing, config.along_tol_deg)
    # The translation search, and a quick refinement of each of its readings, run on a
    # picture about 250 px long (at most half the reduced one): several times cheaper, and
    # the wide cap gives it a basin a rotated or rescaled model still falls into.
    sf = min(0.5, config.search_px / max(reduced.shape))
    half = np.stack([cv2.resize(d, None, fx=sf, fy=sf, interpolation=cv2.INTER_AREA) for d in dist])
    search = _Search(
        prior, config, _Model.of(design, config.points_per_edge),
        _Model.of(design, config.quick_points_per_edge), cam_r, _DistanceMap(dist),
        camera.scaled(factor * sf), _DistanceMap(half * sf), sf, [],
    )  # fmt: skip
    starts = _starts(prior, search.model, config)
    # The prior's own scale first (every turn): when its best fit lies on the image's
    # edges, the rest of the search is not needed (most views of a good prior).
    first = len(config.roll_deg)
    quick = sorted(search.quick(starts[:first]), key=lambda r: r[0])
    if quick:
        refined = search.refine(quick[0][1])
        if refined is not None and search.share(refined[0]) >= config.confident_share:
            return CoarsePose(refined[0], refined[1], "")
    quick = sorted(quick + search.quick(starts[first:]), key=lambda r: r[0])
    for _, start in quick[: config.refine_best]:
        search.refine(start)
    scored = [
        (cost + _prior_cost(pose, prior, config), pose, cost)
        for _, pose, cost in search.refined
        if np.isfinite(cost)
    ]
    if not scored:
        return CoarsePose(None, float("inf"), "no start for the coarse search")
    _, pose, cost = min(scored, key=lambda r: r[0])
    # The grid repeats along the trough: which column offset is right is decided later,
    # from sub-pixel corners (recon.column_check), not from this coarse edge match.
    return CoarsePose(pose, cost, "")
