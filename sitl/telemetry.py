"""Telemetry streams of the mock autopilot at PX4's default rates, per link.

Why per-link tables: PX4 configures the onboard/API link (14540) and the GCS
link (14550) differently (``px4-rc.mavlink``, recorded in
``px4-sih-traces/rates_*.csv``); clients such as MAVSDK change them with
SET_MESSAGE_INTERVAL, which must affect only that link.  Rates are in
simulated time, as with PX4 in lockstep.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import development as mavlink

# Default rates (Hz) as recorded on PX4 SITL (SIH), disarmed on the ground.
ONBOARD_LINK_RATES_HZ: dict[str, float] = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 5.0,
    "SYSTEM_TIME": 1.0,
    "GPS_RAW_INT": 8.0,
    "ATTITUDE": 100.0,
    "ATTITUDE_QUATERNION": 50.0,
    "LOCAL_POSITION_NED": 30.0,
    "GLOBAL_POSITION_INT": 50.0,
    "MISSION_CURRENT": 1.0,
    "VFR_HUD": 10.0,
    "ATTITUDE_TARGET": 10.0,
    "POSITION_TARGET_LOCAL_NED": 10.0,
    "HIGHRES_IMU": 50.0,
    "TIMESYNC": 10.0,
    "ALTITUDE": 10.0,
    "BATTERY_STATUS": 0.5,
    "ESTIMATOR_STATUS": 1.0,
    "HOME_POSITION": 0.5,
    "EXTENDED_SYS_STATE": 5.0,
    "ODOMETRY": 30.0,
    "CURRENT_MODE": 0.5,
    "DISTANCE_SENSOR": 10.0,
    "SCALED_PRESSURE": 1.0,
}

GCS_LINK_RATES_HZ: dict[str, float] = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 1.0,
    "GPS_RAW_INT": 5.0,
    "ATTITUDE": 50.0,
    "ATTITUDE_QUATERNION": 50.0,
    "LOCAL_POSITION_NED": 50.0,
    "GLOBAL_POSITION_INT": 50.0,
    "MISSION_CURRENT": 1.0,
    "VFR_HUD": 4.0,
    "ATTITUDE_TARGET": 50.0,
    "POSITION_TARGET_LOCAL_NED": 50.0,
    "ALTITUDE": 1.0,
    "BATTERY_STATUS": 0.5,
    "ESTIMATOR_STATUS": 0.5,
    "HOME_POSITION": 0.5,
    "EXTENDED_SYS_STATE": 1.0,
    "CURRENT_MODE": 0.5,
    "DISTANCE_SENSOR": 0.5,
    "SCALED_PRESSURE": 1.0,
}

# MAVLink message ids of the streams and of the messages sent on request (SET_MESSAGE_INTERVAL / REQUEST_MESSAGE).
MESSAGE_IDS: dict[str, int] = {
    name: getattr(mavlink, "MAVLINK_MSG_ID_" + name)
    for name in (
        "HEARTBEAT", "SYS_STATUS", "SYSTEM_TIME", "GPS_RAW_INT", "ATTITUDE", "ATTITUDE_QUATERNION",
        "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "MISSION_CURRENT", "VFR_HUD", "ATTITUDE_TARGET",
        "POSITION_TARGET_LOCAL_NED", "HIGHRES_IMU", "TIMESYNC", "ALTITUDE", "BATTERY_STATUS", "ESTIMATOR_STATUS",
        "HOME_POSITION", "EXTENDED_SYS_STATE", "ODOMETRY", "CURRENT_MODE", "GPS_GLOBAL_ORIGIN", "AUTOPILOT_VERSION",
        "POSITION_TARGET_GLOBAL_INT", "NAV_CONTROLLER_OUTPUT", "AVAILABLE_MODES", "DISTANCE_SENSOR", "SCALED_PRESSURE",
    )
}
MESSAGE_IDS["PROTOCOL_VERSION"] = 300  # not in pymavlink's dialects
NAME_BY_ID = {v: k for k, v in MESSAGE_IDS.items()}


@dataclass
class _Stream:
    rate_hz: float
    next_due_s: float = 0.0


class StreamSchedule:
    """Which messages a link is due to send; rates in simulated time."""

    def __init__(self, default_rates_hz: dict[str, float]) -> None:
        self._defaults = dict(default_rates_hz)
        self._streams = {name: _Stream(rate) for name, rate in default_rates_hz.items()}

    def due(self, now_s: float) -> list[str]:
        names = []
        for name, stream in self._streams.items():
            if stream.rate_hz <= 0.0:
                continue
            if now_s + 1e-9 >= stream.next_due_s:
                period = 1.0 / stream.rate_hz
                # Keep the phase; if we fell far behind, don't burst.
                stream.next_due_s = max(stream.next_due_s + period, now_s + 0.5 * period)
                names.append(name)
        return names

    def set_interval(self, name: str, interval_us: float, now_s: float) -> bool:
        """SET_MESSAGE_INTERVAL semantics: -1 disables, 0 restores the default, else the period in us."""
        if name not in MESSAGE_IDS or name in ("AUTOPILOT_VERSION", "PROTOCOL_VERSION"):
            return False
        if interval_us == -1:
            rate = 0.0
        elif interval_us == 0:
            rate = self._defaults.get(name, 0.0)
        elif interval_us > 0 and math.isfinite(interval_us):
            rate = 1e6 / interval_us
        else:
            return False
        self._streams[name] = _Stream(rate, now_s)
        return True

    def interval_us(self, name: str) -> int:
        stream = self._streams.get(name)
        if stream is None or stream.rate_hz <= 0:
            return -1
        return round(1e6 / stream.rate_hz)

    def rate_hz(self, name: str) -> float:
        stream = self._streams.get(name)
        return 0.0 if stream is None else stream.rate_hz
