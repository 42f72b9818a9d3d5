"""Detection against rendered truth: ids exact, accuracy in bands, failures named."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from detect_fixtures import SMALL_SCENE, config_for, score, small_scene
from scipy.spatial.transform import Rotation

from detect.preprocess import ImageReadError, grey_from_bytes, noise_sigma, read_grey
from recon.cli import main
from recon.column_check import (
    column_pitch_m,
    column_verdict,
    module_period,
    moved_along_y,
    shifted,
)
from recon.detect_image import detect_image
from recon.measure_pass import measure_pass
from recon.transforms import Rigid3
from scenes.config import scene_from_dict
from scenes.scene import build_scene, corner_truth, render_image, write_scene


def _errors(scene, index: int, tmp_path) -> tuple[np.ndarray, int, int, str]:
    path = tmp_path / scene.image_names[index]
    path.write_bytes(render_image(scene, index))
    prior = scene.prior_cam_from_world[index]
    result = detect_image(path, path.name, scene.camera, scene.design, prior, config_for(scene))
    found = score(scene, index, result.observations)
    return found["errs"], found["wrong"], found["visible"], result.skipped


def _detect_view(scene, index: int, tmp_path, config):
    """Give the detection of view ``index`` rendered into ``tmp_path`` (once), from its
    prior, with ``config``."""
    path = tmp_path / scene.image_names[index]
    if not path.exists():
        path.write_bytes(render_image(scene, index))
    prior = scene.prior_cam_from_world[index]
    return detect_image(path, path.name, scene.camera, scene.design, prior, config)


def _assert_flat_view_exact(scene, tmp_path) -> None:
    """Assert view 0 of the flat ``scene`` detected with exact ids, to sub-pixel."""
    errs, wrong, visible, skipped = _errors(scene, 0, tmp_path)
    assert not skipped
    assert wrong == 0
    assert len(errs) >= 0.8 * visible
    assert np.median(errs) < 0.3


def test_flat_scene_ids_exact_and_subpixel(tmp_path):
    _assert_flat_view_exact(small_scene(), tmp_path)


def test_noisy_scene_error_has_floor_and_ceiling(tmp_path):
    scene = small_scene(noise=0.03, shot_noise=0.03, blur_px=1.0)
    errs, wrong, _, skipped = _errors(scene, 1, tmp_path)
    assert not skipped
    assert wrong == 0
    assert 0.02 < np.median(errs) < 0.6


@pytest.mark.parametrize("columns", [-1, 1, 2])
def test_column_check_undoes_a_whole_column_shift(tmp_path, columns):
    # The grid repeats along the trough: a pose off by whole column pitches draws the grid
    # on the same image lines, and only the module's ends tell the labellings apart.
    scene = small_scene(noise=0.01, shot_noise=0.01)
    grey = grey_from_bytes(render_image(scene, 0), "view 0")
    pitch = column_pitch_m(scene.design)
    pose = shifted(scene.cam_from_world[0], columns, pitch)
    verdict = column_verdict(
        grey.full, scene.camera, scene.design, pose, pose, 5.0, noise_sigma(grey.full),
        corner_config=config_for(scene).corners,
    )  # fmt: skip
    assert verdict.shift == -columns, verdict.message
    assert not verdict.ambiguous, verdict.message
    # The true labelling's edges are all shown; the others' are not by a column's worth.
    true_score = verdict.scores[-columns]
    assert all(true_score > v for k, v in verdict.scores.items() if k != -columns)


def test_the_long_stretch_is_read_once_for_the_labelling_kept(tmp_path, monkeypatch):
    # A coarse pose a column off: the column test moves the grid, and only the labelling
    # it keeps is read with the long stretch (the test's own pose comes without it).
    import recon.detect_image as detect_module
    import recon.measure_pass as measure_pass_module
    from recon.coarse_pose import CoarsePose

    scene = small_scene()
    truth = scene.cam_from_world[0]
    off = shifted(truth, 1, column_pitch_m(scene.design))
    monkeypatch.setattr(detect_module, "coarse_pose", lambda *args: CoarsePose(off, 0.0))
    real = measure_pass_module._long_stretch
    starts = []

    def counted(image, camera, design, pose, *args):
        starts.append(pose)
        return real(image, camera, design, pose, *args)

    monkeypatch.setattr(measure_pass_module, "_long_stretch", counted)
    path = tmp_path / scene.image_names[0]
    path.write_bytes(render_image(scene, 0))
    result = detect_image(path, path.name, scene.camera, scene.design, truth, config_for(scene))
    assert not result.skipped, result.skipped
    assert score(scene, 0, result.observations)["wrong"] == 0
    assert len(starts) == 1
    # ... from the moved labelling: its start draws the grid where the truth does.
    assert np.linalg.norm(starts[0].centre() - truth.centre()) < 0.1


def _collector_view(folder: Path, gap_m: float):
    """Give a collector of five small modules ``gap_m`` apart, its view 0 (grey) and the
    layout's repeat: the view shows columns 5 to 9, neither end of the collector."""
    design = folder / "collector.toml"
    design.write_text(
        (Path(__file__).parent.parent / "recon" / "designs" / "small.toml").read_text()
        + f"\n[module]\nlength = 1.84\ngap = {gap_m}\ncount = 5\n"
    )
    data = {
        **SMALL_SCENE,
        "design": str(design),
        "flight": {**SMALL_SCENE["flight"], "radius_m": 0.3},
    }
    scene = build_scene(scene_from_dict(data))
    grey = grey_from_bytes(render_image(scene, 0), "view 0")
    return scene, grey, module_period(scene.design)


