"""The mock's local frame: WGS84 <-> local NED about the EKF origin.

Why azimuthal equidistant: it is the projection PX4 itself uses for its local
frame (``MapProjection``), so distances from the origin are exact along
great circles.  pyproj does the maths.
"""

from __future__ import annotations

import math

import numpy as np
from pyproj import Geod, Transformer

WGS84 = Geod(ellps="WGS84")


class LocalFrame:
    """Converts between latitude/longitude/AMSL altitude and NED metres about an origin."""

    def __init__(self, latitude_deg: float, longitude_deg: float, altitude_amsl_m: float) -> None:
        if not (math.isfinite(latitude_deg) and -90.0 < latitude_deg < 90.0):
            raise ValueError(f"origin latitude must be within (-90, 90) degrees, got {latitude_deg}")
        if not (math.isfinite(longitude_deg) and -180.0 <= longitude_deg <= 180.0):
            raise ValueError(f"origin longitude must be within [-180, 180] degrees, got {longitude_deg}")
        if not math.isfinite(altitude_amsl_m):
            raise ValueError(f"origin altitude must be finite, got {altitude_amsl_m}")
        self.latitude_deg = latitude_deg
        self.longitude_deg = longitude_deg
        self.altitude_amsl_m = altitude_amsl_m
        proj = f"+proj=aeqd +lat_0={latitude_deg} +lon_0={longitude_deg} +datum=WGS84 +units=m +no_defs"
        self._to_local = Transformer.from_crs("EPSG:4326", proj, always_xy=True)
        self._to_global = Transformer.from_crs(proj, "EPSG:4326", always_xy=True)

    def to_ned(self, latitude_deg: float, longitude_deg: float, altitude_amsl_m: float) -> np.ndarray:
        east, north = self._to_local.transform(longitude_deg, latitude_deg)
        return np.array([north, east, self.altitude_amsl_m - altitude_amsl_m])

    def to_global(self, position_ned_m: np.ndarray) -> tuple[float, float, float]:
        """Latitude (deg), longitude (deg) and AMSL altitude (m) of a local NED point."""
        lon, lat = self._to_global.transform(float(position_ned_m[1]), float(position_ned_m[0]))
        return lat, lon, self.altitude_amsl_m - float(position_ned_m[2])
