"""Ground truth for the facet analysis: exact on noise-free corners, two-sided bands on noisy."""

from __future__ import annotations

import numpy as np
import pytest

from recon.analysis import AnalysisConfig, analyse
from recon.analysis.chords import chord_slopes
from recon.analysis.facet_fit import fit_facet
from recon.analysis.focus import focus_deviation_mm, suggest_correction
from recon.analysis.module import fit_focal_length, torsion_slope
from recon.analysis.simulate import (
    corner_covariances,
    noisy_corners,
    reconstruction_from_corners,
)
from recon.design import load_design
from scenes.config import ErrorsConfig, FacetError
from scenes.facets import make_true_facets

FAST = AnalysisConfig(rays=20_000)


def _true(design, errors: ErrorsConfig, seed: int = 0):
    facets = make_true_facets(design, errors, np.random.default_rng(seed))
    return facets, facets.corners_m().reshape(design.n_rows, design.n_cols, 4, 3)


def test_perfect_trough_gives_zero_canting_and_the_ideal_intercept() -> None:
    design = load_design("et150")
    corners = design.corners_m()
    cov = corner_covariances(corners.shape[:-1], 0.5, 1.0, np.random.default_rng(1))
    analysis = analyse(reconstruction_from_corners(design, corners, cov), FAST)
    np.testing.assert_allclose(analysis.canting_mrad, 0.0, atol=1e-9)
    np.testing.assert_allclose(analysis.offset_mm, 0.0, atol=1e-9)
    np.testing.assert_allclose(analysis.shape_residual_mm, 0.0, atol=1e-9)
    np.testing.assert_allclose(analysis.chord_deviation_mrad, 0.0, atol=1e-9)
    np.testing.assert_array_equal(analysis.intercept_factor, analysis.intercept_factor_ideal)
    assert analysis.module.intercept_factor == analysis.module.intercept_factor_ideal
    assert analysis.module.best_fit_focal_length_m == pytest.approx(1.71, abs=1e-9)
    assert all(c.startswith("within") for c in analysis.corrections)
    assert analysis.module.facets_measured == design.n_facets


def test_injected_canting_comes_back_within_bands() -> None:
    design = load_design("et150")
    injected = {(0, 2): (0.0, 2.0, 0.0), (3, 5): (-2.0, 0.0, 0.0), (1, 1): (2.0, -2.0, 0.0)}
    errors = ErrorsConfig(
        offset_sigma_mm=(1.0, 1.0, 1.0),
        facet=tuple(FacetError(r, c, canting_mrad=v) for (r, c), v in injected.items()),
    )
    facets, true = _true(design, errors)
    rng = np.random.default_rng(7)
    z_scores = []
    for _ in range(6):
        cov = corner_covariances(true.shape[:-1], 0.5, 0.8, rng)
        rec = reconstruction_from_corners(design, noisy_corners(true, cov, rng), cov)
        analysis = analyse(rec, FAST)
        error = analysis.canting_mrad.reshape(-1, 3) - facets.canting_mrad
        sigma = analysis.canting_sigma_mrad.reshape(-1, 3)
        # Sigmas of 0.3-0.6 mrad from 0.5-0.8 mm corners: the noise is really there.
        assert 0.2 < sigma.mean() < 0.8
        assert np.all(np.abs(error) < 4.5 * sigma)
        for (r, c), value in injected.items():
            got = analysis.canting_mrad[r, c]
            assert np.all(np.abs(got - value) < 4.5 * analysis.canting_sigma_mrad[r, c])
        z_scores.append(error / sigma)
    z_rms = np.sqrt(np.mean(np.square(z_scores)))
    assert 0.75 < z_rms < 1.3, z_rms  # two-sided: the uncertainty is honest
    offset_error = analysis.offset_mm.reshape(-1, 3) - facets.offset_mm
    assert np.sqrt(np.mean(offset_error**2)) < 1.0