@pytest.fixture(scope="module")
def collector_view(tmp_path_factory):
    """Five small modules 0.3 m apart (module_period 3 columns)."""
    return _collector_view(tmp_path_factory.mktemp("collector"), 0.3)


@pytest.fixture(scope="module")
def even_collector_view(tmp_path_factory):
    """Five small modules 0.02 m apart, the facets' own gap: 15 evenly spaced columns, a
    layout that repeats by every column (module_period 1)."""
    return _collector_view(tmp_path_factory.mktemp("even_collector"), 0.02)


def _module_verdict(collector_view, pose, prior_sigma_m):
    scene, grey, _ = collector_view
    return column_verdict(
        grey.full, scene.camera, scene.design, pose, scene.cam_from_world[0], prior_sigma_m,
        noise_sigma(grey.full), corner_config=config_for(scene).corners,
    )  # fmt: skip


def test_module_period_is_the_columns_of_a_module(collector_view):
    scene, _, (period, period_m) = collector_view
    assert scene.design.n_cols == 15
    assert period == 3
    assert period_m == pytest.approx(2.14)  # 1.84 m of facets and a 0.3 m gap
    assert module_period(small_scene().design) == (1, pytest.approx(0.62))
    # A surveyed collector's module gaps may differ by millimetres: still a module.
    y = scene.design.y_edges_m.copy()
    y[6:] += 0.003  # the second module gap 3 mm wider
    assert module_period(replace(scene.design, y_edges_m=y))[0] == period


def test_column_check_undoes_a_whole_module_shift(collector_view):
    # The grid a module off shows every edge the true one does (module gaps included),
    # three columns away from the fitted offset: only the prior (0.5 m) can tell.
    scene, _, (period, period_m) = collector_view
    verdict = _module_verdict(collector_view, moved_along_y(scene.cam_from_world[0], period_m), 0.5)
    assert not verdict.ambiguous, verdict.message
    assert verdict.shift == -period
    assert verdict.offset_m == pytest.approx(-period_m)
    # The image cannot tell them apart (scores within the smallest margin). Labellings
    # are named by their move in pitches: a module is 3.452 (three columns and a gap).
    module = round(period_m / column_pitch_m(scene.design), 3)
    assert module == 3.452
    assert abs(verdict.scores[-module] - verdict.scores[0]) < 3.0


def test_a_module_shift_the_prior_cannot_rule_out_drops_the_image(collector_view):
    scene, _, (_, period_m) = collector_view
    module = round(period_m / column_pitch_m(scene.design), 3)
    sharp = _module_verdict(collector_view, scene.cam_from_world[0], 0.5)
    assert not sharp.ambiguous and sharp.shift == 0
    # The image cannot tell the grid a module off (scored: within the column search's
    # three columns) from the true one; the prior (2.14 m is 4.3 sigmas off) can.
    assert abs(sharp.scores[-module] - sharp.scores[0]) < 3.0
    loose = _module_verdict(collector_view, scene.cam_from_world[0], 2.0)
    assert loose.ambiguous
    assert f"offsets [{-module}, {module}]" in loose.message
    assert len(loose.tied_offsets_m) == 3 and loose.tied_offsets_m[0] == 0.0


def test_the_column_search_does_not_stop_at_the_first_fall(monkeypatch):
    # Support need not fall off steadily about the best offset (et150-lawnmower's view 13,
    # fitted five columns off across a module gap: 56 as fitted, 54 and 48 one column
    # either way, 101 two columns off). Scores made up by offset, standing in for the
    # image's evidence.
    import recon.column_check as column_module
    from recon.column_check import LabellingSupport
    from recon.design import load_design

    design = load_design("et150")
    pitch = column_pitch_m(design)
    pose = Rigid3(np.eye(3), np.array([0.0, 0.0, 10.0]))
    made_up = {-3: 40.0, -2: 101.0, -1: 54.0, 0: 56.0, 1: 48.0, 2: 30.0, 3: 6.0}

    def fake_count(image, camera, design, moved, *args):
        k = round((pose.centre()[1] - moved.centre()[1]) / pitch)  # moved by k columns
        score = made_up.get(k, -100.0)
        return LabellingSupport(60, 100, (score + 200.0) / 2.0, 200)  # score = 2 shown - edges

    monkeypatch.setattr(column_module, "measured_support", lambda *a: (fake_count(*a), None))
    verdict = column_verdict(None, None, design, pose, pose, 5.0, 1.0)
    assert verdict.shift == -2 and not verdict.ambiguous, verdict.message
    assert set(made_up) <= set(verdict.scores)


