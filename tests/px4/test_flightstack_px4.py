"""flightstack on real PX4 SITL with a ground station connected: what users do, against the real autopilot."""

from __future__ import annotations

import asyncio
import math
import time

import pytest

from flightstack import (
    FlightMode,
    Geofence,
    LinkEventKind,
    MissionItem,
    OffboardSessionEnded,
    ParameterError,
    SetpointRejected,
    Vehicle,
)
from flightstack.px4_modes import Px4Mode
from sitl.udp_relay import UdpRelay

pytestmark = pytest.mark.timeout(240)


async def test_connect_health_origin_and_parameters_on_real_px4(px4):
    sim, gcs = px4
    vehicle = await Vehicle.connect(sim.ports.api_url, timeout_s=15.0)
    try:
        state = vehicle.state()
        assert not state.health.missing(require_armable=True)
        assert state.home.valid and abs(state.home.latitude_deg - 47.397742) < 1e-4
        origin = await vehicle.gps_global_origin()  # PX4 sends it only on request to a late client
        assert abs(origin.latitude_deg - 47.397742) < 1e-3 and abs(origin.altitude_m - 489.4) < 5.0
        assert await vehicle.params.get_float("MPC_XY_CRUISE") == pytest.approx(5.0)
        assert await vehicle.params.get_int("COM_OBL_RC_ACT") == 0
        assert await vehicle.params.set_float("MPC_XY_CRUISE", 4.0) == pytest.approx(4.0)
        assert await vehicle.params.get_float("MPC_XY_CRUISE") == pytest.approx(4.0)
        assert await vehicle.params.set_int("COM_OBL_RC_ACT", 5) == 5
        with pytest.raises(ParameterError):
            await vehicle.params.get_float("NOT_A_PARAM")
        assert gcs.custom_mode() is not None  # the ground station sees the same vehicle
        # the take-off ground is taken from the positions PX4 sends while it reports ON_GROUND (EXTENDED_SYS_STATE,
        # 5 Hz), which may come just after the health checks pass
        grounded = await vehicle.wait_for(lambda s: s.ground_source == "take-off ground", 3.0)
        assert grounded is not None and abs(grounded.ground_down_m - grounded.home.position_ned_m[2]) < 1.0
    finally:
        await vehicle.close()


async def test_offboard_path_fence_refusals_and_a_gcs_takeover_on_real_px4(px4):
    """The docs' example on real PX4: the fence's floor is measured from the take-off ground, not from the
    HOME_POSITION altitude PX4 keeps correcting; a GCS switch to Hold ends the session, nobody takes it back."""
    sim, gcs = px4
    vehicle = await Vehicle.connect(sim.ports.api_url, timeout_s=15.0)
    try:
        await vehicle.arm()
        await vehicle.takeoff(3.0)
        ground = vehicle.state().ground_down_m
        fence = Geofence(max_horizontal_distance_m=50, min_height_m=1.5, max_height_m=15)
        with pytest.raises(OffboardSessionEnded, match="HOLD"):
            async with vehicle.offboard(fence=fence, exit_action="hold") as session:
                for point in [(5.0, 0.0, ground - 3.3), (5.0, 5.0, ground - 3.3)]:
                    await session.set(position_ned_m=point, yaw_rad=0.0)
                    assert await session.wait_until_reached(point, tolerance_m=0.6, timeout_s=30)
                stats = session.stats()
                assert 45.0 < stats.rate_hz < 55.0
                for bad in [(80.0, 0.0, ground - 3.3), (0.0, 0.0, ground - 0.5), (0.0, 0.0, ground - 20.0),
                            (math.nan, 0.0, -3.0)]:
                    with pytest.raises(SetpointRejected):
                        await session.set(position_ned_m=bad)
                assert session.setpoint.position_ned_m == (5.0, 5.0, ground - 3.3)  # the last good one flies on
                acks = await asyncio.to_thread(gcs.set_mode, 4, 3)  # QGC: Hold (AUTO.LOITER)
                assert acks and acks[-1] == 0, acks
                reason = await session.wait_ended(3.0)
                assert reason is not None and "HOLD" in reason
                await session.set(position_ned_m=(0.0, 0.0, ground - 3.3))
        await asyncio.sleep(2.0)
        assert vehicle.state().flight_mode == FlightMode.HOLD  # nobody took the vehicle back
        assert gcs.custom_mode() == Px4Mode.LOITER.custom_mode
        landed = await vehicle.land(wait=True, timeout_s=60.0)
        assert not landed.armed
    finally:
        await vehicle.close()


