"""Sub-pixel position of a facet edge along intensity profiles across it.

Each profile runs along the edge's outward normal through a predicted edge point; the
measured offset is where the facet actually ends, in pixels along that normal.

Two edge kinds:

- a narrow gap (a few pixels) to the next facet: a thin dark line. Its centre is the
  centroid of the intensity deficit, which neither blur nor motion blur moves (both keep
  a symmetric line symmetric), and the facet edge is the centre less half the gap width.
  Locating the two flanks separately would be biased: their blurred slopes overlap.
- an outer edge (ground beyond) or a wide gap: a brightness step, located at the centroid
  of the gradient magnitude, which a symmetric blur does not move either.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class ProfileConfig:
    """How profiles are sampled and read."""

    step_px: float = 0.25  # sample spacing along a profile (bilinear interpolation)
    narrow_gap_max_px: float = 7.0  # wider gaps are read as two steps
    line_margin_px: float = 2.5  # deficit window beyond the gap's half width (blur reach)
    # A gap shows as a line (EdgeOffsets.shown_contrast) when its centre is beyond both its
    # sides' levels by this share of its contrast.
    shape_share: float = 0.5
    step_window_px: float = 2.0  # half window of the gradient centroid
    # Each profile is the mean of parallel ones spread this far along the edge (away from
    # the corner): noise falls as the root of their number, and a straight edge's offset
    # is that of the strip's middle. 0: single profiles.
    strip_px: float = 4.0
    strip_spacing_px: float = 1.0  # between the parallel profiles (about independent noise)
    # Whether a step shows (detect.corners' edge_support, which the column test of
    # recon.column_check scores) is judged by its height between its two levels: the
    # medians of each side from 2.5 px (clear of the blur) to this far from the edge
    # (0: single samples 2.5 px either side, as its position is judged). A thin gap line
    # has one level on both sides, and single samples 2.5 px from its flank read half
    # its depth as a step: a grid a column off then showed its outer steps where the
    # real grid has a gap. With 7 px the true labelling of et150-hard's views 0, 4, 6, 8,
    # 9, 11, 13, 15 led the best labelling a column off by 10 to 25 edges, against 6 to 20.
    step_level_far_px: float = 7.0


@dataclass(frozen=True)
class EdgeOffsets:
    """Measured edge offsets along profiles, shape (...,) of the sample grid.

    Attributes
    ----------
    offset_px : ndarray
        Facet edge minus predicted edge, along the outward normal.
    contrast : ndarray
        Grey-level depth of the gap line, or height of the step.
    valid : bool ndarray
    shown_contrast : ndarray
        The contrast by which the edge is judged to show as its kind (edge support, the
        evidence of the column test, recon.column_check): a gap's contrast where its
        centre dips below (or rises above) both its sides by ``ProfileConfig.shape_share``
        of it, else 0; a step's height between its levels (``contrast`` with
        ``step_level_far_px`` 2.5 or less). A grid labelled a column off predicts a gap where the
        module's rim is and a rim where a gap is, and each passed for the other's edge.
    blur_px : ndarray or None
        The blur (1 sigma, px) an edge model fitted (detect.edge_fit); NaN where none was
        fitted or its fit not kept; None where no model was fitted at all.
    """

    offset_px: np.ndarray
    contrast: np.ndarray
    valid: np.ndarray
    shown_contrast: np.ndarray
    blur_px: np.ndarray | None = None


def sample_profiles(
    image: np.ndarray, centre_uv_px: np.ndarray, normal: np.ndarray, s_px: np.ndarray
) -> np.ndarray:
    """Give bilinear intensities at ``centre + s * normal``.

    Parameters
    ----------
    image : (H, W) uint8 ndarray
    centre_uv_px, normal : (M, 2) ndarray
    s_px : (S,) ndarray

    Returns
    -------
    (M, S) float32 ndarray
        NaN where a sample falls outside the image.
    """
    encoded, cut, outside = _sample_encoded(image, centre_uv_px, normal, s_px)
    out = encoded.astype(np.float32)
    if len(cut):
        out[cut] = np.where(outside, np.nan, out[cut])
    return out


def sample_strip_means(
    image: np.ndarray, centre_uv_px: np.ndarray, normal: np.ndarray, s_px: np.ndarray
) -> np.ndarray:
    """Give the means over strips of parallel profiles of :func:`sample_profiles`.

    Parameters
    ----------
    image : (H, W) uint8 ndarray
    centre_uv_px, normal : (M, L, 2) ndarray
        L profiles per strip.
    s_px : (S,) ndarray

    Returns
    -------
    (M, S) float32 ndarray
        ``sample_profiles(...).reshape(M, L, S).mean(axis=1)`` exactly: NaN where a sample
        of the strip falls outside the image.
    """
    m, lines = centre_uv_px.shape[:2]
    encoded, cut, outside = _sample_encoded(
        image, centre_uv_px.reshape(-1, 2), normal.reshape(-1, 2), s_px
    )
    strips = encoded.reshape(m, lines, -1)
    if encoded.dtype != np.uint8 or lines > 257:
        out = strips.astype(np.float32).mean(axis=1)
    else:
        # The 8-bit samples summed as integers (uint16 holds 257 of them): exactly the
        # float32 sums the mean adds, from a quarter of the bytes. (The float32 division
        # by L rounds as the mean's float64 one rounded to float32 does: a quotient of
        # small integers.)
        sums = strips[:, 0].astype(np.uint16)
        for line in range(1, lines):
            sums += strips[:, line]
        out = sums.astype(np.float32)
        out /= lines
    if len(cut):
        sample_out = np.zeros(encoded.shape, bool)
        sample_out[cut] = outside
        out[sample_out.reshape(strips.shape).any(axis=1)] = np.nan
    return out


def _sample_encoded(
    image: np.ndarray, centre_uv_px: np.ndarray, normal: np.ndarray, s_px: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Give :func:`sample_profiles`' bilinear samples in the image's type (M, S) (0 outside
    the image), the profiles that may leave the image (C,) and where their samples do
    (C, S) bool."""
    map_x = _line_map(centre_uv_px[:, 0], normal[:, 0], s_px)
    map_y = _line_map(centre_uv_px[:, 1], normal[:, 1], s_px)
    encoded = remap(
        image, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0
    )
    h, w = image.shape[:2]
    # A profile's samples lie between its ends (the map rounds monotonically): only
    # profiles with an end outside the image can have samples outside it.
    ends_x, ends_y = map_x[:, [0, -1]], map_y[:, [0, -1]]
    ends_in = (ends_x >= 0) & (ends_y >= 0) & (ends_x <= w - 1) & (ends_y <= h - 1)
    cut = np.flatnonzero(~ends_in.all(axis=1))
    x, y = map_x[cut], map_y[cut]
    outside = (x < 0) | (y < 0) | (x > w - 1) | (y > h - 1) | np.isnan(x) | np.isnan(y)
    return encoded, cut, outside


