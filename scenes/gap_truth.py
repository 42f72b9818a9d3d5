"""How one image's corners read the facet gaps between them, against the truth.

Two corners face each other across every gap inside the grid: corner 3 of facet
(r, c) and corner 0 of (r, c + 1) across a column gap (corners 2 and 1 likewise), corner 1
of (r, c) and corner 0 of (r + 1, c) across a row gap (2 and 3). Along the picture's line
between them, their offsets from where the design puts them split into the gap's centre
(their mean) and its width (their difference). A detector that reads a gap narrower than
the blur by its dark line carries the centre and takes the width from the design; the
reconstruction counts such a pair by its centre alone (recon.gap_pairs), which is right
only if the centre is read without a bias. This module measures both against the truth:
each one's error, and its gain (the slope of measured on true offsets: 1 when the reading
follows the facets' moves, 0 when it stays with the design).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from recon.camera import Camera
from recon.transforms import Rigid3

# Corner k of facet (r, c) and the corner facing it across the gap beyond: a column gap
# (to col + 1) and a row gap (to row + 1); DESIGN.md's corner numbering.
ACROSS_COLUMN_GAP = {3: 0, 2: 1}
ACROSS_ROW_GAP = {1: 0, 2: 3}
KINDS = ("column", "row")


@dataclass(frozen=True)
class GapReadings:
    """Pairs of corners read in one or more images across a gap, shape (P,) each.

    Attributes
    ----------
    first : (P, 3) int ndarray
        Row, col, corner of the pair's corner on the gap's near side (the lower column or
        row); the other is the corner facing it (``ACROSS_COLUMN_GAP``, ``ACROSS_ROW_GAP``).
    kind : (P,) int ndarray
        0: a column gap (between columns, across the trough axis), 1: a row gap.
    width_design_px : (P,) ndarray
        The gap's width as the design draws it in the picture (between the two corners).
    centre_true_px, centre_measured_px : (P,) ndarray
        The gap's centre, true and as read, less the design's, along the line between
        the two corners (px).
    width_true_px, width_measured_px : (P,) ndarray
        Its width likewise (px; positive: wider than the design).
    gap_to_blur : (P,) ndarray
        The smaller of the two corners' narrowest gap over blur (detect.sharpness): the
        one known where only one is, NaN where neither is.
    """

    first: np.ndarray
    kind: np.ndarray
    width_design_px: np.ndarray
    centre_true_px: np.ndarray
    centre_measured_px: np.ndarray
    width_true_px: np.ndarray
    width_measured_px: np.ndarray
    gap_to_blur: np.ndarray

    def __len__(self) -> int:
        return len(self.kind)

    @classmethod
    def concatenate(cls, parts: list[GapReadings]) -> GapReadings:
        """Give the readings of ``parts`` together."""
        fields = cls.__dataclass_fields__
        if not parts:
            empty = {f: np.zeros(0) for f in fields}
            return cls(**{**empty, "first": np.zeros((0, 3), np.int64), "kind": np.zeros(0, int)})
        return cls(**{f: np.concatenate([getattr(p, f) for p in parts]) for f in fields})

    def subset(self, mask: np.ndarray) -> GapReadings:
        """Give the pairs where ``mask`` (P,) is true."""
        return GapReadings(**{f: getattr(self, f)[mask] for f in self.__dataclass_fields__})


def gap_readings(
    camera: Camera,
    cam_from_world: Rigid3,
    design_corners_m: np.ndarray,
    ids: np.ndarray,
    measured_px: np.ndarray,
    true_px: np.ndarray,
    gap_to_blur: np.ndarray | None = None,
) -> GapReadings:
    """Give the gaps read in one image, from its corners and their truth.

    Parameters
    ----------
    camera : Camera
    cam_from_world : Rigid3
        The image's true pose (the design's corners are projected with it).
    design_corners_m : (R, C, 4, 3) ndarray
        The design's corners, trough frame.
    ids : (N, 3) int ndarray
        Row, col, corner of each corner read.
    measured_px, true_px : (N, 2) ndarray
        Where each was read, and its true pixel (NaN rows are left out).
    gap_to_blur : (N,) ndarray, optional
        Each corner's narrowest gap over blur.

    Returns
    -------
    GapReadings
        Every pair of facing corners both read and with a truth.

    Raises
    ------
    ValueError
        The arrays do not have one row per corner.
    """
    ids = np.asarray(ids, np.int64).reshape(-1, 3)
    measured = np.asarray(measured_px, float).reshape(-1, 2)
    true = np.asarray(true_px, float).reshape(-1, 2)
    design = np.asarray(design_corners_m, float)
    ratio = np.full(len(ids), np.nan) if gap_to_blur is None else np.asarray(gap_to_blur, float)
    if not len(measured) == len(true) == len(ratio) == len(ids):
        raise ValueError(
            f"gap_readings: {len(ids)} ids, {len(measured)} measured, {len(true)} true pixels"
            f" and {len(ratio)} gap-to-blur values: one of each per corner"
        )
    row_of = {tuple(i): j for j, i in enumerate(ids.tolist())}
    a_rows, b_rows, kinds = [], [], []
    for j, (r, c, k) in enumerate(ids.tolist()):
        for kind, (table, step) in enumerate(
            ((ACROSS_COLUMN_GAP, (0, 1)), (ACROSS_ROW_GAP, (1, 0)))
        ):
            if k in table:
                other = row_of.get((r + step[0], c + step[1], table[k]))
                if other is not None:
                    a_rows.append(j)
                    b_rows.append(other)
                    kinds.append(kind)
    a, b = np.array(a_rows, np.int64), np.array(b_rows, np.int64)
    ok = np.isfinite(measured[a]).all(1) & np.isfinite(measured[b]).all(1)
    ok &= np.isfinite(true[a]).all(1) & np.isfinite(true[b]).all(1)
    a, b, kind = a[ok], b[ok], np.array(kinds, np.int64)[ok]
    design_a = camera.project_world(design[ids[a, 0], ids[a, 1], ids[a, 2]], cam_from_world)
    design_b = camera.project_world(design[ids[b, 0], ids[b, 1], ids[b, 2]], cam_from_world)
    line = design_b - design_a
    width_design = np.linalg.norm(line, axis=1)
    line /= np.maximum(width_design, 1e-12)[:, None]

    def along(v: np.ndarray) -> np.ndarray:
        return np.einsum("ij,ij->i", v, line)

    return GapReadings(
        ids[a],
        kind,
        width_design,
        along((true[a] + true[b] - design_a - design_b) / 2),
        along((measured[a] + measured[b] - design_a - design_b) / 2),
        along(true[b] - true[a] - design_b + design_a),
        along(measured[b] - measured[a] - design_b + design_a),
        np.fmin(ratio[a], ratio[b]),
    )


def _slope(true: np.ndarray, measured: np.ndarray) -> float | None:
    """Give the slope of ``measured`` on ``true`` (with an intercept: a shift common to
    them, such as the pose's, does not count), or None when the true values hardly vary
    (fewer than 10, or a spread under 0.01 px)."""
    if len(true) < 10 or np.std(true) < 0.01:
        return None
    return float(np.polyfit(true, measured, 1)[0])


def summary(readings: GapReadings) -> dict:
    """Give ``pairs``, ``centre_rms_px`` (the centre's error), ``centre_gain``,
    ``width_rms_px`` and ``width_gain`` of ``readings`` (None where there are too few)."""
    return {
        "pairs": len(readings),
        "centre_rms_px": _rms(readings.centre_measured_px - readings.centre_true_px),
        "centre_gain": _slope(readings.centre_true_px, readings.centre_measured_px),
        "width_rms_px": _rms(readings.width_measured_px - readings.width_true_px),
        "width_gain": _slope(readings.width_true_px, readings.width_measured_px),
    }


def _rms(error_px: np.ndarray) -> float | None:
    """Give the RMS of ``error_px``, None when empty."""
    return float(np.sqrt(np.mean(error_px**2))) if len(error_px) else None
