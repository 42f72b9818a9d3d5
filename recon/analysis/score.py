"""Score an analysis against a scene's truth (truth.json): how close, and how honest the sigmas."""

from __future__ import annotations

import numpy as np

from recon.analysis.analyse import Analysis, sun_of
from recon.analysis.intercept import trace_intercept
from recon.analysis.module import fit_focal_length, rms
from recon.frame_fit import fit_frame
from recon.reconstruction import Reconstruction
from recon.transforms import Rigid3

_AXES = "xyz"


def true_facet_arrays(truth: dict, n_rows: int, n_cols: int) -> dict[str, np.ndarray]:
    """Give truth.json's facets as arrays (NaN for facets the truth lacks).

    Keys: canting_mrad, offset_mm (R, C, 3); corners_m (R, C, 4, 3).
    """
    out = {
        "canting_mrad": np.full((n_rows, n_cols, 3), np.nan),
        "offset_mm": np.full((n_rows, n_cols, 3), np.nan),
        "corners_m": np.full((n_rows, n_cols, 4, 3), np.nan),
    }
    for facet in truth["facets"]:
        r, c = int(facet["row"]), int(facet["col"])
        if not (0 <= r < n_rows and 0 <= c < n_cols):
            raise ValueError(f"truth names facet ({r}, {c}), which the design does not have")
        out["canting_mrad"][r, c] = [facet["canting_mrad"][a] for a in _AXES]
        out["offset_mm"][r, c] = [facet["offset_mm"][a] for a in _AXES]
        out["corners_m"][r, c] = facet["corners_m"]
    return out


