"""Hand-clicked corners (DESIGN.md ``image,row,col,corner,u,v``): a pose seed and ids as given.

The reference study's first method: a person marks a module's outer corners in each image,
the camera pose follows by PnP against the design, and every other corner is predicted
from it. Clicked ids are the user's word, so the column test that a drone prior needs is
not run; a click is also kept as an observation, ahead of what the detector finds for the
same id.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from detect.observations import Observations, ObservationsFormatError, read_observations_csv
from recon.camera import Camera
from recon.checks import InputError
from recon.design import TroughDesign
from recon.robust_pnp import pose_without_start
from recon.transforms import Rigid3

CLICK_METHOD = "manual"  # the method column of a hand-clicked observation


@dataclass(frozen=True)
class ClickedPose:
    """The pose the clicks of one image give; ``pose`` None with ``message`` saying why."""

    pose: Rigid3 | None
    rms_px: float
    message: str = ""


def read_clicks_csv(path: str | Path, design: TroughDesign) -> dict[str, Observations]:
    """Give hand-clicked corners per image name.

    Raises
    ------
    InputError
        The file is malformed, or names a facet the design does not have (file and line).
    """
    try:
        clicks = read_observations_csv(path, need_confidence=False)
    except ObservationsFormatError as exc:
        raise InputError(str(exc)) from None
    bad = (clicks.row >= design.n_rows) | (clicks.col >= design.n_cols) | (clicks.row < 0)
    bad |= clicks.col < 0
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputError(
            f"{path}: line {i + 2}: facet ({clicks.row[i]}, {clicks.col[i]}) is not in the design"
            f" ({design.n_rows} rows x {design.n_cols} columns)"
        )
    return {name: _of_image(clicks, j) for j, name in enumerate(clicks.image_names)}


def _of_image(obs: Observations, j: int) -> Observations:
    """Give the observations of image ``j`` alone, as an Observations of that one image."""
    m = obs.image_index == j
    return Observations(
        (obs.image_names[j],), np.zeros(int(m.sum()), np.int64), obs.row[m], obs.col[m],
        obs.corner[m], obs.uv_px[m], obs.confidence[m], obs.method[m], obs.sigma_px[m],
    )  # fmt: skip


def pose_from_clicks(
    camera: Camera, design: TroughDesign, clicks: Observations, max_rms_px: float = 5.0
) -> ClickedPose:
    """Give ``cam_from_world`` from the clicked corners of one image, with no start
    (recon.robust_pnp.pose_without_start: a click that missed weighs little).

    Parameters
    ----------
    clicks : Observations
        One image's clicks (raw pixels).
    max_rms_px : float
        A worse fit means the clicks and the design disagree (a wrong id, say).
    """
    n = len(clicks)
    if n < 4:
        return ClickedPose(None, float("inf"), f"{n} clicked corners, a pose needs 4")
    index = (clicks.row * design.n_cols + clicks.col) * 4 + clicks.corner  # corner_index
    points_world = design.corners_m().reshape(-1, 3)[index]
    pose, residual = pose_without_start(camera, points_world, clicks.uv_px, huber_px=2.0)
    if pose is None:
        return ClickedPose(
            None, float("inf"), "no pose fits the clicked corners in front of the camera"
        )
    rms = float(np.sqrt(np.mean(residual**2)))
    if rms > max_rms_px:
        return ClickedPose(
            None, rms,
            f"clicked corners disagree with the design: PnP RMS {rms:.1f} px (a wrong id?)",
        )  # fmt: skip
    return ClickedPose(pose, rms)
