"""The picture's blur against its gaps: measured from the edges, summed up for a flight."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from detect_fixtures import config_for, small_scene

from detect.sharpness import (
    MARGINAL_GAP_TO_BLUR,
    UNRESOLVED_GAP_TO_BLUR,
    Sharpness,
    gap_to_blur,
    sharpness,
)
from recon.detect_image import detect_image
from recon.image_sharpness import flight_sharpness
from scenes.scene import render_image


def test_sharpness_is_taken_at_each_corners_narrowest_gap_for_its_blur():
    k = 5
    # Corners (their two edges' gaps, px, and blurs): a 3 px gap at 2 px of blur beside a
    # 2 px one at 1 px (the first edge counts: 1.5 against 2); the outer edge (0: no gap)
    # beside a 4 px gap; the outer edge alone; gaps whose blur was not fitted; a gap of
    # 0.4 px (a high flight), which counts.
    gaps = np.array([[3.0, 2.0], [0.0, 4.0], [0.0, 0.0], [2.0, 2.0], [0.4, 0.0]])
    blur = np.array([[2.0, 1.0], [1.0, 2.0], [1.0, 1.0], [np.nan, np.nan], [0.8, 0.8]])
    gap_px = np.repeat(gaps[:, :, None], k, axis=2)
    np.testing.assert_allclose(gap_to_blur(gap_px, blur), [1.5, 2.0, np.nan, np.nan, 0.5])
    got = sharpness(gap_px, blur)
    # Medians over the three corners beside a gap with a blur: blurs 2, 2, 0.8; gaps 3, 4,
    # 0.4; ratios 1.5, 2, 0.5.
    assert got == Sharpness(blur_px=2.0, narrow_gap_px=3.0, gap_to_blur=1.5, corners=3)
    assert got.unresolved
    assert Sharpness.from_dict(got.to_dict()) == got
    assert sharpness(gap_px[2:4], blur[2:4]) is None
    assert sharpness(np.zeros((0, 2, k)), np.zeros((0, 2))) is None


@pytest.mark.parametrize("blur_px", [0.8, 1.6])
@pytest.mark.parametrize("noisy", [False, True], ids=["clean", "noisy"])
def test_the_blur_is_read_from_the_edges(blur_px, noisy):
    extra = {"noise": 0.03, "shot_noise": 0.03, "jpeg_quality": 90} if noisy else {}
    scene = small_scene(blur_px=blur_px, **extra)
    picture = cv2.imdecode(np.frombuffer(render_image(scene, 0), np.uint8), cv2.IMREAD_COLOR)
    result = detect_image(
        picture, "v0", scene.camera, scene.design, scene.prior_cam_from_world[0],
        config_for(scene),
    )  # fmt: skip
    got = result.sharpness
    assert got is not None and got.corners >= 10
    # The edge models see the lens blur, the pixel's area (1/12 px^2, the renderer's
    # supersampling) and the bilinear sampling of the profiles (t (1 - t) at a fraction t
    # of a pixel: 1/6 px^2 on average).
    expected = np.sqrt(blur_px**2 + 1 / 12 + 1 / 6)
    assert abs(got.blur_px - expected) <= (0.07 if noisy else 0.03)
    ratio = result.gap_to_blur[np.isfinite(result.gap_to_blur)]
    assert len(ratio) == got.corners and np.median(ratio) == got.gap_to_blur


def test_a_flight_of_unresolved_gaps_is_warned_of():
    def image(ratio: float) -> Sharpness:
        return Sharpness(blur_px=1.7, narrow_gap_px=1.7 * ratio, gap_to_blur=ratio, corners=50)

    sharp = flight_sharpness({"a.jpg": image(4.0), "b.jpg": image(3.0), "c.jpg": None})
    assert sharp["warning"] == sharp["note"] == "" and sharp["images_unresolved"] == 0
    assert [i["image"] for i in sharp["images"]] == ["a.jpg", "b.jpg"]
    assert sharp["gap_to_blur"] == 3.5  # the median of an even count
    # At the threshold itself the gaps count as seen apart, barely: a note, no warning.
    at = flight_sharpness({"a.jpg": image(UNRESOLVED_GAP_TO_BLUR)})
    assert at["images_unresolved"] == 0 and at["warning"] == "" and "barely" in at["note"]
    below = UNRESOLVED_GAP_TO_BLUR - 1.0
    blurred = flight_sharpness({"a.jpg": image(below), "b.jpg": image(below), "c.jpg": image(4)})
    assert blurred["images_unresolved"] == 2 and blurred["gap_to_blur"] == below
    assert "2 of 3 images" in blurred["warning"] and "fly lower" in blurred["warning"]
    # A third of the images unresolved is warned of, whatever the median, as theirs.
    mixed = {"a.jpg": image(below), "b.jpg": image(4.0), "c.jpg": image(4.0)}
    assert "in those images" in flight_sharpness(mixed)["warning"]
    assert not flight_sharpness({**mixed, "d.jpg": image(4.0)})["warning"]
    assert flight_sharpness({"a.jpg": None}) is None
    assert MARGINAL_GAP_TO_BLUR > UNRESOLVED_GAP_TO_BLUR
