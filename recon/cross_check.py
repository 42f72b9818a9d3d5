"""The two ways into detection checked against each other: prediction against the Hough lattice.

With a pose prior, corners are predicted from the design and measured (recon.detect_image);
the study's second way, the Hough lattice of the gaps labelled against the design with no
prior (recon.no_prior), is independent of the prior and of the column test. Run on the
same image, the lattice's pose is compared with the measured one through every
relabelling the picture cannot tell apart (whole columns, the half turn):

- the same labelling: the two ways agree;
- a relabelling (whole columns, the half turn) that explained the lattice's picture as
  well as its own labelling (one of its tied poses): no word on the ids, which stand as
  the prediction's column test gave them;
- any other relabelling (the lattice saw the collector's end, say, or a module gap that
  only whole modules match): the two ways give the same grid different ids, and one of
  them is wrong. A wrong id being the worst outcome, the image is dropped with both
  readings named;
- no relabelling near: the lattice found some other pose (receiver edges, a partial
  grid), or none at all; that says nothing of the ids, and the result stands as measured.

The lattice search costs 1 to 5 s per 20 MP image (scripts/bench_detect.py's
detect_cross_check), several times the measured detection, so the check is asked for
(``[detection] cross_check``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from detect.preprocess import GreyImage
from recon.camera import Camera
from recon.design import TroughDesign
from recon.lattice_labels import relabellings
from recon.no_prior import NoPriorConfig, NoPriorPose, pose_without_prior
from recon.transforms import Rigid3


@dataclass(frozen=True)
class CrossCheck:
    """What the Hough lattice says of a measured pose.

    Attributes
    ----------
    verdict : str
        ``"agree"`` (the same ids), ``"unchecked"`` (the same grid relabelled in a way the
        lattice's picture does not settle), ``"ids differ"`` or ``"no check"`` (no lattice
        pose, or one of another picture).
    message : str
        For the user: what the lattice found and how it compares.
    distance_px : float
        Median distance between the design corners drawn by the two poses under the
        closest relabelling (full-resolution pixels; NaN without a lattice pose).
    """

    verdict: str
    message: str
    distance_px: float = float("nan")

    @property
    def ids_differ(self) -> bool:
        return self.verdict == "ids differ"


def _distance_px(
    camera: Camera, a: Rigid3, b: Rigid3, points_world: np.ndarray
) -> float:  # fmt: skip
    """Give the median image distance (px) between ``points_world`` drawn by ``a`` and ``b``."""
    cam_a, cam_b = a.apply(points_world), b.apply(points_world)
    seen = camera.in_field_of_view(cam_a) & camera.in_field_of_view(cam_b)
    if not seen.any():
        return float("inf")
    uv_a, uv_b = camera.project(cam_a[seen]), camera.project(cam_b[seen])
    return float(np.median(np.linalg.norm(uv_a - uv_b, axis=1)))


def compare(
    camera: Camera, design: TroughDesign, pose: Rigid3, found: NoPriorPose, agree_px: float,
    points_world: np.ndarray,
) -> CrossCheck:  # fmt: skip
    """Give the verdict on ``pose`` (measured) from the lattice's ``found``.

    Parameters
    ----------
    points_world : (N, 3) ndarray
        The design corners the measured pose sees (trough frame), on which the two poses
        are compared.
    agree_px : float
        Poses drawing the corners closer than this (median) are the same picture.
    """
    if found.pose is None:
        return CrossCheck("no check", f"Hough lattice: no pose ({found.message})")
    candidates = [(found.pose, False, 0), *relabellings(found.pose, design, camera)]
    dist = [_distance_px(camera, pose, p, points_world) for p, _, _ in candidates]
    best = int(np.argmin(dist))
    _, turned, columns = candidates[best]
    if dist[best] > agree_px:
        return CrossCheck(
            "no check",
            f"Hough lattice: a pose {dist[best]:.0f} px from the measured one under every"
            " relabelling (another picture of the gaps): no word on the ids",
            dist[best],
        )
    if not turned and columns == 0:
        return CrossCheck("agree", "Hough lattice: the same ids", dist[best])
    what = ", ".join(
        ([f"by {abs(columns)} column{'s' if abs(columns) != 1 else ''}"] if columns else [])
        + (["half turned"] if turned else [])
    )
    # A relabelling that explained the lattice's picture as well as its own (one of its
    # tied poses) is no word on the ids, neither a confirmation nor a contradiction; any
    # other contradicts the prediction. A lattice result without its tied poses says only
    # which kinds of relabelling tied: a difference of such a kind goes unchecked.
    if found.tied_poses:
        unsettled = any(
            _distance_px(camera, pose, p, points_world) <= agree_px for p in found.tied_poses
        )
    else:
        unsettled = (columns != 0 and found.labelled_within_image) or (
            turned and found.half_turn_by_convention
        )
    if unsettled:
        return CrossCheck(
            "unchecked",
            f"Hough lattice: the same grid {what}, a difference its picture does not settle:"
            " no word on the ids",
            dist[best],
        )
    return CrossCheck(
        "ids differ",
        f"ids differ: the Hough lattice labels the grid {what} from the prediction's, and"
        " says its picture fixes its labelling",
        dist[best],
    )


def cross_check(
    grey: GreyImage, camera: Camera, design: TroughDesign, pose: Rigid3,
    points_world: np.ndarray, config: NoPriorConfig | None = None, agree_px: float = 5.0,
) -> CrossCheck:  # fmt: skip
    """Give the Hough lattice's verdict on ``pose``, the pose measured from a prior.

    Parameters
    ----------
    grey : GreyImage
    pose : Rigid3
        ``cam_from_world`` fitted to the measured corners.
    points_world : (N, 3) ndarray
        The design corners predicted in view (trough frame).
    config : NoPriorConfig, optional
        The lattice search's settings.
    agree_px : float
        See :func:`compare`.
    """
    found = pose_without_prior(grey, camera, design, config or NoPriorConfig())
    return compare(camera, design, pose, found, agree_px, points_world)
