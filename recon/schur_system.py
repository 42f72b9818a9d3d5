"""The reduced camera system of bundle adjustment: layout, assembly, solve, covariance.

Pure arrays in, arrays out; :mod:`recon.schur_lm` runs the Levenberg-Marquardt loop on
top of it. The parameter vector is laid out as in :class:`recon.bundle_problem.Problem`:
``C`` camera blocks of 6 (rotation vector, translation), ``I`` shared intrinsics, ``Q``
point blocks of 3.

The gauge (the block's similarity freedom) is held by 7 hard linear constraints on the
point increments, ``B^T (p - p0) = 0`` with ``B`` an orthonormal basis of the starting
points' similarity motions, which is where the soft gauge rows of the scipy path end up.
Their Lagrange multipliers join the intrinsics as "global" unknowns coupled to every point,
so eliminating the points gives one reduced system::

    K = U_ext - W_ext V^-1 W_ext^T        (6 C + I + 7 square)

whose camera part is factored by a (banded, when the cameras can be ordered along the
flight) Cholesky and whose global part by a small dense solve.

The reduced matrix is assembled a chunk of points at a time: the rows of one chunk's
cameras and the global rows form a dense ``Z`` with ``Z Z^T = W V^-1 W^T`` over the
chunk, one BLAS product instead of a Python-speed loop over pairs of observations.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import scipy.linalg
from scipy import sparse
from scipy.sparse.csgraph import reverse_cuthill_mckee
from threadpoolctl import ThreadpoolController

log = logging.getLogger(__name__)

N_GAUGE = 7  # similarity: translation 3, rotation 3, scale 1
NULL_CHECK = 1e-6  # K K^-1 further from I than this: K^-1 is not to be trusted
NULL_RCOND = 1e-12  # eigenvalues of the unit-diagonal K below this times the largest: null


# ---------------------------------------------------------------------- BLAS threads
# numpy's and scipy.linalg's BLAS are loaded by the imports above: find them once now
# (6 ms), not in every (timed) solve; a limit on a cached controller costs 15 us.
_BLAS = ThreadpoolController()


@contextlib.contextmanager
def single_threaded_blas() -> Iterator[None]:
    """Run the block with BLAS on one thread, then restore it.

    The solver's dense products are a few hundred wide: threads gain nothing there, and
    when the other core is busy OpenBLAS's spinning threads made one 1,800-unknown
    factorisation take 1-3 s instead of 10 ms (measured on this 2-core machine).
    The setting is process-wide: other threads' BLAS calls run on one thread too while
    the block runs.
    """
    with _BLAS.limit(limits=1, user_api="blas"):
        yield


# ---------------------------------------------------------------------- layout
@dataclass(frozen=True)
class _Chunk:
    """One group of points whose cameras are assembled as one dense product."""

    obs: np.ndarray  # (m,) observations of the chunk's points
    points: np.ndarray  # (G,) point blocks
    z_pos: np.ndarray  # (m * 18,) flat positions of the camera rows in Z (n_rows, 3 G)
    n_rows: int  # camera rows (hi - lo) plus global rows
    lo: int  # the chunk's cameras are K's rows lo:hi (a contiguous run of ranks)
    hi: int
    k_rows: np.ndarray  # (n_rows,) rows of K of the rows of Z


@dataclass(frozen=True)
class SchurLayout:
    """Index structure of one problem, computed once and reused every iteration.

    Attributes
    ----------
    cam_of_obs, pt_of_obs : (M,) int ndarray
        Camera and point block of each observation.
    n_cams, n_points, n_intrinsics : int
    cam_sum, pt_sum : sparse (C, M), (Q, M) csr matrices
        Sum per camera / per point of per-observation rows (indicator matrices).
    rank : (C,) int ndarray
        Position of each camera in the reduced system (reverse Cuthill-McKee order).
    bandwidth : int
        Lower bandwidth of the camera part of K in that order.
    band : int or None
        ``bandwidth`` if the camera part is factored banded, None to factor it dense.
    chunks : list of _Chunk
    """

    cam_of_obs: np.ndarray
    pt_of_obs: np.ndarray
    n_cams: int
    n_points: int
    n_intrinsics: int
    cam_sum: sparse.csr_matrix
    pt_sum: sparse.csr_matrix
    rank: np.ndarray
    bandwidth: int
    band: int | None
    chunks: list[_Chunk]

    @property
    def n_global(self) -> int:
        """Give the number of global unknowns: intrinsics and gauge multipliers."""
        return self.n_intrinsics + N_GAUGE

    @property
    def n_reduced(self) -> int:
        """Give the size of the reduced system K."""
        return 6 * self.n_cams + self.n_global


def schur_layout(
    cam_of_obs: np.ndarray,
    pt_of_obs: np.ndarray,
    n_cams: int,
    n_points: int,
    n_intrinsics: int,
    chunk_observations: int = 1024,
) -> SchurLayout:
    """Give the index structure of a problem.

    Parameters
    ----------
    cam_of_obs, pt_of_obs : (M,) int ndarray
        Camera block (0..C-1) and point block (0..Q-1) of each observation; every
        block must be observed.
    n_cams, n_points, n_intrinsics : int
    chunk_observations : int
        About this many observations per dense assembly product: small chunks waste
        fewer rows on cameras that see only a few of a chunk's points, large ones fewer
        Python calls.
    """
    m = len(cam_of_obs)
    ones, obs_ids = np.ones(m), np.arange(m)
    cam_sum = sparse.csr_matrix((ones, (cam_of_obs, obs_ids)), shape=(n_cams, m))
    pt_sum = sparse.csr_matrix((ones, (pt_of_obs, obs_ids)), shape=(n_points, m))
    # Cameras sharing points are neighbours; ordering them along the graph's long axis
    # makes the camera part of K banded for strip flights.
    n6 = 6 * n_cams
    if n6 > 300:  # below, the dense factorisation is as quick as anything
        incidence = sparse.csr_matrix((ones, (cam_of_obs, pt_of_obs)), shape=(n_cams, n_points))
        adjacency = (incidence @ incidence.T).tocoo()
        order = reverse_cuthill_mckee(adjacency.tocsr(), symmetric_mode=True)
        rank = np.empty(n_cams, np.int64)
        rank[order] = np.arange(n_cams)
        b = 6 * int(np.max(np.abs(rank[adjacency.row] - rank[adjacency.col]), initial=0)) + 5
    else:
        rank, b = np.arange(n_cams), n6 - 1
    # the block-banded Cholesky costs about 3 n b^2, the dense one n^3 / 3
    band = b if 3 * n6 * b * b < n6**3 / 6 and n6 > 300 else None
    # Points in the order of their cameras, so a chunk's points share cameras.
    key = (pt_sum @ rank[cam_of_obs].astype(float)) / np.maximum(pt_sum @ ones, 1.0)
    point_order = np.argsort(key, kind="stable")
    views = np.bincount(pt_of_obs, minlength=n_points)[point_order]
    breaks = np.searchsorted(
        np.cumsum(views), np.arange(1, m // chunk_observations + 1) * chunk_observations
    )
    groups = [g for g in np.split(point_order, np.unique(breaks + 1)) if len(g)]
    obs_by_point = np.argsort(pt_of_obs, kind="stable")
    starts = np.concatenate([[0], np.cumsum(np.bincount(pt_of_obs, minlength=n_points))])
    local_pt = np.empty(n_points, np.int64)  # each point's place in its chunk
    for g in groups:
        local_pt[g] = np.arange(len(g))
    chunks = [
        _make_chunk(
            g, obs_by_point, starts, cam_of_obs, local_pt[pt_of_obs], rank, n_cams, n_intrinsics
        )
        for g in groups
    ]
    return SchurLayout(
        cam_of_obs,
        pt_of_obs,
        n_cams,
        n_points,
        n_intrinsics,
        cam_sum,
        pt_sum,
        rank,
        b,
        band,
        chunks,
    )


def _make_chunk(
    points: np.ndarray,
    obs_by_point: np.ndarray,
    starts: np.ndarray,
    cam_of_obs: np.ndarray,
    local_pt_of_obs: np.ndarray,
    rank: np.ndarray,
    n_cams: int,
    n_intrinsics: int,
) -> _Chunk:
    """Give the chunk of ``points`` (G,): its observations and scatter positions.

    The chunk spans the run of camera ranks from its first to its last camera, so its
    product lands in contiguous slices of K; cameras in the run that see none of its
    points cost zero rows (few: neighbouring points share cameras).
    """
    obs = np.concatenate([obs_by_point[starts[p] : starts[p + 1]] for p in points])
    cam_rank = rank[cam_of_obs[obs]]
    first, last = int(cam_rank.min()), int(cam_rank.max())
    n_global = n_intrinsics + N_GAUGE
    n_cam_rows = 6 * (last + 1 - first)
    n_rows, n_cols = n_cam_rows + n_global, 3 * len(points)
    rows = 6 * (cam_rank - first)[:, None, None] + np.arange(6)[None, :, None]
    cols = 3 * local_pt_of_obs[obs][:, None, None] + np.arange(3)[None, None, :]
    z_pos = (rows * n_cols + cols).reshape(-1)
    lo, hi = 6 * first, 6 * (last + 1)
    k_rows = np.concatenate([np.arange(lo, hi), 6 * n_cams + np.arange(n_global)])
    return _Chunk(obs, np.asarray(points), z_pos, n_rows, lo, hi, k_rows)


# ---------------------------------------------------------------------- normal equations
@dataclass
class NormalEquations:
    """Undamped normal-equation blocks of one linearisation (g = -J^T r)."""

    u_cam: np.ndarray  # (C, 6, 6)
    u_ci: np.ndarray  # (C, 6, I)
    u_ii: np.ndarray  # (I, I)
    v: np.ndarray  # (Q, 3, 3)
    w: np.ndarray  # (M, 6, 3) camera-point coupling per observation
    w_g: np.ndarray  # (Q, g, 3) intrinsics-point coupling and gauge rows B^T
    g_cam: np.ndarray  # (C, 6)
    g_glob: np.ndarray  # (g,) intrinsics gradient, then the gauge constraint's right side
    g_pt: np.ndarray  # (Q, 3)


def normal_equations(
    layout: SchurLayout, jac: np.ndarray, res: np.ndarray, b_pt: np.ndarray, gauge_rhs: np.ndarray
) -> NormalEquations:
    """Give the normal-equation blocks of one linearisation.

    Parameters
    ----------
    layout : SchurLayout
    jac : (M, 2, 6 + I + 3) ndarray
        Weighted Jacobian rows over (camera, intrinsics, point) of each observation.
    res : (M, 2) ndarray
        Weighted residuals, px.
    b_pt : (Q, 3, 7) ndarray
        The gauge basis per point block.
    gauge_rhs : (7,) ndarray
        Right side of the gauge constraint on the point increments.
    """
    m, n_i = len(res), layout.n_intrinsics
    # Only the blocks needed, each a contiguous (M, a, b) product: a third of the memory
    # of all of J^T J per observation, and matmul is 3x faster on a contiguous J^T.
    jt = np.ascontiguousarray(jac.transpose(0, 2, 1))  # (M, k, 2)
    jt_cam, jt_pt = jt[:, :6], jt[:, 6 + n_i :]
    cam_rows = layout.cam_sum @ np.matmul(jt_cam, jac[:, :, : 6 + n_i]).reshape(m, -1)
    cam_rows = cam_rows.reshape(-1, 6, 6 + n_i)
    pt_rows = layout.pt_sum @ np.matmul(jt_pt, jac[:, :, 6:]).reshape(m, -1)
    pt_rows = pt_rows.reshape(-1, 3, n_i + 3)  # rows: point; columns: intrinsics, point
    w_g = np.concatenate([pt_rows[:, :, :n_i].transpose(0, 2, 1), b_pt.transpose(0, 2, 1)], 1)
    jac_i = jac[:, :, 6 : 6 + n_i].reshape(2 * m, n_i)
    jtr = np.einsum("mai,ma->mi", jac, res)  # (M, k)
    return NormalEquations(
        u_cam=cam_rows[:, :, :6],
        u_ci=cam_rows[:, :, 6:],
        u_ii=jac_i.T @ jac_i,
        v=pt_rows[:, :, n_i:],
        w=np.matmul(jt_cam, jac[:, :, 6 + n_i :]),  # (M, 6, 3)
        w_g=w_g,
        g_cam=-(layout.cam_sum @ jtr[:, :6]),
        g_glob=np.concatenate([-jtr[:, 6 : 6 + n_i].sum(axis=0), gauge_rhs]),
        g_pt=-(layout.pt_sum @ jtr[:, 6 + n_i :]),
    )


def _damped(diag_blocks: np.ndarray, lam: float) -> np.ndarray:
    """Give blocks (..., n, n) plus ``lam`` times their clamped diagonal (Ceres' LM)."""
    d = np.clip(np.diagonal(diag_blocks, axis1=-2, axis2=-1), 1e-6, 1e32)
    out = diag_blocks.copy()
    idx = np.arange(diag_blocks.shape[-1])
    out[..., idx, idx] += lam * d
    return out


@dataclass
class _Reduced:
    """The lower triangle of the reduced matrix K, points eliminated.

    The camera part is ``dense`` (6 C square) or, for a banded layout, ``bands``: block
    rows of ``s`` (a multiple of 6 above the bandwidth), row i holding K's blocks
    (i, i-1) then (i, i), padded with identity past 6 C. Memory and assembly then grow
    with the cameras, not their square.
    """

    dense: np.ndarray | None  # (6 C, 6 C)
    bands: np.ndarray | None  # (nb, s, 2 s)
    glob_cam: np.ndarray  # (g, 6 C): global rows, camera columns
    glob_glob: np.ndarray  # (g, g)


def _block_size(layout: SchurLayout) -> int:
    """Give the band block size: a multiple of 6 (cameras never straddle) above the band."""
    return max(96, 6 * -(-(layout.band + 1) // 6))


def _reduced(
    layout: SchurLayout, nrm: NormalEquations, v_factor: np.ndarray, lam: float, dense: bool = False
) -> _Reduced:
    """Give K with points eliminated through ``v_factor``, banded unless ``dense``.

    ``v_factor`` (Q, 3, 3) is L with L L^T = V^-1 (of the damped V), so that the
    subtracted term of each chunk is Z Z^T. Only the lower triangle (and the full
    diagonal camera blocks) is filled: the factorisations read no more.
    """
    c, n_i, g = layout.n_cams, layout.n_intrinsics, layout.n_global
    n6 = 6 * c
    u_cam = _damped(nrm.u_cam, lam) if lam else nrm.u_cam
    banded = layout.band is not None and not dense
    if banded:
        s = _block_size(layout)
        nb = -(-n6 // s)
        bands = np.zeros((nb, s, 2 * s))
        block_row, at = divmod(6 * layout.rank, s)  # camera blocks sit on the diagonal
        cells = bands.reshape(nb, s // 6, 6, 2 * s // 6, 6)
        cells[block_row, at // 6, :, s // 6 + at // 6, :] = u_cam
        pad = np.arange(n6 - (nb - 1) * s, s)
        bands[nb - 1, pad, s + pad] = 1.0  # identity on the padding rows
        red = _Reduced(None, bands, np.zeros((g, n6)), np.zeros((g, g)))
    else:
        cam = np.zeros((n6, n6))
        cam.reshape(c, 6, c, 6)[layout.rank, :, layout.rank, :] = u_cam
        red = _Reduced(cam, None, np.zeros((g, n6)), np.zeros((g, g)))
    if n_i:
        red.glob_cam[:n_i].reshape(n_i, c, 6)[:, layout.rank] = nrm.u_ci.transpose(2, 0, 1)
        red.glob_glob[:n_i, :n_i] = _damped(nrm.u_ii, lam) if lam else nrm.u_ii
    z_obs = np.matmul(nrm.w, v_factor[layout.pt_of_obs])  # (M, 6, 3)
    z_glob = np.matmul(nrm.w_g, v_factor)  # (Q, g, 3)
    for ch in layout.chunks:
        z = np.zeros(ch.n_rows * 3 * len(ch.points))
        z[ch.z_pos] = z_obs[ch.obs].reshape(-1)
        z = z.reshape(ch.n_rows, -1)
        z[ch.n_rows - g :] = z_glob[ch.points].transpose(1, 0, 2).reshape(g, -1)
        # lower triangle of z z^T (zeros above); z.T is Fortran-ordered: no copy for BLAS
        product = scipy.linalg.blas.dsyrk(1.0, z.T, trans=1, lower=1)
        nc = ch.hi - ch.lo
        if banded:
            _add_to_bands(red.bands, ch.lo, product[:nc, :nc])
        else:
            red.dense[ch.lo : ch.hi, ch.lo : ch.hi] -= product[:nc, :nc]
        red.glob_cam[:, ch.lo : ch.hi] -= product[nc:, :nc]
        red.glob_glob -= product[nc:, nc:]
    return red


def _add_to_bands(bands: np.ndarray, lo: int, product: np.ndarray) -> None:
    """Subtract ``product`` (the block of K at rows and columns lo:) from ``bands``.

    Entries farther from the diagonal than a block are zero (beyond the bandwidth), so
    each block row takes only its (i, i-1) and (i, i) parts.
    """
    s = bands.shape[1]
    hi = lo + len(product)
    for i in range(lo // s, (hi - 1) // s + 1):
        r0, r1 = max(lo, i * s), min(hi, (i + 1) * s)
        c0 = max(lo, (i - 1) * s)
        bands[i, r0 - i * s : r1 - i * s, c0 - (i - 1) * s : r1 - (i - 1) * s] -= product[
            r0 - lo : r1 - lo, c0 - lo : r1 - lo
        ]


def _dense_symmetric(layout: SchurLayout, red: _Reduced) -> np.ndarray:
    """Give the full symmetric K (n, n) of a dense :class:`_Reduced`."""
    n6, n = 6 * layout.n_cams, layout.n_reduced
    big = np.zeros((n, n))
    big[:n6, :n6] = red.dense
    big[n6:, :n6] = red.glob_cam
    big[n6:, n6:] = red.glob_glob
    return _symmetric(big)


def reduced_camera_matrix(
    layout: SchurLayout, nrm: NormalEquations, v_inv: np.ndarray
) -> np.ndarray:
    """Give the undamped reduced camera system K (n, n), points eliminated through their
    blocks' inverses ``v_inv`` (Q, 3, 3), dense and symmetric, in the layout's slot order
    (recon.weak_links reads its curvature)."""
    return _dense_symmetric(layout, _reduced(layout, nrm, np.linalg.cholesky(v_inv), 0.0, True))


def _solve_reduced(layout: SchurLayout, red: _Reduced, rhs: np.ndarray) -> np.ndarray:
    """Give the solution of K y = rhs; K's camera part must be positive definite.

    The camera part is factored by Cholesky (block-banded when the layout found a
    narrow band), the global part (intrinsics and gauge multipliers, indefinite) by a
    small dense solve.
    """
    n6 = 6 * layout.n_cams
    coupling = red.glob_cam.T
    right = np.column_stack([rhs[:n6], coupling])
    if red.bands is not None:
        nb, s, _ = red.bands.shape
        padded = np.zeros((nb * s, right.shape[1]))
        padded[:n6] = right
        solved = _banded_solve(red.bands, padded)[:n6]
    else:
        factor = scipy.linalg.cho_factor(red.dense, lower=True, check_finite=False)
        solved = scipy.linalg.cho_solve(factor, right, check_finite=False)
    glob = _symmetric(red.glob_glob) - coupling.T @ solved[:, 1:]
    y_glob = np.linalg.solve(glob, rhs[n6:] - coupling.T @ solved[:, 0])
    return np.concatenate([solved[:, 0] - solved[:, 1:] @ y_glob, y_glob])


def _inverse_holding_nulls(k: np.ndarray) -> np.ndarray:
    """Give K^-1 (n, n), or where K is singular beyond the gauge, its pseudo-inverse.

    A block can have motions the data do not fix besides the gauge (images tied to the
    rest through one image: their scale about its centre moves no ray). K^-1 is then
    rounding noise (point sigmas of kilometres on a lawnmower flight); the pseudo-inverse
    of K scaled to a unit diagonal (the gauge rows have none), scaled back, is a
    generalised inverse: the covariance with those motions held where the start put them
    (their weighted combination, the unit-diagonal metric's, fixed), and which motions
    count as null is decided by the conditioning, not by the units.
    """
    try:
        inverse = np.linalg.inv(k)
        # K K^-1 = I on a few random probes: O(n^2), where the full product doubled the cost
        probe = np.random.default_rng(0).normal(size=(len(k), 4))
        if np.abs(k @ (inverse @ probe) - probe).max() < NULL_CHECK * np.abs(probe).max():
            return inverse
    except np.linalg.LinAlgError:
        pass
    d = np.sqrt(np.abs(np.diag(k)))
    d[d == 0] = 1.0
    w, v = np.linalg.eigh(k / np.outer(d, d))
    keep = np.abs(w) > NULL_RCOND * np.abs(w).max()
    log.warning("covariance: %d motions the data do not fix held at the start", int(np.sum(~keep)))
    return (v[:, keep] / w[keep]) @ v[:, keep].T / np.outer(d, d)


def _symmetric(lower: np.ndarray) -> np.ndarray:
    """Give the symmetric matrix of a lower triangle (n, n)."""
    return np.tril(lower) + np.tril(lower, -1).T


def _to_bands(lower: np.ndarray, s: int) -> np.ndarray:
    """Give the block rows (nb, s, 2 s) of a banded matrix (n, n), identity-padded."""
    n = len(lower)
    nb = -(-n // s)
    full = np.eye(nb * s)
    full[:n, :n] = lower
    bands = np.zeros((nb, s, 2 * s))
    for i in range(nb):
        rows = slice(i * s, (i + 1) * s)
        bands[i, :, s:] = full[rows, rows]
        if i:
            bands[i, :, :s] = full[rows, (i - 1) * s : i * s]
    return bands


def _banded_solve(bands: np.ndarray, right: np.ndarray) -> np.ndarray:
    """Give K^-1 right for K positive definite in block rows ``bands`` (nb, s, 2 s).

    The Cholesky factor of a block-tridiagonal matrix is block bidiagonal: a few BLAS-3
    calls per block instead of LAPACK's unblocked banded routine (measured 4x faster).
    """
    nb, s, _ = bands.shape
    diag, below = [], []  # L_ii, and L_{i,i-1}
    for i in range(nb):
        block = bands[i, :, s:]
        if i:
            off = scipy.linalg.solve_triangular(  # A_{i,i-1} L_{i-1}^-T
                diag[-1], bands[i, :, :s].T, lower=True, check_finite=False
            ).T
            below.append(off)
            block = block - off @ off.T
        diag.append(scipy.linalg.cholesky(block, lower=True, check_finite=False))
    y = np.empty_like(right)
    for i in range(nb):  # forward: L y = right
        r = right[i * s : (i + 1) * s]
        if i:
            r = r - below[i - 1] @ y[(i - 1) * s : i * s]
        y[i * s : (i + 1) * s] = scipy.linalg.solve_triangular(
            diag[i], r, lower=True, check_finite=False
        )
    out = np.empty_like(right)
    for i in range(nb - 1, -1, -1):  # backward: L^T out = y
        r = y[i * s : (i + 1) * s]
        if i + 1 < nb:
            r = r - below[i].T @ out[(i + 1) * s : (i + 2) * s]
        out[i * s : (i + 1) * s] = scipy.linalg.solve_triangular(
            diag[i], r, lower=True, trans="T", check_finite=False
        )
    return out


def damped_step(
    layout: SchurLayout, nrm: NormalEquations, lam: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Give the damped step: camera (C, 6), intrinsic (I,), point (Q, 3) increments.

    ``lam`` scales the clamped diagonal added to the camera, intrinsic and point blocks
    (0: the Gauss-Newton step). Raises numpy.linalg.LinAlgError when the damped reduced
    system is not positive definite.
    """
    c, n_i = layout.n_cams, layout.n_intrinsics
    v_inv = np.linalg.inv(_damped(nrm.v, lam))
    red = _reduced(layout, nrm, np.linalg.cholesky(v_inv), lam)
    t = np.einsum("qij,qj->qi", v_inv, nrm.g_pt)  # V^-1 g_p
    rhs_cam = nrm.g_cam - layout.cam_sum @ np.einsum("mij,mj->mi", nrm.w, t[layout.pt_of_obs])
    rhs_glob = nrm.g_glob - np.einsum("qij,qj->i", nrm.w_g, t)
    rhs = np.concatenate([rhs_cam[np.argsort(layout.rank)].reshape(-1), rhs_glob])
    y = _solve_reduced(layout, red, rhs)
    d_cam = y[: 6 * c].reshape(c, 6)[layout.rank]
    d_glob = y[6 * c :]
    back = layout.pt_sum @ np.einsum("mij,mi->mj", nrm.w, d_cam[layout.cam_of_obs])
    back += np.einsum("qij,i->qj", nrm.w_g, d_glob)
    d_pt = np.einsum("qij,qj->qi", v_inv, nrm.g_pt - back)
    return d_cam, d_glob[:n_i], d_pt


# ---------------------------------------------------------------------- covariance
def point_covariances(
    layout: SchurLayout,
    jac: np.ndarray,
    gauge_basis: np.ndarray,
) -> np.ndarray:
    """Give each point's 3x3 covariance (Q, 3, 3) for unit variance, gauge bordered.

    The inverse of the normal matrix bordered by the gauge constraints has point blocks
    ``V^-1 + V^-1 W_ext^T K^-1 W_ext V^-1`` (K the reduced matrix, undamped and
    bordered), so only K (6 C + I + 7 square) is inverted densely.

    Parameters
    ----------
    layout : SchurLayout
    jac : (M, 2, 6 + I + 3) ndarray
        Weighted Jacobian rows at the solution.
    gauge_basis : (3 Q, 7) ndarray
    """
    with single_threaded_blas():
        return _point_covariances(layout, jac, gauge_basis)


def _point_covariances(layout: SchurLayout, jac: np.ndarray, gauge_basis: np.ndarray) -> np.ndarray:
    b_pt = gauge_basis.reshape(layout.n_points, 3, N_GAUGE)
    nrm = normal_equations(layout, jac, np.zeros(jac.shape[:2]), b_pt, np.zeros(N_GAUGE))
    v_inv = np.linalg.inv(nrm.v)
    red = _reduced(layout, nrm, np.linalg.cholesky(v_inv), 0.0, dense=True)
    k_inv = _inverse_holding_nulls(_dense_symmetric(layout, red))
    y_obs = np.matmul(nrm.w, v_inv[layout.pt_of_obs])  # (M, 6, 3): W V^-1
    y_glob = np.matmul(nrm.w_g, v_inv)  # (Q, g, 3)
    g = layout.n_global
    out = v_inv.copy()
    for ch in layout.chunks:
        n_pts = len(ch.points)
        y = np.zeros(ch.n_rows * 3 * n_pts)
        y[ch.z_pos] = y_obs[ch.obs].reshape(-1)
        y = y.reshape(ch.n_rows, -1)
        y[ch.n_rows - g :] = y_glob[ch.points].transpose(1, 0, 2).reshape(g, -1)
        a = k_inv[np.ix_(ch.k_rows, ch.k_rows)] @ y
        blocks = np.einsum("rga,rgb->gab", y.reshape(-1, n_pts, 3), a.reshape(-1, n_pts, 3))
        out[ch.points] += blocks
    return out
