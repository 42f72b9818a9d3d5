"""Detection against truth on a few cached views of every preset: accuracy, recall, ids, time.

Renders (once) a subset of views per preset into out/bench_detect/<preset>/ and scores
detection on them: ``detect_px_median``/``p95`` on visible corners, ``detect_recall``
(visible corners found with the right id; ``detect_recall_views_used`` the same on the
views not skipped, e.g. as a module ambiguous, which a flight may settle),
``detect_wrong_ids`` (reported more than 3 px from their own id's truth),
``detect_time_ratio`` (detection per image over cv2.imread to grey; ``detect_time_s`` the
seconds) and ``detect_offset_gain``: how much of a corner's true offset from the design
(its facet's canting and offset, as the image shows it: truth less the final pose's
reprojection) the measured offset carries, the least-squares slope of measured on true
offsets (1: none lost; below 1, the detector pulls corners towards the design and the
survey underestimates canting).

``detect_gap_to_blur`` (the views' median of their narrowest gaps over their fitted blur,
detect.sharpness), ``detect_blur_px``, and ``detect_offset_gain_by_gap_to_blur``: the gain
of every preset's corners pooled, by that ratio (the gaps seen apart or not).

``detect_gap_readings``: the gaps between facing corners read against the truth
(scenes.gap_truth), column and row gaps apart: each gap's centre (the mean of its two
corners) and width (their difference) along the line between them, as errors (RMS, px)
and gains (1: the reading follows the facets, 0: it stays with the design); per preset,
and every preset's pooled by the pair's gap over blur (``by_gap_to_blur``). The
reconstruction reads a gap narrower than the blur by its centre (recon.gap_pairs): it
needs a centre gain of 1 there, and any width gain.

``detect_short_stretch``: median, p95, recall, wrong ids and time ratio per preset with each
corner read from the first stretch of its edges only (no long stretch): what the long
stretch, a fifth to a half of the detection time, buys.

``detect_confidence_calibration``: per preset and confidence bin, the share of the visible
corners with the right id that lie within 0.5 px of their truth, and their count: one
threshold should mean the same on every preset (detect.confidence; its fit used every
other one of these views, the first, third, ..., of each preset, its check the others).

``detect_sigma_check``: per preset, each reported corner's error against its truth over its
standard error (observations.csv's sigma_px, detect.precision): the median and the 90th
percentile of |error| / sigma, which are 1.18 and 2.15 for errors normal in u and v of
sigma per axis. Above those, sigma is too small; below, too large (the adjustment uses only
its ratios from corner to corner, and counts any corner surer than 0.13 px as 0.13 px).

``detect_cross_check``: the Hough lattice's verdict on each view's measured pose
(recon.cross_check: the same ids, the same grid by a convention it states, ids that
differ, or no word) and its time per view over the decode's.

``detect_time_shares``: per preset, the share of the detection time each stage of
recon.detect_image takes (:data:`STAGES`, each without the stages it calls; ``rest`` what
none of them covers), over the preset's views: where a faster detector has to win.
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

import recon.detect_image as detect_module
from detect.preprocess import read_grey
from recon.cross_check import cross_check
from recon.detect_image import DetectConfig, detect_image
from recon.files import write_atomic
from recon.predict import predict
from recon.validate import calibration_by_confidence, sigma_check
from scenes.config import load_scene, preset_names
from scenes.gap_truth import KINDS, GapReadings, gap_readings, summary
from scenes.scene import build_scene, corner_truth, is_wrong_id, render_image, render_stamp

log = logging.getLogger(__name__)

ROOT = Path(__file__).resolve().parent.parent / "out" / "bench_detect"
VIEWS = {
    "small-fast": (0, 1, 2, 3),
    "et150-orbit": (0, 3, 5, 7, 10, 13),
    "et150-lawnmower": (0, 1, 3, 4, 8, 12, 13, 15),
    "et150-hard": (0, 2, 5, 9, 12),
    "et150-field": (0, 3, 5, 7, 10, 13),
}


# The stages of recon.detect_image timed for ``detect_time_shares``: its module's names, so
# that the pipeline's own calls to them are timed.
STAGES = {
    "decode": "read_grey",
    "coarse pose": "coarse_pose",
    "passes to the probe": "_best_start",
    "column test": "column_verdict",
    "row test": "row_verdict",
    "reported pass": "_report",
    "passes of a moved grid": "_fine",
    "tied labellings": "_tied",
    "acceptance, second look, confidence": "_finish",
}


@contextlib.contextmanager
def stage_timer(seconds: dict[str, float]) -> Iterator[None]:
    """Time the :data:`STAGES` of recon.detect_image while in the block, each without the
    stages it calls (a stack of the stages running), adding to ``seconds`` by name. Not
    re-entrant: a timer within another's block counts the inner stages twice."""
    running: list[list[float]] = []  # [start, seconds of stages called] per stage running

    def timed(label: str, function):
        def wrapper(*args, **kwargs):
            running.append([time.perf_counter(), 0.0])
            try:
                return function(*args, **kwargs)
            finally:
                start, inner = running.pop()
                total = time.perf_counter() - start
                seconds[label] = seconds.get(label, 0.0) + total - inner
                if running:
                    running[-1][1] += total

        return wrapper

    originals = {name: getattr(detect_module, name) for name in STAGES.values()}
    try:
        for label, name in STAGES.items():
            setattr(detect_module, name, timed(label, originals[name]))
        yield
    finally:
        for name, function in originals.items():
            setattr(detect_module, name, function)


