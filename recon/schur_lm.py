"""Levenberg-Marquardt bundle adjustment on the normal equations, points eliminated by Schur.

Pure arrays in, arrays out. The caller supplies a ``linearize(x, with_jacobian)`` giving
the weighted residual pairs (M, 2) and, if asked, their Jacobian rows (M, 2, 6 + I + 3)
over (camera, intrinsics, point) of each observation; the parameter layout, the gauge
constraints and the reduced camera system each step solves are :mod:`recon.schur_system`'s.
This module holds the loop: robust reweighting, damping, step acceptance, stopping.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from recon.schur_system import (
    N_GAUGE,
    SchurLayout,
    damped_step,
    normal_equations,
    point_covariances,
    schur_layout,
    single_threaded_blas,
)

__all__ = [
    "LOSSES",
    "N_GAUGE",
    "LMOptions",
    "LMResult",
    "SchurLayout",
    "point_covariances",
    "robust_loss",
    "schur_layout",
    "single_threaded_blas",
    "solve_lm",
]

log = logging.getLogger(__name__)

LOSSES = ("linear", "soft_l1", "huber", "cauchy", "arctan")

Linearize = Callable[[np.ndarray, bool], tuple[np.ndarray, np.ndarray | None]]


# ---------------------------------------------------------------------- robust loss
def robust_loss(sq_px2: np.ndarray, loss: str, f_scale_px: float) -> tuple[float, np.ndarray]:
    """Give the robust cost and the IRLS weight of each observation.

    The loss acts on each observation's squared residual norm (both image axes together,
    as Ceres and COLMAP do), with scipy's definitions of ``rho`` and ``f_scale``.

    Parameters
    ----------
    sq_px2 : (M,) ndarray
        Weighted squared residual norm of each observation, px^2.
    loss : str
        One of :data:`LOSSES`.
    f_scale_px : float
        Residual size where the loss bends, px.

    Returns
    -------
    cost : float
        ``0.5 * f_scale^2 * sum(rho(sq / f_scale^2))``, px^2.
    weight : (M,) ndarray
        ``rho'``: the factor on each observation's normal-equation terms.
    """
    if loss == "linear":
        return 0.5 * float(np.sum(sq_px2)), np.ones_like(sq_px2)
    c2 = f_scale_px**2
    z = sq_px2 / c2
    if loss == "huber":
        big = z > 1.0
        root = np.sqrt(np.where(big, z, 1.0))
        rho = np.where(big, 2.0 * root - 1.0, z)
        weight = np.where(big, 1.0 / root, 1.0)
    elif loss == "soft_l1":
        root = np.sqrt(1.0 + z)
        rho, weight = 2.0 * (root - 1.0), 1.0 / root
    elif loss == "cauchy":
        rho, weight = np.log1p(z), 1.0 / (1.0 + z)
    elif loss == "arctan":
        rho, weight = np.arctan(z), 1.0 / (1.0 + z**2)
    else:
        raise ValueError(f"robust loss {loss!r}: choose from {LOSSES}")
    return 0.5 * c2 * float(np.sum(rho)), weight


# ---------------------------------------------------------------------- solver
@dataclass(frozen=True)
class LMOptions:
    """Options of :func:`solve_lm` (tolerances as Ceres names them)."""

    loss: str = "linear"  # one of LOSSES, on each observation's residual norm
    f_scale_px: float = 2.0  # where the robust loss bends, px at unit weight
    max_iterations: int = 100  # linearisations (accepted or rejected steps)
    function_tolerance: float = 1e-6  # stop when an accepted step changes cost by less
    parameter_tolerance: float = 1e-10  # stop when |dx| <= tol * (|x| + tol)
    # 1 / the first damping factor. Ceres starts at 1e4 and grows by 3 at most: on the
    # SCA strip that crawled (7 steps where 4 reach the same cost to 1e-14).
    initial_trust_radius: float = 1e6
    max_radius_growth: float = 10.0  # at most this growth of the radius per good step


@dataclass(frozen=True)
class LMResult:
    """Outcome of :func:`solve_lm`.

    Attributes
    ----------
    x : (n,) ndarray
    cost : float
        Robust cost at ``x``, px^2.
    iterations : int
        Steps tried.
    nfev : int
        Residual evaluations.
    message : str
    """

    x: np.ndarray
    cost: float
    iterations: int
    nfev: int
    message: str


def solve_lm(
    linearize: Linearize,
    x0: np.ndarray,
    layout: SchurLayout,
    gauge_basis: np.ndarray,
    options: LMOptions,
) -> LMResult:
    """Give the parameters minimising the robust cost, by Levenberg-Marquardt.

    Parameters
    ----------
    linearize : callable
        ``linearize(x, with_jacobian)`` gives weighted residual pairs (M, 2), px, and
        their Jacobian (M, 2, 6 + I + 3) or None.
    x0 : (6 C + I + 3 Q,) ndarray
    layout : SchurLayout
    gauge_basis : (3 Q, 7) ndarray
        Orthonormal similarity motions of the points at ``x0``; the points move only
        orthogonally to them.
    options : LMOptions

    Returns
    -------
    LMResult
        Raises numpy.linalg.LinAlgError if the reduced system cannot be factored at any
        damping (a degenerate block).
    """
    with single_threaded_blas():
        return _solve_lm(linearize, x0, layout, gauge_basis, options)


def _solve_lm(
    linearize: Linearize,
    x0: np.ndarray,
    layout: SchurLayout,
    gauge_basis: np.ndarray,
    options: LMOptions,
) -> LMResult:
    """Give :func:`solve_lm`'s result (the loop, with BLAS threads already set)."""
    c, n_i = layout.n_cams, layout.n_intrinsics
    offset = 6 * c + n_i
    b_pt = gauge_basis.reshape(layout.n_points, 3, N_GAUGE)
    x = np.asarray(x0, float).copy()
    res, jac = linearize(x, True)
    cost, weight = robust_loss(np.sum(res**2, 1), options.loss, options.f_scale_px)
    mu, nu, nfev = options.initial_trust_radius, 2.0, 1
    message = "iteration limit"
    rejected = it = 0
    for it in range(1, options.max_iterations + 1):
        if cost <= 1e-24 * len(res):
            message = "cost is zero"
            break
        res_w, jac_w = (res, jac) if options.loss == "linear" else _reweighted(res, jac, weight)
        gauge_rhs = -gauge_basis.T @ (x[offset:] - x0[offset:])
        nrm = normal_equations(layout, jac_w, res_w, b_pt, gauge_rhs)
        try:
            d_cam, d_intr, d_pt = damped_step(layout, nrm, 1.0 / mu)
        except np.linalg.LinAlgError:
            d_cam = None
        if d_cam is None or not np.all(np.isfinite(d_pt)):
            mu, nu, rejected = mu / nu, 2 * nu, rejected + 1
            if rejected > 30:
                raise np.linalg.LinAlgError("reduced camera system is singular at any damping")
            continue
        dx = np.concatenate([d_cam.reshape(-1), d_intr, d_pt.reshape(-1)])
        predicted = _model_decrease(layout, res_w, jac_w, d_cam, d_intr, d_pt)
        x_new = x + dx
        # With the Jacobian: most steps are accepted, and then it is needed anyway; unless
        # the model says this step ends the pass (the last step costs no Jacobian).
        last = predicted <= options.function_tolerance * cost
        res_new, jac_new = linearize(x_new, not last)
        nfev += 1
        cost_new, _ = robust_loss(np.sum(res_new**2, 1), options.loss, options.f_scale_px)
        step_small = np.linalg.norm(dx) <= options.parameter_tolerance * (
            np.linalg.norm(x) + options.parameter_tolerance
        )
        ratio = (cost - cost_new) / predicted if predicted > 0 else -1.0
        if np.isfinite(cost_new) and ratio > 1e-3:
            change = cost - cost_new
            x, cost = x_new, cost_new
            mu /= max(1.0 / options.max_radius_growth, 1.0 - (2.0 * ratio - 1.0) ** 3)
            nu, rejected = 2.0, 0
            log.debug("LM %d: cost %.9g, mu %.3g", it, cost, mu)
            if change <= options.function_tolerance * cost or step_small:
                message = "function tolerance" if not step_small else "parameter tolerance"
                break
            if jac_new is None:  # the model was wrong about this being the last step
                res_new, jac_new = linearize(x, True)
                nfev += 1
            res, jac = res_new, jac_new
            _, weight = robust_loss(np.sum(res**2, 1), options.loss, options.f_scale_px)
        else:
            if step_small:
                message = "parameter tolerance"
                break
            mu, nu, rejected = mu / nu, 2 * nu, rejected + 1
    return LMResult(x, cost, it, nfev, message)


def _reweighted(
    res: np.ndarray, jac: np.ndarray, weight: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Give residuals (M, 2) and Jacobian (M, 2, k) scaled by sqrt of the IRLS weights."""
    root = np.sqrt(weight)
    return res * root[:, None], jac * root[:, None, None]


def _model_decrease(
    layout: SchurLayout,
    res: np.ndarray,
    jac: np.ndarray,
    d_cam: np.ndarray,
    d_intr: np.ndarray,
    d_pt: np.ndarray,
) -> float:
    """Give the linear model's cost decrease ``-r.J dx - |J dx|^2 / 2`` of a step."""
    n_i = layout.n_intrinsics
    j_dx = (
        np.einsum("maj,mj->ma", jac[:, :, :6], d_cam[layout.cam_of_obs])
        + jac[:, :, 6 : 6 + n_i] @ d_intr
        + np.einsum("maj,mj->ma", jac[:, :, 6 + n_i :], d_pt[layout.pt_of_obs])
    )
    return -float(np.sum(res * j_dx)) - 0.5 * float(np.sum(j_dx**2))
