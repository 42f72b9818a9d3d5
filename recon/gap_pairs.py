"""Corners either side of a narrow gap: an image gives the gap's centre, not its width.

The column gaps of a module are narrow: the ET-150's are 10 mm, 2 px from the orbit's
15 m, under the blur of the lens and the motion. The detector finds the dark line's centre
to about 0.1 px where the gap is at least 1.75 times the blur, but the two edges it is made
of only with the design width as a prior, so a facet displaced across the gap is measured
moving a part of the way (0.6 of it on et150-orbit, none on et150-hard). Every image is
pulled the same way, so the adjustment cannot undo it. On the demo's flight that bias was
most of the canting error: 0.32 mrad, and 0.07 with the true widths and the measured
centres. Under a blur wider than that the centre is no longer read true either
(scripts/bench_detect.py's ``detect_gap_readings``: 0.19 to 0.25 px RMS with gains of
0.80 to 0.94, against 0.06 to 0.12 px and 0.96 to 1.07 above), which this cannot undo.

What the images do fix is the gap's centre line, each corner's place across its other edge
(beside a row gap or the rim, wide enough to be read) and, with the glass, the rest: a
facet's edge along the trough axis is as long as the design says. So the corners of each
chain (one side of a row of facets, through its narrow gaps) are solved again with the
cameras as adjusted. In each image the two observations across a narrow gap count by their
centre across it and each by its place across its other edge; one whose partner was not
found counts by the latter only. Each facet's two corners on the chain's side are held the
design length apart. The module's end corners (beside a wide gap) and any image in which
the gap is wide enough to be resolved anchor the chain (one observation counted by both
pixels is enough); a chain with no anchor is left as adjusted. The row gaps (20 mm) and
the rim are taken to be read: at 4 px on et150-orbit they are.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from detect.observations import Observations
from detect.settings import FromTable
from recon.bundle import VARIANCE_FLOOR_PX2
from recon.camera import Camera
from recon.transforms import Rigid3

log = logging.getLogger(__name__)

# Corner k's partner at its facet's other y end (the x edge between them runs along y) and
# at its other x end (the y edge, along a column gap); and the corner across the column
# gap, of the facet at col + 1 for k = 2, 3 and at col - 1 for k = 0, 1 (DESIGN.md).
Y_PARTNER = {0: 3, 3: 0, 1: 2, 2: 1}
X_PARTNER = {0: 1, 1: 0, 2: 3, 3: 2}
ACROSS = {3: 0, 2: 1, 0: 3, 1: 2}


@dataclass(frozen=True)
class GapPairConfig(FromTable):
    """How corners across narrow gaps are solved again (``[reconstruction.gaps]``)."""

    TABLE: ClassVar[str] = "reconstruction.gaps"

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


@dataclass(frozen=True)
class GapPairResult:
    """Corners solved again, in the trough frame.

    Attributes
    ----------
    corners_m : (R, C, 4, 3) ndarray
    cov_m2 : (R, C, 4, 3, 3) ndarray
    refined : (R, C, 4) bool ndarray
        Corners of the chains solved (each had a pair read by its centre, and an anchor).
    pairs : int
        Pairs of observations (one image, two sides of a narrow gap) read by their centre.
    chains : int
        Chains solved.
    chains_unanchored : int
        Chains left as adjusted: every observation in them was paired or alone at its gap,
        so their facets could slide in turn along y without changing what was read.
    """

    corners_m: np.ndarray
    cov_m2: np.ndarray
    refined: np.ndarray
    pairs: int
    chains: int
    chains_unanchored: int


@dataclass(frozen=True)
class _Observed:
    """The observations used, with their two directions in the image.

    ``frame[j, 0]`` is the unit normal of observation j's x edge (the edge along the trough
    axis, beside a row gap or the rim), ``frame[j, 1]`` that of its y edge (across the column
    gap). The detector reads a narrow gap's width from its prior: the corner's y edge then
    moves across, and the corner slides along its x edge, so only its place across the x
    edge is free of that.
    """

    uv: np.ndarray  # (N, 2) raw px
    image: np.ndarray  # (N,) index into the poses
    point: np.ndarray  # (N,) flat corner index into (R, C, 4)
    sqrt_w: np.ndarray  # (N,) square root of the adjustment's weight
    frame: np.ndarray  # (N, 2, 2)


def _observed(
    camera: Camera,
    poses: tuple[Rigid3 | None, ...],
    observations: Observations,
    use: np.ndarray,
    weight: np.ndarray,
    design_corners_m: np.ndarray,
) -> _Observed:
    """Give the used observations (``use``, (N,) bool) and their edge normals."""
    shape = design_corners_m.shape[:3]
    idx = np.flatnonzero(use)
    point = np.ravel_multi_index(
        (observations.row[idx], observations.col[idx], observations.corner[idx]), shape
    )
    image = observations.image_index[idx]
    r, c, k = np.unravel_index(point, shape)
    frame = np.empty((len(idx), 2, 2))
    for i in np.unique(image):
        sel = np.flatnonzero(image == i)
        here = camera.project_world(design_corners_m[r[sel], c[sel], k[sel]], poses[i])
        for row, partner in enumerate((Y_PARTNER, X_PARTNER)):
            ends = [partner[q] for q in k[sel]]
            there = camera.project_world(design_corners_m[r[sel], c[sel], ends], poses[i])
            t = (there - here) / np.linalg.norm(there - here, axis=1, keepdims=True)
            frame[sel, row] = np.stack([-t[:, 1], t[:, 0]], 1)
    return _Observed(observations.uv_px[idx], image, point, np.sqrt(weight[idx]), frame)


def _pairs_and_lone(
    camera: Camera,
    poses: tuple[Rigid3 | None, ...],
    seen: _Observed,
    design_corners_m: np.ndarray,
    max_gap_px: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Give the pairs (P, 2) across narrow gaps and the lone observations (N,) bool.

    A gap is narrow in an image if the design draws it narrower than ``max_gap_px`` there,
    judged once per gap (from its -y side). A lone observation is at a narrow gap whose
    other side was not observed in that image.
    """
    shape = design_corners_m.shape[:3]
    r, c, k = np.unravel_index(seen.point, shape)
    step = np.where(np.isin(k, (2, 3)), 1, -1)
    has = (c + step >= 0) & (c + step < shape[1])
    across = np.full(len(k), -1)
    other_k = np.array([ACROSS[int(q)] for q in k], int).reshape(-1)
    across[has] = np.ravel_multi_index((r[has], c[has] + step[has], other_k[has]), shape)
    width = np.full(len(k), np.inf)
    flat = design_corners_m.reshape(-1, 3)
    for i in np.unique(seen.image[has]):
        sel = np.flatnonzero(has & (seen.image == i))
        here = camera.project_world(flat[seen.point[sel]], poses[i])
        there = camera.project_world(flat[across[sel]], poses[i])
        width[sel] = np.abs(np.einsum("ni,ni->n", seen.frame[sel, 1], there - here))
    slot = {
        (int(i), int(p)): j for j, (i, p) in enumerate(zip(seen.image, seen.point, strict=True))
    }
    partner = np.array(
        [slot.get((int(i), int(a)), -1) for i, a in zip(seen.image, across, strict=True)]
    )
    lower = np.isin(k, (2, 3)) & (partner >= 0)
    narrow = width < max_gap_px
    narrow[partner[lower]] = narrow[lower]  # one verdict per gap
    pairs = np.stack([np.flatnonzero(lower & narrow), partner[lower & narrow]], 1)
    lone = narrow & has & (partner < 0)
    return pairs.reshape(-1, 2), lone


