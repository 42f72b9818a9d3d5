"""Each corner's standard error (px), for the adjustment's weights.

The confidence (detect.confidence) answers a user's question: is this corner within
0.5 px? The adjustment asks another: how far off is it likely to be? A corner read to
0.05 px and one read to 0.2 px are both within 0.5 px, and the confidence gives both
about the same; the adjustment should weigh the first more. (How much more is bounded:
recon.tracks counts every corner surer than 0.13 px as one at 0.13 px, about the surest
this model gives.)

The model is a logistic one of the same evidence (detect.confidence.evidence), read as the
error it implies: for an error normal in u and v, of sigma px per axis, the probability
of lying within 0.5 px is p = 1 - exp(-0.125 / sigma^2), so for a linear score z,
p = 1 / (1 + exp(-z)) gives sigma^2 = 0.125 / ln(1 + exp(z)). Its weights are those of
the confidence model this project used until its corners were given a precision of their
own: its strong residual term tells 0.05 px corners from 0.2 px ones. A refit of it for
the confidence, tried as the weights, read five of these six figures worse (canting RMSE
x / y, mrad, with the weights floored at 0.05, not recon.tracks' 0.1; these weights in
brackets): et150-orbit 0.079 / 0.060 (0.072 / 0.065), et150-lawnmower 0.176 / 0.276
(0.162 / 0.245), et150-hard 1.04 / 1.29 (0.93 / 1.12). A precision model fitted to the
errors (log sigma linear in the evidence, by the likelihood of each corner's error
radius), better calibrated as an error, read them worse too, floored at 0.1 as shipped:
et150-orbit 0.080 / 0.068, -lawnmower 0.161 / 0.263 (x within noise), -hard 1.13 / 1.50
(with these weights 0.073 / 0.065, 0.160 / 0.245, 0.81 / 1.03); on et150-hard it also
lost a view (12 of 16 used, against 13), which the figures include.

What it gives is a scale for the weights more than a calibrated error: the adjustment uses
only its ratios from corner to corner. Against the truth (scripts/bench_detect.py's
``detect_sigma_check``), the bench's corners lie at a median of 0.29, 0.41 and 0.23 times
it on small-fast, et150-orbit and et150-lawnmower (its sigma goes no lower than about
0.13 px, where they are read to 0.04 to 0.07), and 1.37 times it on et150-hard (1.18
for a calibrated one). The model fitted to the errors (above) gives 0.5 to 1.0 on those
four presets' held-out views, but weighs worse, under the same cap at 0.13 px, for
reasons not yet found. (scripts/fit_confidence.py fits it: ``sigma_fitted_to_errors``,
and ``held_out_sigma_check`` for both.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from detect.confidence import evidence, linear_score


@dataclass(frozen=True)
class PrecisionConfig:
    """Logistic weights of the evidence whose implied error is the corner's standard error
    (see the module docstring); the fields are detect.confidence.ConfidenceConfig's."""

    bias: float = 5.11
    per_agreement_px: float = -5.025
    per_residual_px: float = -3.364
    per_sigma_px: float = -1.449  # sigma is clipped at max_sigma_px first
    per_log_contrast: float = 0.29
    per_log_gap_to_blur: float = 0.0
    max_sigma_px: float = 3.0


def corner_sigma_px(
    agreement_px: np.ndarray,
    residual_px: np.ndarray,
    contrast_sigma: np.ndarray,
    sigma_px: np.ndarray,
    gap_to_blur: np.ndarray,
    found: np.ndarray,
    config: PrecisionConfig = PrecisionConfig(),
) -> np.ndarray:
    """Give each of N corners' standard error (px, per axis), shape (N,); inf where not
    found.

    Parameters are detect.confidence.corner_confidence's.
    """
    x = evidence(agreement_px, residual_px, contrast_sigma, sigma_px, gap_to_blur,
                 config.max_sigma_px)  # fmt: skip
    sigma = sigma_from_score(linear_score(x, config))
    return np.where(np.asarray(found), sigma, np.inf)


def sigma_from_score(score: np.ndarray) -> np.ndarray:
    """Give the standard error (px, per axis) whose share within 0.5 px is the logistic
    model's probability 1 / (1 + exp(-score)): sqrt(0.125 / ln(1 + exp(score))), shape as
    ``score``."""
    rate = np.logaddexp(0.0, score)  # ln(1 + exp(z)), without overflow
    return np.sqrt(0.125 / np.maximum(rate, 1e-300))
