"""Where clients flying real PX4 found the mock different, checked the way those clients fly.

Each test is one rule of PX4's source that the mock now follows (docs/sitl.md, "Rules held to PX4").
Instances 72-74 are reserved for this file (70-71 would share local ports with the follow-target tests).
"""

from __future__ import annotations

import asyncio
import math
import threading
import time

import numpy as np
import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from pymavlink import mavutil

from flightstack.px4_modes import AutoSubMode, MainMode, Px4Mode
from sitl import setpoint_receiver

M = mavutil.mavlink
ACCEPTED, UNSUPPORTED = M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_UNSUPPORTED

# 0xFF8: position only. The FORCE bit is set, but so are the acceleration ignore bits.
POSITION_ONLY_WITH_FORCE_BIT = (M.POSITION_TARGET_TYPEMASK_VX_IGNORE | M.POSITION_TARGET_TYPEMASK_VY_IGNORE
                                | M.POSITION_TARGET_TYPEMASK_VZ_IGNORE | M.POSITION_TARGET_TYPEMASK_AX_IGNORE
                                | M.POSITION_TARGET_TYPEMASK_AY_IGNORE | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE
                                | M.POSITION_TARGET_TYPEMASK_FORCE_SET | M.POSITION_TARGET_TYPEMASK_YAW_IGNORE
                                | M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
METRES_PER_DEG_LAT = 111_111.0


def _take_off(ap, gcs, until, height_m: float = 2.0) -> None:
    gcs.wait_heartbeat()
    gcs.wait_ready()
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == [ACCEPTED]
    assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan) == [ACCEPTED]
    assert until(lambda: ap.snapshot().mode == Px4Mode.LOITER and -ap.snapshot().position_ned_m[2] > height_m, 30)


class _MaskStream:
    """SET_POSITION_TARGET_LOCAL_NED with one type mask at 20 Hz from a thread, as a tutorial client sends it."""

    def __init__(self, gcs, type_mask: int, north: float, east: float, down: float) -> None:
        self._gcs, self._mask, self._target = gcs, type_mask, (north, east, down)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            self._gcs.mav.set_position_target_local_ned_send(
                0, self._gcs.target_system, 1, M.MAV_FRAME_LOCAL_NED, self._mask, *self._target, 0, 0, 0, 0, 0, 0, 0, 0)
            self._stop.wait(0.05)

    def __enter__(self) -> _MaskStream:
        self._thread.start()
        time.sleep(0.3)
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()


def test_position_only_mask_0xff8_with_force_bit_enters_offboard_and_flies_to_the_point(autopilot_factory, gcs_factory, until):
    ap = autopilot_factory(instance=72, speedup=4.0, estimator_noise_m=0.0)
    gcs = gcs_factory(72)
    _take_off(ap, gcs, until)
    target = np.array([5.0, 3.0, -4.0])
    with _MaskStream(gcs, POSITION_ONLY_WITH_FORCE_BIT, *target):
        acks = gcs.set_mode(MainMode.OFFBOARD, 0, armed=True)
        assert acks[-1:] == [ACCEPTED], acks
        assert until(lambda: ap.snapshot().mode == Px4Mode.OFFBOARD, 5)
        assert until(lambda: np.linalg.norm(ap.snapshot().position_ned_m - target) < 0.3, 30)
        assert ap.snapshot().mode == Px4Mode.OFFBOARD
    assert ap.snapshot().offboard_setpoints_ignored == 0
    assert not [t for t in gcs.texts if "force" in t or "ignored" in t]


@pytest.mark.parametrize(
    ("type_mask", "used"),
    [
        (POSITION_ONLY_WITH_FORCE_BIT, "p"),  # FORCE is looked at only where acceleration is used
        (0b0000_0000_0000, "pva"),  # nothing ignored
        (0b1101_1100_0111, "v"),  # 3527: velocity only
        (0b1011_1111_1000, "p"),  # position and yaw
        (0b0000_0011_1111, "a"),  # acceleration only
    ],
)
def test_local_ned_components_are_used_exactly_where_the_mask_does_not_ignore_them(type_mask, used):
    mav = M.MAVLink(None)
    msg = mav.set_position_target_local_ned_encode(0, 1, 1, M.MAV_FRAME_LOCAL_NED, type_mask, 1, 2, -3, .1, .2, .3, .4, .5, .6, 0.5, 0.1)
    sp = setpoint_receiver.local_ned(msg, (0.0, 0.0, 0.0))
    pos, vel, acc = sp.arrays()
    assert [np.isfinite(pos).all(), np.isfinite(vel).all(), np.isfinite(acc).all()] == [c in used for c in "pva"]
    assert math.isnan(sp.yaw_rad) == bool(type_mask & M.POSITION_TARGET_TYPEMASK_YAW_IGNORE)


