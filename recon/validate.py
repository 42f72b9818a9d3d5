"""Detected corners against hand clicks or a scene's truth: the study's figures 12 and 13."""

from __future__ import annotations

import itertools
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from detect.observations import Observations, read_observations_csv
from recon.checks import InputError

# Confidence bins of the calibration (a corner's confidence is the probability that it lies
# within 0.5 px, detect.confidence): the top one holds 1.
CONFIDENCE_BINS = (0.0, 0.2, 0.5, 0.8, 0.9, 1.0)


def calibration_by_confidence(confidence: np.ndarray, within: np.ndarray) -> dict[str, dict]:
    """Give per confidence bin the share of corners within 0.5 px and their count.

    Parameters
    ----------
    confidence, within : (M,) ndarray
        Each corner's confidence in [0, 1], and whether it lies within 0.5 px of its
        reference.

    Returns
    -------
    dict
        ``"lo-hi"`` per bin of ``CONFIDENCE_BINS`` (each from lo to below hi, the last to
        1 itself): ``within_0.5px`` (a share, None where the bin is empty) and ``corners``.
    """
    confidence, within = np.asarray(confidence, float), np.asarray(within, bool)
    out = {}
    for lo, hi in itertools.pairwise(CONFIDENCE_BINS):
        top = hi == CONFIDENCE_BINS[-1]
        sel = (confidence >= lo) & ((confidence <= hi) if top else (confidence < hi))
        share = round(float(within[sel].mean()), 3) if sel.any() else None
        out[f"{lo:g}-{hi:g}"] = {"within_0.5px": share, "corners": int(sel.sum())}
    return out


def sigma_check(distance_px: np.ndarray, sigma_px: np.ndarray) -> dict:
    """Give how far corners lie from their reference in units of their standard error.

    Parameters
    ----------
    distance_px, sigma_px : (M,) ndarray
        Each corner's distance from its reference, and its standard error (px, per axis;
        NaN, inf or not positive: none, left out).

    Returns
    -------
    dict
        ``median`` and ``p90`` of distance / sigma (1.18 and 2.15 for errors normal in u
        and v of sigma per axis; None without corners) and ``corners``, how many counted.
    """
    distance, sigma = np.asarray(distance_px, float), np.asarray(sigma_px, float)
    known = np.isfinite(sigma) & (sigma > 0)
    ratio = distance[known] / sigma[known]
    if not len(ratio):
        return {"corners": 0, "median": None, "p90": None}
    median, p90 = np.percentile(ratio, [50, 90])
    return {"corners": len(ratio), "median": round(float(median), 3), "p90": round(float(p90), 3)}


@dataclass(frozen=True)
class Comparison:
    """Pixel differences of corners found in both sets.

    Attributes
    ----------
    distance_px : (M,) ndarray
        Per matched (image, row, col, corner).
    missing : int
        Reference corners the detection lacks.
    extra : int
        Detected corners without a reference.
    confidence, sigma_px : (M,) ndarray
        The matched detections' confidence and standard error; NaN where none, and all
        NaN when not given.
    """

    distance_px: np.ndarray
    missing: int
    extra: int
    confidence: np.ndarray | None = None
    sigma_px: np.ndarray | None = None

    def __post_init__(self) -> None:
        m = len(self.distance_px)
        for name in ("confidence", "sigma_px"):
            value = getattr(self, name)
            value = np.full(m, np.nan) if value is None else np.asarray(value, float)
            if value.shape != (m,):
                raise ValueError(f"Comparison: {name} has shape {value.shape}, not ({m},)")
            object.__setattr__(self, name, value)

    def within(self, thresholds_px: tuple[float, ...] = (0.5, 1, 2, 3, 4, 5)) -> dict[str, float]:
        """Give the percentage of matched corners within each threshold."""
        d = self.distance_px
        return {f"{t:g}": float(100 * np.mean(d <= t)) if len(d) else 0.0 for t in thresholds_px}

    def summary(self) -> dict:
        """Give the numbers as a JSON-ready dict: the counts, median, p95, the share within
        N px, the histogram, and the detections' calibration: per confidence bin the share
        within 0.5 px (``by_confidence``; against hand clicks their own error counts too),
        and their distances over their standard errors (``sigma_check``)."""
        d = self.distance_px
        hist, edges = np.histogram(
            d, bins=np.arange(0, max(5.0, float(d.max(initial=0))) + 0.5, 0.25)
        )
        return {
            "matched": len(d),
            "missing": self.missing,
            "extra": self.extra,
            "median_px": float(np.median(d)) if len(d) else None,
            "p95_px": float(np.percentile(d, 95)) if len(d) else None,
            "percent_within_px": self.within(),
            "histogram": {"edges_px": edges.tolist(), "counts": hist.tolist()},
            "by_confidence": calibration_by_confidence(self.confidence, d <= 0.5),
            "sigma_check": sigma_check(d, self.sigma_px),
        }


