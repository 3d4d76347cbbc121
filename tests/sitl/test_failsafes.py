"""Failsafes of the mock autopilot, timed as on real PX4 (COM_OF_LOSS_T, COM_OBL_RC_ACT, GPS loss, battery)."""

from __future__ import annotations

import threading
import time

import pytest
from pymavlink import mavutil

from flightstack.px4_modes import Px4Mode

M = mavutil.mavlink


class SetpointStream:
    """Streams a position setpoint at 20 Hz from a thread, as MAVSDK's offboard plugin does."""

    def __init__(self, gcs, north: float, east: float, down: float) -> None:
        self.gcs, self.target = gcs, (north, east, down)
        self._stop = threading.Event()
        self.last_sent_s = 0.0
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            self.gcs.send_position_setpoint(*self.target)
            self.last_sent_s = time.monotonic()
            self._stop.wait(0.05)

    def start(self) -> SetpointStream:
        self._thread.start()
        time.sleep(0.3)
        return self

    def stop(self) -> float:
        self._stop.set()
        self._thread.join()
        return self.last_sent_s


def _airborne_in_offboard(ap, gcs, until) -> SetpointStream:
    gcs.wait_heartbeat()
    gcs.wait_ready()
    stream = SetpointStream(gcs, 0.0, 0.0, -3.0).start()
    assert gcs.set_mode(6, 0)[-1:] == [0]  # (the two-ACK pattern itself is checked in test_wire_protocol)
    assert until(lambda: ap.snapshot().mode == Px4Mode.OFFBOARD, 5)
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == [0]
    assert until(lambda: -ap.snapshot().position_ned_m[2] > 2.5, 15)
    return stream


@pytest.mark.parametrize(
    ("action", "expected_mode"),
    [(None, Px4Mode.RTL), (5, Px4Mode.LOITER), (4, Px4Mode.LAND)],
    ids=["default-no-rc-gives-return", "hold", "land"],
)
def test_offboard_loss_failsafe_fires_after_com_of_loss_t_with_configured_action(autopilot_factory, gcs, until, action, expected_mode):
    ap = autopilot_factory(speedup=1.0, estimator_noise_m=0.0)
    if action is not None:
        ap.set_param("COM_OBL_RC_ACT", action)
    stream = _airborne_in_offboard(ap, gcs, until)
    last = stream.stop()
    msg = gcs.recv("CURRENT_MODE", 5.0, lambda m: m.custom_mode != Px4Mode.OFFBOARD.custom_mode)
    elapsed = time.monotonic() - last
    assert msg is not None, "no failsafe mode change"
    assert msg.custom_mode == expected_mode.custom_mode
    assert msg.intended_custom_mode == Px4Mode.OFFBOARD.custom_mode  # the user's intention is kept
    assert elapsed == pytest.approx(1.09, abs=0.3)  # PX4 SIH: 1.05 s "Failsafe activated", 1.09 s mode change
    assert any("Failsafe activated" in t for t in gcs.texts)
    hb = gcs.recv("HEARTBEAT", 2.0)
    assert hb.system_status == 5  # CRITICAL during the failsafe


def test_stream_that_stutters_below_the_timeout_keeps_offboard(autopilot_factory, gcs, until):
    ap = autopilot_factory(speedup=1.0)
    stream = _airborne_in_offboard(ap, gcs, until)
    stream.stop()
    for _ in range(4):
        time.sleep(0.7)  # gaps of 0.7 s < COM_OF_LOSS_T = 1 s
        gcs.send_position_setpoint(0.0, 0.0, -3.0)
    assert ap.snapshot().mode == Px4Mode.OFFBOARD and not ap.snapshot().failsafe


def test_failsafe_return_lands_disarms_and_shows_offboard_again(autopilot_factory, gcs, until):
    ap = autopilot_factory(speedup=6.0, estimator_noise_m=0.0)
    stream = _airborne_in_offboard(ap, gcs, until)
    stream.stop()
    deadline = time.monotonic() + 60
    while ap.snapshot().armed and time.monotonic() < deadline:
        gcs.recv("STATUSTEXT", 0.05)  # keep reading, so the texts are not lost in the socket buffer
    snap = ap.snapshot()
    assert snap.mode == Px4Mode.OFFBOARD  # PX4 reverts to the intended mode after the auto-disarm
    assert not snap.failsafe
    start = [t for t in gcs.texts if t.startswith("RTL: start return at")]
    assert start, gcs.texts
    above = float(start[0].split("(")[1].split(" m above")[0])
    assert above <= 8.0  # cone-limited near home (PX4 SIH: 6 m), not RTL_RETURN_ALT = 30 m


def test_gps_loss_in_flight_lands(autopilot_factory, gcs, until):
    ap = autopilot_factory(speedup=5.0)
    stream = _airborne_in_offboard(ap, gcs, until)
    ap.faults.gps_lost = True
    assert until(lambda: ap.snapshot().mode == Px4Mode.LAND, 3)
    raw = gcs.recv("GPS_RAW_INT", 2.0, lambda m: m.fix_type == 0)
    assert raw is not None
    stream.stop()
    assert until(lambda: not ap.snapshot().armed, 60)


def test_critical_battery_returns_to_launch(autopilot_factory, gcs, until):
    ap = autopilot_factory(speedup=5.0)
    stream = _airborne_in_offboard(ap, gcs, until)
    ap.faults.battery_remaining_override = 0.05
    assert until(lambda: ap.snapshot().mode == Px4Mode.RTL, 3)
    stream.stop()
    battery = gcs.recv("BATTERY_STATUS", 5.0)
    assert battery is not None and battery.battery_remaining == 5


def test_packet_loss_still_lets_a_client_arm(autopilot_factory, gcs, until):
    ap = autopilot_factory(speedup=4.0)
    ap.faults.packet_loss_in = 0.3
    gcs.wait_heartbeat()
    gcs.wait_ready()
    for _ in range(10):  # a client retries, as MAVSDK does (3 tries of 0.5 s)
        if gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, wait_s=0.3) == [0]:
            break
    assert ap.snapshot().armed
    assert ap._endpoints[0].link.stats.dropped_in >= 0
