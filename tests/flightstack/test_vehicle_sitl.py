"""Vehicle against the mock autopilot over real UDP: connect, health, arm, takeoff, land, refusals."""

from __future__ import annotations

import asyncio
import math
import time

import pytest

from flightstack import (
    CommandRejected,
    ConnectionFailed,
    FlightMode,
    HealthTimeout,
    LandedState,
    ModeChangeRejected,
    Vehicle,
)

pytestmark = pytest.mark.timeout(120)


def _url(instance: int) -> str:
    return f"udpin://0.0.0.0:{14540 + instance}"


async def test_connect_health_arm_takeoff_land_with_a_coherent_state(sitl):
    ap, instance = sitl(speedup=5.0)
    # As a ground station: PX4 sends STATUSTEXT ("Landing detected") only to a link that hears a GCS heartbeat.
    vehicle = await Vehicle.connect(_url(instance), timeout_s=10.0, ground_station=True)
    try:
        state = vehicle.state()
        assert state.health.global_position_ok and state.health.home_position_ok and state.health.armable
        assert state.age_s() < 0.5 and state.connected
        assert state.home.latitude_deg == pytest.approx(47.397742, abs=1e-6)
        assert state.global_position.valid and state.gps_fix_type == "FIX_3D"
        assert 0.0 < state.battery_remaining_fraction <= 1.0
        origin = await vehicle.gps_global_origin()  # PX4 sends it only on change: flightstack asks
        assert (origin.latitude_deg, origin.longitude_deg) == pytest.approx((47.397742, 8.545594), abs=1e-6)

        await vehicle.arm()
        assert ap.snapshot().armed
        flying = await vehicle.takeoff(3.0)
        assert flying.height_m > 2.6  # above the take-off ground (the mock's home is 0.3 m up, as PX4's is)
        truth = ap.snapshot()
        assert -truth.position_ned_m[2] == pytest.approx(-flying.position_ned_m[2], abs=0.8)  # estimate vs truth
        assert vehicle.state().landed_state in (LandedState.IN_AIR, LandedState.TAKING_OFF)

        held = await vehicle.hold()
        assert held.flight_mode == FlightMode.HOLD
        landed = await vehicle.land(wait=True)
        assert not landed.armed
        assert not ap.snapshot().armed and ap.snapshot().landed_state == 1
        assert any("Landing detected" in t for t in vehicle.status_texts())
    finally:
        await vehicle.close()


async def test_connect_without_an_autopilot_fails_with_a_clear_message():
    t0 = time.monotonic()
    with pytest.raises(ConnectionFailed, match="no autopilot heard on udpin://0.0.0.0:14579 within 1 s"):
        await Vehicle.connect("udpin://0.0.0.0:14579", timeout_s=1.0)
    assert time.monotonic() - t0 < 5.0


async def test_bad_url_is_refused_before_mavsdk_sees_it():
    with pytest.raises(ConnectionFailed, match="unusable connection URL"):
        await Vehicle.connect("udp:localhost", timeout_s=1.0)


async def test_health_timeout_names_what_is_missing(sitl):
    ap, instance = sitl(speedup=5.0)
    ap.faults.gps_lost = True
    with pytest.raises(HealthTimeout) as err:
        await Vehicle.connect(_url(instance), timeout_s=10.0, health_timeout_s=3.0)
    assert "global position (GPS fix)" in err.value.missing
    assert "missing" in str(err.value)


async def test_refused_arm_carries_the_autopilots_reason(sitl):
    ap, instance = sitl(speedup=5.0)
    ap.faults.gps_lost = True
    # the reason comes as a STATUSTEXT, which PX4 sends only to a ground station
    vehicle = await Vehicle.connect(_url(instance), timeout_s=10.0, wait_healthy=False, ground_station=True)
    try:
        await vehicle.wait_for(lambda s: s.heartbeat_age_s() < 1.0, 5.0)
        # MAVSDK beats at 1 Hz: until the autopilot has heard one, PX4 (and the mock) hold the texts back
        for _ in range(50):
            if ap._endpoints[0].gcs_connected(ap.status.time_s):
                break
            await asyncio.sleep(0.05)
        with pytest.raises(CommandRejected) as err:
            await vehicle.arm()
        assert err.value.result is not None  # MAVSDK's ActionResult name
        assert any("Arming denied" in t for t in err.value.status_texts), err.value.status_texts
        assert not ap.snapshot().armed
    finally:
        await vehicle.close()


async def test_takeoff_needs_arming_and_a_sane_altitude(sitl):
    ap, instance = sitl(speedup=5.0)
    vehicle = await Vehicle.connect(_url(instance), timeout_s=10.0)
    try:
        with pytest.raises(CommandRejected, match="arm"):
            await vehicle.takeoff(3.0)
        for bad in (math.nan, -1.0, 500.0):
            with pytest.raises(CommandRejected, match="takeoff altitude"):
                await vehicle.takeoff(bad)
        assert not ap.snapshot().armed
    finally:
        await vehicle.close()


