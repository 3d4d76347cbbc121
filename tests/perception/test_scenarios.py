"""The paper's three scenarios (plus a road closure) rendered by the synthetic camera, end to end.

Every frame goes through the real pipeline: the HSV vest detector finds the
VIP in the rendered pixels, ground-truth boxes stand in for the detector,
ground-truth depth for MiDaS, and Algorithms 1-3 decide.
"""

from __future__ import annotations

import numpy as np
import pytest

from perception.annotate import DANGER_RED, HEADING_GREEN, VIP_BLUE, WARNING_YELLOW, annotate
from perception.local_planner import partition_bounds
from perception.pipeline import PerceptionPipeline, PipelineConfig
from perception.types import Level
from sitl.camera import SyntheticCamera
from sitl.world import (
    scenario_blocked_path,
    scenario_crowd,
    scenario_overhanging_tree,
    scenario_parked_cars,
)


def run_scenario(scenario, frames: int = 1):
    camera = SyntheticCamera(scenario.world)
    pipeline = PerceptionPipeline(PipelineConfig(tracker="none"))
    result = None
    for i in range(frames):
        frame = camera.render(scenario.drone_position_ned_m, scenario.drone_yaw_rad,
                              (scenario.vip_north_m, scenario.vip_east_m), 0.0, i / 30)
        result = pipeline.process(frame)
    return result


def test_overhanging_tree_in_the_vips_partition_sends_the_vip_right():
    result = run_scenario(scenario_overhanging_tree())
    d = result.decision
    assert d.heading is not None and d.heading.name == "right"
    assert not d.reroute
    # The tree is no detector class: only depth sees it, as in the paper.
    assert result.observation.obstacles == []
    h_left, h_centre, h_right = d.partition_mean_depth_m
    assert h_centre < h_right and h_left < h_right
    assert d.heading.angle_rad > 0


def test_nearest_parked_car_is_danger_and_the_vip_is_sent_right():
    d = run_scenario(scenario_parked_cars()).decision
    assert d.heading is not None and d.heading.name == "right"
    by_name = {a.detection.class_name: a for a in d.obstacles}
    assert by_name["near car"].level is Level.DANGER
    assert by_name["far car"].level is Level.WARNING
    assert by_name["near car"].distance_m < by_name["far car"].distance_m < by_name["farther car"].distance_m
    # The near car blocks the centre: its free width is below what the VIP needs.
    assert d.partition_free_width_m[1] < 0.8 <= d.partition_free_width_m[2]


def test_crowd_with_the_least_filled_partition_on_the_left_sends_the_vip_left():
    d = run_scenario(scenario_crowd()).decision
    assert d.heading is not None and d.heading.name == "left"
    assert d.heading.angle_rad < 0
    assert any(a.level is Level.DANGER and a.detection.kind == "person" for a in d.obstacles)
    assert np.argmax(d.partition_mean_depth_m) == 0


def test_barriers_across_the_whole_way_request_a_reroute():
    d = run_scenario(scenario_blocked_path()).decision
    assert d.reroute is True and d.heading is None
    assert all(w < 0.8 for w in d.partition_free_width_m)
    assert any("re-route" in r for r in d.reasons)


def test_a_person_on_the_line_4_m_ahead_gets_a_way_round_only_with_the_walks_avoidance_distance():
    """The paper's Algorithm 2 weighs obstacles within d' + d_buffer beyond the front of the body (3.22 m from
    the heels): a person standing on the VIP's line 4 m ahead is not yet in it ("straight"); the walk's planner
    (avoid_within_m = VipModel.avoidance_distance_m(), 5.0 m: the step aside after the 2 s reaction) sends the
    VIP round."""
    from perception.local_planner import PlannerConfig
    from perception.vip_model import VipModel
    from sitl.world import SHIRT_COLOURS, Scenario, pedestrian, street

    w = street()
    w.add(pedestrian(4.0, 0.1, SHIRT_COLOURS[0], name="person on the line"))
    scene = Scenario("person ahead", w, 0.0, 0.0, (-3.0, 0.0, -3.5))
    camera = SyntheticCamera(scene.world)
    frame = camera.render(scene.drone_position_ned_m, scene.drone_yaw_rad, (0.0, 0.0), 0.0, 0.0)
    paper = PerceptionPipeline(PipelineConfig(tracker="none")).process(frame).decision
    assert paper.heading is not None and paper.heading.name == "straight"
    vip = VipModel()
    assert 4.9 < vip.avoidance_distance_m() < 5.1
    walk = PerceptionPipeline(PipelineConfig(tracker="none", planner=PlannerConfig(avoid_within_m=vip.avoidance_distance_m())))
    decision = walk.process(frame).decision
    # the person stands 0.1 m right of the VIP's line, in their lane: round them on the left (passing_side)
    assert decision.heading is not None and not decision.reroute
    assert decision.heading.angle_rad < -0.1 and abs(paper.heading.angle_rad) < 0.05
    from mission.cue_policy import _advice

    assert _advice(decision) == "left" and _advice(paper) == "straight"


