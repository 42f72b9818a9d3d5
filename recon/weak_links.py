"""Weakly linked parts of an adjusted block: how well the data fix each part against the rest.

A block can be connected and still not fix where one part of it sits against the rest:
on a lawnmower flight with two images left out, three images at one end of the collector
shared 8 corners with the rest, all seen by one of the three, in two clusters 40 mm
across at the top edge of that image. Its rays fix that image's pose only weakly (a
hinge about the line through the clusters), and the scale of the three about that
image's centre not at all; the adjustment, started from the true poses, came to the same
folded minimum as from the priors (52 mm corner RMS), with 0.16 px of residual.

The test here is exact for a given part: move the part's cameras by a small similarity of
the world, let every point follow at least cost (the reduced camera system has the points
eliminated), and the cost's curvature along the 7 motions is the information the data
hold about the part's place, ``Y^T S Y`` (Y the motions, S the reduced camera matrix).
The candidate parts are the pieces the view graph falls into when the edges between
images sharing few points are cut; the information, not the count, decides.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import connected_components
from scipy.spatial.transform import Rotation

from detect.settings import FromTable
from recon import schur_lm
from recon.bundle import BundleConfig, BundleResult
from recon.bundle_problem import build_problem, left_jacobian
from recon.schur_system import _dense_symmetric, _reduced, normal_equations
from recon.tracks import Tracks

log = logging.getLogger(__name__)

UNBOUNDED_MM = 1e6  # a sigma beyond this (a kilometre) is reported as unbounded (inf)


@dataclass(frozen=True)
class WeakLinkConfig(FromTable):
    """Options of the weak-link test (``[reconstruction.weak_links]``)."""

    TABLE: ClassVar[str] = "weak link config"

    enabled: bool = True  # test the adjusted block's parts
    # a part whose own corners the data place against the rest less surely than this
    # (largest 1-sigma displacement of one of them) is weakly linked; a good link on the
    # bench flights is 0.01 to 0.3 mm
    max_sigma_mm: float = 2.0
    # ... or whose rotation against the rest is less sure than this (1 sigma): the whole
    # part's canting would carry it
    max_rotation_mrad: float = 0.5
    # leave a weakly linked part's images out and adjust again (else only report it)
    leave_out: bool = True
    max_left_out: int = 3  # parts left out at most, one a pass (each pass adjusts again)
    # candidate parts: pieces of the view graph with the edges of images sharing fewer
    # than each of these many corners cut
    cut_points: tuple[int, ...] = (2, 4, 8, 16, 32)
    max_parts: int = 64  # candidates evaluated at most (the smallest first)


@dataclass(frozen=True)
class PartLink:
    """How well the data place one part of the block against the rest.

    Attributes
    ----------
    images : tuple of int
        Tracks image indices of the part.
    own_points : int
        Points seen (by inlier observations) in the part's images only.
    shared_points : int
        Points seen both in the part and outside it: the link.
    sigma_mm : float
        Largest 1-sigma displacement of an own point along the part's least determined
        motion against the rest, mm (inf when a motion is not determined at all).
    sigma_rotation_mrad : float
        1-sigma of the part's rotation against the rest about its worst axis, mrad.
    sigma_scale_ppm : float
        1-sigma of the part's scale against the rest, parts per million.
    weak : bool
        Beyond the config's limits.
    """

    images: tuple[int, ...]
    own_points: int
    shared_points: int
    sigma_mm: float
    sigma_rotation_mrad: float
    sigma_scale_ppm: float
    weak: bool

    def as_dict(self, image_names: tuple[str, ...]) -> dict:
        """Give the part as report.json's plain values (inf stays inf: json_safe nulls it)."""
        return {
            "images": [image_names[i] for i in self.images],
            "own_corners": self.own_points,
            "shared_corners": self.shared_points,
            "sigma_mm": self.sigma_mm,
            "sigma_rotation_mrad": self.sigma_rotation_mrad,
            "sigma_scale_ppm": self.sigma_scale_ppm,
            "weak": self.weak,
        }


