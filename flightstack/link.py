"""The MAVLink connection and its health: URL checks, discovery, link-loss events.

Why separate: "is the autopilot still there?" is a policy question for the
caller (keep flying on PX4's failsafe, land, alert the user), so the link
only *reports* losses and recoveries as an async event stream; the offboard
session's default reaction is to stop commanding and let PX4 take over.
"""

from __future__ import annotations

import asyncio
import math
import re
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass
from enum import Enum

from flightstack.errors import ConnectionFailed
from flightstack.telemetry import TelemetryCache

# MAVSDK URL forms: udpin://host:port, udpout://host:port, tcpin/tcpout://host:port, serial://dev[:baud]
_URL = re.compile(r"^(udpin|udpout|tcpin|tcpout|udp|tcp)://[^:/\s]*:(\d{1,5})$|^serial://(/[^:\s]+)(:(\d+))?$")


def check_connection_url(url: str) -> str:
    """Return ``url`` if MAVSDK can use it, else raise :class:`ConnectionFailed` with an example."""
    match = _URL.match(url.strip()) if isinstance(url, str) else None
    if match is None:
        raise ConnectionFailed(
            f"unusable connection URL {url!r}: use udpin://0.0.0.0:14540 (PX4 SITL), "
            "udpout://HOST:PORT, tcpout://HOST:PORT or serial:///dev/ttyUSB0:57600"
        )
    url = url.strip()
    port = match.group(2)
    if port is not None and not 0 < int(port) < 65536:
        raise ConnectionFailed(f"port out of range in {url!r}")
    return url


class LinkEventKind(Enum):
    LOST = "lost"
    RESTORED = "restored"


@dataclass(frozen=True)
class LinkEvent:
    """A change of link state; ``silent_s`` is how long nothing had arrived from the autopilot."""

    kind: LinkEventKind
    monotonic_s: float
    silent_s: float


STALL_S = 0.25  # a check this much later than its period: the event loop itself was blocked
STALL_GRACE_S = 0.25  # time for the HEARTBEATs queued meanwhile to be processed
MAX_DEFER_S = 2.0  # a stall delays a verdict of loss by at most this much (PX4 HEARTBEATs come at 1 Hz)


class LinkMonitor:
    """Declares the link lost after ``timeout_s`` in which nothing was heard, restored when telemetry returns.

    MAVSDK's own "disconnected" comes after a fixed 3 s; our timeout is the
    caller's (PX4 users often want 1-2 s).  Subscribers get every event from
    the moment they subscribe.
    """

    def __init__(self, cache: TelemetryCache, timeout_s: float, check_period_s: float = 0.05) -> None:
        if not (math.isfinite(timeout_s) and timeout_s > 0):
            raise ValueError(f"link loss timeout must be a positive number of seconds, got {timeout_s}")
        self.cache = cache
        self.timeout_s = float(timeout_s)
        self.check_period_s = check_period_s
        self.lost = False
        self._queues: list[asyncio.Queue[LinkEvent]] = []
        self._task: asyncio.Task | None = None
        self._lost_waiters: list[asyncio.Future] = []

    def start(self) -> None:
        self._task = asyncio.create_task(self._run(), name="flightstack-link-monitor")

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)
            self._task = None

    async def events(self) -> AsyncIterator[LinkEvent]:
        """Link lost/restored events, as they happen."""
        queue: asyncio.Queue[LinkEvent] = asyncio.Queue()
        self._queues.append(queue)
        try:
            while True:
                yield await queue.get()
        finally:
            self._queues.remove(queue)

    def on_change(self) -> asyncio.Queue[LinkEvent]:
        """A queue that receives every future event (for internal listeners such as the offboard session)."""
        queue: asyncio.Queue[LinkEvent] = asyncio.Queue()
        self._queues.append(queue)
        return queue

    def forget(self, queue: asyncio.Queue[LinkEvent]) -> None:
        if queue in self._queues:
            self._queues.remove(queue)

    async def _run(self) -> None:
        last_check = time.monotonic()
        grace_until = -math.inf
        while True:
            await asyncio.sleep(self.check_period_s)
            now = time.monotonic()
            if now - last_check > self.check_period_s + STALL_S:
                # Our own event loop was blocked (a planner, a slow callback): the HEARTBEATs that
                # arrived meanwhile wait in its queue, unprocessed, so their age says nothing about
                # the link.  Judge again once they are in (a blocked 2 s once read as a lost link).
                grace_until = now + STALL_GRACE_S
            last_check = now
            silent = self.cache.state().silence_s(now)
            if not math.isfinite(silent):
                continue  # never heard one yet: connect() handles that case
            deferred = now < grace_until and silent <= self.timeout_s + MAX_DEFER_S
            if not self.lost and silent > self.timeout_s and not deferred:
                self.lost = True
                self.cache.mark_connected(False)
                self._emit(LinkEvent(LinkEventKind.LOST, now, silent))
            elif self.lost and silent < self.timeout_s:
                self.lost = False
                self.cache.mark_connected(True)
                self._emit(LinkEvent(LinkEventKind.RESTORED, now, silent))

    def _emit(self, event: LinkEvent) -> None:
        for queue in list(self._queues):
            queue.put_nowait(event)


async def discover_autopilot(mavsdk, url: str, timeout_s: float):
    """Add the connection and wait for the first autopilot; typed errors instead of None."""
    url = check_connection_url(url)
    try:
        await mavsdk.add_any_connection(url)
    except Exception as exc:  # MavsdkConnectionError: bind failed, no such serial device...
        raise ConnectionFailed(f"MAVSDK could not open {url}: {exc}") from exc
    system = await mavsdk.first_autopilot(timeout_s=timeout_s)
    if system is None:
        raise ConnectionFailed(
            f"no autopilot heard on {url} within {timeout_s:g} s: is PX4 running and sending to this port? "
            "(PX4 SITL instance i sends its API link to UDP 14540+i)"
        )
    return system
