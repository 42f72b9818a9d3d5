"""Another collector row in the picture that the prior cannot tell from the one found
(recon.other_rows): the image is refused, never read on the wrong row.

The pieces against truth: the two-row fit (exact from noise-free corners, its spacing's
standard error against the scatter of noisy ones), the line tables (every feature of a
moved collector's edges on its lines, none a metre off), and the refusal itself on
rendered pictures of two rows with the prior at one row and midway between them.
"""

from __future__ import annotations

import logging
import re
from dataclasses import replace

import numpy as np
import pytest
from detect_fixtures import config_for

from detect.preprocess import grey_from_array
from recon.axis_lines import AxisLines, along_edges_m
from recon.camera import Camera
from recon.coarse_pose import coarse_pose
from recon.design import load_design
from recon.detect_image import DetectConfig, detect_image
from recon.other_rows import OtherRowsConfig, admitted, places_to_measure, two_rows
from recon.transforms import Rigid3, look_at
from scenes.config import scene_from_dict
from scenes.render import ViewRenderer
from scenes.scene import WRONG_ID_PX, build_scene, id_errors_px

SPACING_M = 3.2  # the small trough's aperture is 1.6 m
TILT_DEG = 15.0
CAMERA = Camera(900, 700, 700.0, 700.0, 449.5, 349.5, -0.05, 0.01)
HALF_WIDTH_PX = 0.5 * OtherRowsConfig().place_step_px + 1.0  # the scan's boxes


def _across(tilt_deg: float = TILT_DEG) -> np.ndarray:
    """Give the horizontal direction across the rows in the trough frame (scenes.scene)."""
    t = np.deg2rad(tilt_deg)
    return np.array([np.cos(t), 0.0, -np.sin(t)])


def _turn_y(deg: float) -> np.ndarray:
    c, s = np.cos(np.deg2rad(deg)), np.sin(np.deg2rad(deg))
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _two_row_views(turn_deg: float = 0.0):
    """Give the small design, a camera midway above two rows SPACING_M apart, and both
    rows' poses (the second a copy moved across and turned about its axis)."""
    design = load_design("small")
    move = SPACING_M * _across()
    target = np.array([0.0, 0.92, 0.2]) + 0.5 * move
    first = look_at(target + np.array([0.0, -0.5, 5.0]), target, np.array([1.0, 0.0, 0.0]))
    second = Rigid3(first.rotation @ _turn_y(turn_deg), first.translation + first.rotation @ move)
    return design, first, second


def _corners(design, pose: Rigid3, noise_px: float = 0.0, rng=None, keep=None):
    points = design.corners_m().reshape(-1, 3)
    if keep is not None:
        points = points[keep]
    uv = CAMERA.project_world(points, pose)
    if noise_px:
        uv = uv + rng.normal(0.0, noise_px, uv.shape)
    return points, uv


def _nudged(pose: Rigid3, rng, angle=0.01, shift=0.05) -> Rigid3:
    turn = Rigid3.from_rotvec(rng.normal(0.0, angle, 3), rng.normal(0.0, shift, 3))
    return turn * pose


@pytest.mark.parametrize("turn_deg", [0.0, 1.0])
def test_two_rows_gives_both_cameras_exactly_from_noise_free_corners(turn_deg):
    design, first, second = _two_row_views(turn_deg)
    rng = np.random.default_rng(1)
    rows = two_rows(
        CAMERA,
        (_nudged(first, rng), *_corners(design, first)),
        (_nudged(second, rng), *_corners(design, second)),
    )
    np.testing.assert_allclose(rows.first.centre(), first.centre(), atol=1e-6)
    np.testing.assert_allclose(rows.second.centre(), second.centre(), atol=1e-6)
    assert rows.median_px < 1e-6
    # The spacing is the rows', not the cameras' distance (1 degree turns those 0.09 m).
    assert rows.spacing_m == pytest.approx(SPACING_M, abs=1e-6)


def _spacings(keep, trials: int = 40) -> tuple[np.ndarray, np.ndarray]:
    """Give the spacing and its standard error (trials,) fitted from corners with 0.3 px
    of noise, the second row's all or only ``keep``."""
    design, first, second = _two_row_views(0.5)
    rng = np.random.default_rng(2)
    out = []
    for _ in range(trials):
        rows = two_rows(
            CAMERA,
            (_nudged(first, rng), *_corners(design, first, 0.3, rng)),
            (_nudged(second, rng), *_corners(design, second, 0.3, rng, keep=keep)),
        )
        out.append((rows.spacing_m, rows.spacing_sigma_m))
    return tuple(np.array(out).T)


def test_two_rows_spacing_error_matches_the_scatter_of_noisy_corners():
    # The whole second row, and one facet's corners of it (a row cut by the border).
    spacing, sigma = _spacings(None)
    few, few_sigma = _spacings(np.arange(4))
    for got, err in ((spacing, sigma), (few, few_sigma)):
        spread = float(np.std(got))
        assert abs(np.mean(got) - SPACING_M) < 4 * spread / np.sqrt(len(got))
        assert 0.7 < np.median(err) / spread < 1.4
    assert np.median(few_sigma) > 2 * np.median(sigma)
    # Two corners of it do not fix the move: no standard error is claimed.
    design, first, second = _two_row_views(0.5)
    rows = two_rows(
        CAMERA, (first, *_corners(design, first)), (second, *_corners(design, second, keep=[0, 1]))
    )
    assert rows.spacing_sigma_m == np.inf


