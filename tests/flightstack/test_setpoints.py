"""Setpoint validation, mission checks and stream statistics (no network)."""

from __future__ import annotations

import math

import pytest

from flightstack import (
    ConnectionFailed,
    Geofence,
    InvalidMission,
    MissionItem,
    SetpointRejected,
    check_connection_url,
)
from flightstack.missions import check_mission, from_mavsdk, to_mavsdk
from flightstack.offboard import OffboardConfig, stream_stats
from flightstack.setpoints import check_setpoint, make_setpoint

HOME = (0.0, 0.0, -0.3)
FENCE = Geofence(max_horizontal_distance_m=50.0, min_height_m=1.0, max_height_m=20.0)


def _check(current=(0.0, 0.0, -3.3), **kwargs):
    check_setpoint(make_setpoint(**kwargs), FENCE, HOME, current)


@pytest.mark.parametrize("kwargs, reason", [
    ({"position_ned_m": (math.nan, 0.0, -3.0)}, "not finite"),
    ({"position_ned_m": (0.0, math.inf, -3.0)}, "not finite"),
    ({"velocity_ned_m_s": (0.0, 0.0, -math.inf)}, "not finite"),
    ({"position_ned_m": (1.0, 0.0, -3.0), "yaw_rad": math.nan}, "yaw_rad is not finite"),
    ({"position_ned_m": (1.0, 0.0)}, "three components"),
    ({"position_ned_m": "north"}, "three numbers"),
    ({}, "no empty setpoint"),
    ({"velocity_ned_m_s": (1.0, 0.0, 0.0), "acceleration_ned_m_s2": (0.0, 0.0, 0.0)}, r"no velocity\+acceleration"),
])
def test_malformed_or_non_finite_setpoints_are_refused_with_a_reason(kwargs, reason):
    with pytest.raises(SetpointRejected, match=reason):
        make_setpoint(**kwargs)


@pytest.mark.parametrize("position, reason", [
    ((60.0, 0.0, -3.3), "from the fence centre"),
    ((-35.5, -35.5, -3.3), r"50\.\d m from the fence centre"),
    ((5.0, 5.0, -0.5), "below the floor"),
    ((5.0, 5.0, -25.0), "above the ceiling"),
])
def test_positions_outside_the_fence_are_refused(position, reason):
    with pytest.raises(SetpointRejected, match=reason):
        _check(position_ned_m=position)


def test_positions_inside_the_fence_pass():
    _check(position_ned_m=(30.0, -30.0, -10.0), yaw_rad=1.0)
    _check(position_ned_m=(0.0, 0.0, -1.4))  # 1.1 m above home at z = -0.3


def test_speed_and_acceleration_limits():
    with pytest.raises(SetpointRejected, match="horizontal speed"):
        _check(velocity_ned_m_s=(4.0, 4.0, 0.0))
    with pytest.raises(SetpointRejected, match="vertical speed"):
        _check(velocity_ned_m_s=(0.0, 0.0, 2.5))
    with pytest.raises(SetpointRejected, match="acceleration"):
        _check(acceleration_ned_m_s2=(4.0, 4.0, 0.0))
    _check(velocity_ned_m_s=(3.0, 3.0, 1.0))


def test_velocity_toward_the_fence_edge_is_refused_but_back_inside_is_allowed():
    near_edge = (49.0, 0.0, -3.3)
    with pytest.raises(SetpointRejected, match="would leave the geofence"):
        _check(current=near_edge, velocity_ned_m_s=(2.0, 0.0, 0.0))
    _check(current=near_edge, velocity_ned_m_s=(-2.0, 0.0, 0.0))
    outside = (52.0, 0.0, -3.3)  # drifted out: flying back in must stay possible
    _check(current=outside, velocity_ned_m_s=(-1.0, 0.0, 0.0))
    with pytest.raises(SetpointRejected, match="would leave"):
        _check(current=(0.0, 0.0, -1.5), velocity_ned_m_s=(0.0, 0.0, 1.0))  # descending through the floor


