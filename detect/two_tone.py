"""A narrow gap seen in two tones: a dark line beside a lit band.

Through a row gap the frame under the facets can be lit: the gap then shows a lit band
against one facet and a dark line against the other (et150-orbit view 5: a 1.5 px dark
line and a 3.5 px band 30 levels above the facets, in a 5 px gap). The gap model of
detect.edge_fit has one level between the facets; fitted to two tones it puts the gap on
the dark line and this facet's edge 1.5 to 2 px off, and the corner is lost, or kept
wrong. Here such a gap is fitted again with two levels inside it (four in all, the third
edge between the tones free), where the one-level fit leaves much more residual than the
others of its image, and an edge is read in two tones where that explains its profiles
clearly better. A bright reflection on the facet beside a dark gap fits two tones as well
(et150-lawnmower view 3): it is told apart by the edge, which then lies farther from the
prediction than the one-level fit's, the gap being only the dark part.

The fit is variable projection as in detect.edge_fit: for given edges and blur the four
levels follow from a linear least-squares solve, and Levenberg-Marquardt moves the three
edges and the blur (Kaufman's Jacobian), from nine starts in one batch; a quick look from
two starts first keeps the edges that are no two-tone gap out of it.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.special import erf

from detect.edge_fit import solver_for


@dataclass(frozen=True)
class TwoToneConfig:
    """When and how a narrow gap is fitted in two tones."""

    enabled: bool = True
    # Which gaps are fitted again: as wide as this by the design (narrower ones hold no two
    # tones apart), on an edge with this share of its profiles suspect: their one-level
    # fit was not taken, or left this many times the median RMS of the image's (a good
    # fit is at the noise).
    min_gap_px: float = 3.5
    edge_share: float = 0.5
    suspect_rms_ratio: float = 2.0
    # A profile's two-tone fit is clear if it leaves under this share of the one-level
    # fit's RMS, each tone is this wide, one tone lies this many of its RMS below both
    # facets and the other above, the gap is the design's width to this, and the edge
    # lies nearer the prediction than the one-level fit's. An edge is read in two tones if
    # ``edge_share`` of its fits are clear.
    max_rms_share: float = 0.35
    min_tone_px: float = 0.7
    min_tone_step: float = 4.0
    max_width_error_px: float = 1.0
    iterations: int = 12
    # The quick look: two starts of this many iterations; an edge goes on to the full fit
    # if ``edge_share`` of its profiles leave under this share of the one-level RMS there.
    quick_iterations: int = 6
    quick_rms_share: float = 0.7
    max_move_px: float = 2.5  # a fit whose edge moves farther from its start is not taken
    sigma_range_px: tuple[float, float] = (0.3, 3.0)  # nor one whose blur falls outside

    def __post_init__(self) -> None:
        shares = (self.edge_share, self.max_rms_share, self.quick_rms_share)
        if (
            not all(0.0 < v <= 1.0 for v in shares)
            or min(self.iterations, self.quick_iterations) < 1
        ):
            raise ValueError(
                "two_tone: edge_share, max_rms_share and quick_rms_share must be in (0, 1], "
                "iterations and quick_iterations at least 1"
            )


@dataclass(frozen=True)
class TwoToneFit:
    """Two-tone fits of some profiles, shape (M,).

    Attributes
    ----------
    edge_px, mid_px, far_edge_px : (M,) ndarray
        This facet's edge, the edge between the tones, the gap's far edge (s coordinates).
    sigma_px, rms : (M,) ndarray
        Fitted blur; RMS residual in linear intensity.
    levels : (M, 4) ndarray
        This facet, the near tone, the far tone, the next facet (linear).
    ok : (M,) bool ndarray
        A fit that converged within its bounds.
    """

    edge_px: np.ndarray
    mid_px: np.ndarray
    far_edge_px: np.ndarray
    sigma_px: np.ndarray
    rms: np.ndarray
    levels: np.ndarray
    ok: np.ndarray


Solver = Callable[[np.ndarray, np.ndarray], np.ndarray]


class _Steps(NamedTuple):
    """Blurred steps at K rows' edges and blurs, with their least-squares levels: what
    the residuals gave on the way that the Jacobian needs again.

    Attributes
    ----------
    u : (K, E, W) ndarray
        Each sample's (s - e) / (sqrt 2 sigma) from each edge.
    sigma : (K, 1) ndarray
        The blur (1 sigma, px).
    basis : (K, E + 1, W) ndarray
        The levels' weighted basis (see :func:`_residuals`).
    normal : (K, E + 1, E + 1) ndarray
        The levels' normal equations' matrix, ridge included.
    levels : (K, E + 1) ndarray
        The solved levels.
    res : (K, W) ndarray
        The weighted residuals at them.
    """

    u: np.ndarray
    sigma: np.ndarray
    basis: np.ndarray
    normal: np.ndarray
    levels: np.ndarray
    res: np.ndarray

    def rows(self, index: np.ndarray | slice) -> _Steps:
        """Give the steps of rows ``index`` (J,) only; all of them, uncopied, for
        :func:`_rows`'s slice of all."""
        if isinstance(index, slice):
            return self
        return _Steps(*(v[index] for v in self))