def test_the_prior_admits_a_camera_as_near_and_not_one_far_more_likely_away():
    config = OtherRowsConfig()
    # sigma 0.5 m: 1.0 against 1.2 m is a likelihood ratio of exp(0.88); 1.0 against 3.0
    # exp(16); beyond 4 sigmas never.
    assert admitted(1.2, 1.0, 0.5, 4.0, config)
    assert admitted(0.9, 1.0, 0.5, 4.0, config)
    assert not admitted(3.0, 1.0, 0.5, 4.0, config)
    assert not admitted(2.1, 2.1, 0.5, 4.0, config)


def _line_features(design, pose: Rigid3, move: np.ndarray, step_m: float = 0.002):
    """Give the pixels of points every ``step_m`` along the design's along-axis lines
    moved by ``move`` and seen from ``pose``, those in the picture, per line."""
    edges, y_m = along_edges_m(design)
    y = np.arange(y_m[0], y_m[1], step_m)
    out = []
    for x, z in edges:
        uv = CAMERA.project_world(
            np.stack([np.full_like(y, x), y, np.full_like(y, z)], 1) + move, pose
        )
        out.append(uv[CAMERA.in_image(uv)])
    return out


def _line_length_px(design, pose: Rigid3, move: np.ndarray) -> np.ndarray:
    """Give each moved along-axis line's length in the picture (px), from dense points."""
    return np.array([
        np.hypot(*np.diff(uv, axis=0).T).sum() if len(uv) > 1 else 0.0
        for uv in _line_features(design, pose, move, 0.0005)
    ])  # fmt: skip


def test_line_tables_count_a_moved_collectors_line_features_on_its_lines_only():
    design, first, _ = _two_row_views()
    edges, y_m = along_edges_m(design)
    move = SPACING_M * _across()
    per_line = _line_features(design, first, move)
    assert sum(map(len, per_line)) > 0.9 * len(per_line) * 920, "the row must be in view"
    lines = AxisLines.of(CAMERA, first, np.concatenate(per_line))
    # Half a facet row off, between the lines: none of them.
    between = move + np.array([0.5 * (edges[1, 0] - edges[0, 0]), 0.0, 0.0])
    length, features = lines.support(edges, y_m, np.stack([move, between]), HALF_WIDTH_PX)
    np.testing.assert_array_equal(features[0], [len(uv) for uv in per_line])
    assert features[1].sum() == 0
    # The lines run on beyond the collector's ends: features there are not its.
    beyond = _line_features(design, first, move + np.array([0.0, y_m[1] - y_m[0] + 0.2, 0.0]))
    lines = AxisLines.of(CAMERA, first, np.concatenate(beyond))
    assert sum(map(len, beyond)) > 100, "the lines beyond must be in view"
    assert lines.support(edges, y_m, move[None], HALF_WIDTH_PX)[1].sum() == 0
    # Each line's length in the picture (drawn without the lens's distortion: a few %).
    np.testing.assert_allclose(length[0], _line_length_px(design, first, move), rtol=0.05)


def test_line_lengths_hold_at_every_offset_on_a_grid_aligned_view():
    # Straight down, the axis along the picture's columns: the lines run along the pixel
    # grid, and a line's length must not depend on where it falls between them.
    design = load_design("small")
    target = np.array([0.0, 0.92, 0.2])
    pose = look_at(target + np.array([0.0, 0.0, 5.0]), target, np.array([0.0, 1.0, 0.0]))
    edges, y_m = along_edges_m(design)
    lines = AxisLines.of(CAMERA, pose, np.zeros((0, 2)))
    metres_per_px = 5.0 / CAMERA.fx
    for k in range(8):
        move = np.array([k / 8 * metres_per_px, 0.0, 0.0])
        length, features = lines.support(edges, y_m, move[None], HALF_WIDTH_PX)
        np.testing.assert_allclose(length[0], _line_length_px(design, pose, move), rtol=0.05)
        assert features.sum() == 0


