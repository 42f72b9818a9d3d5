"""The coarse pose search against rendered truth, and its parts against exact answers."""

from __future__ import annotations

import functools

import cv2
import numpy as np
import pytest
from detect_fixtures import small_scene

from detect.preprocess import edge_distance_map, grey_from_bytes
from recon.camera import Camera
from recon.chamfer_fit import (
    _Batch,
    _DistanceMap,
    _Model,
    _refine,
    _refine_many,
    _residual_jacobian,
)
from recon.coarse_pose import (
    CoarseConfig,
    _apart_px,
    _box_count,
    _Spectra,
    _starts,
    coarse_pose,
)
from recon.column_check import column_pitch_m, shifted
from recon.transforms import Rigid3
from scenes.scene import render_image


@functools.lru_cache(maxsize=1)
def _scene():
    # A smaller camera than the detection tests' (1200 x 900): the search runs on it whole.
    camera = {"width": 1200, "height": 900, "fx": 940.0, "fy": 940.0}
    return small_scene(3, camera=camera, noise=0.01, shot_noise=0.01, supersample=2)


@functools.lru_cache(maxsize=2)
def _grey(index: int):
    return grey_from_bytes(render_image(_scene(), index), f"view {index}")


def _reduced_view(index: int):
    """Give the scene, the view's true pose, the reduced camera and its distance map."""
    scene, grey = _scene(), _grey(index)
    truth = scene.cam_from_world[index]
    camera = scene.camera.scaled(grey.factor)
    vanishing = camera.matrix() @ truth.rotation[:, 1]
    return scene, truth, camera, _DistanceMap(edge_distance_map(grey.reduced, 30.0, vanishing))


def _corner_error_px(camera: Camera, design, pose: Rigid3, truth: Rigid3) -> float:
    """Median full-resolution distance (px) of the corners, after the best column shift."""
    corners = design.corners_m().reshape(-1, 3)
    uv_true = camera.project_world(corners, truth)
    pitch = column_pitch_m(design)
    return min(
        float(np.median(np.linalg.norm(camera.project_world(corners, shifted(pose, k, pitch))
                                       - uv_true, axis=1)))
        for k in (-1, 0, 1)
    )  # fmt: skip


def _perturbed(truth: Rigid3, shift_m: np.ndarray, turn_deg: np.ndarray) -> Rigid3:
    """The true pose with the camera moved ``shift_m`` (world) and turned ``turn_deg``."""
    centre = truth.centre() + shift_m
    rotation = Rigid3.from_rotvec(np.radians(turn_deg), np.zeros(3)).rotation @ truth.rotation
    return Rigid3(rotation, -rotation @ centre)


@pytest.mark.parametrize(
    ("shift_m", "turn_deg"),
    [((0.15, -0.1, 0.2), (1.5, -1.0, 0.5)), ((-0.2, 0.15, -0.25), (-1.0, 2.0, -1.5))],
)
def test_perturbed_prior_is_brought_to_the_true_pose(shift_m, turn_deg):
    scene, grey = _scene(), _grey(0)
    truth = scene.cam_from_world[0]
    prior = _perturbed(truth, np.array(shift_m), np.array(turn_deg))
    result = coarse_pose(grey.reduced, grey.factor, scene.camera, scene.design, prior)
    assert result.pose is not None, result.message
    # Two-sided: the prior is far outside the first measuring pass's 30 px window, the
    # coarse pose well inside it.
    assert _corner_error_px(scene.camera, scene.design, prior, truth) > 30.0
    assert _corner_error_px(scene.camera, scene.design, result.pose, truth) < 2.0


def test_refinement_keeps_the_true_pose_and_recovers_a_small_offset():
    scene, truth, camera, dmap = _reduced_view(1)
    model = _Model.of(scene.design, 8)
    start = _perturbed(truth, np.array([0.03, -0.02, 0.04]), np.array([0.3, -0.2, 0.2]))
    refined, cost_px = _refine(camera, start, model, dmap, 12.0)
    at_truth, truth_cost_px = _refine(camera, truth, model, dmap, 12.0)
    assert _corner_error_px(scene.camera, scene.design, start, truth) > 8.0
    assert _corner_error_px(scene.camera, scene.design, refined, truth) < 1.0
    assert _corner_error_px(scene.camera, scene.design, at_truth, truth) < 1.0
    # The rendered edges lie within a reduced pixel or so of the model's.
    assert 0.05 < cost_px < 1.5
    assert truth_cost_px < 1.5


