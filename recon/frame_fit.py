"""Frame and scale from the design: a robust similarity, and the trough-frame corners table.

The reconstruction's gauge is arbitrary; the trough frame is where the design corners
are. A few badly canted facets must not tilt it, so the similarity is refitted with
Tukey weights from a robust (MAD) scale of the residuals until it settles.
"""

from __future__ import annotations

import csv
import io
import logging
from dataclasses import dataclass

import numpy as np

from recon.checks import as_points
from recon.transforms import Sim3, umeyama

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class FrameFit:
    """Outcome of :func:`fit_frame`.

    Attributes
    ----------
    success : bool
    message : str
    trough_from_recon : Sim3 or None
    residuals_m : (P,) ndarray
        Distance of each mapped point from its design position (NaN for unused points).
    weight : (P,) ndarray
        Final Tukey weight (0 = treated as an outlier).
    rms_m : float
        Weighted RMS of the residuals.
    outliers : int
        Points given weight 0 (further from the design than Tukey's limit).
    """

    success: bool
    message: str
    trough_from_recon: Sim3 | None = None
    residuals_m: np.ndarray | None = None
    weight: np.ndarray | None = None
    rms_m: float = float("nan")
    outliers: int = 0


def fit_frame(
    points_recon: np.ndarray,
    points_design_m: np.ndarray,
    *,
    with_scale: bool = True,
    floor_m: float = 0.002,
    tukey_c: float = 4.685,
    iterations: int = 30,
) -> FrameFit:
    """Give the robust similarity ``trough_from_recon`` carrying points onto the design.

    Parameters
    ----------
    points_recon : (P, 3) ndarray
        Reconstructed points (NaN rows are ignored).
    points_design_m : (P, 3) ndarray
        Their design positions in the trough frame.
    with_scale : bool
        Fit the scale (the design is the only scale).
    floor_m : float
        Least robust scale: residuals within a few of this are never down-weighted (the
        canting and sag of good facets).
    tukey_c : float
        Tukey's biweight constant, in robust sigmas.
    iterations : int

    Returns
    -------
    FrameFit
        ``success=False`` with a reason if fewer than 4 usable, non-collinear points.
    """
    source = as_points(points_recon, 3, "points_recon")
    target = as_points(points_design_m, 3, "points_design_m")
    if source.shape != target.shape:
        raise ValueError(f"fit_frame: {source.shape} points for {target.shape} design points")
    ok = np.all(np.isfinite(source), 1) & np.all(np.isfinite(target), 1)
    if ok.sum() < 4:
        return FrameFit(False, f"only {int(ok.sum())} points to fit the frame (need 4)")
    centred = target[ok] - target[ok].mean(0)
    sv = np.linalg.svd(centred, compute_uv=False)
    if sv[1] < 1e-6 * max(sv[0], 1e-300):
        return FrameFit(False, "the design points are collinear: the frame is not fixed")
    weight = ok.astype(float)
    sim = umeyama(source[ok], target[ok], with_scale=with_scale)
    for _ in range(iterations):
        resid = np.linalg.norm(sim.apply(np.where(ok[:, None], source, 0.0)) - target, axis=1)
        sigma = max(1.4826 * np.median(resid[ok]), floor_m)
        u = resid / (tukey_c * sigma)
        new = np.where(ok & (u < 1.0), (1.0 - u**2) ** 2, 0.0)
        if new.sum() < 4:
            break
        previous = sim
        sim = umeyama(source[new > 0], target[new > 0], with_scale=with_scale, weights=new[new > 0])
        weight = new
        step = np.abs(sim.apply(source[ok]) - previous.apply(source[ok])).max()
        if step < 1e-9:
            break
    resid = np.full(len(source), np.nan)
    resid[ok] = np.linalg.norm(sim.apply(source[ok]) - target[ok], axis=1)
    rms = float(np.sqrt(np.sum(weight[ok] * resid[ok] ** 2) / weight[ok].sum()))
    outliers = int(np.sum(ok & (weight == 0)))
    message = f"{int(ok.sum())} points, {outliers} down-weighted to 0, rms {1000 * rms:.2f} mm"
    log.info("frame fit: %s, scale %.6f", message, sim.scale)
    return FrameFit(True, message, sim, resid, weight, rms, outliers)


def transform_covariance(covariance: np.ndarray, sim: Sim3) -> np.ndarray:
    """Give point covariances (P, 3, 3) carried through ``sim``: ``s^2 R C R^T``."""
    r = sim.rotation
    return sim.scale**2 * np.einsum("ij,pjk,lk->pil", r, covariance, r)


def corners_csv(
    keys: np.ndarray, points_trough_m: np.ndarray, sigma_mm: np.ndarray, views: np.ndarray
) -> str:
    """Give corners.csv text: ``row,col,corner,x,y,z,sigma_mm,views``.

    Parameters
    ----------
    keys : (P, 3) int ndarray
        ``(row, col, corner)`` of each point.
    points_trough_m : (P, 3) ndarray
        Rows with NaN are left out (corners not reconstructed).
    sigma_mm : (P,) ndarray
        3D standard deviation, mm (NaN is written empty).
    views : (P,) int ndarray
        Observations used per corner.
    """
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(("row", "col", "corner", "x", "y", "z", "sigma_mm", "views"))
    for key, point, sigma, n in zip(keys, points_trough_m, sigma_mm, views, strict=True):
        if not np.all(np.isfinite(point)):
            continue
        sig = f"{sigma:.4f}" if np.isfinite(sigma) else ""
        writer.writerow((*(int(k) for k in key), *(f"{v:.6f}" for v in point), sig, int(n)))
    return out.getvalue()
