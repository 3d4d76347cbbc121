"""Scenarios for the guided walk: the route's world (sitl/route_scene.py), the imperfect VIP who hears
cues (sitl/route_walker.py) and the named scenarios on the default route (sitl/scenarios.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from shapely.geometry import Point, Polygon

from perception.vip_model import VipModel
from sitl.route_scene import VIP_BODY_RADIUS_M, ObstacleMix, RouteScene, footpath_lateral_range_m
from sitl.route_walker import RouteWalker, RouteWalkerState, WalkerImperfection, parse_cue
from sitl.scenarios import DEFAULT_DESTINATION, DEFAULT_START, ROAD_CLOSURE, SCENARIO_NAMES, SCENARIOS, WalkScenario, default_route, scenario

EAST = np.array([[0.0, 0.0], [0.0, 60.0]])  # one leg heading east (bearing 90 deg): its right is south


# --- the walker as it was before imperfections and hearing (sitl/route_walker.py at the start of issue 21) --------
class _LegacyRouteWalker:
    def __init__(self, path_ne_m, speed_m_s=1.2, max_side_step_m=0.8, side_step_time_constant_s=1.0):
        self.speed_m_s, self.max_side_step_m, self.side_step_time_constant_s = float(speed_m_s), float(max_side_step_m), float(side_step_time_constant_s)
        self.time_s, self._offset_m, self._offset_target_m, self._stopped_until_s, self._last_position = 0.0, 0.0, 0.0, -math.inf, None
        self.set_path(path_ne_m)

    def set_path(self, path_ne_m):
        path = np.asarray(path_ne_m, dtype=float)
        seg = np.diff(path, axis=0)
        keep = np.concatenate([[True], np.hypot(seg[:, 0], seg[:, 1]) > 1e-6])
        self._path = path[keep]
        seg = np.diff(self._path, axis=0)
        self._seg_len = np.hypot(seg[:, 0], seg[:, 1])
        self._cum = np.concatenate([[0.0], np.cumsum(self._seg_len)])
        self.length_m, self.along_m = float(self._cum[-1]), 0.0

    def side_step(self, offset_m):
        if math.isfinite(offset_m):
            self._offset_target_m = max(-self.max_side_step_m, min(self.max_side_step_m, offset_m))

    def stop_for(self, seconds):
        if math.isfinite(seconds) and seconds > 0:
            self._stopped_until_s = max(self._stopped_until_s, self.time_s + seconds)

    @property
    def finished(self):
        return self.along_m >= self.length_m - 1e-6

    def _point(self, along_m):
        i = min(max(int(np.searchsorted(self._cum, along_m, side="right")) - 1, 0), len(self._seg_len) - 1)
        d = self._path[i + 1] - self._path[i]
        return self._path[i] + (along_m - self._cum[i]) / self._seg_len[i] * d, math.atan2(d[1], d[0])

    def step(self, dt_s):
        self.time_s += dt_s
        if self.time_s >= self._stopped_until_s and not self.finished:
            self.along_m = min(self.length_m, self.along_m + self.speed_m_s * dt_s)
        k = min(1.0, dt_s / self.side_step_time_constant_s) if dt_s > 0 else 0.0
        self._offset_m += k * (self._offset_target_m - self._offset_m)
        return self.state(dt_s)

    def state(self, dt_s=0.0):
        centre, heading = self._point(self.along_m)
        ne = centre + self._offset_m * np.array([-math.sin(heading), math.cos(heading)])
        position = np.array([ne[0], ne[1], 0.0])
        if self._last_position is not None and dt_s > 0:
            velocity = (position - self._last_position) / dt_s
        else:
            moving = self.time_s >= self._stopped_until_s and not self.finished
            velocity = np.array([math.cos(heading), math.sin(heading), 0.0]) * (self.speed_m_s if moving else 0.0)
        if dt_s > 0:
            self._last_position = position
        return RouteWalkerState(self.time_s, position, velocity, heading, self.along_m, self._offset_m, self.finished)


def _same_state(a: RouteWalkerState, b: RouteWalkerState) -> bool:
    return (a.time_s == b.time_s and np.array_equal(a.position_ned_m, b.position_ned_m) and np.array_equal(a.velocity_ned_m_s, b.velocity_ned_m_s)
            and a.heading_rad == b.heading_rad and a.along_m == b.along_m and a.lateral_offset_m == b.lateral_offset_m and a.finished == b.finished)


def test_the_default_walker_moves_exactly_as_before():
    path = default_route().path_ne_m
    rng = np.random.default_rng(7)
    new, old = RouteWalker(path, 1.3), _LegacyRouteWalker(path, 1.3)
    assert _same_state(new.state(), old.state())
    for i in range(4000):
        r = rng.random()
        if r < 0.03:
            offset = float(rng.uniform(-1.5, 1.5))
            new.side_step(offset)
            old.side_step(offset)
        elif r < 0.04:
            seconds = float(rng.uniform(0.0, 3.0))
            new.stop_for(seconds)
            old.stop_for(seconds)
        elif r < 0.041:
            cut = np.asarray(path[int(rng.integers(0, len(path) - 3)):], dtype=float)
            new.set_path(cut)
            old.set_path(cut)
        dt = float(rng.choice([0.0, 0.02, 0.1, 0.25]))
        assert _same_state(new.step(dt), old.step(dt)), f"step {i}"
        assert new.side_step_target_m == old._offset_target_m and new.finished == old.finished and new.length_m == old.length_m


# --- ground truth: footprints and clearance ------------------------------------------------------------------
def _shape(f, resolution: int = 64):
    return Polygon(f.corners_ne_m()) if f.shape == "rectangle" else Point(f.centre_ne_m).buffer(f.radius_m, resolution)


def _empty_scene(path=EAST, **kw) -> RouteScene:
    return RouteScene(path, seed=0, mix=ObstacleMix.none(), **kw)


def test_clearance_is_exact_for_a_car_a_tree_and_a_pedestrian_on_a_leg_heading_east():
    scene = _empty_scene()
    assert scene.legs[0].bearing_rad == pytest.approx(math.pi / 2)
    scene.add_obstacle("car", 20.0, -4.0)  # 4 m left of an eastbound walker: north of the line
    scene.add_obstacle("tree", 30.0, 3.0)  # 3 m right: south
    scene.add_obstacle("pedestrian", 40.0, 0.5)
    car, trunk, person = scene.obstacle_footprints()[2], scene.obstacle_footprints()[0], scene.obstacle_footprints()[1]
    assert len(scene.obstacle_footprints()) == 3  # the cabin, the crown, legs and head add nothing
    # The car (4.3 m x 1.8 m) lies along the street: east 17.85..22.15, north 3.1..4.9.
    assert car.kind == "car" and car.shape == "rectangle"
    corners = car.corners_ne_m()
    assert corners[:, 0].min() == pytest.approx(3.1) and corners[:, 0].max() == pytest.approx(4.9)
    assert corners[:, 1].min() == pytest.approx(17.85) and corners[:, 1].max() == pytest.approx(22.15)
    assert trunk.kind == "tree" and trunk.centre_ne_m == pytest.approx((-3.0, 30.0)) and trunk.radius_m == pytest.approx(0.18)
    assert person.kind == "pedestrian" and person.centre_ne_m == pytest.approx((-0.5, 40.0)) and person.radius_m == pytest.approx(0.22)
    body = VIP_BODY_RADIUS_M
    assert body == 0.25
    assert scene.clearance_m((0.0, 20.0)) == pytest.approx(3.1 - body)  # straight across to the car's side
    assert scene.clearance_m((1.0, 23.0)) == pytest.approx(math.hypot(3.1 - 1.0, 23.0 - 22.15) - body)  # to its corner
    assert scene.clearance_m((4.0, 16.0)) == pytest.approx(17.85 - 16.0 - body)  # to its rear
    assert scene.clearance_m((4.0, 20.0)) == pytest.approx(-0.9 - body)  # inside: by the depth to the nearest side
    assert scene.clearance_m((0.0, 30.0)) == pytest.approx(3.0 - 0.18 - body)
    assert scene.clearance_m((0.0, 40.0)) == pytest.approx(0.5 - 0.22 - body)
    assert scene.clearance_m((-0.3, 40.0)) == pytest.approx(0.2 - 0.47) and scene.clearance_m((-0.3, 40.0)) < 0.0
    assert scene.clearance_m((0.0, 40.0), body_radius_m=0.0) == pytest.approx(0.28)
    assert scene.clearance_m(np.array([0.0, 40.0, -1.0])) == pytest.approx(0.03)  # an NED position: down ignored
    many = scene.clearance_m(np.array([[0.0, 20.0], [0.0, 30.0], [0.0, 40.0]]))
    assert many == pytest.approx([2.85, 2.57, 0.03])
    gap, nearest = scene.nearest_obstacle((0.2, 39.0))
    assert nearest is person and gap == pytest.approx(math.hypot(0.7, 1.0) - 0.47)


def test_clearance_matches_shapely_on_an_oblique_leg():
    bearing = math.radians(33.0)
    path = np.array([[0.0, 0.0], [60.0 * math.cos(bearing), 60.0 * math.sin(bearing)]])
    scene = RouteScene(path, seed=3, closures_ne_m=[tuple(path[1] * 0.8)], mix=ObstacleMix(cars_per_100_m=8.0, cars_on_footpath_per_100_m=6.0,
                                                                                               trees_per_100_m=6.0, pedestrians_per_100_m=6.0))
    scene.add_obstacle("tree", 12.0, 3.0, overhang_east_m=-2.0, canopy_bottom_m=1.4)  # foliage over the path at face height
    scene.add_obstacle("pedestrian", 40.0, -0.3)
    footprints = scene.obstacle_footprints()
    assert {f.kind for f in footprints} >= {"car", "car on footpath", "tree", "pedestrian", "barrier"}
    shapes = [_shape(f, 2048) for f in footprints]
    rng = np.random.default_rng(0)
    points = np.column_stack([rng.uniform(-10, 45, 400), rng.uniform(-10, 45, 400)])
    got = scene.clearance_m(points, body_radius_m=0.0)
    for p, g in zip(points, got):
        signed = [(-s.exterior.distance(Point(p)) if s.contains(Point(p)) else s.distance(Point(p))) for s in shapes]
        assert g == pytest.approx(min(signed), abs=1e-4)
    # each rectangle is rotated with the leg (33 deg), not left axis-aligned
    assert all(f.axis_rad == pytest.approx(bearing) for f in footprints if f.shape == "rectangle")


def test_the_camera_sees_an_obstacle_where_the_ground_truth_has_it():
    scene = _empty_scene()
    scene.add_obstacle("pedestrian", 20.0, 1.0)  # 1 m right of an eastbound walker: south
    (person,) = scene.obstacle_footprints()
    assert person.centre_ne_m == pytest.approx((-1.0, 20.0))
    # the drone 4 m behind the VIP, looking along the leg (east): the person stands right of the image's centre
    frame = scene.render(15.0, np.array([0.0, 15.0]), np.array([0.0, 11.0, -4.0]), math.pi / 2, 0.0)
    index = next(i for i, o in enumerate(frame.objects, start=1) if o.name == "person")
    x1, _, x2, _ = frame.instance_box(index)
    vx1, _, vx2, _ = frame.instance_box(frame.vip_instance)
    assert (x1 + x2) / 2 > (vx1 + vx2) / 2 + 10 and (vx1 + vx2) / 2 == pytest.approx(frame.camera.width_px / 2, abs=30)


def test_foliage_counts_only_below_the_vips_head():
    scene = _empty_scene()
    scene.add_obstacle("tree", 30.0, 3.0, overhang_east_m=-2.0, canopy_bottom_m=1.5)  # a branch over the path, foliage at 1.5 m
    scene.add_obstacle("tree", 50.0, 3.0, overhang_east_m=-2.0, canopy_bottom_m=2.3)  # the same, above the head
    low = [f for f in scene.obstacle_footprints() if f.obstacle == 0]
    high = [f for f in scene.obstacle_footprints() if f.obstacle == 1]
    assert len(high) == 1 and high[0].radius_m == pytest.approx(0.18)  # only the trunk
    foliage = [f for f in low if f.radius_m > 0.18]
    assert len(foliage) == 1
    # The tip's foliage sphere (r 0.9, centre 2.4 m up) cut at head height (1.7 m): r = sqrt(0.81 - 0.49).
    assert foliage[0].radius_m == pytest.approx(math.sqrt(0.9 ** 2 - 0.7 ** 2))
    assert foliage[0].centre_ne_m == pytest.approx((-1.0, 30.0))  # 1 m right of the line (south)
    assert scene.clearance_m((0.0, 30.0)) == pytest.approx(1.0 - math.sqrt(0.32) - 0.25)
    short = _empty_scene(vip=VipModel(height_m=1.2))
    short.add_obstacle("tree", 30.0, 3.0, overhang_east_m=-2.0, canopy_bottom_m=1.5)
    assert [f.radius_m for f in short.obstacle_footprints()] == [pytest.approx(0.18)]  # a shorter VIP walks under it


def test_obstacles_keep_clear_of_the_start_and_of_each_other_and_roadside_ones_of_every_leg():
    route = default_route()
    scene = RouteScene(route.path_ne_m, seed=5, mix=ObstacleMix(cars_per_100_m=20.0, cars_on_footpath_per_100_m=6.0, trees_per_100_m=8.0,
                                                                pedestrians_per_100_m=10.0))
    footprints = scene.obstacle_footprints()
    assert len(footprints) > 100
    assert min(o.along_m for o in scene.obstacles) >= 5.0
    shapes = [_shape(f) for f in footprints]
    for i, a in enumerate(footprints):
        for j in range(i + 1, len(footprints)):
            if a.obstacle != footprints[j].obstacle:
                assert shapes[i].distance(shapes[j]) > 0.1, (a, footprints[j])
    line = scene._route_samples
    for f in footprints:
        d = np.min([f.distance_m(p) for p in line[::2]])
        if f.kind in ("car", "tree"):
            assert d >= 1.5 - 0.15
        elif f.kind == "car on footpath":
            assert d >= 0.6 - 0.15


def test_old_knob_gives_the_old_mix():
    long_path = np.array([[0.0, 0.0], [3000.0, 0.0]])
    counts = RouteScene(long_path, seed=1, obstacles_per_100_m=6.0).counts()
    total = sum(counts.values())
    assert 150 < total < 210  # 6 per 100 m of 2995 m (less the few a crowded draw cannot fit)
    assert counts["car"] / total == pytest.approx(0.5, abs=0.08)
    assert counts["tree"] / total == pytest.approx(0.3, abs=0.08)
    assert counts["pedestrian"] / total == pytest.approx(0.2, abs=0.08)
    assert RouteScene(long_path, seed=1, obstacles_per_100_m=0.0).counts() == {}
    assert RouteScene(long_path, seed=1).obstacles_per_100_m == 6.0


def test_a_leg_shows_the_obstacles_of_the_next_legs_and_its_own_exactly():
    route = default_route()
    scene = RouteScene(route.path_ne_m, seed=0, mix=ObstacleMix.none())
    bend = next(i for i, leg in enumerate(scene.legs) if abs(leg.bearing_rad - scene.legs[0].bearing_rad) > math.radians(15))
    along = scene.legs[bend].along_start_m + 3.0
    person = scene.add_obstacle("pedestrian", along, 0.0)
    own, before = scene.legs[bend], scene.legs[bend - 1]
    assert person.obj in own.world.objects
    seen = [o for o in before.world.objects if o.name == "person"]
    assert len(seen) == 1  # drawn ahead on the leg before the bend, where the VIP walks towards it
    ne = scene.route_point(along)
    local = scene._to_leg(before.start_ne_m, before.bearing_rad, ne)
    assert seen[0].primitives[0].north_m == pytest.approx(local[0]) and seen[0].primitives[0].east_m == pytest.approx(local[1])
    frame = scene.render(before.along_start_m + 1.0, scene.route_point(before.along_start_m + 1.0),
                         np.r_[scene.route_point(max(0.0, before.along_start_m - 3.0)), -3.5], before.bearing_rad, 0.0)
    assert any(o.name == "person" for o in frame.objects)


def test_walking_pedestrians_move_along_the_route_and_need_a_time():
    scene = _empty_scene()
    scene.add_walking_pedestrian(30.0, -1.0, 1.0)  # towards the VIP, 1 m to their right (south)
    with pytest.raises(ValueError, match="time_s"):
        scene.clearance_m((0.0, 10.0))
    (f0,) = scene.obstacle_footprints(time_s=0.0)
    (f10,) = scene.obstacle_footprints(time_s=10.0)
    assert f0.moving and f0.centre_ne_m == pytest.approx((-1.0, 30.0)) and f10.centre_ne_m == pytest.approx((-1.0, 20.0))
    assert scene.clearance_m((0.0, 20.0), time_s=10.0) == pytest.approx(1.0 - 0.22 - 0.25)
    # 30 m past the start they come back 30 m beyond the end (60 m), walking towards the start again
    (gone,) = scene.obstacle_footprints(time_s=59.5)
    assert gone.centre_ne_m == pytest.approx((-1.0, -29.5))
    (back,) = scene.obstacle_footprints(time_s=60.5)
    assert back.centre_ne_m == pytest.approx((-1.0, 89.5))
    frame = scene.render(15.0, np.array([0.0, 15.0]), np.array([0.0, 12.0, -3.5]), math.pi / 2, 10.0)
    assert [o.name for o in frame.objects].count("walking person") == 1


def test_people_walking_past_give_way_to_the_vip():
    """Someone walking straight at the VIP (0.3 m off their line) steps aside as they pass, as people do
    for a white cane: the VIP's clearance stays positive; blind to the VIP they would walk into them."""
    scene = _empty_scene()
    scene.add_walking_pedestrian(30.0, -1.0, 0.3)  # towards the VIP standing 20 m along, 0.3 m to their right
    vip = np.array([0.0, 20.0])
    gaps = [scene.clearance_m(vip, time_s=t) for t in np.arange(0.0, 20.0, 0.05)]
    assert min(gaps) > 0.4  # 1 m between centres when level: 1.0 - 0.25 - 0.22
    blind = [float(np.hypot(*(scene.walking_positions_ne_m(t)[0] - vip))) - 0.22 - 0.25 for t in np.arange(0.0, 20.0, 0.05)]
    assert min(blind) < 0.0
    # what a collision report names is measured as the clearance is: to where they stepped aside, not their blind lane
    for t in np.arange(8.0, 12.0, 0.5):
        gap, what = scene.nearest_obstacle(vip, time_s=t)
        assert gap == pytest.approx(scene.clearance_m(vip, time_s=t)) and what.moving
        assert float(np.hypot(*(np.asarray(what.centre_ne_m) - vip))) - 0.22 - 0.25 == pytest.approx(gap)


