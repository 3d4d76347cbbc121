"""The link monitor judges the link, not our own event loop (no SITL: heartbeats from a thread)."""

from __future__ import annotations

import asyncio
import threading
import time

from flightstack.link import LinkEventKind, LinkMonitor
from flightstack.telemetry import TelemetryCache


async def test_a_blocked_event_loop_is_not_a_lost_link_and_a_silent_one_still_is():
    """MAVSDK hands each HEARTBEAT to the event loop; a client that blocks the loop longer than the
    timeout (a planner awaiting its solver) leaves them queued, unprocessed.  Read as a lost link,
    that once ended an offboard session in CI (the SITL test of a planner blocking for 2 s)."""
    loop = asyncio.get_running_loop()
    cache = TelemetryCache()
    cache._on_armed(False)  # a HEARTBEAT (MAVSDK reports armed once per HEARTBEAT)
    monitor = LinkMonitor(cache, timeout_s=1.0)
    monitor.start()
    events = monitor.on_change()
    beating = threading.Event()
    beating.set()

    async def deliver() -> None:  # a subscription's hop: the callback wakes a task, the task updates
        await asyncio.sleep(0)
        cache._on_armed(False)

    def autopilot() -> None:
        while beating.is_set():
            loop.call_soon_threadsafe(lambda: loop.create_task(deliver()))
            time.sleep(0.1)

    sender = threading.Thread(target=autopilot, daemon=True)
    sender.start()
    try:
        await asyncio.sleep(0.3)
        for _ in range(3):
            time.sleep(1.4)  # noqa: ASYNC251 - on purpose: the loop blocked past the timeout while HEARTBEATs kept arriving
            await asyncio.sleep(0.3)
        assert events.empty() and not monitor.lost
        beating.clear()
        sender.join()
        event = await asyncio.wait_for(events.get(), 3.0)  # the autopilot gone: still reported
        assert event.kind is LinkEventKind.LOST and 1.0 < event.silent_s < 1.5 and monitor.lost
    finally:
        beating.clear()
        await monitor.stop()
