"""Images whose ids neither they nor their prior settle, settled by the rest of the flight.

A collector repeats by whole modules and a consumer drone's GNSS is good to metres, so an
image that shows neither end of a collector fits the grid a module off as well as the
right one, and its prior may not rule either out (recon.column_check): detection then
skips it and gives its corners under each labelling. The flight's other images fix the
corners in 3D. Under the right labelling an image's corners land on the points they are,
within what those points' covariance and the image's noise allow; under a wrong one on
another module's corners, which differ from them by the facets' own errors (millimetres).
On et150-lawnmower's view 13, resected against the block of the views not tied: median
residual 0.07 px (0.4 sigmas) under the right labelling, 0.63 px (3.6 sigmas) a module
off; over its four tied views 0.07 to 0.13 px against 0.53 to 0.63.

An image is settled only when one labelling fits within those sigmas and each other one
clearly worse, every one tested on corners the block has; otherwise it stays out.
Near-perfect facets differ too little between modules to tell, and those images stay
out: a wrong id is the worst outcome.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from detect.observations import Observations
from detect.settings import FromTable
from recon.reconstruction import Reconstruction
from recon.robust_pnp import robust_pnp
from recon.triangulate import pnp_pose


@dataclass(frozen=True)
class TiedIdsConfig(FromTable):
    """How the flight settles images skipped as ambiguous (``[reconstruction.tied_ids]``)."""

    TABLE: ClassVar[str] = "reconstruction.tied_ids"

    enabled: bool = True
    min_corners: int = 12  # of a labelling's corners, the block must have this many ...
    # ... placed to this (mm, 1 sigma, largest axis): a module's facets differ from the
    # next's by millimetres, and a corner the block holds worse cannot tell them (a folded
    # or weakly linked part's corners are at metres).
    max_corner_sigma_mm: float = 2.0
    # The right labelling's residuals, at most this many times (at the median) what the
    # block's corners and the image's noise allow (a labelling that fits a badly placed
    # part of the block is no answer) ...
    max_sigmas: float = 3.0
    # ... and every other labelling's median residual at least this times its.
    min_rival_ratio: float = 2.0
    noise_floor_px: float = 0.02  # the image's noise per axis, at least (noise-free blocks)
    huber_px: float = 1.0  # robust resection

    def __post_init__(self) -> None:
        if (
            self.min_corners < 6
            or self.max_corner_sigma_mm <= 0
            or self.max_sigmas <= 1
            or self.min_rival_ratio <= 1
            or self.noise_floor_px <= 0
        ):
            raise ValueError(
                "tied_ids: min_corners must be >= 6, max_sigmas and min_rival_ratio > 1,"
                " max_corner_sigma_mm and noise_floor_px > 0"
            )


@dataclass(frozen=True)
class TiedVerdict:
    """What the block makes of one image's labellings.

    Attributes
    ----------
    chosen : int or None
        Index of the labelling taken; None when the block does not settle it.
    median_px : tuple of float
        Each labelling's median resection residual (px); NaN where the block has too few
        of its corners.
    median_sigmas : tuple of float
        The same over what each residual's corner and the image's noise allow (about 1
        for a right labelling on honest covariances).
    message : str
        Why, in a line.
    """

    chosen: int | None
    median_px: tuple[float, ...]
    median_sigmas: tuple[float, ...]
    message: str


# The median of a 2D Gaussian's radius, in its sigmas per axis: sqrt(2 ln 2).
_RAYLEIGH_MEDIAN = float(np.sqrt(2.0 * np.log(2.0)))


def block_median_px(reconstruction: Reconstruction) -> float:
    """Give the median reprojection residual (px) of the adjustment's inliers."""
    residuals = np.linalg.norm(reconstruction.residuals_px[reconstruction.inlier], axis=1)
    return float(np.median(residuals)) if len(residuals) else float("nan")


