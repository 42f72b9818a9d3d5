"""Which row labelling the image supports: the grid relabelled by whole rows, scored.

Across the aperture the facet rows repeat too, though not by a move: a parabola's rows
differ in slope and width, so the grid a row off is a pose turned about the trough's axis
(and moved), the one that puts each row's corners where the next row's are. It is fitted
to the measured corners with their rows relabelled (SQPnP: it may be metres and degrees
from the pose tested), refitted to the image as the column test refits its labellings
(recon.column_check), and scored the same way: the facet edges shown where it puts them,
less those not shown, less those shown beyond the rims where it puts no row (a labelling
a row off leaves a real row unlabelled there; its own row beyond the other rim pays as an
edge not shown).

A random survey's view straight down on one module tracked at 47 degrees, its prior 4 m
off, was measured a row across: the outer row, seen edge on, gave little either way, and
the grid a row off had found its corners on the three others (30 corners, every id wrong,
confidences to 0.94). The column test only moves the grid along the collector. The true
labelling, fitted from those corners relabelled, scores 78 edges against 21
(tests/test_survey_views.py).

The row test only refuses: an image whose rows another labelling explains as well (within
the margin of :func:`recon.column_check.support_margin`) or better is skipped, and the
grid a row across is never taken. Edges do not always tell rows apart: in another survey
view, of two modules tracked at -42 degrees seen nearly edge on from 29 m, the grid a row
across (its camera 9 m lower) scored 154 against 109 for the true one, which the old
detector had measured (102 corners right); taken, it gave 89 ids wrong. Nor does a flight
settle rows (recon.tied_ids relabels columns only). A labelling that puts the camera
``prior_sigmas`` further from the drone's position across the trough's axis than the pose
tested is not scored (that one was 4.2 sigmas of 3 m off, against 0.7).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace

import numpy as np

from detect.corners import CornerConfig, refine_corners
from recon.camera import Camera
from recon.column_check import (
    ColumnConfig,
    LabellingSupport,
    across_axis_m,
    labelling_support,
    leading,
    measured_support,
    support_margin,
)
from recon.design import CORNER_EDGE_INDEX, TroughDesign
from recon.measure_pass import Pass
from recon.predict import PredictConfig, predict
from recon.robust_pnp import pose_without_start
from recon.transforms import Rigid3

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RowVerdict:
    """Outcome of the row test.

    Attributes
    ----------
    shift : int
        Rows by which the best labelling relabels the pose tested: what that pose calls
        row r is row r + ``shift`` (0: the pose is right).
    pose : Rigid3
        ``cam_from_world`` under that labelling, refitted (the pose tested when ``shift``
        is 0).
    ambiguous : bool
        Another row labelling is about as well supported.
    message : str
        Why the image is skipped: ``ambiguous``, or ``shift`` is not 0 ("" otherwise).
    scores : dict
        Each labelling scored, keyed by its shift: facet edges shown less those not shown
        and those shown beyond the rims (edge units). The last are measured only for the
        labellings that can lead: a labelling far behind keeps an upper bound.
    """

    shift: int
    pose: Rigid3
    ambiguous: bool
    message: str = ""
    scores: dict[int, float] = field(default_factory=dict)


def extended_rows(design: TroughDesign, rows: int) -> TroughDesign:
    """Give ``design`` with ``rows`` more rows beyond each rim, each as wide (in x) as the
    row at that rim, on the parabola continued: where a labelling moved by that many rows
    says there is none. Row r of ``design`` is row r + ``rows`` of the one given."""
    x = design.x_edges_m
    k = np.arange(rows, 0, -1)[:, None]
    before = x[0][None, :] - k * (x[0, 1] - x[0, 0])
    after = x[-1][None, :] + k[::-1] * (x[-1, 1] - x[-1, 0])
    return replace(design, x_edges_m=np.vstack([before, x, after]))


def _shown_beyond_rims(
    image: np.ndarray, camera: Camera, design: TroughDesign, pose: Rigid3, noise: float,
    config: ColumnConfig, predict_config: PredictConfig, corner_config: CornerConfig,
) -> float:  # fmt: skip
    """Give how much of the facet edges of the rows beyond the rims (``row_shifts`` each
    side) the image shows under ``pose``.

    Of those rows' corners on the rim itself (the rim's corners), only the edge into the
    row beyond counts: their edge along the rim the image shows under any labelling.
    """
    rows = config.row_shifts
    pred = predict(camera, extended_rows(design, rows), pose, predict_config)
    row = pred.ids[:, 0]
    ix = np.asarray(CORNER_EDGE_INDEX)[pred.ids[:, 2], 0]  # 0: the corner at the row's low x
    beyond = (row < rows) | (row >= rows + design.n_rows)
    on_rim = ((row == rows - 1) & (ix == 1)) | ((row == rows + design.n_rows) & (ix == 0))
    chosen = np.flatnonzero(beyond)
    if not len(chosen):
        return 0.0
    meas = refine_corners(
        image, pred.query.subset(chosen), min(config.search_px), noise, corner_config
    )
    shown = meas.edge_support.copy()  # (K, 2): edge 0 along y, edge 1 along x
    shown[on_rim[chosen], 0] = 0.0
    return float(shown.sum())


def row_verdict(
    image: np.ndarray,
    camera: Camera,
    design: TroughDesign,
    pose: Rigid3,
    prior: Rigid3,
    prior_sigma_m: float,
    noise: float,
    config: ColumnConfig | None = None,
    predict_config: PredictConfig | None = None,
    corner_config: CornerConfig | None = None,
    measured: tuple[LabellingSupport, Pass] | None = None,
) -> RowVerdict:
    """Give the row labelling the image supports around a fitted ``pose``.

    Parameters
    ----------
    image : (H, W) uint8 ndarray
        Full-resolution grey image.
    camera : Camera
    design : TroughDesign
    pose : Rigid3
        ``cam_from_world`` fitted to measured corners (sub-pixel), its columns tested.
    prior : Rigid3
        The drone's ``cam_from_world``.
    prior_sigma_m : float
        What the prior's position is trusted to (1 sigma, m).
    noise : float
        The image's pixel noise (grey levels, detect.preprocess.noise_sigma).
    config : ColumnConfig, optional
        ``row_shifts`` and how a labelling is measured and scored.
    predict_config, corner_config : optional
        How corners are predicted and measured for a labelling's score.
    measured : (LabellingSupport, Pass), optional
        ``pose``'s support and last measuring pass as ``measured_support`` gives them,
        when known (the column test's for the labelling it keeps): not measured again.

    Returns
    -------
    RowVerdict
        Its ``message`` says why the image is to be skipped ("" when it is not).
    """
    config = config or ColumnConfig()
    if config.row_shifts == 0 or design.n_rows < 2:
        return RowVerdict(0, pose, False)  # one row, or none to test
    predict_config = predict_config or PredictConfig()
    corner_config = corner_config or CornerConfig()
    if measured is None:
        measured = measured_support(
            image, camera, design, pose, noise, config, predict_config, corner_config
        )
    base, tested = measured
    if tested is None or base.pose is None:
        return RowVerdict(0, pose, False)  # no corners to relabel
    support: dict[int, LabellingSupport] = {0: base}
    agree = tested.residual_px <= config.agree_px
    ids, uv_px = tested.pred.ids[agree], tested.meas.uv_px[agree]
    corners_m = design.corners_m()
    sigma = max(prior_sigma_m, 1e-9)

    def prior_off(p: Rigid3) -> float:
        return across_axis_m(p, prior) / sigma

    limit = prior_off(base.pose) + config.prior_sigmas
    for shift in range(-config.row_shifts, config.row_shifts + 1):
        row = ids[:, 0] + shift
        keep = (row >= 0) & (row < design.n_rows)
        if shift == 0 or keep.sum() < config.min_count:
            continue
        points_m = corners_m[row[keep], ids[keep, 1], ids[keep, 2]]
        start, _ = pose_without_start(camera, points_m, uv_px[keep], config.huber_px)
        if start is None or prior_off(start) >= limit:
            continue
        moved = labelling_support(
            image, camera, design, start, noise, config, predict_config, corner_config
        )
        if moved.pose is not None:  # a labelling whose corners give no pose is not one
            support[shift] = moved

    def beyond(s: LabellingSupport) -> float:
        return _shown_beyond_rims(
            image, camera, design, s.pose, noise, config, predict_config, corner_config
        )

    best = int(leading(support, config, beyond))
    scores = {k: round(s.score, 1) for k, s in support.items()}
    log.debug("row labellings (score): %s", scores)
    margin = support_margin(support[best], config)
    tied = sorted(
        k for k in support if k != best and support[k].score > support[best].score - margin
    )
    if tied:
        rivals = " and ".join(f"{_named(k)} {scores[k]}" for k in tied)
        return RowVerdict(
            best, pose if best == 0 else support[best].pose, True,
            f"row labelling ambiguous: {rivals} against {_named(best)} {scores[best]}"
            f" (facet edges shown less not shown, margin {margin:.0f})", scores,
        )  # fmt: skip
    if best == 0:
        return RowVerdict(0, pose, False, "", scores)
    return RowVerdict(
        best, support[best].pose, False,
        f"row labelling disputed: {_named(best)} scores {scores[best]} against"
        f" {_named(0)} {scores[0]} (facet edges shown less not shown, margin {margin:.0f});"
        " a grid a row across is not taken", scores,
    )  # fmt: skip


def _named(shift: int) -> str:
    """Give how a message names the labelling ``shift`` rows from the one measured."""
    if shift == 0:
        return "the grid measured"
    return f"the grid {shift:+d} row{'s' if abs(shift) > 1 else ''} across"