@pytest.mark.parametrize(("found_share", "more_starts"), [(0.5, True), (0.0, False)])
def test_a_start_that_finds_few_of_its_corners_tries_the_next_column(
    tmp_path, monkeypatch, found_share, more_starts
):
    # The first start's last pass is made to find only a third of its corners (a pose
    # fitted to few corners, too poor for the column test to move from): the next
    # column's start is tried as well, and the ids come out right.
    import recon.detect_image as detect_module

    scene = small_scene(noise=0.01, shot_noise=0.01)
    path = tmp_path / scene.image_names[0]
    path.write_bytes(render_image(scene, 0))
    calls = {"start": 0, "last": 0}
    real_start, real_last = detect_module._start, detect_module._last_pass

    def counted_start(*args, **kwargs):
        calls["start"] += 1
        return real_start(*args, **kwargs)

    def poor_first(*args, **kwargs):
        calls["last"] += 1
        out = real_last(*args, **kwargs)
        if calls["last"] == 1 and not isinstance(out, str):
            pose, pred, meas = out
            found = meas.found & (np.arange(len(meas.found)) % 3 == 0)
            out = (pose, pred, replace(meas, found=found))
        return out

    monkeypatch.setattr(detect_module, "_start", counted_start)
    monkeypatch.setattr(detect_module, "_last_pass", poor_first)
    config = replace(config_for(scene), start_found_share=found_share)
    result = detect_image(
        path, path.name, scene.camera, scene.design, scene.prior_cam_from_world[0], config
    )
    assert (calls["start"] > 1) == more_starts
    found = score(scene, 0, result.observations)
    assert not result.skipped and found["wrong"] == 0
    assert len(found["errs"]) >= 0.8 * found["visible"]


def _start_pose_error_px(scene, grey, start: Rigid3, repeat_passes: int, monkeypatch, **settings):
    """Give the median distance (px) at which the pose after the passes before the last,
    from ``start`` (``settings`` over the detector's), draws the design's corners from where
    the true pose does, and the windows of the passes run."""
    import recon.detect_image as detect_module

    passes = []
    real = detect_module.measure_pass

    def counted(*args, **kwargs):
        passes.append(args[4])  # the window
        return real(*args, **kwargs)

    monkeypatch.setattr(detect_module, "measure_pass", counted)
    config = replace(config_for(scene), contour_pass=False, repeat_passes=repeat_passes, **settings)
    start_pass = detect_module._start(
        grey, scene.camera, scene.design, start, noise_sigma(grey.full), config
    )
    monkeypatch.setattr(detect_module, "measure_pass", real)
    points = scene.design.corners_m().reshape(-1, 3)
    true_uv = scene.camera.project_world(points, scene.cam_from_world[0])
    uv = scene.camera.project_world(points, start_pass.pose)
    return float(np.median(np.linalg.norm(uv - true_uv, axis=1))), passes


def test_a_pass_is_read_again_while_its_refit_moves_the_corners(monkeypatch):
    # A start 7.6 px off at the median (15 px at the far corner, a turn of 1 degree): one
    # 8 px pass leaves the pose 0.18 px off; read again, it is as close as one pass from
    # the true pose leaves it (0.09 px: the quick passes read centroids), and that pass,
    # which hardly moves the pose, is not repeated.
    scene = small_scene()
    grey = grey_from_bytes(render_image(scene, 0), "view 0")
    true = scene.cam_from_world[0]
    turn = Rotation.from_rotvec(np.radians([1.0, -0.7, 0.2])).as_matrix() @ true.rotation
    far = Rigid3(turn, true.translation + np.array([0.01, -0.01, 0.0]))
    true_px, passes = _start_pose_error_px(scene, grey, true, 3, monkeypatch)
    assert passes == [8.0]
    assert 0.05 < true_px < 0.12
    once_px, passes = _start_pose_error_px(scene, grey, far, 0, monkeypatch)
    assert passes == [8.0]
    again_px, passes = _start_pose_error_px(scene, grey, far, 3, monkeypatch)
    assert passes == [8.0, 8.0]
    assert abs(again_px - true_px) < 0.02
    assert once_px > 1.5 * again_px
    # A window that never settles (every move counts as large) stops at its cap.
    _, passes = _start_pose_error_px(scene, grey, far, 1, monkeypatch, repeat_move_share=1e-6)
    assert passes == [8.0, 8.0]


