"""A camera pose with no prior: the Hough lattice of the gaps labelled against the design.

The reference study's second method (NREL 2023): the facet-gap lines and their crossings
(detect.hough_grid) are labelled with the design's gap lines, and PnP on the labelled
crossings gives the pose from which the prediction pipeline (recon.predict) takes over.

Every labelling the design allows is tried, on every reading of the picture: which image
family runs along the trough (constant x: the row boundaries) and which across it
(constant y: the column boundaries), each family's direction, its offset within the
design's lines, and which image lines are not gaps (shadow edges, the receiver). Each
gives a pose (SQPnP) from its own crossings; the best of those reproject every design
crossing, take the image crossings they explain, and are fitted again to them. The
labelling that explains the most crossings and predicts the fewest gap crossings that
are not there wins; a pose needs crossings on three lines of each family, and eight of
them (or half the design's, if fewer). The winner's gap lines must then lie on lines of
the picture, of any of its readings (the thin gaps' reading has no outline).

The labellings live in recon.lattice_labels, their poses and scores in
recon.lattice_fit; this module picks the winner and states its conventions.

Two ambiguities are in the grid itself. A half turn of the collector about its centre
gives the same picture of a symmetric design, and a labelling shifted by whole columns
fits a partial view of a long collector as well as the true one. Both are scored
explicitly from the winner; with no prior, ties are settled by convention: the camera on
the +x side of the trough first, then the lowest columns. ``labelled_within_image`` and
the message say when that happened; when the collector's ends are in view, the shifted
labellings lose the crossings there and the columns are determined.

The pose is a start, not a verdict: on cluttered pictures (shadows, the receiver beside
the vertex gap) a wrong labelling can fit, and the caller confirms the pose from the
corners it predicts (recon.detect_image's acceptance and column check).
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
from recon.lattice_fit import LatticeFit, LatticeScorer, candidates, edge_share
from recon.lattice_labels import DesignLattice, design_lattice
from recon.transforms import Rigid3

__all__ = ["NoPriorConfig", "NoPriorPose", "edge_share", "pose_without_prior"]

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
    tie_margin: float = 1.0  # labellings scoring within this of the best are as good
    refits: int = 3  # reassociate-and-refit rounds per labelling
    max_dropped: int = 2  # image lines per family a labelling may leave out (beyond surplus)
    refine_best: int = 60  # labellings, best fitting their own crossings, scored in full
    # Of the gap lines the pose shows, on lines of the picture. Only a first sieve: on the
    # bench, right poses score 0.50-0.90 (gaps hidden by the receiver, faint gaps), a wrong
    # one 0.65; detect_image's confirmation from the corners is what drops wrong poses.
    min_edge_share: float = 0.5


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
        Of the design's gap lines the pose puts in the picture, the share on its lines
        (see :func:`edge_share`).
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


def _relabelled(fit: LatticeFit, lattice: DesignLattice, design: TroughDesign) -> list[Rigid3]:
    """Give the starts of the labellings a picture cannot tell from ``fit``'s: its pose
    with the collector moved by whole columns, half turned about its centre, or both.

    A crossing relabelled k columns on lies ``y_m[iy + k] - y_m[iy]`` further along y,
    so the camera that sees it where it was is moved back as much.
    """
    y_mid = 0.5 * (design.y_edges_m[0, 0] + design.y_edges_m[-1, 1])
    half = Rigid3(np.diag([-1.0, -1.0, 1.0]), np.array([0.0, 2.0 * y_mid, 0.0]))
    n_y = len(lattice.y_m)
    out = []
    for turn in (Rigid3.identity(), half):
        base = fit.pose * turn
        iy = fit.design_ij[:, 1] if turn is not half else n_y - 1 - fit.design_ij[:, 1]
        for k in range(-int(iy.min()), n_y - int(iy.max())):
            if k == 0 and turn is not half:
                continue
            step = float(np.mean(lattice.y_m[iy + k] - lattice.y_m[iy]))
            out.append(base * Rigid3(np.eye(3), np.array([0.0, -step, 0.0])))
    return out


def _tied(
    best: LatticeFit, scorer: LatticeScorer, lattice: DesignLattice, design: TroughDesign,
    config: NoPriorConfig,
) -> list[LatticeFit]:  # fmt: skip
    """Give the best labelling and those a column shift or the half turn away that fit as
    well (within ``tie_margin`` of its score).

    A shifted labelling that explains more than ``best`` replaces it (the labellings
    scored in full are a sample), and its neighbours are tried in turn.
    """
    for _ in range(len(lattice.y_m)):
        fits = [best]
        for start in _relabelled(best, lattice, design):
            fit = scorer.fit(start)
            if fit is not None and fit.rms_px <= config.max_rms_px:
                fits.append(fit)
        top = max(fits, key=lambda f: (f.score, -f.rms_px))
        if top.score <= best.score + config.tie_margin:
            return [f for f in fits if f.score >= best.score - config.tie_margin]
        best = top
    return [best]


def _best_first(labelled: tuple[HoughGrid, list[LatticeFit]]) -> tuple[float, float]:
    """Give the sort key of a reading by its best labelling (none: last)."""
    fits = labelled[1]
    return (-fits[0].score, fits[0].rms_px) if fits else (np.inf, np.inf)


def _convention(fit: LatticeFit) -> tuple[bool, int]:
    """Give the sort key of the conventional labelling: camera on the +x side, then the
    lowest columns."""
    return bool(fit.pose.centre()[0] < 0), int(fit.design_ij[:, 1].min())


def _refine_full(
    camera: Camera, points_world: np.ndarray, uv_px: np.ndarray, pose: Rigid3
) -> tuple[Rigid3, float]:
    """Give the pose refitted in full-resolution raw pixels (with distortion), and its RMS."""
    obj = np.ascontiguousarray(points_world, np.float64).reshape(-1, 1, 3)
    img = np.ascontiguousarray(uv_px, np.float64).reshape(-1, 1, 2)
    rvec, tvec = pose.rotvec().reshape(3, 1), pose.translation.reshape(3, 1).copy()
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, camera.matrix(), camera.dist_coeffs(), rvec, tvec)
    out = Rigid3.from_rotvec(rvec.reshape(3), tvec.reshape(3))
    rms = float(np.sqrt(np.mean(np.sum((camera.project_world(points_world, out) - uv_px) ** 2, 1))))
    return out, rms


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
        ``pose`` None, with the reason in ``message``, when no grid or no labelling fits.
    """
    camera_r = camera.scaled(grey.factor)
    grids = find_grids(grey.reduced, camera_r.matrix(), camera_r.dist_coeffs(), config.grid)
    if not any(g.found for g in grids):
        return NoPriorPose(None, grids[0].message, grid=grids[0])
    lattice = design_lattice(design, config.merge_gap_m)
    n_design = len(lattice.x_m) * len(lattice.y_m)
    least = min(config.min_points, int(np.ceil(config.min_points_share * n_design)))
    config = replace(config, min_points=least)
    # Each reading of the picture is labelled; the one whose best labelling explains the
    # most is kept.
    labelled = [(g, candidates(g, LatticeScorer(g, camera_r, design, lattice, config), lattice,
                                config)) for g in grids if g.found]  # fmt: skip
    grid, fits = min(labelled, key=_best_first)
    if not fits:
        grid = max((g for g, _ in labelled), key=len)
        return NoPriorPose(
            None,
            f"no labelling of the {len(grid)} gap crossings fits the design "
            f"({len(grid.lines[0])} x {len(grid.lines[1])} lines)",
            grid=grid,
        )
    scorer = LatticeScorer(grid, camera_r, design, lattice, config)
    tied = _tied(fits[0], scorer, lattice, design, config)
    best = min(tied, key=_convention)
    half_turn = any(_convention(f)[0] != _convention(best)[0] for f in tied)
    shifted = any(
        _convention(f)[0] == _convention(best)[0] and _convention(f)[1] != _convention(best)[1]
        for f in tied
    )
    points = lattice.points(best.design_ij[:, 0], best.design_ij[:, 1])
    uv_full = (grid.uv_px[best.obs] + 0.5) / grey.factor - 0.5
    pose, rms = _refine_full(camera, points, uv_full, best.pose)
    # Against every reading's lines: the collector's outer edges are lines of the
    # mirrors-against-ground readings, not of the thin gaps'.
    union = np.bitwise_or.reduce([g.lines_px for g, _ in labelled if g.lines_px is not None])
    share = edge_share(grid, camera_r, design, lattice, best.pose, union)
    if share < config.min_edge_share:
        return NoPriorPose(
            None,
            f"the best labelling ({len(best.obs)} of {len(grid)} gap crossings) puts only "
            f"{share:.0%} of the gap lines on lines of the picture",
            grid=grid,
            edge_share=share,
        )
    message = _message(len(best.obs), len(grid), rms, shifted, half_turn, best)
    log.debug("no prior: %s", message)
    return NoPriorPose(pose, message, shifted, half_turn, rms, points, uv_full, grid, share)


def _message(
    n: int, found: int, rms_px: float, shifted: bool, half_turn: bool, fit: LatticeFit
) -> str:
    """Give what a pose was found from and which of its ids are a convention."""
    parts = [f"pose from {n} of {found} gap crossings, RMS {rms_px:.2f} px"]
    low = int(fit.design_ij[:, 1].min())
    if shifted:
        parts.append(
            f"columns labelled within the image (the lowest in view called boundary {low}): "
            "whole-column shifts fit as well, the ids along the trough are a convention"
        )
    else:
        parts.append("columns determined (both ends of the collector, or its pattern, in view)")
    if half_turn:
        parts.append("half turn by convention (camera on the +x side)")
    return "; ".join(parts)
