"""ArUco marker scenes (the OpenCSP data): detect, track by id, adjust, scale, align to a datum.

Point ids follow OpenCSP: corner k of marker m is point ``4 m + k``, k in ArUco's order.
The rough known points, the measured distances and the datum all refer to each marker's
corner 0 (its "origin").
"""

from __future__ import annotations

import csv
import io
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import cv2
import numpy as np
from scipy.optimize import least_squares

from detect.settings import FromTable
from recon.block import BlockConfig, reconstruct_block
from recon.bundle import BundleResult
from recon.camera import Camera
from recon.checks import InputError
from recon.tracks import Tracks, build_tracks
from recon.transforms import Rigid3, umeyama

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class MarkerConfig(FromTable):
    """Options of the marker pipeline."""

    TABLE: ClassVar[str] = "markers config"

    dictionary: str = "DICT_4X4_1000"  # cv2.aruco predefined dictionary
    adaptive_thresh_constant: float = 10.0  # as OpenCSP sets it
    min_marker_perimeter_rate: float = 0.01  # as OpenCSP sets it
    # none | subpix | contour | apriltag. "none", as OpenCSP: the others fit the images
    # better (reprojection 0.47 -> 0.39, 0.34, 0.30 px) but move every corner by a
    # fraction of a pixel the peer's corners do not share (vs OpenCSP 0.82 mm -> 4.9,
    # 3.5, 4.0 mm as aligned; 0.69 -> 1.8, 1.8, 2.7 mm after a rigid fit)
    corner_refinement: str = "none"
    block: BlockConfig = field(default_factory=lambda: BlockConfig(pnp_min_points=4))


@dataclass(frozen=True)
class MarkerResult:
    """Marker corners in the datum frame.

    Attributes
    ----------
    success : bool
    message : str
    point_ids : (P,) int ndarray
        ``4 * marker + k``.
    points_m : (P, 3) ndarray
        NaN where not reconstructed.
    bundle : BundleResult
    scale : float
        Applied to the adjusted block (metres per block unit).
    scale_spread : float
        Relative standard deviation of the per-pair scales.
    datum_residuals_m : (D,) ndarray
        Distance of each datum point from its constrained coordinates after alignment.
    """

    success: bool
    message: str
    point_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    points_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    bundle: BundleResult | None = None
    scale: float = float("nan")
    scale_spread: float = float("nan")
    datum_residuals_m: np.ndarray = field(default_factory=lambda: np.zeros(0))


# ---------------------------------------------------------------------- detection
def aruco_detector(config: MarkerConfig) -> cv2.aruco.ArucoDetector:
    """Give OpenCV 5's ArucoDetector for ``config``."""
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, config.dictionary))
    params = cv2.aruco.DetectorParameters()
    params.adaptiveThreshConstant = config.adaptive_thresh_constant
    params.minMarkerPerimeterRate = config.min_marker_perimeter_rate
    refine = {
        "none": cv2.aruco.CORNER_REFINE_NONE,
        "subpix": cv2.aruco.CORNER_REFINE_SUBPIX,
        "contour": cv2.aruco.CORNER_REFINE_CONTOUR,
        "apriltag": cv2.aruco.CORNER_REFINE_APRILTAG,
    }
    params.cornerRefinementMethod = refine[config.corner_refinement]
    return cv2.aruco.ArucoDetector(dictionary, params)


def detect_markers(
    image_gray: np.ndarray, detector: cv2.aruco.ArucoDetector
) -> tuple[np.ndarray, np.ndarray]:
    """Give marker ids (M,) and their corners (M, 4, 2) in raw pixels, ArUco's corner order."""
    corners, ids, _ = detector.detectMarkers(image_gray)
    if ids is None or len(corners) == 0:
        return np.zeros(0, np.int64), np.zeros((0, 4, 2))
    return np.asarray(ids).reshape(-1).astype(np.int64), np.asarray(corners).reshape(-1, 4, 2)


def marker_tracks(
    image_names: list[str], detections: list[tuple[np.ndarray, np.ndarray]]
) -> Tracks:
    """Give tracks keyed by point id ``4 * marker + k`` from per-image detections."""
    image_index, keys, uv = [], [], []
    for i, (ids, corners) in enumerate(detections):
        image_index.append(np.full(4 * len(ids), i))
        keys.append((4 * ids[:, None] + np.arange(4)).reshape(-1))
        uv.append(corners.reshape(-1, 2))
    return build_tracks(
        tuple(image_names),
        np.concatenate(image_index),
        np.concatenate(keys)[:, None],
        np.concatenate(uv),
    )


