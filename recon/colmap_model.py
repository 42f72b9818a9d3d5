"""The same block in pycolmap: an independent bundle adjustment (Ceres), and COLMAP text files.

COLMAP puts pixel centres at +0.5 (the image's top-left corner is (0, 0)); troughscan puts
them at integers. Every pixel and principal point crossing this module is shifted by 0.5.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np
import pycolmap

from recon.bundle import BundleResult
from recon.camera import Camera
from recon.tracks import Tracks
from recon.transforms import Rigid3, umeyama

log = logging.getLogger(__name__)

_HALF = 0.5  # COLMAP pixel = troughscan pixel + 0.5


def colmap_camera_params(camera: Camera) -> tuple[str, list[float]]:
    """Give COLMAP's model name and parameter list of ``camera`` (OPENCV, or FULL_OPENCV)."""
    base = [camera.fx, camera.fy, camera.cx + _HALF, camera.cy + _HALF]
    if camera.k3 == 0.0:
        return "OPENCV", [*base, camera.k1, camera.k2, camera.p1, camera.p2]
    return "FULL_OPENCV", [*base, camera.k1, camera.k2, camera.p1, camera.p2, camera.k3, 0, 0, 0]


def _active(
    tracks: Tracks, poses: list[Rigid3 | None], points: np.ndarray, mask: np.ndarray | None
) -> np.ndarray:
    """Give the observations (N,) bool whose image is posed and point finite (and in mask)."""
    posed = np.array([p is not None for p in poses], bool)
    use = posed[tracks.image_index] & np.all(np.isfinite(points), 1)[tracks.point_index]
    return use if mask is None else use & np.asarray(mask, bool)


def build_reconstruction(
    camera: Camera,
    tracks: Tracks,
    cams_from_world: list[Rigid3 | None],
    points_world: np.ndarray,
    observation_mask: np.ndarray | None = None,
) -> pycolmap.Reconstruction:
    """Give a pycolmap Reconstruction of the block: one camera, images, points2D, tracks.

    Image ids are tracks image index + 1, point3D ids tracks point index + 1.
    """
    use = _active(tracks, cams_from_world, points_world, observation_mask)
    model, params = colmap_camera_params(camera)
    rec = pycolmap.Reconstruction()
    cam = pycolmap.Camera(
        model=model, width=camera.width, height=camera.height, params=params, camera_id=1
    )
    rec.add_camera_with_trivial_rig(cam)
    elements: dict[int, list] = {}
    by_image = tracks.by_image()
    for i, pose in enumerate(cams_from_world):
        sel = by_image[i][use[by_image[i]]]
        if pose is None or len(sel) == 0:
            continue
        points2d = pycolmap.Point2DList([pycolmap.Point2D(uv + _HALF) for uv in tracks.uv_px[sel]])
        image = pycolmap.Image(
            name=tracks.image_names[i], points2D=points2d, camera_id=1, image_id=i + 1
        )
        rigid = pycolmap.Rigid3d(np.hstack([pose.rotation, pose.translation[:, None]]))
        rec.add_image_with_trivial_frame(image, rigid)
        for k, obs in enumerate(sel):
            elements.setdefault(int(tracks.point_index[obs]), []).append((i + 1, k))
    for p, elems in sorted(elements.items()):
        track = pycolmap.Track([pycolmap.TrackElement(i, k) for i, k in elems])
        rec.add_point3D_with_id(p + 1, pycolmap.Point3D(xyz=points_world[p], track=track))
    return rec


def read_back(rec: pycolmap.Reconstruction, tracks: Tracks) -> tuple[list, np.ndarray]:
    """Give (cams_from_world per tracks image, points (P, 3)) of a reconstruction."""
    poses: list[Rigid3 | None] = [None] * tracks.n_images
    for image_id, image in rec.images.items():
        poses[image_id - 1] = Rigid3.from_matrix(image.cam_from_world().matrix())
    points = np.full((tracks.n_points, 3), np.nan)
    for pid, point in rec.points3D.items():
        points[pid - 1] = point.xyz
    return poses, points


def colmap_bundle_adjust(rec: pycolmap.Reconstruction, function_tolerance: float = 1e-10) -> float:
    """Adjust ``rec`` in place with intrinsics fixed and the gauge fixed; give the seconds."""
    options = pycolmap.BundleAdjustmentOptions()
    options.refine_focal_length = False
    options.refine_principal_point = False
    options.refine_extra_params = False
    options.print_summary = False
    options.ceres.solver_options.function_tolerance = function_tolerance
    options.ceres.solver_options.max_num_iterations = 200
    config = pycolmap.BundleAdjustmentConfig()
    for image_id in rec.images:
        config.add_image(image_id)
    config.fix_gauge(pycolmap.BundleAdjustmentGauge.TWO_CAMS_FROM_WORLD)
    start = time.perf_counter()
    pycolmap.create_default_bundle_adjuster(options, config, rec).solve()
    return time.perf_counter() - start


def reprojection_stats(
    camera: Camera, tracks: Tracks, poses: list, points: np.ndarray, mask: np.ndarray
) -> tuple[float, float]:
    """Give (RMS px, 0.5 * sum of squares px^2) over the observations ``mask`` (N,)."""
    sq = []
    by_image = tracks.by_image()
    for i, pose in enumerate(poses):
        sel = by_image[i][mask[by_image[i]]]
        if pose is None or len(sel) == 0:
            continue
        uv = camera.project_world(points[tracks.point_index[sel]], pose)
        sq.append(np.sum((uv - tracks.uv_px[sel]) ** 2, 1))
    sq_all = np.concatenate(sq) if sq else np.zeros(0)
    return float(np.sqrt(np.mean(sq_all))), float(0.5 * np.sum(sq_all))


