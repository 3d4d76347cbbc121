"""The mock autopilot's shared state, PX4's ``vehicle_status`` in small.

Why one plain object: commander decides, navigator flies and telemetry
reports the same facts (armed, mode, landed state, home); passing one
dataclass around keeps them from disagreeing, as uORB topics do in PX4.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import development as mavlink

from flightstack.px4_modes import Px4Mode

# MAV_LANDED_STATE and MAV_SEVERITY under short names: commander, navigator and the mavlink module share them.
LANDED_UNDEFINED = mavlink.MAV_LANDED_STATE_UNDEFINED
LANDED_ON_GROUND = mavlink.MAV_LANDED_STATE_ON_GROUND
LANDED_IN_AIR = mavlink.MAV_LANDED_STATE_IN_AIR
LANDED_TAKEOFF = mavlink.MAV_LANDED_STATE_TAKEOFF
LANDED_LANDING = mavlink.MAV_LANDED_STATE_LANDING

SEVERITY_EMERGENCY = mavlink.MAV_SEVERITY_EMERGENCY
SEVERITY_CRITICAL = mavlink.MAV_SEVERITY_CRITICAL
SEVERITY_WARNING = mavlink.MAV_SEVERITY_WARNING
SEVERITY_NOTICE = mavlink.MAV_SEVERITY_NOTICE
SEVERITY_INFO = mavlink.MAV_SEVERITY_INFO


@dataclass
class HomeRecord:
    latitude_deg: float
    longitude_deg: float
    altitude_amsl_m: float
    local_ned_m: np.ndarray
    yaw_rad: float = 0.0


@dataclass
class Announcement:
    severity: int
    text: str


@dataclass
class VehicleStatus:
    """What commander and navigator agree on; read by telemetry."""

    time_s: float = 0.0
    armed: bool = False
    arm_time_s: float = math.nan
    user_mode: Px4Mode = Px4Mode.LOITER  # the mode the user asked for (PX4's "intended" mode)
    nav_mode: Px4Mode = Px4Mode.LOITER  # the mode actually flying (differs during a failsafe)
    failsafe: bool = False
    landed_state: int = LANDED_ON_GROUND
    takeoff_started_s: float = math.nan
    home: HomeRecord | None = None
    gps_ok: bool = False
    estimator_ok: bool = False
    ready_announced: bool = False
    offboard_signal: bool = False
    announcements: deque[Announcement] = field(default_factory=deque)
    mode_changed: bool = True  # set when nav/user mode changes, telemetry sends CURRENT_MODE at once
    auto_disarm_reason: str = ""

    def announce(self, severity: int, text: str, tab: bool = True) -> None:
        """Queue a STATUSTEXT; PX4 ends texts that are also events with a tab."""
        self.announcements.append(Announcement(severity, text + ("\t" if tab else "")))

    def set_nav_mode(self, mode: Px4Mode) -> None:
        if mode != self.nav_mode:
            self.nav_mode = mode
            self.mode_changed = True

    def set_user_mode(self, mode: Px4Mode) -> None:
        if mode != self.user_mode or mode != self.nav_mode:
            self.mode_changed = True
        self.user_mode = mode
        self.nav_mode = mode

    @property
    def time_us(self) -> int:
        """Time since boot in microseconds (``time_usec`` fields)."""
        return int(self.time_s * 1e6)

    @property
    def boot_ms(self) -> int:
        """Time since boot in milliseconds, wrapped as ``time_boot_ms`` (uint32)."""
        return int(self.time_s * 1000) & 0xFFFFFFFF

    @property
    def in_air(self) -> bool:
        return self.landed_state in (LANDED_IN_AIR, LANDED_TAKEOFF, LANDED_LANDING)

    @property
    def system_status(self) -> int:
        """HEARTBEAT system_status as PX4 sets it (UNINIT when the mode's requirements fail)."""
        if self.failsafe and self.armed:
            return mavlink.MAV_STATE_CRITICAL
        if not (self.gps_ok and self.estimator_ok and self.home is not None):
            return mavlink.MAV_STATE_UNINIT
        if self.armed:
            return mavlink.MAV_STATE_ACTIVE
        if self.nav_mode == Px4Mode.OFFBOARD and not self.offboard_signal:
            return mavlink.MAV_STATE_UNINIT
        return mavlink.MAV_STATE_STANDBY
