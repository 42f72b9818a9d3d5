"""Facet corners to sub-pixel: fit both facet edges near a predicted corner, intersect them.

Every corner is measured from its own facet's two edges, sampled from a few pixels from
the corner (clear of the blur of the gap crossing there, which lies beyond the corner) to
a fraction of the edge. The predicted edge curves carry lens distortion and the parabola's
bend, so only a shift and a slope correction are fitted to each: the corner is where the
two corrected edges meet. cornerSubPix is not used: on blurred thin gaps its gradient
model has no single corner to converge on.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from detect.edge_fit import (
    EdgeFitConfig,
    fit_window,
    fit_window_profiles,
    linear_lut,
    sample_linear,
)
from detect.edge_line import EdgeLineConfig, line_candidates, line_side_edges
from detect.subpixel import (
    EdgeOffsets,
    ProfileConfig,
    measure_gap_lines,
    measure_steps,
    sample_profiles,
    sample_strip_means,
)
from detect.two_tone import TwoToneConfig, two_tone_edges


@dataclass(frozen=True)
class CornerQuery:
    """Predicted corners and their two facet edges, in raw pixels of one image.

    Attributes
    ----------
    uv_px : (N, 2) ndarray
        Predicted corners.
    edge_uv_px : (N, 2, K, 2) ndarray
        K predicted points on each of the corner's two facet edges (edge 0 runs along the
        trough's y axis, edge 1 along x), ordered away from the corner.
    edge_normal : (N, 2, K, 2) ndarray
        Unit image normals at those points, pointing out of the facet.
    edge_t_px : (N, 2, K) ndarray
        Distance of each point from the corner along the edge (px).
    gap_px : (N, 2, K) ndarray
        Width (px) of the gap beyond the edge; 0 where no facet lies beyond.
    """

    uv_px: np.ndarray
    edge_uv_px: np.ndarray
    edge_normal: np.ndarray
    edge_t_px: np.ndarray
    gap_px: np.ndarray

    def __len__(self) -> int:
        return len(self.uv_px)

    def edge_directions(self) -> np.ndarray:
        """Give each corner's two edges' unit directions away from it, shape (N, 2, 2)."""
        along = self.edge_uv_px[:, :, -1, :] - self.edge_uv_px[:, :, 0, :]
        return along / np.maximum(np.linalg.norm(along, axis=-1, keepdims=True), 1e-9)

    def subset(self, index: np.ndarray) -> CornerQuery:
        """Give the corners ``index`` (bool mask or integer indices) alone."""
        return CornerQuery(
            self.uv_px[index], self.edge_uv_px[index], self.edge_normal[index],
            self.edge_t_px[index], self.gap_px[index],
        )  # fmt: skip


@dataclass(frozen=True)
class CornerConfig:
    """Corner refinement settings."""

    profile: ProfileConfig = field(default_factory=ProfileConfig)
    edge_fit: EdgeFitConfig = field(default_factory=EdgeFitConfig)
    two_tone: TwoToneConfig = field(default_factory=TwoToneConfig)
    edge_line: EdgeLineConfig = field(default_factory=EdgeLineConfig)
    # Of an edge's profiles, for the edge to count: a gap lit between its facets' levels
    # may show for only its first 40 % from the corner (orbit's outer rim; 0.5 lost 1.3 %
    # of its corners, and no wrong one came in at 0.3), and for less of the long stretch
    # (long_reach_px): 0.3 there kept 1.3 % more of et150-hard's corners, 0.3 % more of
    # orbit's, no other figure worse. (The short stretch's 10 profiles need min_inliers.)
    min_inlier_share: float = 0.3
    min_inliers: int = 4  # profiles per edge, at least
    # Gap depth or step height in units of the image's pixel noise. The profiles average
    # a strip of several, so their own noise is lower: 4 lost faint outer edges against
    # the ground and gaps in shade (et150-hard recall 27 % against 41 % at 2.5, with
    # orbit's and lawnmower's accuracy unchanged).
    min_contrast_sigma: float = 2.5
    outlier_sigma: float = 3.0  # robust rejection of single profiles
    # An edge whose kept profiles scatter about its line by more than this (RMS, px) is
    # not found: its robust scale has grown with the scatter, so everything counts as an
    # inlier, and what it follows is no edge (noise, or other structures in the window).
    # A real edge's profiles lie within 0.3 to 0.6 px of its line. In the first, 8 px
    # pass from a coarse pose 9 to 12 px off (et150-hard views 8, 9, 11, 15) such edges
    # gave three of every four corners found, 4 to 40 px off, and robust PnP kept the pose
    # where it started; without them it converged to 0.16 to 0.53 px (0: no bound).
    max_residual_px: float = 1.0
    min_scale_px: float = 0.15  # floor of the robust scale (quantisation, JPEG)
    # The reported pass (recon.measure_pass) measures each corner again from a longer
    # stretch of its edges, this far (px) and this share of each edge with this many
    # profiles, and keeps the reading with the smaller standard error (0 px: not). The
    # first 60 px of an edge carry too few profiles for a faint or noisy edge: its line
    # wanders by a third of a pixel (et150-hard); the longer line averages more of it,
    # while the short one stays where the long runs into a shadow, a support or a bend.
    # 250 px and 30 profiles (from 150 px and 20: the same 8 px spacing along more of a
    # long edge): et150-hard's bench recall 61.6 -> 66.1 %, median 0.432 -> 0.407 px
    # (p95 1.01 -> 1.07 with the corners gained), lawnmower's median 0.046 -> 0.041 and
    # p95 0.30 -> 0.25, orbit's about the same, small-fast's median 0.045 -> 0.038 (its
    # p95, the 4th worst of 65 corners, 0.28 -> 0.49); a fifth more time per image. A
    # share beyond 0.45 read the small trough's corners worse (9 of 64 beyond 0.3 px at
    # 0.8, against 3).
    long_reach_px: float = 250.0
    long_share: float = 0.45
    long_samples: int = 30


@dataclass(frozen=True)
class CornerMeasurements:
    """Refined corners and the evidence behind each, shape (N, ...) as the query.

    Attributes
    ----------
    uv_px : (N, 2) ndarray
        Measured corners (the prediction where ``found`` is false).
    found : (N,) bool ndarray
    sigma_px : (N,) ndarray
        Standard error of the corner from the two edge fits.
    residual_px : (N,) ndarray
        Worse of the two edges' RMS fit residuals.
    inlier_share : (N,) ndarray
        Smaller of the two edges' shares of profiles kept.
    contrast_sigma : (N,) ndarray
        Median edge contrast over image noise, the weaker edge.
    shift_px : (N,) ndarray
        Distance from the prediction.
    edge_support : (N, 2) ndarray
        Share of each edge's profiles that show it as its kind (on the fitted line, with
        contrast enough: a gap's as a line, a step's between its levels,
        detect.subpixel.EdgeOffsets.shown_contrast): evidence that the edge is there even
        where the corner is not measured.
    blur_px : (N, 2) ndarray
        Each edge's median blur (1 sigma, px) over the profiles the edge models fitted and
        its line kept; NaN where none was fitted (centroids only).
    """

    uv_px: np.ndarray
    found: np.ndarray
    sigma_px: np.ndarray
    residual_px: np.ndarray
    inlier_share: np.ndarray
    contrast_sigma: np.ndarray
    shift_px: np.ndarray
    edge_support: np.ndarray
    blur_px: np.ndarray

    def subset(self, index: np.ndarray) -> CornerMeasurements:
        """Give the corners ``index`` (bool mask or integer indices) alone."""
        return CornerMeasurements(**{f: getattr(self, f)[index] for f in self.__dataclass_fields__})

    def with_rows(
        self, rows: np.ndarray, other: CornerMeasurements, which: np.ndarray
    ) -> CornerMeasurements:
        """Give these measurements with corners ``rows`` (M,) replaced by ``other``'s
        ``which`` (M,)."""

        def put(mine: np.ndarray, theirs: np.ndarray) -> np.ndarray:
            out = mine.copy()
            out[rows] = theirs[which]
            return out

        return CornerMeasurements(
            **{f: put(getattr(self, f), getattr(other, f)) for f in self.__dataclass_fields__}
        )


def better_reading(first: CornerMeasurements, second: CornerMeasurements) -> np.ndarray:
    """Tell where ``second`` is the better reading of the same N corners, (N,) bool: found
    where ``first`` is not, or with the smaller standard error where both are.

    The standard error comes from each edge line's residuals and its profiles' spread
    along the edge (:func:`_fit_edges`): a longer stretch that follows the edge lowers it,
    one that runs into a shadow or a bend raises it with the residuals.
    """
    both = first.found & second.found
    return second.found & (~first.found | (both & (second.sigma_px < first.sigma_px)))


def measure_edges(
    image: np.ndarray,
    query: CornerQuery,
    search_px: float,
    config: ProfileConfig,
    fit_config: EdgeFitConfig | None = None,
    two_tone: TwoToneConfig | None = None,
    edge_line: EdgeLineConfig | None = None,
) -> EdgeOffsets:
    """Give the edge offsets at every sample point of ``query``, shape (N, 2, K).

    Narrow gaps are fitted with one level between the facets, or two (detect.two_tone)
    where that explains an edge's profiles clearly better; other edges as a blurred step,
    or as a side of a thin line along them (detect.edge_line).
    """
    fit_config = fit_config or EdgeFitConfig()
    two_tone = two_tone or TwoToneConfig()
    edge_line = edge_line or EdgeLineConfig()
    shape = query.gap_px.shape
    centres = query.edge_uv_px.reshape(-1, 2)
    normals = query.edge_normal.reshape(-1, 2)
    along = strip_offsets_px(config)
    if len(along) > 1:
        tangents = _tangents(query).reshape(-1, 2)
        centres = centres[:, None, :] + along[None, :, None] * tangents[:, None, :]
        normals = np.broadcast_to(normals[:, None, :], centres.shape)
    gaps = query.gap_px.reshape(-1)
    edge_of = np.arange(len(gaps)) // shape[-1]  # the facet edge each profile crosses
    narrow = (gaps >= 0.5) & (gaps <= config.narrow_gap_max_px)
    offset = np.zeros(len(gaps))
    contrast = np.zeros(len(gaps))
    shown = np.zeros(len(gaps))
    blur = np.full(len(gaps), np.nan)  # fitted blur where an edge model was fitted
    valid = np.zeros(len(gaps), bool)
    reach = search_px + config.line_margin_px + 4.0
    lut = linear_lut(fit_config.gamma)
    if narrow.any():
        s = np.arange(-reach, reach + config.narrow_gap_max_px + 1e-9, config.step_px)
        prof = _strip_mean(sample_profiles, image, centres[narrow], normals[narrow], s)
        res = measure_gap_lines(prof, s, gaps[narrow], search_px, config)
        offset[narrow], contrast[narrow], valid[narrow] = res.offset_px, res.contrast, res.valid
        shown[narrow] = res.shown_contrast
        if fit_config.enabled:
            sf = s[:: fit_config.subsample]
            # A gap lit between its two facets' levels (a staircase: sunlit ground or the
            # frame below) has no dark line, and its deficit centroid is lost; the fit
            # then starts from the prediction, which is good to a fraction of a pixel by
            # the last pass.
            start = np.where(res.valid, res.offset_px, 0.0)
            g = gaps[narrow]
            # Only the samples the fit uses are read (about half the profile).
            window = fit_window(sf, start, start + g, None, fit_config)
            lin = _strip_mean(
                sample_linear, image, centres[narrow], normals[narrow], sf[window.index], lut
            )
            fit = fit_window_profiles(lin, sf, window, start, start + g, fit_config)
            # A gap in two tones (a dark line beside a lit band) is fitted again so, edge
            # by edge.
            taken, dropped, edge = two_tone_edges(
                lin, window.inside, sf[window.index], start, start + g, fit.edge_px, fit.rms,
                fit.ok, edge_of[narrow], two_tone,
            )  # fmt: skip
            fit = replace(
                fit, edge_px=np.where(taken, edge, fit.edge_px), ok=(fit.ok | taken) & ~dropped
            )
            offset[narrow] = np.where(fit.ok, fit.edge_px, res.offset_px)
            blur[narrow] = np.where(fit.ok & ~taken, fit.sigma_px, np.nan)
            rescued = ~res.valid & fit.ok & (np.abs(fit.edge_px) <= search_px)
            valid[narrow] |= rescued
            # Its contrast is that of the facet's own edge: facet against gap, encoded.
            encoded = 255.0 * np.clip(fit.levels[:, :2], 0.0, None) ** (1.0 / fit_config.gamma)
            step_contrast = np.abs(encoded[:, 0] - encoded[:, 1])
            contrast[narrow] = np.where(rescued, step_contrast, contrast[narrow])
    step = ~narrow
    if step.any():
        s = np.arange(-reach, reach + 1e-9, config.step_px)
        prof = _strip_mean(sample_profiles, image, centres[step], normals[step], s)
        res = measure_steps(prof, s, search_px, config, gaps[step])
        offset[step], contrast[step], valid[step] = res.offset_px, res.contrast, res.valid
        shown[step] = res.shown_contrast
        if fit_config.enabled:
            sf = s[:: fit_config.subsample]
            g = gaps[step]
            reach_out = np.where(
                g > 0, np.clip(g - 2.5, 1.5, fit_config.window_px), fit_config.window_px
            )
            slopes = _gradient_noise(prof, s)  # for both readings of where profiles turn
            reach_out = _clear_reach_px(prof, s, res.offset_px, reach_out, slopes=slopes)
            window = fit_window(sf, res.offset_px, None, reach_out, fit_config)
            lin = _strip_mean(
                sample_linear, image, centres[step], normals[step], sf[window.index], lut
            )
            fit = fit_window_profiles(lin, sf, window, res.offset_px, None, fit_config)
            edges = np.where(fit.ok, fit.edge_px, res.offset_px)
            blur[step] = np.where(fit.ok, fit.sigma_px, np.nan)
            ok = fit.ok
            # An edge with a thin line along it (a shaded strip just outside the rim, the
            # receiver's reflection just inside) is read at the line's inner side, or its
            # outer one where that is clearly nearer the prediction, edge by edge.
            edge_id = edge_of[step]
            turns = _turns_near(prof, s, edges, edge_line, slopes=slopes)
            tried = line_candidates(turns, edge_id, edge_line)
            if len(tried):
                rows = np.flatnonzero(step)[tried]
                full = _strip_mean(sample_linear, image, centres[rows], normals[rows], sf, lut)
                taken, dropped, side = line_side_edges(
                    full, sf, edges[tried], edge_id[tried], fit_config, edge_line
                )
                edges[tried[taken]] = side[taken]
                ok = ok.copy()
                ok[tried[taken]] = True
                if edge_line.drop_unclear:
                    ok[tried[dropped]] = False
                    valid_step = valid[step]
                    valid_step[tried[dropped]] = False
                    valid[step] = valid_step
            offset[step] = np.where(ok, edges, res.offset_px)
    return EdgeOffsets(
        offset.reshape(shape),
        contrast.reshape(shape),
        valid.reshape(shape),
        shown.reshape(shape),
        blur.reshape(shape),
    )


def _gradient_noise(profiles: np.ndarray, s_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Give step profiles' gradients (M, S) along ``s_px`` (S,) and each profile's gradient
    noise (M,), 1.4826 times their median absolute deviation (NaN where no sample is in the
    image), for :func:`_opposite_gradients`: computed once for both its readers."""
    step = float(s_px[1] - s_px[0])
    grad = np.gradient(np.asarray(profiles, float), step, axis=1)
    with np.errstate(invalid="ignore"):
        centre = _nanmedian_rows(grad)[:, None]
        noise = 1.4826 * _nanmedian_rows(np.abs(grad - centre))
    return grad, noise


