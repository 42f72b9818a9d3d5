"""Bundle adjustment against ground truth: exact, noisy (two-sided), outliers, degenerate."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from recon_fixtures import SyntheticBlock, module_block, with_noise, with_wrong_ids

from recon.block import reconstruct_block
from recon.bundle import (
    VARIANCE_FLOOR_PX2,
    BundleConfig,
    BundleResult,
    bundle_adjust,
    with_covariance,
)
from recon.bundle_problem import build_problem
from recon.design import load_design
from recon.tracks import build_tracks, tracks_from_observations
from recon.transforms import Rigid3, umeyama


def _blocks() -> dict[str, SyntheticBlock]:
    return {name: module_block(load_design(name), 16) for name in ("small", "et150")}


BLOCKS = _blocks()


def _perturbed(poses: list[Rigid3], rng: np.random.Generator, rad: float, m: float) -> list:
    return [
        Rigid3.from_rotvec(p.rotvec() + rng.normal(0, rad, 3), p.translation + rng.normal(0, m, 3))
        for p in poses
    ]


def _error_m(result: BundleResult, truth: np.ndarray) -> np.ndarray:
    """Give each point's distance from the truth after the best similarity (the gauge)."""
    v = result.point_valid
    sim = umeyama(result.points_world[v], truth[v])
    return np.linalg.norm(sim.apply(result.points_world[v]) - truth[v], axis=1)


@pytest.mark.parametrize("name", ["small", "et150"])
def test_noise_free_adjustment_is_exact(name: str) -> None:
    block = BLOCKS[name]
    rng = np.random.default_rng(10)
    tracks = tracks_from_observations(block.observations)
    start = _perturbed(block.cams_from_world, rng, 0.01, 0.1)
    result = reconstruct_block(block.camera, tracks, start, block.corners_trough_m + 0.01)
    assert result.success, result.message
    assert result.point_valid.all() and result.inlier.all()
    assert _error_m(result, block.corners_trough_m).max() < 1e-6
    assert result.reprojection_rms_px < 1e-6


@pytest.mark.parametrize("name", ["small", "et150"])
def test_noisy_adjustment_within_bands_and_sigma_honest(name: str) -> None:
    block = BLOCKS[name]
    rng = np.random.default_rng(11)
    tracks = tracks_from_observations(with_noise(block.observations, 0.3, rng))
    result = reconstruct_block(block.camera, tracks, None, block.corners_trough_m)
    assert result.success, result.message
    err = _error_m(result, block.corners_trough_m)
    rms_err = np.sqrt(np.mean(err**2))
    sigma = result.sigma_mm()[result.point_valid] / 1000
    rms_sigma = np.sqrt(np.mean(sigma**2))
    # The predicted sigma is the yardstick: a noise-free run would give ~0 (below the
    # floor), a broken adjustment well above it.
    assert 0.6 * rms_sigma < rms_err < 1.6 * rms_sigma
    assert rms_err > 1e-5  # noise really was added
    # 0.3 px per axis: the residual radius RMS is 0.3 sqrt(2) less the parameters' share
    assert 0.30 < result.reprojection_rms_px < 0.43
    assert 0.06 < result.variance_factor < 0.12  # 0.3^2 px^2


def test_noise_free_covariances_are_floored_not_vanishing() -> None:
    # Exact pixels give a variance factor near 0; the covariances take the floor's instead
    # (1e-20 m^2 weighted the analysis's fits by 1e24), the factor itself stays as found.
    block = BLOCKS["small"]
    exact = bundle_adjust(
        block.camera, tracks_from_observations(block.observations), block.cams_from_world,
        block.corners_trough_m,
    )  # fmt: skip
    noisy_tracks = tracks_from_observations(
        with_noise(block.observations, 0.3, np.random.default_rng(14))
    )
    noisy = bundle_adjust(block.camera, noisy_tracks, block.cams_from_world, block.corners_trough_m)
    assert exact.success and noisy.success
    assert exact.variance_factor < 1e-12 < VARIANCE_FLOOR_PX2 < noisy.variance_factor
    v = exact.point_valid & noisy.point_valid
    # The same geometry to first order: covariance in proportion to the variance used.
    ratio = exact.sigma_mm()[v] / noisy.sigma_mm()[v]
    expected = np.sqrt(VARIANCE_FLOOR_PX2 / noisy.variance_factor)
    assert np.allclose(ratio, expected, rtol=0.05)


@pytest.mark.parametrize("solver", ["schur_lm", "scipy"])
def test_covariance_after_the_adjustment_matches_the_one_inside(solver: str) -> None:
    # reconstruct_block adjusts without covariance each round and adds it at the end
    block = BLOCKS["small"]
    rng = np.random.default_rng(13)
    tracks = tracks_from_observations(with_noise(block.observations, 0.3, rng))
    config = BundleConfig(solver=solver)
    inside = bundle_adjust(
        block.camera, tracks, block.cams_from_world, block.corners_trough_m, config
    )
    bare = bundle_adjust(
        block.camera, tracks, block.cams_from_world, block.corners_trough_m,
        replace(config, covariance=False),
    )  # fmt: skip
    assert bare.point_covariance_m2 is None
    after = with_covariance(tracks, bare, config).point_covariance_m2
    v = inside.point_valid
    # the gauge is the solution's points, not the starting ones: equal to first order
    assert np.allclose(after[v], inside.point_covariance_m2[v], rtol=1e-3, atol=1e-12)
    assert with_covariance(tracks, bare, replace(config, covariance=False)) is bare


