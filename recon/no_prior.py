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
are not there wins; a pose needs crossings on three lines of each family.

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

import itertools
import logging
from dataclasses import dataclass, field
from typing import ClassVar

import cv2
import numpy as np

from detect.hough_grid import HoughGrid, HoughGridConfig, find_grids
from detect.preprocess import GreyImage
from detect.settings import FromTable
from recon.camera import Camera
from recon.design import TroughDesign
from recon.transforms import Rigid3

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
    min_points: int = 8  # labelled crossings for a pose (6 fit a wrong labelling as well)
    min_lines_each: int = 3  # ... on at least this many lines of each family
    max_rms_px: float = 1.0  # worse fits are not trusted
    min_facing_share: float = 0.8  # of the crossings seen from the mirror side
    tie_margin: float = 1.0  # labellings scoring within this of the best are as good
    refits: int = 3  # reassociate-and-refit rounds per labelling
    max_dropped: int = 2  # image lines per family a labelling may leave out (beyond surplus)
    refine_best: int = 60  # labellings, best fitting their own crossings, scored in full
    min_edge_share: float = 0.6  # of the gap lines the pose shows, on lines of the picture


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


@dataclass(frozen=True)
class DesignLattice:
    """The design's gap lines and their crossings.

    Attributes
    ----------
    x_m, z_m : (Bx,) ndarray
        Lines along the trough (row boundaries): mean x and surface z of the facet edges
        that meet there (both sides of a gap, one at the outer edges).
    y_m : (By,) ndarray
        Lines across it (column boundaries).
    gap_x, gap_y : (Bx,), (By,) bool ndarrays
        The lines that are gaps (facets on both sides), not the collector's edges.
    """

    x_m: np.ndarray
    z_m: np.ndarray
    y_m: np.ndarray
    gap_x: np.ndarray
    gap_y: np.ndarray

    def points(self, ix: np.ndarray, iy: np.ndarray) -> np.ndarray:
        """Give the crossings (N, 3) of lines ``ix`` (N,) and ``iy`` (N,): the midpoint of
        the facet corners about each."""
        return np.stack([self.x_m[ix], self.y_m[iy], self.z_m[ix]], axis=1)

    def line_points(self, design: TroughDesign, per_line: int = 48) -> np.ndarray:
        """Give points along every gap line over the collector, shape (M, 3): the lines
        along the trough straight, those across it on the parabola."""
        y = np.linspace(design.y_edges_m[0, 0], design.y_edges_m[-1, 1], per_line)
        x = np.linspace(design.x_edges_m[0, 0], design.x_edges_m[-1, 1], per_line)
        along = [np.stack([np.full_like(y, xm), y, np.full_like(y, zm)], 1)
                 for xm, zm in zip(self.x_m, self.z_m, strict=True)]  # fmt: skip
        across = [np.stack([x, np.full_like(x, ym), design.surface_z(x)], 1) for ym in self.y_m]
        return np.concatenate(along + across)

    def all_points(self) -> tuple[np.ndarray, np.ndarray]:
        """Give every crossing (Bx By, 3) and its line indices (Bx By, 2)."""
        ij = np.array(list(itertools.product(range(len(self.x_m)), range(len(self.y_m)))))
        return self.points(ij[:, 0], ij[:, 1]), ij


def _boundaries(edges_m: np.ndarray, merge_gap_m: float) -> list[np.ndarray]:
    """Give the facet edge coordinates that meet at each gap line, along one axis."""
    out = [[edges_m[0, 0]]]
    for end, start in zip(edges_m[:-1, 1], edges_m[1:, 0], strict=True):
        # A narrow gap is one line at its centre; a wide one (between modules) two.
        out += [[end, start]] if start - end < merge_gap_m else [[end], [start]]
    out.append([edges_m[-1, 1]])
    return [np.array(b) for b in out]


def design_lattice(design: TroughDesign, merge_gap_m: float) -> DesignLattice:
    """Give the design's gap lines (narrow gaps one line at their centre)."""
    xs = _boundaries(design.x_edges_m, merge_gap_m)
    ys = _boundaries(design.y_edges_m, merge_gap_m)
    return DesignLattice(
        np.array([b.mean() for b in xs]),
        np.array([design.surface_z(b).mean() for b in xs]),
        np.array([b.mean() for b in ys]),
        np.array([len(b) == 2 for b in xs]),
        np.array([len(b) == 2 for b in ys]),
    )


