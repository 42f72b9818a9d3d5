"""Module-wide figures: best-fit focal length, torsion along the module, RMS canting, SDx."""

from __future__ import annotations

import numpy as np


def fit_focal_length(
    points_trough_m: np.ndarray, cov_m2: np.ndarray
) -> tuple[float, float, np.ndarray]:
    """Give the focal length of the parabola best fitting points in the trough frame.

    Fits ``z = a + b x + x^2 / (4 f)`` by weighted linear least squares (a and b absorb a
    residual frame offset and tilt), each point weighted by its variance along z plus the
    slope-scaled variance along x. The sigma is scaled up by the reduced chi-square when
    the points scatter more than their covariance says (canting and offsets do that).

    Parameters
    ----------
    points_trough_m : (P, 3) ndarray
        NaN rows are ignored.
    cov_m2 : (P, 3, 3) ndarray
        NaN covariances count as 1 mm isotropic.

    Returns
    -------
    focal_length_m, sigma_m : float
        NaN if fewer than 4 points.
    coefficients : (3,) ndarray
        a (m), b, c = 1 / (4 f) (1/m).
    """
    points = np.asarray(points_trough_m, float).reshape(-1, 3)
    cov = np.asarray(cov_m2, float).reshape(-1, 3, 3)
    ok = np.all(np.isfinite(points), axis=1)
    if ok.sum() < 4:
        return float("nan"), float("nan"), np.full(3, np.nan)
    x, z = points[ok, 0], points[ok, 2]
    c = cov[ok]
    var_z = np.where(np.isfinite(c[:, 2, 2]), c[:, 2, 2], 1e-6)
    var_x = np.where(np.isfinite(c[:, 0, 0]), c[:, 0, 0], 1e-6)
    design = np.stack([np.ones_like(x), x, x**2], axis=1)
    coef0 = np.linalg.lstsq(design, z, rcond=None)[0]
    slope = coef0[1] + 2 * coef0[2] * x
    w = 1.0 / (var_z + slope**2 * var_x)
    normal = design.T @ (design * w[:, None])
    coef = np.linalg.solve(normal, design.T @ (w * z))
    resid = z - design @ coef
    dof = max(len(z) - 3, 1)
    chi2_red = float(np.sum(w * resid**2) / dof)
    cov_coef = np.linalg.inv(normal) * max(chi2_red, 1.0)
    focal = 1.0 / (4.0 * coef[2])
    sigma = float(np.sqrt(cov_coef[2, 2]) / (4.0 * coef[2] ** 2))
    return float(focal), sigma, coef


def column_rotation(
    canting_y_mrad: np.ndarray, sigma_mrad: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Give each facet column's rotation about y: the weighted mean over its rows.

    Parameters
    ----------
    canting_y_mrad, sigma_mrad : (R, C) ndarray
        NaN where not measured.

    Returns
    -------
    rotation_mrad, sigma_mrad : (C,) ndarray
        NaN for a column without a measured facet.
    """
    value = np.asarray(canting_y_mrad, float)
    sigma = np.asarray(sigma_mrad, float)
    ok = np.isfinite(value) & np.isfinite(sigma) & (sigma > 0)
    w = np.where(ok, 1.0 / np.where(ok, sigma, 1.0) ** 2, 0.0)
    total = w.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(total > 0, (w * np.where(ok, value, 0.0)).sum(axis=0) / total, np.nan)
        out_sigma = np.where(total > 0, 1.0 / np.sqrt(total), np.nan)
    return mean, out_sigma


def torsion_slope(
    y_m: np.ndarray, rotation_mrad: np.ndarray, sigma_mrad: np.ndarray
) -> tuple[float, float]:
    """Give the weighted linear trend of column rotation along y (mrad/m) and its sigma."""
    ok = np.isfinite(rotation_mrad) & np.isfinite(sigma_mrad) & (sigma_mrad > 0)
    if ok.sum() < 2:
        return float("nan"), float("nan")
    y = np.asarray(y_m, float)[ok]
    design = np.stack([np.ones_like(y), y], axis=1)
    # Solved by SVD of the whitened rows (each scaled by the surest column's sigma over its
    # own, which keeps them near 1): the normal equations square the conditioning, and lost
    # a column far surer than the rest (noise-free corners) to rounding, singular then.
    sigma = sigma_mrad[ok]
    scale = sigma.min() / sigma
    u, s, vt = np.linalg.svd(design * scale[:, None], full_matrices=False)
    coef = vt.T @ ((u.T @ (scale * rotation_mrad[ok])) / s)
    slope_var = float(np.sum((vt[:, 1] / s) ** 2))
    return float(coef[1]), float(sigma.min() * np.sqrt(slope_var))


def rms(values: np.ndarray) -> float:
    """Give the RMS of the finite values (NaN if none)."""
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    return float(np.sqrt(np.mean(v**2))) if v.size else float("nan")