REMAP_MAX = 32766  # cv2.remap takes maps of fewer than SHRT_MAX rows and columns


def remap(src: np.ndarray, map_x: np.ndarray, map_y: np.ndarray, *args, **kwargs) -> np.ndarray:
    """Give ``cv2.remap(src, map_x, map_y, ...)`` for two float maps (R, C) of any size:
    larger than OpenCV takes (REMAP_MAX), in blocks of rows and columns (no ``dst``).

    Profiles are one map row each: a collector of three modules in view can want 50,000
    of them, and cv2.remap refuses more than 32,766 (an error, not a clip).
    """
    rows, cols = map_x.shape[:2]
    if rows <= REMAP_MAX and cols <= REMAP_MAX:
        return cv2.remap(src, map_x, map_y, *args, **kwargs)
    bands = []
    for r in range(0, rows, REMAP_MAX):
        blocks = []
        for c in range(0, cols, REMAP_MAX):
            block = (slice(r, r + REMAP_MAX), slice(c, c + REMAP_MAX))
            blocks.append(cv2.remap(src, map_x[block], map_y[block], *args, **kwargs))
        bands.append(np.concatenate(blocks, axis=1))
    return np.concatenate(bands, axis=0)


def _line_map(centre: np.ndarray, normal: np.ndarray, s_px: np.ndarray) -> np.ndarray:
    """Give one coordinate of ``centre + s * normal`` for centres and normals (M,) and
    ``s_px`` (S,), shape (M, S) float32, summed in float64 and rounded once."""
    out = np.empty((len(centre), len(s_px)), np.float32)
    block = np.empty((min(_MAP_BLOCK_ROWS, len(centre)), len(s_px)))
    # In blocks of rows: the float64 sums stay in cache until they are rounded.
    for i in range(0, len(centre), _MAP_BLOCK_ROWS):
        rows = slice(i, i + _MAP_BLOCK_ROWS)
        sums = block[: len(centre[rows])]
        np.multiply.outer(normal[rows], s_px, out=sums)
        sums += centre[rows, None]
        out[rows] = sums
    return out


