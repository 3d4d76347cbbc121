"""Where the local planner measures from when the camera misses the VIP (perception.local_planner.vip_reference):
the walk's estimate of where they stand, not the image's bottom centre 3-5 m behind them."""

from __future__ import annotations

import numpy as np
import pytest

from perception.camera import CameraModel
from perception.local_planner import PlannerConfig, obstacle_avoidance, vip_reference
from perception.types import Detection, Level, Observation

DRONE_NED_M = np.array([-7.0, 0.0, -4.5])  # 7 m behind the VIP at (0, 0), 4.5 m up: the follower's band


def _box_of_person(camera: CameraModel, north_m: float, east_m: float) -> tuple[float, float, float, float]:
    corners = np.array([[north_m, east_m + s * 0.25, z] for s in (-1, 1) for z in (0.0, -1.7)])
    uv, _ = camera.project(corners, DRONE_NED_M, 0.0)
    return float(uv[:, 0].min()), float(uv[:, 1].min()), float(uv[:, 0].max()), float(uv[:, 1].max())


def _observation(estimate: tuple[float, float] | None) -> Observation:
    camera = CameraModel()
    person = Detection("person", _box_of_person(camera, 1.2, 0.1))  # 1.2 m in front of the unseen VIP
    return Observation(np.zeros((camera.height_px, camera.width_px, 3), np.uint8), camera, vip=None, obstacles=[person],
                       drone_position_ned_m=DRONE_NED_M, drone_yaw_rad=0.0, vip_estimate_ne_m=estimate)


def test_without_a_detection_the_estimate_is_the_reference():
    ref = vip_reference(_observation((0.0, 0.0)))
    assert not ref.visible and ref.measured_from == "their estimated position"
    assert np.allclose(ref.ground_ned_m[:2], (0.0, 0.0), atol=1e-6)


def test_a_person_just_in_front_of_an_occluded_vip_is_a_danger_measured_from_the_estimate():
    config = PlannerConfig()
    decision = obstacle_avoidance(_observation((0.0, 0.0)), config)
    person = decision.obstacles[0]
    assert person.ahead_m == pytest.approx(1.2, abs=0.05) and person.lateral_m == pytest.approx(0.1, abs=0.05)
    assert person.level is Level.DANGER and person.in_lane
    assert "VIP not detected: distances measured from their estimated position" in decision.reasons
    # Without the estimate the image's bottom centre (2.9 m ahead of the drone, 4.1 m behind the VIP) stands in:
    # the same person is more than 5 m ahead, no danger at all
    blind = obstacle_avoidance(_observation(None), config).obstacles[0]
    assert blind.ahead_m > 5.0 and blind.level is not Level.DANGER


@pytest.mark.parametrize("yaw_rad", [0.0, 1.2])
def test_the_pipeline_places_the_estimate_relative_to_the_drone(yaw_rad):
    """The walk gives the estimate as (ahead, right) of the drone's heading, so it holds in the frame's own
    coordinates (a simulated street's frame is not PX4's local frame): a person 1.2 m in front of a VIP the
    camera does not see (not rendered here) is a danger 1.2 m ahead, at any heading."""
    import math

    from perception.local_planner import PlannerConfig
    from perception.pipeline import PerceptionPipeline, PipelineConfig
    from perception.vip_model import VipModel
    from sitl.camera import SyntheticCamera
    from sitl.world import SHIRT_COLOURS, pedestrian, street

    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    w = street(north_min_m=-40.0, north_max_m=40.0)
    w.add(pedestrian(1.2 * c, 1.2 * s, SHIRT_COLOURS[0]))  # 1.2 m ahead of the VIP at the origin, along the heading
    drone = np.array([-7.0 * c, -7.0 * s, -4.5])
    frame = SyntheticCamera(w).render(drone, yaw_rad, None, 0.0, 0.0)
    config = PlannerConfig.for_guided_walk(VipModel(), 2.0)
    decision = PerceptionPipeline(PipelineConfig(tracker="none", planner=config)).process(frame, vip_from_drone_m=(7.0, 0.0)).decision
    person = next(a for a in decision.obstacles if a.detection.kind == "person")
    assert person.ahead_m == pytest.approx(1.0, abs=0.3) and person.level is Level.DANGER, decision.reasons
    assert "VIP not detected: distances measured from their estimated position" in decision.reasons
