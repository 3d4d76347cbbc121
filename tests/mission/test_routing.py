"""Routing on the real shipped map: against networkx, A* against Dijkstra, closures and re-planning."""

from __future__ import annotations

import math
import random

import networkx as nx
import numpy as np
import pytest

from mission.errors import InvalidCoordinateError, NoRouteError, PointOffMapError
from mission.geodesy import distance_m, polyline_length_m
from mission.routing import RoutePlanner
from mission.walkability import CostModel, WalkabilityWeights, way_factor

from .conftest import DEMO_DESTINATION, DEMO_START, NELSON_LANE, NELSON_STREET_BRIDGE


def _node_pairs(graph, count, seed=7):
    rng = random.Random(seed)
    nodes = sorted(graph.nodes)
    return [tuple(rng.sample(nodes, 2)) for _ in range(count)]


def _random_points(network, count, seed=11):
    """Points a few metres off random edges of the map."""
    rng = np.random.default_rng(seed)
    points = []
    for _ in range(count):
        e = int(rng.integers(network.n_edges))
        i = int(rng.integers(len(network.edge_lat[e])))
        points.append((float(network.edge_lat[e][i] + rng.normal(0, 2e-5)), float(network.edge_lon[e][i] + rng.normal(0, 2e-5))))
    return points


@pytest.mark.parametrize("algorithm", ["dijkstra", "astar"])
def test_route_length_equals_networkx_shortest_path(walk_graph, distance_planner, algorithm):
    for source, target in _node_pairs(walk_graph, 40):
        expected = nx.shortest_path_length(walk_graph, source, target, weight="length")
        route = distance_planner.route_between_nodes(source, target, algorithm)
        assert route.length_m == pytest.approx(expected, rel=1e-9, abs=1e-6)
        assert route.cost == pytest.approx(expected, rel=1e-9, abs=1e-6)
        assert route.nodes[0] == source and route.nodes[-1] == target
        for u, v in zip(route.nodes, route.nodes[1:]):
            assert walk_graph.has_edge(u, v)


def test_astar_equals_dijkstra_between_points(network):
    for cost in ("distance", "walkable"):
        planner = RoutePlanner(network, cost)
        points = _random_points(network, 30)
        for start, end in zip(points, points[1:]):
            a = planner.route(start, end, "astar")
            d = planner.route(start, end, "dijkstra")
            assert a.cost == pytest.approx(d.cost, rel=1e-9, abs=1e-6), (cost, start, end)


def test_walkable_cost_without_turn_penalties_equals_networkx_with_the_same_weights(walk_graph, network):
    weights = WalkabilityWeights(turn_penalty_m=0.0, major_road_crossing_penalty_m=0.0)
    planner = RoutePlanner(network, CostModel.walkable(weights))

    def edge_weight(u, v, parallel):
        return min(d["length"] * way_factor(d, weights) for d in parallel.values())

    for source, target in _node_pairs(walk_graph, 25, seed=3):
        expected = nx.shortest_path_length(walk_graph, source, target, weight=edge_weight)
        for algorithm in ("dijkstra", "astar"):
            assert planner.route_between_nodes(source, target, algorithm).cost == pytest.approx(expected, rel=1e-9)


def test_turn_penalties_are_costed_exactly_like_networkx_on_the_line_graph(network, walkable_planner):
    """The edge-based search must equal a plain Dijkstra on an explicitly built line graph."""
    line = nx.DiGraph()
    for e in range(network.n_edges):
        head = int(network.edge_head[e])
        for f in network.out_edges[head]:
            if f != network.edge_reverse[e]:
                line.add_edge(e, f, weight=walkable_planner.edge_cost[f] + walkable_planner.transition_penalty(e, f))
    rng = random.Random(5)
    checked = 0
    while checked < 15:
        a, b = rng.sample(range(network.n_nodes), 2)
        line.add_edges_from(("S", f, {"weight": walkable_planner.edge_cost[f]}) for f in network.out_edges[a])
        line.add_edges_from((e, "T", {"weight": 0.0}) for e in network.in_edges[b])
        try:
            expected = nx.shortest_path_length(line, "S", "T", weight="weight")
        finally:
            line.remove_node("S")
            line.remove_node("T")
        route = walkable_planner.route_between_nodes(network.node_ids[a], network.node_ids[b])
        assert route.cost == pytest.approx(expected, rel=1e-9)
        checked += 1


def _walkable_cost_of(planner, route):
    """Recompute a route's walkable cost from its legs: factor * length per leg plus penalties at each joint."""
    total = sum(planner.edge_cost[leg.edge] * leg.length_m / planner.network.edge_length_m[leg.edge] for leg in route.legs)
    for previous, leg in zip(route.legs, route.legs[1:]):
        total += planner.transition_penalty(previous.edge, leg.edge)
    return total


def test_walkable_route_is_cheaper_than_the_shortest_route_under_its_own_cost(network, distance_planner, walkable_planner):
    shortest = distance_planner.route(DEMO_START, DEMO_DESTINATION)
    walkable = walkable_planner.route(DEMO_START, DEMO_DESTINATION)
    assert walkable.length_m >= shortest.length_m - 1e-6
    assert walkable.cost >= walkable.length_m
    assert walkable.cost == pytest.approx(_walkable_cost_of(walkable_planner, walkable), rel=1e-9)
    assert walkable.cost <= _walkable_cost_of(walkable_planner, shortest) + 1e-6


