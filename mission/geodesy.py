"""Distances, bearings and a local tangent frame on the WGS84 ellipsoid.

Why pyproj: the drone flies in a local NED frame about its home point while
the map is in WGS84 degrees.  PROJ's ``cart`` + ``topocentric`` pipeline gives
the exact ENU conversion and :class:`pyproj.Geod` the ellipsoidal distances, so
no hand-written trigonometry sits between the map and the autopilot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike
from pyproj import Geod, Transformer

from mission.errors import InvalidCoordinateError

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
    turn = (bearing_out_deg - bearing_in_deg + 180.0) % 360.0 - 180.0
    return 180.0 if turn == -180.0 else turn


@dataclass(frozen=True)
class LocalFrame:
    """A local tangent plane (ENU and NED) about a home point on the WGS84 ellipsoid.

    ``home_altitude_m`` is the ellipsoidal height of the origin; points given
    without a height are taken to be at that height (the ground of a walk).
    """

    home_latitude_deg: float
    home_longitude_deg: float
    home_altitude_m: float = 0.0
    _transformer: Transformer = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        check_lat_lon(self.home_latitude_deg, self.home_longitude_deg, "home")
        if not math.isfinite(self.home_altitude_m):
            raise InvalidCoordinateError(f"home altitude must be finite, got {self.home_altitude_m}")
        pipeline = (
            "+proj=pipeline +step +proj=unitconvert +xy_in=deg +xy_out=rad "
            "+step +proj=cart +ellps=WGS84 "
            f"+step +proj=topocentric +ellps=WGS84 +lat_0={self.home_latitude_deg!r} "
            f"+lon_0={self.home_longitude_deg!r} +h_0={self.home_altitude_m!r}"
        )
        object.__setattr__(self, "_transformer", Transformer.from_pipeline(pipeline))

    def to_enu(self, latitude_deg: ArrayLike, longitude_deg: ArrayLike, altitude_m: ArrayLike | None = None) -> np.ndarray:
        """WGS84 -> local east/north/up, metres; array of shape (N, 3) (or (3,) for scalars)."""
        lat = np.asarray(latitude_deg, dtype=float)
        lon = np.asarray(longitude_deg, dtype=float)
        alt = np.full_like(lat, self.home_altitude_m) if altitude_m is None else np.asarray(altitude_m, dtype=float) + 0.0 * lat
        east, north, up = self._transformer.transform(lon, lat, alt)
        return np.stack([np.asarray(east), np.asarray(north), np.asarray(up)], axis=-1)

    def to_ned(self, latitude_deg: ArrayLike, longitude_deg: ArrayLike, altitude_m: ArrayLike | None = None) -> np.ndarray:
        """WGS84 -> local north/east/down, metres (the PX4 local frame)."""
        enu = self.to_enu(latitude_deg, longitude_deg, altitude_m)
        return np.stack([enu[..., 1], enu[..., 0], -enu[..., 2]], axis=-1)

    def from_enu(self, east_m: ArrayLike, north_m: ArrayLike, up_m: ArrayLike = 0.0) -> np.ndarray:
        """Local east/north/up -> WGS84 latitude, longitude (degrees), altitude (m); shape (N, 3)."""
        east = np.asarray(east_m, dtype=float)
        north = np.asarray(north_m, dtype=float)
        up = np.asarray(up_m, dtype=float) + 0.0 * east
        lon, lat, alt = self._transformer.transform(east, north, up, direction="INVERSE")
        return np.stack([np.asarray(lat), np.asarray(lon), np.asarray(alt)], axis=-1)

    def from_ned(self, north_m: ArrayLike, east_m: ArrayLike, down_m: ArrayLike = 0.0) -> np.ndarray:
        """Local north/east/down -> WGS84 latitude, longitude (degrees), altitude (m)."""
        return self.from_enu(east_m, north_m, -np.asarray(down_m, dtype=float))