@pytest.mark.parametrize("prior_sigma_m", [2.0, 3.0, 5.0])
def test_a_module_twin_is_scored_as_its_own_move(monkeypatch, prior_sigma_m):
    # Three ET-150 modules, no collector end in view: four columns on (6.84 m) and its
    # module twin, three columns back across a module gap (-5.43 m), show the same edges;
    # the drone's prior sits at the twin. The twin is named -3.175 (pitches) and scored
    # as itself, not taken for three columns back (-5.13 m, scored already): the verdict
    # is the twin, or both tied for the flight, never four columns on alone.
    # (Scores made up by move, standing in for the image's evidence.)
    import recon.column_check as column_module
    from recon.column_check import LabellingSupport
    from recon.design import load_design

    design = load_design("et150").repeated(3, 12.27)
    pitch = column_pitch_m(design)
    _, module_m = module_period(design)
    twin_m = 4 * pitch - module_m
    made_up = {0.0: 20.0, pitch: 30.0, 2 * pitch: 40.0, 3 * pitch: 60.0, 4 * pitch: 100.0}
    made_up.update({5 * pitch: 50.0, twin_m: 100.0, -pitch: 10.0, -2 * pitch: 5.0})
    pose = Rigid3(np.eye(3), np.array([0.0, 0.0, 10.0]))
    scored = []

    def fake_count(image, camera, design, moved, *args):
        move_m = pose.centre()[1] - moved.centre()[1]
        scored.append(move_m)
        score = next((v for m, v in made_up.items() if abs(m - move_m) < 1e-6), -50.0)
        return LabellingSupport(60, 100, (score + 200.0) / 2.0, 200)  # score = 2 shown - edges

    monkeypatch.setattr(column_module, "measured_support", lambda *a: (fake_count(*a), None))
    prior = moved_along_y(pose, twin_m)  # the camera where the twin puts it
    verdict = column_verdict(None, None, design, pose, prior, prior_sigma_m, 1.0)
    assert any(abs(m - twin_m) < 1e-6 for m in scored)
    if verdict.ambiguous:
        assert verdict.tied_offsets_m[0] == pytest.approx(twin_m), verdict.message
        assert any(abs(m - 4 * pitch) < 1e-6 for m in verdict.tied_offsets_m)
    else:
        assert verdict.offset_m == pytest.approx(twin_m), verdict.message
    assert round(twin_m / pitch, 3) == -3.175
    assert verdict.scores[-3.175] == 100.0 and verdict.scores[-3.0] == -50.0


def test_a_labelling_far_from_the_prior_is_not_taken(monkeypatch):
    # The image supports a labelling whose camera is 10 sigmas from the drone's prior:
    # one the search reached by a pose gone wrong. The image is skipped.
    import recon.column_check as column_module
    from recon.column_check import LabellingSupport
    from recon.design import load_design

    design = load_design("et150")
    pitch = column_pitch_m(design)
    pose = Rigid3(np.eye(3), np.array([0.0, 0.0, 10.0]))

    def fake_count(image, camera, design, moved, *args):
        columns = round((pose.centre()[1] - moved.centre()[1]) / pitch)
        score = 100.0 if columns == 3 else 0.0
        return LabellingSupport(60, 100, (score + 200.0) / 2.0, 200)

    monkeypatch.setattr(column_module, "measured_support", lambda *a: (fake_count(*a), None))
    verdict = column_verdict(None, None, design, pose, pose, 0.5, 1.0)
    assert verdict.ambiguous and "prior sigmas" in verdict.message, verdict.message
    assert verdict.shift == 3


@pytest.mark.parametrize(
    ("shown", "gap_px", "confirmed"),
    [(99.0, float("nan"), False), (99.0, 0.6, False), (101.0, 0.6, True), (99.0, 1.0, True)],
)
def test_a_grid_that_shows_less_than_half_its_edges_is_not_confirmed(
    monkeypatch, shown, gap_px, confirmed
):
    # Survey views read on a pose 20 to 37 px off (every id wrong) showed less than half
    # of the edges their best labelling predicts, their gaps narrower than a pixel: the
    # image is skipped. Where the gaps are a pixel or wider, the share is not asked for.
    import recon.column_check as column_module
    from recon.column_check import LabellingSupport
    from recon.design import load_design

    design = load_design("et150")
    pose = Rigid3(np.eye(3), np.array([0.0, 0.0, 10.0]))

    def fake_count(image, camera, design, moved, *args):
        fitted = np.linalg.norm(moved.centre() - pose.centre()) < 1e-9
        return LabellingSupport(60, 100, shown if fitted else 0.0, 200)

    monkeypatch.setattr(column_module, "measured_support", lambda *a: (fake_count(*a), None))
    monkeypatch.setattr(column_module, "_median_gap_px", lambda measured: gap_px)
    verdict = column_verdict(None, None, design, pose, pose, 0.5, 1.0)
    assert verdict.shift == 0
    assert verdict.ambiguous != confirmed, verdict.message
    if not confirmed:
        where = "" if np.isnan(gap_px) else f" where the gaps are {gap_px:.1f} px"
        assert verdict.message == (
            "grid not confirmed: the best column offset shows 49.5 % of the facet edges it"
            f" predicts (50 % needed{where})"
        )


