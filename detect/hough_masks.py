"""The pictures the Hough lattice is found in: undistorted, binarised, gap centre lines.

The reference study's denoising (NREL 2023) before its Hough transform: the picture is
undistorted (the gaps along the trough are straight only there), blurred, split into
mirrors and ground (Otsu) with the thin dark gaps cut out (black-hat), and reduced to
one-pixel lines: the gaps' centre lines and the collector's outline. Also the way back,
undistorted points to raw pixels, and each line pixel's direction.
"""

from __future__ import annotations

import cv2
import numpy as np

from detect.hough_config import HoughGridConfig
from detect.preprocess import noise_sigma


def undistort_picture(
    reduced: np.ndarray, camera_matrix: np.ndarray, dist_coeffs: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Give the picture undistorted (same camera matrix) and the mask of pixels it covers.

    Returns
    -------
    undistorted : (h, w) uint8 ndarray
    valid : (h, w) bool ndarray
        Pixels whose source lies in the picture, less a margin: the fill beyond its border
        would give Canny an edge along the border.
    """
    h, w = reduced.shape
    map_u, map_v = cv2.initUndistortRectifyMap(
        camera_matrix, dist_coeffs, None, camera_matrix, (w, h), cv2.CV_32FC1
    )
    undistorted = cv2.remap(reduced, map_u, map_v, cv2.INTER_LINEAR, borderValue=0)
    inside = cv2.remap(
        np.full((h, w), 255, np.uint8), map_u, map_v, cv2.INTER_NEAREST, borderValue=0
    )
    valid = cv2.erode(inside, np.ones((7, 7), np.uint8), borderType=cv2.BORDER_CONSTANT) > 0
    return undistorted, valid


def _robust_spread(values: np.ndarray) -> tuple[float, float]:
    median = float(np.median(values))
    return median, 1.4826 * float(np.median(np.abs(values - median)))


def facet_masks(
    undistorted: np.ndarray, config: HoughGridConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Give the binarised pictures the edges are taken from: facets 255, all else 0.

    Each step of the reference study's denoising is there for a reason:

    - grey (the input): the gaps are dark in every colour channel; colour adds nothing.
    - Gaussian blur: sensor noise would give Canny speckle edges in the plain mirror faces
      and split Otsu's classes.
    - Otsu binarisation of the blurred picture: mirrors against ground and gaps, with no
      hand-set threshold (the mirrors' brightness depends on what they reflect).
    - black-hat (closing minus picture) above its noise: the gaps between facets
      are lines darker than the mirrors on both sides and often too thin (a centimetre at
      15 m is under a reduced pixel) for the plain threshold to split the facets; black-hat
      keeps exactly such thin dark lines and drops slow brightness changes (reflections,
      vignetting). Pieces shorter than ``min_piece_px`` are dropped (specks of an edge's
      pixel staircase, texture); the rest are cut out of the mirror mask.
    - morphological opening: removes specks of bright ground and noise that would give
      short edges; it leaves the gap cuts (they are dark) as they are. A closing is not
      used: it would fill the gaps.

    Parameters
    ----------
    undistorted : (h, w) uint8 ndarray

    Returns
    -------
    three (h, w) uint8 ndarrays or None
        The mirrors read as the brighter class and as the darker one, and the thin dark
        lines; None when the two classes barely differ (no mirrors against ground).
    """
    blurred = cv2.GaussianBlur(undistorted, (0, 0), config.blur_sigma_px)
    level, bright = cv2.threshold(blurred, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
    # Otsu splits any picture in two, plain noise too: the classes must stand apart by
    # many times the pixel noise to be mirrors and ground.
    contrast = float(blurred[blurred > level].mean() - blurred[blurred <= level].mean())
    if contrast < config.min_contrast_sigmas * noise_sigma(undistorted):
        return None
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (config.blackhat_px, config.blackhat_px))
    # In floating point: the faint gaps are a grey level or two deep at the reduced scale.
    smooth = cv2.GaussianBlur(undistorted.astype(np.float32), (0, 0), config.blur_sigma_px)
    blackhat = cv2.morphologyEx(smooth, cv2.MORPH_BLACKHAT, kernel)
    # The level is the response's noise over the plain areas that fill most of the
    # picture, not an Otsu split of the response: where a receiver or a shadow edge is in
    # view, Otsu's level lies above the faint gaps (et150-orbit: 18 against gaps of 1-15).
    median, spread = _robust_spread(blackhat[::4, ::4].astype(np.float32))
    level = max(config.min_blackhat, median + 6.0 * spread)
    gaps = _long_only((blackhat > level).astype(np.uint8) * 255, config.min_piece_px) > 0
    opening = cv2.getStructuringElement(cv2.MORPH_RECT, (config.open_px, config.open_px))
    # Mirrors are brighter than the ground when they reflect the sky and darker when they
    # reflect the ground or lie in shade: both readings are given.
    masks = tuple(
        cv2.morphologyEx(np.where(gaps, 0, cls).astype(np.uint8), cv2.MORPH_OPEN, opening)
        for cls in (bright, 255 - bright)
    )
    return masks[0], masks[1], gaps.astype(np.uint8) * 255


def _long_only(lines: np.ndarray, min_length_px: int) -> np.ndarray:
    """Give the thin-line mask without pieces shorter than ``min_length_px`` (specks of
    the edges' pixel staircase and of texture: gaps are long)."""
    _, label, stats, _ = cv2.connectedComponentsWithStats(lines, connectivity=8)
    size = np.maximum(stats[:, cv2.CC_STAT_WIDTH], stats[:, cv2.CC_STAT_HEIGHT])
    keep = size >= min_length_px
    keep[0] = False
    return np.where(keep[label], 255, 0).astype(np.uint8)


def centre_lines(
    mask: np.ndarray, thin: np.ndarray, valid: np.ndarray, config: HoughGridConfig
) -> np.ndarray:
    """Give the gap centre lines and the collector's outline, one pixel wide.

    A gap has two flanks, and Canny on the mask gives both: the centre line is wanted.
    The mask closed over the widest gap is the collector's silhouette: Canny on it gives
    its outer edges (once each), and the gaps inside it, thinned, their centre lines. The
    thin dark lines are thinned wherever they are: where mirrors are part bright and part
    dark, the gaps between them lie in neither class's silhouette.

    Returns
    -------
    (h, w) uint8 ndarray
        255 on lines inside ``valid``.
    """
    size = config.close_px
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))
    silhouette = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, kernel)
    outline = cv2.Canny(silhouette, 50, 150)
    gaps = cv2.bitwise_or(cv2.bitwise_and(silhouette, cv2.bitwise_not(mask)), thin)
    lines = cv2.bitwise_or(outline, cv2.ximgproc.thinning(gaps))
    lines[~valid] = 0
    return lines