def test_the_robust_loss_and_pass_order_leave_no_mark() -> None:
    # The outlier limit is set once and rejected observations that fit are re-admitted,
    # and the last pass is plain least squares: every variant ends at one solution.
    block = BLOCKS["et150"]
    rng = np.random.default_rng(14)
    noisy, wrong = with_wrong_ids(with_noise(block.observations, 0.3, rng), 0.02, rng)
    tracks = tracks_from_observations(noisy)
    start = _perturbed(block.cams_from_world, rng, 2e-3, 0.02)
    variants = [("huber", True), ("cauchy", True), ("soft_l1", False), ("arctan", False)]
    results = []
    for loss, first in variants:
        config = BundleConfig(robust_loss=loss, robust_first=first, covariance=False)
        start_points = block.corners_trough_m + 0.005
        results.append(bundle_adjust(block.camera, tracks, start, start_points, config))
    for result in results:
        assert result.success, result.message
        assert np.array_equal(result.inlier, results[0].inlier)
        assert not np.any(result.inlier & wrong)
        assert _error_m(result, results[0].points_world).max() < 1e-7


def test_wrong_ids_are_rejected_and_result_stays_in_band() -> None:
    block = BLOCKS["et150"]
    rng = np.random.default_rng(12)
    clean = with_noise(block.observations, 0.3, rng)
    noisy, wrong = with_wrong_ids(clean, 0.05, rng)
    tracks = tracks_from_observations(noisy)
    result = reconstruct_block(block.camera, tracks, None, block.corners_trough_m)
    assert result.success, result.message
    assert not np.any(result.inlier & wrong)  # every wrong id rejected
    assert np.mean(result.inlier[~wrong]) > 0.97  # few good ones lost
    reference = reconstruct_block(
        block.camera, tracks_from_observations(clean), None, block.corners_trough_m
    )
    err, err_ref = (
        _error_m(result, block.corners_trough_m),
        _error_m(reference, block.corners_trough_m),
    )
    assert np.sqrt(np.mean(err**2)) < 1.3 * np.sqrt(np.mean(err_ref**2))


def test_refines_focal_length_and_k1() -> None:
    block = BLOCKS["small"]
    rng = np.random.default_rng(13)
    tracks = tracks_from_observations(block.observations)
    start = replace(block.camera, fx=block.camera.fx * 1.01, fy=block.camera.fy * 1.01, k1=-0.04)
    config = BundleConfig(refine_intrinsics=("f", "k1"))
    poses = _perturbed(block.cams_from_world, rng, 0.002, 0.01)
    result = bundle_adjust(start, tracks, poses, block.corners_trough_m + 0.001, config)
    assert result.success, result.message
    assert abs(result.camera.fx - block.camera.fx) < 1e-4
    assert abs(result.camera.k1 - block.camera.k1) < 1e-8
    assert _error_m(result, block.corners_trough_m).max() < 1e-6


def test_analytic_jacobian_matches_finite_differences() -> None:
    block = BLOCKS["small"]
    tracks = tracks_from_observations(block.observations)
    config = BundleConfig(refine_intrinsics=("f", "cx", "cy", "k1", "k2"))
    rng = np.random.default_rng(14)
    poses = _perturbed(block.cams_from_world, rng, 0.3, 0.1)  # rotations far from zero
    use = np.ones(len(tracks), bool)
    problem = build_problem(block.camera, tracks, poses, block.corners_trough_m, use, config)
    x = problem.x0
    jac = problem.jacobian(x).toarray()
    step = 1e-6 * np.maximum(1.0, np.abs(x))
    numeric = np.empty_like(jac)
    for k in range(len(x)):
        dx = np.zeros_like(x)
        dx[k] = step[k]
        numeric[:, k] = (problem.residuals(x + dx) - problem.residuals(x - dx)) / (2 * step[k])
    scale = np.abs(numeric).max(axis=0) + 1e-9
    assert np.max(np.abs(jac - numeric) / scale) < 1e-5


def test_degenerate_blocks_fail_with_a_reason() -> None:
    block = BLOCKS["small"]
    tracks = tracks_from_observations(block.observations)
    one = [block.cams_from_world[0]] + [None] * (tracks.n_images - 1)
    result = bundle_adjust(block.camera, tracks, one, block.corners_trough_m)
    assert not result.success and result.message.startswith("one view")
    # no overlap: two images seeing different points
    keys = np.array([[0, 0, 0], [0, 0, 1]])
    apart = build_tracks(("a", "b"), np.array([0, 1]), keys, np.array([[1.0, 1], [2, 2]]))
    result = bundle_adjust(
        block.camera, apart, block.cams_from_world[:2], block.corners_trough_m[:2]
    )
    assert not result.success and result.message.startswith("no overlap")
    # zero baseline: every camera at the same centre, turned
    centre = block.cams_from_world[0].centre()
    spun = []
    for k in range(4):
        rot = (
            Rigid3.from_rotvec([0, 0, 0.3 * k], [0, 0, 0]).rotation
            @ block.cams_from_world[0].rotation
        )
        spun.append(Rigid3(rot, -rot @ centre))
    result = bundle_adjust(block.camera, tracks, spun + [None] * 12, block.corners_trough_m)
    assert not result.success and "collinear cameras or zero baseline" in result.message
    # cameras on a line looking along it at points on that line: parallel rays
    line = [Rigid3(np.eye(3), [0.0, 0.0, -z]) for z in (0.0, 1.0, 2.0)]
    pts = np.array([[0, 0, 10.0], [0, 0, 11.0], [0, 0, 12.0], [0, 0, 13.0]])
    ids = np.repeat(np.arange(4), 3)
    along = build_tracks(("a", "b", "c"), np.tile(np.arange(3), 4), np.stack([ids] * 3, 1),
                         np.full((12, 2), 2000.0))  # fmt: skip
    result = bundle_adjust(block.camera, along, line, pts)
    assert not result.success and "collinear" in result.message
