"""Triangulation and PnP against exact synthetic projections."""

from __future__ import annotations

import numpy as np
import pytest
from recon_fixtures import module_block, with_noise, with_wrong_ids

from recon.camera import Camera
from recon.design import load_design
from recon.tracks import Tracks, build_tracks, tracks_from_observations
from recon.transforms import Rigid3
from recon.triangulate import (
    TriangulationConfig,
    max_ray_angle_deg,
    pnp_pose,
    poses_by_pnp,
    triangulate_dlt,
    triangulate_tracks,
)


def test_tracks_group_by_grid_id_and_drop_ambiguous() -> None:
    keys = np.array([[0, 0, 1], [0, 0, 1], [0, 1, 2], [0, 0, 1], [0, 1, 2]])
    tracks = build_tracks(("a", "b"), np.array([0, 1, 1, 0, 0]), keys, np.zeros((5, 2)))
    assert tracks.n_points == 2
    # (0, 0, 1) twice in image 0: both dropped; the rest kept
    assert sorted(zip(tracks.image_index, tracks.point_index, strict=True)) == [
        (0, 1),
        (1, 0),
        (1, 1),
    ]


def test_noise_free_triangulation_is_exact() -> None:
    block = module_block(load_design("small"))
    tracks = tracks_from_observations(block.observations)
    tri = triangulate_tracks(block.camera, tracks, block.cams_from_world)
    assert tri.valid.all() and tri.inlier.all()
    assert np.abs(tri.points_world - block.corners_trough_m).max() < 1e-9


def test_dlt_of_two_views() -> None:
    point = np.array([0.3, -0.2, 5.0])
    poses = [Rigid3.identity(), Rigid3.from_rotvec([0, 0.1, 0], [-1.0, 0, 0])]
    xy = np.array([(p.apply(point)[:2] / p.apply(point)[2]) for p in poses])
    assert np.abs(triangulate_dlt(poses, xy) - point).max() < 1e-12


def test_gates_drop_a_wrong_observation_and_narrow_rays() -> None:
    block = module_block(load_design("small"))
    obs = block.observations
    uv = obs.uv_px.copy()
    uv[0] += 60.0  # one observation far off
    moved = type(obs)(obs.image_names, obs.image_index, obs.row, obs.col, obs.corner, uv,
                      obs.confidence, obs.method)  # fmt: skip
    tracks = tracks_from_observations(moved)
    tri = triangulate_tracks(block.camera, tracks, block.cams_from_world)
    assert not tri.inlier[0] and tri.inlier[1:].all()
    assert np.abs(tri.points_world - block.corners_trough_m).max() < 1e-9
    # two nearly coincident cameras: rays too narrow, nothing triangulated
    first = block.cams_from_world[0]
    near = [first, Rigid3(first.rotation, first.translation + np.array([1e-4, 0.0, 0.0]))]
    pair = build_tracks(
        ("a", "b"), np.array([0, 1]), np.zeros((2, 3)), np.array([[5.0, 5], [5, 5]])
    )
    assert not triangulate_tracks(block.camera, pair, near).valid.any()


def test_pnp_recovers_poses_from_design_corners() -> None:
    block = module_block(load_design("et150"))
    rng = np.random.default_rng(5)
    tracks = tracks_from_observations(with_noise(block.observations, 0.3, rng))
    poses = poses_by_pnp(
        block.camera, tracks, block.corners_trough_m, np.ones(tracks.n_points, bool)
    )
    for got, true in zip(poses, block.cams_from_world, strict=True):
        assert got is not None
        assert np.linalg.norm(got.centre() - true.centre()) < 0.05  # m, from 10 m or so
    assert pnp_pose(block.camera, np.zeros((3, 3)), np.zeros((3, 2)))[0] is None


