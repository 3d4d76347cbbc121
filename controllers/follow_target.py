"""FOLLOW_TARGET (MAVLink message 144) in: the fixes a phone or ground station sends
for PX4's Follow-Me (QGroundControl, MAVSDK's follow_me plugin).

Why its own endpoint and thread: the target arrives on a different MAVLink
link than the vehicle (e.g. ``udpin://0.0.0.0:14560``), at 1-10 Hz, and must
never stall the 50 Hz setpoint loop; a daemon thread reads the socket and
queues timestamped fixes, :meth:`FollowTargetReceiver.drain` hands them over.
Garbled datagrams are dropped by pymavlink's robust parser; fixes with
non-finite or out-of-range coordinates are counted and dropped here.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from dataclasses import dataclass

__all__ = ["FollowTargetReceiver", "TargetFix", "to_pymavlink_url"]

# FOLLOW_TARGET.est_capabilities bits (MAVLink common.xml)
CAP_POS, CAP_VEL = 1, 2


@dataclass(frozen=True)
class TargetFix:
    received_monotonic_s: float
    latitude_deg: float
    longitude_deg: float
    altitude_m: float
    velocity_ned_m_s: tuple[float, float, float] | None  # None unless est_capabilities says so


def to_pymavlink_url(url: str) -> str:
    """``udpin://host:port`` (MAVSDK style) -> ``udpin:host:port`` (pymavlink style)."""
    for scheme in ("udpin", "udpout", "udp", "tcp", "tcpin"):
        prefix = scheme + "://"
        if url.startswith(prefix):
            rest = url[len(prefix):]
            host, sep, port = rest.rpartition(":")
            if not sep or not port.isdigit() or not host:
                raise ValueError(f"expected {scheme}://HOST:PORT, got {url!r}")
            return f"{scheme}:{host}:{port}"
    raise ValueError(f"unsupported target URL {url!r} (use udpin://0.0.0.0:PORT)")


class FollowTargetReceiver:
    """Listens for FOLLOW_TARGET on ``url`` in a background thread."""

    def __init__(self, url: str) -> None:
        from pymavlink import mavutil

        self.url = url
        self._conn = mavutil.mavlink_connection(to_pymavlink_url(url), source_system=255, source_component=190)
        self._conn.mav.robust_parsing = True
        self._fixes: deque[TargetFix] = deque(maxlen=1000)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.received_count = 0
        self.rejected_count = 0
        self._thread = threading.Thread(target=self._run, name="follow-target-rx", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self._conn.recv_match(type="FOLLOW_TARGET", blocking=True, timeout=0.1)
            except (OSError, ValueError):
                continue
            if msg is None:
                continue
            now = time.monotonic()
            lat, lon, alt = msg.lat / 1e7, msg.lon / 1e7, float(msg.alt)
            if not (math.isfinite(lat) and math.isfinite(lon) and -90 < lat < 90 and -180 <= lon <= 180
                    and (lat != 0.0 or lon != 0.0)):
                self.rejected_count += 1
                continue
            vel = None
            if msg.est_capabilities & CAP_VEL and all(math.isfinite(v) for v in msg.vel):
                vel = (float(msg.vel[0]), float(msg.vel[1]), float(msg.vel[2]))
            with self._lock:
                self._fixes.append(TargetFix(now, lat, lon, alt if math.isfinite(alt) else math.nan, vel))
                self.received_count += 1

    def drain(self) -> list[TargetFix]:
        """All fixes received since the last call, oldest first."""
        with self._lock:
            out = list(self._fixes)
            self._fixes.clear()
        return out

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        try:
            self._conn.close()
        except OSError:
            pass
