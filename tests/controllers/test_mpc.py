"""The CasADi/OSQP follower MPC: constraints, recovery, fallbacks, finiteness."""

from __future__ import annotations

import asyncio
import math
import os
import signal
import threading
import time

import numpy as np
import pytest

from controllers.geometry import VipModel, derive_band
from controllers.mpc import (
    KeepOutCircle,
    MpcConfig,
    MpcFollower,
    MpcProblemInput,
    predict_vip_path,
)
from perception.camera import CameraModel

BAND = derive_band(CameraModel(), VipModel())
TARGET = BAND.largest_margin_point()
CFG = MpcConfig(weight_slack_l1=50.0, weight_slack_l2=50.0, osqp_eps=1e-3)


@pytest.fixture(scope="module")
def mpc() -> MpcFollower:
    return MpcFollower(CFG)


def _input(t, p, v, a, yaw, vip_p, vip_v, heading, obstacles=()):
    return MpcProblemInput(
        time_s=t, position_ned_m=np.asarray(p, float), velocity_ned_m_s=np.asarray(v, float),
        acceleration_ned_m_s2=np.asarray(a, float), yaw_rad=yaw, yaw_rate_rad_s=0.0,
        vip_position_ned_m=np.asarray(vip_p, float), vip_velocity_ned_m_s=np.asarray(vip_v, float),
        vip_heading_rad=heading, vip_height_m=1.7, target_distance_m=TARGET.distance_m,
        target_height_above_head_m=TARGET.height_above_head_m, band=BAND, obstacles=list(obstacles),
    )


def _check_limits(plan, cfg: MpcConfig, tol: float = 2e-2) -> None:
    v, a, j = plan.velocities_ned_m_s[1:], plan.accelerations_ned_m_s2[1:], plan.jerks_ned_m_s3
    assert np.all(np.linalg.norm(v[:, :2], axis=1) <= cfg.max_speed_xy_m_s + tol)
    assert np.all(v[:, 2] <= cfg.max_speed_down_m_s + tol) and np.all(v[:, 2] >= -cfg.max_speed_up_m_s - tol)
    # horizontal limits are norms (polygons inside the disc), vertical ones boxes
    assert np.all(np.linalg.norm(a[:, :2], axis=1) <= cfg.max_accel_xy_m_s2 + tol) and np.all(np.abs(a[:, 2]) <= cfg.max_accel_z_m_s2 + tol)
    assert np.all(np.linalg.norm(j[:, :2], axis=1) <= cfg.max_jerk_xy_m_s3 + 1e-6) and np.all(np.abs(j[:, 2]) <= cfg.max_jerk_z_m_s3 + 1e-6)
    assert np.all(np.abs(plan.yaw_rate_rad_s[1:]) <= cfg.max_yaw_rate_rad_s + tol)


def test_random_feasible_instances_satisfy_every_constraint(mpc):
    rng = np.random.default_rng(0)
    for trial in range(25):
        mpc.reset()
        heading = rng.uniform(-math.pi, math.pi)
        speed = rng.uniform(0.0, 1.4)
        h = np.array([math.cos(heading), math.sin(heading)])
        vip_p = np.append(rng.uniform(-50, 50, 2), 0.0)
        vip_v = np.append(speed * h, 0.0)
        # a start inside the band, roughly behind, moving with the VIP
        d0 = TARGET.distance_m + rng.uniform(-1.0, 1.0)
        hp0 = TARGET.height_above_head_m + rng.uniform(-0.8, 0.8)
        lateral = rng.uniform(-0.5, 0.5)
        p0 = np.append(vip_p[:2] - d0 * h + lateral * np.array([-h[1], h[0]]), -(1.7 + hp0))
        yaw0 = heading + rng.uniform(-0.2, 0.2)
        obstacle = KeepOutCircle(*(vip_p[:2] - 2.5 * h + 3.0 * np.array([-h[1], h[0]])), 1.0)
        plan = mpc.solve(_input(0.0, p0, vip_v * 0.8, np.zeros(3), yaw0, vip_p, vip_v, heading, [obstacle]))
        assert plan.status == "solved", plan.message
        assert max(plan.max_slack.values()) < 0.05, plan.max_slack
        _check_limits(plan, CFG)
        for k in range(1, len(plan.positions_ned_m)):
            p = plan.positions_ned_m[k]
            vip_k = vip_p + vip_v * k * CFG.step_s
            rng_m = float(np.linalg.norm(p[:2] - vip_k[:2]))
            hp = vip_k[2] - p[2] - 1.7
            assert BAND.margin_m(rng_m, hp) > -0.05, (trial, k, BAND.violated(rng_m, hp))
            assert rng_m >= CFG.vip_keep_out_radius_m - 0.05
            assert np.linalg.norm(p[:2] - [obstacle.north_m, obstacle.east_m]) >= obstacle.radius_m - 0.05
        assert np.all(np.isfinite(plan.positions_ned_m))


