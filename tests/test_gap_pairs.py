"""Corners across narrow column gaps solved from the gap's centre, against a scene's truth."""

from __future__ import annotations

import numpy as np
import pytest

from recon.analysis import AnalysisConfig, analyse
from recon.analysis.score import score_against_truth
from recon.bundle import VARIANCE_FLOOR_PX2
from recon.checks import InputError
from recon.gap_pairs import GapPairConfig, refine_gap_pairs
from recon.job_config import load_job_config
from recon.pipeline import PipelineConfig, reconstruct_from_observations
from recon.transforms import umeyama
from scenes.config import load_scene
from scenes.observe import truth_observations, with_design_gap_widths
from scenes.scene import build_scene, truth_dict


@pytest.fixture(scope="module")
def orbit():
    # The ET-150 orbit's geometry (16 views), no rendering: truth gives the pixels. Its
    # column gaps are 10 mm, about 2 px in these views.
    config, folder = load_scene("et150-orbit")
    scene = build_scene(config, folder)
    return scene, truth_dict(scene)


def _shrunk(scene, obs, gain: float):
    # The corners slide along their true (canted) x edges, as the detector's would.
    return with_design_gap_widths(
        obs, scene.camera, scene.design, scene.cam_from_world, gain, edges_m=_true_corners(scene)
    )


def _true_corners(scene):
    return scene.facets.corners_m().reshape(scene.design.n_rows, scene.design.n_cols, 4, 3)


def _refine(scene, obs, start, variance_factor=1.0, config=None):
    """Solve the chains with the true cameras, every observation of weight 1."""
    cov = np.broadcast_to(1e-6 * np.eye(3), (*start.shape[:3], 3, 3)).copy()
    return refine_gap_pairs(
        scene.camera,
        tuple(scene.cam_from_world),
        obs,
        np.ones(len(obs)),
        start,
        cov,
        scene.design.corners_m(),
        variance_factor,
        config,
    )


def _start(scene):
    true = _true_corners(scene)
    return true, true + np.random.default_rng(3).normal(0.0, 0.003, true.shape)  # 3 mm off


def test_noise_free_gap_centres_give_the_true_corners(orbit):
    scene, truth = orbit
    obs = _shrunk(scene, truth_observations(truth), gain=0.0)
    true, start = _start(scene)
    result = _refine(scene, obs, start)
    assert result.pairs > 600  # 16 views, up to 48 a view (4 rows x 6 gaps x 2 ends)
    assert result.chains == 8 and result.chains_unanchored == 0  # 4 rows x 2 sides, one module
    assert result.refined.all()
    error_mm = 1e3 * np.linalg.norm(result.corners_m - true, axis=-1)
    # Exact but for the edge directions, the design's in the solver and the canted facets'
    # own in the pixels (5 mrad at most: microns).
    assert error_mm.max() < 0.02
    # The widths alone were wrong: the plain adjustment of these pixels is not this close.
    plain = reconstruct_from_observations(
        obs, scene.camera, scene.design, config=PipelineConfig(gaps=GapPairConfig(enabled=False))
    )
    found = plain.corners_trough_m.reshape(-1, 3)
    aligned = umeyama(found, true.reshape(-1, 3)).apply(found)
    assert np.max(1e3 * np.linalg.norm(aligned - true.reshape(-1, 3), axis=1)) > 1.0
    # Noise-free pixels (a variance factor of nothing) keep the lengths: the floor.
    tiny = _refine(scene, obs, start, variance_factor=1e-14)
    assert tiny.chains == 8
    assert np.max(1e3 * np.linalg.norm(tiny.corners_m - true, axis=-1)) < 0.02
    # ... and the covariances the floor's, as the adjustment's are: the same as at the
    # floor itself (the corners' own part of the adjusted covariance scaled alike).
    floor = _refine(scene, obs, start, variance_factor=VARIANCE_FLOOR_PX2)
    np.testing.assert_allclose(tiny.cov_m2, floor.cov_m2, rtol=1e-9, atol=0.0)


