"""Steps, crossings and kerbs on real routes of the bundled map, announced before the VIP reaches them.

The bundled Aberdeen extract has 8 ``highway=steps`` ways (no step_count,
incline or handrail) and 23 crossing nodes (``crossing=traffic_signals``,
``highway=crossing`` with ``crossing_ref=pelican|zebra``), but no kerb tags
and no ``footway=crossing`` ways: those are tested on a small map written here.
"""

from __future__ import annotations

import functools
import gzip
import math
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np
import pytest
from shapely.geometry import LineString

from flightstack.local_frame import LocalFrame
from mission.cue_policy import CueScheduler
from mission.cues import RouteTracker, turn_by_turn
from mission.geodesy import distance_m
from mission.network import WalkNetwork
from mission.osm_map import DEFAULT_MAP_PATH, load_walk_graph
from mission.route_features import RouteFeature, route_features
from mission.routing import RoutePlanner
from perception.vip_model import VipModel

from .conftest import DEMO_DESTINATION, DEMO_START

LEAD_M, FINAL_M, STEP_M = 10.0, 2.0, 0.5

# Real routes on the bundled map (found by routing through its steps ways and crossing nodes).
STEPS_ROUTE = ((57.148318, -2.0987600), (57.148039, -2.0975749))  # pedestrian street, steps (way 256787689), Flourmill Lane
CROSSING_ROUTE = ((57.1539194, -2.0995066), (57.1544399, -2.0996941))  # footway across Mounthooly at the lights (node 36236401)
LONG_ROUTE = ((57.1477263, -2.0991399), (57.1537359, -2.0992615))  # 785 m: two flights of steps, then two signalised crossings
REROUTE_START, REROUTE_DESTINATION = (57.1481337, -2.0992456), (57.1480621, -2.0998500)  # pedestrian streets by Schoolhill


@functools.lru_cache(maxsize=1)
def osm_xml() -> tuple[dict[int, tuple[float, float]], dict[int, dict[str, str]], list[dict[str, str]]]:
    """The bundled file read directly (not through the loader): node positions, node tags, way tags."""
    with gzip.open(DEFAULT_MAP_PATH) as handle:
        root = ET.parse(handle).getroot()
    positions = {int(n.get("id")): (float(n.get("lat")), float(n.get("lon"))) for n in root.iter("node")}
    node_tags = {int(n.get("id")): {t.get("k"): t.get("v") for t in n.iter("tag")} for n in root.iter("node")}
    way_tags = [{t.get("k"): t.get("v") for t in w.iter("tag")} for w in root.iter("way")]
    return positions, node_tags, way_tags


def scheduler(lead_m: float = LEAD_M, final_m: float = FINAL_M) -> CueScheduler:
    """The walk's cue policy (the one that announces features to the VIP), at this file's distances."""
    return CueScheduler(lead_m=lead_m, final_m=final_m, closer_by_m=1.5, repeat_s=10.0, forget_s=5.0)


def feature_texts(cues) -> list[str]:
    """The feature announcements among the cues, without the full stop the cue adds."""
    return [c.text.removesuffix(".") for c in cues if c.key.startswith("feature:")]


def walk(route, tracker: RouteTracker, step_m: float = STEP_M):
    """(along_m, feature texts said there) for a VIP walking the route's shape every ``step_m`` metres."""
    lat, lon = route.latitudes_deg, route.longitudes_deg
    frame = LocalFrame(float(lat[0]), float(lon[0]), 0.0)
    line = LineString(frame.to_enu(lat, lon)[:, :2])
    cues = scheduler()
    said = []
    for i, d in enumerate(np.append(np.arange(0.0, line.length, step_m), line.length)):
        p = line.interpolate(float(d))
        la, lo, _ = frame.from_enu(p.x, p.y, 0.0)
        progress = tracker.progress(float(la), float(lo))
        for text in feature_texts(cues.route_cues(float(i), progress, tracker.features)):
            said.append((progress.along_track_m, text))
    return said


def assert_announced_at_lead(feature: RouteFeature, said_at: float):
    """Said once the VIP is within the lead distance, and no later than one walking step after."""
    expected = max(0.0, feature.along_m - LEAD_M)
    assert expected - 1e-6 <= said_at <= expected + STEP_M + 0.05, (feature, said_at)


