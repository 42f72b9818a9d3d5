"""Reconstruction plus analysis from pixels: the issue-5 figures through the real recon core.

The observations are the true corner pixels of each preset's views plus Gaussian noise of a
given size (the detector is measured on its own in bench_detect), with the drone's noisy
pose priors; they go through tracks, block adjustment, the frame fit to the design and the
analysis, and the result is scored against the scene's truth.
"""

from __future__ import annotations

import json
import logging
import time

import numpy as np

from recon.analysis import AnalysisConfig, analyse
from recon.analysis.score import score_against_truth
from recon.gap_pairs import GapPairConfig
from recon.pipeline import PipelineConfig, reconstruct_from_observations
from scenes.config import load_scene
from scenes.observe import truth_observations, with_design_gap_widths
from scenes.scene import build_scene, truth_dict

log = logging.getLogger("bench_chain")

PRESETS = ("et150-orbit", "et150-lawnmower", "et150-hard")
PIXEL_NOISE_PX = (0.1, 0.3)
TRIALS = 3


def _flight(preset: str):
    """Give a preset's scene, its truth.json and its noisy pose priors by image name."""
    config, folder = load_scene(preset)
    scene = build_scene(config, folder)
    priors = dict(zip(scene.image_names, scene.prior_cam_from_world, strict=True))
    return scene, truth_dict(scene), priors


def chain_scores(preset: str, noise_px: float, trials: int = TRIALS) -> dict:
    """Give the mean score of ``trials`` noise draws of one preset, pixels to analysis."""
    scene, truth, priors = _flight(preset)
    scores, seconds = [], []
    for trial in range(trials):
        obs = truth_observations(truth, noise_px, np.random.default_rng([trial, 7]))
        start = time.perf_counter()
        rec = reconstruct_from_observations(obs, scene.camera, scene.design, priors)
        analysis = analyse(rec, AnalysisConfig())
        seconds.append(time.perf_counter() - start)
        score = score_against_truth(analysis, rec, truth)
        score["reprojection_rms_px"] = rec.reprojection_rms_px
        score["colmap_corner_rms_difference_mm"] = rec.stats["colmap_check"].get(
            "corner_rms_difference_mm", float("nan")
        )
        scores.append(score)
    out = {}
    for key, value in scores[0].items():
        if isinstance(value, dict):
            out[key] = {k: round(float(np.mean([s[key][k] for s in scores])), 4) for k in value}
        elif isinstance(value, int | float):
            out[key] = round(float(np.mean([s[key] for s in scores])), 5)
    out["seconds"] = round(float(np.mean(seconds)), 2)
    return out


def design_width_scores(preset: str, noise_px: float = 0.1) -> dict:
    """Give canting RMSE (x, y, z) with the narrow gaps' widths the design's, gaps on and off.

    The detector's bias under blur (recon.gap_pairs): truth pixels plus noise, then each
    narrow column gap's width set to the design's about its true centre line.
    """
    scene, truth, priors = _flight(preset)
    obs = truth_observations(truth, noise_px, np.random.default_rng([0, 7]))
    obs = with_design_gap_widths(obs, scene.camera, scene.design, scene.cam_from_world)
    out = {}
    for label, enabled in (("gaps_solved", True), ("as_adjusted", False)):
        pipeline = PipelineConfig(gaps=GapPairConfig(enabled=enabled))
        rec = reconstruct_from_observations(obs, scene.camera, scene.design, priors, pipeline)
        score = score_against_truth(analyse(rec, AnalysisConfig()), rec, truth)
        out[label] = {k: round(v, 4) for k, v in score["canting_rmse_mrad"].items()}
        out[label]["z_score"] = round(score["canting_z_score_rms"], 3)
    return out


def run() -> dict:
    """Give ``chain`` figures per preset and pixel noise, plus the issue-5 keys at 0.1 px."""
    logging.getLogger("recon").setLevel(logging.WARNING)
    table = {}
    for preset in PRESETS:
        for noise in PIXEL_NOISE_PX:
            table.setdefault(preset, {})[f"{noise:g}px"] = chain_scores(preset, noise)
    headline = {p: table[p][f"{PIXEL_NOISE_PX[0]:g}px"] for p in PRESETS}
    return {
        "chain": {"input": "truth pixels + Gaussian noise, noisy priors", "by_noise": table},
        "canting_rmse_mrad": {p: headline[p]["canting_rmse_mrad"] for p in PRESETS},
        "canting_z_score_rms": {p: headline[p]["canting_z_score_rms"] for p in PRESETS},
        "corners_rms_mm": {p: headline[p]["corners_rms_mm"] for p in PRESETS},
        "focal_length_error_mm": {p: headline[p]["focal_length_error_mm"] for p in PRESETS},
        "intercept_error": {p: headline[p]["intercept_error"] for p in PRESETS},
        "chain_input_noise_px": PIXEL_NOISE_PX[0],
        "chain_design_gap_widths": {p: design_width_scores(p) for p in PRESETS},
    }


if __name__ == "__main__":
    logging.basicConfig(level=logging.WARNING)
    print(json.dumps(run(), indent=2))
