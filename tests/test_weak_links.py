"""Weakly linked parts of a block, against the lawnmower flight's truth (no rendering).

Without IMG_0001 and IMG_0013, the three images at the collector's start (0000, 0014,
0015) share 8 corners with the rest, all seen by 0000 alone, in two clusters at its top
edge: the data do not fix that end's place (its scale about 0000's centre not at all),
and before the weak-link test it came out folded 28 mrad, 25 mm corner RMS from truth
pixels with 0.1 px of noise.
"""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest
from scipy import sparse

import recon.pipeline
from detect.observations import Observations
from recon.analysis import AnalysisConfig, analyse
from recon.analysis.score import score_against_truth
from recon.block import BlockConfig, reconstruct_block
from recon.bundle import BundleConfig
from recon.bundle_problem import build_problem
from recon.pipeline import PipelineConfig, design_points, reconstruct_from_observations
from recon.report.report_html import report_html
from recon.report.report_json import report_json_text
from recon.schur_system import _inverse_holding_nulls
from recon.tracks import tracks_from_observations
from recon.weak_links import (
    PartLink,
    WeakLinkConfig,
    _articulation_points,
    _camera_information,
    _similarity_motions,
)
from scenes.config import load_scene
from scenes.observe import truth_observations
from scenes.scene import build_scene, truth_dict

END = ("IMG_0000.jpg", "IMG_0014.jpg", "IMG_0015.jpg")  # the weakly linked end


@pytest.fixture(scope="module")
def lawnmower():
    config, folder = load_scene("et150-lawnmower")
    scene = build_scene(config, folder)
    priors = dict(zip(scene.image_names, scene.prior_cam_from_world, strict=True))
    return scene, truth_dict(scene), priors


def _names(obs: Observations) -> np.ndarray:
    return np.array([obs.image_names[i] for i in obs.image_index])


def _without_link(obs: Observations, link_corners: int, rng: np.random.Generator):
    """Give the observations without 0013 and with 0001 cut down to a thin link.

    0001 keeps its views of the end's corners and ``link_corners`` of the corners the
    rest sees (0: 0001 out altogether).
    """
    names = _names(obs)
    keys = np.stack([obs.row, obs.col, obs.corner], axis=1)
    end = np.isin(names, END)
    rest = ~end & ~np.isin(names, ["IMG_0001.jpg", "IMG_0013.jpg"])
    end_keys = {tuple(k) for k in keys[end]}
    rest_keys = {tuple(k) for k in keys[rest]}
    keep = end | rest
    if link_corners:
        in_0001 = np.flatnonzero(names == "IMG_0001.jpg")
        in_end = np.array([tuple(keys[j]) in end_keys for j in in_0001])
        in_rest = np.array([tuple(keys[j]) in rest_keys for j in in_0001])
        keep[in_0001[in_end & ~in_rest]] = True
        keep[rng.choice(in_0001[in_rest & ~in_end], link_corners, replace=False)] = True
    return obs.subset(keep)


def _run(lawnmower, obs, weak_links: WeakLinkConfig | None = None, report: bool = False):
    scene, truth, priors = lawnmower
    block = BlockConfig(weak_links=weak_links or WeakLinkConfig())
    config = PipelineConfig(block=block, colmap_check=False)
    rec = reconstruct_from_observations(obs, scene.camera, scene.design, priors, config)
    analysis = analyse(rec, AnalysisConfig())
    score = score_against_truth(analysis, rec, truth)
    if report:
        return rec, score, json.loads(report_json_text(rec, analysis)), report_html(rec, analysis)
    return rec, score


def test_an_end_the_data_do_not_place_is_left_out_and_reported(lawnmower):
    _, truth, _ = lawnmower
    obs = _without_link(truth_observations(truth, 0.1, np.random.default_rng(1)), 0, None)
    rec, score, report, page = _run(lawnmower, obs, report=True)
    links = rec.stats["weak_links"]
    assert [p["images"] for p in links["left_out"]] == [list(END)]
    assert report["summary"]["images_weakly_linked"]["left_out"] == list(END)
    assert report["adjustment"]["weak_links"]["left_out"][0]["sigma_with_scale_mm"] is None
    assert "left out: IMG_0000.jpg, IMG_0014.jpg, IMG_0015.jpg" in page
    part = links["left_out"][0]
    assert part["shared_corners"] == 8
    assert part["sigma_with_scale_mm"] == np.inf  # its scale about 0000's centre is free
    assert part["sigma_mm"] > 100.0  # and with the scale held, a hinge
    assert part["sigma_rotation_mrad"] > 20.0
    skipped = {s["image"]: s["reason"] for s in rec.skipped_images}
    assert set(END) <= set(skipped)
    assert all(skipped[n].startswith("weakly linked") for n in END)
    # the rest is measured as well as the whole flight is (0.65 mm, 0.27 / 0.26 mrad
    # with the end in and 0001 too); folded, it was 25 mm and 6.2 / 3.4 mrad
    assert 0.3 < score["corners_rms_mm"] < 1.2
    assert 0.1 < score["canting_rmse_mrad"]["x"] < 0.5
    assert 0.1 < score["canting_rmse_mrad"]["y"] < 0.5
    assert 240 < rec.n_corners_reconstructed < 300  # the end's own corners are not measured
    assert rec.stats["corner_sigma_mm"]["beyond_limit"] == 0
    assert 0.3 < rec.stats["corner_sigma_mm"]["max"] < 3.0


