"""Unmodified MAVSDK 4.x (``mavsdk.asyncio``) flies the mock autopilot over real UDP."""

from __future__ import annotations

import asyncio
import math
import time

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.mission_raw import MissionItem as RawItem
from mavsdk.plugins.offboard import OffboardError, PositionNedYaw
from mavsdk.plugins.telemetry import FlightMode, LandedState

from flightstack.px4_modes import Px4Mode

pytestmark = pytest.mark.timeout(240)


async def _connect(port: int = 14540):
    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await mavsdk.add_any_connection(f"udpin://0.0.0.0:{port}")
    system = await mavsdk.first_autopilot(timeout_s=10.0)
    assert system is not None, "MAVSDK found no autopilot"
    return mavsdk, system


async def _wait(agen, predicate, timeout_s: float):
    async def inner():
        async for value in agen:
            if predicate(value):
                return value
    return await asyncio.wait_for(inner(), timeout_s)


async def _poll(getter, expected, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if await getter() == expected:
            return True
        await asyncio.sleep(0.05)
    return False


async def _ready_to_fly(system) -> TelemetryAsync:
    tel = TelemetryAsync(system)
    await _wait(tel.subscribe_health(), lambda h: h.is_global_position_ok and h.is_home_position_ok and h.is_armable, 30)
    return tel


async def _fly_square(system, altitude_m: float = 2.5) -> dict:
    tel = await _ready_to_fly(system)
    action, offboard = ActionAsync(system), OffboardAsync(system)
    await action.arm()
    await action.takeoff()
    await _wait(tel.subscribe_position(), lambda p: p.relative_altitude_m > 0.9 * altitude_m, 60)
    down = -(await tel.position_velocity_ned()).position.down_m
    await offboard.set_position_ned(PositionNedYaw(0.0, 0.0, -down, 0.0))
    await offboard.start()
    await _wait(tel.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD, 10)
    corners = []
    for north, east in [(10.0, 0.0), (10.0, 10.0), (0.0, 10.0), (0.0, 0.0)]:
        await offboard.set_position_ned(PositionNedYaw(north, east, -down, 0.0))
        pv = await _wait(
            tel.subscribe_position_velocity_ned(),
            lambda pv, north=north, east=east: math.hypot(pv.position.north_m - north, pv.position.east_m - east) < 0.5,
            60,
        )
        corners.append((pv.position.north_m, pv.position.east_m))
    await offboard.stop()
    mode_after_stop = await _wait(tel.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 10)
    await action.land()
    await _wait(tel.subscribe_armed(), lambda armed: not armed, 120)
    return {"corners": corners, "mode_after_stop": mode_after_stop}


async def test_mavsdk_native_flies_takeoff_offboard_square_hold_land_disarm(autopilot_factory):
    ap = autopilot_factory(speedup=5.0)
    mavsdk, system = await _connect()
    try:
        assert await system.has_autopilot()
        result = await _fly_square(system)
    finally:
        mavsdk.destroy()
    assert len(result["corners"]) == 4
    assert result["mode_after_stop"] == FlightMode.HOLD
    snap = ap.snapshot()
    assert not snap.armed and snap.landed_state == 1
    assert math.hypot(*snap.position_ned_m[:2]) < 1.0  # landed where the square closed
    assert snap.mode == Px4Mode.LOITER  # the mode reverts to Hold after auto-disarm


async def test_offboard_start_without_setpoint_fails_in_mavsdk(autopilot_factory):
    autopilot_factory(speedup=5.0)
    mavsdk, system = await _connect()
    try:
        await _ready_to_fly(system)
        with pytest.raises(OffboardError):
            await OffboardAsync(system).start()
    finally:
        mavsdk.destroy()


def _mission_items(home_lat: float, home_lon: float) -> list[RawItem]:
    d_lat = 30.0 / 111_111.0
    d_lon = 30.0 / (111_111.0 * math.cos(math.radians(home_lat)))
    pts = [(home_lat, home_lon, 10.0), (home_lat + d_lat, home_lon, 10.0), (home_lat + d_lat, home_lon + d_lon, 10.0),
           (home_lat, home_lon + d_lon, 10.0)]
    items = [RawItem(0, 6, 22, 1, 1, 0.0, 0.0, 0.0, math.nan, int(pts[0][0] * 1e7), int(pts[0][1] * 1e7), pts[0][2], 0)]
    for seq, (lat, lon, alt) in enumerate(pts[1:], start=1):
        items.append(RawItem(seq, 6, 16, 0, 1, 0.0, 0.0, 0.0, math.nan, int(lat * 1e7), int(lon * 1e7), alt, 0))
    items.append(RawItem(4, 2, 20, 0, 1, 0.0, 0.0, 0.0, 0.0, 0, 0, 0.0, 0))
    return items


async def test_mission_raw_upload_download_fly_rtl_and_auto_disarm(autopilot_factory):
    ap = autopilot_factory(speedup=8.0)
    mavsdk, system = await _connect()
    try:
        tel = await _ready_to_fly(system)
        home = await tel.home()
        mission, action = MissionRawAsync(system), ActionAsync(system)
        items = _mission_items(home.latitude_deg, home.longitude_deg)
        await mission.upload_mission(items)
        downloaded = await mission.download_mission()
        key = lambda i: (i.seq, i.frame, i.command, i.x, i.y, round(i.z, 3))  # noqa: E731
        assert [key(i) for i in downloaded] == [key(i) for i in items]
        await action.arm()
        await mission.start_mission()
        progress_seen = []

        async def follow_progress():
            async for p in mission.subscribe_mission_progress():
                if not progress_seen or progress_seen[-1] != p.current:
                    progress_seen.append(p.current)
                if p.total and p.current >= p.total - 1 and await mission.is_mission_finished():
                    return

        await asyncio.wait_for(follow_progress(), 180)
        await _wait(tel.subscribe_flight_mode(), lambda m: m == FlightMode.RETURN_TO_LAUNCH, 30)
        await _wait(tel.subscribe_armed(), lambda armed: not armed, 240)
    finally:
        mavsdk.destroy()
    assert progress_seen == sorted(progress_seen), progress_seen
    assert progress_seen[-1] >= 3
    snap = ap.snapshot()
    assert math.hypot(*snap.position_ned_m[:2]) < 2.0  # back at home
    assert snap.mode == Px4Mode.LOITER  # after a mission RTL the mode reverts to Hold


async def test_two_instances_are_flown_by_two_mavsdk_clients(autopilot_factory):
    autopilot_factory(instance=0, speedup=5.0)
    ap1 = autopilot_factory(instance=1, speedup=5.0, home=(47.3980, 8.5460, 488.0))
    m0, s0 = await _connect(14540)
    m1, s1 = await _connect(14541)
    try:
        assert await s1.get_system_id() == 2 and await s0.get_system_id() == 1

        async def takeoff(system):
            tel = await _ready_to_fly(system)
            act = ActionAsync(system)
            await act.arm()
            await act.takeoff()
            await _wait(tel.subscribe_landed_state(), lambda s: s == LandedState.IN_AIR, 60)
            await act.land()
            await _wait(tel.subscribe_armed(), lambda armed: not armed, 90)

        await asyncio.gather(takeoff(s0), takeoff(s1))
    finally:
        m0.destroy()
        m1.destroy()
    assert ap1.status.home is not None and abs(ap1.status.home.latitude_deg - 47.398) < 1e-4


async def test_link_cut_is_seen_by_mavsdk_as_disconnect(autopilot_factory):
    ap = autopilot_factory(speedup=2.0)
    mavsdk, system = await _connect()
    try:
        assert await _poll(system.is_connected, True, 5)
        ap.faults.link_cut = True
        t0 = time.monotonic()
        assert await _poll(system.is_connected, False, 10)
        lost_after = time.monotonic() - t0
        ap.faults.link_cut = False
        assert await _poll(system.is_connected, True, 10)
    finally:
        mavsdk.destroy()
    assert 2.0 < lost_after < 6.0  # MAVSDK declares a link lost after ~3 s without HEARTBEAT


async def _takeoff(system) -> TelemetryAsync:
    tel = await _ready_to_fly(system)
    action = ActionAsync(system)
    await action.arm()
    await action.takeoff()
    await _wait(tel.subscribe_position(), lambda p: p.relative_altitude_m > 2.2, 60)
    return tel


async def test_offboard_velocity_control_under_tracks_like_px4_and_stops(autopilot_factory):
    from mavsdk.plugins.offboard import VelocityNedYaw

    autopilot_factory(speedup=5.0, estimator_noise_m=0.0)
    mavsdk, system = await _connect()
    try:
        tel = await _takeoff(system)
        offboard = OffboardAsync(system)
        await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        await offboard.start()
        await offboard.set_velocity_ned(VelocityNedYaw(2.0, 0.0, 0.0, 0.0))
        start = (await tel.position_velocity_ned()).position.north_m
        await asyncio.sleep(5.0 / 5)  # 5 s of simulated time
        moving = await tel.position_velocity_ned()
        await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        stopped = await _wait(tel.subscribe_velocity_ned(), lambda v: abs(v.north_m_s) < 0.1, 30)
        end = (await tel.position_velocity_ned()).position.north_m
        await offboard.stop()
        await ActionAsync(system).land()
        await _wait(tel.subscribe_armed(), lambda a: not a, 120)
    finally:
        mavsdk.destroy()
    assert stopped is not None
    assert 1.5 <= moving.velocity.north_m_s <= 2.0  # PX4 SIH: ~1.72-1.76 m/s after 5 s (drag vs. integrator)
    assert moving.position.north_m - start > 5.0
    assert end - moving.position.north_m > 1.0  # it coasts to a stop, as PX4 does (~3 m)


async def test_goto_location_flies_there_in_hold(autopilot_factory):
    autopilot_factory(speedup=6.0, estimator_noise_m=0.0)
    mavsdk, system = await _connect()
    try:
        tel = await _takeoff(system)
        home = await tel.home()
        target_lat = home.latitude_deg + 20.0 / 111_111.0
        await ActionAsync(system).goto_location(target_lat, home.longitude_deg, home.absolute_altitude_m + 5.0, 0.0)
        pos = await _wait(
            tel.subscribe_position(),
            lambda p: abs(p.latitude_deg - target_lat) * 111_111.0 < 0.5 and abs(p.relative_altitude_m - 5.0) < 0.5, 60,
        )
        mode = await tel.flight_mode()
        await ActionAsync(system).return_to_launch()
        await _wait(tel.subscribe_armed(), lambda a: not a, 180)
        final = await tel.position()
    finally:
        mavsdk.destroy()
    assert pos is not None
    assert mode == FlightMode.HOLD
    assert abs(final.latitude_deg - home.latitude_deg) * 111_111.0 < 1.5


async def test_mavsdk_mission_plugin_with_return_after_mission(autopilot_factory):
    from mavsdk.asyncio.plugins.mission import MissionAsync
    from mavsdk.plugins.mission import MissionItem, MissionPlan

    ap = autopilot_factory(speedup=8.0, estimator_noise_m=0.0)
    mavsdk, system = await _connect()
    try:
        tel = await _ready_to_fly(system)
        home = await tel.home()
        mission = MissionAsync(system)
        d = 25.0 / 111_111.0

        def wp(lat, lon):
            return MissionItem(lat, lon, 8.0, 5.0, True, math.nan, math.nan, MissionItem.CameraAction.NONE,
                               math.nan, math.nan, math.nan, math.nan, math.nan, MissionItem.VehicleAction.NONE)

        plan = MissionPlan([wp(home.latitude_deg + d, home.longitude_deg), wp(home.latitude_deg + d, home.longitude_deg + d)])
        await mission.set_return_to_launch_after_mission(True)
        await mission.upload_mission(plan)
        await ActionAsync(system).arm()
        await mission.start_mission()
        await _wait(mission.subscribe_mission_progress(), lambda p: p.current == p.total and p.total > 0, 120)
        await _wait(tel.subscribe_armed(), lambda a: not a, 240)
    finally:
        mavsdk.destroy()
    assert math.hypot(*ap.snapshot().position_ned_m[:2]) < 2.0


async def test_offboard_attitude_control_tilts_the_vehicle(autopilot_factory):
    from mavsdk.plugins.offboard import Attitude

    ap = autopilot_factory(speedup=4.0, estimator_noise_m=0.0)
    mavsdk, system = await _connect()
    try:
        tel = await _takeoff(system)
        offboard = OffboardAsync(system)
        await offboard.set_attitude(Attitude(0.0, 0.0, 0.0, 0.5))
        await offboard.start()
        north0 = ap.snapshot().position_ned_m[0]
        await offboard.set_attitude(Attitude(0.0, -10.0, 0.0, 0.52))  # nose down: accelerate north
        await asyncio.sleep(2.0 / 4)
        euler = await tel.attitude_euler()
        moved = ap.snapshot().position_ned_m[0] - north0
        await offboard.set_position_ned(PositionNedYaw(float(ap.snapshot().position_ned_m[0]), 0.0, -3.0, 0.0))
        await asyncio.sleep(0.5)
        await offboard.stop()
        await ActionAsync(system).land()
        await _wait(tel.subscribe_armed(), lambda a: not a, 120)
    finally:
        mavsdk.destroy()
    assert euler.pitch_deg == pytest.approx(-10.0, abs=2.0)
    assert moved > 0.5
