"""An image's labellings a module apart, told apart by the rest of the flight (or not)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from recon_fixtures import project_block

from detect.observations import Observations
from recon.pipeline import reconstruct_from_observations
from recon.tied_ids import TiedIdsConfig, settle
from scenes.config import load_scene
from scenes.observe import truth_observations
from scenes.scene import build_scene, truth_dict

TIED = "IMG_0013.jpg"  # sees columns 0 to 8 of 21; a module (7 columns) on is 7 to 15


@pytest.fixture(scope="module")
def lawnmower():
    # Three ET-150 modules flown in two strips (16 views): truth gives the pixels.
    config, folder = load_scene("et150-lawnmower")
    scene = build_scene(config, folder)
    return scene, truth_dict(scene)


def _split(obs: Observations, name: str) -> tuple[Observations, tuple[Observations, ...]]:
    """Give the block without image ``name``, and that image's corners under its true ids
    and under ids a module (7 columns) on."""
    index = obs.image_names.index(name)
    own = obs.image_index == index
    image = obs.subset(own)
    moved = replace(image, col=image.col + 7)
    moved = moved.subset(moved.col < 21)
    return obs.subset(~own), (moved, image)


def _block(scene, obs: Observations):
    priors = dict(zip(scene.image_names, scene.prior_cam_from_world, strict=True))
    return reconstruct_from_observations(obs, scene.camera, scene.design, priors)


@pytest.mark.parametrize("noise_px", [0.0, 0.1])
def test_the_flight_settles_a_labelling_a_module_off(lawnmower, noise_px):
    # The modules' facets carry their own errors (1 to 1.5 mrad, 1 mm): a module off, the
    # image's corners land on the wrong facets' by that much.
    scene, truth = lawnmower
    rng = np.random.default_rng(4)
    block_obs, alternatives = _split(truth_observations(truth, noise_px, rng), TIED)
    verdict = settle(_block(scene, block_obs), alternatives)
    assert verdict.chosen == 1, verdict.message
    moved_px, right_px = verdict.median_px
    assert right_px < 1e-4 if noise_px == 0 else 0.05 < right_px < 0.2
    assert 0.3 < moved_px < 1.5
    if noise_px > 0:
        # The block's covariances are honest: the right labelling sits at about 1 sigma.
        moved_sigmas, right_sigmas = verdict.median_sigmas
        assert 0.7 < right_sigmas < 1.5 and moved_sigmas > 3.0
    assert "settled" in verdict.message


def test_identical_modules_are_not_settled(lawnmower):
    # Perfect facets: every module's corners are where the design puts them, so a module
    # off fits as well as the truth, and the image stays out.
    scene, _ = lawnmower
    exact = project_block(scene.camera, scene.cam_from_world, scene.design).observations
    noisy = replace(
        exact, uv_px=exact.uv_px + np.random.default_rng(5).normal(0, 0.1, exact.uv_px.shape)
    )
    noisy = replace(noisy, image_names=scene.image_names)
    block_obs, alternatives = _split(noisy, TIED)
    verdict = settle(_block(scene, block_obs), alternatives)
    assert verdict.chosen is None
    ratio = max(verdict.median_px) / min(verdict.median_px)
    assert 1.0 <= ratio < 1.5
    assert "alike" in verdict.message


def test_noise_free_identical_modules_are_not_settled_by_round_off(lawnmower):
    # Both labellings fit to zero: their ratio is round-off, and must not decide.
    scene, _ = lawnmower
    exact = project_block(scene.camera, scene.cam_from_world, scene.design).observations
    block_obs, alternatives = _split(replace(exact, image_names=scene.image_names), TIED)
    verdict = settle(_block(scene, block_obs), alternatives)
    assert verdict.chosen is None
    assert max(verdict.median_px) < 1e-3


def test_labellings_the_block_does_not_hold_are_not_settled(lawnmower):
    # The block has no corner of columns 7 to 15 when the images seeing them are left out.
    scene, truth = lawnmower
    obs = truth_observations(truth, 0.1, np.random.default_rng(6))
    block_obs, alternatives = _split(obs, TIED)
    far = block_obs.subset(block_obs.col < 7)
    verdict = settle(_block(scene, far), alternatives, TiedIdsConfig())
    assert verdict.chosen is None
    assert np.isnan(verdict.median_px[0]) and np.isfinite(verdict.median_px[1])
    assert "do not place" in verdict.message


def test_tied_ids_settings_are_checked():
    with pytest.raises(ValueError, match="min_rival_ratio"):
        TiedIdsConfig(min_rival_ratio=1.0)
    with pytest.raises(ValueError, match="unknown"):
        TiedIdsConfig.from_dict({"min_rival": 2.0})


def test_the_flight_takes_the_settled_labelling_and_adjusts_again(lawnmower):
    from recon.flight import _settle_tied
    from recon.job import ImageResult
    from recon.job_config import JobConfig

    scene, truth = lawnmower
    obs = truth_observations(truth, 0.1, np.random.default_rng(7))
    block_obs, alternatives = _split(obs, TIED)
    first = _block(scene, block_obs)
    skipped = {TIED: "column offset ambiguous"}
    tied = [
        ImageResult(TIED, Observations.empty((TIED,)), skipped[TIED], alternatives=alternatives)
    ]
    priors = dict(zip(scene.image_names, scene.prior_cam_from_world, strict=True))
    joined, rec, skipped = _settle_tied(
        tied, block_obs, first, skipped, scene.camera, priors, JobConfig()
    )
    assert not skipped and rec.stats["tied_ids"] == {"settled": [TIED], "left_out": []}
    assert len(joined) == len(obs)
    index = joined.image_names.index(TIED)
    assert np.array_equal(
        np.sort(joined.col[joined.image_index == index]), np.sort(alternatives[1].col)
    )
    assert TIED in rec.image_names and rec.cams_from_trough[rec.image_names.index(TIED)] is not None


def test_an_image_the_flight_does_not_settle_stays_out_and_says_why(lawnmower):
    from recon.flight import _settle_tied
    from recon.job import ImageResult
    from recon.job_config import JobConfig

    scene, truth = lawnmower
    obs = truth_observations(truth, 0.1, np.random.default_rng(8))
    block_obs, (moved, right) = _split(obs, TIED)
    first = _block(scene, block_obs)
    skipped = {TIED: "column offset ambiguous"}
    # One labelling did not measure: the flight cannot rule it out.
    alternatives = (Observations.empty((TIED,)), right, moved)
    tied = [
        ImageResult(TIED, Observations.empty((TIED,)), skipped[TIED], alternatives=alternatives)
    ]
    priors = dict(zip(scene.image_names, scene.prior_cam_from_world, strict=True))
    joined, rec, skipped = _settle_tied(
        tied, block_obs, first, skipped, scene.camera, priors, JobConfig()
    )
    assert skipped == {TIED: "column offset ambiguous; a tied labelling gave no corners to test"}
    assert rec.stats["tied_ids"] == {"settled": [], "left_out": [TIED]}
    assert len(joined) == len(block_obs) and rec is not first  # stats added, block as it was
    assert np.array_equal(rec.corners_trough_m, first.corners_trough_m, equal_nan=True)


def test_tied_ids_settings_come_from_the_job_file(tmp_path):
    from recon.checks import InputError
    from recon.job_config import load_job_config

    path = tmp_path / "job.toml"
    path.write_text("[reconstruction.tied_ids]\nmin_rival_ratio = 2.5\nenabled = false\n")
    config = load_job_config(path)
    assert config.tied_ids.min_rival_ratio == 2.5 and not config.tied_ids.enabled
    path.write_text("[reconstruction.tied_ids]\nmin_rival = 2.5\n")
    with pytest.raises(InputError, match="min_rival"):
        load_job_config(path)
