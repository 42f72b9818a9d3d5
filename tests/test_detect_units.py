"""Pieces of detection on synthetic data with exact answers: edge models, robust PnP,
confidence, the coarse search's box count, and the quicker forms of medians, sampling and
the structure tensor against the computations they replace."""

from __future__ import annotations

import warnings
from dataclasses import replace

import cv2
import numpy as np
import pytest
from scipy.special import erf

from detect.confidence import (
    WEIGHT_FIELDS,
    ConfidenceConfig,
    corner_confidence,
    facet_agreement_px,
)
from detect.corners import (
    CornerConfig,
    CornerMeasurements,
    CornerQuery,
    _clear_reach_px,
    _nanmedian_rows,
    better_reading,
    refine_corners,
)
from detect.edge_fit import (
    EdgeFitConfig,
    _Step,
    fit_edge_models,
    fit_window,
    fit_window_profiles,
    linear_lut,
    sample_linear,
)
from detect.precision import PrecisionConfig, corner_sigma_px
from detect.preprocess import _structure_tensor_at, median_u8
from detect.quadrants import ContourConfig, contour_corners
from detect.subpixel import (
    REMAP_MAX,
    ProfileConfig,
    measure_gap_lines,
    measure_steps,
    remap,
    row_median,
    sample_profiles,
)
from recon.camera import Camera
from recon.coarse_pose import _box_count
from recon.design import load_design
from recon.predict import PredictConfig, corner_edges_world, predict
from recon.robust_pnp import robust_pnp
from recon.transforms import Rigid3, look_at


def _linear_gap_profiles(
    edge: np.ndarray, width: float | np.ndarray, sigma: float, s: np.ndarray
) -> np.ndarray:
    """Linear profiles (M, S) across a blurred gap at ``edge`` (M,) of ``width`` (a scalar
    or (M,)): facet 0.6, gap 0.1, next facet 0.45."""

    def step(at: np.ndarray) -> np.ndarray:
        return 0.5 * (1 + erf((s[None, :] - at[:, None]) / (np.sqrt(2) * sigma)))

    linear = 0.6 * (1 - step(edge)) + 0.1 * (step(edge) - step(edge + width))
    linear += 0.45 * step(edge + width)
    return linear


def _gap_profiles(
    edge: np.ndarray, width: float, sigma: float, s: np.ndarray, gamma: float
) -> np.ndarray:
    """Encoded profiles across a blurred gap (:func:`_linear_gap_profiles`)."""
    return np.round(255 * _linear_gap_profiles(edge, width, sigma, s) ** (1 / gamma)) / 255


@pytest.mark.parametrize("noise", [0.0, 0.02])
def test_a_line_is_no_step_and_a_step_no_line(noise):
    # The column test's evidence (recon.column_check): a grid a column off predicts a gap
    # on the module's rim and a rim on a gap; each must not pass for the other.
    rng = np.random.default_rng(1)
    s = np.arange(-12.0, 14.0, 0.25)
    edge = rng.uniform(-1.5, 1.5, 40)
    sigma = 1.6  # blur (px) wider than the gap, as et150-hard's
    config = ProfileConfig()

    def blurred_step(at: np.ndarray) -> np.ndarray:
        return 0.5 * (1 + erf((s[None, :] - at[:, None]) / (np.sqrt(2) * sigma)))

    gap = 2.0
    line = 200 - 150 * (blurred_step(edge) - blurred_step(edge + gap))  # dark line
    bright = 60 + 120 * (blurred_step(edge) - blurred_step(edge + gap))  # lit ground
    step = 200 - 120 * blurred_step(edge)  # mirror, then ground
    stair = 200 - 60 * blurred_step(edge) - 60 * blurred_step(edge + gap)  # no line
    noisy = [p + rng.normal(0.0, noise * 255, p.shape) for p in (line, bright, step, stair)]
    line, bright, step, stair = noisy
    widths = np.full(len(edge), gap)

    def gap_shows(profiles):
        return (measure_gap_lines(profiles, s, widths, 4.0, config).shown_contrast > 0).mean()

    assert gap_shows(line) > 0.95 and gap_shows(bright) > 0.95
    assert gap_shows(step) < 0.05 and gap_shows(stair) < 0.05
    # A step's height between its levels: the step's own (120), none on a line's flank.
    assert np.median(measure_steps(step, s, 4.0, config).shown_contrast) > 100
    assert np.median(measure_steps(line, s, 4.0, config).shown_contrast) < 20
    # The shape is a word on the ids only: the edges are found as before.
    assert measure_gap_lines(step, s, widths, 4.0, config).valid.mean() > 0.95


def test_gap_model_finds_both_edges_in_linear_light():
    rng = np.random.default_rng(0)
    edge = rng.uniform(-1.0, 1.0, 50)
    s = np.arange(-10, 14, 0.5)
    encoded = _gap_profiles(edge, 2.6, 0.9, s, gamma=2.2)
    start = edge + rng.uniform(-0.5, 0.5, 50)
    fit = fit_edge_models(encoded**2.2, s, start, start + 3.0, None, config=EdgeFitConfig())
    assert fit.ok.all()
    err = np.abs(fit.edge_px - edge)
    assert np.median(err) < 0.02
    assert np.median(np.abs(fit.far_edge_px - (edge + 2.6))) < 0.03
    # Read in encoded values (the tone curve not undone), the same gap fits biased.
    wrong = fit_edge_models(encoded, s, start, start + 3.0, None, config=EdgeFitConfig())
    assert np.median(np.abs(wrong.edge_px - edge)) > 0.05


