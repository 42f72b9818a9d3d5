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
images sharing few points are cut, or when one image is taken out (an image that alone
ties two pieces leaves their scale about its centre free: no ray moves); the
information, not the count, decides. A part whose place the data do not fix is left out
by the pipeline (recon.pipeline); one whose only free motion is such a scale keeps the
design's scale, where the start (PnP on the design's corners) put it, as the whole
block's scale is the design's.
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
from recon.schur_system import normal_equations, reduced_camera_matrix
from recon.tracks import Tracks

log = logging.getLogger(__name__)

NULL_RCOND = 1e-10  # information below this times the largest (unit diagonal): not fixed at all
MIN_OWN_FOR_ROTATION = 3  # own corners from which the part's rotation is a facet's canting
UNBOUNDED_MM = 1e4  # a sigma beyond this (10 m: no place at all) is reported as unbounded (inf)


@dataclass(frozen=True)
class WeakLinkConfig(FromTable):
    """Options of the weak-link test (``[reconstruction.weak_links]``)."""

    TABLE: ClassVar[str] = "weak link config"

    enabled: bool = True  # test the adjusted block's parts
    # a part the data place against the rest less surely than this (largest 1-sigma
    # displacement of a corner it sees) is weakly linked. Lawnmower, truth pixels + 0.1
    # px, the end tied by 0000's 8 corners and 1 / 2 / 3 / 6 / 12 of 0001's: 190-300 /
    # 4.6-290 / 2.3-4.5 / 2.1-2.5 / 1.9 mm, corner RMS 17-84 / 0.8-106 / 0.7-1.8 / 0.7-0.8
    # / 0.7 mm; a good link 0.6-1.7 mm
    max_sigma_mm: float = 5.0
    # ... or whose rotation against the rest is less sure than this (1 sigma), where it
    # alone sees some corners: the canting of its facets would carry it
    max_rotation_mrad: float = 0.5
    # leave a weakly linked part's images out and adjust again (else only report it)
    leave_out: bool = True
    max_left_out: int = 3  # parts left out at most, one a pass (each pass adjusts again)
    # candidate parts: pieces of the view graph with the edges of images sharing fewer
    # than each of these many corners cut
    cut_points: tuple[int, ...] = (2, 4, 8, 16, 32)
    # the parts are judged at no less noise than this, px per unit weight: the
    # adjustment's own variance factor, about 0 on noise-free pixels, would place anything
    min_sigma_px: float = 0.1
    max_parts: int = 256  # candidates evaluated at most (the smallest first)


