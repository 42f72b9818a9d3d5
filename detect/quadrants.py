"""The facet corner in a region of interest from its contour, to the pixel (reference study).

Around a predicted corner, the region (sized from the facet's size in the picture) is
denoised and binarised as the study does, and the corner is read from the contour of the
facet's own blob: the blob's point farthest towards the corner. This is the first,
pixel-level reading that tolerates a pose tens of pixels off; the sub-pixel corner comes
from the facet's edges afterwards (detect.corners).

Each step, and why:

- Gaussian blur: sensor noise would otherwise break the binary blobs into speckle.
- Otsu's threshold on the region: mirrors and gaps (or the ground beyond an outer edge)
  are two populations of grey whose split differs from region to region (shading,
  reflections), so the level is found per region, not set.
- the facet's class (bright or dark) is read at a probe point inside the facet: mirrors
  reflect the sky brighter or darker than what lies between them.
- morphological opening: cuts the thin bridges noise and blur leave across a narrow gap,
  which would merge the facet with its neighbour.
- the blob that holds the probe, its outer contour as a polygon, and the polygon's vertex
  farthest along the corner's bisector out of the facet: the facet's corner.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class ContourConfig:
    """Contour corner settings."""

    blur_sigma_px: float = 1.0
    open_px: int = 3  # side of the opening's structuring element (odd)
    probe_share: float = 0.5  # probe this share of the region's half size into the facet
    min_half_px: float = 12.0  # smallest region half size
    # Corners whose facet shows less (half_px, the farthest profile's distance: an edge the
    # border cuts 15 px or less from its corner, recon.predict's border_along_px, or a
    # facet whose shorter edge is under about 50 px in the picture) are not read: the
    # region holds more than the facet, and their contours were 1.6-4.6 px off on
    # lawnmower's view 15, where the pose they pulled cost three other corners (the edges
    # read them to 0.1 px).
    min_facet_px: float = 18.0
    max_half_px: float = 60.0  # largest (cost; beyond, the pose is not the problem)
    polygon_px: float = 1.5  # tolerance of the contour's polygon (cv2.approxPolyDP)


def contour_corners(
    image: np.ndarray,
    corner_uv_px: np.ndarray,
    into_facet: np.ndarray,
    half_px: np.ndarray,
    config: ContourConfig = ContourConfig(),
) -> tuple[np.ndarray, np.ndarray]:
    """Give each corner read from its facet's contour, to about a pixel.

    Parameters
    ----------
    image : (H, W) uint8 ndarray
        Full-resolution grey image.
    corner_uv_px : (N, 2) ndarray
        Predicted corners.
    into_facet : (N, 2) ndarray
        Unit bisectors of the corners' two edges, pointing into the facet.
    half_px : (N,) ndarray
        Half size of each region of interest (from the facet's size in the picture); a
        corner with less than ``config.min_facet_px`` is not read.

    Returns
    -------
    uv_px : (N, 2) ndarray
        The corners found (the prediction where none was).
    found : (N,) bool ndarray
    """
    n = len(corner_uv_px)
    uv = np.asarray(corner_uv_px, float).copy()
    found = np.zeros(n, bool)
    halves = np.clip(np.asarray(half_px, float), config.min_half_px, config.max_half_px)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (config.open_px, config.open_px))
    h_img, w_img = image.shape[:2]
    for i in range(n):
        if half_px[i] < config.min_facet_px:
            continue
        half = int(np.ceil(halves[i]))
        origin = np.rint(corner_uv_px[i]).astype(int) - half  # the region's (u, v) corner
        u0, v0 = int(origin[0]), int(origin[1])
        if u0 < 0 or v0 < 0 or u0 + 2 * half >= w_img or v0 + 2 * half >= h_img:
            continue
        roi = image[v0 : v0 + 2 * half + 1, u0 : u0 + 2 * half + 1]
        corner = _corner_in(roi, corner_uv_px[i] - origin, into_facet[i], half, kernel, config)
        if corner is not None:
            uv[i] = corner + origin
            found[i] = True
    return uv, found


def _corner_in(
    roi: np.ndarray, corner: np.ndarray, into: np.ndarray, half: int, kernel: np.ndarray,
    config: ContourConfig,
) -> np.ndarray | None:  # fmt: skip
    """Give the corner (ROI pixels) of the facet blob holding the probe, or None."""
    blurred = cv2.GaussianBlur(roi, (0, 0), config.blur_sigma_px)
    _, binary = cv2.threshold(blurred, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
    probe = np.round(corner + config.probe_share * half * into).astype(int)
    size = binary.shape[0]
    if not (0 <= probe[0] < size and 0 <= probe[1] < size):
        return None
    if binary[probe[1], probe[0]] == 0:
        binary = 255 - binary
    binary = cv2.morphologyEx(binary, cv2.MORPH_OPEN, kernel)
    if binary[probe[1], probe[0]] == 0:
        return None
    # The 4-connected blob holding the probe: a flood fill from it marks the same pixels
    # as labelling every component and picking the probe's, at a tenth of the cost.
    mask = np.zeros((size + 2, size + 2), np.uint8)
    flags = 4 | cv2.FLOODFILL_MASK_ONLY | (1 << 8)
    cv2.floodFill(binary, mask, (int(probe[0]), int(probe[1])), 0, 0, 0, flags)
    blob = mask[1:-1, 1:-1]
    contours, _ = cv2.findContours(blob, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return None
    contour = max(contours, key=cv2.contourArea)
    # The contour as a polygon: its vertices sit on the blob's corners, where the extreme
    # point of the raw contour rides along whichever edge is nearer the bisector.
    polygon = cv2.approxPolyDP(contour, config.polygon_px, True).reshape(-1, 2).astype(float)
    # Vertices on the region's border are where the blob was cut, not facet corners.
    inner = (polygon > 0).all(axis=1) & (polygon < size - 1).all(axis=1)
    polygon = polygon[inner]
    if len(polygon) < 1:
        return None
    reach = (polygon - corner) @ -np.asarray(into, float)
    apex = polygon[np.argmax(reach)]
    # An apex at the region's edge is a blob running out of it: the corner lies beyond.
    if apex.min() < 2.0 or apex.max() > size - 3.0:
        return None
    return apex
