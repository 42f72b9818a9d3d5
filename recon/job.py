"""The whole job over a flight: detect every image (cached, in parallel), reconstruct, analyse.

Per-image detections are cached in OUT/cache/, keyed by the image's content and everything
the detection depends on (camera, design, prior, configuration): a rerun after a crash or
Ctrl-C redoes only what is missing. Workers (local processes or a Dask cluster) read their
images themselves; only paths go out and small observation tables come back.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import logging
import sys
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field, replace
from pathlib import Path

from threadpoolctl import threadpool_limits

from detect.observations import Observations, observations_from_csv_text
from detect.sharpness import Sharpness
from recon.camera import Camera
from recon.checks import InputError
from recon.design import TroughDesign, design_to_toml
from recon.files import write_atomic
from recon.transforms import Rigid3

log = logging.getLogger(__name__)

CACHE_VERSION = 4  # bump when the cache's format changes (2: alternatives, 3: sharpness,
# 4: sigma_px)
# The recon modules of the detector (besides detect/): their code is part of the cache key.
_DETECTOR_MODULES = (
    "axis_lines", "camera", "chamfer_fit", "checks", "clicks", "coarse_pose", "column_check",
    "cross_check", "design", "detect_image", "files", "lattice_evidence", "lattice_fit",
    "lattice_labels", "measure_pass", "no_prior", "other_rows", "predict", "robust_pnp",
    "row_check", "transforms",
)  # fmt: skip


@dataclass(frozen=True)
class ImageResult:
    """What the detection of one image gave (or why it gave nothing)."""

    image: str
    observations: Observations
    skipped: str = ""
    seconds: float = 0.0
    cached: bool = False
    note: str = ""  # what a user should know of an image that was used
    unreadable: bool = False  # the file could not be read or decoded
    ids_by_convention: bool = False  # no prior: ids are this image's convention alone
    # Skipped as ambiguous: the corners under each labelling it could not tell apart.
    alternatives: tuple[Observations, ...] = ()
    sharpness: Sharpness | None = None  # the picture's blur against its gaps (detect.sharpness)


@dataclass(frozen=True)
class DetectTask:
    """Everything a worker needs to detect one image; small enough to send anywhere."""

    path: str
    camera: Camera
    design: TroughDesign
    prior: Rigid3 | None
    cache_dir: str | None
    config_key: str
    clicked: Observations | None = None  # hand-clicked corners of this image
    config: object = None  # recon.detect_image.DetectConfig; None: the defaults
    # Keep ids that are one image's convention (no prior): `detect` reports them with a
    # warning, a flight (`reconstruct`) leaves such images out.
    keep_convention_ids: bool = False


@dataclass(frozen=True)
class Parallel:
    """Where per-image work runs: local processes, or a Dask cluster at ``scheduler``."""

    workers: int = 1
    scheduler: str | None = None  # tcp://HOST:PORT of a dask.distributed scheduler
    progress: bool = True
    extra: dict = field(default_factory=dict)


@functools.lru_cache(maxsize=1)
def detector_source_hash() -> str:
    """Give a hash of the detector's code, so that a changed detector never reuses a cache."""
    import detect
    import recon

    digest = hashlib.sha256()
    files = sorted(Path(detect.__file__).parent.glob("*.py"))
    files += [Path(recon.__file__).parent / f"{m}.py" for m in _DETECTOR_MODULES]
    for path in files:
        if path.is_file():
            digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def config_fingerprint(camera: Camera, design: TroughDesign, detect_config: object) -> str:
    """Give a hash of what a detection depends on besides the image and its prior."""
    text = json.dumps(
        {
            "v": CACHE_VERSION,
            "code": detector_source_hash(),
            "camera": camera.to_dict(),
            "design": design_to_toml(design),
            "detect": repr(detect_config),
        },
        sort_keys=True,
    )
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def _prior_key(prior: Rigid3 | None) -> str:
    if prior is None:
        return "none"
    return ",".join(f"{v:.9g}" for v in (*prior.quat_wxyz(), *prior.translation))