def test_the_vip_is_found_by_the_vest_and_not_counted_as_an_obstacle():
    result = run_scenario(scenario_crowd())
    vip = result.observation.vip
    assert vip is not None
    truth = result.observation  # the VIP stands in the middle of the image
    cx, _ = vip.centre_px
    assert abs(cx - truth.camera.cx) < 15
    assert all(o.kind != "vip" for o in result.observation.obstacles)


def test_annotated_frame_uses_the_papers_colours():
    result = run_scenario(scenario_parked_cars())
    image = annotate(result.observation, result.decision)

    def has(colour, box):
        x1, y1, x2, y2 = (int(v) for v in box)
        patch = image[max(0, y1 - 2):y2 + 3, max(0, x1 - 2):x2 + 3].reshape(-1, 3)
        return bool(np.any(np.all(patch == np.array(colour, dtype=np.uint8), axis=1)))

    by_name = {a.detection.class_name: a for a in result.decision.obstacles}
    assert has(DANGER_RED, by_name["near car"].detection.box)
    assert has(WARNING_YELLOW, by_name["far car"].detection.box)
    assert has(VIP_BLUE, result.observation.vip.box)
    x0, x1 = partition_bounds(image.shape[1], 3)[2]
    assert has(HEADING_GREEN, (x0, 0, x1, image.shape[0]))


@pytest.mark.parametrize("brightness", [0.5, 1.6])
def test_decision_holds_under_lighting_changes(brightness):
    from sitl.camera import CameraNoise

    scenario = scenario_parked_cars()
    camera = SyntheticCamera(scenario.world, noise=CameraNoise(brightness=brightness, pixel_sigma=4.0))
    frame = camera.render(scenario.drone_position_ned_m, 0.0, (scenario.vip_north_m, scenario.vip_east_m))
    d = PerceptionPipeline(PipelineConfig(tracker="none")).process(frame).decision
    assert d.vip_visible
    assert d.heading is not None and d.heading.name == "right"


def test_detector_person_containing_the_vest_is_the_vip_not_an_obstacle():
    from perception.pipeline import _separate_vip
    from perception.types import Detection

    vest = Detection("vip", (100, 100, 140, 160), 0.9, "hazard vest")
    mask = np.zeros((480, 640), dtype=bool)
    mask[80:230, 95:150] = True
    person = Detection("person", (95, 80, 150, 230), 0.8, "person", mask=mask)
    other = Detection("person", (300, 80, 340, 200), 0.8, "person")
    vip, obstacles = _separate_vip(vest, [person, other])
    assert obstacles == [other]
    assert vip.box == (95, 80, 150, 230) and vip.mask is mask
    # Without a mask the person's box is still taken; a person beside the vest is not the VIP.
    plain = Detection("person", (90, 70, 150, 240), 0.8, "person")
    vip, obstacles = _separate_vip(vest, [plain, other])
    assert obstacles == [other] and vip.box == (90, 70, 150, 240)
    vip, obstacles = _separate_vip(vest, [other])
    assert obstacles == [other] and vip.box == vest.box


@pytest.mark.parametrize("east_m", [0.3, -0.3])
def test_a_person_just_off_the_line_is_passed_on_the_side_the_vip_stands(east_m):
    """A person 3 m ahead, 0.3 m beside the VIP's line: the way round is past their near edge (a 0.2 m step),
    whatever Algorithm 1's depth ranking says; round the far side it is 0.8 m, and the crowd walk's VIP,
    told "Go right" round a person standing on their right, walked into them."""
    from mission.cue_policy import _advice
    from perception.local_planner import PlannerConfig
    from perception.vip_model import VipModel
    from sitl.world import SHIRT_COLOURS, Scenario, parked_car, pedestrian, street

    w = street()
    w.add(pedestrian(3.0, east_m, SHIRT_COLOURS[0], name="person beside the line"))
    # a car parked 6 m on, on the near edge's side: its partition's mean depth is the lower, so Algorithm 1
    # alone sends the VIP round the far side
    w.add(parked_car(6.0, -2.4 if east_m > 0 else 2.4))
    scene = Scenario("person beside the line", w, 0.0, 0.0, (-3.0, 0.0, -3.5))
    frame = SyntheticCamera(scene.world).render(scene.drone_position_ned_m, scene.drone_yaw_rad, (0.0, 0.0), 0.0, 0.0)
    vip = VipModel()
    config = PlannerConfig.for_guided_walk(vip, 2.0)
    decision = PerceptionPipeline(PipelineConfig(tracker="none", planner=config)).process(frame).decision
    away = "left" if east_m > 0 else "right"
    # The road beyond the parked car is no way past: the gap on the footpath between car and person is, said
    # as a step the near edge's way
    assert decision.heading is not None and _advice(decision) in (away, f"slightly {away}"), decision.reasons
    assert any(f"the way round is on the {away}" in r for r in decision.reasons)
    assert (decision.heading.angle_rad < 0) == (away == "left"), decision.heading


