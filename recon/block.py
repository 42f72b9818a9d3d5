"""The reconstruction loop: poses by PnP, triangulate, adjust, add images, repeat.

Pure: a camera, tracks, starting poses and known points in; a :class:`BundleResult` out.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from typing import ClassVar

import numpy as np

from detect.settings import FromTable
from recon.bundle import BundleConfig, BundleResult, bundle_adjust, with_covariance
from recon.camera import Camera
from recon.tracks import Tracks
from recon.transforms import Rigid3
from recon.triangulate import TriangulationConfig, poses_by_pnp, triangulate_tracks
from recon.weak_links import WeakLinkConfig

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class BlockConfig(FromTable):
    """Options of :func:`reconstruct_block`."""

    TABLE: ClassVar[str] = "block config"

    first_gate_px: float = 40.0  # triangulation gate with starting poses (coarse)
    pnp_min_points: int = 6  # known points an image needs for PnP
    pnp_ransac_px: float = 8.0  # PnP RANSAC threshold
    max_rounds: int = 6  # add-images-and-readjust rounds
    triangulation: TriangulationConfig = field(default_factory=TriangulationConfig)
    bundle: BundleConfig = field(default_factory=BundleConfig)
    weak_links: WeakLinkConfig = field(default_factory=WeakLinkConfig)  # parts barely tied


def reconstruct_block(
    camera: Camera,
    tracks: Tracks,
    cams_from_world: list[Rigid3 | None] | None = None,
    known_points_world: np.ndarray | None = None,
    config: BlockConfig | None = None,
) -> BundleResult:
    """Give the adjusted block of every image and point the observations can reach.

    Parameters
    ----------
    camera : Camera
    tracks : Tracks
    cams_from_world : list of Rigid3 or None, optional
        Starting poses (priors); None entries, or no list, are found by PnP.
    known_points_world : (P, 3) ndarray, optional
        Approximate positions of some track points (design corners, surveyed markers);
        NaN where unknown. An image seeing ``pnp_min_points`` of them gets its starting
        pose from PnP (ahead of a prior, which is coarser).
    config : BlockConfig, optional

    Returns
    -------
    BundleResult
        ``success=False`` with a reason when no two images can be posed, or the final
        adjustment is degenerate.
    """
    config = config or BlockConfig()
    poses = list(cams_from_world) if cams_from_world is not None else [None] * tracks.n_images
    if known_points_world is not None:
        known_points_world = np.asarray(known_points_world, float).reshape(tracks.n_points, 3)
        known = np.all(np.isfinite(known_points_world), axis=1)
        pnp = poses_by_pnp(
            camera, tracks, known_points_world, known,
            min_points=config.pnp_min_points, ransac_px=config.pnp_ransac_px,
        )  # fmt: skip
        poses = [p if p is not None else q for p, q in zip(pnp, poses, strict=True)]
    log.info("starting poses for %d of %d images", sum(p is not None for p in poses), len(poses))
    gate = replace(config.triangulation, max_reprojection_px=config.first_gate_px)
    result = BundleResult(False, "no round ran")
    # the covariance (a dense inverse of the reduced system) of the last round only
    per_round = replace(config.bundle, covariance=False)
    tri = triangulate_tracks(camera, tracks, poses, gate)
    for round_ in range(config.max_rounds):
        if tri.valid.sum() < 3:
            return BundleResult(False, f"only {int(tri.valid.sum())} points triangulated")
        result = bundle_adjust(
            camera, tracks, poses, tri.points_world, per_round, observation_mask=tri.inlier
        )
        if not result.success:
            return result
        camera, gate = result.camera, config.triangulation
        new = poses_by_pnp(
            camera, tracks, result.points_world, result.point_valid,
            min_points=config.pnp_min_points, ransac_px=config.pnp_ransac_px,
        )  # fmt: skip
        added = [
            p is None and q is not None for p, q in zip(result.cams_from_world, new, strict=True)
        ]
        poses, replaced = _better_poses(camera, tracks, result, new, gate.max_reprojection_px)
        used, tri = tri.inlier, triangulate_tracks(camera, tracks, poses, gate)
        log.info(
            "round %d: %d images added, %d re-posed, %d points, %d observations gated in",
            round_ + 1, sum(added), replaced, int(tri.valid.sum()), int(tri.inlier.sum()),
        )  # fmt: skip
        # Done when another round would start from the same observations. An image
        # posed by PnP in the previous round had its observations gated against that
        # rough pose: the next round's gate, on the adjusted pose, admits the ones that
        # fit (on the ArUco scene, 8 observations of one image, and 0.25 mm RMS).
        if not any(added) and replaced == 0 and np.array_equal(tri.inlier, used):
            break
    return with_covariance(tracks, result, config.bundle)


def _better_poses(
    camera: Camera,
    tracks: Tracks,
    result: BundleResult,
    candidates: list[Rigid3 | None],
    gate_px: float,
) -> tuple[list[Rigid3 | None], int]:
    """Give per image the adjusted pose or the PnP candidate, whichever fits more points.

    An image posed wrongly early on (PnP on a few rough points) keeps only the few
    observations that agree with its wrong pose; a fresh PnP on the adjusted points
    recovers it. Gives the poses and how many adjusted poses were replaced.
    """
    points = result.points_world
    poses: list[Rigid3 | None] = []
    replaced = 0
    by_image = tracks.by_image()
    for i, (old, new) in enumerate(zip(result.cams_from_world, candidates, strict=True)):
        if old is None or new is None:
            poses.append(old if old is not None else new)
            continue
        obs = by_image[i]
        sel = obs[result.point_valid[tracks.point_index[obs]]]
        pts, uv = points[tracks.point_index[sel]], tracks.uv_px[sel]
        fits = [
            int(np.sum(np.linalg.norm(camera.project_world(pts, p) - uv, axis=1) < gate_px))
            for p in (old, new)
        ]
        if fits[1] > 1.2 * fits[0] + 2:
            poses.append(new)
            replaced += 1
        else:
            poses.append(old)
    return poses, replaced
