"""Offboard sessions against the mock autopilot, with every datagram MAVSDK sends inspected."""

from __future__ import annotations

import asyncio
import math
import time

import pytest

from flightstack import (
    CommandRejected,
    FlightMode,
    Geofence,
    OffboardSessionEnded,
    SetpointRejected,
    Vehicle,
)
from flightstack.px4_modes import Px4Mode

pytestmark = pytest.mark.timeout(150)

FENCE = Geofence(max_horizontal_distance_m=25.0, min_height_m=1.0, max_height_m=10.0)
_IGNORE_POSITION = 1 | 2 | 4


async def _airborne(sitl, sniffer_factory=None, speedup: float = 5.0, altitude_m: float = 3.0,
                    ground_station: bool = False):
    ap, instance = sitl(speedup=speedup)
    sniffer = sniffer_factory(instance) if sniffer_factory else None
    url = sniffer.url if sniffer else f"udpin://0.0.0.0:{14540 + instance}"
    vehicle = await Vehicle.connect(url, timeout_s=10.0, ground_station=ground_station)
    await vehicle.arm()
    await vehicle.takeoff(altitude_m)
    await vehicle.wait_for(lambda s: s.flight_mode == FlightMode.HOLD, 20.0)
    return ap, instance, vehicle, sniffer


def _used_position(sp) -> tuple[float, float, float] | None:
    return None if sp.type_mask & _IGNORE_POSITION == _IGNORE_POSITION else sp.values[:3]


async def test_session_flies_a_path_streams_at_rate_and_exits_to_hold(sitl, sniffer_factory):
    ap, _, vehicle, sniffer = await _airborne(sitl, sniffer_factory)
    try:
        path = [(8.0, 0.0, -3.3), (8.0, 8.0, -3.3), (0.0, 8.0, -4.3), (0.0, 0.0, -3.3)]
        async with vehicle.offboard(fence=FENCE) as session:
            assert ap.snapshot().mode == Px4Mode.OFFBOARD
            for point in path:
                await session.set(position_ned_m=point, yaw_rad=math.radians(90.0))
                assert await session.wait_until_reached(point, tolerance_m=0.6, timeout_s=30.0)
                truth = ap.snapshot().position_ned_m
                assert math.dist(truth, point) < 1.2
            stats = session.stats()
        closed_s = time.monotonic()
        assert not session.active and "HOLD" in session.end_reason
        assert ap.snapshot().mode == Px4Mode.LOITER and not ap.snapshot().failsafe
        assert 25.0 < stats.rate_hz < 60.0  # 50 Hz nominal; the bench measures jitter, this checks behaviour
        assert abs(ap.snapshot().yaw_rad - math.radians(90.0)) < 0.2
        with pytest.raises(OffboardSessionEnded):
            await session.set(position_ned_m=(1.0, 1.0, -3.3))
        await asyncio.sleep(1.0)
        assert sniffer.setpoints_between(closed_s + 0.3) == []  # nothing commands Hold
        streamed = sniffer.setpoints_between(0.0)
        assert len(streamed) > 100
        assert all(sp.msg_type == "SET_POSITION_TARGET_LOCAL_NED" for sp in streamed)
        await vehicle.land(wait=True)
    finally:
        await vehicle.close()


async def test_refused_setpoints_never_reach_the_wire(sitl, sniffer_factory):
    ap, _, vehicle, sniffer = await _airborne(sitl, sniffer_factory)
    try:
        async with vehicle.offboard(fence=FENCE) as session:
            await session.set(position_ned_m=(2.0, 0.0, -3.3))
            bad = [
                {"position_ned_m": (math.nan, 0.0, -3.3)},
                {"position_ned_m": (2.0, math.inf, -3.3)},
                {"position_ned_m": (2.0, 0.0, -3.3), "yaw_rad": math.nan},
                {"position_ned_m": (40.0, 0.0, -3.3)},       # outside the 25 m fence
                {"position_ned_m": (2.0, 0.0, -15.0)},       # above the 10 m ceiling
                {"position_ned_m": (2.0, 0.0, 0.0)},         # below the 1 m floor
                {"velocity_ned_m_s": (9.0, 0.0, 0.0)},       # too fast
                {"velocity_ned_m_s": (0.0, 0.0, math.nan)},
                {"acceleration_ned_m_s2": (0.0, 50.0, 0.0)},
            ]
            for kwargs in bad:
                with pytest.raises(SetpointRejected):
                    await session.set(**kwargs)
            assert len(session.refused) == len(bad)
            assert session.setpoint.position_ned_m == (2.0, 0.0, -3.3)  # the last good one keeps flying
            await asyncio.sleep(1.0)
            assert session.active and ap.snapshot().mode == Px4Mode.OFFBOARD
        streamed = sniffer.setpoints_between(0.0)
        assert len(streamed) > 50
        for sp in streamed:
            used = [v for v, bit in zip(sp.values[:9], (1, 2, 4, 8, 16, 32, 64, 128, 256)) if not sp.type_mask & bit]
            assert all(math.isfinite(v) for v in used), sp
            pos = _used_position(sp)
            if pos is not None:
                assert math.hypot(pos[0], pos[1]) <= 25.0 and -10.3 <= pos[2] <= -1.3, sp
        assert ap.snapshot().offboard_setpoints_ignored == 0
        await vehicle.land(wait=True)
    finally:
        await vehicle.close()


