"""The synthetic camera: exact depth and masks, imperfections, and refusals of bad poses."""

from __future__ import annotations

import math

import numpy as np
import pytest

from perception.camera import CameraModel
from sitl.camera import CameraNoise, SyntheticCamera
from sitl.world import Label, World, parked_car, scenario_clear_footpath, street


def test_ground_depth_is_the_analytic_plane():
    cam = CameraModel(320, 240, pitch_down_deg=20.0)  # the top rows look above the horizon
    frame = SyntheticCamera(World(), cam).render((0.0, 0.0, -3.5), 0.0)
    # Optical axis: range 3.5 / sin 20 deg, which is its camera-z depth.
    centre = frame.depth_m[119:121, 159:161].mean()
    assert centre == pytest.approx(3.5 / math.sin(math.radians(20.0)), rel=0.01)
    assert (frame.labels[frame.depth_m < 100] == Label.GRASS).all()
    assert (frame.labels[0] == Label.SKY).all()


def test_a_box_straight_ahead_reports_its_distance_and_mask():
    world = World()
    car = world.add(parked_car(6.0, 0.0))
    cam = CameraModel(320, 240, pitch_down_deg=0.0)
    frame = SyntheticCamera(world, cam).render((0.0, 0.0, -0.6), 0.0)
    rear = 6.0 - 4.3 / 2
    assert frame.depth_m[120, 160] == pytest.approx(rear, abs=0.02)
    assert frame.labels[120, 160] == Label.CAR
    box = frame.instance_box(world.instance_id(car))
    assert box is not None and box[0] < 160 < box[2]
    # The projection of the car's rear corners matches the mask's horizontal extent.
    uv, _ = cam.project(np.array([[rear, -0.9, -0.6], [rear, 0.9, -0.6]]), np.array([0.0, 0.0, -0.6]), 0.0)
    assert box[0] == pytest.approx(uv[0, 0], abs=2) and box[2] == pytest.approx(uv[1, 0], abs=2)


def test_street_labels_road_kerb_and_footpath_and_the_vip():
    sc = scenario_clear_footpath(0.0)
    frame = SyntheticCamera(sc.world).render(sc.drone_position_ned_m, 0.0, (0.0, 0.0))
    present = set(np.unique(frame.labels).tolist())
    assert {Label.ROAD, Label.KERB, Label.FOOTPATH, Label.VIP} <= present
    assert frame.vip_instance and frame.instance_box(frame.vip_instance) is not None
    # Yawing the drone by 90 degrees looks east: the footpath (to the east) fills the view's centre.
    turned = SyntheticCamera(street()).render((0.0, -1.0, -3.5), math.pi / 2)
    assert turned.labels[300, 320] in (Label.FOOTPATH, Label.GRASS, Label.KERB)


def test_noise_dropouts_and_latency():
    sc = scenario_clear_footpath()
    noise = CameraNoise(pixel_sigma=5.0, depth_sigma_fraction=0.02, depth_dropout_fraction=0.1, latency_s=0.1)
    cam = SyntheticCamera(sc.world, noise=noise, seed=1)
    frames = [cam.capture(k / 30.0, sc.drone_position_ned_m, 0.0, (0.0, 0.0)) for k in range(6)]
    assert frames[0] is None and frames[2] is None  # nothing is 0.1 s old yet
    assert frames[3] is not None and frames[3].time_s == pytest.approx(0.0)
    assert frames[5].time_s == pytest.approx(2 / 30.0)
    holes = np.isnan(frames[3].depth_m).mean()
    assert 0.07 < holes < 0.13
    dropping = SyntheticCamera(sc.world, noise=CameraNoise(frame_dropout_probability=1.0))
    assert dropping.capture(0.0, sc.drone_position_ned_m, 0.0) is None


@pytest.mark.parametrize("position", [(0.0, float("nan"), -3.0), (0.0, 0.0, float("inf"))])
def test_non_finite_poses_are_refused(position):
    with pytest.raises(ValueError):
        SyntheticCamera(World()).render(position, 0.0)
    with pytest.raises(ValueError):
        CameraNoise(brightness=-1.0)
