"""Sub-pixel facet edges by fitting blurred-edge models to linear-intensity profiles.

The first estimates (gap-line centroid, gradient centroid: detect.subpixel) are biased
in two ways this module removes:

- Cameras encode intensity with a tone curve (about v = L^(1/2.2)). A blurred step is
  symmetric about the edge in linear light only, so the profiles are linearised first.
- A gap narrower than the blur is two steps whose blurred flanks overlap, and the facets
  on either side differ in brightness. Reading the gap's centre and subtracting half the
  design width carries every error of the gap's true width (facet offsets of 1 mm are
  0.26 px at 14 m) into the edge. Here both edges of the gap are fitted, with the three
  levels (this facet, gap, next facet) and the blur width free, and the design width as
  a prior: a gap narrower than about 2.5 blur sigmas (motion blur, defocus) shows its
  width too weakly to fit it alone, and what is seen through it is no flat level.

Each profile is fitted by variable projection: for given edge positions and blur, the
levels follow from a linear least-squares solve; Gauss-Newton moves the positions and
the blur, all profiles at once.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import erf


@dataclass(frozen=True)
class EdgeFitConfig:
    """Edge model fitting settings."""

    enabled: bool = True  # False: keep the centroid estimates
    gamma: float = 2.2  # tone curve to undo (linear = encoded ** gamma); 1 for linear images
    window_px: float = 4.0  # samples this far beyond the outer edges take part
    iterations: int = 8
    subsample: int = 2  # every n-th profile sample is fitted (0.5 px apart: blur >= 0.6 px)
    free_width_min_px: float = (
        0.0  # narrower gaps keep their design width (0: none; measured worse)
    )
    # A gap narrower than the blur trades its width against its depth, and what is seen
    # through it (the frame's beams, lit or shaded, the ground) is no flat level: a free
    # width wandered by a pixel or more. The design width is a prior of this standard
    # deviation, as a share of it (true gaps differ by facet offsets: 15-20 % measured
    # on et150-orbit and -hard); 0: no prior.
    width_prior_share: float = 0.3
    # The prior's weight against the data's is the fit's RMS residual over this share
    # of the design width, times this: samples 0.5 px apart of a blurred, compressed
    # picture are not independent, so the data count for less than their number.
    width_prior_weight: float = 1.0
    # A gap wider than this many blur sigmas shows its width itself: its prior widens
    # as the square of how much wider (0: the same prior for every gap).
    width_prior_free_sigmas: float = 2.5
    sigma0_px: float = 1.0  # starting blur (1 sigma of a Gaussian)
    max_move_px: float = 1.5  # a fit moving farther from its start is not trusted
    sigma_range_px: tuple[float, float] = (0.2, 4.0)  # fitted blur outside: not trusted


@dataclass(frozen=True)
class EdgeFit:
    """Fitted edges, shape (M,).

    Attributes
    ----------
    edge_px : (M,) ndarray
        This facet's edge along the profile (s coordinates).
    far_edge_px : (M,) ndarray
        The other side of the gap (NaN for a step).
    sigma_px : (M,) ndarray
        Fitted blur.
    rms : (M,) ndarray
        RMS residual in linear intensity.
    ok : (M,) bool ndarray
    levels : (M, P) ndarray
        Fitted linear levels: this facet, beyond (a step), or this facet, gap, next facet.
    """

    edge_px: np.ndarray
    far_edge_px: np.ndarray
    sigma_px: np.ndarray
    rms: np.ndarray
    ok: np.ndarray
    levels: np.ndarray | None = None


def linear_lut(gamma: float) -> np.ndarray:
    """Give the (256,) float table from 8-bit encoded values to linear intensity."""
    return ((np.arange(256, dtype=np.float64) / 255.0) ** gamma).astype(np.float32)


def sample_linear(
    image: np.ndarray, centre_uv_px: np.ndarray, normal: np.ndarray, s_px: np.ndarray,
    lut: np.ndarray,
) -> np.ndarray:  # fmt: skip
    """Give linear intensities at ``centre + s * normal``, bilinear in linear light.

    Interpolating encoded values and then linearising would bend the profile across an
    edge; the four neighbours are linearised first.

    Parameters
    ----------
    image : (H, W) uint8 ndarray
    centre_uv_px, normal : (M, 2) ndarray
    s_px : (S,) ndarray
    lut : (256,) ndarray

    Returns
    -------
    (M, S) float64 ndarray
        NaN where a sample falls outside the image.
    """
    pts = centre_uv_px[:, None, :] + s_px[None, :, None] * normal[:, None, :]
    h, w = image.shape[:2]
    x, y = pts[..., 0], pts[..., 1]
    inside = (x >= 0) & (y >= 0) & (x <= w - 1) & (y <= h - 1)
    x0 = np.clip(np.floor(x), 0, w - 2).astype(np.intp)
    y0 = np.clip(np.floor(y), 0, h - 2).astype(np.intp)
    fx, fy = np.clip(x - x0, 0, 1), np.clip(y - y0, 0, 1)
    v00 = lut[image[y0, x0]]
    v01 = lut[image[y0, x0 + 1]]
    v10 = lut[image[y0 + 1, x0]]
    v11 = lut[image[y0 + 1, x0 + 1]]
    out = (v00 * (1 - fx) + v01 * fx) * (1 - fy) + (v10 * (1 - fx) + v11 * fx) * fy
    return np.where(inside, out, np.nan)


def _basis(s: np.ndarray, theta: np.ndarray, two: bool) -> np.ndarray:
    """Give the model's basis functions, (M, S, 3) for a gap, (M, S, 2) for a step."""
    sigma = np.exp(theta[:, -1])[:, None]
    phi1 = 0.5 * (1.0 + erf((s - theta[:, 0:1]) / (np.sqrt(2.0) * sigma)))
    if not two:
        return np.stack([1.0 - phi1, phi1], axis=-1)
    far = theta[:, 0:1] + theta[:, 1:2]  # a gap is parametrised by its edge and width
    phi2 = 0.5 * (1.0 + erf((s - far) / (np.sqrt(2.0) * sigma)))
    return np.stack([1.0 - phi1, phi1 - phi2, phi2], axis=-1)


