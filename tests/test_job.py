"""The whole job around the detector: cache and resume, bad input, parallel runs, outputs.

The detector is replaced by the scene's truth (with a little noise), so that these tests
check the job itself whatever the detector's state.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

import recon.detect_image
from detect.observations import Observations
from detect.sharpness import Sharpness
from recon.camera import load_camera
from recon.commands.detect import read_poses_csv
from recon.design import load_design
from recon.files import list_images
from recon.flight import run_flight
from recon.job import Parallel, detect_flight
from scenes.config import load_scene
from scenes.observe import truth_observations
from scenes.scene import write_scene


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    folder = tmp_path_factory.mktemp("flight")
    config, scene_folder = load_scene("small-fast")
    write_scene(config, scene_folder, folder)
    return folder


@pytest.fixture
def truth_detector(flight, monkeypatch):
    """Replace the detector by the truth; count its calls."""
    truth = json.loads((flight / "truth.json").read_text())
    obs = truth_observations(truth, 0.05, np.random.default_rng(0))
    calls = []

    def fake(image, name, camera, design, prior, config=None, clicked=None):
        calls.append(name)
        index = obs.image_names.index(name)
        # A sharpness of the image's own, to come back from the cache as it went in.
        sharp = Sharpness(blur_px=0.5 + 0.1 * index, narrow_gap_px=3.0, gap_to_blur=5.0, corners=9)
        return recon.detect_image.ImageDetection(
            obs.subset(obs.image_index == index), None, "", sharpness=sharp
        )

    monkeypatch.setattr(recon.detect_image, "detect_image", fake)
    return calls


def _inputs(folder):
    return (
        list_images(folder / "images"),
        load_camera(folder / "camera.json"),
        load_design(folder / "trough.toml"),
        read_poses_csv(folder / "poses.csv"),
    )


def test_rerun_resumes_from_the_cache(flight, truth_detector, tmp_path):
    images, camera, design, priors = _inputs(flight)
    first = detect_flight(
        images, camera, design, priors, tmp_path / "cache", Parallel(progress=False)
    )
    assert len(truth_detector) == 4 and not any(r.cached for r in first)
    again = detect_flight(
        images, camera, design, priors, tmp_path / "cache", Parallel(progress=False)
    )
    assert len(truth_detector) == 4, "a rerun must not detect again"
    assert all(r.cached for r in again)
    for a, b in zip(first, again, strict=True):
        assert np.allclose(a.observations.uv_px, b.observations.uv_px, atol=1e-4)
        assert a.sharpness is not None and b.sharpness == a.sharpness
    # A changed prior is a different detection: only that image is redone.
    priors = dict(priors)
    name = images[2].name
    priors[name] = priors[name].inverse().inverse()  # same pose, recomputed: same key
    detect_flight(images, camera, design, priors, tmp_path / "cache", Parallel(progress=False))
    assert len(truth_detector) == 4
    from recon.transforms import Rigid3

    priors[name] = Rigid3(priors[name].rotation, priors[name].translation + 0.1)
    detect_flight(images, camera, design, priors, tmp_path / "cache", Parallel(progress=False))
    assert truth_detector[4:] == [name]
    # Clicks on one image, and a changed detection setting for all, are new detections.
    from dataclasses import replace

    from recon.detect_image import DetectConfig

    clicks = {images[0].name: truth_detector_clicks(images[0].name)}
    cache, quiet = tmp_path / "cache", Parallel(progress=False)
    detect_flight(images, camera, design, priors, cache, quiet, clicks=clicks)
    assert truth_detector[5:] == [images[0].name]
    detect_flight(
        images,
        camera,
        design,
        priors,
        cache,
        quiet,
        config=replace(DetectConfig(), min_confidence=0.5),
    )
    assert sorted(truth_detector[6:]) == sorted(p.name for p in images)


def truth_detector_clicks(name: str):
    """Give one made-up click of ``name`` (the fake detector ignores it)."""
    from detect.observations import Observations

    one = np.zeros(1, np.int64)
    return Observations(
        (name,), one, one, one, one, np.ones((1, 2)), np.ones(1), np.full(1, "manual")
    )


def test_corrupt_image_is_skipped_and_named(flight, truth_detector, tmp_path):
    folder = tmp_path / "images"
    shutil.copytree(flight / "images", folder)
    (folder / "IMG_0001.png").write_bytes(b"\x89PNG\r\n\x1a\n not really")
    _, camera, design, priors = _inputs(flight)
    results = detect_flight(
        list_images(folder), camera, design, priors, None, Parallel(progress=False)
    )
    by_name = {r.image: r for r in results}
    assert "not an image OpenCV can decode" in by_name["IMG_0001.png"].skipped
    assert len(by_name["IMG_0000.png"].observations) > 0


def test_dask_cluster_gives_the_same_result(flight, tmp_path):
    # The real detector, in worker processes behind a scheduler on loopback: whatever it
    # finds, the cluster must find the same as a local run.
    distributed = pytest.importorskip("distributed")
    images, camera, design, priors = _inputs(flight)
    local = detect_flight(images, camera, design, priors, None, Parallel(progress=False))
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    ) as cluster:
        parallel = Parallel(scheduler=cluster.scheduler_address, progress=False)
        remote = detect_flight(images, camera, design, priors, None, parallel)
    assert [r.image for r in remote] == [r.image for r in local]
    for a, b in zip(local, remote, strict=True):
        assert a.skipped == b.skipped
        assert np.array_equal(a.observations.uv_px, b.observations.uv_px)


def test_run_flight_writes_every_output_and_is_repeatable(flight, truth_detector, tmp_path):
    images, camera, design, priors = _inputs(flight)
    truth = json.loads((flight / "truth.json").read_text())
    reports = []
    for run in ("a", "b"):
        out = tmp_path / run
        outcome = run_flight(images, camera, design, priors, out, Parallel(progress=False), truth)
        for name in ("observations.csv", "corners.csv", "report.json", "report.html", "corners.ply",
                     "facets.ply", "facets.glb", "colmap/images.txt"):  # fmt: skip
            assert (out / name).is_file(), name
        report = json.loads((out / "report.json").read_text())
        report.pop("timings_s", None)
        report.get("adjustment", {}).get("bundle", {}).pop("time_s", None)
        check = report.get("colmap_check") or report.get("adjustment", {}).get("colmap_check", {})
        for key in ("time_s_ours", "time_s_colmap"):
            check.pop(key, None)
        reports.append(json.dumps(report, sort_keys=True))
        assert outcome.reconstruction.n_corners_reconstructed >= 16
    assert reports[0] == reports[1], "same input and configuration must give the same report"
    assert json.loads(reports[0])["skipped_images"] == []


def _cli(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "recon.cli", "--quiet", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=cwd,
    )


def _one_line_error(done, *needles):
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert "Traceback" not in done.stderr
    for needle in needles:
        assert needle in lines[0]


def test_bad_inputs_give_one_line_errors(flight, tmp_path):
    base = [
        "--trough",
        flight / "trough.toml",
        "--camera",
        flight / "camera.json",
        "--out",
        tmp_path / "o",
    ]
    _one_line_error(
        _cli("reconstruct", tmp_path / "missing", *base), "missing", "image folder not found"
    )
    bad_design = tmp_path / "bad.toml"
    bad_design.write_text(
        (flight / "trough.toml").read_text().replace("focal_length = 0.6", "focal_length = -1")
    )
    args = ["--trough", bad_design, "--camera", flight / "camera.json", "--out", tmp_path / "o"]
    _one_line_error(
        _cli("reconstruct", flight / "images", *args), "bad.toml", "focal_length must be > 0"
    )
    camera = json.loads((flight / "camera.json").read_text())
    camera["width"] = 1000
    bad_camera = tmp_path / "camera.json"
    bad_camera.write_text(json.dumps(camera))
    args = ["--trough", flight / "trough.toml", "--camera", bad_camera, "--out", tmp_path / "o"]
    _one_line_error(_cli("reconstruct", flight / "images", *args), "camera.json", "no image is")
    poses = tmp_path / "poses.csv"
    poses.write_text((flight / "poses.csv").read_text() + "DJI_9999.JPG,1,0,0,0,0,0,0\n")
    _one_line_error(
        _cli("reconstruct", flight / "images", *base, "--poses", poses), "poses.csv", "DJI_9999.JPG"
    )


def test_views_that_do_not_overlap_fail_with_a_reason(flight, tmp_path, monkeypatch):
    # Each image sees its own corners only: no point has two views.
    truth = json.loads((flight / "truth.json").read_text())
    obs = truth_observations(truth)
    keep = np.zeros(len(obs), bool)
    seen = set()
    for n in range(len(obs)):
        key = (obs.row[n], obs.col[n], obs.corner[n])
        if key not in seen:
            seen.add(key)
            keep[n] = True
    lonely = obs.subset(keep)

    def fake(image, name, camera, design, prior, config=None, clicked=None):
        index = lonely.image_names.index(name)
        return recon.detect_image.ImageDetection(
            lonely.subset(lonely.image_index == index), None, ""
        )

    monkeypatch.setattr(recon.detect_image, "detect_image", fake)
    images, camera, design, priors = _inputs(flight)
    from recon.checks import InputError

    with pytest.raises(InputError, match="cannot be reconstructed"):
        run_flight(images, camera, design, priors, tmp_path / "o", Parallel(progress=False))


def test_empty_observations_record():
    assert len(Observations.empty(("a",))) == 0


def test_job_config_file(tmp_path):
    from recon.checks import InputError
    from recon.job_config import load_job_config

    good = tmp_path / "job.toml"
    good.write_text(
        "[analysis]\nslope_error_mrad = 2.5\n[reconstruction.bundle]\nrobust_loss = 'cauchy'\n"
        "[detection]\nprior_sigma_m = 3.5\nmin_confidence = 0.6\nsearch_px = [9.0, 3.0]\n"
        "[detection.coarse]\ncap_px = 10.0\n"
    )
    config = load_job_config(good)
    assert config.analysis.slope_error_mrad == 2.5
    assert config.pipeline.block.bundle.robust_loss == "cauchy"
    assert (config.detection.prior_sigma_m, config.detection.min_confidence) == (3.5, 0.6)
    assert config.detection.search_px == (9.0, 3.0)  # a tuple, as the default
    assert config.detection.coarse.cap_px == 10.0
    for table, match in (
        ("[detection]\nprior_sigma = 3.0\n", r"bad\.toml: .*unknown keys \['prior_sigma'\]"),
        ("[detection]\nmin_confidence = 2\n", r"bad\.toml: .*min_confidence must be in"),
        ("[detection]\ncoarse = 1\n", r"bad\.toml: detection config\.coarse: expected a table"),
        ("[detection.coarse]\ncap = 1\n", r"bad\.toml: detection config\.coarse: unknown keys"),
        ("[detection]\nmin_confidence = {a = 1}\n", r"min_confidence is a setting, not a table"),
        ("[detection]\ncross_check = 'false'\n", r"cross_check must be a bool, got 'false'"),
        ("[detection]\nprior_sigma_m = '3'\n", r"prior_sigma_m must be a float"),
        ("[detection.corners]\nmin_inliers = 2.5\n", r"min_inliers must be a whole number"),
        ("[detection]\ncross_check_px = -1.0\n", r"cross_check_px must be positive"),
        ("[detection]\nmax_standard_error_px = 0.0\n", r"max_standard_error_px must be positive"),
        ("[detection]\nmax_standard_error_px = nan\n", r"max_standard_error_px must be positive"),
        ("[detection.predict]\nsamples_per_edge = 1\n", r"samples_per_edge must be at least"),
        ("[detection.predict]\nborder_along_px = -1.0\n", r"border_along_px must be >= 0"),
        ("[detection.corners.profile]\nshape_share = 2.0\n", r"shape_share must be in"),
        ("[detection.columns]\nshifts = 0\n", r"shifts and min_count must be >= 1"),
        ("[detection]\nrepeat_passes = -1\n", r"repeat_passes must be >= 0"),
        ("[detection]\nrepeat_move_share = 0.0\n", r"repeat_move_share positive"),
    ):
        (tmp_path / "bad.toml").write_text(table)
        with pytest.raises(InputError, match=match):
            load_job_config(tmp_path / "bad.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[analysis]\nslope_eror_mrad = 2.5\n")
    with pytest.raises(InputError, match=r"bad\.toml: .*slope_eror_mrad"):
        load_job_config(bad)
    bad.write_text("[analysys]\n")
    with pytest.raises(InputError, match=r"bad\.toml: unknown table or key 'analysys'"):
        load_job_config(bad)


def test_bad_images_among_good_ones_are_skipped_and_listed(flight, tmp_path, monkeypatch):
    # A corrupt file and a picture with no trough in a folder of good images: both are
    # skipped with their reasons in report.json, and the run goes on.
    import cv2

    truth = json.loads((flight / "truth.json").read_text())
    obs = truth_observations(truth, 0.05, np.random.default_rng(0))
    real = recon.detect_image.detect_image

    def partly_fake(image, name, camera, design, prior, config=None, clicked=None):
        if name in obs.image_names:
            index = obs.image_names.index(name)
            return recon.detect_image.ImageDetection(obs.subset(obs.image_index == index), None, "")
        return real(image, name, camera, design, prior)

    monkeypatch.setattr(recon.detect_image, "detect_image", partly_fake)
    folder = tmp_path / "images"
    shutil.copytree(flight / "images", folder)
    (folder / "IMG_0100.png").write_bytes(b"not an image at all")
    cv2.imwrite(str(folder / "IMG_0101.png"), np.full((480, 640), 120, np.uint8))
    _, camera, design, priors = _inputs(flight)
    priors = {**priors, "IMG_0101.png": priors["IMG_0000.png"]}
    out = tmp_path / "out"
    run_flight(list_images(folder), camera, design, priors, out, Parallel(progress=False))
    report = json.loads((out / "report.json").read_text())
    skipped = {s["image"]: s["reason"] for s in report["skipped_images"]}
    assert set(skipped) == {"IMG_0100.png", "IMG_0101.png"}
    assert "not an image OpenCV can decode" in skipped["IMG_0100.png"]
    assert skipped["IMG_0101.png"]
    assert report["summary"]["images"] == 6 and report["summary"]["images_used"] == 4


def test_demo_runs_end_to_end_on_a_small_scene(tmp_path):
    # The real detector on a rendered flight, through reconstruction and analysis.
    done = _cli("demo", "--scene", "small-fast", "--out", tmp_path, "--workers", 1)
    assert done.returncode == 0, done.stderr
    assert "canting RMSE vs truth" in done.stdout and "corner pixel error vs truth" in done.stdout
    assert "canting carried" in done.stdout and ": seen apart" in done.stdout
    summary = json.loads((tmp_path / "demo.json").read_text())
    assert summary["pixels"]["matched"] > 30
    assert summary["pixels"]["median_px"] < 0.5
    assert (tmp_path / "result" / "report.html").is_file()
    # The picture's blur as the scene renders it: its lens blur, the pixel's area (1/12
    # px^2) and the profiles' bilinear sampling (1/6 px^2 on average); gaps of 3 to 4 px
    # are seen apart, and no warning is given.
    config, _ = load_scene("small-fast")
    expected = np.sqrt(config.conditions.blur_px**2 + 1 / 12 + 1 / 6)
    sharp = json.loads((tmp_path / "result" / "report.json").read_text())["sharpness"]
    assert abs(sharp["blur_px"] - expected) < 0.1
    assert 2.5 < sharp["narrow_gap_px"] < 5.0 and sharp["warning"] == ""
    assert "facet gaps against the blur" in (tmp_path / "result" / "report.html").read_text()


def test_the_cache_key_covers_every_recon_module_the_detector_imports():
    # A detector module left out of the key would let a changed detector reuse old results.
    import subprocess
    import sys

    from recon.job import _DETECTOR_MODULES

    code = "import recon.detect_image, sys; print(' '.join(m for m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    imported = {m.split(".", 1)[1] for m in out.stdout.split() if m.startswith("recon.")}
    assert imported <= set(_DETECTOR_MODULES), sorted(imported - set(_DETECTOR_MODULES))
