"""Another collector row that the drone's prior cannot tell from the one found.

A solar field repeats its collector row every ten to twenty metres across, and a drone's
GNSS is good to metres. Where the picture shows two rows and the prior lies about midway
between them, the grid found may be the next row's: every id would be wrong, at high
confidence, and nothing in the image says so (the rows look alike). The column test
(recon.column_check) and the refusal of a camera far across the axis
(recon.detect_image._off_prior) do not see it: the camera lands a few metres from the
prior either way.

The test looks for the other row where it would have to stand. Every place across the
field that would put the camera about as near the prior (:func:`admitted`) is scored at
once by the share of a collector moved there whose along-axis lines the reduced
picture's along-axis features line, the row found's left out (recon.axis_lines). About
the best lined, the places are scored again by their edge model, and the best found
again as the coarse search finds its own, on its maps with the row found hidden
(recon.coarse_pose.without). Each row left is measured at full resolution as the row
found was (recon.detect_image). A row read there on enough of its corners, confirmed by
the column test, fitted with the row found as one pose and a copy of the collector moved
across and turned about its axis (:func:`two_rows`), with the spacing well determined,
makes the image ambiguous: it is refused. A flight does not settle it: its views' priors
err alike.

Rows are taken to stand side by side across the axis, with no offset along it (the
places have no move along y); a field whose rows are staggered along the axis is not
searched for them. The
scan costs some 20 ms a survey view; a row lined well enough to be looked at costs a
search and a measuring pass more, a second or so.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import least_squares

from recon.axis_lines import AxisLines, along_edges_m
from recon.camera import Camera
from recon.chamfer_fit import (
    _DistanceMap,
    _inside,
    _Model,
    _project,
    _project_cam,
)
from recon.coarse_pose import _Search, pose_from, without
from recon.column_check import across_axis_m
from recon.design import TroughDesign
from recon.transforms import Rigid3


@dataclass(frozen=True)
class OtherRowsConfig:
    """Settings of the test for another collector row."""

    enabled: bool = True
    # The prior decides between two rows when it makes the one found this many times as
    # likely as the other (a Gaussian of prior_sigma_m per axis, across the axis): ln 100.
    decisive_log_ratio: float = 4.6
    # The places another row may stand at, on a grid this far apart (reduced px at the
    # row found's depth), are scored by the share of the moved collector's along-axis
    # lines, over their length in the picture, that the picture's along-axis features
    # line (recon.axis_lines), the row found's features (its hull grown by grow_px) left
    # out, and its lines showing at least min_inside_share of the row found's length.
    # Rows' places score 1.0 on the survey views looked at, the clutter beside rows and
    # shadows 0.2 to 0.6, once 0.88.
    place_step_px: float = 10.0
    grow_px: int = 3
    min_line_share: float = 0.75  # ... a place lined this well may show a row
    refine_best: int = 2  # ... and so many rows (places an aperture apart) are looked at
    # Each row's places within an aperture are scored again by the moved model's
    # along-axis points' distance to the features (the lines alone line up as well a
    # facet row off), on a grid this far apart; its best starts_per_row are found again
    # as the coarse search finds its own, the row found hidden (rows track alike to a
    # degree or so), and the pose kept if enough of its along-axis points lie in the
    # picture (min_inside, and min_inside_share of the row found's) and this share of
    # them on features.
    chamfer_step_px: float = 20.0
    starts_per_row: int = 3
    min_inside: int = 8
    min_inside_share: float = 0.3
    min_along_share: float = 0.4
    # Places on each grid at most (the step widens to keep within: a pose close to the
    # design would ask for millions).
    max_places: int = 10_000
    max_chamfer_places: int = 2_000
    # A row read there (recon.detect_image: on the share of its corners the acceptance
    # asks, confirmed by the column test) counts if its corners and the row found's fit
    # one pose and a moved copy of the collector to this median residual (px; rows read
    # right: 0.14 px on a clear picture to 1.3 px on a survey view 20 m up through blur
    # and JPEG; read a labelling off: 8 px), and the picture gives the rows' spacing to
    # this standard error (m; that survey view's 0.02 m; a row cut by the border, one
    # facet of it, leaves it about twice as loose as a whole row on the test views). The
    # prior's errors are metres.
    max_fit_px: float = 2.5
    max_spacing_sigma_m: float = 1.0

    def __post_init__(self) -> None:
        positive = (
            self.decisive_log_ratio, self.place_step_px, self.chamfer_step_px,
            self.max_fit_px, self.max_spacing_sigma_m,
        )  # fmt: skip
        counts = (
            self.refine_best, self.starts_per_row, self.min_inside, self.max_places,
            self.max_chamfer_places,
        )  # fmt: skip
        if (
            not min(positive) > 0
            or min(counts) < 1
            or self.grow_px < 0
            or self.min_line_share < 0
            or not (0 <= self.min_inside_share <= 1 and 0 <= self.min_along_share <= 1)
        ):
            raise ValueError(
                "other_rows: decisive_log_ratio, place_step_px, chamfer_step_px, max_fit_px,"
                " max_spacing_sigma_m > 0; refine_best, starts_per_row, min_inside, max_places,"
                " max_chamfer_places >= 1; grow_px, min_line_share >= 0;"
                " min_inside_share, min_along_share in [0, 1]"
            )


def _across(vector: np.ndarray) -> np.ndarray:
    """Give the length across the trough's axis (in the plane normal to y) of each of
    ``vector`` (..., 3)."""
    return np.hypot(vector[..., 0], vector[..., 2])


def message(
    spacing_m: float, found_share: float, other_share: float, found_off_m: float,
    other_off_m: float, prior_sigma_m: float,
) -> str:  # fmt: skip
    """Give why an image showing another row the prior does not rule out is refused (the
    other row may be the likelier: it is not read instead)."""
    return (
        f"another collector row {spacing_m:.1f} m across is read too ({other_share:.0%} of its"
        f" corners found, the row found {found_share:.0%}) and the prior does not favour the row"
        f" found (camera {found_off_m:.1f} m and {other_off_m:.1f} m across the axis from the"
        f" drone's, prior sigma {prior_sigma_m:.1f} m)"
    )


def _turn_about_y(angle: float) -> np.ndarray:
    """Give the rotation (3, 3) by ``angle`` (rad) about the trough's axis."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


