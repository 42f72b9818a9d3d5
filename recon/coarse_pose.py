"""The camera pose from a coarse prior: chamfer matching of the design's facet edges.

A consumer drone's pose prior puts the collector metres and degrees from where it is;
the facet grid repeats every column, so the search is global in image translation first
(every shift scored at once by FFT) from starts turned about and moved along the optical
axis over the prior's depth error, each reading of it refined quickly on a small
picture, and the best few refined in the six pose parameters on the reduced image.

Edges along the trough axis are matched against image features along it, the others
against the rest: clouds reflected in the mirrors are drawn out along the axis and would
otherwise hold a shrunken model anywhere on the mirror. The column offset is left to
recon.column_check: at this scale a grid shifted by a column fits about as well.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from detect.preprocess import _capped_distance, edge_distance_map
from recon.camera import Camera
from recon.chamfer_fit import (
    _DistanceMap,
    _inside,
    _Model,
    _project,
    _refine,
    _refine_many,
)
from recon.design import TroughDesign
from recon.transforms import Rigid3


@dataclass(frozen=True)
class CoarseConfig:
    """Coarse pose search settings (pixels of the reduced image)."""

    cap_px: float = 12.0  # distance-map cap: edges farther count as missing
    wide_cap_px: float = 30.0  # ... in the translation search and its quick refinement
    points_per_edge: int = 8
    along_tol_deg: float = 30.0  # an image feature this close to the axis runs along it
    prior_sigma_m: float = 3.0  # what the prior's position is trusted to, per axis
    # Starts moved along the optical axis cover the prior's depth error to this many
    # sigmas, in steps of this scale of the picture (steps of 1.25 lost et150-hard view 12).
    depth_sigmas: float = 2.0
    scale_step: float = 1.15
    roll_deg: tuple[float, ...] = (-4.5, -1.5, 1.5, 4.5)  # starts turned about the optical axis
    search_px: int = 250  # long side of the picture the translation search runs on
    quick_points_per_edge: int = 3  # model of the quick refinement on that picture
    quick_steps: int = 6  # its iterations
    refine_best: int = 3  # best quick refinements refined in full on the reduced image
    same_px: float = 2.0  # ... once per basin: starts this close (median px) share one
    # A fit with this share of its model points within on_edge_px of their features ends
    # the search at the prior's own scale (the best fit there on 39 views of the presets:
    # 0.47-0.91 when right, at most 0.65 when wrong).
    confident_share: float = 0.72
    on_edge_px: float = 1.5
    # A pose this far from the prior (in sigmas, squared) pays this much (px) on its mean
    # distance: a model shrunk into the clutter of clouds reflected in the mirrors can fit
    # as well as the true one (without: et150-hard view 4 lost, 13/16 views against 14/16).
    prior_weight_px: float = 0.1


@dataclass(frozen=True)
class CoarsePose:
    """Result of the coarse search; ``pose`` is None on failure, with ``message`` saying why.

    ``cost`` is the mean capped distance (reduced px) of the model points in the picture,
    the along-axis and the other points weighed alike. ``search`` holds the pictures and
    maps the search matched against (recon.other_rows looks for another collector row on
    them), None on failure.
    """

    pose: Rigid3 | None
    cost: float
    message: str = ""
    search: _Search | None = field(default=None, repr=False, compare=False)


def _box_count(
    impulse: np.ndarray, rows: tuple[int, int], cols: tuple[int, int], shape: tuple[int, ...]
) -> np.ndarray:
    """Give, for every shift (dy, dx) of ``impulse`` (h, w), the sum of its pixels that land
    in the box ``rows`` x ``cols`` (half-open, window pixels), shape ``shape``.

    The correlation of the picture's box with the model, from the model's summed-area
    table: the same counts as a second DFT correlation, at a small part of its cost.
    """
    h, w = impulse.shape
    if rows[1] <= rows[0] or cols[1] <= cols[0]:
        return np.zeros(shape[:2], np.float32)
    # Counts are whole numbers far below 2^24: float32 holds them exactly, in any order of
    # summing (OpenCV's table, (h + 1, w + 1) with a zero first row and column, costs a
    # fortieth of two numpy cumsums).
    table = cv2.integral(impulse, sdepth=cv2.CV_32F)
    dy = np.arange(shape[0])
    dx = np.arange(shape[1])
    y_lo, y_hi = np.clip(rows[0] - dy, 0, h), np.clip(rows[1] - dy, 0, h)
    x_lo, x_hi = np.clip(cols[0] - dx, 0, w), np.clip(cols[1] - dx, 0, w)
    # Rows first, then columns: two small gathers each instead of four large ones (take:
    # a third of fancy indexing's cost along the columns).
    band = table.take(y_hi, axis=0) - table.take(y_lo, axis=0)
    return band.take(x_hi, axis=1) - band.take(x_lo, axis=1)


class _Spectra:
    """The translation search's maps, less their cap, with their DFTs at each size asked
    for: every start correlates its model with the same maps, so each map is transformed
    once per DFT size rather than once per start.

    Parameters
    ----------
    maps : (2, h, w) float32 ndarray
        Capped distances (px): to along-axis features, and to the others.
    cap : float
        Their cap; beyond the picture the maps are taken to be at it.
    """

    def __init__(self, maps: np.ndarray, cap: float) -> None:
        self.maps = maps
        self.cap = cap
        # Less the cap, the maps are zero beyond the picture: a correlation zero-padded to
        # any size sees them extended with the cap.
        self._excess = (maps - np.float32(cap)).astype(np.float32)
        self._spectra: dict[tuple[int, int], list[np.ndarray]] = {}

    def correlate(
        self, impulses: np.ndarray, top_left: tuple[int, int], shape: tuple[int, int]
    ) -> np.ndarray:
        """Give, for every shift s = ``top_left`` + (i, j) with (i, j) < ``shape``, the sum
        over both maps of impulses[k][p] * maps[k][p + s] (rows, columns), the maps taken
        at the cap beyond the picture: cv2.matchTemplate's TM_CCORR of the pictures
        padded with the cap.

        Only shifts that put some of ``impulses`` (2, sh, sw) in the picture are given
        right: the DFT is circular, only as long as the picture and the impulses' box
        together, and the other shifts read what wraps round (the translation search
        does not score them).
        """
        h, w = self.maps.shape[1:]
        sh, sw = impulses.shape[1:]
        lengths = (
            _circular_length(h, sh, top_left[0], shape[0]),
            _circular_length(w, sw, top_left[1], shape[1]),
        )
        # Rounded up to 32 px: starts of about the same size share the maps' transforms.
        size = tuple(cv2.getOptimalDFTSize(-(-n // 32) * 32) for n in lengths)
        if size not in self._spectra:
            self._spectra[size] = [cv2.dft(_padded(e, size)) for e in self._excess]
        # Sum over p of m[p] e[p + s]: the spectrum of e times that of m conjugated.
        nonzero = min(sh, size[0])
        product = sum(
            cv2.mulSpectrums(spectrum, _impulse_spectrum(m, size, nonzero), 0, conjB=True)
            for spectrum, m in zip(self._spectra[size], impulses, strict=True)
        )
        corr = cv2.dft(product, flags=cv2.DFT_INVERSE | cv2.DFT_SCALE | cv2.DFT_REAL_OUTPUT)
        rows = (top_left[0] + np.arange(shape[0])) % size[0]
        cols = (top_left[1] + np.arange(shape[1])) % size[1]
        return corr[np.ix_(rows, cols)] + np.float32(self.cap * impulses.sum())


def _circular_length(picture: int, impulse: int, first: int, shifts: int) -> int:
    """Give a length (samples) of circular correlation that gives the linear one of an
    impulse ``impulse`` long with a picture ``picture`` long (zero beyond it) at the shifts
    ``first`` to ``first + shifts - 1`` that put some of the impulse in the picture.

    ``picture + impulse - 1`` does for any shifts. A window of shifts that straddles the
    picture needs less: the samples the impulse reads, ``first`` to ``first + shifts +
    impulse - 2``, must only not wrap onto the picture, which takes a length of the larger
    of how far they reach past the picture's start and how far before its end (the
    translation search's window, as wide as the picture and centred on the model, needs
    about two thirds as much along each axis). The impulse is then folded round the
    length when longer (:func:`_folded`).
    """
    reach = max(first + shifts + impulse - 1, picture - first, picture, shifts)
    return min(picture + impulse - 1, reach)


def _impulse_spectrum(impulse: np.ndarray, size: tuple[int, int], nonzero: int) -> np.ndarray:
    """Give the DFT of ``size`` of ``impulse`` (h, w) folded round it, whose first
    ``nonzero`` rows alone are not zero."""
    return cv2.dft(_padded(_folded(impulse, size), size), nonzeroRows=nonzero)


def _folded(picture: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Give ``picture`` (h, w) summed round a circle of ``size`` (rows, cols) where longer,
    for circular correlation of that size (pixel p lands on p mod size)."""
    h, w = picture.shape
    if h <= size[0] and w <= size[1]:
        return picture
    out = np.zeros((min(h, size[0]), min(w, size[1])), np.float32)
    for y in range(0, h, size[0]):
        for x in range(0, w, size[1]):
            block = picture[y : y + size[0], x : x + size[1]]
            out[: block.shape[0], : block.shape[1]] += block
    return out