def test_a_grid_that_puts_the_camera_across_from_the_prior_is_not_taken(tmp_path, monkeypatch):
    # The next collector row shows the same grid some 17 m across: a grid whose camera
    # lands more than four prior sigmas across from the drone's (here 3 m at 0.5 m) is
    # skipped, even if the image supports it.
    import recon.detect_image as detect_module
    from recon.coarse_pose import CoarsePose

    scene = small_scene()
    truth = scene.cam_from_world[0]
    monkeypatch.setattr(detect_module, "coarse_pose", lambda *args: CoarsePose(truth, 0.0))
    path = tmp_path / scene.image_names[0]
    path.write_bytes(render_image(scene, 0))
    config = replace(config_for(scene), prior_sigma_m=0.5)
    # The prior's camera moved across the axis: along x, along z (the trough frame turns
    # with the tracking angle, and the next row lies along both), or along y only (the
    # column test's).
    for move_m, skipped in (
        ((1.9, 0.0, 0.0), False), ((3.0, 0.0, 0.0), True), ((1.3, 0.0, -1.3), False),
        ((0.0, 0.0, 3.0), True), ((2.0, 0.0, 2.0), True), ((0.0, 1.9, 0.0), False),
    ):  # fmt: skip
        prior = truth * Rigid3(np.eye(3), -np.array(move_m))  # the camera moved by move_m
        result = detect_image(path, path.name, scene.camera, scene.design, prior, config)
        assert ("another collector row?" in result.skipped) == skipped, result.skipped
        if skipped:
            across = np.hypot(move_m[0], move_m[2])
            assert result.skipped == (
                f"the grid found puts the camera {across:.1f} m from the drone's position"
                f" across the trough's axis ({across / 0.5:.1f} prior sigmas of 0.5 m):"
                " another collector row?"
            )
        else:
            assert not result.skipped, result.skipped
            assert score(scene, 0, result.observations)["wrong"] == 0


def test_evenly_spaced_columns_the_prior_cannot_rule_out_give_every_tied_labelling(
    even_collector_view,
):
    # Evenly spaced columns repeat by one column: the view of columns 5 to 9 fits any
    # offset that keeps it on the collector (-5 to +5). The column search alone stops
    # three columns out; every offset the prior (2 m, 3 sigmas: 9.7 columns) allows must
    # be scored before the tied ones are given for a flight to settle.
    scene, _, (period, period_m) = even_collector_view
    assert scene.design.n_cols == 15 and period == 1
    verdict = _module_verdict(even_collector_view, scene.cam_from_world[0], 2.0)
    assert verdict.ambiguous, verdict.message
    assert verdict.shift == 0 and verdict.tied_offsets_m[0] == 0.0
    moves = np.round(np.array(verdict.tied_offsets_m) / period_m).astype(int)
    assert sorted(moves.tolist()) == list(range(-5, 6))
    # Offsets that put predicted columns off either end are scored and fall short.
    assert {-6, 6} <= set(verdict.scores)
    assert max(verdict.scores[-6], verdict.scores[6]) < verdict.scores[0] - 3.0
    # A sharp prior (0.1 m) rules the rivals out.
    sharp = _module_verdict(even_collector_view, scene.cam_from_world[0], 0.1)
    assert not sharp.ambiguous and sharp.shift == 0, sharp.message


def test_tied_labellings_stop_being_measured_once_one_fails(even_collector_view, monkeypatch):
    # The flight settles an image only if every labelling measured: after one fails, the
    # rest are given as empty sets without measuring them.
    import recon.detect_image as detect_module

    scene, grey, _ = even_collector_view
    config = replace(config_for(scene), prior_sigma_m=2.0)
    calls = {"fine": 0}
    real_fine = detect_module._fine

    def failing_first(*args, **kwargs):
        calls["fine"] += 1
        return "no trough found" if calls["fine"] == 1 else real_fine(*args, **kwargs)

    monkeypatch.setattr(detect_module, "_fine", failing_first)
    result = detect_image(
        grey, "view 0", scene.camera, scene.design, scene.cam_from_world[0], config
    )
    # The measured labelling comes from the passes the column test's pose came from; the
    # first _fine is the first moved labelling, and fails.
    assert "ambiguous" in result.skipped
    assert len(result.alternatives) == 11 and calls["fine"] == 1
    assert len(result.alternatives[0]) > 0
    assert all(len(a) == 0 for a in result.alternatives[1:])