# -- the map's tags survive the loader ----------------------------------------------------------
def test_bundled_map_tags_reach_the_network(network, map_cache_dir):
    positions, node_tags, way_tags = osm_xml()
    assert sum(1 for t in way_tags if t.get("highway") == "steps") == 8
    crossings = {n for n, t in node_tags.items() if "crossing" in t or t.get("highway") == "crossing"}
    assert len(crossings) == 23
    assert not any("kerb" in t or t.get("barrier") == "kerb" for t in node_tags.values())

    on_edges = {t.osm_id: t for nodes in network.edge_tagged_nodes for t in nodes}
    assert set(on_edges) == crossings  # every crossing node, kept as a graph node or merged into an edge
    assert dict(on_edges[1081349476].tags) == {"crossing": "traffic_signals", "traffic_signals:sound": "yes"}
    assert dict(on_edges[1502809527].tags) == {"highway": "crossing", "crossing_ref": "zebra"}
    for n, t in on_edges.items():
        assert (t.latitude_deg, t.longitude_deg) == pytest.approx(positions[n], abs=1e-9)
    # the GraphML cache gives the same
    cached = WalkNetwork(load_walk_graph(cache_dir=map_cache_dir))
    assert {t.osm_id: dict(t.tags) for nodes in cached.edge_tagged_nodes for t in nodes} == {n: dict(t.tags) for n, t in on_edges.items()}
    steps = [e for e in range(network.n_edges) if network.edge_highway(e) == "steps"]
    assert len(steps) == 16 and all(isinstance(network.edge_tags[e].get("reversed"), bool) for e in steps)


# -- steps ----------------------------------------------------------------------------------------
def test_steps_on_a_real_route_are_found_where_the_steps_begin(distance_planner):
    route = distance_planner.route(*STEPS_ROUTE)
    (steps,) = route_features(route)
    i = next(i for i, leg in enumerate(route.legs) if leg.highway == "steps")
    assert steps.kind == "steps"
    assert steps.along_m == pytest.approx(sum(leg.length_m for leg in route.legs[:i]))
    assert steps.length_m == pytest.approx(route.legs[i].length_m)
    positions, _, _ = osm_xml()
    assert (steps.latitude_deg, steps.longitude_deg) == pytest.approx(positions[2624214498], abs=1e-7)  # the steps way's first node
    tracker = RouteTracker(route)
    assert tracker.progress(steps.latitude_deg, steps.longitude_deg).along_track_m == pytest.approx(steps.along_m, abs=0.3)
    assert steps.details.get("step_count") is None and steps.details.get("incline") is None  # not tagged in this extract
    assert steps.text(10.0) == "Steps in 10 m" and steps.final_text() == "Steps now"


def test_steps_are_announced_at_the_lead_distance_and_again_just_before(distance_planner):
    route = distance_planner.route(*STEPS_ROUTE)
    tracker = RouteTracker(route)
    (steps,) = tracker.features
    said = walk(route, tracker)
    assert [text for _, text in said][1:] == ["Steps now"]
    assert re.fullmatch(r"Steps in (9|10) m", said[0][1])
    assert_announced_at_lead(steps, said[0][0])
    assert steps.along_m - FINAL_M - 1e-6 <= said[1][0] <= steps.along_m - FINAL_M + STEP_M + 0.05


def test_the_turn_cue_onto_steps_says_steps_are_ahead(distance_planner):
    route = distance_planner.route(*STEPS_ROUTE)
    (steps,) = route_features(route)
    cues = turn_by_turn(route)
    onto = next(c for c in cues if c.onto_steps)
    assert onto.along_m == pytest.approx(steps.along_m)
    assert onto.text(None) == "Continue straight; steps ahead"
    assert onto.text(12.0) == "in 12 m continue straight; steps ahead"
    assert not any("onto the steps" in c.text(None) for c in cues)


