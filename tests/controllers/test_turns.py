"""Turns: the estimator tells a turn from the gait's sway, and the MPC's reference orbits round the VIP.

Why these matter: the sway's turn rate, times the follow distance, was most of the drone's
jerk on a straight walk, and in a U-turn a reference placed straight behind the VIP jumped
round the circle faster than the drone could follow (behind angle 112 deg on the PX4 walk).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from controllers.follower import Follower, FollowerConfig
from controllers.mpc import MpcFollower, MpcProblemInput
from controllers.vip_estimator import VipEstimator, VipEstimatorConfig
from sitl.evaluation import FixStream, follow_metrics, run_closed_loop
from sitl.walker import Turn, Walk, Walker, px4_followme_walk


def _follow(walker: Walker, estimator: VipEstimator, rate_hz: float, seconds: float, noise_m: float = 0.0, seed: int = 3):
    """Feed the walker's fixes at ``rate_hz`` for ``seconds``; rows of (t, true heading, estimate, turning)."""
    rng = np.random.default_rng(seed)
    rows, next_fix, t = [], 0.0, 0.0
    while t < seconds:
        ws = walker.state
        if t >= next_fix - 1e-9:
            next_fix = t + 1.0 / rate_hz
            estimator.add_fix(t, ws.position_ned_m + np.append(rng.normal(0.0, noise_m, 2), 0.0))
        estimator.advance_heading(t)
        est = estimator.estimate(t)
        if est is not None:
            rows.append((t, ws.heading_rad, est, estimator.turning))
        walker.step(0.02)
        t += 0.02
    return rows


def test_the_gait_s_sway_reports_no_turn_rate_on_a_straight_walk():
    rates = {}
    for sigmas in (3.0, 0.0):
        est = VipEstimator(VipEstimatorConfig(turn_detect_sigmas=sigmas))
        rows = _follow(Walker([Walk(40.0, 1.3)], seed=0), est, 10.0, 25.0)
        rates[sigmas] = max(abs(r[2].turn_rate_rad_s) for r in rows if r[0] > 5.0)
        assert not any(r[3] for r in rows if r[0] > 5.0)  # no turn seen in the sway
    assert rates[0.0] > 0.08  # one filter passes the sway's rate on
    assert rates[3.0] < 0.01


def test_a_turn_is_seen_within_a_second_and_followed_closer():
    legs = [Walk(15.0, 1.2), Turn(90.0, 45.0, 1.2), Walk(10.0, 1.2)]
    lag_at_end = {}
    for sigmas in (3.0, 0.0):
        est = VipEstimator(VipEstimatorConfig(turn_detect_sigmas=sigmas))
        rows = _follow(Walker(legs, seed=0), est, 10.0, 25.0)
        t_turn = next(r[0] for r in rows if abs(r[1]) > 1e-6)
        t_end = next(r[0] for r in rows if r[1] >= math.radians(90.0) - 1e-6)
        if sigmas > 0:
            t_seen = next(r[0] for r in rows if r[3])
            assert t_turn < t_seen < t_turn + 0.8  # 0.52 s here: the velocity lags, and the gap must pass 6 deg
        end = next(r for r in rows if r[0] >= t_end)
        lag_at_end[sigmas] = abs(math.degrees(math.remainder(end[1] - end[2].heading_rad, 2 * math.pi)))
    assert lag_at_end[3.0] < lag_at_end[0.0] - 10.0


@pytest.mark.parametrize("rate_hz, noise_m", [(1.0, 0.0), (10.0, 1.0)])
def test_sparse_or_noisy_fixes_keep_the_single_filter(rate_hz, noise_m):
    est = VipEstimator()
    rows = _follow(Walker([Walk(40.0, 1.3)], seed=0), est, rate_hz, 25.0, noise_m)
    assert not est.detects_turns
    assert not any(r[3] for r in rows)


