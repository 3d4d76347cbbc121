"""Ruckig setpoint stream: limits checked numerically on the 50 Hz output."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controllers.smoothing import MotionLimits, SetpointSmoother, follower_limits

DT = 0.02


def _stream(smoother: SetpointSmoother, n: int, retarget) -> dict[str, np.ndarray]:
    rows = []
    for i in range(n):
        retarget(i)
        sp = smoother.step()
        rows.append((sp.position_ned_m, sp.velocity_ned_m_s, sp.acceleration_ned_m_s2, sp.yaw_rad, sp.yaw_rate_rad_s))
    p, v, a, y, yr = (np.array(x) for x in zip(*rows))
    return {"p": p, "v": v, "a": a, "yaw": y, "yaw_rate": yr}


def _assert_within(s: dict[str, np.ndarray], lim: MotionLimits, tol: float = 1e-9) -> None:
    v, a = s["v"], s["a"]
    j = np.diff(a, axis=0) / DT
    assert np.linalg.norm(v[:, :2], axis=1).max() <= lim.max_speed_xy_m_s + tol
    assert v[:, 2].max() <= lim.max_speed_down_m_s + tol and -v[:, 2].max() <= lim.max_speed_up_m_s + tol
    assert np.linalg.norm(a[:, :2], axis=1).max() <= lim.max_accel_xy_m_s2 + tol
    assert a[:, 2].max() <= lim.max_accel_down_m_s2 + tol and (-a[:, 2]).max() <= lim.max_accel_up_m_s2 + tol
    assert np.linalg.norm(j[:, :2], axis=1).max() <= lim.max_jerk_xy_m_s3 + 1e-6
    assert np.abs(j[:, 2]).max() <= lim.max_jerk_z_m_s3 + 1e-6
    assert np.abs(s["yaw_rate"]).max() <= lim.max_yaw_rate_rad_s + tol
    yaw_acc = np.diff(s["yaw_rate"]) / DT
    assert np.abs(yaw_acc).max() <= lim.max_yaw_accel_rad_s2 + 1e-6
    # the stream is self-consistent: positions integrate the velocities
    assert np.abs(np.diff(s["p"], axis=0) / DT - 0.5 * (v[1:] + v[:-1])).max() < 1e-3


@pytest.mark.parametrize("limits", [MotionLimits(), follower_limits(MotionLimits())])
def test_random_targets_never_exceed_velocity_acceleration_or_jerk(limits):
    sm = SetpointSmoother(limits, DT)
    sm.reset(0.0, np.zeros(3), np.zeros(3), np.zeros(3), 0.0)
    rng = np.random.default_rng(3)

    def retarget(i):
        if i % 5 == 0:  # a new MPC target every 100 ms, some wildly out of reach
            sm.set_target(rng.uniform(-30, 30, 3), rng.uniform(-6, 6, 3), rng.uniform(-4, 4, 3),
                          rng.uniform(-6, 6), rng.uniform(-2, 2), arrive_in_s=0.1 if i % 10 else None)

    s = _stream(sm, 4000, retarget)
    _assert_within(s, limits)
    assert all(np.all(np.isfinite(x)) for x in s.values())


def test_a_static_target_is_reached_and_held():
    lim = follower_limits(MotionLimits())
    sm = SetpointSmoother(lim, DT)
    sm.reset(0.0, np.array([0.0, 0.0, -5.0]), np.zeros(3), np.zeros(3), 0.0)
    goal = np.array([6.0, -3.0, -7.0])
    sm.set_target(goal, np.zeros(3), np.zeros(3), math.radians(90.0))
    s = _stream(sm, 1500, lambda i: None)
    assert s["p"][-1] == pytest.approx(goal, abs=1e-6)
    assert np.linalg.norm(s["v"][-1]) < 1e-6
    assert s["yaw"][-1] == pytest.approx(math.radians(90.0), abs=1e-3)
    _assert_within(s, lim)


def test_yaw_takes_the_short_way_across_pi():
    sm = SetpointSmoother(MotionLimits(), DT)
    sm.reset(0.0, np.zeros(3), np.zeros(3), np.zeros(3), math.radians(170.0))
    sm.set_target(np.zeros(3), np.zeros(3), np.zeros(3), math.radians(-170.0))
    s = _stream(sm, 500, lambda i: None)
    assert np.all(s["yaw_rate"] >= -1e-9)  # turned through 180, not back through 0
    assert abs(math.remainder(s["yaw"][-1] - math.radians(-170.0), 2 * math.pi)) < 1e-3
    assert np.all(np.abs(s["yaw"]) <= math.pi + 1e-12)


def test_non_finite_targets_are_refused_and_the_stream_stays_finite():
    sm = SetpointSmoother(MotionLimits(), DT)
    sm.reset(0.0, np.zeros(3), np.array([1.0, 0.0, 0.0]), np.zeros(3), 0.0)
    assert sm.set_target(np.array([np.nan, 0, 0]), np.zeros(3), np.zeros(3), 0.0) is False
    assert sm.set_target(np.zeros(3), np.zeros(3), np.zeros(3), float("inf")) is False
    s = _stream(sm, 100, lambda i: None)
    assert all(np.all(np.isfinite(x)) for x in s.values())
    with pytest.raises(ValueError, match="non-finite"):
        sm.reset(0.0, np.array([np.nan, 0, 0]), np.zeros(3), np.zeros(3), 0.0)


def test_limits_come_from_px4_parameters():
    from sitl.simulated_vehicle import SimulatedVehicle

    by_name = MotionLimits.from_px4({"MPC_XY_VEL_MAX": 8.0, "MPC_ACC_HOR": 2.5, "MPC_JERK_AUTO": 3.0,
                                     "MPC_Z_VEL_MAX_UP": 2.0, "MPC_Z_VEL_MAX_DN": 1.0, "MPC_ACC_UP_MAX": 3.0,
                                     "MPC_ACC_DOWN_MAX": 2.0, "MPC_YAWRAUTO_MAX": 45.0, "MPC_YAWRAUTO_ACC": 30.0})
    assert by_name.max_speed_xy_m_s == 8.0 and by_name.max_jerk_xy_m_s3 == 3.0
    assert by_name.max_yaw_rate_rad_s == pytest.approx(math.radians(45.0))
    veh = SimulatedVehicle(seed=0)
    lim = MotionLimits.from_px4(veh.params)
    assert lim.max_speed_xy_m_s == veh.params.mpc_xy_vel_max_m_s
    assert lim.max_accel_xy_m_s2 == veh.params.mpc_acc_hor_m_s2
    assert lim.max_jerk_xy_m_s3 == veh.params.mpc_jerk_auto_m_s3
    capped = follower_limits(lim, max_speed_xy_m_s=4.0, max_jerk_xy_m_s3=2.0)
    assert capped.max_speed_xy_m_s == 4.0 and capped.max_jerk_xy_m_s3 == 2.0
    assert capped.max_accel_xy_m_s2 <= lim.max_accel_xy_m_s2
    with pytest.raises(ValueError, match="positive"):
        MotionLimits(max_jerk_xy_m_s3=float("nan"))


def test_a_reachable_sample_is_reached_exactly_without_bang_bang_jerk():
    """Aimed one period ahead at samples of a constant-jerk trajectory, the stream *is* that
    trajectory: jerk equal to the plan's, not Ruckig's time-optimal +-limit profile."""
    lim = MotionLimits()
    sm = SetpointSmoother(lim, DT)
    sm.reset(0.0, np.zeros(3), np.zeros(3), np.zeros(3), 0.0)
    jerk = np.array([0.8, -0.5, 0.0])
    rows = []
    for i in range(1, 60):
        t = i * DT
        sm.set_target(jerk * t**3 / 6, jerk * t**2 / 2, jerk * t, 0.0, arrive_in_s=DT)
        rows.append(sm.step().acceleration_ned_m_s2)
    measured = np.diff(np.array(rows), axis=0) / DT
    assert np.allclose(measured, jerk, atol=1e-6)


def test_one_target_with_a_duration_is_reached_on_time():
    """Ruckig re-plans every period; the minimum duration counts down so the target is reached
    when asked (not chased for ever at ``arrive_in_s`` away)."""
    sm = SetpointSmoother(MotionLimits(), DT)
    sm.reset(0.0, np.zeros(3), np.zeros(3), np.zeros(3), 0.0)
    sm.set_target(np.array([2.0, 0.0, 0.0]), np.zeros(3), np.zeros(3), 0.0, arrive_in_s=3.0)
    positions = [sm.step().position_ned_m[0] for _ in range(200)]
    arrived = next(i for i, x in enumerate(positions) if abs(x - 2.0) < 1e-6)
    assert abs((arrived + 1) * DT - 3.0) <= 2 * DT