def cached_view(scene, preset: str, index: int, root: Path = ROOT) -> Path:
    """Give the path of view ``index`` of ``preset`` in ``root``, rendering it the first
    time, and again once the scene or the renderer has changed (scenes.scene.render_stamp,
    kept as render.json beside the views)."""
    folder = root / preset
    stamp = folder / "render.json"
    wanted = render_stamp(scene)
    if not (stamp.is_file() and stamp.read_text() == wanted):
        if folder.is_dir():
            for old in folder.iterdir():
                if old.is_file():
                    old.unlink()
        folder.mkdir(parents=True, exist_ok=True)
        write_atomic(stamp, wanted)
    path = folder / scene.image_names[index]
    if not path.exists():
        write_atomic(path, render_image(scene, index))  # never a half-written view
    return path


def _bench_preset(
    name: str, detect_config: DetectConfig | None = None, cross_checked: bool = True
) -> dict:
    """Give one preset's figures with ``detect_config``; the Hough cross-check of each
    view's pose too when ``cross_checked`` (a decode and a lattice search more per view)."""
    detect_config = detect_config or DetectConfig()
    config, folder = load_scene(name)
    scene = build_scene(config, folder)
    views = VIEWS.get(name, (0,))
    errs, found, visible, wrong, ratios, seconds, skipped = [], 0, 0, 0, [], [], []
    visible_used = 0  # of the views not skipped
    offsets_true, offsets_measured = [], []
    confidence, within, sigma = [], [], []  # of the visible corners with the right id
    corner_ratio, view_ratio, view_blur = [], [], []  # gap over blur (detect.sharpness)
    verdicts: dict[str, int] = {}
    check_ratios = []
    design_corners = scene.design.corners_m()
    gaps: list[GapReadings] = []
    stage_s: dict[str, float] = {}
    for i in views:
        path = cached_view(scene, name, i)
        t0 = time.perf_counter()
        cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        t_read = time.perf_counter() - t0
        t0 = time.perf_counter()
        with stage_timer(stage_s):
            result = detect_image(
                path, path.name, scene.camera, scene.design, scene.prior_cam_from_world[i],
                detect_config,
            )  # fmt: skip
        seconds.append(time.perf_counter() - t0)
        ratios.append(seconds[-1] / t_read)
        if result.sharpness is not None:
            view_ratio.append(result.sharpness.gap_to_blur)
            view_blur.append(result.sharpness.blur_px)
        if result.skipped:
            skipped.append(f"{path.name}: {result.skipped}")
        elif cross_checked:
            # As detect_image runs it with cross_check on: on the corners the final pose
            # predicts in view (the decode is not counted: detection has done it).
            grey = read_grey(path)
            in_view = predict(scene.camera, scene.design, result.cam_from_world).points_world
            t0 = time.perf_counter()
            check = cross_check(grey, scene.camera, scene.design, result.cam_from_world, in_view)
            check_ratios.append((time.perf_counter() - t0) / t_read)
            verdicts[check.verdict] = verdicts.get(check.verdict, 0) + 1
        truth = {(d["row"], d["col"], d["corner"]): d for d in corner_truth(scene, i)}
        visible += sum(d["visible"] for d in truth.values())
        if not result.skipped:
            visible_used += sum(d["visible"] for d in truth.values())
        obs = result.observations
        true_px = np.full((len(obs), 2), np.nan)  # visible corners with the right id
        for j in range(len(obs)):
            d = truth[(int(obs.row[j]), int(obs.col[j]), int(obs.corner[j]))]
            if is_wrong_id(obs.uv_px[j], d["u"], d["v"]):
                wrong += 1
            elif d["visible"]:
                true_px[j] = (d["u"], d["v"])
                found += 1
                errs.append(float(np.hypot(obs.uv_px[j, 0] - d["u"], obs.uv_px[j, 1] - d["v"])))
                confidence.append(float(obs.confidence[j]))
                sigma.append(float(obs.sigma_px[j]))
                within.append(errs[-1] <= 0.5)
                reproj = scene.camera.project_world(
                    design_corners[obs.row[j], obs.col[j], obs.corner[j]][None],
                    result.cam_from_world,
                )[0]
                offsets_true.append([d["u"], d["v"]] - reproj)
                offsets_measured.append(obs.uv_px[j] - reproj)
                corner_ratio.append(float(result.gap_to_blur[j]))
        if len(obs):
            ids = np.stack([obs.row, obs.col, obs.corner], axis=1)
            gaps.append(
                gap_readings(
                    scene.camera, scene.cam_from_world[i], design_corners, ids, obs.uv_px,
                    true_px, result.gap_to_blur,
                )
            )  # fmt: skip
    return {
        "gain": _gain(offsets_true, offsets_measured),
        "calibration": calibration_by_confidence(np.array(confidence), np.array(within, bool)),
        "sigma_check": sigma_check(np.array(errs), np.array(sigma)),
        "cross_check": {**verdicts, "time_ratio": round(float(np.median(check_ratios)), 1)}
        if check_ratios
        else {},
        "median": float(np.median(errs)) if errs else None,
        "p95": float(np.percentile(errs, 95)) if errs else None,
        "recall": found / max(visible, 1),
        "recall_used": found / max(visible_used, 1),
        "wrong": wrong,
        "ratio": float(np.median(ratios)),
        "gap_to_blur": float(np.median(view_ratio)) if view_ratio else None,
        "blur_px": float(np.median(view_blur)) if view_blur else None,
        "offsets": (offsets_true, offsets_measured, corner_ratio),
        "gaps": GapReadings.concatenate(gaps),
        "seconds": round(float(np.median(seconds)), 3),
        "shares": _shares(stage_s, sum(seconds)),
        "skipped": skipped,
    }


