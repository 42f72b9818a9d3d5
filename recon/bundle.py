"""Bundle adjustment: plain pass, robust pass, outlier rounds, covariance.

Parameters are, in order: each posed image's rotation vector and translation
(``cam_from_world``), the shared intrinsics being refined, and each point (world frame).
The seven-dimensional gauge (translation, rotation, scale of the whole block) is held by
seven linear constraints on the points: their centroid, orientation and spread stay where
the starting points put them. Fit the trough frame afterwards (:mod:`recon.frame_fit`).

Two solvers: ``schur_lm`` (default; :mod:`recon.schur_lm`, Levenberg-Marquardt on the
normal equations with the points eliminated, time about linear in the observations) and
``scipy`` (``least_squares`` with lsmr; kept as the independent check).
"""

from __future__ import annotations

import contextlib
import logging
import time
from dataclasses import dataclass, replace
from typing import ClassVar

import numpy as np
from scipy.optimize import least_squares

from detect.settings import FromTable
from recon import schur_lm
from recon.bundle_problem import (
    INTRINSIC_NAMES,
    Problem,
    build_problem,
    point_covariances,
)
from recon.camera import Camera
from recon.reconstruction import sigma_mm
from recon.tracks import Tracks
from recon.transforms import Rigid3, stack_poses

log = logging.getLogger(__name__)

SOLVERS = ("schur_lm", "scipy")
MAX_LEVERAGE = 0.9  # above, an observation's leave-one-out residual is 10x amplified noise


# The covariances scale with the a-posteriori variance factor, floored here (px^2 per unit
# weight): noise-free pixels (a synthetic test, truth put in) give a factor near 0, and
# covariances of 1e-20 m^2 weighted the analysis's fits by 1e24 (its torsion fit failed
# as singular). No detector reads corners to better than a few hundredths of a pixel.
VARIANCE_FLOOR_PX2 = 0.02**2


def _blas_threads(config: BundleConfig):
    """Give the BLAS-thread context of a solve: one thread for schur_lm (see there why)."""
    if config.solver == "schur_lm":
        return schur_lm.single_threaded_blas()
    return contextlib.nullcontext()


@dataclass(frozen=True)
class BundleConfig(FromTable):
    """Options of :func:`bundle_adjust`."""

    TABLE: ClassVar[str] = "bundle config"

    solver: str = "schur_lm"  # "schur_lm" (own LM, Schur complement) or "scipy" (lsmr)
    refine_intrinsics: tuple[str, ...] = ()  # any of f, cx, cy, k1, k2 (shared camera)
    # loss of the robust pass (scipy's names), on each observation's residual norm
    # (schur_lm) or on each coordinate (scipy); "linear" skips the pass
    robust_loss: str = "huber"
    # schur_lm only: skip the plain pass before the robust one. Gross outliers drag a
    # plain pass: from perturbed poses, 3 ET-150 modules with 5 % wrong ids took 2.2 s,
    # kept 1 wrong id and lost 559 good observations with it, 0.11 s and none without;
    # through reconstruct_block (gated triangulation first) and on the real ArUco scene
    # both give the same result. lsmr (scipy) stalls without the plain pass: kept there.
    robust_first: bool = True
    # residual size where the robust loss bends, pixels at unit weight (a corner of sigma
    # 0.13 px, recon.tracks; one of 0.23 px weighs 1/3, its raw pixels bend at 3.5)
    f_scale_px: float = 2.0
    outlier_min_px: float = 1.5  # never reject an observation closer than this
    outlier_sigmas: float = 4.5  # reject beyond this many robust sigmas of the residuals
    outlier_rounds: int = 3  # reject-and-readjust rounds
    max_nfev: int = 200  # function evaluations (LM: steps) per pass
    ftol: float = 1e-6  # relative cost change that ends a pass (lsmr steps: tighter stalls)
    min_angle_deg: float = 1.0  # a point whose rays all meet closer than this is unusable
    covariance: bool = True  # compute per-point covariance
    # skip the covariance above this many densely inverted unknowns: all parameters for
    # scipy, the reduced camera system (6 per image + intrinsics + 7) for schur_lm
    covariance_max_params: int = 7000

    def __post_init__(self) -> None:
        bad = sorted(set(self.refine_intrinsics) - set(INTRINSIC_NAMES))
        if bad:
            raise ValueError(f"refine_intrinsics: unknown {bad}; choose from {INTRINSIC_NAMES}")
        if self.solver not in SOLVERS:
            raise ValueError(f"solver: unknown {self.solver!r}; choose from {SOLVERS}")
        if self.robust_loss not in schur_lm.LOSSES:
            raise ValueError(
                f"robust_loss: unknown {self.robust_loss!r}; choose from {schur_lm.LOSSES}"
            )


