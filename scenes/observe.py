"""Observations straight from a scene's truth: what a perfect (or noisy) detector would give.

Used to test and measure the reconstruction apart from the detector.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from detect.observations import Observations
from recon.gap_pairs import ACROSS, X_PARTNER, Y_PARTNER


def truth_observations(
    truth: dict,
    noise_px: float = 0.0,
    rng: np.random.Generator | None = None,
    *,
    include_shadowed: bool = True,
) -> Observations:
    """Give every visible corner of truth.json's images as an observation.

    Parameters
    ----------
    truth : dict
        A parsed truth.json (scenes.scene.truth_dict).
    noise_px : float
        Standard deviation of Gaussian noise added to u and v.
    rng : numpy.random.Generator, optional
        Needed when ``noise_px`` > 0.
    include_shadowed : bool
        Keep corners in the receiver's shadow.
    """
    names = tuple(img["image"] for img in truth["images"])
    rows = []
    for i, img in enumerate(truth["images"]):
        for c in img["corners"]:
            if not c["visible"] or (c["in_shadow"] and not include_shadowed):
                continue
            rows.append((i, c["row"], c["col"], c["corner"], c["u"], c["v"]))
    if not rows:
        return Observations.empty(names)
    arr = np.array(rows, float)
    uv = arr[:, 4:6].copy()
    if noise_px > 0:
        if rng is None:
            raise ValueError("truth_observations: noise needs an rng")
        uv += rng.normal(0.0, noise_px, uv.shape)
    n = len(arr)
    return Observations(
        names,
        arr[:, 0].astype(int),
        arr[:, 1].astype(int),
        arr[:, 2].astype(int),
        arr[:, 3].astype(int),
        uv,
        np.ones(n),
        np.full(n, "truth"),
    )


def with_design_gap_widths(
    observations: Observations,
    camera,
    design,
    cams_from_world: list,
    gain: float = 0.0,
    max_gap_px: float = 3.0,
    edges_m: np.ndarray | None = None,
) -> Observations:
    """Give observations whose narrow column gaps have the detector's widths under blur.

    What the detector does where a gap is narrower than its blur: the gap's centre line is
    kept and its width across is the design's plus ``gain`` of the true difference from it.
    Each corner, the meeting of its y edge (moved across) and its x edge, slides along the
    x edge. Pairs are the two observations across a gap in one image, the gap narrower than
    ``max_gap_px`` there as the design draws it.

    Parameters
    ----------
    observations : Observations
    camera : recon.camera.Camera
    design : recon.design.TroughDesign
    cams_from_world : list of Rigid3
        The true pose of each of ``observations.image_names``.
    gain : float
        0: widths all from the design (et150-hard); 1: unchanged.
    max_gap_px : float
    edges_m : (R, C, 4, 3) ndarray, optional
        The corners whose edges the corners slide along: the true (canted) ones; the
        design's if not given.
    """
    key = {
        (int(i), int(r), int(c), int(k)): j
        for j, (i, r, c, k) in enumerate(
            zip(
                observations.image_index,
                observations.row,
                observations.col,
                observations.corner,
                strict=True,
            )
        )
    }
    corners = design.corners_m()
    edges = corners if edges_m is None else edges_m
    uv = observations.uv_px.copy()
    for (i, r, c, k), a in key.items():
        if k not in (2, 3):
            continue
        b = key.get((i, r, c + 1, ACROSS[k]))
        if b is None:
            continue
        here, there, x_end = camera.project_world(
            np.stack([corners[r, c, k], corners[r, c + 1, ACROSS[k]], corners[r, c, X_PARTNER[k]]]),
            cams_from_world[i],
        )
        true_here, y_end = camera.project_world(
            np.stack([edges[r, c, k], edges[r, c, Y_PARTNER[k]]]), cams_from_world[i]
        )
        along = (x_end - here) / np.linalg.norm(x_end - here)  # the y edge
        across = np.array([-along[1], along[0]])
        design_width = across @ (there - here)
        if abs(design_width) >= max_gap_px:
            continue
        slide = (y_end - true_here) / np.linalg.norm(y_end - true_here)  # along the x edge
        change = (1.0 - gain) * (across @ (uv[b] - uv[a]) - design_width) / 2.0
        uv[a] += slide * change / (across @ slide)
        uv[b] -= slide * change / (across @ slide)
    return replace(observations, uv_px=uv)