def test_route_follows_real_edge_shapes_and_its_reported_length(distance_planner):
    route = distance_planner.route(DEMO_START, DEMO_DESTINATION)
    assert route.length_m > 800
    geodesic = polyline_length_m(route.latitudes_deg, route.longitudes_deg)
    assert geodesic == pytest.approx(route.length_m, rel=0.01)  # osmnx lengths are spherical, ours ellipsoidal
    assert len(route.latitudes_deg) > len(route.nodes), "curved ways bring their interior vertices"
    assert distance_m(route.latitudes_deg[0], route.longitudes_deg[0], *DEMO_START) < 5.0
    assert distance_m(route.latitudes_deg[-1], route.longitudes_deg[-1], *DEMO_DESTINATION) < 5.0


def test_start_and_destination_on_the_same_way_walk_straight_along_it(network, distance_planner):
    e = max(range(network.n_edges), key=lambda i: network.edge_length_m[i])
    lat, lon = network.edge_shape(e, 0.2, 0.8)
    route = distance_planner.route((lat[0], lon[0]), (lat[-1], lon[-1]))
    assert route.length_m == pytest.approx(0.6 * network.edge_length_m[e], rel=1e-3)
    back = distance_planner.route((lat[-1], lon[-1]), (lat[0], lon[0]))
    assert back.length_m == pytest.approx(route.length_m, rel=1e-6)


def test_point_far_from_any_way_is_refused(distance_planner):
    with pytest.raises(PointOffMapError, match="50 m"):
        distance_planner.route((57.20, -2.10), DEMO_DESTINATION)
    with pytest.raises(PointOffMapError):
        distance_planner.route(DEMO_START, (0.0, 0.0))


@pytest.mark.parametrize("bad", [(math.nan, -2.1), (91.0, -2.1), (57.15, 181.0), (57.15, math.inf), ("x", 1.0)])
def test_invalid_coordinates_are_refused(distance_planner, bad):
    with pytest.raises(InvalidCoordinateError):
        distance_planner.route(bad, DEMO_DESTINATION)


def test_unknown_algorithm_is_refused(distance_planner):
    with pytest.raises(InvalidCoordinateError, match="algorithm"):
        distance_planner.route(DEMO_START, DEMO_DESTINATION, "bellman")


def test_cut_off_destination_has_no_route(distance_planner):
    closed = distance_planner.block_near(*NELSON_STREET_BRIDGE, radius_m=1.0)
    assert len(closed) == 2
    with pytest.raises(NoRouteError, match="no walkable route"):
        distance_planner.route(DEMO_START, NELSON_LANE)
    with pytest.raises(NoRouteError):
        distance_planner.route(DEMO_START, NELSON_LANE, "astar")


def test_block_edge_closes_both_directions(network, distance_planner):
    u, v = network.node_ids[int(network.edge_tail[0])], network.node_ids[int(network.edge_head[0])]
    closed = distance_planner.block_edge(u, v)
    assert 0 in closed and int(network.edge_reverse[0]) in closed
    with pytest.raises(InvalidCoordinateError):
        distance_planner.block_edge(u, u + 987654321)


@pytest.mark.parametrize("cost", ["distance", "walkable"])
def test_replan_avoids_closures_and_starts_from_the_current_position(network, cost):
    planner = RoutePlanner(network, cost)
    first = planner.route(DEMO_START, DEMO_DESTINATION)
    # the VIP has walked a third of the way; the drone sees a closure on a later leg
    third = len(first.legs) // 3
    current = (float(first.legs[third].latitudes_deg[-1]), float(first.legs[third].longitudes_deg[-1]))
    ahead = first.legs[2 * len(first.legs) // 3]
    closed = planner.block_edges([ahead.edge])
    assert ahead.edge in closed
    second = planner.replan(current, first)
    assert not set(second.edges) & planner.blocked_edges
    assert distance_m(second.latitudes_deg[0], second.longitudes_deg[0], *current) < 1.0
    assert distance_m(second.latitudes_deg[-1], second.longitudes_deg[-1], first.end.latitude_deg, first.end.longitude_deg) < 0.5
    # a second closure: both stay closed for the rest of the walk
    later = second.legs[len(second.legs) // 2]
    planner.block_edges([later.edge])
    third_route = planner.replan(current, second, "astar")
    assert not set(third_route.edges) & planner.blocked_edges
    assert ahead.edge in planner.blocked_edges and later.edge in planner.blocked_edges
    assert third_route.cost >= second.cost - 1e-6


def test_replan_with_no_closure_on_the_way_keeps_the_remaining_route(distance_planner):
    first = distance_planner.route(DEMO_START, DEMO_DESTINATION)
    current = (float(first.legs[3].latitudes_deg[0]), float(first.legs[3].longitudes_deg[0]))
    distance_planner.block_near(57.1560, -2.1070, 10.0)  # far from the route
    again = distance_planner.replan(current, first)
    remaining = sum(leg.length_m for leg in first.legs[3:])
    assert again.length_m == pytest.approx(remaining, rel=1e-6)


def test_closure_radius_blocks_every_edge_it_touches(network, distance_planner):
    closed = distance_planner.block_near(*DEMO_START, radius_m=30.0)
    for e in closed:
        assert e in distance_planner.blocked_edges
    assert set(network.edges_within(*DEMO_START, 30.0)) <= set(closed)
    with pytest.raises(InvalidCoordinateError):
        distance_planner.block_near(*DEMO_START, radius_m=-1.0)
