"""One flight from images to every output: the action behind ``reconstruct`` and ``demo``.

Inputs are checked up front (each problem a one-line InputError naming the file); per-image
problems skip the image with a warning and are listed in report.json's skipped_images.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

from PIL import Image, UnidentifiedImageError

from detect.observations import Observations
from recon.camera import Camera
from recon.checks import InputError
from recon.colmap_model import model_text, write_model_text
from recon.design import TroughDesign
from recon.files import write_atomic
from recon.image_sharpness import flight_sharpness, log_sharpness
from recon.job import ImageResult, Parallel, detect_flight
from recon.job_config import JobConfig
from recon.pipeline import ReconstructionError, reconstruct_from_observations
from recon.reconstruction import Reconstruction
from recon.tied_ids import settle
from recon.tracks import tracks_from_observations
from recon.transforms import Rigid3

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class FlightOutcome:
    """What a run made and how long each stage took."""

    reconstruction: Reconstruction
    analysis: object
    detections: list[ImageResult]
    timings_s: dict = field(default_factory=dict)
    sharpness: dict | None = None  # the pictures against their gaps (recon.image_sharpness)


def image_size(path: Path) -> tuple[int, int] | None:
    """Give an image's (width, height) from its header, or None when it is not an image."""
    try:
        with Image.open(path) as image:
            return image.size
    except (UnidentifiedImageError, OSError):
        return None


def check_camera(images: list[Path], camera: Camera, camera_path: Path) -> None:
    """Raise InputError when the camera's size matches no image (one odd image is skipped)."""
    sizes = {image_size(p) for p in images}
    if (camera.width, camera.height) not in sizes:
        seen = sorted(f"{s[0]} x {s[1]}" for s in sizes if s is not None) or ["none readable"]
        raise InputError(
            f"{camera_path}: camera is {camera.width} x {camera.height} px but no image is "
            f"(images: {', '.join(seen)})"
        )


def check_priors(images: list[Path], priors: dict, poses_path: Path) -> None:
    """Raise InputError when a poses file names images that are not in the folder."""
    unknown = sorted(set(priors) - {p.name for p in images})
    if unknown:
        raise InputError(
            f"{poses_path}: names {len(unknown)} image(s) not in the folder, e.g. {unknown[0]!r}"
        )


def run_flight(
    images: list[Path],
    camera: Camera,
    design: TroughDesign,
    priors: dict[str, Rigid3],
    out: Path,
    parallel: Parallel | None = None,
    truth: dict | None = None,
    config: JobConfig | None = None,
    clicks: dict[str, Observations] | None = None,
) -> FlightOutcome:
    """Detect, reconstruct, analyse and write every output into ``out``.

    ``clicks``: hand-clicked corners per image name (recon.clicks), used ahead of the
    detector's.

    Raises
    ------
    InputError
        When the flight cannot be reconstructed (the message says why).
    """
    from recon.analysis import analyse
    from recon.report import write_outputs

    parallel = parallel or Parallel()
    config = config or JobConfig()
    out.mkdir(parents=True, exist_ok=True)
    timings = {}
    start = time.perf_counter()
    detections = detect_flight(
        images, camera, design, priors, out / "cache", parallel, clicks=clicks,
        config=config.detection,
    )  # fmt: skip
    timings["detect_s"] = time.perf_counter() - start
    # Said before the reconstruction, which a flight too blurred for its gaps may fail.
    sharpness = flight_sharpness({d.image: d.sharpness for d in detections})
    log_sharpness(sharpness, images[0].parent, log)
    observations = Observations.concatenate([d.observations for d in detections])
    write_atomic(out / "observations.csv", observations.to_csv())
    skipped = {d.image: d.skipped for d in detections if d.skipped}
    log.info(
        "%d corners in %d of %d images (%d skipped)",
        len(observations), len(images) - len(skipped), len(images), len(skipped),
    )  # fmt: skip

    start = time.perf_counter()
    try:
        reconstruction = reconstruct_from_observations(
            observations, camera, design, priors or None, config.pipeline
        )
    except ReconstructionError as exc:
        raise InputError(f"{images[0].parent}: the flight cannot be reconstructed: {exc}") from None
    tied = [d for d in detections if d.alternatives]
    if tied and config.tied_ids.enabled:
        observations, reconstruction, skipped = _settle_tied(
            tied, observations, reconstruction, skipped, camera, priors, config
        )
        write_atomic(out / "observations.csv", observations.to_csv())
    timings["reconstruct_s"] = time.perf_counter() - start
    skipped = [{"image": name, "reason": reason} for name, reason in skipped.items()]
    done = {s["image"] for s in skipped}
    skipped += [s for s in reconstruction.skipped_images if s["image"] not in done]
    reconstruction = replace(reconstruction, skipped_images=skipped)

    start = time.perf_counter()
    analysis = analyse(reconstruction, config.analysis)
    timings["analyse_s"] = time.perf_counter() - start
    extra = {"skipped_images": skipped, "timings_s": {k: round(v, 3) for k, v in timings.items()}}
    if sharpness is not None:
        extra["sharpness"] = sharpness
    start = time.perf_counter()
    write_outputs(out, reconstruction, analysis, truth, extra)
    _write_colmap_model(out / "colmap", reconstruction)
    timings["write_s"] = time.perf_counter() - start
    return FlightOutcome(reconstruction, analysis, detections, timings, sharpness)