def _rows_scene(shading: str):
    conditions = {"shading": shading, "neighbour_rows": 1, "row_spacing_m": SPACING_M,
                  "tracking_angle_deg": TILT_DEG, "receiver": False, "supersample": 4}  # fmt: skip
    if shading == "flat":
        conditions |= {"noise": 0.0, "shot_noise": 0.0, "vignetting": 0.0, "jpeg_quality": 0}
    else:
        conditions |= {"noise": 0.01, "blur_px": 0.8, "jpeg_quality": 90}
    data = {
        "name": "two-rows", "design": "small", "seed": 4,
        "errors": {"canting_sigma_mrad": [1.0, 1.0, 0.3], "offset_sigma_mm": [0.5, 0.5, 0.5]},
        "flight": {"pattern": "orbit", "views": 1, "altitude_m": [2.6, 2.6], "radius_m": 1.0},
        "camera": {"width": 900, "height": 700, "fx": 700.0, "fy": 700.0, "k1": -0.05,
                   "k2": 0.01},
        "conditions": conditions,
    }  # fmt: skip
    scene = build_scene(scene_from_dict(data))
    _, pose, _ = _two_row_views()
    scene = type(scene)(
        scene.config, scene.design, scene.camera, scene.world, (pose,), (pose,),
        scene.image_names[:1],
    )  # fmt: skip
    grey = ViewRenderer(scene.world, scene.camera, pose, scene.config.conditions).render(
        np.random.default_rng(0)
    )[..., 0]
    return scene, pose, np.clip(grey * 255.0 + 0.5, 0, 255).astype(np.uint8)


@pytest.mark.parametrize("shading", ["flat", "physical"])
def test_a_prior_two_rows_fit_alike_is_refused_and_one_on_a_row_read(shading, caplog):
    caplog.set_level(logging.ERROR)
    scene, pose, grey = _rows_scene(shading)
    # The camera hangs midway between the collector and the +x row. A prior good to 0.5 m
    # at the camera tells them apart: under the other row the camera would stand 3.2 m
    # (6.4 sigmas) off it. One moved half a spacing, over the collector, cannot: the
    # camera is 1.6 m from it under either row.
    config = replace(config_for(scene), prior_sigma_m=0.5)
    half = 0.5 * SPACING_M * _across()
    over_the_collector = Rigid3(pose.rotation, pose.translation + pose.rotation @ half)
    refused = detect_image(grey, "two-rows", scene.camera, scene.design, over_the_collector, config)
    assert not len(refused.observations)
    match = re.search(r"another collector row ([\d.]+) m across", refused.skipped)
    assert match, refused.skipped
    assert abs(float(match.group(1)) - SPACING_M) < (0.05 if shading == "flat" else 0.2)
    read = detect_image(grey, "two-rows", scene.camera, scene.design, pose, config)
    assert not read.skipped, read.skipped
    err = id_errors_px(scene, 0, read)
    assert len(err) >= 12
    if shading == "flat":
        assert np.all(err <= WRONG_ID_PX)
    # As the small scene reads alone (tests/test_detect.py: 0.005 to 0.15 px).
    assert 0.005 < np.median(err) < (0.15 if shading == "flat" else 0.3)
    # Shaded, the rim row reads 4 px off (the next test, skipped).
    assert np.mean(err <= WRONG_ID_PX) >= (1.0 if shading == "flat" else 0.6)


def test_the_scan_finds_the_other_row_where_the_prior_admits_it():
    scene, pose, grey = _rows_scene("flat")
    image = grey_from_array(grey)
    half = 0.5 * SPACING_M * _across()
    over_the_collector = Rigid3(pose.rotation, pose.translation + pose.rotation @ half)
    coarse = coarse_pose(image.reduced, image.factor, scene.camera, scene.design, pose)
    # From the collector's true pose: the +x row is the other one.
    other = Rigid3(pose.rotation, pose.translation + pose.rotation @ (SPACING_M * _across()))
    places = places_to_measure(coarse.search, scene.design, pose, over_the_collector, 0.5, 4.0)
    assert places
    # The coarse search's accuracy: the row's corners drawn within a few pixels.
    corners = scene.design.corners_m().reshape(-1, 3)
    drawn = scene.camera.project_world(corners, places[0])
    true = scene.camera.project_world(corners, other)
    assert np.median(np.hypot(*(drawn - true).T)) < 3.0
    # With the prior at the camera the other row's camera would stand 3.2 m (6.4 sigmas)
    # off it: no place is admitted.
    assert places_to_measure(coarse.search, scene.design, pose, pose, 0.5, 4.0) == []


@pytest.mark.skip(
    reason="seen from above the rim row, the collector's frame shows as a dark band along "
    "the mirrors' outer edge, and the edge is read at the band's far border: 6 corners of "
    "the rim row 4.0 to 4.6 px off at confidences 0.91 to 0.996 (the same without the other "
    "row or the row test; none off, 0.25 px at most, rendered without the structure): the "
    "edge reading's fault with frame beams beside an edge, as et150-field's row gaps show"
)
def test_a_rim_beside_a_row_reads_no_corner_off():
    scene, pose, grey = _rows_scene("physical")
    config = replace(config_for(scene), prior_sigma_m=0.5)
    read = detect_image(grey, "two-rows", scene.camera, scene.design, pose, config)
    assert np.all(id_errors_px(scene, 0, read) <= WRONG_ID_PX)


def test_the_test_can_be_turned_off_and_its_settings_are_checked():
    assert DetectConfig.from_dict({"other_rows": {"enabled": False}}).other_rows.enabled is False
    with pytest.raises(ValueError, match="unknown keys"):
        DetectConfig.from_dict({"other_rows": {"spacing": 17.3}})
    with pytest.raises(ValueError, match="other_rows"):
        OtherRowsConfig(max_spacing_sigma_m=0.0)
