"""The camera model against OpenCV, and its file formats."""

from __future__ import annotations

import json
import re

import cv2
import numpy as np
import pytest

from recon.camera import Camera, camera_from_dict, load_camera, save_camera
from recon.checks import InputError
from recon.transforms import Rigid3

DRONE = Camera(5472, 3648, 3650.0, 3641.0, 2730.2, 1830.7, -0.12, 0.09, 0.001, -0.0007, -0.02)


def _points(rng, n=2000):
    return rng.uniform([-4, -3, 6], [4, 3, 14], (n, 3))


def test_project_agrees_with_opencv():
    rng = np.random.default_rng(1)
    points = _points(rng)
    pose = Rigid3.from_rotvec([0.1, -0.2, 0.3], [0.5, 0.2, 1.0])
    ours = DRONE.project_world(points, pose)
    theirs, _ = cv2.projectPoints(
        points, pose.rotvec(), pose.translation, DRONE.matrix(), DRONE.dist_coeffs()
    )
    assert np.max(np.abs(ours - theirs.reshape(-1, 2))) < 1e-9


def test_project_jacobian_against_central_differences():
    rng = np.random.default_rng(4)
    points_cam = _points(rng, 200)
    points_cam = points_cam[DRONE.in_field_of_view(points_cam)]
    jac = DRONE.project_jacobian(points_cam)
    step = 1e-6
    for axis in range(3):
        d = np.zeros(3)
        d[axis] = step
        numeric = (DRONE.project(points_cam + d) - DRONE.project(points_cam - d)) / (2 * step)
        assert np.max(np.abs(jac[:, :, axis] - numeric)) < 1e-4  # px/m, of about 400
    assert np.max(np.abs(jac)) > 100.0


def test_unproject_inverts_project():
    rng = np.random.default_rng(2)
    points_cam = _points(rng)
    points_cam = points_cam[DRONE.in_field_of_view(points_cam)]
    rays = DRONE.unproject(DRONE.project(points_cam))
    expected = points_cam / np.linalg.norm(points_cam, axis=1, keepdims=True)
    assert np.max(np.abs(rays - expected)) < 1e-12


def test_undistort_pixels_agrees_with_opencv():
    rng = np.random.default_rng(3)
    uv = rng.uniform([0, 0], [DRONE.width - 1, DRONE.height - 1], (500, 2))
    ours = DRONE.undistort_pixels(uv)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-14)
    theirs = cv2.undistortPoints(
        uv.reshape(-1, 1, 2),
        DRONE.matrix(),
        DRONE.dist_coeffs(),
        P=DRONE.matrix(),
        criteria=criteria,
    ).reshape(-1, 2)
    assert np.max(np.abs(ours - theirs)) < 1e-6


def test_field_of_view_drops_points_that_fold_back():
    # NOTES.md: with these coefficients, points beyond r = 2.1 project back inside the image.
    camera = Camera(5472, 3648, 3650.0, 3650.0, 2735.5, 1823.5, -0.12, 0.09, 0.0, 0.0, -0.02)
    far = np.array([[2.25, 0.0, 1.0]])
    uv = camera.project(far)
    assert camera.in_image(uv)[0], "the test point should fold back into the image"
    assert not camera.in_field_of_view(far)[0]
    near = np.array([[0.3, 0.2, 1.0]])
    assert camera.in_field_of_view(near)[0]
    assert 1.6 < camera.fold_radius() < 1.8


def test_scaled_camera_keeps_pixel_centres():
    quarter = DRONE.scaled(0.25)
    rng = np.random.default_rng(4)
    points = _points(rng, 50)
    full = DRONE.project(points)
    small = quarter.project(points)
    assert np.allclose((full + 0.5) * 0.25 - 0.5, small, atol=1e-9)


def test_json_round_trip(tmp_path):
    path = tmp_path / "camera.json"
    save_camera(DRONE, path)
    assert load_camera(path) == DRONE
    assert json.loads(path.read_text())["model"] == "OPENCV"


def test_opencv_yaml(tmp_path):
    path = tmp_path / "calib.yaml"
    storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    storage.write("image_width", DRONE.width)
    storage.write("image_height", DRONE.height)
    storage.write("camera_matrix", DRONE.matrix())
    storage.write("distortion_coefficients", DRONE.dist_coeffs().reshape(1, 5))
    storage.release()
    camera = load_camera(path)
    for name in ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"):
        assert getattr(camera, name) == pytest.approx(getattr(DRONE, name), abs=1e-12)
    assert (camera.width, camera.height) == (DRONE.width, DRONE.height)


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (
            {"model": "FISHEYE", "width": 10, "height": 10, "fx": 1, "fy": 1, "cx": 1, "cy": 1},
            "not supported",
        ),
        ({"width": 10, "height": 10, "fx": 1, "fy": 1, "cx": 1}, "missing keys ['cy']"),
        (
            {"width": 10, "height": 10, "fx": 1, "fy": 1, "cx": 1, "cy": 1, "k9": 0},
            "unknown keys ['k9']",
        ),
        (
            {"width": 10, "height": 10, "fx": -1, "fy": 1, "cx": 1, "cy": 1},
            "focal lengths must be positive",
        ),
    ],
)
def test_bad_camera_names_the_file(data, message):
    with pytest.raises(InputError, match=re.escape("cam.json")) as info:
        camera_from_dict(data, "cam.json")
    assert message in str(info.value)


def test_missing_and_broken_files(tmp_path):
    with pytest.raises(InputError, match=re.escape("camera file not found")):
        load_camera(tmp_path / "nope.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(InputError, match=re.escape("bad.json: not valid JSON")):
        load_camera(bad)