@dataclass(frozen=True)
class TwoRows:
    """Two rows read in one picture, fitted together (:func:`two_rows`).

    Attributes
    ----------
    first, second : Rigid3
        ``cam_from_world`` under each row, as fitted together.
    spacing_m, spacing_sigma_m : float
        How far the second row stands from the first across the trough's axis (the second
        row's origin in the first's frame, in the plane normal to y), and its standard
        error (infinite where the corners do not fix it).
    median_px : float
        The larger of the two rows' median residuals: their corners hold misreads that
        the fit, robust, leaves off.
    """

    first: Rigid3
    second: Rigid3
    spacing_m: float
    spacing_sigma_m: float
    median_px: float


def _central_jacobian(
    f: Callable[[np.ndarray], np.ndarray], x: np.ndarray, step: float = 1e-6
) -> np.ndarray:
    """Give the Jacobian (M, N) of ``f`` (N,) -> (M,) at ``x`` by central differences."""
    return np.stack([(f(x + e) - f(x - e)) / (2 * step) for e in np.eye(len(x)) * step], axis=1)


def two_rows(
    camera: Camera,
    first: tuple[Rigid3, np.ndarray, np.ndarray],
    second: tuple[Rigid3, np.ndarray, np.ndarray],
    inlier_px: float = 2.0,
    min_inliers: int = 3,
) -> TwoRows:
    """Give two rows read in one picture, fitted as one pose and a copy of the collector
    moved and turned about its axis.

    Rows stand parallel, tracking alike to a degree or so: the two readings differ by a
    move and a turn about the axis. Fitted together, the row that shows more corners
    holds the rotation of one at the picture's edge, read alone with its depth and tilt
    traded. What the picture says of the move is in its standard error: a few corners of
    a row cut by the border leave it metres loose (Gauss-Newton's covariance over the
    corners within ``inlier_px`` of the fit, at least ``min_inliers`` a row, their noise
    from the median residual).

    Parameters
    ----------
    camera : Camera
    first, second : (Rigid3, (N, 3) ndarray, (N, 2) ndarray)
        Each row's ``cam_from_world`` as read, its corners' design points (trough frame)
        and measured pixels.
    inlier_px : float
    min_inliers : int
    """
    pose_a, pts_a, uv_a = first
    pose_b, pts_b, uv_b = second

    def poses(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        r = Rigid3.from_rotvec(x[:3], np.zeros(3)).rotation @ pose_a.rotation
        return r, x[3:6], r @ _turn_about_y(x[6]), x[7:]

    def residual(x: np.ndarray) -> np.ndarray:
        ra, ta, rb, tb = poses(x)
        return np.concatenate([
            (camera.project(pts_a @ ra.T + ta) - uv_a).ravel(),
            (camera.project(pts_b @ rb.T + tb) - uv_b).ravel(),
        ])  # fmt: skip

    def spacing(x: np.ndarray) -> float:
        # The second row's origin, in the camera at tb, in the first row's frame.
        ra, ta, _, tb = poses(x)
        return float(_across(ra.T @ (tb - ta)))

    # The second row's translation under the first's rotation, from where it was read.
    t_b = pose_a.rotation @ pose_b.rotation.T @ pose_b.translation
    x0 = np.concatenate([np.zeros(3), pose_a.translation, [0.0], t_b])
    # Plain least squares first (it converges from starts tens of pixels off, where the
    # robust loss crawls), then robust from there: misread corners weigh less.
    start = least_squares(residual, x0, x_scale="jac").x
    fit = least_squares(residual, start, loss="huber", f_scale=1.0, x_scale="jac")
    residual_px = np.hypot(*fit.fun.reshape(-1, 2).T)
    rows = (residual_px[: len(uv_a)], residual_px[len(uv_a) :])
    median_px = max(float(np.median(r)) for r in rows)
    ra, ta, rb, tb = poses(fit.x)
    fitted = (Rigid3(ra, ta), Rigid3(rb, tb))
    inliers = residual_px < inlier_px
    # The plain Jacobian (scipy's is weighed by the robust loss: nought beyond f_scale).
    jac = _central_jacobian(residual, fit.x)[np.repeat(inliers, 2)]
    if min(int(np.sum(r < inlier_px)) for r in rows) < min_inliers or (
        np.linalg.matrix_rank(jac) < len(fit.x)
    ):
        return TwoRows(*fitted, spacing(fit.x), float("inf"), median_px)
    # The noise per coordinate from the median residual (a 2-D Rayleigh's median is 1.18
    # sigma).
    noise_px = float(np.median(residual_px)) / 1.1774
    slope = _central_jacobian(lambda x: np.array([spacing(x)]), fit.x)[0]
    cov = np.linalg.inv(jac.T @ jac) * noise_px**2
    sigma = float(np.sqrt(max(slope @ cov @ slope, 0.0)))
    return TwoRows(*fitted, spacing(fit.x), sigma, median_px)


def admitted(
    other_off_m: float, found_off_m: float, prior_sigma_m: float, max_sigmas: float,
    config: OtherRowsConfig,
) -> bool:  # fmt: skip
    """Tell whether a camera ``other_off_m`` across the axis from the prior's could be the
    drone's as well as one ``found_off_m`` from it: within ``max_sigmas`` prior sigmas,
    and not ``decisive_log_ratio`` less likely."""
    if other_off_m > max_sigmas * prior_sigma_m:
        return False
    return (other_off_m**2 - found_off_m**2) / (2.0 * prior_sigma_m**2) < config.decisive_log_ratio


def _footprint(
    camera: Camera, pose: Rigid3, model: _Model, shape: tuple[int, int], grow_px: int
) -> np.ndarray:
    """Give the pixels (h, w) bool of a picture of ``shape`` that the collector covers
    under ``pose``: the convex hull of its edge model, grown by ``grow_px``."""
    uv = _project(camera, pose, model.points_m, reach=1.4)
    shown = uv[:, 0] > -1e5
    mask = np.zeros(shape, np.uint8)
    if shown.sum() >= 3:
        limit = 4 * max(shape)  # clear of int32's range whatever the projection gives
        pts = np.clip(np.round(uv[shown]), -limit, limit).astype(np.int32)
        cv2.fillConvexPoly(mask, cv2.convexHull(pts), 1)
    if grow_px > 0:
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * grow_px + 1, 2 * grow_px + 1))
        mask = cv2.dilate(mask, kernel)
    return mask.astype(bool)