# --- the walker: hearing with a reaction time --------------------------------------------------------------------
def test_cues_the_walker_understands():
    assert parse_cue("Step left") == ("left",)
    assert parse_cue("bear right") == ("right",)
    assert parse_cue("Keep LEFT.") == ("left",)
    assert parse_cue("Go far right.") == ("go", "far right")
    assert parse_cue("Stop! Person 2.1 m ahead. Go left.") == ("stop", "left")
    assert parse_cue("Edge of the path on your left: move right.") == ("right",)
    assert parse_cue("Path clear") == ("centre",)
    assert parse_cue("go straight") == ("go", "centre")
    assert parse_cue("walk on") == ("go",)
    assert parse_cue("STOP") == ("stop",)
    for route_or_noise in ("in 12 m turn left onto Upperkirkgate", "Bear left onto Upperkirkgate", "Head east on Schoolhill",
                           "You have arrived", "Person 3.0 m ahead.", "a car on your left", "hello", ""):
        assert parse_cue(route_or_noise) == (), route_or_noise


def test_the_reaction_comes_reaction_s_after_hearing_not_before():
    walker = RouteWalker(EAST)
    assert walker.reaction_s == VipModel().t_react_s == 2.0
    for _ in range(10):
        walker.step(0.1)
    heard = walker.time_s
    assert walker.hear("step left") == ("left",)
    while walker.time_s < heard + 2.0 - 1e-9:
        assert walker.side_step_target_m == 0.0
        walker.step(0.1)
    assert walker.side_step_target_m == pytest.approx(-0.4)
    assert walker.reactions[0].react_s == pytest.approx(heard + 2.0)
    # a reaction due inside a step takes effect exactly then: stop at t = 3.05 s, not at a step's end
    w = RouteWalker(EAST, 1.0)
    w.hear("Stop!", now_s=1.05)
    for _ in range(12):
        w.step(0.25)
    assert w.time_s == pytest.approx(3.0) and w.along_m == pytest.approx(3.0)
    w.step(0.25)
    assert w.along_m == pytest.approx(3.05)  # walked until 3.05 s, stands since
    for _ in range(7):
        w.step(0.25)
    assert w.time_s == pytest.approx(5.0) and w.along_m == pytest.approx(3.05)
    w.step(0.25)
    assert w.along_m == pytest.approx(3.05 + 0.2)  # the stop (2 s) ended at 5.05 s


