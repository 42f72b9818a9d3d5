"""Views of randomised surveys that gave wrong ids: kept, each as it was found.

A fuzz campaign (168 random scenes, 498 views with the drone's prior: heights, headings,
tilts, tracking angles, suns, priors and collector lengths drawn at random; pictures at
half the 20 MP camera's resolution) found these. Each scene is written out as drawn, and
one view of it is rendered and detected with its prior. Each must give no wrong id: its
corners right, or the image skipped for the reason it states.
"""

from __future__ import annotations

import logging
import re

import numpy as np

from detect.preprocess import grey_from_bytes
from recon.detect_image import detect_image
from scenes.config import scene_from_dict
from scenes.scene import WRONG_ID_PX, build_scene, corner_truth, id_errors_px, render_image

_CAMERA = {  # et150-orbit's camera at half resolution
    "width": 2736,
    "height": 1824,
    "fx": 1824.0,
    "fy": 1824.0,
    "cx": 1370.65,
    "cy": 909.3,
    "k1": -0.012,
    "k2": 0.009,
    "p1": 0.0004,
    "p2": -0.0003,
    "k3": -0.002,
}
_ERRORS = {  # the presets' facet errors
    "canting_sigma_mrad": [1.0, 1.5, 0.3],
    "offset_sigma_mm": [1.0, 1.0, 1.5],
    "bending_sigma": 0.005,
    "slope_sigma_mrad": 1.5,
}

# Three modules seen obliquely from beside the middle one, the prior 2.4 m off along the
# collector: its end module was poorly shown, and the grid a module along (which leaves
# that module unlabelled) explained more edges than the true one: 105 wrong ids at
# confidences up to 0.99.
MODULE_OFF = {
    "name": "survey-module-off",
    "design": "et150",
    "modules": 3,
    "seed": 898119,
    "errors": _ERRORS,
    "flight": {
        "pattern": "oblique",
        "views": 16,
        "altitude_m": [14.35, 14.96],
        "radius_m": 4.94,
        "pitch_deg": 33.5,
        "yaw_deg": 90.0,
        "look_jitter_m": 0.073,
        "prior_position_sigma_m": 3.19,
        "prior_angle_sigma_deg": 1.25,
    },
    "camera": _CAMERA,
    "conditions": {
        "sun_elevation_deg": 55.9,
        "sun_azimuth_deg": 50.7,
        "tracking_angle_deg": -46.5,
        "soiling": 0.15,
        "vignetting": 0.408,
        "blur_px": 1.01,
        "noise": 0.0185,
        "shot_noise": 0.021,
        "jpeg_quality": 95,
    },
}

# One module straight down from 16 m, tilted 47 degrees towards the camera's side: the
# grid was placed one facet row across the aperture (30 wrong ids, 134 to 175 px off, at
# confidences to 0.94) while the column test alone moved the grid, along the collector.
ROW_OFF = {
    "name": "survey-row-off",
    "design": "et150",
    "seed": 993166,
    "errors": _ERRORS,
    "flight": {
        "pattern": "lawnmower",
        "views": 16,
        "altitude_m": [15.73, 15.77],
        "passes_x_m": [-2.53, 2.8, 2.24],
        "yaw_deg": 0.0,
        "look_jitter_m": 0.136,
        "prior_position_sigma_m": 1.34,
        "prior_angle_sigma_deg": 1.41,
    },
    "camera": _CAMERA,
    "conditions": {
        "sun_elevation_deg": 37.5,
        "sun_azimuth_deg": -7.8,
        "tracking_angle_deg": 46.7,
        "soiling": 0.242,
        "clouds": 0.039,
        "vignetting": 0.21,
        "blur_px": 0.89,
        "motion_blur_px": 0.42,
        "motion_blur_deg": 156.1,
        "noise": 0.029,
        "shot_noise": 0.0199,
        "jpeg_quality": 90,
    },
}