def resection_residuals(
    reconstruction: Reconstruction,
    observations: Observations,
    noise_px: float,
    config: TiedIdsConfig,
) -> tuple[float, float]:
    """Give the median residual of ``observations`` (one image) resected against the
    block's corners seen in two views or more and placed to ``max_corner_sigma_mm``, in px
    and in the sigmas those corners' covariance and ``noise_px`` (per axis) allow; NaN
    when fewer than ``min_corners`` are, inf when no pose is found."""
    rec = reconstruction
    r, c, k = observations.row, observations.col, observations.corner
    inside = (r >= 0) & (r < rec.design.n_rows) & (c >= 0) & (c < rec.design.n_cols)
    r, c, k, uv = r[inside], c[inside], k[inside], observations.uv_px[inside]
    points = rec.corners_trough_m[r, c, k]  # (n, 3)
    cov = rec.corner_cov_trough_m2[r, c, k]  # (n, 3, 3)
    finite = np.isfinite(cov).all(axis=(1, 2))
    worst_sigma_mm = np.full(len(cov), np.inf)
    if finite.any():
        largest = np.linalg.eigvalsh(cov[finite])[:, -1]
        worst_sigma_mm[finite] = 1e3 * np.sqrt(np.maximum(largest, 0.0))
    known = (
        np.isfinite(points).all(axis=1)
        & (rec.corner_views[r, c, k] >= 2)
        & (worst_sigma_mm <= config.max_corner_sigma_mm)
    )
    if known.sum() < config.min_corners:
        return float("nan"), float("nan")
    points, uv, cov = points[known], uv[known], cov[known]
    start, _ = pnp_pose(rec.camera, points, uv)
    if start is None:
        return float("inf"), float("inf")
    pose, residual_px = robust_pnp(rec.camera, points, uv, start, config.huber_px)
    if pose is None:
        return float("inf"), float("inf")
    # The corners' own uncertainty, seen from this camera (n, 2, 2), and the image's noise.
    jac = rec.camera.project_jacobian(pose.apply(points)) @ pose.rotation  # (n, 2, 3)
    cov_uv = jac @ cov @ jac.transpose(0, 2, 1)
    sigma_px = np.sqrt(0.5 * np.trace(cov_uv, axis1=1, axis2=2) + noise_px**2)
    median_sigmas = float(np.median(residual_px / sigma_px)) / _RAYLEIGH_MEDIAN
    return float(np.median(residual_px)), median_sigmas


def settle(
    reconstruction: Reconstruction,
    alternatives: tuple[Observations, ...],
    config: TiedIdsConfig = TiedIdsConfig(),
) -> TiedVerdict:
    """Give the labelling of one image the block supports, if it clearly supports one.

    Parameters
    ----------
    reconstruction : Reconstruction
        The flight without this image.
    alternatives : tuple of Observations
        The image's corners under each labelling it could not tell apart.
    """
    # The image's noise per axis, from the block's: its residuals' median radius.
    noise_px = max(block_median_px(reconstruction) / _RAYLEIGH_MEDIAN, config.noise_floor_px)
    found = [resection_residuals(reconstruction, a, noise_px, config) for a in alternatives]
    medians = tuple(m for m, _ in found)
    sigmas = tuple(z for _, z in found)
    shown = ", ".join(f"{m:.2f}" for m in medians)
    if len(medians) < 2:
        return TiedVerdict(None, medians, sigmas, "fewer than two labellings to compare")
    if any(len(a) == 0 for a in alternatives):
        return TiedVerdict(None, medians, sigmas, "a tied labelling gave no corners to test")
    if not np.isfinite(medians).all():
        return TiedVerdict(
            None, medians, sigmas,
            f"the flight's other images do not place {config.min_corners} corners of every"
            f" labelling to {config.max_corner_sigma_mm:g} mm (median residuals {shown} px)",
        )  # fmt: skip
    order = np.argsort(medians)
    best, second = medians[order[0]], medians[order[1]]
    if not sigmas[order[0]] <= config.max_sigmas:
        return TiedVerdict(
            None, medians, sigmas,
            f"no labelling fits the flight's corners (median residuals {shown} px, the best"
            f" {sigmas[order[0]]:.1f} sigmas)",
        )  # fmt: skip
    # (Against the noise floor too: on noise-free corners two labellings' zeros differ
    # by round-off alone.)
    if not second >= config.min_rival_ratio * max(best, config.noise_floor_px):
        return TiedVerdict(
            None, medians, sigmas,
            f"the flight's corners fit its labellings alike (median residuals {shown} px)",
        )  # fmt: skip
    return TiedVerdict(
        int(order[0]), medians, sigmas,
        f"labelling settled by the flight's other images (median residuals {shown} px,"
        f" the chosen {sigmas[order[0]]:.1f} sigmas)",
    )  # fmt: skip