def test_fit_is_exact_on_noise_free_canting_and_offset() -> None:
    design = load_design("small")
    errors = ErrorsConfig(canting_sigma_mrad=(2.0, 2.0, 1.0), offset_sigma_mm=(3.0, 3.0, 3.0))
    facets, true = _true(design, errors, seed=3)
    cov = np.broadcast_to(np.eye(3) * 1e-6, (*true.shape, 3)).copy()
    analysis = analyse(reconstruction_from_corners(design, true, cov), FAST)
    np.testing.assert_allclose(analysis.canting_mrad.reshape(-1, 3), facets.canting_mrad, atol=1e-7)
    np.testing.assert_allclose(analysis.offset_mm.reshape(-1, 3), facets.offset_mm, atol=1e-7)


def test_missing_corners_fit_what_they_constrain() -> None:
    design = load_design("et150")
    canting = np.array([1.5, -2.0, 0.5])
    errors = ErrorsConfig(facet=(FacetError(1, 3, canting_mrad=tuple(canting)),))
    facets, true = _true(design, errors)
    f = 1 * design.n_cols + 3
    d = design.corners_m()[1, 3]
    centre = design.facet_centres_m()[1, 3]
    cov = np.broadcast_to(np.eye(3) * 1e-6, (4, 3, 3))

    three = true[1, 3].copy()
    three[2] = np.nan
    fit = fit_facet(d, centre, three, cov)
    np.testing.assert_allclose(fit.canting_mrad, canting, atol=1e-7)
    assert fit.n_corners == 3 and "corner 2 missing" in fit.missing[0]

    # Corners 0 and 3 form the x_min edge along y: rotation about y is not fixed.
    two = true[1, 3].copy()
    two[[1, 2]] = np.nan
    fit = fit_facet(d, centre, two, cov)
    assert np.isnan(fit.canting_mrad[1]) and np.isfinite(fit.canting_mrad[0])
    assert abs(fit.canting_mrad[0] - canting[0]) < 0.3
    assert any("about y" in m for m in fit.missing)

    one = np.full((4, 3), np.nan)
    one[0] = true[1, 3, 0]
    fit = fit_facet(d, centre, one, cov)
    assert np.all(np.isnan(fit.canting_mrad)) and np.all(np.isfinite(fit.offset_mm))

    none = fit_facet(d, centre, np.full((4, 3), np.nan), cov)
    assert not none.fitted and np.all(np.isnan(none.offset_mm)) and none.missing
    assert facets.canting_mrad[f, 1] == -2.0


def test_unmeasured_facet_keeps_nulls_and_a_reason() -> None:
    design = load_design("small")
    corners = design.corners_m()
    corners[1, 2] = np.nan
    cov = np.broadcast_to(np.eye(3) * 1e-6, (*corners.shape, 3)).copy()
    analysis = analyse(reconstruction_from_corners(design, corners, cov), FAST)
    assert np.all(np.isnan(analysis.canting_mrad[1, 2]))
    assert analysis.corners_reconstructed[1, 2] == 0
    assert "no corner" in analysis.reasons[1 * design.n_cols + 2]
    assert analysis.module.facets_assumed_design == 1


def test_chord_slopes_read_canting_about_y_and_twist() -> None:
    design = load_design("et150")
    errors = ErrorsConfig(facet=(FacetError(2, 1, canting_mrad=(0.0, 1.0, 0.0)),))
    _, true = _true(design, errors)
    d = design.corners_m().reshape(-1, 4, 3)
    cov = np.broadcast_to(np.eye(3) * 1e-6, (len(d), 4, 3, 3))
    chords = chord_slopes(d, true.reshape(-1, 4, 3), cov)
    f = 2 * design.n_cols + 1
    # Positive canting about y lowers the +x edge: the chord angle drops by the rotation.
    np.testing.assert_allclose(chords.deviation_mrad[f], [-1.0, -1.0], atol=1e-6)
    assert abs(chords.twist_mrad[f]) < 1e-6
    twisted = d.copy()
    twisted[f, 2, 2] += 1e-3  # raise corner 2 (x_max, y_max) by 1 mm
    chords = chord_slopes(d, twisted, cov)
    width = np.hypot(*(d[f, 2] - d[f, 3])[[0, 2]])
    assert chords.twist_mrad[f] > 0.9 / width
    assert chords.deviation_sigma_mrad[f, 0] == pytest.approx(np.sqrt(2) / width, rel=0.2)


