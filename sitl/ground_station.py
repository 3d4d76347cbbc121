"""A ground station on an autopilot's GCS link, as QGroundControl is: HEARTBEAT at 1 Hz as system 245.

Why: in the field a ground station is almost always connected, and PX4
forwards its HEARTBEATs (and its commands' traffic) to the API link where
MAVSDK listens, so a test that flies without one is not how users fly.
This one is pymavlink over UDP to the GCS link's listening port (PX4 and
the mock both answer the sender's address, as they answer QGC), with a
receive thread that keeps the autopilot's modes, ACKs and STATUSTEXTs,
and a DO_SET_MODE as QGC sends it, for takeovers.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Self

import numpy as np
from pymavlink import mavutil

from flightstack.px4_modes import Px4Mode

mavlink = mavutil.mavlink

QGC_SYSTEM_ID = 245  # QGroundControl's default MAVLink system id
QGC_COMPONENT_ID = mavlink.MAV_COMP_ID_MISSIONPLANNER  # 190
# streams PX4's GCS link sends at 50 Hz: only their latest value is kept (see snapshot)
_NOT_KEPT = frozenset({"LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "ATTITUDE", "ATTITUDE_QUATERNION",
                       "ATTITUDE_TARGET", "POSITION_TARGET_LOCAL_NED", "SERVO_OUTPUT_RAW", "HIGHRES_IMU"})


@dataclass(frozen=True)
class SeenVehicle:
    """What the ground station sees of the vehicle (its estimate, not the truth): the fields of
    :meth:`sitl.MockAutopilot.snapshot` that walkers and evaluations read, so they run on real PX4 too."""

    mode: Px4Mode | None
    armed: bool
    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    yaw_rad: float


@dataclass(frozen=True)
class Heard:
    """One message from the autopilot, with its arrival time (monotonic seconds)."""

    monotonic_s: float
    msg_type: str
    fields: dict


class GroundStation:
    """A GCS talking to the autopilot whose GCS link listens on ``127.0.0.1:port``."""

    def __init__(self, port: int, target_system: int, *, heartbeat_hz: float = 1.0,
                 system_id: int = QGC_SYSTEM_ID, component_id: int = QGC_COMPONENT_ID) -> None:
        self.target_system = target_system
        self.heartbeat_period_s = 1.0 / heartbeat_hz
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=system_id,
                                               source_component=component_id)
        self.heard: deque[Heard] = deque(maxlen=20_000)
        self._latest: dict[str, dict] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._beat, name="gcs-heartbeat", daemon=True),
                         threading.Thread(target=self._receive, name="gcs-receive", daemon=True)]

    def start(self) -> Self:
        for thread in self._threads:
            thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        for thread in self._threads:
            if thread.is_alive():
                thread.join(2.0)
        self.conn.close()

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- what the autopilot said ------------------------------------------------------------------
    def messages(self, msg_type: str, since_s: float = 0.0) -> list[Heard]:
        with self._lock:
            return [h for h in self.heard if h.msg_type == msg_type and h.monotonic_s >= since_s]

    def status_texts(self, since_s: float = 0.0) -> list[str]:
        return [str(h.fields.get("text", "")).rstrip("\t \n") for h in self.messages("STATUSTEXT", since_s)]

    def custom_mode(self) -> int | None:
        """The custom mode of the autopilot's latest HEARTBEAT."""
        beats = self.messages("HEARTBEAT")
        return int(beats[-1].fields["custom_mode"]) if beats else None

    def snapshot(self) -> SeenVehicle:
        """The latest HEARTBEAT, LOCAL_POSITION_NED and ATTITUDE as one view (NaN until heard)."""
        with self._lock:
            latest = dict(self._latest)
        beat, pos, att = latest.get("HEARTBEAT"), latest.get("LOCAL_POSITION_NED"), latest.get("ATTITUDE")
        nan3 = np.full(3, np.nan)
        return SeenVehicle(
            Px4Mode.from_custom_mode(int(beat["custom_mode"])) if beat else None,
            bool(beat and beat["base_mode"] & mavlink.MAV_MODE_FLAG_SAFETY_ARMED),
            np.array([pos["x"], pos["y"], pos["z"]], float) if pos else nan3,
            np.array([pos["vx"], pos["vy"], pos["vz"]], float) if pos else nan3,
            float(att["yaw"]) if att else float("nan"),
        )

    def wait_heard(self, msg_type: str, timeout_s: float, since_s: float = 0.0) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.messages(msg_type, since_s):
                return True
            time.sleep(0.05)
        return False

    # --- what a pilot at the GCS does --------------------------------------------------------------
    def set_mode(self, main_mode: int, sub_mode: int = 0, *, armed: bool = True, wait_s: float = 3.0) -> list[int]:
        """DO_SET_MODE as QGC sends it; returns the COMMAND_ACK results (PX4 sends two)."""
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
        since = time.monotonic()
        self.conn.mav.command_long_send(self.target_system, mavlink.MAV_COMP_ID_AUTOPILOT1,
                                        mavlink.MAV_CMD_DO_SET_MODE, 0, base, main_mode, sub_mode, 0, 0, 0, 0)
        deadline = since + wait_s
        results: list[int] = []
        while time.monotonic() < deadline and len(results) < 2:
            results = [int(h.fields["result"]) for h in self.messages("COMMAND_ACK", since)
                       if h.fields.get("command") == mavlink.MAV_CMD_DO_SET_MODE]
            time.sleep(0.02)
        return results

    def global_origin(self, timeout_s: float = 5.0) -> tuple[float, float, float] | None:
        """The local frame's WGS84 origin (latitude, longitude deg, altitude m AMSL), asked for with
        MAV_CMD_REQUEST_MESSAGE(GPS_GLOBAL_ORIGIN): PX4 sends it only when it changes."""
        since = time.monotonic()
        deadline = since + timeout_s
        while time.monotonic() < deadline:
            self.conn.mav.command_long_send(self.target_system, mavlink.MAV_COMP_ID_AUTOPILOT1,
                                            mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                            mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, 0, 0, 0, 0, 0, 0)
            if self.wait_heard("GPS_GLOBAL_ORIGIN", 1.0, since):
                f = self.messages("GPS_GLOBAL_ORIGIN", since)[-1].fields
                return f["latitude"] * 1e-7, f["longitude"] * 1e-7, f["altitude"] * 1e-3
        return None

    # --- threads ---------------------------------------------------------------------------------
    def _beat(self) -> None:
        while not self._stop.is_set():
            self.conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                         mavlink.MAV_STATE_ACTIVE)
            self._stop.wait(self.heartbeat_period_s)

    def _receive(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.2)
            except (OSError, ValueError):
                if self._stop.is_set():
                    return
                continue
            if msg is None or msg.get_type() == "BAD_DATA":
                continue
            if msg.get_srcSystem() != self.target_system:
                continue
            fields = msg.to_dict()
            with self._lock:
                self._latest[msg.get_type()] = fields
                if msg.get_type() not in _NOT_KEPT:
                    self.heard.append(Heard(time.monotonic(), msg.get_type(), fields))