def places_to_measure(
    search: _Search | None,
    design: TroughDesign,
    found: Rigid3,
    prior: Rigid3,
    prior_sigma_m: float,
    max_sigmas: float,
    config: OtherRowsConfig = OtherRowsConfig(),
) -> list[Rigid3]:
    """Give the poses (``cam_from_world``) that put the design on another collector the
    picture may show, where another row would put the camera about as near the prior as
    the one found; the best matched first, at most ``refine_best``.

    Every place across the field the prior admits (:func:`_places`) is scored by the share
    of the moved collector's along-axis lines, over their length in the reduced picture,
    that its along-axis features line, the row found's left out (recon.axis_lines). About
    each of the best lined (one place per row, up to ``refine_best`` rows), the places are
    scored again by the moved edge model's distance to the features, and the best few
    found again as the coarse search finds its own, on its maps with the row found hidden
    (recon.coarse_pose.without). A row is kept where the camera is still
    :func:`admitted` and the model's along-axis edges lie on the picture's.

    Parameters
    ----------
    search : coarse_pose's ``CoarsePose.search``
        The pictures and maps the coarse search matched against (None: no test).
    design : TroughDesign
    found : Rigid3
        ``cam_from_world`` of the grid found.
    prior : Rigid3
        The drone's.
    prior_sigma_m : float
        What the prior's position is good to, per axis.
    max_sigmas : float
        A camera farther than this many ``prior_sigma_m`` across the axis from the prior's
        is not the drone's (recon.column_check's ``max_prior_sigmas``).
    config : OtherRowsConfig

    Returns
    -------
    list of Rigid3
        Each to be measured at full resolution, as the row found was (recon.detect_image):
        only that tells a collector from the clutter a chamfer match can fall on.
    """
    if not config.enabled or search is None:
        return []
    coarse = search.config
    cam_r, maps = search.cam_r, search.dmap.maps
    depth = float(np.median(found.apply(search.model.points_m)[:, 2]))
    if not depth > 0:
        return []
    px_m = depth / cam_r.fx  # metres per reduced pixel at the row found
    step_m = _step_m(config.place_step_px * px_m, 2 * max_sigmas * prior_sigma_m, config.max_places)
    moves = _places(found, prior, design, prior_sigma_m, max_sigmas, step_m, config)
    if not len(moves):
        return []
    covered = _footprint(cam_r, found, search.model, maps.shape[1:], config.grow_px)
    row, col = np.nonzero((maps[0] == 0) & ~covered)
    lines = AxisLines.of(cam_r, found, np.stack([col, row], axis=1).astype(float))
    edges, y_m = along_edges_m(design)
    # Boxes as wide as the places' step in the picture (a step widened to keep within
    # max_places, too), so that a row between two places lines one of them.
    half_width = 0.5 * step_m / px_m + 1.0
    found_length = float(lines.support(edges, y_m, np.zeros((1, 3)), half_width)[0].sum())
    length, features = lines.support(edges, y_m, moves, half_width)
    shown = length.sum(axis=1)
    # Each line lined at most over its own length: a few thick clutter lines cannot make
    # up for the lines a row shows and the picture does not.
    lined = np.minimum(features, length).sum(axis=1) / np.maximum(shown, 1.0)
    lined[shown < max(1.0, config.min_inside_share * found_length)] = 0.0
    hidden: _Search | None = None
    model = search.model
    along = search.quick_model.take(search.quick_model.along)
    found_inside = _inside(_project(cam_r, found, model.points_m[model.along]), *search.dmap.size)
    min_inside = max(config.min_inside, int(np.ceil(config.min_inside_share * found_inside.sum())))
    out: list[tuple[float, Rigid3]] = []
    taken: list[np.ndarray] = []
    order = np.argsort(-lined)
    for i in order:
        if len(taken) >= config.refine_best or lined[i] < config.min_line_share:
            break
        # Places within an aperture of a better one are its row (rows stand an aperture
        # apart at least).
        if any(np.linalg.norm(moves[i] - w) < design.aperture_m for w in taken):
            continue
        taken.append(moves[i])
        if hidden is None:
            hidden = without(search, covered)
        # The row's places scored by the moved model's along-axis points (the lines alone
        # line up as well a facet row off); the best few found again as the coarse search
        # finds its own, the row found hidden (rows track alike to a degree or so).
        step = _step_m(
            config.chamfer_step_px * px_m, 2 * design.aperture_m, config.max_chamfer_places
        )
        grid = _places(
            found,
            prior,
            design,
            prior_sigma_m,
            max_sigmas,
            step,
            config,
            (moves[i], design.aperture_m),
        )
        cost = _mean_distance(
            cam_r, found, grid, along, hidden.dmap, coarse.cap_px, config.min_inside
        )
        best = [j for j in np.argsort(cost)[: config.starts_per_row] if np.isfinite(cost[j])]
        again = pose_from(hidden, [_moved(found, grid[j]) for j in best])
        pose = again.pose
        if pose is None or across_axis_m(found, pose) < design.aperture_m:
            continue  # none, or onto the row found
        if any(across_axis_m(pose, seen) < design.aperture_m for _, seen in out):
            continue  # a row already kept
        if not admitted(
            across_axis_m(pose, prior),
            across_axis_m(found, prior),
            prior_sigma_m,
            max_sigmas,
            config,
        ):
            continue
        if _screen(
            cam_r, pose, model, hidden.dmap, coarse.cap_px, coarse.on_edge_px, min_inside, config
        ):
            out.append((again.cost, pose))
    return [pose for _, pose in sorted(out, key=lambda o: o[0])]