def _u_turned(orbit_speed_m_s: float | None) -> tuple[np.ndarray, np.ndarray]:
    """One plan for a drone left 120 deg round from behind a VIP who has just turned south."""
    follower = Follower(FollowerConfig(target_distance_m=5.0, target_height_m=5.0))
    mpc = MpcFollower(follower.mpc.config)
    start = 5.0 * np.array([math.cos(math.radians(120.0)), math.sin(math.radians(120.0)), 0.0]) + np.array([0.0, 0.0, -5.0])
    inp = MpcProblemInput(
        time_s=0.0, position_ned_m=start, velocity_ned_m_s=np.zeros(3), acceleration_ned_m_s2=np.zeros(3), yaw_rad=0.0,
        yaw_rate_rad_s=0.0, vip_position_ned_m=np.zeros(3), vip_velocity_ned_m_s=np.array([-1.2, 0.0, 0.0]),
        vip_heading_rad=math.pi, vip_height_m=1.7, target_distance_m=5.0, target_height_above_head_m=3.3,
        band=follower.nominal_band, max_orbit_speed_m_s=orbit_speed_m_s)
    for _ in range(3):  # re-linearised about its own plan, as in the loop
        plan = mpc.solve(inp)
    assert plan.status == "solved"
    vip = np.array([[-1.2 * plan._step_s * k, 0.0] for k in range(len(plan.positions_ned_m))])
    return plan.positions_ned_m[:, :2] - vip, plan.positions_ned_m


def test_the_orbit_reference_swings_the_plan_round_the_vip_without_cutting_in():
    rel_orbit, _ = _u_turned(4.0)
    rel_plain, plain = _u_turned(None)
    def swing_deg(rel: np.ndarray) -> float:  # how far the plan gets round towards behind (north)
        return 120.0 - math.degrees(math.atan2(rel[-1, 1], rel[-1, 0]))
    assert swing_deg(rel_orbit) > 1.3 * swing_deg(rel_plain)
    assert np.linalg.norm(rel_orbit, axis=1).min() > 3.9
    for bad in (math.nan, -1.0, 0.0):  # refused: the plain reference
        _, positions = _u_turned(bad)
        assert np.allclose(positions, plain, atol=1e-6)


def test_on_the_px4_walk_the_drone_gets_round_the_u_turn_sooner():
    cfg = FollowerConfig(target_distance_m=5.0, target_height_m=5.0)
    legs = px4_followme_walk()
    runs = {}
    for orbit in (4.0, None):
        config = FollowerConfig(target_distance_m=5.0, target_height_m=5.0, orbit_speed_m_s=orbit)
        runs[orbit] = follow_metrics(run_closed_loop("mpc", legs, seed=0, config=config), legs, config=cfg)
    assert runs[4.0]["behind_angle_max_deg"] < runs[None]["behind_angle_max_deg"] - 5.0
    assert runs[4.0]["behind_angle_rms_deg"] < runs[None]["behind_angle_rms_deg"]
    assert runs[4.0]["distance_min_m"] > runs[None]["distance_min_m"]  # the plain reference cuts inside
    assert runs[4.0]["jerk_rms_m_s3"] < 0.75 and runs[4.0]["vip_in_image_share"] >= 0.99


def test_half_a_turn_away_the_orbit_keeps_going_the_way_it_went():
    from controllers.mpc import _orbit_headings

    # the drone 170 deg round from behind a VIP heading north; the VIP turns right (+)
    start = 5.0 * np.array([math.cos(math.radians(-10.0)), math.sin(math.radians(-10.0)), 0.0])
    inp = MpcProblemInput(
        time_s=0.0, position_ned_m=start, velocity_ned_m_s=np.zeros(3), acceleration_ned_m_s2=np.zeros(3), yaw_rad=0.0,
        yaw_rate_rad_s=0.0, vip_position_ned_m=np.zeros(3), vip_velocity_ned_m_s=np.array([1.2, 0.0, 0.0]), vip_heading_rad=0.0,
        vip_height_m=1.7, target_distance_m=5.0, target_height_above_head_m=3.3, vip_turn_rate_rad_s=0.5, max_orbit_speed_m_s=4.0)
    t_k = 0.1 * np.arange(1, 21)
    psi = np.zeros(20)
    heading0 = math.radians(170.0)  # the heading the drone is behind now
    for previous, way in ((0.0, 1.0), (-1.0, -1.0), (1.0, 1.0)):
        psi_k, rate_k, sign = _orbit_headings(inp, psi, np.zeros(20), t_k, previous)
        assert sign == way
        assert math.copysign(1.0, psi_k[-1] - heading0) == way  # swung that way round, at the orbit's rate
        assert abs(rate_k[0]) == pytest.approx(4.0 / 5.0)


