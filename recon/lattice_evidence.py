"""The judge of poses with no prior: the design's facet edges against the picture's edges.

A few gap crossings fix a pose that a labelling a row or a column off fits as well, so
poses are judged by the whole design drawn from each, every facet edge against the
picture's edges (the chamfer fit of recon.chamfer_fit on the maps of
detect.preprocess.edge_distance_map): :class:`EdgeEvidence` scores and refines a pose,
:func:`judge` picks the best distinct picture, refuses a view two pictures explain about
as well, and says which relabellings of the winner (whole columns, the half turn) explain
it as well. recon.no_prior gathers the poses (recon.lattice_fit) and states the
conventions.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from detect.preprocess import edge_distance_map
from recon.camera import Camera
from recon.chamfer_fit import _DistanceMap, _inside, _Model, _project, _refine
from recon.design import TroughDesign
from recon.lattice_labels import apart_px, lowest_column_in_view, relabellings
from recon.transforms import Rigid3

if TYPE_CHECKING:
    from recon.no_prior import NoPriorConfig


@dataclass(frozen=True)
class EdgeScore:
    """How a pose's facet outlines lie on the picture's edges.

    ``on_edge`` of its ``shown`` model points (in the picture, on facets seen from the
    mirror side) lie within ``on_edge_px`` of an edge of their direction, ``off_edge``
    farther than ``off_edge_px``; ``value`` is the first less ``off_edge_weight`` times
    the second: the points of the picture's edges the pose explains, less those it draws
    where there is none. Not a mean: a pose that puts half the collector out of the
    picture explains fewer edges, not as many.
    """

    value: float
    on_edge: int
    off_edge: int
    shown: int

    @property
    def share(self) -> float:
        """Give the share of the shown model points on edges (0 when none is shown)."""
        return self.on_edge / self.shown if self.shown else 0.0


_NOTHING = EdgeScore(-np.inf, 0, 0, 0)


class EdgeEvidence:
    """Scores and refines poses by the design's facet edges against the picture's edges.

    The picture's edges are read as the coarse search reads them
    (detect.preprocess.edge_distance_map: gap lines and Canny edges, split into those
    along the trough axis and the others), once per direction of the axis in the
    picture the poses give (within ``axis_bin_deg``).
    """

    def __init__(
        self, reduced: np.ndarray, camera_r: Camera, design: TroughDesign, config: NoPriorConfig
    ) -> None:
        self.reduced = reduced
        self.camera_r = camera_r
        self.design = design
        self.config = config
        self.model = _Model.of(design, config.points_per_edge)
        self._maps: dict[int, _DistanceMap] = {}

    def maps(self, pose: Rigid3) -> _DistanceMap:
        """Give the distance maps for the trough axis's direction under ``pose``."""
        c = self.camera_r
        vanishing = c.matrix() @ pose.rotation[:, 1]
        # The axis's direction at the picture's centre, towards its vanishing point.
        towards = vanishing[:2] - vanishing[2] * np.array([c.cx, c.cy])
        angle = np.degrees(np.arctan2(towards[1], towards[0])) % 180.0
        key = round(angle / self.config.axis_bin_deg)
        key %= round(180.0 / self.config.axis_bin_deg)
        if key not in self._maps:
            self._maps[key] = _DistanceMap(
                edge_distance_map(self.reduced, self.config.evidence_cap_px, vanishing)
            )
        return self._maps[key]

    def score(self, pose: Rigid3) -> EdgeScore:
        """Give how ``pose``'s facet outlines lie on the picture's edges."""
        cfg = self.config
        points = self.model.points_m
        dmap = self.maps(pose)
        uv = _project(self.camera_r, pose, points)
        shown = _inside(uv, *dmap.size)
        normal = self.design.surface_normal(points[:, 0])
        facing = np.einsum("ij,ij->i", normal, pose.centre() - points) > 0
        # A drone sees the mirrors' face: a pose that shows mostly their backs (the
        # camera under the collector, or behind it) is not a view of it.
        if shown.sum() < 20 or facing[shown].mean() < cfg.min_facing_share:
            return _NOTHING
        shown &= facing
        dist = dmap.sample(uv[shown], self.model.along[shown], cfg.evidence_cap_px)[:, 0]
        on, off = int(np.sum(dist < cfg.on_edge_px)), int(np.sum(dist > cfg.off_edge_px))
        return EdgeScore(on - cfg.off_edge_weight * off, on, off, int(shown.sum()))

    def refine(self, pose: Rigid3) -> Rigid3:
        """Give ``pose`` moved to bring the facet outlines onto the picture's edges."""
        return _refine(self.camera_r, pose, self.model, self.maps(pose),
                       self.config.evidence_cap_px)[0]  # fmt: skip


