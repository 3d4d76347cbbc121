"""The guided walk's ports: what :class:`mission.guide.GuidedWalkOnVehicle` reads and writes besides the vehicle.

Why ports: the same walk runs on a real vehicle with a real person and in
simulation (``buddydrone simulate``), and only what is behind these small
protocols differs.  The vehicle is always a :class:`flightstack.Vehicle`
behind a MAVSDK URL and the VIP always arrives as FOLLOW_TARGET over MAVLink,
so those are not ports: simulation takes the real path there.  What is a port:

* :class:`Clock`: wall time on a real vehicle; the mock autopilot's simulated
  time in simulation (it may run faster than real time);
* :class:`FrameSource`: the camera the local planner looks through (an
  OpenCV device, file or stream; the synthetic camera in simulation);
* :class:`RouteListener`: who else must know of a new route (the simulated
  VIP, who walks it; a real VIP only hears the cues);
* :class:`GroundTruth`: the figures only a simulation can measure
  (collisions, clearance, the VIP in the image), for the report.

Cues have their own port, :class:`mission.cue_sinks.CueSink`.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

__all__ = ["Clock", "FrameSource", "GroundTruth", "RouteListener", "WallClock"]


@runtime_checkable
class Clock(Protocol):
    """The walk's time in seconds (0 at the clock's start) and how it relates to :func:`time.monotonic`."""

    @property
    def speedup(self) -> float:
        """Walk seconds per wall second: 1 on a real vehicle, K for a mock run K times faster."""
        ...

    def now(self) -> float:
        """The walk time now."""
        ...

    def at_monotonic(self, monotonic_s: float) -> float:
        """The walk time of a :func:`time.monotonic` stamp (a fix's or a position's arrival)."""
        ...

    async def sleep_until(self, time_s: float) -> None:
        """Return once the walk time reached ``time_s`` (at once if it already has)."""
        ...

    def real_time(self) -> contextlib.AbstractAsyncContextManager:
        """``async with clock.real_time():`` for an exchange timed in wall seconds (MAVSDK's commands, the
        offboard pre-stream): a simulated clock in lockstep runs no faster than real time inside."""
        ...


class WallClock:
    """Real time: a real vehicle, or real PX4 SITL (which runs in real time only)."""

    speedup = 1.0

    def __init__(self) -> None:
        self._t0 = time.monotonic()

    def now(self) -> float:
        return time.monotonic() - self._t0

    def at_monotonic(self, monotonic_s: float) -> float:
        return monotonic_s - self._t0

    async def sleep_until(self, time_s: float) -> None:
        await asyncio.sleep(max(0.0, self._t0 + time_s - time.monotonic()))

    def real_time(self) -> contextlib.AbstractAsyncContextManager:
        return contextlib.nullcontext()  # it is real time


@runtime_checkable
class FrameSource(Protocol):
    """A camera: the frame seen now, in the form the perception pipeline takes (None: no frame yet)."""

    def capture(self, time_s: float) -> Any | None:
        """Called from a worker thread (rendering or decoding must not block the control loop)."""
        ...

    def close(self) -> None:
        ...


@runtime_checkable
class RouteListener(Protocol):
    """Told of every route the walk installs: the first, and each re-plan's."""

    def route_installed(self, route_latlon: Sequence[tuple[float, float]], lead_in_latlon: Sequence[tuple[float, float]]) -> None:
        """``route_latlon``: the new route's points; ``lead_in_latlon``: the way from the VIP to its start
        (back to the last intersection after a closure; empty when the route starts where they stand)."""
        ...


@runtime_checkable
class GroundTruth(Protocol):
    """Figures measured against the truth (simulation only); a real walk reports them as null."""

    def figures(self) -> dict[str, Any]:
        """``vip_collisions``, ``min_clearance_m``, ``vip_in_image_share``, ``cue_latency_s`` and any extras."""
        ...