def test_width_prior_holds_a_gap_narrower_than_the_blur():
    # A 2 px gap under a 1.6 px blur: width and depth trade, and a free width wanders.
    rng = np.random.default_rng(7)
    edge = rng.uniform(-1.0, 1.0, 200)
    width = 2.0 + rng.normal(0.0, 0.3, 200)  # true gaps about the design's 2 px
    s = np.arange(-10, 14, 0.5)
    linear = _linear_gap_profiles(edge, width, 1.6, s) + rng.normal(0.0, 0.01, (200, len(s)))
    start = edge + rng.uniform(-0.5, 0.5, 200)
    fit = fit_edge_models(linear, s, start, start + 2.0, None, EdgeFitConfig())
    err = np.abs(fit.edge_px - edge)
    assert fit.ok.mean() > 0.97
    assert 0.03 < np.median(err) < 0.2  # the true widths differ from the prior's: not 0
    free = fit_edge_models(
        linear, s, start, start + 2.0, None, EdgeFitConfig(width_prior_share=0.0)
    )
    assert np.median(np.abs(free.edge_px - edge)) > 0.35


def test_step_model_is_unbiased():
    rng = np.random.default_rng(1)
    edge = rng.uniform(-1.0, 1.0, 40)
    s = np.arange(-10, 10, 0.5)
    linear = 0.2 + 0.5 * (1 - 0.5 * (1 + erf((s[None, :] - edge[:, None]) / (np.sqrt(2) * 1.2))))
    linear += rng.normal(0, 0.002, linear.shape)
    fit = fit_edge_models(linear, s, edge + 0.4, None)
    assert fit.ok.all()
    assert 0.0 < np.median(np.abs(fit.edge_px - edge)) < 0.03  # noisy: never exactly 0
    assert np.allclose(np.median(fit.sigma_px), 1.2, atol=0.1)


def test_moved_step_from_its_series_equals_erf():
    # The fit's finite differences move an edge by 1e-3 px or the blur by 1e-3 in log:
    # the series must give the moved step as erf does, or the differences would differ.
    s = np.arange(-12.0, 16.0, 0.5)[None, :]
    for sigma, tol in ((0.05, 1e-11), (0.2, 1e-13), (1.0, 1e-13), (4.0, 1e-13)):
        centre, sig = np.array([[0.37]]), np.array([[sigma]])
        step = _Step.at(s, centre, sig, np.ones_like(s))
        moved_edge = _Step.at(s, centre + 1e-3, sig, np.ones_like(s)).phi
        assert np.abs(step.moved(1e-3 / sig) - moved_edge).max() < tol
        moved_blur = _Step.at(s, centre, sig * np.exp(1e-3), np.ones_like(s)).phi
        assert np.abs(step.blurred(1.0 - np.exp(-1e-3)) - moved_blur).max() < tol


def test_profiles_left_once_converged_end_where_iterating_on_would_leave_them():
    # Narrow gaps under blur and noise (some settle in three steps, some need all eight):
    # a profile left once its step falls below converged_step ends within 2e-4 px of where
    # all eight iterations take it (three leave some 0.4 px short); a looser threshold
    # ends farther.
    rng = np.random.default_rng(11)
    edge = rng.uniform(-1.0, 1.0, 300)
    width = 2.5 + rng.normal(0.0, 0.4, 300)
    s = np.arange(-10, 14, 0.5)
    linear = _linear_gap_profiles(edge, width, 1.2, s) + rng.normal(0.0, 0.02, (300, len(s)))
    start = edge + rng.uniform(-0.7, 0.7, 300)
    every = fit_edge_models(linear, s, start, start + 2.5, None, EdgeFitConfig(converged_step=0.0))
    left = fit_edge_models(linear, s, start, start + 2.5, None, EdgeFitConfig())
    loose = fit_edge_models(linear, s, start, start + 2.5, None, EdgeFitConfig(converged_step=0.05))
    assert np.array_equal(every.ok, left.ok)
    both = every.ok & left.ok
    assert np.abs(left.edge_px - every.edge_px)[both].max() < 2e-4
    assert np.abs(left.far_edge_px - every.far_edge_px)[both].max() < 2e-4
    assert np.abs(loose.edge_px - every.edge_px)[both].max() > 1e-3  # the test can tell


