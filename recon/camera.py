"""OpenCV's five-coefficient pinhole camera: project, unproject, read and write.

Pixel centres are at integer coordinates (OpenCV's convention). Distortion acts on the
normalised coordinates ``(X/Z, Y/Z)`` of the camera frame (x right, y down, z forward).
"""

from __future__ import annotations

import functools
import json
import math
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np

from recon.checks import InputError, as_points
from recon.files import write_atomic
from recon.transforms import Rigid3

_PARAMS = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")


@functools.lru_cache(maxsize=256)
def _max_normalised_radius(camera: Camera) -> float:
    """Give :meth:`Camera.max_normalised_radius` (cameras are frozen: keyed by value)."""
    return min(camera._border_radius(), camera.fold_radius())


@dataclass(frozen=True)
class Camera:
    """Intrinsics of one camera (COLMAP's OPENCV model plus k3).

    Attributes
    ----------
    width, height : int
        Image size in pixels.
    fx, fy, cx, cy : float
        Focal lengths and principal point, pixels.
    k1, k2, p1, p2, k3 : float
        OpenCV's radial (k) and tangential (p) distortion coefficients.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    k1: float = 0.0
    k2: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    k3: float = 0.0

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"camera size must be positive, got {self.width} x {self.height}")
        if not (self.fx > 0 and self.fy > 0):
            raise ValueError(f"camera focal lengths must be positive, got {self.fx}, {self.fy}")

    # ------------------------------------------------------------------ matrices
    def matrix(self) -> np.ndarray:
        """Give the (3, 3) camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def dist_coeffs(self) -> np.ndarray:
        """Give OpenCV's distortion vector (k1, k2, p1, p2, k3), shape (5,)."""
        return np.array([self.k1, self.k2, self.p1, self.p2, self.k3])

    def has_distortion(self) -> bool:
        """Tell whether any distortion coefficient is non-zero."""
        return bool(np.any(self.dist_coeffs() != 0.0))

    def without_distortion(self) -> Camera:
        """Give the same camera with zero distortion."""
        return Camera(self.width, self.height, self.fx, self.fy, self.cx, self.cy)

    def scaled(self, factor: float) -> Camera:
        """Give the camera of the image resized by ``factor`` (0.25 for a quarter).

        Pixel centres stay at integers: ``u_scaled = (u + 0.5) * factor - 0.5``.
        """
        return Camera(
            max(1, round(self.width * factor)),
            max(1, round(self.height * factor)),
            self.fx * factor,
            self.fy * factor,
            (self.cx + 0.5) * factor - 0.5,
            (self.cy + 0.5) * factor - 0.5,
            self.k1,
            self.k2,
            self.p1,
            self.p2,
            self.k3,
        )

    # ------------------------------------------------------------------ distortion
    def distort(self, xy_norm: np.ndarray) -> np.ndarray:
        """Give distorted normalised coordinates, shape (N, 2), of undistorted ones (N, 2)."""
        x, y = xy_norm[:, 0], xy_norm[:, 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3))
        xy = 2.0 * x * y
        xd = x * radial + self.p1 * xy + self.p2 * (r2 + 2.0 * x * x)
        yd = y * radial + self.p1 * (r2 + 2.0 * y * y) + self.p2 * xy
        return np.stack([xd, yd], axis=1)

    def _distort_jacobian(self, xy_norm: np.ndarray) -> np.ndarray:
        """Give d(distort)/d(xy), shape (N, 2, 2)."""
        x, y = xy_norm[:, 0], xy_norm[:, 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3))
        d_radial_d_r2 = self.k1 + r2 * (2.0 * self.k2 + 3.0 * r2 * self.k3)
        jac = np.empty((len(x), 2, 2))
        jac[:, 0, 0] = radial + 2 * x * x * d_radial_d_r2 + 2 * self.p1 * y + 6 * self.p2 * x
        jac[:, 0, 1] = 2 * x * y * d_radial_d_r2 + 2 * self.p1 * x + 2 * self.p2 * y
        jac[:, 1, 0] = 2 * x * y * d_radial_d_r2 + 2 * self.p1 * x + 2 * self.p2 * y
        jac[:, 1, 1] = radial + 2 * y * y * d_radial_d_r2 + 6 * self.p1 * y + 2 * self.p2 * x
        return jac

    def undistort_normalised(self, xy_distorted: np.ndarray, iterations: int = 30) -> np.ndarray:
        """Invert :meth:`distort` by Newton's method, shape (N, 2) to (N, 2).

        Converges to about 1e-14 within the monotonic part of the lens model.
        """
        xy_distorted = np.asarray(xy_distorted, float)
        if not self.has_distortion():
            return xy_distorted.copy()
        xy = xy_distorted.copy()
        for _ in range(iterations):
            residual = self.distort(xy) - xy_distorted
            if np.max(np.abs(residual), initial=0.0) < 1e-15:
                break
            jac = self._distort_jacobian(xy)
            det = jac[:, 0, 0] * jac[:, 1, 1] - jac[:, 0, 1] * jac[:, 1, 0]
            det = np.where(np.abs(det) < 1e-12, 1e-12, det)
            dx = (jac[:, 1, 1] * residual[:, 0] - jac[:, 0, 1] * residual[:, 1]) / det
            dy = (-jac[:, 1, 0] * residual[:, 0] + jac[:, 0, 0] * residual[:, 1]) / det
            xy[:, 0] -= dx
            xy[:, 1] -= dy
        return xy

    # ------------------------------------------------------------------ project
    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """Give raw (distorted) pixels of camera-frame points.

        Parameters
        ----------
        points_cam : (N, 3) ndarray
            Points in the camera frame; Z must be positive for a meaningful result.

        Returns
        -------
        uv_px : (N, 2) ndarray
        """
        points_cam = as_points(points_cam, 3, "points_cam")
        xy = points_cam[:, :2] / points_cam[:, 2:3]
        xy_d = self.distort(xy)
        return np.stack([self.fx * xy_d[:, 0] + self.cx, self.fy * xy_d[:, 1] + self.cy], axis=1)

    def project_jacobian(self, points_cam: np.ndarray) -> np.ndarray:
        """Give d(raw pixel)/d(camera-frame point), shape (N, 3) -> (N, 2, 3).

        ``diag(f) D_dist [[1/z, 0, -x/z], [0, 1/z, -y/z]]`` with x, y normalised; times a
        pose's rotation it is the derivative by the world point.
        """
        points_cam = as_points(points_cam, 3, "points_cam")
        inv_z = 1.0 / points_cam[:, 2]
        xy = points_cam[:, :2] * inv_z[:, None]
        d_dist = self._distort_jacobian(xy)
        jac = np.empty((len(xy), 2, 3))
        jac[:, :, :2] = d_dist * inv_z[:, None, None]
        jac[:, :, 2] = -np.einsum("mij,mj->mi", d_dist, xy) * inv_z[:, None]
        jac[:, 0] *= self.fx
        jac[:, 1] *= self.fy
        return jac

    def project_world(self, points_world: np.ndarray, cam_from_world: Rigid3) -> np.ndarray:
        """Give raw pixels, shape (N, 2), of world points (N, 3) seen from ``cam_from_world``."""
        return self.project(cam_from_world.apply(as_points(points_world, 3, "points_world")))

    def pixel_to_normalised(self, uv_px: np.ndarray) -> np.ndarray:
        """Give undistorted normalised coordinates (N, 2) of raw pixels (N, 2)."""
        uv_px = as_points(uv_px, 2, "uv_px")
        xy_d = np.stack([(uv_px[:, 0] - self.cx) / self.fx, (uv_px[:, 1] - self.cy) / self.fy], 1)
        return self.undistort_normalised(xy_d)

    def unproject(self, uv_px: np.ndarray) -> np.ndarray:
        """Give unit rays in the camera frame, shape (N, 3), of raw pixels (N, 2)."""
        xy = self.pixel_to_normalised(uv_px)
        rays = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
        return rays / np.linalg.norm(rays, axis=1, keepdims=True)

    def undistort_pixels(self, uv_px: np.ndarray) -> np.ndarray:
        """Give the pixels (N, 2) that raw pixels (N, 2) would have with no distortion."""
        xy = self.pixel_to_normalised(uv_px)
        return np.stack([self.fx * xy[:, 0] + self.cx, self.fy * xy[:, 1] + self.cy], axis=1)

    # ------------------------------------------------------------------ field of view
    def max_normalised_radius(self) -> float:
        """Give the largest undistorted normalised radius that the image shows.

        Taken over the image border, and capped where the radial model stops being
        monotonic (beyond it, far points fold back into the image). Computed once per
        camera: every field-of-view test asks (about 45 times per image in detection).
        """
        return _max_normalised_radius(self)

    def _border_radius(self) -> float:
        """Give the largest undistorted normalised radius on the image border, uncapped."""
        w, h = self.width - 0.5, self.height - 0.5
        t = np.linspace(0.0, 1.0, 33)
        border = np.concatenate(
            [
                np.stack([t * w - 0.5 + 0 * t, 0 * t - 0.5], 1),
                np.stack([t * w - 0.5, 0 * t + h], 1),
                np.stack([0 * t - 0.5, t * h - 0.5], 1),
                np.stack([0 * t + w, t * h - 0.5], 1),
            ]
        )
        return float(np.max(np.linalg.norm(self.pixel_to_normalised(border), axis=1)))

    def fold_radius(self) -> float:
        """Give the normalised radius where r * (1 + k1 r^2 + k2 r^4 + k3 r^6) stops growing."""
        # d/dr [r + k1 r^3 + k2 r^5 + k3 r^7] = 1 + 3 k1 s + 5 k2 s^2 + 7 k3 s^3, s = r^2
        roots = np.roots([7 * self.k3, 5 * self.k2, 3 * self.k1, 1.0])
        positive = [r.real for r in roots if abs(r.imag) < 1e-12 and r.real > 0]
        return math.sqrt(min(positive)) if positive else math.inf

    def in_field_of_view(self, points_cam: np.ndarray, margin: float = 1.02) -> np.ndarray:
        """Tell which camera-frame points (N, 3) lie in front and within the field of view.

        Test this before projecting: the polynomial lens model carries points far off axis
        back into the image.

        Returns
        -------
        (N,) bool ndarray
        """
        points_cam = as_points(points_cam, 3, "points_cam")
        z = points_cam[:, 2]
        front = z > 1e-9
        radius = np.hypot(points_cam[:, 0], points_cam[:, 1]) / np.where(front, z, 1.0)
        return front & (radius <= self.max_normalised_radius() * margin)

    def in_image(self, uv_px: np.ndarray, border_px: float = 0.0) -> np.ndarray:
        """Tell which pixels (N, 2) fall inside the image, ``border_px`` from its edge."""
        uv_px = as_points(uv_px, 2, "uv_px")
        lo = -0.5 + border_px
        return (
            (uv_px[:, 0] >= lo)
            & (uv_px[:, 1] >= lo)
            & (uv_px[:, 0] <= self.width - 0.5 - border_px)
            & (uv_px[:, 1] <= self.height - 0.5 - border_px)
        )

    # ------------------------------------------------------------------ files
    def to_dict(self) -> dict:
        """Give the camera.json dictionary of DESIGN.md."""
        out = {"model": "OPENCV"}
        out.update(asdict(self))
        return out