async def test_link_loss_in_offboard_stops_commanding_and_px4_failsafe_takes_over(px4):
    sim, gcs = px4
    relay = UdpRelay(sim.ports.api_remote_port, 16540 + sim.instance, sim.ports.api_local_port).start()
    vehicle = await Vehicle.connect(relay.client_url, timeout_s=15.0, link_loss_timeout_s=1.5)
    try:
        await vehicle.arm()
        await vehicle.takeoff(3.0)
        events = vehicle.link_events()
        lost_event = asyncio.ensure_future(events.__anext__())
        with pytest.raises(OffboardSessionEnded, match="link lost"):
            async with vehicle.offboard() as session:
                await session.set(position_ned_m=(3.0, 0.0, vehicle.state().ground_down_m - 3.5))
                await asyncio.sleep(3.0)
                assert not lost_event.done()  # a healthy link (and PX4 at 0.7x real time) is not "lost"
                cut_s = time.monotonic()
                relay.cut = True
                reason = await session.wait_ended(6.0)
                assert reason is not None and "link lost" in reason
                assert (await asyncio.wait_for(lost_event, 1.0)).kind is LinkEventKind.LOST
                assert time.monotonic() - cut_s < 3.5
                await session.set(position_ned_m=(0.0, 0.0, -3.0))
        # No setpoints: PX4's offboard-loss failsafe (COM_OBL_RC_ACT 0, no RC) returns home; the GCS sees it.
        deadline = time.monotonic() + 15.0
        while gcs.custom_mode() != Px4Mode.RTL.custom_mode and time.monotonic() < deadline:
            await asyncio.sleep(0.2)
        assert gcs.custom_mode() == Px4Mode.RTL.custom_mode
        assert any("failsafe" in t.lower() for t in gcs.status_texts()), gcs.status_texts()
        relay.cut = False
        back = await vehicle.wait_for(lambda s: s.connected and s.flight_mode == FlightMode.RETURN_TO_LAUNCH, 10.0)
        assert back is not None, vehicle.state().flight_mode
        await events.aclose()
        await vehicle.land(wait=True, timeout_s=60.0)
    finally:
        await vehicle.close()
        relay.close()


async def test_mission_upload_download_fly_and_items_reached_on_real_px4(px4):
    sim, gcs = px4
    vehicle = await Vehicle.connect(sim.ports.api_url, timeout_s=15.0)
    try:
        home = vehicle.state().home
        lat, lon = home.latitude_deg, home.longitude_deg
        d_lat = 12.0 / 111_111.0
        d_lon = 12.0 / (111_111.0 * math.cos(math.radians(lat)))
        items = [MissionItem.takeoff(0, lat, lon, 4.0), MissionItem.waypoint(1, lat + d_lat, lon, 4.0),
                 MissionItem.waypoint(2, lat + d_lat, lon + d_lon, 4.0), MissionItem.land(3, lat + d_lat, lon + d_lon)]
        await vehicle.missions.upload(items)
        downloaded = await vehicle.missions.download()
        key = lambda i: (i.seq, i.frame, i.command, i.x, i.y, round(i.z, 3))  # noqa: E731
        assert [key(i) for i in downloaded] == [key(i) for i in items]
        started_s = time.monotonic()
        await vehicle.arm()
        await vehicle.missions.start()
        seen = []

        async def follow() -> None:
            async for progress in vehicle.missions.progress():
                seen.append(progress)

        await asyncio.wait_for(follow(), 120.0)
        assert seen[-1].finished and [p.current for p in seen] == sorted(p.current for p in seen)
        assert [p.current for p in seen][:4] == [0, 1, 2, 3]
        done = await vehicle.wait_for(lambda s: not s.armed, 60.0)
        assert done is not None  # landed at the last item and auto-disarmed
        east, north = done.position_ned_m[1], done.position_ned_m[0]
        assert math.hypot(north - 12.0, east - 12.0) < 3.0
        reached = sorted({int(h.fields["seq"]) for h in gcs.messages("MISSION_ITEM_REACHED", started_s)})
        assert reached and set(reached) <= {0, 1, 2, 3} and 2 in reached, reached
        await vehicle.missions.clear()
        assert await vehicle.missions.download() == []
    finally:
        await vehicle.close()