def _shares(stage_s: dict[str, float], total_s: float) -> dict[str, float]:
    """Give each stage's share of ``total_s`` (``rest``: what no stage covers), rounded."""
    shares = {label: stage_s.get(label, 0.0) / max(total_s, 1e-12) for label in STAGES}
    shares["rest"] = 1.0 - sum(shares.values())
    return {label: round(share, 3) for label, share in shares.items()}


# Bins of a corner's narrowest gap over its blur for the gain by sharpness (detect.sharpness).
GAP_TO_BLUR_BINS = (0.0, 1.25, 1.75, 2.5, 3.5, 5.0, np.inf)


def _gain_by_gap_to_blur(offsets: dict[str, tuple[list, list, list]]) -> dict[str, dict]:
    """Give the gain (:func:`_gain`) and count of the corners by their narrowest gap over
    their blur (``GAP_TO_BLUR_BINS``): every preset's pooled (``all``), and each preset's
    (the pooled bins mix presets: the lowest are all et150-hard's)."""
    out = {}
    pooled = tuple([x for o in offsets.values() for x in o[i]] for i in range(3))
    for name, (true, measured, ratio) in {"all": pooled, **offsets}.items():
        ratio = np.array(ratio, float)
        bins = {}
        for lo, hi in itertools.pairwise(GAP_TO_BLUR_BINS):
            rows = np.flatnonzero((ratio >= lo) & (ratio < hi))
            gain = _gain([true[i] for i in rows], [measured[i] for i in rows])
            bins[f"{lo:g}-{hi:g}"] = {"corners": len(rows), "gain": gain}
        out[name] = bins
    return out


