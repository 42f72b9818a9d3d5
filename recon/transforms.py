"""Rigid and similarity transforms, named ``target_from_source`` and composed right to left."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from recon.checks import as_points


@dataclass(frozen=True)
class Rigid3:
    """A rigid transform ``x_target = R @ x_source + t``.

    Attributes
    ----------
    rotation : (3, 3) ndarray
        Rotation matrix.
    translation : (3,) ndarray
        Translation, in the target frame's units.
    """

    rotation: np.ndarray
    translation: np.ndarray

    def __post_init__(self) -> None:
        rotation = np.asarray(self.rotation, dtype=float).reshape(3, 3)
        translation = np.asarray(self.translation, dtype=float).reshape(3)
        object.__setattr__(self, "rotation", rotation)
        object.__setattr__(self, "translation", translation)

    @classmethod
    def identity(cls) -> Rigid3:
        """Give the identity transform."""
        return cls(np.eye(3), np.zeros(3))

    @classmethod
    def from_rotvec(cls, rotvec: np.ndarray, translation: np.ndarray) -> Rigid3:
        """Give the transform of a rotation vector (rad) and a translation."""
        return cls(Rotation.from_rotvec(np.asarray(rotvec, float)).as_matrix(), translation)

    @classmethod
    def from_quat_wxyz(cls, quat_wxyz: np.ndarray, translation: np.ndarray) -> Rigid3:
        """Give the transform of a unit quaternion (w, x, y, z, COLMAP's order)."""
        w, x, y, z = np.asarray(quat_wxyz, float)
        return cls(Rotation.from_quat([x, y, z, w]).as_matrix(), translation)

    @classmethod
    def from_matrix(cls, matrix: np.ndarray) -> Rigid3:
        """Give the transform of a (3, 4) or (4, 4) matrix."""
        matrix = np.asarray(matrix, float)
        return cls(matrix[:3, :3], matrix[:3, 3])

    def quat_wxyz(self) -> np.ndarray:
        """Give the rotation as a unit quaternion (w, x, y, z) with w >= 0."""
        x, y, z, w = Rotation.from_matrix(self.rotation).as_quat()
        quat = np.array([w, x, y, z])
        return quat if w >= 0 else -quat

    def rotvec(self) -> np.ndarray:
        """Give the rotation as a rotation vector (rad), shape (3,)."""
        return Rotation.from_matrix(self.rotation).as_rotvec()

    def matrix(self) -> np.ndarray:
        """Give the (4, 4) homogeneous matrix."""
        out = np.eye(4)
        out[:3, :3] = self.rotation
        out[:3, 3] = self.translation
        return out

    def inverse(self) -> Rigid3:
        """Give ``source_from_target``."""
        rotation_t = self.rotation.T
        return Rigid3(rotation_t, -rotation_t @ self.translation)

    def __mul__(self, other: Rigid3) -> Rigid3:
        """Compose: ``(a_from_b * b_from_c)`` is ``a_from_c``."""
        return Rigid3(
            self.rotation @ other.rotation, self.rotation @ other.translation + self.translation
        )

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Carry points from the source to the target frame.

        Parameters
        ----------
        points : (N, 3) or (3,) ndarray

        Returns
        -------
        (N, 3) or (3,) ndarray
        """
        points = np.asarray(points, float)
        return points @ self.rotation.T + self.translation

    def centre(self) -> np.ndarray:
        """Give the target frame's origin in source coordinates, shape (3,).

        For ``cam_from_world`` this is the camera centre in the world.
        """
        return -self.rotation.T @ self.translation


@dataclass(frozen=True)
class Sim3:
    """A similarity ``x_target = s * R @ x_source + t``."""

    scale: float
    rotation: np.ndarray
    translation: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "scale", float(self.scale))
        object.__setattr__(self, "rotation", np.asarray(self.rotation, float).reshape(3, 3))
        object.__setattr__(self, "translation", np.asarray(self.translation, float).reshape(3))

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Carry points, shape (N, 3) or (3,), from source to target."""
        return self.scale * np.asarray(points, float) @ self.rotation.T + self.translation

    def inverse(self) -> Sim3:
        """Give ``source_from_target``."""
        rotation_t = self.rotation.T
        return Sim3(1.0 / self.scale, rotation_t, -rotation_t @ self.translation / self.scale)

    def rigid(self) -> Rigid3:
        """Give the rigid part, dropping the scale."""
        return Rigid3(self.rotation, self.translation)


def umeyama(
    source: np.ndarray,
    target: np.ndarray,
    *,
    with_scale: bool = True,
    weights: np.ndarray | None = None,
) -> Sim3:
    """Give the least-squares similarity ``target_from_source`` (Umeyama 1991).

    Parameters
    ----------
    source, target : (N, 3) ndarray
        Corresponding points, N >= 3 and not collinear.
    with_scale : bool
        Fit the scale; otherwise it is 1 (a rigid fit).
    weights : (N,) ndarray, optional
        Non-negative weight per pair.

    Returns
    -------
    Sim3
        Minimises ``sum w_i |target_i - (s R source_i + t)|^2``.
    """
    source = as_points(source, 3, "source")
    target = as_points(target, 3, "target")
    if source.shape != target.shape or len(source) < 3:
        raise ValueError(
            f"umeyama needs two (N, 3) arrays with N >= 3, got {source.shape} and {target.shape}"
        )
    w = np.ones(len(source)) if weights is None else np.asarray(weights, float).reshape(-1)
    w = w / w.sum()
    mean_s = w @ source
    mean_t = w @ target
    ds = source - mean_s
    dt = target - mean_t
    cov = (dt * w[:, None]).T @ ds
    u, sing, vt = np.linalg.svd(cov)
    sign = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sign[2] = -1.0
    rotation = (u * sign) @ vt
    if with_scale:
        var_s = w @ np.sum(ds**2, axis=1)
        scale = float(np.sum(sing * sign) / var_s)
    else:
        scale = 1.0
    translation = mean_t - scale * rotation @ mean_s
    return Sim3(scale, rotation, translation)


def look_at(centre: np.ndarray, target: np.ndarray, up: np.ndarray) -> Rigid3:
    """Give ``cam_from_world`` of a camera at ``centre`` looking at ``target``.

    The image's y axis (down) points away from ``up`` as far as it can.

    Parameters
    ----------
    centre, target, up : (3,) ndarray
        In the world frame.
    """
    centre = np.asarray(centre, float)
    z_axis = np.asarray(target, float) - centre
    z_axis /= np.linalg.norm(z_axis)
    x_axis = np.cross(z_axis, np.asarray(up, float))
    norm = np.linalg.norm(x_axis)
    if norm < 1e-9:
        raise ValueError("look_at: the up vector is parallel to the viewing direction")
    x_axis /= norm
    y_axis = np.cross(z_axis, x_axis)
    rotation = np.stack([x_axis, y_axis, z_axis])
    return Rigid3(rotation, -rotation @ centre)


def stack_poses(poses: Sequence[Rigid3 | None]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Give the rotations (n, 3, 3), translations (n, 3) and camera centres (n, 3) of
    ``poses``; a missing pose (None) gives the identity and the origin."""
    rotations = np.tile(np.eye(3), (len(poses), 1, 1))
    translations = np.zeros((len(poses), 3))
    centres = np.zeros((len(poses), 3))
    for i, pose in enumerate(poses):
        if pose is not None:
            rotations[i], translations[i], centres[i] = (
                pose.rotation,
                pose.translation,
                pose.centre(),
            )
    return rotations, translations, centres