# ---------------------------------------------------------------------- inputs
def _read_table(path: Path, columns: int) -> np.ndarray:
    """Give the numeric rows (R, columns) of a CSV with one header line ('nan' allowed)."""
    try:
        lines = [ln for ln in path.read_text().splitlines() if ln.strip()]
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read ({exc})") from None
    rows = []
    for number, line in enumerate(lines[1:], start=2):
        cells = [c.strip() for c in line.split(",")]
        if len(cells) != columns:
            raise InputError(f"{path}: line {number}: expected {columns} columns, got {len(cells)}")
        try:
            rows.append([float(c) for c in cells])
        except ValueError:
            raise InputError(f"{path}: line {number}: not a number in {line!r}") from None
    if not rows:
        raise InputError(f"{path}: no data rows")
    return np.array(rows)


def read_marker_points(path: str | Path) -> dict[int, np.ndarray]:
    """Give marker id -> xyz (m) of a ``Marker ID,x,y,z`` CSV (known points or datum)."""
    table = _read_table(Path(path), 4)
    return {int(r[0]): r[1:4] for r in table}


def read_distances(path: str | Path) -> list[tuple[int, int, float]]:
    """Give (marker a, marker b, distance m) of a ``Marker ID A,Marker ID B,Distance`` CSV."""
    table = _read_table(Path(path), 3)
    if np.any(table[:, 2] <= 0):
        raise InputError(f"{path}: distances must be positive")
    return [(int(a), int(b), float(d)) for a, b, d in table]