_MAP_BLOCK_ROWS = 512  # profile rows per block of _line_map (about 400 kB of float64)


def _smooth(profiles: np.ndarray, width: int) -> np.ndarray:
    """Give a running mean of ``width`` samples along each row (zero beyond the ends)."""
    if width <= 1:
        return profiles.astype(np.float64)
    # Same as np.convolve(row, ones / width, "same") per row, for all rows at once.
    left = (width - 1) // 2
    m, n = profiles.shape
    before = width - 1 - left + 1
    # Padded, widened and summed in one buffer: the same sums as np.pad then np.cumsum.
    # The buffer holds the profiles as columns, so the running sum adds whole rows of
    # it at a time (vectorised across profiles) instead of running along each profile,
    # in the same order: the same sums, in 40 % of the time (np.cumsum down the buffer's
    # first axis takes twice as long as this loop). The rows before ``before`` stay zero.
    csum = np.zeros((n + before + left, m))
    csum[before : before + n] = _transpose(profiles)
    # The rows' views made once: a new view per step cost as much as its sum.
    rows = list(csum)
    for previous, row in zip(rows[before - 1 : -1], rows[before:], strict=True):
        np.add(row, previous, out=row)
    out = csum[width:] - csum[:-width]
    out /= width
    return _transpose(out)


def measure_gap_lines(
    profiles: np.ndarray,
    s_px: np.ndarray,
    gap_px: np.ndarray,
    search_px: float,
    config: ProfileConfig,
) -> EdgeOffsets:
    """Give facet-edge offsets from profiles across a narrow gap (dark line).

    Parameters
    ----------
    profiles : (M, S) ndarray
        Intensities at ``s_px``, s = 0 on the predicted facet edge, positive outwards.
    gap_px : (M,) ndarray
        Predicted gap width (px) beyond the edge.
    search_px : float
        How far the gap may lie from its prediction.
    """
    m = len(profiles)
    step = float(s_px[1] - s_px[0])
    missing = np.isnan(profiles).any(axis=1)
    filled = np.nan_to_num(profiles, nan=np.nanmean(profiles)) if missing.any() else profiles
    smooth = _smooth(filled, max(1, int(1.0 / step)))
    centre_pred = gap_px / 2.0
    # The gap shows whatever lies under the mirrors: darker than them, or brighter where
    # the sun lights the ground. The polarity is that of the strongest deviation within
    # the search window (a band of each row).
    first, count = _band_extent(s_px, centre_pred, np.full(m, float(search_px)))
    lo, hi = _band_runs(s_px, centre_pred, first, count, [(-search_px, False), (search_px, True)])
    width = _band_width(count)
    index = _index_dtype(width)
    lag = np.arange(width, dtype=index)
    in_search = (lag >= lo[:, None].astype(index)) & (lag < hi[:, None].astype(index))
    deviation = _band_values(smooth, first, len(lag)) - row_median(smooth)[:, None]
    at = np.argmax(np.where(in_search, np.abs(deviation), -1.0), axis=1)
    dark = np.where(deviation[np.arange(m), at] <= 0, 1.0, -1.0)
    # (No sample in the window: the row's first, as an argmax over the whole row gave.)
    c0 = s_px[np.where(hi > lo, first + at, 0)]
    half = gap_px / 2.0 + config.line_margin_px
    centre = c0.copy()
    contrast = np.zeros(m)
    for _ in range(2):  # re-centre once: the first minimum is only pixel-accurate
        # Only the samples within the references' reach of the centre take part: a band
        # of each row (half of it or less) is read instead of the whole. Its windows are
        # runs of it, between the bounds of the offsets from the centre (s - centre).
        first, count = _band_extent(s_px, centre, half + 3.0)
        width = _band_width(count)
        values = _band_values(profiles, first, width)
        left_lo, left_hi, split, right_lo, right_hi = _band_runs(
            s_px, centre, first, count,
            [(-half - 3.0, False), (-half, False), (0.0, False), (half, True), (half + 3.0, True)],
        )  # fmt: skip
        ref_l = _window_median(values, left_lo, left_hi - left_lo)  # -half - 3 <= s - c < -half
        ref_r = _window_median(values, right_lo, right_hi - right_lo)  # half < s - c <= half + 3
        # Window |s - c| <= half; the reference of the near side (s - c < 0: the left one).
        deficit = _deficit(values, ref_l, ref_r, split, left_hi, right_lo, dark)
        area = deficit.sum(axis=1)
        contrast = deficit.max(axis=1)
        deficit *= _band_values(s_px, first, width)
        centre = np.where(area > 0, deficit.sum(axis=1) / np.maximum(area, 1e-9), centre)
    valid = (
        np.isfinite(contrast) & (area > 0) & (np.abs(centre - centre_pred) <= search_px) & ~missing
    )
    # A line shows at its centre beyond the nearer of its two sides' levels; a step's
    # deficit centroid lies on its slope, between them.
    at_centre = np.clip(np.searchsorted(s_px, centre), 0, len(s_px) - 1)
    level = smooth[np.arange(m), at_centre]
    depth = np.where(
        dark > 0, np.fmin(ref_l, ref_r) - level, level - np.fmax(ref_l, ref_r)
    )  # fmt: skip
    contrast = np.nan_to_num(contrast)
    shown = np.where(depth >= config.shape_share * contrast, contrast, 0.0)
    return EdgeOffsets(centre - gap_px / 2.0, contrast, valid, shown)


