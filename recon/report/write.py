"""Write every output of an analysis into a folder, each file atomically."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from recon.analysis import Analysis
from recon.files import write_atomic
from recon.frame_fit import corners_csv
from recon.reconstruction import Reconstruction
from recon.report.export_mesh import corners_ply_bytes, facets_glb_bytes, facets_ply_bytes
from recon.report.report_html import report_html
from recon.report.report_json import report_json_text

log = logging.getLogger(__name__)


def corners_csv_text(reconstruction: Reconstruction) -> str:
    """Give corners.csv: row,col,corner,x,y,z,sigma_mm,views (missing corners left out)."""
    n_rows, n_cols = reconstruction.corners_trough_m.shape[:2]
    keys = np.stack(np.unravel_index(np.arange(n_rows * n_cols * 4), (n_rows, n_cols, 4)), axis=1)
    return corners_csv(
        keys,
        reconstruction.corners_trough_m.reshape(-1, 3),
        reconstruction.corner_sigma_mm().reshape(-1),
        reconstruction.corner_views.reshape(-1),
    )


def write_outputs(
    out_dir: Path,
    reconstruction: Reconstruction,
    analysis: Analysis,
    truth: dict | None = None,
    extra: dict | None = None,
) -> None:
    """Write report.json, report.html, corners.csv, corners.ply, facets.ply, facets.glb.

    Parameters
    ----------
    out_dir : Path
        Created if missing.
    reconstruction : Reconstruction
    analysis : Analysis
        Of ``reconstruction`` (:func:`recon.analysis.analyse`).
    truth : dict, optional
        truth.json content or ``{"clicked": [...]}``: adds the pixel-error histogram.
    extra : dict, optional
        Merged into report.json at the top level (e.g. a score against truth).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    outputs: dict[str, bytes | str] = {
        "report.json": report_json_text(reconstruction, analysis, extra),
        "report.html": report_html(reconstruction, analysis, truth, (extra or {}).get("sharpness")),
        "corners.csv": corners_csv_text(reconstruction),
        "corners.ply": corners_ply_bytes(reconstruction),
        "facets.ply": facets_ply_bytes(analysis),
        "facets.glb": facets_glb_bytes(analysis),
    }
    for name, data in outputs.items():
        write_atomic(out_dir / name, data)
    log.info("wrote %s to %s", ", ".join(outputs), out_dir)