async def test_a_refused_mode_change_is_caught_although_mavsdk_reports_success(sitl):
    """PX4's first ACK to DO_SET_MODE is always ACCEPTED; the refusal is only visible in telemetry."""
    _ap, instance = sitl(speedup=5.0)
    vehicle = await Vehicle.connect(_url(instance), timeout_s=10.0, mode_timeout_s=1.5, ground_station=True)
    try:
        await vehicle.arm()
        with pytest.raises(ModeChangeRejected) as err:
            await vehicle.missions.start()  # no mission uploaded: PX4 refuses AUTO.MISSION
        assert err.value.expected == "MISSION" and err.value.actual != "MISSION"
        assert any("currently not available" in t for t in err.value.status_texts), err.value.status_texts
        await vehicle.disarm()
    finally:
        await vehicle.close()


async def test_a_companion_computer_gets_no_statustext_as_from_px4(sitl):
    """PX4 sends STATUSTEXT on a link only while it hears a MAV_TYPE_GCS HEARTBEAT there (STATUSTEXT.hpp,
    is_gcs_connected()); Vehicle.connect beats as a companion computer by default, so a refused arm comes
    without the autopilot's reason, as on real PX4."""
    ap, instance = sitl(speedup=5.0)
    ap.faults.gps_lost = True
    vehicle = await Vehicle.connect(_url(instance), timeout_s=10.0, wait_healthy=False)
    try:
        await vehicle.wait_for(lambda s: s.heartbeat_age_s() < 1.0, 5.0)
        with pytest.raises(CommandRejected) as err:
            await vehicle.arm()
        await asyncio.sleep(0.5)
        assert not err.value.status_texts and not vehicle.status_texts()
        assert not ap.snapshot().armed
    finally:
        await vehicle.close()


async def test_a_missing_serial_device_is_a_clear_connection_error():
    with pytest.raises(ConnectionFailed, match="could not open serial:///dev/buddydrone-no-such-radio:57600"):
        await Vehicle.connect("serial:///dev/buddydrone-no-such-radio:57600", timeout_s=1.0)


async def test_connect_asks_the_autopilot_for_the_telemetry_rates_it_reads_on_its_own_link_only(sitl):
    """SET_MESSAGE_INTERVAL through MAVSDK: ATTITUDE 100 -> 50 Hz, GLOBAL_POSITION_INT 50 -> 20 Hz on the API link
    (the callbacks through the event loop drop from 194 to 114 a second); the GCS link keeps PX4's rates."""
    from flightstack.telemetry import STREAM_RATES_HZ

    ap, instance = sitl(speedup=5.0)
    api, gcs = ap.endpoints
    assert api.streams.rate_hz("ATTITUDE") == 100.0 and api.streams.rate_hz("GLOBAL_POSITION_INT") == 50.0
    vehicle = await Vehicle.connect(_url(instance), timeout_s=10.0)
    try:
        assert api.streams.rate_hz("ATTITUDE") == pytest.approx(STREAM_RATES_HZ["attitude_euler"], rel=1e-3)
        assert api.streams.rate_hz("GLOBAL_POSITION_INT") == pytest.approx(STREAM_RATES_HZ["position"], rel=1e-3)
        assert api.streams.rate_hz("LOCAL_POSITION_NED") == 30.0  # PX4's own: what the control loop reads
        assert gcs.streams.rate_hz("ATTITUDE") == 50.0 and gcs.streams.rate_hz("GLOBAL_POSITION_INT") == 50.0
        state = vehicle.state()
        assert math.isfinite(state.yaw_rad) and state.global_position.valid
    finally:
        await vehicle.close()


async def test_a_refused_rate_keeps_the_autopilots_default_and_says_so(caplog, monkeypatch):
    """An autopilot that denies SET_MESSAGE_INTERVAL (or never answers) costs a warning, not the connection."""
    import flightstack.telemetry as telemetry_module

    class RefusingTelemetry:  # stands in for MAVSDK's TelemetryAsync: one rate denied, one never answered
        async def set_rate_attitude_euler(self, rate_hz: float) -> None:
            raise RuntimeError("COMMAND_DENIED")

        async def set_rate_position(self, rate_hz: float) -> None:
            await asyncio.sleep(3600)

    monkeypatch.setattr(telemetry_module, "RATE_REQUEST_TIMEOUT_S", 0.2)
    with caplog.at_level("WARNING", logger="flightstack.telemetry"):
        granted = await telemetry_module.TelemetryCache().request_rates(RefusingTelemetry())
    assert granted == {}
    assert "kept its own rate for attitude_euler (asked 50 Hz): COMMAND_DENIED" in caplog.text
    assert "kept its own rate for position (asked 20 Hz): TimeoutError" in caplog.text