@dataclass(frozen=True)
class BundleResult:
    """Outcome of :func:`bundle_adjust`; on failure only ``success`` and ``message`` count.

    Attributes
    ----------
    success : bool
    message : str
        Why it failed, or a one-line summary.
    camera : Camera
        With refined intrinsics, if any were refined.
    cams_from_world : list of Rigid3 or None
        One per image; None for images not adjusted.
    points_world : (P, 3) ndarray
        NaN for points not adjusted.
    point_valid : (P,) bool ndarray
    inlier : (N,) bool ndarray
        Observations used in the final adjustment.
    residuals_px : (N, 2) ndarray
        Reprojection residual (predicted - observed) of every observation whose image
        and point were adjusted; NaN otherwise.
    reprojection_rms_px : float
        Over inliers, unweighted.
    cost : float
        ``0.5 * sum(weight * |residual|^2)`` over inliers, pixels^2.
    point_covariance_m2 : (P, 3, 3) ndarray or None
        Per-point covariance (m^2) in the gauge of the points' centroid, orientation and
        scale; scaled by the a-posteriori variance factor (at least VARIANCE_FLOOR_PX2).
        NaN for points not adjusted.
    variance_factor : float
        ``sum(weight * r^2) / (observations - parameters + gauge)``: about 1 px^2 per
        unit weight for unit-variance noise.
    nfev : int
    time_s : float
    """

    success: bool
    message: str
    camera: Camera | None = None
    cams_from_world: list[Rigid3 | None] | None = None
    points_world: np.ndarray | None = None
    point_valid: np.ndarray | None = None
    inlier: np.ndarray | None = None
    residuals_px: np.ndarray | None = None
    reprojection_rms_px: float = float("nan")
    cost: float = float("nan")
    point_covariance_m2: np.ndarray | None = None
    variance_factor: float = float("nan")
    nfev: int = 0
    time_s: float = 0.0

    def sigma_mm(self) -> np.ndarray:
        """Give each point's 3D standard deviation sqrt(trace(cov)) in mm, shape (P,)."""
        if self.point_covariance_m2 is None:
            return np.full(0 if self.points_world is None else len(self.points_world), np.nan)
        return sigma_mm(self.point_covariance_m2)


def _failure(message: str) -> BundleResult:
    log.warning("bundle adjustment not run: %s", message)
    return BundleResult(False, message)


def check_geometry(
    tracks: Tracks,
    cams_from_world: list[Rigid3 | None],
    points_world: np.ndarray,
    min_angle_deg: float,
) -> tuple[str, np.ndarray]:
    """Give the reason the block cannot be adjusted ('' if it can) and the usable observations.

    Usable: the image is posed, the point is finite and seen by two or more posed images
    whose rays meet at ``min_angle_deg`` or more.
    """
    posed = np.array([p is not None for p in cams_from_world], bool)
    obs = posed[tracks.image_index] & np.all(np.isfinite(points_world), 1)[tracks.point_index]
    images_seen = np.unique(tracks.image_index[obs])
    if len(images_seen) < 2:
        return f"one view: {len(images_seen)} posed image(s) observe a point", obs
    views = np.bincount(tracks.point_index[obs], minlength=tracks.n_points)
    obs &= views[tracks.point_index] >= 2
    if not np.any(obs):
        return "no overlap: no point is seen by two posed images", obs
    _, _, centres = stack_poses(cams_from_world)
    rays = points_world[tracks.point_index[obs]] - centres[tracks.image_index[obs]]
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    # The largest angle between a point's rays is at least the angle of each ray to the
    # mean ray; compare the spread of directions per point.
    idx = tracks.point_index[obs]
    mean = np.zeros((tracks.n_points, 3))
    np.add.at(mean, idx, rays)
    mean /= np.maximum(np.linalg.norm(mean, axis=1, keepdims=True), 1e-300)
    off = np.degrees(np.arccos(np.clip(np.sum(rays * mean[idx], 1), -1.0, 1.0)))
    spread = np.zeros(tracks.n_points)
    np.maximum.at(spread, idx, off)
    good = spread >= 0.5 * min_angle_deg
    obs &= good[tracks.point_index]
    if good.sum() < 3:
        return (
            "collinear cameras or zero baseline: the rays of every point are nearly parallel "
            f"(largest spread {2 * spread.max():.2g} deg, need {min_angle_deg} deg)",
            obs,
        )
    return "", obs


