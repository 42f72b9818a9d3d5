"""Observations to corners in the trough frame, against a scene's truth."""

from __future__ import annotations

import numpy as np
import pytest

from detect.observations import Observations
from recon.analysis import analyse
from recon.analysis.score import score_against_truth
from recon.gap_pairs import GapPairConfig
from recon.pipeline import PipelineConfig, ReconstructionError, reconstruct_from_observations
from recon.transforms import umeyama
from scenes.config import load_scene
from scenes.observe import truth_observations
from scenes.scene import build_scene, truth_dict


@pytest.fixture(scope="module")
def orbit():
    # The ET-150 orbit's geometry (16 views), no rendering needed: truth gives the pixels.
    config, folder = load_scene("et150-orbit")
    scene = build_scene(config, folder)
    return scene, truth_dict(scene)


def _errors_mm(scene, reconstruction):
    true = scene.facets.corners_m().reshape(*reconstruction.corners_trough_m.shape)
    ok = np.all(np.isfinite(reconstruction.corners_trough_m), axis=-1)
    found, truth = reconstruction.corners_trough_m[ok], true[ok]
    sim = umeyama(found, truth)
    return 1e3 * np.linalg.norm(sim.apply(found) - truth, axis=1), ok


def test_noise_free_is_exact_up_to_the_frame(orbit):
    scene, truth = orbit
    obs = truth_observations(truth)
    priors = dict(zip(scene.image_names, scene.prior_cam_from_world, strict=True))
    # The adjustment alone is exact; the narrow gaps' chains hold the design's lengths in
    # the fitted frame, whose scale is the design fit's (about 1e-5 off here): microns.
    adjusted = PipelineConfig(gaps=GapPairConfig(enabled=False))
    errors, ok = _errors_mm(
        scene, reconstruct_from_observations(obs, scene.camera, scene.design, priors, adjusted)
    )
    assert ok.sum() == 112  # every corner of the module is seen by at least two views
    assert errors.max() < 1e-3  # 1e-6 m
    rec = reconstruct_from_observations(obs, scene.camera, scene.design, priors)
    errors, ok = _errors_mm(scene, rec)
    assert ok.sum() == 112 and rec.stats["gaps"]["chains"] == 8
    assert errors.max() < 0.02
    assert rec.reprojection_rms_px < 1e-6
    assert rec.stats["colmap_check"]["corner_rms_difference_mm"] < 0.1
    assert not rec.skipped_images
    # Poses come back in the trough frame: near the truth, to the frame fit's bias.
    for pose, true in zip(rec.cams_from_trough, scene.cam_from_world, strict=True):
        assert np.linalg.norm(pose.centre() - true.centre()) < 0.05


def test_noise_free_analysis_is_exact_and_its_sigmas_floored(orbit):
    scene, truth = orbit
    obs = truth_observations(truth)
    priors = dict(zip(scene.image_names, scene.prior_cam_from_world, strict=True))
    for config in (PipelineConfig(), PipelineConfig(gaps=GapPairConfig(enabled=False))):
        rec = reconstruct_from_observations(obs, scene.camera, scene.design, priors, config)
        analysis = analyse(rec)
        score = score_against_truth(analysis, rec, truth)
        assert max(score["canting_rmse_mrad"].values()) < 0.01
        assert all(abs(g - 1.0) < 0.01 for g in score["canting_gain"].values())
        # Exact pixels give a variance factor near 0: the sigmas are the covariance
        # floor's (0.02 px), not 1e-12 mrad (which once made the torsion fit singular).
        sigma = analysis.canting_sigma_mrad[..., :2]
        assert np.all(np.isfinite(sigma)) and sigma.min() > 1e-3 and sigma.max() < 0.1
        assert np.isfinite(analysis.module.torsion_mrad_per_m)


def test_noisy_corners_within_bands_and_sigmas_honest(orbit):
    scene, truth = orbit
    obs = truth_observations(truth, 0.3, np.random.default_rng(11))
    rec = reconstruct_from_observations(obs, scene.camera, scene.design)
    errors, ok = _errors_mm(scene, rec)
    rms = np.sqrt(np.mean(errors**2))
    # 0.3 px at about 4.5 mm/px over 16 views: a fraction of a millimetre, never zero.
    assert 0.05 < rms < 1.5
    # residual length of 0.3 px per axis: 0.42 px, a little less for the fitted parameters
    assert 0.35 < rec.reprojection_rms_px < 0.43
    sigma = rec.corner_sigma_mm()[ok]
    ratio = rms / np.sqrt(np.mean(sigma**2))
    assert 0.5 < ratio < 2.0
    check = rec.stats["colmap_check"]
    assert check["success"] and check["corner_rms_difference_mm"] < 0.1


def test_no_observations_is_a_reasoned_failure(orbit):
    scene, _ = orbit
    with pytest.raises(ReconstructionError, match="no facet corners"):
        reconstruct_from_observations(Observations.empty(("a.jpg",)), scene.camera, scene.design)


def test_ids_outside_the_design_are_ignored(orbit):
    scene, truth = orbit
    obs = truth_observations(truth)
    row, col = obs.row.copy(), obs.col.copy()
    row[:3] = scene.design.n_rows + 5  # a detector's stray id
    col[3:5] = -1
    bad = Observations(
        obs.image_names,
        obs.image_index,
        row,
        col,
        obs.corner,
        obs.uv_px,
        obs.confidence,
        obs.method,
    )
    rec = reconstruct_from_observations(bad, scene.camera, scene.design)
    errors, ok = _errors_mm(scene, rec)
    assert ok.sum() == 112 and errors.max() < 0.02  # the chains' microns (test above)
    assert len(rec.observations) == len(obs) - 5
