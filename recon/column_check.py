"""Which column offset the image supports: the grid relabelled by whole columns, scored.

The facet grid repeats along the trough, so a pose and the same pose shifted by a whole
column pitch draw corners on the same image lines. What tells them apart is where the
repetition breaks: the module's ends (a shifted grid predicts a column of corners on the
ground and leaves a real column unlabelled), the wide gaps between modules (0.31 m on
ET-150 against 0.01 m between facets: a shifted grid predicts them a column off) and the
edge of the picture cuts neither. Each offset is scored by how much of its predicted
facet edges the image shows where it puts them (the share of each edge's profiles with
the contrast of a real edge and the shape of its kind), less how much it does not; an
offset nearly as good as the best one means the image alone cannot fix the ids, and the
prior decides only if it is far sharper than a column.

The shape matters at the module's rim. A grid a column off puts a facet gap where the
rim is and the rim where a gap is, and the rim's step reads as one edge of a gap (a
gap's flank as a step): et150-hard's true labellings led those a column off by 6 to 17
edges at the true pose (views 4, 6, 11, 15 of its flight), 24 to 40 once a gap must
show as a line and a rim as a step (detect.subpixel.EdgeOffsets.shaped). Over the four
presets' 52 views the true labelling's median lead over the best other grew from 2.9 to
5.3 margins (small-fast), 9.4 to 13.4 (et150-orbit), 4.0 to 7.6 (et150-lawnmower) and
1.3 to 2.1 (et150-hard, views whose pose is right).

Edges, not corners: a corner needs both its edges well measured and their crossing
within a pixel, and on a blurred, noisy, cloud-lit image (et150-hard) only a third of
the true corners are, so corner counts tied between offsets even from the true pose;
the edges' evidence separated the true offset from its neighbours by 20 to 30 edges of
about 220 on the same views, and by 45 on et150-orbit.

A collector repeats by whole modules too: on an image that shows neither of its ends, the
grid moved by a module (seven ET-150 columns, 12.27 m) shows every edge where the true one
does, module gaps included, and the offsets next to the fitted one never reach it. The
best offset moved by whole modules is tested as well, as far as the prior allows: where
the image cannot tell those apart, the prior alone can. (et150-lawnmower's view 13, with
a prior 4.8 m off, was labelled a whole module off with confidences of 0.99: every id
wrong.)
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from detect.corners import CornerConfig
from recon.camera import Camera
from recon.design import TroughDesign
from recon.measure_pass import measure_pass
from recon.predict import PredictConfig
from recon.transforms import Rigid3

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ColumnConfig:
    """Column-offset test settings."""

    shifts: int = 3  # offsets scored on either side of the fitted one, at least
    search_px: tuple[float, ...] = (3.0,)  # measuring passes for each hypothesis
    huber_px: float = 0.7  # PnP refit of each hypothesis
    agree_px: float = 1.0  # a corner counts for a hypothesis if measured this near it
    min_margin: float = 3.0  # score (edges) by which the best offset must win ...
    noise_z: float = 2.0  # ... or this many sqrt(edges not shown + 1), the larger
    min_count: int = 8  # corners the best offset must explain at all
    prior_sigmas: float = 3.0  # an offset this many prior sigmas off is ruled out


@dataclass(frozen=True)
class ColumnVerdict:
    """Outcome of the column test.

    Attributes
    ----------
    shift : int
        Best column offset relative to the pose tested (0: the pose is right); apply it
        with :func:`moved_along_y` and ``offset_m``.
    counts : dict
        Corners agreeing with each offset.
    scores : dict
        Each offset's facet edges shown less those not shown (edge units).
    ambiguous : bool
        Another offset is about as well supported, and the prior cannot rule it out.
    message : str
    offset_m : float
        The move along y that relabels the grid by ``shift`` columns.
    tied_offsets_m : tuple of float
        Ambiguous: the moves of the labellings the image and the prior cannot tell apart
        (``offset_m`` first), when every labelling the prior allows was scored.
    """

    shift: int
    counts: dict[int, int]
    ambiguous: bool
    message: str
    scores: dict[int, float] = field(default_factory=dict)
    offset_m: float = 0.0
    tied_offsets_m: tuple[float, ...] = ()  # for a flight to settle (recon.tied_ids)


def column_pitch_m(design: TroughDesign) -> float:
    """Give the usual distance (m) between facet columns; 0 for one column."""
    if design.n_cols < 2:
        return 0.0
    return float(np.median(np.diff(design.y_edges_m[:, 0])))


def shifted(pose: Rigid3, shift: int, pitch_m: float) -> Rigid3:
    """Give ``pose`` with the design moved by ``shift`` columns: column c drawn at c + shift."""
    return moved_along_y(pose, shift * pitch_m)


def moved_along_y(pose: Rigid3, offset_m: float) -> Rigid3:
    """Give ``pose`` with the design moved by ``offset_m`` along its y axis (the camera's
    centre moves by ``-offset_m``)."""
    return pose * Rigid3(np.eye(3), np.array([0.0, offset_m, 0.0]))


def column_move_m(k: int, pitch_m: float, period: int, period_m: float) -> float:
    """Give the move (m) along y that relabels the grid by ``k`` columns: whole modules by
    the module's move (``module_period``), the columns left over by the pitch."""
    if period <= 1:
        return k * pitch_m
    modules, columns = divmod(abs(k), period)
    return float(np.sign(k)) * (modules * period_m + columns * pitch_m)