def test_velocity_without_a_position_estimate_is_refused():
    with pytest.raises(SetpointRejected):
        _check(current=(math.nan, math.nan, math.nan), velocity_ned_m_s=(0.5, 0.0, 0.0))


def test_unknown_home_refuses_everything():
    with pytest.raises(SetpointRejected, match="take-off ground unknown"):
        check_setpoint(make_setpoint(position_ned_m=(0.0, 0.0, -3.0)), FENCE, (math.nan,) * 3, (0.0, 0.0, -3.0))


def test_fence_centre_can_be_moved():
    fence = Geofence(max_horizontal_distance_m=10.0, center_ne_m=(100.0, 0.0))
    check_setpoint(make_setpoint(position_ned_m=(105.0, 0.0, -3.0)), fence, HOME, None)
    with pytest.raises(SetpointRejected):
        check_setpoint(make_setpoint(position_ned_m=(0.0, 0.0, -3.0)), fence, HOME, None)


@pytest.mark.parametrize("kwargs", [{"max_height_m": math.nan}, {"min_height_m": 40.0}, {"max_horizontal_distance_m": -1.0}])
def test_bad_fence_configuration_is_a_clear_error(kwargs):
    with pytest.raises(ValueError, match="Geofence"):
        Geofence(**kwargs)


@pytest.mark.parametrize("rate", [0.0, 1.0, math.nan, 1000.0])
def test_offboard_rate_must_keep_px4_fed(rate):
    with pytest.raises(ValueError, match="rate_hz"):
        OffboardConfig(rate_hz=rate)


@pytest.mark.parametrize("url", ["udpin://0.0.0.0:14540", "udpout://10.0.0.2:14550", "tcpout://127.0.0.1:5760",
                                 "serial:///dev/ttyUSB0:57600", "serial:///dev/ttyACM0"])
def test_connection_urls_in_mavsdk_forms_pass(url):
    assert check_connection_url(url) == url


@pytest.mark.parametrize("url", ["", "14540", "udp:14540", "udpin://0.0.0.0:99999", "http://x:1", None])
def test_bad_connection_urls_get_an_example(url):
    with pytest.raises(ConnectionFailed, match="udpin://0.0.0.0:14540|out of range"):
        check_connection_url(url)


def _mission():
    lat, lon = 47.397742, 8.545594
    return [MissionItem.takeoff(0, lat, lon, 5.0), MissionItem.waypoint(1, lat + 1e-4, lon, 5.0),
            MissionItem.return_to_launch(2)]


def test_mission_round_trips_through_mavsdk_types():
    items = _mission()
    back = [from_mavsdk(to_mavsdk(i)) for i in items]
    key = lambda i: (i.seq, i.frame, i.command, i.current, i.x, i.y, i.z)
    assert [key(i) for i in back] == [key(i) for i in items]


def test_mission_checks_refuse_what_px4_or_mavsdk_would():
    items = _mission()
    check_mission(items)
    with pytest.raises(InvalidMission, match="seq"):
        check_mission([items[0], items[2]])
    with pytest.raises(InvalidMission, match="current"):
        check_mission([items[1].__class__(**{**items[1].__dict__, "seq": 0})] + [])  # no current item
    bad_rtl = items[2].__class__(**{**items[2].__dict__, "frame": 6})
    with pytest.raises(InvalidMission, match="MAV_FRAME_MISSION"):
        check_mission(items[:2] + [bad_rtl])
    nan_alt = items[1].__class__(**{**items[1].__dict__, "z": math.nan})
    with pytest.raises(InvalidMission, match="not finite"):
        check_mission([items[0], nan_alt])


def test_stream_stats_from_send_times():
    times = [i * 0.02 for i in range(101)]
    times[50] += 0.005
    stats = stream_stats(times)
    assert stats.sent == 101
    assert stats.rate_hz == pytest.approx(50.0, rel=1e-6)
    assert stats.interval_median_ms == pytest.approx(20.0, abs=1e-6)
    assert stats.interval_max_ms == pytest.approx(25.0, abs=1e-6)
    assert math.isnan(stream_stats([1.0]).rate_hz)