def test_focus_deviation_is_twice_the_angle_times_the_distance() -> None:
    assert focus_deviation_mm(1.0, 0.0, 1.71) == pytest.approx(3.42)
    assert focus_deviation_mm(1.0, 2.885, 1.71) == pytest.approx(2 * (1.71 + 2.885**2 / 6.84))


def test_correction_says_which_edge_and_how_far() -> None:
    text = suggest_correction(
        np.array([0.0, 2.0, 0.0]), np.array([0.2, 0.2, 0.2]), 2.0, 1.5, 1.7, 8.0, 0.5, 2.0
    )
    assert text.startswith("raise the rim-side (+x) edge 3.0 mm")
    text = suggest_correction(
        np.array([0.0, -1.0, 0.0]), np.array([0.2, 0.2, 0.2]), -1.0, 1.5, 1.7, -4.0, 0.5, 2.0
    )
    assert text.startswith("lower the vertex-side (+x) edge 1.5 mm")
    text = suggest_correction(
        np.array([0.0, 1.0, 0.0]), np.array([0.8, 0.8, 0.8]), 1.0, 1.5, 1.7, 4.0, 0.5, 2.0
    )
    assert text.startswith("measure again")


def test_focal_length_is_free_in_the_fit() -> None:
    design = load_design("et150")
    x = design.corners_m()[..., 0].reshape(-1)
    points = np.stack([x, np.zeros_like(x), 0.002 + x**2 / (4 * 1.75)], axis=1)
    cov = np.broadcast_to(np.eye(3) * 1e-6, (len(x), 3, 3))
    focal, sigma, _ = fit_focal_length(points, cov)
    assert focal == pytest.approx(1.75, abs=1e-9) and sigma < 1e-3


def test_torsion_is_the_weighted_trend_even_with_one_column_far_surer() -> None:
    # Rotations exactly on a line: any weights give its slope. A column a billion times
    # surer than the rest (noise-free corners) once made the normal equations singular.
    y_m = np.array([0.85, 2.56, 4.27, 5.98, 7.69, 9.4, 11.11])
    rotation_mrad = 0.3 - 0.05 * y_m
    for sigma_mrad in (np.full(7, 0.05), np.array([1e-12, *np.full(6, 0.025)])):
        slope, sigma = torsion_slope(y_m, rotation_mrad, sigma_mrad)
        assert slope == pytest.approx(-0.05, abs=1e-9)
    # The sure column holds the line's point: the slope's sigma is that of a line through
    # it fitted to the others, 0.025 / sqrt(sum (y - y0)^2).
    _, sigma = torsion_slope(y_m, rotation_mrad, np.array([1e-12, *np.full(6, 0.025)]))
    assert sigma == pytest.approx(0.025 / np.sqrt(np.sum((y_m[1:] - y_m[0]) ** 2)), rel=1e-6)
    # Equal sigmas: the slope's sigma is that of ordinary least squares.
    _, sigma = torsion_slope(y_m, rotation_mrad, np.full(7, 0.05))
    assert sigma == pytest.approx(0.05 / np.sqrt(np.sum((y_m - y_m.mean()) ** 2)), rel=1e-9)
    # A column off the line pulls the trend by its weight.
    bent = rotation_mrad + np.array([0.1, 0, 0, 0, 0, 0, 0])
    slope_sure, _ = torsion_slope(y_m, bent, np.array([0.01, *np.full(6, 1.0)]))
    slope_loose, _ = torsion_slope(y_m, bent, np.array([1.0, *np.full(6, 0.01)]))
    assert abs(slope_loose + 0.05) < 1e-3 < abs(slope_sure + 0.05)


def test_config_rejects_unknown_keys_and_bad_values() -> None:
    assert AnalysisConfig.from_dict({"slope_error_mrad": 2.5}).slope_error_mrad == 2.5
    with pytest.raises(ValueError, match="slope_eror_mrad"):
        AnalysisConfig.from_dict({"slope_eror_mrad": 2.5})
    with pytest.raises(ValueError, match="sun"):
        AnalysisConfig(sun="square")
