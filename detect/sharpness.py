"""How sharp a picture is for its facet gaps: the edges' fitted blur against the gaps' widths.

A gap between two facets narrower than a few blur sigmas no longer shows its two edges,
only one dark line: its centre is read (to about 0.1 px down to 1.75 times the blur, 0.2
px below: scripts/bench_detect.py's ``detect_gap_readings``), its width hardly at all, so
the edge models (detect.edge_fit) hold it near the design's. A facet moved or canted then
moves its edges in the picture by only part of what it should, and the survey reads
canting short of its size. No setting of the detector gets all of it back; a lower flight
(wider gaps in pixels) or a shorter exposure (less motion blur) does, which is why a user
is told.

Measured on the bench views of the four presets (scripts/bench_detect.py,
``detect_offset_gain_by_gap_to_blur``; 1472 corners): the share of a corner's true offset
from the design that its measurement carries (the least-squares slope of measured on true
offsets), by the corner's narrowest gap for its blur (gap over blur at the edge where that
is the smaller):

=============  =======  ======
gap / blur     corners  gain
=============  =======  ======
below 1.25     104      0.45
1.25 - 1.75    127      0.64
1.75 - 2.5     310      0.69
2.5 - 3.5      346      0.85
3.5 - 5        328      0.97
above 5        257      1.00
=============  =======  ======

The bins mix presets: the lowest are all et150-hard's, and within its corners the gain
hardly rises with the ratio (0.45 to 0.63 up to 3.5, too few corners beyond: its rim row
reflects the ground, its views are oblique), where within et150-orbit's it is 0.76 from
1.75 to 2.5, 0.94 from 2.5 to 3.5 and 1.05 beyond (0.86 on its 18 corners below 1.75).
The ratio stands for the pictures' sharpness, not for every cause.

A flight's reconstruction wins part of it back (it reads narrow column gaps by their
centre, recon/gap_pairs.py, and sees each facet from many sides), not all: measured canting
against true canting over a flight's facets (about x, about y; scripts/bench_flight.py's
``flight_canting_gain_by_gap_to_blur``), by the flight's median of its images' gap over
blur: et150-hard 1.4: 0.71, 0.70; et150-hard without its motion blur 1.7: 0.90, 0.79;
et150-hard without it and with half its lens blur 2.9: 0.91, 0.86; et150-orbit 2.6: 0.99,
0.99; et150-lawnmower 4.6: 0.98, 1.00.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

# Below this median of gap over blur, a flight of such images reads canting short of its
# size: et150-hard at 1.4 read it at about 0.7 of its size, without its motion blur (1.7)
# at about 0.8; et150-orbit (2.6) at its full size, et150-hard with a sharper lens (2.9) at
# 0.9 (other causes than the blur there). Between this and MARGINAL_GAP_TO_BLUR the gaps
# are barely seen apart: the bench's corners from 1.75 to 2.5 carry 0.69 of their offsets.
UNRESOLVED_GAP_TO_BLUR = 2.0
MARGINAL_GAP_TO_BLUR = 2.5


@dataclass(frozen=True)
class Sharpness:
    """One image's blur against its gaps, over the corners it reports.

    Each corner is taken at its edge with the narrowest gap for its blur (the smaller of
    its two edges' gap over blur: a motion streak blurs edges across it, not along it).

    Attributes
    ----------
    blur_px : float
        Median of those edges' fitted blur (1 sigma of a Gaussian, px).
    narrow_gap_px : float
        Median of their gaps' widths (px).
    gap_to_blur : float
        Median over the corners of their gap over blur.
    corners : int
        How many corners the medians are taken over (those beside a gap, with a blur).
    """

    blur_px: float
    narrow_gap_px: float
    gap_to_blur: float
    corners: int

    @property
    def unresolved(self) -> bool:
        """Whether the gaps are too narrow for the blur to be seen apart (see
        ``UNRESOLVED_GAP_TO_BLUR``)."""
        return self.gap_to_blur < UNRESOLVED_GAP_TO_BLUR

    def to_dict(self) -> dict:
        """Give the plain dict of the fields (report.json, the detection cache)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> Sharpness:
        """Give the sharpness :meth:`to_dict` wrote.

        Raises
        ------
        KeyError, TypeError, ValueError
            A field missing or not a number.
        """
        return cls(
            float(data["blur_px"]), float(data["narrow_gap_px"]), float(data["gap_to_blur"]),
            int(data["corners"]),
        )  # fmt: skip


def _edge_of(gap_px: np.ndarray, blur_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Give each of N corners' narrowest gap for its blur: the gap (px) and the blur of the
    edge whose gap over blur is the smaller, (N,) each; NaN beside no gap or without a
    blur. The arguments as :func:`gap_to_blur`'s."""
    gap = np.median(np.asarray(gap_px, float), axis=2)  # (N, 2)
    blur = np.asarray(blur_px, float).reshape(gap.shape)
    # 0 is the predictor's word for no facet beyond (the module's outer edge).
    use = (gap > 0) & np.isfinite(blur) & (blur > 0)
    ratio = np.where(use, gap / np.where(use, blur, 1.0), np.inf)
    edge = np.argmin(ratio, axis=1)
    rows = np.arange(len(gap))
    some = use.any(axis=1)
    return (
        np.where(some, gap[rows, edge], np.nan),
        np.where(some, blur[rows, edge], np.nan),
    )


def gap_to_blur(gap_px: np.ndarray, blur_px: np.ndarray) -> np.ndarray:
    """Give each of N corners' gap over blur at its edge with the narrowest gap for its
    blur, shape (N,); NaN beside no gap or without a fitted blur.

    Parameters
    ----------
    gap_px : (N, 2, K) ndarray
        The width (px) of the gap beyond each of a corner's two edges at its K profiles;
        0 where no facet lies beyond (detect.corners.CornerQuery.gap_px).
    blur_px : (N, 2) ndarray
        Each edge's fitted blur; NaN where none was fitted
        (detect.corners.CornerMeasurements.blur_px).
    """
    gap, blur = _edge_of(gap_px, blur_px)
    return gap / blur


def sharpness(gap_px: np.ndarray, blur_px: np.ndarray) -> Sharpness | None:
    """Give the sharpness over N corners, or None when none is beside a gap with a blur;
    the arguments as :func:`gap_to_blur`'s."""
    gap, blur = _edge_of(gap_px, blur_px)
    use = np.isfinite(gap)
    if not use.any():
        return None
    return Sharpness(
        float(np.median(blur[use])), float(np.median(gap[use])),
        float(np.median(gap[use] / blur[use])), int(use.sum()),
    )  # fmt: skip
