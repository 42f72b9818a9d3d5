"""The row test (recon.row_check): a grid relabelled by whole rows across the aperture."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from detect_fixtures import config_for, small_scene

from detect.preprocess import grey_from_bytes, noise_sigma
from recon.column_check import ColumnConfig, LabellingSupport
from recon.design import CORNER_EDGE_INDEX, load_design
from recon.detect_image import detect_image
from recon.predict import PredictConfig, predict
from recon.robust_pnp import pose_without_start
from recon.row_check import extended_rows, row_verdict
from recon.transforms import Rigid3
from scenes.scene import render_image


def test_extended_rows_continue_the_parabola_beyond_each_rim():
    design = load_design("et150")
    wider = extended_rows(design, 2)
    assert wider.n_rows == design.n_rows + 4 and wider.n_cols == design.n_cols
    # The design's rows are rows 2.. of the wider one, corners and all.
    np.testing.assert_array_equal(wider.corners_m()[2:-2], design.corners_m())
    x = wider.x_edges_m
    # Each added row is as wide as the rim row beside it, and they abut.
    np.testing.assert_allclose(x[:2, 1] - x[:2, 0], x[2, 1] - x[2, 0])
    np.testing.assert_allclose(x[-2:, 1] - x[-2:, 0], x[-3, 1] - x[-3, 0])
    np.testing.assert_allclose(x[:2, 1], x[1:3, 0])
    np.testing.assert_allclose(x[-2:, 0], x[-3:-1, 1])
    # On the parabola continued.
    c = wider.corners_m()
    np.testing.assert_allclose(c[..., 2], c[..., 0] ** 2 / (4 * design.focal_length_m))
    # The rim corners of the rows beyond are the rim's: what _shown_beyond_rims leaves
    # out of their edges assumes corner k's x is x_edges[:, CORNER_EDGE_INDEX[k][0]].
    for k, (ix, _) in enumerate(CORNER_EDGE_INDEX):
        np.testing.assert_array_equal(c[:, 0, k, 0], x[:, ix])


@pytest.fixture(scope="module")
def small_view():
    scene = small_scene(noise=0.01, shot_noise=0.01)
    grey = grey_from_bytes(render_image(scene, 0), "view 0")
    return scene, grey


def _row_off(scene, rows: int) -> Rigid3:
    """Give the pose that draws design row r where the truth shows row r + ``rows``."""
    truth = scene.cam_from_world[0]
    corners = scene.design.corners_m()
    n = scene.design.n_rows
    source = corners[max(rows, 0) : n + min(rows, 0)].reshape(-1, 3)  # rows seen
    target = corners[max(-rows, 0) : n - max(rows, 0)].reshape(-1, 3)  # as labelled
    uv = scene.camera.project_world(source, truth)
    pose, _ = pose_without_start(scene.camera, target, uv)
    return pose


def _detect_with_prior(small_view, folder):
    """Give the detection of the small view, written to ``folder``, from its prior."""
    scene, _ = small_view
    path = folder / scene.image_names[0]
    path.write_bytes(render_image(scene, 0))
    return detect_image(
        path, path.name, scene.camera, scene.design, scene.prior_cam_from_world[0],
        config_for(scene),
    )  # fmt: skip


def _verdict(small_view, pose, prior_sigma_m=5.0):
    scene, grey = small_view
    return row_verdict(
        grey.full, scene.camera, scene.design, pose, scene.cam_from_world[0], prior_sigma_m,
        noise_sigma(grey.full), corner_config=config_for(scene).corners,
    )  # fmt: skip


def test_the_true_rows_are_kept(small_view):
    verdict = _verdict(small_view, small_view[0].cam_from_world[0])
    assert verdict.shift == 0 and not verdict.ambiguous, verdict.message
    assert set(verdict.scores) == {-1, 0, 1}
    assert all(verdict.scores[0] > v + 20 for k, v in verdict.scores.items() if k)


@pytest.mark.parametrize("rows", [-1, 1])
def test_a_grid_a_row_across_is_found_and_refused(small_view, rows):
    scene, _ = small_view
    truth = scene.cam_from_world[0]
    off = _row_off(scene, rows)
    # The pose a row off is far from the truth: metres, not a column's move.
    assert np.linalg.norm(off.centre() - truth.centre()) > 0.3
    verdict = _verdict(small_view, off)
    assert verdict.shift == rows and not verdict.ambiguous, verdict.message
    assert verdict.message.startswith(f"row labelling disputed: the grid {rows:+d} row across")
    assert verdict.message.endswith("a grid a row across is not taken")
    # What it found is the truth's grid.
    corners = scene.design.corners_m().reshape(-1, 3)
    moved_px = np.linalg.norm(
        scene.camera.project_world(corners, verdict.pose)
        - scene.camera.project_world(corners, truth),
        axis=1,
    )
    assert moved_px.max() < 0.5


def test_a_row_labelling_far_from_the_prior_is_not_scored(small_view):
    # The labellings a row off put the camera 1.08 m from the truth, which is the prior:
    # 21 sigmas of 0.05 m.
    verdict = _verdict(small_view, small_view[0].cam_from_world[0], prior_sigma_m=0.05)
    assert verdict.shift == 0 and not verdict.ambiguous
    assert set(verdict.scores) == {0}


def _tied_rows(monkeypatch):
    """Make every labelling a row off score as the one tested."""
    import recon.row_check as row_module

    real = row_module.measured_support
    tested = []

    def remembered(*args):
        support, measured = real(*args)
        tested.append(support)
        return support, measured

    def as_tested(*args):
        s = tested[-1]
        return LabellingSupport(s.explained, s.predicted, s.shown, s.edges, None, s.pose)

    monkeypatch.setattr(row_module, "measured_support", remembered)
    monkeypatch.setattr(row_module, "labelling_support", as_tested)


def test_a_row_labelling_the_image_cannot_tell_apart_drops_the_image(
    small_view, tmp_path, monkeypatch
):
    _tied_rows(monkeypatch)
    verdict = _verdict(small_view, small_view[0].cam_from_world[0])
    assert verdict.ambiguous
    # Every labelling scores alike: the nearest (the one measured) is best, the others tied.
    assert verdict.shift == 0
    assert verdict.message.startswith("row labelling ambiguous: the grid -1 row across ")
    assert " and the grid +1 row across " in verdict.message
    assert " against the grid measured " in verdict.message
    # Detection skips such an image, and says why (the labelling tested measured here).
    import recon.detect_image as detect_module

    real = detect_module.row_verdict
    monkeypatch.setattr(detect_module, "row_verdict", lambda *args: real(*args[:-1], measured=None))
    result = _detect_with_prior(small_view, tmp_path)
    assert result.skipped.startswith("row labelling ambiguous"), result.skipped
    assert len(result.observations) == 0


def test_detection_from_a_start_a_row_across_is_skipped(small_view, tmp_path, monkeypatch):
    # The coarse pose a row across: detection measures the grid there, and the row test
    # finds the true one better supported. A row across is not taken (in a survey view
    # seen nearly edge on, the grid taken so was the wrong one): the image is skipped
    # (without the row test: 12 corners reported, every id wrong).
    import recon.detect_image as detect_module
    from recon.coarse_pose import CoarsePose

    scene, _ = small_view
    off = _row_off(scene, 1)
    monkeypatch.setattr(detect_module, "coarse_pose", lambda *args: CoarsePose(off, 0.0))
    result = _detect_with_prior(small_view, tmp_path)
    assert result.skipped.startswith("row labelling disputed: the grid +1 row across")
    assert len(result.observations) == 0


def test_the_rows_beyond_the_rims_count_their_edges_but_the_rims_own(small_view, monkeypatch):
    # What the image shows beyond the rims is what a labelling a row off leaves
    # unlabelled: every edge of the rows beyond, except the rim's own line (the edge along
    # y of their corners on the rim), which the image shows under any labelling. Every
    # edge measured is made fully shown, so the count is of the edges counted.
    import recon.row_check as row_module

    scene, grey = small_view
    pose = scene.cam_from_world[0]
    asked = []

    def every_edge_shown(image, query, *args):
        asked.append(query)
        return SimpleNamespace(edge_support=np.ones((len(query.uv_px), 2)))

    monkeypatch.setattr(row_module, "refine_corners", every_edge_shown)
    shown = row_module._shown_beyond_rims(
        grey.full, scene.camera, scene.design, pose, 1.0, ColumnConfig(), PredictConfig(),
        config_for(scene).corners,
    )  # fmt: skip
    wider = extended_rows(scene.design, 1)
    pred = predict(scene.camera, wider, pose, PredictConfig())
    row = pred.ids[:, 0]
    beyond = (row == 0) | (row == wider.n_rows - 1)
    ix = np.asarray(CORNER_EDGE_INDEX)[pred.ids[:, 2], 0]
    on_rim = beyond & (((row == 0) & (ix == 1)) | ((row == wider.n_rows - 1) & (ix == 0)))
    (query,) = asked
    np.testing.assert_array_equal(query.uv_px, pred.query.uv_px[beyond])
    assert 0 < on_rim.sum() <= beyond.sum()  # this view predicts only their rim corners
    assert shown == 2 * beyond.sum() - on_rim.sum()