def judge(
    evidence: EdgeEvidence, starts: list[Rigid3], config: NoPriorConfig
) -> tuple[Rigid3, EdgeScore, bool, bool, list[Rigid3]] | str:
    """Give the pose whose facet outlines explain the picture's edges best, its score,
    whether a column shift or the half turn of it explains them as well, and those tied
    relabellings' poses; or why none is trusted.

    The starts are scored; the best of each distinct picture (at most
    ``refine_pictures``), at its best relabelling, is refined by the chamfer fit and
    scored again. A rival picture within ``tie_share`` of the best that is no relabelling
    of it makes the view ambiguous; a relabelling of the best within
    ``relabel_tie_share`` makes its ids a convention (among those within ``tie_share``,
    the camera on the +x side, then the lowest columns, win), and one that scores better
    by ``tie_share`` replaces it.
    """
    design, camera_r = evidence.design, evidence.camera_r
    scored = sorted(((evidence.score(p), p) for p in _distinct(starts)), key=lambda r: -r[0].value)
    seen: list[Rigid3] = []
    pictures: list[tuple[EdgeScore, Rigid3]] = []
    for score, pose in scored:
        if len(seen) == config.refine_pictures or not np.isfinite(score.value):
            break
        if any(apart_px(camera_r, pose, p, design) <= config.same_picture_px for p in seen):
            continue
        seen.append(pose)
        # A labelling a few columns off draws the right lattice in the wrong place.
        options = [pose] + [p for p, _, _ in relabellings(pose, design, camera_r)]
        start = max(options, key=lambda p: evidence.score(p).value)
        refined = evidence.refine(start)
        score = evidence.score(refined)
        if np.isfinite(score.value):  # refined off the collector's face: dropped
            pictures.append((score, refined))
    if not pictures:
        return "no labelling shows the collector's face"
    pictures.sort(key=lambda r: -r[0].value)
    score, best = pictures[0]
    for _ in range(design.n_cols):
        labelled = [
            (evidence.score(p), p, t, k) for p, t, k in relabellings(best, design, camera_r)
        ]
        top = max(labelled, key=lambda r: r[0].value, default=None)
        if top is None or top[0].value <= score.value + _tie(score, config):
            break
        best = evidence.refine(top[1])
        score = evidence.score(best)
    else:
        return "no labelling settles: whole-column shifts keep explaining the picture better"
    twins = [best] + [p for _, p, _, _ in labelled]
    rivals = [
        p for s, p in pictures[1:]
        if s.value >= score.value - _tie(score, config)
        and all(apart_px(camera_r, p, q, design) > config.same_picture_px for q in twins)
    ]  # fmt: skip
    if rivals:
        return (
            f"ambiguous: {len(rivals) + 1} poses that are not relabellings of each other "
            f"put their facet edges on the picture's edges about as well (best "
            f"{score.on_edge} of {score.shown} points): the view is refused"
        )
    if score.share < config.min_on_edge_share:
        return (
            f"the best labelling puts only {score.share:.0%} of its facet edges on the "
            f"picture's edges (a right pose puts {config.min_on_edge_share:.0%} or more)"
        )
    # The conventional labelling is chosen among those that draw the picture as well as
    # the best (within tie_share): its pose is the one measured from. Whether the ids are
    # a convention is said of the wider set.
    relabel_tie = config.relabel_tie_share * max(score.value, 0.0)
    ties = [(s, p, t) for s, p, t, _ in labelled if s.value >= score.value - relabel_tie]
    close = [(p, t) for s, p, t in ties if s.value >= score.value - _tie(score, config)]
    chosen = min([(best, False), *close], key=lambda o: _convention(o[0], design, camera_r))[0]
    shifted = any(not t for _, _, t in ties)
    half_turn = any(t for _, _, t in ties)
    tied = [p for p in [best, *(p for _, p, _ in ties)] if p is not chosen]
    return chosen, evidence.score(chosen), shifted, half_turn, tied


def _distinct(poses: list[Rigid3], apart_m: float = 0.02, apart_rad: float = 0.002) -> list[Rigid3]:
    """Give ``poses`` less those within ``apart_m`` and ``apart_rad`` of an earlier one
    (labellings of one lattice that agree give the same pose, over and over)."""
    if not poses:
        return []
    centres = np.stack([p.centre() for p in poses])
    axes = np.stack([p.rotation for p in poses])
    keep: list[int] = []
    for i in range(len(poses)):
        if keep:
            near = np.linalg.norm(centres[keep] - centres[i], axis=1) < apart_m
            # The angle between two rotations from the trace of their quotient.
            trace = np.einsum("kij,ij->k", axes[keep], axes[i])
            turned = np.arccos(np.clip((trace - 1.0) / 2.0, -1.0, 1.0)) < apart_rad
            if np.any(near & turned):
                continue
        keep.append(i)
    return [poses[i] for i in keep]


def _tie(score: EdgeScore, config: NoPriorConfig) -> float:
    """Give how much less evidence than ``score`` still ties it."""
    return config.tie_share * max(score.value, 0.0)


def _convention(pose: Rigid3, design: TroughDesign, camera_r: Camera) -> tuple[bool, int]:
    """Give the sort key of the conventional labelling: camera on the +x side, then the
    lowest columns in view."""
    return bool(pose.centre()[0] < 0), lowest_column_in_view(pose, design, camera_r)
