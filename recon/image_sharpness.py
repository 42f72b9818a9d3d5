"""The flight's pictures against their facet gaps: the report's word on whether the gaps
were seen apart, and the warning when they were not.

Detection measures each image's blur against the widths of its gaps (detect.sharpness).
Where the gaps are narrower than a few blur sigmas, their widths are read near the
design's, a facet's offset moves its edges in the picture by only part of what it should,
and the whole survey reads canting short of its size. Measured canting against true
canting over a flight's facets (the least-squares slope, about x and about y; recon.analysis.
score's ``canting_gain``), by the flight's median gap over blur: et150-hard 1.1 (a 4 px
motion streak, a 1.2 px lens blur) 0.51 and 0.55; et150-hard without the motion blur 1.6:
0.74 and 0.66; et150-hard without it and with half its lens blur 2.5: 0.92 and 0.87;
et150-orbit 2.4: 1.01 and 1.00; et150-lawnmower 4.5: 0.99 and 1.01. A user
cannot see that in the figures themselves, which look plausible, only smaller; so it is
said, with what to change: fly lower (wider gaps in pixels) or expose shorter (less
motion blur).
"""

from __future__ import annotations

import numpy as np

from detect.sharpness import UNRESOLVED_GAP_TO_BLUR, Sharpness


def flight_sharpness(per_image: dict[str, Sharpness | None]) -> dict | None:
    """Give report.json's ``sharpness`` section from each image's sharpness, or None when
    no image has one.

    Returns
    -------
    dict
        ``images`` (each image's :class:`Sharpness` fields and whether its gaps are
        unresolved), the medians over the images (``blur_px``, ``narrow_gap_px``,
        ``gap_to_blur``), ``images_unresolved`` (how many), ``unresolved_below`` (the
        ratio below which an image counts) and ``warning`` (empty when the flight's median
        is above it).
    """
    known = {name: s for name, s in per_image.items() if s is not None}
    if not known:
        return None
    images = [
        {"image": name, **s.to_dict(), "unresolved": s.unresolved} for name, s in known.items()
    ]
    ratio = float(np.median([s.gap_to_blur for s in known.values()]))
    blur = float(np.median([s.blur_px for s in known.values()]))
    gap = float(np.median([s.narrow_gap_px for s in known.values()]))
    unresolved = sum(s.unresolved for s in known.values())
    warning = ""
    if ratio < UNRESOLVED_GAP_TO_BLUR:
        warning = (
            f"the facet gaps are narrower than the blur can part in {unresolved} of"
            f" {len(known)} images (median gap {gap:.1f} px against a blur of {blur:.1f} px,"
            f" 1 sigma: {ratio:.1f} times it, below {UNRESOLVED_GAP_TO_BLUR:g}): their widths"
            " are read near the design's, and canting comes out smaller than it is (on a"
            " synthetic flight, at half its size at 1.1 times, two thirds at 1.6); fly lower"
            " or expose shorter"
        )
    return {
        "blur_px": blur,
        "narrow_gap_px": gap,
        "gap_to_blur": ratio,
        "images_unresolved": unresolved,
        "unresolved_below": UNRESOLVED_GAP_TO_BLUR,
        "warning": warning,
        "images": images,
    }
