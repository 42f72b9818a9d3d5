"""From observations to corners in the trough frame: tracks, block adjustment, frame fit."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace

import numpy as np

from detect.observations import Observations
from recon.block import BlockConfig, reconstruct_block
from recon.bundle import BundleResult, bundle_adjust
from recon.camera import Camera
from recon.colmap_model import colmap_check
from recon.design import TroughDesign
from recon.frame_fit import FrameFit, fit_frame, transform_covariance
from recon.gap_pairs import GapPairConfig, refine_gap_pairs
from recon.reconstruction import Reconstruction, sigma_mm
from recon.tracks import Tracks, tracks_from_observations
from recon.transforms import Rigid3, Sim3
from recon.triangulate import triangulate_tracks
from recon.weak_links import PartLink, part_links

log = logging.getLogger(__name__)

MAX_FRAME_OUTLIERS = 0.05  # share of the corners the frame fit may reject before a warning


class ReconstructionError(Exception):
    """The flight could not be reconstructed; the message says why, for a user."""


@dataclass(frozen=True)
class PipelineConfig:
    """Options of :func:`reconstruct_from_observations`."""

    block: BlockConfig = field(default_factory=BlockConfig)
    colmap_check: bool = True  # adjust the same problem with pycolmap and compare
    gaps: GapPairConfig = field(default_factory=GapPairConfig)  # corners across narrow gaps


def design_points(design: TroughDesign, tracks: Tracks) -> np.ndarray:
    """Give the design position (P, 3) of every track point; NaN for ids not in the design."""
    keys = tracks.point_keys
    out = np.full((len(keys), 3), np.nan)
    ok = (
        (keys[:, 0] >= 0)
        & (keys[:, 0] < design.n_rows)
        & (keys[:, 1] >= 0)
        & (keys[:, 1] < design.n_cols)
        & (keys[:, 2] >= 0)
        & (keys[:, 2] < 4)
    )
    corners = design.corners_m()
    out[ok] = corners[keys[ok, 0], keys[ok, 1], keys[ok, 2]]
    return out


def cam_from_trough(cam_from_recon: Rigid3, trough_from_recon: Sim3) -> Rigid3:
    """Give a camera's metric pose in the trough frame from its pose in the adjusted frame."""
    rotation = cam_from_recon.rotation @ trough_from_recon.rotation.T
    translation = (
        trough_from_recon.scale * cam_from_recon.translation
        - rotation @ trough_from_recon.translation
    )
    return Rigid3(rotation, translation)