def _fly_plan(mpc, start_p, start_v, vip_p, vip_v, heading, seconds, obstacles=()):
    """Ideal tracking of each plan's first step (the MPC's own model), in simulated time."""
    p, v, a, yaw = np.asarray(start_p, float), np.asarray(start_v, float), np.zeros(3), 0.0
    trace = []
    for i in range(int(seconds / CFG.step_s)):
        t = i * CFG.step_s
        plan = mpc.solve(_input(t, p, v, a, yaw, vip_p + vip_v * t, vip_v, heading, obstacles))
        p, v, a, yaw, _ = plan.state_at(t + CFG.step_s)
        trace.append((t, plan, p.copy()))
    return trace


def test_recovers_from_an_infeasible_start(mpc):
    mpc.reset()
    vip_v = np.array([1.2, 0.0, 0.0])
    # inside the keep-out circle, in front of the VIP, too low and too fast
    trace = _fly_plan(mpc, [0.5, 0.5, -1.9], [-6.0, 3.0, 0.0], np.zeros(3), vip_v, 0.0, 15.0)
    first = trace[0][1]
    assert first.status in ("solved", "solved_inaccurate")
    assert first.max_slack["band_m"] > 0.1 and first.max_slack["speed_m_s"] > 0.1
    assert all(np.all(np.isfinite(pl.positions_ned_m)) for _, pl, _ in trace)
    t_end, last, p_end = trace[-1]
    assert max(last.max_slack.values()) < 0.05
    vip_end = vip_v * t_end
    assert np.linalg.norm(p_end[:2] - vip_end[:2]) == pytest.approx(TARGET.distance_m, abs=0.5)
    assert BAND.contains(float(np.linalg.norm(p_end[:2] - vip_end[:2])), vip_end[2] - p_end[2] - 1.7)


def test_keep_out_circle_is_avoided_in_closed_loop(mpc):
    mpc.reset()
    vip_v = np.array([1.0, 0.0, 0.0])
    # the drone starts 14 m behind; an obstacle sits on the straight way to the follow point
    obstacle = KeepOutCircle(north_m=-6.0, east_m=0.0, radius_m=1.5)
    trace = _fly_plan(mpc, [-14.0, 0.2, -5.0], [0.0, 0.0, 0.0], np.zeros(3), vip_v, 0.0, 12.0, [obstacle])
    dists = [np.linalg.norm(p[:2] - [obstacle.north_m, obstacle.east_m]) for _, _, p in trace]
    assert min(dists) >= obstacle.radius_m - 0.1
    # and it still gets to the follow point
    t_end, _, p_end = trace[-1]
    assert np.linalg.norm(p_end[:2] - (vip_v[:2] * t_end - [TARGET.distance_m, 0.0])) < 1.0


