"""The simulated VIP of ``buddydrone simulate``: a person with a phone, on the walk's own ports.

Why: the walk (:class:`mission.guide.GuidedWalkOnVehicle`) must not know it is
simulated.  So this person takes the real paths only: their phone sends
FOLLOW_TARGET over MAVLink UDP to the walk's VIP endpoint (position only, as
MAVSDK's follow_me does); they hear the cues through a cue sink, reacting
after their reaction time (``sitl.route_walker``: "Stop!", "Go left.", "Follow
the new directions."); they walk whatever route the walk installs (a route
listener: the first route, then each re-plan's, after its lead-in back to the
corner).  They stand at the start until the drone guides them.
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Callable, Sequence

import numpy as np
from shapely.geometry import LineString

from flightstack.local_frame import LocalFrame
from mission.cue_policy import SpokenCue
from mission.ports import Clock
from perception.vip_model import VipModel
from sitl.route_walker import RouteWalker, RouteWalkerState, WalkerImperfection

__all__ = ["SimulatedVip"]

log = logging.getLogger(__name__)

#: a route's OSM polyline is walked simplified to within this (metres): a person walks a straight pavement
SIMPLIFY_TOLERANCE_M = 1.0


class SimulatedVip:
    """Walks ``path_ne_m`` (the walk's local NE metres) once ``walk_when()``; FOLLOW_TARGET to 127.0.0.1:``port``."""

    def __init__(self, frame: LocalFrame, clock: Clock, path_ne_m: np.ndarray, port: int, *, speed_m_s: float = 1.2,
                 imperfection: WalkerImperfection | None = None, seed: int = 0, vip: VipModel | None = None,
                 fix_rate_hz: float = 10.0, step_hz: float = 20.0,
                 walk_when: Callable[[], bool] = lambda: True, ground_altitude_amsl_m: float = 0.0, system_id: int = 200,
                 footpath_m: tuple[float, float] | None = None) -> None:
        if not (math.isfinite(fix_rate_hz) and 0.2 <= fix_rate_hz <= 50.0):
            raise ValueError(f"fix_rate_hz must be within [0.2, 50], got {fix_rate_hz}")
        self.frame = frame
        self.clock = clock
        self.port = port
        self.walker = RouteWalker(np.asarray(path_ne_m, float), speed_m_s, imperfection=imperfection, seed=seed, vip=vip,
                                  footpath_m=footpath_m)
        self.walker.time_s = clock.now()
        self.fix_period_s = 1.0 / fix_rate_hz
        self.step_s = 1.0 / step_hz
        self.walk_when = walk_when
        self.altitude_m = ground_altitude_amsl_m
        self.system_id = system_id
        self.path_ne_m = np.asarray(path_ne_m, float)
        self.path_version = 0  # bumped with each route installed (the synthetic camera rebuilds its street)
        self.walking = False
        self.heard: list[tuple[float, str]] = []  # (walk time, text)
        self.sent = 0
        self.walked_before_m = 0.0  # along-track of earlier paths (before re-plans)
        self._state: RouteWalkerState = self.walker.state()
        self._stop = asyncio.Event()

    # --- mission.ports.RouteListener ------------------------------------------------------------
    def route_installed(self, route_latlon: Sequence[tuple[float, float]], lead_in_latlon: Sequence[tuple[float, float]]) -> None:
        points = list(lead_in_latlon) + list(route_latlon)
        ned = np.asarray(self.frame.to_ned([p[0] for p in points], [p[1] for p in points]), float).reshape(-1, 3)[:, :2]
        # the pavement's line, not every OSM node's wiggle: the synthetic street's legs are straight too
        ned = np.asarray(LineString(ned).simplify(SIMPLIFY_TOLERANCE_M).coords, float) if len(ned) > 2 else ned
        if not self.walking:
            # not walking yet: the person stands where they are; the route is walked from its start
            ned = np.vstack([self._state.position_ned_m[:2], ned])
        self.walked_before_m += self.walker.along_m
        self.walker.set_path(ned)
        self.path_ne_m = ned
        self.path_version += 1
        self._state = self.walker.state()

    # --- mission.cue_sinks.CueSink ----------------------------------------------------------------
    def say(self, cue: SpokenCue) -> None:
        self.heard.append((self.clock.now(), cue.text))
        self.walker.hear(cue.text, now_s=self.walker.time_s)

    # --- the walk ---------------------------------------------------------------------------------
    @property
    def state(self) -> RouteWalkerState:
        """Where the VIP really is (the truth), as of the last step."""
        return self._state

    @property
    def walked_m(self) -> float:
        return self.walked_before_m + self.walker.along_m

    @property
    def finished(self) -> bool:
        return self.walking and self.walker.finished

    def stop(self) -> None:
        self._stop.set()

    async def run(self) -> None:
        """Step the person on the walk's clock and send the phone's fixes, until :meth:`stop`."""
        from pymavlink import mavutil

        conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{self.port}", source_system=self.system_id)
        nan = float("nan")
        next_fix = self.clock.now()
        try:
            while not self._stop.is_set():
                now = self.clock.now()
                if not self.walking and self.walk_when():
                    self.walking = True
                    log.info("the simulated VIP starts walking at %.1f s", now)
                dt = max(0.0, now - self.walker.time_s)
                if self.walking:
                    self._state = self.walker.step(dt)
                else:
                    self.walker.time_s = now
                    self._state = self.walker.state()
                if now >= next_fix:
                    next_fix = now + self.fix_period_s
                    n, e = (float(v) for v in self._state.position_ned_m[:2])
                    lat, lon, _ = self.frame.from_ned(n, e, 0.0)
                    conn.mav.follow_target_send(int(now * 1000), 1, int(round(lat * 1e7)), int(round(lon * 1e7)), self.altitude_m,
                                                [nan] * 3, [nan] * 3, [1.0, nan, nan, nan], [nan] * 3, [nan] * 3, 0)
                    self.sent += 1
                await self.clock.sleep_until(now + self.step_s)
        finally:
            conn.close()
