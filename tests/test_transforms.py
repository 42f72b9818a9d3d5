"""Rigid and similarity transforms, and the Umeyama fit."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from recon.transforms import Rigid3, Sim3, look_at, stack_poses, umeyama


def test_compose_and_invert():
    a_from_b = Rigid3.from_rotvec([0.3, -0.1, 0.2], [1.0, 2.0, 3.0])
    b_from_c = Rigid3.from_rotvec([-0.5, 0.4, 0.0], [0.0, -1.0, 0.5])
    p = np.array([[0.1, 0.2, 0.3], [4.0, -5.0, 6.0]])
    assert np.allclose((a_from_b * b_from_c).apply(p), a_from_b.apply(b_from_c.apply(p)))
    assert np.allclose(a_from_b.inverse().apply(a_from_b.apply(p)), p)
    assert np.allclose(a_from_b.apply(a_from_b.centre()), 0.0)


def test_quaternion_round_trip_and_sign():
    pose = Rigid3.from_rotvec([2.9, 0.4, -0.3], [1, 2, 3])
    q = pose.quat_wxyz()
    assert q[0] >= 0
    assert np.allclose(Rigid3.from_quat_wxyz(q, pose.translation).rotation, pose.rotation)


def test_umeyama_recovers_a_similarity_exactly():
    rng = np.random.default_rng(0)
    source = rng.normal(size=(20, 3))
    truth = Sim3(2.5, Rotation.from_rotvec([0.2, -0.7, 1.1]).as_matrix(), [3.0, -1.0, 0.5])
    fit = umeyama(source, truth.apply(source))
    assert abs(fit.scale - 2.5) < 1e-12
    assert np.allclose(fit.rotation, truth.rotation, atol=1e-12)
    assert np.allclose(fit.translation, truth.translation, atol=1e-12)
    assert np.allclose(fit.inverse().apply(truth.apply(source)), source)


def test_umeyama_rigid_with_noise_has_bounded_error():
    rng = np.random.default_rng(1)
    source = rng.uniform(-3, 3, size=(200, 3))
    truth = Rigid3.from_rotvec([0.1, 0.2, -0.3], [1.0, 0.0, -2.0])
    target = truth.apply(source) + rng.normal(0, 0.01, source.shape)
    fit = umeyama(source, target, with_scale=False)
    angle = np.linalg.norm(Rotation.from_matrix(fit.rotation @ truth.rotation.T).as_rotvec())
    # sigma 1 cm over +-3 m: about 1e-3 rad / sqrt(200) * a few
    assert 1e-6 < angle < 1e-3
    assert fit.scale == 1.0


def test_look_at_points_the_camera():
    centre = np.array([1.0, 2.0, 10.0])
    pose = look_at(centre, np.zeros(3), np.array([0.0, 1.0, 0.0]))
    target_cam = pose.apply(np.zeros(3))
    assert abs(target_cam[0]) < 1e-12 and abs(target_cam[1]) < 1e-12 and target_cam[2] > 0
    assert np.allclose(pose.centre(), centre)
    assert np.allclose(pose.rotation @ pose.rotation.T, np.eye(3))


def test_stack_poses_fills_missing_ones_with_the_identity():
    pose = Rigid3.from_rotvec(np.array([0.1, -0.2, 0.3]), np.array([1.0, 2.0, 3.0]))
    rotations, translations, centres = stack_poses([None, pose, None])
    assert rotations.shape == (3, 3, 3) and translations.shape == centres.shape == (3, 3)
    np.testing.assert_array_equal(rotations[1], pose.rotation)
    np.testing.assert_array_equal(translations[1], pose.translation)
    np.testing.assert_allclose(centres[1], -pose.rotation.T @ pose.translation, atol=1e-12)
    np.testing.assert_array_equal(rotations[[0, 2]], np.stack([np.eye(3)] * 2))
    assert not translations[[0, 2]].any() and not centres[[0, 2]].any()
    assert stack_poses([])[0].shape == (0, 3, 3)
