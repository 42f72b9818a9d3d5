"""``troughscan detect IMAGES --trough T --camera C [--poses P] --out OUT``."""

from __future__ import annotations

import argparse
import csv
import io
import logging
import os
import time
from pathlib import Path

import cv2

from detect.observations import Observations
from detect.overlay import draw_overlay
from detect.preprocess import read_grey
from recon.camera import load_camera
from recon.checks import InputError
from recon.commands.reconstruct import add_clicks_argument, load_clicks
from recon.design import load_design
from recon.files import list_images, write_atomic
from recon.image_sharpness import flight_sharpness, log_sharpness
from recon.job import Parallel, detect_flight
from recon.job_config import load_job_config
from recon.transforms import Rigid3

log = logging.getLogger("troughscan")

POSE_COLUMNS = ("image", "qw", "qx", "qy", "qz", "tx", "ty", "tz")


def read_poses_csv(path: Path) -> dict[str, Rigid3]:
    """Give poses.csv as image name -> ``cam_from_world`` (trough frame, m).

    Raises
    ------
    InputError
        Naming the file and line.
    """
    try:
        text = Path(path).read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read ({exc})") from None
    reader = csv.DictReader(io.StringIO(text))
    missing = [c for c in POSE_COLUMNS if c not in (reader.fieldnames or [])]
    if missing:
        raise InputError(f"{path}: missing columns {missing}")
    out = {}
    for line, rec in enumerate(reader, start=2):
        try:
            q = [float(rec[k]) for k in ("qw", "qx", "qy", "qz")]
            t = [float(rec[k]) for k in ("tx", "ty", "tz")]
            out[rec["image"]] = Rigid3.from_quat_wxyz(q, t)
        except (TypeError, ValueError) as exc:
            raise InputError(f"{path}: line {line}: {exc}") from None
    return out


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the subcommand."""
    parser = sub.add_parser(
        "detect",
        help="find every facet corner with its grid id (observations.csv)",
        description="Detect facet corners in every image; write OUT/observations.csv.",
    )
    parser.add_argument("images", type=Path, help="folder of JPEG, PNG or TIFF images")
    parser.add_argument("--trough", required=True, help="trough design TOML (or preset name)")
    parser.add_argument("--camera", required=True, type=Path, help="camera.json")
    parser.add_argument("--poses", type=Path, help="pose priors CSV (image,qw,...,tz)")
    parser.add_argument("--out", required=True, type=Path, help="output folder")
    add_clicks_argument(parser)
    parser.add_argument(
        "--config", type=Path,
        help="job options TOML; its [detection] table applies (prior_sigma_m, min_confidence)",
    )  # fmt: skip
    parser.add_argument("--overlay", action="store_true", help="also write OUT/overlay/<image>.jpg")
    parser.add_argument(
        "--workers", type=int, default=min(2, os.cpu_count() or 1), help="local detection processes"
    )
    parser.add_argument("--scheduler", help="a dask.distributed scheduler, tcp://HOST:PORT")
    parser.set_defaults(run=run, log_to_out=True)


def run(args: argparse.Namespace) -> int:
    """Detect corners in every image (in parallel, cached in OUT/cache); give the exit code.

    Raises
    ------
    InputError
        After every readable image is done and written: an image could not be read.
    """
    images = list_images(args.images)
    camera = load_camera(args.camera)
    design = load_design(args.trough)
    priors = read_poses_csv(args.poses) if args.poses else {}
    clicks = load_clicks(images, design, args.clicks)
    config = load_job_config(args.config).detection
    start = time.perf_counter()
    parallel = Parallel(
        workers=max(1, args.workers), scheduler=args.scheduler, progress=not args.quiet
    )
    results = detect_flight(
        images, camera, design, priors, args.out / "cache", parallel, clicks=clicks,
        config=config, keep_convention_ids=True,
    )  # fmt: skip
    for result in results:
        if result.ids_by_convention and not result.skipped:
            log.warning("%s: %s", result.image, result.note)
    if args.overlay:
        for path, result in zip(images, results, strict=True):
            if not result.unreadable:
                _write_overlay(path, result.observations, args.out / "overlay")
    observations = Observations.concatenate([r.observations for r in results])
    write_atomic(args.out / "observations.csv", observations.to_csv())
    sharpness = flight_sharpness({r.image: r.sharpness for r in results})
    _write_sharpness_csv(args.out / "sharpness.csv", sharpness)
    log_sharpness(sharpness, args.images, log)
    skipped = [r for r in results if r.skipped]
    if skipped:
        lines = ["image,reason"] + [f'{r.image},"{r.skipped}"' for r in skipped]
        write_atomic(args.out / "skipped_images.csv", "\n".join(lines) + "\n")
    log.info(
        "wrote %s: %d corners from %d images (%d skipped) in %.1f s",
        args.out / "observations.csv", len(observations), len(images), len(skipped),
        time.perf_counter() - start,
    )  # fmt: skip
    bad = [r for r in results if r.unreadable]
    if bad:
        folder = Path(args.images)
        raise InputError(
            f"{folder / bad[0].image}: {bad[0].skipped}"
            + (f" (and {len(bad) - 1} more unreadable images)" if len(bad) > 1 else "")
        )
    return 0


def _write_sharpness_csv(path: Path, sharpness: dict | None) -> None:
    """Write each image's blur against its gaps (recon.image_sharpness), a header alone when
    no image has one."""
    columns = ["image", "blur_px", "narrow_gap_px", "gap_to_blur", "corners", "unresolved"]
    text = io.StringIO()
    writer = csv.writer(text, lineterminator="\n")
    writer.writerow(columns)
    for image in (sharpness or {}).get("images", []):
        row = [image[c] for c in columns]
        writer.writerow([f"{v:.3f}" if isinstance(v, float) else v for v in row])
    write_atomic(path, text.getvalue())


def _write_overlay(path: Path, obs: Observations, folder: Path) -> None:
    """Write the image with its corners drawn, coloured by confidence."""
    grey = read_grey(path)
    image = draw_overlay(grey.full, obs.uv_px, obs.confidence)
    _ok, data = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 85])
    write_atomic(folder / (path.stem + ".jpg"), data.tobytes())
