"""score_against_truth: zero on exact corners, the noise level on noisy ones."""

from __future__ import annotations

import numpy as np
import pytest

from recon.analysis import AnalysisConfig, analyse
from recon.analysis.score import score_against_truth, true_facet_arrays, truth_in_fitted_frame
from recon.analysis.simulate import corner_covariances, noisy_corners, reconstruction_from_corners
from recon.design import load_design
from scenes.config import ErrorsConfig
from scenes.facets import make_true_facets


def _truth(design, facets) -> dict:
    corners = facets.corners_m()
    return {
        "facets": [
            {
                "row": int(facets.rows[i]),
                "col": int(facets.cols[i]),
                "corners_m": corners[i].tolist(),
                "canting_mrad": dict(zip("xyz", facets.canting_mrad[i].tolist(), strict=True)),
                "offset_mm": dict(zip("xyz", facets.offset_mm[i].tolist(), strict=True)),
            }
            for i in range(len(facets))
        ]
    }


def test_score_is_zero_on_exact_corners_and_the_noise_on_noisy_ones() -> None:
    design = load_design("et150")
    errors = ErrorsConfig(canting_sigma_mrad=(1.0, 1.5, 0.3), offset_sigma_mm=(1.0, 1.0, 1.0))
    facets = make_true_facets(design, errors, np.random.default_rng(2))
    truth = _truth(design, facets)
    # A reconstruction's frame is its corners' fit to the design: the exact one is the
    # truth carried into the frame that fit gives.
    fitted, _ = truth_in_fitted_frame(
        true_facet_arrays(truth, design.n_rows, design.n_cols), design
    )
    true = fitted["corners_m"]
    config = AnalysisConfig(rays=40_000)
    rng = np.random.default_rng(3)
    cov = corner_covariances(true.shape[:-1], 0.5, 0.8, rng)

    exact = reconstruction_from_corners(design, true, cov)
    score = score_against_truth(analyse(exact, config), exact, truth)
    # The fitted frame has a scale (1 + 2e-5 here, from the facets' offsets), which the
    # rigid facet fits with anisotropic corner weights turn into a tilt of up to about
    # 0.01 mrad; the truth's canting takes the frame's rotation only.
    assert max(score["canting_rmse_mrad"].values()) < 0.01
    assert score["corners_rms_mm"] < 1e-9 and abs(score["focal_length_error_mm"]) < 1e-9
    assert score["intercept_error"] == pytest.approx(0.0, abs=1e-4)
    assert score["facets_scored"] == 28
    for axis in "xyz":
        assert score["canting_gain"][axis] == pytest.approx(1.0, abs=0.01)
    # Corners moved only half as far from the design as the facets are: canting read at
    # half its size (small angles), which the rmse alone does not tell from noise.
    half = design.corners_m() + 0.5 * (true - design.corners_m())
    short = reconstruction_from_corners(design, half, cov)
    score = score_against_truth(analyse(short, config), short, truth)
    for axis in "xy":
        assert score["canting_gain"][axis] == pytest.approx(0.5, abs=0.02)

    noisy = reconstruction_from_corners(design, noisy_corners(true, cov, rng), cov)
    score = score_against_truth(analyse(noisy, config), noisy, truth)
    assert 0.15 < score["canting_rmse_mrad"]["y"] < 0.7
    assert 0.8 < score["canting_gain"]["y"] < 1.2
    assert 0.6 < score["canting_z_score_rms"] < 1.4
    assert 0.6 < score["corners_rms_mm"] < 1.5
    assert abs(score["focal_length_error_mm"]) < 2.0
    assert abs(score["intercept_error"]) < 0.005