def test_only_reporting_keeps_the_end_and_says_so(lawnmower, caplog):
    _, truth, _ = lawnmower
    obs = _without_link(truth_observations(truth, 0.1, np.random.default_rng(1)), 0, None)
    with caplog.at_level(logging.WARNING, logger="recon.pipeline"):
        rec, _ = _run(lawnmower, obs, WeakLinkConfig(leave_out=False))
    links = rec.stats["weak_links"]
    assert links["left_out"] == []
    assert [p["images"] for p in links["weakly_linked_kept"]] == [list(END)]
    assert not any(s["image"] in END for s in rec.skipped_images)
    # the fold kept, the frame fit takes the end's corners as outliers, and says so
    assert 40 < rec.stats["frame_fit"]["outliers"] < 100
    # and the end's corners are far less sure than the rest (the hinge is weak, not null)
    assert rec.stats["corner_sigma_mm"]["beyond_limit"] > 40
    assert rec.stats["corner_sigma_mm"]["max"] > 50.0
    said = " ".join(r.getMessage() for r in caplog.records)
    assert "weakly linked" in said and "frame fit took" in said


def test_a_thin_link_the_data_fix_is_kept(lawnmower):
    # 0001 back with its views of the end and 12 corners of the rest: weak, determined
    _, truth, _ = lawnmower
    rng = np.random.default_rng(2)
    obs = _without_link(truth_observations(truth, 0.1, rng), 12, rng)
    rec, score = _run(lawnmower, obs)
    links = rec.stats["weak_links"]
    assert links["left_out"] == [] and links["weakly_linked_kept"] == []
    worst = links["worst_kept"]
    assert set(worst["images"]) == {*END, "IMG_0001.jpg"}
    assert 0.5 < worst["sigma_mm"] < 3.0
    assert 0.05 < worst["sigma_rotation_mrad"] < 0.5
    assert 0.3 < score["corners_rms_mm"] < 1.2
    assert 0.1 < score["canting_rmse_mrad"]["x"] < 0.5
    assert rec.n_corners_reconstructed > 320


def test_the_motions_of_the_whole_block_cost_nothing(lawnmower):
    # Moving every camera by a similarity of the world (the points following) leaves
    # every ray as it was: the reduced camera matrix must not see it, to rounding.
    scene, truth, priors = lawnmower
    obs = truth_observations(truth, 0.1, np.random.default_rng(3))
    tracks = tracks_from_observations(obs)
    known = design_points(scene.design, tracks)
    poses = [priors.get(n) for n in tracks.image_names]
    result = reconstruct_block(scene.camera, tracks, poses, known, BlockConfig())
    problem = build_problem(
        result.camera, tracks, result.cams_from_world, result.points_world, result.inlier,
        BundleConfig(),
    )  # fmt: skip
    s_cam = _camera_information(problem).s_cam
    every = np.arange(problem.n_cams)
    motions = _similarity_motions(problem, every, np.array([1.0, 18.0, 0.5]))
    information = motions.T @ s_cam @ motions
    # against one image's own motions (held by the others): many orders above
    one = _similarity_motions(problem, every[:1], np.array([1.0, 18.0, 0.5]))
    held = np.diag(one.T @ s_cam @ one)
    assert np.all(np.abs(np.diag(information)) < 1e-7 * held)


