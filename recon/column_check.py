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
edges at the true pose (views 4, 6, 11, 15 of its flight), 23 to 39 once a gap must
show as a line and a step by its height between its levels
(detect.subpixel.EdgeOffsets.shown_contrast). Over the four presets' 52 views the true
labelling's median lead over the best other, in margins, grew from 2.9 to 6.1
(small-fast), 9.4 to 15.8 (et150-orbit), 4.0 to 7.3 (et150-lawnmower) and 1.3 to 2.0
(et150-hard, views whose pose is right).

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

What a labelling leaves unlabelled counts too: the facet edges the image shows in the
columns beyond the collector's ends as the labelling places them (as many columns as a
labelling moves by: a module, or ``shifts``) are taken from its score. A grid a module
along predicts nothing where the image shows the module it moved from, and where that
module is seen obliquely its edges, poorly shown, cost the true grid more than they gave
it: a random survey's view of three modules from beside the middle one (prior 2.4 m
off) was labelled a module off, 105 ids wrong at confidences to 0.99, by 127 edges
against 79; with these it scores 38 against 72, and the true grid is taken
(tests/test_survey_views.py). The columns beyond are the collector's own first and last
moved by a relabelling's move, module gaps included: drawn at the facet pitch, they sat
a module gap off the module left out, and the grid a module along still scored 60 (the
image left ambiguous).

Where the facet gaps are narrower than a pixel (``narrow_gap_px``), a grid is confirmed
only if its best labelling shows at least half of the facet edges it predicts
(``min_shown_share``): random survey views read on a pose 20 to 37 px off, whose corners
still agreed with it (PnP RMS 0.7 px, every id wrong), showed 46 to 48 %, their gaps 0.5
to 0.9 px. Views read right showed 43 to 50 % with gaps of 1.2 to 2.5 px (et150-hard
under JPEG 95: two of its four views), and one 43 % with gaps of 0.5 px, skipped with
them; the presets' views show 60 to 98 %. The rows are tested after the columns
(recon.row_check).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from detect.corners import CornerConfig, refine_corners
from recon.camera import Camera
from recon.design import TroughDesign
from recon.measure_pass import Pass, measure_pass
from recon.predict import PredictConfig, predict
from recon.transforms import Rigid3

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ColumnConfig:
    """Column-offset test settings."""

    shifts: int = 3  # columns: every move relabelling by this many or fewer is scored
    search_px: tuple[float, ...] = (3.0,)  # measuring passes for each hypothesis
    huber_px: float = 0.7  # PnP refit of each hypothesis
    agree_px: float = 1.0  # a corner counts for a hypothesis if measured this near it
    min_margin: float = 3.0  # score (edges) by which the best offset must win ...
    noise_z: float = 2.0  # ... or this many sqrt(edges not shown + 1), the larger
    min_count: int = 8  # corners the best offset must explain at all
    # ... and the share of its predicted facet edges the image must show (a score above
    # 0) where the facet gaps are narrower than ``narrow_gap_px`` (median, as predicted):
    # survey views read on a pose 20 to 37 px off, every id wrong, showed 46 to 48 % with
    # gaps of 0.5 to 0.9 px; views read right showed 43 to 50 % with gaps of 1.2 to 2.5 px
    # (et150-hard's, JPEG 95: 46 and 50 %), one 43 % with 0.5 px gaps.
    min_shown_share: float = 0.5
    narrow_gap_px: float = 1.0
    prior_sigmas: float = 3.0  # an offset this many prior sigmas off is ruled out ...
    # ... and the image is skipped when the labelling it supports is this many sigmas
    # from the prior itself (a wrong labelling the search reached, not the drone's), along
    # the trough's axis here and across it in recon.detect_image.
    max_prior_sigmas: float = 4.0
    # Rows: every relabelling across the aperture by this many rows or fewer is scored
    # too, the same way (recon.row_check; 0: none).
    row_shifts: int = 1

    def __post_init__(self) -> None:
        if (
            self.shifts < 1
            or not self.search_px
            or min(self.search_px) <= 0
            or min(self.huber_px, self.agree_px, self.noise_z, self.prior_sigmas) <= 0
            or self.min_margin < 0
            or self.min_count < 1
            or not 0 <= self.min_shown_share < 1
            or self.narrow_gap_px < 0
            or self.max_prior_sigmas < self.prior_sigmas
            or self.row_shifts < 0
        ):
            raise ValueError(
                "columns: shifts and min_count must be >= 1; search_px, huber_px, agree_px,"
                " noise_z and prior_sigmas > 0; min_margin >= 0; max_prior_sigmas >="
                " prior_sigmas; row_shifts, narrow_gap_px >= 0; 0 <= min_shown_share < 1"
            )