def test_analytic_jacobian_matches_finite_differences():
    camera = Camera(640, 480, 520.0, 515.0, 321.0, 238.0, k1=-0.05, k2=0.02, p1=1e-3, p2=-5e-4)
    rng = np.random.default_rng(7)
    points_cam = np.column_stack(
        [rng.uniform(-1.5, 1.5, 200), rng.uniform(-1.0, 1.0, 200), rng.uniform(3.0, 5.0, 200)]
    )
    along = rng.random(200) < 0.5
    # Smooth maps, well below the cap, so central differences of the bilinear samples
    # follow the function's own slope.
    v, u = np.mgrid[0:480, 0:640].astype(np.float32)
    maps = np.stack([10 + 4 * np.sin(u / 37) * np.cos(v / 29), 12 + 3 * np.cos(u / 41 + v / 53)])
    dmap = _DistanceMap(maps.astype(np.float32))
    x = np.array([0.01, -0.015, 0.02, 0.05, -0.04, 0.1])
    batch = _Batch(points_cam.T[None], along[None], np.ones((1, 200), bool))

    def residuals(x: np.ndarray) -> np.ndarray:
        return _residual_jacobian(camera, batch, dmap, 30.0, x[None])[0][0]

    jac = _residual_jacobian(camera, batch, dmap, 30.0, x[None])[1][0].T
    numeric = np.empty_like(jac)
    for k in range(6):
        step = np.zeros(6)
        step[k] = 1e-4 if k < 3 else 1e-3
        numeric[:, k] = (residuals(x + step) - residuals(x - step)) / (2 * step[k])
    scale = np.abs(numeric).max(axis=0)
    assert np.all(scale > 1.0)  # every parameter moves the residuals
    assert np.all(np.abs(jac - numeric).max(axis=0) < 0.03 * scale)


def test_features_are_split_by_their_direction_against_the_axis():
    image = np.full((200, 300), 160, np.uint8)
    image[99:101, 20:280] = 60  # a gap along the axis (x here)
    image[20:180, 149:151] = 60  # and one across it
    # The axis's vanishing point at infinity along x.
    along_px, across_px = edge_distance_map(image, 20.0, np.array([1.0, 0.0, 0.0]))
    assert along_px[100, 60] == 0.0 and along_px[40, 150] >= 15.0
    assert across_px[40, 150] == 0.0 and across_px[100, 60] >= 15.0
    assert along_px.max() <= 20.0


@pytest.mark.parametrize("sigma_m", [0.1, 0.4])
def test_starts_cover_the_prior_depth_error_in_scale_steps(sigma_m):
    scene = _scene()
    prior = scene.prior_cam_from_world[0]
    model = _Model.of(scene.design, 4)
    config = CoarseConfig(prior_sigma_m=sigma_m)
    depth = float(np.median(prior.apply(model.points_m)[:, 2]))
    starts = _starts(prior, model, config)
    scales = np.array([depth / np.median(s.apply(model.points_m)[:, 2]) for s in starts])
    steps = np.log(scales) / np.log(config.scale_step)
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-9)
    # The prior's own scale first, in every turn; each scale in every turn.
    n_turns = len(config.roll_deg)
    np.testing.assert_allclose(scales[:n_turns], 1.0)
    assert len(starts) == n_turns * len(np.unique(np.round(steps)))
    # Out to the camera moved 2 sigmas back and in, to within half a step, no further.
    reach = config.depth_sigmas * sigma_m
    half_step = np.sqrt(config.scale_step)
    for scale, bound in (
        (scales.min(), depth / (depth + reach)),
        (scales.max(), depth / (depth - reach)),
    ):
        assert bound / half_step <= scale <= bound * half_step