def _mean_distance(
    camera: Camera, found: Rigid3, moves_m: np.ndarray, model: _Model, maps: _DistanceMap,
    cap_px: float, min_inside: int,
) -> np.ndarray:  # fmt: skip
    """Give the mean capped distance (px) of ``model`` moved by each of ``moves_m`` (K, 3)
    and seen from ``found`` over its points in the picture (K,); infinite where fewer
    than ``min_inside`` are in it."""
    # One rotation for all: the moved points in the camera are the found ones plus the
    # rotated move.
    cam_pts = found.apply(model.points_m)[None] + (moves_m @ found.rotation.T)[:, None]
    k, n = cam_pts.shape[:2]
    uv = _project_cam(camera, cam_pts.reshape(-1, 3)).reshape(k, n, 2)
    inside = _inside(uv.reshape(-1, 2), *maps.size).reshape(k, n)
    dist = np.zeros((k, n))
    flags = np.broadcast_to(model.along, (k, n))
    dist[inside] = maps.sample(uv[inside], flags[inside], cap_px)[:, 0]
    count = inside.sum(axis=1)
    return np.where(count >= max(min_inside, 1), dist.sum(axis=1) / np.maximum(count, 1), np.inf)


def _moved(found: Rigid3, move_m: np.ndarray) -> Rigid3:
    """Give the pose that draws the design moved by ``move_m`` (3,) where ``found`` draws
    the design."""
    return Rigid3(found.rotation, found.translation + found.rotation @ move_m)