VERDICTS = ("placed", "scale_from_design", "not_placed")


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
        Largest 1-sigma displacement of a corner the part sees, from the part's motion
        against the rest, mm; a motion the data do not fix at all is held (see
        ``sigma_with_scale_mm``).
    sigma_rotation_mrad : float
        1-sigma of the part's rotation against the rest about its worst axis, mrad.
    sigma_scale_ppm : float
        1-sigma of the part's scale against the rest, parts per million (inf: not fixed).
    sigma_with_scale_mm : float
        As ``sigma_mm`` with every motion free: inf when one is not fixed at all.
    verdict : str
        One of :data:`VERDICTS`: ``placed`` within the config's limits;
        ``scale_from_design``, placed but for its scale (all its link seen by one image
        outside it, or inside: a scale about that image's centre moves no ray), which then
        comes from the design as the whole block's does; ``not_placed``.
    """

    images: tuple[int, ...]
    own_points: int
    shared_points: int
    sigma_mm: float
    sigma_rotation_mrad: float
    sigma_scale_ppm: float
    sigma_with_scale_mm: float
    verdict: str

    @property
    def weak(self) -> bool:
        """Give whether the data do not place the part (its verdict is ``not_placed``)."""
        return self.verdict == "not_placed"

    def as_dict(self, image_names: tuple[str, ...]) -> dict:
        """Give the part as report.json's plain values (inf stays inf: json_safe nulls it)."""
        return {
            "images": [image_names[i] for i in self.images],
            "own_corners": self.own_points,
            "shared_corners": self.shared_points,
            "sigma_mm": self.sigma_mm,
            "sigma_rotation_mrad": self.sigma_rotation_mrad,
            "sigma_scale_ppm": self.sigma_scale_ppm,
            "sigma_with_scale_mm": self.sigma_with_scale_mm,
            "verdict": self.verdict,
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
        Not placed first, then placed but for the scale, each worst first; empty when
        the view graph does not fall apart at any cut or cut image.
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
    info = _camera_information(problem)
    slot_of = {int(img): k for k, img in enumerate(problem.image_slots)}
    sigma0_sq = max(
        result.variance_factor if np.isfinite(result.variance_factor) else 1.0,
        config.min_sigma_px**2,
    )
    seen_in = _images_per_point(tracks, use)
    out = []
    for part in candidates:
        slots = np.array(sorted(slot_of[i] for i in part if i in slot_of), int)
        if len(slots) == 0:
            continue
        obs = np.flatnonzero(np.isin(problem.cam_of_obs, slots))
        pts = np.unique(problem.pt_of_obs[obs])
        own = sum(seen_in[problem.point_ids[q]] <= part for q in pts)
        centre = problem.split(problem.x0)[2][pts].mean(axis=0)
        rows = (6 * slots[:, None] + np.arange(6)).reshape(-1)
        motions = _similarity_motions(problem, slots, centre)[rows]  # (6 |P|, 7)
        information = motions.T @ info.s_cam[np.ix_(rows, rows)] @ motions / sigma0_sq
        response = _point_response(info, problem, obs, slots, motions)[pts]
        offsets = problem.split(problem.x0)[2][pts] - centre
        out.append(
            _verdict(part, own, len(pts) - own, information, response, motions, offsets,
                     1e3 * metres_per_unit, config)
        )  # fmt: skip
    out.sort(key=lambda p: (-VERDICTS.index(p.verdict), -p.sigma_with_scale_mm, -p.sigma_mm))
    return out


def _verdict(
    part: frozenset,
    own: int,
    shared: int,
    information: np.ndarray,
    response: np.ndarray,
    motions: np.ndarray,
    offsets: np.ndarray,
    mm_per_unit: float,
    config: WeakLinkConfig,
) -> PartLink:
    """Give the part's sigmas and verdict from its information (7, 7) about its motion.

    ``response`` (Q, 3, 7) is how each point the part sees follows its motion, ``motions``
    (6 |P|, 7) how its cameras do, ``offsets`` (Q, 3) the points from the centre the
    motions turn about. A motion the data do not fix at all (information 0 to rounding)
    stays where the adjustment's start put it: a scale about one image's centre is then
    the design's (the start is PnP on its corners), as the whole block's scale is; a
    rotation would be the start's canting, not a measurement. A weakly fixed one moves
    with the noise, and counts in the sigmas.
    """
    d = np.sqrt(np.maximum(np.diag(information), 1e-300))
    w, v = np.linalg.eigh(information / np.outer(d, d))
    null = w < NULL_RCOND * max(w[-1], 1e-300)
    cov = (v[:, ~null] / w[~null]) @ v[:, ~null].T / np.outer(d, d)  # the nulls held
    lever = np.sqrt(np.mean(np.sum(offsets**2, axis=1)))
    scale_null = rotation_null = False
    for n in (v[:, null] / d[:, None]).T:
        if np.linalg.norm(motions @ n) < 1e-9 * np.linalg.norm(motions) * np.linalg.norm(n):
            continue  # moves no camera (one image's scale about its own centre)
        turn = np.linalg.norm(n[3:6]) * lever
        if turn > 0.01 * (turn + np.linalg.norm(n[:3]) + abs(n[6]) * lever):
            rotation_null = True
        else:
            scale_null = True
    sigma_mm = _largest_displacement(cov, response) * mm_per_unit
    rot = np.sqrt(max(np.linalg.eigvalsh(cov[3:6, 3:6])[-1], 0.0)) * 1e3
    scale = float("inf") if scale_null else np.sqrt(max(cov[6, 6], 0.0)) * 1e6
    sigma_mm, rot, scale = (x if x < UNBOUNDED_MM else float("inf") for x in (sigma_mm, rot, scale))
    free_mm = float("inf") if scale_null or rotation_null else sigma_mm
    # the rotation carries into canting only where the part alone measures a facet: a
    # part seeing only corners other images hold moves them by sigma_mm at most
    turned = own >= MIN_OWN_FOR_ROTATION and rot > config.max_rotation_mrad
    if rotation_null or sigma_mm > config.max_sigma_mm or turned:
        verdict = "not_placed"
    elif scale_null:
        verdict = "scale_from_design"
    else:
        verdict = "placed"
    return PartLink(tuple(sorted(part)), own, shared, sigma_mm, rot, scale, free_mm, verdict)


def _candidate_parts(tracks: Tracks, use: np.ndarray, config: WeakLinkConfig) -> list[frozenset]:
    """Give the pieces (sets of image indices) the view graph falls into, smallest first.

    At each cut (edges of images sharing fewer corners removed), the graph's pieces, and
    the pieces left when one of its articulation images is taken out (an image that alone
    ties two pieces leaves their relative scale free); the largest piece is the rest.
    """
    img, pt = tracks.image_index[use], tracks.point_index[use]
    incidence = sparse.csr_matrix(
        (np.ones(len(img)), (img, pt)), shape=(tracks.n_images, tracks.n_points)
    )
    posed = np.flatnonzero(np.bincount(img, minlength=tracks.n_images) > 0)
    shared = (incidence[posed] @ incidence[posed].T).tocsr()
    shared.setdiag(0)
    shared.eliminate_zeros()
    size = incidence[posed].sum(axis=1).A1  # observations per image: the rest is largest
    found: set[frozenset] = set()
    for cut in config.cut_points:
        linked = (shared >= cut).astype(np.int8).tocsr()
        for removed in (None, *_articulation_points(linked)):
            keep = np.ones(len(posed), bool)
            if removed is not None:
                keep[removed] = False
            n, label = connected_components(linked[keep][:, keep], directed=False)
            if n < 2:
                continue
            weight = np.bincount(label, weights=size[keep])
            ids = posed[keep]
            for k in range(n):
                if k != int(np.argmax(weight)):
                    found.add(frozenset(int(i) for i in ids[label == k]))
    return sorted(found, key=len)[: config.max_parts]


def _articulation_points(graph: sparse.csr_matrix) -> list[int]:
    """Give the vertices whose removal splits their piece of an undirected graph.

    Tarjan's low-point test, iterative (a flight's chain of images would overflow
    Python's recursion): a vertex is one if it is a root with two children in the
    depth-first tree, or some child's subtree reaches no higher than the vertex.
    """
    n = graph.shape[0]
    disc = np.full(n, -1)
    low = np.zeros(n, int)
    parent = np.full(n, -1)
    found: set[int] = set()
    clock = 0
    for root in range(n):
        if disc[root] >= 0:
            continue
        disc[root] = low[root] = clock
        clock += 1
        children = 0
        stack = [(root, iter(graph.indices[graph.indptr[root] : graph.indptr[root + 1]]))]
        while stack:
            u, neighbours = stack[-1]
            for w in neighbours:
                if disc[w] < 0:
                    parent[w] = u
                    disc[w] = low[w] = clock
                    clock += 1
                    children += u == root
                    stack.append((w, iter(graph.indices[graph.indptr[w] : graph.indptr[w + 1]])))
                    break
                if w != parent[u]:
                    low[u] = min(low[u], disc[w])
            else:
                stack.pop()
                if stack:
                    p = stack[-1][0]
                    low[p] = min(low[p], low[u])
                    if p != root and low[u] >= disc[p]:
                        found.add(int(p))
        if children > 1:
            found.add(root)
    return sorted(found)


def _images_per_point(tracks: Tracks, use: np.ndarray) -> list[set[int]]:
    """Give the set of images observing each point (inlier observations only)."""
    out: list[set[int]] = [set() for _ in range(tracks.n_points)]
    for i, p in zip(tracks.image_index[use], tracks.point_index[use], strict=True):
        out[p].add(int(i))
    return out


@dataclass(frozen=True)
class _Information:
    """The adjusted block's normal equations with the points eliminated."""

    s_cam: np.ndarray  # (6 C, 6 C) reduced camera matrix, camera-slot order
    v_inv: np.ndarray  # (Q, 3, 3) inverse point blocks
    w: np.ndarray  # (M, 6, 3) camera-point coupling per observation


def _camera_information(problem) -> _Information:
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
    full = reduced_camera_matrix(layout, nrm, v_inv)
    c, n_i = problem.n_cams, len(problem.intrinsics)
    n6 = 6 * c
    order = (6 * layout.rank[:, None] + np.arange(6)).reshape(-1)  # slot -> row of K
    cam = full[np.ix_(order, order)]
    if n_i:  # refined intrinsics move freely with the part: eliminate them too
        ci = full[np.ix_(order, np.arange(n6, n6 + n_i))]
        ii = full[n6 : n6 + n_i, n6 : n6 + n_i]
        cam = cam - ci @ np.linalg.pinv(ii) @ ci.T
    return _Information(cam, v_inv, nrm.w)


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


def _point_response(
    info: _Information, problem, obs: np.ndarray, slots: np.ndarray, motions: np.ndarray
) -> np.ndarray:
    """Give how every point follows a motion of the part's cameras, (Q, 3, 7).

    The least-cost point increment for camera increments ``dc`` is ``-V^-1 W^T dc``; only
    the part's cameras move (``motions`` (6 |P|, 7), rows in ``slots`` order), so only
    their observations ``obs`` count. A point seen by the part alone follows it rigidly;
    one held by other images too, partly. The intrinsics are held here.
    """
    at = np.searchsorted(slots, problem.cam_of_obs[obs])
    per_cam = motions.reshape(len(slots), 6, 7)[at]  # (m, 6, 7)
    pull = np.matmul(info.w[obs].transpose(0, 2, 1), per_cam)  # (m, 3, 7)
    total = np.zeros((len(problem.point_ids), 3, 7))
    np.add.at(total, problem.pt_of_obs[obs], pull)
    return -np.matmul(info.v_inv, total)


def _largest_displacement(cov: np.ndarray, response: np.ndarray) -> float:
    """Give the largest 1-sigma displacement of points moving by ``response`` (Q, 3, 7).

    A point moves by ``B m`` under the part's motion ``m`` (7,) of covariance ``cov``;
    its 1-sigma is ``sqrt(trace(B cov B^T))``.
    """
    var = np.einsum("qij,jk,qik->q", response, cov, response)
    return float(np.sqrt(max(var.max(), 0.0)))
