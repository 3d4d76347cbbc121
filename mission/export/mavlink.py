"""A route as MAVLink mission items for ``flightstack`` to upload (MISSION_ITEM_INT).

Why the drone flies the waypoints at a fixed height above home: the guided
walk keeps the drone a few metres above and behind the VIP; the altitude is
relative to home (frame GLOBAL_RELATIVE_ALT_INT) as MAVSDK and QGC send it.
"""

from __future__ import annotations

import math

from flightstack.mission_items import MissionItem
from mission.errors import InvalidCoordinateError
from mission.routing import Route
from mission.waypoints import Waypoints, route_waypoints


def mission_items(
    waypoints: Waypoints,
    altitude_m: float = 4.0,
    *,
    takeoff: bool = True,
    return_to_launch: bool = False,
    acceptance_radius_m: float = 0.0,
) -> list[MissionItem]:
    """TAKEOFF (optional) at the first waypoint, one NAV_WAYPOINT per waypoint at ``altitude_m`` above home, RTL (optional).

    ``altitude_m`` must be in (0, 120] m (the legal ceiling for small drones in most countries).
    """
    if not (math.isfinite(altitude_m) and 0.0 < altitude_m <= 120.0):
        raise InvalidCoordinateError(f"flight altitude must be in (0, 120] m above home, got {altitude_m}")
    if len(waypoints) == 0:
        raise InvalidCoordinateError("no waypoints to turn into a mission")
    items: list[MissionItem] = []
    if takeoff:
        items.append(MissionItem.takeoff(0, float(waypoints.latitudes_deg[0]), float(waypoints.longitudes_deg[0]), altitude_m))
    for lat, lon in zip(waypoints.latitudes_deg, waypoints.longitudes_deg):
        items.append(MissionItem.waypoint(len(items), float(lat), float(lon), altitude_m, acceptance_radius_m=acceptance_radius_m))
    if return_to_launch:
        items.append(MissionItem.return_to_launch(len(items)))
    return items


def route_mission_items(
    route: Route,
    spacing_m: float = 10.0,
    altitude_m: float = 4.0,
    *,
    takeoff: bool = True,
    return_to_launch: bool = False,
) -> list[MissionItem]:
    """Shortcut: waypoints every ``spacing_m`` along a route, then :func:`mission_items`."""
    return mission_items(route_waypoints(route, spacing_m=spacing_m), altitude_m, takeoff=takeoff, return_to_launch=return_to_launch)
