"""Scene files, the true facets and the truth written with a rendered flight."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import numpy as np
import pytest

from recon.camera import load_camera
from recon.checks import InputError
from recon.design import load_design
from recon.transforms import Rigid3
from scenes.config import ErrorsConfig, FacetError, load_scene, preset_names, scene_from_dict
from scenes.facets import make_true_facets
from scenes.scene import build_scene, corner_truth, is_wrong_id


def test_presets_exist_and_load():
    assert {"et150-orbit", "et150-lawnmower", "et150-hard", "small-fast"} <= set(preset_names())
    for name in preset_names():
        config, _ = load_scene(name)
        scene = build_scene(config)
        assert len(scene.cam_from_world) == config.flight.views
    orbit, _ = load_scene("et150-orbit")
    assert orbit.camera.width * orbit.camera.height >= 19.9e6 and orbit.flight.views == 16


def test_unknown_and_bad_keys_are_rejected():
    with pytest.raises(InputError, match=re.escape("s.toml: unknown key flight.altitude (known")):
        scene_from_dict({"name": "x", "design": "small", "flight": {"altitude": 3}}, "s.toml")
    with pytest.raises(InputError, match=re.escape("s.toml: flight.views must be a whole number")):
        scene_from_dict({"name": "x", "design": "small", "flight": {"views": 2.5}}, "s.toml")
    with pytest.raises(InputError, match=re.escape("flight.pattern must be one of")):
        scene_from_dict({"name": "x", "design": "small", "flight": {"pattern": "spiral"}}, "s.toml")
    with pytest.raises(InputError, match=re.escape("errors.canting_sigma_mrad must have 3 values")):
        scene_from_dict(
            {"name": "x", "design": "small", "errors": {"canting_sigma_mrad": [1, 2]}}, "s.toml"
        )


def test_listed_errors_are_applied_about_the_facet_centre():
    design = load_design("small")
    errors = ErrorsConfig(
        facet=(FacetError(1, 2, canting_mrad=(0.0, 2.0, 0.0), offset_mm=(0.0, 0.0, 3.0)),)
    )
    facets = make_true_facets(design, errors, np.random.default_rng(0))
    i = 1 * design.n_cols + 2
    assert np.allclose(facets.canting_mrad[i], [0, 2, 0]) and np.allclose(
        facets.offset_mm[i], [0, 0, 3]
    )
    centre = design.facet_centres_m()[1, 2]
    moved = facets.trough_from_design(i).apply(centre)
    assert np.allclose(moved - centre, [0, 0, 0.003], atol=1e-15)
    rotvec = Rigid3(facets.rotation[i], facets.translation[i]).rotvec()
    assert np.allclose(rotvec, [0, 2e-3, 0], atol=1e-15)
    # DESIGN.md: positive canting about y lowers the facet's +x edge
    corners = facets.corners_m()[i]
    design_corners = design.corners_m()[1, 2]
    dz = corners[:, 2] - design_corners[:, 2]
    assert dz[1] < 0.003 and dz[0] > 0.003  # corner 1 is at x_max, corner 0 at x_min
    others = np.delete(np.arange(len(facets)), i)
    assert np.allclose(facets.corners_m()[others], design.corners_m().reshape(-1, 4, 3)[others])


def test_random_errors_have_the_configured_spread():
    design = load_design("et150").repeated(12, 12.27)  # 336 facets
    errors = ErrorsConfig(canting_sigma_mrad=(1.0, 2.0, 0.5), offset_sigma_mm=(1.0, 1.0, 3.0))
    facets = make_true_facets(design, errors, np.random.default_rng(7))
    std = facets.canting_mrad.std(axis=0)
    assert np.all(np.abs(std / [1.0, 2.0, 0.5] - 1) < 0.12)
    assert np.all(np.abs(facets.offset_mm.std(axis=0) / [1.0, 1.0, 3.0] - 1) < 0.12)


def test_truth_pixels_are_projections_of_true_corners():
    config, folder = load_scene("small-fast")
    scene = build_scene(config, folder)
    corners = scene.facets.corners_m().reshape(-1, 3)
    for i, pose in enumerate(scene.cam_from_world):
        truth = corner_truth(scene, i)
        uv = scene.camera.project_world(corners, pose)
        for j, c in enumerate(truth):
            if c["u"] is not None:
                assert abs(c["u"] - uv[j, 0]) < 1e-9 and abs(c["v"] - uv[j, 1]) < 1e-9
        visible = sum(c["visible"] for c in truth)
        occluded = sum(c["occluder"] is not None for c in truth if c["in_view"])
        assert visible >= 12
        assert occluded >= 1, "the receiver and its supports should hide some corners"


def test_prior_is_as_noisy_as_configured():
    config, folder = load_scene("et150-orbit")
    scene = build_scene(config, folder)
    errors = [
        np.linalg.norm(p.centre() - t.centre())
        for p, t in zip(scene.prior_cam_from_world, scene.cam_from_world, strict=True)
    ]
    # 3D error of sigma 2 m per axis: mean about 3.2 m
    assert 1.5 < np.mean(errors) < 5.0


def test_render_command_writes_a_flight(tmp_path):
    out = tmp_path / "flight"
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "recon.cli",
            "--quiet",
            "render",
            "small-fast",
            "--out",
            str(out),
            "--workers",
            "1",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    images = sorted((out / "images").iterdir())
    assert len(images) == 4
    truth = json.loads((out / "truth.json").read_text())
    assert [c["image"] for c in truth["cameras"]] == [p.name for p in images]
    assert len(truth["facets"]) == 6 and len(truth["images"][0]["corners"]) == 24
    camera = load_camera(out / "camera.json")
    assert (camera.width, camera.height) == (640, 480)
    poses = (out / "poses.csv").read_text().splitlines()
    assert poses[0] == "image,qw,qx,qy,qz,tx,ty,tz" and len(poses) == 5
    assert load_design(out / "trough.toml").n_facets == 6


def test_render_command_bad_scene_is_one_line(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('design = "small"\n[flight]\nviews = 0\n')
    done = subprocess.run(
        [sys.executable, "-m", "recon.cli", "render", str(bad), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2
    assert done.stderr.strip().count("\n") == 0
    assert str(bad) in done.stderr and "flight.views must be at least 1" in done.stderr


def test_cloud_cover_is_the_configured_share():
    from scenes.tracer import cloud_cover

    config = scene_from_dict({"name": "c", "design": "small", "conditions": {"clouds": 0.3}})
    world = build_scene(config).world
    rng = np.random.default_rng(0)
    xy = rng.uniform(-20, 20, size=(200_000, 2))  # a wide patch of the cloud layer
    direction = np.stack([xy[:, 0], xy[:, 1], np.ones(len(xy))], axis=1)
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    covered = np.mean(cloud_cover(world, direction) > 0)
    assert 0.22 < covered < 0.38
    clear = scene_from_dict({"name": "c", "design": "small"})
    assert build_scene(clear).world.clouds == 0.0


def test_resumed_render_keeps_written_images(tmp_path):
    from scenes.scene import write_scene

    config, folder = load_scene("small-fast")
    write_scene(config, folder, tmp_path)
    first = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "images").iterdir()}
    (tmp_path / "images" / "IMG_0002.png").unlink()
    write_scene(config, folder, tmp_path, resume=True)
    again = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "images").iterdir()}
    assert set(again) == set(first)
    assert [n for n in again if again[n] != first[n]] == ["IMG_0002.png"]


def test_a_wrong_id_is_out_of_view_or_beyond_three_pixels():
    uv = np.array([100.0, 200.0])
    assert is_wrong_id(uv, None, None)
    assert not is_wrong_id(uv, 102.9, 200.0)
    assert is_wrong_id(uv, 100.0, 203.1)
    assert is_wrong_id(np.array([np.nan, 200.0]), 100.0, 200.0)


def test_a_render_stamp_changes_with_what_changes_the_pictures():
    # A cache of rendered views is reused only while its stamp stands: the same scene
    # gives the same stamp; another seed, other conditions or another design do not.
    from dataclasses import replace

    from scenes.scene import render_stamp

    config, folder = load_scene("small-fast")
    scene = build_scene(config, folder)
    stamp = render_stamp(scene)
    assert render_stamp(build_scene(config, folder)) == stamp
    assert render_stamp(build_scene(replace(config, seed=config.seed + 1), folder)) != stamp
    noisier = replace(config, conditions=replace(config.conditions, noise=0.02))
    assert render_stamp(build_scene(noisier, folder)) != stamp
    # The config names the design; the design's own numbers count too.
    other = replace(scene, design=replace(scene.design, focal_length_m=1.0))
    assert render_stamp(other) != stamp
    assert json.loads(stamp)["libraries"]["opencv"]
