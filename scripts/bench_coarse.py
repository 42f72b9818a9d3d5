"""The coarse pose search against truth on the cached bench views of every preset.

For each view of scripts/bench_detect.VIEWS (rendered once into out/bench_detect/), runs
recon.coarse_pose on the reduced image from the drone's prior and prints the error that
matters to the fine measurement after it: the median full-resolution distance (px)
between the design corners drawn with the coarse pose and with the true one, after the
best whole-column shift (-2..2 columns, which recon.column_check corrects later); then,
per preset, how many views are within the first measuring pass's 30 px window and the
median time per call.
"""

from __future__ import annotations

import logging
import time

import cv2
import numpy as np

from detect.preprocess import read_grey
from recon.camera import Camera
from recon.coarse_pose import CoarseConfig, coarse_pose
from recon.column_check import column_pitch_m, shifted
from recon.transforms import Rigid3
from scenes.config import load_scene, preset_names
from scenes.scene import build_scene

# A sibling script: run as scripts/bench_coarse.py or from scripts/bench.py, scripts/ is on
# the path.
from bench_detect import VIEWS, cached_view  # isort: skip

log = logging.getLogger(__name__)

WINDOW_PX = 30.0  # the first measuring pass's full-resolution search window
SHIFTS = (-2, -1, 0, 1, 2)  # whole columns that recon.column_check puts right later


def corner_error_px(
    camera: Camera, corners_world_m: np.ndarray, pose: Rigid3, truth: Rigid3, pitch_m: float
) -> tuple[float, int]:
    """Give the median full-resolution distance (px) from ``pose``'s corners to the true
    ones after the best whole-column shift, and that shift.

    Parameters
    ----------
    corners_world_m : (N, 3) ndarray
        Design corners in the trough frame.

    Only corners that the true pose puts in the picture count; all in front of the camera
    when none is in it.
    """
    cam = truth.apply(corners_world_m)
    uv_true = camera.project(cam)
    keep = camera.in_field_of_view(cam) & camera.in_image(uv_true)
    if not keep.any():
        keep = cam[:, 2] > 0
    best = (float("inf"), 0)
    for k in SHIFTS if pitch_m > 0 else (0,):
        uv = camera.project_world(corners_world_m[keep], shifted(pose, k, pitch_m))
        err = float(np.median(np.linalg.norm(uv - uv_true[keep], axis=1)))
        best = min(best, (err, k))
    return best


def bench_preset(name: str, coarse: CoarseConfig | None = None) -> list[dict]:
    """Give one row per bench view of preset ``name``: error (px), column shift, time (s),
    with the coarse search's default settings unless ``coarse`` is given."""
    coarse = coarse or CoarseConfig()
    config, folder = load_scene(name)
    scene = build_scene(config, folder)
    corners = scene.design.corners_m().reshape(-1, 3)
    pitch = column_pitch_m(scene.design)
    rows = []
    for i in VIEWS.get(name, (0,)):
        path = cached_view(scene, name, i)
        grey = read_grey(path)
        prior = scene.prior_cam_from_world[i]
        t0 = time.perf_counter()
        result = coarse_pose(grey.reduced, grey.factor, scene.camera, scene.design, prior, coarse)
        dt = time.perf_counter() - t0
        truth = scene.cam_from_world[i]
        if result.pose is None:
            err, k, off_m = float("inf"), 0, float("inf")
        else:
            err, k = corner_error_px(scene.camera, corners, result.pose, truth, pitch)
            off_m = float(np.linalg.norm(result.pose.centre() - truth.centre()))
        prior_err, _ = corner_error_px(scene.camera, corners, prior, truth, pitch)
        rows.append(
            {"view": i, "err_px": err, "shift": k, "centre_m": off_m, "prior_px": prior_err,
             "cost_px": result.cost, "time_s": dt}
        )  # fmt: skip
    return rows


def run() -> dict[str, dict]:
    """Print the per-view table and give, per preset, the views within 30 px, the median
    error (px) and the median time per call (s)."""
    cv2.setNumThreads(1)
    summary: dict[str, dict] = {
        "coarse_within_30px": {},
        "coarse_px_median": {},
        "coarse_time_s": {},
    }
    for name in preset_names():
        rows = bench_preset(name)
        for r in rows:
            print(
                f"{name:16s} view {r['view']:2d}: {r['err_px']:8.1f} px (shift {r['shift']:+d}, "
                f"centre {r['centre_m']:5.2f} m, prior {r['prior_px']:7.1f} px, "
                f"cost {r['cost_px']:4.2f} px) {r['time_s']:.3f} s"
            )
        good = sum(r["err_px"] <= WINDOW_PX for r in rows)
        err_px = float(np.median([r["err_px"] for r in rows]))
        time_s = float(np.median([r["time_s"] for r in rows]))
        summary["coarse_within_30px"][name] = f"{good}/{len(rows)}"
        summary["coarse_px_median"][name] = err_px
        summary["coarse_time_s"][name] = time_s
        print(
            f"{name:16s} summary: {good}/{len(rows)} within {WINDOW_PX:.0f} px, "
            f"median {err_px:.1f} px, {time_s:.3f} s"
        )
    return summary


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO)
    run()