def _residuals(
    yw: np.ndarray, w: np.ndarray, s: np.ndarray, theta: np.ndarray, solve: Solver
) -> _Steps:
    """Give the blurred steps of ``theta`` (K, E + 1) and their levels fitted to ``yw``.

    ``theta`` holds E ascending edges and the log of the blur (1 sigma); the model is E + 1
    levels between them, solved by linear least squares with ``solve``; ``yw``, ``w``, ``s``
    (K, W) are the weighted intensities, the weights (0 or 1) and the positions.
    """
    m, width = yw.shape
    n_edges = theta.shape[1] - 1
    sigma = np.exp(theta[:, -1:])  # (K, 1)
    # Edges and levels on the middle axis, (K, E, W) and (K, E + 1, W): the element-wise
    # work runs along the samples, contiguous, and the sums over them are batched matmuls
    # (einsum's products over a small trailing axis cost five to ten times as much).
    u = s[:, None, :] - theta[:, :n_edges, None]
    u *= (1.0 / (np.sqrt(2.0) * sigma))[:, :, None]  # (s - e) / (sqrt 2 sigma)
    phi = erf(u)
    phi += 1.0
    phi *= 0.5
    # Levels c_0 .. c_E between the edges: the basis 1 - phi_0, phi_{k-1} - phi_k, phi_E-1.
    basis = np.empty((m, n_edges + 1, width))
    np.subtract(1.0, phi[:, 0], out=basis[:, 0])
    np.subtract(phi[:, :-1], phi[:, 1:], out=basis[:, 1:n_edges])
    basis[:, n_edges] = phi[:, -1]
    basis *= w[:, None, :]
    normal = basis @ basis.transpose(0, 2, 1)
    normal += 1e-9 * np.eye(n_edges + 1)
    # One right-hand side as (K, E + 1): the solvers' shortest way, the same sums.
    levels = solve(normal, (basis @ yw[:, :, None])[:, :, 0])  # (K, E + 1)
    res = (levels[:, None, :] @ basis)[:, 0, :]
    res -= yw
    return _Steps(u, sigma, basis, normal, levels, res)