def test_stop_until_go_and_side_steps_capped_and_back_to_centre():
    w = RouteWalker(EAST, 1.0, imperfection=WalkerImperfection(reaction_s=0.5))
    w.hear("Stop")  # stops at 0.5 s for 2 s ...
    w.hear("go on", now_s=1.0)  # ... unless told to go on: walks again at 1.5 s
    for _ in range(30):
        w.step(0.1)
    assert w.along_m == pytest.approx(0.5 + 1.5)
    for _ in range(3):
        w.hear("keep left")
    w.hear("far right", now_s=w.time_s + 0.01)
    w.step(0.55)
    assert w.side_step_target_m == pytest.approx(-0.8 + 0.8)  # capped at -0.8, then two steps right
    w.hear("left")
    w.step(0.6)
    assert w.side_step_target_m == pytest.approx(-0.4)
    w.hear("Way clear")
    w.step(0.6)
    assert w.side_step_target_m == 0.0
    assert w.hear("in 10 m turn right onto King Street") == () and w.pending_reactions == ()
    assert RouteWalker(EAST, vip=VipModel(t_react_s=1.25)).reaction_s == 1.25


def test_on_a_footpath_the_vip_steps_as_far_as_told_up_to_the_kerb_and_drift_never_carries_them_off_it():
    """Capped at 0.8 m, a VIP told "Go right" round a second person could not get past them (crowded seed 0,
    t = 134-140 s: four cues, no step, a collision); the footpath is 4.35 m wide."""
    left, right = footpath_lateral_range_m()
    assert left == pytest.approx(-2.0 + 0.15 + VIP_BODY_RADIUS_M) and right == pytest.approx(2.5 - VIP_BODY_RADIUS_M)
    assert scenario("crowded").route_walker(EAST).footpath_m == (left, right)
    w = RouteWalker(EAST, 1.0, imperfection=WalkerImperfection(reaction_s=0.5), footpath_m=(left, right))
    for k in range(3):
        w.hear("right", now_s=w.time_s + 0.01 * k)
    w.step(0.6)
    assert w.side_step_target_m == pytest.approx(1.2)  # beyond the old 0.8 m cap
    for k in range(10):
        w.hear("left", now_s=w.time_s + 0.01 * k)
    for _ in range(100):
        state = w.step(0.1)
    assert w.side_step_target_m == pytest.approx(left) and state.lateral_offset_m == pytest.approx(left, abs=1e-3)
    # the drift wanders, the cane finds the kerb: never past it
    drifting = RouteWalker(np.array([[0.0, 0.0], [0.0, 5000.0]]), 1.2, seed=3, footpath_m=(left, right),
                           imperfection=WalkerImperfection(drift_sigma_m=0.8, max_drift_m=3.0, reaction_s=0.1))
    drifting.hear("far left")
    laterals = [drifting.step(0.2).lateral_offset_m for _ in range(3000)]
    assert min(laterals) == pytest.approx(left) and max(laterals) <= right
    assert sum(v == left for v in laterals) > 10  # it did press against the kerb
    with pytest.raises(ValueError, match="footpath_m"):
        RouteWalker(EAST, footpath_m=(0.5, 1.0))
    with pytest.raises(ValueError, match="footpath_m"):
        RouteWalker(EAST, footpath_m=(float("nan"), 1.0))


