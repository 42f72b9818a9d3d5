"""Where each facet corner should be in an image: projection, PnP and the coarse pose search.

The 3D half of detection (DESIGN.md Layers): detect/ measures what recon predicts, and
recon turns measurements back into a pose and better predictions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from detect.corners import CornerQuery
from recon.camera import Camera
from recon.design import CORNER_EDGE_INDEX, TroughDesign
from recon.transforms import Rigid3


@dataclass(frozen=True)
class PredictConfig:
    """How corners and their edges are predicted."""

    samples_per_edge: int = 10  # profiles per facet edge
    edge_reach_px: float = 60.0  # farthest profile from the corner (full resolution)
    edge_share: float = 0.35  # ... and at most this share of the edge
    clear_of_gap_px: float = 3.0  # first profile this far from the corner (px)
    # Edge samples nearer the image border are not measured (their profiles run out of
    # it); a corner may lie border_along_px from it when its edges' samples are in (one
    # 11 px from the border of small-fast's view 1 measures 0.06 px off).
    border_px: float = 12.0
    # An edge running out of the picture is sampled as far as it stays in, and its corner
    # kept if this much (px) of each edge is left; 0: the whole edge must be in.
    border_edge_min_px: float = 15.0
    # Where that leaves less, an edge running into the border (its profiles parallel to
    # it) is sampled on as far as its samples stay this far (px) from the border, with
    # their profiles border_px either side of the edge in the picture, and its corner kept
    # if this much of the edge is left: the strips run 4 px on from the last sample. Such
    # corners 19-20 px from the border of lawnmower's views measure 0.02-0.17 px off.
    border_along_px: float = 6.0
    border_along_min_px: float = 5.0
    receiver_margin_px: float = 4.0  # corners this near the receiver's outline are hidden


@dataclass(frozen=True)
class Prediction:
    """Predicted corners of one image that are worth measuring.

    Attributes
    ----------
    ids : (N, 3) int ndarray
        row, col, corner.
    points_world : (N, 3) ndarray
        Design corners, trough frame (m).
    query : CornerQuery
        Their pixels and edges.
    """

    ids: np.ndarray
    points_world: np.ndarray
    query: CornerQuery

    def __len__(self) -> int:
        return len(self.ids)


def _gap(edges: np.ndarray, i: int, side: int) -> float:
    """Give the gap (m) beyond edge ``side`` (0 min, 1 max) of interval ``i``; 0 if none."""
    if side == 0:
        return float(edges[i, 0] - edges[i - 1, 1]) if i > 0 else 0.0
    return float(edges[i + 1, 0] - edges[i, 1]) if i + 1 < len(edges) else 0.0


def corner_edges_world(
    design: TroughDesign, fractions: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Give every corner and points on its two facet edges (cached per layout); see
    :func:`_corner_edges_world`. The arrays are read-only."""
    key = (
        design.x_edges_m.tobytes(), design.y_edges_m.tobytes(), design.x_edges_m.shape,
        design.y_edges_m.shape, float(design.focal_length_m),
        tuple(float(f) for f in np.asarray(fractions).reshape(-1)),
    )  # fmt: skip
    # The loops over every corner cost more than a measuring pass on a long collector;
    # the layout is the same for every image, so they run once per layout.
    out = _EDGE_CACHE.get(key)
    if out is None:
        out = _corner_edges_world(design, np.asarray(fractions, float))
        for a in out:
            a.setflags(write=False)
        if len(_EDGE_CACHE) >= 8:
            _EDGE_CACHE.pop(next(iter(_EDGE_CACHE)))
        _EDGE_CACHE[key] = out
    return out


_EDGE_CACHE: dict[tuple, tuple[np.ndarray, ...]] = {}


