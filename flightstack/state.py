"""The one telemetry snapshot the rest of buddydrone reads.

Why: MAVSDK offers a dozen telemetry streams, each arriving at its own rate
and in its own units (degrees here, radians there, percent or fraction).
:class:`VehicleState` is the single, immutable answer to "where is the drone
and what is it doing", with every frame and unit in the field names and the
age of the data alongside, so a controller can refuse to act on stale data.

Frames: ``*_ned_*`` is PX4's local NED frame (metres from the EKF origin,
x north, y east, z down); ``latitude_deg``/``longitude_deg`` are WGS84;
``absolute_altitude_m`` is AMSL, ``relative_altitude_m`` above home.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from enum import Enum


class FlightMode(Enum):
    """PX4 flight modes as MAVSDK names them (``mavsdk.plugins.telemetry.FlightMode``)."""

    UNKNOWN = "UNKNOWN"
    READY = "READY"
    TAKEOFF = "TAKEOFF"
    HOLD = "HOLD"
    MISSION = "MISSION"
    RETURN_TO_LAUNCH = "RETURN_TO_LAUNCH"
    LAND = "LAND"
    OFFBOARD = "OFFBOARD"
    FOLLOW_ME = "FOLLOW_ME"
    MANUAL = "MANUAL"
    ALTCTL = "ALTCTL"
    POSCTL = "POSCTL"
    ACRO = "ACRO"
    STABILIZED = "STABILIZED"
    RATTITUDE = "RATTITUDE"

    @classmethod
    def from_mavsdk(cls, mode: object) -> FlightMode:
        name = getattr(mode, "name", str(mode))
        return cls.__members__.get(name, cls.UNKNOWN)


class LandedState(Enum):
    UNKNOWN = "UNKNOWN"
    ON_GROUND = "ON_GROUND"
    IN_AIR = "IN_AIR"
    TAKING_OFF = "TAKING_OFF"
    LANDING = "LANDING"

    @classmethod
    def from_mavsdk(cls, state: object) -> LandedState:
        name = getattr(state, "name", str(state))
        return cls.__members__.get(name, cls.UNKNOWN)


@dataclass(frozen=True)
class GlobalPosition:
    """WGS84 position; altitudes in metres, AMSL and above home."""

    latitude_deg: float = math.nan
    longitude_deg: float = math.nan
    absolute_altitude_m: float = math.nan
    relative_altitude_m: float = math.nan

    @property
    def valid(self) -> bool:
        return math.isfinite(self.latitude_deg) and math.isfinite(self.longitude_deg)


@dataclass(frozen=True)
class HomePosition:
    """Home (takeoff point) as PX4 reports it, globally and in the local NED frame."""

    latitude_deg: float = math.nan
    longitude_deg: float = math.nan
    absolute_altitude_m: float = math.nan
    position_ned_m: tuple[float, float, float] = (math.nan, math.nan, math.nan)

    @property
    def valid(self) -> bool:
        return math.isfinite(self.latitude_deg) and all(math.isfinite(v) for v in self.position_ned_m)


@dataclass(frozen=True)
class Health:
    """What PX4 says is ready; the names are MAVSDK's health flags."""

    local_position_ok: bool = False
    global_position_ok: bool = False
    home_position_ok: bool = False
    armable: bool = False

    def missing(self, require_armable: bool = False) -> list[str]:
        """Human-readable names of what is not yet ready."""
        out = []
        if not self.local_position_ok:
            out.append("local position estimate")
        if not self.global_position_ok:
            out.append("global position (GPS fix)")
        if not self.home_position_ok:
            out.append("home position")
        if require_armable and not self.armable:
            out.append("pre-arm checks")
        return out


