"""Mission items as the MAVLink mission protocol carries them.

Why a plain dataclass: the route planner (``mission``) produces missions, the
PX4 link (``flightstack``) uploads them and the mock autopilot (``sitl``)
executes them.  All three speak MISSION_ITEM_INT, so they share this one
type instead of passing dicts or MAVSDK objects across package borders.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

# The MAVLink constants missions use (common.xml), from pymavlink, re-exported for mission and sitl.
from pymavlink.dialects.v20.common import (
    MAV_CMD_DO_CHANGE_SPEED,
    MAV_CMD_NAV_LAND,
    MAV_CMD_NAV_LOITER_UNLIM,
    MAV_CMD_NAV_RETURN_TO_LAUNCH,
    MAV_CMD_NAV_TAKEOFF,
    MAV_CMD_NAV_WAYPOINT,
    MAV_FRAME_GLOBAL_INT,
    MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    MAV_FRAME_MISSION,
    MAV_MISSION_TYPE_MISSION,
)

__all__ = [
    "MAV_CMD_DO_CHANGE_SPEED", "MAV_CMD_NAV_LAND", "MAV_CMD_NAV_LOITER_UNLIM", "MAV_CMD_NAV_RETURN_TO_LAUNCH",
    "MAV_CMD_NAV_TAKEOFF", "MAV_CMD_NAV_WAYPOINT", "MAV_FRAME_GLOBAL_INT", "MAV_FRAME_GLOBAL_RELATIVE_ALT_INT",
    "MAV_FRAME_MISSION", "MAV_MISSION_TYPE_MISSION", "MissionItem",
]


@dataclass(frozen=True)
class MissionItem:
    """One MISSION_ITEM_INT.

    ``x``/``y`` are latitude/longitude in degrees * 1e7 (integers) for global
    frames, ``z`` is altitude in metres (relative to home for frame 6).  Use
    :meth:`waypoint` and friends rather than filling fields by hand.
    """

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = MAV_MISSION_TYPE_MISSION

    @property
    def latitude_deg(self) -> float:
        return self.x / 1e7

    @property
    def longitude_deg(self) -> float:
        return self.y / 1e7

    @staticmethod
    def waypoint(
        seq: int,
        latitude_deg: float,
        longitude_deg: float,
        relative_altitude_m: float,
        acceptance_radius_m: float = 0.0,
        hold_time_s: float = 0.0,
        yaw_deg: float = math.nan,
    ) -> MissionItem:
        """A NAV_WAYPOINT in GLOBAL_RELATIVE_ALT_INT, as MAVSDK and QGC send it.

        acceptance_radius_m = 0 lets PX4 use NAV_ACC_RAD; yaw NaN keeps PX4's
        default heading behaviour.
        """
        _check_global(latitude_deg, longitude_deg, relative_altitude_m)
        return MissionItem(
            seq, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, MAV_CMD_NAV_WAYPOINT, 1 if seq == 0 else 0, 1,
            float(hold_time_s), float(acceptance_radius_m), 0.0, float(yaw_deg),
            int(round(latitude_deg * 1e7)), int(round(longitude_deg * 1e7)), float(relative_altitude_m),
        )

    @staticmethod
    def takeoff(seq: int, latitude_deg: float, longitude_deg: float, relative_altitude_m: float) -> MissionItem:
        """A NAV_TAKEOFF to ``relative_altitude_m`` above home."""
        _check_global(latitude_deg, longitude_deg, relative_altitude_m)
        return MissionItem(
            seq, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, MAV_CMD_NAV_TAKEOFF, 1 if seq == 0 else 0, 1,
            0.0, 0.0, 0.0, math.nan,
            int(round(latitude_deg * 1e7)), int(round(longitude_deg * 1e7)), float(relative_altitude_m),
        )

    @staticmethod
    def return_to_launch(seq: int) -> MissionItem:
        """NAV_RETURN_TO_LAUNCH in MAV_FRAME_MISSION: PX4 refuses the whole upload with frame 6."""
        return MissionItem(
            seq, MAV_FRAME_MISSION, MAV_CMD_NAV_RETURN_TO_LAUNCH, 1 if seq == 0 else 0, 1,
            0.0, 0.0, 0.0, 0.0, 0, 0, 0.0,
        )

    @staticmethod
    def land(seq: int, latitude_deg: float, longitude_deg: float) -> MissionItem:
        """NAV_LAND at a point."""
        _check_global(latitude_deg, longitude_deg, 0.0)
        return MissionItem(
            seq, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, MAV_CMD_NAV_LAND, 1 if seq == 0 else 0, 1,
            0.0, 0.0, 0.0, math.nan,
            int(round(latitude_deg * 1e7)), int(round(longitude_deg * 1e7)), 0.0,
        )


def _check_global(latitude_deg: float, longitude_deg: float, altitude_m: float) -> None:
    if not (math.isfinite(latitude_deg) and -90.0 <= latitude_deg <= 90.0):
        raise ValueError(f"latitude must be finite and within [-90, 90] degrees, got {latitude_deg}")
    if not (math.isfinite(longitude_deg) and -180.0 <= longitude_deg <= 180.0):
        raise ValueError(f"longitude must be finite and within [-180, 180] degrees, got {longitude_deg}")
    if not math.isfinite(altitude_m):
        raise ValueError(f"altitude must be finite, got {altitude_m}")
