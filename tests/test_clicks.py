"""Hand-clicked corners as the pose seed: PnP from four clicks, ids as given, bad files named."""

from __future__ import annotations

import numpy as np
import pytest
from detect_fixtures import SMALL_SCENE, config_for, small_scene

from detect.observations import Observations, read_observations_csv
from detect.preprocess import grey_from_bytes
from recon.checks import InputError
from recon.cli import main
from recon.clicks import pose_from_clicks, read_clicks_csv
from recon.detect_image import detect_image
from scenes.config import scene_from_dict
from scenes.scene import build_scene, corner_truth, render_image, write_scene


def _outer_clicks(scene, index: int, noise_px: float, seed: int = 0) -> Observations:
    """Give the module's four outer corners where the true pose puts them, plus noise."""
    design = scene.design
    rows, cols = design.n_rows - 1, design.n_cols - 1
    ids = np.array([(0, 0, 0), (rows, 0, 1), (rows, cols, 2), (0, cols, 3)])
    truth = {(d["row"], d["col"], d["corner"]): d for d in corner_truth(scene, index)}
    uv = np.array([[truth[tuple(i)]["u"], truth[tuple(i)]["v"]] for i in ids], float)
    uv += np.random.default_rng(seed).normal(0.0, noise_px, uv.shape)
    name = scene.image_names[index]
    return Observations(
        (name,), np.zeros(4, np.int64), ids[:, 0], ids[:, 1], ids[:, 2], uv, np.ones(4),
        np.full(4, "manual"),
    )  # fmt: skip


def _pixel_error(scene, index: int, pose) -> np.ndarray:
    points = scene.design.corners_m().reshape(-1, 3)
    true = scene.camera.project_world(points, scene.cam_from_world[index])
    return np.linalg.norm(scene.camera.project_world(points, pose) - true, axis=1)


def test_four_exact_clicks_give_the_exact_pose():
    # No facet errors: the clicked corners are the design's, and the pose is exact.
    scene = build_scene(scene_from_dict({**SMALL_SCENE, "errors": {}}))
    seed = pose_from_clicks(scene.camera, scene.design, _outer_clicks(scene, 0, 0.0))
    assert seed.pose is not None, seed.message
    assert np.max(_pixel_error(scene, 0, seed.pose)) < 1e-6
    assert seed.rms_px < 1e-6


def test_four_clicks_on_canted_facets_give_a_close_pose():
    scene = small_scene()
    # The true corners are the injected-error facets', not the design's: a few mm off.
    seed = pose_from_clicks(scene.camera, scene.design, _outer_clicks(scene, 0, 0.0))
    assert seed.pose is not None, seed.message
    err = _pixel_error(scene, 0, seed.pose)
    assert 0.01 < np.median(err) < 1.5


def test_noisy_clicks_give_a_pose_good_enough_to_predict():
    scene = small_scene()
    errs = []
    for seed_ in range(5):
        seed = pose_from_clicks(scene.camera, scene.design, _outer_clicks(scene, 0, 2.0, seed_))
        assert seed.pose is not None, seed.message
        errs.append(np.median(_pixel_error(scene, 0, seed.pose)))
    # 2 px clicks: the pose is off by pixels, within the first measuring window (30 px),
    # and not exact.
    assert 0.2 < np.median(errs) < 10.0