def part_links(
    tracks: Tracks,
    result: BundleResult,
    bundle_config: BundleConfig,
    metres_per_unit: float,
    config: WeakLinkConfig | None = None,
) -> list[PartLink]:
    """Give the candidate parts of an adjusted block with how well each is placed.

    Parameters
    ----------
    tracks : Tracks
        The tracks ``result`` was adjusted on.
    result : BundleResult
        A successful adjustment (its inliers, poses, points and variance factor).
    bundle_config : BundleConfig
        The adjustment's options (refined intrinsics are left free here).
    metres_per_unit : float
        Scale of the adjustment's world (the frame fit's), for the sigmas in mm.
    config : WeakLinkConfig, optional

    Returns
    -------
    list of PartLink
        Worst placed first; empty when the view graph does not fall apart at any cut.
    """
    config = config or WeakLinkConfig()
    use = result.inlier & result.point_valid[tracks.point_index]
    candidates = _candidate_parts(tracks, use, config)
    if not candidates:
        return []
    problem = build_problem(
        result.camera, tracks, result.cams_from_world, result.points_world, use, bundle_config
    )
    if 6 * problem.n_cams > bundle_config.covariance_max_params:
        # the dense reduced matrix, as for the covariance; a banded test is not written
        log.warning("weak links not tested: %d images are too many", problem.n_cams)
        return []
    s_cam = _camera_information(problem)
    slot_of = {int(img): k for k, img in enumerate(problem.image_slots)}
    sigma0_sq = result.variance_factor if np.isfinite(result.variance_factor) else 1.0
    seen_in = _images_per_point(tracks, use)
    out = []
    for part in candidates:
        slots = np.array([slot_of[i] for i in part if i in slot_of], int)
        inside = np.isin(tracks.image_index[use], list(part))
        pts_in = np.unique(tracks.point_index[use][inside])
        own = pts_in[[seen_in[p] <= set(part) for p in pts_in]]
        shared = len(pts_in) - len(own)
        if len(own) == 0 or len(slots) == 0:
            continue  # nothing measured depends on the part alone
        own_xyz = result.points_world[own]
        centre = own_xyz.mean(axis=0)
        motions = _similarity_motions(problem, slots, centre)  # (6 C, 7)
        information = motions.T @ s_cam @ motions / sigma0_sq
        cov = _inverse_psd(information)
        sigma_mm = _largest_displacement(cov, own_xyz - centre) * 1e3 * metres_per_unit
        rot = np.sqrt(max(np.linalg.eigvalsh(cov[3:6, 3:6])[-1], 0.0)) * 1e3
        scale = np.sqrt(max(cov[6, 6], 0.0)) * 1e6
        sigma_mm, rot, scale = (
            v if v < UNBOUNDED_MM else float("inf") for v in (sigma_mm, rot, scale)
        )
        weak = bool(sigma_mm > config.max_sigma_mm or rot > config.max_rotation_mrad)
        out.append(PartLink(tuple(sorted(part)), len(own), shared, sigma_mm, rot, scale, weak))
    out.sort(key=lambda p: -p.sigma_mm)
    return out


def _candidate_parts(tracks: Tracks, use: np.ndarray, config: WeakLinkConfig) -> list[frozenset]:
    """Give the pieces (sets of image indices) the view graph falls into at each cut.

    The largest piece of each cut is the rest; the others are candidates, smallest first.
    """
    img, pt = tracks.image_index[use], tracks.point_index[use]
    incidence = sparse.csr_matrix(
        (np.ones(len(img)), (img, pt)), shape=(tracks.n_images, tracks.n_points)
    )
    shared = (incidence @ incidence.T).toarray()
    np.fill_diagonal(shared, 0)
    posed = np.flatnonzero(np.bincount(img, minlength=tracks.n_images) > 0)
    found: set[frozenset] = set()
    for cut in config.cut_points:
        graph = sparse.csr_matrix(shared[np.ix_(posed, posed)] >= cut)
        n, label = connected_components(graph, directed=False)
        if n < 2:
            continue
        sizes = np.bincount(label, weights=incidence[posed].sum(axis=1).A1)
        for k in range(n):
            if k != int(np.argmax(sizes)):
                found.add(frozenset(int(i) for i in posed[label == k]))
    return sorted(found, key=len)[: config.max_parts]


def _images_per_point(tracks: Tracks, use: np.ndarray) -> list[set[int]]:
    """Give the set of images observing each point (inlier observations only)."""
    out: list[set[int]] = [set() for _ in range(tracks.n_points)]
    for i, p in zip(tracks.image_index[use], tracks.point_index[use], strict=True):
        out[p].add(int(i))
    return out