@pytest.mark.parametrize(
    ("type_mask", "frame", "text"),
    [
        (0x0FFF, M.MAV_FRAME_LOCAL_NED, "SET_POSITION_TARGET_LOCAL_NED invalid"),  # everything ignored
        (0x09FF, M.MAV_FRAME_LOCAL_NED, "SET_POSITION_TARGET_LOCAL_NED invalid"),  # yaw only: no sign of life
        (0x0007 | 0x0038 | 0x0200, M.MAV_FRAME_LOCAL_NED, "SET_POSITION_TARGET_LOCAL_NED force not supported"),
        (0x0DF8, M.MAV_FRAME_BODY_NED, "SET_POSITION_TARGET_LOCAL_NED invalid"),  # BODY_NED carries no position
        (0x0DC7, M.MAV_FRAME_LOCAL_OFFSET_NED, "SET_POSITION_TARGET_LOCAL_NED coordinate frame 7 unsupported"),
    ],
)
def test_local_ned_messages_px4_drops_are_dropped_with_its_words(type_mask, frame, text):
    mav = M.MAVLink(None)
    msg = mav.set_position_target_local_ned_encode(0, 1, 1, frame, type_mask, 1, 2, -3, .1, .2, .3, .4, .5, .6, 0.5, 0.1)
    assert setpoint_receiver.local_ned(msg, (0.0, 0.0, 0.0)) == setpoint_receiver.Dropped(text)


def test_body_ned_velocity_is_all_or_nothing_and_rotated_by_the_attitude():
    mav = M.MAVLink(None)
    one_bit = M.POSITION_TARGET_TYPEMASK_VZ_IGNORE | 0x0007 | 0x01C0 | 0x0C00
    msg = mav.set_position_target_local_ned_encode(0, 1, 1, M.MAV_FRAME_BODY_NED, one_bit, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0)
    assert setpoint_receiver.local_ned(msg, (0.0, 0.0, 0.0)) == setpoint_receiver.Dropped("SET_POSITION_TARGET_LOCAL_NED invalid")
    forward = mav.set_position_target_local_ned_encode(0, 1, 1, M.MAV_FRAME_BODY_NED, 0x0DC7, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0)
    vel = setpoint_receiver.local_ned(forward, (0.0, 0.0, math.pi / 2)).arrays()[1]
    assert vel == pytest.approx([0.0, 1.0, 0.0], abs=1e-9)  # facing east, "forward" is east


def test_global_int_position_needs_all_three_axes_and_its_frame_is_checked_only_then():
    from flightstack.local_frame import LocalFrame

    mav = M.MAVLink(None)
    frame = LocalFrame(47.397742, 8.545594, 488.0)
    z_ignored = 0x0DFC  # x, y given, z ignored: PX4 uses no position at all
    msg = mav.set_position_target_global_int_encode(0, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, z_ignored, 473978000, 85456000, 10, 0, 0, 0, 0, 0, 0, 0, 0)
    assert setpoint_receiver.global_int(msg, frame, 488.3, 488.3) is None  # silently, as PX4
    velocity_in_odd_frame = mav.set_position_target_global_int_encode(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0x0DC7, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0)
    vel = setpoint_receiver.global_int(velocity_in_odd_frame, frame, 488.3, 488.3).arrays()[1]
    assert vel == pytest.approx([1.0, 0.0, 0.0])
    position_in_odd_frame = mav.set_position_target_global_int_encode(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0x0DF8, 473978000, 85456000, 10, 0, 0, 0, 0, 0, 0, 0, 0)
    assert setpoint_receiver.global_int(position_in_odd_frame, frame, 488.3, 488.3) == setpoint_receiver.Dropped(
        "SET_POSITION_TARGET_GLOBAL_INT invalid coordinate frame 1")