async def test_a_planner_that_blocks_for_two_seconds_does_not_trip_the_offboard_failsafe(sitl):
    # speedup 3: 2 s of wall clock are 6 s of PX4 time, six times COM_OF_LOSS_T. As a ground station, so that
    # a "Failsafe activated" text would reach us (PX4 sends STATUSTEXT only to a link that hears a GCS heartbeat).
    ap, _, vehicle, _ = await _airborne(sitl, speedup=3.0, ground_station=True)
    try:
        async with vehicle.offboard(fence=FENCE) as session:
            await session.set(position_ned_m=(3.0, 0.0, -3.3))
            await asyncio.to_thread(time.sleep, 2.0)  # a slow planner awaiting its solver
            assert session.active and ap.snapshot().mode == Px4Mode.OFFBOARD and not ap.snapshot().failsafe
            await session.set(position_ned_m=(3.0, 3.0, -3.3))
            time.sleep(2.0)  # noqa: ASYNC251 - on purpose: a planner that blocks the event loop itself: MAVSDK's own 20 Hz re-send covers it
            await asyncio.sleep(0.2)
            assert session.active and ap.snapshot().mode == Px4Mode.OFFBOARD and not ap.snapshot().failsafe
            assert await session.wait_until_reached((3.0, 3.0, -3.3), 0.6, 20.0)
        assert ap.snapshot().mode == Px4Mode.LOITER
        assert not any("Failsafe" in t for t in vehicle.status_texts())
    finally:
        await vehicle.close()


async def test_a_gcs_mode_change_makes_the_session_stop_commanding(sitl, sniffer_factory, gcs_factory):
    ap, instance, vehicle, sniffer = await _airborne(sitl, sniffer_factory)
    gcs = gcs_factory(instance)
    try:
        with pytest.raises(OffboardSessionEnded, match="HOLD"):
            async with vehicle.offboard(fence=FENCE) as session:
                await session.set(position_ned_m=(0.0, 15.0, -3.3))
                await asyncio.sleep(0.5)
                acks = await asyncio.to_thread(gcs.set_mode, 4, 3)  # QGC: AUTO.LOITER
                assert acks and acks[-1] == 0
                reason = await session.wait_ended(5.0)
                assert reason is not None and "HOLD" in reason
                ended_s = time.monotonic()
                await session.set(position_ned_m=(0.0, 0.0, -3.3))  # raises: the GCS has the vehicle now
        await asyncio.sleep(1.5)
        assert sniffer.setpoints_between(ended_s + 0.5) == []
        snap = ap.snapshot()
        assert snap.mode == Px4Mode.LOITER and snap.armed
        assert math.hypot(*snap.position_ned_m[:2]) > 8.0  # the later "go home" never flew
        await vehicle.land(wait=True)
    finally:
        await vehicle.close()


async def test_an_exception_in_the_block_lands_when_asked_and_propagates(sitl):
    ap, _, vehicle, _ = await _airborne(sitl)
    try:
        with pytest.raises(RuntimeError, match="planner crashed"):
            async with vehicle.offboard(fence=FENCE, exit_action="land") as session:
                await session.set(position_ned_m=(2.0, 2.0, -3.3))
                await asyncio.sleep(0.5)
                raise RuntimeError("planner crashed")
        assert ap.snapshot().mode == Px4Mode.LAND and not session.active
        done = await vehicle.wait_for(lambda s: not s.armed, 60.0)
        assert done is not None and ap.snapshot().landed_state == 1
    finally:
        await vehicle.close()