def reconstruct_from_observations(
    observations: Observations,
    camera: Camera,
    design: TroughDesign,
    priors: dict[str, Rigid3] | None = None,
    config: PipelineConfig | None = None,
) -> Reconstruction:
    """Give the reconstructed corners of a flight, in the design's trough frame.

    Parameters
    ----------
    observations : Observations
        Facet corners found in the images (raw pixels).
    camera : Camera
    design : TroughDesign
        Fixes the frame and the scale (robust similarity fit of the corners to it).
    priors : dict, optional
        ``cam_from_trough`` pose priors by image name (coarse: GNSS and gimbal).
    config : PipelineConfig, optional

    Raises
    ------
    ReconstructionError
        When no block can be adjusted (too few images, no overlap, degenerate geometry).
    """
    config = config or PipelineConfig()
    if len(observations) == 0:
        raise ReconstructionError("no facet corners were observed in any image")
    in_design = (
        (observations.row >= 0)
        & (observations.row < design.n_rows)
        & (observations.col >= 0)
        & (observations.col < design.n_cols)
        & (observations.corner >= 0)
        & (observations.corner < 4)
    )
    if not np.all(in_design):
        log.warning(
            "%d observations name corners the design lacks: ignored", int(np.sum(~in_design))
        )
        observations = observations.subset(in_design)
        if len(observations) == 0:
            raise ReconstructionError("no observed corner is one of the design's")
    tracks = tracks_from_observations(observations)
    known = design_points(design, tracks)
    poses = [None if priors is None else priors.get(name) for name in tracks.image_names]
    tracks, result, frame, links = _adjust_linked(camera, tracks, poses, known, config)
    sim = frame.trough_from_recon
    used = int(np.sum(np.isfinite(frame.residuals_m)))
    if frame.outliers > max(MAX_FRAME_OUTLIERS * used, 4):
        # a few facets far off the design are findings; a fifth of the corners at once
        # was how a folded block looked before recon.weak_links (68 of 328)
        log.warning(
            "the frame fit took %d of %d corners as outliers, far from the design: a part "
            "of the block folded against the rest, or facets badly off",
            frame.outliers, used,
        )  # fmt: skip
    points_trough = np.full((tracks.n_points, 3), np.nan)
    points_trough[result.point_valid] = sim.apply(result.points_world[result.point_valid])
    cov = np.full((tracks.n_points, 3, 3), np.nan)
    if result.point_covariance_m2 is not None:
        cov = transform_covariance(result.point_covariance_m2, sim)
    views = np.bincount(tracks.point_index[result.inlier], minlength=tracks.n_points)

    shape = (design.n_rows, design.n_cols, 4)
    corners = np.full((*shape, 3), np.nan)
    corner_cov = np.full((*shape, 3, 3), np.nan)
    corner_views = np.zeros(shape, int)
    r, c, k = tracks.point_keys.T
    corners[r, c, k] = points_trough
    corner_cov[r, c, k] = cov
    corner_views[r, c, k] = views

    by_name = dict(zip(tracks.image_names, result.cams_from_world, strict=True))
    poses_trough = tuple(
        None if by_name.get(n) is None else cam_from_trough(by_name[n], sim)
        for n in observations.image_names
    )
    # Residuals and inliers per observation, in the order given.
    residuals = np.full((len(observations), 2), np.nan)
    inlier = np.zeros(len(observations), bool)
    residuals[tracks.observation_index] = result.residuals_px
    inlier[tracks.observation_index] = result.inlier
    # The adjustment's weights of its last pass (plain least squares), 0 where not kept.
    weight = np.zeros(len(observations))
    weight[tracks.observation_index] = np.where(result.inlier, tracks.weight, 0.0)
    gaps = refine_gap_pairs(
        result.camera,
        poses_trough,
        observations,
        weight,
        corners,
        corner_cov,
        design.corners_m(),
        result.variance_factor,
        config.gaps,
    )
    corners, corner_cov = gaps.corners_m, gaps.cov_m2
    sigma_mm = _corner_sigmas_mm(corner_cov, config.block.weak_links.max_sigma_mm)
    stats = {
        "corner_sigma_mm": sigma_mm,
        "bundle": {
            "message": result.message,
            "cost": result.cost,
            "variance_factor": result.variance_factor,
            "evaluations": result.nfev,
            "time_s": result.time_s,
            "observations": len(tracks),
            "inliers": int(result.inlier.sum()),
        },
        "frame_fit": {
            "message": frame.message,
            "scale": sim.scale,
            "rms_mm": 1e3 * frame.rms_m,
            "outliers": frame.outliers,
        },
        "weak_links": links.stats(tracks.image_names),
        "gaps": {
            "pairs": gaps.pairs,
            "corners_solved_again": int(gaps.refined.sum()),
            "chains": gaps.chains,
            "chains_without_anchor": gaps.chains_unanchored,
        },
    }
    if config.colmap_check:
        stats["colmap_check"] = _colmap_check(camera, tracks, result, known, config, sim.scale)

    left_out = links.left_out_reasons(tracks.image_names)
    skipped = [
        {
            "image": name,
            "reason": left_out.get(
                name, "not posed: too few corners tied to the rest of the flight"
            ),
        }
        for name, pose in zip(observations.image_names, poses_trough, strict=True)
        if pose is None
    ]
    return Reconstruction(
        design=design,
        corners_trough_m=corners,
        corner_cov_trough_m2=corner_cov,
        corner_views=corner_views,
        camera=result.camera,
        image_names=observations.image_names,
        cams_from_trough=poses_trough,
        observations=observations,
        residuals_px=residuals,
        inlier=inlier,
        reprojection_rms_px=result.reprojection_rms_px,
        stats=stats,
        skipped_images=skipped,
    )


