"""Camera poses by PnP, and points by multi-view DLT then Gauss-Newton, with gates.

Every function here takes raw (distorted) pixels and undistorts them through the
:class:`~recon.camera.Camera` model; poses are ``cam_from_world``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import ClassVar

import cv2
import numpy as np

from detect.settings import FromTable
from recon.camera import Camera
from recon.checks import as_points
from recon.tracks import Tracks
from recon.transforms import Rigid3, stack_poses

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TriangulationConfig(FromTable):
    """Gates of :func:`triangulate_tracks`."""

    TABLE: ClassVar[str] = "triangulation config"

    min_views: int = 2  # observations a point needs
    min_angle_deg: float = 1.5  # largest angle between two of its rays must reach this
    max_reprojection_px: float = 4.0  # an observation further off is dropped
    refine_iterations: int = 8  # Gauss-Newton steps after the DLT


@dataclass(frozen=True)
class Triangulation:
    """Points of :func:`triangulate_tracks`.

    Attributes
    ----------
    points_world : (P, 3) ndarray
        NaN where ``valid`` is false.
    valid : (P,) bool ndarray
    inlier : (N,) bool ndarray
        Observations that passed the reprojection gate (of valid points only).
    angle_deg : (P,) ndarray
        Largest angle between two rays of each point.
    """

    points_world: np.ndarray
    valid: np.ndarray
    inlier: np.ndarray
    angle_deg: np.ndarray


def pnp_pose(
    camera: Camera,
    points_world: np.ndarray,
    uv_px: np.ndarray,
    *,
    ransac_px: float | None = 8.0,
) -> tuple[Rigid3 | None, np.ndarray]:
    """Give ``cam_from_world`` from 3D-2D pairs, and the inlier mask.

    Parameters
    ----------
    camera : Camera
    points_world : (N, 3) ndarray
        N >= 4.
    uv_px : (N, 2) ndarray
        Raw pixels.
    ransac_px : float or None
        RANSAC threshold in pixels; None for a plain least-squares solve.

    Returns
    -------
    pose : Rigid3 or None
        None when OpenCV finds no pose, fewer than 4 inliers or points behind the camera.
    inlier : (N,) bool ndarray
    """
    points_world = as_points(points_world, 3, "points_world")
    uv_px = as_points(uv_px, 2, "uv_px")
    inlier = np.zeros(len(points_world), bool)
    if len(points_world) < 4:
        return None, inlier
    k, dist = camera.matrix(), camera.dist_coeffs()
    obj, img = points_world.reshape(-1, 1, 3), uv_px.reshape(-1, 1, 2)
    if ransac_px is not None and len(points_world) >= 6:
        ok, rvec, tvec, idx = cv2.solvePnPRansac(
            obj, img, k, dist, reprojectionError=ransac_px, iterationsCount=200,
            flags=cv2.SOLVEPNP_SQPNP,
        )  # fmt: skip
        if ok and idx is not None:
            inlier[np.asarray(idx).reshape(-1)] = True
    else:
        ok, rvec, tvec = cv2.solvePnP(obj, img, k, dist, flags=cv2.SOLVEPNP_SQPNP)
        inlier[:] = True
    if not ok or inlier.sum() < 4:
        return None, np.zeros(len(points_world), bool)
    ok, rvec, tvec = cv2.solvePnP(
        obj[inlier], img[inlier], k, dist, rvec, tvec, useExtrinsicGuess=True,
        flags=cv2.SOLVEPNP_ITERATIVE,
    )  # fmt: skip
    pose = Rigid3.from_rotvec(np.asarray(rvec).reshape(3), np.asarray(tvec).reshape(3))
    if not ok or np.any(pose.apply(points_world[inlier])[:, 2] <= 0):
        return None, np.zeros(len(points_world), bool)
    return pose, inlier


def triangulate_dlt(cams_from_world: list[Rigid3], xy_norm: np.ndarray) -> np.ndarray:
    """Give the linear (DLT) point of V views, shape (3,).

    Parameters
    ----------
    cams_from_world : list of Rigid3, length V >= 2
    xy_norm : (V, 2) ndarray
        Undistorted normalised image coordinates.
    """
    rotations, translations, _ = stack_poses(cams_from_world)
    return _dlt_batch(rotations[None], translations[None], np.asarray(xy_norm, float)[None])[0]


def _dlt_batch(rotations: np.ndarray, translations: np.ndarray, xy_norm: np.ndarray) -> np.ndarray:
    """Give the DLT points (n, 3) of n points of V views each, by one stacked SVD.

    Parameters
    ----------
    rotations : (n, V, 3, 3) ndarray
    translations : (n, V, 3) ndarray
    xy_norm : (n, V, 2) ndarray
    """
    proj = np.concatenate([rotations, translations[..., None]], axis=-1)  # (n, V, 3, 4)
    rows = xy_norm[..., None] * proj[:, :, 2:3, :] - proj[:, :, :2, :]  # (n, V, 2, 4)
    a = rows.reshape(len(rows), -1, 4)
    a /= np.linalg.norm(a, axis=2, keepdims=True)
    homogeneous = np.linalg.svd(a)[2][:, -1]
    return homogeneous[:, :3] / homogeneous[:, 3:]


def _refine_points(
    rotations: np.ndarray,
    translations: np.ndarray,
    xy_norm: np.ndarray,
    seg_starts: np.ndarray,
    points: np.ndarray,
    iterations: int,
) -> np.ndarray:
    """Give the points minimising normalised reprojection error (Gauss-Newton, batched).

    Parameters
    ----------
    rotations, translations : (M, 3, 3), (M, 3) ndarray
        Pose of each observation's image; observations grouped by point.
    xy_norm : (M, 2) ndarray
    seg_starts : (n,) int ndarray
        First observation of each point (every point has one or more).
    points : (n, 3) ndarray
        Starting points.
    iterations : int

    Each point stops on its own, as one point's loop would: before a step when one of its
    views sees it at or behind the camera, after a step shorter than 1e-12 of its size.
    """
    points = points.copy()
    n = len(points)
    point_of = np.repeat(np.arange(n), np.diff(np.append(seg_starts, len(xy_norm))))
    active = np.ones(n, bool)
    for _ in range(iterations):
        obs = np.flatnonzero(active[point_of])
        if len(obs) == 0:
            break
        pc = np.einsum("mij,mj->mi", rotations[obs], points[point_of[obs]]) + translations[obs]
        z = pc[:, 2]
        behind = np.zeros(n, bool)
        behind[point_of[obs[z <= 1e-9]]] = True
        active &= ~behind
        keep = active[point_of[obs]]
        obs, pc, z = obs[keep], pc[keep], z[keep]
        if len(obs) == 0:
            break
        res = pc[:, :2] / z[:, None] - xy_norm[obs]  # (m, 2)
        d_proj = np.zeros((len(z), 2, 3))
        d_proj[:, 0, 0] = d_proj[:, 1, 1] = 1.0 / z
        d_proj[:, :, 2] = -pc[:, :2] / (z**2)[:, None]
        jac = d_proj @ rotations[obs]  # (m, 2, 3)
        pts = np.flatnonzero(active)
        first = np.searchsorted(obs, seg_starts[pts])  # obs stays grouped by point
        jtj = np.add.reduceat(np.einsum("mai,maj->mij", jac, jac), first, axis=0)
        jtr = np.add.reduceat(np.einsum("mai,ma->mi", jac, res), first, axis=0)
        step = -_solve3(jtj, jtr)
        points[pts] += step
        small = np.linalg.norm(step, axis=1) < 1e-12 * (1.0 + np.linalg.norm(points[pts], axis=1))
        active[pts[small]] = False
    return points


def _solve3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Give the least-squares solutions (n, 3) of n normal systems a (n, 3, 3) x = b (n, 3)."""
    try:
        return np.linalg.solve(a, b[:, :, None])[:, :, 0]
    except np.linalg.LinAlgError:  # a degenerate point (rays all parallel): min-norm step
        return np.einsum("nij,nj->ni", np.linalg.pinv(a), b)


