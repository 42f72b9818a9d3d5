"""Poses of labelled lattices and their scores: the crossings a pose explains and misses.

Each labelling of an image lattice gives a pose (SQPnP) from its own crossings; the best
of those reproject every design crossing, take the image crossings they explain, are
fitted again to them, and are scored by how many they explain less the gap crossings
they predict that are not there. A few crossings fix a pose that a wrong labelling fits
as well, so the judge is recon.lattice_evidence: every facet edge of the design drawn
from the pose against the picture's edges.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import cv2
import numpy as np

from detect.hough_grid import HoughGrid
from recon.camera import Camera
from recon.design import TroughDesign
from recon.lattice_labels import DesignLattice, hypotheses, quad_hypotheses
from recon.transforms import Rigid3

if TYPE_CHECKING:
    from recon.no_prior import NoPriorConfig


@dataclass(frozen=True)
class LatticeFit:
    """One labelling's pose and the crossings it explains."""

    score: float
    rms_px: float
    pose: Rigid3  # cam_from_world (the same for the reduced and the full camera)
    obs: np.ndarray  # (N,) indices of the image crossings explained
    design_ij: np.ndarray  # (N, 2) their design line indices


def planar_poses(points_world: np.ndarray, xy_norm: np.ndarray) -> list[Rigid3]:
    """Give both of IPPE's ``cam_from_world`` for points (N, 3) in one plane and their
    normalised image points (N, 2).

    Two lines along the trough and two across it cross in a rectangle. A plane seen
    obliquely has two poses that fit four points about as well; both are kept (IPPE's
    choice of the two lost right poses that SQPnP found). A quarter of SQPnP's cost, for
    the many four-crossing labellings.
    """
    obj = np.ascontiguousarray(points_world, np.float64).reshape(-1, 1, 3)
    img = np.ascontiguousarray(xy_norm, np.float64).reshape(-1, 1, 2)
    count, rvecs, tvecs, _ = cv2.solvePnPGeneric(obj, img, np.eye(3), None,
                                                 flags=cv2.SOLVEPNP_IPPE)  # fmt: skip
    return [Rigid3(cv2.Rodrigues(r)[0], t.reshape(3)) for r, t in zip(rvecs, tvecs, strict=True)][
        :count
    ]


def solve_pnp(points_world: np.ndarray, xy_norm: np.ndarray, start: Rigid3 | None) -> Rigid3 | None:
    """Give ``cam_from_world`` of normalised image points (N, 2) of points (N, 3), from
    ``start`` if given (iterative), else by SQPnP."""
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


