"""The mock autopilot's simulated clock as the walk's :class:`mission.ports.Clock`.

Why: the mock may run K times faster than real time (``SitlConfig.speedup``);
the walk manager, the follower and the simulated VIP must all live on the
autopilot's clock, or a 2x mock would see a VIP walking at half speed and a
follower whose setpoints arrive late.  Wall-clock stamps (a fix's or a
position's arrival, :func:`time.monotonic`) map onto it through the speedup.
"""

from __future__ import annotations

import asyncio
import time

__all__ = ["MockClock"]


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
