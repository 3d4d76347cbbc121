"""The one snapshot's derived quantities: the link's silence and the take-off ground heights are measured from."""

from __future__ import annotations

from types import SimpleNamespace

from flightstack.state import Health, HomePosition, LandedState, VehicleState
from flightstack.telemetry import TelemetryCache


def _pv(down_m: float) -> SimpleNamespace:
    return SimpleNamespace(position=SimpleNamespace(north_m=0.0, east_m=0.0, down_m=down_m),
                           velocity=SimpleNamespace(north_m_s=0.0, east_m_s=0.0, down_m_s=0.0))


def _home(down_m: float) -> SimpleNamespace:
    return SimpleNamespace(latitude_deg=47.4, longitude_deg=8.5, absolute_altitude_m=489.0,
                           local_north_m=0.0, local_east_m=0.0, local_down_m=down_m)


def test_silence_is_the_time_since_anything_was_heard_not_the_last_heartbeat():
    state = VehicleState(heartbeat_stamp_s=100.0, position_stamp_s=101.4, attitude_stamp_s=101.2)
    assert abs(state.silence_s(102.0) - 0.6) < 1e-9
    assert abs(state.heartbeat_age_s(102.0) - 2.0) < 1e-9  # PX4 at 0.7x: a HEARTBEAT only every 1.46 s
    assert VehicleState().silence_s(5.0) == float("inf")


def test_not_ready_until_home_itself_arrived_not_only_pxs_home_flag():
    """CI on real PX4: the health flags said home was ok while HOME_POSITION had not arrived, and a
    client that read home right after the health wait planned a mission at NaN."""
    healthy = Health(local_position_ok=True, global_position_ok=True, home_position_ok=True, armable=True)
    assert VehicleState(health=healthy).not_ready(True) == ["home position (HOME_POSITION not received yet)"]
    home = HomePosition(47.4, 8.5, 489.0, (0.0, 0.0, -0.3))
    assert VehicleState(health=healthy, home=home).not_ready(True) == []
    assert VehicleState(home=home).not_ready(False) == ["local position estimate", "global position (GPS fix)", "home position"]


async def test_the_take_off_ground_is_taken_while_landed_and_frozen_in_the_air():
    cache = TelemetryCache()
    cache._on_home(_home(-0.3))
    assert cache.state().ground_source == "home at connect" and cache.state().ground_down_m == -0.3
    cache._on_landed_state(SimpleNamespace(name="ON_GROUND"))
    for down in (0.10, 0.12, 0.50, 0.11, 0.09):  # one outlier: the median ignores it
        cache._on_position_velocity(_pv(down))
    assert cache.state().ground_source == "take-off ground" and cache.state().ground_down_m == 0.11
    cache._on_landed_state(SimpleNamespace(name="IN_AIR"))
    assert cache.state().landed_state is LandedState.IN_AIR
    cache._on_position_velocity(_pv(-5.0))
    cache._on_home(_home(-1.8))  # PX4 corrects home's altitude from GPS in flight
    state = cache.state()
    assert state.ground_down_m == 0.11 and abs(state.height_m - 5.11) < 1e-9
    assert state.fence_reference_ned_m == (0.0, 0.0, 0.11)