def _cache_path(task: DetectTask, image_bytes: bytes) -> Path | None:
    if task.cache_dir is None:
        return None
    digest = hashlib.sha256()
    digest.update(image_bytes)
    digest.update(task.config_key.encode())
    digest.update(_prior_key(task.prior).encode())
    if task.clicked is not None and len(task.clicked):
        digest.update(task.clicked.to_csv().encode())
    if task.keep_convention_ids:
        digest.update(b"keep convention ids")
    return Path(task.cache_dir) / f"{Path(task.path).name}.{digest.hexdigest()[:20]}.json"


def detect_task(task: DetectTask) -> ImageResult:
    """Detect one image (or take its cached result); runs in a worker.

    Never raises for a bad image: an unreadable file comes back skipped, with the reason.
    """
    import cv2

    from detect.preprocess import ImageReadError, grey_from_bytes
    from recon.detect_image import DetectConfig, detect_image

    cv2.setNumThreads(1)  # one image per worker: threads would only fight over the cores
    name = Path(task.path).name
    start = time.perf_counter()
    try:
        data = Path(task.path).read_bytes()
    except OSError as exc:
        return ImageResult(
            name, Observations.empty((name,)), f"cannot read: {exc.strerror}", unreadable=True
        )
    cache = _cache_path(task, data)
    if cache is not None and cache.is_file():
        try:
            stored = json.loads(cache.read_text())
            obs = _observations_of_csv(stored["observations"], name)
            alternatives = tuple(
                _observations_of_csv(text, name) for text in stored.get("alternatives", ())
            )
            sharp = stored.get("sharpness")
            return ImageResult(
                name, obs, stored["skipped"], stored["seconds"], True, stored.get("note", ""),
                stored.get("unreadable", False), stored.get("ids_by_convention", False),
                alternatives, None if sharp is None else Sharpness.from_dict(sharp),
            )  # fmt: skip
        except (OSError, ValueError, KeyError, TypeError):
            log.warning("%s: cached result unreadable, detecting again", name)
    # One BLAS thread too: results then do not depend on where the image ran (thread
    # counts change the rounding of linear algebra).
    try:
        with threadpool_limits(limits=1):
            grey = grey_from_bytes(data, name)
            found = detect_image(
                grey, name, task.camera, task.design, task.prior,
                task.config or DetectConfig(), clicked=task.clicked,
            )  # fmt: skip
        note = found.note
        if found.ids_by_convention:
            note = f"ids labelled within this image only, not across views ({found.note})"
        result = ImageResult(
            name, found.observations, found.skipped, note=note,
            ids_by_convention=found.ids_by_convention, alternatives=found.alternatives,
            sharpness=found.sharpness,
        )  # fmt: skip
        if found.ids_by_convention and not task.keep_convention_ids:
            # Ids that are a convention of one image (no prior: a half turn, or whole
            # columns) would join wrong tracks across views: the flight does without.
            result = ImageResult(name, Observations.empty((name,)), note)
    except ImageReadError as exc:
        reason = _short_reason(str(exc), name)
        result = ImageResult(name, Observations.empty((name,)), reason, unreadable=True)
    seconds = time.perf_counter() - start
    result = replace(result, seconds=seconds)
    if cache is not None:
        record = {
            "image": name,
            "skipped": result.skipped,
            "seconds": seconds,
            "note": result.note,
            "unreadable": result.unreadable,
            "ids_by_convention": result.ids_by_convention,
            "observations": result.observations.to_csv(),
            "alternatives": [a.to_csv() for a in result.alternatives],
            "sharpness": None if result.sharpness is None else result.sharpness.to_dict(),
        }
        write_atomic(cache, json.dumps(record))
    return result