def _by_kind(readings: GapReadings) -> dict[str, dict]:
    """Give scenes.gap_truth's summary of the column gaps and of the row gaps."""
    return {kind: summary(readings.subset(readings.kind == k)) for k, kind in enumerate(KINDS)}


def _gap_readings(per_preset: dict[str, GapReadings]) -> dict:
    """Give each preset's gap readings by kind, and every preset's pooled by the pairs'
    gap over blur (``GAP_TO_BLUR_BINS``)."""
    out: dict = {name: _by_kind(r) for name, r in per_preset.items()}
    pooled = GapReadings.concatenate(list(per_preset.values()))
    out["by_gap_to_blur"] = {
        f"{lo:g}-{hi:g}": _by_kind(
            pooled.subset((pooled.gap_to_blur >= lo) & (pooled.gap_to_blur < hi))
        )
        for lo, hi in itertools.pairwise(GAP_TO_BLUR_BINS)
    }
    return out


def _gain(true_px: list, measured_px: list) -> float | None:
    """Give the slope of measured on true offsets (u and v pooled, through the origin)."""
    if len(true_px) < 10:
        return None
    t = np.asarray(true_px, float).reshape(-1)
    m = np.asarray(measured_px, float).reshape(-1)
    return float(t @ m / (t @ t))


def run() -> dict:
    """Give the detection figures per preset."""
    cv2.setNumThreads(1)
    out: dict[str, dict] = {
        k: {} for k in ("detect_px_median", "detect_px_p95", "detect_recall",
                        "detect_recall_views_used", "detect_wrong_ids",
                        "detect_time_ratio", "detect_time_s", "detect_skipped_images",
                        "detect_offset_gain", "detect_gap_to_blur", "detect_blur_px",
                        "detect_cross_check", "detect_gap_readings",
                        "detect_confidence_calibration", "detect_sigma_check",
                        "detect_time_shares")
    }  # fmt: skip
    offsets, gaps = {}, {}
    for name in preset_names():
        r = _bench_preset(name)
        offsets[name] = r["offsets"]
        gaps[name] = r["gaps"]
        out["detect_gap_to_blur"][name] = r["gap_to_blur"]  # median of the views'
        out["detect_blur_px"][name] = r["blur_px"]
        out["detect_px_median"][name] = r["median"]
        out["detect_px_p95"][name] = r["p95"]
        out["detect_recall"][name] = r["recall"]
        out["detect_recall_views_used"][name] = r["recall_used"]
        out["detect_wrong_ids"][name] = r["wrong"]
        out["detect_time_ratio"][name] = r["ratio"]
        out["detect_time_s"][name] = r["seconds"]  # median per image, for reading the ratio
        out["detect_time_shares"][name] = r["shares"]
        out["detect_skipped_images"][name] = r["skipped"]
        out["detect_offset_gain"][name] = r["gain"]
        out["detect_cross_check"][name] = r["cross_check"]
        out["detect_confidence_calibration"][name] = r["calibration"]
        out["detect_sigma_check"][name] = r["sigma_check"]
    # How much of a facet's offset a corner carries, by how well its gaps are seen apart
    # (the table of detect.sharpness).
    out["detect_offset_gain_by_gap_to_blur"] = _gain_by_gap_to_blur(offsets)
    # Whether the gaps' centres are read true where their widths are not (recon.gap_pairs).
    out["detect_gap_readings"] = _gap_readings(gaps)
    out["detect_short_stretch"] = _short_stretch()
    return out


def _short_stretch() -> dict[str, dict]:
    """Give each preset's median, p95, recall, wrong ids and time ratio with the corners read from
    their edges' first stretch only (detect.corners' ``long_reach_px`` 0): what the long
    stretch, a fifth to a half of the detector's time, buys."""
    base = DetectConfig()
    short = replace(base, corners=replace(base.corners, long_reach_px=0.0))
    out = {}
    for name in preset_names():
        r = _bench_preset(name, short, cross_checked=False)
        out[name] = {k: r[k] for k in ("median", "p95", "recall", "wrong", "ratio")}
    return out


if __name__ == "__main__":
    import json

    logging.basicConfig(level=logging.INFO)
    print(json.dumps(run(), indent=1))
