"""Geodesy, waypoints, turn-by-turn cues and progress along a route, on the shipped map."""

from __future__ import annotations

import numpy as np
import pytest

from flightstack.local_frame import LocalFrame
from mission.cues import RouteTracker, count_turns, turn_by_turn
from mission.errors import InvalidCoordinateError
from mission.geodesy import WGS84, bearing_deg, distance_m, signed_turn_deg
from mission.waypoints import route_waypoints

from .conftest import DEMO_DESTINATION, DEMO_START


def test_local_frame_matches_geodesic_distances_and_round_trips():
    frame = LocalFrame(57.15, -2.10, 10.0)
    lon, lat, _ = WGS84.fwd(-2.10, 57.15, 0.0, 100.0)  # 100 m due north
    north, east, down = frame.to_ned(lat, lon, 10.0)
    assert north == pytest.approx(100.0, abs=0.01)
    assert east == pytest.approx(0.0, abs=0.01)
    assert down == 0.0  # PX4's frame: down is the altitude difference to the origin, no curvature drop
    lon_e, lat_e, _ = WGS84.fwd(-2.10, 57.15, 90.0, 250.0)
    e, n, u = frame.to_enu(lat_e, lon_e, 10.0)
    assert e == pytest.approx(250.0, abs=0.02) and abs(n) < 0.1
    back = frame.from_ned(north, east, down)
    assert back[0] == pytest.approx(lat, abs=1e-9) and back[1] == pytest.approx(lon, abs=1e-9) and back[2] == pytest.approx(10.0, abs=1e-6)


def test_local_frame_rejects_bad_home():
    with pytest.raises(ValueError, match="latitude"):
        LocalFrame(float("nan"), 0.0)
    with pytest.raises(ValueError, match="altitude"):
        LocalFrame(10.0, 0.0, float("inf"))


def test_bearings_and_turns():
    assert bearing_deg(57.15, -2.10, 57.16, -2.10) == pytest.approx(0.0, abs=1e-6)
    assert bearing_deg(57.15, -2.10, 57.15, -2.09) == pytest.approx(90.0, abs=0.01)
    assert signed_turn_deg(350.0, 80.0) == pytest.approx(90.0)
    assert signed_turn_deg(90.0, 0.0) == pytest.approx(-90.0)
    assert signed_turn_deg(0.0, 180.0) == pytest.approx(180.0)


def test_waypoints_are_spaced_and_framed_about_home(distance_planner):
    route = distance_planner.route(DEMO_START, DEMO_DESTINATION)
    waypoints = route_waypoints(route, spacing_m=10.0)
    gaps = np.diff(waypoints.along_m)
    assert gaps.max() <= 10.0 + 1e-6
    assert gaps.min() > 0.0
    assert waypoints.along_m[-1] == pytest.approx(route.length_m, rel=0.01)
    assert waypoints.latitudes_deg[0] == pytest.approx(route.latitudes_deg[0], abs=1e-9)
    assert waypoints.latitudes_deg[-1] == pytest.approx(route.latitudes_deg[-1], abs=1e-9)
    np.testing.assert_allclose(waypoints.ned_m[0], 0.0, atol=1e-6)
    # the NED offsets agree with geodesic distance from home
    for i in (len(waypoints) // 3, len(waypoints) - 1):
        horizontal = float(np.hypot(waypoints.north_m[i], waypoints.east_m[i]))
        expected = distance_m(waypoints.latitudes_deg[0], waypoints.longitudes_deg[0], waypoints.latitudes_deg[i], waypoints.longitudes_deg[i])
        assert horizontal == pytest.approx(expected, rel=1e-3)
    back = waypoints.frame.from_ned(waypoints.north_m, waypoints.east_m, waypoints.down_m)
    np.testing.assert_allclose(back[:, 0], waypoints.latitudes_deg, atol=1e-9)
    # a coarser spacing gives fewer points, but never drops the corners
    coarse = route_waypoints(route, spacing_m=50.0)
    assert len(coarse) < len(waypoints)
    assert np.diff(coarse.along_m).max() <= 50.0 + 1e-6


def test_waypoint_parameters_are_validated(distance_planner):
    route = distance_planner.route(DEMO_START, DEMO_DESTINATION)
    for spacing in (0.0, -5.0, float("nan")):
        with pytest.raises(InvalidCoordinateError):
            route_waypoints(route, spacing_m=spacing)
    with pytest.raises(InvalidCoordinateError):
        route_waypoints(route, simplify_tolerance_m=-1.0)


def test_cues_on_known_corners_of_aberdeen(distance_planner):
    """Upperkirkgate runs east into Gallowgate, which climbs north: a left turn; then right into Littlejohn Street."""
    route = distance_planner.route(DEMO_START, DEMO_DESTINATION)
    cues = turn_by_turn(route)
    texts = [c.text() for c in cues]
    assert texts[0] == "Head east on Schoolhill"
    assert "Turn left onto Gallowgate" in texts
    assert "Turn right onto Littlejohn Street" in texts
    assert "Turn left onto King Street" in texts
    assert texts[-1] == "Arrive at the destination"
    gallowgate = next(c for c in cues if c.onto == "Gallowgate")
    assert -135.0 < gallowgate.turn_deg < -45.0
    assert gallowgate.text(20.4) == "in 20 m turn left onto Gallowgate"
    along = [c.along_m for c in cues]
    assert along == sorted(along)
    assert along[-1] == pytest.approx(route.length_m, rel=1e-9)
    assert count_turns(cues) >= 4


def test_progress_along_and_across_the_route(distance_planner):
    route = distance_planner.route(DEMO_START, DEMO_DESTINATION)
    tracker = RouteTracker(route)
    waypoints = route_waypoints(route, spacing_m=5.0)
    i = int(np.searchsorted(waypoints.along_m, 100.0))
    lat, lon = waypoints.latitudes_deg[i], waypoints.longitudes_deg[i]
    on_route = tracker.progress(lat, lon)
    assert on_route.along_track_m == pytest.approx(waypoints.along_m[i], abs=1.0)
    assert abs(on_route.cross_track_m) < 0.05
    assert on_route.remaining_m == pytest.approx(route.length_m - on_route.along_track_m, abs=1e-6)
    assert on_route.next_cue.onto == "Upperkirkgate" or on_route.next_cue.onto == "Gallowgate"
    # Schoolhill runs east here: 6 m south is the right-hand side
    heading = bearing_deg(lat, lon, waypoints.latitudes_deg[i + 1], waypoints.longitudes_deg[i + 1])
    right_lon, right_lat, _ = WGS84.fwd(lon, lat, heading + 90.0, 6.0)
    left_lon, left_lat, _ = WGS84.fwd(lon, lat, heading - 90.0, 6.0)
    assert tracker.progress(right_lat, right_lon).cross_track_m == pytest.approx(6.0, abs=0.2)
    assert tracker.progress(left_lat, left_lon).cross_track_m == pytest.approx(-6.0, abs=0.2)
    assert "m " in on_route.announcement()
    end = tracker.progress(route.latitudes_deg[-1], route.longitudes_deg[-1])
    assert end.remaining_m < 0.5
    assert end.next_cue is None and end.announcement() == "You have arrived"
    with pytest.raises(InvalidCoordinateError):
        tracker.progress(float("nan"), 0.0)