async def test_a_streamed_velocity_cannot_carry_the_vehicle_out_of_the_fence(sitl):
    ap, _, vehicle, _ = await _airborne(sitl)
    fence = Geofence(max_horizontal_distance_m=8.0, min_height_m=1.0, max_height_m=10.0)
    try:
        async with vehicle.offboard(fence=fence) as session:
            await session.set(velocity_ned_m_s=(2.0, 0.0, 0.0))
            await asyncio.sleep(6.0)  # at 2 m/s it would be 12 m (x5 speedup: far more) out
            assert session.fence_guard_trips >= 1
            assert session.setpoint.velocity_ned_m_s is None  # the guard switched to a position hold
        assert math.hypot(*ap.snapshot().position_ned_m[:2]) < 9.0
    finally:
        await vehicle.close()


async def test_offboard_is_refused_while_disarmed_and_nothing_is_streamed(sitl, sniffer_factory):
    ap, instance = sitl(speedup=5.0)
    sniffer = sniffer_factory(instance)
    vehicle = await Vehicle.connect(sniffer.url, timeout_s=10.0)
    try:
        with pytest.raises(CommandRejected, match="armed"):
            async with vehicle.offboard():
                pass
        await asyncio.sleep(0.3)
        assert sniffer.setpoints_between(0.0) == []
        assert ap.snapshot().mode != Px4Mode.OFFBOARD
    finally:
        await vehicle.close()


async def test_closing_the_vehicle_inside_a_session_leaves_it_holding(sitl, sniffer_factory):
    ap, _, vehicle, sniffer = await _airborne(sitl, sniffer_factory)
    closed = False
    try:
        async with vehicle.offboard(fence=FENCE) as session:
            await session.set(position_ned_m=(2.0, 0.0, -3.3))
            await asyncio.sleep(0.5)
            await vehicle.close()
            closed = True
            closed_s = time.monotonic()
            assert not session.active
        assert ap.snapshot().mode == Px4Mode.LOITER and not ap.snapshot().failsafe
        await asyncio.sleep(0.8)
        assert sniffer.setpoints_between(closed_s + 0.2) == []
    finally:
        if not closed:
            await vehicle.close()


async def test_every_supported_setpoint_kind_reaches_the_wire_as_px4_expects(sitl, sniffer_factory):
    ap, _, vehicle, sniffer = await _airborne(sitl, sniffer_factory)
    kinds = [
        ({"position_ned_m": (1.0, 0.0, -3.3), "yaw_rad": 0.5}, (True, False, False)),
        ({"velocity_ned_m_s": (0.3, 0.0, 0.0)}, (False, True, False)),
        ({"acceleration_ned_m_s2": (0.0, 0.2, 0.0)}, (False, False, True)),
        ({"position_ned_m": (1.0, 1.0, -3.3), "velocity_ned_m_s": (0.0, 0.2, 0.0)}, (True, True, False)),
        ({"position_ned_m": (1.0, 1.0, -3.3), "velocity_ned_m_s": (0.0, 0.0, 0.0),
          "acceleration_ned_m_s2": (0.0, 0.0, 0.0)}, (True, True, True)),
    ]
    try:
        async with vehicle.offboard(fence=FENCE) as session:
            for kwargs, (has_pos, has_vel, has_acc) in kinds:
                await session.set(**kwargs)
                t0 = time.monotonic()
                await asyncio.sleep(0.4)
                wire = sniffer.setpoints_between(t0 + 0.1, t0 + 0.4)
                assert len(wire) >= 5, kwargs
                for sp in wire:
                    assert (sp.type_mask & 7 == 0) == has_pos and (sp.type_mask & 56 == 0) == has_vel, (kwargs, sp)
                    assert (sp.type_mask & 448 == 0) == has_acc, (kwargs, sp)
                    assert sp.type_mask & 512 == 0  # never the FORCE bit PX4 rejects
                    if has_pos:
                        assert sp.values[:3] == pytest.approx(kwargs["position_ned_m"], abs=1e-4)
                assert ap.snapshot().mode == Px4Mode.OFFBOARD
        assert ap.snapshot().offboard_setpoints_ignored == 0
    finally:
        await vehicle.close()
