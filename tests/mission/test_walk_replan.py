"""A re-plan round a closure on the bundled OSM map: the way ahead is shut, the VIP is led back to the
corner they came through, and the new route from there avoids every closed edge."""

from __future__ import annotations

import math

import pytest

from flightstack.local_frame import LocalFrame
from mission.errors import MissionError
from mission.osm_map import load_walk_graph
from mission.routing import RoutePlanner
from mission.walk_replan import CLOSURE_AHEAD_M, replan_round_closure

START = (57.147814, -2.102293)
DESTINATION = (57.14916, -2.09757)


def _point_along(route, along_m: float) -> tuple[float, float]:
    frame = LocalFrame(START[0], START[1], 0.0)
    ned = frame.to_ned(route.latitudes_deg, route.longitudes_deg)
    done = 0.0
    for a, b in zip(ned[:-1], ned[1:], strict=True):
        seg = math.hypot(b[0] - a[0], b[1] - a[1])
        if done + seg >= along_m:
            f = (along_m - done) / seg
            lat, lon, _ = frame.from_ned(a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]), 0.0)
            return float(lat), float(lon)
        done += seg
    raise AssertionError("along_m beyond the route")


@pytest.fixture(scope="module")
def network():
    return load_walk_graph()


def test_the_closure_ahead_is_avoided_and_the_vip_led_back_to_the_corner(network):
    planner = RoutePlanner(network)
    route = planner.route(START, DESTINATION)
    along = 0.5 * route.length_m
    vip = _point_along(route, along)
    result = replan_round_closure(planner, route, vip, along, DESTINATION)
    assert result.blocked_edges >= 1
    assert not set(result.route.edges) & set(planner.blocked_edges)
    closure_expected = _point_along(route, along + CLOSURE_AHEAD_M)
    frame = LocalFrame(*closure_expected, 0.0)
    off = frame.to_ned(*result.closure_latlon)
    assert math.hypot(off[0], off[1]) < 0.5  # the closure is 4 m ahead along the route, not 4 m off it
    # led back along the way they came: from the VIP to the new route's first point
    assert result.lead_in_latlon[0] == pytest.approx(vip, abs=1e-7)
    start = (float(result.route.latitudes_deg[0]), float(result.route.longitudes_deg[0]))
    assert result.lead_in_latlon[-1] == pytest.approx(start, abs=1e-6)
    assert 0.0 < result.lead_in_m < along + 1.0


def test_no_route_left_is_a_mission_error(network):
    planner = RoutePlanner(network)
    route = planner.route(START, DESTINATION)
    end = (float(route.latitudes_deg[-1]), float(route.longitudes_deg[-1]))
    for lat, lon in zip(route.latitudes_deg, route.longitudes_deg, strict=True):  # everything round the destination shut
        planner.block_near(float(lat), float(lon), 25.0)
    planner.block_near(end[0], end[1], 60.0)
    with pytest.raises(MissionError):
        replan_round_closure(planner, route, (float(route.latitudes_deg[3]), float(route.longitudes_deg[3])), None, DESTINATION)
