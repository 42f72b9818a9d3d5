"""How sharp a picture is for its facet gaps: the edges' fitted blur against the gaps' widths.

A gap between two facets narrower than a few blur sigmas no longer shows its two edges,
only one dark line: its centre is read well, its width hardly at all, so the edge models
(detect.edge_fit) hold it near the design's. A facet moved or canted then moves its edges
in the picture by only part of what it should, and the survey reads canting short of its
size. No setting of the detector gets that back; a lower flight (wider gaps in pixels) or a
shorter exposure (less motion blur) does, which is why a user is told.

Measured on the bench views of the four presets (scripts/bench_detect.py,
``detect_offset_gain_by_gap_to_blur``; 1433 corners): the share of a corner's true offset
from the design that its measurement carries (the least-squares slope of measured on true
offsets), by the narrowest gap beside the corner over the corner's blur:

=============  =======  ======
gap / blur     corners  gain
=============  =======  ======
below 1.25     137      0.41
1.25 - 1.75    111      0.61
1.75 - 2.5     328      0.72
2.5 - 3.5      298      0.95
3.5 - 5        328      0.97
above 5        231      0.99
=============  =======  ======

A flight's reconstruction wins part of it back (it reads narrow column gaps by their
centre, recon/gap_pairs.py, and sees each facet from many sides), not all: measured canting
against true canting over a flight's facets (about x, about y), by the flight's median of
its images' gap over blur: et150-hard 1.1: 0.51, 0.55; et150-hard without its motion blur
1.6: 0.74, 0.66; et150-hard without it and with half its lens blur 2.5: 0.92, 0.87;
et150-orbit 2.4: 1.01, 1.00; et150-lawnmower 4.5: 0.99, 1.01.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

# Below this median of gap over blur, an image's gaps are read short of their facets'
# offsets, and a flight of such images reads canting short of its size: between et150-hard
# without motion blur (1.6: canting read at 0.7 of its size) and et150-orbit (2.4: all of
# it) or et150-hard with a sharper lens (2.5: 0.9).
UNRESOLVED_GAP_TO_BLUR = 2.0


@dataclass(frozen=True)
class Sharpness:
    """One image's blur against its gaps, over the corners it reports.

    Attributes
    ----------
    blur_px : float
        Median of the corners' fitted blur (1 sigma of a Gaussian, px; the blurrier of a
        corner's two edges).
    narrow_gap_px : float
        Median of the narrowest gap beside each corner (px; the module's outer edge has
        none).
    gap_to_blur : float
        Median over the corners of their narrowest gap over their blur.
    corners : int
        How many corners the medians are taken over (those beside a gap, with a blur).
    """

    blur_px: float
    narrow_gap_px: float
    gap_to_blur: float
    corners: int

    @property
    def unresolved(self) -> bool:
        """Whether the narrow gaps are read short of the facets' offsets (see the module
        docstring)."""
        return self.gap_to_blur < UNRESOLVED_GAP_TO_BLUR

    def to_dict(self) -> dict:
        """Give the plain dict of the fields (report.json, the detection cache)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> Sharpness:
        """Give the sharpness :meth:`to_dict` wrote."""
        return cls(
            float(data["blur_px"]), float(data["narrow_gap_px"]), float(data["gap_to_blur"]),
            int(data["corners"]),
        )  # fmt: skip


def narrowest_gap_px(gap_px: np.ndarray) -> np.ndarray:
    """Give the narrowest gap (px) beside each of N corners, shape (N,): the smaller of
    its two edges' median gap widths, inf beside none (the module's outer edge).

    Parameters
    ----------
    gap_px : (N, 2, K) ndarray
        The width (px) of the gap beyond each of a corner's two edges at its K profiles;
        0 where no facet lies beyond (detect.corners.CornerQuery.gap_px).
    """
    edge_gap = np.median(np.asarray(gap_px, float), axis=2)  # (N, 2)
    # Half a pixel and less is no gap (the predictor's 0 for the outer edge).
    return np.where(edge_gap > 0.5, edge_gap, np.inf).min(axis=1)


def gap_to_blur(gap_px: np.ndarray, blur_px: np.ndarray) -> np.ndarray:
    """Give each of N corners' narrowest gap over its blur, shape (N,); NaN beside no gap
    or without a fitted blur.

    Parameters
    ----------
    gap_px : (N, 2, K) ndarray
        As :func:`narrowest_gap_px`'s.
    blur_px : (N,) ndarray
        Each corner's fitted blur; NaN where none was fitted
        (detect.corners.CornerMeasurements.blur_px).
    """
    gap = narrowest_gap_px(gap_px)
    blur = np.asarray(blur_px, float)
    use = np.isfinite(gap) & np.isfinite(blur) & (blur > 0)
    return np.where(use, gap / np.where(use, blur, 1.0), np.nan)


def sharpness(gap_px: np.ndarray, blur_px: np.ndarray) -> Sharpness | None:
    """Give the sharpness over N corners, or None when none is beside a gap with a blur;
    the arguments as :func:`gap_to_blur`'s."""
    ratio = gap_to_blur(gap_px, blur_px)
    use = np.isfinite(ratio)
    if not use.any():
        return None
    return Sharpness(
        float(np.median(np.asarray(blur_px, float)[use])),
        float(np.median(narrowest_gap_px(gap_px)[use])),
        float(np.median(ratio[use])),
        int(use.sum()),
    )
