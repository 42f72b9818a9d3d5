"""How much of a collector's along-axis edges a picture's features line, for many places
of the collector at once.

A collector's edges along its axis are segments parallel to the trough's y axis. Each
such line and the camera's centre span a plane that holds the y direction; the planes
form a one-parameter family, told apart by the angle ``psi`` of their trace in the x-z
plane (trough frame) about the camera's centre, and along a plane a ray's elevation
``eta`` towards y says how far along the line it meets it. A segment is a box in
(psi, eta): its line's ``psi``, and the ``eta`` of its two ends.

So the picture's along-axis features are binned once in (psi, eta), in a summed-area
table, and the features on any segment are four look-ups: thousands of places of a
collector row are scored in milliseconds (recon.other_rows), where projecting its edge
model at each would take seconds. The rays go through the lens model (undistorted); a
segment's length in the picture is drawn with the pinhole model, cut to the picture's
rectangle.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from recon.camera import Camera
from recon.design import TroughDesign
from recon.transforms import Rigid3


def along_edges_m(design: TroughDesign) -> tuple[np.ndarray, tuple[float, float]]:
    """Give the design's along-axis lines as their (x, z) (E, 2), trough frame, and the y
    they run over (m): the rims, and each gap between facet rows as one line at its
    centre (its two edges a few centimetres apart draw one line on a reduced picture)."""
    x = design.x_edges_m
    lines = np.concatenate([[x[0, 0]], 0.5 * (x[:-1, 1] + x[1:, 0]), [x[-1, 1]]])
    y = (float(design.y_edges_m[0, 0]), float(design.y_edges_m[-1, 1]))
    return np.stack([lines, design.surface_z(lines)], axis=1), y


@functools.lru_cache(maxsize=8)
def _border_rays(camera: Camera) -> np.ndarray:
    """Give the camera-frame rays (N, 3) of its picture's border, a pixel apart (the same
    for every pose): the picture's extent in (psi, eta) lies on them, unless the picture
    holds the axis's vanishing point (a view along the axis at the horizon), whose
    neighbourhood then falls in the table's edge bins."""
    w, h = camera.width - 1.0, camera.height - 1.0
    u = np.arange(0.0, w + 1.0)
    v = np.arange(0.0, h + 1.0)
    border = np.concatenate([
        np.stack([u, np.zeros_like(u)], 1), np.stack([u, np.full_like(u, h)], 1),
        np.stack([np.zeros_like(v), v], 1), np.stack([np.full_like(v, w), v], 1),
    ])  # fmt: skip
    rays = camera.unproject(border)
    rays.setflags(write=False)
    return rays


