"""The result of reconstructing a flight: corners in the trough frame, with uncertainty.

This is what the analysis and the reports read; the pipeline (recon/pipeline.py) makes it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from detect.observations import Observations
from recon.camera import Camera
from recon.design import TroughDesign
from recon.transforms import Rigid3


@dataclass(frozen=True)
class Reconstruction:
    """Reconstructed facet corners of one collector, in the design's trough frame.

    Attributes
    ----------
    design : TroughDesign
    corners_trough_m : (R, C, 4, 3) ndarray
        Corner k of facet (r, c); NaN where it was not reconstructed.
    corner_cov_trough_m2 : (R, C, 4, 3, 3) ndarray
        Covariance of each corner (m^2) after the frame fit; NaN where unknown.
    corner_views : (R, C, 4) int ndarray
        Number of images whose observation of the corner was kept.
    camera : Camera
        Intrinsics after the adjustment.
    image_names : tuple of str
    cams_from_trough : tuple of (Rigid3 or None)
        Pose of each image in the trough frame; None for an image not used.
    observations : Observations
        The observations the adjustment was given.
    residuals_px : (N, 2) ndarray
        Reprojection residual of each observation in the adjustment (NaN for rejected ones);
        the corners recon.gap_pairs solves again have moved since, by the widths the
        detector could not read.
    inlier : (N,) bool ndarray
    reprojection_rms_px : float
    stats : dict
        Adjustment statistics and checks (iterations, cost, colmap_check, frame fit).
    skipped_images : list of dict
        ``{"image": name, "reason": text}`` for every image not used.
    """

    design: TroughDesign
    corners_trough_m: np.ndarray
    corner_cov_trough_m2: np.ndarray
    corner_views: np.ndarray
    camera: Camera
    image_names: tuple[str, ...]
    cams_from_trough: tuple[Rigid3 | None, ...]
    observations: Observations
    residuals_px: np.ndarray
    inlier: np.ndarray
    reprojection_rms_px: float
    stats: dict = field(default_factory=dict)
    skipped_images: list[dict] = field(default_factory=list)

    def corner_sigma_mm(self) -> np.ndarray:
        """Give each corner's 1-sigma 3D uncertainty sqrt(trace(cov)) in mm, shape (R, C, 4)."""
        return sigma_mm(self.corner_cov_trough_m2)

    @property
    def n_corners_reconstructed(self) -> int:
        """Give the number of corners with a position."""
        return int(np.sum(np.all(np.isfinite(self.corners_trough_m), axis=-1)))


def sigma_mm(cov_m2: np.ndarray) -> np.ndarray:
    """Give the 1-sigma 3D uncertainty sqrt(trace(cov)) in mm of covariances (..., 3, 3) m²,
    shape (...)."""
    return 1e3 * np.sqrt(np.trace(cov_m2, axis1=-2, axis2=-1))
