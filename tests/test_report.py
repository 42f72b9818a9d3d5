"""report.json's contract fields, the heat map's facet layout, the standalone HTML page."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from detect.observations import Observations
from detect.sharpness import Sharpness
from recon.analysis import AnalysisConfig, analyse
from recon.analysis.simulate import reconstruction_from_corners
from recon.design import load_design
from recon.image_sharpness import flight_sharpness
from recon.report import write_outputs
from recon.report.plots import HEATMAPS, facet_grid
from recon.report.report_html import report_html, worst_facets
from recon.report.report_json import report_dict
from scenes.config import ErrorsConfig, FacetError
from scenes.facets import make_true_facets

FAST = AnalysisConfig(rays=20_000)


@pytest.fixture(scope="module")
def analysed():
    design = load_design("et150")
    errors = ErrorsConfig(
        facet=(
            FacetError(0, 2, canting_mrad=(0.0, 3.0, 0.0)),
            FacetError(3, 5, canting_mrad=(2.0, -2.5, 0.0)),
        )
    )
    facets = make_true_facets(design, errors, np.random.default_rng(0))
    corners = facets.corners_m().reshape(design.n_rows, design.n_cols, 4, 3)
    corners[1, 6] = np.nan  # one facet not seen
    cov = np.broadcast_to(np.eye(3) * 0.25e-6, (*corners.shape, 3)).copy()
    names = ("a.jpg", "b.jpg")
    obs = Observations(
        names,
        [0, 0, 1],
        [0, 0, 1],
        [0, 1, 2],
        [0, 1, 3],
        [[10, 20], [30, 40], [50, 60]],
        [1, 1, 1],
        ["t"] * 3,
    )
    rec = reconstruction_from_corners(
        design,
        corners,
        cov,
        image_names=names,
        observations=obs,
        residuals_px=np.array([[0.1, 0.2], [0.3, -0.1], [np.nan, np.nan]]),
        stats={"iterations": 5, "colmap_check": {"max_point_difference_mm": 0.01}},
    )
    rec.skipped_images.append({"image": "c.jpg", "reason": "no trough in view"})
    return rec, analyse(rec, FAST)


def test_report_json_has_the_design_md_fields(analysed) -> None:
    rec, analysis = analysed
    report = report_dict(rec, analysis)
    summary = report["summary"]
    for key in (
        "images",
        "images_used",
        "corners_reconstructed",
        "reprojection_rms_px",
        "canting_rms_mrad",
        "best_fit_focal_length_m",
    ):
        assert key in summary
    assert summary["images"] == 2 and summary["corners_reconstructed"] == 27 * 4
    assert len(report["facets"]) == 28
    entry = report["facets"][2]
    assert (entry["row"], entry["col"]) == (0, 2)
    assert entry["canting_mrad"]["y"] == pytest.approx(3.0, abs=1e-6)
    assert set(entry["canting_mrad"]) >= {"x", "y"}
    assert set(entry["offset_mm"]) == {"x", "y", "z"}
    assert entry["corners_reconstructed"] == 4
    assert "raise" in entry["correction"]
    missing = report["facets"][1 * 7 + 6]
    assert missing["canting_mrad"]["x"] is None and missing["offset_mm"]["z"] is None
    assert missing["corners_reconstructed"] == 0 and missing["reason"]
    assert report["skipped_images"] == [{"image": "c.jpg", "reason": "no trough in view"}]
    assert report["colmap_check"] == {"max_point_difference_mm": 0.01}
    assert report["adjustment"] == {"iterations": 5}
    json.dumps(report, allow_nan=False)  # strict JSON: no NaN


def test_heat_map_layout_follows_the_design(analysed) -> None:
    _, analysis = analysed
    design = analysis.design
    grid = facet_grid(analysis, "canting_y")
    assert grid.shape == (design.n_rows, design.n_cols)  # rows across, columns along
    assert grid[0, 2] == pytest.approx(3.0, abs=1e-6)  # row 0 is the -x row
    assert grid[3, 5] == pytest.approx(-2.5, abs=1e-6)
    assert facet_grid(analysis, "canting_x")[3, 5] == pytest.approx(2.0, abs=1e-6)
    centres = design.facet_centres_m()
    assert centres[0, 2, 0] < 0 and centres[3, 5, 0] > 0 and centres[0, 5, 1] > centres[0, 2, 1]
    for name in HEATMAPS:  # the unseen facet is blank in every map
        g = facet_grid(analysis, name)
        assert g.shape == (4, 7) and np.isnan(g[1, 6]) and np.isfinite(g[0, 2])
    focus = facet_grid(analysis, "focus_deviation")
    assert focus[0, 2] > 0 and focus[3, 5] < 0
    with pytest.raises(ValueError, match="unknown"):
        facet_grid(analysis, "colour")


def test_worst_facets_come_first(analysed) -> None:
    _, analysis = analysed
    assert worst_facets(analysis, 2) == [(0, 2), (3, 5)]


def test_html_is_standalone_and_shows_pixel_errors_with_truth(analysed) -> None:
    rec, analysis = analysed
    truth = {"clicked": [{"image": "a.jpg", "row": 0, "col": 0, "corner": 0, "u": 13, "v": 24}]}
    page = report_html(rec, analysis, truth)
    assert "http://" not in page and "https://" not in page and "<script" not in page
    assert page.count("data:image/png;base64,") == 4
    assert "Pixel error" in page and "1 observations with a reference" in page
    assert "c.jpg" in page and "no trough in view" in page
    assert report_html(rec, analysis).count("data:image/png;base64,") == 3
    # truth.json's per-image corners serve as reference points too.
    corners = [{"row": 0, "col": 1, "corner": 1, "u": 30, "v": 43, "visible": True}]
    page = report_html(rec, analysis, {"images": [{"image": "a.jpg", "corners": corners}]})
    assert "1 observations with a reference" in page


def test_html_says_what_the_narrow_gaps_did(analysed) -> None:
    rec, analysis = analysed
    assert "none (no column gap" in report_html(rec, analysis)
    gaps = {"pairs": 729, "corners_solved_again": 112, "chains": 8, "chains_without_anchor": 2}
    page = report_html(dataclasses.replace(rec, stats={**rec.stats, "gaps": gaps}), analysis)
    assert "112 corners in 8 chains, from 729 pairs" in page
    assert "2 chains without an anchor" in page


def test_html_opens_with_the_warning_of_gaps_too_narrow_for_the_blur(analysed) -> None:
    rec, analysis = analysed

    def image(ratio: float) -> Sharpness:
        return Sharpness(blur_px=1.7, narrow_gap_px=1.7 * ratio, gap_to_blur=ratio, corners=50)

    sharp = flight_sharpness({"a.jpg": image(4.0)})
    page = report_html(rec, analysis, None, sharp)
    assert "4.0 times the blur" in page and "Warning:" not in page and "Note:" not in page
    assert "Images too blurred" not in page
    blurred = flight_sharpness({"a.jpg": image(1.1), "b.jpg": image(1.2), "c.jpg": image(3.0)})
    page = report_html(rec, analysis, None, blurred)
    assert page.index("Warning: the facet gaps are 1.2 times") < page.index("<table")
    # The images to take again, the blurriest first, and only those.
    table = page[page.index("Images too blurred") :]
    assert table.index("a.jpg") < table.index("b.jpg") and "c.jpg" not in table
    assert "not measured" in report_html(rec, analysis)


def test_write_outputs_writes_every_file_and_no_temporaries(analysed, tmp_path: Path) -> None:
    rec, analysis = analysed
    write_outputs(tmp_path / "out", rec, analysis, extra={"score": {"a": 1.0}})
    names = sorted(p.name for p in (tmp_path / "out").iterdir())
    expected = ["corners.csv", "corners.ply", "facets.glb", "facets.ply", "report.html"]
    assert names == sorted([*expected, "report.json"])
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["score"] == {"a": 1.0}
