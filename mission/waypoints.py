"""Route geometry turned into waypoints a drone can fly: WGS84 and local NED/ENU about a home point.

Why simplify then densify: the OSM shape of a way has many near-collinear
vertices (noise for a flight controller) but its corners matter (the VIP
turns there).  Douglas-Peucker with a small tolerance in metres drops the
noise and keeps the corners; geodesic densification then caps the gap between
waypoints at the requested spacing, so the follower always has a point close ahead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from shapely.geometry import LineString

from flightstack.local_frame import LocalFrame
from mission.errors import InvalidCoordinateError
from mission.geodesy import WGS84, segment_lengths_m
from mission.routing import Route


@dataclass(frozen=True)
class Waypoints:
    """Waypoints along a route, the same points in WGS84 and in the local frame about ``frame``'s home.

    ``along_m`` is the geodesic distance from the first waypoint.
    """

    latitudes_deg: np.ndarray
    longitudes_deg: np.ndarray
    north_m: np.ndarray
    east_m: np.ndarray
    down_m: np.ndarray
    along_m: np.ndarray
    frame: LocalFrame

    def __len__(self) -> int:
        return len(self.latitudes_deg)

    @property
    def enu_m(self) -> np.ndarray:
        """(N, 3) east, north, up in metres."""
        return np.stack([self.east_m, self.north_m, -self.down_m], axis=1)

    @property
    def ned_m(self) -> np.ndarray:
        """(N, 3) north, east, down in metres."""
        return np.stack([self.north_m, self.east_m, self.down_m], axis=1)


def route_waypoints(
    route: Route,
    spacing_m: float = 10.0,
    simplify_tolerance_m: float = 1.0,
    home: LocalFrame | None = None,
) -> Waypoints:
    """Waypoints along a route, at most ``spacing_m`` apart, corners kept.

    ``simplify_tolerance_m`` is the Douglas-Peucker tolerance (0 keeps every
    OSM vertex).  ``home`` is the local frame (default: the route's first
    point at 0 m height); NED ``down_m`` is 0 for points on the ground there.
    """
    if not (math.isfinite(spacing_m) and spacing_m > 0):
        raise InvalidCoordinateError(f"waypoint spacing must be > 0 m, got {spacing_m}")
    if not (math.isfinite(simplify_tolerance_m) and simplify_tolerance_m >= 0):
        raise InvalidCoordinateError(f"simplify tolerance must be >= 0 m, got {simplify_tolerance_m}")
    lat, lon = route.latitudes_deg, route.longitudes_deg
    if len(lat) == 0:
        raise InvalidCoordinateError("the route is empty: no waypoints to make")
    frame = home or LocalFrame(float(lat[0]), float(lon[0]), 0.0)
    # drop repeated points, then simplify in metres
    keep = np.concatenate([[True], segment_lengths_m(lat, lon) > 1e-3])
    lat, lon = lat[keep], lon[keep]
    if len(lat) >= 3 and simplify_tolerance_m > 0:
        enu = frame.to_enu(lat, lon)
        simplified = np.asarray(LineString(enu[:, :2]).simplify(simplify_tolerance_m, preserve_topology=False).coords)
        kept = frame.from_enu(simplified[:, 0], simplified[:, 1], np.zeros(len(simplified)))
        kept[0, :2] = lat[0], lon[0]
        kept[-1, :2] = lat[-1], lon[-1]
        lat, lon = kept[:, 0], kept[:, 1]
    out_lat, out_lon = [float(lat[0])], [float(lon[0])]
    for i in range(len(lat) - 1):
        _, _, gap = WGS84.inv(lon[i], lat[i], lon[i + 1], lat[i + 1])
        extra = max(0, math.ceil(gap / spacing_m) - 1)
        if extra:
            # npts returns the interior points of the geodesic, equally spaced
            for p_lon, p_lat in WGS84.npts(lon[i], lat[i], lon[i + 1], lat[i + 1], extra):
                out_lat.append(p_lat)
                out_lon.append(p_lon)
        out_lat.append(float(lat[i + 1]))
        out_lon.append(float(lon[i + 1]))
    lat_arr, lon_arr = np.array(out_lat), np.array(out_lon)
    ned = frame.to_ned(lat_arr, lon_arr)
    along = np.concatenate([[0.0], np.cumsum(segment_lengths_m(lat_arr, lon_arr))])
    return Waypoints(lat_arr, lon_arr, ned[:, 0], ned[:, 1], ned[:, 2], along, frame)