def test_fit_from_window_samples_equals_fit_from_whole_profiles():
    rng = np.random.default_rng(3)
    image = rng.integers(0, 256, (60, 80)).astype(np.uint8)
    centres = rng.uniform(15, 45, (30, 2))
    angle = rng.uniform(0, 2 * np.pi, 30)
    normals = np.column_stack([np.cos(angle), np.sin(angle)])
    s = np.arange(-9.0, 16.0, 0.5)
    lut = linear_lut(2.2)
    whole = sample_linear(image, centres, normals, s, lut)
    start = rng.uniform(-1.0, 1.0, 30)
    window = fit_window(s, start, start + 2.0, None)
    own = sample_linear(image, centres, normals, s[window.index], lut)
    assert np.array_equal(own, np.take_along_axis(whole, window.index, axis=1))
    a = fit_edge_models(whole, s, start, start + 2.0, None)
    b = fit_window_profiles(own, s, window, start, start + 2.0)
    assert np.array_equal(a.edge_px, b.edge_px, equal_nan=True)
    assert np.array_equal(a.ok, b.ok)


def test_run_medians_equal_numpys_masked_median():
    # A step's side levels (detect.subpixel._level_step): runs of any length per row.
    from detect.subpixel import _run_median_at

    rng = np.random.default_rng(0)
    values = rng.normal(size=(500, 40))
    mask = np.zeros(values.shape, bool)
    for row in mask:
        first = rng.integers(0, 40)
        row[first : rng.integers(first, 41)] = True
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # rows with no run: NaN
        expected = np.nanmedian(np.where(mask, values, np.nan), axis=1)
    got = _run_median_at(values, np.argmax(mask, axis=1), mask.sum(axis=1))
    np.testing.assert_array_equal(got, expected)


def test_band_runs_count_what_masks_of_the_offsets_count():
    # The gap lines' and step levels' windows (detect.subpixel) are found as runs of each
    # row's band by a search: they must count exactly the samples a mask of s - centre
    # against each bound counts, centres and bounds on samples included.
    from detect.subpixel import _band_extent, _band_runs

    rng = np.random.default_rng(3)
    s = np.arange(-12.0, 19.0 + 1e-9, 0.25)
    centre = np.concatenate([rng.uniform(-14.0, 21.0, 3000), rng.choice(s, 1000)])
    reach = rng.uniform(0.0, 9.0, len(centre))
    first, count = _band_extent(s, centre, reach)
    bounds = [(-reach, False), (rng.choice([-2.5, 0.0, 0.75], len(centre)), True), (reach, True)]
    got = _band_runs(s, centre, first, count, bounds)
    band = np.arange(len(s))[None, :]
    in_band = (band >= first[:, None]) & (band < (first + count)[:, None])
    rel = s[None, :] - centre[:, None]
    for k, (bound, inclusive) in enumerate(bounds):
        below = rel <= bound[:, None] if inclusive else rel < bound[:, None]
        np.testing.assert_array_equal(got[k], (below & in_band).sum(axis=1))


@pytest.mark.parametrize("lines", [1, 5, 257, 258])
def test_strip_means_of_8_bit_samples_are_the_means_of_the_profiles(lines):
    # Summed as integers where 16 bits hold them (257 lines of 255), by float32 beyond.
    from detect.subpixel import sample_profiles, sample_strip_means

    rng = np.random.default_rng(lines)
    image = rng.integers(0, 256, (80, 90)).astype(np.uint8)
    centres = rng.uniform(-5.0, 95.0, (7, lines, 2))  # some strips leave the image
    normals = np.broadcast_to([0.6, 0.8], centres.shape)
    s = np.arange(-6.0, 6.0 + 1e-9, 0.25)
    profiles = sample_profiles(image, centres.reshape(-1, 2), normals.reshape(-1, 2), s)
    expected = profiles.reshape(7, lines, -1).mean(axis=1)
    np.testing.assert_array_equal(sample_strip_means(image, centres, normals, s), expected)


def test_row_medians_equal_numpys():
    # The sorts that replace np.median and np.nanmedian must give their values exactly:
    # odd and even rows, ties, NaN, float32 and float64.
    rng = np.random.default_rng(4)
    for trial in range(60):
        m, n = rng.integers(1, 30), rng.integers(1, 20)
        values = np.round(rng.normal(size=(m, n)) * (3 if trial % 2 else 1000)) / 3
        values = values.astype(np.float32 if trial % 3 else np.float64)
        values[rng.random((m, n)) < 0.15 * (trial % 4)] = np.nan
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # rows of NaN alone
            expected = np.nanmedian(values.astype(np.float64), axis=1)
        assert np.array_equal(row_median(values), np.median(values, axis=1), equal_nan=True)
        assert np.array_equal(_nanmedian_rows(values.astype(np.float64)), expected, equal_nan=True)
    for n in (1, 2, 5, 1000, 1001):
        codes = rng.integers(0, 256, n).astype(np.uint8)
        assert median_u8(codes) == np.median(codes)