def read_reference(path: Path) -> Observations:
    """Read hand clicks (CSV) or a scene's truth.json (its visible corners)."""
    path = Path(path)
    if path.suffix.lower() != ".json":
        return read_observations_csv(path, need_confidence=False)
    try:
        data = json.loads(path.read_text())
        rows = [
            (im["image"], c["row"], c["col"], c["corner"], c["u"], c["v"])
            for im in data["images"]
            for c in im["corners"]
            if c.get("visible")
        ]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(f"{path}: not a truth.json with images and corners ({exc})") from None
    names = tuple(dict.fromkeys(r[0] for r in rows))
    lookup = {n: i for i, n in enumerate(names)}
    if not rows:
        return Observations.empty(names)
    cols = list(zip(*rows, strict=True))
    return Observations(
        names, np.array([lookup[n] for n in cols[0]]), np.array(cols[1]), np.array(cols[2]),
        np.array(cols[3]), np.stack([cols[4], cols[5]], 1), np.ones(len(rows)),
        np.full(len(rows), "truth"),
    )  # fmt: skip


def compare(
    detected: Observations, reference: Observations, min_confidence: float = 0.0
) -> Comparison:
    """Give the pixel differences of the corners both sets hold.

    Parameters
    ----------
    detected : Observations
        The detector's corners; those below ``min_confidence`` are left out (neither
        matched nor extra).
    reference : Observations
        Hand clicks or truth; of an id given twice in one image, the last counts (as in
        the detections).

    Returns
    -------
    Comparison
        The distances of the matched corners, ordered by (image, row, col, corner), with
        the detections' confidence and standard error, and the counts missing and extra.
    """

    def keyed(obs: Observations, mask: np.ndarray) -> dict:
        """Give each selected observation's row, by (image, row, col, corner)."""
        return {
            (obs.image_names[obs.image_index[i]], obs.row[i], obs.col[i], obs.corner[i]): i
            for i in np.flatnonzero(mask)
        }

    det = keyed(detected, detected.confidence >= min_confidence)
    ref = keyed(reference, np.ones(len(reference), bool))
    common = sorted(set(det) & set(ref))
    rows = np.array([det[k] for k in common], np.int64)
    ref_rows = np.array([ref[k] for k in common], np.int64)
    dist = np.linalg.norm(detected.uv_px[rows] - reference.uv_px[ref_rows], axis=1)
    return Comparison(
        dist, len(set(ref) - set(det)), len(set(det) - set(ref)), detected.confidence[rows],
        detected.sigma_px[rows],
    )  # fmt: skip


def plot_png(comparison: Comparison, path: Path) -> None:
    """Write the histogram of differences and the within-N-px curve as one PNG (OpenCV)."""
    import cv2

    w, h = 900, 360
    img = np.full((h, w, 3), 255, np.uint8)
    d = comparison.distance_px
    edges = np.arange(0, 5.25, 0.25)
    counts, _ = np.histogram(np.minimum(d, 4.99), bins=edges)
    left, right, top, bottom = 50, 430, 30, 320
    peak = max(1, counts.max(initial=0))
    bw = (right - left) / len(counts)
    for i, c in enumerate(counts):
        y = bottom - int((bottom - top) * c / peak)
        cv2.rectangle(
            img, (int(left + i * bw), y), (int(left + (i + 1) * bw) - 2, bottom), (180, 120, 40), -1
        )
    cv2.putText(
        img,
        "pixel difference histogram (0-5 px)",
        (left, 20),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.5,
        (0, 0, 0),
        1,
    )
    left2 = 490
    ts = np.linspace(0, 5, 101)
    share = [np.mean(d <= t) if len(d) else 0 for t in ts]
    pts = np.array(
        [
            [left2 + int(t / 5 * 380), bottom - int((bottom - top) * s)]
            for t, s in zip(ts, share, strict=True)
        ]
    )
    cv2.polylines(img, [pts.astype(np.int32)], False, (40, 40, 200), 2)
    cv2.putText(
        img, "% within N px (N 0-5)", (left2, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1
    )
    for x0 in (left, left2):
        cv2.line(img, (x0, bottom), (x0 + 380, bottom), (0, 0, 0), 1)
        cv2.line(img, (x0, bottom), (x0, top), (0, 0, 0), 1)
    _ok, data = cv2.imencode(".png", img)
    Path(path).write_bytes(data.tobytes())