def _opposite_gradients(
    slopes: tuple[np.ndarray, np.ndarray], s_px: np.ndarray, edge_px: np.ndarray,
    share: float, noise_z: float,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Give where each step profile turns back: its samples' distance from the edge and
    whether their gradient is of the other sign, strong enough to count; (M, S) both.

    Strong enough: at least ``share`` of the edge's own gradient (the strongest within a
    pixel of it) and ``noise_z`` times the profile's gradient noise (its median absolute
    deviation), so that noise does not count. Samples outside the image (NaN) never do.

    Parameters
    ----------
    slopes : tuple of (M, S) and (M,) ndarray
        The profiles' gradients and gradient noise (:func:`_gradient_noise`), of encoded
        intensities at ``s_px`` (S,), s positive out of the facet.
    edge_px : (M,) ndarray
    """
    grad, noise = slopes
    rel = s_px[None, :] - edge_px[:, None]
    near = np.where(np.abs(rel) <= 1.0, np.nan_to_num(grad), 0.0)
    main = near[np.arange(len(near)), np.argmax(np.abs(near), axis=1)]
    with np.errstate(invalid="ignore"):
        floor = np.maximum(share * np.abs(main), noise_z * np.nan_to_num(noise))
        back = (grad * np.sign(main)[:, None] < 0) & (np.abs(grad) >= floor[:, None])
    return rel, back


def _clear_reach_px(
    profiles: np.ndarray, s_px: np.ndarray, edge_px: np.ndarray, reach_px: np.ndarray,
    share: float = 0.5, noise_z: float = 3.0,
    slopes: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:  # fmt: skip
    """Give how far (px) beyond each step edge its fit may reach, shape (M,): ``reach_px``,
    or less where the profile turns back first.

    Beyond a trough's outer edge the picture may show a thin band before the ground: the
    sunlit frame under the rim, the receiver's reflection. A step model fitted across it
    reads the band's far side as part of the edge (orbit's rim corners, 1 to 2 px off).
    The fit stops a pixel short of the first gradient of the other sign beyond the edge
    (:func:`_opposite_gradients`: ``share`` of the edge's own, ``noise_z`` times the noise),
    so that noise does not cut a faint clean edge.

    Parameters
    ----------
    profiles : (M, S) ndarray
        Encoded intensities at ``s_px`` (S,), s positive out of the facet.
    edge_px, reach_px : (M,) ndarray
    slopes : tuple of (M, S) and (M,) ndarray, optional
        ``_gradient_noise(profiles, s_px)``, where the caller has it already.
    """
    if slopes is None:
        slopes = _gradient_noise(profiles, s_px)
    rel, back = _opposite_gradients(slopes, s_px, edge_px, share, noise_z)
    back &= (rel > 1.0) & (rel <= reach_px[:, None])
    first = np.argmax(back, axis=1)
    cut = np.where(back.any(axis=1), rel[np.arange(len(rel)), first] - 1.0, np.inf)
    return np.maximum(np.minimum(reach_px, cut), 1.5)


def _turns_near(
    profiles: np.ndarray, s_px: np.ndarray, edge_px: np.ndarray, config: EdgeLineConfig,
    share: float = 0.4, noise_z: float = 3.0,
    slopes: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:  # fmt: skip
    """Tell which step profiles turn back within a line's width of their edge, (M,) bool:
    a gradient of the other sign (:func:`_opposite_gradients`) on either side, between 1 px
    and the widest line from the edge. Those edges detect.edge_line reads again.
    ``slopes``: ``_gradient_noise(profiles, s_px)``, where the caller has it already."""
    if slopes is None:
        slopes = _gradient_noise(profiles, s_px)
    rel, back = _opposite_gradients(slopes, s_px, edge_px, share, noise_z)
    dist = np.abs(rel)
    return (back & (dist > 1.0) & (dist <= config.line_width_px[1] + 1.0)).any(axis=1)


def strip_offsets_px(config: ProfileConfig) -> np.ndarray:
    """Give the offsets (px) along the edge of the parallel profiles each profile averages.

    They run from the profile's point away from the corner, so the first profile stays
    clear of the crossing gap; the strip's mean offset is added to the profile's distance
    from the corner (``edge_t_px``) when the edge line is fitted.
    """
    if config.strip_px <= 0:
        return np.zeros(1)
    return np.linspace(0.0, config.strip_px, 1 + round(config.strip_px / config.strip_spacing_px))


def _tangents(query: CornerQuery) -> np.ndarray:
    """Give unit tangents (N, 2, K, 2) of the edges at their sample points, pointing away
    from the corner."""
    normal = query.edge_normal
    tangent = np.stack([-normal[..., 1], normal[..., 0]], axis=-1)
    away = query.edge_directions()[:, :, None, :]
    sign = np.where((tangent * away).sum(axis=-1, keepdims=True) < 0, -1.0, 1.0)
    return tangent * sign


def _strip_mean(sampler, image: np.ndarray, centres: np.ndarray, normals: np.ndarray,
                s_px: np.ndarray, *args) -> np.ndarray:  # fmt: skip
    """Give ``sampler``'s profiles (M, S) at ``centres`` (M, 2) or the mean over the strips
    of parallel profiles at ``centres`` (M, L, 2); NaN where any sample is outside.
    ``s_px`` is (S,), or (M, S) for samples of each profile's own."""
    if centres.ndim == 2:
        return sampler(image, centres, normals, s_px, *args)
    if sampler is sample_profiles and s_px.ndim == 1:
        return sample_strip_means(image, centres, normals, s_px)
    m, lines = centres.shape[:2]
    if s_px.ndim == 2:
        s_px = np.repeat(s_px, lines, axis=0)
    prof = sampler(image, centres.reshape(-1, 2), normals.reshape(-1, 2), s_px, *args)
    return prof.reshape(m, lines, -1).mean(axis=1)


def _fit_edges(
    t: np.ndarray, offset: np.ndarray, ok: np.ndarray, config: CornerConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Fit ``offset = a + b t`` robustly per edge; shapes (E, K) in, (E,) out.

    Returns a, b, RMS residual, inlier count and the standard error of a, and which
    profiles are the inliers (E, K).
    """
    use = ok.copy()
    a = np.zeros(len(t))
    b = np.zeros(len(t))
    for _ in range(4):
        w = use.astype(float)
        n = w.sum(axis=1)
        st, so = (w * t).sum(1), (w * offset).sum(1)
        stt, sto = (w * t * t).sum(1), (w * t * offset).sum(1)
        det = n * stt - st * st
        good = (n >= 2) & (np.abs(det) > 1e-9)
        a = np.where(good, (stt * so - st * sto) / np.where(good, det, 1.0), so / np.maximum(n, 1))
        b = np.where(good, (n * sto - st * so) / np.where(good, det, 1.0), 0.0)
        resid = offset - a[:, None] - b[:, None] * t
        abs_r = np.where(ok, np.abs(resid), np.nan)
        med = _nanmedian_rows(np.where(use, abs_r, np.nan))
        scale = np.maximum(config.min_scale_px, 1.4826 * np.nan_to_num(med, nan=1.0))
        use = ok & (np.abs(resid) <= config.outlier_sigma * scale[:, None])
    w = use.astype(float)
    n = w.sum(axis=1)
    resid = offset - a[:, None] - b[:, None] * t
    rms = np.sqrt((w * resid**2).sum(1) / np.maximum(n - 2, 1))
    t_mean = (w * t).sum(1) / np.maximum(n, 1)
    sxx = (w * (t - t_mean[:, None]) ** 2).sum(1)
    sigma_a = np.maximum(rms, config.min_scale_px) * np.sqrt(
        1.0 / np.maximum(n, 1) + t_mean**2 / np.maximum(sxx, 1e-9)
    )
    return a, b, rms, n, sigma_a, use


def _nanmedian_rows(values: np.ndarray) -> np.ndarray:
    """Give each row's median over the non-NaN entries of ``values`` (M, K), shape (M,);
    NaN for a row with no finite one. As np.nanmedian gives it, from one sort of all rows (a
    tenth of its cost: it takes a masked array's median on short rows)."""
    if values.shape[1] == 0:
        return np.full(len(values), np.nan)
    ordered = np.sort(values, axis=1)  # NaN sort last
    count = (~np.isnan(ordered)).sum(axis=1)
    lower = np.take_along_axis(ordered, np.maximum((count - 1) // 2, 0)[:, None], 1)[:, 0]
    upper = np.take_along_axis(ordered, np.minimum(count // 2, values.shape[1] - 1)[:, None], 1)
    out = np.where(count % 2 == 1, lower, (lower + upper[:, 0]) / 2)
    return np.where(np.isfinite(values).any(axis=1), out, np.nan)


def refine_corners(
    image: np.ndarray,
    query: CornerQuery,
    search_px: float,
    noise_sigma: float,
    config: CornerConfig = CornerConfig(),
) -> CornerMeasurements:
    """Give each queried corner measured from its two facet edges.

    Parameters
    ----------
    image : (H, W) uint8 ndarray
        Full-resolution grey image.
    query : CornerQuery
        N predicted corners.
    search_px : float
        How far (px) an edge may lie from its prediction.
    noise_sigma : float
        Image noise, grey levels (sets the contrast a real edge must have).
    """
    n = len(query)
    meas = measure_edges(
        image, query, search_px, config.profile, config.edge_fit, config.two_tone,
        config.edge_line,
    )  # fmt: skip
    k = query.gap_px.shape[2]
    contrast_ok = meas.contrast >= config.min_contrast_sigma * noise_sigma
    ok = meas.valid & contrast_ok
    # A strip's profile measures the edge at the strip's middle.
    t = query.edge_t_px.reshape(2 * n, k) + strip_offsets_px(config.profile).mean()
    a, b, rms, n_in, sigma_a, inlier = _fit_edges(
        t, meas.offset_px.reshape(2 * n, k), ok.reshape(2 * n, k), config
    )
    a, b, rms, n_in, sigma_a = (x.reshape(n, 2) for x in (a, b, rms, n_in, sigma_a))
    share = n_in / k
    # The profiles on the line that show the edge as the kind predicted.
    shown = inlier.reshape(n, 2, k) & (
        meas.shown_contrast >= config.min_contrast_sigma * noise_sigma
    )
    edge_ok = (n_in >= config.min_inliers) & (share >= config.min_inlier_share)

    normal = query.edge_normal[:, :, 0, :]  # (N, 2, 2) at the sample nearest the corner
    tangent = query.edge_directions()
    point = query.uv_px[:, None, :] + a[..., None] * normal  # on each corrected edge at t=0
    direction = tangent + b[..., None] * normal
    # P0 + alpha D0 = P1 + beta D1: a 2 x 2 solve per corner.
    mat = np.stack([direction[:, 0], -direction[:, 1]], axis=-1)  # (N, 2, 2)
    rhs = point[:, 1] - point[:, 0]
    det = np.linalg.det(mat)
    well = np.abs(det) > 0.05  # edges closer than ~3 degrees to parallel give no corner
    alpha = np.zeros(n)
    alpha[well] = np.linalg.solve(mat[well], rhs[well][..., None])[:, 0, 0]
    uv = point[:, 0] + alpha[:, None] * direction[:, 0]
    edge_ok &= (config.max_residual_px <= 0) | (rms <= config.max_residual_px)
    found = edge_ok.all(axis=1) & well & np.isfinite(uv).all(axis=1)
    uv = np.where(found[:, None], uv, query.uv_px)
    sin_angle = np.abs(det) / np.maximum(
        np.linalg.norm(direction[:, 0], axis=-1) * np.linalg.norm(direction[:, 1], axis=-1), 1e-9
    )
    sigma = np.hypot(sigma_a[:, 0], sigma_a[:, 1]) / np.maximum(sin_angle, 0.05)
    # Median contrast of each edge's kept samples (0 where none is kept), the weaker edge.
    kept = np.where(ok, meas.contrast, np.nan).reshape(2 * n, ok.shape[-1])
    med_contrast = np.nan_to_num(_nanmedian_rows(kept), nan=0.0).reshape(n, 2).min(axis=1)
    blur = np.full((2 * n, k), np.nan) if meas.blur_px is None else meas.blur_px.reshape(2 * n, k)
    edge_blur = _nanmedian_rows(np.where(inlier, blur, np.nan)).reshape(n, 2)
    return CornerMeasurements(
        uv_px=uv,
        found=found,
        sigma_px=np.where(found, sigma, np.inf),
        residual_px=rms.max(axis=1),
        inlier_share=share.min(axis=1),
        contrast_sigma=med_contrast / max(noise_sigma, 1e-9),
        shift_px=np.linalg.norm(uv - query.uv_px, axis=1),
        edge_support=shown.sum(axis=-1) / k,
        blur_px=edge_blur,
    )