class LatticeScorer:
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

    def fit(self, pose: Rigid3) -> LatticeFit | None:
        """Give the pose refitted to the crossings it explains, and its score."""
        cfg = self.config
        for _ in range(cfg.refits):
            uv, shows = self._project(pose)
            obs, des = self._match(uv, shows)
            if len(obs) < cfg.min_points:
                return None
            xy = self.normalised(self.obs_px[obs])
            new = solve_pnp(self.points_world[des], xy, pose)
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
        return LatticeFit(score, rms, pose, obs, self.design_ij[des])

    def consensus(self, poses: list[Rigid3], within_px: float) -> np.ndarray:
        """Give, per pose (n,), how many image crossings lie within ``within_px`` of a
        design crossing it shows (as :meth:`_project`, all poses at once)."""
        rotation = np.stack([p.rotation for p in poses])
        translation = np.stack([p.translation for p in poses])
        cam = np.einsum("nij,mj->nmi", rotation, self.points_world) + translation[:, None]
        z = cam[..., 2]
        front = z > 1e-6
        xy = cam[..., :2] / np.where(front, z, 1.0)[..., None]
        c = self.camera_r
        uv = xy * np.array([c.fx, c.fy]) + np.array([c.cx, c.cy])
        centre = -np.einsum("nji,nj->ni", rotation, translation)
        normal = self.design.surface_normal(self.points_world[:, 0])
        facing = np.einsum("mi,nmi->nm", normal, centre[:, None] - self.points_world) > 0
        shows = front & (np.einsum("nmi,nmi->nm", xy, xy) <= self.fov**2) & facing
        # Squared distances in float32: this runs on 10^4 poses at a time.
        off = self.obs_px[None, :, None].astype(np.float32) - uv[:, None].astype(np.float32)
        dist2 = np.einsum("nkmi,nkmi->nkm", off, off)
        dist2[~np.broadcast_to(shows[:, None], dist2.shape)] = np.inf
        return np.sum(dist2.min(axis=2) <= within_px**2, axis=1)

    def explained(self, pose: Rigid3) -> tuple[np.ndarray, np.ndarray]:
        """Give the image crossings (N,) ``pose`` explains and their design line indices
        (N, 2)."""
        obs, des = self._match(*self._project(pose))
        return obs, self.design_ij[des]

    def normalised(self, uv_px: np.ndarray) -> np.ndarray:
        """Give normalised coordinates (N, 2) of undistorted reduced pixels (N, 2)."""
        c = self.camera_r
        return np.stack([(uv_px[:, 0] - c.cx) / c.fx, (uv_px[:, 1] - c.cy) / c.fy], axis=1)

    def _match(
        self, uv: np.ndarray, shows: np.ndarray, within_px: float | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Give mutually nearest (image crossing, design crossing) pairs within
        ``within_px`` (match_px unless given)."""
        cand = np.flatnonzero(shows)
        if len(cand) == 0 or len(self.obs_px) == 0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        d = np.linalg.norm(self.obs_px[:, None, :] - uv[cand][None, :, :], axis=2)
        near_des = np.argmin(d, axis=1)
        near_obs = np.argmin(d, axis=0)
        obs = np.arange(len(self.obs_px))
        within = self.config.match_px if within_px is None else within_px
        mutual = (near_obs[near_des] == obs) & (d[obs, near_des] <= within)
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


def _residuals(points_world: np.ndarray, xy_norm: np.ndarray, pose: Rigid3) -> np.ndarray:
    """Give the reprojection distances (N,) (normalised units) of points (N, 3) against
    their image points (N, 2); inf behind the camera."""
    cam = pose.apply(points_world)
    front = cam[:, 2] > 1e-6
    xy = cam[:, :2] / np.where(front, cam[:, 2], 1.0)[:, None]
    return np.where(front, np.linalg.norm(xy - xy_norm, axis=1), np.inf)


def rough_pose(
    points_world: np.ndarray, xy_norm: np.ndarray, min_points: int
) -> tuple[float, Rigid3] | None:
    """Give a labelling's pose from its own crossings (N, 3) and (N, 2), and how well it
    fits them (median distance, normalised units).

    A labelling that is right about most crossings is often wrong about a few (a line
    across the trough bends away from its Hough line at the rim): those beyond three
    times the median are dropped and the pose solved again.
    """
    pose = solve_pnp(points_world, xy_norm, None)
    if pose is None:
        return None
    res = _residuals(points_world, xy_norm, pose)
    keep = res <= 3.0 * _median(res)
    if min_points <= keep.sum() < len(res):
        pose = solve_pnp(points_world[keep], xy_norm[keep], pose) or pose
        res = _residuals(points_world, xy_norm, pose)
    return _median(res), pose


def _median(values: np.ndarray) -> float:
    """Give the median of a short (N,) array, as np.median does, at a fifth of its cost
    (it runs twice for each of up to 10^5 labellings)."""
    ordered = np.sort(values)
    n = len(ordered)
    return float((ordered[(n - 1) // 2] + ordered[n // 2]) / 2)


def candidates(
    grid: HoughGrid, scorer: LatticeScorer, lattice: DesignLattice, config: NoPriorConfig
) -> list[LatticeFit]:
    """Give the fit of every labelling with enough crossings, best first, one per pose.

    Every labelling gets a pose from its own crossings; only the ones that fit those
    best (``refine_best``, by median reprojection) are scored against every crossing.
    """
    xy = scorer.normalised(grid.uv_undistorted_px)
    # Labellings that differ only in lines with no crossing label the same crossings.
    unique = {
        (obs.tobytes(), ij.tobytes()): (obs, ij)
        for obs, ij in hypotheses(grid, lattice, config.max_dropped, config.min_points)
        if len(obs) >= config.min_points
    }
    labellings = list(unique.values())
    if len(labellings) > config.max_labellings:
        # An even sample: the lines of a long collector's partial view allow 10^4 to 10^5
        # (seconds of PnP), and the four-crossing labellings (quad_starts) cover them.
        pick = np.linspace(0, len(labellings) - 1, config.max_labellings).astype(int)
        labellings = [labellings[k] for k in pick]
    rough = []
    for obs, ij in labellings:
        found = rough_pose(lattice.points(ij[:, 0], ij[:, 1]), xy[obs], config.min_points)
        if found is not None:
            rough.append(found)
    rough.sort(key=lambda r: r[0])
    fits: dict[tuple, LatticeFit] = {}
    for _, pose in rough[: config.refine_best]:
        fit = scorer.fit(pose)
        if fit is None or fit.rms_px > config.max_rms_px:
            continue
        key = (tuple(fit.obs), tuple(map(tuple, fit.design_ij)))
        if key not in fits or fit.rms_px < fits[key].rms_px:
            fits[key] = fit
    return sorted(fits.values(), key=lambda f: (-f.score, f.rms_px))


def quad_starts(
    grid: HoughGrid, scorer: LatticeScorer, lattice: DesignLattice, config: NoPriorConfig
) -> list[Rigid3]:
    """Give the poses of the four-crossing labellings (lattice_labels.quad_hypotheses)
    that explain the most crossings, at most ``quad_starts`` of them, refitted to those
    where the fit holds.

    Each labelling's pose (IPPE on its four crossings) reprojects every design crossing;
    it is ranked by the image crossings within ``quad_match_px`` of one.
    """
    quads = quad_hypotheses(grid, lattice, config.quad_span)
    if not quads:
        return []
    xy = scorer.normalised(grid.uv_undistorted_px)
    poses = [pose for obs, ij in quads
             for pose in planar_poses(lattice.points(ij[:, 0], ij[:, 1]), xy[obs])]  # fmt: skip
    counts = []
    for chunk in range(0, len(poses), 512):  # (poses, crossings, design points) at a time
        counts.append(scorer.consensus(poses[chunk : chunk + 512], config.quad_match_px))
    ranked = list(zip(np.concatenate(counts).tolist() if counts else [], poses, strict=True))
    ranked.sort(key=lambda r: -r[0])
    out = []
    for count, pose in ranked[: config.quad_starts]:
        if count < config.min_explained:
            break
        # Four crossings extrapolate poorly: the pose is fitted to the crossings near its
        # reprojection first, then reassociated as any labelling's.
        obs, des = scorer._match(*scorer._project(pose), config.quad_match_px)
        if len(obs) >= config.min_points:
            pose = solve_pnp(scorer.points_world[des], xy[obs], pose) or pose
        fit = scorer.fit(pose)
        out.append(fit.pose if fit is not None and fit.rms_px <= config.max_rms_px else pose)
    return out
