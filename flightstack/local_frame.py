"""PX4's local frame: WGS84 <-> NED metres about an origin, as PX4 maps it.

Why azimuthal equidistant: it is the projection PX4 itself uses for its local
frame (``lib/geo`` ``MapProjection``: ``project``/``reproject``), so a setpoint
we compute in metres lands where PX4 puts it, and distances from the origin
are exact along geodesics.  Down is the altitude difference to the origin, as
in PX4 (no curvature drop).  pyproj does the maths.

One frame for everything that flies or maps: the route's waypoints and cues
(``mission``), ``buddydrone follow`` and the mock autopilot (``sitl``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike
from pyproj import Transformer

__all__ = ["LocalFrame"]


class LocalFrame:
    """Converts latitude/longitude/AMSL altitude to NED (and ENU) metres about an origin and back.

    Arrays in, arrays out: ``to_ned`` of N points gives shape (N, 3), of scalars (3,).
    A point given without an altitude is taken at the origin's altitude (the
    ground of a walk), i.e. down = 0.
    """

    def __init__(self, latitude_deg: float, longitude_deg: float, altitude_amsl_m: float = 0.0) -> None:
        if not (math.isfinite(latitude_deg) and -90.0 < latitude_deg < 90.0):
            raise ValueError(f"origin latitude must be within (-90, 90) degrees, got {latitude_deg}")
        if not (math.isfinite(longitude_deg) and -180.0 <= longitude_deg <= 180.0):
            raise ValueError(f"origin longitude must be within [-180, 180] degrees, got {longitude_deg}")
        if not math.isfinite(altitude_amsl_m):
            raise ValueError(f"origin altitude must be finite, got {altitude_amsl_m}")
        self.latitude_deg = float(latitude_deg)
        self.longitude_deg = float(longitude_deg)
        self.altitude_amsl_m = float(altitude_amsl_m)
        proj = f"+proj=aeqd +lat_0={self.latitude_deg!r} +lon_0={self.longitude_deg!r} +datum=WGS84 +units=m +no_defs"
        self._to_local = Transformer.from_crs("EPSG:4326", proj, always_xy=True)
        self._to_global = Transformer.from_crs(proj, "EPSG:4326", always_xy=True)

    def __repr__(self) -> str:
        return f"LocalFrame({self.latitude_deg!r}, {self.longitude_deg!r}, {self.altitude_amsl_m!r})"

    # --- to local ------------------------------------------------------------------------------
    def to_ned(self, latitude_deg: ArrayLike, longitude_deg: ArrayLike, altitude_amsl_m: ArrayLike | None = None) -> np.ndarray:
        """WGS84 -> north/east/down metres (PX4's local frame)."""
        lat = np.asarray(latitude_deg, dtype=float)
        lon = np.asarray(longitude_deg, dtype=float)
        east, north = self._to_local.transform(lon, lat)
        alt = self.altitude_amsl_m if altitude_amsl_m is None else np.asarray(altitude_amsl_m, dtype=float)
        down = (self.altitude_amsl_m - alt) + 0.0 * lat
        return np.stack([np.asarray(north, dtype=float), np.asarray(east, dtype=float), np.asarray(down, dtype=float)], axis=-1)

    def to_enu(self, latitude_deg: ArrayLike, longitude_deg: ArrayLike, altitude_amsl_m: ArrayLike | None = None) -> np.ndarray:
        """WGS84 -> east/north/up metres (maps and plots think in x = east, y = north)."""
        ned = self.to_ned(latitude_deg, longitude_deg, altitude_amsl_m)
        return np.stack([ned[..., 1], ned[..., 0], -ned[..., 2]], axis=-1)

    # --- to global -----------------------------------------------------------------------------
    def from_ned(self, north_m: ArrayLike, east_m: ArrayLike, down_m: ArrayLike = 0.0) -> np.ndarray:
        """North/east/down metres -> latitude, longitude (degrees), AMSL altitude (m); shape (N, 3) or (3,)."""
        north = np.asarray(north_m, dtype=float)
        east = np.asarray(east_m, dtype=float)
        down = np.asarray(down_m, dtype=float) + 0.0 * north
        lon, lat = self._to_global.transform(east, north)
        return np.stack([np.asarray(lat, dtype=float), np.asarray(lon, dtype=float), self.altitude_amsl_m - down], axis=-1)

    def from_enu(self, east_m: ArrayLike, north_m: ArrayLike, up_m: ArrayLike = 0.0) -> np.ndarray:
        """East/north/up metres -> latitude, longitude (degrees), AMSL altitude (m)."""
        return self.from_ned(north_m, east_m, -np.asarray(up_m, dtype=float))

    def to_global(self, position_ned_m: Sequence[float] | np.ndarray) -> tuple[float, float, float]:
        """One NED point (3,) -> (latitude deg, longitude deg, AMSL altitude m) as floats."""
        north, east, down = (float(v) for v in position_ned_m)  # scalar path: the mock calls this every step
        lon, lat = self._to_global.transform(east, north)
        return float(lat), float(lon), self.altitude_amsl_m - down