def _corner_sigmas_mm(cov_m2: np.ndarray, limit_mm: float) -> dict:
    """Give the median and largest corner sigma (mm) of (R, C, 4, 3, 3) covariances.

    The weak-link test looks at the pieces the view graph falls into; a weakness it has
    no piece for (a link of many corners along one line) still shows here, as corners
    far less sure than the rest: warned about beyond ``limit_mm``. Not relative to the
    median: in the gauge of all the points a weak part inflates every sigma (the folded
    lawnmower end, kept: median 32 mm, 186 mm at most; the whole flight at 0.3 px of
    noise: median 1.8 mm, 4.4 mm at most).
    """
    sigma = sigma_mm(cov_m2).reshape(-1)
    sigma = sigma[np.isfinite(sigma)]
    if len(sigma) == 0:
        return {"median": None, "max": None, "beyond_limit": 0}
    beyond = int(np.sum(sigma > limit_mm))
    if beyond:
        log.warning(
            "%d corners are placed to worse than %.1f mm (1 sigma, up to %.1f mm, median "
            "%.1f mm): a part of the block weakly tied to the rest, or noisy corners",
            beyond, limit_mm, sigma.max(), np.median(sigma),
        )  # fmt: skip
    return {"median": float(np.median(sigma)), "max": float(sigma.max()), "beyond_limit": beyond}


@dataclass(frozen=True)
class _Links:
    """The weak-link tests of :func:`_adjust_linked`: the parts left out, the last test."""

    left_out: tuple[PartLink, ...]  # in the order left out
    tested: tuple[PartLink, ...]  # every candidate part of the final block, worst first
    enabled: bool

    def stats(self, image_names: tuple[str, ...]) -> dict:
        """Give report.json's ``weak_links``: what was left out, what the design placed."""
        kept = [p.as_dict(image_names) for p in self.tested]
        return {
            "tested": self.enabled,
            "parts_tested": len(self.tested),
            "left_out": [p.as_dict(image_names) for p in self.left_out],
            "weakly_linked_kept": [p for p in kept if p["weak"]],
            # the data fix these but for a scale about one image's centre: it stays the
            # design's, where the start (PnP on the design's corners) put it
            "scale_from_design": [p for p in kept if p["verdict"] == "scale_from_design"],
            "worst_kept": kept[0] if kept else None,
        }

    def left_out_reasons(self, image_names: tuple[str, ...]) -> dict[str, str]:
        """Give the skipped-image reason of every image left out, by name."""
        out = {}
        for part in self.left_out:
            reason = (
                f"weakly linked: with {len(part.images) - 1} other image(s) it shares "
                f"{part.shared_points} corners with the rest of the flight, which fix its "
                f"place only to {_mm(part.sigma_mm)} (1 sigma, rotation "
                f"{_mrad(part.sigma_rotation_mrad)}); left out rather than measured"
            )
            out.update({image_names[i]: reason for i in part.images})
        return out


def _mm(value: float) -> str:
    return "unbounded" if not np.isfinite(value) else f"{value:.1f} mm"


def _mrad(value: float) -> str:
    return "unbounded" if not np.isfinite(value) else f"{value:.2f} mrad"


