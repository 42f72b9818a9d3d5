"""Decode an image to grey, and the denoised feature maps the coarse search runs on."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

log = logging.getLogger(__name__)


class ImageReadError(ValueError):
    """An image file cannot be decoded; the message names the file."""


@dataclass(frozen=True)
class GreyImage:
    """One image in grey at full resolution and reduced for the coarse search.

    Attributes
    ----------
    full : (H, W) uint8 ndarray
    reduced : (h, w) uint8 ndarray
        ``full`` resized by ``factor`` (area averaging).
    factor : float
        Reduced pixels per full pixel (0.25 for a quarter); ``u_r = (u + 0.5) f - 0.5``.
    """

    full: np.ndarray
    reduced: np.ndarray
    factor: float


def reduction_for(width_px: int, target_px: int = 1400) -> float:
    """Give the power-of-two factor that brings the long side near ``target_px``."""
    factor = 1.0
    while width_px * factor > 1.5 * target_px:
        factor /= 2.0
    return factor


def read_grey(path: str | Path, target_px: int = 1400) -> GreyImage:
    """Decode ``path`` to grey once, and reduce it for the coarse search.

    The full image is decoded once (a JPEG cannot be decoded in part); the reduced copy is
    made by area averaging, cheaper than a second reduced decode.

    Raises
    ------
    ImageReadError
        The file is missing or not an image OpenCV can decode.
    """
    path = Path(path)
    if not path.is_file():
        raise ImageReadError(f"{path}: image not found")
    return grey_from_bytes(np.fromfile(str(path), dtype=np.uint8), str(path), target_px)


def grey_from_bytes(data: bytes | np.ndarray, name: str, target_px: int = 1400) -> GreyImage:
    """Decode an encoded image (the file's bytes) to grey; ``name`` names it in errors.

    Raises
    ------
    ImageReadError
        Not an image OpenCV can decode.
    """
    buffer = np.frombuffer(data, np.uint8) if isinstance(data, bytes) else data
    full = cv2.imdecode(buffer, cv2.IMREAD_GRAYSCALE) if buffer.size else None
    if full is None:
        raise ImageReadError(f"{name}: not an image OpenCV can decode (corrupt or truncated?)")
    return grey_from_array(full, target_px)


def grey_from_array(image: np.ndarray, target_px: int = 1400) -> GreyImage:
    """Give the :class:`GreyImage` of an (H, W) or (H, W, 3) BGR array."""
    image = np.asarray(image)
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if image.dtype != np.uint8:
        image = np.clip(image, 0, 255).astype(np.uint8)
    factor = reduction_for(image.shape[1], target_px)
    if factor < 1.0:
        reduced = cv2.resize(image, None, fx=factor, fy=factor, interpolation=cv2.INTER_AREA)
    else:
        reduced = image
    return GreyImage(image, reduced, factor)


def noise_sigma(image: np.ndarray, step: int = 16) -> float:
    """Give a robust estimate of the pixel noise (grey levels) from neighbour differences.

    The median absolute difference of horizontally adjacent pixels, on every ``step``-th
    row, ignores edges (they are few) and costs little on a 20 MP image.
    """
    rows = image[::step]
    diff = cv2.absdiff(rows[:, 1:], rows[:, :-1])
    # In float32, as np.median of the float32 differences gave it before.
    return float(max(0.5, 1.4826 * np.float32(median_u8(diff)) / np.sqrt(2.0)))


def median_u8(values: np.ndarray) -> float:
    """Give the median of 8-bit ``values`` (any shape), as np.median gives it (the mean of
    the two middle values of an even count), from their histogram: a tenth of a sort's
    cost on a million values (fewer than 2^24 of them)."""
    # calcHist counts in float32, exact below 2^24 values; np.bincount would first widen
    # every value to 64 bits.
    hist = cv2.calcHist([np.ascontiguousarray(values).reshape(-1, 1)], [0], None, [256], [0, 256])
    return _median_of_counts(hist.reshape(-1).astype(np.int64))


def _median_of_counts(counts: np.ndarray) -> float:
    """Give the median of values 0, 1, 2, ... seen ``counts`` (K,) times each (np.median's:
    the mean of the two middle values of an even count); NaN for none."""
    cumulative = np.cumsum(counts)
    n = int(cumulative[-1]) if len(cumulative) else 0
    if n == 0:
        return float("nan")
    lower = int(np.searchsorted(cumulative, (n - 1) // 2, side="right"))
    upper = int(np.searchsorted(cumulative, n // 2, side="right"))
    return 0.5 * (lower + upper)


def _median_int(values: np.ndarray) -> float:
    """Give the median of non-negative whole numbers ``values`` (any shape, any dtype), as
    np.median gives it, from their counts."""
    return _median_of_counts(np.bincount(values.reshape(-1).astype(np.intp)))


def edge_distance_map(
    reduced: np.ndarray, cap_px: float, axis_vanishing_px: np.ndarray, along_tol_deg: float = 30.0
) -> np.ndarray:
    """Give the distance (px) from every pixel to the nearest facet-gap or edge pixel that
    runs along the trough axis, and to the nearest one that does not.

    The denoising follows the reference study, each step for a reason:

    - Gaussian blur: the read and shot noise of the sensor would otherwise give Canny
      thousands of speckle edges in the plain mirror faces.
    - black-hat (closing minus image): the gaps between facets are thin lines darker than
      the mirrors on both sides; black-hat keeps exactly such thin dark lines and drops
      the slow brightness changes of reflections and vignetting.
    - Otsu binarisation of the black-hat response: separates gap lines from the residual
      texture without a hand-set threshold.
    - Canny on the blurred image, OR-ed in: outer edges of the trough have no gap, only a
      brightness step against the ground.
    - morphological opening of the line mask is not used: the lines are one pixel wide at
      the reduced scale and would vanish.

    Then the features are split by direction. Clouds reflected in a cylindrical mirror are
    drawn out along its axis, so their edges run along it: matched against the along-axis
    features only, the edges across the trough (the column gaps) see none of that clutter.

    Parameters
    ----------
    reduced : (h, w) uint8 ndarray
    cap_px : float
    axis_vanishing_px : (3,) ndarray
        The trough axis's vanishing point in homogeneous pixels of ``reduced`` (K R e_y
        of the pose prior): a line along the axis through pixel p heads for it.
    along_tol_deg : float
        How far (deg) a feature may turn from the axis and still run along it.

    Returns
    -------
    (2, h, w) float32 ndarray
        The distances to along-axis and to other features, capped at ``cap_px``.
    """
    blurred = cv2.GaussianBlur(reduced, (0, 0), 1.0)
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (5, 5))
    blackhat = cv2.morphologyEx(blurred, cv2.MORPH_BLACKHAT, kernel)
    level, _ = cv2.threshold(blackhat, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
    # On a noisy picture Otsu splits the noise itself (a fifth of the pixels became
    # "lines"): the level must also clear the response's own spread over plain areas.
    # Medians of 8-bit values and of whole numbers from their counts (the same values as
    # np.median, a few times quicker): the spread is the median of twice the distances.
    sample = blackhat[::4, ::4]
    med = median_u8(sample)
    spread = 1.4826 * (_median_int(np.abs(2 * sample.astype(np.intp) - round(2 * med))) / 2)
    # 0 or 255, as Canny's: > the level (8-bit threshold compares with its floor, the same).
    _, lines = cv2.threshold(blackhat, max(level, 3.0, med + 6.0 * spread), 255, cv2.THRESH_BINARY)
    median = median_u8(blurred[::4, ::4])
    # Canny's thresholds clear the noise too: the median gradient (L1, as Canny's) is the
    # noise's over the plain areas that fill most of a picture.
    small = blurred[::2, ::2]
    gx = cv2.Sobel(small, cv2.CV_32F, 1, 0)
    gy = cv2.Sobel(small, cv2.CV_32F, 0, 1)
    grad = _median_int(np.abs(gx) + np.abs(gy))  # Sobel of 8 bits: whole numbers
    low = max(5.0, 0.08 * median, 2.5 * grad)
    high = max(10.0, 0.2 * median, 5.0 * grad)
    features = cv2.bitwise_or(lines, cv2.Canny(blurred, low, high))
    row, col = _nonzero(features)
    jxx, jyy, jxy = _structure_tensor_at(blurred, row, col)
    # Along the axis at a pixel is towards the vanishing point. Directions compare by
    # their double angles (a line's direction is defined up to its sign): the feature's
    # normal (jxx - jyy, 2 jxy) and the axis (du^2 - dv^2, 2 du dv). A feature runs along
    # the axis when its normal is within the tolerance of square to it, cos 2a < -cos 2 tol.
    v = np.asarray(axis_vanishing_px, float)
    du = v[0] - col * v[2]
    dv = v[1] - row * v[2]
    dot = (jxx - jyy) * (du * du - dv * dv) + 4.0 * jxy * du * dv
    norms = np.hypot(jxx - jyy, 2.0 * jxy) * (du * du + dv * dv) + 1e-12
    along = dot / norms < -np.cos(2.0 * np.radians(along_tol_deg))
    out = np.empty((2, *reduced.shape), np.float32)
    for k, mine in enumerate((along, ~along)):
        _capped_distance(reduced.shape, row[mine], col[mine], cap_px, out[k])
    return out


def _structure_tensor_at(
    blurred: np.ndarray, row: np.ndarray, col: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Give the structure tensor's jxx, jyy, jxy (N,) of ``blurred`` (h, w) at pixels
    ``row``, ``col`` (N,): Sobel gradients' products under a Gaussian of 2 px.

    The tensor gives a direction to the middle of a thin line as well, where the gradient
    itself vanishes. It is computed on the rows about the pixels only, grown by the
    Gaussian's reach (8 px) and Sobel's (1 px): rows that far inside a band of whole rows
    filter as in the whole picture, and the band meets the picture's own border where
    the pixels come that near it. (A crop in columns as well rounds differently in the
    last bit now and then: OpenCV's row filter takes another path on a narrow picture.)
    """
    if not len(row):
        return np.zeros(0, np.float32), np.zeros(0, np.float32), np.zeros(0, np.float32)
    top = max(int(row.min()) - 9, 0)
    band = blurred[top : min(int(row.max()) + 10, blurred.shape[0])]
    gx = cv2.Sobel(band, cv2.CV_32F, 1, 0)
    gy = cv2.Sobel(band, cv2.CV_32F, 0, 1)
    r = row - top
    return tuple(
        cv2.GaussianBlur(prod, (0, 0), 2.0)[r, col] for prod in (gx * gx, gy * gy, gx * gy)
    )


def _capped_distance(
    shape: tuple[int, int], row: np.ndarray, col: np.ndarray, cap_px: float,
    out: np.ndarray | None = None,
) -> np.ndarray:  # fmt: skip
    """Give the distance (px, float32, capped at ``cap_px``) from every pixel of a picture
    of ``shape`` to the nearest of the pixels ``row``, ``col`` (N,); in ``out`` when given.

    On the whole picture: on a crop about the pixels, distanceTransform's sums round
    differently in the last bit.
    """
    # distanceTransform measures to the nearest zero pixel.
    free = np.ones(shape, np.uint8)
    free[row, col] = 0
    dist = cv2.distanceTransform(free, cv2.DIST_L2, 3)
    return np.minimum(dist, np.float32(cap_px), out=out)


def _nonzero(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Give the rows and columns (N,) of the nonzero pixels of an 8-bit ``mask`` (h, w), in
    np.nonzero's order (row by row), by OpenCV's findNonZero (a third of its cost)."""
    points = cv2.findNonZero(mask)
    if points is None:
        return np.zeros(0, np.intp), np.zeros(0, np.intp)
    points = points.reshape(-1, 2)
    return points[:, 1].astype(np.intp), points[:, 0].astype(np.intp)