def _walk_past(scene: RouteScene, walker: RouteWalker, until_m: float, warn_at_m: float | None = None, cue: str = "step left"):
    clearances, warned = [], False
    while walker.along_m < until_m:
        if warn_at_m is not None and not warned and walker.along_m >= warn_at_m:
            walker.hear(cue)
            warned = True
        state = walker.step(0.1)
        clearances.append(scene.clearance_m(state.position_ned_m))
    return np.array(clearances)


def test_a_vip_walks_into_a_pedestrian_unless_told_to_step_left_in_time():
    route = default_route()
    scene = RouteScene(route.path_ne_m, seed=0, mix=ObstacleMix.none())
    assert abs(scene.leg_at(30.0).bearing_rad - math.pi / 2) < math.radians(5)  # Schoolhill heads east here
    scene.add_obstacle("pedestrian", 30.0, 0.2)  # standing on the footpath, just right of the VIP's line
    unwarned = _walk_past(scene, RouteWalker(route.path_ne_m), 36.0)
    assert unwarned.min() <= 0.0  # a collision
    warned = _walk_past(scene, RouteWalker(route.path_ne_m), 36.0, warn_at_m=30.0 - 8.0)
    assert warned.min() > 0.0
    late = _walk_past(scene, RouteWalker(route.path_ne_m), 36.0, warn_at_m=30.0 - 1.5)  # heard too late to react (2 s)
    assert late.min() <= 0.0