def _normal_equations(steps: _Steps, w: np.ndarray, solve: Solver) -> tuple[np.ndarray, np.ndarray]:
    """Give Gauss-Newton's J^T J (K, E + 1, E + 1) and J^T r (K, E + 1) at ``steps``, of
    weights ``w`` (K, W).

    The Jacobian J (K, E + 1, W) is variable projection's in Kaufman's form: the model's
    derivatives at the solved levels, projected off the levels' span.
    """
    u, basis = steps.u, steps.basis
    m, n_edges, width = u.shape
    # model = c0 + sum_k (c_{k+1} - c_k) phi_k: by edge k, -jump_k pdf_k / sigma; by log
    # sigma, -sum_k jump_k pdf_k z_k, with pdf the standard normal density at
    # z = sqrt 2 u.
    jump = steps.levels[:, 1:] - steps.levels[:, :-1]  # (K, E)
    pdf = np.square(u)
    np.negative(pdf, out=pdf)
    np.exp(pdf, out=pdf)
    pdf *= (jump * (1.0 / np.sqrt(2.0 * np.pi)))[:, :, None]  # jump_k pdf_k
    jac = np.empty((m, n_edges + 1, width))
    np.multiply(pdf, (-1.0 / steps.sigma)[:, :, None], out=jac[:, :n_edges])
    pdf *= u
    np.sum(pdf, axis=1, out=jac[:, n_edges])
    jac[:, n_edges] *= -np.sqrt(2.0)
    jac *= w[:, None, :]
    coef = solve(steps.normal, basis @ jac.transpose(0, 2, 1))  # (K, E + 1, E + 1)
    jac -= coef.transpose(0, 2, 1) @ basis
    return jac @ jac.transpose(0, 2, 1), (jac @ steps.res[:, :, None])[:, :, 0]


