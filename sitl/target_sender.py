"""A phone walking a route and sending FOLLOW_TARGET, for flying ``buddydrone follow``
against the mock autopilot in wall-clock time, with the ground truth recorded.

Why two ways to send: a hand-written sender (``via="pymavlink"``) stamps each fix
with its own clock and fills the unknown fields with NaN; MAVSDK's follow_me
plugin (``via="mavsdk"``, its real C++ core) sends only to a vehicle in
AUTO.FOLLOW_TARGET, stamps every fix 0 and re-sends the last one every second.
The follow command must cope with both; tests and ``bench/follow_link_bench.py``
fly both.

The walk starts when the mock enters OFFBOARD (the command's session), so the
truth's time 0 is when following begins.
"""

from __future__ import annotations

import asyncio
import threading
import time
from dataclasses import dataclass

import numpy as np

from flightstack.px4_modes import Px4Mode
from sitl.walker import Walker

__all__ = ["TargetSender", "TruthSample"]


@dataclass(frozen=True)
class TruthSample:
    """One sample of the run's ground truth (NED metres, seconds since walking began)."""

    time_s: float
    drone_position_ned_m: np.ndarray
    drone_velocity_ned_m_s: np.ndarray
    drone_yaw_rad: float
    mode: Px4Mode
    vip_position_ned_m: np.ndarray
    vip_velocity_ned_m_s: np.ndarray
    vip_heading_rad: float
    vip_leg: tuple[int, str]


class TargetSender(threading.Thread):
    """Walks ``legs`` from ``start_ned_m`` and sends the walker's position to ``port`` on
    127.0.0.1 every ``1 / rate_hz`` seconds (as set_target_location calls with ``via="mavsdk"``).

    ``hold_s = (stop, start)``: MAVSDK's stop() that many seconds into the walk and start()
    again at the second (the walker walks on); ``results`` lists what those calls returned.
    ``silent_after_walk``: once the walk is over the phone stops sending (the target is lost),
    instead of sending the walker standing at the end.
    """

    def __init__(self, autopilot, frame, legs: list, start_ned_m, port: int, rate_hz: float = 10.0,
                 via: str = "pymavlink", seed: int = 7, hold_s: tuple[float, float] | None = None,
                 silent_after_walk: bool = False) -> None:
        super().__init__(daemon=True, name=f"target-sender-{via}")
        if via not in ("pymavlink", "mavsdk"):
            raise ValueError(f"via must be 'pymavlink' or 'mavsdk', got {via!r}")
        if hold_s is not None and via != "mavsdk":
            raise ValueError("hold_s needs via='mavsdk' (a Hold is MAVSDK's stop())")
        self.autopilot, self.frame, self.port, self.via = autopilot, frame, port, via
        self.period_s = 1.0 / rate_hz
        self.hold_s = hold_s
        self.silent_after_walk = silent_after_walk
        self.walker = Walker(list(legs), start_ned_m=np.array(start_ned_m, float), seed=seed)
        self.stop_event = threading.Event()
        self.truth: list[TruthSample] = []
        self.results: list[str] = []
        self.walking_since: float | None = None
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            asyncio.run(self._run())
        except Exception as exc:  # noqa: BLE001 - kept for the test or bench that owns the thread
            self.error = exc

    def stop(self, timeout_s: float = 5.0) -> None:
        self.stop_event.set()
        self.join(timeout=timeout_s)

    async def _run(self) -> None:
        send, close, phase = await (self._mavsdk() if self.via == "mavsdk" else self._pymavlink())
        last, next_send = time.monotonic(), 0.0
        try:
            while not self.stop_event.is_set():
                await asyncio.sleep(0.02)
                now = time.monotonic()
                snap = self.autopilot.snapshot()
                if self.walking_since is None and snap.mode == Px4Mode.OFFBOARD:
                    self.walking_since = now
                if self.walking_since is not None:
                    self.walker.step(now - last)
                    await phase(now - self.walking_since)
                    w = self.walker.state
                    self.truth.append(TruthSample(now - self.walking_since, snap.position_ned_m.copy(), snap.velocity_ned_m_s.copy(),
                                                  float(snap.yaw_rad), snap.mode, w.position_ned_m.copy(),
                                                  w.velocity_ned_m_s.copy(), float(w.heading_rad), (w.leg_index, w.leg_kind)))
                last = now
                if self.silent_after_walk and self.walker.state.finished:
                    continue
                if now >= next_send:
                    next_send = now + self.period_s
                    p = self.walker.state.position_ned_m
                    lat, lon, _alt = self.frame.from_ned(p[0], p[1], 0.0)
                    await send(float(lat), float(lon), now)
        finally:
            close()

    async def _pymavlink(self):
        from pymavlink import mavutil

        conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{self.port}", source_system=200)
        nan = float("nan")

        async def send(lat: float, lon: float, now: float) -> None:
            conn.mav.follow_target_send(int(now * 1000), 1, int(lat * 1e7), int(lon * 1e7), 488.0, [nan] * 3, [nan] * 3,
                                        [1.0, nan, nan, nan], [nan] * 3, [nan] * 3, 0)

        async def phase(_walked_s: float) -> None:
            return None

        return send, conn.close, phase

    async def _mavsdk(self):
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
        from mavsdk.asyncio.plugins.follow_me import FollowMeAsync
        from mavsdk.plugins.follow_me import FollowMeError, TargetLocation

        mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        await mavsdk.add_any_connection(f"udpout://127.0.0.1:{self.port}")
        follow_me = FollowMeAsync(await mavsdk.first_autopilot(timeout_s=30.0))
        state = {"phase": "follow"}

        async def call(name: str, coro) -> None:
            try:
                await coro
                self.results.append(f"{name} ok")
            except FollowMeError as exc:
                self.results.append(f"{name} {exc.result.name}")

        await call("start", follow_me.start())

        async def send(lat: float, lon: float, _now: float) -> None:
            if state["phase"] == "hold":
                return
            try:
                await follow_me.set_target_location(TargetLocation(lat, lon, 488.0, 0.0, 0.0, 0.0))
            except FollowMeError:
                pass  # NOT_ACTIVE until the endpoint's HEARTBEAT says AUTO.FOLLOW_TARGET, as with PX4

        async def phase(walked_s: float) -> None:
            if self.hold_s is None:
                return
            if state["phase"] == "follow" and walked_s >= self.hold_s[0]:
                await call("stop", follow_me.stop())
                state["phase"] = "hold"
            elif state["phase"] == "hold" and walked_s >= self.hold_s[1]:
                await call("start", follow_me.start())
                state["phase"] = "again"

        return send, mavsdk.destroy, phase