def _corner_edges_world(
    design: TroughDesign, fractions: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Give every corner and points on its two facet edges, trough frame.

    Parameters
    ----------
    fractions : (K,) ndarray
        Positions along each edge from the corner, as shares of the edge.

    Returns
    -------
    ids : (N, 3) int ndarray
    corners : (N, 3) ndarray
    edge_points : (N, 2, K, 3) ndarray
    outward_points : (N, 2, K, 3) ndarray
        The points moved out of the facet by 1 mm (sets the image normal's sign), or by the
        gap where there is one (sets the gap width).
    gaps_m : (N, 2) ndarray
    """
    xe, ye = design.x_edges_m, design.y_edges_m
    z = design.surface_z
    ids, corners, pts, outs, gaps = [], [], [], [], []
    for r in range(design.n_rows):
        for c in range(design.n_cols):
            for k, (ix, iy) in enumerate(CORNER_EDGE_INDEX):
                x0, x1 = xe[r, ix], xe[r, 1 - ix]
                y0, y1 = ye[c, iy], ye[c, 1 - iy]
                sx, sy = (-1.0 if ix == 0 else 1.0), (-1.0 if iy == 0 else 1.0)
                gx, gy = _gap(xe, r, ix), _gap(ye, c, iy)
                y_along = y0 + fractions * (y1 - y0)
                x_along = x0 + fractions * (x1 - x0)
                e0 = np.stack([np.full_like(y_along, x0), y_along, np.full_like(y_along, z(x0))], 1)
                e1 = np.stack([x_along, np.full_like(x_along, y0), z(x_along)], 1)
                dx = gx if gx > 0 else 0.001
                dy = gy if gy > 0 else 0.001
                o0 = e0.copy()
                o0[:, 0] = x0 + sx * dx
                o0[:, 2] = z(x0 + sx * dx)
                o1 = e1.copy()
                o1[:, 1] = y0 + sy * dy
                ids.append((r, c, k))
                corners.append((x0, y0, z(x0)))
                pts.append(np.stack([e0, e1]))
                outs.append(np.stack([o0, o1]))
                gaps.append((gx, gy))
    return (
        np.array(ids, dtype=np.int64),
        np.array(corners, float),
        np.array(pts),
        np.array(outs),
        np.array(gaps, float),
    )


def _facing(design: TroughDesign, corners: np.ndarray, centre: np.ndarray) -> np.ndarray:
    normal = design.surface_normal(corners[:, 0])
    return np.einsum("ij,ij->i", normal, centre[None, :] - corners) > 0


def _behind_receiver(
    design: TroughDesign, corners: np.ndarray, centre: np.ndarray, margin_m: np.ndarray
) -> np.ndarray:
    """Tell which corners the receiver tube hides from ``centre`` (ray test in x-z)."""
    f = design.focal_length_m
    p = corners[:, [0, 2]]
    d = centre[[0, 2]][None, :] - p
    q = np.array([0.0, f]) - p
    lam = np.clip(
        np.einsum("ij,ij->i", q, d) / np.maximum(np.einsum("ij,ij->i", d, d), 1e-12), 0, 1
    )
    closest = p + lam[:, None] * d
    dist = np.linalg.norm(closest - np.array([0.0, f]), axis=1)
    y = corners[:, 1] + lam * (centre[1] - corners[:, 1])
    along = (y >= design.y_edges_m[0, 0] - 0.5) & (y <= design.y_edges_m[-1, 1] + 0.5)
    return along & (dist < design.receiver_diameter_m / 2.0 + margin_m)


# The corner, the far end of each edge, then its half, quarter, ... (predict's lengths).
_LENGTH_FRACTIONS = np.array([0.0, 1.0, 0.5, 0.25, 0.125, 0.0625, 0.03125])


def predict(
    camera: Camera,
    design: TroughDesign,
    cam_from_world: Rigid3,
    config: PredictConfig = PredictConfig(),
) -> Prediction:
    """Give the corners ``cam_from_world`` should see, with their edges to measure.

    Corners out of the field of view (tested before projecting: the lens model folds far
    points back into the image), within ``border_along_px`` of the image's border or with
    edge samples within ``border_px`` of it, on facets seen from behind, or behind the
    receiver tube are left out; an edge the border cuts is sampled as far as it stays in
    (``border_edge_min_px``), or where that leaves too little, as far as it stays in read
    along the border (``border_along_px``).
    """
    k = config.samples_per_edge
    # A first pass with coarse fractions gives each edge's length in pixels: from its far
    # end, or where that is out of the field of view, from the farthest of its halves,
    # quarters, ... that is in (the edge's pixels near the corner are what is measured;
    # requiring the far end lost corners of facets running out of the picture).
    ids, corners, pts, _, _ = corner_edges_world(design, _LENGTH_FRACTIONS)
    n_all, n_frac = len(ids), len(_LENGTH_FRACTIONS)
    pts_cam = cam_from_world.apply(pts.reshape(-1, 3)).reshape(n_all, 2, n_frac, 3)
    centre = cam_from_world.centre()
    fov = camera.in_field_of_view(pts_cam.reshape(-1, 3)).reshape(n_all, 2, n_frac)
    ok = fov[:, :, 0].all(axis=1) & fov[:, :, 1:].any(axis=2).all(axis=1)
    ok &= _facing(design, corners, centre)
    if not ok.any():
        return _empty(k)
    sel = np.flatnonzero(ok)
    far = 1 + np.argmax(fov[sel, :, 1:], axis=2)  # (n, 2) the farthest fraction in view
    near_cam = pts_cam[sel, :, 0].reshape(-1, 3)
    far_cam = np.take_along_axis(pts_cam[sel], far[..., None, None], axis=2).reshape(-1, 3)
    chord = np.linalg.norm(camera.project(far_cam) - camera.project(near_cam), axis=1)
    length_px = chord.reshape(-1, 2) / _LENGTH_FRACTIONS[far]  # (n, 2)
    depth = pts_cam[sel, 0, 0, 2]
    px_per_m = camera.fx / depth
    # The gap crossing an edge at the corner lies beyond the corner, outside the facet, so
    # the first profile needs only to clear its blur. (Starting beyond the gap's width
    # squeezed the edges at a module's end, where the gap is 0.5 m, into 4 px a hundred
    # pixels from the corner: 4 px corner sigmas and 7 % of lawnmower's corners lost.)
    t0 = np.full((len(sel), 2), config.clear_of_gap_px)
    t1 = np.minimum(config.edge_share * length_px, config.edge_reach_px)
    t1 = np.maximum(t1, t0 + 4.0)
    share = np.linspace(0.0, 1.0, k)
    frac = (t0[..., None] + share * (t1 - t0)[..., None]) / np.maximum(length_px[..., None], 1)
    edges = _edge_samples(camera, design, cam_from_world, sel, frac)
    border = config.border_px
    inside = edges.inside(camera, border)
    if config.border_edge_min_px > 0:
        # An edge running out of the picture is sampled only as far as it stays in: the
        # corners of a facet cut by the image border are measured from what is left.
        cut = inside[..., 0] & ~inside.all(axis=-1)  # (n, 2)
        t1_cut, _ = _last_in(inside, t0, t1)
        usable = ~cut | (t1_cut - t0 >= config.border_edge_min_px)
        short = cut & ~usable
        rows = np.flatnonzero(short.any(axis=1))
        if len(rows) and config.border_along_px < border:
            t1_along = _along_border(
                camera, design, cam_from_world, sel[rows], edges.subset(rows), short[rows],
                t0[rows], t1[rows], length_px[rows], border, config.border_along_px,
            )  # fmt: skip
            t1_cut[rows] = np.where(short[rows], t1_along, t1_cut[rows])
            usable[rows] |= short[rows] & (t1_along - t0[rows] >= config.border_along_min_px)
        t1 = np.where(cut, t1_cut, t1)
        again = np.flatnonzero(cut.any(axis=1) & usable.all(axis=1))
        if len(again):
            # Only the cut corners are sampled again.
            frac_cut = (t0[again, :, None] + share * (t1 - t0)[again, :, None]) / np.maximum(
                length_px[again, :, None], 1
            )
            cut_edges = _edge_samples(camera, design, cam_from_world, sel[again], frac_cut)
            edges = edges.with_rows(again, cut_edges)
            inside[again] = cut_edges.inside(camera, border, config.border_along_px)
    uv, normal, t_px, gap_k = edges.uv, edges.normal, edges.t_px, edges.gap_px
    keep = edges.visible & camera.in_image(
        np.nan_to_num(edges.uv_corner, nan=-1e9), min(border, config.border_along_px)
    )
    keep &= inside.all(axis=(1, 2))
    margin_m = config.receiver_margin_px / px_per_m
    keep &= ~_behind_receiver(design, corners[sel], centre, margin_m)
    query = CornerQuery(edges.uv_corner[keep], uv[keep], normal[keep], t_px[keep], gap_k[keep])
    return Prediction(ids[sel][keep], corners[sel][keep], query)


@dataclass(frozen=True)
class _EdgeSamples:
    """Projected corners and edge samples of the corners ``sel`` (n of them)."""

    uv_corner: np.ndarray  # (n, 2), NaN where not visible
    uv: np.ndarray  # (n, 2, k, 2)
    normal: np.ndarray  # (n, 2, k, 2) unit, out of the facet
    t_px: np.ndarray  # (n, 2, k) distance from the corner
    gap_px: np.ndarray  # (n, 2, k) gap width beyond the edge; 0 where no facet is beyond
    visible: np.ndarray  # (n,) every point in the field of view

    def inside(self, camera: Camera, border_px: float, along_px: float | None = None) -> np.ndarray:
        """Tell which edge samples (n, 2, k) lie ``border_px`` inside the image; with
        ``along_px``, which lie that far inside with the points ``border_px`` either side
        of them along the edge's normal in the image (an edge running into the border)."""
        flat = np.nan_to_num(self.uv.reshape(-1, 2), nan=-1e9)
        if along_px is None:
            return camera.in_image(flat, border_px).reshape(self.uv.shape[:3])
        normal = np.nan_to_num(self.normal.reshape(-1, 2))
        out = camera.in_image(flat, min(along_px, border_px))
        for side in (-1.0, 1.0):
            out &= camera.in_image(flat + side * border_px * normal)
        return out.reshape(self.uv.shape[:3])

    def subset(self, rows: np.ndarray) -> _EdgeSamples:
        """Give the corners ``rows`` alone."""
        return _EdgeSamples(**{f: getattr(self, f)[rows] for f in self.__dataclass_fields__})

    def with_rows(self, rows: np.ndarray, other: _EdgeSamples) -> _EdgeSamples:
        """Give these samples with corners ``rows`` replaced by ``other``'s (in order)."""

        def put(mine: np.ndarray, theirs: np.ndarray) -> np.ndarray:
            out = mine.copy()
            out[rows] = theirs
            return out

        return _EdgeSamples(
            **{f: put(getattr(self, f), getattr(other, f)) for f in self.__dataclass_fields__}
        )


def _last_in(inside: np.ndarray, t0: np.ndarray, t1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Give how far (px, (n, 2) both) edges sampled evenly from ``t0`` to ``t1`` (n, 2)
    with ``inside`` (n, 2, k) stay in: the last sample in before the first out, and that
    first one out (t1 where none is)."""
    k = inside.shape[-1]
    step = (t1 - t0) / (k - 1)
    first_out = np.where(inside.all(axis=-1), k, np.argmin(inside, axis=-1))
    return t0 + step * np.maximum(first_out - 1, 0), np.minimum(t0 + step * first_out, t1)


def _along_border(
    camera: Camera, design: TroughDesign, cam_from_world: Rigid3, sel: np.ndarray,
    edges: _EdgeSamples, short: np.ndarray, t0: np.ndarray, t1: np.ndarray,
    length_px: np.ndarray, border_px: float, along_px: float,
) -> np.ndarray:  # fmt: skip
    """Give how far (px, (n, 2)) the ``short`` edges of corners ``sel`` stay in read along
    the border (:meth:`_EdgeSamples.inside` with ``along_px``), to a tenth of the first
    sampling's spacing: sampled again up to their first sample out."""
    k = edges.uv.shape[2]
    _, t_out = _last_in(edges.inside(camera, border_px, along_px), t0, t1)
    t_hi = np.where(short, t_out, t1)
    share = np.linspace(0.0, 1.0, k)
    frac = (t0[..., None] + share * (t_hi - t0)[..., None]) / np.maximum(length_px[..., None], 1)
    fine = _edge_samples(camera, design, cam_from_world, sel, frac)
    t_in, _ = _last_in(fine.inside(camera, border_px, along_px), t0, t_hi)
    return t_in


def _edge_samples(
    camera: Camera, design: TroughDesign, cam_from_world: Rigid3, sel: np.ndarray,
    frac: np.ndarray,
) -> _EdgeSamples:  # fmt: skip
    """Give the corners ``sel`` and their edges sampled at ``frac`` (n, 2, k) shares of
    each edge, projected with the lens, with the image normals and gap widths."""
    n, _, k = frac.shape
    _, corners, unit_pts, unit_out, gaps_m = corner_edges_world(design, np.array([0.0, 1.0]))
    start, end = unit_pts[sel, :, 0], unit_pts[sel, :, 1]  # (n, 2, 3)
    edge_pts = start[:, :, None] + frac[..., None] * (end - start)[:, :, None]
    edge_pts[:, 1, :, 2] = design.surface_z(edge_pts[:, 1, :, 0])  # edge 1 follows the parabola
    out_pts = edge_pts.copy()
    shift = unit_out[sel, :, 0] - unit_pts[sel, :, 0]  # (n, 2, 3) outward step at the corner
    out_pts[:, 0, :, 0] += shift[:, 0, 0][:, None]
    out_pts[:, 0, :, 2] = design.surface_z(out_pts[:, 0, :, 0])
    out_pts[:, 1, :, 1] += shift[:, 1, 1][:, None]

    cam_pts = cam_from_world.apply(edge_pts.reshape(-1, 3))
    cam_out = cam_from_world.apply(out_pts.reshape(-1, 3))
    cam_corner = cam_from_world.apply(corners[sel])
    visible = (
        camera.in_field_of_view(cam_pts).reshape(n, -1).all(1)
        & camera.in_field_of_view(cam_out).reshape(n, -1).all(1)
        & camera.in_field_of_view(cam_corner)
    )
    uv = np.full((n * 2 * k, 2), np.nan)
    uv_out = np.full((n * 2 * k, 2), np.nan)
    uv_c = np.full((n, 2), np.nan)
    rows = np.repeat(visible, 2 * k)
    uv[rows] = camera.project(cam_pts[rows])
    uv_out[rows] = camera.project(cam_out[rows])
    uv_c[visible] = camera.project(cam_corner[visible])
    uv, uv_out = uv.reshape(n, 2, k, 2), uv_out.reshape(n, 2, k, 2)
    tangent = np.gradient(uv, axis=2)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=-1, keepdims=True), 1e-9)
    normal = np.stack([-tangent[..., 1], tangent[..., 0]], axis=-1)
    side = np.einsum("nekd,nekd->nek", uv_out - uv, normal)
    normal *= np.where(side < 0, -1.0, 1.0)[..., None]
    gap_k = np.where(gaps_m[sel][:, :, None] > 0, np.abs(side), 0.0)
    t_px = np.linalg.norm(uv - uv_c[:, None, None, :], axis=-1)
    return _EdgeSamples(uv_c, uv, normal, t_px, gap_k, visible)


def _empty(k: int) -> Prediction:
    query = CornerQuery(
        np.zeros((0, 2)), np.zeros((0, 2, k, 2)), np.zeros((0, 2, k, 2)),
        np.zeros((0, 2, k)), np.zeros((0, 2, k)),
    )  # fmt: skip
    return Prediction(np.zeros((0, 3), np.int64), np.zeros((0, 3)), query)


def edge_points_world(design: TroughDesign, per_edge: int = 12) -> np.ndarray:
    """Give points along every facet edge (the chamfer model), shape (M, 3).

    Facet by facet (rows, then columns): its two edges along the axis (x = x0, x1), then
    its two across it (y = y0, y1), ``per_edge`` points on each.
    """
    t = np.linspace(0.0, 1.0, per_edge)
    x_ends, y_ends = design.x_edges_m, design.y_edges_m  # (R, 2), (C, 2)
    xs = x_ends[:, :1] + t * (x_ends[:, 1:] - x_ends[:, :1])  # (R, P)
    ys = y_ends[:, :1] + t * (y_ends[:, 1:] - y_ends[:, :1])  # (C, P)
    n_r, n_c = len(x_ends), len(y_ends)
    out = np.empty((n_r, n_c, 4, per_edge, 3))
    # Along the axis: x and its height fixed, y running.
    out[:, :, :2, :, 0] = x_ends[:, None, :, None]
    out[:, :, :2, :, 1] = ys[None, :, None, :]
    out[:, :, :2, :, 2] = design.surface_z(x_ends)[:, None, :, None]
    # Across it: x running with the parabola, y fixed.
    out[:, :, 2:, :, 0] = xs[:, None, None, :]
    out[:, :, 2:, :, 1] = y_ends[None, :, :, None]
    out[:, :, 2:, :, 2] = design.surface_z(xs)[:, None, None, :]
    return out.reshape(-1, 3)
