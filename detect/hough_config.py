"""Settings of the facet-gap lattice search with no pose prior (detect.hough_grid)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from detect.settings import FromTable


@dataclass(frozen=True)
class HoughGridConfig(FromTable):
    """Settings of the lattice search, in pixels of the reduced image."""

    TABLE: ClassVar[str] = "hough grid config"

    blur_sigma_px: float = 1.0  # Gaussian blur before binarising (sensor noise)
    canny_blur_sigma_px: float = 1.5  # ... before Canny (the fourth reading)
    blackhat_px: int = 7  # black-hat kernel: dark lines narrower than this are gaps
    min_blackhat: float = 1.0  # grey levels: weaker dark lines are not gaps
    min_piece_px: int = 15  # shorter pieces of dark line are specks, not gaps
    open_px: int = 3  # opening of the facet mask: specks of ground and noise go
    close_px: int = 31  # closing over the widest gap: the collector's silhouette
    min_votes_share: float = 0.04  # Hough votes, as a share of the image's long side
    theta_step_deg: float = 0.5  # Hough angle resolution
    max_lines: int = 300  # strongest Hough lines kept
    max_family_spread_deg: float = 30.0  # farther from its family's direction: not a grid line
    min_family_angle_deg: float = 30.0  # the two families' directions differ at least this
    merge_px: float = 8.0  # lines closer (gap flanks, Hough duplicates) are one line ...
    merge_share: float = 0.15  # ... and so are lines closer than this share of the spacing
    band_px: float = 3.0  # edge pixels this near a line are refitted to it
    bend_rounds: int = 4  # rounds of following an arc from its Hough line
    window_share: float = 0.3  # crossing window radius, share of the local line spacing
    window_max_px: float = 60.0  # ... at most
    window_min_px: float = 12.0  # ... at least (an arm needs min_arm_px beyond junction_px)
    normal_tolerance_deg: float = 20.0  # edge pixels turned more from a line are not its
    junction_px: float = 5.0  # edge pixels this near a crossing are not fitted
    min_arm_px: int = 8  # edge pixels per line in a crossing's window, to keep the crossing
    min_lines: int = 2  # per family, for a grid
    min_contrast_sigmas: float = 6.0  # mirrors and ground differ by this many noise sigmas
