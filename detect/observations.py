"""The observation record, the contract between detect and recon, and observations.csv."""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

COLUMNS = ("image", "row", "col", "corner", "u", "v", "confidence")
# Beyond DESIGN.md's columns: how each corner was found, and its standard error (px, per
# axis, as detect.precision's model gives it, the scale of its weight in the adjustment;
# empty where none was estimated: truth, hand clicks, older files).
EXTRA_COLUMNS = ("method", "sigma_px")


@dataclass(frozen=True)
class Observations:
    """Facet-corner observations in raw (distorted) pixels, one entry per (image, corner).

    Attributes
    ----------
    image_names : tuple of str
        The images, indexed by ``image_index``.
    image_index : (N,) int ndarray
    row, col, corner : (N,) int ndarray
        Grid id of the corner (DESIGN.md).
    uv_px : (N, 2) float ndarray
        Raw pixel position, pixel centres at integers.
    confidence : (N,) float ndarray
        In [0, 1].
    method : (N,) str ndarray
        How the corner was found (``"truth"``, ``"predicted"``, ``"hough"``, ``"manual"``...).
    sigma_px : (N,) float ndarray
        The corner's standard error (px, per axis) for the adjustment's weights, as
        detect.precision's model gives it (a scale for the weights more than a calibrated
        error: see there); NaN where none was estimated (the weight then comes from the
        confidence, recon.tracks). All NaN when not given.
    """

    image_names: tuple[str, ...]
    image_index: np.ndarray
    row: np.ndarray
    col: np.ndarray
    corner: np.ndarray
    uv_px: np.ndarray
    confidence: np.ndarray
    method: np.ndarray
    sigma_px: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = len(np.asarray(self.image_index))
        for name in ("image_index", "row", "col", "corner"):
            object.__setattr__(self, name, np.asarray(getattr(self, name), dtype=np.int64))
        object.__setattr__(self, "uv_px", np.asarray(self.uv_px, float).reshape(n, 2))
        object.__setattr__(self, "confidence", np.asarray(self.confidence, float).reshape(n))
        object.__setattr__(self, "method", np.asarray(self.method, dtype=str).reshape(n))
        sigma = np.full(n, np.nan) if self.sigma_px is None else self.sigma_px
        object.__setattr__(self, "sigma_px", np.asarray(sigma, float).reshape(-1))
        object.__setattr__(self, "image_names", tuple(self.image_names))
        for name in ("row", "col", "corner", "confidence", "sigma_px"):
            if len(getattr(self, name)) != n:
                raise ValueError(
                    f"Observations: {name} has {len(getattr(self, name))} entries, not {n}"
                )

    def __len__(self) -> int:
        return len(self.image_index)

    @classmethod
    def empty(cls, image_names: tuple[str, ...] = ()) -> Observations:
        """Give a record with no observations."""
        z = np.zeros(0, dtype=np.int64)
        return cls(image_names, z, z, z, z, np.zeros((0, 2)), np.zeros(0), np.zeros(0, str))

    def subset(self, mask: np.ndarray) -> Observations:
        """Give the observations where ``mask`` (N,) is true (or at the given indices)."""
        return Observations(
            self.image_names,
            self.image_index[mask],
            self.row[mask],
            self.col[mask],
            self.corner[mask],
            self.uv_px[mask],
            self.confidence[mask],
            self.method[mask],
            self.sigma_px[mask],
        )

    @staticmethod
    def concatenate(parts: list[Observations]) -> Observations:
        """Join records, merging their image lists by name."""
        names: list[str] = []
        for part in parts:
            names += [n for n in part.image_names if n not in names]
        lookup = {n: i for i, n in enumerate(names)}
        if not parts:
            return Observations.empty()
        remap = [np.array([lookup[n] for n in p.image_names], dtype=np.int64) for p in parts]
        return Observations(
            tuple(names),
            np.concatenate(
                [
                    r[p.image_index] if len(p) else p.image_index
                    for r, p in zip(remap, parts, strict=True)
                ]
            ),
            np.concatenate([p.row for p in parts]),
            np.concatenate([p.col for p in parts]),
            np.concatenate([p.corner for p in parts]),
            np.concatenate([p.uv_px for p in parts]),
            np.concatenate([p.confidence for p in parts]),
            np.concatenate([p.method for p in parts]),
            np.concatenate([p.sigma_px for p in parts]),
        )

    def to_csv(self) -> str:
        """Give observations.csv text (DESIGN.md columns plus ``EXTRA_COLUMNS``)."""
        out = io.StringIO()
        writer = csv.writer(out, lineterminator="\n")
        writer.writerow((*COLUMNS, *EXTRA_COLUMNS))
        for i in range(len(self)):
            writer.writerow(
                (
                    self.image_names[self.image_index[i]],
                    int(self.row[i]),
                    int(self.col[i]),
                    int(self.corner[i]),
                    f"{self.uv_px[i, 0]:.4f}",
                    f"{self.uv_px[i, 1]:.4f}",
                    f"{self.confidence[i]:.4f}",
                    self.method[i],
                    _sigma_text(self.sigma_px[i]),
                )
            )
        return out.getvalue()