def test_profiles_outside_the_image_are_missing_sample_by_sample():
    # Only profiles with an end outside the image are checked sample by sample: the
    # others lie between their ends. Every sample outside must still be NaN, and every
    # one inside the bilinear value.
    rng = np.random.default_rng(5)
    image = rng.integers(0, 256, (40, 50)).astype(np.uint8)
    centres = np.vstack([rng.uniform(-5, 55, (200, 2)), [[0.0, 0.0], [49.0, 39.0]]])
    angle = rng.uniform(0, 2 * np.pi, len(centres))
    normals = np.column_stack([np.cos(angle), np.sin(angle)])
    s = np.arange(-6.0, 6.01, 0.5)
    x = centres[:, 0:1] + s * normals[:, 0:1]
    y = centres[:, 1:2] + s * normals[:, 1:2]
    outside = (x < 0) | (y < 0) | (x > 49) | (y > 39)
    lut = linear_lut(2.2)
    for values in (
        sample_profiles(image, centres, normals, s),
        sample_linear(image, centres, normals, s, lut),
    ):
        assert np.array_equal(np.isnan(values), outside)
    x0 = np.clip(np.floor(x), 0, 48).astype(int)
    y0 = np.clip(np.floor(y), 0, 38).astype(int)
    fx, fy = x - x0, y - y0
    v = lut[image]
    direct = (v[y0, x0] * (1 - fx) + v[y0, x0 + 1] * fx) * (1 - fy)
    direct += (v[y0 + 1, x0] * (1 - fx) + v[y0 + 1, x0 + 1] * fx) * fy
    linear = sample_linear(image, centres, normals, s, lut)
    assert np.array_equal(linear[~outside], direct[~outside])


def test_more_profiles_than_remap_takes_are_sampled_alike():
    # cv2.remap refuses maps of SHRT_MAX rows or more (three modules in view want 50,000
    # profiles): they are sampled in blocks, each profile as it is alone.
    rng = np.random.default_rng(6)
    image = rng.integers(0, 256, (60, 70)).astype(np.uint8)
    n = REMAP_MAX + 1234
    centres = rng.uniform(5, 55, (n, 2))
    angle = rng.uniform(0, 2 * np.pi, n)
    normals = np.column_stack([np.cos(angle), np.sin(angle)])
    s = np.arange(-3.0, 3.01, 0.5)
    whole = sample_profiles(image, centres, normals, s)
    assert whole.shape == (n, len(s))
    for rows in (slice(0, 100), slice(REMAP_MAX - 50, REMAP_MAX + 50), slice(n - 100, n)):
        np.testing.assert_array_equal(
            whole[rows], sample_profiles(image, centres[rows], normals[rows], s)
        )
    # And columns beyond the limit too.
    maps = rng.uniform(0, 59, (2, 3, REMAP_MAX + 10)).astype(np.float32)
    wide = remap(image, maps[0], maps[1], cv2.INTER_LINEAR)
    np.testing.assert_array_equal(
        wide[:, -20:], cv2.remap(image, maps[0][:, -20:], maps[1][:, -20:], cv2.INTER_LINEAR)
    )


