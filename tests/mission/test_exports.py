"""Exports parse back and carry the right fields: GeoJSON, QGC .plan, GPX, MAVLink mission items."""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET

import pytest

from flightstack.mission_items import (
    MAV_CMD_NAV_RETURN_TO_LAUNCH,
    MAV_CMD_NAV_TAKEOFF,
    MAV_CMD_NAV_WAYPOINT,
    MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    MAV_FRAME_MISSION,
)
from mission.cues import turn_by_turn
from mission.errors import InvalidCoordinateError
from mission.export import mission_items, qgc_plan, route_geojson, route_gpx, route_mission_items, write_geojson, write_gpx, write_qgc_plan
from mission.waypoints import route_waypoints

from .conftest import DEMO_DESTINATION, DEMO_START

GPX = "{http://www.topografix.com/GPX/1/1}"


def _strict_json(path):
    def refuse(constant):
        raise ValueError(f"non-standard JSON constant {constant}")

    return json.loads(path.read_text(encoding="utf-8"), parse_constant=refuse)


@pytest.fixture
def replanned(distance_planner):
    first = distance_planner.route(DEMO_START, DEMO_DESTINATION)
    distance_planner.block_edges([first.legs[len(first.legs) // 2].edge])
    second = distance_planner.replan(DEMO_START, first)
    return first, second, distance_planner


def test_geojson_round_trip(tmp_path, replanned):
    first, route, planner = replanned
    waypoints = route_waypoints(route, 10.0)
    cues = turn_by_turn(route)
    path = write_geojson(tmp_path / "route.geojson", route_geojson(route, waypoints=waypoints, cues=cues, network=planner.network, original_route=first))
    doc = _strict_json(path)
    assert doc["type"] == "FeatureCollection"
    assert doc["attribution"] == "© OpenStreetMap contributors"
    kinds = [f["properties"]["kind"] for f in doc["features"]]
    assert kinds.count("route") == 1 and kinds.count("original_route") == 1
    assert kinds.count("waypoint") == len(waypoints)
    assert kinds.count("cue") == len(cues)
    assert kinds.count("blocked") == 1  # one closed way, both directions
    line = next(f for f in doc["features"] if f["properties"]["kind"] == "route")
    assert line["geometry"]["type"] == "LineString"
    lon0, lat0 = line["geometry"]["coordinates"][0]
    assert (lat0, lon0) == pytest.approx((route.latitudes_deg[0], route.longitudes_deg[0]))
    for lon, lat in line["geometry"]["coordinates"]:
        assert 57.14 < lat < 57.16 and -2.12 < lon < -2.08  # [lon, lat] order, inside the map
    assert line["properties"]["length_m"] == pytest.approx(route.length_m)
    blocked = next(f for f in doc["features"] if f["properties"]["kind"] == "blocked")
    assert blocked["properties"]["edge"] in planner.blocked_edges


def test_mission_items_use_the_shared_flightstack_type(distance_planner):
    route = distance_planner.route(DEMO_START, DEMO_DESTINATION)
    waypoints = route_waypoints(route, 20.0)
    items = mission_items(waypoints, altitude_m=4.0, takeoff=True, return_to_launch=True)
    assert [i.seq for i in items] == list(range(len(items)))
    assert items[0].command == MAV_CMD_NAV_TAKEOFF and items[0].current == 1
    assert all(i.command == MAV_CMD_NAV_WAYPOINT and i.frame == MAV_FRAME_GLOBAL_RELATIVE_ALT_INT and i.z == 4.0 for i in items[1:-1])
    assert len(items) == len(waypoints) + 2
    assert items[-1].command == MAV_CMD_NAV_RETURN_TO_LAUNCH and items[-1].frame == MAV_FRAME_MISSION
    assert items[1].latitude_deg == pytest.approx(waypoints.latitudes_deg[0], abs=1e-7)
    shortcut = route_mission_items(route, spacing_m=20.0, altitude_m=4.0, return_to_launch=True)
    assert [(i.command, i.x, i.y) for i in shortcut] == [(i.command, i.x, i.y) for i in items]
    plain = mission_items(waypoints, altitude_m=4.0, takeoff=False)
    assert plain[0].command == MAV_CMD_NAV_WAYPOINT and len(plain) == len(waypoints)
    for bad in (0.0, -3.0, 500.0, math.nan):
        with pytest.raises(InvalidCoordinateError):
            mission_items(waypoints, altitude_m=bad)


def test_qgc_plan_follows_the_documented_format(tmp_path, distance_planner):
    route = distance_planner.route(DEMO_START, DEMO_DESTINATION)
    waypoints = route_waypoints(route, 25.0)
    items = mission_items(waypoints, altitude_m=5.0, return_to_launch=True)
    path = write_qgc_plan(tmp_path / "route.plan", qgc_plan(items, waypoints.latitudes_deg[0], waypoints.longitudes_deg[0], 12.0))
    plan = _strict_json(path)
    assert plan["fileType"] == "Plan" and plan["version"] == 1 and plan["groundStation"]
    mission = plan["mission"]
    assert mission["version"] == 2 and mission["firmwareType"] == 12 and mission["vehicleType"] == 2
    assert mission["cruiseSpeed"] > 0 and mission["hoverSpeed"] > 0
    assert mission["plannedHomePosition"] == pytest.approx([waypoints.latitudes_deg[0], waypoints.longitudes_deg[0], 12.0])
    assert plan["geoFence"] == {"circles": [], "polygons": [], "version": 2}
    assert plan["rallyPoints"] == {"points": [], "version": 2}
    entries = mission["items"]
    assert len(entries) == len(items)
    assert [e["doJumpId"] for e in entries] == list(range(1, len(entries) + 1))
    assert entries[0]["command"] == 22
    for entry, lat, lon in zip(entries[1:-1], waypoints.latitudes_deg, waypoints.longitudes_deg):
        assert entry["type"] == "SimpleItem" and entry["command"] == 16 and entry["frame"] == 3
        assert entry["autoContinue"] is True
        assert len(entry["params"]) == 7
        assert entry["params"][4:] == pytest.approx([lat, lon, 5.0], abs=1e-7)
        assert entry["Altitude"] == 5.0 and entry["AltitudeMode"] == 1 and entry["AMSLAltAboveTerrain"] is None
        assert entry["params"][3] is None  # NaN yaw is written as null, as QGC does
    rtl = entries[-1]
    assert rtl["command"] == 20 and rtl["frame"] == 2 and rtl["params"] == [0, 0, 0, 0, 0, 0, 0]


def test_gpx_parses_back_with_route_track_and_licence(tmp_path, distance_planner):
    route = distance_planner.route(DEMO_START, DEMO_DESTINATION)
    waypoints = route_waypoints(route, 15.0)
    cues = turn_by_turn(route)
    path = write_gpx(tmp_path / "route.gpx", route_gpx(route, waypoints, cues))
    root = ET.parse(path).getroot()
    assert root.tag == f"{GPX}gpx" and root.get("version") == "1.1"
    assert root.find(f"{GPX}metadata/{GPX}copyright").get("author") == "OpenStreetMap contributors"
    rtepts = root.findall(f"{GPX}rte/{GPX}rtept")
    trkpts = root.findall(f"{GPX}trk/{GPX}trkseg/{GPX}trkpt")
    assert len(rtepts) == len(waypoints)
    assert len(trkpts) == len(route.latitudes_deg)
    assert float(rtepts[0].get("lat")) == pytest.approx(waypoints.latitudes_deg[0], abs=1e-8)
    assert float(trkpts[-1].get("lon")) == pytest.approx(route.longitudes_deg[-1], abs=1e-8)
    names = [w.find(f"{GPX}name").text for w in root.findall(f"{GPX}wpt")]
    assert "Turn left onto Gallowgate" in names