def _sigma_text(sigma_px: float) -> str:
    """Give a standard error as written: 5 significant digits (0.13 px and 0.013 px both
    kept to 1e-4 of themselves), empty where unknown or infinite."""
    return f"{sigma_px:.5g}" if np.isfinite(sigma_px) else ""


class ObservationsFormatError(ValueError):
    """observations.csv (or a hand-clicked points file) is malformed."""


def read_observations_csv(path: str | Path, *, need_confidence: bool = True) -> Observations:
    """Read observations.csv, or hand-clicked points (``image,row,col,corner,u,v``).

    Raises
    ------
    ObservationsFormatError
        With a message naming the file, the line and the problem.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ObservationsFormatError(f"{path}: cannot read ({exc})") from None
    return observations_from_csv_text(text, str(path), need_confidence=need_confidence)


def observations_from_csv_text(
    text: str, source: str = "observations.csv", *, need_confidence: bool = True
) -> Observations:
    """Parse observations.csv text; errors name ``source``, the line and the problem."""
    path = source
    reader = csv.DictReader(io.StringIO(text))
    required = COLUMNS if need_confidence else COLUMNS[:6]
    missing = [c for c in required if c not in (reader.fieldnames or [])]
    if missing:
        raise ObservationsFormatError(f"{path}: missing columns {missing}")
    names: dict[str, int] = {}
    rows: list[tuple] = []
    for line, rec in enumerate(reader, start=2):
        try:
            idx = names.setdefault(rec["image"], len(names))
            rows.append(
                (
                    idx,
                    int(rec["row"]),
                    int(rec["col"]),
                    int(rec["corner"]),
                    float(rec["u"]),
                    float(rec["v"]),
                    float(rec.get("confidence") or 1.0),
                    rec.get("method") or ("manual" if not need_confidence else ""),
                    float(rec.get("sigma_px") or "nan"),
                )
            )
        except (TypeError, ValueError) as exc:
            raise ObservationsFormatError(f"{path}: line {line}: {exc}") from None
        if not 0 <= rows[-1][3] <= 3:
            raise ObservationsFormatError(f"{path}: line {line}: corner must be 0..3")
        if not 0.0 <= rows[-1][6] <= 1.0:
            raise ObservationsFormatError(f"{path}: line {line}: confidence must be in [0, 1]")
        if not (np.isnan(rows[-1][8]) or 0 < rows[-1][8] < np.inf):
            raise ObservationsFormatError(
                f"{path}: line {line}: sigma_px must be a positive number or empty"
            )
    if not rows:
        return Observations.empty(tuple(names))
    cols = list(zip(*rows, strict=True))
    return Observations(
        tuple(names),
        np.array(cols[0]),
        np.array(cols[1]),
        np.array(cols[2]),
        np.array(cols[3]),
        np.stack([cols[4], cols[5]], axis=1),
        np.array(cols[6]),
        np.array(cols[7], dtype=str),
        np.array(cols[8], float),
    )
