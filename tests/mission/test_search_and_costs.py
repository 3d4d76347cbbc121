"""The search layer and the cost model on their own: admissible heuristic, weights, edge cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
from osmnx.distance import great_circle

from mission.geodesy import distance_m
from mission.search import CsrSearchGraph, haversine_lower_bound_m
from mission.walkability import WalkabilityWeights, has_sidewalk, way_factor


def test_haversine_heuristic_never_exceeds_a_real_distance():
    rng = np.random.default_rng(0)
    for _ in range(500):
        lat1, lat2 = rng.uniform(-85, 85, 2)
        lon1 = rng.uniform(-180, 180)
        lon2 = lon1 + rng.uniform(-0.05, 0.05)
        lat2 = lat1 + (lat2 - lat1) * 1e-3
        bound = haversine_lower_bound_m(math.radians(lat1), math.radians(lon1), math.radians(lat2), math.radians(lon2))
        assert bound <= distance_m(lat1, lon1, lat2, lon2) + 1e-9  # ellipsoidal geodesic (pyproj)
        assert bound <= great_circle(lat1, lon1, lat2, lon2) + 1e-9  # osmnx's edge lengths
        assert bound >= 0.98 * distance_m(lat1, lon1, lat2, lon2)  # and still a useful bound


def test_search_graph_handles_multi_start_costs_and_closed_arcs():
    # 0 -> 1 -> 3 (cost 2), 0 -> 2 -> 3 (cost 5); states at made-up positions
    graph = CsrSearchGraph(4, np.array([0, 1, 0, 2]), np.array([1, 3, 2, 3]), np.array([1.0, 1.0, 2.0, 3.0]), np.zeros(4), np.zeros(4))
    for search in (graph.dijkstra, lambda s, t: graph.astar(s, t, 0.0, 0.0)):
        result = search([(0, 0.5)], [(3, 0.25)])
        assert result.states == [0, 1, 3] and result.cost == pytest.approx(2.75)
    graph.set_arc_weights([graph.arc_between(1, 3)], [math.inf])
    assert graph.dijkstra([(0, 0.0)], [(3, 0.0)]).states == [0, 2, 3]
    assert graph.astar([(0, 0.0)], [(3, 0.0)], 0.0, 0.0).cost == pytest.approx(5.0)
    graph.set_arc_weights([graph.arc_between(2, 3)], [math.inf])
    assert graph.dijkstra([(0, 0.0)], [(3, 0.0)]) is None
    assert graph.astar([(0, 0.0)], [(3, 0.0)], 0.0, 0.0) is None
    # starting from the cheaper of two starts
    assert graph.dijkstra([(0, 10.0), (1, 0.0)], [(1, 0.0)]).cost == 0.0
    with pytest.raises(KeyError):
        graph.arc_between(3, 0)
    with pytest.raises(ValueError):
        CsrSearchGraph(2, np.array([0]), np.array([1]), np.array([-1.0]), np.zeros(2), np.zeros(2))


def test_way_factors_prefer_footways_and_sidewalks():
    weights = WalkabilityWeights()
    footway = way_factor({"highway": "footway"}, weights)
    with_sidewalk = way_factor({"highway": "residential", "sidewalk": "both"}, weights)
    bare_street = way_factor({"highway": "residential"}, weights)
    major_with_sidewalk = way_factor({"highway": "primary", "sidewalk": "left"}, weights)
    major = way_factor({"highway": "primary", "sidewalk": "no"}, weights)
    steps = way_factor({"highway": "steps"}, weights)
    assert footway < with_sidewalk < bare_street < major_with_sidewalk < major
    assert steps == weights.steps_factor
    assert way_factor({"highway": ["footway", "primary"]}, weights) == weights.major_road_factor  # merged edge: worst way
    assert has_sidewalk({"sidewalk:right": "yes"}) and not has_sidewalk({"sidewalk": "none"})


@pytest.mark.parametrize(
    "bad",
    [{"footway_factor": 0.5}, {"steps_factor": math.nan}, {"turn_penalty_m": -1.0}, {"turn_threshold_deg": 270.0}],
)
def test_weights_that_would_undercut_distance_are_refused(bad):
    with pytest.raises(ValueError):
        WalkabilityWeights(**bad)


def test_bounded_dijkstra_widens_its_search_for_a_long_detour():
    """Two points 100 m apart whose direct arc is closed: the only way round is ~10 km, far past the first bound."""
    lat = np.array([57.15, 57.1509, 57.20])
    lon = np.array([-2.10, -2.10, -2.10])
    graph = CsrSearchGraph(3, np.array([0, 0, 2]), np.array([1, 2, 1]), np.array([100.0, 5600.0, 5500.0]), lat, lon)
    graph.set_arc_weights([0], [math.inf])
    result = graph.dijkstra([(0, 0.0)], [(1, 0.0)], goal_lat_deg=57.1509, goal_lon_deg=-2.10)
    assert result.states == [0, 2, 1] and result.cost == pytest.approx(11100.0)
    assert graph.searches_run == 2, "the first, bounded run must have been widened"
    assert graph.astar([(0, 0.0)], [(1, 0.0)], 57.1509, -2.10).cost == pytest.approx(11100.0)
    # a final cost that pushes the best goal past the bound must not hide a cheaper goal outside the ball
    near_but_costly = graph.dijkstra([(0, 0.0)], [(1, 0.0), (2, 0.0)], goal_lat_deg=57.1509, goal_lon_deg=-2.10)
    assert near_but_costly.states == [0, 2] and near_but_costly.cost == pytest.approx(5600.0)
