"""Corners either side of a narrow gap: an image gives the gap's centre, not its width.

The column gaps of a module are narrow: the ET-150's are 10 mm, 2 px from 35 m, under the
blur of the lens and the motion. The detector finds the dark line's centre to about 0.1 px
in any image, but the two edges it is made of only with the design width as a prior, so a
facet displaced across the gap is measured moving a part of the way (0.6 of it on
et150-orbit, none on et150-hard). Every image is pulled the same way, so the adjustment
cannot undo it. On the demo's flight that bias was most of the canting error: 0.32 mrad,
and 0.07 with the true widths and the measured centres.

What the images do fix is the gap's centre line, each corner's place across its other edge
(beside a row gap or the rim, wide enough to be read) and, with the glass, the rest: a
facet's edge along the trough axis is as long as the design says. So the corners of each
chain (one side of a row of facets, through its narrow gaps) are solved again with the
cameras as adjusted. In each image the two observations across a narrow gap count by their
centre across it and each by its place across its other edge; one whose partner was not
found counts by the latter only. Each facet's two corners on the chain's side are held the
design length apart. The module's end corners (beside a wide gap) and any image in which
the gap is wide enough to be resolved anchor the chain; a chain with no anchor is left as
adjusted.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from detect.settings import settings_from_dict
from recon.camera import Camera
from recon.transforms import Rigid3

log = logging.getLogger(__name__)

# Corner k's partner at the facet's other y end (same x side), and at its other x end.
_Y_PARTNER = {0: 3, 3: 0, 1: 2, 2: 1}
_X_PARTNER = {0: 1, 1: 0, 2: 3, 3: 2}


@dataclass(frozen=True)
class GapPairConfig:
    """How corners across narrow gaps are solved again (``[reconstruction.gaps]``)."""

    enabled: bool = True
    # A column gap narrower than this in an image is read by its centre only. The detector's
    # widths follow the truth with a slope of 0.6 at 1.9 px (et150-orbit), 0.03 at 2.4 px
    # under et150-hard's blur and 0.95 at 3.4 px (et150-lawnmower).
    max_gap_px: float = 3.0
    length_sigma_mm: float = 0.5  # a facet edge's length against the design (glass tolerance)
    iterations: int = 8

    def __post_init__(self) -> None:
        if self.max_gap_px < 0 or self.length_sigma_mm <= 0 or self.iterations < 1:
            raise ValueError(
                "gaps: max_gap_px must be >= 0, length_sigma_mm > 0 and iterations >= 1"
            )

    @classmethod
    def from_dict(cls, data: dict) -> GapPairConfig:
        """Read the settings; unknown keys raise ValueError."""
        return settings_from_dict(cls, data, "reconstruction.gaps")


@dataclass(frozen=True)
class GapPairResult:
    """Corners solved again, in the trough frame.

    Attributes
    ----------
    corners_m : (R, C, 4, 3) ndarray
    cov_m2 : (R, C, 4, 3, 3) ndarray
    refined : (R, C, 4) bool ndarray
        Corners of a chain that had at least one pair read by its centre.
    pairs : int
        Image pairs of observations read by their centre.
    chains : int
        Chains solved; ``chains_singular`` more were left as adjusted (no anchor).
    chains_singular : int
    """

    corners_m: np.ndarray
    cov_m2: np.ndarray
    refined: np.ndarray
    pairs: int
    chains: int
    chains_singular: int


def _point_jacobian(camera: Camera, pose: Rigid3, points: np.ndarray) -> np.ndarray:
    """Give d(raw pixel)/d(world point), shape (N, 3) -> (N, 2, 3)."""
    cam = pose.apply(points)
    z = cam[:, 2]
    xy = cam[:, :2] / z[:, None]
    d_xy = np.zeros((len(cam), 2, 3))
    d_xy[:, 0, 0] = 1.0 / z
    d_xy[:, 1, 1] = 1.0 / z
    d_xy[:, :, 2] = -xy / z[:, None]
    d_dist = camera._distort_jacobian(xy)
    focal = np.array([camera.fx, camera.fy])[None, :, None]
    return focal * (d_dist @ d_xy) @ pose.rotation


@dataclass(frozen=True)
class _Rows:
    """The residual rows of one chain, linear in the pixels of its observations.

    Row i is ``weight[i] * (sum_j coef[i, j] . uv(obs[i, j]) - target[i])``, over the (up to
    two) observations ``obs[i]`` (-1 where unused) with 2-vectors ``coef[i, j]``.
    """

    obs: np.ndarray  # (M, 2) int
    coef: np.ndarray  # (M, 2, 2)
    target: np.ndarray  # (M,)
    weight: np.ndarray  # (M,)


def _rows(
    uv: np.ndarray,
    sqrt_w: np.ndarray,
    frame: np.ndarray,
    pairs: list[tuple[int, int]],
    lone: np.ndarray,
) -> _Rows:
    """Give the rows: a pair by its centre across the gap and each across its x edge.

    ``frame[j]`` holds the unit normals of observation j's x edge (row 0) and its y edge,
    across the column gap (row 1); ``lone`` marks observations at a narrow gap without
    their partner. The others count by both pixels, as in the adjustment.
    """
    paired = np.zeros(len(uv), bool)
    obs, coef, target, weight = [], [], [], []
    for a, b in pairs:
        paired[[a, b]] = True
        n = frame[a, 1]
        for j in (a, b):
            obs.append((j, -1))
            coef.append((frame[j, 0], (0.0, 0.0)))
            target.append(frame[j, 0] @ uv[j])
            weight.append(sqrt_w[j])
        # The centre's variance is a quarter of the sum of the two.
        w_centre = 2.0 / np.sqrt(1.0 / sqrt_w[a] ** 2 + 1.0 / sqrt_w[b] ** 2)
        obs.append((a, b))
        coef.append((0.5 * n, 0.5 * n))
        target.append(0.5 * n @ (uv[a] + uv[b]))
        weight.append(w_centre)
    for j in np.flatnonzero(lone):
        obs.append((j, -1))
        coef.append((frame[j, 0], (0.0, 0.0)))
        target.append(frame[j, 0] @ uv[j])
        weight.append(sqrt_w[j])
    for j in np.flatnonzero(~paired & ~lone):
        for axis in np.eye(2):
            obs.append((j, -1))
            coef.append((axis, (0.0, 0.0)))
            target.append(axis @ uv[j])
            weight.append(sqrt_w[j])
    return _Rows(
        np.array(obs, int).reshape(-1, 2),
        np.array(coef, float).reshape(-1, 2, 2),
        np.array(target, float),
        np.array(weight, float),
    )


class _Chain:
    """One chain's least-squares problem with the cameras held.

    Parameters
    ----------
    camera : Camera
    poses : tuple of (Rigid3 or None)
        ``cam_from_trough`` by image index.
    obs_point : (N,) int ndarray
        Position in the chain's points of each observation's corner.
    obs_image : (N,) int ndarray
    obs_sqrt_w : (N,) ndarray
        Square root of each observation's weight.
    rows : _Rows
    lengths : (L, 3) ndarray
        ``(a, b, length_m)``: positions in the chain's points held ``length_m`` apart.
    length_weight : float
        Weight of a length row, per metre.
    """

    def __init__(
        self, camera, poses, obs_point, obs_image, obs_sqrt_w, rows, lengths, length_weight
    ):
        self.camera, self.poses = camera, poses
        self.obs_point, self.obs_image, self.obs_sqrt_w = obs_point, obs_image, obs_sqrt_w
        self.rows, self.lengths, self.length_weight = rows, lengths, length_weight

    def project(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Give each observation's projection (N, 2) and its Jacobian (N, 2, 3)."""
        uv = np.empty((len(self.obs_point), 2))
        jac = np.empty((len(self.obs_point), 2, 3))
        for i in np.unique(self.obs_image):
            sel = np.flatnonzero(self.obs_image == i)
            pts = x[self.obs_point[sel]]
            uv[sel] = self.camera.project_world(pts, self.poses[i])
            jac[sel] = _point_jacobian(self.camera, self.poses[i], pts)
        return uv, jac

    def linearise(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Give the weighted residual vector (M + L,) and its Jacobian (M + L, 3P)."""
        uv, jac = self.project(x)
        rows = self.rows
        res = -rows.target.copy()
        jac_rows = np.zeros((len(res), x.size))
        for slot in range(2):
            j = rows.obs[:, slot]
            use = j >= 0
            res[use] += np.einsum("mi,mi->m", rows.coef[use, slot], uv[j[use]])
            block = np.einsum("mi,mik->mk", rows.coef[use, slot], jac[j[use]])
            cols = 3 * self.obs_point[j[use]][:, None] + np.arange(3)
            np.add.at(jac_rows, (np.flatnonzero(use)[:, None], cols), block)
        res *= rows.weight
        jac_rows *= rows.weight[:, None]
        a, b = self.lengths[:, 0].astype(int), self.lengths[:, 1].astype(int)
        d = x[a] - x[b]
        dist = np.linalg.norm(d, axis=1)
        jac_len = np.zeros((len(a), x.size))
        unit = self.length_weight * d / dist[:, None]
        for axis in range(3):
            jac_len[np.arange(len(a)), 3 * a + axis] = unit[:, axis]
            jac_len[np.arange(len(a)), 3 * b + axis] = -unit[:, axis]
        res_len = self.length_weight * (dist - self.lengths[:, 2])
        return np.concatenate([res, res_len]), np.vstack([jac_rows, jac_len])

    def solve(self, x0: np.ndarray, iterations: int) -> tuple[np.ndarray, np.ndarray] | None:
        """Give the solved points (P, 3) and the normal matrix (3P, 3P); None if singular.

        Levenberg-Marquardt from the adjusted corners; the problem is nearly linear.
        """
        x = x0.copy()
        res, jac = self.linearise(x)
        cost = res @ res
        damping = 1e-6
        for _ in range(iterations):
            normal = jac.T @ jac
            scale = np.maximum(np.diag(normal), 1e-30)
            try:
                step = np.linalg.solve(normal + damping * np.diag(scale), -jac.T @ res)
            except np.linalg.LinAlgError:
                return None
            trial = x + step.reshape(x.shape)
            res_t, jac_t = self.linearise(trial)
            cost_t = res_t @ res_t
            if cost_t <= cost:
                done = cost - cost_t <= 1e-10 * max(cost, 1e-30)
                x, res, jac, cost = trial, res_t, jac_t, cost_t
                damping *= 0.1
                if done:
                    break
            else:
                damping *= 10.0
        normal = jac.T @ jac
        eig = np.linalg.eigvalsh(normal)
        # A chain with no anchor slides its facets in turn, +y and -y, seen only through
        # perspective: 1e-9 of the largest eigenvalue on et150-orbit; anchored ones, 7e-3.
        if eig[0] <= 1e-6 * eig[-1]:
            return None
        return x, normal

    def held_information(self, x: np.ndarray) -> np.ndarray:
        """Give each point's information (P, 3, 3) from its own observations alone.

        As the adjustment reads them (both pixels of each), with the cameras held: per unit
        weight.
        """
        _, jac = self.project(x)
        weighted = jac * self.obs_sqrt_w[:, None, None]
        info = np.zeros((int(self.obs_point.max()) + 1, 3, 3))
        np.add.at(info, self.obs_point, np.einsum("nik,nil->nkl", weighted, weighted))
        return info


def _chains(links: np.ndarray, n: int) -> np.ndarray:
    """Give the chain label of each of ``n`` flat corners: corners joined by a pair or a length."""
    graph = coo_matrix((np.ones(len(links)), (links[:, 0], links[:, 1])), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    return labels


def _narrow(camera, poses, image, point, frame, design_corners_m, config):
    """Give each observation's corner across its column gap, and whether the gap is narrow.

    Returns flat indices (N,), -1 where the facet has no neighbour, and (N,) bool: the gap
    narrower than ``max_gap_px`` in the observation's image, as the design draws it there.
    """
    shape = design_corners_m.shape[:3]
    r, c, k = np.unravel_index(point, shape)
    step = np.where(np.isin(k, (2, 3)), 1, -1)
    other = np.array([{3: 0, 2: 1, 0: 3, 1: 2}[int(q)] for q in k], int).reshape(-1)
    has = (c + step >= 0) & (c + step < shape[1])
    across = np.full(len(point), -1)
    across[has] = np.ravel_multi_index((r[has], c[has] + step[has], other[has]), shape)
    narrow = np.zeros(len(point), bool)
    flat = design_corners_m.reshape(-1, 3)
    for i in np.unique(image[has]):
        sel = np.flatnonzero(has & (image == i))
        here = camera.project_world(flat[point[sel]], poses[i])
        there = camera.project_world(flat[across[sel]], poses[i])
        width = np.abs(np.einsum("ni,ni->n", frame[sel, 1], there - here))
        narrow[sel] = width < config.max_gap_px
    return across, narrow


def refine_gap_pairs(
    camera: Camera,
    cams_from_trough: tuple[Rigid3 | None, ...],
    observations,
    inlier: np.ndarray,
    corners_m: np.ndarray,
    cov_m2: np.ndarray,
    design_corners_m: np.ndarray,
    variance_factor: float,
    config: GapPairConfig | None = None,
) -> GapPairResult:
    """Solve again the corners either side of the narrow column gaps, cameras held.

    Parameters
    ----------
    camera : Camera
        Intrinsics as adjusted.
    cams_from_trough : tuple of (Rigid3 or None)
        Pose of each of ``observations.image_names`` in the trough frame (metres).
    observations : Observations
    inlier : (N,) bool ndarray
        Observations the adjustment kept.
    corners_m, cov_m2 : (R, C, 4, 3) and (R, C, 4, 3, 3) ndarray
        Adjusted corners and their covariance, trough frame; NaN where missing.
    design_corners_m : (R, C, 4, 3) ndarray
        The design's corners (their y-edge lengths, and the gaps' directions in each image).
    variance_factor : float
        The adjustment's variance of unit weight (px^2): scales the lengths' rows and the
        covariance.
    config : GapPairConfig, optional

    Returns
    -------
    GapPairResult
        The input corners where nothing was solved again.
    """
    config = config or GapPairConfig()
    shape = corners_m.shape[:3]
    out = corners_m.copy()
    out_cov = cov_m2.copy()
    refined = np.zeros(shape, bool)
    empty = GapPairResult(out, out_cov, refined, 0, 0, 0)
    valid = np.all(np.isfinite(corners_m), axis=-1)
    if not config.enabled or not np.isfinite(variance_factor):
        return empty

    flat = np.ravel_multi_index((observations.row, observations.col, observations.corner), shape)
    posed = np.array([p is not None for p in cams_from_trough])
    use = inlier & posed[observations.image_index] & valid.reshape(-1)[flat]
    idx = np.flatnonzero(use)
    if len(idx) == 0:
        return empty
    uv = observations.uv_px[idx]
    image = observations.image_index[idx]
    sqrt_w = np.sqrt(np.maximum(np.clip(observations.confidence[idx], 0, 1), 0.05))
    point = flat[idx]
    r, c, k = np.unravel_index(point, shape)

    # Each observation's two directions in the image: row 0 across its facet's x edge (the
    # edge along the trough axis, beside a row gap or the rim), row 1 across its y edge (the
    # column gap). The detector reads a narrow gap's width from its prior: a corner's y
    # edge then moves across, and the corner slides along its x edge, so only its place
    # across the x edge is free of it.
    frame = np.empty((len(idx), 2, 2))
    for i in np.unique(image):
        sel = np.flatnonzero(image == i)
        pose = cams_from_trough[i]
        here = camera.project_world(design_corners_m[r[sel], c[sel], k[sel]], pose)
        for row, partner in enumerate((_Y_PARTNER, _X_PARTNER)):
            ends = [partner[q] for q in k[sel]]
            there = camera.project_world(design_corners_m[r[sel], c[sel], ends], pose)
            t = (there - here) / np.linalg.norm(there - here, axis=1, keepdims=True)
            frame[sel, row] = np.stack([-t[:, 1], t[:, 0]], 1)

    # Pairs: the two observations across a narrow gap in one image. An observation at a
    # narrow gap whose partner was not found there ("lone") counts across its x edge only:
    # its place across the gap is the gap's centre less the design's half width.
    across, narrow = _narrow(
        camera, cams_from_trough, image, point, frame, design_corners_m, config
    )
    slot = {(int(i), int(p)): j for j, (i, p) in enumerate(zip(image, point, strict=True))}
    pairs = [
        (j, slot[key])
        for j in np.flatnonzero(narrow & np.isin(k, (2, 3)))
        if (key := (int(image[j]), int(across[j]))) in slot
    ]
    if not pairs:
        return empty
    lone = narrow.copy()
    lone[np.array(pairs).reshape(-1)] = False

    # Lengths: each facet's two corners on one x side (a straight edge along y).
    lengths = []
    for rr, cc, kk in zip(*np.nonzero(valid), strict=True):
        if kk in (0, 1) and valid[rr, cc, _Y_PARTNER[kk]]:
            a = np.ravel_multi_index((rr, cc, kk), shape)
            b = np.ravel_multi_index((rr, cc, _Y_PARTNER[kk]), shape)
            length = np.linalg.norm(
                design_corners_m[rr, cc, kk] - design_corners_m[rr, cc, _Y_PARTNER[kk]]
            )
            lengths.append((a, b, length))
    lengths = np.array(lengths, float).reshape(-1, 3)
    links = np.concatenate(
        [np.array([(point[a], point[b]) for a, b in pairs]), lengths[:, :2].astype(int)]
    )
    labels = _chains(links, valid.size)
    length_weight = np.sqrt(variance_factor) / (1e-3 * config.length_sigma_mm)
    points_flat = corners_m.reshape(-1, 3)
    cov_flat = out_cov.reshape(-1, 3, 3)
    chains = singular = 0
    for label in np.unique(labels[[point[a] for a, _ in pairs]]):
        members = np.flatnonzero((labels == label) & valid.reshape(-1))
        where = {int(p): q for q, p in enumerate(members)}
        in_chain = np.isin(point, members)
        j_sel = np.flatnonzero(in_chain)
        renumber = {int(j): q for q, j in enumerate(j_sel)}
        chain_pairs = [(renumber[a], renumber[b]) for a, b in pairs if a in renumber]
        rows = _rows(uv[j_sel], sqrt_w[j_sel], frame[j_sel], chain_pairs, lone[j_sel])
        chain_lengths = np.array(
            [(where[int(a)], where[int(b)], ln) for a, b, ln in lengths if int(a) in where],
            float,
        ).reshape(-1, 3)
        problem = _Chain(
            camera,
            cams_from_trough,
            np.array([where[int(p)] for p in point[j_sel]]),
            image[j_sel],
            sqrt_w[j_sel],
            rows,
            chain_lengths,
            length_weight,
        )
        solved = problem.solve(points_flat[members], config.iterations)
        if solved is None:
            singular += 1
            continue
        x, normal = solved
        chains += 1
        cov = variance_factor * np.linalg.inv(normal)
        info = problem.held_information(x)
        for q, p in enumerate(members):
            block = cov[3 * q : 3 * q + 3, 3 * q : 3 * q + 3]
            cov_flat[p] = block + _camera_part(
                cov_m2.reshape(-1, 3, 3)[p], info[q], variance_factor
            )
        out.reshape(-1, 3)[members] = x
        refined.reshape(-1)[members] = True
    if singular:
        log.warning("gaps: %d chains had no anchor and were left as adjusted", singular)
    log.info(
        "gaps: %d corners in %d chains solved again from %d pairs read by their centre",
        int(refined.sum()),
        chains,
        len(pairs),
    )
    return GapPairResult(out, out_cov, refined, len(pairs), chains, singular)


def _camera_part(cov_adjusted: np.ndarray, info_held: np.ndarray, variance: float) -> np.ndarray:
    """Give the part of a corner's adjusted covariance that its cameras' uncertainty adds.

    The adjustment's covariance less the one its own observations give with the cameras held
    (clamped to positive semi-definite). The chain holds the cameras, so this is added back.
    """
    if not np.all(np.isfinite(cov_adjusted)):
        return np.zeros((3, 3))
    try:
        held = variance * np.linalg.inv(info_held)
    except np.linalg.LinAlgError:
        return np.zeros((3, 3))
    diff = cov_adjusted - held
    vals, vecs = np.linalg.eigh(0.5 * (diff + diff.T))
    return (vecs * np.maximum(vals, 0.0)) @ vecs.T
