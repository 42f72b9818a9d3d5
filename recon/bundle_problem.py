"""The bundle-adjustment problem: parameter layout, residuals, analytic sparse Jacobian.

Kept apart from :mod:`recon.bundle` (the solver loop) so each stays one screenful a job.
Rotation vectors ``w`` of ``cam_from_world`` are differentiated exactly through the left
Jacobian of SO(3): ``d(R(w) X)/dw = -[R X]x J_l(w)``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from scipy import sparse
from scipy.spatial.transform import Rotation

from recon.camera import Camera
from recon.tracks import Tracks
from recon.transforms import Rigid3

INTRINSIC_NAMES = ("f", "cx", "cy", "k1", "k2")


def skew(v: np.ndarray) -> np.ndarray:
    """Give the cross-product matrices, shape (N, 3, 3), of vectors (N, 3)."""
    out = np.zeros((len(v), 3, 3))
    out[:, 0, 1], out[:, 0, 2] = -v[:, 2], v[:, 1]
    out[:, 1, 0], out[:, 1, 2] = v[:, 2], -v[:, 0]
    out[:, 2, 0], out[:, 2, 1] = -v[:, 1], v[:, 0]
    return out


def left_jacobian(rotvec: np.ndarray) -> np.ndarray:
    """Give SO(3)'s left Jacobian, shape (N, 3, 3), of rotation vectors (N, 3)."""
    theta = np.linalg.norm(rotvec, axis=1)
    small = theta < 1e-5
    t = np.where(small, 1.0, theta)
    a = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(t)) / t**2)
    b = np.where(small, 1.0 / 6.0 - theta**2 / 120.0, (t - np.sin(t)) / t**3)
    k = skew(rotvec)
    return np.eye(3) + a[:, None, None] * k + b[:, None, None] * (k @ k)


