"""FOLLOW_TARGET in over real UDP: what a sender's est_capabilities and fields make of a fix."""

from __future__ import annotations

import itertools
import math
import time

import pytest

from flightstack.follow_target import FollowTargetReceiver, to_pymavlink_url

PORT = 14648  # clear of the follow CLI test's 14647

NAN = float("nan")


_clock_ms = itertools.count(1000, 100)  # a sender's own clock: every fix stamped anew


def _send(conn, caps: int, lat_deg: float, lon_deg: float, vel, stamp_ms: int | None = None, alt_m: float = 488.0) -> None:
    stamp_ms = next(_clock_ms) if stamp_ms is None else stamp_ms
    conn.mav.follow_target_send(stamp_ms, caps, int(lat_deg * 1e7), int(lon_deg * 1e7), alt_m,
                                vel, [NAN] * 3, [1.0, NAN, NAN, NAN], [NAN] * 3, [NAN] * 3, 0)


def _drain_until(rx: FollowTargetReceiver, count: int, timeout_s: float = 3.0) -> list:
    fixes, deadline = [], time.monotonic() + timeout_s
    while len(fixes) < count and time.monotonic() < deadline:
        time.sleep(0.05)
        fixes += rx.drain()
    return fixes


def test_the_velocity_is_taken_only_when_flagged_and_finite_and_bad_positions_are_dropped():
    from pymavlink import mavutil

    rx = FollowTargetReceiver(f"udpin://127.0.0.1:{PORT}")
    tx = mavutil.mavlink_connection(f"udpout:127.0.0.1:{PORT}", source_system=200)
    try:
        _send(tx, 1 | 2, 47.3977, 8.5456, [1.2, -0.4, 0.0])  # QGroundControl with a ground speed
        _send(tx, 1, 47.3977, 8.5456, [1.2, -0.4, 0.0])  # position bit only: the velocity is not meant
        _send(tx, 1 | 2, 47.3977, 8.5456, [NAN, NAN, NAN])  # flagged but unknown
        _send(tx, 1, 0.0, 0.0, [NAN] * 3)  # no fix yet (0, 0): dropped
        _send(tx, 1, 95.0, 8.5456, [NAN] * 3)  # latitude out of range: dropped
        _send(tx, 1, 47.3978, 8.5457, [NAN] * 3)  # MAVSDK's follow_me style, after the bad ones
        fixes = _drain_until(rx, 4)
    finally:
        tx.close()
        rx.close()
    assert len(fixes) == 4 and rx.rejected_count == 2
    assert fixes[0].velocity_ned_m_s == pytest.approx((1.2, -0.4, 0.0))
    assert fixes[1].velocity_ned_m_s is None and fixes[2].velocity_ned_m_s is None and fixes[3].velocity_ned_m_s is None
    assert fixes[0].latitude_deg == pytest.approx(47.3977) and fixes[3].longitude_deg == pytest.approx(8.5457)
    assert all(math.isfinite(f.altitude_m) for f in fixes)
    assert [f.received_monotonic_s for f in fixes] == sorted(f.received_monotonic_s for f in fixes)