def canny_lines(
    undistorted: np.ndarray, thin: np.ndarray, valid: np.ndarray, config: HoughGridConfig
) -> np.ndarray:
    """Give Canny's edges of the picture with the thin gaps' centre lines, one pixel wide.

    The reference study's own edges. Where the mirrors' grey matches the ground's (a blue
    sky reflected over tan sand is one grey), neither Otsu reading has the collector's
    outline; its edges are still there. The thresholds clear the noise: the median
    gradient (L1, as Canny's) is the noise's over the plain areas that fill most of a
    picture. A gap gives two flanks: the line families merge them.

    Returns
    -------
    (h, w) uint8 ndarray
        255 on lines inside ``valid``.
    """
    blurred = cv2.GaussianBlur(undistorted, (0, 0), config.canny_blur_sigma_px)
    small = blurred[::2, ::2]
    gradient = np.abs(cv2.Sobel(small, cv2.CV_32F, 1, 0)) + np.abs(
        cv2.Sobel(small, cv2.CV_32F, 0, 1)
    )
    noise = float(np.median(gradient))
    level = float(np.median(small))
    low = max(5.0, 0.08 * level, 2.5 * noise)
    high = max(10.0, 0.2 * level, 5.0 * noise)
    lines = cv2.bitwise_or(cv2.Canny(blurred, low, high), cv2.ximgproc.thinning(thin))
    lines[~valid] = 0
    return lines


def orientation(lines: np.ndarray) -> np.ndarray:
    """Give each pixel's line normal angle (rad, (-pi/2, pi/2]) from the structure tensor.

    The tensor of the lines picture blurred gives edges and thin ridges alike the
    direction across them (a ridge's own gradient vanishes on its crest).
    """
    smooth = cv2.GaussianBlur(lines.astype(np.float32), (0, 0), 1.0)
    gu = cv2.Sobel(smooth, cv2.CV_32F, 1, 0)
    gv = cv2.Sobel(smooth, cv2.CV_32F, 0, 1)
    juu = cv2.GaussianBlur(gu * gu, (0, 0), 2.0)
    jvv = cv2.GaussianBlur(gv * gv, (0, 0), 2.0)
    juv = cv2.GaussianBlur(gu * gv, (0, 0), 2.0)
    return 0.5 * np.arctan2(2.0 * juv, juu - jvv)


def distort_points(
    uv_undistorted_px: np.ndarray, camera_matrix: np.ndarray, dist_coeffs: np.ndarray
) -> np.ndarray:
    """Give raw pixels (M, 2) of undistorted ones (M, 2) (same camera matrix)."""
    if len(uv_undistorted_px) == 0:
        return uv_undistorted_px.copy()
    xy = cv2.undistortPoints(  # with no distortion: pixels to normalised coordinates
        uv_undistorted_px.reshape(-1, 1, 2), camera_matrix, None
    ).reshape(-1, 2)
    rays = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
    uv, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), camera_matrix, dist_coeffs)
    return uv.reshape(-1, 2)
