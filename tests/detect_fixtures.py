"""Small rendered scenes and their scoring against truth, shared by the detection tests."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from recon.detect_image import DetectConfig
from scenes.config import scene_from_dict
from scenes.scene import Scene, build_scene, corner_truth, is_wrong_id

# The 2 x 3 test trough seen from 2.6-2.9 m by a 1600 x 1200 camera: flat shading, no
# receiver, no noise unless a test adds conditions.
SMALL_SCENE = {
    "name": "detect-test",
    "design": "small",
    "seed": 5,
    "errors": {"canting_sigma_mrad": [1.0, 1.0, 0.3], "offset_sigma_mm": [0.5, 0.5, 0.5]},
    "flight": {
        "pattern": "orbit", "views": 2, "altitude_m": [2.6, 2.8], "radius_m": 0.6,
        "look_jitter_m": 0.05, "prior_position_sigma_m": 0.1, "prior_angle_sigma_deg": 0.5,
    },
    "camera": {"width": 1600, "height": 1200, "fx": 1250.0, "fy": 1250.0, "k1": -0.04, "k2": 0.01},
    "conditions": {
        "shading": "flat", "receiver": False, "supports": False, "noise": 0.0,
        "shot_noise": 0.0, "vignetting": 0.0, "jpeg_quality": 0, "supersample": 4,
    },
}  # fmt: skip


def small_scene(
    seed: int = 5, flight: dict | None = None, camera: dict | None = None, **conditions: object
) -> Scene:
    """Give the small scene with ``conditions`` (and flight, camera settings) over the
    defaults."""
    data = {
        **SMALL_SCENE,
        "seed": seed,
        "flight": {**SMALL_SCENE["flight"], **(flight or {})},
        "camera": {**SMALL_SCENE["camera"], **(camera or {})},
        "conditions": {**SMALL_SCENE["conditions"], **conditions},
    }
    return build_scene(scene_from_dict(data))


def config_for(scene: Scene) -> DetectConfig:
    """Give the default detection settings, with no tone curve to undo for flat shading
    (it renders with a linear one)."""
    config = DetectConfig()
    if scene.config.conditions.shading != "flat":
        return config
    fit = replace(config.corners.edge_fit, gamma=1.0)
    return replace(config, corners=replace(config.corners, edge_fit=fit))


def score(scene: Scene, index: int, observations) -> dict:
    """Give the observations of view ``index`` against its truth.

    Returns
    -------
    dict
        ``errs`` (px, reported visible corners), ``hidden_errs`` (reported corners the truth
        calls hidden), ``confidence`` (of the visible ones), ``wrong`` (ids reported more
        than 3 px from their truth, or not in view), ``visible`` and ``occluded`` counts.
    """
    truth = {(d["row"], d["col"], d["corner"]): d for d in corner_truth(scene, index)}
    errs, hidden, confs, wrong = [], [], [], 0
    for j in range(len(observations)):
        key = (int(observations.row[j]), int(observations.col[j]), int(observations.corner[j]))
        d = truth[key]
        wrong += is_wrong_id(observations.uv_px[j], d["u"], d["v"])
        if d["u"] is None:
            continue
        e = float(np.hypot(observations.uv_px[j, 0] - d["u"], observations.uv_px[j, 1] - d["v"]))
        (errs if d["visible"] else hidden).append(e)
        if d["visible"]:
            confs.append(float(observations.confidence[j]))
    return {
        "errs": np.array(errs),
        "hidden_errs": np.array(hidden),
        "confidence": np.array(confs),
        "wrong": wrong,
        "visible": sum(d["visible"] for d in truth.values()),
        "occluded": sum(d["in_view"] and not d["visible"] for d in truth.values()),
    }
