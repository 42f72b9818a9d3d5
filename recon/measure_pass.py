"""One measuring pass: predict the corners from a pose, measure them, refit the pose.

Detection (recon.detect_image) runs a few such passes with narrowing windows, and the
column test (recon.column_check) runs one per labelling it scores.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from detect.corners import CornerConfig, CornerMeasurements, refine_corners
from recon.camera import Camera
from recon.design import TroughDesign
from recon.predict import PredictConfig, Prediction, predict
from recon.robust_pnp import robust_pnp
from recon.transforms import Rigid3

MIN_PNP_POINTS = 6  # corners a refit needs (fewer fit a near-planar trough badly)


@dataclass(frozen=True)
class Pass:
    """What one pass gave.

    Attributes
    ----------
    pose : Rigid3 or None
        ``cam_from_world`` refitted to the measured corners; None when too few were found.
    pred : Prediction
        The corners predicted from the starting pose.
    meas : CornerMeasurements
    residual_px : (N,) ndarray
        Reprojection distance of each predicted corner under the refitted pose (inf where
        not found or no pose).
    """

    pose: Rigid3 | None
    pred: Prediction
    meas: CornerMeasurements
    residual_px: np.ndarray


def quick(corners: CornerConfig) -> CornerConfig:
    """Give ``corners`` without the edge-model fit and with single profiles: centroids are
    enough to fix a pose, and cost a fifth."""
    return replace(
        corners,
        edge_fit=replace(corners.edge_fit, enabled=False),
        profile=replace(corners.profile, strip_px=0.0),
    )


def measure_pass(
    image: np.ndarray, camera: Camera, design: TroughDesign, pose: Rigid3, search_px: float,
    noise: float, corners: CornerConfig, predict_config: PredictConfig, huber_px: float,
) -> Pass:  # fmt: skip
    """Give the corners predicted from ``pose``, measured in ``search_px`` windows of the
    full-resolution ``image`` (H, W), and the pose refitted to them (robust PnP)."""
    pred = predict(camera, design, pose, predict_config)
    meas = refine_corners(image, pred.query, search_px, noise, corners)
    residual = np.full(len(pred), np.inf)
    found = np.flatnonzero(meas.found)
    if len(found) < MIN_PNP_POINTS:
        return Pass(None, pred, meas, residual)
    new_pose, residual[found] = robust_pnp(
        camera, pred.points_world[found], meas.uv_px[found], pose, huber_px=huber_px
    )
    return Pass(new_pose, pred, meas, residual)
