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
from recon.design import TroughDesign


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


def hypotheses(
    grid: HoughGrid, lattice: DesignLattice, max_dropped: int, min_points: int
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Give every labelling of the image crossings the design allows that labels at least
    ``min_points`` of them: per labelling the image crossings labelled (N,) and their
    design line indices (N, 2)."""
    n_design = (len(lattice.x_m), len(lattice.y_m))
    labels = {}
    for family, k in itertools.product((0, 1), (0, 1)):
        crossings = np.bincount(grid.lattice_ij[:, family], minlength=len(grid.lines[family]))
        found = family_labels(len(grid.lines[family]), n_design[k], crossings, max_dropped)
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
