"""Algorithm 3: the road-edge boxes, near and far from a kerb, on rendered frames and on masks."""

from __future__ import annotations

import numpy as np
import pytest

from perception.camera import CameraModel
from perception.local_planner import road_edge_box_px, road_edge_check
from perception.pipeline import PerceptionPipeline, PipelineConfig
from sitl.camera import SyntheticCamera
from sitl.world import scenario_clear_footpath


def decide(vip_east_m: float):
    scenario = scenario_clear_footpath(vip_east_m)
    frame = SyntheticCamera(scenario.world).render(scenario.drone_position_ned_m, 0.0, (0.0, vip_east_m))
    return PerceptionPipeline(PipelineConfig(tracker="none")).process(frame).decision


def test_vip_beside_the_kerb_is_warned_about_the_left_edge():
    d = decide(-1.15)  # kerb at -1.5 m east, road beyond it
    edges = {e.side: e for e in d.road_edges}
    assert edges["left"].warning is True
    assert edges["right"].warning is False
    assert any("road edge on the left" in r for r in d.reasons)


def test_vip_in_the_middle_of_the_footpath_gets_no_edge_warning():
    d = decide(0.3)
    assert len(d.road_edges) == 2
    assert not d.road_edge_warning


def test_box_is_half_a_metre_and_scales_with_height():
    cam = CameraModel(640, 480)
    near = road_edge_box_px(cam, 4.0)
    far = road_edge_box_px(cam, 8.0)
    assert near == pytest.approx(0.5 * cam.fx / 4.0, abs=1)
    assert far == pytest.approx(near / 2, abs=1)
    assert road_edge_box_px(cam.scaled(1280, 960), 4.0) == pytest.approx(2 * near, abs=1)


def test_mean_of_mask_against_threshold():
    mask = np.zeros((100, 100), dtype=bool)
    mask[:, 50:] = True  # walkable on the right half only
    edges = {e.side: e for e in road_edge_check(mask, (40, 20, 60, 80), 20)}
    assert edges["left"].mean_value == pytest.approx(0.0)
    assert edges["left"].warning
    assert edges["right"].mean_value == pytest.approx(255.0)
    assert not edges["right"].warning
