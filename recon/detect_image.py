"""Detect every visible facet corner of one image, with its grid id: the public entry point.

Pipeline (reference study, with the prediction method as the main path):

1. a starting pose: from the drone's prior by chamfer matching on a reduced image
   (recon.coarse_pose); from corners a person clicked (recon.clicks, the study's first
   method); or, with neither, from the Hough lattice of the gaps labelled against the
   design (recon.no_prior, the study's second method);
2. predict every corner with lens distortion; read each from its facet's contour in a
   region of interest sized from the facet (detect.quadrants, the study's corner
   finding, to a pixel or two) and refit the pose (robust PnP from the current one);
   then measure each corner from its facet's two edges at full resolution and refit, in
   windows of 8 and 2.5 px; only the last pass fits edge models (detect.edge_fit);
3. with a drone prior, the column offset: the grid relabelled by whole columns, each
   labelling scored by the facet edges it explains (recon.column_check), from the pose of
   the last pass read without its long stretch (that is read once, for the labelling
   kept); then the rows, the grid relabelled by a row across (recon.row_check); ambiguous
   images are dropped, and so are grids whose camera lands more than four prior sigmas
   from the drone's across the trough's axis (another collector row's), and images that
   show another collector row the prior cannot tell from the one found
   (recon.other_rows);
4. acceptance (enough corners agree with the pose, RMS bounded) and a calibrated
   confidence per corner (detect.confidence); corners far from the pose's reprojection
   are reported missing, never moved there; those and the corners not found get a second
   look in a 1 px window about the final pose's reprojection, kept only if they agree
   with it to 0.35 px;
5. asked for (``cross_check``), the Hough lattice of the same image checks the ids of a
   drone prior's detection (recon.cross_check): an image the two ways label differently
   is dropped.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from detect.confidence import (
    ConfidenceConfig,
    corner_confidence,
    facet_agreement_px,
    facet_shift_px,
)
from detect.corners import CornerConfig, CornerMeasurements, refine_corners
from detect.observations import Observations
from detect.precision import PrecisionConfig, corner_sigma_px
from detect.preprocess import GreyImage, grey_from_array, noise_sigma, read_grey
from detect.quadrants import ContourConfig
from detect.settings import settings_from_dict
from detect.sharpness import Sharpness, gap_to_blur, sharpness
from recon.camera import Camera
from recon.clicks import CLICK_METHOD, pose_from_clicks
from recon.coarse_pose import CoarseConfig, CoarsePose, coarse_pose
from recon.column_check import (
    ColumnConfig,
    ColumnVerdict,
    across_axis_m,
    column_pitch_m,
    column_verdict,
    moved_along_y,
    shifted,
)
from recon.cross_check import cross_check
from recon.design import TroughDesign
from recon.measure_pass import Pass, contour_pass, measure_pass, quick
from recon.no_prior import NoPriorConfig, pose_without_prior
from recon.other_rows import (
    OtherRowsConfig,
    admitted,
    places_to_measure,
    two_rows,
)
from recon.other_rows import message as other_rows_message
from recon.predict import PredictConfig, Prediction, predict
from recon.row_check import row_verdict
from recon.transforms import Rigid3

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DetectConfig:
    """Detection settings: one table per stage."""

    predict: PredictConfig = field(default_factory=PredictConfig)
    coarse: CoarseConfig = field(default_factory=CoarseConfig)
    corners: CornerConfig = field(default_factory=CornerConfig)
    confidence: ConfidenceConfig = field(default_factory=ConfidenceConfig)
    precision: PrecisionConfig = field(default_factory=PrecisionConfig)
    search_px: tuple[float, ...] = (8.0, 2.5)  # window of each measuring pass
    # A pass before the last is read again at its window while its refit moves the corners
    # by more than this share of the window (median over those it predicted), at most
    # repeat_passes more times. From et150-hard's coarse poses (7 px off at the median,
    # 30 px at the far end) one 8 px pass can leave the pose 4 px off; the 2.5 px pass then
    # finds misreads that fit it. Over seven variants of its conditions (scripts/
    # bench_variants.py; 4 views each) that gave 9 corners 3.4 to 4 px off (at confidences
    # up to 0.97); with the repeats none, and 7 % more corners (1850 -> 1988). Orbit's and
    # lawnmower's corners are unchanged, small-fast's p95 0.48 -> 0.39 px (one view
    # repeats), et150-hard's 16 views 47.2 -> 46.4 % recall, p95 1.02 -> 1.00 px. Its
    # flight lost one view (its labellings no longer settle) and a few rim-row corners
    # moved: canting 0.84 / 1.10 -> 1.09 / 1.72 mrad (bench_flight's flight_hard).
    repeat_move_share: float = 0.25
    repeat_passes: int = 3
    huber_px: float = 0.7  # PnP residuals beyond weigh less (shadowed, misread corners)
    max_pnp_rms_px: float = 1.2  # a worse fit means the grid ids are not trusted
    min_found_share: float = 0.3  # of predicted corners (many may be hidden by the receiver)
    min_corners: int = 8  # agreeing with the pose, to trust it
    # What the drone's position prior is good to, 1 sigma per axis (consumer GNSS: metres):
    # the coarse search's reach, the column and row tests' tie-breaks and the refusal of a
    # grid far from the prior across the trough's axis (_off_prior) all take it from here.
    prior_sigma_m: float = 3.0
    columns: ColumnConfig = field(default_factory=ColumnConfig)
    # Another collector row the picture shows, as near the prior as the one found: the
    # image is refused (recon.other_rows).
    other_rows: OtherRowsConfig = field(default_factory=OtherRowsConfig)
    # Corners below are not reported, nor those whose standard error is above
    # max_standard_error_px. On et150-hard's flight, the corners given 0.05 to 0.2 are
    # within 0.5 px one time in five (126 corners, 0.8 px off at the median) and those
    # below 0.05 never (10 corners, 1.1 px), but they weigh in the adjustment by their own
    # standard error (detect.precision, floored in recon.tracks), and on a blurred flight
    # they are most of what is seen of some facets (the rim row). From 0.03 (0.02 the
    # same), 0.05 and 0.1, the flight reads canting RMSE x / y / z 0.81 / 1.03 / 0.30,
    # 0.83 / 1.06 / 0.28 and 1.00 / 1.29 / 0.34 mrad (12 views at 0.1, 13 else), and
    # carries 0.71 / 0.70, 0.63 / 0.69 and 0.70 / 0.66 of the canting (under the confidence
    # it had before gap over blur, from 0.05: 0.82 / 1.01 / 0.29, 0.72 / 0.72).
    # et150-orbit's and -lawnmower's flights have next to none of them. No id came out
    # wrong on any bench view.
    min_confidence: float = 0.03
    max_agreement_px: float = 1.5  # farther from the PnP reprojection: reported missing
    # Nor is a corner whose standard error (detect.precision) is larger than this (px):
    # one likely to be pixels off, whatever its confidence. (1.5 px is a confidence of
    # 0.05 under the model the confidence had before gap over blur; without this bound,
    # a corner hidden by a support arm and read from the arm's edge was reported 1.25 px
    # off at 0.10, tests/test_detect_bands.py.)
    max_standard_error_px: float = 1.5
    # A start whose last pass finds fewer of its predicted corners than this tries the
    # next column's too (the one finding the largest share is kept).
    start_found_share: float = 0.5
    facet_usable_px: float = 3.0  # corners this near their reprojection speak for their facet
    # Those, and corners not found, measured again in a window this wide about the final
    # pose's reprojection (0: not), kept if they agree with it this closely (0.35 -> 0.5:
    # recall small-fast 82.9 -> 84.2 %, orbit 98.8 -> 99.1 %, hard 51.9 -> 52.5 %, p95 and
    # the held-out calibration unchanged, no wrong id).
    second_look_px: float = 1.0
    second_look_agree_px: float = 0.5
    no_prior: NoPriorConfig = field(default_factory=NoPriorConfig)
    contour_pass: bool = True  # a first pass reading corners from contours (the study's)
    contours: ContourConfig = field(default_factory=ContourConfig)
    contour_huber_px: float = 2.0  # its corners are good to about a pixel
    # ... and its pose is used only if the median corner lies this near it (px): 2.4-5 px
    # on the orbit and lawnmower views, 20-40 px on et150-hard's, where it was worse
    # than the coarse pose it started from.
    contour_max_median_px: float = 8.0
    # The study's two ways checked against each other: with a prior, the Hough lattice is
    # searched too (1 to 5 s more per 20 MP image) and an image whose ids the two give
    # differently is dropped (recon.cross_check).
    cross_check: bool = False
    cross_check_px: float = 5.0  # poses drawing the corners this near are one picture

    @classmethod
    def from_dict(cls, data: dict) -> DetectConfig:
        """Give the config of a ``[detection]`` table (``prior_sigma_m``, ``min_confidence``,
        sub-tables for the stages' settings).

        Raises
        ------
        ValueError
            An unknown key, or a threshold out of its range (the message names it).
        """
        out = settings_from_dict(cls, data, "detection config")
        if out.repeat_passes < 0 or not out.repeat_move_share > 0:
            raise ValueError(
                "detection config: repeat_passes must be >= 0 and repeat_move_share positive"
            )
        for name in ("min_confidence", "start_found_share"):
            if not 0.0 <= getattr(out, name) <= 1.0:
                raise ValueError(f"detection config: {name} must be in [0, 1]")
        if out.prior_sigma_m <= 0:
            raise ValueError("detection config: prior_sigma_m must be positive")
        for name in (
            "cross_check_px", "contour_max_median_px", "max_agreement_px",
            "max_standard_error_px",
        ):  # fmt: skip
            if not getattr(out, name) > 0:
                raise ValueError(f"detection config: {name} must be positive")
        non_negative = {
            "predict.border_edge_min_px": out.predict.border_edge_min_px,
            "predict.border_along_px": out.predict.border_along_px,
            "predict.border_along_min_px": out.predict.border_along_min_px,
            "corners.max_residual_px": out.corners.max_residual_px,
            "corners.profile.step_level_far_px": out.corners.profile.step_level_far_px,
            "contours.min_facet_px": out.contours.min_facet_px,
        }
        for name, value in non_negative.items():
            if value < 0:
                raise ValueError(f"detection config: {name} must be >= 0")
        if not 0.0 <= out.corners.profile.shape_share <= 1.0:
            raise ValueError("detection config: corners.profile.shape_share must be in [0, 1]")
        if out.corners.long_reach_px > 0 and out.corners.long_samples < out.corners.min_inliers:
            raise ValueError(
                "detection config: corners.long_samples must be at least corners.min_inliers"
                f" ({out.corners.min_inliers})"
            )
        if out.predict.samples_per_edge < max(2, out.corners.min_inliers):
            raise ValueError(
                "detection config: predict.samples_per_edge must be at least 2 and"
                f" corners.min_inliers ({out.corners.min_inliers})"
            )
        return out


@dataclass(frozen=True)
class ImageDetection:
    """What one image gave.

    Attributes
    ----------
    observations : Observations
        Found corners (empty when the image was skipped).
    cam_from_world : Rigid3 or None
        The pose PnP gave from the corners.
    skipped : str
        Why the image gave nothing; empty when it was used.
    pnp_rms_px : float
    note : str
        What a user should know of an image that was used (ids by convention, ...).
    ids_by_convention : bool
        With no prior, the ids along the trough or the half turn are a convention of this
        image alone (see recon.no_prior), not consistent across views.
    alternatives : tuple of Observations
        Skipped as ambiguous: the corners under each labelling the image and the prior
        cannot tell apart, the prior's nearest first, empty for one that did not measure
        (a flight may settle them: recon.tied_ids).
    sharpness : Sharpness or None
        The picture's blur against its gaps over the corners measured and reported
        (detect.sharpness; an ambiguous image's under the labelling nearest the prior, the
        corners clicked by hand aside); None where there are none.
    gap_to_blur : (M,) ndarray
        Each observation's narrowest gap over its blur (detect.sharpness.gap_to_blur),
        NaN beside no gap, for a clicked corner, or where no edge model was fitted.
    """

    observations: Observations
    cam_from_world: Rigid3 | None
    skipped: str = ""
    pnp_rms_px: float = float("nan")
    note: str = ""
    ids_by_convention: bool = False
    alternatives: tuple[Observations, ...] = ()
    sharpness: Sharpness | None = None
    gap_to_blur: np.ndarray = field(default_factory=lambda: np.zeros(0))


@dataclass(frozen=True)
class _Tied:
    """Labellings of one image that neither it nor its prior tells apart: the corners
    under each (the prior's nearest first; an empty set where it did not measure), and
    why."""

    message: str
    alternatives: tuple[Observations, ...]
    sharpness: Sharpness | None = None  # under the first labelling measured


@dataclass(frozen=True)
class _Start:
    """Where the reported measuring pass starts: the pose after the passes before it, and
    what that pose predicts when a pass already has it (None: not yet)."""

    pose: Rigid3
    pred: Prediction | None


def _start(
    grey: GreyImage, camera: Camera, design: TroughDesign, pose: Rigid3, noise: float,
    config: DetectConfig,
) -> _Start | str:  # fmt: skip
    """Give the pose after the contour pass and the measuring passes but the last (quick:
    centroids only; each read again while its refit moves the corners much), or why there
    is none."""
    pred = None  # what ``pose`` predicts, when the contour pass kept it as it was
    if config.contour_pass:
        # The study's corner finding first: from contours in regions sized from the
        # facets, to the pixel, tolerant of a start tens of pixels off.
        # (A corner whose edge the border cuts gets a region sized from the part left:
        # smaller, but predicting only whole-edged corners here lost 0.5 % of
        # lawnmower's corners.)
        result = contour_pass(
            grey.full, camera, design, pose, config.predict, config.contours,
            config.contour_huber_px,
        )  # fmt: skip
        residual = result.residual_px[np.isfinite(result.residual_px)]
        # Where the contours do not give the facets (low sun, haze: Otsu splits a facet
        # by its shadows and reflections), their corners scatter by tens of pixels and
        # the refit pose is worse than the start; it is taken only if its corners agree.
        agree = len(residual) > 0 and np.median(residual) <= config.contour_max_median_px
        if result.pose is not None and agree:
            pose = result.pose
        else:
            pred = result.pred
    if not config.search_px:
        return "no measuring pass configured"
    for search in config.search_px[:-1]:
        # Read again at this window while the refit still moves the corners much: a
        # narrower window about a pose still pixels off finds what fits that pose.
        for repeat in range(1 + config.repeat_passes):
            result = measure_pass(
                grey.full, camera, design, pose, search, noise, quick(config.corners),
                config.predict, config.huber_px, pred,
            )  # fmt: skip
            if result.pose is None:
                if repeat == 0:
                    return _NO_POSE
                break  # a repeat that finds too few corners leaves the pose it started from
            pose, pred = result.pose, None
            if _moved_px(camera, result) <= config.repeat_move_share * search:
                break
        else:
            log.debug("the %.1f px passes did not settle in %d", search, 1 + config.repeat_passes)
    return _Start(pose, pred)


def _moved_px(camera: Camera, result: Pass) -> float:
    """Give how far (px, median) a pass's refit moved the corners it predicted (a pass
    with a pose has corners: it needed them for the refit)."""
    after = camera.project_world(result.pred.points_world, result.pose)
    return float(np.median(np.linalg.norm(after - result.pred.query.uv_px, axis=1)))


_NO_POSE = "no trough found: too few corners for a pose"


def _last_pass(
    grey: GreyImage, camera: Camera, design: TroughDesign, start: _Start, noise: float,
    config: DetectConfig, corners: CornerConfig, short: CornerMeasurements | None = None,
) -> tuple[Rigid3, Prediction, CornerMeasurements] | str:  # fmt: skip
    """Give the pose and corners of the last measuring pass from ``start``, its corners
    read with ``corners`` (``short``: as they read them without the long stretch, when
    known), or why there are none."""
    result = measure_pass(
        grey.full, camera, design, start.pose, config.search_px[-1], noise, corners,
        config.predict, config.huber_px, start.pred, short,
    )  # fmt: skip
    if result.pose is None:
        return _NO_POSE
    return result.pose, result.pred, result.meas


def _report(
    grey: GreyImage, camera: Camera, design: TroughDesign, start: _Start, noise: float,
    config: DetectConfig, short: CornerMeasurements | None = None,
) -> tuple[Rigid3, Prediction, CornerMeasurements] | str:  # fmt: skip
    """Give the reported pass's pose and corners from ``start``: edge models fitted, the
    long stretch read (costly: only the last pass reads them); ``short`` as
    :func:`_last_pass`'s."""
    return _last_pass(grey, camera, design, start, noise, config, config.corners, short)


def _fine(
    grey: GreyImage, camera: Camera, design: TroughDesign, pose: Rigid3, noise: float,
    config: DetectConfig,
) -> tuple[Rigid3, Prediction, CornerMeasurements] | str:  # fmt: skip
    """Give the pose and corners after the measuring passes, or why there are none."""
    start = _start(grey, camera, design, pose, noise, config)
    if isinstance(start, str):
        return start
    return _report(grey, camera, design, start, noise, config)


def _second_look(
    grey: GreyImage, camera: Camera, design: TroughDesign, pose: Rigid3, pred: Prediction,
    meas: CornerMeasurements, reproj: np.ndarray, agreement: np.ndarray, noise: float,
    config: DetectConfig,
) -> tuple[CornerMeasurements, np.ndarray]:  # fmt: skip
    """Give the corners measured again in a narrow window about the final pose's
    reprojection ``reproj`` (N, 2), moved by their facet's shift where the facet's other
    corners tell it, where the first measurement disagreed with it or found nothing."""
    again = np.flatnonzero(~meas.found | (agreement > config.max_agreement_px))
    if not len(again):
        return meas, agreement
    # The final pose predicts the corners again; matched by id, as it may predict one
    # more or fewer near the border or the receiver.
    pred2 = predict(camera, design, pose, config.predict)
    row_of = {tuple(i): k for k, i in enumerate(pred2.ids.tolist())}
    rows2 = np.array([row_of.get(tuple(i), -1) for i in pred.ids[again].tolist()], np.int64)
    again, rows2 = again[rows2 >= 0], rows2[rows2 >= 0]
    if not len(again):
        return meas, agreement
    usable = meas.found & (agreement <= config.facet_usable_px)
    shift = facet_shift_px(pred.ids[:, :2], meas.uv_px - reproj, usable)[again]
    shift = np.nan_to_num(shift)  # no word from the facet: the pose's reprojection
    query = pred2.query.subset(rows2)
    query = replace(
        query, uv_px=query.uv_px + shift, edge_uv_px=query.edge_uv_px + shift[:, None, None, :]
    )
    meas2 = refine_corners(grey.full, query, config.second_look_px, noise, config.corners)
    agreement2 = np.linalg.norm(meas2.uv_px - reproj[again] - shift, axis=1)
    # A second look is a weaker claim than a first one that agreed: it must agree closer.
    take = np.flatnonzero(meas2.found & (agreement2 <= config.second_look_agree_px))
    agreement = agreement.copy()
    agreement[again[take]] = np.linalg.norm(meas2.uv_px[take] - reproj[again[take]], axis=1)
    return meas.with_rows(again[take], meas2, take), agreement


def detect_image(
    image: str | Path | np.ndarray | GreyImage,
    name: str,
    camera: Camera,
    design: TroughDesign,
    prior: Rigid3 | None,
    config: DetectConfig = DetectConfig(),
    clicked: Observations | None = None,
) -> ImageDetection:
    """Give the facet corners of one image, in raw pixels, with grid ids and confidence.

    Parameters
    ----------
    image : path, (H, W[, 3]) uint8 ndarray or GreyImage
    name : str
        The image's name in the observations.
    camera : Camera
        Intrinsics of the full-resolution image.
    design : TroughDesign
        The collector (all modules).
    prior : Rigid3 or None
        ``cam_from_world`` from the drone's GNSS and gimbal (trough frame).
    clicked : Observations, optional
        Corners a person clicked in this image (four or more, e.g. the module's outer
        corners): they seed the pose instead of ``prior``, fix the ids, and are reported
        as given (method ``manual``) ahead of what is measured for the same ids.

    Raises
    ------
    detect.preprocess.ImageReadError
        The file cannot be decoded (the message names it).
    """
    result = _detect(image, name, camera, design, prior, config, clicked)
    if result.skipped:
        # The caller warns: it may run in a worker whose log the user never sees.
        log.debug("%s: skipped: %s", name, result.skipped)
    return result


def _from_prior(
    grey: GreyImage, camera: Camera, design: TroughDesign, prior: Rigid3, noise: float,
    config: DetectConfig, name: str,
) -> tuple[Rigid3, Prediction, CornerMeasurements] | _Tied | str:  # fmt: skip
    """Give the measuring passes' result from a drone prior, the column offset tested
    (each tied labelling's where the image and the prior cannot tell them apart) and the
    rows (recon.row_check)."""
    coarse_config = replace(config.coarse, prior_sigma_m=config.prior_sigma_m)
    coarse = coarse_pose(grey.reduced, grey.factor, camera, design, prior, coarse_config)
    if coarse.pose is None:
        return coarse.message
    best = _best_start(grey, camera, design, coarse.pose, noise, config)
    if isinstance(best, str):
        return best
    start, probe = best
    off = _off_prior(probe[0], prior, config)
    if off:
        return off
    # Labellings are scored on whole edges: an edge cut by the border shows less of itself
    # under one labelling than another by where the border falls, not by the ids.
    whole_edges = replace(config.predict, border_edge_min_px=0.0)
    other = _other_row(grey, camera, design, coarse, probe, prior, noise, config, whole_edges)
    if other:
        return other
    verdict = column_verdict(
        grey.full, camera, design, probe[0], prior, config.prior_sigma_m, noise, config.columns,
        whole_edges, quick(config.corners),
    )  # fmt: skip
    if verdict.ambiguous and not verdict.tied_offsets_m:
        return verdict.message
    # The rows across the aperture, under the columns the test keeps (or the first tied).
    moved = moved_along_y(probe[0], verdict.offset_m)
    rows = row_verdict(
        grey.full, camera, design, moved, prior, config.prior_sigma_m, noise, config.columns,
        whole_edges, quick(config.corners), verdict.measured,
    )  # fmt: skip
    if rows.message:
        # Tied, or another row labelling is better supported: rows are not relabelled
        # (recon.row_check), and a flight does not settle them.
        return rows.message
    if verdict.ambiguous:
        return _tied(grey, camera, design, start, probe, verdict, noise, config, name)
    if verdict.offset_m != 0.0:
        log.debug("%s: grid moved by %d columns", name, verdict.shift)
        return _fine(grey, camera, design, moved, noise, config)
    return _report(grey, camera, design, start, noise, config, probe[2])


def _off_prior(pose: Rigid3, prior: Rigid3, config: DetectConfig) -> str:
    """Give why ``pose`` puts the camera too far across the trough's axis from the
    drone's ``prior`` to be the drone's (more than the column test's ``max_prior_sigmas``
    of ``prior_sigma_m``), or "" when it does not.

    Along the axis the column test judges (a labelling is a move along it). Across it, the
    next collector row shows the same grid some 17 m away: a survey view from 33 m up was
    read on it, its camera 14.9 m across from the drone's (5.0 sigmas of 3 m), every id
    wrong.
    """
    off_m = across_axis_m(pose, prior)
    if off_m <= config.columns.max_prior_sigmas * config.prior_sigma_m:
        return ""
    return (
        f"the grid found puts the camera {off_m:.1f} m from the drone's position across the"
        f" trough's axis ({off_m / config.prior_sigma_m:.1f} prior sigmas of"
        f" {config.prior_sigma_m:.1f} m): another collector row?"
    )


def _other_row(
    grey: GreyImage, camera: Camera, design: TroughDesign, coarse: CoarsePose,
    probe: tuple[Rigid3, Prediction, CornerMeasurements], prior: Rigid3, noise: float,
    config: DetectConfig, whole_edges: PredictConfig,
) -> str:  # fmt: skip
    """Give why the image is refused as showing another collector row the prior cannot
    tell from the one ``probe`` found (recon.other_rows), or "". ``whole_edges`` is the
    prediction the column test scores labellings with.

    Each place the reduced picture may show one at is measured as the row found was
    (the probe's passes). A row read on the share of its corners the acceptance asks,
    that the column test confirms, fitted with the row found as one pose and a copy of
    the collector moved and turned about its axis (the spacing well determined), whose
    camera the prior admits as readily, makes the image ambiguous.
    """
    cfg = config.other_rows
    places = places_to_measure(
        coarse.search, design, probe[0], prior, config.prior_sigma_m,
        config.columns.max_prior_sigmas, cfg,
    )  # fmt: skip
    found_share = _found_share(probe[2])
    for place in places:
        read = _best_start(grey, camera, design, place, noise, config)
        if isinstance(read, str):
            continue
        other = read[1]
        share = _found_share(other[2])
        n_found = int(other[2].found.sum())
        if share < config.min_found_share:
            continue
        # A reading the column test would not confirm (its edges not shown as the design
        # draws them: a grid laid over misread corners) is no row; tied columns are one.
        verdict = column_verdict(
            grey.full, camera, design, other[0], prior, config.prior_sigma_m, noise,
            config.columns, whole_edges, quick(config.corners),
        )  # fmt: skip
        if verdict.ambiguous and not verdict.tied_offsets_m:
            log.debug("other row: %d corners, not confirmed: %s", n_found, verdict.message)
            continue
        rows = two_rows(
            camera,
            *(
                (f[0], f[1].points_world[f[2].found], f[2].uv_px[f[2].found])
                for f in (probe, other)
            ),
        )
        log.debug(
            "other row: corners %d, share %.2f, fit %.2f px, %.1f +- %.2f m across",
            n_found, share, rows.median_px, rows.spacing_m, rows.spacing_sigma_m,
        )  # fmt: skip
        # Corners that do not fit a moved copy of the row found do not show another row;
        # nor do a few whose move the picture leaves loose (a row cut by the border).
        if (
            rows.median_px > cfg.max_fit_px
            or rows.spacing_sigma_m > cfg.max_spacing_sigma_m
            or rows.spacing_m < design.aperture_m
        ):
            continue
        found_off, off = (across_axis_m(pose, prior) for pose in (rows.first, rows.second))
        if admitted(off, found_off, config.prior_sigma_m, config.columns.max_prior_sigmas, cfg):
            return other_rows_message(
                rows.spacing_m, found_share, share, found_off, off, config.prior_sigma_m
            )
    return ""


def _found_share(meas: CornerMeasurements) -> float:
    """Give the share of a pass's predicted corners it found (0 of none)."""
    return float(meas.found.mean()) if len(meas.found) else 0.0


def _best_start(
    grey: GreyImage, camera: Camera, design: TroughDesign, coarse: Rigid3, noise: float,
    config: DetectConfig,
) -> tuple[_Start, tuple[Rigid3, Prediction, CornerMeasurements]] | str:  # fmt: skip
    """Give the start of the reported pass from the coarse pose (or a column either side)
    and the probe: its last pass read without the long stretch; or why there is none.

    The column test needs a good pose (its scores follow it: from centroids alone,
    et150-lawnmower's view 15 tied), not the reported corners: the probe gives it. The long
    stretch, twice the cost of the rest, is read once, for the labelling the test keeps.
    """
    # A coarse pose a column off leaves a column of predictions on the ground, and a small
    # trough may then have too few corners left for a pose: try the neighbours too.
    pitch = column_pitch_m(design)
    short_stretch = replace(config.corners, long_reach_px=0.0)
    why = "no start"
    best: tuple[float, _Start, tuple[Rigid3, Prediction, CornerMeasurements]] | None = None
    for k in (0, -1, 1) if pitch > 0 else (0,):
        start = _start(grey, camera, design, shifted(coarse, k, pitch), noise, config)
        if isinstance(start, str):
            why = start
            continue
        probe = _last_pass(grey, camera, design, start, noise, config, short_stretch)
        if isinstance(probe, str):
            why = probe
            continue
        # A pose fitted to few of its corners may be too poor for the column test to
        # move from: the neighbours are tried, and the start that finds the largest share
        # of its corners kept (et150-lawnmower's view 15: 9 of 20 corners a column off,
        # its test then found at most 6 under any offset; 29 of 34 from the next column).
        found_share = _found_share(probe[2])
        if best is None or found_share > best[0]:
            best = (found_share, start, probe)
        if found_share >= config.start_found_share:
            break
    if best is None:
        return why
    _, start, probe = best
    # The reported pass starts where the probe did, and takes its prediction.
    return replace(start, pred=probe[1]), probe


def _tied(
    grey: GreyImage, camera: Camera, design: TroughDesign, start: _Start,
    probe: tuple[Rigid3, Prediction, CornerMeasurements], verdict: ColumnVerdict,
    noise: float, config: DetectConfig, name: str,
) -> _Tied | str:  # fmt: skip
    """Give an ambiguous image's corners under each of ``verdict``'s tied labellings, or
    why the one already measured gave none."""
    # The tied labellings are measured from the labelling already measured (no move), its
    # long stretch read as a verdict that keeps it would; where that one is not tied, only
    # the probe's pose is asked for (to move from).
    fine = (
        _report(grey, camera, design, start, noise, config, probe[2])
        if 0.0 in verdict.tied_offsets_m
        else probe
    )
    if isinstance(fine, str):
        return fine
    alternatives, sharp = _tied_alternatives(
        grey, camera, design, fine, verdict.tied_offsets_m, noise, config, name
    )
    return _Tied(verdict.message, alternatives, sharp)


def _tied_alternatives(
    grey: GreyImage, camera: Camera, design: TroughDesign,
    fine: tuple[Rigid3, Prediction, CornerMeasurements], offsets_m: tuple[float, ...],
    noise: float, config: DetectConfig, name: str,
) -> tuple[tuple[Observations, ...], Sharpness | None]:  # fmt: skip
    """Give the corners under each tied labelling (the design moved by ``offsets_m`` (K,)
    from ``fine``'s pose), an empty set where one does not measure, and the picture's
    sharpness under the first that measured (the same gaps and blur under any).

    The labelling already measured (no move) is taken as it is, as a verdict that keeps it
    would; the others are measured from the moved pose. A flight settles an image only if
    every labelling measured (recon.tied_ids), so once one fails the rest are not measured:
    on et150-hard's flight, five of seven ambiguous images failed at their first
    labelling, and measuring each of their up to eight labellings cost seconds.
    """
    empty = Observations.empty((name,))
    pose = fine[0]
    alternatives: list[Observations] = []
    sharp = None
    for offset_m in offsets_m:
        moved = fine if offset_m == 0.0 else _fine(
            grey, camera, design, moved_along_y(pose, offset_m), noise, config
        )  # fmt: skip
        result = None if isinstance(moved, str) else _finish(
            grey, camera, design, moved, noise, config, name
        )  # fmt: skip
        if result is None or result.skipped:
            break
        alternatives.append(result.observations)
        if sharp is None:
            sharp = result.sharpness
    return tuple(alternatives) + (empty,) * (len(offsets_m) - len(alternatives)), sharp


def _from_clicks(
    grey: GreyImage, camera: Camera, design: TroughDesign, clicked: Observations, noise: float,
    config: DetectConfig,
) -> tuple[Rigid3, Prediction, CornerMeasurements] | str:  # fmt: skip
    """Give the measuring passes' result from clicked corners (their ids are not tested)."""
    seed = pose_from_clicks(camera, design, clicked)
    if seed.pose is None:
        return f"clicked corners give no pose: {seed.message}"
    return _fine(grey, camera, design, seed.pose, noise, config)


def _with_clicks(
    obs: Observations, clicked: Observations | None
) -> tuple[Observations, np.ndarray]:
    """Give ``obs`` with the clicked corners in place of those measured for the same ids
    (those kept first, in order, then the clicks), and which of ``obs`` are kept (N,)."""
    if clicked is None or not len(clicked):
        return obs, np.ones(len(obs), bool)

    def key(o: Observations) -> np.ndarray:
        return (o.row * 100_000 + o.col) * 4 + o.corner

    keep = ~np.isin(key(obs), key(clicked))
    n = len(clicked)
    clicks = Observations(
        obs.image_names, np.zeros(n, np.int64), clicked.row, clicked.col, clicked.corner,
        clicked.uv_px, np.ones(n), np.full(n, CLICK_METHOD),
    )  # fmt: skip
    return Observations.concatenate([obs.subset(keep), clicks]), keep


def _detect(
    image: str | Path | np.ndarray | GreyImage,
    name: str,
    camera: Camera,
    design: TroughDesign,
    prior: Rigid3 | None,
    config: DetectConfig,
    clicked: Observations | None,
) -> ImageDetection:
    if isinstance(image, GreyImage):
        grey = image
    elif isinstance(image, np.ndarray):
        grey = grey_from_array(image)
    else:
        grey = read_grey(image)
    empty = Observations.empty((name,))
    if grey.full.shape[::-1] != (camera.width, camera.height):
        return ImageDetection(
            empty, None,
            f"image is {grey.full.shape[1]} x {grey.full.shape[0]} px, camera "
            f"{camera.width} x {camera.height}",
        )  # fmt: skip
    noise = noise_sigma(grey.full)
    method, note, by_convention = "predicted", "", False
    if clicked is not None and len(clicked):
        fine = _from_clicks(grey, camera, design, clicked, noise, config)
    elif prior is None:
        # The study's second way: the Hough lattice of the gaps, labelled against the
        # design, gives the pose the prediction takes over from.
        found = pose_without_prior(grey, camera, design, config.no_prior)
        if found.pose is None:
            return ImageDetection(empty, None, f"no pose prior, and {found.message}")
        method, note = "hough", f"no pose prior: {found.message}"
        by_convention = found.labelled_within_image or found.half_turn_by_convention
        fine = _fine(grey, camera, design, found.pose, noise, config)
    else:
        fine = _from_prior(grey, camera, design, prior, noise, config, name)
    if isinstance(fine, _Tied):
        result = ImageDetection(
            empty, None, fine.message, alternatives=fine.alternatives, sharpness=fine.sharpness
        )
    elif not isinstance(fine, str):
        result = _finish(grey, camera, design, fine, noise, config, name, method)
        result = replace(result, note=note, ids_by_convention=by_convention)
        # Clicked ids are taken as given: the check is of the drone prior's path.
        drone_prior = prior is not None and (clicked is None or not len(clicked))
        if config.cross_check and drone_prior and result.cam_from_world is not None:
            result = _checked(grey, camera, design, result, fine[1].points_world, config)
    else:
        result = ImageDetection(empty, None, fine)
    if clicked is None or not len(clicked):
        return result
    if result.skipped:
        # What a person clicked stands even where nothing else was measured.
        log.warning("%s: only the clicked corners: %s", name, result.skipped)
        result = replace(result, skipped="")
    obs, measured = _with_clicks(result.observations, clicked)
    clicks = np.full(len(obs) - int(measured.sum()), np.nan)
    ratio = np.concatenate([result.gap_to_blur[measured], clicks])
    return replace(result, observations=obs, gap_to_blur=ratio)


def _checked(
    grey: GreyImage, camera: Camera, design: TroughDesign, result: ImageDetection,
    points_world: np.ndarray, config: DetectConfig,
) -> ImageDetection:  # fmt: skip
    """Give ``result`` checked by the Hough lattice: dropped where the two ways give the
    grid different ids, the lattice's word in its note otherwise."""
    check = cross_check(
        grey, camera, design, result.cam_from_world, points_world, config.no_prior,
        config.cross_check_px,
    )  # fmt: skip
    if check.ids_differ:
        return ImageDetection(
            Observations.empty(result.observations.image_names), None, check.message,
            result.pnp_rms_px,
        )  # fmt: skip
    note = "; ".join(n for n in (result.note, check.message) if n)
    return replace(result, note=note)


def _finish(
    grey: GreyImage, camera: Camera, design: TroughDesign,
    fine: tuple[Rigid3, Prediction, CornerMeasurements], noise: float, config: DetectConfig,
    name: str, method: str = "predicted",
) -> ImageDetection:  # fmt: skip
    """Give the corners the final pose confirms, with their confidence; ``method`` names
    how the points of interest were found (the observations' method column)."""
    empty = Observations.empty((name,))
    pose, pred, meas = fine
    if len(pred) == 0:
        return ImageDetection(empty, pose, "no facet corner in view")
    reproj = camera.project_world(pred.points_world, pose)
    agreement = np.linalg.norm(meas.uv_px - reproj, axis=1)
    # Corners far from the pose (occluded, misread) are left out of its RMS; how many are
    # left says whether the grid is confirmed.
    close = meas.found & (agreement <= config.max_agreement_px)
    rms = float(np.sqrt(np.mean(agreement[close] ** 2))) if close.any() else float("inf")
    share = close.mean()
    if (
        close.sum() < config.min_corners
        or share < config.min_found_share
        or rms > config.max_pnp_rms_px
    ):
        return ImageDetection(
            empty, None,
            f"grid not confirmed: {close.sum()} corners ({share:.0%} of those predicted) agree"
            f" with the pose, PnP RMS {rms:.2f} px",
            rms,
        )  # fmt: skip
    if config.second_look_px > 0:
        # After the grid is confirmed, not before: a window about the pose's reprojection
        # agrees with the pose by construction, and must not vote for the ids.
        meas, agreement = _second_look(
            grey, camera, design, pose, pred, meas, reproj, agreement, noise, config
        )
    # Agreement with the pose, less the shift of the corner's own facet: a canted facet
    # is the finding, not a misread (detect.confidence.facet_agreement_px).
    usable = meas.found & (agreement <= config.facet_usable_px)
    local = facet_agreement_px(pred.ids[:, :2], meas.uv_px - reproj, usable)
    # Either is evidence of a well-read corner: the pose's (its facet as designed) or its
    # own facet's (canted or moved); a misread corner disagrees with both.
    agreement = np.minimum(agreement, local)
    ratio = np.where(meas.found, gap_to_blur(pred.query.gap_px, meas.blur_px), np.nan)
    evidence = (agreement, meas.residual_px, meas.contrast_sigma, meas.sigma_px, ratio, meas.found)
    conf = corner_confidence(*evidence, config.confidence)
    sigma = corner_sigma_px(*evidence, config.precision)
    # A corner far from where the pose puts it is hidden or misread: never move it there.
    keep = (conf >= config.min_confidence) & (agreement <= config.max_agreement_px)
    keep &= sigma <= config.max_standard_error_px
    n = int(keep.sum())
    obs = Observations(
        (name,), np.zeros(n, np.int64), pred.ids[keep, 0], pred.ids[keep, 1], pred.ids[keep, 2],
        meas.uv_px[keep], conf[keep], np.full(n, method), sigma[keep],
    )  # fmt: skip
    log.debug("%s: %d corners, PnP RMS %.2f px", name, n, rms)
    gaps, blur = pred.query.gap_px[keep], meas.blur_px[keep]
    return ImageDetection(
        obs, pose, "", rms, sharpness=sharpness(gaps, blur), gap_to_blur=ratio[keep]
    )
