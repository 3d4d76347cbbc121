"""Distances and bearings on the WGS84 ellipsoid; the local frame is PX4's (``flightstack.local_frame``).

Why pyproj: the drone flies in a local NED frame about its home point while
the map is in WGS84 degrees.  :class:`pyproj.Geod` gives the ellipsoidal
distances and ``flightstack.local_frame.LocalFrame`` PX4's own azimuthal
equidistant projection, so no hand-written trigonometry sits between the map
and the autopilot, and a waypoint in metres is where PX4 puts it.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike
from pyproj import Geod

from controllers.angles import wrap_180
from mission.errors import InvalidCoordinateError

__all__ = ["WGS84", "bearing_deg", "check_lat_lon", "distance_m", "polyline_length_m",
           "segment_lengths_m", "signed_turn_deg"]

WGS84 = Geod(ellps="WGS84")


def check_lat_lon(latitude_deg: float, longitude_deg: float, what: str = "point") -> None:
    """Raise :class:`InvalidCoordinateError` unless the coordinate is finite and in range."""
    try:
        lat, lon = float(latitude_deg), float(longitude_deg)
    except (TypeError, ValueError) as exc:
        raise InvalidCoordinateError(f"{what}: latitude/longitude must be numbers, got {latitude_deg!r}, {longitude_deg!r}") from exc
    if not (math.isfinite(lat) and -90.0 <= lat <= 90.0):
        raise InvalidCoordinateError(f"{what}: latitude must be finite and within [-90, 90] degrees, got {latitude_deg}")
    if not (math.isfinite(lon) and -180.0 <= lon <= 180.0):
        raise InvalidCoordinateError(f"{what}: longitude must be finite and within [-180, 180] degrees, got {longitude_deg}")


def distance_m(lat1_deg: float, lon1_deg: float, lat2_deg: float, lon2_deg: float) -> float:
    """Ellipsoidal (geodesic) distance between two points, metres."""
    _, _, dist = WGS84.inv(lon1_deg, lat1_deg, lon2_deg, lat2_deg)
    return float(dist)


def bearing_deg(lat1_deg: float, lon1_deg: float, lat2_deg: float, lon2_deg: float) -> float:
    """Initial geodesic azimuth from point 1 to point 2, degrees clockwise from north in [0, 360)."""
    az, _, _ = WGS84.inv(lon1_deg, lat1_deg, lon2_deg, lat2_deg)
    return float(az) % 360.0


def polyline_length_m(latitudes_deg: ArrayLike, longitudes_deg: ArrayLike) -> float:
    """Geodesic length of a polyline, metres."""
    if len(latitudes_deg) < 2:
        return 0.0
    return float(WGS84.line_length(np.asarray(longitudes_deg), np.asarray(latitudes_deg)))


def segment_lengths_m(latitudes_deg: ArrayLike, longitudes_deg: ArrayLike) -> np.ndarray:
    """Geodesic length of each segment of a polyline, metres (one fewer than the points)."""
    lat = np.asarray(latitudes_deg, dtype=float)
    lon = np.asarray(longitudes_deg, dtype=float)
    if len(lat) < 2:
        return np.zeros(0)
    _, _, dist = WGS84.inv(lon[:-1], lat[:-1], lon[1:], lat[1:])
    return np.asarray(dist, dtype=float)


def signed_turn_deg(bearing_in_deg: float, bearing_out_deg: float) -> float:
    """Heading change from one bearing to the next, degrees in (-180, 180]; positive turns right."""
    turn = wrap_180(bearing_out_deg - bearing_in_deg)
    return 180.0 if turn == -180.0 else turn