def bundle_adjust(
    camera: Camera,
    tracks: Tracks,
    cams_from_world: list[Rigid3 | None],
    points_world: np.ndarray,
    config: BundleConfig | None = None,
    observation_mask: np.ndarray | None = None,
) -> BundleResult:
    """Give the poses and points minimising weighted reprojection error.

    Runs a plain least-squares pass (unless ``robust_first``), a robust pass
    (``robust_loss``, ``f_scale_px``), then rounds of rejecting observations beyond
    ``max(outlier_min_px, outlier_sigmas * sigma)`` (sigma from the robust solution,
    set once; rejected observations that fit again are re-admitted) and re-adjusting
    with the plain loss, so the final solution is least squares over the inliers.

    Parameters
    ----------
    camera : Camera
        Starting intrinsics (fixed unless ``config.refine_intrinsics``).
    tracks : Tracks
    cams_from_world : list of Rigid3 or None
        Starting pose per image of ``tracks``; None leaves an image out.
    points_world : (P, 3) ndarray
        Starting point per track point; NaN leaves a point out.
    config : BundleConfig, optional
    observation_mask : (N,) bool ndarray, optional
        Observations to use (e.g. the triangulation's inliers); default all.

    Returns
    -------
    BundleResult
        ``success=False`` with a reason for degenerate input (one view, no overlap,
        collinear cameras) or a failed solve; never raises for those.
    """
    config = config or BundleConfig()
    # schur_lm's dense products are a few hundred wide: one BLAS thread is quicker, and
    # far quicker when the other core is busy (see schur_lm.single_threaded_blas)
    threads = _blas_threads(config)
    with threads:
        return _adjust(camera, tracks, cams_from_world, points_world, config, observation_mask)


def _adjust(
    camera: Camera,
    tracks: Tracks,
    cams_from_world: list[Rigid3 | None],
    points_world: np.ndarray,
    config: BundleConfig,
    observation_mask: np.ndarray | None,
) -> BundleResult:
    """Give :func:`bundle_adjust`'s result (the passes and outlier rounds)."""
    start = time.perf_counter()
    full = tracks
    points_world = np.asarray(points_world, float).reshape(tracks.n_points, 3)
    if len(cams_from_world) != tracks.n_images:
        raise ValueError(f"{len(cams_from_world)} poses for {tracks.n_images} images")
    if observation_mask is not None:
        tracks = tracks.subset(np.asarray(observation_mask, bool))
    reason, use = check_geometry(tracks, cams_from_world, points_world, config.min_angle_deg)
    if reason:
        return _failure(reason)
    problem = build_problem(camera, tracks, cams_from_world, points_world, use, config)
    layout = _layout(problem, config)
    x = problem.x0.copy()
    nfev = 0
    if config.robust_loss == "linear":
        losses = ["linear"]
    elif config.robust_first and config.solver == "schur_lm":
        losses = [config.robust_loss]
    else:
        losses = ["linear", config.robust_loss]
    try:
        for loss in losses:
            x, n = _solve(problem, layout, x, loss, config)
            nfev += n
        problem, layout, x, n = _reject_outliers(problem, layout, x, tracks, use, config)
        nfev += n
    except (ValueError, np.linalg.LinAlgError) as exc:
        return _failure(f"{config.solver} solve failed: {exc}")
    if problem is None:
        return _failure("no overlap left after rejecting outliers")
    result = _result(problem, layout, x, tracks, nfev, start, config)
    if observation_mask is None:
        return result
    return _expand(result, full, np.asarray(observation_mask, bool))


