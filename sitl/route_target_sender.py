"""A simulated VIP walking an OSM route with a phone that sends FOLLOW_TARGET, in wall-clock time.

Why: ``buddydrone guide`` takes the VIP's position only as FOLLOW_TARGET over
MAVLink (the real path: a phone app or QGroundControl).  To test and simulate
it honestly the simulated walker must arrive the same way, so this thread
walks the route (``sitl.route_walker``) and sends what a phone would: a
pymavlink FOLLOW_TARGET at ``rate_hz`` with position only (MAVSDK's follow_me
sets only the position bit too).  The VIP stands at the start, sending, until
``walk_when()`` says go (e.g. the drone is following); ``truth`` records where
they really were.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Sequence

import numpy as np

from flightstack.local_frame import LocalFrame
from sitl.route_walker import RouteWalker

__all__ = ["RouteTargetSender"]


class RouteTargetSender(threading.Thread):
    """Walks ``route_latlon`` at ``speed_m_s`` once ``walk_when()`` is true, sending FOLLOW_TARGET to 127.0.0.1:``port``."""

    def __init__(self, route_latlon: Sequence[tuple[float, float]], port: int, *, speed_m_s: float = 1.2, rate_hz: float = 2.0,
                 walk_when: Callable[[], bool] = lambda: True, system_id: int = 200) -> None:
        super().__init__(daemon=True, name="route-target-sender")
        points = [(float(a), float(b)) for a, b in route_latlon]
        if len(points) < 2 or not all(math.isfinite(v) for p in points for v in p):
            raise ValueError("a route needs at least two finite (lat, lon) points")
        self.frame = LocalFrame(points[0][0], points[0][1], 0.0)
        ned = self.frame.to_ned([p[0] for p in points], [p[1] for p in points])
        self.walker = RouteWalker(np.asarray(ned)[:, :2], speed_m_s)
        self.port, self.period_s, self.walk_when, self.system_id = port, 1.0 / rate_hz, walk_when, system_id
        self.stop_event = threading.Event()
        self.walking_since: float | None = None
        self.truth: list[tuple[float, float, float]] = []  # (monotonic s, lat, lon)
        self.sent = 0
        self.error: BaseException | None = None

    @property
    def finished(self) -> bool:
        return self.walker.finished

    def run(self) -> None:
        from pymavlink import mavutil

        conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{self.port}", source_system=self.system_id)
        nan = float("nan")
        last, next_send = time.monotonic(), 0.0
        try:
            while not self.stop_event.is_set():
                time.sleep(0.02)
                now = time.monotonic()
                if self.walking_since is None and self.walk_when():
                    self.walking_since = now
                state = self.walker.step(now - last) if self.walking_since is not None else self.walker.state()
                last = now
                lat, lon, _ = self.frame.from_ned(state.position_ned_m[0], state.position_ned_m[1], 0.0)
                self.truth.append((now, float(lat), float(lon)))
                if now >= next_send:
                    next_send = now + self.period_s
                    conn.mav.follow_target_send(int(now * 1000), 1, int(lat * 1e7), int(lon * 1e7), 60.0, [nan] * 3, [nan] * 3,
                                                [1.0, nan, nan, nan], [nan] * 3, [nan] * 3, 0)
                    self.sent += 1
        except Exception as exc:  # kept for the test that owns the thread
            self.error = exc
        finally:
            conn.close()

    def stop(self, timeout_s: float = 5.0) -> None:
        self.stop_event.set()
        self.join(timeout=timeout_s)