def test_basins_compare_only_the_points_in_the_picture():
    scene = _scene()
    camera = scene.camera.scaled(0.5)
    truth = scene.cam_from_world[0]
    model = _Model.of(scene.design, 8)
    assert _apart_px(camera, truth, truth, model) == 0.0
    # Turned by 1 mrad about the camera's y axis: about fx / 1000 px apart in the picture.
    turned = Rigid3.from_rotvec(np.array([0.0, 1e-3, 0.0]), np.zeros(3)) * truth
    assert 0.8 * camera.fx / 1000 < _apart_px(camera, truth, turned, model) < 1.2 * camera.fx / 1000
    # A pose that shows none of the model has nothing to compare.
    away = Rigid3(np.eye(3), np.array([0.0, 0.0, -100.0])) * truth
    assert _apart_px(camera, away, truth, model) == float("inf")


def test_refining_in_a_batch_gives_each_pose_as_alone():
    scene, truth, camera, dmap = _reduced_view(1)
    model = _Model.of(scene.design, 4)
    starts = [
        truth,
        _perturbed(truth, np.array([0.03, -0.02, 0.04]), np.array([0.3, -0.2, 0.2])),
        _perturbed(truth, np.array([-0.2, 0.1, 0.3]), np.array([1.0, 1.0, 0.0])),
    ]
    # The fits stop after different numbers of steps: none may hold up or move another.
    together = _refine_many(camera, starts, model, dmap, 12.0, 6)
    for start, (pose, cost_px) in zip(starts, together, strict=True):
        alone, alone_cost_px = _refine(camera, start, model, dmap, 12.0, 6)
        assert cost_px == pytest.approx(alone_cost_px, rel=1e-9)
        np.testing.assert_allclose(pose.rotation, alone.rotation, atol=1e-10)
        np.testing.assert_allclose(pose.translation, alone.translation, atol=1e-10)
    # Two-sided: the perturbed starts did move.
    assert np.linalg.norm(together[2][0].centre() - starts[2].centre()) > 0.05


def test_shared_spectra_correlate_as_match_template_on_cap_padded_maps():
    rng = np.random.default_rng(3)
    cap = 7.0
    maps = np.minimum(rng.uniform(0, 10, (2, 60, 80)), cap).astype(np.float32)
    spectra = _Spectra(maps, cap)
    cases = (
        ((25, 40), (-20, -30), (101, 141)),
        ((50, 31), (10, 5), (101, 141)),
        ((12, 90), (-5, -50), (101, 141)),
        # The translation search's window: as large as the picture, about a model twice
        # as large (a shorter circle than picture + impulse), and one whose window lies
        # before the picture (the impulse folded round the circle).
        ((120, 160), (-60, -80), (61, 81)),
        ((200, 170), (-100, -85), (61, 81)),
    )
    outside_seen = False
    for size, top_left, shape in cases:
        impulses = np.zeros((2, *size), np.float32)
        impulses[:, rng.integers(0, size[0], 40), rng.integers(0, size[1], 40)] = 1.0
        window = np.full((2, size[0] + shape[0] - 1, size[1] + shape[1] - 1), cap, np.float32)
        # The maps where the window covers them, the cap elsewhere.
        y0, x0 = top_left
        ya, xa = max(y0, 0), max(x0, 0)
        yb, xb = min(y0 + window.shape[1], 60), min(x0 + window.shape[2], 80)
        window[:, ya - y0 : yb - y0, xa - x0 : xb - x0] = maps[:, ya:yb, xa:xb]
        expected = sum(cv2.matchTemplate(window[k], impulses[k], cv2.TM_CCORR) for k in range(2))
        got = spectra.correlate(impulses, top_left, shape)
        # Shifts that put none of the impulses in the picture are not given.
        inside = _box_count(impulses.sum(axis=0), (-y0, 60 - y0), (-x0, 80 - x0), shape) > 0
        assert inside.sum() > 100
        outside_seen |= bool((~inside).any())
        np.testing.assert_allclose(got[inside], expected[inside], rtol=1e-4, atol=1e-3)
    assert outside_seen  # some cases have shifts that the correlation need not give
