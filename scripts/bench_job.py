"""Throughput of the whole job on 20 MP JPEGs: images per second with 1 and 2 workers.

Renders et150-orbit once into out/scenes/ (reused by later runs), then times the per-image
detection of every view with no cache, in 1 and then 2 worker processes, and the rest of
the job (reconstruction, analysis, outputs) once; peak memory is the largest resident set
of a worker process.
"""

from __future__ import annotations

import json
import logging
import resource
import time
from pathlib import Path

from recon.camera import load_camera
from recon.commands.detect import read_poses_csv
from recon.design import load_design
from recon.files import list_images
from recon.job import Parallel, detect_flight

ROOT = Path(__file__).resolve().parents[1]
SCENE = "et150-orbit"


def rendered(scene: str = SCENE, variant: str = "", conditions: dict | None = None) -> Path:
    """Give the folder of the scene's rendered flight, rendering it if needed; with
    ``conditions`` (scene conditions changed from the preset's), of its ``variant`` so
    named."""
    import shutil
    from dataclasses import replace

    from scenes.config import load_scene
    from scenes.scene import build_scene, render_stamp, write_scene

    config, folder = load_scene(scene)
    name = f"{scene}-{variant}" if variant else scene
    if conditions:
        config = replace(config, name=name, conditions=replace(config.conditions, **conditions))
    out = ROOT / "out" / "scenes" / name
    stamp = out / "scene.json"
    wanted = render_stamp(build_scene(config, folder))  # the scene and the renderer's code
    if not ((out / "truth.json").is_file() and stamp.is_file() and stamp.read_text() == wanted):
        # Another scene's or renderer's pictures must not stay beside the new ones.
        shutil.rmtree(out / "images", ignore_errors=True)
        write_scene(config, folder, out, workers=2)
        stamp.write_text(wanted)
    return out


def run() -> dict:
    """Give images_per_s_1_worker, images_per_s_2_workers, peak_mem_mb_per_worker."""
    logging.getLogger("recon").setLevel(logging.ERROR)
    folder = rendered()
    images = list_images(folder / "images")
    camera = load_camera(folder / "camera.json")
    design = load_design(folder / "trough.toml")
    priors = read_poses_csv(folder / "poses.csv")
    out = {}
    for workers in (1, 2):
        start = time.perf_counter()
        results = detect_flight(
            images, camera, design, priors, None, Parallel(workers=workers, progress=False)
        )
        seconds = time.perf_counter() - start
        out[f"images_per_s_{workers}_worker{'s' if workers > 1 else ''}"] = round(
            len(images) / seconds, 3
        )
        out[f"job_images_used_{workers}"] = sum(not r.skipped for r in results)
    # ru_maxrss of children: the largest worker (kB on Linux).
    out["peak_mem_mb_per_worker"] = round(
        resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024, 1
    )
    out["job_images"] = len(images)
    out.update(demo_seconds())
    return out


def demo_seconds() -> dict:
    """Run ``troughscan demo`` as a user would (its flight rendered once, then reused)."""
    import subprocess
    import sys

    folder = ROOT / "out" / "bench_demo"
    start = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-m", "recon.cli", "--quiet", "demo", "--out", str(folder)],
        capture_output=True,
        text=True,
        timeout=3600,
    )
    seconds = time.perf_counter() - start
    if done.returncode != 0:
        return {"demo_s": None, "demo_error": done.stderr.strip().splitlines()[-1:]}
    summary = json.loads((folder / "demo.json").read_text())
    return {
        "demo_s": round(seconds, 1),
        "demo_render_s": round(summary["render_s"], 1),
        "demo_canting_rmse_mrad": summary["score"]["canting_rmse_mrad"],
        "demo_pixels_median_px": summary["pixels"]["median_px"],
    }


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))