def test_remap_in_blocks_of_rows_and_columns_is_remap(monkeypatch):
    # With a block of 7, a 23 x 18 map is read in 4 x 3 blocks: each sample as cv2.remap
    # gives it in one go.
    import detect.subpixel as subpixel

    rng = np.random.default_rng(7)
    image = rng.integers(0, 256, (30, 40)).astype(np.uint8)
    maps = rng.uniform(-2, 41, (2, 23, 18)).astype(np.float32)
    whole = cv2.remap(image, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    monkeypatch.setattr(subpixel, "REMAP_MAX", 7)
    blocks = subpixel.remap(
        image, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT
    )
    np.testing.assert_array_equal(blocks, whole)


def test_structure_tensor_on_a_band_of_rows_equals_the_whole_pictures():
    rng = np.random.default_rng(6)
    blurred = cv2.GaussianBlur(rng.integers(0, 256, (120, 160)).astype(np.uint8), (0, 0), 1.0)
    gx = cv2.Sobel(blurred, cv2.CV_32F, 1, 0)
    gy = cv2.Sobel(blurred, cv2.CV_32F, 0, 1)
    whole = [cv2.GaussianBlur(p, (0, 0), 2.0) for p in (gx * gx, gy * gy, gx * gy)]
    for rows, cols in (((30, 70), (40, 90)), ((0, 5), (0, 160)), ((100, 120), (150, 160))):
        row = rng.integers(*rows, 50)
        col = rng.integers(*cols, 50)
        for got, want in zip(_structure_tensor_at(blurred, row, col), whole, strict=True):
            assert np.array_equal(got, want[row, col])


def test_robust_pnp_ignores_outliers():
    rng = np.random.default_rng(2)
    camera = Camera(width=1600, height=1200, fx=1250.0, fy=1250.0, cx=800.0, cy=600.0, k1=-0.04)
    truth = look_at(np.array([0.3, -0.2, 3.0]), np.zeros(3), np.array([0.0, 1.0, 0.0]))
    points = np.column_stack([rng.uniform(-0.8, 0.8, 40), rng.uniform(0, 1.8, 40), np.zeros(40)])
    points[:, 2] = points[:, 0] ** 2 / 2.0
    uv = camera.project_world(points, truth) + rng.normal(0, 0.1, (40, 2))
    uv[:6] += rng.uniform(5, 15, (6, 2))  # six corners misread by shadows
    start = Rigid3.from_rotvec(np.array([0.01, -0.01, 0.005]), np.array([0.02, 0.0, 0.03])) * truth
    pose, residual = robust_pnp(camera, points, uv, start)
    assert pose is not None
    moved = np.linalg.norm(
        camera.project_world(points, pose) - camera.project_world(points, truth), axis=1
    )
    assert moved.max() < 0.2
    assert (residual[:6] > 4).all() and np.median(residual[6:]) < 0.2


def test_confidence_falls_with_disagreement_residual_and_narrow_gaps():
    n = 4
    agreement = np.array([0.1, 0.5, 1.0, 1.5])
    conf = corner_confidence(
        agreement, np.full(n, 0.1), np.full(n, 30.0), np.full(n, 0.15), np.full(n, 3.0),
        np.ones(n, bool),
    )  # fmt: skip
    assert np.all(np.diff(conf) < 0)
    assert conf[0] > 0.9 and conf[-1] < 0.5
    base = (np.full(n, 0.1), np.full(n, 0.1), np.full(n, 30.0), np.full(n, 0.15))
    rough = corner_confidence(base[0], np.array([0.05, 0.2, 0.4, 0.8]), *base[2:],
                              np.full(n, 3.0), np.ones(n, bool))  # fmt: skip
    assert np.all(np.diff(rough) < 0)
    # Gaps narrower than the blur: less sure; beyond the range, no surer.
    ratio = np.array([0.25, 1.0, 2.0, 5.0])
    narrow = corner_confidence(*base, ratio, np.ones(n, bool))
    assert np.all(np.diff(narrow) > 0)
    assert corner_confidence(*base, ratio * 4.0, np.ones(n, bool))[-1] == narrow[-1]
    # A corner beside no gap (NaN) counts as the image's median gap over blur.
    mixed = corner_confidence(*base, np.array([np.nan, 1.0, 2.0, 5.0]), np.ones(n, bool))
    assert mixed[0] == pytest.approx(narrow[2])
    # With no word on it in the whole call, the fit data's median (3).
    unknown = corner_confidence(*base, np.full(n, np.nan), np.ones(n, bool))
    np.testing.assert_allclose(unknown, corner_confidence(*base, np.full(n, 3.0), np.ones(n, bool)))
    assert corner_confidence(*(np.zeros(1),) * 5, np.zeros(1, bool))[0] == 0.0


def test_precision_is_the_error_its_model_confidence_implies():
    # Read as a probability of lying within 0.5 px, the precision model's score gives
    # p = 1 / (1 + exp(-z)); its sigma is the normal error of that share within 0.5 px.
    n = 5
    evidence_ = (
        np.array([0.05, 0.2, 0.5, 1.0, 1.4]), np.array([0.05, 0.1, 0.3, 0.5, 0.9]),
        np.array([40.0, 20.0, 8.0, 3.0, 1.5]), np.array([0.08, 0.1, 0.3, 0.8, 2.0]),
        np.full(n, np.nan),
    )  # fmt: skip
    found = np.ones(n, bool)
    sigma = corner_sigma_px(*evidence_, found)
    config = PrecisionConfig()
    as_confidence = ConfidenceConfig(**{f: getattr(config, f) for f in WEIGHT_FIELDS})
    p = corner_confidence(*evidence_, found, as_confidence)
    np.testing.assert_allclose(1.0 - np.exp(-0.125 / sigma**2), p, rtol=1e-9)
    assert np.all(np.diff(sigma) > 0) and sigma[0] < 0.2 and sigma[-1] > 0.5
    # No gap-over-blur term: the weights stand as they were fitted.
    same = corner_sigma_px(*evidence_[:4], np.full(n, 0.5), found)
    np.testing.assert_array_equal(same, sigma)
    assert np.isinf(corner_sigma_px(*evidence_, np.zeros(n, bool))).all()


def test_box_count_equals_the_correlation_it_replaces():
    rng = np.random.default_rng(1)
    impulse = np.zeros((40, 60), np.float32)
    np.add.at(impulse, (rng.integers(0, 40, 200), rng.integers(0, 60, 200)), 1.0)
    inside = np.zeros((100, 130), np.float32)
    inside[10:70, 5:90] = 1.0
    expected = cv2.matchTemplate(inside, impulse, cv2.TM_CCORR)
    got = _box_count(impulse, (10, 70), (5, 90), expected.shape)
    assert got.shape == expected.shape
    np.testing.assert_allclose(got, expected, atol=1e-3)
    assert 0 < got.max() <= 200
    empty = _box_count(impulse, (10, 10), (5, 90), expected.shape)
    assert not empty.any()


def test_second_look_puts_only_the_rows_asked():
    def meas(values: list[float]) -> CornerMeasurements:
        col = np.asarray(values, float)
        return CornerMeasurements(
            uv_px=np.stack([col, col], 1), found=col > 0, sigma_px=col, residual_px=col,
            inlier_share=col, contrast_sigma=col, shift_px=col,
            edge_support=np.stack([col, col], 1), blur_px=np.stack([col, col], 1),
        )  # fmt: skip

    # A second look measured 2 corners; its second one goes to row 1 of the first look.
    out = meas([0.0, 0.0, 0.0]).with_rows(np.array([1]), meas([5.0, 7.0]), np.array([1]))
    np.testing.assert_array_equal(out.uv_px[:, 0], [0.0, 7.0, 0.0])
    np.testing.assert_array_equal(out.found, [False, True, False])
    np.testing.assert_array_equal(out.sigma_px, [0.0, 7.0, 0.0])
    np.testing.assert_array_equal(out.edge_support[:, 1], [0.0, 7.0, 0.0])


def test_the_better_reading_is_found_or_the_surer_of_two():
    def meas(sigma_px: list[float]) -> CornerMeasurements:
        sigma = np.asarray(sigma_px, float)
        col = np.arange(len(sigma), dtype=float)
        return CornerMeasurements(
            uv_px=np.stack([col, col], 1), found=np.isfinite(sigma), sigma_px=sigma,
            residual_px=col, inlier_share=col, contrast_sigma=col, shift_px=col,
            edge_support=np.stack([col, col], 1), blur_px=np.stack([col, col], 1),
        )  # fmt: skip

    inf = np.inf
    # Corners: both unfound, only the first found, only the second, both with the second
    # surer, both with the first surer, both equally sure.
    first = meas([inf, 0.2, inf, 0.3, 0.1, 0.2])
    second = meas([inf, inf, 0.4, 0.1, 0.3, 0.2])
    np.testing.assert_array_equal(
        better_reading(first, second), [False, False, True, True, False, False]
    )
    picked = first.with_rows(np.array([2, 3]), second.subset(np.array([1, 2, 3])), np.array([1, 2]))
    np.testing.assert_array_equal(picked.sigma_px, [inf, 0.2, 0.4, 0.1, 0.1, 0.2])
    np.testing.assert_array_equal(picked.found, [False, True, True, True, True, True])


def _facets_image(angle_deg: float, noise: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Give a 200 x 200 image of four bright facets about a gap crossing at (100.3, 99.6),
    turned by ``angle_deg``, 4 px gaps, and the true corner of the lower-right facet."""
    scale = 16  # drawn 16 times larger, then area-averaged: edges sampled, not aliased
    big = np.full((200 * scale, 200 * scale), 60, np.uint8)
    c, s = np.cos(np.radians(angle_deg)), np.sin(np.radians(angle_deg))
    rot = np.array([[c, -s], [s, c]])
    centre = np.array([100.3, 99.6])
    corners = {}
    for qx in (-1, 1):
        for qy in (-1, 1):
            near = np.array([qx * 2.0, qy * 2.0])  # half the gap from the crossing
            far = np.array([qx * 80.0, qy * 80.0])
            quad = np.array([near, [far[0], near[1]], far, [near[0], far[1]]])
            pts = quad @ rot.T + centre
            corners[(qx, qy)] = pts[0]
            poly = np.round((pts + 0.5) * scale - 0.5).astype(np.int32)
            cv2.fillPoly(big, [poly], 200)
    image = cv2.resize(big, (200, 200), interpolation=cv2.INTER_AREA).astype(float)
    image += np.random.default_rng(seed).normal(0.0, noise, image.shape)
    return np.clip(image, 0, 255).astype(np.uint8), corners[(1, 1)]


@pytest.mark.parametrize("angle_deg", [0.0, 30.0, 117.0])
def test_contour_corner_of_the_facet_in_its_quadrant(angle_deg):
    image, true_uv = _facets_image(angle_deg, 0.0)
    c, s = np.cos(np.radians(angle_deg)), np.sin(np.radians(angle_deg))
    into = np.array([[c - s, s + c]]) / np.sqrt(2.0)  # the lower-right facet's bisector
    start = true_uv + np.array([6.0, -5.0])  # a pose some pixels off
    uv, found = contour_corners(image, start[None], into, np.array([40.0]))
    assert found[0]
    # Contours run through boundary pixel centres (up to 0.7 px inside the edges) and the
    # opening clips the corner pixel: a pixel-level corner, 1.5-1.7 px off here.
    assert np.linalg.norm(uv[0] - true_uv) < 2.0
    noisy, _ = _facets_image(angle_deg, 12.0)
    uv_noisy, found = contour_corners(noisy, start[None], into, np.array([40.0]))
    assert found[0] and 0.3 < np.linalg.norm(uv_noisy[0] - true_uv) < 3.0


def _corner_query(corner_uv_px: np.ndarray, gap_px: float, k: int = 10) -> CornerQuery:
    """Give the query of an axis-aligned corner whose facet lies towards +u and +v."""
    t = np.linspace(3.0, 60.0, k)
    along = [corner_uv_px + t[:, None] * np.array(d) for d in ((0.0, 1.0), (1.0, 0.0))]
    normal = [np.tile(n, (k, 1)) for n in ((-1.0, 0.0), (0.0, -1.0))]
    return CornerQuery(
        corner_uv_px[None], np.stack(along)[None], np.stack(normal)[None],
        np.stack([t, t])[None], np.full((1, 2, k), gap_px),
    )  # fmt: skip


def test_edges_that_scatter_off_their_line_give_no_corner():
    # Noise the image's noise estimate misses (JPEG hides it from neighbour differences:
    # 3 grey levels estimated on et150-hard, about twice that there) passes the contrast
    # test, and a window 8 px wide then finds "edges" in plain mirror: their profiles
    # scatter by pixels about any line, and everything is an inlier of its robust scale.
    uncapped = replace(CornerConfig(), max_residual_px=0.0)
    for seed in range(4):
        image, true_uv = _facets_image(0.0, 20.0, seed)
        on_corner = _corner_query(true_uv + np.array([3.0, -2.0]), 4.0)
        in_mirror = _corner_query(true_uv + np.array([25.0, 25.0]), 4.0)
        found = refine_corners(image, on_corner, 8.0, 6.0)
        assert found.found[0] and np.linalg.norm(found.uv_px[0] - true_uv) < 0.3
        assert found.residual_px[0] < 0.5
        loose = refine_corners(image, in_mirror, 8.0, 6.0, uncapped)
        assert loose.found[0] and loose.residual_px[0] > 2.0
        assert not refine_corners(image, in_mirror, 8.0, 6.0).found[0]


def test_a_thin_gap_line_shows_no_step_height():
    # A grid a column off predicts the module's outer steps where the real grid has a 2 px
    # gap between two facets alike: single samples 2.5 px either side of the line's flank
    # read half its depth as a step's height; the levels either side clear of the blur
    # read none, and the edge does not show. A real step shows its height both ways.
    s = np.arange(-9.0, 9.0 + 1e-9, 0.25)
    blur = 1.2

    def edge(at: float) -> np.ndarray:
        return 0.5 * (1.0 + erf((s - at) / (np.sqrt(2.0) * blur)))

    line = 200.0 - 140.0 * (edge(0.0) - edge(2.0))
    step = 200.0 - 140.0 * edge(0.0)
    profiles = np.stack([line, step])
    single = measure_steps(profiles, s, 2.5, ProfileConfig(step_level_far_px=0.0))
    levels = measure_steps(profiles, s, 2.5, ProfileConfig())
    np.testing.assert_array_equal(single.shown_contrast, single.contrast)
    assert single.contrast[0] > 50.0
    assert levels.shown_contrast[0] < 5.0
    assert 125.0 < levels.shown_contrast[1] <= single.shown_contrast[1] < 141.0
    # Where the edge lies, and the contrast its measurement is judged by, stay as they were.
    np.testing.assert_array_equal(levels.contrast, single.contrast)
    np.testing.assert_array_equal(levels.offset_px, single.offset_px)


def test_contour_corner_not_found_off_the_facet():
    # A region that holds no facet corner (plain mirror): the blob runs out of it.
    image, true_uv = _facets_image(0.0, 0.0)
    into = np.array([[1.0, 1.0]]) / np.sqrt(2.0)
    uv, found = contour_corners(image, (true_uv + 40.0)[None], into, np.array([15.0]))
    assert not found[0]
    np.testing.assert_array_equal(uv[0], true_uv + 40.0)


def test_contour_corner_not_read_where_the_facet_shows_less_than_its_region():
    # A facet the border cuts 15 px from its corner: its region would hold more than the
    # facet shows, and the contour pass leaves the corner to the edges.
    image, true_uv = _facets_image(0.0, 0.0)
    into = np.array([[1.0, 1.0]]) / np.sqrt(2.0)
    start = (true_uv + np.array([2.0, -1.0]))[None]
    small = ContourConfig().min_facet_px - 3.0
    _, found = contour_corners(image, start, into, np.array([small]))
    assert not found[0]
    relaxed = replace(ContourConfig(), min_facet_px=small)
    uv, found = contour_corners(image, start, into, np.array([small]), relaxed)
    assert found[0] and np.linalg.norm(uv[0] - true_uv) < 2.0


def test_facet_agreement_forgives_a_moved_facet_not_a_misread_corner():
    ids = np.array([[0, 0]] * 4 + [[0, 1]] * 4 + [[1, 0]] * 2)
    offset = np.zeros((10, 2))
    offset[:4] = [1.2, 0.0]  # facet (0, 0) canted: all four corners 1.2 px off the design
    offset[4:8] = [0.05, -0.05]
    offset[6] = [2.0, 0.0]  # facet (0, 1): one corner misread by 2 px
    offset[8:] = [1.0, 1.0]  # facet (1, 0): two corners, too few to speak for each other
    usable = np.ones(10, bool)
    local = facet_agreement_px(ids, offset, usable)
    np.testing.assert_allclose(local[:4], 0.0, atol=1e-12)
    assert np.all(local[[4, 5, 7]] < 0.8)  # the misread corner pulls its facet's mean
    assert local[6] > 1.9
    np.testing.assert_allclose(local[8:], np.sqrt(2.0))  # plain distances
    # A corner that may not speak for its facet still gets its facet's verdict.
    usable[6] = False
    local = facet_agreement_px(ids, offset, usable)
    np.testing.assert_allclose(local[[4, 5, 7]], 0.0, atol=1e-12)
    assert abs(local[6] - np.hypot(1.95, 0.05)) < 1e-9


def _banded_step(s_px: np.ndarray, edge_px: float, band_px: float) -> np.ndarray:
    """Give a blurred facet edge at ``edge_px`` (facet 0.3 inside, linear light), a lit band
    0.8 from there to ``edge_px + band_px``, and dark ground 0.05 beyond; shape (1, S)."""

    def up(at: float) -> np.ndarray:
        return 0.5 * (1.0 + erf((s_px - at) / (np.sqrt(2.0) * 0.8)))

    return (0.3 + 0.5 * up(edge_px) - 0.75 * up(edge_px + band_px))[None, :]


def test_a_lit_band_beyond_the_outer_edge_is_left_out_of_its_fit():
    # The sunlit frame under a rim: facet, a 3 px bright band, then dark ground. The fit
    # stops short of the band's far side and finds the facet's edge.
    s = np.arange(-12.0, 12.0, 0.25)
    edge = 0.4
    lin = _banded_step(s, edge, 3.0)
    encoded = 255.0 * lin ** (1.0 / 2.2)
    reach = _clear_reach_px(encoded, s, np.array([0.0]), np.array([4.0]))
    assert 1.5 <= reach[0] <= 3.0
    sf = s[::2]
    cleared = fit_edge_models(lin[:, ::2], sf, np.array([0.0]), None, reach)
    assert cleared.ok[0] and abs(cleared.edge_px[0] - edge) < 0.05
    across = fit_edge_models(lin[:, ::2], sf, np.array([0.0]), None, np.array([4.0]))
    assert not across.ok[0] or abs(across.edge_px[0] - edge) > 0.1
    # A clean step keeps its whole reach.
    clean = 255.0 * _banded_step(s, edge, 40.0) ** (1.0 / 2.2)
    assert _clear_reach_px(clean, s, np.array([0.0]), np.array([4.0]))[0] == 4.0
    # ... and so does a faint one in noise (2.5 noise sigmas of contrast, the least an
    # edge is kept with), but for a few profiles.
    rng = np.random.default_rng(4)
    faint = 100.0 + 20.0 * 0.5 * (1.0 + erf((s - edge) / (np.sqrt(2.0) * 1.5)))
    noisy = faint[None, :] + rng.normal(0.0, 8.0, (400, len(s)))
    reach = _clear_reach_px(noisy, s, np.full(400, edge), np.full(400, 4.0))
    assert np.mean(reach < 4.0) < 0.1
    # A profile running out of the picture (NaN) is not cut there.
    outside = clean.copy()
    outside[0, s > 2.0] = np.nan
    assert _clear_reach_px(outside, s, np.array([0.0]), np.array([4.0]))[0] == 4.0


def test_a_corner_whose_facet_runs_out_of_the_field_of_view_is_predicted():
    # Looking down beside the small trough: facet (1, 0)'s edge across the aperture runs
    # out of the 1600 x 1200 picture and its far end beyond the field of view, while its
    # corner (1, 0, 0) lies 129 px inside the border with 60 px of each edge in.
    design = load_design("small")
    camera = Camera(1600, 1200, 1250.0, 1250.0, 800.0, 600.0, -0.04, 0.01)
    pose = look_at(np.array([-1.5, 0.0, 2.8]), np.array([-1.5, 0.0, 0.0]), np.array([0, 1.0, 0]))
    _, _, ends, _, _ = corner_edges_world(design, np.array([0.0, 1.0]))
    index = design.corner_index(1, 0, 0)
    assert not camera.in_field_of_view(pose.apply(ends[index, 1, 1][None]))[0]
    pred = predict(camera, design, pose)
    row = [tuple(i) for i in pred.ids.tolist()].index((1, 0, 0))
    uv = camera.project_world(design.corners_m().reshape(-1, 3)[index][None], pose)[0]
    np.testing.assert_allclose(pred.query.uv_px[row], uv, atol=1e-9)
    t = pred.query.edge_t_px[row]
    assert (t[:, 0] < 4.0).all() and (t[:, -1] > 40.0).all() and (t <= 61.0).all()


def test_a_corner_10_px_from_the_border_is_predicted_when_its_profiles_are_in():
    # A camera rolled by 0.6 rad puts corner (0, 0, 0) 10 px above the bottom of the
    # picture, its two edges running up and away from it: their profiles lie in the
    # picture, so the corner is kept (border_along_px), and not with 12 px all round.
    design = load_design("small")
    camera = Camera(1600, 1200, 1250.0, 1250.0, 800.0, 605.13, -0.04, 0.01)
    up = np.array([np.sin(0.6), np.cos(0.6), 0.0])
    pose = look_at(np.array([0.0, 0.9, 2.8]), np.array([0.0, 0.9, 0.0]), up)
    pred = predict(camera, design, pose)
    row = [tuple(i) for i in pred.ids.tolist()].index((0, 0, 0))
    assert 9.5 < camera.height - 0.5 - pred.query.uv_px[row, 1] < 10.5
    edge_uv, normal = pred.query.edge_uv_px[row], pred.query.edge_normal[row]
    for side in (-12.0, 12.0):
        assert camera.in_image((edge_uv + side * normal).reshape(-1, 2)).all()
    all_round = predict(camera, design, pose, PredictConfig(border_along_px=12.0))
    assert (0, 0, 0) not in {tuple(i) for i in all_round.ids.tolist()}