def module_period(design: TroughDesign) -> tuple[int, float]:
    """Give the fewest columns by which the design's layout repeats, and that move (m).

    Returns
    -------
    (int, float)
        k and offset_m such that every column c with a column c + k has it about
        ``offset_m`` further along y, with about the same extent; (0, 0.0) if none does.
        1 for a single module of evenly spaced facets; a collector's columns per module
        (7 for ET-150) when its module gaps are wider than its facet gaps.

    "About" is to half the narrowest gap between columns (at least a millimetre): an
    image that tells a 10 mm facet gap from a 310 mm module gap cannot tell a module
    gap from one a few millimetres wider, as a surveyed collector's columns may be.
    """
    y = design.y_edges_m
    gaps = y[1:, 0] - y[:-1, 1]
    tolerance = max(1e-3, 0.5 * float(gaps.min())) if len(gaps) else 1e-3
    for k in range(1, design.n_cols):
        moved = y[k:] - y[:-k]  # (C - k, 2)
        if np.ptp(moved) <= tolerance:
            return k, float(moved.mean())
    return 0, 0.0


@dataclass(frozen=True)
class _Support:
    """What one labelling's refitted pose explains."""

    explained: int  # corners measured within agree_px of the pose
    predicted: int  # corners predicted
    shown: float  # facet edges the image shows (sum of each edge's share of profiles)
    edges: int  # facet edges predicted (two per corner)

    @property
    def score(self) -> float:
        return 2.0 * self.shown - self.edges


def _count(
    image: np.ndarray, camera: Camera, design: TroughDesign, pose: Rigid3, noise: float,
    config: ColumnConfig, predict_config: PredictConfig, corner_config: CornerConfig,
) -> _Support:  # fmt: skip
    """Give what the best pose under this labelling explains, and predicts.

    The pose is refitted to the labelling first: a pose fitted to a grid labelled a column
    off has extrapolated the column it could not see, and would undercount the right one.
    """
    result = None
    for search in config.search_px:
        result = measure_pass(
            image, camera, design, pose, search, noise, corner_config, predict_config,
            config.huber_px,
        )  # fmt: skip
        if result.pose is None:
            n = len(result.pred)
            return _Support(0, n, 0.0, 2 * n)
        pose = result.pose
    if result is None:
        return _Support(0, 0, 0.0, 0)
    n = len(result.pred)
    return _Support(
        int((result.residual_px <= config.agree_px).sum()), n,
        float(result.meas.edge_support.sum()), 2 * n,
    )  # fmt: skip