@dataclass(frozen=True)
class ColumnVerdict:
    """Outcome of the column test.

    Attributes
    ----------
    shift : int
        Columns by which the best labelling relabels the pose tested (0: the pose is
        right): a label; ``offset_m`` is the move (apply it with :func:`moved_along_y`).
    counts : dict
        Corners agreeing with each labelling, keyed by its move in column pitches
        (``offset_m / pitch``, to 1/1000: 5.175 is five columns and a module gap).
    scores : dict
        Each labelling's facet edges shown less those not shown and those shown beyond
        its collector's ends (edge units), keyed so; for a labelling too far behind the
        best to need the last, measured, an upper bound.
    ambiguous : bool
        Another offset is about as well supported, and the prior cannot rule it out.
    message : str
    offset_m : float
        The move along y that relabels the grid by ``shift`` columns.
    tied_offsets_m : tuple of float
        Ambiguous: the moves of the labellings the image and the prior cannot tell apart
        (``offset_m`` first), when every labelling the prior allows was scored.
    measured : (LabellingSupport, Pass) or None
        The best labelling's support (its edges beyond the ends not counted) and its last
        measuring pass, when a verdict keeps or ties it (recon.row_check starts there).
    """

    shift: int
    counts: dict[float, int]
    ambiguous: bool
    message: str
    scores: dict[float, float] = field(default_factory=dict)
    offset_m: float = 0.0
    tied_offsets_m: tuple[float, ...] = ()  # for a flight to settle (recon.tied_ids)
    measured: tuple[LabellingSupport, Pass] | None = None  # for the row test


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


def across_axis_m(pose: Rigid3, prior: Rigid3) -> float:
    """Give how far (m) ``pose`` puts the camera from ``prior``'s across the trough's
    axis: in the plane normal to y, whatever the tracking angle (along y is the column
    test's)."""
    return float(np.linalg.norm((pose.centre() - prior.centre())[[0, 2]]))


def relabel_moves_m(design: TroughDesign) -> np.ndarray:
    """Give every move (m) along y that puts a column where another one is, sorted (M,).

    A labelling whole columns off is one of these: the move from a column's place to
    another's, ``k`` facet pitches plus the module gaps between them. Moves within half
    the narrowest gap of each other (``module_period``'s tolerance) count as one.
    """
    y = design.y_edges_m[:, 0]
    gaps = design.y_edges_m[1:, 0] - design.y_edges_m[:-1, 1]
    tolerance = max(1e-3, 0.5 * float(gaps.min())) if len(gaps) else 1e-3
    moves = np.sort((y[None, :] - y[:, None]).reshape(-1))
    keep = np.concatenate([[True], np.diff(moves) > tolerance])
    return moves[keep]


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
class LabellingSupport:
    """What one labelling's refitted pose explains."""

    explained: int  # corners measured within agree_px of the pose
    predicted: int  # corners predicted
    shown: float  # facet edges the image shows (sum of each edge's share of profiles)
    edges: int  # facet edges predicted (two per corner)
    # Facet edges the image shows where the labelling puts none: in the columns just
    # beyond the collector's ends (a labelling a module off leaves a real module there),
    # or for the row test in the rows beyond the rims (recon.row_check).
    # None until measured (only labellings that can lead are: it only lowers a score).
    beyond: float | None = 0.0
    pose: Rigid3 | None = None  # the refitted cam_from_world (None: no refit)

    @property
    def score(self) -> float:
        """Give the edges shown less those not shown and those beyond; an upper bound
        while ``beyond`` is not measured."""
        return 2.0 * self.shown - self.edges - (self.beyond or 0.0)


def support_margin(support: LabellingSupport, config: ColumnConfig) -> float:
    """Give the score by which a labelling must lead one with ``support`` to beat it
    clearly: which borderline edges a labelling shows is noise, and the more edges go
    unseen, the more the score can move by chance."""
    unseen = support.edges - support.shown
    return max(config.min_margin, config.noise_z * np.sqrt(unseen + 1.0))