def _reject_outliers(
    problem: Problem,
    layout: schur_lm.SchurLayout | None,
    x: np.ndarray,
    tracks: Tracks,
    candidates: np.ndarray,
    config: BundleConfig,
) -> tuple[Problem | None, schur_lm.SchurLayout | None, np.ndarray, int]:
    """Give the problem, layout and solution over the inliers, and the evaluations spent.

    The limit ``max(outlier_min_px, outlier_sigmas * sigma)`` is set once, from the
    residuals of every candidate observation at the robust solution, and each round
    re-classifies every candidate, re-admitting those that fit after re-adjustment:
    the rounds end at an inlier set that is self-consistent (all inside the limit, all
    others outside) rather than at the order rejections happened in. A scale re-estimated
    each round shrinks as the tail goes and rejects ever more good observations near the
    limit: on the real ArUco scene the final set then moved by tens of observations with
    the robust loss or the pass order, and the corners by up to 0.25 mm RMS.
    ``problem`` is None when no observation seen twice is left.
    """
    if config.outlier_rounds == 0:
        return problem, layout, x, 0
    err = _candidate_errors(problem, x, tracks, candidates)
    sigma = np.median(err[candidates]) / 1.1774  # median of a 2D Gaussian's radius
    limit = max(config.outlier_min_px, config.outlier_sigmas * sigma)
    use = np.zeros(len(tracks), bool)
    use[problem.obs] = True
    nfev = 0
    # the final solution is least squares over the inliers even when none is rejected:
    # left at the robust optimum, it depended on the loss (0.59-0.76 mm on the ArUco
    # scene with one and the same observation set)
    plain = config.robust_loss == "linear"
    for _ in range(config.outlier_rounds):
        keep = _keep_multi_view(tracks, candidates & (err <= limit))
        if np.array_equal(keep, use):
            break
        plain = True
        log.debug(
            "outliers beyond %.2f px: %d rejected, %d re-admitted",
            limit, int(np.sum(use & ~keep)), int(np.sum(keep & ~use)),
        )  # fmt: skip
        if not np.any(keep):
            return None, None, x, nfev
        use = keep
        problem = build_problem(
            problem.camera_of(x), tracks, problem.poses_of(x), problem.points_of(x), use, config
        )
        layout = _layout(problem, config)
        x, n = _solve(problem, layout, problem.x0.copy(), "linear", config)
        nfev += n
        err = _candidate_errors(problem, x, tracks, candidates)
    if not plain:
        x, n = _solve(problem, layout, x, "linear", config)
        nfev += n
    return problem, layout, x, nfev


def _candidate_errors(
    problem: Problem, x: np.ndarray, tracks: Tracks, candidates: np.ndarray
) -> np.ndarray:
    """Give each observation's reprojection error (N,), px; inf where it cannot count.

    Observations outside the problem are measured too (so they can be re-admitted) when
    their image and point are adjusted; the others, and non-candidates, are inf.
    """
    err = np.full(len(tracks), np.inf)
    residuals = residuals_of(
        problem.camera_of(x), tracks, problem.poses_of(x), problem.points_of(x)
    )
    norm = np.linalg.norm(residuals, axis=1)
    finite = candidates & np.isfinite(norm)
    err[finite] = norm[finite]
    err[problem.obs] = np.linalg.norm(_deleted_residuals(problem, x), axis=1)
    return err


def _deleted_residuals(problem: Problem, x: np.ndarray) -> np.ndarray:
    """Give each observation's residual (M, 2), px, with its own pull on its point removed.

    ``(I - H)^-1 r`` with ``H = J_p V^-1 J_p^T`` the observation's leverage on its point
    (V the point's normal block): about the residual it would have were it left out, so
    an observation is judged alike in the problem and out of it. Judged on the plain
    residual, a point seen 4 times pulls a doubtful observation inside the limit while
    it is in (1.50 px on the ArUco scene) and lets it out once rejected (1.98 px): both
    sets were self-consistent, and which one a run ended in depended on the loss.
    """
    res, jac = problem.linearize(x, True)
    j_pt = jac[:, :, -3:]  # (M, 2, 3), weighted
    v = np.zeros((len(problem.point_ids), 3, 3))
    np.add.at(v, problem.pt_of_obs, np.matmul(j_pt.transpose(0, 2, 1), j_pt))
    out = problem.reprojection(x)  # where the leverage is unusable (behind-camera too)
    det = np.linalg.det(v)
    ok_pt = det > 1e-12 * np.maximum(np.einsum("qii->q", v), 1e-300) ** 3
    v_inv = np.linalg.inv(np.where(ok_pt[:, None, None], v, np.eye(3)))
    lev = np.matmul(np.matmul(j_pt, v_inv[problem.pt_of_obs]), j_pt.transpose(0, 2, 1))
    rest = np.eye(2) - lev  # (M, 2, 2)
    # a point seen twice takes all of an observation's pull along one direction
    # (leverage 1): nothing to undo there, judged on its plain residual as before
    ok = ok_pt[problem.pt_of_obs] & (np.linalg.eigvalsh(lev)[:, 1] < MAX_LEVERAGE)
    deleted = np.linalg.solve(rest[ok], res[ok][:, :, None])[:, :, 0]
    out[ok] = deleted / np.maximum(problem.sqrt_weight[ok], 1e-12)[:, None]
    return out