def test_non_finite_vip_gives_a_finite_brake_command(mpc):
    mpc.reset()
    plan = mpc.solve(_input(0.0, [-5, 0, -5], [1, 0, 0], [0, 0, 0], 0.0, [0, 0, 0], [1, 0, 0], 0.0))
    assert plan.status == "solved"
    bad = mpc.solve(_input(0.1, [-5, 0, -5], [1, 0, 0], [0, 0, 0], 0.0, [np.nan, 0, 0], [1, 0, 0], 0.0))
    assert bad.status == "invalid_input" and bad.is_fallback
    for arr in (bad.positions_ned_m, bad.velocities_ned_m_s, bad.accelerations_ned_m_s2, bad.yaw_rad):
        assert np.all(np.isfinite(arr))
    assert np.linalg.norm(bad.velocities_ned_m_s[-1]) < np.linalg.norm(bad.velocities_ned_m_s[0])  # braking


@pytest.mark.parametrize("field", ["vip_turn_rate_rad_s", "vip_speed_change_m_s2"])
def test_a_non_finite_vip_turn_rate_or_speed_change_is_refused_too(mpc, field):
    from dataclasses import replace

    mpc.reset()
    good = _input(0.0, [-5, 0, -5], [1, 0, 0], [0, 0, 0], 0.0, [0, 0, 0], [1, 0, 0], 0.0)
    assert mpc.solve(good).status == "solved"
    for value in (math.nan, math.inf):
        bad = mpc.solve(replace(good, time_s=0.1, **{field: value}))  # reached OSQP as NaN bounds before
        assert bad.status == "invalid_input"
        assert all(np.all(np.isfinite(a)) for a in (bad.positions_ned_m, bad.velocities_ned_m_s, bad.accelerations_ned_m_s2))


def test_non_finite_state_uses_the_last_plan_or_refuses(mpc):
    mpc.reset()
    with pytest.raises(ValueError, match="finite vehicle state"):
        mpc.solve(_input(0.0, [np.nan, 0, -5], [0, 0, 0], [0, 0, 0], 0.0, [0, 0, 0], [1, 0, 0], 0.0))
    mpc.solve(_input(0.0, [-5, 0, -5], [0, 0, 0], [0, 0, 0], 0.0, [0, 0, 0], [1, 0, 0], 0.0))
    bad = mpc.solve(_input(0.1, [np.inf, 0, -5], [0, 0, 0], [0, 0, 0], 0.0, [0, 0, 0], [1, 0, 0], 0.0))
    assert bad.status == "invalid_input"
    assert np.all(np.isfinite(bad.positions_ned_m))


def test_solver_failure_falls_back_and_is_reported():
    starved = MpcFollower(MpcConfig(osqp_max_iter=1, weight_slack_l1=50.0, weight_slack_l2=50.0))
    plans = [starved.solve(_input(0.1 * i, [-12, 3, -3], [0, 0, 0], [0, 0, 0], 0.0, [0, 0, 0], [1.2, 0, 0], 0.0))
             for i in range(3)]
    assert any(p.is_fallback for p in plans)
    for p in plans:
        assert np.all(np.isfinite(p.positions_ned_m)) and np.all(np.isfinite(p.accelerations_ned_m_s2))
        if p.is_fallback:
            assert "OSQP" in p.message
    assert starved.fallback_count >= 1


def test_yaw_plan_turns_towards_the_vip(mpc):
    mpc.reset()
    plan = mpc.solve(_input(0.0, [-6, 3, -5], [0, 0, 0], [0, 0, 0], math.radians(90.0), [0, 0, 0], [0, 0, 0], 0.0))
    bearing = math.atan2(0 - 3, 0 + 6)
    assert abs(math.remainder(plan.yaw_rad[-1] - bearing, 2 * math.pi)) < abs(math.remainder(math.radians(90) - bearing, 2 * math.pi))