def test_a_footpath_closure_seen_from_the_verge_side_is_a_reroute_not_a_step_onto_the_grass():
    """A barrier across the footpath, its end 2 m into the grass verge, the VIP at the verge's edge: the gap
    beyond its end is grass, no way past.  Counted free (Algorithm 2 alone), it said "Go right" round the
    barrier and the road-closure walk's VIP, who keeps to the footpath, walked into it."""
    from perception.local_planner import PlannerConfig
    from perception.vip_model import VipModel
    from sitl.world import Scenario, barrier, street

    w = street()  # kerb at -1.5 m, footpath to 2.0 m, grass beyond
    w.add(barrier(4.5, -1.6, 4.0, "closure footpath"))
    scene = Scenario("footpath closure", w, 0.0, 1.75, (-3.0, 1.75, -3.5))
    frame = SyntheticCamera(scene.world).render(scene.drone_position_ned_m, scene.drone_yaw_rad, (0.0, 1.75), 0.0, 0.0)
    config = PlannerConfig.for_guided_walk(VipModel(), 2.0)
    decision = PerceptionPipeline(PipelineConfig(tracker="none", planner=config)).process(frame).decision
    assert decision.reroute and decision.heading is None, decision.reasons
    assert any("off the walkable ground" in r for r in decision.reasons)
    # Without the walkable mask the planner has no idea where the footpath ends: the paper's "right".
    blind = PerceptionPipeline(PipelineConfig(tracker="none", segmentation="none", planner=config)).process(frame).decision
    assert blind.heading is not None and blind.heading.name == "right", blind.reasons


@pytest.mark.parametrize("closed_verge", [False, True])
def test_people_across_the_footpath_are_passed_off_it_but_a_closure_is_a_reroute(closed_verge):
    """Six people across the whole footpath, a car parked in the road: nothing on the walkable ground has
    room, so the way round leaves it (the paper's rule; a re-route round people would throw the route away).
    With a road-works barrier across the verge as well, the way is closed: re-route."""
    from perception.local_planner import PlannerConfig
    from perception.vip_model import VipModel
    from sitl.world import SHIRT_COLOURS, Scenario, barrier, parked_car, pedestrian, street

    w = street()
    for i, east in enumerate((-1.2, -0.6, 0.0, 0.6, 1.2, 1.8)):
        w.add(pedestrian(3.5, east, SHIRT_COLOURS[i % len(SHIRT_COLOURS)]))
    w.add(parked_car(4.5, -3.5))
    if closed_verge:
        w.add(barrier(5.0, 2.0, 6.0))
    scene = Scenario("people across the footpath", w, 0.0, 0.0, (-3.0, 0.0, -3.5))
    frame = SyntheticCamera(scene.world).render(scene.drone_position_ned_m, scene.drone_yaw_rad, (0.0, 0.0), 0.0, 0.0)
    config = PlannerConfig.for_guided_walk(VipModel(), 2.0)
    decision = PerceptionPipeline(PipelineConfig(tracker="none", planner=config)).process(frame).decision
    assert any("off the walkable ground left out" in r for r in decision.reasons), decision.reasons
    if closed_verge:
        assert decision.reroute and decision.heading is None, decision.reasons
    else:
        assert not decision.reroute and decision.heading is not None, decision.reasons
        assert "no room on the walkable ground: the way round leaves it" in decision.reasons