def _step_m(step_m: float, span_m: float, most: int) -> float:
    """Give ``step_m`` widened so that a square grid ``span_m`` wide holds at most
    ``most`` places."""
    return max(step_m, span_m / np.sqrt(most))


def _places(
    found: Rigid3, prior: Rigid3, design: TroughDesign, prior_sigma_m: float,
    max_sigmas: float, step_m: float, config: OtherRowsConfig,
    around: tuple[np.ndarray, float] | None = None,
) -> np.ndarray:  # fmt: skip
    """Give the moves (K, 3) of the collector across the field (trough frame), on a grid
    ``step_m`` apart, to every place where another row would put the camera about as near
    the prior as the row found does.

    The rows stand side by side (no move along the axis) and cannot overlap (a move of at
    least the aperture). A row moved by ``w`` puts the camera at ``found.centre() - w``
    from it, which must be :func:`admitted`. With ``around`` (a move (3,), a distance),
    only the places within that distance of that move.
    """
    found_m = found.centre() - prior.centre()
    d_found = float(_across(found_m))
    reach2 = min(
        (max_sigmas * prior_sigma_m) ** 2,
        d_found**2 + 2.0 * prior_sigma_m**2 * config.decisive_log_ratio,
    )
    centre, reach = (found_m, float(np.sqrt(reach2))) if around is None else around
    grid = np.arange(-reach, reach + step_m, step_m)
    dx, dz = np.meshgrid(grid + centre[0], grid + centre[2])
    moves = np.stack([dx.ravel(), np.zeros(dx.size), dz.ravel()], axis=1)
    other = found_m[None] - moves
    keep = (other[:, 0] ** 2 + other[:, 2] ** 2 < reach2) & (_across(moves) >= design.aperture_m)
    if around is not None:
        keep &= _across(moves - centre) < reach
    return moves[keep]


def _screen(
    camera: Camera, pose: Rigid3, model: _Model, maps: _DistanceMap, cap_px: float,
    on_edge_px: float, min_inside: int, config: OtherRowsConfig,
) -> bool:  # fmt: skip
    """Tell whether ``pose`` may show another collector: enough of its along-axis model
    points in the picture, and enough of those on features."""
    along = model.take(model.along)
    uv = _project(camera, pose, along.points_m)
    inside = _inside(uv, *maps.size)
    if inside.sum() < min_inside:
        return False
    dist = maps.sample(uv[inside], along.along[inside], cap_px)[:, 0]
    return bool(np.mean(dist < on_edge_px) >= config.min_along_share)