# --- the imperfect walker --------------------------------------------------------------------------------------
def _track(seed: int, imperfection: WalkerImperfection, steps: int = 12000, dt: float = 0.1):
    w = RouteWalker(np.array([[0.0, 0.0], [5000.0, 0.0]]), 1.2, imperfection=imperfection, seed=seed)
    along, lateral, pace = [], [], []
    for _ in range(steps):
        s = w.step(dt)
        along.append(s.along_m)
        lateral.append(s.lateral_offset_m)
        pace.append(w.current_speed_m_s)
    return np.array(along), np.array(lateral), np.array(pace)


def test_an_imperfect_walker_stays_within_bounds_and_is_reproducible():
    imperfection = WalkerImperfection.typical()
    along, lateral, pace = _track(4, imperfection)
    assert pace.min() >= 1.2 - 0.2 - 1e-9 and pace.max() <= 1.2 + 0.2 + 1e-9
    assert pace.std() > 0.04  # the pace does wander
    speed = np.diff(along) / 0.1  # less in a step where a stop begins or ends
    assert speed.max() <= 1.4 + 1e-9 and speed.min() >= 0.0
    stood = 0.1 * np.sum(1.0 - speed / pace[1:])
    assert 5.0 < stood < 60.0  # about 10 stops of 1-3 s in 20 min
    assert np.abs(lateral).max() <= 0.8 + 1e-9 and 0.1 < lateral.std() < 0.5  # ~0.3 m drift
    again = _track(4, imperfection)
    assert np.array_equal(along, again[0]) and np.array_equal(lateral, again[1])
    other = _track(5, imperfection)
    assert not np.array_equal(along, other[0])
    perfect_along, perfect_lateral, _ = _track(4, WalkerImperfection(), steps=100)
    assert np.allclose(np.diff(perfect_along), 0.12) and not perfect_lateral.any()


