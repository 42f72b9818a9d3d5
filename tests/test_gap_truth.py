"""Gap readings against the truth: centre and width, exact, halved, shifted and noisy."""

from __future__ import annotations

import numpy as np
import pytest

from scenes.config import load_scene
from scenes.gap_truth import GapReadings, gap_readings, summary
from scenes.scene import build_scene, corner_truth


@pytest.fixture(scope="module")
def view() -> tuple:
    """et150-orbit's view 0: its camera, true pose, design corners, ids and true pixels."""
    config, folder = load_scene("et150-orbit")
    scene = build_scene(config, folder)
    rows = [d for d in corner_truth(scene, 0) if d["visible"]]
    ids = np.array([(d["row"], d["col"], d["corner"]) for d in rows])
    true_px = np.array([(d["u"], d["v"]) for d in rows])
    design = scene.design.corners_m()
    designed_px = scene.camera.project_world(
        design[ids[:, 0], ids[:, 1], ids[:, 2]], scene.cam_from_world[0]
    )
    return scene.camera, scene.cam_from_world[0], design, ids, true_px, designed_px


def _read(view: tuple, measured_px: np.ndarray, ratio: np.ndarray | None = None) -> GapReadings:
    camera, pose, design, ids, true_px, _ = view
    return gap_readings(camera, pose, design, ids, measured_px, true_px, ratio)


def test_exact_corners_read_every_gap_exactly(view: tuple) -> None:
    readings = _read(view, view[4].copy())
    # 4 rows x 7 columns: 4 x 6 column gaps and 3 x 7 row gaps, two pairs each, all in view
    assert np.sum(readings.kind == 0) == 48 and np.sum(readings.kind == 1) == 42
    for kind in (0, 1):
        s = summary(readings.subset(readings.kind == kind))
        assert s["centre_rms_px"] < 1e-9 and s["width_rms_px"] < 1e-9
        assert s["centre_gain"] == pytest.approx(1.0, abs=1e-9)
        assert s["width_gain"] == pytest.approx(1.0, abs=1e-9)
    # the facets' errors do move the gaps: the gains are not read off nothing
    assert np.std(readings.width_true_px) > 0.05


def test_corners_moved_half_way_carry_half(view: tuple) -> None:
    *_, true_px, designed_px = view
    s = summary(_read(view, designed_px + 0.5 * (true_px - designed_px)))
    assert s["centre_gain"] == pytest.approx(0.5, abs=1e-9)
    assert s["width_gain"] == pytest.approx(0.5, abs=1e-9)


def test_a_common_shift_moves_centres_not_widths(view: tuple) -> None:
    readings = _read(view, view[4] + np.array([0.3, -0.4]))
    s = summary(readings)
    assert s["width_rms_px"] < 1e-9 and s["width_gain"] == pytest.approx(1.0, abs=1e-9)
    # along each pair's line the shift of 0.5 px shows at most whole
    err = readings.centre_measured_px - readings.centre_true_px
    assert np.all(np.abs(err) <= 0.5 + 1e-9) and s["centre_rms_px"] > 0.1


def test_noisy_corners_within_bands(view: tuple) -> None:
    rng = np.random.default_rng(3)
    noisy = view[4] + rng.normal(0.0, 0.1, view[4].shape)
    s = summary(_read(view, noisy))
    # 0.1 px per axis: the centre (a mean of two) 0.07 px along the line, the width 0.14
    assert 0.05 < s["centre_rms_px"] < 0.09
    assert 0.11 < s["width_rms_px"] < 0.17
    assert 0.75 < s["width_gain"] < 1.25 and 0.75 < s["centre_gain"] < 1.25


def test_a_facet_moved_along_the_trough_opens_one_gap_and_closes_the_other(view: tuple) -> None:
    camera, pose, design, ids, _, designed_px = view
    move_m = np.array([0.0, 0.005, 0.0])  # facet (1, 3) 5 mm along +y, the rest as designed
    moved = (ids[:, 0] == 1) & (ids[:, 1] == 3)
    true_px = designed_px.copy()
    true_px[moved] = camera.project_world(design[1, 3, ids[moved, 2]] + move_m, pose)
    readings = gap_readings(camera, pose, design, ids, true_px, true_px)
    # Each pair is two facing corners a gap apart (10 mm between columns, 2 px here; the
    # vertex's row gap 74 mm), not a facet apart (1.7 m, some 350 px).
    column = readings.kind == 0
    assert np.all(readings.width_design_px[column] < 5.0)
    assert np.all(readings.width_design_px > 0.5) and readings.width_design_px.max() < 25.0
    opened = column & (readings.first[:, 0] == 1) & (readings.first[:, 1] == 2)
    closed = column & (readings.first[:, 0] == 1) & (readings.first[:, 1] == 3)
    assert opened.sum() == 2 and closed.sum() == 2
    # By the move as the picture shows it at the moved corner facing the gap.
    for sel, sign, k in ((opened, 1.0, (0, 1)), (closed, -1.0, (3, 2))):
        shown = np.linalg.norm(true_px[moved] - designed_px[moved], axis=1)
        at = shown[np.isin(ids[moved, 2], k)]
        np.testing.assert_allclose(
            np.sort(sign * readings.width_true_px[sel]), np.sort(at), rtol=0.02
        )
        # the centre follows the facet by half its move, whichever side it is on
        np.testing.assert_allclose(
            readings.centre_true_px[sel], sign * readings.width_true_px[sel] / 2
        )
    others = ~(opened | closed) & column
    assert np.all(np.abs(readings.width_true_px[others]) < 1e-9)
    # The row gaps' widths hardly change (the move runs along them; perspective: 0.01 px).
    assert np.all(np.abs(readings.width_true_px[readings.kind == 1]) < 0.05)


def test_the_pair_takes_its_sharper_side_and_skips_unread_corners(view: tuple) -> None:
    camera, pose, design, *_ = view
    # Two facing corners across the column gap of facets (0, 2) and (0, 3), a third alone.
    ids = np.array([[0, 2, 3], [0, 3, 0], [0, 2, 2]])
    true_px = camera.project_world(design[ids[:, 0], ids[:, 1], ids[:, 2]], pose)
    one = gap_readings(camera, pose, design, ids, true_px, true_px, np.array([2.5, 1.5, 9.0]))
    assert len(one) == 1 and one.first.tolist() == [[0, 2, 3]] and one.kind.tolist() == [0]
    assert one.gap_to_blur.tolist() == [1.5]
    known = gap_readings(camera, pose, design, ids, true_px, true_px, np.array([2.5, np.nan, 9.0]))
    assert known.gap_to_blur.tolist() == [2.5]  # the side known
    unread = true_px.copy()
    unread[1] = np.nan
    assert len(gap_readings(camera, pose, design, ids, unread, true_px)) == 0
    with pytest.raises(ValueError, match="one of each per corner"):
        gap_readings(camera, pose, design, ids, true_px[:2], true_px)
    assert summary(GapReadings.concatenate([]))["pairs"] == 0