def camera_from_dict(data: dict, source: str = "camera") -> Camera:
    """Give the camera of a camera.json dictionary; ``source`` names it in errors."""
    if not isinstance(data, dict):
        raise InputError(f"{source}: expected a JSON object")
    model = data.get("model", "OPENCV")
    if model not in ("OPENCV", "PINHOLE", "FULL_OPENCV"):
        raise InputError(f"{source}: camera model {model!r} is not supported (use OPENCV)")
    known = {f.name for f in fields(Camera)} | {"model"}
    unknown = sorted(set(data) - known)
    if model == "FULL_OPENCV":
        extra = [k for k in ("k4", "k5", "k6") if data.get(k, 0.0) != 0.0]
        if extra:
            raise InputError(f"{source}: coefficients {extra} are not supported")
        unknown = [k for k in unknown if k not in ("k4", "k5", "k6")]
    if unknown:
        raise InputError(f"{source}: unknown keys {unknown}")
    missing = [k for k in ("width", "height", "fx", "fy", "cx", "cy") if k not in data]
    if missing:
        raise InputError(f"{source}: missing keys {missing}")
    try:
        values = {k: float(data[k]) for k in _PARAMS if k in data}
        return Camera(width=int(data["width"]), height=int(data["height"]), **values)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{source}: {exc}") from None