@dataclass(frozen=True)
class _Fit:
    """One labelling's pose and the crossings it explains."""

    score: float
    rms_px: float
    pose: Rigid3  # cam_from_world (the same for the reduced and the full camera)
    obs: np.ndarray  # (N,) indices of the image crossings explained
    design_ij: np.ndarray  # (N, 2) their design line indices


def _family_labels(
    n_lines: int, n_design: int, crossings: np.ndarray, max_dropped: int
) -> list[np.ndarray]:
    """Give the labellings of one family's image lines by design lines, each (n_lines,)
    with -1 for a line left unlabelled (a shadow edge, the receiver).

    The lines keep their order (either way round) and may skip lines of the design only
    at the ends (a partial view). Up to ``max_dropped`` image lines may be left out (and
    as many more as the picture has lines beyond the design's), chosen among the two
    more than that with the fewest crossings; ``crossings`` (n_lines,) counts them.
    """
    out = []
    weakest = np.argsort(crossings, kind="stable")
    for dropped in range(max(0, n_lines - n_design), max_dropped + max(0, n_lines - n_design) + 1):
        for drop in itertools.combinations(weakest[: dropped + 2], dropped):
            kept = np.setdiff1d(np.arange(n_lines), drop)
            if len(kept) < 2:
                continue
            for offset in range(n_design - len(kept) + 1):
                for reverse in (False, True):
                    index = np.arange(len(kept))[::-1] if reverse else np.arange(len(kept))
                    labels = np.full(n_lines, -1)
                    labels[kept] = offset + index
                    out.append(labels)
    return out


def _solve(points_world: np.ndarray, xy_norm: np.ndarray, start: Rigid3 | None) -> Rigid3 | None:
    """Give ``cam_from_world`` of normalised image points (N, 2) of points (N, 3)."""
    obj = np.ascontiguousarray(points_world, np.float64).reshape(-1, 1, 3)
    img = np.ascontiguousarray(xy_norm, np.float64).reshape(-1, 1, 2)
    eye = np.eye(3)
    if start is None:
        ok, rvec, tvec = cv2.solvePnP(obj, img, eye, None, flags=cv2.SOLVEPNP_SQPNP)
    else:
        rvec, _ = cv2.Rodrigues(start.rotation)
        tvec = start.translation.reshape(3, 1).copy()
        ok, rvec, tvec = cv2.solvePnP(
            obj, img, eye, None, rvec, tvec, True, flags=cv2.SOLVEPNP_ITERATIVE
        )
    # OpenCV's Rodrigues, not scipy's: this runs for every labelling tried.
    return Rigid3(cv2.Rodrigues(rvec)[0], tvec.reshape(3)) if ok else None


