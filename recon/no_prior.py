"""A camera pose with no prior: the Hough lattice of the gaps labelled against the design.

The reference study's second method (NREL 2023): the facet-gap lines and their crossings
(detect.hough_grid) are labelled with the design's gap lines, and PnP on the labelled
crossings gives the pose from which the prediction pipeline (recon.predict) takes over.

Labellings come two ways, on every reading of the picture. Every ordered labelling of
the lines the design allows (which image family runs along the trough, each family's
direction and offset, a few weak lines left out as shadow edges or the receiver; an even
sample when there are very many) gives a pose by SQPnP from its own crossings, and the
best are fitted again to every crossing they explain (recon.lattice_fit.candidates).
And every four crossings of two lines per family, labelled with nearby design lines,
give a pose that the crossings near its reprojection confirm (quad_starts): clutter that
crosses many gaps spoils every ordered labelling, not a quad clear of it.

Crossings alone cannot judge: a pose has six unknowns, and a labelling a row or a column
off fits its few crossings as well. The judge (recon.lattice_evidence.judge) is the whole
design drawn from each pose, every facet edge against the picture's edges
(recon.lattice_evidence.EdgeEvidence): the best distinct pictures are refined by the chamfer
fit, and the pose whose outlines lie on the most edges, less those it draws where there
are none, wins. It must lead every other picture by ``tie_share``, else the view is
refused as ambiguous (a wrong id is worse than no corner); it must put enough of its
edges on the picture's, and explain some crossings.

Two ambiguities are in the grid itself. A half turn of the collector about its centre
gives the same picture of a symmetric design, and a labelling shifted by whole columns
fits a partial view of a long collector as well as the true one. The judge scores these
relabellings of the winner; those that tie it are settled by convention: the camera on
the +x side of the trough first, then the lowest columns. ``labelled_within_image``,
``half_turn_by_convention`` and the message say when that happened; when the
collector's ends or a module gap are in view, the shifted labellings lose edges there
and the columns are determined.

The labellings live in recon.lattice_labels, their poses and scores in
recon.lattice_fit, their judge in recon.lattice_evidence; this module gathers them and
states the conventions. The caller still
confirms the pose from the corners it predicts (recon.detect_image's acceptance).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from typing import ClassVar

import cv2
import numpy as np

from detect.hough_grid import HoughGrid, HoughGridConfig, find_grids
from detect.preprocess import GreyImage
from detect.settings import FromTable
from recon.camera import Camera
from recon.design import TroughDesign
from recon.lattice_evidence import EdgeEvidence, EdgeScore, judge
from recon.lattice_fit import LatticeScorer, candidates, quad_starts
from recon.lattice_labels import design_lattice, lowest_column_in_view
from recon.transforms import Rigid3

__all__ = ["NoPriorConfig", "NoPriorPose", "pose_without_prior"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class NoPriorConfig(FromTable):
    """Settings of the pose search with no prior (pixels of the reduced image)."""

    TABLE: ClassVar[str] = "no-prior config"

    grid: HoughGridConfig = field(default_factory=HoughGridConfig)
    # Design gaps narrower than this are one line in the picture, at their centre (a
    # module gap of 0.31 m is a score of reduced pixels from 15 m; the Hough search closes
    # gaps up to its close_px).
    merge_gap_m: float = 0.5
    match_px: float = 3.0  # a crossing this near a design crossing's reprojection is it
    missing_weight: float = 0.5  # score lost per predicted crossing not found
    border_px: float = 8.0  # predicted crossings nearer the picture's border are not missed
    min_points: int = 8  # labelled crossings for a pose (6 fit a wrong labelling as well) ...
    # ... or this share of the design's crossings, if fewer (a 3 x 4 lattice in view
    # seldom gives 8: small-fast view 0 gives 6 of its 12, right)
    min_points_share: float = 0.5
    min_lines_each: int = 3  # ... on at least this many lines of each family
    max_rms_px: float = 1.0  # worse fits are not trusted
    min_facing_share: float = 0.8  # of the crossings seen from the mirror side
    refits: int = 3  # reassociate-and-refit rounds per labelling
    max_dropped: int = 2  # image lines per family a labelling may leave out (beyond surplus)
    refine_best: int = 40  # labellings, best fitting their own crossings, scored in full
    max_labellings: int = 2000  # per reading, an even sample of them if more (up to 59,000)
    # The readings (detect.hough_grid.READINGS) whose ordered labellings are tried; Canny's
    # edges give many clutter lines, and only its four-crossing labellings are (they found
    # no pose the ordered ones did not, at a third of the cost).
    ordered_readings: tuple[str, ...] = ("bright", "dark", "gaps")
    # Four-crossing labellings (lattice_fit.quad_starts): lines and design lines at most
    # this many apart, ...
    quad_span: int = 2
    quad_match_px: float = 6.0  # ... ranked by the crossings this near their reprojection,
    quad_starts: int = 60  # ... this many best handed to the judge
    # The judge: the design's facet edges drawn from each pose against the picture's
    # edges (lattice_evidence.EdgeEvidence), in reduced pixels.
    points_per_edge: int = 8  # model points per facet edge
    evidence_cap_px: float = 12.0  # distance-map cap: the chamfer fit's reach
    on_edge_px: float = 1.5  # a model point this near an edge of its direction is on it
    off_edge_px: float = 4.0  # ... this far, drawn where the picture has none
    off_edge_weight: float = 0.5  # evidence lost per point off the edges
    axis_bin_deg: float = 20.0  # poses whose axes turn less share the edge maps
    # Distinct pictures (best first, unrefined) refined by the chamfer fit: a right start
    # can rank low before it (small-fast view 1: 12th; refined, first by far).
    refine_pictures: int = 12
    same_picture_px: float = 3.0  # poses whose corners lie this near draw one picture
    # A pose that is no relabelling of the best, within this share of its evidence,
    # explains the picture as well: the view is ambiguous and refused.
    tie_share: float = 0.04
    # A relabelling of the best (whole columns, the half turn) within this share of its
    # evidence is a convention of the image. Generous, as a convention stated where the
    # picture did fix the ids costs only the image's place in a flight, and a column
    # called fixed that is not gives wrong ids. True poses on the bench against their
    # own shifts by a column: whole modules in view (orbit, small-fast) lead by 12-40 %;
    # partial views tie within 2 % away from a module gap or end, and lead by 5-46 %
    # near one.
    relabel_tie_share: float = 0.10
    # Of the model points the best pose shows, on edges: true poses on the bench 0.57 to
    # 0.93 (et150-hard's motion blur the lowest, the rest 0.70 or more); wrong ones seen
    # at 0.49-0.55, and 0.72 when the judge had only wrong starts (orbit view 7 from two
    # readings of four): the lead over rivals, not this floor, is the main guard.
    min_on_edge_share: float = 0.62
    # Image crossings the judged pose explains (within match_px): the lattice's word on
    # it, and the four-crossing labellings' least consensus. Right poses on the bench
    # explain 4 (small-fast, 12 crossings in all) to 16; a wrong one that put 66 % of its
    # edges on the picture's edges (small-fast view 2), 2.
    min_explained: int = 4
    # The judged pose refitted to the crossings it explains is kept if it loses at most
    # this share of its edge evidence: the chamfer fit leans the model onto the nearest
    # edges a little beyond the truth (a small render: true pose 148, chamfer 160, refit
    # 150 points on edges; corners within 1.0 px refitted, 1.9 px not).
    refit_loss_share: float = 0.1


@dataclass(frozen=True)
class NoPriorPose:
    """The pose found with no prior, or why there is none.

    Attributes
    ----------
    pose : Rigid3 or None
        ``cam_from_world`` (trough frame) of the full-resolution camera.
    message : str
        What was found and how it was labelled, or why nothing was.
    labelled_within_image : bool
        The column labelling is a convention (of the labellings whole columns apart that
        fit as well, the one with the lowest columns), not determined by the picture.
    half_turn_by_convention : bool
        The half-turned labelling fits as well; the camera was put on the +x side.
    rms_px : float
        Reprojection RMS of the labelled crossings, full-resolution pixels.
    points_world : (N, 3) ndarray
        The labelled gap crossings, trough frame (m).
    uv_px : (N, 2) ndarray
        Their measured raw pixels, full resolution.
    grid : HoughGrid
        The lattice found (reduced pixels).
    edge_share : float
        Of the design's facet-edge points the pose puts in the picture, the share on the
        picture's edges (lattice_evidence.EdgeScore.share).
    tied_poses : tuple of Rigid3
        The relabellings (whole columns, the half turn) that explain the picture's edges
        as well as ``pose`` (reduced-picture fits): the labellings the flags speak of.
    """

    pose: Rigid3 | None
    message: str
    labelled_within_image: bool = False
    half_turn_by_convention: bool = False
    rms_px: float = float("nan")
    points_world: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    uv_px: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    grid: HoughGrid | None = None
    edge_share: float = float("nan")
    tied_poses: tuple[Rigid3, ...] = ()


def pose_without_prior(
    grey: GreyImage,
    camera: Camera,
    design: TroughDesign,
    config: NoPriorConfig = NoPriorConfig(),
) -> NoPriorPose:
    """Give the camera pose from the facet-gap lattice alone, labelled against the design.

    Parameters
    ----------
    grey : GreyImage
        The image (its reduced copy is searched).
    camera : Camera
        Intrinsics of the full-resolution image.
    design : TroughDesign
        The collector (all modules).
    config : NoPriorConfig

    Returns
    -------
    NoPriorPose
        ``pose`` None, with the reason in ``message``, when no grid or no labelling fits,
        or when two poses that are not relabellings of each other explain the picture's
        edges about as well (ambiguous: refused, never guessed).
    """
    camera_r = camera.scaled(grey.factor)
    grids = find_grids(grey.reduced, camera_r.matrix(), camera_r.dist_coeffs(), config.grid)
    if not any(g.found for g in grids):
        return NoPriorPose(None, grids[0].message, grid=grids[0])
    lattice = design_lattice(design, config.merge_gap_m)
    n_design = len(lattice.x_m) * len(lattice.y_m)
    least = min(config.min_points, int(np.ceil(config.min_points_share * n_design)))
    config = replace(config, min_points=least)
    found = [g for g in grids if g.found]
    starts = []
    for g in found:
        scorer = LatticeScorer(g, camera_r, design, lattice, config)
        if g.reading in config.ordered_readings:
            starts += [f.pose for f in candidates(g, scorer, lattice, config)]
        starts += quad_starts(g, scorer, lattice, config)
    grid = max(found, key=len)
    if not starts:
        return NoPriorPose(
            None,
            f"no labelling of the {len(grid)} gap crossings fits the design "
            f"({len(grid.lines[0])} x {len(grid.lines[1])} lines)",
            grid=grid,
        )
    evidence = EdgeEvidence(grey.reduced, camera_r, design, config)
    judged = judge(evidence, starts, config)
    if isinstance(judged, str):
        return NoPriorPose(None, judged, grid=grid)
    best, score, shifted, half_turn, tied = judged
    # The crossings the pose explains, of the reading that explains most: the pose's
    # evidence in the lattice's terms (and its full-resolution RMS).
    matched = [(g, LatticeScorer(g, camera_r, design, lattice, config).explained(best))
               for g in found]  # fmt: skip
    grid, (obs, ij) = max(matched, key=lambda m: len(m[1][0]))
    if len(obs) < config.min_explained:
        return NoPriorPose(
            None,
            f"the best labelling by the facet edges ({score.on_edge} of {score.shown} points "
            f"on the picture's edges) explains only {len(obs)} of the {len(grid)} gap "
            f"crossings (a right pose {config.min_explained} or more)",
            grid=grid,
        )
    points = lattice.points(ij[:, 0], ij[:, 1])
    uv_full = (grid.uv_px[obs] + 0.5) / grey.factor - 0.5
    if len(obs) >= config.min_points:
        # The crossings, measured where the gaps' centre lines cross, pin the pose closer
        # than the chamfer fit to the reduced picture's edges (whose gap edges blur into
        # one line); kept unless the edges disagree.
        refined = _refine_full(camera, points, uv_full, best)
        if evidence.score(refined).value >= (1.0 - config.refit_loss_share) * score.value:
            best = refined
    rms = _rms_full(camera, points, uv_full, best)
    low = lowest_column_in_view(best, design, camera_r)
    message = _message(len(obs), len(grid), score, shifted, half_turn, low)
    log.debug("no prior: %s", message)
    return NoPriorPose(
        best, message, shifted, half_turn, rms, points, uv_full, grid, score.share, tuple(tied)
    )


def _refine_full(
    camera: Camera, points_world: np.ndarray, uv_px: np.ndarray, pose: Rigid3
) -> Rigid3:
    """Give the pose refitted to points (N, 3) at raw full-resolution pixels (N, 2), with
    the lens (Levenberg-Marquardt from ``pose``)."""
    obj = np.ascontiguousarray(points_world, np.float64).reshape(-1, 1, 3)
    img = np.ascontiguousarray(uv_px, np.float64).reshape(-1, 1, 2)
    rvec, tvec = pose.rotvec().reshape(3, 1), pose.translation.reshape(3, 1).copy()
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, camera.matrix(), camera.dist_coeffs(), rvec, tvec)
    return Rigid3.from_rotvec(rvec.reshape(3), tvec.reshape(3))


def _rms_full(camera: Camera, points_world: np.ndarray, uv_px: np.ndarray, pose: Rigid3) -> float:
    """Give the reprojection RMS (full-resolution px) of points (N, 3) against (N, 2)."""
    if not len(points_world):
        return float("nan")
    err = camera.project_world(points_world, pose) - uv_px
    return float(np.sqrt(np.mean(np.sum(err**2, axis=1))))


def _message(n: int, found: int, score: EdgeScore, shifted: bool, half_turn: bool, low: int) -> str:
    """Give what a pose was found from and which of its ids are a convention."""
    parts = [
        f"pose from the facet edges ({score.on_edge} of {score.shown} points on the "
        f"picture's edges), {n} of {found} gap crossings"
    ]
    if shifted:
        parts.append(
            f"columns labelled within the image (the lowest in view called column {low}): "
            "whole-column shifts fit as well, the ids along the trough are a convention"
        )
    else:
        parts.append("columns determined (both ends of the collector, or its pattern, in view)")
    if half_turn:
        parts.append("half turn by convention (camera on the +x side)")
    return "; ".join(parts)
