"""The flight's pictures against their facet gaps: the report's word on whether the gaps
were seen apart, and the warning when they were not.

Detection measures each image's blur against the widths of its gaps (detect.sharpness).
Where the gaps are narrower than a few blur sigmas, their widths are read near the
design's, a facet's offset moves its edges in the picture by only part of what it should,
and the whole survey reads canting short of its size. Measured canting against true
canting over a flight's facets (the least-squares slope, about x and about y; recon.analysis.
score's ``canting_gain``; scripts/bench_flight.py), by the flight's median gap over blur:
et150-hard 1.4 (a 4 px motion streak, a 1.2 px lens blur) 0.71 and 0.70; et150-hard
without the motion blur 1.7: 0.90 and 0.79; et150-hard without it and with half its lens
blur 2.9: 0.91 and 0.86; et150-orbit 2.6: 0.99 and 0.99; et150-lawnmower 4.6: 0.98 and 1.00.
(With corners reported only from a confidence of 0.2 under the confidence before the
present one, the first two read 0.52 and 0.52, 0.72 and 0.63: on a blurred flight the
least sure corners are most of what is seen of some facets.)
A user
cannot see that in the figures themselves, which look plausible, only smaller; so it is
said, with what to change: fly lower (wider gaps in pixels) or expose shorter (less
motion blur).
"""

from __future__ import annotations

import numpy as np

from detect.sharpness import MARGINAL_GAP_TO_BLUR, UNRESOLVED_GAP_TO_BLUR, Sharpness


def flight_sharpness(per_image: dict[str, Sharpness | None]) -> dict | None:
    """Give report.json's ``sharpness`` section from each image's sharpness, or None when
    no image has one.

    Returns
    -------
    dict
        ``images`` (each image's :class:`Sharpness` fields and whether its gaps are
        unresolved), the medians over the images (``blur_px``, ``narrow_gap_px``,
        ``gap_to_blur``), ``images_unresolved`` (how many), ``unresolved_below`` and
        ``marginal_below`` (the ratios of the two messages), ``warning`` (the flight's
        median below the first, or a third of its images: canting read short of its size)
        and ``note`` (the median below the second: it may be); empty strings when not.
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
    seen = (
        f"the facet gaps are {ratio:.1f} times the blur (median gap {gap:.1f} px, blur"
        f" {blur:.1f} px, 1 sigma), {unresolved} of {len(known)} images below"
        f" {UNRESOLVED_GAP_TO_BLUR:g}"
    )
    warning = note = ""
    if ratio < UNRESOLVED_GAP_TO_BLUR:
        warning = (
            f"{seen}: gaps so narrow for the blur are read near their design width, and"
            " canting comes out smaller than it is (on synthetic flights, at about 0.7"
            " of its size at 1.4 times, 0.8 at 1.7); fly lower or expose shorter"
        )
    elif 3 * unresolved >= len(known):
        warning = (
            f"{seen}: in those images the gaps are read near their design width, and the"
            " canting of the facets seen mostly there may come out smaller than it is; fly"
            " lower or expose shorter where they were taken"
        )
    elif ratio < MARGINAL_GAP_TO_BLUR:
        note = (
            f"{seen}: the gaps are barely seen apart, and canting may come out short of"
            " its size (the synthetic flights measured read it at 0.8 of its size at 1.7"
            " times, at its full size at 2.6)"
        )
    return {
        "blur_px": blur,
        "narrow_gap_px": gap,
        "gap_to_blur": ratio,
        "images_unresolved": unresolved,
        "unresolved_below": UNRESOLVED_GAP_TO_BLUR,
        "marginal_below": MARGINAL_GAP_TO_BLUR,
        "warning": warning,
        "note": note,
        "images": images,
    }


def log_sharpness(sharpness: dict | None, where: object, log) -> None:
    """Log :func:`flight_sharpness`'s warning (as a warning) or note (as info), prefixed
    with ``where`` (the images' folder)."""
    if sharpness is None:
        return
    if sharpness["warning"]:
        log.warning("%s: %s", where, sharpness["warning"])
    elif sharpness["note"]:
        log.info("%s: %s", where, sharpness["note"])