# One module from 26 to 33 m up and 20 m aside (facets some 90 px long at this
# resolution): the whole pose settled 22 px off, and 44 corners were reported there,
# consistent with it (PnP RMS 0.72 px): every id wrong.
FAR_OFF = {
    "name": "survey-far-off",
    "design": "et150",
    "seed": 57958,
    "errors": _ERRORS,
    "flight": {
        "pattern": "lawnmower",
        "views": 16,
        "altitude_m": [26.55, 33.43],
        "passes_x_m": [-2.1],
        "yaw_deg": 90.0,
        "look_jitter_m": 0.042,
        "prior_position_sigma_m": 2.93,
        "prior_angle_sigma_deg": 3.64,
    },
    "camera": _CAMERA,
    "conditions": {
        "sun_elevation_deg": 79.8,
        "sun_azimuth_deg": -127.4,
        "tracking_angle_deg": -34.2,
        "soiling": 0.183,
        "vignetting": 0.443,
        "blur_px": 0.77,
        "motion_blur_px": 1.44,
        "motion_blur_deg": 123.7,
        "noise": 0.0202,
        "shot_noise": 0.026,
        "jpeg_quality": 88,
    },
}


# Two modules seen nearly edge on from 29 m, tracked at -42 degrees: the grid a row across
# (its camera 9 m lower) explains more of the edges (154 against 109) than the true grid,
# which is read right (102 corners). A row test that took the better-scored row labelling
# gave 89 ids wrong at confidences to 0.99.
EDGE_ON = {
    "name": "survey-edge-on",
    "design": "et150",
    "modules": 2,
    "seed": 311290,
    "errors": _ERRORS,
    "flight": {
        "pattern": "lawnmower",
        "views": 16,
        "altitude_m": [28.89, 28.89],
        "passes_x_m": [0.38],
        "pitch_deg": 17.4,
        "yaw_deg": 99.9,
        "look_jitter_m": 0.271,
        "prior_position_sigma_m": 2.98,
        "prior_angle_sigma_deg": 1.56,
    },
    "camera": _CAMERA,
    "conditions": {
        "sun_elevation_deg": 42.7,
        "sun_azimuth_deg": 91.3,
        "tracking_angle_deg": -42.4,
        "soiling": 0.124,
        "vignetting": 0.336,
        "blur_px": 0.67,
        "noise": 0.027,
        "shot_noise": 0.0115,
        "jpeg_quality": 80,
    },
}

# Three modules straight down from 33 m, the next collector row either side: the grid was
# read on the next row, its camera 14.9 m across from the drone's (31 ids wrong, 1011 px
# off, at confidences to 0.91).
NEXT_ROW = {
    "name": "survey-next-row",
    "design": "et150",
    "modules": 3,
    "seed": 421380,
    "errors": _ERRORS,
    "flight": {
        "pattern": "lawnmower",
        "views": 16,
        "altitude_m": [32.57, 33.5],
        "passes_x_m": [-3.43],
        "pitch_deg": 0.4,
        "yaw_deg": 38.0,
        "look_jitter_m": 0.105,
        "prior_position_sigma_m": 1.26,
        "prior_angle_sigma_deg": 0.72,
    },
    "camera": _CAMERA,
    "conditions": {
        "sun_elevation_deg": 23.0,
        "sun_azimuth_deg": -152.5,
        "tracking_angle_deg": -19.3,
        "soiling": 0.061,
        "vignetting": 0.125,
        "blur_px": 0.94,
        "noise": 0.0136,
        "shot_noise": 0.0188,
        "jpeg_quality": 92,
        "neighbour_rows": 1,
    },
}


# Two modules seen obliquely from 20 m, the next collector row either side, the prior
# 7.7 m off across the rows: about as far from the collector's camera as from the next
# row's (8.2 m). The grid was read on a corner of the next row at the picture's edge, its
# camera 9.2 m across from the drone's (3 prior sigmas of 3 m, within the four allowed):
# 21 ids wrong, 1000 px off, at confidences to 0.99. (Fitted with the whole row beside it,
# read too, the two cameras stand 9.8 and 7.6 m from the drone's.)
PRIOR_MIDWAY = {
    "name": "survey-prior-midway",
    "design": "et150",
    "modules": 2,
    "seed": 174972,
    "errors": _ERRORS,
    "flight": {
        "pattern": "oblique",
        "views": 16,
        "altitude_m": [18.61, 24.02],
        "radius_m": 19.56,
        "pitch_deg": 39.6,
        "yaw_deg": 141.8,
        "look_jitter_m": 0.19,
        "prior_position_sigma_m": 4.63,
        "prior_angle_sigma_deg": 0.66,
    },
    "camera": _CAMERA,
    "conditions": {
        "sun_elevation_deg": 40.5,
        "sun_azimuth_deg": 50.7,
        "tracking_angle_deg": 18.1,
        "soiling": 0.193,
        "vignetting": 0.125,
        "blur_px": 0.85,
        "noise": 0.0159,
        "shot_noise": 0.0335,
        "jpeg_quality": 89,
        "neighbour_rows": 1,
    },
}


