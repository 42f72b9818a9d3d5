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


def test_the_pair_takes_its_sharper_side_and_skips_unread_corners(view: tuple) -> None:
    measured = view[4].copy()
    ratio = np.linspace(1.0, 3.0, len(measured))
    full = _read(view, measured, ratio)
    assert np.all(full.gap_to_blur < 3.0) and np.all(np.isfinite(full.gap_to_blur))
    measured[:5] = np.nan
    assert len(_read(view, measured, ratio)) < len(full)
    assert summary(GapReadings.concatenate([]))["pairs"] == 0
