"""Pieces of detection on synthetic data with exact answers: edge models, robust PnP,
confidence, the coarse search's box count."""

from __future__ import annotations

import cv2
import numpy as np
from scipy.special import erf

from detect.confidence import corner_confidence
from detect.corners import CornerMeasurements
from detect.edge_fit import EdgeFitConfig, fit_edge_models
from recon.camera import Camera
from recon.coarse_pose import _box_count
from recon.detect_image import _put
from recon.robust_pnp import robust_pnp
from recon.transforms import Rigid3, look_at


def _gap_profiles(
    edge: np.ndarray, width: float, sigma: float, s: np.ndarray, gamma: float
) -> np.ndarray:
    """Encoded profiles across a blurred gap: facet 0.6, gap 0.1, next facet 0.45."""

    def step(at: np.ndarray) -> np.ndarray:
        return 0.5 * (1 + erf((s[None, :] - at[:, None]) / (np.sqrt(2) * sigma)))

    linear = 0.6 * (1 - step(edge)) + 0.1 * (step(edge) - step(edge + width))
    linear += 0.45 * step(edge + width)
    return np.round(255 * linear ** (1 / gamma)) / 255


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


def test_confidence_falls_with_disagreement():
    agreement = np.array([0.1, 0.5, 1.0, 1.5])
    conf = corner_confidence(
        agreement, np.full(4, 0.1), np.full(4, 30.0), np.full(4, 0.15), np.ones(4, bool)
    )
    assert np.all(np.diff(conf) < 0)
    assert conf[0] > 0.9 and conf[-1] < 0.2
    assert corner_confidence(*(np.zeros(1),) * 4, np.zeros(1, bool))[0] == 0.0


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
            edge_support=np.stack([col, col], 1),
        )  # fmt: skip

    # A second look measured 2 corners; its second one goes to row 1 of the first look.
    out = _put(meas([0.0, 0.0, 0.0]), meas([5.0, 7.0]), np.array([1]), np.array([1]))
    np.testing.assert_array_equal(out.uv_px[:, 0], [0.0, 7.0, 0.0])
    np.testing.assert_array_equal(out.found, [False, True, False])
    np.testing.assert_array_equal(out.sigma_px, [0.0, 7.0, 0.0])
    np.testing.assert_array_equal(out.edge_support[:, 1], [0.0, 7.0, 0.0])