def _lengths(observed: np.ndarray, design_corners_m: np.ndarray) -> np.ndarray:
    """Give ``(a, b, length_m)`` (L, 3) for each facet's two observed corners on one x side."""
    shape = design_corners_m.shape[:3]
    observed = observed.reshape(shape)
    out = []
    for rr, cc, kk in zip(*np.nonzero(observed), strict=True):
        if kk in (0, 1) and observed[rr, cc, Y_PARTNER[kk]]:
            a = np.ravel_multi_index((rr, cc, kk), shape)
            b = np.ravel_multi_index((rr, cc, Y_PARTNER[kk]), shape)
            length = np.linalg.norm(
                design_corners_m[rr, cc, kk] - design_corners_m[rr, cc, Y_PARTNER[kk]]
            )
            out.append((a, b, length))
    return np.array(out, float).reshape(-1, 3)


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


def _rows(seen: _Observed, pairs: np.ndarray, lone: np.ndarray) -> _Rows:
    """Give the rows: a pair by its centre across the gap and each across its x edge.

    A lone observation counts across its x edge only; the others by both pixels, as in the
    adjustment.
    """
    obs, coef, target, weight = [], [], [], []

    def add(j: int, direction: np.ndarray) -> None:
        obs.append((j, -1))
        coef.append((direction, (0.0, 0.0)))
        target.append(direction @ seen.uv[j])
        weight.append(seen.sqrt_w[j])

    for a, b in pairs:
        add(a, seen.frame[a, 0])
        add(b, seen.frame[b, 0])
        n = seen.frame[a, 1]
        obs.append((a, b))
        coef.append((0.5 * n, 0.5 * n))
        target.append(0.5 * n @ (seen.uv[a] + seen.uv[b]))
        # The centre's variance is a quarter of the sum of the two.
        weight.append(2.0 / np.sqrt(1.0 / seen.sqrt_w[a] ** 2 + 1.0 / seen.sqrt_w[b] ** 2))
    full = np.ones(len(seen.uv), bool)
    full[pairs.reshape(-1)] = False
    full[lone] = False
    for j in np.flatnonzero(lone):
        add(j, seen.frame[j, 0])
    for j in np.flatnonzero(full):
        for axis in np.eye(2):
            add(j, axis)
    return _Rows(
        np.array(obs, int).reshape(-1, 2),
        np.array(coef, float).reshape(-1, 2, 2),
        np.array(target, float),
        np.array(weight, float),
    )