@dataclass
class Problem:
    """One adjustment's parameters and observations (the active subset of some Tracks).

    Attributes
    ----------
    camera : Camera
        Starting intrinsics.
    intrinsics : tuple of str
        Names (of INTRINSIC_NAMES) being refined.
    image_slots : (C,) int ndarray
        Tracks image index of each camera parameter block.
    point_ids : (Q,) int ndarray
        Tracks point index of each point parameter block.
    obs : (M,) int ndarray
        Tracks observation index of each residual pair.
    cam_of_obs, pt_of_obs : (M,) int ndarray
        Parameter block of each observation.
    uv_px : (M, 2) ndarray
    sqrt_weight : (M,) ndarray
    x0 : (6 C + I + 3 Q,) ndarray
    gauge_basis : (3 Q, 7) ndarray
        Orthonormal similarity motions of the starting points.
    gauge_weight : float
    n_images, n_points : int
        Sizes of the tracks, for results.
    """

    camera: Camera
    intrinsics: tuple[str, ...]
    image_slots: np.ndarray
    point_ids: np.ndarray
    obs: np.ndarray
    cam_of_obs: np.ndarray
    pt_of_obs: np.ndarray
    uv_px: np.ndarray
    sqrt_weight: np.ndarray
    x0: np.ndarray
    gauge_basis: np.ndarray
    gauge_weight: float
    n_images: int
    n_points: int

    def __post_init__(self) -> None:
        self._pattern: tuple | None = None  # CSR structure, built on the first jacobian()

    # ----------------------------------------------------------------- layout
    @property
    def n_cams(self) -> int:
        """Give the number of camera blocks."""
        return len(self.image_slots)

    @property
    def n_params(self) -> int:
        """Give the length of the parameter vector."""
        return len(self.x0)

    @property
    def point_offset(self) -> int:
        """Give the index of the first point parameter."""
        return 6 * self.n_cams + len(self.intrinsics)

    def split(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Give (C, 6) pose, (I,) intrinsic, (Q, 3) point parameters of ``x``."""
        c, o = self.n_cams, self.point_offset
        return x[: 6 * c].reshape(c, 6), x[6 * c : o], x[o:].reshape(-1, 3)

    def camera_of(self, x: np.ndarray) -> Camera:
        """Give the camera with the intrinsics of ``x``."""
        values = dict(zip(self.intrinsics, self.split(x)[1], strict=True))
        if "f" in values:
            aspect = self.camera.fy / self.camera.fx
            values["fx"], values["fy"] = values["f"], values.pop("f") * aspect
        return replace(self.camera, **values)

    def poses_of(self, x: np.ndarray) -> list[Rigid3 | None]:
        """Give ``cam_from_world`` per tracks image (None where not adjusted)."""
        poses: list[Rigid3 | None] = [None] * self.n_images
        params = self.split(x)[0]
        rotations = Rotation.from_rotvec(params[:, :3]).as_matrix()  # one call, not C
        for slot, rot, p in zip(self.image_slots, rotations, params, strict=True):
            poses[slot] = Rigid3(rot, p[3:])
        return poses

    def points_of(self, x: np.ndarray) -> np.ndarray:
        """Give (P, 3) points per tracks point, NaN where not adjusted."""
        out = np.full((self.n_points, 3), np.nan)
        out[self.point_ids] = self.split(x)[2]
        return out

    def point_mask(self) -> np.ndarray:
        """Give which tracks points were adjusted, shape (P,)."""
        mask = np.zeros(self.n_points, bool)
        mask[self.point_ids] = True
        return mask

    # ----------------------------------------------------------------- model
    def _project(self, x: np.ndarray, with_jacobian: bool) -> tuple[np.ndarray, Any]:
        poses, _, points = self.split(x)
        cam = self.camera_of(x)
        rot = Rotation.from_rotvec(poses[:, :3]).as_matrix()
        r_obs = rot[self.cam_of_obs]
        rx = np.einsum("nij,nj->ni", r_obs, points[self.pt_of_obs])
        pc = rx + poses[self.cam_of_obs, 3:]
        z = pc[:, 2]
        xy = pc[:, :2] / z[:, None]
        xy_d = cam.distort(xy)
        uv = np.stack([cam.fx * xy_d[:, 0] + cam.cx, cam.fy * xy_d[:, 1] + cam.cy], 1)
        if not with_jacobian:
            return uv, None
        m, n_i = len(z), len(self.intrinsics)
        a = cam.project_jacobian(pc)  # d uv / d pc
        out = np.empty((m, 2, 6 + n_i + 3))  # filled in place: no concatenation copies
        jl = left_jacobian(poses[:, :3])[self.cam_of_obs]
        out[:, :, :3] = np.cross(rx[:, None, :], a) @ jl  # rows of -a [rx]x are rx x a_i
        out[:, :, 3:6] = a
        out[:, :, 6 + n_i :] = a @ r_obs
        for k, name in enumerate(self.intrinsics):
            out[:, :, 6 + k] = _intrinsic_column(name, cam, xy, xy_d)
        return uv, out  # (M, 2, 6 + I + 3)

    def reprojection(self, x: np.ndarray) -> np.ndarray:
        """Give the unweighted residuals (predicted - observed), shape (M, 2), pixels."""
        return self._project(x, False)[0] - self.uv_px

    def residuals(self, x: np.ndarray) -> np.ndarray:
        """Give the weighted residual vector, reprojection pairs then 7 gauge rows."""
        res = (self.reprojection(x) * self.sqrt_weight[:, None]).reshape(-1)
        gauge = self.gauge_weight * (self.gauge_basis.T @ (x[self.point_offset :] - self._x0_pts))
        return np.concatenate([res, gauge])

    @property
    def _x0_pts(self) -> np.ndarray:
        return self.x0[self.point_offset :]

    def linearize(self, x: np.ndarray, with_jacobian: bool) -> tuple[np.ndarray, Any]:
        """Give the weighted reprojection residuals (M, 2), px, and their Jacobian blocks.

        The blocks, shape (M, 2, 6 + I + 3), are over each observation's camera, the
        intrinsics and its point (None unless ``with_jacobian``); no gauge rows.
        """
        uv, blocks = self._project(x, with_jacobian)
        res = (uv - self.uv_px) * self.sqrt_weight[:, None]
        if blocks is not None:
            blocks *= self.sqrt_weight[:, None, None]
        return res, blocks

    def jacobian(self, x: np.ndarray) -> sparse.csr_matrix:
        """Give the sparse Jacobian of :meth:`residuals`."""
        _, blocks = self._project(x, True)
        data = (blocks * self.sqrt_weight[:, None, None]).reshape(-1)
        gauge = (self.gauge_weight * self.gauge_basis.T).reshape(-1)
        if self._pattern is None:
            self._pattern = _sparsity(self)
        indices, indptr, shape = self._pattern
        return sparse.csr_matrix((np.concatenate([data, gauge]), indices, indptr), shape=shape)


def _intrinsic_column(name: str, cam: Camera, xy: np.ndarray, xy_d: np.ndarray) -> np.ndarray:
    """Give d uv / d intrinsic ``name``, shape (M, 2), at normalised points xy (M, 2)."""
    if name == "f":  # fx and fy scale together (fixed aspect)
        return np.stack([xy_d[:, 0], xy_d[:, 1] * cam.fy / cam.fx], 1)
    if name in ("cx", "cy"):
        col = np.zeros_like(xy)
        col[:, 0 if name == "cx" else 1] = 1.0
        return col
    r2 = np.sum(xy**2, 1)
    power = r2 if name == "k1" else r2**2
    return np.array([cam.fx, cam.fy]) * xy * power[:, None]


def _sparsity(problem: Problem) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """Give CSR (indices, indptr, shape) of the Jacobian; columns ascend in each row."""
    m, n_intr = len(problem.obs), len(problem.intrinsics)
    width = 6 + n_intr + 3
    cam_cols = 6 * problem.cam_of_obs[:, None] + np.arange(6)
    intr_cols = np.broadcast_to(6 * problem.n_cams + np.arange(n_intr), (m, n_intr))
    pt_cols = problem.point_offset + 3 * problem.pt_of_obs[:, None] + np.arange(3)
    row_cols = np.concatenate([cam_cols, intr_cols, pt_cols], axis=1)  # (M, width)
    obs_indices = np.repeat(row_cols[:, None, :], 2, axis=1).reshape(-1)
    n_pt_params = problem.n_params - problem.point_offset
    gauge_indices = np.tile(problem.point_offset + np.arange(n_pt_params), 7)
    indices = np.concatenate([obs_indices, gauge_indices])
    lengths = np.concatenate([np.full(2 * m, width), np.full(7, n_pt_params)])
    indptr = np.concatenate([[0], np.cumsum(lengths)])
    return indices, indptr, (2 * m + 7, problem.n_params)


def similarity_basis(points: np.ndarray) -> np.ndarray:
    """Give an orthonormal basis (3 Q, 7) of the similarity motions of points (Q, 3)."""
    centred = points - points.mean(axis=0)
    cols = []
    for k in range(3):
        e = np.zeros(3)
        e[k] = 1.0
        cols.append(np.tile(e, len(points)))
        cols.append(np.cross(e, centred).reshape(-1))
    cols.append(centred.reshape(-1))
    return np.linalg.qr(np.stack(cols, axis=1))[0]


def build_problem(
    camera: Camera,
    tracks: Tracks,
    cams_from_world: list[Rigid3 | None],
    points_world: np.ndarray,
    use: np.ndarray,
    config: Any,
) -> Problem:
    """Give the problem over the observations ``use`` (N,) of ``tracks``.

    ``config`` supplies ``refine_intrinsics`` (and ``solver``). The gauge weight is the
    typical point column norm, so the gauge directions are about as stiff as the rest;
    only the scipy solver uses the weighted gauge rows, so only it pays for the norms.
    """
    obs = np.flatnonzero(use)
    image_slots, cam_of_obs = np.unique(tracks.image_index[obs], return_inverse=True)
    point_ids, pt_of_obs = np.unique(tracks.point_index[obs], return_inverse=True)
    rotations = np.stack([cams_from_world[i].rotation for i in image_slots])
    translations = np.stack([cams_from_world[i].translation for i in image_slots])
    poses = np.concatenate([Rotation.from_matrix(rotations).as_rotvec(), translations], axis=1)
    intrinsics = tuple(n for n in INTRINSIC_NAMES if n in config.refine_intrinsics)
    values = {"f": camera.fx, "cx": camera.cx, "cy": camera.cy, "k1": camera.k1, "k2": camera.k2}
    pts = points_world[point_ids]
    x0 = np.concatenate([poses.reshape(-1), [values[n] for n in intrinsics], pts.reshape(-1)])
    problem = Problem(
        camera=camera,
        intrinsics=intrinsics,
        image_slots=image_slots,
        point_ids=point_ids,
        obs=obs,
        cam_of_obs=cam_of_obs.reshape(-1),
        pt_of_obs=pt_of_obs.reshape(-1),
        uv_px=tracks.uv_px[obs],
        sqrt_weight=np.sqrt(tracks.weight[obs]),
        x0=x0,
        gauge_basis=similarity_basis(pts),
        gauge_weight=1.0,
        n_images=tracks.n_images,
        n_points=tracks.n_points,
    )
    if getattr(config, "solver", "scipy") != "scipy":
        return problem
    jac = problem.jacobian(x0)
    col_norm = np.sqrt(np.asarray(jac.multiply(jac).sum(axis=0)).reshape(-1))
    problem.gauge_weight = float(np.median(col_norm[problem.point_offset :]))
    return problem


def point_covariances(problem: Problem, x: np.ndarray) -> np.ndarray:
    """Give per-point covariance (P, 3, 3) for unit variance factor, NaN where not adjusted.

    Solved from the normal matrix bordered with the gauge constraints (the points'
    centroid, orientation, scale fixed), so the gauge adds nothing to the sigmas.
    """
    jac = problem.jacobian(x)[: 2 * len(problem.obs)].toarray()
    n = problem.n_params
    bordered = np.zeros((n + 7, n + 7))
    bordered[:n, :n] = jac.T @ jac
    o = problem.point_offset
    bordered[o:n, n:] = problem.gauge_basis
    bordered[n:, o:n] = problem.gauge_basis.T
    inverse = np.linalg.inv(bordered)
    q = len(problem.point_ids)
    pts = inverse[o:n, o:n].reshape(q, 3, q, 3)
    blocks = pts[np.arange(q), :, np.arange(q), :]
    out = np.full((problem.n_points, 3, 3), np.nan)
    out[problem.point_ids] = blocks
    return out
