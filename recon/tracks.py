"""Tracks from grid ids: the same id in two images is, by definition, the same 3D point.

No descriptor matching: a facet corner's (row, col, corner), or a marker corner's id, is
the correspondence. An id seen twice in one image is ambiguous and dropped.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from detect.observations import Observations

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Tracks:
    """Observations grouped into 3D points, one entry per (image, point).

    Attributes
    ----------
    image_names : tuple of str
        Indexed by ``image_index``.
    point_keys : (P, K) int ndarray
        The id of each 3D point: ``(row, col, corner)`` for facet corners (K = 3),
        ``(marker_corner,)`` for ArUco corners (K = 1).
    image_index : (N,) int ndarray
    point_index : (N,) int ndarray
        Row of ``point_keys`` each observation belongs to.
    uv_px : (N, 2) float ndarray
        Raw (distorted) pixels.
    weight : (N,) float ndarray
        Relative weight of each observation (from the detection confidence), > 0.
    observation_index : (N,) int ndarray
        Row of the observations the tracks were built from (build_tracks' input order);
        defaults to 0..N-1.
    """

    image_names: tuple[str, ...]
    point_keys: np.ndarray
    image_index: np.ndarray
    point_index: np.ndarray
    uv_px: np.ndarray
    weight: np.ndarray
    observation_index: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = len(np.asarray(self.image_index))
        object.__setattr__(self, "image_names", tuple(self.image_names))
        object.__setattr__(self, "point_keys", np.asarray(self.point_keys, np.int64))
        object.__setattr__(self, "image_index", np.asarray(self.image_index, np.int64))
        object.__setattr__(self, "point_index", np.asarray(self.point_index, np.int64))
        object.__setattr__(self, "uv_px", np.asarray(self.uv_px, float).reshape(n, 2))
        object.__setattr__(self, "weight", np.asarray(self.weight, float).reshape(n))
        rows = np.arange(n) if self.observation_index is None else self.observation_index
        object.__setattr__(self, "observation_index", np.asarray(rows, np.int64).reshape(n))
        if self.point_keys.ndim != 2:
            raise ValueError(f"Tracks: point_keys must be (P, K), got {self.point_keys.shape}")
        if len(self.point_index) != n or len(self.weight) != n:
            raise ValueError("Tracks: image_index, point_index, uv_px, weight differ in length")

    def __len__(self) -> int:
        return len(self.image_index)

    @property
    def n_images(self) -> int:
        """Give the number of images (observed or not)."""
        return len(self.image_names)

    @property
    def n_points(self) -> int:
        """Give the number of 3D points."""
        return len(self.point_keys)

    def views_per_point(self) -> np.ndarray:
        """Give the number of observations of each point, shape (P,)."""
        return np.bincount(self.point_index, minlength=self.n_points)

    def by_image(self) -> list[np.ndarray]:
        """Give the observation indices of each image, in tracks order, length n_images."""
        order = np.argsort(self.image_index, kind="stable")
        bounds = np.searchsorted(self.image_index[order], np.arange(self.n_images + 1))
        return [order[bounds[i] : bounds[i + 1]] for i in range(self.n_images)]

    def subset(self, mask: np.ndarray) -> Tracks:
        """Give the tracks with only the observations where ``mask`` (N,) is true.

        Points and images keep their indices (a point may end with no observation).
        """
        return Tracks(
            self.image_names,
            self.point_keys,
            self.image_index[mask],
            self.point_index[mask],
            self.uv_px[mask],
            self.weight[mask],
            self.observation_index[mask],
        )


def build_tracks(
    image_names: tuple[str, ...],
    image_index: np.ndarray,
    keys: np.ndarray,
    uv_px: np.ndarray,
    weight: np.ndarray | None = None,
) -> Tracks:
    """Give tracks from observations labelled by integer keys.

    Parameters
    ----------
    image_names : tuple of str
    image_index : (N,) int ndarray
    keys : (N, K) int ndarray
        Id of the point each observation sees; equal rows are the same point.
    uv_px : (N, 2) ndarray
    weight : (N,) ndarray, optional
        Defaults to 1; non-positive weights drop the observation.

    Returns
    -------
    Tracks
        Points sorted by key. An id seen more than once in one image is dropped from that
        image (the detector could not tell which is which).
    """
    image_index = np.asarray(image_index, np.int64).reshape(-1)
    keys = np.asarray(keys, np.int64).reshape(len(image_index), -1)
    uv_px = np.asarray(uv_px, float).reshape(len(image_index), 2)
    weight = np.ones(len(image_index)) if weight is None else np.asarray(weight, float)
    keep = (weight > 0) & np.all(np.isfinite(uv_px), axis=1)
    point_keys, point_index = np.unique(keys, axis=0, return_inverse=True)
    point_index = point_index.reshape(-1)
    pair = image_index * (len(point_keys) + 1) + point_index
    _, inverse, counts = np.unique(pair, return_inverse=True, return_counts=True)
    duplicate = counts[inverse.reshape(-1)] > 1
    if np.any(duplicate & keep):
        log.info("dropped %d observations of ids seen twice in one image", int(np.sum(duplicate)))
    keep &= ~duplicate
    return Tracks(
        tuple(image_names),
        point_keys.reshape(len(point_keys), -1),
        image_index[keep],
        point_index[keep],
        uv_px[keep],
        weight[keep],
        np.flatnonzero(keep),
    )


# An observation's weight is its inverse variance: from the standard error the detector
# gives it (observations.csv's sigma_px, detect.precision), or where there is none (truth,
# hand clicks, older files) from its confidence. The confidence is the probability that
# the corner lies within 0.5 px of the truth (detect.confidence); for an error of sigma px
# per axis, normal and the same in u and v, that probability is 1 - exp(-0.125 / sigma^2),
# so 1 / sigma^2 = -8 ln(1 - p). Weights are relative to a corner at CONFIDENCE_CAP, sigma
# SIGMA_CAP_PX (0.13 px, about the surest the detector's models give), which surer ones
# count as: the models tell corners apart no better there.
CONFIDENCE_CAP = 0.999
SIGMA_CAP_PX = float(np.sqrt(-0.125 / np.log1p(-CONFIDENCE_CAP)))
# The floor: a corner below even odds (confidence 0.5, sigma 0.42 px) counts as one at
# even odds. On a blurred flight such corners are much of what is seen of some facets, and
# the surer ones share the errors of the gaps the blur hides (detect.sharpness): floors
# of 0.01, 0.05, 0.1 and 0.2 gave et150-hard's flight canting RMSE x / y of 1.02 / 1.24,
# 0.93 / 1.12, 0.82 / 1.01 and 0.80 / 0.87 mrad (z 0.27, 0.26, 0.29, 0.32), and
# et150-orbit's and -lawnmower's the same to 0.005 mrad up to 0.1, worse at 0.2 (y 0.069
# against 0.065, 0.256 against 0.245).
# Against the confidence itself as the weight (variances 1 / p, floored at 0.05): canting
# RMSE x / y / z on et150-orbit's flight 0.073 / 0.065 / 0.033 mrad against
# 0.089 / 0.080 / 0.040, on -lawnmower's 0.16 / 0.24 / 0.065 against 0.17 / 0.28 / 0.076,
# on -hard's 0.82 / 1.01 / 0.29 against 1.04 / 1.08 / 0.26. The confidence squared or to
# the fourth power gained less on the first two and lost on et150-hard's y (1.35, 1.29).
MIN_WEIGHT = 0.1


def weight_from_confidence(confidence: np.ndarray, min_weight: float = MIN_WEIGHT) -> np.ndarray:
    """Give each observation's weight: the inverse variance its confidence implies,
    relative to a corner at ``CONFIDENCE_CAP``, floored at ``min_weight``.

    Parameters
    ----------
    confidence : (N,) ndarray
        Detection confidences in [0, 1] (NaN counts as 0).
    min_weight : float
        The floor, in (0, 1].

    Returns
    -------
    (N,) ndarray
        Weights in [min_weight, 1].
    """
    p = np.clip(np.nan_to_num(np.asarray(confidence, float), nan=0.0), 0.0, CONFIDENCE_CAP)
    return np.maximum(np.log1p(-p) / np.log1p(-CONFIDENCE_CAP), min_weight)


def weight_from_sigma(sigma_px: np.ndarray, min_weight: float = MIN_WEIGHT) -> np.ndarray:
    """Give each observation's weight from its standard error: its inverse variance
    relative to a corner at ``SIGMA_CAP_PX``, floored at ``min_weight`` (as
    :func:`weight_from_confidence` gives it for the confidence that error implies).

    Parameters
    ----------
    sigma_px : (N,) ndarray
        Standard errors (px, per axis), positive; NaN or inf count as no evidence (the
        floor; :func:`observation_weights` takes the confidence's word there instead).

    Returns
    -------
    (N,) ndarray
        Weights in [min_weight, 1].
    """
    sigma = np.nan_to_num(np.asarray(sigma_px, float), nan=np.inf)
    return np.maximum((SIGMA_CAP_PX / np.maximum(sigma, SIGMA_CAP_PX)) ** 2, min_weight)


def observation_weights(observations: Observations, min_weight: float = MIN_WEIGHT) -> np.ndarray:
    """Give each observation's weight (N,): from its ``sigma_px`` where it has one, from its
    confidence where not."""
    sigma = observations.sigma_px
    return np.where(
        np.isfinite(sigma),
        weight_from_sigma(sigma, min_weight),
        weight_from_confidence(observations.confidence, min_weight),
    )


def tracks_from_observations(observations: Observations, min_weight: float = MIN_WEIGHT) -> Tracks:
    """Give tracks of facet corners keyed by ``(row, col, corner)``.

    Parameters
    ----------
    observations : Observations
    min_weight : float
        The floor of the weights (:func:`observation_weights`).
    """
    keys = np.stack([observations.row, observations.col, observations.corner], axis=1)
    weight = observation_weights(observations, min_weight)
    return build_tracks(
        observations.image_names, observations.image_index, keys, observations.uv_px, weight
    )