def test_a_resent_fix_is_dropped_by_its_stamp_or_when_a_different_one_follows_it():
    """MAVSDK's follow_me re-sends the last location every second, stamped 0 as all its fixes; a
    sender with a clock re-sends with the same stamp.  A copy fused as new says the walker stood
    still for a second.  A target that does stand still sends copies that must still arrive."""
    from pymavlink import mavutil

    rx = FollowTargetReceiver(f"udpin://127.0.0.1:{PORT}", resend_hold_s=0.6)
    tx = mavutil.mavlink_connection(f"udpout:127.0.0.1:{PORT}", source_system=200)
    try:
        _send(tx, 1, 47.3977, 8.5456, [NAN] * 3, stamp_ms=5000)
        _send(tx, 1, 47.3977, 8.5456, [NAN] * 3, stamp_ms=5000)  # the same fix again: dropped
        _send(tx, 1, 47.3977, 8.5456, [NAN] * 3, stamp_ms=6000)  # standing, a fresh fix: kept
        stamped = _drain_until(rx, 2, timeout_s=1.0)
        stamped += _drain_until(rx, 1, timeout_s=0.3)  # (nothing more comes)
        # MAVSDK's: all stamped 0
        _send(tx, 1, 47.3980, 8.5456, [NAN] * 3, stamp_ms=0, alt_m=NAN)  # (no altitude: NaN, which is no copy of itself)
        time.sleep(0.1)
        _send(tx, 1, 47.3980, 8.5456, [NAN] * 3, stamp_ms=0, alt_m=NAN)  # its timer's copy ...
        time.sleep(0.2)
        _send(tx, 1, 47.3981, 8.5456, [NAN] * 3, stamp_ms=0)  # ... then the app's next fix: the copy is dropped
        moving = _drain_until(rx, 2, timeout_s=1.0)
        moving += _drain_until(rx, 1, timeout_s=0.8)  # (nothing more comes)
        _send(tx, 1, 47.3981, 8.5456, [NAN] * 3, stamp_ms=0)  # standing still: the copy comes, late
        standing = _drain_until(rx, 1, timeout_s=1.5)
    finally:
        tx.close()
        rx.close()
    # a sender whose stamp never advances is no clock: a standing target still gets through
    rx2 = FollowTargetReceiver(f"udpin://127.0.0.1:{PORT}", resend_hold_s=0.3)
    tx = mavutil.mavlink_connection(f"udpout:127.0.0.1:{PORT}", source_system=200)
    try:
        for _ in range(3):
            _send(tx, 1, 47.3990, 8.5456, [NAN] * 3, stamp_ms=777)
            time.sleep(0.4)
        constant = _drain_until(rx2, 3, timeout_s=1.0)
    finally:
        tx.close()
        rx2.close()
    assert len(constant) == 3
    assert len(stamped) == 2 and stamped[1].received_monotonic_s > stamped[0].received_monotonic_s
    assert [round(f.latitude_deg, 4) for f in moving] == [47.398, 47.3981]
    assert len(standing) == 1 and standing[0].latitude_deg == pytest.approx(47.3981)
    assert rx.resent_count == 2


@pytest.mark.parametrize("url", ["udpin:0.0.0.0:14560", "serial:/dev/ttyUSB0", "udpin://0.0.0.0:port", "udpin://:14560"])
def test_a_target_url_that_is_not_host_and_port_is_refused(url):
    with pytest.raises(ValueError, match="HOST:PORT|unsupported"):
        to_pymavlink_url(url)


PEER_PORT = 14649  # the vehicle-face tests


def _wait_for(conn, kind: str, timeout_s: float = 3.0, where=lambda m: True):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = conn.recv_match(type=kind, blocking=True, timeout=0.2)
        if msg is not None and where(msg):
            return msg
    return None


@pytest.mark.parametrize("endpoint,sender", [
    (f"udpin://127.0.0.1:{PEER_PORT}", f"udpout://127.0.0.1:{PEER_PORT}"),  # the sender calls the endpoint
    (f"udpout://127.0.0.1:{PEER_PORT + 2}", f"udpin://0.0.0.0:{PEER_PORT + 2}"),  # it listens, as QGroundControl on 14550
])
def test_mavsdk_follow_me_drives_the_endpoint_as_it_drives_px4(endpoint, sender):
    """MAVSDK's follow_me plugin (MAVSDK 4, real C++ core) sends FOLLOW_TARGET only to a vehicle
    whose HEARTBEAT says AUTO.FOLLOW_TARGET, and its start() / stop() are DO_SET_MODE commands that
    fail without an ACK: against a silent endpoint it never sends a fix.  Against ours it reads the
    FLW_TGT_* values the follower flies, starts, sends, and its stop() is a Hold request after
    which it sends no more, as with PX4."""
    import asyncio

    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.follow_me import FollowMeAsync
    from mavsdk.plugins.follow_me import FollowMeError, TargetLocation

    from flightstack.follow_me_peer import FOLLOW, HOLD, FollowMePeerConfig

    rx = FollowTargetReceiver(endpoint, FollowMePeerConfig(distance_m=5.0, height_m=5.5))

    async def client() -> dict:
        out: dict = {}
        mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        await mavsdk.add_any_connection(sender)
        system = await mavsdk.first_autopilot(timeout_s=5.0)
        follow_me = FollowMeAsync(system)
        await follow_me.start()
        for _ in range(30):  # active once a HEARTBEAT in AUTO.FOLLOW_TARGET has come in, as with PX4
            if await follow_me.is_active():
                break
            await asyncio.sleep(0.1)
        for i in range(3):
            await follow_me.set_target_location(TargetLocation(47.3977 + i * 1e-5, 8.5456, 488.0, 0.0, 0.0, 0.0))
            await asyncio.sleep(0.3)
        out["fixes"] = _drain_until(rx, 3)
        out["requests_after_start"] = rx.peer.take_requests()
        await follow_me.stop()
        await asyncio.sleep(1.5)  # the next HEARTBEAT says AUTO.LOITER
        out["active_after_stop"] = await follow_me.is_active()
        try:
            await follow_me.set_target_location(TargetLocation(47.3978, 8.5456, 488.0, 0.0, 0.0, 0.0))
            out["set_after_stop"] = "sent"
        except FollowMeError as exc:
            out["set_after_stop"] = exc.result.name
        await asyncio.sleep(0.5)
        out["fixes_after_stop"] = rx.drain()
        out["requests_after_stop"] = rx.peer.take_requests()
        out["config"] = await follow_me.get_config()  # read from FLW_TGT_* as the plugin came up
        mavsdk.destroy()
        return out

    try:
        out = asyncio.run(asyncio.wait_for(client(), 30.0))
    finally:
        rx.close()
    cfg = out["config"]
    assert (cfg.follow_distance_m, cfg.follow_height_m, cfg.follow_angle_deg) == pytest.approx((5.0, 5.5, 180.0))
    # (MAVSDK sends once per set_target_location and on its own 1 s timer: at least the three)
    assert len(out["fixes"]) >= 3 and out["fixes"][0].latitude_deg == pytest.approx(47.3977)
    assert all(f.velocity_ned_m_s is None for f in out["fixes"])  # position bit only, its zeros ignored
    assert out["requests_after_start"] == [FOLLOW]
    assert out["requests_after_stop"] == [HOLD]
    assert out["active_after_stop"] is False and out["set_after_stop"] == "NOT_ACTIVE"
    assert out["fixes_after_stop"] == []
    assert rx.peer.heartbeats_sent >= 2