def _turned(rays: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """Give camera-frame rays (N, 3) in the trough frame (``rotation`` is
    ``cam_from_world``'s): by columns, not a matrix product (BLAS would spread a product
    this long over threads that the detector's workers already take)."""
    return rays[:, :1] * rotation[0] + rays[:, 1:2] * rotation[1] + rays[:, 2:] * rotation[2]


def _angles(rays: np.ndarray, psi0: float) -> tuple[np.ndarray, np.ndarray]:
    """Give (psi, eta) (N,) of trough-frame rays (N, 3), psi turned so that ``psi0`` is 0
    (the picture then lies well inside -pi..pi)."""
    psi = np.arctan2(rays[:, 2], rays[:, 0]) - psi0
    psi = (psi + np.pi) % (2 * np.pi) - np.pi
    return psi, np.arctan2(rays[:, 1], np.hypot(rays[:, 0], rays[:, 2]))


@dataclass(frozen=True)
class AxisLines:
    """A picture's along-axis features binned in (psi, eta) from one camera pose, as a
    summed-area table.

    Attributes
    ----------
    camera : Camera
        Of the picture.
    cam_from_world : Rigid3
        The pose the angles are taken from.
    psi0 : float
        The angle the bins' psi is counted from (the principal ray's).
    bin_rad : (2,) ndarray
        The bins' size in psi and eta.
    lo_rad : (2,) ndarray
        The first bin's start in psi and eta.
    features : (P + 1, Q + 1) ndarray
        The summed-area table of the features.
    pixel_rad : float
        The angle a pixel subtends at the principal point.
    """

    camera: Camera
    cam_from_world: Rigid3
    psi0: float
    bin_rad: np.ndarray
    lo_rad: np.ndarray
    features: np.ndarray
    pixel_rad: float

    @classmethod
    def of(
        cls, camera: Camera, cam_from_world: Rigid3, features_px: np.ndarray,
        bin_px: tuple[float, float] = (1.0, 4.0),
    ) -> AxisLines:  # fmt: skip
        """Give the table of ``features_px`` (F, 2), raw pixels of ``camera``'s picture
        seen from ``cam_from_world``, in bins ``bin_px`` pixels' angle wide in psi and
        eta, over the picture's extent."""
        to_trough = cam_from_world.rotation  # rays @ R: camera frame to trough frame
        psi0 = float(np.arctan2(to_trough[2, 2], to_trough[2, 0]))
        psi_b, eta_b = _angles(_turned(_border_rays(camera), to_trough), psi0)
        pixel_rad = 1.0 / max(camera.fx, camera.fy)
        bin_rad = np.asarray(bin_px, float) * pixel_rad
        lo = np.array([psi_b.min(), eta_b.min()]) - bin_rad
        extent = (np.array([psi_b.max(), eta_b.max()]) + bin_rad - lo) // bin_rad + 1
        shape = (int(extent[0]), int(extent[1]))
        counts = np.zeros(shape[0] * shape[1])
        if len(features_px):
            psi_f, eta_f = _angles(_turned(camera.unproject(features_px), to_trough), psi0)
            i = np.clip(((psi_f - lo[0]) // bin_rad[0]).astype(int), 0, shape[0] - 1)
            j = np.clip(((eta_f - lo[1]) // bin_rad[1]).astype(int), 0, shape[1] - 1)
            counts = np.bincount(i * shape[1] + j, minlength=shape[0] * shape[1])
        table = np.zeros((shape[0] + 1, shape[1] + 1))
        table[1:, 1:] = counts.reshape(shape).cumsum(axis=0).cumsum(axis=1)
        return cls(camera, cam_from_world, psi0, bin_rad, lo, table, pixel_rad)

    @staticmethod
    def _box(table: np.ndarray, rows: tuple[np.ndarray, np.ndarray], cols: tuple) -> np.ndarray:
        """Give the sums of ``table``'s boxes rows[0]:rows[1] x cols[0]:cols[1] (bins)."""
        (i0, i1), (j0, j1) = rows, cols
        return table[i1, j1] - table[i0, j1] - table[i1, j0] + table[i0, j0]

    def support(
        self, edges_m: np.ndarray, y_m: tuple[float, float], moves_m: np.ndarray,
        half_width_px: float,
    ) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
        """Give, for each line of the design's along-axis lines moved by each of
        ``moves_m`` (K, 3), its length in the picture (px) and the features its box holds
        (K, E), each box ``half_width_px`` pixels' angle either side of its line (widened
        to whole bins).

        Parameters
        ----------
        edges_m : (E, 2) ndarray
            The lines' (x, z), trough frame (:func:`along_edges_m`).
        y_m : (float, float)
            The y they run over.
        moves_m : (K, 3) ndarray
        half_width_px : float
        """
        centre = self.cam_from_world.centre()
        x = edges_m[None, :, 0] + moves_m[:, :1] - centre[0]
        z = edges_m[None, :, 1] + moves_m[:, 2:] - centre[2]
        psi = (np.arctan2(z, x) - self.psi0 + np.pi) % (2 * np.pi) - np.pi
        trace = np.hypot(x, z)
        # The segment's ends, seen along its plane (y_m ascends, the trace is positive).
        eta = np.arctan2(np.subtract.outer(np.asarray(y_m), centre[1])[:, None, None], trace)
        last = np.array(self.features.shape) - 1
        half = half_width_px * self.pixel_rad

        def bins(angle: np.ndarray, axis: int, up: bool) -> np.ndarray:
            # Every bin the box touches: its start rounded down, its end up.
            at = (angle - self.lo_rad[axis]) / self.bin_rad[axis]
            return np.clip(np.ceil(at) if up else np.floor(at), 0, last[axis]).astype(int)

        rows = (bins(psi - half, 0, False), bins(psi + half, 0, True))
        cols = (bins(eta[0], 1, False), bins(eta[1], 1, True))
        ends = np.empty((*x.shape, 2, 3))
        ends[..., 0] = (x + centre[0])[..., None]
        ends[..., 1] = np.asarray(y_m)
        ends[..., 2] = (z + centre[2])[..., None]
        length = _length_px(self.camera, self.cam_from_world, ends)
        return length, self._box(self.features, rows, cols)


def _length_px(camera: Camera, cam_from_world: Rigid3, ends_m: np.ndarray) -> np.ndarray:
    """Give the length (px) in the picture of segments ``ends_m`` (..., 2, 3) (trough
    frame): the part in front of the camera, drawn with the pinhole model, cut to the
    picture's rectangle (Liang-Barsky); 0 where none of it is in the picture."""
    cam = ends_m @ cam_from_world.rotation.T + cam_from_world.translation
    a, b = cam[..., 0, :], cam[..., 1, :]
    near = 1e-3
    dz = b[..., 2] - a[..., 2]
    safe = np.where(dz == 0.0, 1.0, dz)
    cut = np.clip((near - a[..., 2]) / safe, 0.0, 1.0)
    lo_t = np.where(a[..., 2] < near, cut, 0.0)
    hi_t = np.where(b[..., 2] < near, cut, 1.0)
    front = np.maximum(a[..., 2], b[..., 2]) >= near
    a2 = a + lo_t[..., None] * (b - a)
    b2 = a + hi_t[..., None] * (b - a)
    k = camera.matrix()
    pa = (a2 @ k.T)[..., :2] / np.maximum(a2[..., 2:], near)
    pb = (b2 @ k.T)[..., :2] / np.maximum(b2[..., 2:], near)
    d = pb - pa
    lo = np.zeros(pa.shape[:-1])
    hi = np.ones(pa.shape[:-1])
    for axis, size in ((0, camera.width - 1.0), (1, camera.height - 1.0)):
        for p, q in ((-d[..., axis], pa[..., axis]), (d[..., axis], size - pa[..., axis])):
            flat = p == 0.0
            r = q / np.where(flat, 1.0, p)
            lo = np.where(~flat & (p < 0), np.maximum(lo, r), lo)
            hi = np.where(~flat & (p > 0), np.minimum(hi, r), hi)
            hi = np.where(flat & (q < 0), -1.0, hi)
    return np.where(front & (hi > lo), (hi - lo) * np.hypot(d[..., 0], d[..., 1]), 0.0)