def colmap_check(
    tracks: Tracks,
    start_cams_from_world: list[Rigid3 | None],
    start_points_world: np.ndarray,
    ours: BundleResult,
    metres_per_unit: float = 1.0,
) -> dict:
    """Give report.json's ``colmap_check``: pycolmap's adjustment of the same problem vs ours.

    pycolmap starts where ours started, on our inlier observations, with our final
    intrinsics held fixed; the two point sets are compared after a similarity fit (the
    gauges differ). Confidence weights are not passed to pycolmap: with unequal weights
    the two optima differ slightly by design.

    Parameters
    ----------
    tracks : Tracks
    start_cams_from_world, start_points_world
        The starting state given to :func:`recon.bundle.bundle_adjust`.
    ours : BundleResult
        A successful result.
    metres_per_unit : float
        Scale of the reconstruction frame (the frame fit's scale), for the mm figure.
    """
    if not ours.success:
        return {"success": False, "reason": f"our adjustment failed: {ours.message}"}
    mask = ours.inlier & ours.point_valid[tracks.point_index]
    rec = build_reconstruction(ours.camera, tracks, start_cams_from_world, start_points_world, mask)
    seconds = colmap_bundle_adjust(rec)
    poses, points = read_back(rec, tracks)
    rms_colmap, cost_colmap = reprojection_stats(ours.camera, tracks, poses, points, mask)
    rms_ours, cost_ours = reprojection_stats(
        ours.camera, tracks, ours.cams_from_world, ours.points_world, mask
    )
    both = ours.point_valid & np.all(np.isfinite(points), 1)
    sim = umeyama(points[both], ours.points_world[both])
    diff = np.linalg.norm(sim.apply(points[both]) - ours.points_world[both], axis=1)
    out = {
        "success": True,
        "observations": int(mask.sum()),
        "points": int(both.sum()),
        "reprojection_rms_px_ours": rms_ours,
        "reprojection_rms_px_colmap": rms_colmap,
        "cost_ours": cost_ours,
        "cost_colmap": cost_colmap,
        "corner_rms_difference_mm": float(1000 * metres_per_unit * np.sqrt(np.mean(diff**2))),
        "time_s_ours": ours.time_s,
        "time_s_colmap": seconds,
    }
    log.info("colmap check: %s", out)
    return out


# ---------------------------------------------------------------------- text model
def _num(value: float) -> str:
    """Give a float as COLMAP's text files want it (round-trip precision)."""
    return f"{float(value):.17g}"


def model_text(
    camera: Camera,
    tracks: Tracks,
    cams_from_world: list[Rigid3 | None],
    points_world: np.ndarray,
    observation_mask: np.ndarray | None = None,
) -> dict[str, str]:
    """Give COLMAP's text model: ``{"cameras.txt": ..., "images.txt": ..., "points3D.txt": ...}``.

    Ids as in :func:`build_reconstruction`; every observation of a point in the model is
    a point2D linked to it.
    """
    use = _active(tracks, cams_from_world, points_world, observation_mask)
    model, params = colmap_camera_params(camera)
    cameras = [
        "# Camera list with one line of data per camera:",
        "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]",
        "# Number of cameras: 1",
        f"1 {model} {camera.width} {camera.height} " + " ".join(_num(v) for v in params),
    ]
    images = [
        "# Image list with two lines of data per image:",
        "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
        "#   POINTS2D[] as (X, Y, POINT3D_ID)",
    ]
    track_of: dict[int, list[str]] = {}
    by_image = tracks.by_image()
    for i, pose in enumerate(cams_from_world):
        sel = by_image[i][use[by_image[i]]]
        if pose is None or len(sel) == 0:
            continue
        q, t = pose.quat_wxyz(), pose.translation
        images.append(
            f"{i + 1} " + " ".join(_num(v) for v in (*q, *t)) + f" 1 {tracks.image_names[i]}"
        )
        cells = []
        for k, obs in enumerate(sel):
            u, v = tracks.uv_px[obs] + _HALF
            pid = int(tracks.point_index[obs]) + 1
            cells.append(f"{_num(u)} {_num(v)} {pid}")
            track_of.setdefault(pid, []).append(f"{i + 1} {k}")
        images.append(" ".join(cells))
    points = [
        "# 3D point list with one line of data per point:",
        "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)",
    ]
    for pid in sorted(track_of):
        x, y, z = points_world[pid - 1]
        points.append(
            f"{pid} {_num(x)} {_num(y)} {_num(z)} 255 255 255 0 " + " ".join(track_of[pid])
        )
    return {
        "cameras.txt": "\n".join(cameras) + "\n",
        "images.txt": "\n".join(images) + "\n",
        "points3D.txt": "\n".join(points) + "\n",
    }


def write_model_text(folder: str | Path, texts: dict[str, str]) -> Path:
    """Write the files of :func:`model_text` into ``folder`` (created); give the folder."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for name, text in texts.items():
        (folder / name).write_text(text)
    return folder