@pytest.mark.parametrize(
    ("conditions", "low", "high"),
    [({}, 0.0, 0.1), ({"noise": 0.03, "shot_noise": 0.03}, 0.01, 0.3)],
    ids=["clean", "noisy"],
)
def test_facets_cut_by_the_image_border_are_measured(tmp_path, conditions, low, high):
    # The principal point 60 px from the left edge puts a third of the trough out of the
    # picture: the facets the border cuts are measured from the part of their edges left.
    scene = small_scene(camera={"cx": 60.0}, **conditions)
    config = config_for(scene)
    whole = replace(config, predict=replace(config.predict, border_edge_min_px=0.0))
    found = {}
    for name, c in (("cut", config), ("whole", whole)):
        result = _detect_view(scene, 1, tmp_path, c)
        assert not result.skipped, result.skipped
        found[name] = score(scene, 1, result.observations)
        assert found[name]["wrong"] == 0
    assert len(found["cut"]["errs"]) >= len(found["whole"]["errs"]) + 2
    errs = found["cut"]["errs"]
    assert errs.max() < 4 * high
    assert low <= np.median(errs) < high


@pytest.mark.parametrize(
    "conditions", [{}, {"noise": 0.03, "shot_noise": 0.03}], ids=["clean", "noisy"]
)
def test_corners_whose_facet_runs_into_the_border_are_measured(tmp_path, conditions):
    # The principal point 470 px down puts the corners where facets (0, 2) and (1, 2)
    # begin 18.5-20 px above the picture's bottom, their edges along the trough running
    # out of it after 6.5-8 px of the 12 px border: read along the border, with their
    # profiles parallel to it, they are measured; with the border kept all round, not.
    scene = small_scene(camera={"cy": 1069.5}, **conditions)
    truth = {(d["row"], d["col"], d["corner"]): d for d in corner_truth(scene, 1)}
    near = [(0, 2, 0), (0, 2, 1), (1, 2, 0)]
    assert all(17.0 < scene.camera.height - 0.5 - truth[k]["v"] < 21.0 for k in near)
    config = config_for(scene)
    off = replace(config, predict=replace(config.predict, border_along_px=12.0))
    found = {}
    for name, c in (("along", config), ("off", off)):
        result = _detect_view(scene, 1, tmp_path, c)
        assert not result.skipped, result.skipped
        assert score(scene, 1, result.observations)["wrong"] == 0
        obs = result.observations
        ids = zip(obs.row.tolist(), obs.col.tolist(), obs.corner.tolist(), strict=True)
        found[name] = dict(zip(ids, obs.uv_px, strict=True))
    assert not set(near) & set(found["off"])
    errs = [np.hypot(*(found["along"][k] - (truth[k]["u"], truth[k]["v"]))) for k in near]
    assert 0.005 < np.median(errs) < 0.15
    assert max(errs) < 0.3


def _scatter_contours(monkeypatch) -> None:
    """Make the contour pass's corners scatter by 40 px about a 15 px bias, as the
    contours that split facets by their shadows on a hazy, low-sun image (et150-hard)."""
    import recon.measure_pass as measure_pass_module

    real = measure_pass_module.contour_corners

    def scattered(image, uv_px, *args):
        uv, found = real(image, uv_px, *args)
        rng = np.random.default_rng(3)
        return uv + 15.0 + rng.normal(0.0, 40.0, uv.shape), found

    monkeypatch.setattr(measure_pass_module, "contour_corners", scattered)


def test_contours_that_scatter_do_not_move_the_pose(tmp_path, monkeypatch):
    _scatter_contours(monkeypatch)
    _assert_flat_view_exact(small_scene(), tmp_path)


def test_a_pose_the_contour_pass_keeps_is_predicted_once(tmp_path, monkeypatch):
    import recon.measure_pass as measure_pass_module

    _scatter_contours(monkeypatch)
    real = measure_pass_module.predict
    asked = []

    def counted(camera, design, pose, config):
        asked.append((pose.rotation.tobytes(), pose.translation.tobytes(), config))
        return real(camera, design, pose, config)

    monkeypatch.setattr(measure_pass_module, "predict", counted)
    _errors(small_scene(), 0, tmp_path)
    # The contour pass, the last measuring pass (the first takes the contour pass's
    # prediction) and the column test's three at least.
    assert len(asked) >= 5
    assert len(set(asked)) == len(asked)