def _short_reason(message: str, name: str) -> str:
    """Give an error's text without the image name it starts with (the record names it)."""
    prefix = f"{name}: "
    return message[len(prefix) :] if message.startswith(prefix) else message


def _observations_of_csv(text: str, name: str) -> Observations:
    obs = observations_from_csv_text(text, f"cache of {name}")
    return obs if len(obs) else Observations.empty((name,))


def _run_local(tasks: list[DetectTask], workers: int) -> Iterator[ImageResult]:
    if workers <= 1 or len(tasks) <= 1:
        for task in tasks:
            yield detect_task(task)
        return
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = [pool.submit(detect_task, t) for t in tasks]
        for future in as_completed(futures):
            yield future.result()


def _run_dask(tasks: list[DetectTask], scheduler: str) -> Iterator[ImageResult]:
    try:
        from distributed import Client
        from distributed import as_completed as dask_completed
    except ImportError:
        raise InputError(
            "--scheduler needs dask.distributed: pip install 'troughscan[cluster]'"
        ) from None
    try:
        client = Client(scheduler, timeout="10s")
    except (OSError, TimeoutError) as exc:
        raise InputError(f"--scheduler {scheduler}: cannot reach the scheduler ({exc})") from None
    try:
        futures = client.map(detect_task, tasks, pure=False)
        for future in dask_completed(futures):
            yield future.result()
    finally:
        client.close()


def detect_flight(
    images: list[Path],
    camera: Camera,
    design: TroughDesign,
    priors: dict[str, Rigid3],
    cache_dir: Path | None,
    parallel: Parallel | None = None,
    on_result: Callable[[ImageResult], None] | None = None,
    clicks: dict[str, Observations] | None = None,
    config: object = None,
    keep_convention_ids: bool = False,
) -> list[ImageResult]:
    """Detect every image; give the results in the images' order.

    ``on_result`` is called as each image finishes (progress), in completion order;
    ``clicks`` are hand-clicked corners per image name (recon.clicks); ``config`` is the
    recon.detect_image.DetectConfig (None: the defaults); ``keep_convention_ids`` keeps
    the corners of images whose ids are that image's convention alone (no prior), which a
    flight must not mix (see DetectTask).
    """
    from recon.detect_image import DetectConfig

    parallel = parallel or Parallel()
    config = config or DetectConfig()
    key = config_fingerprint(camera, design, config)
    cache = None if cache_dir is None else str(cache_dir)
    if cache_dir is not None:
        Path(cache_dir).mkdir(parents=True, exist_ok=True)
    clicks = clicks or {}
    tasks = [
        DetectTask(str(p), camera, design, priors.get(p.name), cache, key, clicks.get(p.name),
                   config, keep_convention_ids)
        for p in images
    ]  # fmt: skip
    runner = (
        _run_dask(tasks, parallel.scheduler)
        if parallel.scheduler
        else _run_local(tasks, parallel.workers)
    )
    by_name = {}
    bar = _progress(len(tasks), parallel.progress)
    with _logging_beside(parallel.progress):
        for result in runner:
            by_name[result.image] = result
            if result.skipped:
                log.warning("%s: skipped: %s", result.image, result.skipped)
            elif result.note:
                log.info("%s: %s", result.image, result.note)
            if on_result is not None:
                on_result(result)
            bar(result.image)
    return [by_name[p.name] for p in images]


def _logging_beside(progress: bool):
    """Keep log lines from tearing the progress bar."""
    if not progress:
        return contextlib.nullcontext()
    from tqdm.contrib.logging import logging_redirect_tqdm

    return logging_redirect_tqdm()


def _progress(total: int, enabled: bool) -> Callable[[str], None]:
    if not enabled or total <= 1:
        return lambda name: None
    from tqdm import tqdm

    bar = tqdm(total=total, unit="image", desc="detect", file=sys.stderr, leave=False)

    def step(name: str) -> None:
        bar.set_postfix_str(name)
        bar.update()
        if bar.n >= total:
            bar.close()

    return step