def test_images_tied_through_one_image_keep_the_design_scale_and_honest_sigmas(lawnmower):
    # Without 0001, 0005, 0011 and 0013 the end is left out as before, and two more
    # parts hang on one image each: 0006-0008 on 0009, 0002 and 0012 on 0003. Their
    # scale about that image's centre moves no ray: it stays where the start (PnP on
    # the design's corners) put it, and the covariance holds it there (it was a
    # kilometre of sigma at every corner, rounding noise of a singular inverse).
    _, truth, _ = lawnmower
    obs = truth_observations(truth, 0.1, np.random.default_rng(4))
    gone = ["IMG_0001.jpg", "IMG_0005.jpg", "IMG_0011.jpg", "IMG_0013.jpg"]
    obs = obs.subset(~np.isin(_names(obs), gone))
    rec, score = _run(lawnmower, obs)
    links = rec.stats["weak_links"]
    assert [p["images"] for p in links["left_out"]] == [list(END)]
    scale_parts = {tuple(p["images"]) for p in links["scale_from_design"]}
    hung = {("IMG_0006.jpg", "IMG_0007.jpg", "IMG_0008.jpg"), ("IMG_0002.jpg", "IMG_0012.jpg")}
    assert hung <= scale_parts
    assert all(p["sigma_with_scale_mm"] > 100.0 for p in links["scale_from_design"])
    assert all(0.3 < p["sigma_mm"] < 2.0 for p in links["scale_from_design"])
    sigma = rec.corner_sigma_mm()
    assert 0.5 < np.nanmedian(sigma) < 3.0 and np.nanmax(sigma) < 6.0
    assert 0.5 < score["corners_rms_mm"] < 2.0
    assert 0.15 < score["canting_rmse_mrad"]["x"] < 0.7
    assert 0.15 < score["canting_rmse_mrad"]["y"] < 0.7
    assert 0.5 < score["canting_z_score_rms"] < 1.5


def test_articulation_images_of_a_view_graph():
    # a triangle 0-1-2, a tail 2-3-4, and 5-6 apart: 2 and 3 each split their piece
    edges = [(0, 1), (1, 2), (0, 2), (2, 3), (3, 4), (5, 6)]
    rows, cols = np.array(edges).T
    graph = sparse.csr_matrix((np.ones(12), (np.r_[rows, cols], np.r_[cols, rows])), shape=(7, 7))
    assert _articulation_points(graph) == [2, 3]
    # a long chain (deeper than Python's recursion limit): every inner image
    n = 3000
    chain = sparse.diags([np.ones(n - 1), np.ones(n - 1)], [-1, 1], format="csr")
    assert _articulation_points(chain) == list(range(1, n - 1))


def test_the_reduced_inverse_holds_only_true_nulls():
    # a bordered (indefinite) matrix as the covariance inverts: regular, it is inverted
    # as it is; with a null motion besides, a generalised inverse (that motion held, in
    # the unit-diagonal metric), where a plain inverse gave rounding noise
    rng = np.random.default_rng(0)
    a = rng.normal(size=(12, 12))
    spd = a @ a.T + np.diag(np.r_[np.full(6, 1e6), np.ones(6)])  # units far apart
    border = rng.normal(size=(12, 2))
    k = np.block([[spd, border], [border.T, np.zeros((2, 2))]])
    assert np.allclose(_inverse_holding_nulls(k), np.linalg.inv(k))
    null = np.linalg.svd(border.T)[2][-1]  # a motion the constraints allow
    projector = np.eye(12) - np.outer(null, null)
    singular = k.copy()
    singular[:12, :12] = projector @ spd @ projector  # which the data do not see
    held = _inverse_holding_nulls(singular)
    assert np.allclose(singular @ held @ singular, singular, atol=1e-6 * np.abs(singular).max())
    assert np.allclose(held, held.T)
    # a generalised inverse of the size of the regular one's, not rounding noise (1e16)
    assert 1e-3 < np.abs(held).max() / np.abs(np.linalg.inv(k)).max() < 1e3


def test_a_part_whose_rest_cannot_stand_alone_is_kept_and_reported(lawnmower, monkeypatch):
    # Declared unplaced, all images but one: without them nothing can be adjusted, so
    # the flight is kept whole, the part reported as kept, not left out.
    _, truth, _ = lawnmower
    obs = truth_observations(truth, 0.1, np.random.default_rng(5))
    part = PartLink(tuple(range(1, 16)), 300, 10, np.inf, np.inf, np.inf, np.inf, "not_placed")
    monkeypatch.setattr(recon.pipeline, "part_links", lambda *args: [part])
    rec, score = _run(lawnmower, obs)
    links = rec.stats["weak_links"]
    assert links["left_out"] == []
    assert len(links["weakly_linked_kept"]) == 1
    assert not rec.skipped_images
    assert 0.3 < score["corners_rms_mm"] < 1.2