def true_poses(
    centres_m: np.ndarray, canting_mrad: np.ndarray, offset_mm: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Give the poses of facets turned about their centres, then offset: (F, 3, 3), (F, 3)."""
    centres = centres_m.reshape(-1, 3)
    rotation = np.empty((len(centres), 3, 3))
    translation = np.empty((len(centres), 3))
    for f, (centre, cant, off) in enumerate(
        zip(centres, canting_mrad.reshape(-1, 3), offset_mm.reshape(-1, 3), strict=True)
    ):
        pose = Rigid3.from_rotvec(np.nan_to_num(cant) * 1e-3, np.zeros(3))
        rotation[f] = pose.rotation
        translation[f] = centre - pose.rotation @ centre + np.nan_to_num(off) * 1e-3
    return rotation, translation


def truth_in_fitted_frame(true: dict, design) -> tuple[dict, np.ndarray]:
    """Give the truth as an error-free reconstruction would report it.

    The trough frame of a measurement is fixed by fitting the corners to the design (the
    robust similarity of recon.frame_fit), so the facets' own errors tilt it a little: a
    common rotation and offset that no flight can observe without ground control. The same
    fit applied to the true corners gives the frame a perfect measurement would have; the
    true facets expressed in it are what the analysis should find.

    Returns
    -------
    dict
        canting_mrad, offset_mm (R, C, 3) and corners_m (R, C, 4, 3) in the fitted frame.
    rotation_rad : (3,) ndarray
        The fitted frame's rotation vector against the scene's frame (the gauge bias).
    """
    corners = true["corners_m"]
    ok = np.all(np.isfinite(corners), axis=-1)
    fit = fit_frame(
        np.where(ok[..., None], corners, np.nan).reshape(-1, 3), design.corners_m().reshape(-1, 3)
    )
    if not fit.success:
        return true, np.zeros(3)
    sim = fit.trough_from_recon
    centres = design.facet_centres_m()
    canting = np.full_like(true["canting_mrad"], np.nan)
    offset = np.full_like(true["offset_mm"], np.nan)
    rows, cols = true["canting_mrad"].shape[:2]
    for r in range(rows):
        for c in range(cols):
            if not np.all(np.isfinite(true["canting_mrad"][r, c])):
                continue
            rot = Rigid3.from_rotvec(true["canting_mrad"][r, c] * 1e-3, np.zeros(3)).rotation
            canting[r, c] = 1e3 * Rigid3(sim.rotation @ rot, np.zeros(3)).rotvec()
            moved = sim.apply(centres[r, c] + true["offset_mm"][r, c] * 1e-3)
            offset[r, c] = 1e3 * (moved - centres[r, c])
    out = {
        "canting_mrad": canting,
        "offset_mm": offset,
        "corners_m": sim.apply(corners.reshape(-1, 3)).reshape(corners.shape),
    }
    return out, Rigid3(sim.rotation, np.zeros(3)).rotvec()


def _slope(true: np.ndarray, measured: np.ndarray) -> float:
    """Give the least-squares slope of ``measured`` on ``true`` (any shape) about their
    means, over the entries where both are finite (NaN with fewer than three)."""
    both = np.isfinite(true) & np.isfinite(measured)
    if both.sum() < 3:
        return float("nan")
    t = true[both] - true[both].mean()
    m = measured[both] - measured[both].mean()
    return float(t @ m / (t @ t)) if t @ t > 0 else float("nan")


def score_against_truth(analysis: Analysis, reconstruction: Reconstruction, truth: dict) -> dict:
    """Give the accuracy of an analysis against the truth of its scene.

    Parameters
    ----------
    analysis : Analysis
        Of ``reconstruction``.
    reconstruction : Reconstruction
    truth : dict
        truth.json content (``facets[]`` with row, col, corners_m, canting_mrad, offset_mm).

    Returns
    -------
    dict
        ``canting_rmse_mrad`` {x, y, z}, ``canting_gain`` {x, y, z} (the least-squares
        slope of measured on true canting over the facets, about their means: 1 when the
        survey reads canting at its size, below when it reads it short, as where the gaps
        were too narrow for the blur, detect.sharpness), ``canting_z_score_rms`` (all
        axes; and per axis),
        ``offset_rmse_mm``, ``corners_rms_mm``, ``focal_length_error_mm`` (the same
        parabola fit on the measured corners and on the true ones where measured),
        ``intercept_error`` (measured-pose minus true-pose intercept factor, same rays),
        and counts. The truth is taken in the frame an error-free measurement would fit
        (:func:`truth_in_fitted_frame`); ``canting_rmse_mrad_scene_frame`` and
        ``frame_bias_mrad`` show what that frame differs by from the scene's own.
    """
    design = analysis.design
    scene_frame = true_facet_arrays(truth, design.n_rows, design.n_cols)
    true, frame_bias_rad = truth_in_fitted_frame(scene_frame, design)
    error = analysis.canting_mrad - true["canting_mrad"]
    error_scene = analysis.canting_mrad - scene_frame["canting_mrad"]
    z = error / analysis.canting_sigma_mrad
    offset_error = analysis.offset_mm - true["offset_mm"]
    corner_error_mm = 1e3 * np.linalg.norm(
        reconstruction.corners_trough_m - true["corners_m"], axis=-1
    )

    f_measured = analysis.module.best_fit_focal_length_m
    # The same weights on both sides, so that the difference is the corners' alone.
    seen = np.all(np.isfinite(reconstruction.corners_trough_m), axis=-1, keepdims=True)
    f_true, _, _ = fit_focal_length(
        np.where(seen, true["corners_m"], np.nan).reshape(-1, 3),
        reconstruction.corner_cov_trough_m2.reshape(-1, 3, 3),
    )

    config = analysis.config
    rotation, translation = true_poses(
        design.facet_centres_m(), true["canting_mrad"], true["offset_mm"]
    )
    true_trace = trace_intercept(
        design,
        rotation,
        translation,
        slope_error_mrad=config.slope_error_mrad,
        sun=sun_of(config),
        rays=config.rays,
        seed=config.seed,
    )
    intercept_error = analysis.module.intercept_factor - true_trace.module
    return {
        "canting_rmse_mrad": {a: rms(error[..., i]) for i, a in enumerate(_AXES)},
        "canting_gain": {
            a: _slope(true["canting_mrad"][..., i], analysis.canting_mrad[..., i])
            for i, a in enumerate(_AXES)
        },
        "canting_rmse_mrad_scene_frame": {a: rms(error_scene[..., i]) for i, a in enumerate(_AXES)},
        "frame_bias_mrad": {a: float(1e3 * frame_bias_rad[i]) for i, a in enumerate(_AXES)},
        "canting_z_score_rms": rms(z),
        "canting_z_score_rms_axes": {a: rms(z[..., i]) for i, a in enumerate(_AXES)},
        "canting_sigma_mean_mrad": {
            a: float(np.nanmean(analysis.canting_sigma_mrad[..., i])) for i, a in enumerate(_AXES)
        },
        "offset_rmse_mm": {a: rms(offset_error[..., i]) for i, a in enumerate(_AXES)},
        "corners_rms_mm": rms(corner_error_mm),
        "focal_length_error_mm": 1e3 * (f_measured - f_true),
        "focal_length_true_fit_m": f_true,
        "focal_length_vs_design_mm": 1e3 * (f_measured - design.focal_length_m),
        "intercept_factor": analysis.module.intercept_factor,
        "intercept_factor_true": true_trace.module,
        "intercept_error": intercept_error,
        "intercept_error_pct": 100.0 * intercept_error,
        "facets_scored": int(np.sum(np.isfinite(error[..., 1]))),
        "corners_scored": int(np.sum(np.isfinite(corner_error_mm))),
    }
