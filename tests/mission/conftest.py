"""Shared fixtures: the shipped map is parsed once per test session, into a session-private cache."""

from __future__ import annotations

import pytest

from mission.network import WalkNetwork
from mission.osm_map import load_walk_graph
from mission.routing import RoutePlanner

DEMO_START = (57.147814, -2.102293)  # Schoolhill
DEMO_DESTINATION = (57.154677, -2.091661)  # Urquhart Road
# Nelson Street meets Nelson Lane's cul-de-sac by one edge: closing it cuts Nelson Lane off.
NELSON_STREET_BRIDGE = (57.154393, -2.0973902)
NELSON_LANE = (57.1543543, -2.0964969)


@pytest.fixture(scope="session")
def map_cache_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("map-cache")


@pytest.fixture(scope="session")
def walk_graph(map_cache_dir):
    return load_walk_graph(cache_dir=map_cache_dir)


@pytest.fixture(scope="session")
def network(walk_graph):
    return WalkNetwork(walk_graph)


@pytest.fixture
def distance_planner(network):
    """A fresh planner per test (closures are per planner), sharing the parsed network."""
    return RoutePlanner(network, "distance")


@pytest.fixture
def walkable_planner(network):
    return RoutePlanner(network, "walkable")