def test_a_reroute_onto_steps_warns_of_them_before_they_come(walkable_planner):
    before = walkable_planner.route(REROUTE_START, REROUTE_DESTINATION)
    assert not any(f.kind == "steps" for f in route_features(before))  # the walkable cost avoids steps while it can
    walkable_planner.block_edges([before.legs[1].edge])  # the drone sees the way ahead closed
    after = walkable_planner.replan(REROUTE_START, before)
    tracker = RouteTracker(after)
    (steps,) = [f for f in tracker.features if f.kind == "steps"]
    assert [c.text(None) for c in tracker.cues][1] == "Continue straight; steps ahead"
    said = walk(after, tracker)
    first = next(along for along, text in said if text.startswith("Steps in"))
    assert first <= steps.along_m - VipModel().view_ahead_m()  # heard while there is time to act on it
    assert_announced_at_lead(steps, first)
    assert [t for _, t in said].count("Steps now") == 1


# -- crossings ------------------------------------------------------------------------------------
def test_a_signalised_crossing_on_a_real_route(distance_planner):
    route = distance_planner.route(*CROSSING_ROUTE)
    tracker = RouteTracker(route)
    (crossing,) = tracker.features
    positions, _, _ = osm_xml()
    assert crossing.kind == "crossing" and crossing.details["osm_nodes"] == [36236401]
    assert (crossing.latitude_deg, crossing.longitude_deg) == pytest.approx(positions[36236401], abs=1e-7)
    assert tracker.progress(*positions[36236401]).along_track_m == pytest.approx(crossing.along_m, abs=0.3)
    assert crossing.details["type"] == "traffic_signals" and crossing.details["signals"] is True
    said = walk(route, tracker)
    assert len(said) == 1 and re.fullmatch(r"Crossing with traffic lights in (9|10) m", said[0][1])
    assert_announced_at_lead(crossing, said[0][0])


def test_a_long_route_announces_each_feature_once_in_route_order(distance_planner):
    route = distance_planner.route(*LONG_ROUTE)
    tracker = RouteTracker(route)
    features = tracker.features
    assert [f.kind for f in features] == ["steps", "steps", "crossing", "crossing"]
    assert [f.details.get("osm_nodes") for f in features[2:]] == [[36683875], [36683806]]
    starts = np.concatenate([[0.0], np.cumsum([leg.length_m for leg in route.legs])])
    step_starts = [starts[i] for i, leg in enumerate(route.legs) if leg.highway == "steps"]
    assert [f.along_m for f in features[:2]] == pytest.approx(step_starts)
    said = walk(route, tracker)
    leads = [(a, t) for a, t in said if not t.endswith(" now")]
    assert len(leads) == len(features)
    for feature, (along, text) in zip(features, leads):
        assert text.split(" in ")[0] == feature.text(LEAD_M).split(" in ")[0]
        assert_announced_at_lead(feature, along)
    assert [a for a, _ in said] == sorted(a for a, _ in said)
    assert [t for _, t in said].count("Steps now") == 2


def test_progress_reports_the_next_feature(distance_planner):
    route = distance_planner.route(*LONG_ROUTE)
    tracker = RouteTracker(route)
    first, second = tracker.features[:2]
    lat, lon = route.latitudes_deg[0], route.longitudes_deg[0]
    progress = tracker.progress(float(lat), float(lon))
    assert progress.next_feature == first
    assert progress.distance_to_next_feature_m == pytest.approx(first.along_m, abs=0.3)
    assert progress.feature_announcement() == "Steps in 10 m"
    past = tracker.progress(second.latitude_deg, second.longitude_deg)
    assert past.next_feature == second and past.distance_to_next_feature_m == pytest.approx(0.0, abs=0.3)
    end = tracker.progress(float(route.latitudes_deg[-1]), float(route.longitudes_deg[-1]))
    assert end.next_feature is None and end.distance_to_next_feature_m == math.inf


def test_a_route_along_streets_announces_nothing(distance_planner):
    route = distance_planner.route(DEMO_START, DEMO_DESTINATION)
    # it passes three crossing nodes, but walks along the road they cross (on its pavement)
    passed = {t.osm_id for leg in route.legs for t in leg.tagged_nodes}
    assert {1081349239, 36681776, 1496291742} <= passed
    assert route_features(route) == []
    tracker = RouteTracker(route)
    assert walk(route, tracker, step_m=2.0) == []
    assert not any(c.onto_steps for c in tracker.cues)