def test_hearing_does_not_change_the_pace_noise():
    imperfection = WalkerImperfection(speed_sigma_m_s=0.1, drift_sigma_m=0.3)
    path = np.array([[0.0, 0.0], [500.0, 0.0]])
    a = RouteWalker(path, imperfection=imperfection, seed=2)
    b = RouteWalker(path, imperfection=imperfection, seed=2)
    b.hear("hello")  # not understood: nothing happens
    for _ in range(500):
        sa, sb = a.step(0.1), b.step(0.1)
        assert _same_state(sa, sb)


def test_imperfection_is_validated():
    with pytest.raises(ValueError):
        WalkerImperfection(speed_sigma_m_s=-0.1)
    with pytest.raises(ValueError):
        WalkerImperfection(stop_duration_s=(3.0, 1.0))
    with pytest.raises(ValueError):
        WalkerImperfection(cue_miss_probability=1.5)
    assert WalkerImperfection().perfect and not WalkerImperfection.typical().perfect


# --- the scenarios ---------------------------------------------------------------------------------------------
def test_scenario_names():
    assert SCENARIOS == ("footpath", "parked-cars", "crowded", "road-closure", "random")
    assert SCENARIO_NAMES == ("default",) + SCENARIOS
    with pytest.raises(ValueError, match="unknown scenario"):
        scenario("motorway")


