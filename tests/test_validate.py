"""validate: differences to a reference, exact on a copy, shifted by a known amount."""

from __future__ import annotations

import numpy as np

from detect.observations import Observations
from recon.validate import Comparison, compare, sigma_check


def _obs(uv: np.ndarray) -> Observations:
    n = len(uv)
    return Observations(
        ("a.jpg",), np.zeros(n), np.arange(n), np.zeros(n), np.zeros(n), uv, np.ones(n),
        np.full(n, "x"),
    )  # fmt: skip


def test_compare_exact_and_shifted():
    uv = np.random.default_rng(1).uniform(0, 100, (20, 2))
    same = compare(_obs(uv), _obs(uv))
    assert same.missing == 0 and same.extra == 0 and np.all(same.distance_px == 0)
    shifted = compare(_obs(uv + np.array([0.3, 0.4])), _obs(uv[:15]))
    assert shifted.extra == 5
    np.testing.assert_allclose(shifted.distance_px, 0.5)
    assert shifted.within()["1"] == 100.0 and shifted.within((0.4,))["0.4"] == 0.0


def test_the_detections_calibration_by_confidence_and_sigma():
    # Ten corners off by known distances, with known confidences and standard errors,
    # detected in another order than the reference's, with one more and one fewer.
    ref = np.random.default_rng(2).uniform(0, 100, (12, 2))
    off = np.array([0.1, 0.2, 0.3, 0.4, 0.6, 0.1, 0.7, 0.9, 0.2, 2.0, 0.0])
    confidence = np.array([0.95, 0.9, 0.92, 1.0, 0.91, 0.85, 0.85, 0.6, 0.2, 0.1, 0.5])
    sigma = np.array([0.1, 0.2, 0.3, 0.4, 0.6, 0.1, 0.7, 0.9, np.nan, 1.0, np.inf])
    uv = ref[:11] + off[:, None] * np.array([0.6, 0.8])
    uv[10] = (500.0, 500.0)  # the extra one: an id the reference lacks
    order = np.random.default_rng(3).permutation(11)
    n = 11
    row = np.arange(n)
    row[10] = 99
    det = Observations(
        ("a.jpg",), np.zeros(n), row[order], np.zeros(n), np.zeros(n), uv[order],
        confidence[order], np.full(n, "x"), sigma[order],
    )  # fmt: skip
    comparison = compare(det, _obs(ref))  # the reference's 11th and 12th: missing
    assert (comparison.missing, comparison.extra, len(comparison.distance_px)) == (2, 1, 10)
    np.testing.assert_allclose(comparison.distance_px, off[:10], atol=1e-9)
    np.testing.assert_array_equal(comparison.confidence, confidence[:10])
    summary = comparison.summary()
    bins = summary["by_confidence"]
    # 0.9 to 1 (0.9 and 1 included): four of five within 0.5 px; 0.8 to 0.9: one of two;
    # 0.2 falls in 0.2 to 0.5.
    assert bins["0.9-1"] == {"within_0.5px": 0.8, "corners": 5}
    assert bins["0.8-0.9"] == {"within_0.5px": 0.5, "corners": 2}
    assert bins["0.5-0.8"] == {"within_0.5px": 0.0, "corners": 1}
    assert bins["0.2-0.5"] == {"within_0.5px": 1.0, "corners": 1}
    assert bins["0-0.2"] == {"within_0.5px": 0.0, "corners": 1}
    # Distance over sigma: 1 for the eight whose sigma is their distance, 2 for the last;
    # the one with no sigma does not count.
    check = summary["sigma_check"]
    assert check["corners"] == 9 and check["median"] == 1.0
    np.testing.assert_allclose(check["p90"], 1.2, atol=1e-9)
    # An infinite or nil standard error is none.
    assert sigma_check(np.array([0.5, 0.5, 0.5]), np.array([np.inf, 0.0, 0.5]))["corners"] == 1


def test_a_comparison_without_confidences_has_them_unknown():
    summary = Comparison(np.array([0.1, 0.7]), 0, 0).summary()
    assert summary["sigma_check"]["corners"] == 0
    assert sum(b["corners"] for b in summary["by_confidence"].values()) == 0