class _Scorer:
    """Scores a pose by the image crossings it explains and the ones it predicts wrongly."""

    def __init__(
        self, grid: HoughGrid, camera_r: Camera, design: TroughDesign, lattice: DesignLattice,
        config: NoPriorConfig,
    ) -> None:  # fmt: skip
        self.camera_r = camera_r
        self.design = design
        self.config = config
        self.obs_px = grid.uv_undistorted_px
        self.points_world, self.design_ij = lattice.all_points()
        self.gap_crossing = (
            lattice.gap_x[self.design_ij[:, 0]] & lattice.gap_y[self.design_ij[:, 1]]
        )
        self.fov = camera_r.max_normalised_radius()

    def _project(self, pose: Rigid3) -> tuple[np.ndarray, np.ndarray]:
        """Give the design crossings in undistorted reduced px (n, 2) and which show."""
        cam = pose.apply(self.points_world)
        front = cam[:, 2] > 1e-6
        xy = cam[:, :2] / np.where(front, cam[:, 2], 1.0)[:, None]
        c = self.camera_r
        uv = np.stack([c.fx * xy[:, 0] + c.cx, c.fy * xy[:, 1] + c.cy], axis=1)
        shows = front & (np.linalg.norm(xy, axis=1) <= self.fov)
        normal = self.design.surface_normal(self.points_world[:, 0])
        facing = np.einsum("ij,ij->i", normal, pose.centre() - self.points_world) > 0
        return uv, shows & facing

    def fit(self, pose: Rigid3) -> _Fit | None:
        """Give the pose refitted to the crossings it explains, and its score."""
        cfg = self.config
        for _ in range(cfg.refits):
            uv, shows = self._project(pose)
            obs, des = self._match(uv, shows)
            if len(obs) < cfg.min_points:
                return None
            xy = self.normalised(self.obs_px[obs])
            new = _solve(self.points_world[des], xy, pose)
            if new is None:
                return None
            pose = new
        uv, shows = self._project(pose)
        obs, des = self._match(uv, shows)
        if len(obs) < cfg.min_points or not self._sane(pose, des):
            return None
        rms = float(np.sqrt(np.mean(np.sum((uv[des] - self.obs_px[obs]) ** 2, axis=1))))
        missing = self._missing(uv, shows, des)
        score = len(obs) - cfg.missing_weight * missing
        return _Fit(score, rms, pose, obs, self.design_ij[des])

    def normalised(self, uv_px: np.ndarray) -> np.ndarray:
        """Give normalised coordinates (N, 2) of undistorted reduced pixels (N, 2)."""
        c = self.camera_r
        return np.stack([(uv_px[:, 0] - c.cx) / c.fx, (uv_px[:, 1] - c.cy) / c.fy], axis=1)

    def _match(self, uv: np.ndarray, shows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Give mutually nearest (image crossing, design crossing) pairs within match_px."""
        cand = np.flatnonzero(shows)
        if len(cand) == 0 or len(self.obs_px) == 0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        d = np.linalg.norm(self.obs_px[:, None, :] - uv[cand][None, :, :], axis=2)
        near_des = np.argmin(d, axis=1)
        near_obs = np.argmin(d, axis=0)
        obs = np.arange(len(self.obs_px))
        mutual = (near_obs[near_des] == obs) & (d[obs, near_des] <= self.config.match_px)
        return obs[mutual], cand[near_des[mutual]]

    def _missing(self, uv: np.ndarray, shows: np.ndarray, matched: np.ndarray) -> int:
        """Give how many gap crossings the pose puts well inside the picture unfound.

        Crossings on the collector's edges are not counted: a reading of thin gaps alone
        never finds them, and counting them would favour the labelling that puts the
        edges out of the picture.
        """
        inside = shows & self.camera_r.without_distortion().in_image(uv, self.config.border_px)
        inside &= self.gap_crossing
        inside[matched] = False
        return int(inside.sum())

    def _sane(self, pose: Rigid3, des: np.ndarray) -> bool:
        """Tell whether the matched crossings lie on enough lines of each family to fix a
        pose (on two lines, the distance along the view is free), seen from the mirror
        side."""
        lines = [len(np.unique(self.design_ij[des, k])) for k in (0, 1)]
        if min(lines) < self.config.min_lines_each:
            return False
        pts = self.points_world[des]
        normal = self.design.surface_normal(pts[:, 0])
        facing = np.einsum("ij,ij->i", normal, pose.centre() - pts) > 0
        return facing.mean() >= self.config.min_facing_share


def _hypotheses(
    grid: HoughGrid, lattice: DesignLattice, max_dropped: int, min_points: int
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Give every labelling of the image crossings the design allows that labels at least
    ``min_points`` of them: per labelling the image crossings labelled (N,) and their
    design line indices (N, 2)."""
    n_design = (len(lattice.x_m), len(lattice.y_m))
    labels = {}
    for family, k in itertools.product((0, 1), (0, 1)):
        crossings = np.bincount(grid.lattice_ij[:, family], minlength=len(grid.lines[family]))
        found = _family_labels(len(grid.lines[family]), n_design[k], crossings, max_dropped)
        # (labellings, crossings): each crossing's design line under each labelling.
        labels[family, k] = np.array(found).reshape(-1, len(grid.lines[family]))[
            :, grid.lattice_ij[:, family]
        ]
    out = []
    for along in (0, 1):  # the image family of the lines along the trough (constant x)
        ix_all, iy_all = labels[along, 0], labels[1 - along, 1]
        # How many crossings each pair of labellings labels, all pairs at once.
        count = (ix_all >= 0).astype(np.float32) @ (iy_all >= 0).astype(np.float32).T
        for a, b in zip(*np.nonzero(count >= min_points), strict=True):
            keep = np.flatnonzero((ix_all[a] >= 0) & (iy_all[b] >= 0))
            out.append((keep, np.stack([ix_all[a, keep], iy_all[b, keep]], axis=1)))
    return out


def _residuals(points_world: np.ndarray, xy_norm: np.ndarray, pose: Rigid3) -> np.ndarray:
    """Give the reprojection distances (N,) (normalised units) of points (N, 3) against
    their image points (N, 2); inf behind the camera."""
    cam = pose.apply(points_world)
    front = cam[:, 2] > 1e-6
    xy = cam[:, :2] / np.where(front, cam[:, 2], 1.0)[:, None]
    return np.where(front, np.linalg.norm(xy - xy_norm, axis=1), np.inf)


def _rough(
    points_world: np.ndarray, xy_norm: np.ndarray, min_points: int
) -> tuple[float, Rigid3] | None:
    """Give a labelling's pose from its own crossings (N, 3) and (N, 2), and how well it
    fits them (median distance, normalised units).

    A labelling that is right about most crossings is often wrong about a few (a line
    across the trough bends away from its Hough line at the rim): those beyond three
    times the median are dropped and the pose solved again.
    """
    pose = _solve(points_world, xy_norm, None)
    if pose is None:
        return None
    res = _residuals(points_world, xy_norm, pose)
    keep = res <= 3.0 * np.median(res)
    if min_points <= keep.sum() < len(res):
        pose = _solve(points_world[keep], xy_norm[keep], pose) or pose
        res = _residuals(points_world, xy_norm, pose)
    return float(np.median(res)), pose


def _candidates(
    grid: HoughGrid, scorer: _Scorer, lattice: DesignLattice, config: NoPriorConfig
) -> list[_Fit]:
    """Give the fit of every labelling with enough crossings, best first, one per pose.

    Every labelling gets a pose from its own crossings; only the ones that fit those
    best (``refine_best``, by median reprojection) are scored against every crossing.
    """
    xy = scorer.normalised(grid.uv_undistorted_px)
    rough = []
    seen = set()
    for obs, ij in _hypotheses(grid, lattice, config.max_dropped, config.min_points):
        # Labellings that differ only in lines with no crossing label the same crossings.
        key = (obs.tobytes(), ij.tobytes())
        if key in seen:
            continue
        seen.add(key)
        if len(obs) >= config.min_points:
            found = _rough(lattice.points(ij[:, 0], ij[:, 1]), xy[obs], config.min_points)
            if found is not None:
                rough.append(found)
    rough.sort(key=lambda r: r[0])
    fits: dict[tuple, _Fit] = {}
    for _, pose in rough[: config.refine_best]:
        fit = scorer.fit(pose)
        if fit is None or fit.rms_px > config.max_rms_px:
            continue
        key = (tuple(fit.obs), tuple(map(tuple, fit.design_ij)))
        if key not in fits or fit.rms_px < fits[key].rms_px:
            fits[key] = fit
    return sorted(fits.values(), key=lambda f: (-f.score, f.rms_px))


def _relabelled(fit: _Fit, lattice: DesignLattice, design: TroughDesign) -> list[Rigid3]:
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
    best: _Fit, scorer: _Scorer, lattice: DesignLattice, design: TroughDesign,
    config: NoPriorConfig,
) -> list[_Fit]:  # fmt: skip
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