def leading(
    support: dict[float, LabellingSupport],
    config: ColumnConfig,
    beyond: Callable[[LabellingSupport], float],
) -> float:
    """Give the best of the labellings scored in ``support`` (the smaller move of equals),
    with what each shows beyond the collector (``beyond``, of a support with a pose)
    measured for it and every one within its margin; ``support`` is updated.

    What lies beyond only lowers a score: measured for the labellings that can lead (until
    none unmeasured is within the margin of the best measured), the best and its ties are
    those of measuring every one, at a few measurements instead of a dozen.
    """
    while True:
        best = max(support, key=lambda k: (support[k].score, -abs(k)))
        floor = support[best].score - support_margin(support[best], config)
        todo = [k for k, s in support.items() if s.beyond is None and s.score > floor]
        if not todo:
            return best
        for k in todo:
            s = support[k]
            support[k] = replace(s, beyond=0.0 if s.pose is None else beyond(s))


def labelling_support(
    image: np.ndarray, camera: Camera, design: TroughDesign, pose: Rigid3, noise: float,
    config: ColumnConfig, predict_config: PredictConfig, corner_config: CornerConfig,
) -> LabellingSupport:  # fmt: skip
    """Give what the best pose under this labelling explains, and predicts.

    The pose is refitted to the labelling first: a pose fitted to a grid labelled a column
    off has extrapolated the column it could not see, and would undercount the right one.
    """
    return measured_support(
        image, camera, design, pose, noise, config, predict_config, corner_config
    )[0]


def measured_support(
    image: np.ndarray, camera: Camera, design: TroughDesign, pose: Rigid3, noise: float,
    config: ColumnConfig, predict_config: PredictConfig, corner_config: CornerConfig,
) -> tuple[LabellingSupport, Pass | None]:  # fmt: skip
    """Give :func:`labelling_support`'s support, and its last measuring pass (None when
    none was run)."""
    result = None
    for search in config.search_px:
        result = measure_pass(
            image, camera, design, pose, search, noise, corner_config, predict_config,
            config.huber_px,
        )  # fmt: skip
        if result.pose is None:
            n = len(result.pred)
            return LabellingSupport(0, n, 0.0, 2 * n), result
        pose = result.pose
    if result is None:
        return LabellingSupport(0, 0, 0.0, 0), None
    n = len(result.pred)
    support = LabellingSupport(
        int((result.residual_px <= config.agree_px).sum()), n,
        float(result.meas.edge_support.sum()), 2 * n, None, pose,
    )  # fmt: skip
    return support, result


def extended(design: TroughDesign, columns: int) -> TroughDesign:
    """Give ``design`` with ``columns`` more columns at each end: where a labelling moved
    by that many columns says there is none. Column c of ``design`` is column
    c + ``columns`` of the one given.

    The first ``columns`` columns are drawn again moved back by the move that relabels by
    that many (module gaps and all: a module's worth before a collector of modules is the
    module before it), and the last moved on; a design of no more columns than that has
    its own at its usual pitch.
    """
    y = design.y_edges_m
    n = len(y)
    if n > columns:
        before = y[:columns] - (y[columns, 0] - y[0, 0])
        after = y[n - columns :] + (y[n - 1, 0] - y[n - 1 - columns, 0])
    else:
        pitch = column_pitch_m(design)
        k = np.arange(columns, 0, -1)[:, None]
        before = y[0][None, :] - k * pitch
        after = y[-1][None, :] + k[::-1] * pitch
    return replace(design, y_edges_m=np.vstack([before, y, after]))


def _shown_beyond_ends(
    image: np.ndarray, camera: Camera, design: TroughDesign, pose: Rigid3, noise: float,
    config: ColumnConfig, predict_config: PredictConfig, corner_config: CornerConfig,
) -> float:  # fmt: skip
    """Give how much of the facet edges of the columns beyond the collector's ends (as
    many as a labelling can move: ``shifts`` or a module, the more) the image shows
    under ``pose``: a labelling a module off along a collector of several leaves the
    module at the end it moved from unlabelled, and predicts every edge it does label
    where the image shows one; only this tells it from the true one."""
    period, _ = module_period(design)
    columns = max(config.shifts, period)
    pred = predict(camera, extended(design, columns), pose, predict_config)
    col = pred.ids[:, 1]
    outside = np.flatnonzero((col < columns) | (col >= columns + design.n_cols))
    if not len(outside):
        return 0.0
    meas = refine_corners(
        image, pred.query.subset(outside), min(config.search_px), noise, corner_config
    )
    return float(meas.edge_support.sum())


