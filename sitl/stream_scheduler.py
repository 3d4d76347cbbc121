"""What the mock autopilot sends: telemetry streams, STATUSTEXT and event messages, on every link.

Why its own class: PX4 keeps what it sends apart from what it receives and from the vehicle.  Each
mavlink instance runs its streams at their configured rates (``Mavlink::task_main`` in
``src/modules/mavlink/mavlink_main.cpp``; the stream classes of ``mavlink_messages.cpp`` and
``streams/*.hpp``), reading uORB topics it does not own.  :class:`StreamScheduler` is that loop for both
links: it reads the autopilot's state (status, navigator, vehicle truth and estimate) and changes only
its own bookkeeping (texts sent, CURRENT_MODE flag, MISSION_ITEM_REACHED resends).  *When* a stream is
due is :class:`~sitl.telemetry.StreamSchedule`'s business, *how* its fields are encoded
:mod:`sitl.messages`'.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from pymavlink.dialects.v20 import development as mavlink

from flightstack.px4_modes import Px4Mode
from sitl import messages
from sitl.link_endpoint import STALE_TEXT_S, LinkEndpoint
from sitl.status import SEVERITY_CRITICAL, SEVERITY_EMERGENCY, SEVERITY_WARNING
from sitl.vehicle_model import TruthState

if TYPE_CHECKING:
    from sitl.autopilot import MockAutopilot

log = logging.getLogger("sitl.autopilot")

Message = mavlink.MAVLink_message
Builder = Callable[[mavlink.MAVLink], Message | None]

# PX4 re-sends the last MISSION_ITEM_REACHED this many times (mavlink_mission.cpp, _reached_sent_count < 10).
REACHED_RESENDS = 10
REACHED_RESEND_PERIOD_S = 1.0

# Streams that need a position estimate (PX4 publishes none before "EKF origin set").
_NEEDS_ESTIMATE = frozenset({"LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "ODOMETRY", "ALTITUDE", "VFR_HUD"})

# MISSION_CURRENT.total without a mission (UINT16_MAX), as PX4 sends it.
_NO_MISSION_TOTAL = 65535

_LOG_LEVELS = {SEVERITY_EMERGENCY: logging.CRITICAL, SEVERITY_CRITICAL: logging.ERROR,
               SEVERITY_WARNING: logging.WARNING}


@dataclass(slots=True)
class _Sample:
    """One cycle's state as the streams report it, taken once for both links."""

    truth: TruthState
    pos: np.ndarray  # estimated position, local NED (m)
    vel: np.ndarray  # estimated velocity, local NED (m/s)
    lat: float
    lon: float
    alt_amsl: float
    home_alt: float
    roll: float
    pitch: float

    @property
    def yaw(self) -> float:
        return self.truth.yaw_rad

    @property
    def rel_alt(self) -> float:
        return self.alt_amsl - self.home_alt