def _best_first(labelled: tuple[HoughGrid, list[_Fit]]) -> tuple[float, float]:
    """Give the sort key of a reading by its best labelling (none: last)."""
    fits = labelled[1]
    return (-fits[0].score, fits[0].rms_px) if fits else (np.inf, np.inf)


def _convention(fit: _Fit) -> tuple[bool, int]:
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
    # Each reading of the picture is labelled; the one whose best labelling explains the
    # most is kept.
    labelled = [(g, _candidates(g, _Scorer(g, camera_r, design, lattice, config), lattice,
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
    scorer = _Scorer(grid, camera_r, design, lattice, config)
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
    share = edge_share(grid, camera_r, design, lattice, best.pose)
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


def edge_share(
    grid: HoughGrid, camera_r: Camera, design: TroughDesign, lattice: DesignLattice,
    pose: Rigid3,
) -> float:  # fmt: skip
    """Give the share of the design's gap lines in the picture that ``pose`` puts within
    2 px of the grid's lines picture (reduced camera ``camera_r``; 0 when none is in it).

    A wrong labelling can fit the crossings it chose (a pose has six unknowns), but its
    gap lines then run where the picture has none.
    """
    if grid.lines_px is None:
        return 0.0
    pinhole = camera_r.without_distortion()
    points_cam = pose.apply(lattice.line_points(design))
    uv = pinhole.project(points_cam[pinhole.in_field_of_view(points_cam)])
    uv = uv[pinhole.in_image(uv, 1.0)]
    if len(uv) == 0:
        return 0.0
    dist = cv2.distanceTransform(255 - grid.lines_px, cv2.DIST_L2, 3)
    u, v = np.round(uv).astype(int).T
    return float(np.mean(dist[v, u] <= 2.0))


def _message(n: int, found: int, rms_px: float, shifted: bool, half_turn: bool, fit: _Fit) -> str:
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