# -- every tag, on a small map ---------------------------------------------------------------------
TAGGED_OSM = """<?xml version='1.0' encoding='UTF-8'?>
<osm version="0.6">
  <node id="1" lat="57.15" lon="-2.1000"/>
  <node id="2" lat="57.15" lon="-2.0995"><tag k="kerb" v="lowered"/><tag k="tactile_paving" v="yes"/></node>
  <node id="3" lat="57.15" lon="-2.09945"><tag k="highway" v="crossing"/><tag k="crossing" v="traffic_signals"/>
    <tag k="traffic_signals:sound" v="yes"/></node>
  <node id="4" lat="57.15" lon="-2.0994"><tag k="kerb" v="raised"/></node>
  <node id="5" lat="57.15" lon="-2.0990"/>
  <node id="6" lat="57.15" lon="-2.0988"/>
  <node id="8" lat="57.15" lon="-2.0986"><tag k="kerb" v="flush"/></node>
  <node id="7" lat="57.15" lon="-2.0984"/>
  <node id="10" lat="57.1502" lon="-2.09945"/>
  <node id="11" lat="57.1498" lon="-2.09945"/>
  <way id="100"><nd ref="1"/><nd ref="2"/><tag k="highway" v="footway"/><tag k="footway" v="sidewalk"/></way>
  <way id="101"><nd ref="2"/><nd ref="3"/><nd ref="4"/><tag k="highway" v="footway"/><tag k="footway" v="crossing"/>
    <tag k="crossing:island" v="yes"/></way>
  <way id="102"><nd ref="4"/><nd ref="5"/><tag k="highway" v="footway"/><tag k="footway" v="sidewalk"/></way>
  <way id="103"><nd ref="5"/><nd ref="6"/><tag k="highway" v="steps"/><tag k="incline" v="down"/><tag k="step_count" v="12"/>
    <tag k="handrail:right" v="yes"/></way>
  <way id="104"><nd ref="6"/><nd ref="8"/><nd ref="7"/><tag k="highway" v="footway"/></way>
  <way id="105"><nd ref="10"/><nd ref="3"/><nd ref="11"/><tag k="highway" v="primary"/><tag k="name" v="Test Road"/></way>
</osm>
"""
TAGGED_POS = {1: -2.1000, 2: -2.0995, 3: -2.09945, 4: -2.0994, 5: -2.0990, 6: -2.0988, 8: -2.0986, 7: -2.0984}


@pytest.fixture(scope="module")
def tagged_planner(tmp_path_factory):
    root = tmp_path_factory.mktemp("tagged-map")
    path = root / "tagged.osm"
    path.write_text(TAGGED_OSM)
    load_walk_graph(path, cache_dir=root / "cache")
    return RoutePlanner(load_walk_graph(path, cache_dir=root / "cache"), "distance")  # the second load is the GraphML cache


def along(from_node: int, to_node: int) -> float:
    return distance_m(57.15, TAGGED_POS[from_node], 57.15, TAGGED_POS[to_node])


def near(metres: float):
    """Route lengths are osmnx's great-circle metres, distance_m the WGS84 ellipsoid's: 0.4 % apart at this latitude."""
    return pytest.approx(metres, rel=5e-3)


def test_every_tag_eastbound(tagged_planner):
    assert 8 not in tagged_planner.network.node_index  # the flush kerb was merged into its footway's edge
    route = tagged_planner.route_between_nodes(1, 7)
    features = route_features(route)
    assert [f.kind for f in features] == ["crossing", "kerb", "steps", "kerb"]
    crossing, far_kerb, steps, flush = features
    # one crossing: the footway=crossing way, its signalised node, its island, and the lowered kerb where it starts
    assert crossing.along_m == near(along(1, 2)) and crossing.length_m == near(along(2, 4))
    assert crossing.details["type"] == "traffic_signals" and crossing.details["osm_nodes"] == [3]
    assert crossing.details["island"] is True and crossing.details["sound"] is True and crossing.details["kerb"] == "lowered"
    assert crossing.text(10.0) == "Crossing with traffic lights in 10 m, traffic island in the middle, with a sound signal, lowered kerb"
    assert far_kerb.along_m == near(along(1, 4)) and far_kerb.text(10.0) == "Raised kerb in 10 m"
    assert steps.along_m == near(along(1, 5))
    assert steps.details["incline"] == "down" and steps.details["step_count"] == 12 and steps.details["handrail"] == "right"
    assert steps.text(10.0) == "Steps down in 10 m, 12 steps, handrail on the right" and steps.final_text() == "Steps down now"
    assert flush.along_m == near(along(1, 8)) and flush.text(3.0) == "Flush kerb in 3 m, level with the road"
    assert [c.text(None) for c in turn_by_turn(route)][1] == "Continue straight; steps ahead"