@dataclass(frozen=True)
class _Chain:
    """One chain's least-squares problem with the cameras held.

    ``obs_point`` maps each of its observations to its position among the chain's points;
    ``lengths`` rows ``(a, b, length_m)`` hold two points that far apart, each row weighted
    ``length_weight`` per metre.
    """

    camera: Camera
    poses: tuple[Rigid3 | None, ...]
    n_points: int
    obs_point: np.ndarray  # (N,)
    obs_image: np.ndarray  # (N,)
    obs_sqrt_w: np.ndarray  # (N,)
    rows: _Rows
    lengths: np.ndarray  # (L, 3)
    length_weight: float

    def project(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Give each observation's projection (N, 2) and its Jacobian by its point (N, 2, 3)."""
        uv = np.empty((len(self.obs_point), 2))
        jac = np.empty((len(self.obs_point), 2, 3))
        for i in np.unique(self.obs_image):
            sel = np.flatnonzero(self.obs_image == i)
            pose = self.poses[i]
            cam = pose.apply(x[self.obs_point[sel]])
            uv[sel] = self.camera.project(cam)
            jac[sel] = self.camera.project_jacobian(cam) @ pose.rotation
        return uv, jac

    def linearise(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Give the weighted residuals (M + L,) and their Jacobian (M + L, 3P); x is (P, 3)."""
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
        dist = np.maximum(np.linalg.norm(d, axis=1), 1e-9)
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
        if not np.isfinite(cost):
            return None
        damping = 1e-6
        for _ in range(iterations):
            normal = jac.T @ jac
            scale = np.maximum(np.diag(normal), 1e-30)
            step = np.linalg.solve(normal + damping * np.diag(scale), -jac.T @ res)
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
        # Scaled to unit diagonal, the structural anchor test's numerical backstop.
        d = 1.0 / np.sqrt(np.maximum(np.diag(normal), 1e-300))
        eig = np.linalg.eigvalsh(normal * d[:, None] * d[None, :])
        if eig[0] <= 1e-10 * eig[-1]:
            return None
        return x, normal

    def held_information(self, x: np.ndarray) -> np.ndarray:
        """Give each point's information (P, 3, 3) from its own observations, both pixels.

        As the adjustment reads them, with the cameras held; per unit weight.
        """
        _, jac = self.project(x)
        weighted = jac * self.obs_sqrt_w[:, None, None]
        info = np.zeros((self.n_points, 3, 3))
        np.add.at(info, self.obs_point, np.einsum("nik,nil->nkl", weighted, weighted))
        return info


def _camera_part(cov_adjusted: np.ndarray, info_held: np.ndarray, variance: float) -> np.ndarray:
    """Give the part of a corner's adjusted covariance that its cameras' uncertainty adds.

    The adjustment's covariance less the one its own observations give with the cameras held
    (clamped to positive semi-definite). The chain holds the cameras, so this is added back;
    nothing where either is unknown or the corner's own rays do not fix it.
    """
    vals, vecs = np.linalg.eigh(info_held)
    if not np.all(np.isfinite(cov_adjusted)) or vals[0] <= 1e-10 * max(vals[-1], 1e-300):
        return np.zeros((3, 3))
    held = variance * (vecs / vals) @ vecs.T
    diff = cov_adjusted - held
    vals, vecs = np.linalg.eigh(0.5 * (diff + diff.T))
    return (vecs * np.maximum(vals, 0.0)) @ vecs.T


def refine_gap_pairs(
    camera: Camera,
    cams_from_trough: tuple[Rigid3 | None, ...],
    observations: Observations,
    weight: np.ndarray,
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
    weight : (N,) ndarray
        Each observation's weight in the adjustment's last (plain least-squares) pass; 0 for
        those it did not keep.
    corners_m, cov_m2 : (R, C, 4, 3) and (R, C, 4, 3, 3) ndarray
        Adjusted corners and their covariance, trough frame; NaN where missing.
    design_corners_m : (R, C, 4, 3) ndarray
        The design's corners (their y-edge lengths, and the gaps' directions in each image).
    variance_factor : float
        The adjustment's variance of unit weight (px^2), as found: floored at
        VARIANCE_FLOOR_PX2 (as the adjustment's covariances are), it scales the lengths'
        rows, the covariance, and the corners' own part of ``cov_m2``.
    config : GapPairConfig, optional

    Returns
    -------
    GapPairResult
        The input corners where nothing was solved again.
    """
    config = config or GapPairConfig()
    shape = corners_m.shape[:3]
    out, out_cov = corners_m.copy(), cov_m2.copy()
    refined = np.zeros(shape, bool)
    nothing = GapPairResult(out, out_cov, refined, 0, 0, 0)
    if not config.enabled or not np.isfinite(variance_factor):
        return nothing
    valid = np.all(np.isfinite(corners_m), axis=-1).reshape(-1)
    flat = np.ravel_multi_index((observations.row, observations.col, observations.corner), shape)
    posed = np.array([p is not None for p in cams_from_trough])
    use = (
        (np.nan_to_num(weight) > 0)
        & posed[observations.image_index]
        & valid[flat]
        & np.all(np.isfinite(observations.uv_px), axis=1)
    )
    if not use.any():
        return nothing
    seen = _observed(camera, cams_from_trough, observations, use, weight, design_corners_m)
    pairs, lone = _pairs_and_lone(
        camera, cams_from_trough, seen, design_corners_m, config.max_gap_px
    )
    if len(pairs) == 0:
        return nothing
    observed = np.zeros(valid.size, bool)
    observed[seen.point] = True
    lengths = _lengths(observed, design_corners_m)
    links = np.concatenate([seen.point[pairs], lengths[:, :2].astype(int)])
    graph = coo_matrix((np.ones(len(links)), (links[:, 0], links[:, 1])), shape=(valid.size,) * 2)
    labels = connected_components(graph, directed=False)[1]
    # The lengths' rows and the covariance scale with the variance factor, floored as the
    # adjustment's covariances are (noise-free pixels must not let the lengths vanish).
    # The adjustment's variance factor carries the widths' misfit, which the chains leave
    # out: they are solved twice, the second time with the lengths weighted by their own
    # (pooled) variance factor, which also scales their covariance.
    # The variance the adjustment scaled ``cov_m2`` by (floored alike): the corners' own
    # part, taken out of it to leave the cameras', is scaled the same.
    adjusted_variance = max(variance_factor, VARIANCE_FLOOR_PX2)
    variance = adjusted_variance
    chain_members = [
        np.flatnonzero((labels == label) & observed)
        for label in np.unique(labels[seen.point[pairs[:, 0]]])
    ]
    for _ in range(2):
        length_weight = np.sqrt(variance) / (1e-3 * config.length_sigma_mm)
        solved = [
            _solve_chain(
                camera, cams_from_trough, seen, pairs, lone, lengths, members, corners_m,
                length_weight, config,
            )
            for members in chain_members
        ]  # fmt: skip
        done = [s for s in solved if s is not None]
        dof = sum(s[4] for s in done)
        if dof <= 0:
            break
        variance = max(sum(s[3] for s in done) / dof, VARIANCE_FLOOR_PX2)
    chains = len(done)
    unanchored = len(solved) - chains
    for members, chain in zip(chain_members, solved, strict=True):
        if chain is None:
            continue
        x, cov, info = chain[:3]
        out.reshape(-1, 3)[members] = x
        refined.reshape(-1)[members] = True
        for q, p in enumerate(members):
            block = variance * cov[3 * q : 3 * q + 3, 3 * q : 3 * q + 3]
            out_cov.reshape(-1, 3, 3)[p] = block + _camera_part(
                cov_m2.reshape(-1, 3, 3)[p], info[q], adjusted_variance
            )
    if unanchored:
        log.warning("gaps: %d chains had no anchor and were left as adjusted", unanchored)
    log.info(
        "gaps: %d corners in %d chains solved again from %d pairs read by their centre",
        int(refined.sum()),
        chains,
        len(pairs),
    )
    return GapPairResult(out, out_cov, refined, len(pairs), chains, unanchored)


def _solve_chain(
    camera: Camera,
    poses: tuple[Rigid3 | None, ...],
    seen: _Observed,
    pairs: np.ndarray,
    lone: np.ndarray,
    lengths: np.ndarray,
    members: np.ndarray,
    corners_m: np.ndarray,
    length_weight: float,
    config: GapPairConfig,
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Give one chain's points, covariance and held information; None without an anchor.

    Returns the points (P, 3), their covariance per unit weight (3P, 3P), each one's
    information from its own observations with the cameras held (P, 3, 3), and the
    chain's weighted sum of squared residuals and its degrees of freedom.
    """
    where = np.full(corners_m[..., 0].size, -1)
    where[members] = np.arange(len(members))
    j_sel = np.flatnonzero(where[seen.point] >= 0)
    renumber = np.full(len(seen.point), -1)
    renumber[j_sel] = np.arange(len(j_sel))
    chain_pairs = renumber[pairs[np.isin(pairs[:, 0], j_sel)]]
    chain_lone = lone[j_sel]
    if len(j_sel) - 2 * len(chain_pairs) - chain_lone.sum() <= 0:
        return None  # every observation paired or lone: the facets can slide in turn
    chain_seen = _Observed(
        seen.uv[j_sel],
        seen.image[j_sel],
        where[seen.point[j_sel]],
        seen.sqrt_w[j_sel],
        seen.frame[j_sel],
    )
    in_chain = np.isin(lengths[:, 0].astype(int), members)
    chain_lengths = lengths[in_chain].copy()
    chain_lengths[:, :2] = where[chain_lengths[:, :2].astype(int)]
    problem = _Chain(
        camera,
        poses,
        len(members),
        chain_seen.point,
        chain_seen.image,
        chain_seen.sqrt_w,
        _rows(chain_seen, chain_pairs, chain_lone),
        chain_lengths,
        length_weight,
    )
    solved = problem.solve(corners_m.reshape(-1, 3)[members], config.iterations)
    if solved is None:
        return None
    x, normal = solved
    res, _ = problem.linearise(x)
    dof = len(res) - x.size
    return x, np.linalg.inv(normal), problem.held_information(x), float(res @ res), dof
