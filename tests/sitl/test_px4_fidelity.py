"""The mock's timelines against the flights recorded on real PX4 SITL (SIH), px4-sih-traces/SUMMARY.md.

Times are simulated seconds, read from the mock while a pymavlink client
commands it over UDP; tolerances cover PX4's own run-to-run scatter
(±0.2-0.5 s) and our model's simplifications.
"""

from __future__ import annotations

import math
import threading
import time

import pytest
from pymavlink import mavutil

from flightstack.px4_modes import Px4Mode

M = mavutil.mavlink


class Recorder:
    """Samples the mock's snapshot every few milliseconds of wall time, stamped in simulated time."""

    def __init__(self, ap) -> None:
        self.ap = ap
        self.samples = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            self.samples.append(self.ap.snapshot())
            time.sleep(0.004)

    def stop(self) -> list:
        self._stop.set()
        self._thread.join()
        return self.samples

    def first(self, predicate, after_s: float = 0.0):
        for s in self.samples:
            if s.time_s >= after_s and predicate(s):
                return s.time_s
        return math.nan


@pytest.mark.timeout(300)
def test_takeoff_and_landing_timeline_matches_px4_sih(autopilot_factory, gcs, until):
    # Wall limits are generous: a starved CI machine slows the mock's simulated time down
    # (lockstep-like), and every figure here is in simulated time.
    ap = autopilot_factory(speedup=4.0, estimator_noise_m=0.0)
    gcs.wait_heartbeat()
    gcs.wait_ready()
    rec = Recorder(ap)
    # Commands are time-stamped when sent: the ACK wait below lasts longer than the reaction.
    t_arm = ap.snapshot().time_s
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, wait_s=0.3)[:1] == [0]
    t_takeoff = ap.snapshot().time_s
    assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan, wait_s=0.3)[:1] == [0]
    until(lambda: ap.snapshot().time_s >= t_takeoff + 14.5, 120, 0.05)
    t_land = ap.snapshot().time_s
    assert gcs.command(M.MAV_CMD_NAV_LAND, wait_s=0.3)[:1] == [0]
    # wait on the recorder's own samples: stopping it when the snapshot shows the disarm could
    # end the record one sample before it (a CI failure)
    until(lambda: rec.samples and not rec.samples[-1].armed, 120, 0.05)
    samples = rec.stop()
    assert not samples[-1].armed, f"still armed {samples[-1].time_s - t_land:.1f} s after LAND (sim lag {ap.sim_lag_s:.1f} s)"

    detected = rec.first(lambda s: s.landed_state == 3, t_arm) - t_takeoff
    liftoff = rec.first(lambda s: -s.position_ned_m[2] > 0.05, t_takeoff) - t_takeoff
    to_hold = rec.first(lambda s: s.mode == Px4Mode.LOITER, t_takeoff + 0.5) - t_takeoff
    hold_height = -[s for s in samples if s.time_s >= t_takeoff + to_hold][0].position_ned_m[2]
    peak = max(-s.position_ned_m[2] for s in samples if t_takeoff < s.time_s < t_land)
    reach95 = rec.first(lambda s: -s.position_ned_m[2] >= 0.95 * 2.5, t_takeoff) - t_takeoff  # above the ground, as GT
    touchdown = rec.first(lambda s: -s.position_ned_m[2] < 0.02, t_land) - t_land
    on_ground = rec.first(lambda s: s.landed_state == 1, t_land) - t_land
    disarm = rec.first(lambda s: not s.armed, t_land) - t_land

    assert detected == pytest.approx(1.7, abs=0.4)  # SIH: arm -> "Takeoff detected" 1.9 s, NAV_TAKEOFF sent 0.22 s after arm
    assert liftoff == pytest.approx(4.1, abs=0.8)  # MPC_TKO_RAMP_T ramp before liftoff
    assert to_hold == pytest.approx(6.6, abs=1.2)  # AUTO.TAKEOFF -> AUTO.LOITER while climbing
    # ... once within NAV_MC_ALT_RAD (0.8 m) of MIS_TAKEOFF_ALT (mission_block.cpp): 1.70-1.72 m above the ground on
    # PX4 v1.17 SITL; the SIH trace's "~2.2 m" is LOCAL_POSITION_NED -z with its ground at z = -0.52 m, i.e. 1.71 m
    assert hold_height == pytest.approx(1.7, abs=0.3)
    assert 2.3 <= peak <= 3.0  # live PX4 v1.17 SITL 2.35-2.47 m (estimate); SIH trace 2.74 m (estimate), 2.92 m GT
    assert 6.5 <= reach95 <= 12.0  # PX4 SIH 10.9 s; our climb converges faster (docs/sitl.md)
    assert touchdown == pytest.approx(5.6, abs=1.2)
    assert on_ground == pytest.approx(9.3, abs=1.2)
    assert disarm - on_ground == pytest.approx(2.0, abs=0.3)  # COM_DISARM_LAND


@pytest.mark.timeout(240)
def test_offboard_position_step_response_matches_px4_sih(autopilot_factory, gcs, until):
    ap = autopilot_factory(speedup=3.0, estimator_noise_m=0.0)
    gcs.wait_heartbeat()
    gcs.wait_ready()
    stop = threading.Event()
    target = [0.0, 0.0, -3.0]

    def stream():
        while not stop.is_set():
            gcs.send_position_setpoint(*target)
            stop.wait(0.05 / 3)

    th = threading.Thread(target=stream, daemon=True)
    th.start()
    try:
        time.sleep(0.2)
        assert gcs.set_mode(6, 0) == [0, 0]
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == [0]
        until(lambda: abs(ap.snapshot().position_ned_m[2] + 3.0) <= 0.1, 90, 0.05)
        t_settle = ap.snapshot().time_s
        until(lambda: ap.snapshot().time_s >= t_settle + 3.0, 60, 0.05)
        rec = Recorder(ap)
        time.sleep(0.05)
        t0 = ap.snapshot().time_s
        target[0] = 5.0
        until(lambda: ap.snapshot().time_s >= t0 + 10.0, 90, 0.05)
        samples = rec.stop()
    finally:
        stop.set()
        th.join()
    north = [(s.time_s - t0, s.position_ned_m[0], math.hypot(*s.velocity_ned_m_s[:2])) for s in samples]
    t10 = next(t for t, n, _ in north if n >= 0.5)
    t90 = next(t for t, n, _ in north if n >= 4.5)
    overshoot = max(n for _, n, _ in north) - 5.0
    peak_speed = max(v for _, _, v in north)
    assert t90 - t10 == pytest.approx(2.05, abs=0.4)  # PX4 SIH: 10-90 % rise 2.05 s
    assert -0.05 <= overshoot <= 0.5  # PX4: 0.20 m
    assert peak_speed == pytest.approx(2.84, abs=0.5)  # PX4: 2.84 m/s