def _padded(picture: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Give ``picture`` (h, w) float32 in the top left of zeros of ``size`` (rows, cols)."""
    out = np.zeros(size, np.float32)
    out[: picture.shape[0], : picture.shape[1]] = picture
    return out


def _shift_search(
    camera: Camera, pose: Rigid3, model: _Model, spectra: _Spectra, min_inside: float = 0.3,
    max_shift: float = 0.5,
) -> tuple[list[Rigid3], float]:  # fmt: skip
    """Give ``pose`` turned, and moved, so that its edge model best matches the maps of
    ``spectra`` (along-axis features, others) in image translation, with the match's
    cost.

    The best image shift is read two ways: the camera turned (a gimbal error) and the
    camera moved parallel to the image at the model's median depth (a GNSS error);
    ``[pose]`` alone when nothing matches.

    Every shift is scored at once (OpenCV's DFT correlation, several times faster than
    scipy's, with the maps' transforms shared by all starts); the cost is the mean capped
    distance over the model points.
    """
    cap = spectra.cap
    uv = _project(camera, pose, model.points_m, reach=1.4)
    h, w = spectra.maps.shape[1:]
    ok = (uv[:, 0] > -w / 2) & (uv[:, 0] < 1.5 * w) & (uv[:, 1] > -h / 2) & (uv[:, 1] < 1.5 * h)
    if ok.sum() < 10:
        return [pose], float(cap)
    pts = np.round(uv[ok]).astype(int)
    origin = pts.min(axis=0)
    pts -= origin
    size = pts.max(axis=0) + 1
    # One impulse picture per map: along-axis points against along-axis features.
    # (Counted by bincount, whole numbers as np.add.at's, at a fraction of its cost.)
    box = (2, int(size[1]), int(size[0]))
    flat = np.ravel_multi_index((np.where(model.along[ok], 0, 1), pts[:, 1], pts[:, 0]), box)
    impulses = np.bincount(flat, minlength=int(np.prod(box))).astype(np.float32).reshape(box)
    # Cost of shift d = sum over points of dist[p + d], for shifts up to max_shift of the
    # picture (the prior is good to a third of it): the correlation covers the model's
    # box grown by that much (the window), the maps at the cap outside the picture.
    mx, my = int(max_shift * w), int(max_shift * h)
    x0, y0 = int(origin[0]) - mx, int(origin[1]) - my
    xa, xb = max(x0, 0), min(x0 + int(size[0]) + 2 * mx, w)
    ya, yb = max(y0, 0), min(y0 + int(size[1]) + 2 * my, h)
    total = spectra.correlate(impulses, (y0, x0), (2 * my + 1, 2 * mx + 1))
    impulse = impulses.sum(axis=0)
    # Only points inside the picture are scored, by their mean distance: a plain sum
    # favours shifts that crowd the model's dense far end into the picture (clutter
    # there is close to any point), and carries a long collector off along itself.
    count = _box_count(impulse, (ya - y0, yb - y0), (xa - x0, xb - x0), total.shape)
    n = float(impulse.sum())
    mean = (total - cap * (n - count)) / np.maximum(count, 1.0)
    if count.max() <= 0:
        return [pose], float(cap)
    mean[count < min_inside * count.max()] = np.inf
    iy, ix = np.unravel_index(np.argmin(mean), mean.shape)
    du = ix - mx
    dv = iy - my
    # Turn the camera so that the image moves by (du, dv) at the principal point.
    rot = Rigid3.from_rotvec(np.array([-dv / camera.fy, du / camera.fx, 0.0]), np.zeros(3))
    turned = Rigid3(rot.rotation, np.zeros(3)) * pose
    # The same image shift is a drone off its GNSS position as well: moved parallel to the
    # image at the trough's depth, the rim and the vertex shift by different amounts.
    depth = float(np.median(pose.apply(model.points_m[ok])[:, 2]))
    moved = Rigid3(np.eye(3), np.array([du / camera.fx, dv / camera.fy, 0.0]) * depth) * pose
    return [turned, moved], float(mean[iy, ix])


def _starts(prior: Rigid3, model: _Model, config: CoarseConfig) -> list[Rigid3]:
    """Give the prior turned about the optical axis and moved along it (the FFT search
    covers image translation only; heading and height errors change the picture's scale
    and rotation), nearest the prior first."""
    depth = float(np.median(prior.apply(model.points_m)[:, 2]))
    reach = config.depth_sigmas * config.prior_sigma_m
    # Scales of the picture from the camera moved back by ``reach`` to moved in by it (at
    # most to twice or half the depth), in even steps of log scale.
    lo = np.log(depth / min(depth + reach, 2.0 * depth)) / np.log(config.scale_step)
    hi = np.log(depth / max(depth - reach, 0.5 * depth)) / np.log(config.scale_step)
    steps = sorted(range(round(lo), round(hi) + 1), key=abs)
    out = []
    for k in steps:
        move = Rigid3(np.eye(3), np.array([0.0, 0.0, depth * (config.scale_step**-k - 1.0)]))
        for roll in sorted(config.roll_deg, key=abs):
            turn = Rigid3.from_rotvec(np.array([0.0, 0.0, np.radians(roll)]), np.zeros(3))
            out.append(move * turn * prior)
    return out


def _apart_px(camera: Camera, a: Rigid3, b: Rigid3, model: _Model) -> float:
    """Give the median distance (px) between the model points drawn from ``a`` and ``b``,
    over those ``a`` puts in the picture (infinite when there are none)."""
    uv_a = _project(camera, a, model.points_m)
    uv_b = _project(camera, b, model.points_m)
    shown = _inside(uv_a, camera.width, camera.height)
    if not shown.any():
        return float("inf")
    return float(np.median(np.linalg.norm(uv_a[shown] - uv_b[shown], axis=1)))


def _prior_cost(pose: Rigid3, prior: Rigid3, config: CoarseConfig) -> float:
    """Give what ``pose`` pays (px) for its camera centre's distance from the prior's."""
    off = np.linalg.norm(pose.centre() - prior.centre()) / config.prior_sigma_m
    return config.prior_weight_px * float(off) ** 2


@dataclass
class _Search:
    """The pictures, models and cameras of one coarse search, and its refined poses."""

    prior: Rigid3
    config: CoarseConfig
    model: _Model
    quick_model: _Model
    cam_r: Camera  # of the reduced image
    dmap: _DistanceMap  # ... its maps
    cam_h: Camera  # of the translation search's picture
    half: _DistanceMap  # ... its maps
    spectra: _Spectra  # ... and their transforms, for the translation search
    scale: float  # its pixels per reduced pixel
    refined: list[tuple[Rigid3, Rigid3, float]]  # start, refined pose, cost (px)

    @classmethod
    def on(
        cls, prior: Rigid3, config: CoarseConfig, model: _Model, quick_model: _Model,
        cam_r: Camera, cam_h: Camera, scale: float, dist: np.ndarray,
    ) -> _Search:  # fmt: skip
        """Give the search of the reduced picture's distance maps ``dist`` (2, h, w), the
        translation search's picture ``scale`` of it (camera ``cam_h``), no pose refined
        yet."""
        half = np.stack([
            cv2.resize(d, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA) for d in dist
        ])  # fmt: skip
        return cls(
            prior, config, model, quick_model, cam_r, _DistanceMap(dist), cam_h,
            _DistanceMap(half * scale), _Spectra(half * scale, config.wide_cap_px * scale),
            scale, [],
        )  # fmt: skip

    def quick(self, starts: list[Rigid3]) -> list[tuple[float, Rigid3]]:
        """Give every translation reading of ``starts`` refined quickly on the search's
        picture, with its cost (reduced px, with the prior's term)."""
        cap = self.config.wide_cap_px * self.scale
        readings = [
            reading
            for start in starts
            for reading in _shift_search(self.cam_h, start, self.model, self.spectra)[0]
        ]
        refined = _refine_many(
            self.cam_h, readings, self.quick_model, self.half, cap, self.config.quick_steps
        )
        return [
            (cost / self.scale + _prior_cost(pose, self.prior, self.config), pose)
            for pose, cost in refined
        ]

    def refine(self, start: Rigid3) -> tuple[Rigid3, float] | None:
        """Give ``start`` refined on the reduced image with its cost (px); None when a
        start already refined lies in the same basin."""
        if any(
            _apart_px(self.cam_r, start, seen, self.model) < self.config.same_px
            for seen, _, _ in self.refined
        ):
            return None
        pose, cost = _refine(self.cam_r, start, self.model, self.dmap, self.config.cap_px)
        self.refined.append((start, pose, cost))
        return pose, cost

    def share(self, pose: Rigid3) -> float:
        """Give the share of the model points in the picture that lie on their features."""
        uv = _project(self.cam_r, pose, self.model.points_m)
        inside = _inside(uv, *self.dmap.size)
        if not inside.any():
            return 0.0
        dist = self.dmap.sample(uv[inside], self.model.along[inside], self.config.cap_px)
        return float(np.mean(dist[:, 0] < self.config.on_edge_px))


def coarse_pose(
    reduced: np.ndarray,
    factor: float,
    camera: Camera,
    design: TroughDesign,
    prior: Rigid3,
    config: CoarseConfig = CoarseConfig(),
) -> CoarsePose:
    """Give the camera pose that lines the design's facet edges up with the image's.

    Parameters
    ----------
    reduced : (h, w) uint8 ndarray
        The grey image reduced by ``factor``.
    factor : float
        Reduced pixels per full-resolution pixel (detect.preprocess.GreyImage.factor).
    camera : Camera
        Of the full-resolution image.
    design : TroughDesign
        Whose facet edges are matched.
    prior : Rigid3
        ``cam_from_world`` from the drone.
    config : CoarseConfig

    Returns
    -------
    CoarsePose
        ``cam_from_world``, possibly a whole number of columns off along the trough, and
        its cost (mean capped distance of the model points in the picture, reduced px);
        ``pose`` None with a message when no start shows the model.
    """
    cam_r = camera.scaled(factor)
    # The trough axis's vanishing point from the prior: its few degrees off turn the
    # axis's direction in the picture by about as much, well inside the tolerance.
    vanishing = cam_r.matrix() @ prior.rotation[:, 1]
    dist = edge_distance_map(reduced, config.wide_cap_px, vanishing, config.along_tol_deg)
    # The translation search, and a quick refinement of each of its readings, run on a
    # picture about 250 px long (at most half the reduced one): several times cheaper, and
    # the wide cap gives it a basin a rotated or rescaled model still falls into.
    sf = min(0.5, config.search_px / max(reduced.shape))
    search = _Search.on(
        prior, config, _Model.of(design, config.points_per_edge),
        _Model.of(design, config.quick_points_per_edge), cam_r, camera.scaled(factor * sf), sf,
        dist,
    )  # fmt: skip
    starts = _starts(prior, search.model, config)
    # The prior's own scale first (every turn): when its best fit lies on the image's
    # edges, the rest of the search is not needed (most views of a good prior).
    first = len(config.roll_deg)
    quick = sorted(search.quick(starts[:first]), key=lambda r: r[0])
    if quick:
        refined = search.refine(quick[0][1])
        if refined is not None and search.share(refined[0]) >= config.confident_share:
            return CoarsePose(refined[0], refined[1], "", search)
    # The grid repeats along the trough: which column offset is right is decided later,
    # from sub-pixel corners (recon.column_check), not from this coarse edge match.
    return _best(search, quick + search.quick(starts[first:]))


def _best(search: _Search, quick: list[tuple[float, Rigid3]], since: int = 0) -> CoarsePose:
    """Give the best of the quick fits ``quick`` refined on the reduced picture (those in
    a basin already refined are not again), by its cost with the prior's term, among the
    poses the search has refined from the ``since``-th on."""
    for _, start in sorted(quick, key=lambda r: r[0])[: search.config.refine_best]:
        search.refine(start)
    scored = [
        (cost + _prior_cost(pose, search.prior, search.config), pose, cost)
        for _, pose, cost in search.refined[since:]
        if np.isfinite(cost)
    ]
    if not scored:
        return CoarsePose(None, float("inf"), "no start for the coarse search")
    _, pose, cost = min(scored, key=lambda r: r[0])
    return CoarsePose(pose, cost, "", search)


def without(search: _Search, hidden: np.ndarray) -> _Search:
    """Give the coarse search's pictures and maps with the features where ``hidden``
    (h, w) bool of the reduced picture holds taken out, and no pose refined on them yet
    (recon.other_rows looks for another collector row so, the row found hidden: a
    translation search that saw it would go back to it)."""
    config = search.config
    dist = np.empty_like(search.dmap.maps)
    for k, features in enumerate(search.dmap.maps == 0):
        row, col = np.nonzero(features & ~hidden)
        _capped_distance(hidden.shape, row, col, config.wide_cap_px, dist[k])
    return _Search.on(
        search.prior, config, search.model, search.quick_model, search.cam_r, search.cam_h,
        search.scale, dist,
    )  # fmt: skip


def pose_from(search: _Search, starts: list[Rigid3]) -> CoarsePose:
    """Give the best of ``starts`` found as the coarse search finds its own: every
    translation reading of each start quickly refined, the best few refined on the
    reduced picture, by their cost with the prior's term; no pose where each falls in a
    basin the search had refined before."""
    return _best(search, search.quick(starts), since=len(search.refined))