def test_one_confidence_threshold_sets_what_is_reported():
    scene = small_scene(noise=0.1, shot_noise=0.05, blur_px=2.0)
    grey = grey_from_bytes(render_image(scene, 0), "view 0")
    args = (grey, "view 0", scene.camera, scene.design, scene.prior_cam_from_world[0])
    config = replace(config_for(scene), min_confidence=0.0)
    every = detect_image(*args, config).observations
    # Each corner comes with its standard error, within the bound on it; the surer half by
    # it lies nearer the truth.
    assert np.all((every.sigma_px > 0) & (every.sigma_px <= config.max_standard_error_px))
    truth = {(d["row"], d["col"], d["corner"]): d for d in corner_truth(scene, 0)}
    ids = zip(every.row.tolist(), every.col.tolist(), every.corner.tolist(), strict=True)
    true_uv = np.array([(truth[k]["u"], truth[k]["v"]) for k in ids], float)
    err = np.linalg.norm(every.uv_px - true_uv, axis=1)
    surer = every.sigma_px <= np.median(every.sigma_px)
    assert np.median(err[surer]) < np.median(err[~surer])
    threshold = float(np.median(every.confidence))
    sure = detect_image(*args, replace(config_for(scene), min_confidence=threshold)).observations
    assert np.all(sure.confidence >= threshold)
    assert 0 < len(sure) == (every.confidence >= threshold).sum() < len(every)
    # The same corners at the same pixels: the threshold only filters.
    key = every.row * 100 + every.col * 4 + every.corner
    pick = np.isin(key, sure.row * 100 + sure.col * 4 + sure.corner)
    np.testing.assert_allclose(every.uv_px[pick], sure.uv_px)


def test_a_longer_stretch_of_the_edges_reads_noisy_corners_closer():
    # Heavy noise and blur: the corners' lines from the first 60 px of their edges wander
    # (0.13 px median against the truth), from 150 px they wander less (0.09 px).
    scene = small_scene(noise=0.1, shot_noise=0.05, blur_px=2.0)
    grey = grey_from_bytes(render_image(scene, 0), "view 0")
    config = config_for(scene)
    truth = {(d["row"], d["col"], d["corner"]): d for d in corner_truth(scene, 0)}

    def errors(long_reach_px: float) -> np.ndarray:
        corners = replace(config.corners, long_reach_px=long_reach_px)
        result = measure_pass(
            grey.full, scene.camera, scene.design, scene.cam_from_world[0], 2.5,
            noise_sigma(grey.full), corners, config.predict, config.huber_px,
        )  # fmt: skip
        out = []
        for j, key in enumerate(map(tuple, result.pred.ids.tolist())):
            if result.meas.found[j] and truth[key]["visible"]:
                out.append(np.hypot(*(result.meas.uv_px[j] - (truth[key]["u"], truth[key]["v"]))))
        return np.array(out)

    short, longer = errors(0.0), errors(config.corners.long_reach_px)
    assert len(longer) >= len(short) >= 20
    assert 0.08 < np.median(short) < 0.2
    assert 0.03 < np.median(longer) < 0.8 * np.median(short)


def _half_turned(scene, observations):
    """Give the observations with ids turned half about the collector's centre."""
    rows, cols = scene.design.n_rows, scene.design.n_cols
    return replace(
        observations,
        row=rows - 1 - observations.row,
        col=cols - 1 - observations.col,
        corner=(observations.corner + 2) % 4,
    )


@pytest.mark.parametrize("view", [0, 1])
def test_no_prior_finds_the_grid_and_says_what_is_convention(view):
    # The study's second method: Hough lattice, labelled against the design, then the
    # prediction. The two views look at the trough from opposite sides: with no prior
    # one of them is labelled half turned, and says so.
    scene = small_scene(noise=0.02, shot_noise=0.02, blur_px=1.0)
    grey = grey_from_bytes(render_image(scene, view), f"view {view}")
    result = detect_image(grey, "v", scene.camera, scene.design, None, config_for(scene))
    assert not result.skipped, result.skipped
    obs = result.observations
    assert set(obs.method) == {"hough"}
    as_given, turned = score(scene, view, obs), score(scene, view, _half_turned(scene, obs))
    right = as_given if as_given["wrong"] == 0 else turned
    assert right["wrong"] == 0  # one labelling or the other, for every corner
    assert len(right["errs"]) >= 0.8 * right["visible"]
    assert 0.005 < np.median(right["errs"]) < 0.3
    if right is turned:
        assert result.ids_by_convention and "half turn" in result.note


def test_a_flight_leaves_out_ids_that_are_one_image_convention(tmp_path):
    # Through the job (reconstruct): half-turn-by-convention ids would join wrong tracks.
    from recon.job import Parallel, detect_flight

    scene = small_scene(noise=0.02, shot_noise=0.02)
    path = tmp_path / "view.png"
    path.write_bytes(render_image(scene, 0))
    (result,) = detect_flight(
        [path], scene.camera, scene.design, {}, None, Parallel(progress=False),
        config=config_for(scene),
    )  # fmt: skip
    assert len(result.observations) == 0
    assert "ids labelled within this image only" in result.skipped
    # `detect` keeps them, and says so.
    (kept,) = detect_flight(
        [path], scene.camera, scene.design, {}, None, Parallel(progress=False),
        config=config_for(scene), keep_convention_ids=True,
    )  # fmt: skip
    assert not kept.skipped and len(kept.observations) >= 20
    assert kept.ids_by_convention and "ids labelled within this image only" in kept.note