@pytest.mark.parametrize(
    ("type_mask", "kind"),
    [
        (0b0000_0111, "attitude"),  # MAVSDK set_attitude: body rates ignored
        (0b1000_0000, "rates"),  # MAVSDK set_attitude_rate: attitude ignored
        (0b1000_0100, "rates"),  # yaw rate may be left out
        (0b1000_0001, None),  # attitude and roll rate ignored: PX4 drops it silently
        (0b1000_0011, None),
    ],
)
def test_attitude_target_uses_attitude_first_then_roll_and_pitch_rates(type_mask, kind):
    mav = M.MAVLink(None)
    msg = mav.set_attitude_target_encode(0, 1, 1, type_mask, [1, 0, 0, 0], 0.1, 0.2, 0.3, 0.6)
    cmd = setpoint_receiver.attitude_target(msg)
    if kind is None:
        assert cmd is None
    elif kind == "attitude":
        assert cmd.attitude_rad == pytest.approx((0, 0, 0)) and cmd.thrust == pytest.approx(0.6)
    else:
        assert cmd.attitude_rad is None and cmd.body_rates_rad_s[:2] == pytest.approx((0.1, 0.2))


async def _mavsdk(port: int):
    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await mavsdk.add_any_connection(f"udpin://0.0.0.0:{port}")
    system = await mavsdk.first_autopilot(timeout_s=10.0)
    assert system is not None, "MAVSDK found no autopilot"
    return mavsdk, system


async def _first(agen, predicate, timeout_s: float):
    async def inner():
        async for value in agen:
            if predicate(value):
                return value
    return await asyncio.wait_for(inner(), timeout_s)


@pytest.mark.timeout(180)
async def test_goto_location_one_second_into_a_takeoff_climbs_and_flies_there(autopilot_factory):
    speedup = 4.0
    ap = autopilot_factory(instance=73, speedup=speedup, estimator_noise_m=0.0)
    mavsdk, system = await _mavsdk(14540 + 73)
    try:
        tel, action = TelemetryAsync(system), ActionAsync(system)
        await _first(tel.subscribe_health(), lambda h: h.is_global_position_ok and h.is_home_position_ok and h.is_armable, 30)
        home = await tel.home()
        await action.arm()
        await action.takeoff()
        await asyncio.sleep(1.0 / speedup)  # 1 s of simulated time: the takeoff ramp has not lifted off yet
        height_at_goto = -ap.snapshot().position_ned_m[2]
        target_lat = home.latitude_deg + 12.0 / METRES_PER_DEG_LAT
        await action.goto_location(target_lat, home.longitude_deg, home.absolute_altitude_m + 20.0, 0.0)
        there = await _first(
            tel.subscribe_position(),
            lambda p: abs(p.latitude_deg - target_lat) * METRES_PER_DEG_LAT < 1.0 and abs(p.relative_altitude_m - 20.0) < 0.5,
            90,
        )
        mode = ap.snapshot().mode
    finally:
        mavsdk.destroy()
    assert height_at_goto < 0.3  # it was still on the ground when the reposition came
    assert there is not None
    assert mode == Px4Mode.LOITER


def test_reposition_is_unsupported_without_the_change_mode_flag_and_flown_with_it(autopilot_factory, gcs_factory, until):
    ap = autopilot_factory(instance=73, speedup=4.0, estimator_noise_m=0.0)
    gcs = gcs_factory(73)
    _take_off(ap, gcs, until)
    lat, lon, alt = ap.frame.to_global(np.array([10.0, 0.0, -6.0]))
    assert gcs.command(M.MAV_CMD_DO_REPOSITION, -1, 0, 0, math.nan, lat, lon, alt) == [UNSUPPORTED]
    assert gcs.command(M.MAV_CMD_DO_REPOSITION, -1, M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0, math.nan, lat, lon, alt) == [ACCEPTED]
    assert until(lambda: np.linalg.norm(ap.snapshot().position_ned_m - [10.0, 0.0, -6.0]) < 0.5, 30)
    assert ap.snapshot().mode == Px4Mode.LOITER


