"""The design's gap lattice and every labelling of an image lattice by it.

The design's gap lines (row boundaries along the trough, column boundaries across it,
narrow gaps one line at their centre) and their crossings; an image lattice's lines
labelled by them in order, either way round, with a partial view's ends and a few image
lines that are not gaps (shadow edges, the receiver) left out.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from detect.hough_grid import HoughGrid
from recon.camera import Camera
from recon.design import TroughDesign
from recon.transforms import Rigid3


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


def family_labels(
    n_lines: int, n_design: int, crossings: np.ndarray, max_dropped: int,
    max_offsets: int | None = None,
) -> list[np.ndarray]:  # fmt: skip
    """Give the labellings of one family's image lines by design lines, each (n_lines,)
    with -1 for a line left unlabelled (a shadow edge, the receiver).

    The lines keep their order (either way round) and may skip lines of the design only
    at the ends (a partial view). Up to ``max_dropped`` image lines may be left out (and
    as many more as the picture has lines beyond the design's), chosen among the two
    more than that with the fewest crossings; ``crossings`` (n_lines,) counts them. Only
    ``max_offsets`` offsets from the middle of the design are given, if set.
    """
    out = []
    weakest = np.argsort(crossings, kind="stable")
    for dropped in range(max(0, n_lines - n_design), max_dropped + max(0, n_lines - n_design) + 1):
        for drop in itertools.combinations(weakest[: dropped + 2], dropped):
            kept = np.setdiff1d(np.arange(n_lines), drop)
            if len(kept) < 2:
                continue
            offsets = range(n_design - len(kept) + 1)
            if max_offsets is not None and len(offsets) > max_offsets:
                # From the middle of the design: its ends (edge lines, not gap centres)
                # are spaced a little differently.
                first = (len(offsets) - max_offsets) // 2
                offsets = offsets[first : first + max_offsets]
            for offset in offsets:
                for reverse in (False, True):
                    index = np.arange(len(kept))[::-1] if reverse else np.arange(len(kept))
                    labels = np.full(n_lines, -1)
                    labels[kept] = offset + index
                    out.append(labels)
    return out


def column_period(y_m: np.ndarray, tolerance_m: float = 0.02) -> int:
    """Give the fewest lines (>= 1) after which the spacing of lines ``y_m`` (By,)
    repeats, to ``tolerance_m`` (1 for even spacing, the columns of a module for a
    collector of modules); the collector's two end steps (edge to first gap) are left
    out, as they belong to no module gap."""
    steps = np.diff(y_m)[1:-1]
    for period in range(1, len(steps)):
        if np.all(np.abs(steps[period:] - steps[:-period]) <= tolerance_m):
            return period
    return max(len(steps), 1)


def hypotheses(
    grid: HoughGrid, lattice: DesignLattice, max_dropped: int, min_points: int,
    every_column: bool = False,
) -> list[tuple[np.ndarray, np.ndarray]]:  # fmt: skip
    """Give every labelling of the image crossings the design allows that labels at least
    ``min_points`` of them: per labelling the image crossings labelled (N,) and their
    design line indices (N, 2).

    The column boundaries repeat (evenly spaced within a module, module gaps a little
    wider): labellings a period of that pattern apart give the same pose moved along the
    trough, and only those of one period are given unless ``every_column`` (the
    caller tries the shifts of the poses it keeps, :func:`relabellings`).
    """
    n_design = (len(lattice.x_m), len(lattice.y_m))
    labels = {}
    for family, k in itertools.product((0, 1), (0, 1)):
        crossings = np.bincount(grid.lattice_ij[:, family], minlength=len(grid.lines[family]))
        offsets = None if every_column or k == 0 else column_period(lattice.y_m)
        found = family_labels(len(grid.lines[family]), n_design[k], crossings, max_dropped, offsets)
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


def quad_hypotheses(
    grid: HoughGrid, lattice: DesignLattice, max_span: int
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Give labellings of four crossings each: two lines of each family at most
    ``max_span`` apart in the picture, whose four crossings were all measured, labelled
    with design lines at most ``max_span`` apart (either family along the trough, either
    way round); per labelling the crossings (4,) and their design line indices (4, 2).

    The exhaustive labellings (:func:`hypotheses`) keep each family's lines in order and
    may leave out only a few of the weakest: a receiver edge or a shadow that crosses many
    gaps stays in and spoils every one of them. Four crossings are a minimal set that
    clutter elsewhere does not touch. The column lines are labelled from the middle of
    the design; whole-column shifts are the caller's (:func:`relabellings`).
    """
    index = {(int(i), int(j)): k for k, (i, j) in enumerate(grid.lattice_ij)}
    quads = []
    for (i1, j1), k in index.items():
        for di, dj in itertools.product(range(1, max_span + 1), repeat=2):
            ks = [k, index.get((i1 + di, j1)), index.get((i1, j1 + dj)),
                  index.get((i1 + di, j1 + dj))]  # fmt: skip
            if None not in ks:
                quads.append(np.array(ks))
    n_x, n_y = len(lattice.x_m), len(lattice.y_m)
    pairs_x = [(a, b) for a in range(n_x) for b in range(n_x) if 0 < abs(b - a) <= max_span]
    y0 = (n_y - 1) // 2
    pairs_y = [(y0, y0 + d) for d in range(-max_span, max_span + 1) if d and 0 <= y0 + d < n_y]
    out = []
    for ks in quads:
        ij = grid.lattice_ij[ks]
        for along in (0, 1):
            first_x = ij[:, along] == ij[:, along].min()
            first_y = ij[:, 1 - along] == ij[:, 1 - along].min()
            for (a1, a2), (b1, b2) in itertools.product(pairs_x, pairs_y):
                labels = np.stack([np.where(first_x, a1, a2), np.where(first_y, b1, b2)], axis=1)
                out.append((ks, labels))
    return out


def relabellings(
    pose: Rigid3, design: TroughDesign, camera_r: Camera
) -> list[tuple[Rigid3, bool, int]]:
    """Give the poses a picture may not tell from ``pose``: the collector moved by whole
    columns, half turned about its centre, or both; each with (half turned, columns).

    A shift by k columns draws column c where ``pose`` draws c + k. Its length is taken at
    the column nearest the picture's centre: across a module gap the columns are farther
    apart than within a module, and an id shift is exact there only.
    """
    y_edges = design.y_edges_m
    n = design.n_cols
    y_mid = 0.5 * (y_edges[0, 0] + y_edges[-1, 1])
    half = Rigid3(np.diag([-1.0, -1.0, 1.0]), np.array([0.0, 2.0 * y_mid, 0.0]))
    out = []
    for turned in (False, True):
        base = pose * half if turned else pose
        centres = design.facet_centres_m().reshape(design.n_rows, n, 3)[0]
        cam = base.apply(centres)
        ahead = cam[:, 2] > 1e-6
        if not ahead.any():
            continue
        xy = cam[:, :2] / np.where(ahead, cam[:, 2], 1.0)[:, None]
        centre = np.array([camera_r.cx, camera_r.cy])
        uv = xy * np.array([camera_r.fx, camera_r.fy]) + centre
        c0 = int(np.argmin(np.where(ahead, np.linalg.norm(uv - centre, axis=1), np.inf)))
        pitch = float(np.median(np.diff(y_edges[:, 0]))) if n > 1 else 0.0
        for k in range(-n + 1, n):
            if (k == 0 and not turned) or (pitch == 0.0 and k != 0):
                continue
            step = y_edges[c0 + k, 0] - y_edges[c0, 0] if 0 <= c0 + k < n else k * pitch
            out.append((base * Rigid3(np.eye(3), np.array([0.0, -step, 0.0])), turned, k))
    return out


def apart_px(camera_r: Camera, a: Rigid3, b: Rigid3, design: TroughDesign) -> float:
    """Give how far the pictures of the facet corners under ``a`` and ``b`` are apart (px):
    the median, over ``a``'s corners in the picture, of the distance to the nearest of
    ``b``'s, whatever its id (a relabelling draws the same picture); inf when ``a`` shows
    none."""
    pinhole = camera_r.without_distortion()
    corners = design.corners_m().reshape(-1, 3)
    uv = []
    for pose in (a, b):
        cam = pose.apply(corners)
        cam = cam[pinhole.in_field_of_view(cam)]
        pix = pinhole.project(cam) if len(cam) else np.zeros((0, 2))
        uv.append(pix[pinhole.in_image(pix)])
    if not len(uv[0]) or not len(uv[1]):
        return float("inf")
    near = np.linalg.norm(uv[0][:, None] - uv[1][None], axis=2).min(axis=1)
    return float(np.median(near))


def lowest_column_in_view(pose: Rigid3, design: TroughDesign, camera_r: Camera) -> int:
    """Give the lowest column with a facet corner in the picture (n_cols when none)."""
    pinhole = camera_r.without_distortion()
    corners = design.corners_m().reshape(design.n_rows, design.n_cols, 4, 3)
    cam = pose.apply(corners.reshape(-1, 3))
    seen = pinhole.in_field_of_view(cam)
    seen[seen] = pinhole.in_image(pinhole.project(cam[seen]))
    cols = np.nonzero(seen.reshape(design.n_rows, design.n_cols, 4).any(axis=(0, 2)))[0]
    return int(cols.min()) if len(cols) else design.n_cols