def _one_point_at_a_time(
    camera: Camera, tracks: Tracks, poses: list[Rigid3 | None], config: TriangulationConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Give (points, valid, inlier) by the per-point loop the batched code replaced."""
    points = np.full((tracks.n_points, 3), np.nan)
    valid, inlier = np.zeros(tracks.n_points, bool), np.zeros(len(tracks), bool)
    xy = camera.pixel_to_normalised(tracks.uv_px)
    gate = config.max_reprojection_px / max(camera.fx, camera.fy)
    usable = np.array([pose is not None for pose in poses])[tracks.image_index]
    for p in range(tracks.n_points):
        obs = np.flatnonzero((tracks.point_index == p) & usable)
        while len(obs) >= config.min_views:
            views = [poses[i] for i in tracks.image_index[obs]]
            point = triangulate_dlt(views, xy[obs])
            rot, trans = (
                np.stack([v.rotation for v in views]),
                np.stack([v.translation for v in views]),
            )
            for _ in range(config.refine_iterations):
                pc = rot @ point + trans
                if np.any(pc[:, 2] <= 1e-9):
                    break
                d = np.zeros((len(pc), 2, 3))
                d[:, 0, 0] = d[:, 1, 1] = 1.0 / pc[:, 2]
                d[:, :, 2] = -pc[:, :2] / pc[:, 2:3] ** 2
                res = (pc[:, :2] / pc[:, 2:3] - xy[obs]).reshape(-1)
                step = np.linalg.lstsq((d @ rot).reshape(-1, 3), -res, rcond=None)[0]
                point = point + step
                if np.linalg.norm(step) < 1e-12 * (1.0 + np.linalg.norm(point)):
                    break
            pc = rot @ point + trans
            err = np.linalg.norm(pc[:, :2] / pc[:, 2:3] - xy[obs], axis=1)
            if np.any(pc[:, 2] <= 0):
                err = np.where(pc[:, 2] > 0, 0.0, np.inf)
            if np.all(err <= gate):
                if (
                    max_ray_angle_deg(np.stack([v.centre() for v in views]), point)
                    >= config.min_angle_deg
                ):
                    points[p], valid[p], inlier[obs] = point, True, True
                break
            obs = np.delete(obs, int(np.argmax(err)))
    return points, valid, inlier


@pytest.mark.parametrize(
    ("design", "config"),
    [
        ("et150", TriangulationConfig()),
        ("small", TriangulationConfig(max_reprojection_px=1.0, min_angle_deg=10.0)),
    ],
    ids=["et150", "small-strict-gates"],
)
def test_batched_triangulation_matches_one_point_at_a_time(
    design: str, config: TriangulationConfig
) -> None:
    block = module_block(load_design(design))
    rng = np.random.default_rng(6)
    noisy, _ = with_wrong_ids(with_noise(block.observations, 0.5, rng), 0.05, rng)
    tracks = tracks_from_observations(noisy)
    poses = [
        Rigid3.from_rotvec(
            p.rotvec() + rng.normal(0, 3e-3, 3), p.translation + rng.normal(0, 0.05, 3)
        )
        for p in block.cams_from_world
    ]
    poses[3] = None  # an unposed image
    tri = triangulate_tracks(block.camera, tracks, poses, config)
    points, valid, inlier = _one_point_at_a_time(block.camera, tracks, poses, config)
    assert 2 < valid.sum() < tracks.n_points  # the gates did something
    assert np.array_equal(tri.valid, valid) and np.array_equal(tri.inlier, inlier)
    assert np.abs(tri.points_world[valid] - points[valid]).max() < 1e-9


def test_tracks_by_image_gives_each_image_its_observations_in_order():
    image_index = np.array([2, 0, 2, 1, 0, 2])
    keys = np.arange(6)[:, None]
    tracks = build_tracks(("a", "b", "c", "d"), image_index, keys, np.zeros((6, 2)))
    groups = tracks.by_image()
    assert len(groups) == 4
    for i, group in enumerate(groups):
        np.testing.assert_array_equal(group, np.flatnonzero(tracks.image_index == i))
    assert len(groups[3]) == 0


def test_tracks_remember_which_observation_each_entry_is():
    # Observation 1 has no weight and 3, 4 see one id twice in one image: all three drop.
    image_index = np.array([0, 0, 1, 1, 1, 2])
    keys = np.array([[0], [1], [2], [5], [5], [0]])
    uv = np.arange(12.0).reshape(6, 2)
    weight = np.array([1.0, 0.0, 1.0, 1.0, 1.0, 1.0])
    tracks = build_tracks(("a", "b", "c"), image_index, keys, uv, weight)
    np.testing.assert_array_equal(tracks.observation_index, [0, 2, 5])
    np.testing.assert_array_equal(tracks.uv_px, uv[tracks.observation_index])
    sub = tracks.subset(np.array([False, True, True]))
    np.testing.assert_array_equal(sub.observation_index, [2, 5])
