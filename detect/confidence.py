"""One confidence in [0, 1] per corner: the probability that it lies within 0.5 px.

A logistic model of the corner's evidence, fitted on rendered scenes with truth, so that
one threshold means the same thing everywhere (0.5: corners more likely within 0.5 px
than not). The evidence, in order of how well it separates good corners from bad ones
(area under the ROC curve on the fit data):

- agreement: distance between the measured corner and the pose's reprojection of it,
  i.e. between the two ways of finding it, measurement and prediction (0.90);
- sigma: the corner's standard error from the two edge fits (0.85);
- edge fit: RMS residual of the two facet-edge line fits (texture, partial occlusion) (0.80);
- contrast: depth of the gap line or height of the step in image-noise units (shadow).

Fit data (bench views): small-fast views 0, 2, 3, et150-orbit 0, 5, 10,
et150-lawnmower 3; 482 found, visible corners, 17 % beyond 0.5 px. In-sample, corners
given p in [0.9, 1] were within 0.5 px 96 % of the time, p in [0.4, 0.8): 68 %,
p < 0.2: 5 %.

Checked held out (scripts/fit_confidence.py; the odd-numbered bench views of all four
presets, et150-hard included; agreement as the detector now gives it, the smaller of the
pose's and the facet's, facet_agreement_px: 656 corners, 21 % beyond 0.5 px): p in
[0.9, 1]: 97 % within 0.5 px (451 corners), [0.8, 0.9): 78 %, [0.5, 0.8): 60 %,
[0.2, 0.5): 34 %, below 0.2: 15 %. A refit on the even-numbered views calibrated no
better held out, so the weights stand. Again with each corner read from the longer of two
stretches of its edges (detect.corners ``long_reach_px``; 678 corners, 11 % beyond 0.5 px):
[0.9, 1]: 98 % (558 corners), [0.8, 0.9): 73 %, [0.5, 0.8): 58 %, [0.2, 0.5): 29 %, below
0.2: 20 %.

On et150-hard alone (its four detected bench views, 417 corners) the model is sure too
soon: [0.9, 1]: 70 % within 0.5 px (114 corners; 73 % of 88 before the longer stretch),
[0.5, 0.8): 45 %. There most gaps are narrower than the blur (motion blur 4 px), their
edges are read with the design's gap width, and a facet moved or canted by a millimetre
moves its edge by half its gap's change of width (0.2 px median), towards where the design
and the pose put it: agreement cannot see that error, and no evidence here does (a larger
sigma for such corners dropped corners of every error alike).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ConfidenceConfig:
    """Logistic weights of the evidence (fitted; see the module docstring)."""

    bias: float = 5.11
    per_agreement_px: float = -5.025
    per_residual_px: float = -3.364
    per_sigma_px: float = -1.449  # sigma is clipped at 3 px first
    per_log_contrast: float = 0.29  # natural log of contrast in noise units (>= 1)
    max_sigma_px: float = 3.0


def evidence(
    agreement_px: np.ndarray, residual_px: np.ndarray, contrast_sigma: np.ndarray,
    sigma_px: np.ndarray, max_sigma_px: float = 3.0,
) -> np.ndarray:  # fmt: skip
    """Give the logistic model's inputs, shape (N, 5): 1, agreement, residual, sigma
    clipped at ``max_sigma_px``, and the natural log of contrast (at least 1)."""
    sigma = np.minimum(np.nan_to_num(np.asarray(sigma_px, float), nan=np.inf), max_sigma_px)
    return np.stack(
        [
            np.ones_like(sigma),
            np.asarray(agreement_px, float),
            np.asarray(residual_px, float),
            sigma,
            np.log(np.maximum(np.asarray(contrast_sigma, float), 1.0)),
        ],
        axis=1,
    )


def weights(config: ConfidenceConfig) -> np.ndarray:
    """Give the model's weights (5,) in the order of :func:`evidence`."""
    return np.array(
        [config.bias, config.per_agreement_px, config.per_residual_px, config.per_sigma_px,
         config.per_log_contrast]
    )  # fmt: skip


def corner_confidence(
    agreement_px: np.ndarray,
    residual_px: np.ndarray,
    contrast_sigma: np.ndarray,
    sigma_px: np.ndarray,
    found: np.ndarray,
    config: ConfidenceConfig = ConfidenceConfig(),
) -> np.ndarray:
    """Give the probability that each of N corners is within 0.5 px, shape (N,).

    Parameters
    ----------
    agreement_px, residual_px, contrast_sigma, sigma_px : (N,) ndarray
        The evidence (see the module docstring); sigma may be inf for unfound corners.
    found : (N,) bool ndarray
        Unfound corners get 0.
    """
    x = evidence(agreement_px, residual_px, contrast_sigma, sigma_px, config.max_sigma_px)
    z = x @ weights(config)
    p = 1.0 / (1.0 + np.exp(-np.clip(np.nan_to_num(z, nan=-50.0), -50.0, 50.0)))
    return np.where(np.asarray(found), p, 0.0)


def facet_shift_px(
    facet_ids: np.ndarray, offset_px: np.ndarray, usable: np.ndarray, min_others: int = 2
) -> np.ndarray:
    """Give each corner its facet's shift from the pose: the mean offset of the facet's
    other usable corners (leave one out), shape (N, 2); NaN with fewer than ``min_others``.

    Parameters
    ----------
    facet_ids : (N, 2) int ndarray
        Row and column of each corner's facet.
    offset_px : (N, 2) ndarray
        Measured corner less its reprojection.
    usable : (N,) bool ndarray
        Corners whose offsets may speak for their facet (found, not far off).
    """
    offset = np.asarray(offset_px, float)
    usable = np.asarray(usable, bool) & np.isfinite(offset).all(axis=1)
    _, facet = np.unique(np.asarray(facet_ids), axis=0, return_inverse=True)
    facet = facet.reshape(-1)
    count = np.bincount(facet, weights=usable.astype(float))
    own = np.where(usable[:, None], offset, 0.0)
    total = np.stack([np.bincount(facet, weights=own[:, i]) for i in range(2)], axis=1)
    others = count[facet] - usable
    shift = (total[facet] - own) / np.maximum(others, 1.0)[:, None]
    return np.where((others >= min_others)[:, None], shift, np.nan)


def facet_agreement_px(
    facet_ids: np.ndarray, offset_px: np.ndarray, usable: np.ndarray, min_others: int = 2
) -> np.ndarray:
    """Give each corner's distance from the pose's reprojection, less its facet's shift.

    A facet canted or moved by millimetres shifts all its corners from where the design
    and the pose put them (0.5 px median, 1.6 px at most on et150-lawnmower from 10 m):
    that is what the survey measures, and a corner must not lose confidence for it. The
    shift is the mean offset of the facet's other usable corners (leave one out), so a
    corner that disagrees with its own facet still stands out.

    Parameters are :func:`facet_shift_px`'s; with fewer than ``min_others`` usable other
    corners in the facet, the plain distance is given.

    Returns
    -------
    (N,) ndarray
    """
    offset = np.asarray(offset_px, float)
    shift = facet_shift_px(facet_ids, offset, usable, min_others)
    plain = np.linalg.norm(offset, axis=1)
    return np.where(np.isfinite(shift[:, 0]), np.linalg.norm(offset - shift, axis=1), plain)