def measure_steps(
    profiles: np.ndarray, s_px: np.ndarray, search_px: float, config: ProfileConfig,
    gap_px: np.ndarray | None = None,
) -> EdgeOffsets:  # fmt: skip
    """Give facet-edge offsets from profiles across a brightness step (outer edge).

    Parameters
    ----------
    profiles : (M, S) ndarray
        Intensities at ``s_px``, s = 0 on the predicted facet edge, positive outwards.
    gap_px : (M,) ndarray, optional
        Width of a wide gap beyond the edge (0: none): the level beyond is read short of
        the next facet.
    """
    step = float(s_px[1] - s_px[0])
    filled = np.nan_to_num(profiles, nan=0.0)
    smooth = _smooth(filled, max(1, int(1.0 / step)))
    grad = np.abs(np.gradient(smooth, step, axis=1))
    in_search = np.abs(s_px)[None, :] <= search_px
    peak = np.argmax(np.where(in_search, grad, -1.0), axis=1)
    s0 = s_px[peak]
    rel = s_px[None, :] - s0[:, None]
    peak_val = grad[np.arange(len(grad)), peak]
    weight = np.where(
        np.abs(rel) <= config.step_window_px,
        np.clip(grad - 0.25 * peak_val[:, None], 0.0, None),
        0.0,
    )
    total = weight.sum(axis=1)
    centre = (weight * s_px[None, :]).sum(axis=1) / np.maximum(total, 1e-9)
    n_side = max(1, int(1.0 / step))
    idx = np.arange(len(profiles))
    lo = np.clip(peak - int(2.5 / step), 0, len(s_px) - 1)
    hi = np.clip(peak + int(2.5 / step), 0, len(s_px) - 1)
    del n_side
    contrast = np.abs(smooth[idx, lo] - smooth[idx, hi])
    shown = contrast
    if config.step_level_far_px > 2.5:
        shown = np.minimum(contrast, _level_step(smooth, s_px, s0, gap_px, config))
    valid = (total > 0) & (np.abs(centre) <= search_px) & ~np.isnan(profiles).any(axis=1)
    return EdgeOffsets(centre, contrast, valid, shown)


def _level_step(
    smooth: np.ndarray, s_px: np.ndarray, edge_px: np.ndarray, gap_px: np.ndarray | None,
    config: ProfileConfig,
) -> np.ndarray:  # fmt: skip
    """Give each step's height between its levels, shape (M,): the difference of the
    medians of ``smooth`` (M, S) from 2.5 px to ``config.step_level_far_px`` either side
    of ``edge_px`` (M,), beyond it short of a wide gap's far side (2 px); inf where a
    side has no sample (the caller keeps its other reading)."""
    m, n = smooth.shape
    far = np.full(m, config.step_level_far_px)
    if gap_px is not None:
        far = np.where(gap_px > 0, np.clip(gap_px - 2.0, 3.5, far), far)
    # The sides are runs of each row: -far_px <= s - edge <= -2.5 and 2.5 <= s - edge <= far.
    before_lo, before_hi, beyond_lo, beyond_hi = _band_runs(
        s_px, edge_px, np.zeros(m, np.intp), np.full(m, n),
        [(-config.step_level_far_px, False), (-2.5, True), (2.5, False), (far, True)],
    )  # fmt: skip
    before, beyond = before_hi - before_lo, beyond_hi - beyond_lo
    height = np.abs(
        _run_median_at(smooth, before_lo, before) - _run_median_at(smooth, beyond_lo, beyond)
    )
    empty = (before == 0) | (beyond == 0)
    return np.where(empty | ~np.isfinite(height), np.inf, height)


