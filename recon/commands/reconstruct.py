"""``troughscan reconstruct IMAGES --trough T --camera C [--poses P] --out OUT``."""

from __future__ import annotations

import argparse
import json
import logging
import os
from pathlib import Path

from recon.camera import load_camera
from recon.checks import InputError
from recon.design import load_design
from recon.files import list_images
from recon.job import Parallel

log = logging.getLogger("troughscan")


def add_common(parser: argparse.ArgumentParser) -> None:
    """Add the options every whole-flight command shares."""
    parser.add_argument(
        "--workers", type=int, default=min(2, os.cpu_count() or 1), help="local detection processes"
    )
    parser.add_argument("--scheduler", help="a dask.distributed scheduler, tcp://HOST:PORT")
    parser.add_argument(
        "--slope-error", type=float, help="intra-facet slope error sigma, mrad (default 2)"
    )
    parser.add_argument(
        "--config", type=Path, help="job options, TOML: [reconstruction], [analysis] tables"
    )


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the subcommand."""
    parser = sub.add_parser(
        "reconstruct",
        help="the whole job: detect, reconstruct, analyse, report",
        description=(
            "Detect facet corners in every image, reconstruct them in 3D, compare with the "
            "design and write observations.csv, corners.csv, report.json, report.html, "
            "corners.ply, facets.ply, facets.glb and a COLMAP model into OUT. Detections "
            "are cached in OUT/cache: a rerun redoes only what is missing."
        ),
    )
    parser.add_argument("images", type=Path, help="folder of JPEG, PNG or TIFF images")
    parser.add_argument("--trough", required=True, help="trough design TOML (or preset name)")
    parser.add_argument("--camera", required=True, type=Path, help="camera.json or OpenCV YAML")
    parser.add_argument("--poses", type=Path, help="pose priors CSV (image,qw,qx,qy,qz,tx,ty,tz)")
    parser.add_argument("--truth", type=Path, help="a scene's truth.json, to score against")
    parser.add_argument("--out", required=True, type=Path, help="output folder")
    add_clicks_argument(parser)
    add_common(parser)
    parser.set_defaults(run=run, log_to_out=True)


def add_clicks_argument(parser: argparse.ArgumentParser) -> None:
    """Add ``--clicks``: hand-clicked corners (DESIGN.md), a pose seed with ids as given."""
    parser.add_argument(
        "--clicks", type=Path,
        help="hand-clicked corners CSV (image,row,col,corner,u,v; e.g. a module's four outer"
        " corners per image): they seed the pose and fix the ids, and are used as given",
    )  # fmt: skip


def load_clicks(images: list[Path], design, clicks: Path | None) -> dict:
    """Give --clicks as image name -> Observations; {} without it.

    Raises
    ------
    InputError
        The file is malformed or names images not in the folder.
    """
    if clicks is None:
        return {}
    from recon.clicks import read_clicks_csv
    from recon.flight import check_priors

    out = read_clicks_csv(clicks, design)
    check_priors(images, out, clicks)
    return out


def load_priors(images: list[Path], design, poses: Path | None, clicked: bool = False) -> dict:
    """Give pose priors: from --poses, else from EXIF when the design has a [site]."""
    from recon.commands.detect import read_poses_csv

    if poses is not None:
        return read_poses_csv(poses)
    if design.site is not None:
        from recon.geo import priors_from_exif

        return priors_from_exif(images, design.site)
    log.warning(
        "no pose priors: give --poses, or a [site] in the design for EXIF GPS priors; "
        "images without a prior%s are read from their gap lattice alone, and used only "
        "where the picture fixes the ids", " or clicks" if clicked else "",
    )  # fmt: skip
    return {}


def job_config(args: argparse.Namespace):
    """Give the job's options: --config's file, with --slope-error on top."""
    from dataclasses import replace

    from recon.job_config import load_job_config

    config = load_job_config(args.config)
    if args.slope_error is not None:
        if not 0 <= args.slope_error < 50:
            raise InputError(f"--slope-error {args.slope_error}: expected mrad in [0, 50)")
        config = replace(
            config, analysis=replace(config.analysis, slope_error_mrad=args.slope_error)
        )
    return config


def run(args: argparse.Namespace) -> int:
    """Run the whole job; give the exit code."""
    from recon.flight import check_camera, check_priors, run_flight

    images = list_images(args.images)
    camera = load_camera(args.camera)
    design = load_design(args.trough)
    check_camera(images, camera, args.camera)
    clicks = load_clicks(images, design, args.clicks)
    priors = load_priors(images, design, args.poses, bool(clicks))
    if args.poses is not None:
        check_priors(images, priors, args.poses)
    truth = None
    if args.truth is not None:
        try:
            truth = json.loads(args.truth.read_text())
        except (OSError, ValueError) as exc:
            raise InputError(f"{args.truth}: not a readable truth.json ({exc})") from None
    parallel = Parallel(
        workers=max(1, args.workers), scheduler=args.scheduler, progress=not args.quiet
    )
    config = job_config(args)
    outcome = run_flight(
        images, camera, design, priors, args.out, parallel, truth, config, clicks=clicks
    )
    rec = outcome.reconstruction
    print(
        f"{rec.n_corners_reconstructed} corners from {len(images) - len(rec.skipped_images)} of "
        f"{len(images)} images, reprojection RMS {rec.reprojection_rms_px:.3f} px"
    )
    print(f"report: {args.out / 'report.html'}")
    return 0
