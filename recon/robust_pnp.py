"""Camera pose from measured facet corners: refined from a pose that is already close,
or with no start at all (SQPnP first).

Detection always has a pose within a few pixels (the coarse search or the previous pass),
so the pose is refined from that start instead of by RANSAC: OpenCV's SQPNP RANSAC fails
outright on the near-planar, few-point sets a small trough gives. Gauss-Newton with Huber
weights (iteratively reweighted), on OpenCV's analytic projection Jacobian, rejects the
corners a shadow or the receiver moved, without letting them pull the pose.
"""

from __future__ import annotations

import cv2
import numpy as np

from recon.camera import Camera
from recon.transforms import Rigid3


def robust_pnp(
    camera: Camera,
    points_world: np.ndarray,
    uv_px: np.ndarray,
    initial: Rigid3,
    huber_px: float = 1.0,
    iterations: int = 12,
    reject_sigmas: float = 4.0,
) -> tuple[Rigid3 | None, np.ndarray]:
    """Give ``cam_from_world`` fitted robustly from ``initial``, and the residuals.

    Parameters
    ----------
    camera : Camera
    points_world : (N, 3) ndarray
        Design corners, trough frame (m); N >= 4.
    uv_px : (N, 2) ndarray
        Their measured raw pixels.
    initial : Rigid3
        Starting ``cam_from_world``, within a few pixels of the truth.
    huber_px : float
        Residuals beyond this weigh less (Huber), so outliers barely move the pose.
    reject_sigmas : float
        In the second half of the iterations, residuals beyond this many robust sigmas
        (and beyond 3 ``huber_px``) weigh nothing.

    Returns
    -------
    pose : Rigid3 or None
        None when there are fewer than 4 points or a point ends behind the camera.
    residual_px : (N,) ndarray
        Reprojection distance of every point under the pose (inf when it failed).
    """
    n = len(points_world)
    if n < 4:
        return None, np.full(n, np.inf)
    k, dist = camera.matrix(), camera.dist_coeffs()
    obj = np.ascontiguousarray(points_world, np.float64).reshape(-1, 1, 3)
    rvec = initial.rotvec().astype(np.float64).copy()
    tvec = initial.translation.astype(np.float64).copy()
    target = np.asarray(uv_px, np.float64)
    for it in range(iterations):
        proj, jac = cv2.projectPoints(obj, rvec, tvec, k, dist)
        res = (proj.reshape(-1, 2) - target).reshape(-1)
        j = jac[:, :6]
        norm = np.repeat(np.hypot(res[0::2], res[1::2]), 2)
        w = np.where(norm <= huber_px, 1.0, huber_px / np.maximum(norm, 1e-12))
        if it >= iterations // 2:
            # Huber gives a far outlier a constant pull; once the pose is close, points
            # far beyond the robust spread of the rest are dropped outright.
            scale = 1.4826 * float(np.median(norm))
            w[norm > max(reject_sigmas * scale, 3.0 * huber_px)] = 0.0
        jw = j * w[:, None]
        h = jw.T @ j + 1e-9 * np.eye(6)
        step = -np.linalg.solve(h, jw.T @ res)
        rvec += step[:3]
        tvec += step[3:]
        if np.abs(step).max() < 1e-10 and it >= iterations // 2:
            break
    pose = Rigid3.from_rotvec(rvec, tvec)
    if np.any(pose.apply(points_world)[:, 2] <= 0):
        return None, np.full(n, np.inf)
    proj, _ = cv2.projectPoints(obj, rvec, tvec, k, dist)
    return pose, np.linalg.norm(proj.reshape(-1, 2) - target, axis=1)


def pose_without_start(
    camera: Camera, points_world: np.ndarray, uv_px: np.ndarray, huber_px: float = 1.0
) -> tuple[Rigid3 | None, np.ndarray]:
    """Give ``cam_from_world`` fitted robustly with no start, and the residuals.

    SQPnP gives the global solution from four or more points (coplanar ones too: a
    module's outer corners), then :func:`robust_pnp` refines it from there, so a point that
    missed weighs little.

    Parameters
    ----------
    camera : Camera
    points_world : (N, 3) ndarray
        Design corners, trough frame (m).
    uv_px : (N, 2) ndarray
        Their raw pixels.
    huber_px : float
        As :func:`robust_pnp`'s.

    Returns
    -------
    pose : Rigid3 or None
        None with fewer than 4 points, no SQPnP solution or a point behind the camera.
    residual_px : (N,) ndarray
        As :func:`robust_pnp`'s.
    """
    n = len(points_world)
    if n < 4:
        return None, np.full(n, np.inf)
    ok, rvec, tvec = cv2.solvePnP(
        np.ascontiguousarray(points_world, np.float64).reshape(-1, 1, 3),
        np.ascontiguousarray(uv_px, np.float64).reshape(-1, 1, 2),
        camera.matrix(), camera.dist_coeffs(), flags=cv2.SOLVEPNP_SQPNP,
    )  # fmt: skip
    if not ok:
        return None, np.full(n, np.inf)
    start = Rigid3.from_rotvec(rvec.reshape(3), tvec.reshape(3))
    return robust_pnp(camera, points_world, uv_px, start, huber_px=huber_px)