def _band_extent(
    s_px: np.ndarray, centre: np.ndarray, reach: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Give each row's band of ``s_px`` (S,, ascending): the samples within ``reach`` (M,)
    of ``centre`` (M,) and a sample more on either side, as its first index and its number
    of samples, (M,) each."""
    first = np.maximum(np.searchsorted(s_px, centre - reach, side="left") - 1, 0)
    last = np.minimum(np.searchsorted(s_px, centre + reach, side="right"), len(s_px) - 1)
    return first, np.maximum(last - first + 1, 0)


def _band_width(count: np.ndarray) -> int:
    """Give the width of the block that holds every row's band of ``count`` (M,) samples:
    the widest band (1 at least)."""
    return max(int(count.max()) if len(count) else 0, 1)


def _band_values(values: np.ndarray, first: np.ndarray, width: int) -> np.ndarray:
    """Give ``width`` samples of ``values`` from each row's ``first`` (M,), shape (M, width):
    ``values`` is (M, S), or (S,) shared by every row. Beyond the end of ``values`` its last
    sample repeats; beyond a row's band, what follows it is read (never used)."""
    shared = values.ndim == 1
    rows = np.atleast_2d(values)
    short = int(first.max()) + width - rows.shape[1] if len(first) else 0
    if short > 0:
        rows = np.concatenate([rows, np.repeat(rows[:, -1:], short, axis=1)], axis=1)
    # One window per row copied whole: a third of the cost of a gather of single samples.
    windows = np.lib.stride_tricks.sliding_window_view(rows, width, axis=1)
    return windows[0, first] if shared else windows[np.arange(len(first)), first]


def _band_runs(
    s_px: np.ndarray, centre: np.ndarray, first: np.ndarray, count: np.ndarray,
    bounds: list[tuple[np.ndarray | float, bool]],
) -> np.ndarray:  # fmt: skip
    """Give, for each of K ``bounds`` (a bound (M,) or scalar and whether it is inclusive),
    how many samples of each row's band (``first``, ``count``: :func:`_band_extent`) lie
    below it from ``centre`` (M,), shape (K, M): the samples where ``s_px - centre < bound``
    (``<=`` if inclusive). The offsets ascend along a band, so that is where a window of
    offsets starts or ends (a run), without comparing the band's every sample. ``s_px``
    must ascend strictly (a profile's positions, a step apart): one correction either way
    does not reach past repeated values.

    The offsets are rounded as an array of ``s - centre`` rounds them: a search for
    ``centre + bound`` rounds otherwise and can count one sample more or fewer (samples
    a step apart lie far more than the rounding apart), which the samples either side of
    its count then correct.
    """
    # rel <= b is rel < (the next float above b): every bound is a strict one.
    bound = np.stack([
        np.nextafter(np.broadcast_to(b, centre.shape), np.inf) if inclusive
        else np.broadcast_to(b, centre.shape)
        for b, inclusive in bounds
    ])  # fmt: skip
    below = np.searchsorted(s_px, centre + bound)
    last = len(s_px) - 1
    below -= (below > 0) & (s_px[np.maximum(below - 1, 0)] - centre >= bound)
    below += (below <= last) & (s_px[np.minimum(below, last)] - centre < bound)
    return np.clip(below - first, 0, count)


def _deficit(
    values: np.ndarray, ref_l: np.ndarray, ref_r: np.ndarray, split: np.ndarray,
    lo: np.ndarray, hi: np.ndarray, dark: np.ndarray,
) -> np.ndarray:  # fmt: skip
    """Give ``max(dark (ref - values), 0)`` (M, B) float64 in each row's window [``lo``,
    ``hi``) of ``values`` (M, B), 0 outside it; ``ref`` is ``ref_l`` (M,) before ``split``
    (M,) and ``ref_r`` (M,) from it, ``dark`` (M,) is 1 or -1. fmax, not clip: a missing
    sample (NaN) has no deficit.

    The arithmetic is in the profiles' type (float32 from sample_profiles: the sign flip
    and the clip are exact in it, as the window's zeros are) on the transpose (B, M): numpy
    broadcasts a value per row along one long row of the transpose at a fraction of the
    cost of M short ones.
    """
    values_t = _transpose(values)
    index = _index_dtype(len(values_t))
    lag = np.arange(len(values_t), dtype=index)[:, None]
    split, lo, hi = (x.astype(index) for x in (split, lo, hi))
    deficit = ref_r - values_t
    np.subtract(ref_l, values_t, out=deficit, where=lag < split)
    deficit *= dark.astype(np.float32)
    np.fmax(deficit, 0.0, out=deficit)
    deficit *= (lag >= lo) & (lag < hi)
    return _transpose(deficit).astype(np.float64)


def _index_dtype(width: int) -> type:
    """Give the integer type of sample indices into a band ``width`` samples wide: int16
    where it holds them (numpy compares int16 four times as fast as int64; a band is a few
    hundred samples), intp beyond."""
    return np.int16 if width < np.iinfo(np.int16).max else np.intp


def _transpose(values: np.ndarray) -> np.ndarray:
    """Give the transpose of ``values`` (R, C) as a C-contiguous array (C, R)."""
    if values.size and values.dtype in (np.float32, np.float64):
        # cv2's blocked copy takes a fifth of the time of numpy's strided one.
        return cv2.transpose(np.ascontiguousarray(values))
    return np.ascontiguousarray(values.T)


def _run_block(
    values: np.ndarray, start: np.ndarray, count: np.ndarray, pad: np.ndarray | float
) -> np.ndarray:
    """Give each row's run of ``count`` (M,) samples of ``values`` (M, S) from ``start``
    (M,) gathered into a dense block (M, W), W the longest run (1 at least), a shorter run
    padded with ``pad`` (M,) or scalar."""
    width = _band_width(count)
    block = _band_values(values, start, width)
    index = _index_dtype(width)
    past = np.arange(width, dtype=index) >= count[:, None].astype(index)
    np.copyto(block, pad[:, None] if np.ndim(pad) else pad, where=past)
    return block


def _window_median(values: np.ndarray, start: np.ndarray, count: np.ndarray) -> np.ndarray:
    """Give each row's median over its run of ``count`` (M,) samples of ``values`` (M, S)
    from ``start`` (M,); NaN for a row with none.

    Same as a NaN-masked median, several times faster: the run is gathered into a small
    dense block first (rows whose run is shorter repeat its last sample, which moves a
    median of 12 by at most one rank).
    """
    if not count.any():
        return np.full(len(values), np.nan)
    last = values[np.arange(len(values)), np.clip(start + count - 1, 0, values.shape[1] - 1)]
    block = _run_block(values, start, count, last)
    return np.where(count > 0, row_median(block), np.nan)


def _run_median_at(values: np.ndarray, start: np.ndarray, count: np.ndarray) -> np.ndarray:
    """Give each row's median over its run of ``count`` (M,) samples of ``values`` (M, S)
    from ``start`` (M,), exactly (NaN for a row with none): the run gathered into a dense
    block, the rows with a shorter run padded past their end, where the median's ranks
    never reach. A step's sides are runs of 4 to 18 samples, and :func:`_window_median`'s
    padding with a run's last sample moved a short run's median by ranks."""
    if not count.any():
        return np.full(len(values), np.nan)
    ordered = np.sort(_run_block(values, start, count, np.inf), axis=1)
    rows = np.arange(len(values))
    lower = ordered[rows, np.maximum(count - 1, 0) // 2]
    upper = ordered[rows, np.minimum(count // 2, ordered.shape[1] - 1)]
    out = np.where(count % 2 == 1, lower, (lower + upper) / 2)
    return np.where(count > 0, out, np.nan)


def row_median(values: np.ndarray) -> np.ndarray:
    """Give each row's median of ``values`` (M, S), shape (M,), exactly as
    ``np.median(values, axis=1)`` (NaN for a row with a NaN): numpy's sort of short rows
    is five to ten times quicker than the partition np.median runs."""
    m, n = values.shape
    if n == 0:
        return np.full(m, np.nan, values.dtype)
    ordered = np.sort(values, axis=1)  # NaN sort last
    lower, upper = ordered[:, (n - 1) // 2], ordered[:, n // 2]
    out = upper if n % 2 else (lower + upper) / 2
    return np.where(np.isnan(ordered[:, -1]), np.nan, out).astype(values.dtype)