def load_camera(path: str | Path) -> Camera:
    """Read a camera.json or an OpenCV calibration YAML (camera_matrix, ...)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: camera file not found")
    if path.suffix.lower() in (".yaml", ".yml", ".xml"):
        return _load_opencv_yaml(path)
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not valid JSON ({exc})") from None
    return camera_from_dict(data, str(path))


def _load_opencv_yaml(path: Path) -> Camera:
    import cv2

    try:
        storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except cv2.error as exc:
        raise InputError(f"{path}: not an OpenCV FileStorage file ({exc.msg.strip()})") from None
    try:
        matrix = storage.getNode("camera_matrix").mat()
        dist = storage.getNode("distortion_coefficients").mat()
        width = storage.getNode("image_width").real()
        height = storage.getNode("image_height").real()
    finally:
        storage.release()
    if matrix is None or matrix.shape != (3, 3):
        raise InputError(f"{path}: camera_matrix missing or not 3 x 3")
    if not (width > 0 and height > 0):
        raise InputError(f"{path}: image_width and image_height are required")
    coeffs = np.zeros(5) if dist is None else np.asarray(dist, float).reshape(-1)
    if coeffs.size < 4 or np.any(coeffs[5:] != 0.0):
        raise InputError(f"{path}: distortion_coefficients must be 4 or 5 values (k1 k2 p1 p2 k3)")
    coeffs = np.concatenate([coeffs, np.zeros(5)])[:5]
    k1, k2, p1, p2, k3 = (float(c) for c in coeffs)
    return Camera(
        int(width),
        int(height),
        float(matrix[0, 0]),
        float(matrix[1, 1]),
        float(matrix[0, 2]),
        float(matrix[1, 2]),
        k1,
        k2,
        p1,
        p2,
        k3,
    )


def save_camera(camera: Camera, path: str | Path) -> None:
    """Write camera.json (atomically)."""
    write_atomic(Path(path), json.dumps(camera.to_dict(), indent=2) + "\n")
