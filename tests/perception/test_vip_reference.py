"""Where the local planner measures from when the camera misses the VIP (perception.local_planner.vip_reference):
the walk's estimate of where they stand, not the image's bottom centre 3-5 m behind them."""

from __future__ import annotations

import numpy as np
import pytest

from perception.camera import CameraModel
from perception.local_planner import PlannerConfig, obstacle_avoidance, vip_reference
from perception.types import Detection, Level, Observation, VipFromDrone

DRONE_NED_M = np.array([-7.0, 0.0, -4.5])  # 7 m behind the VIP at (0, 0), 4.5 m up: the follower's band


def _box_of_person(camera: CameraModel, north_m: float, east_m: float) -> tuple[float, float, float, float]:
    corners = np.array([[north_m, east_m + s * 0.25, z] for s in (-1, 1) for z in (0.0, -1.7)])
    uv, _ = camera.project(corners, DRONE_NED_M, 0.0)
    return float(uv[:, 0].min()), float(uv[:, 1].min()), float(uv[:, 0].max()), float(uv[:, 1].max())


def _observation(estimate: tuple[float, float] | None, person_ne_m: tuple[float, float] = (1.2, 0.1),
                 vip_heading_rad: float | None = None) -> Observation:
    camera = CameraModel()
    person = Detection("person", _box_of_person(camera, *person_ne_m))  # by default 1.2 m in front of the unseen VIP
    return Observation(np.zeros((camera.height_px, camera.width_px, 3), np.uint8), camera, vip=None, obstacles=[person],
                       drone_position_ned_m=DRONE_NED_M, drone_yaw_rad=0.0, vip_estimate_ne_m=estimate,
                       vip_heading_rad=vip_heading_rad)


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
    decision = PerceptionPipeline(PipelineConfig(tracker="none", planner=config)).process(frame, vip_from_drone=VipFromDrone(7.0, 0.0)).decision
    person = next(a for a in decision.obstacles if a.detection.kind == "person")
    assert person.ahead_m == pytest.approx(1.0, abs=0.3) and person.level is Level.DANGER, decision.reasons
    assert "VIP not detected: distances measured from their estimated position" in decision.reasons


def test_the_vip_frame_is_their_walking_heading_not_the_drones():
    """The drone's yaw points at the VIP and lags their walk round a corner: a person 3 m along the VIP's
    heading, 20 degrees right of the drone's, is in their lane; measured along the drone's heading they read 1 m
    right of it, outside the lane, and the crowded walk's VIP walked into such a person."""
    import math

    heading = math.radians(20.0)
    person = (3.0 * math.cos(heading), 3.0 * math.sin(heading))
    along_walk = obstacle_avoidance(_observation((0.0, 0.0), person, vip_heading_rad=heading), PlannerConfig()).obstacles[0]
    assert abs(along_walk.lateral_m) < 0.3 and along_walk.in_lane
    assert along_walk.ahead_m == pytest.approx(2.9, abs=0.3)
    along_drone = obstacle_avoidance(_observation((0.0, 0.0), person), PlannerConfig()).obstacles[0]
    assert along_drone.lateral_m > 0.7 and not along_drone.in_lane


def test_the_pipeline_turns_the_vips_heading_into_the_frames_coordinates():
    """The walk hands the VIP's heading over relative to the drone's, the pipeline adds the frame's yaw."""
    import math

    from perception.pipeline import PerceptionPipeline, PipelineConfig
    from sitl.camera import SyntheticCamera
    from sitl.world import street

    frame = SyntheticCamera(street(north_min_m=-40.0, north_max_m=40.0)).render(np.array([-7.0, 0.0, -4.5]), 1.0, None, 0.0, 0.0)
    pipeline = PerceptionPipeline(PipelineConfig(tracker="none"))
    obs = pipeline.process(frame, vip_from_drone=VipFromDrone(7.0, 0.0, -0.4)).observation
    assert obs.vip_heading_rad == pytest.approx(0.6, abs=1e-9)
    assert pipeline.process(frame, vip_from_drone=VipFromDrone(7.0, 0.0)).observation.vip_heading_rad is None
    assert pipeline.process(frame, vip_from_drone=VipFromDrone(7.0, 0.0, math.nan)).observation.vip_estimate_ne_m is None
