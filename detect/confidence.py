"""One confidence in [0, 1] per corner: the probability that it lies within 0.5 px.

A logistic model of the corner's evidence, fitted on rendered scenes with truth, so that
one threshold means the same thing everywhere (0.5: corners more likely within 0.5 px
than not), on a clear day and a blurred one alike. The evidence:

- agreement: distance between the measured corner and the pose's reprojection of it,
  i.e. between the two ways of finding it, measurement and prediction (the smaller of
  the pose's and the facet's, :func:`facet_agreement_px`);
- edge fit: RMS residual of the two facet-edge line fits (texture, partial occlusion);
- contrast: depth of the gap line or height of the step in image-noise units (shadow);
- gap over blur: the corner's narrowest gap over its blur (detect.sharpness.gap_to_blur).
  A gap narrower than the blur is read with the design's width, and a facet moved or
  canted by a millimetre moves its edge by half its gap's change of width towards where
  the design and the pose put it: agreement cannot see that error, gap over blur says
  where it is likely.

The corner's standard error from the edge fits (sigma) is part of the evidence, but its
weight here is 0: it follows the residual (correlation 0.82 on the bench corners), and
fitted with it, its sign flips (a larger sigma, more confidence). It serves the
adjustment's weights instead (detect.precision).

Fitted by scripts/fit_confidence.py on every other bench view of the four presets (the
first, third, ... of each preset's in scripts/bench_detect.py's VIEWS: 814 found, visible
corners, 13 % beyond 0.5 px) and checked on the others (held out: 735 corners, 11 %
beyond). Held out, the log loss is 0.180, against 0.217 under the model it replaced (no
gap over blur, a sigma weight: detect.precision's now). Corners given p in [0.9, 1] were
within 0.5 px 99 % of the time (561 corners), [0.8, 0.9) 80 % (60), [0.5, 0.8) 52 % (61),
[0.2, 0.5) 36 % (28), below 0.2 16 % (25). On et150-hard alone, where most gaps are
narrower than the blur: [0.9, 1] 93 % (15 corners), [0.8, 0.9) 72 % (36), [0.5, 0.8) 54 %
(52), where the model it replaced gave 76 % (50), 55 % (29) and 53 % (36): it was sure too
soon there. (The bench views are images of the flights scripts/bench_flight.py flies: its
figures for those flights are not held out from this fit.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# The gap over blur taken part (clipped): from gaps that show as nothing but a faint line
# to gaps seen apart at any blur the bench has.
GAP_TO_BLUR_RANGE = (0.25, 5.0)
# Where no corner of the image has one (no edge model fitted): the fit data's median, 2.9,
# rounded, so that an image with no word on it reads as a typical one.
GAP_TO_BLUR_UNKNOWN = 3.0


@dataclass(frozen=True)
class ConfidenceConfig:
    """Logistic weights of the evidence (fitted; see the module docstring)."""

    bias: float = 1.95
    per_agreement_px: float = -3.631
    per_residual_px: float = -3.642
    per_sigma_px: float = 0.0  # sigma is clipped at max_sigma_px first
    per_log_contrast: float = 0.774  # natural log of contrast in noise units (>= 1)
    per_log_gap_to_blur: float = 0.778  # natural log, clipped to GAP_TO_BLUR_RANGE
    max_sigma_px: float = 3.0


def evidence(
    agreement_px: np.ndarray, residual_px: np.ndarray, contrast_sigma: np.ndarray,
    sigma_px: np.ndarray, gap_to_blur: np.ndarray, max_sigma_px: float = 3.0,
) -> np.ndarray:  # fmt: skip
    """Give the models' inputs, shape (N, 6): 1, agreement, residual, sigma clipped at
    ``max_sigma_px``, the natural log of contrast (at least 1) and that of gap over blur.

    A corner's gap over blur is NaN beside no gap (the rim) or where no edge model was
    fitted; it is then the median of the others given, or where none is finite,
    ``GAP_TO_BLUR_UNKNOWN``. So pass one image's corners at a time.
    """
    sigma = np.minimum(np.nan_to_num(np.asarray(sigma_px, float), nan=np.inf), max_sigma_px)
    ratio = np.asarray(gap_to_blur, float).reshape(-1)
    known = np.isfinite(ratio)
    fill = float(np.median(ratio[known])) if known.any() else GAP_TO_BLUR_UNKNOWN
    ratio = np.clip(np.where(known, ratio, fill), *GAP_TO_BLUR_RANGE)
    return np.stack(
        [
            np.ones_like(sigma),
            np.asarray(agreement_px, float),
            np.asarray(residual_px, float),
            sigma,
            np.log(np.maximum(np.asarray(contrast_sigma, float), 1.0)),
            np.log(ratio),
        ],
        axis=1,
    )


# The weight fields of a model of the evidence, in the order of :func:`evidence`.
WEIGHT_FIELDS = (
    "bias", "per_agreement_px", "per_residual_px", "per_sigma_px", "per_log_contrast",
    "per_log_gap_to_blur",
)  # fmt: skip


def weights(config) -> np.ndarray:
    """Give a model's weights (6,) in the order of :func:`evidence`; ``config`` is a
    ConfidenceConfig or a detect.precision.PrecisionConfig."""
    return np.array([getattr(config, name) for name in WEIGHT_FIELDS], float)


def linear_score(x: np.ndarray, config) -> np.ndarray:
    """Give the model's linear score of the evidence ``x`` (N, 6), NaN as -50, clipped to
    [-50, 50]."""
    z = x @ weights(config)
    return np.clip(np.nan_to_num(z, nan=-50.0), -50.0, 50.0)


def corner_confidence(
    agreement_px: np.ndarray,
    residual_px: np.ndarray,
    contrast_sigma: np.ndarray,
    sigma_px: np.ndarray,
    gap_to_blur: np.ndarray,
    found: np.ndarray,
    config: ConfidenceConfig = ConfidenceConfig(),
) -> np.ndarray:
    """Give the probability that each of N corners is within 0.5 px, shape (N,).

    Parameters
    ----------
    agreement_px, residual_px, contrast_sigma, sigma_px, gap_to_blur : (N,) ndarray
        The evidence (see the module docstring and :func:`evidence`); sigma may be inf
        for unfound corners.
    found : (N,) bool ndarray
        Unfound corners get 0.
    """
    x = evidence(agreement_px, residual_px, contrast_sigma, sigma_px, gap_to_blur,
                 config.max_sigma_px)  # fmt: skip
    p = 1.0 / (1.0 + np.exp(-linear_score(x, config)))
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