class StreamScheduler:
    """PX4's mavlink stream loop for both links: texts, CURRENT_MODE on change, the streams when due."""

    def __init__(self, ap: MockAutopilot) -> None:
        self._ap = ap
        self._status = ap.status
        self._navigator = ap.navigator
        self._vehicle = ap.vehicle
        self._frame = ap.frame
        self._config = ap.config
        self._statustext_id = 0
        self._broken_streams: set[str] = set()
        self._reached_resend_s = math.nan
        self._reached_resends_left = 0
        self._streams = self._stream_table()

    @property
    def _endpoints(self) -> list[LinkEndpoint]:
        return self._ap.endpoints

    # --- one-off messages ----------------------------------------------------------------------
    def broadcast(self, build: Builder) -> None:
        """Send one message on every link (``build`` encodes it with the link's own sequence)."""
        for ep in self._endpoints:
            msg = build(ep.link.mav)
            if msg is not None:
                ep.link.send(msg)

    def send_home(self) -> None:
        self.broadcast(lambda mav: messages.home_position(mav, self._status, self._status.time_us))

    def send_origin(self) -> None:
        lat, lon, alt = self._config.home
        self.broadcast(lambda mav: messages.gps_global_origin(mav, lat, lon, alt, self._status.time_us))

    def send_mission_current(self) -> None:
        self.broadcast(self.mission_current_msg)

    def report_reached(self, seq: int) -> None:
        """MISSION_ITEM_REACHED now, then the resends of ``MavlinkMissionManager::send``; MISSION_CURRENT after."""
        self.broadcast(lambda mav: mav.mission_item_reached_encode(seq))
        self._reached_resend_s = self._status.time_s + REACHED_RESEND_PERIOD_S
        self._reached_resends_left = REACHED_RESENDS
        self.send_mission_current()

    def resend_reached(self) -> None:
        """PX4 re-sends the last MISSION_ITEM_REACHED another 10 times at its slow rate (~1 Hz).

        ``MavlinkMissionManager::send``: while a mission is stored, in any mode (the SIH
        trace shows all ten after the RTL item, with the vehicle in AUTO.RTL).
        """
        seq = self._navigator.progress.last_reached_seq
        if not (self._navigator.mission and seq >= 0 and self._reached_resends_left > 0):
            return
        if self._status.time_s < self._reached_resend_s:
            return
        self.broadcast(lambda mav: mav.mission_item_reached_encode(seq))
        self._reached_resend_s = self._status.time_s + REACHED_RESEND_PERIOD_S
        self._reached_resends_left -= 1

    def mission_current_msg(self, mav: mavlink.MAVLink) -> Message:
        """MISSION_CURRENT with PX4's total and mission_state."""
        st = self._status
        items = self._navigator.mission
        prog = self._navigator.progress
        in_mission = st.nav_mode == Px4Mode.MISSION
        if not items:
            return messages.mission_current(mav, 0, _NO_MISSION_TOTAL, mavlink.MISSION_STATE_NO_MISSION, in_mission)
        if prog.finished:
            state = mavlink.MISSION_STATE_COMPLETE
        elif in_mission and prog.started:
            state = mavlink.MISSION_STATE_ACTIVE
        elif prog.started:
            state = mavlink.MISSION_STATE_PAUSED
        else:
            state = mavlink.MISSION_STATE_NOT_STARTED
        return messages.mission_current(mav, prog.current_seq, len(items), state, in_mission)

    # --- the per-cycle send ----------------------------------------------------------------------
    def send_due(self) -> None:
        """Everything due this cycle: STATUSTEXTs, CURRENT_MODE if the mode changed, the streams."""
        self._queue_announcements()
        self._send_texts()
        st = self._status
        if st.mode_changed:
            st.mode_changed = False
            self.broadcast(lambda mav: messages.current_mode(mav, st))
        self._send_streams()

    def _queue_announcements(self) -> None:
        """Give each new text an id and queue it on every link (PX4's mavlink_log publication)."""
        st = self._status
        while st.announcements:
            a = st.announcements.popleft()
            self._statustext_id = (self._statustext_id % 65535) + 1
            log.log(_LOG_LEVELS.get(a.severity, logging.INFO), "%s", a.text.rstrip("\t"))
            for ep in self._endpoints:
                ep.pending_texts.append((st.time_s, time.monotonic(), a.severity, a.text, self._statustext_id))

    def _send_texts(self) -> None:
        """STATUSTEXT.hpp: only to a link that hears a ground station; stale texts are dropped."""
        now_s = self._status.time_s
        for ep in self._endpoints:
            if not (ep.pending_texts and ep.gcs_connected(now_s)):
                continue
            while ep.pending_texts:
                at_s, at_wall_s, severity, text, text_id = ep.pending_texts.popleft()
                if now_s - at_s < STALE_TEXT_S or time.monotonic() - at_wall_s < STALE_TEXT_S:  # either clock
                    for msg in messages.statustext_chunks(ep.link.mav, severity, text, text_id):
                        ep.link.send(msg)

    def _send_streams(self) -> None:
        now = self._status.time_s
        sample: _Sample | None = None
        for ep in self._endpoints:
            for name in ep.streams.due(now):
                try:
                    if sample is None:
                        sample = self._sample()
                    msg = self._build(ep.link.mav, name, sample)
                except Exception:  # a telemetry bug must not stop the autopilot; report it once
                    if name not in self._broken_streams:
                        self._broken_streams.add(name)
                        log.exception("cannot build %s; stream skipped", name)
                    continue
                if msg is not None:
                    ep.link.send(msg)

    # --- stream messages -----------------------------------------------------------------------
    def build_stream(self, mav: mavlink.MAVLink, name: str) -> Message | None:
        """One message of stream ``name`` as it would go out now (REQUEST_MESSAGE); None if none."""
        return self._build(mav, name, self._sample())

    def _build(self, mav: mavlink.MAVLink, name: str, sample: _Sample) -> Message | None:
        if name in _NEEDS_ESTIMATE and not self._status.estimator_ok:
            return None
        builder = self._streams.get(name)
        return None if builder is None else builder(mav, sample)

    def _sample(self) -> _Sample:
        ap, st = self._ap, self._status
        truth = self._vehicle.state
        lat, lon, alt_amsl = ap.global_estimate()
        roll, pitch = truth.roll_pitch_rad
        home_alt = st.home.altitude_amsl_m if st.home else self._config.home[2]
        return _Sample(truth, ap.est_pos, ap.est_vel, lat, lon, alt_amsl, home_alt, roll, pitch)

    def _stream_table(self) -> dict[str, Callable[[mavlink.MAVLink, _Sample], Message | None]]:
        """The builder of each stream PX4 runs (``streams/<NAME>.hpp``)."""
        st = self._status
        return {
            "HEARTBEAT": lambda mav, s: messages.heartbeat(mav, st),
            "SYS_STATUS": self._sys_status,
            "SYSTEM_TIME": lambda mav, s: messages.system_time(mav, st.boot_ms),
            "GPS_RAW_INT": self._gps_raw_int,
            "ATTITUDE": lambda mav, s: messages.attitude(mav, st.boot_ms, s.roll, s.pitch, s.yaw, s.truth.yaw_rate_rad_s),
            "ATTITUDE_QUATERNION": lambda mav, s: messages.attitude_quaternion(
                mav, st.boot_ms, s.roll, s.pitch, s.yaw, s.truth.yaw_rate_rad_s),
            "LOCAL_POSITION_NED": lambda mav, s: messages.local_position_ned(mav, st.boot_ms, s.pos, s.vel),
            "GLOBAL_POSITION_INT": self._global_position_int,
            "VFR_HUD": lambda mav, s: messages.vfr_hud(mav, s.vel, s.yaw, self._throttle(s.truth.thrust_accel_ned_m_s2), s.alt_amsl),
            "ALTITUDE": lambda mav, s: messages.altitude(
                mav, st.time_us, s.alt_amsl, s.pos[2], s.rel_alt, -s.truth.position_ned_m[2]),
            "HOME_POSITION": lambda mav, s: messages.home_position(mav, st, st.time_us),
            "EXTENDED_SYS_STATE": lambda mav, s: messages.extended_sys_state(mav, st),
            "BATTERY_STATUS": self._battery_status,
            "MISSION_CURRENT": lambda mav, s: self.mission_current_msg(mav),
            "CURRENT_MODE": lambda mav, s: messages.current_mode(mav, st),
            "HIGHRES_IMU": lambda mav, s: messages.highres_imu(
                mav, st.time_us, s.truth.acceleration_ned_m_s2, s.yaw, s.truth.yaw_rate_rad_s, s.alt_amsl),
            "ODOMETRY": lambda mav, s: messages.odometry(
                mav, st.time_us, s.pos, s.vel, s.roll, s.pitch, s.yaw, s.truth.yaw_rate_rad_s),
            "POSITION_TARGET_LOCAL_NED": self._position_target_local_ned,
            "ATTITUDE_TARGET": self._attitude_target,
            "DISTANCE_SENSOR": lambda mav, s: messages.distance_sensor(mav, st.boot_ms, -s.truth.position_ned_m[2]),
            "SCALED_PRESSURE": lambda mav, s: messages.scaled_pressure(mav, st.boot_ms, s.alt_amsl),
            "ESTIMATOR_STATUS": lambda mav, s: messages.estimator_status(mav, st.time_us, st.estimator_ok),
            "TIMESYNC": lambda mav, s: mav.timesync_encode(0, st.time_us * 1000),
        }

    def _throttle(self, thrust_accel_ned_m_s2: np.ndarray) -> float:
        """Normalised thrust (0 disarmed), as VFR_HUD and ATTITUDE_TARGET report it."""
        if not self._status.armed:
            return 0.0
        return float(np.linalg.norm(thrust_accel_ned_m_s2)) / self._vehicle.model.airframe.max_thrust_accel_m_s2

    def _sys_status(self, mav: mavlink.MAVLink, s: _Sample) -> Message:
        voltage_v = self._vehicle.model.battery_voltage_v()
        return messages.sys_status(mav, self._status, voltage_v, s.truth.current_a, self._ap.battery_fraction(), 0)

    def _gps_raw_int(self, mav: mavlink.MAVLink, s: _Sample) -> Message:
        lat, lon, alt = self._frame.to_global(s.truth.position_ned_m)  # the GPS sees the truth
        return messages.gps_raw_int(mav, self._status.time_us, self._status.gps_ok, lat, lon, alt, s.truth.velocity_ned_m_s)

    def _global_position_int(self, mav: mavlink.MAVLink, s: _Sample) -> Message | None:
        if not self._status.gps_ok:
            return None
        return messages.global_position_int(mav, self._status.boot_ms, s.lat, s.lon, s.alt_amsl, s.rel_alt, s.vel, s.yaw)

    def _battery_status(self, mav: mavlink.MAVLink, s: _Sample) -> Message:
        voltage_v = self._vehicle.model.battery_voltage_v()
        return messages.battery_status(mav, voltage_v, s.truth.current_a, s.truth.battery_used_mah, self._ap.battery_fraction())

    def _position_target_local_ned(self, mav: mavlink.MAVLink, s: _Sample) -> Message:
        setpoint = self._ap.last_setpoint
        p, v, a = setpoint.arrays()
        return messages.position_target_local_ned(mav, self._status.boot_ms, p, v, a, setpoint.yaw_rad)

    def _attitude_target(self, mav: mavlink.MAVLink, s: _Sample) -> Message:
        out = self._vehicle.last_output
        thrust = self._throttle(out.thrust_accel_ned_m_s2) if out else 0.0
        return messages.attitude_target(mav, self._status.boot_ms, s.roll, s.pitch, s.yaw, thrust)