def _residual(y: np.ndarray, w: np.ndarray, s: np.ndarray, theta: np.ndarray, two: bool):
    basis = _basis(s, theta, two)
    bw = basis * w[..., None]
    # Batched matmul, not einsum: the same sums, several times quicker on (M, S, 3).
    bw_t = bw.transpose(0, 2, 1)
    normal = bw_t @ basis + 1e-9 * np.eye(basis.shape[-1])
    rhs = bw_t @ y[..., None]
    coef = np.linalg.solve(normal, rhs)[..., 0]
    return ((basis @ coef[..., None])[..., 0] - y) * np.sqrt(w), coef


def fit_edge_models(
    profiles: np.ndarray,
    s_px: np.ndarray,
    edge0_px: np.ndarray,
    far0_px: np.ndarray | None,
    reach_out_px: np.ndarray | None = None,
    config: EdgeFitConfig = EdgeFitConfig(),
) -> EdgeFit:
    """Give every profile's edge(s) fitted as blurred steps of unknown levels.

    Parameters
    ----------
    profiles : (M, S) ndarray
        Linear intensities at ``s_px`` (s positive out of the facet).
    s_px : (S,) ndarray
    edge0_px : (M,) ndarray
        Starting position of this facet's edge.
    far0_px : (M,) ndarray or None
        Starting position of the gap's far edge; None fits one step per profile.
    reach_out_px : (M,) ndarray, optional
        For steps: how far beyond the edge samples take part (less than a wide gap's
        width, so the next facet stays out); ``window_px`` when not given.
    """
    two = far0_px is not None
    m = len(profiles)
    s = np.broadcast_to(s_px[None, :], profiles.shape)
    if two:
        outer = far0_px + config.window_px
    else:
        reach = np.full(m, config.window_px) if reach_out_px is None else reach_out_px
        outer = edge0_px + reach
    w = (s >= edge0_px[:, None] - config.window_px) & (s <= outer[:, None])
    w = (w & np.isfinite(profiles)).astype(np.float64)
    y = np.nan_to_num(profiles.astype(np.float64))
    width0 = far0_px - edge0_px if two else None
    cols = [edge0_px] + ([width0] if two else []) + [np.full(m, np.log(config.sigma0_px))]
    theta = np.stack(cols, axis=1).astype(np.float64)
    start = theta.copy()
    prior = two and config.width_prior_share > 0
    if prior:
        width_sd = config.width_prior_share * np.maximum(width0, 0.5)
    n_used = np.maximum(w.sum(axis=1), 1.0)
    step = 1e-3
    for _ in range(config.iterations):
        r0, _ = _residual(y, w, s, theta, two)
        jac = np.empty((*r0.shape, theta.shape[1]))  # forward differences
        for k in range(theta.shape[1]):
            t = theta.copy()
            t[:, k] += step
            jac[..., k] = (_residual(y, w, s, t, two)[0] - r0) / step
        jac_t = jac.transpose(0, 2, 1)
        jtj = jac_t @ jac + 1e-9 * np.eye(theta.shape[1])
        jtr = jac_t @ r0[..., None]
        if prior:
            # One more residual, (width - design) / sd in units of the data's RMS.
            rms = np.sqrt((r0**2).sum(axis=1) / np.maximum(n_used - 5.0, 1.0))
            sd = width_sd
            if config.width_prior_free_sigmas > 0:
                blur = np.exp(theta[:, -1])
                sd = sd * np.maximum(1.0, width0 / (config.width_prior_free_sigmas * blur)) ** 2
            scale = config.width_prior_weight * rms / sd
            jtj[:, 1, 1] += scale**2
            jtr[:, 1, 0] += scale**2 * (theta[:, 1] - width0)
        delta = -np.linalg.solve(jtj, jtr)[..., 0]
        if two:
            # A gap narrower than the blur trades width against depth: keep its design
            # width there (the centre line is still fitted), free it where it is wide.
            delta[width0 < config.free_width_min_px, 1] = 0.0
        theta += np.clip(delta, -0.5, 0.5)
        if two:
            theta[:, 1] = np.maximum(theta[:, 1], 0.1)
    r, levels = _residual(y, w, s, theta, two)
    n = np.maximum(w.sum(axis=1), 1.0)
    rms = np.sqrt((r**2).sum(axis=1) / n)
    sigma = np.exp(theta[:, -1])
    ok = (
        np.isfinite(theta).all(axis=1)
        & (np.abs(theta[:, 0] - start[:, 0]) <= config.max_move_px)
        & (sigma >= config.sigma_range_px[0])
        & (sigma <= config.sigma_range_px[1])
        & (w.sum(axis=1) >= 8)
    )
    far = theta[:, 0] + theta[:, 1] if two else np.full(m, np.nan)
    return EdgeFit(theta[:, 0], far, sigma, rms, ok, levels)
