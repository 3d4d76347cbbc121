"""FOLLOW_TARGET in over real UDP: what a sender's est_capabilities and fields make of a fix."""

from __future__ import annotations

import math
import time

import pytest

from controllers.follow_target import FollowTargetReceiver, to_pymavlink_url

PORT = 14648  # clear of the follow CLI test's 14647

NAN = float("nan")


def _send(conn, caps: int, lat_deg: float, lon_deg: float, vel) -> None:
    conn.mav.follow_target_send(int(time.monotonic() * 1000), caps, int(lat_deg * 1e7), int(lon_deg * 1e7), 488.0,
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


@pytest.mark.parametrize("url", ["udpin:0.0.0.0:14560", "serial:/dev/ttyUSB0", "udpin://0.0.0.0:port", "udpin://:14560"])
def test_a_target_url_that_is_not_host_and_port_is_refused(url):
    with pytest.raises(ValueError, match="HOST:PORT|unsupported"):
        to_pymavlink_url(url)
