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

from collections.abc import Callable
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
    # A profile whose step falls below this (px for its edges, log blur for its blur) is
    # left where it is.
    converged_step: float = 1e-4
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
    s_px : (S,) or (M, S) ndarray
        Shared by every profile, or each profile's own (ascending).
    lut : (256,) ndarray

    Returns
    -------
    (M, S) float64 ndarray
        NaN where a sample falls outside the image.
    """
    s_px = np.atleast_2d(s_px)  # (1, S) or (M, S)
    out = np.empty((len(centre_uv_px), s_px.shape[1]))
    # Blocks of rows whose dozen temporaries stay in the core's cache: twice as quick as
    # the whole batch at once, element for element the same arithmetic.
    for i in range(0, len(out), _BLOCK_ROWS):
        rows = slice(i, i + _BLOCK_ROWS)
        s_rows = s_px if len(s_px) == 1 else s_px[rows]
        _sample_linear_rows(image, centre_uv_px[rows], normal[rows], s_rows, lut, out[rows])
    return out


_BLOCK_ROWS = 512  # profile rows per block of sample_linear (about 100 kB per temporary)


def _sample_linear_rows(
    image: np.ndarray, centre_uv_px: np.ndarray, normal: np.ndarray, s_px: np.ndarray,
    lut: np.ndarray, out: np.ndarray,
) -> None:  # fmt: skip
    """Write :func:`sample_linear`'s intensities of a block of rows into ``out`` (M, S);
    ``s_px`` is (1, S) or (M, S)."""
    h, w = image.shape[:2]
    x = normal[:, 0:1] * s_px
    x += centre_uv_px[:, 0:1]
    y = normal[:, 1:2] * s_px
    y += centre_uv_px[:, 1:2]
    # A profile's samples lie between its ends (s ascends along it): only profiles with
    # an end outside the image can have samples outside it.
    ends_x, ends_y = x[:, [0, -1]], y[:, [0, -1]]
    ends_in = (ends_x >= 0) & (ends_y >= 0) & (ends_x <= w - 1) & (ends_y <= h - 1)
    cut = np.flatnonzero(~ends_in.all(axis=1))
    # Inside the image, truncation is the floor; the last row and column read the pair
    # before them (with a weight of 1 on the last).
    x0 = np.minimum(x.astype(np.intp), w - 2)
    y0 = np.minimum(y.astype(np.intp), h - 2)
    if len(cut):
        xc, yc = x[cut], y[cut]
        outside = ~((xc >= 0) & (yc >= 0) & (xc <= w - 1) & (yc <= h - 1))
        x0[cut] = np.clip(np.floor(xc), 0, w - 2).astype(np.intp)
        y0[cut] = np.clip(np.floor(yc), 0, h - 2).astype(np.intp)
    fx = np.subtract(x, x0, out=x)
    fy = np.subtract(y, y0, out=y)
    # Flat indices: one gather per neighbour, several times quicker than image[y, x].
    flat = image.reshape(-1)
    i00 = y0
    i00 *= w
    i00 += x0
    index = x0  # reused for the other three neighbours' indices
    # (v00 (1 - fx) + v01 fx) (1 - fy) + (v10 (1 - fx) + v11 fx) fy, in that order.
    value = lut.take(flat.take(i00))
    gx = 1.0 - fx
    top = np.multiply(value, gx, out=out)
    lut.take(flat.take(np.add(i00, 1, out=index)), out=value)
    tmp = value * fx
    top += tmp
    lut.take(flat.take(np.add(i00, w, out=index)), out=value)
    bottom = np.multiply(value, gx, out=gx)
    lut.take(flat.take(np.add(i00, w + 1, out=index)), out=value)
    np.multiply(value, fx, out=tmp)
    bottom += tmp
    top *= np.subtract(1.0, fy, out=tmp)
    bottom *= fy
    top += bottom
    if len(cut):
        top[cut] = np.where(outside, np.nan, top[cut])


@dataclass(frozen=True)
class _Step:
    """A blurred unit step at the samples (M, W): its value and the normal density there
    (both weighted), the standardised distance ``u = (s - centre) / sigma`` and its
    square."""

    phi: np.ndarray
    pdf: np.ndarray
    u: np.ndarray
    u2: np.ndarray

    @classmethod
    def at(cls, s: np.ndarray, centre: np.ndarray, sigma: np.ndarray, w: np.ndarray) -> _Step:
        """Give the step at ``centre`` (M, 1) of blur ``sigma`` (M, 1) at ``s`` (M, W),
        times the samples' weights ``w`` (M, W, 0 or 1), its value and density both: the
        moved steps of :meth:`moved` and :meth:`blurred` are then weighted too."""
        # The same operations in the same order as u = (s - centre) / sigma and so on,
        # but in place: on these blocks the temporaries cost a third as much as erf and
        # exp themselves.
        u = s - centre
        phi = _step_value(u, sigma, w)
        u /= sigma
        u2 = u * u
        pdf = np.multiply(u2, -0.5)
        np.exp(pdf, out=pdf)
        pdf *= 1.0 / np.sqrt(2.0 * np.pi)
        pdf *= w
        return cls(phi, pdf, u, u2)

    def moved(self, a: np.ndarray) -> np.ndarray:
        """Give the step at ``u - a``, its centre moved by ``a`` (M, 1) blurs (below 0.06).

        The fit's finite differences move an edge by 1e-3 px: a Taylor series to fourth
        order gives the moved step to 1e-13 for the blurs a fit keeps (0.2 px and more;
        3e-12 at 0.05 px) at a fraction of erf's cost, so the differences are those of
        erf itself (tests/test_detect_units.py). With phi' = pdf, pdf' = -u pdf:
        phi(u - a) = phi - pdf (c0 + c1 u + c2 u^2 + c3 u^3), the c's of ``a`` alone.
        """
        a2 = a * a
        a3 = a2 * a
        a4 = a3 * a
        out = (a4 / 24.0) * self.u
        out += a3 / 6.0
        out *= self.u
        out += a2 / 2.0 - a4 / 8.0
        out *= self.u
        out += a - a3 / 6.0
        out *= self.pdf
        return np.subtract(self.phi, out, out=out)

    def blurred(self, shrink: float) -> np.ndarray:
        """Give the step at ``u (1 - shrink)``, its blur grown by 1 / (1 - shrink) (the
        fit's finite difference in log blur, 1e-3), by the same series in the move
        ``a = u shrink``: phi - pdf u (k0 + k1 u^2 + k2 u^4 + k3 u^6), the k's of
        ``shrink`` alone (to 1e-13 as :meth:`moved`, where the density is not nil)."""
        k = shrink
        out = (k**4 / 24.0) * self.u2
        out += k**3 / 6.0 - k**4 / 8.0
        out *= self.u2
        out += k**2 / 2.0 - k**3 / 6.0
        out *= self.u2
        out += k
        out *= self.u
        out *= self.pdf
        return np.subtract(self.phi, out, out=out)


def _step_value(off: np.ndarray, sigma: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Give the blurred unit step ``0.5 (1 + erf(off / (sqrt 2 sigma)))`` times the weights
    ``w`` (M, W), at distances ``off`` (M, W) from its centre, for blurs (M, 1)."""
    phi = off / (np.sqrt(2.0) * sigma)
    erf(phi, out=phi)
    phi += 1.0
    phi *= 0.5
    phi *= w
    return phi


def solve_spd(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Give x with a x = b for symmetric positive definite ``a`` (M, P, P) of a few
    unknowns, and ``b`` (M, P) or (M, P, K), by Cholesky written out: a tenth of
    np.linalg.solve's cost on such small systems, the same to 1e-15 where they are well
    conditioned (both are at the rounding times the condition number otherwise)."""
    p = a.shape[-1]
    if b.ndim == 2 and p in (2, 3):
        return _solve_spd_small(a, b)
    # The lower factor column by column, each entry's sum taken in order of k (as
    # :func:`_solve_spd_small` writes it out).
    low: dict[tuple[int, int], np.ndarray] = {}
    for j in range(p):
        d = a[:, j, j]
        for k in range(j):
            d = d - low[j, k] * low[j, k]
        low[j, j] = np.sqrt(d)
        for i in range(j + 1, p):
            e = a[:, i, j]
            for k in range(j):
                e = e - low[i, k] * low[j, k]
            low[i, j] = e / low[j, j]
    if b.ndim == 3:  # K right-hand sides at once
        low = {key: v[:, None] for key, v in low.items()}
    z: list[np.ndarray] = []
    for i in range(p):
        e = b[:, i]
        for k in range(i):
            e = e - low[i, k] * z[k]
        z.append(e / low[i, i])
    x: dict[int, np.ndarray] = {}
    for i in reversed(range(p)):
        e = z[i]
        for k in range(i + 1, p):
            e = e - low[k, i] * x[k]
        x[i] = e / low[i, i]
    return np.stack([x[i] for i in range(p)], axis=1)


def _solve_spd_small(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Give :func:`solve_spd`'s x for 2 or 3 unknowns and one right-hand side (the edge
    fits' systems), written out by hand: its dozens of calls cost less so."""
    if a.shape[-1] == 2:
        l00 = np.sqrt(a[:, 0, 0])
        l10 = a[:, 1, 0] / l00
        l11 = np.sqrt(a[:, 1, 1] - l10 * l10)
        z0 = b[:, 0] / l00
        x1 = (b[:, 1] - l10 * z0) / l11 / l11
        return np.stack([(z0 - l10 * x1) / l00, x1], axis=1)
    l00 = np.sqrt(a[:, 0, 0])
    l10, l20 = a[:, 1, 0] / l00, a[:, 2, 0] / l00
    l11 = np.sqrt(a[:, 1, 1] - l10 * l10)
    l21 = (a[:, 2, 1] - l20 * l10) / l11
    l22 = np.sqrt(a[:, 2, 2] - l20 * l20 - l21 * l21)
    z0 = b[:, 0] / l00
    z1 = (b[:, 1] - l10 * z0) / l11
    x2 = (b[:, 2] - l20 * z0 - l21 * z1) / l22 / l22
    x1 = (z1 - l21 * x2) / l11
    return np.stack([(z0 - l10 * x1 - l20 * x2) / l00, x1, x2], axis=1)


_solve_spd = solve_spd  # the fits' own name for it


def solve_small(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Give :func:`solve_spd`'s x for many systems, np.linalg.solve's for a few (below
    ``_SPD_MIN_ROWS``, where its one call costs less than the written-out factor's
    dozens), ``b`` (M, P) or (M, P, K)."""
    return solver_for(len(a))(a, b)


def solver_for(rows: int) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """Give the solver :func:`solve_small` takes for a batch of ``rows`` systems: a fit
    that solves for parts of its batch at a time takes it for every part, so that a row's
    numbers do not depend on how many others were solved with it (the two solvers agree to
    rounding only)."""
    return solve_spd if rows >= _SPD_MIN_ROWS else _solve_lapack


def _solve_lapack(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Give np.linalg.solve's x for ``a`` (M, P, P) and ``b`` (M, P) or (M, P, K)."""
    if b.ndim == 2:
        return np.linalg.solve(a, b[..., None])[..., 0]
    return np.linalg.solve(a, b)


_SPD_MIN_ROWS = 160  # systems of 3 or 4 unknowns: about where the two cost the same


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Give the row-wise dot products (M,) of ``a`` and ``b`` (M, W)."""
    return np.einsum("ij,ij->i", a, b)


@dataclass(frozen=True)
class _Profiles:
    """The profiles as the fit sees them, (M, W): the weights (0 or 1: in the window and
    sampled), the weighted intensities, and the sums over each row that do not change."""

    w: np.ndarray
    yw: np.ndarray
    sum_w: np.ndarray
    sum_yw: np.ndarray

    @classmethod
    def of(cls, y: np.ndarray, w: np.ndarray) -> _Profiles:
        """Give the fit's view of intensities ``y`` (M, W, NaN where missing) and
        weights ``w`` (M, W)."""
        yw = np.nan_to_num(y) * w
        return cls(w, yw, _dot(w, w), _dot(yw, w))

    def rows(self, index: np.ndarray) -> _Profiles:
        """Give the profiles at ``index`` (K,) only."""
        return _Profiles(self.w[index], self.yw[index], self.sum_w[index], self.sum_yw[index])


def _step_sums(data: _Profiles, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Give the sums over each row of a weighted step ``p`` (M, W) times the weights,
    itself and the weighted intensities, (M,) each: its share of the normal equations."""
    return _dot(p, data.w), _dot(p, p), _dot(p, data.yw)


def _residual(
    data: _Profiles, p: np.ndarray, q: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    """Give the weighted residuals (M, W) of ``data`` after the linear least-squares
    levels (M, P) on the model's basis (see :func:`_level_system`), and those levels."""
    coef = _solve_spd(*_level_system(data, p, q))
    return _residual_at(data, coef, p, q), coef


def _level_system(
    data: _Profiles, p: np.ndarray, q: np.ndarray | None, p_sums: tuple | None = None,
    q_sums: tuple | None = None,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Give the normal equations (M, P, P) and right-hand sides (M, P) of the levels of
    ``data`` on the model's basis; ``p_sums``, ``q_sums`` the steps' :func:`_step_sums`
    when known.

    The basis comes from the edges' weighted steps ``p``, ``q`` (M, W): this facet and
    beyond (1 - p, p; P = 2, a step), or this facet, the gap and the next facet
    (1 - p, p - q, q; P = 3). Its normal equations are summed from the steps' own
    products (a weight of 0 or 1 is its own square): a third of the cost of a batched
    matmul on the basis, the same to 1e-13.
    """
    sw, syw = data.sum_w, data.sum_yw
    sp, spp, spy = _step_sums(data, p) if p_sums is None else p_sums
    if q is None:
        normal = np.empty((len(p), 2, 2))
        normal[:, 0, 0] = sw - 2.0 * sp + spp + 1e-9
        normal[:, 0, 1] = normal[:, 1, 0] = sp - spp
        normal[:, 1, 1] = spp + 1e-9
        return normal, np.stack([syw - spy, spy], axis=1)
    sq, sqq, sqy = _step_sums(data, q) if q_sums is None else q_sums
    spq = _dot(p, q)
    normal = np.empty((len(p), 3, 3))
    normal[:, 0, 0] = sw - 2.0 * sp + spp + 1e-9
    normal[:, 0, 1] = normal[:, 1, 0] = sp - sq - spp + spq
    normal[:, 0, 2] = normal[:, 2, 0] = sq - spq
    normal[:, 1, 1] = spp - 2.0 * spq + sqq + 1e-9
    normal[:, 1, 2] = normal[:, 2, 1] = spq - sqq
    normal[:, 2, 2] = sqq + 1e-9
    return normal, np.stack([syw - spy, spy - sqy, sqy], axis=1)


def _residual_at(
    data: _Profiles, coef: np.ndarray, p: np.ndarray, q: np.ndarray | None,
    out: np.ndarray | None = None,
) -> np.ndarray:  # fmt: skip
    """Give the weighted residuals (M, W) of ``data`` at the levels ``coef`` (M, P) on the
    basis of the steps ``p``, ``q`` (see :func:`_level_system`); in ``out`` when given."""
    w, yw = data.w, data.yw
    if q is None:
        c0, c1 = coef[:, 0:1], coef[:, 1:2]
        return _combine(out, c0, w, c1 - c0, p, None, None, yw)
    c0, c1, c2 = coef[:, 0:1], coef[:, 1:2], coef[:, 2:3]
    return _combine(out, c0, w, c1 - c0, p, c2 - c1, q, yw)


def _combine(
    out: np.ndarray | None, a: np.ndarray, w: np.ndarray, b: np.ndarray, p: np.ndarray,
    c: np.ndarray | None, q: np.ndarray | None, yw: np.ndarray,
) -> np.ndarray:  # fmt: skip
    """Give ``a w + b p + c q - yw`` (M, W) for coefficients (M, 1), summed left to right
    as that expression is, with one temporary; in ``out`` when given (the Jacobian's
    rows, without a copy)."""
    out = np.multiply(a, w, out=out)
    tmp = b * p
    out += tmp
    if q is not None:
        np.multiply(c, q, out=tmp)
        out += tmp
    out -= yw
    return out


def _residuals(
    data: _Profiles, s: np.ndarray, theta: np.ndarray, two: bool, step: float
) -> tuple[np.ndarray, np.ndarray]:
    """Give the residuals (M, W) at ``theta`` (M, T) and their forward differences along
    each parameter, (T, M, W), for moves of ``step``.

    theta holds (edge, log sigma) for a step, (edge, width, log sigma) for a gap; ``s``
    (M, W) holds the samples' positions. The steps at the moved parameters come from the
    Taylor series of the steps at ``theta``; the levels are solved again at each.
    """
    sigma = np.exp(theta[:, -1])[:, None]
    near = _Step.at(s, theta[:, 0:1], sigma, data.w)
    far = _Step.at(s, theta[:, 0:1] + theta[:, 1:2], sigma, data.w) if two else None
    near_sums = _step_sums(data, near.phi)
    far_sums = _step_sums(data, far.phi) if two else None
    # The edge moves both steps; the width moves the far one; the blur scales u. The
    # width's move and the edge's share the moved far step, and the width's keeps the
    # near one: their sums are taken once.
    a_edge = step / sigma
    shrink = 1.0 - np.exp(-step)
    far_moved = far.moved(a_edge) if two else None
    far_moved_sums = _step_sums(data, far_moved) if two else None
    bases = [
        (near.phi, far.phi if two else None, near_sums, far_sums),
        (near.moved(a_edge), far_moved, None, far_moved_sums),
    ]
    if two:
        bases.append((near.phi, far_moved, near_sums, far_moved_sums))
    far_blurred = far.blurred(shrink) if two else None
    bases.append((near.blurred(shrink), far_blurred, None, None))
    # The levels of all of them in one solve: row by row the same arithmetic as one
    # solve each, with a quarter of the calls.
    systems = [_level_system(data, *basis) for basis in bases]
    normal = np.concatenate([a for a, _ in systems])
    rhs = np.concatenate([b for _, b in systems])
    coefs = _solve_spd(normal, rhs).reshape(len(bases), len(theta), -1)
    r0 = _residual_at(data, coefs[0], bases[0][0], bases[0][1])
    # Parameter first: each parameter's differences are one contiguous block, which the
    # element-wise arithmetic runs through as one line instead of M short rows.
    jac = np.empty((theta.shape[1], *r0.shape))
    for k, (phi1, phi2, _, _) in enumerate(bases[1:]):
        row = _residual_at(data, coefs[k + 1], phi1, phi2, jac[k])
        row -= r0
        row /= step
    return r0, jac


def _normal_equations(jac: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Give Gauss-Newton's J^T J (M, T, T, damped by 1e-9) and J^T r (M, T) of the
    Jacobians ``jac`` (T, M, W) and residuals ``r`` (M, W), from row-wise dot products."""
    t, m = jac.shape[:2]
    jtj = np.empty((m, t, t))
    for i in range(t):
        for j in range(i + 1):
            jtj[:, i, j] = jtj[:, j, i] = _dot(jac[i], jac[j])
    jtj += 1e-9 * np.eye(t)
    return jtj, np.stack([_dot(jac[i], r) for i in range(t)], axis=1)


@dataclass(frozen=True)
class FitWindow:
    """The samples of each profile that take part in its fit: from ``window_px`` inside
    the edge to ``window_px`` beyond the gap's far edge (a gap) or ``reach_out_px`` beyond
    the edge (a step).

    Only these take part, gathered into a dense block: a third to a half of the profile
    (the samples outside weigh 0 and add nothing), and only these need sampling.

    Attributes
    ----------
    index : (M, W) int ndarray
        Into the profile's samples ``s_px`` (S,); rows with fewer samples in their window
        than the longest repeat their last index.
    inside : (M, W) bool ndarray
        Which of them lie in the window.
    """

    index: np.ndarray
    inside: np.ndarray


def fit_window(
    s_px: np.ndarray,
    edge0_px: np.ndarray,
    far0_px: np.ndarray | None,
    reach_out_px: np.ndarray | None = None,
    config: EdgeFitConfig = EdgeFitConfig(),
) -> FitWindow:
    """Give the samples of ``s_px`` (S,, ascending) each profile's fit uses; the other
    arguments as :func:`fit_edge_models`'s."""
    if far0_px is not None:
        outer = far0_px + config.window_px
    else:
        reach = config.window_px if reach_out_px is None else reach_out_px
        outer = edge0_px + reach
    first = np.searchsorted(s_px, edge0_px - config.window_px, side="left")
    count = np.searchsorted(s_px, outer, side="right") - first
    width = max(int(count.max()) if len(count) else 0, 1)
    offsets = np.arange(width)
    index = np.minimum(first[:, None] + offsets[None, :], len(s_px) - 1)
    return FitWindow(index, offsets[None, :] < count[:, None])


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
    window = fit_window(s_px, edge0_px, far0_px, reach_out_px, config)
    inside = np.take_along_axis(np.asarray(profiles), window.index, axis=1)
    return fit_window_profiles(inside, s_px, window, edge0_px, far0_px, config)


def fit_window_profiles(
    profiles: np.ndarray,
    s_px: np.ndarray,
    window: FitWindow,
    edge0_px: np.ndarray,
    far0_px: np.ndarray | None,
    config: EdgeFitConfig = EdgeFitConfig(),
) -> EdgeFit:
    """Give the fits of :func:`fit_edge_models` from the profiles at their fit windows'
    samples only, ``profiles`` (M, W) at ``s_px[window.index]``; ``window`` from
    :func:`fit_window` with the same starts."""
    two = far0_px is not None
    m = len(profiles)
    s = s_px[window.index]
    y = profiles.astype(np.float64)
    w = (window.inside & np.isfinite(y)).astype(np.float64)
    data = _Profiles.of(y, w)
    width0 = far0_px - edge0_px if two else None
    cols = [edge0_px] + ([width0] if two else []) + [np.full(m, np.log(config.sigma0_px))]
    theta = np.stack(cols, axis=1).astype(np.float64)
    start = theta.copy()
    prior = two and config.width_prior_share > 0
    if prior:
        width_sd = config.width_prior_share * np.maximum(width0, 0.5)
    n_used = np.maximum(w.sum(axis=1), 1.0)
    step = 1e-3
    # Each profile is iterated until its step falls below ``converged_step`` (the rest of
    # its path is shorter still), then left: on the bench views half the gap fits and
    # most step fits settle in three iterations, and the fits cost 12 to 25 % less,
    # their edges within 2e-4 px of eight iterations'.
    active = np.arange(m)
    for _ in range(config.iterations):
        th = theta[active]
        whole = len(active) == m
        part = data if whole else data.rows(active)
        r0, jac = _residuals(part, s if whole else s[active], th, two, step)
        jtj, jtr = _normal_equations(jac, r0)
        if prior:
            # One more residual, (width - design) / sd in units of the data's RMS.
            rms = np.sqrt((r0**2).sum(axis=1) / np.maximum(n_used[active] - 5.0, 1.0))
            design, sd = width0[active], width_sd[active]
            if config.width_prior_free_sigmas > 0:
                blur = np.exp(th[:, -1])
                sd = sd * np.maximum(1.0, design / (config.width_prior_free_sigmas * blur)) ** 2
            scale = config.width_prior_weight * rms / sd
            jtj[:, 1, 1] += scale**2
            jtr[:, 1] += scale**2 * (th[:, 1] - design)
        delta = -_solve_spd(jtj, jtr)
        if two:
            # A gap narrower than the blur trades width against depth: keep its design
            # width there (the centre line is still fitted), free it where it is wide.
            delta[width0[active] < config.free_width_min_px, 1] = 0.0
        delta = np.clip(delta, -0.5, 0.5)
        th += delta
        if two:
            th[:, 1] = np.maximum(th[:, 1], 0.1)
        theta[active] = th
        active = active[np.abs(delta).max(axis=1) > config.converged_step]
        if not len(active):
            break
    sigma = np.exp(theta[:, -1])[:, None]
    phi1 = _step_value(s - theta[:, 0:1], sigma, w)
    phi2 = _step_value(s - (theta[:, 0:1] + theta[:, 1:2]), sigma, w) if two else None
    r, levels = _residual(data, phi1, phi2)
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
