"""Link loss is an event; during offboard the session stops commanding and PX4's failsafe takes over."""

from __future__ import annotations

import asyncio
import time

import pytest

from flightstack import FlightMode, LinkEventKind, OffboardSessionEnded, Vehicle
from flightstack.px4_modes import Px4Mode

pytestmark = pytest.mark.timeout(120)


async def _next_event(vehicle, timeout_s: float):
    events = vehicle.link_events()
    try:
        return await asyncio.wait_for(events.__anext__(), timeout_s)
    finally:
        await events.aclose()


async def test_link_loss_is_reported_within_its_timeout_and_recovery_too(sitl):
    ap, instance = sitl(speedup=5.0)
    vehicle = await Vehicle.connect(f"udpin://0.0.0.0:{14540 + instance}", timeout_s=10.0, link_loss_timeout_s=1.0)
    try:
        events = vehicle.link_events()
        waiting = asyncio.ensure_future(events.__anext__())
        await asyncio.sleep(0.5)
        assert not waiting.done()  # a healthy link reports nothing
        cut_s = time.monotonic()
        ap.faults.link_cut = True
        lost = await asyncio.wait_for(waiting, 5.0)
        reported_after_s = time.monotonic() - cut_s
        assert lost.kind is LinkEventKind.LOST and lost.silent_s >= 1.0
        assert 0.7 < reported_after_s < 3.0  # the last HEARTBEAT came up to 0.2 s (speedup 5) before the cut
        assert not vehicle.state().connected
        ap.faults.link_cut = False
        restored = await asyncio.wait_for(events.__anext__(), 5.0)
        assert restored.kind is LinkEventKind.RESTORED and vehicle.state().connected
        await events.aclose()
    finally:
        await vehicle.close()


async def test_link_loss_in_offboard_stops_commanding_and_px4_failsafe_takes_over(sitl):
    ap, instance = sitl(speedup=5.0)
    vehicle = await Vehicle.connect(f"udpin://0.0.0.0:{14540 + instance}", timeout_s=10.0, link_loss_timeout_s=1.0)
    try:
        await vehicle.arm()
        await vehicle.takeoff(3.0)
        with pytest.raises(OffboardSessionEnded, match="link lost"):
            async with vehicle.offboard() as session:
                await session.set(position_ned_m=(3.0, 0.0, -3.3))
                await asyncio.sleep(0.5)
                ap.faults.link_cut = True
                reason = await session.wait_ended(4.0)
                assert reason is not None and "link lost" in reason
                await session.set(position_ned_m=(0.0, 0.0, -3.3))
        # With no setpoints arriving, PX4 (here: the mock) runs its offboard-loss failsafe: RTL by default.
        assert ap.snapshot().failsafe or ap.snapshot().mode == Px4Mode.RTL
        ap.faults.link_cut = False
        back = await vehicle.wait_for(lambda s: s.connected and s.flight_mode == FlightMode.RETURN_TO_LAUNCH, 10.0)
        assert back is not None, vehicle.state().flight_mode
        assert ap.snapshot().mode == Px4Mode.RTL  # nothing of ours dragged it back into OFFBOARD
    finally:
        await vehicle.close()
