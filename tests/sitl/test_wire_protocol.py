"""The mock autopilot on the wire, checked with a plain pymavlink client (real UDP)."""

from __future__ import annotations

import math
import socket
import struct
import time

import pytest
from pymavlink import mavutil

from flightstack.px4_modes import Px4Mode

M = mavutil.mavlink
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED = 0, 1, 2, 3


def test_identity_is_px4_quadrotor_in_hold(autopilot_factory, gcs):
    autopilot_factory(speedup=4.0)
    hb = gcs.wait_heartbeat()
    assert hb.autopilot == M.MAV_AUTOPILOT_PX4
    assert hb.type == M.MAV_TYPE_QUADROTOR
    assert hb.custom_mode == 50593792  # AUTO.LOITER, as PX4 boots
    assert hb.base_mode == 29
    assert gcs.conn.mavlink20()
    acks = gcs.command(M.MAV_CMD_REQUEST_MESSAGE, 148)
    assert acks == [ACCEPTED]
    version = gcs.latest_or_next("AUTOPILOT_VERSION")
    assert version is not None
    assert version.capabilities == 59647
    assert version.capabilities & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert version.flight_sw_version >> 24 == 1 and (version.flight_sw_version >> 16) & 0xFF == 17


@pytest.mark.parametrize(
    "mode",
    [Px4Mode.LOITER, Px4Mode.OFFBOARD, Px4Mode.TAKEOFF, Px4Mode.LAND, Px4Mode.RTL],
)
def test_every_mode_change_gets_two_acks_and_px4_custom_mode(autopilot_factory, gcs, mode):
    autopilot_factory(speedup=4.0)
    gcs.wait_heartbeat()
    gcs.wait_ready()
    main, sub = mode.value
    acks = gcs.set_mode(int(main), int(sub))
    assert len(acks) == 2 and acks[0] == ACCEPTED, acks
    assert acks[1] == ACCEPTED
    hb = gcs.recv("HEARTBEAT", 3.0, lambda m: m.custom_mode == mode.custom_mode)
    assert hb is not None, f"HEARTBEAT never showed {mode.px4_name}"
    expected = {"AUTO.LOITER": 50593792, "OFFBOARD": 393216, "AUTO.TAKEOFF": 33816576, "AUTO.LAND": 100925440, "AUTO.RTL": 84148224}
    assert mode.custom_mode == expected[mode.px4_name]


def test_offboard_in_air_without_stream_is_rejected_and_mode_stays(autopilot_factory, gcs, until):
    ap = autopilot_factory(speedup=5.0)
    gcs.wait_heartbeat()
    gcs.wait_ready()
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == [ACCEPTED]
    assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan) == [ACCEPTED]
    assert until(lambda: ap.snapshot().mode == Px4Mode.LOITER and -ap.snapshot().position_ned_m[2] > 2.0, 30)
    acks = gcs.set_mode(6, 0, armed=True)
    assert acks == [ACCEPTED, TEMPORARILY_REJECTED]
    assert any("Switching to Offboard is currently not available" in t for t in gcs.texts + [m.text for m in [gcs.recv("STATUSTEXT", 1.0)] if m])
    time.sleep(0.5)
    assert ap.snapshot().mode == Px4Mode.LOITER


def test_offboard_on_ground_is_accepted_but_arming_is_refused(autopilot_factory, gcs):
    ap = autopilot_factory(speedup=4.0)
    gcs.wait_heartbeat()
    gcs.wait_ready()
    assert gcs.set_mode(6, 0) == [ACCEPTED, ACCEPTED]
    hb = gcs.recv("HEARTBEAT", 3.0, lambda m: m.custom_mode == 393216)
    assert hb is not None and hb.system_status == 0  # UNINIT: the mode's requirement (a stream) is missing
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == [TEMPORARILY_REJECTED]
    assert not ap.snapshot().armed
    text = "".join(gcs.texts)
    assert "Arming denied: Resolve system health failures first" in text


def test_arming_before_gps_and_home_is_temporarily_rejected(autopilot_factory, gcs):
    autopilot_factory(speedup=1.0, boot_time_s=6.0)
    gcs.wait_heartbeat()
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == [TEMPORARILY_REJECTED]


def test_unknown_command_is_unsupported_and_wrong_target_is_ignored(autopilot_factory, gcs):
    autopilot_factory(speedup=4.0)
    gcs.wait_heartbeat()
    assert gcs.command(31337) == [UNSUPPORTED]
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, target_system=42) == []


def test_gps_global_origin_is_sent_on_request(autopilot_factory, gcs):
    autopilot_factory(speedup=4.0)
    gcs.wait_heartbeat()
    gcs.wait_ready()
    assert gcs.command(M.MAV_CMD_REQUEST_MESSAGE, 49) == [ACCEPTED]
    origin = gcs.latest_or_next("GPS_GLOBAL_ORIGIN")
    assert origin is not None
    assert origin.latitude == 473977420 and origin.longitude == 85455940 and origin.altitude == 488000


def test_home_position_is_a_little_above_the_local_origin(autopilot_factory, gcs):
    autopilot_factory(speedup=4.0)
    gcs.wait_heartbeat()
    home = gcs.recv("HOME_POSITION", 10.0)
    assert home is not None
    assert -0.6 < home.z < -0.1
    assert abs(home.latitude - 473977420) < 50 and abs(home.longitude - 85455940) < 50