@dataclass
class _Labellings:
    """The labellings of one image scored so far, each named by its move in pitches."""

    image: np.ndarray
    camera: Camera
    design: TroughDesign
    pose: Rigid3  # the fitted cam_from_world the moves start from
    prior_y_m: float  # the drone's camera centre along the trough
    prior_sigma_m: float
    noise: float
    config: ColumnConfig
    predict_config: PredictConfig
    corner_config: CornerConfig
    moves_m: dict[float, float] = field(default_factory=dict)  # name -> move (m)
    support: dict[float, LabellingSupport] = field(default_factory=dict)
    passes: dict[float, Pass] = field(default_factory=dict)  # each one's last pass

    def columns(self, key: float) -> int:
        """Give the whole columns a labelling moves by."""
        return round(key)

    def count(self, keys: list[float]) -> None:
        """Score the labellings ``keys`` not scored yet."""
        for key in keys:
            if key not in self.support:
                moved = moved_along_y(self.pose, self.moves_m[key])
                self.support[key], measured = measured_support(
                    self.image, self.camera, self.design, moved, self.noise, self.config,
                    self.predict_config, self.corner_config,
                )  # fmt: skip
                if measured is not None:
                    self.passes[key] = measured

    def top(self) -> float:
        """Give the best scored labelling (the nearer to the fit of equals), with the
        edges beyond the ends measured for it and every one within its margin
        (:func:`leading`)."""

        def beyond(support: LabellingSupport) -> float:
            return _shown_beyond_ends(
                self.image, self.camera, self.design, support.pose, self.noise, self.config,
                self.predict_config, self.corner_config,
            )  # fmt: skip

        return leading(self.support, self.config, beyond)

    def margin(self, key: float) -> float:
        """Give the score by which a labelling must lead ``key`` to beat it clearly."""
        return support_margin(self.support[key], self.config)

    def prior_off(self, key: float) -> float:
        """Give how far (prior sigmas, along y) a labelling puts the camera from the
        prior's: moving the design by offset_m moves the camera by -offset_m."""
        centre_y = self.pose.centre()[1] - self.moves_m[key]
        return abs(centre_y - self.prior_y_m) / max(self.prior_sigma_m, 1e-9)

    def nearest(self, offset_m: float) -> float | None:
        """Give the labelling whose move is ``offset_m`` (to a millimetre), if any."""
        key = min(self.moves_m, key=lambda k: abs(self.moves_m[k] - offset_m))
        return key if abs(self.moves_m[key] - offset_m) < 1e-3 else None

    def allowed(self, best: float) -> list[float]:
        """Give every labelling the prior does not rule out against ``best``."""
        limit = self.prior_off(best) + self.config.prior_sigmas
        return [k for k in self.moves_m if self.prior_off(k) < limit]

    def search(self) -> None:
        """Score every labelling within ``shifts`` columns, and farther ones while the
        best sits at the edge of what was tested.

        A labelling a column off predicts a column on the ground beyond the module's end
        (or across a module gap) whose edges the image does not show; hidden edges count
        against every labelling alike. Support need not fall off steadily on either side
        of the best: et150-lawnmower's view 13, fitted five columns off across a module
        gap, scored 56 as fitted, 54 and 48 one column either way and 101 two columns
        off, which a search stopping at the first fall never reached.
        """
        todo = [k for k in self.moves_m if abs(self.columns(k)) <= self.config.shifts]
        while todo:
            self.count(todo)
            top = self.columns(self.top())
            side = [
                self.columns(k) for k in self.support if np.sign(self.columns(k)) == np.sign(top)
            ]
            edge = top != 0 and abs(top) == max(abs(c) for c in side)
            step = top + (1 if top > 0 else -1)
            todo = [
                k
                for k in self.moves_m
                if edge and self.columns(k) == step and k not in self.support
            ]

    def module_twins(self) -> None:
        """Score the best labelling moved by whole modules, as far as the prior allows:
        the grid a module along shows what the fitted one shows."""
        period, period_m = module_period(self.design)
        if period <= 1:
            return
        top = self.top()
        for sign in (-1, 1):
            for m in range(1, self.design.n_cols // period):  # moves that keep a module in
                key = self.nearest(self.moves_m[top] + sign * m * period_m)
                if (
                    key is None
                    or self.prior_off(key) - self.prior_off(top) >= self.config.prior_sigmas
                ):
                    break
                self.count([key])

    def decide(self) -> tuple[float, list[float], float]:
        """Give the best labelling, its rivals and the margin, every labelling the prior
        allows scored when there are rivals.

        Of the labellings the image cannot tell from the best, the prior's nearest is
        taken; any other it does not rule out is a rival. An ambiguous image has every
        labelling the prior allows scored, so that its tied ones are all given (a flight
        settles them, recon.tied_ids): the search stops a few columns out, and a
        labelling across a module gap is found only so.
        """
        while True:
            top = self.top()
            margin = self.margin(top)
            scores = {k: s.score for k, s in self.support.items()}
            tied = [k for k in scores if scores[k] > scores[top] - margin]
            best = min(tied, key=lambda k: (self.prior_off(k), -scores[k], abs(k)))
            rivals = [
                k for k in tied
                if k != best and self.prior_off(k) - self.prior_off(best) < self.config.prior_sigmas
            ]  # fmt: skip
            missing = [k for k in self.allowed(best) if k not in self.support]
            if not (rivals and missing and self.support[best].explained >= self.config.min_count):
                return best, rivals, margin
            self.count(missing)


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
    pitch = column_pitch_m(design)
    if pitch == 0.0:
        return ColumnVerdict(0, {0: -1}, False, "one column")
    # Labellings are named by their move in pitches (to 1/1000): the same number of columns
    # may be two moves, with a module gap crossed or not, and each is scored as itself.
    found = _Labellings(
        image, camera, design, pose, float(prior.centre()[1]), prior_sigma_m, noise, config,
        predict_config or PredictConfig(), corner_config or CornerConfig(),
        {round(float(m) / pitch, 3): float(m) for m in relabel_moves_m(design)},
    )  # fmt: skip
    found.search()
    found.module_twins()
    best, rivals, margin = found.decide()
    counts = {k: s.explained for k, s in found.support.items()}
    scores = {k: round(s.score, 1) for k, s in found.support.items()}
    log.debug(
        "column offsets (score, prior sigmas): %s",
        {k: (scores[k], round(found.prior_off(k), 1)) for k in sorted(scores)},
    )
    shift, offset_m = found.columns(best), found.moves_m[best]
    if counts[best] < config.min_count:
        return ColumnVerdict(
            shift, counts, True,
            f"grid not confirmed: no column offset explains more than {max(counts.values())}"
            " corners", scores, offset_m,
        )  # fmt: skip
    shown = found.support[best].shown / max(found.support[best].edges, 1)
    gap_px = _median_gap_px(found.passes.get(best))
    if shown < config.min_shown_share and not gap_px >= config.narrow_gap_px:
        return ColumnVerdict(
            shift, counts, True,
            f"grid not confirmed: the best column offset shows {100 * shown:.1f} % of the"
            f" facet edges it predicts ({100 * config.min_shown_share:.0f} % needed"
            + (f" where the gaps are {gap_px:.1f} px" if np.isfinite(gap_px) else "") + ")",
            scores, offset_m,
        )  # fmt: skip
    if found.prior_off(best) > config.max_prior_sigmas:
        # The prior is trusted to its sigma; a labelling this far from it is one the
        # search reached by a pose gone wrong, not the drone's.
        return ColumnVerdict(
            shift, counts, True,
            f"column offset {shift:+d} that the image supports puts the camera"
            f" {found.prior_off(best):.1f} prior sigmas ({prior_sigma_m:.1f} m) from the"
            " drone's position", scores, offset_m,
        )  # fmt: skip
    measured = None
    if best in found.passes:
        measured = (replace(found.support[best], beyond=None), found.passes[best])
    if not rivals:
        return ColumnVerdict(shift, counts, False, "", scores, offset_m, (), measured)
    # The labellings are given for a flight to settle only if every one the prior allows
    # was scored.
    complete = all(k in found.support for k in found.allowed(best))
    named = sorted(rivals)
    tied_offsets = tuple(found.moves_m[k] for k in [best, *named]) if complete else ()
    return ColumnVerdict(
        shift, counts, True,
        f"column offset ambiguous: offsets {[_name(k) for k in named]} score"
        f" {[scores[k] for k in named]} against {scores[best]} (facet edges shown less not"
        f" shown, margin {margin:.0f}), and the prior ({prior_sigma_m:.1f} m) cannot tell"
        " them apart", scores, offset_m, tied_offsets, measured,
    )  # fmt: skip


def _median_gap_px(measured: Pass | None) -> float:
    """Give the median width (px) of the facet gaps beside the corners a pass predicted
    (nan when unknown)."""
    if measured is None:
        return float("nan")
    gap_px = np.asarray(measured.pred.query.gap_px, float)
    gap_px = gap_px[np.isfinite(gap_px) & (gap_px > 0)]  # 0: the rim, no gap
    return float(np.median(gap_px)) if len(gap_px) else float("nan")


def _name(key: float) -> int | float:
    """Give a labelling's move in pitches as written: whole columns as an integer."""
    return round(key) if key == round(key) else key