def test_lone_observations_count_across_their_x_edge(orbit):
    scene, truth = orbit
    obs = _shrunk(scene, truth_observations(truth), gain=0.0)
    # In every other image the +y side of each column gap goes unobserved: the -y side is
    # then alone at a narrow gap, its place across the gap the design's half width off.
    drop = (obs.image_index % 2 == 0) & np.isin(obs.corner, (0, 1)) & (obs.col > 0)
    obs = obs.subset(~drop)
    true, start = _start(scene)
    result = _refine(scene, obs, start)
    assert 300 < result.pairs < 450 and result.chains == 8
    assert np.max(1e3 * np.linalg.norm(result.corners_m - true, axis=-1)) < 0.02


def test_chain_without_anchor_is_left_as_adjusted(orbit):
    scene, truth = orbit
    obs = truth_observations(truth)
    # Without a module end on either side every observation is paired: the facets could
    # all slide in turn, +y and -y, without changing any gap's centre.
    ends = ((obs.col == 0) & np.isin(obs.corner, (0, 1))) | (
        (obs.col == scene.design.n_cols - 1) & np.isin(obs.corner, (2, 3))
    )
    obs = obs.subset(~ends)
    true = _true_corners(scene)
    true[:, 0, [0, 1]] = np.nan
    true[:, -1, [2, 3]] = np.nan
    result = _refine(scene, obs, true, config=GapPairConfig(max_gap_px=50.0))  # all narrow
    assert result.chains == 0 and result.chains_unanchored == 8
    assert not result.refined.any()
    np.testing.assert_array_equal(result.corners_m, true)
    # Observations read by both pixels anchor a chain: at 1.8 px the gaps of the lower
    # views are wide enough, and every chain is solved, exactly (the pixels are true).
    anchored = _refine(scene, obs, true + 0.002, config=GapPairConfig(max_gap_px=1.8))
    assert anchored.chains == 8 and anchored.chains_unanchored == 0
    assert np.nanmax(1e3 * np.linalg.norm(anchored.corners_m - true, axis=-1)) < 1e-6


def _canting_rmse(rec, truth):
    score = score_against_truth(analyse(rec, AnalysisConfig()), rec, truth)
    return np.array([score["canting_rmse_mrad"][a] for a in "xyz"]), score


def test_noisy_shrunk_widths_canting_recovered_and_sigmas_honest(orbit):
    scene, truth = orbit
    obs = truth_observations(truth, 0.1, np.random.default_rng(5))
    obs = _shrunk(scene, obs, gain=0.0)  # widths all from the prior, as on et150-hard
    priors = dict(zip(scene.image_names, scene.prior_cam_from_world, strict=True))
    off = PipelineConfig(gaps=GapPairConfig(enabled=False))
    plain, _ = _canting_rmse(
        reconstruct_from_observations(obs, scene.camera, scene.design, priors, off), truth
    )
    rec = reconstruct_from_observations(obs, scene.camera, scene.design, priors)
    solved, score = _canting_rmse(rec, truth)
    assert rec.stats["gaps"]["pairs"] > 300 and rec.stats["gaps"]["chains"] == 8
    # 0.1 px of noise on unbiased pixels gives about 0.12 mrad (x and y); the widths of
    # the prior make that 0.33 and 0.45 (seeds 5 and 6), the chains bring it to 0.15.
    assert np.all(plain[:2] > 0.3)
    assert np.all((solved[:2] > 0.05) & (solved[:2] < 0.2))
    assert 0.6 < score["canting_z_score_rms"] < 1.5


def test_gaps_table_is_read_and_checked(tmp_path):
    path = tmp_path / "job.toml"
    path.write_text(
        "[reconstruction]\nfirst_gate_px = 30.0\n[reconstruction.gaps]\nmax_gap_px = 2.0\n"
    )
    config = load_job_config(path)
    assert config.pipeline.gaps.max_gap_px == 2.0
    assert config.pipeline.block.first_gate_px == 30.0
    path.write_text("[reconstruction.gaps]\nmax_gap = 2.0\n")
    with pytest.raises(InputError, match="max_gap"):
        load_job_config(path)
    with pytest.raises(ValueError, match="length_sigma_mm"):
        GapPairConfig(length_sigma_mm=0.0)