def test_parameters_are_bytewise_encoded_and_set_is_answered_twice(autopilot_factory, gcs):
    ap = autopilot_factory(speedup=4.0)
    gcs.wait_heartbeat()
    gcs.mav.param_request_read_send(1, 1, b"COM_OBL_RC_ACT", -1)
    value = gcs.recv("PARAM_VALUE", 2.0, lambda m: m.param_id == "COM_OBL_RC_ACT")
    assert value is not None and value.param_type == M.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", value.param_value))[0] == 0
    gcs.mav.param_request_read_send(1, 1, b"MIS_TAKEOFF_ALT", -1)
    takeoff = gcs.recv("PARAM_VALUE", 2.0, lambda m: m.param_id == "MIS_TAKEOFF_ALT")
    assert takeoff is not None and takeoff.param_value == pytest.approx(2.5)

    encoded = struct.unpack("<f", struct.pack("<i", 5))[0]
    gcs.mav.param_set_send(1, 1, b"COM_OBL_RC_ACT", encoded, M.MAV_PARAM_TYPE_INT32)
    answers = []
    deadline = time.monotonic() + 1.0
    while time.monotonic() < deadline:
        m = gcs.recv("PARAM_VALUE", deadline - time.monotonic(), lambda m: m.param_id == "COM_OBL_RC_ACT")
        if m:
            answers.append(m)
    assert len(answers) == 2
    assert all(struct.unpack("<i", struct.pack("<f", a.param_value))[0] == 5 for a in answers)
    assert ap.params["COM_OBL_RC_ACT"] == 5


def test_parameter_list_ends_with_hash_check(autopilot_factory, gcs):
    ap = autopilot_factory(speedup=4.0)
    gcs.wait_heartbeat()
    gcs.mav.param_request_list_send(1, 1)
    names = set()
    deadline = time.monotonic() + 5.0
    hash_seen = False
    while time.monotonic() < deadline and not hash_seen:
        m = gcs.recv("PARAM_VALUE", 1.0)
        if m is None:
            continue
        if m.param_id == "_HASH_CHECK":
            hash_seen = m.param_index == 65535
        else:
            names.add(m.param_id)
            assert m.param_count == len(ap.params)
    assert hash_seen
    assert len(names) == len(ap.params)
    assert {"COM_OF_LOSS_T", "MPC_XY_CRUISE", "RTL_RETURN_ALT", "NAV_ACC_RAD"} <= names


def test_message_rates_on_the_api_link_match_px4_defaults(autopilot_factory, gcs):
    autopilot_factory(speedup=1.0)
    gcs.wait_heartbeat()
    time.sleep(4.5)  # past boot, so every stream runs
    while gcs.conn.recv_match(blocking=False) is not None:
        pass  # drop what queued up in the socket while we slept
    counts: dict[str, int] = {}
    t0 = time.monotonic()
    while time.monotonic() - t0 < 4.0:
        m = gcs.conn.recv_match(blocking=True, timeout=0.1)
        if m is not None:
            counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
    elapsed = time.monotonic() - t0
    expected_hz = {"ATTITUDE": 100, "ATTITUDE_QUATERNION": 50, "GLOBAL_POSITION_INT": 50, "LOCAL_POSITION_NED": 30,
                   "VFR_HUD": 10, "ALTITUDE": 10, "SYS_STATUS": 5, "EXTENDED_SYS_STATE": 5, "HEARTBEAT": 1}
    for name, hz in expected_hz.items():
        measured = counts.get(name, 0) / elapsed
        assert abs(measured - hz) <= 0.2 * hz + 0.5, f"{name}: {measured:.1f} Hz, PX4 sends {hz} Hz"


def test_set_message_interval_changes_only_that_stream(autopilot_factory, gcs):
    autopilot_factory(speedup=1.0)
    gcs.wait_heartbeat()
    assert gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 436, 50_000) == [ACCEPTED]
    n = 0
    t0 = time.monotonic()
    while time.monotonic() - t0 < 1.0:
        if gcs.recv("CURRENT_MODE", 0.2):
            n += 1
    assert 14 <= n <= 24
    assert gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 99999, 1000) == [DENIED]


def test_garbage_and_non_finite_setpoints_never_crash_or_move_the_vehicle(autopilot_factory, gcs):
    ap = autopilot_factory(speedup=4.0)
    gcs.wait_heartbeat()
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for payload in (b"", b"\xfd\x09garbage", bytes(range(256)) * 3, b"\xfe" * 300, b"\xfd\xff" + b"\x00" * 270):
            raw.sendto(payload, ("127.0.0.1", 14580))
    finally:
        raw.close()
    gcs.mav.set_position_target_local_ned_send(0, 1, 1, 1, 2552, math.inf, 0, -5, 0, 0, 0, 0, 0, 0, 0, 0)
    gcs.mav.set_position_target_local_ned_send(0, 1, 1, 1, 3527, 0, 0, 0, math.nan, math.nan, math.nan, 0, 0, 0, 0, 0)
    gcs.mav.set_position_target_local_ned_send(0, 1, 1, 1, 2552, 1e9, 0, -5, 0, 0, 0, 0, 0, 0, 0, 0)
    time.sleep(0.5)
    snap = ap.snapshot()
    assert ap.running and ap._error is None
    assert snap.bad_datagrams >= 3
    # inf and 1e9 m refused by the mock; all-NaN velocity dropped as PX4 drops it ("SET_POSITION_TARGET_LOCAL_NED invalid")
    assert snap.offboard_setpoints_ignored == 3
    assert abs(snap.position_ned_m).max() < 0.5
    assert gcs.recv("HEARTBEAT", 2.0) is not None
