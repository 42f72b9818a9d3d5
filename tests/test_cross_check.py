"""The prediction checked by the Hough lattice (recon.cross_check): ids agree, or the image goes."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from detect_fixtures import config_for, score, small_scene

import recon.cross_check as cross_check_module
from detect.preprocess import grey_from_bytes
from recon.column_check import column_pitch_m, shifted
from recon.cross_check import compare
from recon.detect_image import detect_image
from recon.no_prior import NoPriorPose
from recon.transforms import Rigid3
from scenes.scene import render_image


def _view(view: int):
    scene = small_scene(noise=0.02, shot_noise=0.02, blur_px=1.0)
    return scene, grey_from_bytes(render_image(scene, view), f"view {view}")


def _detect(scene, grey, view: int, cross_check: bool):
    config = replace(config_for(scene), cross_check=cross_check)
    prior = scene.prior_cam_from_world[view]
    return detect_image(grey, "v", scene.camera, scene.design, prior, config)


@pytest.mark.parametrize("view", [0, 1])
def test_the_lattice_confirms_the_predicted_ids(view):
    # The two views look from opposite sides: the lattice labels one of them half turned,
    # a difference its picture does not settle (no word); the other with the same ids.
    scene, grey = _view(view)
    checked = _detect(scene, grey, view, cross_check=True)
    plain = _detect(scene, grey, view, cross_check=False)
    assert not checked.skipped, checked.skipped
    assert ("the same ids" in checked.note) or ("half turned" in checked.note), checked.note
    assert score(scene, view, checked.observations)["wrong"] == 0
    np.testing.assert_array_equal(checked.observations.uv_px, plain.observations.uv_px)


@pytest.mark.parametrize("columns", [-1, 1])
@pytest.mark.parametrize("settled", [True, False])
def test_ids_the_lattice_reads_a_column_off(monkeypatch, columns, settled):
    # A lattice that labels the grid a column off and says its picture fixes that: one of
    # the two ways is wrong, and the image is dropped. Where it says its picture does not
    # settle the columns, that is no word on the ids, which stand.
    scene, grey = _view(0)
    off = shifted(scene.cam_from_world[0], columns, column_pitch_m(scene.design))
    found = NoPriorPose(off, "test lattice", labelled_within_image=not settled)
    monkeypatch.setattr(cross_check_module, "pose_without_prior", lambda *a, **k: found)
    result = _detect(scene, grey, 0, cross_check=True)
    if settled:
        assert result.skipped.startswith("ids differ"), result.skipped
        assert "by 1 column " in result.skipped and "columns" not in result.skipped
        assert len(result.observations) == 0
    else:
        assert not result.skipped, result.skipped
        assert "does not settle" in result.note and "by 1 column," in result.note
        assert score(scene, 0, result.observations)["wrong"] == 0


def test_clicked_ids_are_not_checked(monkeypatch):
    # Clicked ids are taken as given: the lattice is not searched for them.
    scene, grey = _view(0)
    measured = _detect(scene, grey, 0, cross_check=False).observations
    assert score(scene, 0, measured)["wrong"] == 0
    clicks = measured.subset(np.arange(len(measured)) < 6)  # six corners with their true ids

    def refuse(*args, **kwargs):
        raise AssertionError("the lattice was searched for a clicked image")

    monkeypatch.setattr(cross_check_module, "pose_without_prior", refuse)
    config = replace(config_for(scene), cross_check=True)
    result = detect_image(grey, "v", scene.camera, scene.design, None, config, clicks)
    assert not result.skipped, result.skipped
    assert len(result.observations) > len(clicks)


def test_a_lattice_pose_of_another_picture_says_nothing():
    scene, _ = _view(0)
    pose = scene.cam_from_world[0]
    corners = scene.design.corners_m().reshape(-1, 3)
    turned = Rigid3.from_rotvec(np.array([0.0, 0.0, 0.2]), np.zeros(3)) * pose
    far = compare(scene.camera, scene.design, pose, NoPriorPose(turned, "t"), 5.0, corners)
    assert far.verdict == "no check" and far.distance_px > 5.0
    same = compare(scene.camera, scene.design, pose, NoPriorPose(pose, "t"), 5.0, corners)
    assert same.verdict == "agree" and same.distance_px < 1e-6
    none = compare(scene.camera, scene.design, pose, NoPriorPose(None, "no grid"), 5.0, corners)
    assert none.verdict == "no check" and "no grid" in none.message


def test_only_the_lattices_tied_relabellings_go_unchecked():
    # A lattice whose picture ties only a shift by two columns (a module's length, say)
    # settles the others: a measured pose one column off contradicts it, two do not.
    scene, _ = _view(0)
    true = scene.cam_from_world[0]
    pitch = column_pitch_m(scene.design)
    corners = scene.design.corners_m().reshape(-1, 3)
    found = NoPriorPose(
        true, "t", labelled_within_image=True, tied_poses=(shifted(true, 2, pitch),)
    )
    one_off = compare(scene.camera, scene.design, shifted(true, 1, pitch), found, 5.0, corners)
    assert one_off.ids_differ, one_off.message
    two_off = compare(scene.camera, scene.design, shifted(true, 2, pitch), found, 5.0, corners)
    assert two_off.verdict == "unchecked", two_off.message
    same = compare(scene.camera, scene.design, true, found, 5.0, corners)
    assert same.verdict == "agree"
