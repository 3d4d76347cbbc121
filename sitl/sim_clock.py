"""The mock autopilot's simulated clock as the walk's :class:`mission.ports.Clock`.

Why: the mock may run K times faster than real time (``SitlConfig.speedup``);
the walk manager, the follower and the simulated VIP must all live on the
autopilot's clock, or a 2x mock would see a VIP walking at half speed and a
follower whose setpoints arrive late.

Two kinds:

* :class:`MockClock`: the mock runs free at ``speedup``; wall-clock stamps (a
  fix's or a position's arrival, :func:`time.monotonic`) map onto it through
  the speedup, and a loop that falls behind simply runs late;
* :class:`LockstepClock`: the mock waits for the loop (:mod:`sitl.lockstep`).
  The leading clock (the walk loop's) grants each time it sleeps until; the
  others (the simulated VIP, the truth) only wait.  ``speedup`` is then a
  ceiling, and stamps map through the recorded (wall, simulated) pairs.
"""

from __future__ import annotations

import asyncio
import contextlib
import time

from sitl.lockstep import LockstepGate

__all__ = ["LockstepClock", "MockClock"]


class MockClock:
    """Walk time = the mock's ``status.time_s`` (seconds since it started, simulated)."""

    def __init__(self, autopilot) -> None:
        self._ap = autopilot
        self.speedup = float(autopilot.config.speedup)

    def now(self) -> float:
        return float(self._ap.status.time_s)  # a float read: no need for snapshot()'s locked copy on this hot path

    def at_monotonic(self, monotonic_s: float) -> float:
        return self.now() - max(0.0, time.monotonic() - monotonic_s) * self.speedup

    async def sleep_until(self, time_s: float) -> None:
        await asyncio.sleep(max(0.0, (time_s - self.now()) / self.speedup))

    def real_time(self) -> contextlib.AbstractAsyncContextManager:
        """Free-running time cannot slow down: a wall-timed exchange simply sees ``speedup`` times more of it."""
        return contextlib.nullcontext()


class LockstepClock:
    """The mock's time in lockstep: ``leads`` grants what it sleeps until; a follower view only waits."""

    def __init__(self, autopilot, gate: LockstepGate, *, leads: bool = True) -> None:
        self._ap = autopilot
        self._gate = gate
        self.leads = leads
        self.speedup = float(autopilot.config.speedup)  # the ceiling: lockstep runs at what the CPU allows below it

    def follower(self) -> LockstepClock:
        """The same time for another participant (the simulated VIP, the truth): it waits, never grants."""
        return LockstepClock(self._ap, self._gate, leads=False)

    def now(self) -> float:
        return float(self._ap.status.time_s)

    def at_monotonic(self, monotonic_s: float) -> float:
        now = self.now()
        return min(now, self._gate.simulated_at(monotonic_s, now))

    async def sleep_until(self, time_s: float) -> None:
        if self.leads:
            self._gate.grant(max(time_s, self.now()))  # a time already past: hold where it is
        if self.now() >= time_s - 1e-9:
            return
        loop = asyncio.get_running_loop()
        woken = loop.create_future()

        def wake() -> None:  # the mock's thread: hand over to the event loop
            try:
                loop.call_soon_threadsafe(lambda: woken.done() or woken.set_result(None))
            except RuntimeError:
                pass  # the loop closed (the walk ended): nobody waits any more

        self._gate.call_when_passed(time_s, wake)
        if self.now() >= time_s - 1e-9:  # passed between the check and the registration
            return
        # a stale grant lets the mock run free (sitl.lockstep), so time passes and the waiter wakes
        await woken

    def real_time(self) -> contextlib.AbstractAsyncContextManager:
        """Inside, simulated time runs no faster than the wall clock (MAVSDK's exchanges are timed in wall seconds)."""
        return self._gate.real_time()