def _adjust_linked(
    camera: Camera,
    tracks: Tracks,
    poses: list[Rigid3 | None],
    known: np.ndarray,
    config: PipelineConfig,
) -> tuple[Tracks, BundleResult, FrameFit, _Links]:
    """Give the adjusted block and its frame fit, weakly linked parts left out.

    A part of the block the data do not place against the rest (see recon.weak_links)
    comes out of the adjustment wherever the noise puts it: on a lawnmower flight
    with two images left out, three images folded 28 mrad against the rest, 52 mm RMS
    at the corners, and the frame fit took the fold as 68 outliers. Such a part's
    images are left out and the rest adjusted again (``leave_out``), or only reported.

    Returns
    -------
    tracks : Tracks
        Without the observations of the images left out.
    result : BundleResult
    frame : FrameFit
    links : _Links
    """
    wl = config.block.weak_links
    left_out: list[PartLink] = []
    previous = None
    while True:  # ends: each pass leaves out a part, at most max_left_out of them
        result = reconstruct_block(camera, tracks, poses, known, config.block)
        frame = fit_frame(result.points_world, known) if result.success else None
        if previous is not None and not (result.success and frame.success):
            # what is left does not stand alone: the part stays in, reported, not measured
            names = ", ".join(tracks.image_names[i] for i in left_out[-1].images)
            log.warning("without images %s the rest does not stand alone: kept", names)
            tracks, result, frame, tested = previous
            return tracks, result, frame, _Links(tuple(left_out[:-1]), tuple(tested), True)
        if not result.success:
            raise ReconstructionError(result.message)
        if not frame.success:
            raise ReconstructionError(f"frame fit to the design failed: {frame.message}")
        if not wl.enabled:
            return tracks, result, frame, _Links(tuple(left_out), (), False)
        tested = part_links(tracks, result, config.block.bundle, frame.trough_from_recon.scale, wl)
        weak = [p for p in tested if p.weak]
        for part in weak:
            log.warning(
                "images %s are weakly linked to the rest of the flight: %d shared corners "
                "fix the %d corners they see to %s (1 sigma), their rotation to %s%s",
                ", ".join(tracks.image_names[i] for i in part.images), part.shared_points,
                part.own_points + part.shared_points, _mm(part.sigma_mm),
                _mrad(part.sigma_rotation_mrad),
                "; left out" if wl.leave_out and part is weak[0] else "",
            )  # fmt: skip
        if not weak or not wl.leave_out or len(left_out) >= wl.max_left_out:
            for part in (p for p in tested if p.verdict == "scale_from_design"):
                log.warning(
                    "images %s are tied to the rest through one image: the data do not "
                    "fix their scale about its centre (%s at their corners), the design does",
                    ", ".join(tracks.image_names[i] for i in part.images),
                    _mm(part.sigma_with_scale_mm),
                )
            return tracks, result, frame, _Links(tuple(left_out), tuple(tested), True)
        # the worst part only: without it, another part's link may be another one
        left_out.append(weak[0])
        previous = (tracks, result, frame, tested)
        tracks = tracks.subset(~np.isin(tracks.image_index, weak[0].images))


def _colmap_check(camera, tracks, result, known, config, scale) -> dict:
    """Adjust the final problem again from its starting state, with ours and with pycolmap.

    The start is the adjusted poses with the points triangulated afresh from them after a
    perturbation, so that both adjusters have work to do on exactly the same problem.
    """
    try:
        # pycolmap is given no weights: adjust our side unweighted too.
        tracks = replace(tracks, weight=np.ones(len(tracks)))
        rng = np.random.default_rng(0)
        start_poses = [
            None
            if p is None
            else Rigid3.from_rotvec(rng.normal(0, 2e-3, 3), rng.normal(0, 0.01, 3)) * p
            for p in result.cams_from_world
        ]
        gate = replace(config.block.triangulation, max_reprojection_px=config.block.first_gate_px)
        tri = triangulate_tracks(result.camera, tracks, start_poses, gate)
        mask = result.inlier & tri.inlier
        # pycolmap's adjuster has no robust loss here: compare plain least squares on the
        # inliers that ours kept.
        plain = replace(
            config.block.bundle, robust_loss="linear", outlier_rounds=0, covariance=False
        )
        ours = bundle_adjust(
            result.camera, tracks, start_poses, tri.points_world, plain, observation_mask=mask
        )
        return colmap_check(tracks, start_poses, tri.points_world, ours, metres_per_unit=scale)
    except Exception as exc:  # a check must never sink the run it checks
        log.warning("pycolmap check failed: %s", exc)
        return {"success": False, "reason": str(exc)}