def _u_turn_lag_deg(config: VipEstimatorConfig, noise_m: float = 0.0) -> tuple[float, VipEstimator]:
    """The heading's RMS lag behind a walking U-turn seen through 1 Hz fixes (over 5 s from its start)."""
    legs = [Walk(15.0, 1.3), Turn(180.0, 60.0, 1.2), Walk(15.0, 1.3)]
    est = VipEstimator(config)
    rows = _follow(Walker(legs, seed=0), est, 1.0, 30.0, noise_m)
    t_turn = next(r[0] for r in rows if abs(r[1]) > 1e-6)
    lags = [math.degrees(math.remainder(r[1] - r[2].heading_rad, 2 * math.pi)) for r in rows if t_turn <= r[0] < t_turn + 5.0]
    return float(np.sqrt(np.mean(np.square(lags)))), est


def test_clean_1_hz_fixes_lead_the_heading_round_a_turn():
    """Between fixes a second apart the heading is led on at the fix-to-fix turn rate: a U-turn
    is trailed less (RMS over its 5 s here 61 -> 52 deg), a straight walk is not bent."""
    lead, est = _u_turn_lag_deg(VipEstimatorConfig())
    plain, _ = _u_turn_lag_deg(VipEstimatorConfig(sparse_turn_lead_max_s=0.0))
    assert est.clean_sparse_fixes  # measured within the 12 s before the turn
    assert lead < plain - 5.0, (lead, plain)
    rows = _follow(Walker([Walk(40.0, 1.3)], seed=0), VipEstimator(), 1.0, 25.0)
    assert max(abs(math.degrees(r[2].heading_rad)) for r in rows if r[0] > 5.0) < 3.0


def test_noisy_1_hz_fixes_lead_nothing():
    """1 m of noise turns the fix-to-fix velocity by tens of degrees: that is no turn to lead."""
    led, est = _u_turn_lag_deg(VipEstimatorConfig(), noise_m=1.0)
    plain, _ = _u_turn_lag_deg(VipEstimatorConfig(sparse_turn_lead_max_s=0.0), noise_m=1.0)
    assert not est.clean_sparse_fixes
    assert led == pytest.approx(plain)


def test_on_1_hz_fixes_the_drone_swings_round_as_px4_does_and_smoother():
    """PX4's walk with FOLLOW_TARGET at 1 Hz (MAVSDK's follow_me rate).  With the sparse-fix
    tuning (SparseFixTuning and the estimator's lead), at the bench's fix phase the behind
    angle is PX4's (19 / 104 deg in px4-facts.md, a rounded figure; 18.8 / 101 here) and the
    jerk, distance and time back still beat PX4's 1 Hz column.  With the fixes half a second
    off the bench's (FixStream.phase_s 0.5) the drone still swings round sooner and comes no closer
    (behind 21.9 / 122 -> 20.2 / 110 deg, minimum distance 3.09 -> 3.20 m)."""
    legs = px4_followme_walk()
    runs = {}
    for phase in (0.0, 0.5):
        for tuned in (True, False):
            config = FollowerConfig(target_distance_m=5.0, target_height_m=5.0) if tuned else FollowerConfig(
                target_distance_m=5.0, target_height_m=5.0, sparse_fix_tuning=None,
                estimator=VipEstimatorConfig(sparse_turn_lead_max_s=0.0))
            log = run_closed_loop("mpc", legs, seed=0, config=config, fixes=FixStream(rate_hz=1.0, phase_s=phase))
            runs[phase, tuned] = follow_metrics(log, legs, config=config)
    for phase in (0.0, 0.5):
        m, plain = runs[phase, True], runs[phase, False]
        assert m["behind_angle_rms_deg"] < plain["behind_angle_rms_deg"] - 1.0, (phase, m, plain)
        assert m["behind_angle_max_deg"] < plain["behind_angle_max_deg"] - 5.0, (phase, m, plain)
        assert m["distance_min_m"] > plain["distance_min_m"] - 0.05 and m["vip_in_image_share"] >= 0.99
    m = runs[0.0, True]
    assert m["behind_angle_rms_deg"] < 19.5 and m["behind_angle_max_deg"] < 104.0
    assert m["jerk_rms_m_s3"] < 0.8 and m["jerk_peak_m_s3"] < 3.3 and m["yaw_error_max_deg"] < 29.0
    assert m["distance_min_m"] > 3.4 and m["distance_max_m"] < 7.5 and m["distance_rms_m"] < 0.59
    assert m["time_back_after_turn_s"] < 7.2