def _settle_tied(
    tied: list[ImageResult],
    observations: Observations,
    reconstruction: Reconstruction,
    skipped: dict[str, str],
    camera: Camera,
    priors: dict[str, Rigid3],
    config: JobConfig,
) -> tuple[Observations, Reconstruction, dict[str, str]]:
    """Give the flight with the ambiguous images the block settles (recon.tied_ids),
    adjusted again, and ``skipped`` (image: reason) without those and saying why of the
    others.

    When the flight with them cannot be adjusted, it is given as it was without them."""
    settled, left_out, taken = [], [], []
    reasons = dict(skipped)
    for result in tied:
        verdict = settle(reconstruction, result.alternatives, config.tied_ids)
        if verdict.chosen is None:
            reasons[result.image] = f"{skipped[result.image]}; {verdict.message}"
            left_out.append(result.image)
            continue
        log.info("%s: %s", result.image, verdict.message)
        del reasons[result.image]
        settled.append(result.image)
        taken.append(result.alternatives[verdict.chosen])
    joined, again = observations, reconstruction
    if taken:
        joined = Observations.concatenate([observations, *taken])
        try:
            again = reconstruct_from_observations(
                joined, camera, reconstruction.design, priors or None, config.pipeline
            )
        except ReconstructionError as exc:
            log.warning("the flight with its settled images cannot be adjusted (%s)", exc)
            joined, again = observations, reconstruction
            reasons = {**reasons, **{n: f"{skipped[n]}; settled, but {exc}" for n in settled}}
            left_out, settled = left_out + settled, []
    stats = {**again.stats, "tied_ids": {"settled": settled, "left_out": left_out}}
    return joined, replace(again, stats=stats), reasons


def _write_colmap_model(folder: Path, reconstruction: Reconstruction) -> None:
    """Write the COLMAP text model (cameras.txt, images.txt, points3D.txt) in the trough frame."""
    tracks = tracks_from_observations(reconstruction.observations)
    by_name = dict(zip(reconstruction.image_names, reconstruction.cams_from_trough, strict=True))
    poses = [by_name.get(name) for name in tracks.image_names]
    keys = tracks.point_keys
    points = reconstruction.corners_trough_m[keys[:, 0], keys[:, 1], keys[:, 2]]
    inlier = reconstruction.inlier[tracks.observation_index]
    write_model_text(folder, model_text(reconstruction.camera, tracks, poses, points, inlier))
