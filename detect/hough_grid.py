"""The facet-gap lattice of one image with no pose prior: Canny, Hough lines, intersections.

The reference study's second way of finding points of interest (NREL 2023): denoise and
binarise the picture, take its edges, find straight lines by the Hough transform, sort
them into the two directions of the facet grid and intersect them. Everything here is in
pixels of the reduced image (:class:`detect.preprocess.GreyImage`); 3D and the design are
recon's (``recon.no_prior`` labels the lattice and solves the pose).

The picture is undistorted first: the gaps along the trough are straight in 3D and only
an undistorted picture shows them straight, as the Hough transform needs. The gaps across
the trough follow the parabola and are arcs in any picture; their Hough line is a chord,
so each line is followed along its pixels as a quadratic, and every crossing is measured
again from the pixels about it (a short arc is straight to a fraction of a pixel).

The picture is read four ways (mirrors brighter than the ground, darker, the thin gaps
alone, and Canny's edges with the thin gaps); :func:`find_grids` gives the lattice of
each, :func:`find_grid` the one whose lines cross most often.

The stages live in their own modules: detect.hough_masks (undistorted, binarised and
lines pictures), detect.hough_lines (Hough peaks, families, one curve per gap),
detect.hough_crossings (the crossings, measured again) and detect.hough_config.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from detect.hough_config import HoughGridConfig
from detect.hough_crossings import lattice_crossings
from detect.hough_lines import family_lines, hough_lines, split_families
from detect.hough_masks import (
    canny_lines,
    centre_lines,
    distort_points,
    facet_masks,
    orientation,
    undistort_picture,
)

__all__ = ["HoughGrid", "HoughGridConfig", "facet_masks", "find_grid", "find_grids"]

log = logging.getLogger(__name__)

_DEFAULTS = HoughGridConfig()
READINGS = ("bright", "dark", "gaps", "canny")  # the readings of a picture, in order


@dataclass(frozen=True)
class HoughGrid:
    """The lattice of facet-gap lines found in one image.

    Attributes
    ----------
    lines : tuple of two (n_k, 2) ndarrays
        Per family, the lines as (rho_px, theta_rad), ``u cos(theta) + v sin(theta) = rho``
        in undistorted reduced pixels, ordered across the family. Family 0 runs closer to
        the image's u axis than family 1.
    uv_px : (M, 2) ndarray
        The crossings in raw (distorted) reduced pixels.
    uv_undistorted_px : (M, 2) ndarray
        The same, undistorted (the camera matrix unchanged).
    lattice_ij : (M, 2) int ndarray
        Index of each crossing's line in family 0 and in family 1.
    message : str
        Why there is no grid; empty when there is one.
    bends : tuple of two (n_k, 3) ndarrays
        Per line, the quadratic (b2, b1, b0) of the curve's offset along the normal from
        the line, in px, as a function of the distance t (px) along the line from its foot
        point ``rho (cos theta, sin theta)``: the gaps across the trough are arcs.
    lines_px : (h, w) uint8 ndarray or None
        The picture of gap centre lines and outline (undistorted) the lattice was found
        in: 255 on lines.
    reading : str
        Which reading of the picture that is: "bright" or "dark" (the mirrors as Otsu's
        brighter or darker class, outline and gaps), "gaps" (the thin gaps alone) or
        "canny" (Canny's edges and the thin gaps).
    """

    lines: tuple[np.ndarray, np.ndarray]
    uv_px: np.ndarray
    uv_undistorted_px: np.ndarray
    lattice_ij: np.ndarray
    message: str = ""
    bends: tuple[np.ndarray, np.ndarray] = (np.zeros((0, 3)), np.zeros((0, 3)))
    lines_px: np.ndarray | None = field(default=None, repr=False)
    reading: str = ""

    @property
    def found(self) -> bool:
        """Tell whether a grid was found."""
        return not self.message

    def __len__(self) -> int:
        return len(self.uv_px)


def _no_grid(message: str) -> HoughGrid:
    empty = np.zeros((0, 2))
    return HoughGrid((empty, empty), empty, empty, np.zeros((0, 2), np.int64), message)


def _grid_of(
    edges: np.ndarray, valid: np.ndarray, config: HoughGridConfig
) -> (
    tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray], np.ndarray, np.ndarray]
    | str
):
    """Give the line families of one lines picture, their bends, and their crossings
    (undistorted px, (M, 2), and lattice ids, (M, 2)), or why there are none."""
    normal_rad = orientation(edges)
    raw_lines = hough_lines(edges, config)
    families = split_families(raw_lines, config)
    if isinstance(families, str):
        return families
    ev, eu = np.nonzero(edges)
    edge_uv = np.stack([eu, ev], 1).astype(np.float64)
    edge_normal = normal_rad[ev, eu]
    fam = [family_lines(raw_lines[f], edge_uv, edge_normal, config) for f in families]
    lines, bends = (fam[0][0], fam[1][0]), (fam[0][1], fam[1][1])
    if min(len(f) for f in lines) < config.min_lines:
        return f"{len(lines[0])} and {len(lines[1])} gap lines"
    uv_und, ij = lattice_crossings(lines, bends, edges, normal_rad, valid, config)
    if len(uv_und) == 0:
        return "the gap lines do not cross on edges"
    return lines, bends, uv_und, ij


def find_grids(
    reduced: np.ndarray,
    camera_matrix: np.ndarray,
    dist_coeffs: np.ndarray,
    config: HoughGridConfig = _DEFAULTS,
) -> list[HoughGrid]:
    """Give the facet-gap lattices of a picture, one per reading of it: two line families
    and their crossings each.

    Parameters
    ----------
    reduced : (h, w) uint8 ndarray
        The grey picture reduced for the coarse search (``GreyImage.reduced``).
    camera_matrix : (3, 3) ndarray
        Of the reduced picture (full-resolution one scaled: ``u_r = (u + 0.5) f - 0.5``).
    dist_coeffs : (5,) ndarray
        OpenCV's (k1, k2, p1, p2, k3).
    config : HoughGridConfig

    Returns
    -------
    list of HoughGrid
        A grid with a message saying why, and nothing in it, where a reading has none.
    """
    reduced = np.asarray(reduced)
    if reduced.ndim != 2 or reduced.dtype != np.uint8:
        raise ValueError(f"expected an (h, w) uint8 picture, got {reduced.shape} {reduced.dtype}")
    camera_matrix = np.asarray(camera_matrix, np.float64).reshape(3, 3)
    dist_coeffs = np.asarray(dist_coeffs, np.float64).reshape(-1)
    undistorted, valid = undistort_picture(reduced, camera_matrix, dist_coeffs)
    masks = facet_masks(undistorted, config)
    if masks is None:
        return [_no_grid("no facet grid: no contrast between mirrors and ground")]
    # Readings: the mirrors brighter than the ground, darker, the thin gaps alone (no
    # outline: where shadows and the ground's edges clutter it, the gaps inside the
    # collector are the grid), and Canny's edges (below).
    readings = [centre_lines(mask, masks[2], valid, config) for mask in masks[:2]]
    readings.append(np.where(valid, cv2.ximgproc.thinning(masks[2]), 0).astype(np.uint8))
    # And Canny's edges (the study's): the outline where mirrors and ground are one grey.
    readings.append(canny_lines(undistorted, masks[2], valid, config))
    out = []
    for name, lines_px in zip(READINGS, readings, strict=True):
        found = _grid_of(lines_px, valid, config)
        if isinstance(found, str):
            out.append(replace(_no_grid(f"no facet grid: {found}"), reading=name))
            continue
        lines, bends, uv_und, ij = found
        log.debug("hough grid: %d x %d lines, %d crossings", *map(len, lines), len(ij))
        uv = distort_points(uv_und, camera_matrix, dist_coeffs)
        out.append(HoughGrid(lines, uv, uv_und, ij, bends=bends, lines_px=lines_px, reading=name))
    return out


def find_grid(
    reduced: np.ndarray,
    camera_matrix: np.ndarray,
    dist_coeffs: np.ndarray,
    config: HoughGridConfig = _DEFAULTS,
) -> HoughGrid:
    """Give the facet-gap lattice of a picture: of :func:`find_grids`, the reading whose
    lines cross most often (the first one's message when none has a grid)."""
    grids = find_grids(reduced, camera_matrix, dist_coeffs, config)
    found = [g for g in grids if g.found]
    return max(found, key=len) if found else grids[0]