@pytest.mark.parametrize("name", SCENARIO_NAMES)
def test_each_scenario_builds_on_the_default_route(name):
    route = default_route()
    sc = scenario(name, seed=1)
    assert isinstance(sc, WalkScenario) and sc.name == name and sc.seed == 1
    scene = sc.route_scene(route.path_ne_m, route.frame)
    walker = sc.route_walker(route.path_ne_m)
    assert walker.imperfection == sc.imperfection
    footprints = scene.obstacle_footprints(time_s=0.0)
    assert footprints
    clear = scene.clearance_m(route.path_ne_m, time_s=0.0)
    assert clear.shape == (len(route.path_ne_m),)
    state = walker.step(0.1)
    frame = scene.render(state.along_m, state.position_ned_m[:2], np.r_[state.position_ned_m[:2] - [0.0, 3.0], -3.5], math.pi / 2, 0.1)
    assert frame.vip_instance > 0


def _per_100_m(scene: RouteScene, kind: str) -> float:
    return scene.counts().get(kind, 0) / scene.length_m * 100.0


def test_footpath_is_clear_on_the_vips_line():
    route = default_route()
    scene = scenario("footpath", 2).route_scene(route.path_ne_m, route.frame)
    assert "pedestrian" not in scene.counts() and "car on footpath" not in scene.counts()
    line = scene._route_samples
    for t in (0.0, 60.0, 120.0, 240.0):
        assert scene.clearance_m(line, time_s=t).min() > 0.0