def residuals_of(
    camera: Camera, tracks: Tracks, cams_from_world: list[Rigid3 | None], points_world: np.ndarray
) -> np.ndarray:
    """Give predicted - observed pixels (N, 2) of every observation; NaN if not computable."""
    out = np.full((len(tracks), 2), np.nan)
    posed = np.array([p is not None for p in cams_from_world], bool)
    if not np.any(posed):
        return out
    rotations, shifts, _ = stack_poses(cams_from_world)
    pts = points_world[tracks.point_index]
    sel = np.flatnonzero(posed[tracks.image_index] & np.all(np.isfinite(pts), axis=1))
    img = tracks.image_index[sel]
    pc = np.einsum("nij,nj->ni", rotations[img], pts[sel]) + shifts[img]
    front = pc[:, 2] > 0
    idx = sel[front]
    out[idx] = camera.project(pc[front]) - tracks.uv_px[idx]
    return out


def _expand(result: BundleResult, tracks: Tracks, mask: np.ndarray) -> BundleResult:
    """Give ``result`` with per-observation arrays over all of ``tracks`` (mask applied)."""
    inlier = np.zeros(len(tracks), bool)
    inlier[mask] = result.inlier
    residuals = residuals_of(result.camera, tracks, result.cams_from_world, result.points_world)
    return replace(result, inlier=inlier, residuals_px=residuals)


def _keep_multi_view(tracks: Tracks, use: np.ndarray) -> np.ndarray:
    """Give ``use`` without observations of points left with fewer than two."""
    views = np.bincount(tracks.point_index[use], minlength=tracks.n_points)
    return use & (views[tracks.point_index] >= 2)


def _layout(problem: Problem, config: BundleConfig) -> schur_lm.SchurLayout | None:
    """Give the Schur index structure of ``problem`` (None for the scipy solver)."""
    if config.solver == "scipy":
        return None
    return schur_lm.schur_layout(
        problem.cam_of_obs,
        problem.pt_of_obs,
        problem.n_cams,
        len(problem.point_ids),
        len(problem.intrinsics),
    )


def _solve(
    problem: Problem,
    layout: schur_lm.SchurLayout | None,
    x0: np.ndarray,
    loss: str,
    config: BundleConfig,
) -> tuple[np.ndarray, int]:
    """Give the solution of one pass and its function evaluations.

    The robust pass only has to separate outliers (a plain pass follows), so it stops
    early: robust losses converge slowly under lsmr.
    """
    robust = loss != "linear"
    ftol = 1e-5 if robust else config.ftol
    max_nfev = min(config.max_nfev, 40) if robust else config.max_nfev
    if layout is not None:
        options = schur_lm.LMOptions(
            loss=loss,
            f_scale_px=config.f_scale_px,
            max_iterations=max_nfev,
            function_tolerance=ftol,
        )
        sol = schur_lm.solve_lm(problem.linearize, x0, layout, problem.gauge_basis, options)
        log.debug(
            "schur_lm %s: cost %.9g, %d steps, %s", loss, sol.cost, sol.iterations, sol.message
        )
        return sol.x, sol.nfev
    sol = least_squares(
        problem.residuals,
        x0,
        jac=problem.jacobian,
        x_scale="jac",
        loss=loss,
        f_scale=config.f_scale_px,
        method="trf",
        tr_solver="lsmr",
        ftol=ftol,
        xtol=1e-12,
        gtol=1e-12,
        max_nfev=max_nfev,
    )
    log.debug("least_squares %s: cost %.6g, nfev %d, %s", loss, sol.cost, sol.nfev, sol.message)
    return sol.x, sol.nfev


