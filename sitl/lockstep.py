"""Lockstep between the mock autopilot and the loop that flies it: simulated time waits for the loop.

Why: free-running, the mock's clock runs ``speedup`` times the wall clock
whatever the rest of the process manages, so on a busy 2-core machine the walk
loop (MPC, perception, MAVSDK's callbacks, all under one GIL) falls behind its
50 Hz schedule by hundreds of simulated milliseconds and streams late
setpoints.  PX4 solves the same problem with its simulators by lockstep: the
simulator waits for the autopilot's outputs before it steps on.  Here the walk
loop grants the simulated time it is ready for (its next tick) and the mock
steps no further, so the loop cannot lag by more than a tick; ``speedup``
becomes a ceiling, and the speed achieved is whatever the CPU allows.

Three escapes keep it from deadlocking on something that waits in wall time:

* before the first grant (connecting, health checks) time runs free;
* a grant older than ``stall_s`` of wall time (the loop is awaiting a slow
  call) lets time run free again until the next grant, counted in ``stalls``;
* :meth:`LockstepGate.real_time` sections (MAVSDK's command exchanges and the
  offboard pre-stream are timed in wall seconds) cap the pace at real time.

The gate is shared by two threads: the walk's event loop grants and waits, the
mock's thread steps and wakes the waiters.  A socket pair wakes the mock at
once when a grant arrives, so a tick costs no polling delay.
"""

from __future__ import annotations

import bisect
import heapq
import itertools
import math
import socket
import threading
import time
from collections import deque
from collections.abc import Callable

__all__ = ["LockstepGate"]


class LockstepGate:
    """How far simulated time may run (set by the loop), and who to wake as it passes."""

    def __init__(self, stall_s: float = 1.0, history: int = 1024) -> None:
        if not (math.isfinite(stall_s) and stall_s > 0):
            raise ValueError(f"stall_s must be positive, got {stall_s}")
        self.stall_s = stall_s
        self.stalls = 0  # grants that went stale (time ran free until the next one)
        self.held_wall_s = 0.0  # wall seconds the mock spent waiting for a grant
        self._lock = threading.Lock()
        self._granted_s = math.inf  # no lockstep before the first grant
        self._granted_wall_s = -math.inf
        self._stale_counted = False
        self._real_time_sections = 0
        self._waiters: list[tuple[float, int, Callable[[], None]]] = []
        self._seq = itertools.count()
        self._wall: deque[float] = deque(maxlen=history)  # (monotonic, simulated) pairs, as time passes
        self._sim: deque[float] = deque(maxlen=history)
        self._wake_rx, self._wake_tx = socket.socketpair()
        self._wake_rx.setblocking(False)
        self._wake_tx.setblocking(False)

    # --- the loop's side ----------------------------------------------------------------------
    def grant(self, time_s: float) -> None:
        """Simulated time may run up to ``time_s`` (never backwards: a smaller grant is ignored)."""
        with self._lock:
            if math.isinf(self._granted_s) or time_s > self._granted_s or self._stale_counted:
                self._granted_s = time_s
            self._granted_wall_s = time.monotonic()
            self._stale_counted = False
        try:
            self._wake_tx.send(b"g")
        except (BlockingIOError, OSError):
            pass  # the mock has wake-ups queued already

    def call_when_passed(self, time_s: float, callback: Callable[[], None]) -> None:
        """``callback()`` from the mock's thread once simulated time reaches ``time_s``."""
        with self._lock:
            heapq.heappush(self._waiters, (time_s, next(self._seq), callback))

    def real_time(self) -> _RealTimeSection:
        """``with gate.real_time():`` simulated time runs no faster than the wall clock inside."""
        return _RealTimeSection(self)

    def simulated_at(self, monotonic_s: float, now_s: float) -> float:
        """The simulated time at a :func:`time.monotonic` stamp (from the recent history; ``now_s`` if newer)."""
        with self._lock:
            walls, sims = list(self._wall), list(self._sim)
        if not walls or monotonic_s >= walls[-1]:
            return now_s
        i = bisect.bisect_right(walls, monotonic_s)
        return sims[max(0, i - 1)]

    # --- the mock's side ----------------------------------------------------------------------
    @property
    def wake_socket(self) -> socket.socket:
        """Readable when a grant arrived: the mock selects on it beside its links."""
        return self._wake_rx

    def limit_s(self, now_wall_s: float) -> float:
        """How far the mock may step now: the grant, or infinity before the first or once it is stale."""
        with self._lock:
            if math.isinf(self._granted_s):
                return math.inf
            if now_wall_s - self._granted_wall_s > self.stall_s:
                if not self._stale_counted:
                    self._stale_counted = True
                    self.stalls += 1
                return math.inf
            return self._granted_s

    def max_pace(self) -> float:
        """Simulated seconds per wall second allowed now: 1 inside a real-time section, else unbounded."""
        return 1.0 if self._real_time_sections > 0 else math.inf

    def drain_wakeups(self) -> None:
        try:
            while self._wake_rx.recv(64):
                pass
        except (BlockingIOError, OSError):
            pass

    def passed(self, sim_s: float, wall_s: float) -> None:
        """Simulated time is now ``sim_s``: note it and wake every waiter whose time came."""
        due: list[Callable[[], None]] = []
        with self._lock:
            self._wall.append(wall_s)
            self._sim.append(sim_s)
            while self._waiters and self._waiters[0][0] <= sim_s + 1e-9:
                due.append(heapq.heappop(self._waiters)[2])
        for callback in due:
            callback()

    def close(self) -> None:
        for sock in (self._wake_rx, self._wake_tx):
            sock.close()


class _RealTimeSection:
    def __init__(self, gate: LockstepGate) -> None:
        self._gate = gate

    def __enter__(self) -> None:
        with self._gate._lock:
            self._gate._real_time_sections += 1

    def __exit__(self, *exc: object) -> None:
        with self._gate._lock:
            self._gate._real_time_sections -= 1

    async def __aenter__(self) -> None:
        self.__enter__()

    async def __aexit__(self, *exc: object) -> None:
        self.__exit__()
