"""One measuring pass: predict the corners from a pose, measure them, refit the pose.

Detection (recon.detect_image) runs a few such passes with narrowing windows, and the
column test (recon.column_check) runs one per labelling it scores.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from detect.corners import CornerConfig, CornerMeasurements, better_reading, refine_corners
from detect.quadrants import ContourConfig, contour_corners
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


def contour_pass(
    image: np.ndarray, camera: Camera, design: TroughDesign, pose: Rigid3,
    predict_config: PredictConfig, contour_config: ContourConfig, huber_px: float,
) -> Pass:  # fmt: skip
    """Give the corners predicted from ``pose`` read from their facets' contours in regions
    of interest sized from the facets in the picture (the study's corner finding), and the
    pose refitted to them. Only ``uv_px`` and ``found`` of its measurements are set."""
    pred = predict(camera, design, pose, predict_config)
    q = pred.query
    # Into the facet: the sum of the two edges' directions away from the corner.
    into = q.edge_directions().sum(axis=1)
    into /= np.maximum(np.linalg.norm(into, axis=-1, keepdims=True), 1e-9)
    half = q.edge_t_px[:, :, -1].min(axis=1)  # the farthest profile: a share of the facet
    uv, found = contour_corners(image, q.uv_px, into, half, contour_config)
    n = len(pred)
    nan = np.full(n, np.nan)
    meas = CornerMeasurements(
        uv, found, np.where(found, 1.0, np.inf), nan, nan, nan,
        np.linalg.norm(uv - q.uv_px, axis=1), np.zeros((n, 2)), np.full((n, 2), np.nan),
    )  # fmt: skip
    residual = np.full(n, np.inf)
    idx = np.flatnonzero(found)
    if len(idx) < MIN_PNP_POINTS:
        return Pass(None, pred, meas, residual)
    new_pose, residual[idx] = robust_pnp(
        camera, pred.points_world[idx], uv[idx], pose, huber_px=huber_px
    )
    return Pass(new_pose, pred, meas, residual)


def quick(corners: CornerConfig) -> CornerConfig:
    """Give ``corners`` without the edge-model fit, with single profiles and one stretch of
    each edge: centroids are enough to fix a pose, and cost a fifth."""
    return replace(
        corners,
        edge_fit=replace(corners.edge_fit, enabled=False),
        profile=replace(corners.profile, strip_px=0.0),
        long_reach_px=0.0,
    )


def _long_stretch(
    image: np.ndarray, camera: Camera, design: TroughDesign, pose: Rigid3, pred: Prediction,
    meas: CornerMeasurements, search_px: float, noise: float, corners: CornerConfig,
    predict_config: PredictConfig,
) -> CornerMeasurements:  # fmt: skip
    """Give ``meas`` with each corner read again from a longer stretch of its edges
    (``corners.long_reach_px``) where that reading is the better one
    (detect.corners.better_reading)."""
    longer = replace(
        predict_config,
        edge_reach_px=max(predict_config.edge_reach_px, corners.long_reach_px),
        edge_share=max(predict_config.edge_share, corners.long_share),
        samples_per_edge=max(predict_config.samples_per_edge, corners.long_samples),
    )
    pred_long = predict(camera, design, pose, longer)
    # Matched by id: the longer edges may leave a corner near the border unpredicted.
    row_of = {tuple(i): k for k, i in enumerate(pred_long.ids.tolist())}
    rows_long = np.array([row_of.get(tuple(i), -1) for i in pred.ids.tolist()], np.int64)
    rows = np.flatnonzero(rows_long >= 0)
    if not len(rows):
        return meas
    again = refine_corners(
        image, pred_long.query.subset(rows_long[rows]), search_px, noise, corners
    )
    which = np.flatnonzero(better_reading(meas.subset(rows), again))
    return meas.with_rows(rows[which], again, which)


def measure_pass(
    image: np.ndarray, camera: Camera, design: TroughDesign, pose: Rigid3, search_px: float,
    noise: float, corners: CornerConfig, predict_config: PredictConfig, huber_px: float,
    pred: Prediction | None = None, short: CornerMeasurements | None = None,
) -> Pass:  # fmt: skip
    """Give the corners predicted from ``pose``, measured in ``search_px`` windows of the
    full-resolution ``image`` (H, W), and the pose refitted to them (robust PnP).

    ``pred``, when given, is what ``pose`` predicts with ``predict_config`` (a pass before
    that kept its starting pose has it); ``short``, its corners as ``corners`` read them
    but without the long stretch (a pass from the same pose that stopped there has them:
    only the long stretch is read then).
    """
    if pred is None:
        pred = predict(camera, design, pose, predict_config)
    meas = short
    if meas is None:
        meas = refine_corners(image, pred.query, search_px, noise, corners)
    if corners.long_reach_px > 0:
        meas = _long_stretch(
            image, camera, design, pose, pred, meas, search_px, noise, corners, predict_config
        )
    residual = np.full(len(pred), np.inf)
    found = np.flatnonzero(meas.found)
    if len(found) < MIN_PNP_POINTS:
        return Pass(None, pred, meas, residual)
    new_pose, residual[found] = robust_pnp(
        camera, pred.points_world[found], meas.uv_px[found], pose, huber_px=huber_px
    )
    return Pass(new_pose, pred, meas, residual)