def max_ray_angle_deg(centres: np.ndarray, point: np.ndarray) -> float:
    """Give the largest angle (deg) between rays from ``centres`` (V, 3) to ``point`` (3,)."""
    return float(_max_ray_angles_deg(np.asarray(centres, float)[None], np.asarray(point)[None])[0])


def _max_ray_angles_deg(centres: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Give the largest angle (deg) between rays from ``centres`` (n, V, 3) to ``points`` (n, 3)."""
    rays = points[:, None, :] - centres
    rays /= np.linalg.norm(rays, axis=2, keepdims=True)
    cosines = np.clip(np.einsum("nik,njk->nij", rays, rays), -1.0, 1.0)
    return np.degrees(np.arccos(np.min(cosines, axis=(1, 2))))


def triangulate_tracks(
    camera: Camera,
    tracks: Tracks,
    cams_from_world: list[Rigid3 | None],
    config: TriangulationConfig | None = None,
) -> Triangulation:
    """Give every point of ``tracks`` that the posed images see well enough.

    Each point is found by DLT over its views, refined by Gauss-Newton, then its worst
    observation beyond ``max_reprojection_px`` is dropped and the point redone, until all
    pass or too few views remain. Points whose rays meet at less than ``min_angle_deg``
    are left out. All points still being redone are solved together each pass (DLT by
    one stacked SVD per view count, Gauss-Newton on per-point normal equations).

    Parameters
    ----------
    camera : Camera
    tracks : Tracks
    cams_from_world : list of Rigid3 or None, one per image
        None for an image without a pose (its observations are not used).
    config : TriangulationConfig, optional
    """
    config = config or TriangulationConfig()
    n_points = tracks.n_points
    points = np.full((n_points, 3), np.nan)
    valid = np.zeros(n_points, bool)
    angles = np.zeros(n_points)
    inlier = np.zeros(len(tracks), bool)
    posed = np.array([p is not None for p in cams_from_world], bool)
    xy_all = camera.pixel_to_normalised(tracks.uv_px) if len(tracks) else np.zeros((0, 2))
    rot, trans, centres = stack_poses(cams_from_world)
    gate_norm = config.max_reprojection_px / max(camera.fx, camera.fy)
    # the usable observations, grouped by point (stable: each point's in tracks order)
    alive = np.flatnonzero(posed[tracks.image_index])
    alive = alive[np.argsort(tracks.point_index[alive], kind="stable")]
    pending = np.zeros(n_points, bool)
    pending[tracks.point_index[alive]] = True
    pending &= ~_has_repeated_image(tracks, alive, n_points)  # build_tracks drops these
    views = _Views(rot, trans, centres, xy_all, tracks.image_index)
    while True:
        alive = alive[pending[tracks.point_index[alive]]]
        pts, counts = np.unique(tracks.point_index[alive], return_counts=True)
        enough = counts >= config.min_views
        pending[pts[~enough]] = False
        if not np.any(enough):
            break
        alive = alive[np.repeat(enough, counts)]
        pts, counts = pts[enough], counts[enough]
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        estimate, err = _solve_pass(views, alive, starts, counts, config.refine_iterations)
        worst = np.maximum.reduceat(err, starts)
        passing = worst <= gate_norm
        images = tracks.image_index[alive]
        for c in np.unique(counts[passing]):
            group = np.flatnonzero(passing & (counts == c))
            idx = starts[group][:, None] + np.arange(c)
            angles[pts[group]] = _max_ray_angles_deg(centres[images[idx]], estimate[group])
        good = passing & (angles[pts] >= config.min_angle_deg)
        points[pts[good]], valid[pts[good]] = estimate[good], True
        inlier[alive[np.repeat(good, counts)]] = True
        pending[pts[passing]] = False
        if np.all(passing):
            break
        # drop each failing point's worst observation (the first, as argmax picks)
        position = np.where(err == np.repeat(worst, counts), np.arange(len(alive)), len(alive))
        drop = np.zeros(len(alive), bool)
        drop[np.minimum.reduceat(position, starts)[~passing]] = True
        alive = alive[~drop]
    log.debug("triangulated %d of %d points", int(valid.sum()), n_points)
    return Triangulation(points, valid, inlier, angles)


@dataclass(frozen=True)
class _Views:
    """Per-image poses and per-observation rays, shared by the passes of one triangulation."""

    rotations: np.ndarray  # (I, 3, 3) cam_from_world per image (identity if unposed)
    translations: np.ndarray  # (I, 3)
    centres: np.ndarray  # (I, 3)
    xy_norm: np.ndarray  # (N, 2) undistorted normalised coordinates per observation
    image_index: np.ndarray  # (N,)


def _solve_pass(
    views: _Views, obs: np.ndarray, starts: np.ndarray, counts: np.ndarray, iterations: int
) -> tuple[np.ndarray, np.ndarray]:
    """Give the points (n, 3) of n observation groups and each observation's error (M,).

    Parameters
    ----------
    views : _Views
    obs : (M,) int ndarray
        Observations, grouped by point; group k is ``obs[starts[k] : starts[k] + counts[k]]``.
    starts, counts : (n,) int ndarray
    iterations : int
        Gauss-Newton steps after the DLT.

    Returns
    -------
    points : (n, 3) ndarray
    err : (M,) ndarray
        Normalised reprojection error; for a point behind one of its cameras, inf for
        those views and 0 for the others (the view behind is the one to drop).
    """
    images = views.image_index[obs]
    rot, trans, xy = views.rotations[images], views.translations[images], views.xy_norm[obs]
    points = np.empty((len(starts), 3))
    for c in np.unique(counts):  # one stacked SVD per view count
        group = np.flatnonzero(counts == c)
        idx = starts[group][:, None] + np.arange(c)
        points[group] = _dlt_batch(rot[idx], trans[idx], xy[idx])
    points = _refine_points(rot, trans, xy, starts, points, iterations)
    local = np.repeat(np.arange(len(starts)), counts)
    pc = np.einsum("mij,mj->mi", rot, points[local]) + trans
    front = pc[:, 2] > 0
    err = np.linalg.norm(pc[:, :2] / np.where(front, pc[:, 2], 1.0)[:, None] - xy, axis=1)
    any_behind = np.zeros(len(starts), bool)
    any_behind[local[~front]] = True
    return points, np.where(any_behind[local], np.where(front, 0.0, np.inf), err)


def _has_repeated_image(tracks: Tracks, obs: np.ndarray, n_points: int) -> np.ndarray:
    """Give which points (P,) have two of ``obs`` in one image."""
    pairs = tracks.point_index[obs].astype(np.int64) * tracks.n_images + tracks.image_index[obs]
    unique, count = np.unique(pairs, return_counts=True)
    out = np.zeros(n_points, bool)
    out[unique[count > 1] // tracks.n_images] = True
    return out


def poses_by_pnp(
    camera: Camera,
    tracks: Tracks,
    points_world: np.ndarray,
    known: np.ndarray,
    *,
    min_points: int = 6,
    ransac_px: float = 8.0,
) -> list[Rigid3 | None]:
    """Give each image's ``cam_from_world`` from the points it sees whose position is known.

    Parameters
    ----------
    camera : Camera
    tracks : Tracks
    points_world : (P, 3) ndarray
        Position of each track point (design corners, or a previous triangulation).
    known : (P,) bool ndarray
        Which rows of ``points_world`` to trust.
    min_points : int
        Fewer known points in an image leave its pose None.
    """
    poses: list[Rigid3 | None] = [None] * tracks.n_images
    for i, obs in enumerate(tracks.by_image()):
        sel = obs[known[tracks.point_index[obs]]]
        if len(sel) < min_points:
            continue
        pose, inl = pnp_pose(
            camera, points_world[tracks.point_index[sel]], tracks.uv_px[sel], ransac_px=ransac_px
        )
        if pose is not None and inl.sum() >= min_points:
            poses[i] = pose
    return poses