def test_clicks_alone_seed_detection_with_the_given_ids(tmp_path):
    scene = small_scene(noise=0.01, shot_noise=0.01)
    grey = grey_from_bytes(render_image(scene, 0), "view 0")
    clicks = _outer_clicks(scene, 0, 1.0)
    result = detect_image(
        grey, scene.image_names[0], scene.camera, scene.design, None, config_for(scene), clicks
    )
    assert not result.skipped, result.skipped
    obs = result.observations
    truth = {(d["row"], d["col"], d["corner"]): d for d in corner_truth(scene, 0)}
    err = np.array(
        [
            np.hypot(obs.uv_px[i, 0] - truth[key]["u"], obs.uv_px[i, 1] - truth[key]["v"])
            for i, key in enumerate(zip(obs.row, obs.col, obs.corner, strict=True))
        ]
    )
    manual = obs.method == "manual"
    assert manual.sum() == 4
    np.testing.assert_array_equal(obs.uv_px[manual], clicks.uv_px)  # used as given
    assert np.all(obs.confidence[manual] == 1.0)
    assert np.all(err[~manual] < 1.0)  # every measured id right
    visible = sum(d["visible"] for d in truth.values())
    assert (~manual).sum() >= 0.8 * visible - 4
    # Each observation's gap over blur stays with it: none for a click, one for every
    # measured corner beside a gap (the scene's outer corners have none).
    ratio = result.gap_to_blur
    assert len(ratio) == len(obs) and np.isnan(ratio[manual]).all()
    assert np.isfinite(ratio[~manual]).sum() >= 0.5 * (~manual).sum()


def test_clicks_with_a_wrong_id_are_refused():
    scene = small_scene()
    clicks = _outer_clicks(scene, 0, 0.0)
    swapped = Observations(
        clicks.image_names, clicks.image_index, clicks.row, clicks.col,
        clicks.corner[[1, 0, 2, 3]], clicks.uv_px, clicks.confidence, clicks.method,
    )  # fmt: skip
    seed = pose_from_clicks(scene.camera, scene.design, swapped)
    assert seed.pose is None
    assert "disagree" in seed.message or "in front of the camera" in seed.message


def test_clicks_file_naming_a_facet_not_in_the_design(tmp_path):
    scene = small_scene()
    path = tmp_path / "clicks.csv"
    path.write_text("image,row,col,corner,u,v\nIMG_0000.png,0,0,0,10,20\nIMG_0000.png,7,0,1,5,5\n")
    with pytest.raises(InputError, match=r"clicks\.csv: line 3: facet \(7, 0\)"):
        read_clicks_csv(path, scene.design)
    path.write_text("image,row,col,corner,u\n")
    with pytest.raises(InputError, match=r"clicks\.csv: missing columns \['v'\]"):
        read_clicks_csv(path, scene.design)


def test_detect_cli_with_clicks_and_no_poses(tmp_path, capsys):
    data = {**SMALL_SCENE, "flight": {**SMALL_SCENE["flight"], "views": 1}}
    scene = build_scene(scene_from_dict(data))
    write_scene(scene_from_dict(data), None, tmp_path / "scene")
    root = tmp_path / "scene"
    clicks = _outer_clicks(scene, 0, 0.5)
    lines = ["image,row,col,corner,u,v"] + [
        f"{scene.image_names[0]},{r},{c},{k},{u:.3f},{v:.3f}"
        for r, c, k, (u, v) in zip(clicks.row, clicks.col, clicks.corner, clicks.uv_px, strict=True)
    ]
    (tmp_path / "clicks.csv").write_text("\n".join(lines) + "\n")
    out = tmp_path / "out"
    args = ["detect", str(root / "images"), "--trough", str(root / "trough.toml")]
    args += ["--camera", str(root / "camera.json"), "--clicks", str(tmp_path / "clicks.csv")]
    assert main([*args, "--out", str(out)]) == 0
    obs = read_observations_csv(out / "observations.csv")
    assert (obs.method == "manual").sum() == 4
    assert (obs.method == "predicted").sum() >= 15  # of 24 corners
    truth = {(d["row"], d["col"], d["corner"]): d for d in corner_truth(scene, 0)}
    for i in range(len(obs)):
        d = truth[(obs.row[i], obs.col[i], obs.corner[i])]
        assert np.hypot(obs.uv_px[i, 0] - d["u"], obs.uv_px[i, 1] - d["v"]) < 2.0
    # A clicks file naming an image that is not in the folder: one line, exit 2.
    (tmp_path / "clicks.csv").write_text("image,row,col,corner,u,v\nnope.png,0,0,0,1,1\n")
    assert main([*args, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "clicks.csv" in err and "nope.png" in err