def _camera_information(problem) -> np.ndarray:
    """Give the reduced camera matrix S (6 C, 6 C), points and intrinsics eliminated.

    In the problem's camera-slot order, unweighted by the variance factor. No gauge: S has
    the block's 7 similarity motions in its null space.
    """
    layout = schur_lm.schur_layout(
        problem.cam_of_obs,
        problem.pt_of_obs,
        problem.n_cams,
        len(problem.point_ids),
        len(problem.intrinsics),
    )
    res, jac = problem.linearize(problem.x0, True)
    b_pt = problem.gauge_basis.reshape(len(problem.point_ids), 3, 7)
    nrm = normal_equations(layout, jac, res, b_pt, np.zeros(7))
    v_inv = np.linalg.inv(nrm.v)
    full = _dense_symmetric(layout, _reduced(layout, nrm, np.linalg.cholesky(v_inv), 0.0, True))
    c, n_i = problem.n_cams, len(problem.intrinsics)
    n6 = 6 * c
    order = (6 * layout.rank[:, None] + np.arange(6)).reshape(-1)  # slot -> row of K
    cam = full[np.ix_(order, order)]
    if n_i:  # refined intrinsics move freely with the part: eliminate them too
        ci = full[np.ix_(order, np.arange(n6, n6 + n_i))]
        ii = full[n6 : n6 + n_i, n6 : n6 + n_i]
        cam = cam - ci @ np.linalg.pinv(ii) @ ci.T
    return cam


def _similarity_motions(problem, slots: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """Give the pose increments (6 C, 7) of the cameras ``slots`` under a world similarity.

    Columns: translation (3, world units), rotation about ``centre`` (3, rad), scale about
    it (1); the other cameras stay. Through ``X' = X + dt + dw x (X - c) + ds (X - c)``,
    a camera ``X_c = R X + t`` keeps its image when ``R' = R exp(-[dw]x)`` and
    ``t' = (1 + ds) t - R (dt - dw x c - ds c)``; its rotation vector moves by
    ``J_l(w)^-1 (-R dw)`` (the left Jacobian the adjustment differentiates through).
    """
    poses = problem.split(problem.x0)[0]  # (C, 6)
    out = np.zeros((6 * problem.n_cams, 7))
    jl = left_jacobian(poses[slots, :3])
    rot = Rotation.from_rotvec(poses[slots, :3]).as_matrix()
    t = poses[slots, 3:]
    for a, (s, r, j) in enumerate(zip(slots, rot, jl, strict=True)):
        rows = slice(6 * s, 6 * s + 6)
        d_rot = np.zeros((3, 7))
        d_rot[:, 3:6] = np.linalg.solve(j, -r)
        d_t = np.zeros((3, 7))
        d_t[:, 0:3] = -r
        d_t[:, 3:6] = -r @ _skew(centre)  # -R (-(dw x c)) = R (dw x c) = -R [c]x dw
        d_t[:, 6] = t[a] + r @ centre
        out[rows] = np.vstack([d_rot, d_t])
    return out


def _skew(v: np.ndarray) -> np.ndarray:
    """Give the cross-product matrix (3, 3) of v (3,)."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _inverse_psd(information: np.ndarray) -> np.ndarray:
    """Give the inverse (n, n) of a symmetric PSD matrix; undetermined directions ~infinite.

    Scaled to unit diagonal first, so a motion is called undetermined by its conditioning,
    not by its units (metres against radians).
    """
    d = np.sqrt(np.maximum(np.diag(information), 1e-300))
    w, v = np.linalg.eigh(information / np.outer(d, d))
    w = np.maximum(w, 1e-14 * max(w[-1], 1e-300))
    return (v / w) @ v.T / np.outer(d, d)


def _largest_displacement(cov: np.ndarray, offsets: np.ndarray) -> float:
    """Give the largest 1-sigma displacement of points at ``offsets`` (Q, 3) from the centre.

    A point at offset o moves by ``A(o) m`` under the similarity ``m`` (7,), with
    ``A(o) = [I, -[o]x, o]``; its 1-sigma is ``sqrt(trace(A cov A^T))``.
    """
    q = len(offsets)
    a = np.zeros((q, 3, 7))
    a[:, :, :3] = np.eye(3)
    a[:, 0, 4], a[:, 0, 5] = offsets[:, 2], -offsets[:, 1]
    a[:, 1, 3], a[:, 1, 5] = -offsets[:, 2], offsets[:, 0]
    a[:, 2, 3], a[:, 2, 4] = offsets[:, 1], -offsets[:, 0]
    a[:, :, 6] = offsets
    var = np.einsum("qij,jk,qik->q", a, cov, a)
    return float(np.sqrt(max(var.max(), 0.0)))