def _covariances(
    problem: Problem, layout: schur_lm.SchurLayout | None, x: np.ndarray
) -> np.ndarray:
    """Give per-point covariance (P, 3, 3) for unit variance, NaN where not adjusted."""
    out = np.full((problem.n_points, 3, 3), np.nan)
    try:
        if layout is None:
            return point_covariances(problem, x)
        _, jac = problem.linearize(x, True)
        out[problem.point_ids] = schur_lm.point_covariances(layout, jac, problem.gauge_basis)
    except np.linalg.LinAlgError as exc:  # a point or the block too weak to invert
        log.warning("covariance not computed: %s", exc)
    return out


def _scaled_covariances(
    problem: Problem,
    layout: schur_lm.SchurLayout | None,
    x: np.ndarray,
    variance: float,
    config: BundleConfig,
) -> np.ndarray | None:
    """Give per-point covariance (P, 3, 3) scaled by ``variance``, or None if not wanted."""
    if not config.covariance:
        return None
    dense = problem.n_params if layout is None else layout.n_reduced
    if dense > config.covariance_max_params:
        log.info("covariance skipped: %d densely inverted unknowns", dense)
        return None
    return _covariances(problem, layout, x) * variance


def with_covariance(
    tracks: Tracks, result: BundleResult, config: BundleConfig | None = None
) -> BundleResult:
    """Give ``result`` with its per-point covariance, computed at its solution.

    For callers that adjust several times with ``covariance=False`` and need it of the
    last adjustment only. The gauge is that of the solution's points (the adjustment's
    own is that of its starting points: the same to first order).

    Parameters
    ----------
    tracks : Tracks
        The tracks ``result`` was adjusted on (``result.inlier`` indexes them).
    result : BundleResult
        Unchanged if it failed or ``config.covariance`` is false.
    config : BundleConfig, optional
        The adjustment's config (solver, refined intrinsics, size limit).
    """
    config = config or BundleConfig()
    if not result.success or not config.covariance:
        return result
    threads = _blas_threads(config)
    with threads:
        problem = build_problem(
            result.camera,
            tracks,
            result.cams_from_world,
            result.points_world,
            result.inlier,
            config,
        )
        layout = _layout(problem, config)
        variance = max(result.variance_factor, VARIANCE_FLOOR_PX2)
        cov = _scaled_covariances(problem, layout, problem.x0, variance, config)
    return replace(result, point_covariance_m2=cov)


def _result(
    problem: Problem,
    layout: schur_lm.SchurLayout | None,
    x: np.ndarray,
    tracks: Tracks,
    nfev: int,
    start: float,
    config: BundleConfig,
) -> BundleResult:
    """Give the BundleResult of a solved problem."""
    camera, poses, points = problem.camera_of(x), problem.poses_of(x), problem.points_of(x)
    residuals = residuals_of(camera, tracks, poses, points)
    reproj = residuals[problem.obs]
    if not np.all(np.isfinite(reproj)):  # a point behind a camera: residuals_of skips it
        reproj = problem.reprojection(x)
    inlier = np.zeros(len(tracks), bool)
    inlier[problem.obs] = True
    weight = tracks.weight[problem.obs]
    weighted = float(np.sum(weight * np.sum(reproj**2, 1)))
    dof = 2 * len(problem.obs) - problem.n_params + 7
    variance = weighted / dof if dof > 0 else float("nan")
    cov = _scaled_covariances(problem, layout, x, max(variance, VARIANCE_FLOOR_PX2), config)
    rms = float(np.sqrt(np.mean(np.sum(reproj**2, 1))))
    elapsed = time.perf_counter() - start
    # The time stays out of the message (it is in time_s): reports repeat run to run.
    message = (
        f"{len(problem.image_slots)} images, {len(problem.point_ids)} points, "
        f"{len(problem.obs)} observations; rms {rms:.3f} px"
    )
    log.info("bundle adjustment: %s; %.2f s", message, elapsed)
    return BundleResult(
        success=True,
        message=message,
        camera=camera,
        cams_from_world=poses,
        points_world=points,
        point_valid=problem.point_mask(),
        inlier=inlier,
        residuals_px=residuals,
        reprojection_rms_px=rms,
        cost=0.5 * weighted,
        point_covariance_m2=cov,
        variance_factor=variance,
        nfev=nfev,
        time_s=elapsed,
    )
