"""``troughscan demo [--out OUT]``: render a flight with known truth, run the job, score it."""

from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path

import numpy as np

from recon.commands.reconstruct import add_common, job_config
from recon.files import write_atomic
from recon.job import Parallel

log = logging.getLogger("troughscan")


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the subcommand."""
    parser = sub.add_parser(
        "demo",
        help="render the et150-orbit flight, reconstruct it and print what it measured",
        description=(
            "Render a synthetic flight with known facet errors (once; a rerun reuses it), run "
            "the whole job on it and print the recovered canting against the truth, the "
            "corners' pixel error, the timings and where report.html is."
        ),
    )
    parser.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder")
    parser.add_argument("--scene", default="et150-orbit", help="scene preset or file")
    add_common(parser)
    parser.set_defaults(run=run, log_to_out=True)


def _render_once(scene: str, folder: Path, workers: int) -> float:
    """Render the scene into ``folder`` unless it is there already; give the seconds spent.

    A render cut short resumes: the images of the same scene already written are kept.
    """
    import shutil

    from scenes.config import load_scene
    from scenes.scene import build_scene, render_stamp, write_scene

    config, scene_folder = load_scene(scene)
    stamp = folder / "scene.json"
    wanted = render_stamp(build_scene(config, scene_folder))  # the scene and the renderer
    same = stamp.is_file() and stamp.read_text() == wanted
    if same and (folder / "truth.json").is_file():
        log.info("reusing the rendered flight in %s", folder)
        return 0.0
    if stamp.is_file() and not same:
        shutil.rmtree(folder)  # a flight this demo rendered of another scene: start afresh
    folder.mkdir(parents=True, exist_ok=True)
    write_atomic(stamp, wanted)
    start = time.perf_counter()
    log.info("rendering %s (%d views) into %s", config.name, config.flight.views, folder)
    write_scene(config, scene_folder, folder, workers=workers, resume=same)
    return time.perf_counter() - start


def run(args: argparse.Namespace) -> int:
    """Render, reconstruct, score; give the exit code."""
    from recon.analysis.score import score_against_truth
    from recon.camera import load_camera
    from recon.commands.detect import read_poses_csv
    from recon.design import load_design
    from recon.files import list_images
    from recon.flight import run_flight
    from recon.validate import compare, read_reference

    start = time.perf_counter()
    scene_dir = args.out / "scene"
    render_s = _render_once(args.scene, scene_dir, max(1, args.workers))
    images = list_images(scene_dir / "images")
    camera = load_camera(scene_dir / "camera.json")
    design = load_design(scene_dir / "trough.toml")
    priors = read_poses_csv(scene_dir / "poses.csv")
    truth = json.loads((scene_dir / "truth.json").read_text())
    parallel = Parallel(
        workers=max(1, args.workers), scheduler=args.scheduler, progress=not args.quiet
    )
    config = job_config(args)
    outcome = run_flight(
        images, camera, design, priors, args.out / "result", parallel, truth, config
    )
    score = score_against_truth(outcome.analysis, outcome.reconstruction, truth)
    pixels = compare(outcome.reconstruction.observations, read_reference(scene_dir / "truth.json"))
    total_s = time.perf_counter() - start
    _print_table(args, outcome, score, pixels, render_s, total_s)
    summary = {
        "demo_s": total_s,
        "render_s": render_s,
        "timings_s": outcome.timings_s,
        "score": score,
        "pixels": pixels.summary(),
    }
    (args.out / "demo.json").write_text(json.dumps(summary, indent=2, default=float) + "\n")
    return 0


def _gaps_against_blur(outcome) -> str:
    """Say the flight's median gap over blur (recon.image_sharpness) in a line."""
    sharp = outcome.sharpness
    if sharp is None:
        return "not measured"
    seen = (
        "not seen apart"
        if sharp["warning"]
        else "barely seen apart"
        if sharp["note"]
        else "seen apart"
    )
    return f"{sharp['gap_to_blur']:.1f} times (blur {sharp['blur_px']:.2f} px): {seen}"


def _print_table(args, outcome, score, pixels, render_s: float, total_s: float) -> None:
    rec = outcome.reconstruction
    rmse = score["canting_rmse_mrad"]
    gain = score.get("canting_gain", {})
    d = pixels.distance_px
    median = float(np.median(d)) if len(d) else float("nan")
    p95 = float(np.percentile(d, 95)) if len(d) else float("nan")
    nan = float("nan")
    t = outcome.timings_s
    rows = [
        ("corners reconstructed", f"{rec.n_corners_reconstructed} of {rec.design.n_facets * 4}"),
        ("corner pixel error vs truth", f"median {median:.3f} px, p95 {p95:.3f} px ({len(d)})"),
        ("reprojection RMS", f"{rec.reprojection_rms_px:.3f} px"),
        ("corners vs truth (3D)", f"{score.get('corners_rms_mm', nan):.2f} mm RMS"),
        ("canting RMSE vs truth", f"x {rmse['x']:.3f}  y {rmse['y']:.3f}  z {rmse['z']:.3f} mrad"),
        ("canting z-score RMS", f"{score.get('canting_z_score_rms', nan):.2f} (1: honest sigmas)"),
        (
            "canting carried (meas./true)",
            f"x {gain.get('x', nan):.2f}  y {gain.get('y', nan):.2f} (1: read at its size)",
        ),
        ("facet gaps against the blur", _gaps_against_blur(outcome)),
        ("focal length error", f"{score.get('focal_length_error_mm', nan):.2f} mm"),
        ("intercept factor error", f"{100 * score.get('intercept_error', nan):.3f} %"),
        ("time: render, detect", f"{render_s:.0f} s, {t['detect_s']:.1f} s"),
        ("time: reconstruct, analyse", f"{t['reconstruct_s']:.1f} s, {t['analyse_s']:.1f} s"),
        ("time: total", f"{total_s:.0f} s"),
        ("report", str(args.out / "result" / "report.html")),
    ]
    used = len(rec.image_names) - len(rec.skipped_images)
    print(f"\ntroughscan demo: {args.scene}, {len(rec.image_names)} images ({used} used)\n")
    for label, value in rows:
        print(f"  {label:<30} {value}")
    print()
