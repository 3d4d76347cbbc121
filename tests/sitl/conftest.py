"""Fixtures for the mock-autopilot tests: a running mock and a pymavlink ground station."""

from __future__ import annotations

import math
import socket
import threading
import time
from collections.abc import Iterator

import pytest
from pymavlink import mavutil

from sitl import MockAutopilot, SitlConfig


class GroundStation:
    """A plain pymavlink client on the API link, as a MAVProxy/QGC-style peer would be."""

    def __init__(self, port: int = 14540, system_id: int = 255, target_system: int = 1) -> None:
        self.target_system = target_system  # the mock's system id (instance + 1)
        self.conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}", source_system=system_id, source_component=190, dialect="development"
        )
        self.mav = self.conn.mav
        # A mock at speedup K sends ~400*K messages/s; a large buffer keeps the kernel from dropping
        # datagrams (an ACK among them) while the test thread is busy.
        try:  # as root the kernel's rmem_max cap can be passed; otherwise take what SO_RCVBUF gives
            self.conn.port.setsockopt(socket.SOL_SOCKET, getattr(socket, "SO_RCVBUFFORCE", 33), 8 * 1024 * 1024)
        except OSError:
            self.conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 * 1024 * 1024)
        self.texts: list[str] = []
        # As QGC/MAVSDK do, beat as a ground station (1 Hz): PX4 sends STATUSTEXT on a link only while it hears
        # a MAV_TYPE_GCS HEARTBEAT there (STATUSTEXT.hpp, is_gcs_connected()), and so does the mock.
        self._closed = threading.Event()
        self._send_lock = threading.Lock()
        self._beat()
        threading.Thread(target=self._beat_loop, daemon=True).start()

    def _beat(self) -> None:
        with self._send_lock:
            self.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                    mavutil.mavlink.MAV_STATE_ACTIVE)

    def _beat_loop(self) -> None:
        while not self._closed.wait(1.0):
            try:
                self._beat()
            except OSError:
                return

    def close(self) -> None:
        self._closed.set()
        self.conn.close()

    def wait_heartbeat(self, timeout_s: float = 10.0):
        msg = self.conn.wait_heartbeat(timeout=timeout_s)
        assert msg is not None, "no HEARTBEAT from the mock autopilot"
        return msg

    def recv(self, types: str | list[str], timeout_s: float = 5.0, condition=None):
        """Next message of ``types`` (satisfying ``condition``) within the timeout, else None."""
        deadline = time.monotonic() + timeout_s
        types = [types] if isinstance(types, str) else types
        while time.monotonic() < deadline:
            msg = self.conn.recv_match(blocking=True, timeout=max(0.01, deadline - time.monotonic()))
            if msg is None:
                continue
            if msg.get_type() == "STATUSTEXT":
                self.texts.append(msg.text)
            if msg.get_type() in types and (condition is None or condition(msg)):
                return msg
        return None

    def latest_or_next(self, kind: str, timeout_s: float = 2.0):
        """The last ``kind`` message already received (pymavlink keeps one per type), else the next."""
        return self.conn.messages.get(kind) or self.recv(kind, timeout_s)

    def command(self, command: int, *params: float, target_system: int | None = None, wait_s: float = 0.5, retries: int = 3) -> list[int]:
        """Send COMMAND_LONG and return every ACK result for it within ``wait_s``.

        Like MAVSDK, resend (up to ``retries`` times) when no ACK came back.
        """
        target_system = self.target_system if target_system is None else target_system
        p = list(params) + [0.0] * (7 - len(params))
        results: list[int] = []
        for attempt in range(retries):
            self.mav.command_long_send(target_system, 1, command, attempt, *p)
            deadline = time.monotonic() + wait_s
            while time.monotonic() < deadline:
                msg = self.recv("COMMAND_ACK", timeout_s=deadline - time.monotonic(), condition=lambda m: m.command == command)
                if msg is not None:
                    results.append(msg.result)
            if results:
                break
        return results

    def set_mode(self, main: int, sub: int = 0, armed: bool = False) -> list[int]:
        base = 1 | (128 if armed else 0)
        return self.command(mavutil.mavlink.MAV_CMD_DO_SET_MODE, base, main, sub)

    def send_position_setpoint(self, north: float, east: float, down: float, yaw: float = 0.0) -> None:
        self.mav.set_position_target_local_ned_send(0, 1, 1, 1, 2552, north, east, down, 0, 0, 0, 0, 0, 0, yaw, 0)

    def wait_ready(self, timeout_s: float = 20.0) -> None:
        """Until SYS_STATUS says pre-arm checks pass (MAVSDK's is_armable)."""
        msg = self.recv("SYS_STATUS", timeout_s, lambda m: m.onboard_control_sensors_health & 268435456)
        assert msg is not None, "mock autopilot never became ready to arm"


@pytest.fixture
def autopilot_factory() -> Iterator:
    started: list[MockAutopilot] = []

    def make(**kwargs) -> MockAutopilot:
        ap = MockAutopilot(SitlConfig(**kwargs)).start()
        started.append(ap)
        return ap

    yield make
    for ap in started:
        ap.stop()
        assert ap._error is None, f"autopilot loop crashed: {ap._error!r}"


@pytest.fixture
def gcs() -> Iterator[GroundStation]:
    station = GroundStation()
    yield station
    station.close()


@pytest.fixture
def gcs_factory() -> Iterator:
    """``gcs_factory(instance)``: a GroundStation on that mock instance's API link (14540 + instance)."""
    made: list[GroundStation] = []

    def make(instance: int) -> GroundStation:
        station = GroundStation(port=14540 + instance, target_system=instance + 1)
        made.append(station)
        return station

    yield make
    for station in made:
        station.close()


def wait_until(predicate, timeout_s: float, poll_s: float = 0.02) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(poll_s)
    return predicate()


@pytest.fixture
def until():
    return wait_until


NAN = math.nan