def test_the_endpoint_refuses_what_only_the_vehicle_can_do_and_survives_garbage():
    from pymavlink import mavutil

    from flightstack.follow_me_peer import FollowMePeerConfig
    from flightstack.px4_modes import Px4Mode

    rx = FollowTargetReceiver(f"udpin://127.0.0.1:{PEER_PORT + 1}", FollowMePeerConfig(distance_m=5.0))
    tx = mavutil.mavlink_connection(f"udpout:127.0.0.1:{PEER_PORT + 1}", source_system=245, source_component=190)
    try:
        tx.mav.heartbeat_send(6, 8, 0, 0, 4)  # a GCS: the endpoint learns where to answer
        hb = _wait_for(tx, "HEARTBEAT", where=lambda m: m.get_srcSystem() == 1)
        assert hb is not None and (hb.type, hb.autopilot) == (2, 12)  # a PX4 quadrotor ...
        assert hb.custom_mode == Px4Mode.FOLLOW_TARGET.custom_mode and not hb.base_mode & 128  # ... following, disarmed
        rx.peer.armed = True
        assert _wait_for(tx, "HEARTBEAT", where=lambda m: m.base_mode & 128) is not None

        main, sub = Px4Mode.RTL.value
        tx.mav.command_long_send(1, 1, 176, 0, 1, int(main), int(sub), 0, 0, 0, 0)
        ack = _wait_for(tx, "COMMAND_ACK", where=lambda m: m.command == 176)
        assert ack is not None and ack.result == 2  # DENIED: it is not the vehicle's link
        assert "RTL refused" in _wait_for(tx, "STATUSTEXT").text
        tx.mav.command_long_send(1, 1, 176, 0, 1, float("nan"), float("inf"), 0, 0, 0, 0)  # junk modes
        ack = _wait_for(tx, "COMMAND_ACK", where=lambda m: m.command == 176)
        assert ack is not None and ack.result == 2
        tx.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)  # arm
        ack = _wait_for(tx, "COMMAND_ACK", where=lambda m: m.command == 400)
        assert ack is not None and ack.result == 3  # UNSUPPORTED
        tx.mav.command_long_send(7, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)  # for another system: not ours to answer
        assert _wait_for(tx, "COMMAND_ACK", timeout_s=0.8) is None

        tx.mav.param_set_send(1, 1, b"FLW_TGT_DST", 9.0, 9)
        value = _wait_for(tx, "PARAM_VALUE", where=lambda m: m.param_id == "FLW_TGT_DST")
        assert value is not None and value.param_value == pytest.approx(5.0)  # the option sets it, not the sender
        assert "--distance-m" in _wait_for(tx, "STATUSTEXT").text

        tx.write(b"\xfd\x09\x00\x00\x00garbage that is no MAVLink" * 3)  # garbled datagrams
        _send(tx, 1, 47.3977, 8.5456, [NAN] * 3)
        assert len(_drain_until(rx, 1)) == 1  # still listening
        assert _wait_for(tx, "HEARTBEAT", where=lambda m: m.get_srcSystem() == 1) is not None  # still answering
    finally:
        tx.close()
        rx.close()
    assert rx.peer.commands_refused == 3 and rx.peer.bad_messages == 0