def test_no_trough_gives_no_corners_and_a_reason(tmp_path):
    scene = small_scene()
    rng = np.random.default_rng(0)
    image = rng.integers(90, 110, (1200, 1600), dtype=np.uint8)
    result = detect_image(
        image, "empty.png", scene.camera, scene.design, scene.prior_cam_from_world[0]
    )
    assert len(result.observations) == 0
    assert result.skipped


def test_corrupt_file_error_names_it(tmp_path):
    path = tmp_path / "broken.jpg"
    path.write_bytes(b"\xff\xd8 not really a jpeg")
    with pytest.raises(ImageReadError, match=r"broken\.jpg"):
        read_grey(path)


def test_detect_and_validate_cli(tmp_path, capsys):
    data = {**SMALL_SCENE, "flight": {**SMALL_SCENE["flight"], "views": 1}}
    write_scene(scene_from_dict(data), None, tmp_path / "scene")
    root = tmp_path / "scene"
    out = tmp_path / "out"
    args = ["detect", str(root / "images"), "--trough", str(root / "trough.toml")]
    args += ["--camera", str(root / "camera.json"), "--poses", str(root / "poses.csv")]
    assert main([*args, "--out", str(out), "--overlay"]) == 0
    assert (out / "observations.csv").read_text().startswith("image,row,col,corner,u,v,confidence")
    # The image's blur against its gaps: the scene has no lens blur, only the pixel's area
    # (1/12 px^2) and the profiles' bilinear sampling (1/6 px^2 on average).
    sharp = (out / "sharpness.csv").read_text().splitlines()
    assert sharp[0] == "image,blur_px,narrow_gap_px,gap_to_blur,corners,unresolved"
    image, blur_px, _, _, _, unresolved = sharp[1].split(",")
    assert image == "IMG_0000.png" and abs(float(blur_px) - 0.5) < 0.08
    assert unresolved == "False"
    header = (out / "observations.csv").read_text().splitlines()[0]
    assert header == "image,row,col,corner,u,v,confidence,method,sigma_px"
    assert main(["validate", str(out / "observations.csv"), str(root / "truth.json")]) == 0
    assert (out / "validation.json").exists() and (out / "validation.png").exists()
    # The confidence's word checked on these corners: on a clean image, the sure ones are
    # within 0.5 px; each has a standard error.
    validation = json.loads((out / "validation.json").read_text())
    top = validation["by_confidence"]["0.9-1"]
    assert top["corners"] >= 10 and top["within_0.5px"] >= 0.9
    assert validation["sigma_check"]["corners"] == validation["matched"]
    (root / "images" / "IMG_9999.png").write_bytes(b"garbage")
    (out / "observations.csv").unlink()
    assert main([*args, "--out", str(out)]) == 2
    assert "IMG_9999.png" in capsys.readouterr().err
    # The good image was done (from the cache) and written before the error.
    text = (out / "observations.csv").read_text()
    assert text.count("IMG_0000.png") >= 15
    assert "IMG_9999.png" in (out / "skipped_images.csv").read_text()
    assert list((out / "cache").glob("IMG_0000.png.*.json"))


def test_an_ambiguous_image_gives_its_corners_under_each_tied_labelling(collector_view):
    # Skipped, but measured under the prior's nearest labelling and each one a module off
    # either way, for the flight to tell apart (recon.tied_ids).
    scene, grey, (period, _) = collector_view
    config = replace(config_for(scene), prior_sigma_m=2.0)
    result = detect_image(
        grey, "view 0", scene.camera, scene.design, scene.cam_from_world[0], config
    )
    assert "ambiguous" in result.skipped and len(result.observations) == 0
    assert len(result.alternatives) >= 3  # a module either way at least (2 m against 2.14 m)
    right = score(scene, 0, result.alternatives[0])
    assert right["wrong"] == 0 and len(right["errs"]) >= 0.8 * right["visible"]
    assert np.median(right["errs"]) < 0.3
    first = result.alternatives[0]
    moves = []
    for moved in result.alternatives[1:]:
        # The same corners (the same pixels) under ids whole modules along.
        d = np.linalg.norm(moved.uv_px[:, None] - first.uv_px[None], axis=-1)
        same = d.argmin(axis=1)
        close = d.min(axis=1) < 0.5
        assert close.mean() > 0.8
        assert np.array_equal(moved.row[close], first.row[same[close]])
        assert np.array_equal(moved.corner[close], first.corner[same[close]])
        move = np.unique(moved.col[close] - first.col[same[close]])
        assert len(move) == 1 and move[0] != 0 and move[0] % period == 0
        moves.append(int(move[0]))
    assert -period in moves and period in moves