@pytest.mark.parametrize("car_east_m", [-1.45, -0.9])
def test_a_car_parked_across_the_footpath_at_the_kerb_is_passed_on_the_footpath(car_east_m):
    """A car parked half on the footpath, across the line of a VIP walking 0.3 m from the kerb: the way round
    is on the footpath side, whichever of the car's edges is nearer.  Its nearest corner alone (and, with
    the car's middle right of the VIP, the shorter step) said "Go left" into the road; the random walk's VIP,
    kept to the footpath, was told "Stop!" in front of the car for 6 s and then walked into it."""
    from mission.cue_policy import _advice
    from perception.local_planner import PlannerConfig
    from perception.vip_model import VipModel
    from sitl.world import Scenario, parked_car, street

    vip_east_m = -1.2  # kerb at -1.5 m, footpath to 2.0 m, road beyond the kerb
    w = street()
    w.add(parked_car(4.5, car_east_m, name="car on the footpath"))
    scene = Scenario("car across the footpath", w, 0.0, vip_east_m, (-3.0, vip_east_m, -3.5))
    frame = SyntheticCamera(scene.world).render(scene.drone_position_ned_m, scene.drone_yaw_rad, (0.0, vip_east_m), 0.0, 0.0)
    config = PlannerConfig.for_guided_walk(VipModel(), 2.0)
    decision = PerceptionPipeline(PipelineConfig(tracker="none", planner=config)).process(frame).decision
    car = next(a for a in decision.obstacles if a.detection.kind == "car")
    assert car.in_lane and car.lateral_extent_m is not None
    left_m, right_m = car.lateral_extent_m  # the face seen from the VIP: the car's 1.8 m width across their line
    assert left_m < -0.3 and right_m > 0.3 and 1.5 < right_m - left_m < 2.1, car.lateral_extent_m
    assert decision.passing is not None and decision.passing.side == 1, decision.reasons
    assert decision.heading is not None and decision.heading.angle_rad > 0 and _advice(decision) in ("right", "slightly right")


def test_no_heading_towards_a_person_just_beside_the_lane():
    """A person 1.6 m ahead, 0.55 m right of a VIP near the verge (outside their lane), a car parked 7 m on
    over the line: by mean depth alone the open verge on the right is the way, and "Stop! Person 1.3 m
    ahead. Go right." stepped the crowd walk's VIP into the person.  Straight on has room; right comes last."""
    from perception.local_planner import PlannerConfig
    from perception.vip_model import VipModel
    from sitl.world import SHIRT_COLOURS, Scenario, parked_car, pedestrian, street

    vip_east_m = 1.2  # footpath from the kerb at -1.5 m to 2.0 m, grass beyond
    w = street()
    w.add(pedestrian(1.6, 1.75, SHIRT_COLOURS[0], name="person beside the lane"))
    w.add(parked_car(7.0, -0.5))
    scene = Scenario("person beside the lane", w, 0.0, vip_east_m, (-3.0, vip_east_m, -3.5))
    frame = SyntheticCamera(scene.world).render(scene.drone_position_ned_m, scene.drone_yaw_rad, (0.0, vip_east_m), 0.0, 0.0)
    config = PlannerConfig.for_guided_walk(VipModel(), 2.0)
    decision = PerceptionPipeline(PipelineConfig(tracker="none", planner=config)).process(frame).decision
    person = next(a for a in decision.obstacles if a.detection.kind == "person")
    assert person.level is Level.DANGER and not person.in_lane and person.lateral_m > 0.4
    assert decision.flank == 1, decision.reasons
    assert decision.heading is not None and decision.heading.name != "right", decision.reasons
    assert decision.partition_mean_depth_m[2] > decision.partition_mean_depth_m[1]  # Algorithm 1 alone: "right"


def test_the_way_round_is_not_past_the_near_edge_into_a_person_beside_the_lane():
    """A person 2.2 m ahead just left of the VIP's line (passed on the right, the VIP's side) and another 1.7 m
    ahead, 0.7 m right of it: "Go slightly right" round the first stepped the crowd walk's VIP into the second.
    The way round turns to the far side, and the cue says so."""
    from mission.cue_policy import _advice
    from perception.local_planner import PlannerConfig
    from perception.vip_model import VipModel
    from sitl.world import SHIRT_COLOURS, Scenario, pedestrian, street

    vip_east_m = 0.9
    w = street()
    w.add(pedestrian(2.2, vip_east_m - 0.1, SHIRT_COLOURS[0], name="person in the lane"))
    w.add(pedestrian(1.7, vip_east_m + 0.8, SHIRT_COLOURS[1], name="person beside the lane"))
    scene = Scenario("a person in the lane, another beside it", w, 0.0, vip_east_m, (-3.0, vip_east_m, -3.5))
    frame = SyntheticCamera(scene.world).render(scene.drone_position_ned_m, scene.drone_yaw_rad, (0.0, vip_east_m), 0.0, 0.0)
    config = PlannerConfig.for_guided_walk(VipModel(), 2.0)
    decision = PerceptionPipeline(PipelineConfig(tracker="none", planner=config)).process(frame).decision
    in_lane = next(a for a in decision.obstacles if a.in_lane)
    assert in_lane.lateral_centre_m < 0.0  # left of the line: its near edge is on the right
    assert decision.flank == 1, decision.reasons
    assert decision.passing is not None and decision.passing.side == -1, decision.reasons
    assert _advice(decision) in ("left", "slightly left"), decision.reasons