def _detect(data: dict, view: int):
    scene = build_scene(scene_from_dict(data))
    grey = grey_from_bytes(render_image(scene, view), scene.image_names[view])
    result = detect_image(
        grey, scene.image_names[view], scene.camera, scene.design,
        scene.prior_cam_from_world[view],
    )  # fmt: skip
    return scene, result


def _wrong(scene, view: int, result) -> int:
    if not len(result.observations):
        return 0
    return int(np.sum(~(id_errors_px(scene, view, result) <= WRONG_ID_PX)))


def test_a_collector_a_module_off_is_not_taken(caplog):
    caplog.set_level(logging.ERROR)
    scene, result = _detect(MODULE_OFF, 8)
    # The view shows 17 of the 21 columns. The grid a module along now pays for the
    # module it leaves unlabelled, and the true one is taken (124 corners, all right); an
    # image the column test left ambiguous instead would be safe too (a flight settles it:
    # recon.tied_ids).
    visible = sum(c["visible"] for c in corner_truth(scene, 8))
    assert visible > 250  # 262
    assert _wrong(scene, 8, result) == 0
    assert result.skipped.startswith("column offset ambiguous") or len(result.observations) >= 100


def test_a_steeply_tracked_trough_straight_down_read_a_row_across_is_skipped():
    scene, result = _detect(ROW_OFF, 5)
    # The row test (recon.row_check) finds the true grid, a row across from the one
    # measured, better supported, and the image is skipped; without it, 30 corners were
    # reported, every id wrong. (Taken, the true grid gave 72 corners of the 82 visible,
    # all right; taking a row across is not safe: see the row test.)
    visible = sum(c["visible"] for c in corner_truth(scene, 5))
    assert visible == 82
    assert _wrong(scene, 5, result) == 0
    assert result.skipped.startswith("row labelling disputed: the grid +1 row across")


def test_a_far_oblique_view_is_not_read_off_its_edges():
    scene, result = _detect(FAR_OFF, 9)
    # The best labelling the column test scores shows 48 % of the edges it predicts: the
    # grid is not confirmed, and the image is skipped. Reading it (112 corners visible)
    # is open.
    assert _wrong(scene, 9, result) == 0
    assert result.skipped.startswith("grid not confirmed: the best column offset shows 4")


def test_a_trough_seen_edge_on_keeps_the_rows_it_reads():
    scene, result = _detect(EDGE_ON, 3)
    assert _wrong(scene, 3, result) == 0
    assert not result.skipped, result.skipped
    assert 95 <= len(result.observations) <= sum(c["visible"] for c in corner_truth(scene, 3))


def test_a_grid_read_on_the_next_collector_row_is_not_taken():
    scene, result = _detect(NEXT_ROW, 0)
    assert _wrong(scene, 0, result) == 0
    assert result.skipped.startswith("the grid found puts the camera 14.9 m"), result.skipped
    assert result.skipped.endswith("another collector row?")


def test_a_prior_midway_between_two_rows_is_refused(caplog):
    caplog.set_level(logging.ERROR)
    scene, result = _detect(PRIOR_MIDWAY, 11)
    # The other-row test (recon.other_rows) reads the collector itself, the whole row in
    # the picture, 17.2 m across from the corner read (the field's 17.3 m); the prior does
    # not favour the corner's row.
    assert _wrong(scene, 11, result) == 0
    match = re.match(r"another collector row ([\d.]+) m across", result.skipped)
    assert match, result.skipped
    assert abs(float(match.group(1)) - 17.3) < 1.0