def test_every_tag_westbound_turns_sides_and_directions_round(tagged_planner):
    route = tagged_planner.route_between_nodes(7, 1)
    flush, steps, crossing, near_kerb = route_features(route)
    assert (flush.kind, steps.kind, crossing.kind, near_kerb.kind) == ("kerb", "steps", "crossing", "kerb")
    assert steps.details["incline"] == "up" and steps.details["handrail"] == "left"
    assert steps.text(5.0) == "Steps up in 5 m, 12 steps, handrail on the left"
    assert crossing.along_m == near(along(7, 4)) and crossing.details["kerb"] == "raised"
    assert near_kerb.along_m == near(along(7, 2)) and near_kerb.details["tactile_paving"] is True
    assert near_kerb.text(8.0) == "Lowered kerb in 8 m, tactile paving"


def test_walking_along_the_road_through_a_crossing_node_is_no_crossing(tagged_planner):
    assert route_features(tagged_planner.route_between_nodes(10, 11)) == []


def test_a_walk_that_starts_on_the_crossing_still_knows_what_it_is(tagged_planner):
    route = tagged_planner.route((57.15, -2.09948), (57.15, -2.0998))  # between the kerb and the signals, walking west
    (crossing, kerb) = route_features(route)
    assert crossing.kind == "crossing" and crossing.along_m == 0.0 and crossing.details["type"] == "traffic_signals"
    assert kerb.kind == "kerb" and kerb.details["kerb"] == "lowered"


# -- when they are said (the walk's cue policy) --------------------------------------------------------
def _feature(kind: str, along_m: float, **details) -> RouteFeature:
    return RouteFeature(kind, along_m, 57.15, -2.1, details)


@dataclass
class _Progress:
    """Route progress at ``along_track_m`` with no turn ahead (what the cue policy reads)."""

    along_track_m: float
    remaining_m: float = 100.0
    next_cue: None = None
    distance_to_next_cue_m: float = math.inf


def test_the_final_announcement_comes_after_the_lead():
    with pytest.raises(ValueError, match="final_m"):
        scheduler(lead_m=10.0, final_m=10.0)
    with pytest.raises(ValueError, match="final_m"):
        scheduler(lead_m=10.0, final_m=0.0)


def test_after_a_reroute_next_to_a_feature_only_the_first_words_are_said():
    cues = scheduler()
    features = [_feature("crossing", 1.0, type="zebra"), _feature("steps", 1.5), _feature("kerb", -5.0, kerb="lowered")]
    # inside final_m at once: "Steps ahead", not "Steps now" (never told of them); the kerb is behind
    assert feature_texts(cues.route_cues(0.0, _Progress(0.0), features)) == ["Zebra crossing ahead", "Steps ahead"]
    assert cues.route_cues(0.5, _Progress(0.5), features) == [] and cues.route_cues(1.0, _Progress(math.nan), features) == []


def test_each_text_is_said_once_even_when_the_vip_steps_back():
    cues = scheduler(lead_m=5.0, final_m=2.0)
    kerb = [_feature("kerb", 20.0, kerb="raised")]
    assert cues.route_cues(0.0, _Progress(10.0), kerb) == []
    assert feature_texts(cues.route_cues(1.0, _Progress(15.4), kerb)) == ["Raised kerb in 5 m"]
    for t, along in ((2.0, 14.0), (3.0, 19.0), (4.0, 25.0)):
        assert cues.route_cues(t, _Progress(along), kerb) == []
