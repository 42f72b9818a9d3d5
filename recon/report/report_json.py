"""report.json: DESIGN.md's minimum fields, and the whole analysis behind them."""

from __future__ import annotations

import dataclasses
import json

import numpy as np

from recon.analysis import Analysis
from recon.reconstruction import Reconstruction
from recon.report.jsonsafe import json_safe

_AXES = "xyz"

CONVENTIONS = {
    "frame": (
        "trough frame: x across the aperture, y along the focal line, z towards the receiver; "
        "placed by a robust similarity fit of all measured corners to the design, so canting "
        "and offsets are relative to the module as a whole (a common tilt of every facet "
        "shows as the module's pose, not as canting)"
    ),
    "facets": "rows across the aperture from -x, columns along +y, both from 0",
    "canting_mrad": (
        "rotation vector of the design facet onto the measured one, about the facet's design "
        "centre: +y lowers the facet's +x edge, +x raises its +y edge"
    ),
    "offset_mm": (
        "displacement of the facet centre; along z it includes the corners' share of any "
        "facet bending, which four corners cannot tell from an offset"
    ),
    "chord_slope_deviation_mrad": (
        "measured minus design angle of the chord from corner 0 to 1 (y_min edge) and 3 to 2 "
        "(y_max edge) in the x-z plane; positive: the +x end higher"
    ),
    "twist_mrad": "y_max edge minus y_min edge chord-slope deviation",
    "focus_deviation_mm": "2 x canting about y x r(x) at the facet centre; positive towards +x",
    "sigma": "1-sigma, propagated from the corner covariances",
}


def _xyz(values: np.ndarray) -> dict:
    return dict(zip(_AXES, np.asarray(values, float).tolist(), strict=True))


def facet_entry(analysis: Analysis, row: int, col: int) -> dict:
    """Give the report.json entry of facet (row, col)."""
    f = row * analysis.design.n_cols + col
    fit = analysis.fits[f]
    a = analysis
    fitted = fit.fitted
    return {
        "row": row,
        "col": col,
        "canting_mrad": _xyz(a.canting_mrad[row, col]),
        "canting_sigma_mrad": _xyz(a.canting_sigma_mrad[row, col]),
        "offset_mm": _xyz(a.offset_mm[row, col]),
        "offset_sigma_mm": _xyz(a.offset_sigma_mm[row, col]),
        "corners_reconstructed": int(a.corners_reconstructed[row, col]),
        "shape_residual_mm": a.shape_residual_mm[row, col],
        "shape_residual_noise_mm": a.shape_residual_noise_mm[row, col],
        "chi2": fit.chi2 if fit.dof > 0 else None,
        "dof": fit.dof,
        "chord_slope_deviation_mrad": dict(
            zip(
                ("y_min_edge", "y_max_edge"), a.chord_deviation_mrad[row, col].tolist(), strict=True
            )
        ),
        "chord_slope_deviation_sigma_mrad": dict(
            zip(
                ("y_min_edge", "y_max_edge"),
                a.chord_deviation_sigma_mrad[row, col].tolist(),
                strict=True,
            )
        ),
        "twist_mrad": a.twist_mrad[row, col],
        "twist_sigma_mrad": a.twist_sigma_mrad[row, col],
        "focus_deviation_mm": a.focus_deviation_mm[row, col],
        "focus_deviation_sigma_mm": a.focus_deviation_sigma_mm[row, col],
        "intercept_factor": a.intercept_factor[row, col] if fitted else None,
        "intercept_factor_ideal": a.intercept_factor_ideal[row, col],
        "correction": a.corrections[f],
        "reason": a.reasons[f] or None,
        "missing": list(fit.missing),
    }


def _weakly_linked(links: dict | None) -> dict:
    """Give the images of parts the data did not place: left out, or kept (report only)."""
    links = links or {}
    return {
        key: sorted({n for part in links.get(key, []) for n in part["images"]})
        for key in ("left_out", "weakly_linked_kept", "scale_from_design")
    }