def column_verdict(
    image: np.ndarray,
    camera: Camera,
    design: TroughDesign,
    pose: Rigid3,
    prior: Rigid3,
    prior_sigma_m: float,
    noise: float,
    config: ColumnConfig = ColumnConfig(),
    predict_config: PredictConfig | None = None,
    corner_config: CornerConfig | None = None,
) -> ColumnVerdict:
    """Give the column offset the image supports around a fitted ``pose``.

    Parameters
    ----------
    image : (H, W) uint8 ndarray
        Full-resolution grey image.
    pose : Rigid3
        ``cam_from_world`` fitted to measured corners (sub-pixel).
    prior : Rigid3
        The drone's ``cam_from_world``.
    prior_sigma_m : float
        What the prior's position is trusted to (1 sigma, m).
    """
    predict_config = predict_config or PredictConfig()
    corner_config = corner_config or CornerConfig()
    pitch = column_pitch_m(design)
    if pitch == 0.0:
        return ColumnVerdict(0, {0: -1}, False, "one column")
    # Every offset within ``shifts`` columns is scored, and farther ones while the best sits
    # at the edge of what was tested. A labelling a column off predicts a column on the
    # ground beyond the module's end (or across a module gap) whose edges the image does
    # not show; hidden edges count against every labelling alike. Support need not fall
    # off steadily on either side of the best: et150-lawnmower's view 13, fitted five
    # columns off across a module gap, scored 56 as fitted, 54 and 48 one column either
    # way and 101 two columns off, which a search stopping at the first fall never reached.
    support: dict[int, _Support] = {}
    period, period_m = module_period(design)
    columns = range(1 - design.n_cols, design.n_cols)
    offsets_m = {k: column_move_m(k, pitch, period, period_m) for k in columns}

    def count(k: int) -> None:
        support[k] = _count(
            image, camera, design, moved_along_y(pose, offsets_m[k]), noise, config,
            predict_config, corner_config,
        )  # fmt: skip

    todo = [k for k in range(-config.shifts, config.shifts + 1) if k in offsets_m]
    while todo:
        for k in todo:
            count(k)
        top = max(support, key=lambda k: (support[k].score, -abs(k)))
        nxt = top + (1 if top > 0 else -1)
        todo = [nxt] if top != 0 and nxt in offsets_m and nxt not in support else []
    centre_y = pose.centre()[1]
    prior_y = prior.centre()[1]

    def prior_off(k: int) -> float:
        return prior_off_m(offsets_m[k])

    def prior_off_m(offset_m: float) -> float:
        # Moving the design by offset_m along y moves the camera by -offset_m.
        return abs(centre_y - offset_m - prior_y) / max(prior_sigma_m, 1e-9)

    # The grid moved by a whole module shows what the fitted one shows: those offsets are
    # scored too (by the module's exact move), unless the prior rules them out against
    # the best one so far.
    top = max(support, key=lambda k: (support[k].score, -abs(k)))
    if period > 1:
        for sign in (-1, 1):
            for m in range(1, design.n_cols // period):  # moves that keep a module in
                k = top + sign * m * period
                offset = offsets_m[top] + sign * m * period_m
                if prior_off_m(offset) - prior_off(top) >= config.prior_sigmas:
                    break
                if k in support:
                    # Already scored (the column search of a small collector reaches a
                    # module): that hypothesis stands.
                    continue
                offsets_m[k] = offset
                count(k)

    def allowed(best: int) -> list[int]:
        # Every whole-column offset the prior does not rule out against ``best``.
        return [
            k for k in range(1 - design.n_cols, design.n_cols)
            if prior_off_m(k * pitch) - prior_off(best) < config.prior_sigmas
        ]  # fmt: skip

    while True:
        top = max(support, key=lambda k: (support[k].score, -abs(k)))
        # Which borderline edges a labelling shows is noise; the more edges go unseen,
        # the more the score can move by chance.
        unseen = support[top].edges - support[top].shown
        margin = max(config.min_margin, config.noise_z * np.sqrt(unseen + 1.0))
        # Of the offsets the image cannot tell from the best, the prior's nearest is
        # taken; any other it does not rule out makes the image ambiguous.
        scores = {k: s.score for k, s in support.items()}
        tied = [k for k in scores if scores[k] > scores[top] - margin]
        best = min(tied, key=lambda k: (prior_off(k), -support[k].score, abs(k)))
        rivals = [
            k for k in tied if k != best and prior_off(k) - prior_off(best) < config.prior_sigmas
        ]  # fmt: skip
        # On evenly spaced columns (one module) the column search stops a few columns
        # out; an ambiguous image has every offset the prior allows scored, so that its
        # tied labellings are all given (a flight settles them, recon.tied_ids).
        missing = [k for k in allowed(best) if k not in support] if period <= 1 else []
        if not (rivals and missing and support[best].explained >= config.min_count):
            break
        for k in missing:
            count(k)
    counts = {k: s.explained for k, s in support.items()}
    scores = {k: round(s.score, 1) for k, s in support.items()}
    log.debug(
        "column offsets (score, prior sigmas): %s",
        {k: (scores[k], round(prior_off(k), 1)) for k in sorted(scores)},
    )
    if counts[best] < config.min_count:
        return ColumnVerdict(
            best, counts, True,
            f"grid not confirmed: no column offset explains more than {max(counts.values())}"
            " corners", scores, offsets_m[best],
        )  # fmt: skip
    if rivals:
        # The labellings are given for a flight to settle only if every one the prior
        # allows was scored.
        complete = period > 1 or all(k in support for k in allowed(best))
        tied_offsets = tuple(offsets_m[k] for k in [best, *sorted(rivals)]) if complete else ()
        return ColumnVerdict(
            best, counts, True,
            f"column offset ambiguous: offsets {sorted(rivals)} score"
            f" {[scores[k] for k in sorted(rivals)]} against {scores[best]} (facet edges shown"
            f" less not shown, margin {margin:.0f}), and the prior ({prior_sigma_m:.1f} m)"
            " cannot tell them apart", scores, offsets_m[best], tied_offsets,
        )  # fmt: skip
    return ColumnVerdict(best, counts, False, "", scores, offsets_m[best])
