"""Observation weights from the detector's standard errors or confidence (recon.tracks)."""

import numpy as np

from detect.observations import Observations
from recon.tracks import (
    CONFIDENCE_CAP,
    MIN_WEIGHT,
    SIGMA_CAP_PX,
    observation_weights,
    weight_from_confidence,
    weight_from_sigma,
)


def _within_half_px(sigma_px: np.ndarray) -> np.ndarray:
    """The share of 2D normal errors of ``sigma_px`` per axis within 0.5 px (Rayleigh)."""
    return 1.0 - np.exp(-0.125 / np.square(sigma_px))


def test_weights_are_the_inverse_variance_a_calibrated_confidence_implies():
    # A corner whose confidence is the true share within 0.5 px of its error's
    # distribution weighs as one over that error's variance, relative to the cap's.
    sigma = np.array([0.2, 0.25, 0.3, 0.5, 0.8, 1.2])
    weight = weight_from_confidence(_within_half_px(sigma), min_weight=1e-6)
    sigma_cap = np.sqrt(-0.125 / np.log1p(-CONFIDENCE_CAP))
    np.testing.assert_allclose(weight, (sigma_cap / sigma) ** 2, rtol=1e-12)
    # Surer than the cap counts as the cap; the floor holds the weakest up.
    assert weight_from_confidence(np.array([1.0, CONFIDENCE_CAP]))[0] == 1.0
    np.testing.assert_array_equal(weight_from_confidence(np.array([0.0, 0.05]), 0.05), 0.05)
    assert np.all(np.diff(weight_from_confidence(np.linspace(0.3, 0.999, 50), 0.0)) > 0)
    # The default floor is a corner at even odds; a confidence not known counts as none.
    assert abs(weight_from_confidence(np.array([0.5]), 0.0)[0] - MIN_WEIGHT) < 0.001
    assert weight_from_confidence(np.array([np.nan]))[0] == MIN_WEIGHT


def test_weighted_by_them_corners_average_as_their_variances_allow():
    # One point seen by 12 corners of errors 0.2 to 2 px, each with the confidence its
    # error implies: their mean weighted so reaches the least error any weighting can
    # (1 / sqrt(sum 1 / sigma^2)) within sampling, and beats the confidence as weight.
    rng = np.random.default_rng(5)
    sigma = np.geomspace(0.2, 2.0, 12)
    best = 1.0 / np.sqrt(np.sum(1.0 / sigma**2))
    errors = rng.normal(0.0, 1.0, (20000, 12, 2)) * sigma[None, :, None]
    confidence = _within_half_px(sigma)

    def rms(weight: np.ndarray) -> float:
        mean = (errors * weight[None, :, None]).sum(axis=1) / weight.sum()
        return float(np.sqrt(np.mean(mean**2)))

    ours = rms(weight_from_confidence(confidence, min_weight=1e-6))
    assert 0.97 * best < ours < 1.03 * best
    assert rms(confidence) > 1.05 * best


def test_a_standard_error_weighs_as_the_confidence_it_implies():
    sigma = np.array([0.05, SIGMA_CAP_PX, 0.2, 0.3, 0.42, 0.8, 2.0])
    np.testing.assert_allclose(
        weight_from_sigma(sigma), weight_from_confidence(_within_half_px(sigma)), rtol=1e-9
    )
    # The cap: 0.13 px, a corner at confidence 0.999; surer ones count as it.
    assert abs(SIGMA_CAP_PX - 0.1345) < 1e-4
    np.testing.assert_array_equal(weight_from_sigma(np.array([0.01, SIGMA_CAP_PX])), 1.0)
    # Twice the cap's error, a quarter of its weight; unknown or infinite: the floor.
    assert weight_from_sigma(np.array([2 * SIGMA_CAP_PX]), 0.0)[0] == 0.25
    np.testing.assert_array_equal(weight_from_sigma(np.array([np.nan, np.inf])), MIN_WEIGHT)


def test_observations_weigh_by_their_sigma_where_they_have_one():
    n = 4
    sigma = np.array([0.2, np.nan, 0.4, np.nan])
    confidence = np.array([0.5, 0.9, 0.99, 0.3])
    obs = Observations(
        ("a",), np.zeros(n), np.zeros(n), np.arange(n), np.zeros(n), np.zeros((n, 2)),
        confidence, np.full(n, "predicted"), sigma,
    )  # fmt: skip
    weight = observation_weights(obs)
    np.testing.assert_allclose(weight[[0, 2]], weight_from_sigma(sigma[[0, 2]]))
    np.testing.assert_allclose(weight[[1, 3]], weight_from_confidence(confidence[[1, 3]]))
    # The confidence does not count where there is a sigma.
    assert weight[0] != weight_from_confidence(confidence[:1])[0]
