"""``troughscan detect IMAGES --trough T --camera C [--poses P] --out OUT``."""

from __future__ import annotations

import argparse
import csv
import io
import logging
import time
from pathlib import Path

import cv2

from detect.observations import Observations
from detect.overlay import draw_overlay
from detect.preprocess import ImageReadError, read_grey
from recon.camera import load_camera
from recon.checks import InputError
from recon.commands.reconstruct import add_clicks_argument, load_clicks
from recon.design import load_design
from recon.detect_image import detect_image
from recon.files import list_images, write_atomic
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
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Detect corners in every image; give the exit code."""
    images = list_images(args.images)
    camera = load_camera(args.camera)
    design = load_design(args.trough)
    priors = read_poses_csv(args.poses) if args.poses else {}
    clicks = load_clicks(images, design, args.clicks)
    config = load_job_config(args.config).detection
    parts, skipped = [], []
    start = time.perf_counter()
    for i, path in enumerate(images, start=1):
        try:
            grey = read_grey(path)
        except ImageReadError as exc:
            raise InputError(str(exc)) from None
        result = detect_image(
            grey, path.name, camera, design, priors.get(path.name), config,
            clicked=clicks.get(path.name),
        )  # fmt: skip
        if result.skipped:
            log.warning("%s: skipped: %s", path.name, result.skipped)
            skipped.append({"image": path.name, "reason": result.skipped})
        elif result.ids_by_convention:
            log.warning("%s: ids labelled within this image only: %s", path.name, result.note)
        elif result.note:
            log.info("%s: %s", path.name, result.note)
        parts.append(result.observations)
        log.info("%s: %d corners (%d of %d)", path.name, len(result.observations), i, len(images))
        if args.overlay:
            obs = result.observations
            image = draw_overlay(grey.full, obs.uv_px, obs.confidence)
            _ok, data = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 85])
            write_atomic(args.out / "overlay" / (path.stem + ".jpg"), data.tobytes())
    observations = Observations.concatenate(parts)
    write_atomic(args.out / "observations.csv", observations.to_csv())
    if skipped:
        lines = ["image,reason"] + [f'{s["image"]},"{s["reason"]}"' for s in skipped]
        write_atomic(args.out / "skipped_images.csv", "\n".join(lines) + "\n")
    log.info(
        "wrote %s: %d corners from %d images (%d skipped) in %.1f s",
        args.out / "observations.csv", len(observations), len(images), len(skipped),
        time.perf_counter() - start,
    )  # fmt: skip
    return 0
