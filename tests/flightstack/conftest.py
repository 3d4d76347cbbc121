"""Fixtures for flightstack tests: the mock autopilot, a pymavlink GCS (``sitl.ground_station``) and a wire sniffer.

The mock autopilot (``sitl``) speaks real MAVLink over real UDP; flightstack
talks to it through unmodified MAVSDK.  Instances 20-39 keep clear of the
sitl tests (0-3), so both suites can run at the same time.
"""

from __future__ import annotations

import itertools
import math
import socket
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl import MockAutopilot, SitlConfig
from sitl.ground_station import GroundStation

_instances = itertools.cycle(range(20, 40))


@dataclass
class SniffedSetpoint:
    monotonic_s: float
    msg_type: str
    type_mask: int
    values: tuple[float, ...]  # x, y, z, vx, vy, vz, afx, afy, afz, yaw, yaw_rate


class WireSniffer:
    """A UDP relay between MAVSDK and the mock that decodes every datagram MAVSDK sends.

    The mock sends its API link to 127.0.0.1:14540+i; the relay owns that
    port, forwards to MAVSDK on ``mavsdk_port`` and MAVSDK's replies back
    to the mock, so nothing MAVSDK sends escapes inspection.
    """

    def __init__(self, instance: int, mavsdk_port: int) -> None:
        self.mock_addr = ("127.0.0.1", 14580 + instance)
        self.mavsdk_addr = ("127.0.0.1", mavsdk_port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 14540 + instance))
        self.sock.settimeout(0.1)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.setpoints: list[SniffedSetpoint] = []
        self.bad_datagrams = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="wire-sniffer", daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        return f"udpin://127.0.0.1:{self.mavsdk_addr[1]}"

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65535)
            except (TimeoutError, OSError):
                continue
            if addr == self.mock_addr:
                self._send(data, self.mavsdk_addr)
                continue
            self.mavsdk_addr = addr  # MAVSDK's socket
            self._inspect(data)
            self._send(data, self.mock_addr)

    def _send(self, data: bytes, addr) -> None:
        try:
            self.sock.sendto(data, addr)
        except OSError:
            pass

    def _inspect(self, data: bytes) -> None:
        try:
            msgs = self.parser.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - a garbled datagram is counted, never fatal to the relay
            self.bad_datagrams += 1
            return
        now = time.monotonic()
        for m in msgs:
            kind = m.get_type()
            if kind == "SET_POSITION_TARGET_LOCAL_NED":
                vals = (m.x, m.y, m.z, m.vx, m.vy, m.vz, m.afx, m.afy, m.afz, m.yaw, m.yaw_rate)
            elif kind == "SET_POSITION_TARGET_GLOBAL_INT":
                vals = (m.lat_int / 1e7, m.lon_int / 1e7, m.alt, m.vx, m.vy, m.vz, m.afx, m.afy, m.afz, m.yaw, m.yaw_rate)
            else:
                continue
            with self._lock:
                self.setpoints.append(SniffedSetpoint(now, kind, m.type_mask, tuple(float(v) for v in vals)))

    def setpoints_between(self, start_s: float, end_s: float = math.inf) -> list[SniffedSetpoint]:
        with self._lock:
            return [s for s in self.setpoints if start_s <= s.monotonic_s < end_s]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()


@pytest.fixture
def sitl() -> Iterator:
    """Factory: ``ap, instance = sitl(speedup=5.0)``; every mock is stopped afterwards."""
    started: list[MockAutopilot] = []

    def make(**kwargs):
        instance = kwargs.pop("instance", None)
        instance = next(_instances) if instance is None else instance
        ap = MockAutopilot(SitlConfig(instance=instance, **kwargs)).start()
        started.append(ap)
        return ap, instance

    yield make
    for ap in started:
        ap.stop()
        assert ap._error is None, f"mock autopilot loop crashed: {ap._error!r}"


@pytest.fixture
def sniffer_factory() -> Iterator:
    made: list[WireSniffer] = []

    def make(instance: int) -> WireSniffer:
        s = WireSniffer(instance, 15540 + instance)
        made.append(s)
        return s

    yield make
    for s in made:
        s.close()


@pytest.fixture
def gcs_factory() -> Iterator:
    made: list[GroundStation] = []

    def make(instance: int) -> GroundStation:
        """QGC-like (system 245, HEARTBEAT at 1 Hz) on the mock's GCS link, UDP 18570 + instance."""
        g = GroundStation(18570 + instance, instance + 1).start()
        made.append(g)
        return g

    yield make
    for g in made:
        g.close()


def api_url(instance: int) -> str:
    return f"udpin://0.0.0.0:{14540 + instance}"