@dataclass(frozen=True)
class VehicleState:
    """One coherent snapshot of the vehicle, built from MAVSDK telemetry streams.

    ``*_stamp_s`` are :func:`time.monotonic` times at which that part last
    arrived (NaN: never); :meth:`age_s` says how old the position part is,
    which is what a controller cares about.

    Heights (``height_m``, the geofence's floor and ceiling, the follower's
    height) are measured from ``ground_down_m``: the local NED down of the
    ground the vehicle last stood on (``ground_source`` "take-off ground", the
    median of the last second of local positions while landed), frozen while
    it flies. Not from HOME_POSITION, whose altitude real PX4 corrects from GPS
    for minutes after take-off (1-2 m; the local z stays smooth). A vehicle
    first heard in the air uses home's local down as first reported
    (``ground_source`` "home at connect"), frozen too.
    """

    taken_s: float = field(default_factory=time.monotonic)
    connected: bool = False
    armed: bool = False
    in_air: bool = False
    flight_mode: FlightMode = FlightMode.UNKNOWN
    landed_state: LandedState = LandedState.UNKNOWN
    position_ned_m: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    velocity_ned_m_s: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    global_position: GlobalPosition = GlobalPosition()
    roll_rad: float = math.nan
    pitch_rad: float = math.nan
    yaw_rad: float = math.nan  # heading, 0 = north, positive clockwise seen from above
    battery_remaining_fraction: float = math.nan  # 0..1
    battery_voltage_v: float = math.nan
    gps_fix_type: str = "UNKNOWN"  # MAVSDK FixType name: NO_GPS, NO_FIX, FIX_2D, FIX_3D, ...
    gps_satellites: int = 0
    home: HomePosition = HomePosition()
    health: Health = Health()
    position_stamp_s: float = math.nan
    attitude_stamp_s: float = math.nan
    heartbeat_stamp_s: float = math.nan
    ground_down_m: float = math.nan
    ground_source: str = "unknown"

    def not_ready(self, require_armable: bool = False) -> list[str]:
        """What is missing before the vehicle can fly a plan: PX4's health flags and home itself.

        Why home separately: PX4's ``is_home_position_ok`` flag (in SYS_STATUS)
        can reach us before the HOME_POSITION message does; a client that read
        :attr:`home` right after the health wait got NaN (seen in CI on real PX4).
        """
        missing = self.health.missing(require_armable)
        if not self.home.valid and "home position" not in missing:
            missing.append("home position (HOME_POSITION not received yet)")
        return missing

    def age_s(self, now_s: float | None = None) -> float:
        """Seconds since the local position last arrived (inf if it never did)."""
        now = time.monotonic() if now_s is None else now_s
        return now - self.position_stamp_s if math.isfinite(self.position_stamp_s) else math.inf

    def heartbeat_age_s(self, now_s: float | None = None) -> float:
        now = time.monotonic() if now_s is None else now_s
        return now - self.heartbeat_stamp_s if math.isfinite(self.heartbeat_stamp_s) else math.inf

    def silence_s(self, now_s: float | None = None) -> float:
        """Seconds since anything was heard from the autopilot: HEARTBEAT, position or attitude (inf if never).

        Why not the HEARTBEAT alone: PX4 sends it at 1 Hz, so one lost packet on
        a radio is a 2 s gap, and real PX4 SITL on this 2-core machine runs at
        0.7x real time (a HEARTBEAT every 1.46 s of wall time): a 1.5 s timeout
        on HEARTBEATs read a healthy link as lost. Position (30 Hz) and attitude
        (100 Hz) come on the same link and prove it just as well.
        """
        now = time.monotonic() if now_s is None else now_s
        stamps = [s for s in (self.heartbeat_stamp_s, self.position_stamp_s, self.attitude_stamp_s) if math.isfinite(s)]
        return now - max(stamps) if stamps else math.inf

    @property
    def height_m(self) -> float:
        """Height above the take-off ground (positive up; see :attr:`ground_down_m`); NaN until known."""
        return self.ground_down_m - self.position_ned_m[2]

    @property
    def fence_reference_ned_m(self) -> tuple[float, float, float]:
        """What the geofence measures from: home's north/east and the take-off ground's down."""
        return (self.home.position_ned_m[0], self.home.position_ned_m[1], self.ground_down_m)

    @property
    def height_above_home_m(self) -> float:
        """Local-frame height above home (positive up); NaN until both are known."""
        return self.home.position_ned_m[2] - self.position_ned_m[2]