def read_expected(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Give point ids (P,) and xyz (P, 3) of OpenCSP's ``marker,corner,x,y,z`` CSV."""
    table = _read_table(Path(path), 5)
    return table[:, 1].astype(np.int64), table[:, 2:5]


# ---------------------------------------------------------------------- scale, datum
def scale_from_distances(
    point_ids: np.ndarray, points: np.ndarray, distances: list[tuple[int, int, float]]
) -> tuple[float, float, int]:
    """Give (mean scale, relative spread, pairs used) of measured marker-origin distances."""
    lookup = {int(p): i for i, p in enumerate(point_ids)}
    ratios = []
    for a, b, d in distances:
        ia, ib = lookup.get(4 * a), lookup.get(4 * b)
        if ia is None or ib is None or not np.all(np.isfinite(points[[ia, ib]])):
            log.warning("distance %d-%d: a marker was not reconstructed", a, b)
            continue
        ratios.append(d / np.linalg.norm(points[ia] - points[ib]))
    if not ratios:
        return float("nan"), float("nan"), 0
    ratios = np.array(ratios)
    return float(ratios.mean()), float(ratios.std() / ratios.mean()), len(ratios)


def align_to_datum(
    point_ids: np.ndarray, points: np.ndarray, datum: dict[int, np.ndarray]
) -> tuple[Rigid3 | None, np.ndarray]:
    """Give ``datum_from_block`` (rigid) meeting the datum's given coordinates, and residuals.

    Each datum marker's origin must take the coordinates given (NaN = free); the rigid
    transform minimises the squared misses, from a start that puts the datum markers'
    centroid at the given coordinates' centroid.
    """
    lookup = {int(p): i for i, p in enumerate(point_ids)}
    src, tgt = [], []
    for marker, coords in sorted(datum.items()):
        i = lookup.get(4 * marker)
        if i is not None and np.all(np.isfinite(points[i])):
            src.append(points[i])
            tgt.append(coords)
    if len(src) < 2:
        return None, np.zeros(0)
    src, tgt = np.array(src), np.array(tgt)
    known = np.isfinite(tgt)
    if known.sum() < 6:
        return None, np.zeros(0)

    def residuals(x: np.ndarray) -> np.ndarray:
        moved = Rigid3.from_rotvec(x[:3], x[3:]).apply(src)
        return (moved - np.where(known, tgt, 0.0))[known]

    # Start: the rotation that best maps the cloud's own axes (via the datum's known
    # coordinates filled from the cloud where free), solved by Umeyama.
    filled = np.where(known, tgt, src - src.mean(0) + np.nanmean(tgt, 0))
    start = umeyama(src, np.nan_to_num(filled), with_scale=False)
    x0 = np.concatenate([Rigid3(start.rotation, start.translation).rotvec(), start.translation])
    sol = least_squares(residuals, x0, method="lm", xtol=1e-15, ftol=1e-15)
    rigid = Rigid3.from_rotvec(sol.x[:3], sol.x[3:])
    moved = rigid.apply(src)
    per_point = np.sqrt(np.sum(np.where(known, moved - np.nan_to_num(tgt), 0.0) ** 2, axis=1))
    return rigid, per_point


# ---------------------------------------------------------------------- pipeline
def reconstruct_markers(
    camera: Camera,
    tracks: Tracks,
    known: dict[int, np.ndarray],
    distances: list[tuple[int, int, float]],
    datum: dict[int, np.ndarray],
    config: MarkerConfig | None = None,
) -> MarkerResult:
    """Give marker corners in the datum frame, scaled by the measured distances.

    Parameters
    ----------
    camera : Camera
    tracks : Tracks
        From :func:`marker_tracks` (keys ``4 m + k``).
    known : dict of marker id -> (3,) ndarray
        Rough positions of some markers' origins (m), to pose the first images.
    distances : list of (marker a, marker b, metres)
    datum : dict of marker id -> (3,) ndarray with NaN for free coordinates
    config : MarkerConfig, optional
    """
    config = config or MarkerConfig()
    point_ids = tracks.point_keys[:, 0]
    seed = np.full((tracks.n_points, 3), np.nan)
    for marker, xyz in known.items():
        seed[point_ids == 4 * marker] = xyz
    bundle = reconstruct_block(camera, tracks, None, seed, config.block)
    if not bundle.success:
        return MarkerResult(False, f"adjustment failed: {bundle.message}", bundle=bundle)
    points = bundle.points_world
    scale, spread, pairs = scale_from_distances(point_ids, points, distances)
    if pairs == 0:
        return MarkerResult(False, "no measured distance joins two reconstructed markers")
    points = points * scale
    rigid, datum_res = align_to_datum(point_ids, points, datum)
    if rigid is None:
        return MarkerResult(False, "the datum names too few reconstructed markers")
    points = rigid.apply(points)
    message = (
        f"{int(bundle.point_valid.sum())} corners, rms {bundle.reprojection_rms_px:.3f} px, "
        f"scale {scale:.5f} (spread {100 * spread:.2f} % over {pairs} pairs), "
        f"datum rms {1000 * np.sqrt(np.mean(datum_res**2)):.2f} mm"
    )
    log.info("markers: %s", message)
    return MarkerResult(True, message, point_ids, points, bundle, scale, spread, datum_res)


def markers_csv(point_ids: np.ndarray, points_m: np.ndarray) -> str:
    """Give OUT/corners.csv text: ``marker,corner,x,y,z`` (corner = 4 marker + k)."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(("marker", "corner", "x", "y", "z"))
    for pid, xyz in zip(point_ids, points_m, strict=True):
        if np.all(np.isfinite(xyz)):
            writer.writerow((int(pid) // 4, int(pid), *(f"{v:.8f}" for v in xyz)))
    return out.getvalue()


def compare_with_expected(
    point_ids: np.ndarray, points_m: np.ndarray, expected_ids: np.ndarray, expected_m: np.ndarray
) -> dict:
    """Give our corners' RMS difference (mm) from a peer's, as given and after a rigid fit."""
    ours = {int(p): x for p, x in zip(point_ids, points_m, strict=True) if np.all(np.isfinite(x))}
    pairs = [(ours[int(p)], x) for p, x in zip(expected_ids, expected_m, strict=True)
             if int(p) in ours and np.all(np.isfinite(x))]  # fmt: skip
    if len(pairs) < 3:
        return {"points": len(pairs), "rms_mm": float("nan"), "rms_mm_rigid_fit": float("nan")}
    a, b = np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs])
    fit = umeyama(a, b, with_scale=False)
    direct = np.linalg.norm(a - b, axis=1)
    fitted = np.linalg.norm(fit.apply(a) - b, axis=1)
    return {
        "points": len(pairs),
        "rms_mm": float(1000 * np.sqrt(np.mean(direct**2))),
        "rms_mm_rigid_fit": float(1000 * np.sqrt(np.mean(fitted**2))),
        "max_mm_rigid_fit": float(1000 * fitted.max()),
    }


def load_images_and_detect(
    paths: list[Path], config: MarkerConfig
) -> tuple[list[str], list[tuple[np.ndarray, np.ndarray]], list[dict]]:
    """Give image names, detections and skipped images (unreadable or without markers)."""
    detector = aruco_detector(config)
    names, detections, skipped = [], [], []
    for n, path in enumerate(paths, start=1):
        image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if image is None:
            skipped.append({"image": path.name, "reason": "unreadable"})
            continue
        ids, corners = detect_markers(image, detector)
        if len(ids) == 0:
            skipped.append({"image": path.name, "reason": "no markers found"})
            continue
        names.append(path.name)
        detections.append((ids, corners))
        if n % 10 == 0 or n == len(paths):
            log.info("detected markers in %d of %d images", n, len(paths))
    return names, detections, skipped
