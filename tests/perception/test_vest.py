"""The hazard-vest VIP detector: rendered frames under lighting changes, and real photos."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from perception.detectors.vest import HazardVestDetector
from sitl.camera import CameraNoise, SyntheticCamera
from sitl.ground_truth import GroundTruthDetector
from sitl.world import scenario_crowd


def iou(a, b) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)


@pytest.mark.parametrize("brightness", [0.5, 0.75, 1.0, 1.3, 1.6])
def test_vest_found_across_the_stated_brightness_range(brightness):
    scenario = scenario_crowd()
    camera = SyntheticCamera(scenario.world, noise=CameraNoise(brightness=brightness, pixel_sigma=8.0), seed=3)
    frame = camera.render(scenario.drone_position_ned_m, 0.0, (scenario.vip_north_m, scenario.vip_east_m))
    found = HazardVestDetector().detect(frame.image_bgr)
    assert len(found) == 1
    truth = GroundTruthDetector().vip(frame)
    vest = found[0]
    # The vest lies inside the VIP's true silhouette and covers its torso.
    assert truth.box[0] - 2 <= vest.box[0] and vest.box[2] <= truth.box[2] + 2
    assert truth.box[1] - 2 <= vest.box[1] < vest.box[3] <= truth.box[3] + 2
    assert vest.mask[truth.mask].sum() > 0.9 * vest.mask.sum()


def test_vest_lost_when_far_too_dark():
    scenario = scenario_crowd()
    camera = SyntheticCamera(scenario.world, noise=CameraNoise(brightness=0.2))
    frame = camera.render(scenario.drone_position_ned_m, 0.0, (scenario.vip_north_m, scenario.vip_east_m))
    assert HazardVestDetector().detect(frame.image_bgr) == []


def test_no_vest_in_street_photos_without_one(shared_data):
    for name in ("bus.jpg", "zidane.jpg"):
        image = cv2.imread(str(shared_data / "images" / name))
        assert HazardVestDetector().detect(image) == [], name


def test_real_hi_vis_jacket_in_the_bus_stop_photo_is_found(shared_data):
    # busstop.jpg shows a man in a fluorescent yellow jacket at about x 190-260, y 210-290.
    image = cv2.imread(str(shared_data / "images" / "busstop.jpg"))
    found = HazardVestDetector().detect(image)
    assert len(found) == 1
    x1, y1, x2, y2 = found[0].box
    assert 180 <= x1 and x2 <= 270 and 200 <= y1 and y2 <= 300


@pytest.mark.parametrize("gain", [0.6, 1.0, 1.4])
def test_pasted_vest_patch_on_a_real_photo_is_found_where_pasted(bus_image, gain):
    image = bus_image.copy()
    patch = np.zeros((120, 80, 3), dtype=np.uint8)
    patch[:] = (0, 255, 206)  # BGR of fluorescent yellow-green
    shade = np.linspace(0.75, 1.0, 80)[None, :, None]  # folds of the cloth
    patch = np.clip(patch * shade * gain, 0, 255).astype(np.uint8)
    image[600:720, 300:380] = patch
    found = HazardVestDetector().detect(image)
    assert len(found) == 1
    assert iou(found[0].box, (300, 600, 380, 720)) > 0.8