def _images_used(reconstruction: Reconstruction) -> int:
    return int(sum(pose is not None for pose in reconstruction.cams_from_trough))


def report_dict(
    reconstruction: Reconstruction, analysis: Analysis, extra: dict | None = None
) -> dict:
    """Give the report.json content (JSON-safe: NaN is null).

    Parameters
    ----------
    reconstruction : Reconstruction
    analysis : Analysis
    extra : dict, optional
        Merged in at the top level (e.g. a score against truth).
    """
    m = analysis.module
    design = analysis.design
    stats = dict(reconstruction.stats)
    summary = {
        "images": len(reconstruction.image_names),
        "images_used": _images_used(reconstruction),
        "corners_reconstructed": reconstruction.n_corners_reconstructed,
        "images_weakly_linked": _weakly_linked(stats.get("weak_links")),
        "reprojection_rms_px": reconstruction.reprojection_rms_px,
        "canting_rms_mrad": m.canting_rms_mrad,
        "best_fit_focal_length_m": m.best_fit_focal_length_m,
        "best_fit_focal_length_sigma_m": m.best_fit_focal_length_sigma_m,
        "design_focal_length_m": design.focal_length_m,
        "facets": design.n_facets,
        "facets_measured": m.facets_measured,
        "canting_rms_axes_mrad": _xyz(m.canting_rms_axes_mrad),
        "sdx_chord_mrad": m.sdx_chord_mrad,
        "torsion_mrad_per_m": m.torsion_mrad_per_m,
        "intercept_factor": m.intercept_factor,
        "intercept_factor_ideal": m.intercept_factor_ideal,
        "intercept_loss": m.intercept_factor_ideal - m.intercept_factor,
    }
    out = {
        "summary": summary,
        "facets": [
            facet_entry(analysis, r, c) for r in range(design.n_rows) for c in range(design.n_cols)
        ],
        "module": {
            "best_fit_focal_length_m": m.best_fit_focal_length_m,
            "best_fit_focal_length_sigma_m": m.best_fit_focal_length_sigma_m,
            "column_rotation_y_mrad": m.column_rotation_y_mrad,
            "column_rotation_y_sigma_mrad": m.column_rotation_y_sigma_mrad,
            "torsion_mrad_per_m": m.torsion_mrad_per_m,
            "torsion_sigma_mrad_per_m": m.torsion_sigma_mrad_per_m,
            "canting_rms_mrad": m.canting_rms_mrad,
            "sdx_chord_mrad": m.sdx_chord_mrad,
            "intercept": {
                "factor": m.intercept_factor,
                "ideal": m.intercept_factor_ideal,
                "sigma": m.intercept_sigma,
                "facets_assumed_design": m.facets_assumed_design,
                "rays_per_facet": analysis.extras.get("rays_per_facet"),
                "receiver_diameter_m": design.absorber_diameter_m,
                "note": (
                    "Monte Carlo: sun on the optical axis, measured facet poses plus a Gaussian "
                    "slope error; receiver = absorber tube on the design focal line; no shading"
                ),
            },
        },
        "design": {
            "name": design.name,
            "focal_length_m": design.focal_length_m,
            "rows": design.n_rows,
            "cols": design.n_cols,
            "x_edges_m": design.x_edges_m,
            "y_edges_m": design.y_edges_m,
        },
        "analysis_config": dataclasses.asdict(analysis.config),
        "adjustment": {k: v for k, v in stats.items() if k != "colmap_check"},
        "colmap_check": stats.get("colmap_check"),
        "skipped_images": list(reconstruction.skipped_images),
        "conventions": CONVENTIONS,
    }
    if extra:
        out.update(extra)
    return json_safe(out)


def report_json_text(
    reconstruction: Reconstruction, analysis: Analysis, extra: dict | None = None
) -> str:
    """Give report.json's text."""
    return (
        json.dumps(report_dict(reconstruction, analysis, extra), indent=2, allow_nan=False) + "\n"
    )