def fit_steps(
    y: np.ndarray, w: np.ndarray, s: np.ndarray, theta: np.ndarray, iterations: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Give theta (M, E + 1) of blurred steps after Levenberg-Marquardt from ``theta``, with
    its weighted residuals (M, W) and levels (M, E + 1) there.

    ``theta`` holds E ascending edges and the log of the blur (1 sigma); the model is E + 1
    levels between them, solved by linear least squares (variable projection, Kaufman's
    Jacobian); ``y``, ``w``, ``s`` (M, W) are the intensities, weights (0 or 1) and
    positions. Steps of at most half a pixel, the edges kept in order.
    """
    w = np.asarray(w, float)
    yw = y * w
    return _levenberg_marquardt(yw, w, s, theta, iterations, solver_for(len(theta)))


def _levenberg_marquardt(
    yw: np.ndarray, w: np.ndarray, s: np.ndarray, theta: np.ndarray, iterations: int, solve: Solver
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Give :func:`fit_steps`'s fits of weighted intensities ``yw`` (M, W) with ``solve``."""
    theta = theta.copy()
    m, n = theta.shape
    damping = np.full(m, 1e-3)
    steps = _residuals(yw, w, s, theta, solve)
    r, levels = steps.res, steps.levels
    jtj, jtr = _normal_equations(steps, w, solve)
    cost = (r**2).sum(axis=1)
    for i in range(iterations):
        # Marquardt's damping on the diagonal alone (the same sums as damping times
        # (diag I + 1e-12 I) added to the whole matrix, without its products by zero).
        a = jtj.copy()
        a.reshape(m, n * n)[:, :: n + 1] += damping[:, None] * (
            jtj.reshape(m, n * n)[:, :: n + 1] + 1e-12
        )
        # Steps of at most half a pixel (np.clip's sums, without its wrapper's cost).
        trial = theta + np.minimum(np.maximum(-solve(a, jtr), -0.5), 0.5)
        # The edges kept in order: the last not before the first, the others between.
        trial[:, n - 2] = np.maximum(trial[:, n - 2], trial[:, 0])
        mid = trial[:, 1 : n - 2]
        np.minimum(np.maximum(mid, trial[:, :1], out=mid), trial[:, n - 2 : n - 1], out=mid)
        # A trial that does not move gives theta's cost again, and is rejected: only the
        # others are modelled, and a row's numbers do not depend on the others with it.
        moved = np.flatnonzero((trial != theta).any(axis=1))
        some = _rows(moved, m)
        steps = _residuals(yw[some], w[some], s[some], trial[some], solve)
        cost_t = (steps.res**2).sum(axis=1)
        won = np.flatnonzero(cost_t < cost[some])
        rows = moved[won]
        theta[rows], r[rows], cost[rows] = trial[rows], steps.res[won], cost_t[won]
        levels[rows] = steps.levels[won]
        # The Jacobian of the accepted trials only (a rejected one's is never used), and
        # none after the last.
        if i + 1 < iterations:
            jtj[rows], jtr[rows] = _normal_equations(
                steps.rows(_rows(won, len(moved))), w[_rows(rows, m)], solve
            )
        shrink = damping[rows] * 0.3
        damping *= 10.0
        damping[rows] = shrink
    return theta, r, levels


def _rows(index: np.ndarray, n: int) -> np.ndarray | slice:
    """Give ``index`` (J,) of rows out of ``n``, or a slice of all if it holds them all
    (ascending): the same rows, without copying them."""
    return slice(None) if len(index) == n else index


def fit_two_tone(
    y: np.ndarray,
    w: np.ndarray,
    s: np.ndarray,
    edge0_px: np.ndarray,
    far0_px: np.ndarray,
    config: TwoToneConfig = TwoToneConfig(),
    starts: tuple[tuple[float, float], ...] = tuple(
        itertools.product((-1.0, 0.0, 1.0), (0.25, 0.5, 0.75))
    ),
    iterations: int | None = None,
) -> TwoToneFit:
    """Give each profile's gap fitted in two tones, the best of several starts.

    Parameters
    ----------
    y, w, s : (M, W) ndarray
        Linear intensities, weights (0 or 1) and positions (s positive out of the facet).
    edge0_px, far0_px : (M,) ndarray
        Starting edges of the gap (this facet's, the far one).
    config : TwoToneConfig
    starts : tuple of (shift_px, share)
        Each start's edge, ``shift_px`` from ``edge0_px``, and its tones' border at ``share``
        of the gap; nine by default.
    iterations : int, optional
        ``config.iterations`` if not given.
    """
    iterations = config.iterations if iterations is None else iterations
    y = np.asarray(y, float)
    w = np.asarray(w, float) * np.isfinite(y)  # samples outside the image count for nothing
    y = np.nan_to_num(y)
    # The one-level fit's start sits on the dark tone's centroid: the edge may lie a pixel
    # either way of it, and the tones' border anywhere inside. All starts in one batch.
    m, k = len(y), len(starts)
    shift = np.repeat([st[0] for st in starts], m)
    share = np.repeat([st[1] for st in starts], m)
    edge0, far0 = np.tile(edge0_px, k), np.tile(far0_px, k)
    edge = np.minimum(edge0 + shift, far0 - 2.0 * config.min_tone_px)
    start = np.stack([edge, edge + share * (far0 - edge), far0, np.zeros(m * k)], axis=1)
    yk, wk, sk = np.tile(y, (k, 1)), np.tile(w, (k, 1)), np.tile(s, (k, 1))
    theta_k, r, levels_k = fit_steps(yk, wk, sk, start, iterations)
    best = np.argmin((r**2).sum(axis=1).reshape(k, m), axis=0) * m + np.arange(m)
    theta, levels = theta_k[best], levels_k[best]
    cost = (r[best] ** 2).sum(axis=1)
    n = np.maximum(w.sum(axis=1), 1.0)
    rms = np.sqrt(cost / n)
    sigma = np.exp(theta[:, 3])
    ok = (
        np.isfinite(theta).all(axis=1)
        & (np.abs(theta[:, 0] - edge0_px) <= config.max_move_px)
        & (sigma >= config.sigma_range_px[0])
        & (sigma <= config.sigma_range_px[1])
        & (n >= 8)
    )
    return TwoToneFit(theta[:, 0], theta[:, 1], theta[:, 2], sigma, rms, levels, ok)


def two_tone_edges(
    y: np.ndarray,
    w: np.ndarray,
    s: np.ndarray,
    edge0_px: np.ndarray,
    far0_px: np.ndarray,
    edge_px: np.ndarray,
    rms: np.ndarray,
    ok: np.ndarray,
    edge_id: np.ndarray,
    config: TwoToneConfig = TwoToneConfig(),
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Give which profiles' one-level gap fits a two-tone fit replaces, and its edges.

    An edge (its profiles share ``edge_id``) is read in two tones or not at all: mixed,
    its line would be fitted through two models' edges.

    Parameters
    ----------
    y, w, s : (M, W) ndarray
        The profiles as the one-level fit saw them.
    edge0_px, far0_px : (M,) ndarray
        The one-level fit's starting edges (the two-tone fit starts there too).
    edge_px, rms, ok : (M,) ndarray
        The one-level fits' edge (s = 0 is the prediction), RMS residual and whether they
        were taken. A fit not taken, or leaving ``suspect_rms_ratio`` times the median RMS
        of those taken, is suspect.
    edge_id : (M,) int ndarray
        Which facet edge each profile crosses.
    config : TwoToneConfig

    Returns
    -------
    taken : (M,) bool ndarray
        Profiles of edges read in two tones whose two-tone fit converged.
    dropped : (M,) bool ndarray
        Profiles of those edges whose two-tone fit did not: neither model is kept.
    edge_px : (M,) ndarray
        This facet's edge from the two-tone fit where taken (NaN elsewhere).
    """
    m = len(rms)
    taken, dropped, out = np.zeros(m, bool), np.zeros(m, bool), np.full(m, np.nan)
    if not config.enabled or ok.sum() < 4:
        return taken, dropped, out
    usual = np.median(rms[ok])
    wide = far0_px - edge0_px >= config.min_gap_px
    suspect = wide & np.isfinite(rms) & (~ok | (rms > config.suspect_rms_ratio * usual))
    _, inverse = np.unique(edge_id, return_inverse=True)
    share = np.bincount(inverse, suspect) / np.bincount(inverse)
    tried = np.flatnonzero(wide & (share[inverse] >= config.edge_share))
    if len(tried) == 0:
        return taken, dropped, out
    # A quick look from two starts first: an edge whose profiles it does not already
    # explain much better than one level is no two-tone gap (et150-hard's blurred row gaps,
    # a second of fitting per image otherwise).
    quick = fit_two_tone(
        y[tried], w[tried], s[tried], edge0_px[tried], far0_px[tried], config,
        starts=((0.0, 0.5), (-1.0, 0.3)), iterations=config.quick_iterations,
    )  # fmt: skip
    promising = quick.rms < config.quick_rms_share * rms[tried]
    votes = np.bincount(inverse[tried], promising, minlength=len(share))
    counts = np.bincount(inverse[tried], minlength=len(share))
    keep = votes[inverse[tried]] >= config.edge_share * counts[inverse[tried]]
    tried = tried[keep]
    if len(tried) == 0:
        return taken, dropped, out
    fit = fit_two_tone(y[tried], w[tried], s[tried], edge0_px[tried], far0_px[tried], config)
    # Two tones the way a lit frame shows them: one darker than both facets, one lighter.
    facets = fit.levels[:, [0, 3]]
    tone_lo = fit.levels[:, 1:3].min(axis=1)
    tone_hi = fit.levels[:, 1:3].max(axis=1)
    margin = config.min_tone_step * fit.rms
    width = fit.far_edge_px - fit.edge_px
    design = far0_px[tried] - edge0_px[tried]
    clear = (
        fit.ok
        & (tone_lo < facets.min(axis=1) - margin)
        & (tone_hi > facets.max(axis=1) + margin)
        & (fit.rms < config.max_rms_share * rms[tried])
        & (fit.mid_px - fit.edge_px >= config.min_tone_px)
        & (fit.far_edge_px - fit.mid_px >= config.min_tone_px)
        # A bright reflection on the facet beside a dark gap fits two tones too: its "gap"
        # is then wider than the design's, or its edge (at the reflection) farther from
        # the prediction than the one-level fit's.
        & (np.abs(width - design) <= config.max_width_error_px)
        & (np.abs(fit.edge_px) < np.where(ok[tried], np.abs(edge_px[tried]), np.inf))
    )
    votes = np.bincount(inverse[tried], clear, minlength=len(share))
    counts = np.bincount(inverse[tried], minlength=len(share))
    two_tone = votes >= config.edge_share * np.maximum(counts, 1)
    chosen = two_tone[inverse[tried]] & (counts[inverse[tried]] > 0)
    taken[tried[chosen & fit.ok]] = True
    dropped[tried[chosen & ~fit.ok]] = True
    out[tried[chosen & fit.ok]] = fit.edge_px[chosen & fit.ok]
    return taken, dropped, out