def test_the_vip_prediction_carries_a_speed_change_on_for_a_while_and_never_backwards():
    t = np.arange(1, 21) * 0.1
    pos, vel, _psi = predict_vip_path(np.zeros(3), np.array([1.2, 0.0, 0.0]), 0.0, 0.0, t, math.radians(45), -0.8, 0.5)
    speed = np.linalg.norm(vel[:, :2], axis=1)
    assert speed[t <= 0.5] == pytest.approx(1.2 - 0.8 * t[t <= 0.5])
    assert np.all(speed[t > 0.5] == pytest.approx(0.8))  # held after 0.5 s
    assert pos[-1, 0] == pytest.approx(1.2 * 0.5 - 0.4 * 0.25 + 0.8 * 1.5, abs=1e-9)  # exact for a piecewise-linear speed
    _pos, vel, _psi = predict_vip_path(np.zeros(3), np.array([0.0, 0.5, 0.0]), 0.0, 0.0, t, math.radians(45), -1.5, 1.0)
    assert np.all(vel[:, 1] >= 0.0) and vel[-1, 1] == 0.0  # stops, never walks backwards
    _pos, vel, _psi = predict_vip_path(np.zeros(3), np.array([1.0, 0.0, 0.0]), 0.0, 0.0, t, math.radians(45), -0.8, 0.0)
    assert np.allclose(vel[:, 0], 1.0)  # switched off


def test_a_ctrl_c_during_a_solve_reaches_the_programs_handler(mpc):
    """OSQP catches SIGINT for the length of a solve and stops with an error; the follower must
    pass the signal on (the walk's handler holds and lands) and take its fallback plan, not raise.

    Checked solve by solve: after each solve the event loop runs the handler, and one the solver
    reports interrupted must have reached it.  Two Ctrl-Cs inside one solve reach the program as one
    (OSQP's flag is set twice, one signal is passed on; one Ctrl-C is all the walk needs), so the
    count of handled signals is not the count sent: on a loaded CI machine the solves are slower and
    that happened.  Rounds go on until signals have landed inside solves (timing, not the code)."""
    handled: list[int] = []
    interrupted = 0

    async def one_round(sent: int) -> None:
        nonlocal interrupted
        asyncio.get_running_loop().add_signal_handler(signal.SIGINT, lambda: handled.append(1))
        done = threading.Event()

        def ctrl_c() -> None:
            pause = np.random.default_rng(len(handled))  # jittered: never in step with the solve loop
            for _ in range(sent):
                time.sleep(float(pause.uniform(0.005, 0.02)))
                os.kill(os.getpid(), signal.SIGINT)
            done.set()

        threading.Thread(target=ctrl_c, daemon=True).start()
        try:
            while not done.is_set():
                mpc.reset()  # cold solves: the longest, so most signals land inside OSQP
                await asyncio.sleep(0)  # signals that came between solves reach the handler first
                await asyncio.sleep(0)
                before = len(handled)
                message = mpc.solve(_input(0.0, [-6.0, 0.0, -7.0], [0.0, 0.0, 0.0], np.zeros(3), 0.0,
                                           [0.0, 0.0, 0.0], [1.2, 0.0, 0.0], 0.0)).message
                if "interrupted" in message:
                    interrupted += 1
                    await asyncio.sleep(0.005)  # the loop reads the signal's wake-up and runs the handler
                    assert len(handled) > before, f"an interrupted solve did not pass the signal on: {message}"
        finally:  # every signal sent and handled before the handler goes (else one ends pytest)
            done.wait(5.0)
            await asyncio.sleep(0.05)  # the handler runs from the event loop
            asyncio.get_running_loop().remove_signal_handler(signal.SIGINT)

    sent = 0
    for _ in range(10):
        asyncio.run(one_round(30))
        sent += 30
        if interrupted >= 3:
            break
    assert interrupted >= 3, "hardly a signal landed inside a solve: the test did not test"
    assert interrupted <= len(handled) <= sent