def test_parked_cars_and_crowded_have_their_obstacles():
    route = default_route()
    cars = scenario("parked-cars", 0).route_scene(route.path_ne_m, route.frame)
    assert _per_100_m(cars, "car") > 8.0 and _per_100_m(cars, "car on footpath") > 2.0
    half_on = [f for f in cars.obstacle_footprints() if f.kind == "car on footpath"]
    assert all(0.6 - 1e-6 <= abs(o.lateral_m) - 0.9 <= 1.4 for o in cars.obstacles if o.kind == "car on footpath") and half_on
    crowd = scenario("crowded", 0).route_scene(route.path_ne_m, route.frame)
    assert _per_100_m(crowd, "pedestrian") > 6.0 and _per_100_m(crowd, "walking pedestrian") > 10.0


def test_road_closure_is_60_percent_along_on_a_street_with_a_detour():
    from mission.osm_map import load_walk_graph
    from mission.routing import RoutePlanner

    route = default_route()
    sc = scenario("road-closure")
    assert sc.closures == (ROAD_CLOSURE,)
    scene = sc.route_scene(route.path_ne_m, route.frame)
    barriers = [o for o in scene.obstacles if o.kind == "barrier"]
    assert len(barriers) == 2
    assert 0.5 < barriers[0].along_m / scene.length_m < 0.7
    # walking on unwarned, the VIP runs into the barrier
    walker = sc.route_walker(route.path_ne_m)
    hit = False
    while walker.along_m < barriers[0].along_m + 2.0 and not hit:
        state = walker.step(0.1)
        gap, what = scene.nearest_obstacle(state.position_ned_m)
        hit = gap <= 0.0 and what.kind == "barrier"
    assert hit
    planner = RoutePlanner(load_walk_graph())
    first = planner.route(DEFAULT_START, DEFAULT_DESTINATION)
    assert planner.block_near(*ROAD_CLOSURE, 4.0)  # what the guided walk closes when its camera sees the barriers
    detour = planner.route(DEFAULT_START, DEFAULT_DESTINATION)
    assert first.length_m < detour.length_m < 1.5 * first.length_m


def test_default_scenario_is_todays_walk():
    route = default_route()
    sc = scenario("default")
    assert sc.obstacles_per_100_m == 6.0 and sc.closures == () and sc.imperfection.perfect
    old = RouteScene(route.path_ne_m, seed=1, obstacles_per_100_m=6.0)
    new = sc.route_scene(route.path_ne_m, route.frame, seed=1)
    assert old.obstacle_footprints() == new.obstacle_footprints()
    w = sc.route_walker(route.path_ne_m)
    assert w.speed_m_s == VipModel().walking_speed_m_s and w.imperfection == WalkerImperfection()


def test_random_scenarios_are_seeded_draws():
    a, b, c = scenario("random", 3), scenario("random", 3), scenario("random", 4)
    assert a == b and a != c
    draws = [scenario("random", s) for s in range(40)]
    assert {bool(d.closures) for d in draws} == {True, False}
    for d in draws:
        m = d.obstacles
        assert 0 <= m.cars_per_100_m <= 14 and 0 <= m.pedestrians_per_100_m <= 10 and 0 <= m.walking_pedestrians_per_100_m <= 15
        assert 1.5 <= d.imperfection.reaction_s <= 2.5 and d.imperfection.max_speed_change_m_s == 0.2
    with pytest.raises(ValueError, match="LocalFrame"):
        next(d for d in draws if d.closures).route_scene(default_route().path_ne_m)