def _upload_mission(gcs, items: list[tuple[int, int, float, float, float, float, float]]) -> None:
    """MISSION_COUNT, then MISSION_ITEM_INT for each MISSION_REQUEST_INT, until MISSION_ACK (accepted)."""
    gcs.mav.mission_count_send(gcs.target_system, 1, len(items), M.MAV_MISSION_TYPE_MISSION)
    while True:
        msg = gcs.recv(["MISSION_REQUEST_INT", "MISSION_ACK"], 5.0)
        assert msg is not None, "no mission request or ack"
        if msg.get_type() == "MISSION_ACK":
            assert msg.type == M.MAV_MISSION_ACCEPTED
            return
        command, frame, lat, lon, alt, p1, p2 = items[msg.seq]
        gcs.mav.mission_item_int_send(gcs.target_system, 1, msg.seq, frame, command, int(msg.seq == 0), 1,
                                      p1, p2, 0, math.nan, int(lat * 1e7), int(lon * 1e7), alt, M.MAV_MISSION_TYPE_MISSION)


def _waypoint(lat: float, lon: float) -> tuple:
    return (M.MAV_CMD_NAV_WAYPOINT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, lat, lon, 8.0, 0.0, 3.0)


def _speed(m_s: float) -> tuple:
    return (M.MAV_CMD_DO_CHANGE_SPEED, M.MAV_FRAME_MISSION, 0.0, 0.0, math.nan, 1.0, m_s)


RTL = (M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_FRAME_MISSION, 0.0, 0.0, 0.0, 0.0, 0.0)


def _mavsdk_plugin_mission(lat: float, lon: float) -> list[tuple]:
    """MAVSDK's mission plugin with speeds and return-to-launch: WP, SPEED, WP, SPEED, WP, SPEED, RTL."""
    d = 15.0 / METRES_PER_DEG_LAT
    return [_waypoint(lat + d, lon), _speed(3.0), _waypoint(lat + d, lon + 1.5 * d), _speed(5.0),
            _waypoint(lat, lon + 1.5 * d), _speed(4.0), RTL]


def _sih_trace_mission(lat: float, lon: float) -> list[tuple]:
    """The SIH trace's layout (mission.csv): TAKEOFF, WP, WP, WP, RTL."""
    d = 15.0 / METRES_PER_DEG_LAT
    takeoff = (M.MAV_CMD_NAV_TAKEOFF, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, lat, lon, 8.0, 0.0, 0.0)
    return [takeoff, _waypoint(lat + d, lon), _waypoint(lat + d, lon + 1.5 * d), _waypoint(lat, lon + 1.5 * d), RTL]


@pytest.mark.parametrize(
    ("layout", "reported"),
    [
        (_mavsdk_plugin_mission, [1, 3, 6]),  # measured on PX4 SITL with this layout: 1, 3, 6 of 7
        (_sih_trace_mission, [0, 1, 2, 4]),  # px4-sih-traces/mission.csv: the waypoint before RTL is not reported
    ],
    ids=["mavsdk-plugin-speeds-rtl", "sih-trace-takeoff-rtl"],
)
@pytest.mark.timeout(180)
def test_mission_item_reached_is_reported_as_px4_reports_it(autopilot_factory, gcs_factory, until, layout, reported):
    ap = autopilot_factory(instance=74, speedup=8.0, estimator_noise_m=0.0)
    gcs = gcs_factory(74)
    gcs.wait_heartbeat()
    gcs.wait_ready()
    lat, lon, _ = ap.frame.to_global(np.zeros(3))
    items = layout(lat, lon)
    _upload_mission(gcs, items)
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == [ACCEPTED]
    assert gcs.set_mode(MainMode.AUTO, AutoSubMode.MISSION, armed=True)[-1:] == [ACCEPTED]
    seen: list[int] = []
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(items) - 1 not in seen:
        msg = gcs.recv("MISSION_ITEM_REACHED", 2.0)
        if msg is not None and (not seen or seen[-1] != msg.seq):
            seen.append(msg.seq)
    assert seen == reported
