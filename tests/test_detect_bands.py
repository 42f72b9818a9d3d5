"""Detection accuracy in two-sided bands on rendered small scenes, condition by condition.

Each band has a floor as well as a ceiling: a render that silently came out without its
blur or noise would give errors below the floor and fail. Bands were set from measured
values with about a factor of two of room either way.
"""

from __future__ import annotations

import logging

import numpy as np
import pytest
from detect_fixtures import config_for, score, small_scene

from recon.detect_image import detect_image
from scenes.scene import render_image

FLIGHT = {"views": 4, "altitude_m": [2.6, 2.9], "radius_m": 0.7}
SEED = 11


def _run(tmp_path, conditions: dict, views: tuple[int, ...]) -> list[dict]:
    """Give per view: errors of reported visible corners, wrong ids, counts, skip reason."""
    scene = small_scene(SEED, FLIGHT, **conditions)
    config = config_for(scene)
    out = []
    for i in views:
        path = tmp_path / scene.image_names[i]
        path.write_bytes(render_image(scene, i))
        result = detect_image(
            path, path.name, scene.camera, scene.design, scene.prior_cam_from_world[i], config
        )
        out.append({**score(scene, i, result.observations), "skipped": result.skipped})
    return out


def _pooled(views: list[dict]) -> np.ndarray:
    return np.concatenate([v["errs"] for v in views])


def test_any_rotation_ids_exact_and_subpixel(tmp_path):
    # An orbit turns the grid through every angle in the picture (yaw spread 180 deg).
    views = _run(tmp_path, {}, (0, 1, 2, 3))
    for v in views:
        assert not v["skipped"], v["skipped"]
        assert v["wrong"] == 0
        assert len(v["errs"]) >= 0.4 * v["visible"]
        assert v["errs"].max() < 0.3
    errs = _pooled(views)
    assert 0.01 < np.median(errs) < 0.12


@pytest.mark.parametrize(
    ("conditions", "low", "high"),
    [
        ({"blur_px": 1.5}, 0.005, 0.1),
        ({"motion_blur_px": 3.0, "motion_blur_deg": 30.0}, 0.008, 0.12),
        # Noise-free, the same views measure 0.0125 px (noisy 0.0158) with the corners
        # read from 250 px of their edges: the floor is above that.
        ({"noise": 0.03, "shot_noise": 0.03}, 0.014, 0.2),
    ],
    ids=["blur", "motion-blur", "noise"],
)
def test_accuracy_band(tmp_path, conditions, low, high):
    views = _run(tmp_path, conditions, (0, 1))
    for v in views:
        assert not v["skipped"], v["skipped"]
        assert v["wrong"] == 0
        assert len(v["errs"]) >= 0.5 * v["visible"]
    errs = _pooled(views)
    assert low < np.median(errs) < high
    assert np.percentile(errs, 95) < 4 * high
    # Calibration (held out: the confidence model was fitted on the bench presets): of
    # the corners it is sure of, hardly any are beyond 0.5 px.
    conf = np.concatenate([v["confidence"] for v in views])
    assert ((conf >= 0) & (conf <= 1)).all()
    sure = conf >= 0.9
    assert sure.sum() >= 0.5 * len(conf)
    assert np.mean(errs[sure] <= 0.5) >= 0.9


def test_shadow_and_occlusion_never_move_a_corner(tmp_path):
    # Physical shading: the receiver, its posts and their shadows hide corners.
    conditions = {
        "shading": "physical", "receiver": True, "supports": True, "shadows": True,
        "sun_elevation_deg": 40.0, "noise": 0.01, "shot_noise": 0.01, "vignetting": 0.2,
    }  # fmt: skip
    views = _run(tmp_path, conditions, (0, 1))
    assert sum(v["occluded"] for v in views) > 0  # the scene does hide corners
    for v in views:
        assert not v["skipped"], v["skipped"]
        assert v["wrong"] == 0
        assert len(v["errs"]) >= 0.6 * v["visible"]
        # A hidden corner is reported only where it really is (its edges were seen).
        assert all(e < 1.0 for e in v["hidden_errs"])
    errs = _pooled(views)
    assert 0.03 < np.median(errs) < 0.25
    assert errs.max() < 1.0


def test_no_trough_warns(tmp_path, caplog):
    # Through the job a user runs: the warning names the image.
    import cv2

    from recon.job import Parallel, detect_flight

    scene = small_scene(SEED, FLIGHT)
    image = np.random.default_rng(1).integers(90, 110, (1200, 1600), dtype=np.uint8)
    path = tmp_path / "empty.png"
    cv2.imwrite(str(path), image)
    priors = {"empty.png": scene.prior_cam_from_world[0]}
    with caplog.at_level(logging.WARNING, logger="recon.job"):
        (result,) = detect_flight(
            [path], scene.camera, scene.design, priors, None, Parallel(progress=False)
        )
    assert len(result.observations) == 0
    assert result.skipped
    assert any(
        "empty.png" in r.getMessage() and "skipped" in r.getMessage() for r in caplog.records
    )
