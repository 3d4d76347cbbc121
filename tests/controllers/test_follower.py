"""The follow loop in closed loop with the simulated PX4 vehicle and a walking VIP (simulated time)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from controllers.follower import (
    APPROACH,
    FOLLOW,
    STOP,
    VIP_LOST,
    Follower,
    FollowerConfig,
    VehicleKinematics,
)
from controllers.smoothing import MotionLimits
from sitl.evaluation import (
    PX4_FOLLOW_ME_10HZ,
    PX4_FOLLOW_ME_NOISY,
    FixStream,
    follow_metrics,
    plot_runs,
    run_closed_loop,
)
from sitl.walker import Stop, Turn, Walk, px4_followme_walk

FIGURES = ["distance_rms_m", "distance_min_m", "distance_max_m", "height_rms_m", "behind_angle_rms_deg",
           "behind_angle_max_deg", "yaw_error_rms_deg", "yaw_error_max_deg", "jerk_rms_m_s3", "jerk_peak_m_s3",
           "time_back_after_turn_s", "in_band_share", "vip_in_image_share"]


def _table(rows: dict[str, dict[str, float]]) -> str:
    names = list(rows)
    lines = [f"{'figure':26s}" + "".join(f"{n:>14s}" for n in names)]
    for f in FIGURES:
        lines.append(f"{f:26s}" + "".join(f"{rows[n].get(f, float('nan')):14.2f}" for n in names))
    return "\n".join(lines)


@pytest.fixture(scope="module")
def walk_runs(tmp_path_factory):
    """The PX4 Follow-Me walk, followed by the MPC follower (band target) and the PD baseline."""
    legs = px4_followme_walk()
    cfg = FollowerConfig()
    mpc = run_closed_loop("mpc", legs, seed=0, config=cfg)
    pd = run_closed_loop("pd", legs, seed=0, config=cfg)
    m_mpc, m_pd = follow_metrics(mpc, legs, config=cfg), follow_metrics(pd, legs, config=cfg)
    out = tmp_path_factory.mktemp("follow")
    plot_runs([mpc, pd], [m_mpc, m_pd], str(out / "closed_loop.png"), "MPC follower vs PD baseline (band target)")
    (out / "closed_loop.json").write_text(json.dumps({"mpc": m_mpc, "pd": m_pd}, indent=2))
    print(f"\nclosed loop, band target d={mpc.target_distance_m:.2f} m h={mpc.target_height_m:.2f} m (figures after 10 s):")
    print(_table({"mpc": m_mpc, "pd (baseline)": m_pd, "px4 10 Hz*": PX4_FOLLOW_ME_10HZ}))
    print("* PX4 Follow-Me on real SITL at 5 m / 5 m (px4-facts.md); PNG and JSON in", out)
    return mpc, pd, m_mpc, m_pd, out


def test_after_settling_the_drone_stays_in_the_band_and_sees_the_vip(walk_runs):
    mpc, _pd, m, _mpd, _out = walk_runs
    assert m["in_band_share"] >= 0.95
    assert m["vip_in_image_share"] >= 0.99
    assert mpc.mpc_statuses.get("solved", 0) >= 0.98 * sum(mpc.mpc_statuses.values())
    assert np.all(np.isfinite(mpc.setpoint_a)) and np.all(np.isfinite(mpc.setpoint_v))
    assert FOLLOW in mpc.states


def test_mpc_is_smoother_and_closer_than_the_pd_baseline(walk_runs):
    _mpc, _pd, m, mpd, out = walk_runs
    assert m["jerk_rms_m_s3"] < 0.5 * mpd["jerk_rms_m_s3"]
    assert m["jerk_peak_m_s3"] < mpd["jerk_peak_m_s3"]
    assert m["distance_rms_m"] < mpd["distance_rms_m"]
    assert (out / "closed_loop.png").stat().st_size > 20_000


def test_the_setpoint_stream_respects_the_follower_limits(walk_runs):
    mpc, *_ = walk_runs
    lim = Follower(FollowerConfig()).limits
    jerk = np.diff(mpc.setpoint_a, axis=0) / np.diff(mpc.t)[:, None]
    assert np.linalg.norm(jerk[:, :2], axis=1).max() <= lim.max_jerk_xy_m_s3 + 1e-6
    assert np.linalg.norm(mpc.setpoint_a[:, :2], axis=1).max() <= lim.max_accel_xy_m_s2 + 1e-6
    assert np.linalg.norm(mpc.setpoint_v[:, :2], axis=1).max() <= lim.max_speed_xy_m_s + 1e-6


def test_a_calmer_airframe_is_flown_within_its_own_limits():
    """The stream takes its limits from the autopilot's parameters (``follow`` reads them over
    MAVLink): an airframe tuned calmer than PX4's defaults is never driven harder than it flies,
    and the plan stays inside the stream's per-axis share, so Ruckig only samples it."""
    params = {"MPC_JERK_AUTO": 2.0, "MPC_ACC_HOR": 1.5, "MPC_XY_VEL_MAX": 3.0}
    legs = [Walk(25.0, 1.3), Turn(90.0, 45.0, 1.2), Walk(15.0, 1.3)]
    cfg = FollowerConfig(target_distance_m=5.0, target_height_m=5.0)
    log = run_closed_loop("mpc", legs, seed=0, config=cfg, autopilot_params=params)
    per_axis = 1.0 / math.sqrt(2.0)
    f = Follower(cfg, MotionLimits.from_px4(params))
    assert f.mpc.config.max_jerk_xy_m_s3 <= per_axis * 2.0 and f.mpc.config.max_accel_xy_m_s2 <= per_axis * 1.5
    jerk = np.diff(log.setpoint_a, axis=0) / np.diff(log.t)[:, None]
    assert np.linalg.norm(jerk[:, :2], axis=1).max() <= 2.0 + 1e-6
    assert np.linalg.norm(log.setpoint_a[:, :2], axis=1).max() <= 1.5 + 1e-6
    assert np.linalg.norm(log.setpoint_v[:, :2], axis=1).max() <= 3.0 + 1e-6
    m = follow_metrics(log, legs, config=cfg)
    assert 3.0 < m["distance_min_m"] and m["distance_max_m"] < 8.0 and m["vip_in_image_share"] >= 0.99


def test_a_stop_between_1_hz_fixes_is_met_with_distance_in_reserve():
    """At 1 Hz a stop is seen a fix late while the drone comes on at walking speed; the reserve
    (share x speed x fix interval) keeps it about that much further off (3.3 m instead of 3.0 m
    here; 3.5 m on the PX4 Follow-Me walk, where PX4 came to 3.4 m)."""
    legs = [Walk(30.0, 1.4), Stop(6.0), Walk(10.0, 1.2)]
    mins = {}
    for share in (0.0, FollowerConfig().fix_gap_reserve_share):
        cfg = FollowerConfig(target_distance_m=5.0, target_height_m=5.0, fix_gap_reserve_share=share)
        log = run_closed_loop("mpc", legs, seed=0, config=cfg, fixes=FixStream(rate_hz=1.0))
        m = follow_metrics(log, legs, config=cfg)
        mins[share] = m["distance_min_m"]
        assert m["distance_max_m"] < 7.0
    reserve_min, plain_min = mins[FollowerConfig().fix_gap_reserve_share], mins[0.0]
    assert reserve_min > plain_min + 0.25 and reserve_min > 3.2, mins


@pytest.mark.parametrize("rate_hz", [10.0, 1.0])
def test_a_vip_standing_from_the_start_is_not_circled(rate_hz):
    """No walk seen, no heading: the follow point stays where the drone is (it used to follow
    the raw velocity's direction: 6.4 m flown at 10 Hz, 13.9 m at 1 Hz, drone 5 m in front)."""
    cfg = FollowerConfig(target_distance_m=5.0, target_height_m=5.0)
    log = run_closed_loop("mpc", [Stop(30.0), Walk(10.0, 1.3)], seed=0, config=cfg, start_offset_ned_m=(5.0, 0.0, -5.0),
                          extra_time_s=1.0, fixes=FixStream(rate_hz=rate_hz))
    standing = (log.t > 5.0) & (log.t < 30.0)
    flown = float(np.sum(np.linalg.norm(log.drone_v[standing, :2], axis=1)) * np.mean(np.diff(log.t)))
    assert flown < 0.5
    horizontal = np.linalg.norm(log.drone_p[standing, :2] - log.vip_p[standing, :2], axis=1)
    assert np.all(np.abs(horizontal - 5.0) < 0.3)
    assert log.states[-1] == FOLLOW  # and once it walks, the drone gets behind


@pytest.mark.parametrize("seed", [1, 3])
def test_a_stop_told_seconds_late_still_leaves_room(seed):
    """1 Hz fixes with 1 m of noise (a phone's) tell a stop ~3 s late, 3.9 m at 1.3 m/s: the
    reserve's floor keeps the drone off (without it: 2.3 and 1.4 m on these seeds)."""
    legs = [Walk(20.0, 1.3), Stop(20.0), Walk(5.0, 1.3)]
    cfg = FollowerConfig(target_distance_m=5.0, target_height_m=5.0)
    log = run_closed_loop("mpc", legs, seed=seed, config=cfg, fixes=FixStream(rate_hz=1.0, noise_m=1.0))
    stopped = np.array([i for i, _kind in log.vip_leg]) == 1
    assert np.linalg.norm(log.drone_p[stopped, :2] - log.vip_p[stopped, :2], axis=1).min() > 2.4


@pytest.mark.parametrize(("rate_hz", "noise_m", "with_velocity", "low", "high"),
                         [(10.0, 0.0, False, 0.1, 0.3), (1.0, 0.0, False, 1.0, 1.2), (10.0, 1.0, False, 1.0, 2.0),
                          (10.0, 1.0, True, 0.09, 0.15)])
def test_the_time_a_stop_goes_unseen_follows_the_fix_rate_and_noise(rate_hz, noise_m, with_velocity, low, high):
    """Positions alone need a window of fixes to tell a stop from noise; a fix that carries the
    velocity (FOLLOW_TARGET's velocity bit) shows it in the next fix, however noisy the position."""
    rng = np.random.default_rng(3)
    f = Follower(FollowerConfig(target_distance_m=5.0, target_height_m=5.0))
    for i in range(int(30 * rate_hz)):
        t = i / rate_hz
        vel = np.array([1.3, 0.0, 0.0]) + np.append(rng.normal(0.0, 0.3, 2), 0.0) if with_velocity else None
        f.observe_vip(t, np.array([1.3 * t, 0.0, 0.0]) + np.append(rng.normal(0.0, noise_m, 2), 0.0), vel)
    assert low <= f.stop_detection_delay_s(1.3) <= high


def test_a_stop_seen_coming_is_met_further_off():
    """Clean 10 Hz fixes: the VIP's slowing is carried on in the MPC's prediction, so the drone
    brakes with the VIP instead of after it (PX4 walk: minimum distance 3.79 -> 3.91 m)."""
    legs = [Walk(30.0, 1.4), Stop(6.0), Walk(10.0, 1.2)]
    mins = {}
    for predict in (False, True):
        cfg = FollowerConfig(target_distance_m=5.0, target_height_m=5.0, predict_speed_changes=predict)
        log = run_closed_loop("mpc", legs, seed=0, config=cfg)
        mins[predict] = follow_metrics(log, legs, config=cfg)["distance_min_m"]
    assert mins[True] > mins[False] + 0.05 and mins[True] > 3.8, mins


def test_fixes_that_carry_the_velocity_keep_the_distance_in_noisy_fixes():
    """1 m of position noise (a phone): with the velocity in each fix (0.3 m/s of noise, a phone's
    Doppler speed) the estimate follows a stop and a restart far sooner than from positions alone,
    and the drone keeps its distance better than PX4 Follow-Me did with the same noise."""
    legs = [Walk(30.0, 1.3), Stop(6.0), Walk(15.0, 1.2)]
    cfg = FollowerConfig(target_distance_m=5.0, target_height_m=5.0)
    figures = {}
    for name, vel_noise in (("positions", None), ("positions + velocity", 0.3)):
        log = run_closed_loop("mpc", legs, seed=0, config=cfg, fixes=FixStream(rate_hz=10.0, noise_m=1.0, velocity_noise_m_s=vel_noise))
        figures[name] = follow_metrics(log, legs, config=cfg)
    print("\n1 m noise, 10 Hz:", json.dumps({n: {k: round(m[k], 2) for k in FIGURES[:3]} for n, m in figures.items()}))
    with_vel, plain = figures["positions + velocity"], figures["positions"]
    assert with_vel["distance_rms_m"] < 0.8 * plain["distance_rms_m"]
    assert with_vel["distance_rms_m"] < PX4_FOLLOW_ME_NOISY["distance_rms_m"]
    assert with_vel["distance_max_m"] < PX4_FOLLOW_ME_NOISY["distance_max_m"]


def test_the_yaw_is_led_by_the_autopilot_s_yaw_lag_when_no_rate_can_be_sent():
    """MAVSDK's offboard setpoints carry no yaw rate, and PX4's yaw loop (gain MC_YAW_P) trails a
    turning yaw by rate / gain; the closed loop sends what ``follow`` sends, and the led yaw keeps
    the camera on the VIP through the turns (without the lead: the plain plan yaw)."""
    legs = [Walk(20.0, 1.3), Turn(90.0, 45.0, 1.2), Walk(10.0, 1.3), Turn(180.0, 60.0, 0.6), Walk(10.0, 1.3)]
    yaw_max = {}
    for gain in (2.8, 1e9):
        cfg = FollowerConfig(target_distance_m=5.0, target_height_m=5.0, autopilot_yaw_gain_1_s=gain)
        log = run_closed_loop("mpc", legs, seed=0, config=cfg)
        yaw_max[gain] = follow_metrics(log, legs, config=cfg)["yaw_error_max_deg"]
    assert yaw_max[2.8] < 0.7 * yaw_max[1e9] and yaw_max[2.8] < 12.0, yaw_max
    with pytest.raises(ValueError, match="autopilot_yaw_gain"):
        FollowerConfig(autopilot_yaw_gain_1_s=0.0)


def test_approach_keeps_clear_of_the_vip(walk_runs):
    mpc, *_ = walk_runs
    assert mpc.states[0] == APPROACH
    horizontal = np.linalg.norm(mpc.drone_p[:, :2] - mpc.vip_p[:, :2], axis=1)
    assert horizontal.min() > 2.0  # PX4 Follow-Me passes within ~1 m on activation
    assert np.linalg.norm(mpc.drone_v[:, :2], axis=1).max() < 4.5  # PX4: 5-6 m/s


@pytest.mark.parametrize("rate_hz", [10.0, 1.0])
def test_a_drone_that_starts_in_front_goes_round_a_walker_coming_towards_it(rate_hz):
    """Straight to the follow point would be through the VIP, who walks into the drone half-way
    (without the approach's orbit: closest 3.3 m at 10 Hz, 1.4 m at 1 Hz, where the walk's
    direction is known only from the second fix)."""
    cfg = FollowerConfig(target_distance_m=5.0, target_height_m=5.0)
    log = run_closed_loop("mpc", [Walk(20.0, 1.3)], seed=0, config=cfg, start_offset_ned_m=(8.0, 0.0, -5.0),  # 8 m ahead of the walker
                          extra_time_s=2.0, fixes=FixStream(rate_hz=rate_hz))
    horizontal = np.linalg.norm(log.drone_p[:, :2] - log.vip_p[:, :2], axis=1)
    reached = [e for e in log.events if e[1] == "state_change" and "approach -> follow" in e[2]]
    assert reached and reached[0][0] < 12.0  # and it still gets behind in good time
    approaching = log.t <= reached[0][0]
    assert horizontal[approaching].min() > (3.5 if rate_hz >= 10.0 else 2.9)
    assert horizontal.min() > 2.9  # the walk's end, a stop, included
    walking_behind = ~approaching & (np.linalg.norm(log.vip_v[:, :2], axis=1) > 1.0)
    assert np.all(np.abs(horizontal[walking_behind] - 5.0) < 1.0)


def test_vip_lost_holds_climbs_reports_and_reacquires():
    legs = [Walk(45.0, 1.3), Turn(40.0, 30.0, 1.2), Walk(20.0, 1.2)]
    log = run_closed_loop("mpc", legs, seed=2, fixes=FixStream(dropped_s=(20.0, 30.0)))
    kinds = [k for _t, k, _m in log.events]
    assert "vip_lost" in kinds and "vip_reacquired" in kinds
    t = log.t
    lost = np.array([s == VIP_LOST for s in log.states])
    assert lost.any()
    t_lost = t[lost]
    assert 23.0 - 0.1 <= t_lost[0] <= 23.0 + 0.2  # 3 s without a fix
    i0, i1 = np.flatnonzero(lost)[0], np.flatnonzero(lost)[-1]
    climb = log.drone_p[i0, 2] - log.drone_p[i1, 2]
    assert climb > 1.5
    assert np.linalg.norm(log.drone_v[i1, :2]) < 0.3  # holding
    after = log.states[i1 + 1:]
    assert APPROACH in after and FOLLOW in after


def test_stop_brakes_and_holds():
    from sitl.simulated_vehicle import SimulatedVehicle, TrajectorySetpoint
    from sitl.walker import Walker

    cfg = FollowerConfig()
    walker = Walker([Walk(60.0, 1.3)], seed=3)
    veh = SimulatedVehicle(seed=3)
    veh.reset(position_ned_m=np.array([-7.0, 0.0, -5.3]), yaw_rad=0.0, in_air=True)
    f = Follower(cfg)
    t = 0.0
    for i in range(int(30 / 0.02)):
        if i % 5 == 0:
            f.observe_vip(t, walker.state.position_ned_m)
        if abs(t - 20.0) < 1e-6:
            f.stop(t)
        s = veh.state
        sp = f.step(t, VehicleKinematics(t, s.position_ned_m, s.velocity_ned_m_s, s.yaw_rad))
        veh.set_setpoint(TrajectorySetpoint(sp.position_ned_m, sp.velocity_ned_m_s, sp.acceleration_ned_m_s2, sp.yaw_rad, sp.yaw_rate_rad_s))
        veh.step(0.02)
        walker.step(0.02)
        t += 0.02
    assert f.state == STOP
    assert np.linalg.norm(veh.state.velocity_ned_m_s) < 0.1


def test_bad_fixes_are_rejected_and_reported():
    f = Follower(FollowerConfig())
    veh = VehicleKinematics(0.0, np.array([-7.0, 0.0, -5.0]), np.zeros(3), 0.0)
    assert f.observe_vip(0.0, np.zeros(3))
    assert not f.observe_vip(0.1, np.array([np.nan, 0.0, 0.0]))
    assert not f.observe_vip(0.2, np.array([500.0, 0.0, 0.0]))  # a 500 m jump in 0.1 s
    sp = f.step(0.2, veh)
    assert np.all(np.isfinite(sp.position_ned_m)) and math.isfinite(sp.yaw_rad)
    assert [e.kind for e in f.events].count("bad_fix") == 2


def test_a_target_outside_the_band_is_moved_into_it_and_reported():
    f = Follower(FollowerConfig(target_distance_m=0.5, target_height_m=1.0))
    assert f.nominal_band.margin_m(f.target_distance_m, f.target_height_above_head_m) >= 0.3 - 1e-6
    f.start(VehicleKinematics(0.0, np.array([0.0, 0.0, -5.0]), np.zeros(3), 0.0))
    assert any(k == "target_adjusted" for _t, k, _m in [(e.time_s, e.kind, e.message) for e in f.events])


def test_noisy_fixes_do_not_pass_into_the_motion():
    """PX4 Follow-Me with 10 Hz fixes and 1 m noise: jerk RMS/peak 4.2/12.3 m/s^3 (x6 the clean run)."""
    legs = [Walk(30.0, 1.3), Turn(90.0, 45.0, 1.2), Walk(20.0, 1.3), Stop(5.0), Walk(10.0, 1.2)]
    cfg = FollowerConfig(target_distance_m=5.0, target_height_m=5.0)
    log = run_closed_loop("mpc", legs, seed=4, config=cfg, fixes=FixStream(rate_hz=10.0, noise_m=1.0))
    m = follow_metrics(log, legs, config=cfg)
    print("\n10 Hz fixes with 1 m noise:", json.dumps({k: round(m[k], 2) for k in FIGURES}))
    assert m["jerk_rms_m_s3"] < 0.5 * PX4_FOLLOW_ME_NOISY["jerk_rms_m_s3"] and m["jerk_peak_m_s3"] < 4.0
    assert m["vip_in_image_share"] >= 0.85


def test_a_standing_walker_seen_through_noisy_fixes_does_not_drag_the_drone_around():
    """PX4 Follow-Me with 1 m of target noise "drifts at ~1 m/s while the walker stands still"
    (px4-facts.md); its model here, on the same fixes, flies 2.0-2.4 m/s on average.  Ours: 0.42-0.58
    m/s on seeds 0-3 (the filter's position still wanders by ~0.4 m with 10 Hz fixes of 1 m noise)."""
    legs = [Walk(20.0, 1.3), Stop(20.0), Walk(5.0, 1.3)]
    cfg = FollowerConfig(target_distance_m=5.0, target_height_m=5.0)
    speeds = {}
    for kind in ("mpc", "px4"):
        log = run_closed_loop(kind, legs, seed=0, config=cfg, fixes=FixStream(rate_hz=10.0, noise_m=1.0))
        leg = np.array([i for i, _kind in log.vip_leg])
        t_stop = log.t[np.flatnonzero(leg == 1)[0]]
        standing = (leg == 1) & (log.t > t_stop + 3.0)  # the stop has been seen
        speeds[kind] = float(np.mean(np.linalg.norm(log.drone_v[standing, :2], axis=1)))
        if kind == "mpc":
            dist = np.linalg.norm(log.drone_p[standing, :2] - log.vip_p[standing, :2], axis=1)
            assert 3.5 < dist.min() and dist.max() < 6.5
    print("\nmean drone speed while the walker stands, 1 m noise:", {k: round(v, 2) for k, v in speeds.items()})
    assert speeds["mpc"] < 0.7 and speeds["mpc"] < 0.4 * speeds["px4"]


def test_timing_jitter_of_a_real_loop_does_not_disturb_the_stream():
    """A real offboard loop calls step() a few ms early or late; the plan is sampled on the
    stream's own clock, so the stream stays the plan (jerk within the cap) and the drone follows."""
    from sitl.simulated_vehicle import SimulatedVehicle, TrajectorySetpoint
    from sitl.walker import Walker

    rng = np.random.default_rng(0)
    veh = SimulatedVehicle(seed=0)
    veh.reset(position_ned_m=np.array([-5.0, 0.0, -5.0]), yaw_rad=0.0, in_air=True)
    walker = Walker([Walk(40.0, 1.3), Turn(90.0, 45.0, 1.2), Walk(10.0, 1.3)], seed=0)
    cfg = FollowerConfig(target_distance_m=5.0, target_height_m=5.0)
    f = Follower(cfg, MotionLimits.from_px4(veh.params))
    t, acc, dist = 0.0, [], []
    for i in range(2000):
        if i % 5 == 0:
            f.observe_vip(t, walker.state.position_ned_m)
        s = veh.state
        t_call = t + float(rng.uniform(-0.008, 0.008))
        sp = f.step(t_call, VehicleKinematics(t_call, s.position_ned_m, s.velocity_ned_m_s, s.yaw_rad))
        veh.set_setpoint(TrajectorySetpoint(sp.position_ned_m, sp.velocity_ned_m_s, sp.acceleration_ned_m_s2,
                                            sp.yaw_rad, sp.yaw_rate_rad_s))
        acc.append(f.smoother.state[2][:2].copy())  # the stream's motion (the sent one adds the drag feed-forward)
        veh.step(0.02)
        walker.step(0.02)
        t += 0.02
        dist.append(float(np.linalg.norm(veh.state.position_ned_m[:2] - walker.state.position_ned_m[:2])))
    jerk = np.linalg.norm(np.diff(np.array(acc), axis=0), axis=1) / 0.02
    assert jerk.max() <= cfg.max_jerk_xy_m_s3 + 1e-6
    assert 3.5 < min(dist[500:]) and max(dist[500:]) < 7.0


@pytest.mark.parametrize("noise_m", [0.0, 1.0])
def test_the_estimator_measures_the_fix_noise(noise_m):
    """Clean fixes make a quick filter, 1 m of noise a calm one: the chord residuals tell which."""
    from controllers.vip_estimator import VipEstimator
    from sitl.walker import Walker

    rng = np.random.default_rng(1)
    est = VipEstimator()
    walker = Walker([Walk(60.0, 1.3)], seed=0)
    for i in range(300):
        est.add_fix(i * 0.1, walker.state.position_ned_m + np.append(rng.normal(0.0, noise_m, 2), 0.0) if noise_m else
                    walker.state.position_ned_m)
        walker.step(0.1)
    if noise_m == 0.0:
        assert est.measured_noise_m <= 0.06
    else:
        assert 0.7 < est.measured_noise_m < 1.3


def _speed_estimates(config, noise_m: float, seed: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(times, estimated speeds, true speeds) of 10 Hz fixes of a walk that stops at ~30 s."""
    from controllers.vip_estimator import VipEstimator
    from sitl.walker import Walker

    rng = np.random.default_rng(seed)
    est = VipEstimator(config)
    walker = Walker([Walk(40.0, 1.3), Stop(10.0)], seed=0)
    t, speeds, truth = [], [], []
    for i in range(450):
        noise = np.append(rng.normal(0.0, noise_m, 2), 0.0) if noise_m else 0.0
        est.add_fix(i * 0.1, walker.state.position_ned_m + noise)
        t.append(i * 0.1)
        speeds.append(est.estimate(i * 0.1).speed_m_s)
        truth.append(float(np.linalg.norm(walker.state.velocity_ned_m_s[:2])))
        walker.step(0.1)
    return np.array(t), np.array(speeds), np.array(truth)


def test_the_process_noise_calms_noisy_fixes_and_still_sees_a_stop():
    """Straight on, noisy fixes fit constant velocity, so the filter calms down (lower process
    noise): the speed estimate swings far less than with the manoeuvring noise throughout. A stop
    misses the prediction, so the noise rises again and the stop is seen."""
    from controllers.vip_estimator import VipEstimatorConfig

    adaptive = VipEstimatorConfig()
    fixed = VipEstimatorConfig(quiet_accel_noise_m_s2=adaptive.accel_noise_m_s2)
    t, s_adaptive, truth = _speed_estimates(adaptive, 1.0)
    _t, s_fixed, _truth = _speed_estimates(fixed, 1.0)
    walking = (t > 10.0) & (truth > 1.25)
    err_adaptive = float(np.sqrt(np.mean((s_adaptive[walking] - truth[walking]) ** 2)))
    err_fixed = float(np.sqrt(np.mean((s_fixed[walking] - truth[walking]) ** 2)))
    print(f"\nspeed error RMS walking with 1 m noise: adaptive {err_adaptive:.2f} m/s, fixed {err_fixed:.2f} m/s")
    assert err_adaptive < 0.6 * err_fixed
    # clean fixes: the stop (walker at rest from t_stop) is seen within 1.5 s
    t, s_clean, truth = _speed_estimates(adaptive, 0.0)
    t_stop = t[np.flatnonzero((t > 10.0) & (truth < 0.01))[0]]
    assert np.all(s_clean[t > t_stop + 1.5] < 0.2)


def _decelerating_fixes(rate_hz: float, noise_m: float, with_velocity: bool, seed: int = 5):
    """A VIP at 1.4 m/s that slows at 0.8 m/s^2 from t = 10 s to a stop at 11.75 s."""
    from controllers.vip_estimator import VipEstimator

    rng = np.random.default_rng(seed)
    est = VipEstimator()
    readings = {}
    for i in range(int(16 * rate_hz)):
        t = i / rate_hz
        slow = min(max(t - 10.0, 0.0), 1.75)
        x = 1.4 * min(t, 10.0) + 1.4 * slow - 0.4 * slow**2  # walk, slow down, stand
        v = max(0.0, 1.4 - 0.8 * slow) if t < 11.75 else 0.0
        vel = np.array([v, 0.0, 0.0]) + np.append(rng.normal(0.0, 0.3, 2), 0.0) if with_velocity else None
        est.add_fix(t, np.array([x, 0.0, 0.0]) + np.append(rng.normal(0.0, noise_m, 2), 0.0), vel)
        readings[round(t, 2)] = est.estimate(t).speed_change_m_s2
    return readings


def test_the_estimator_reads_a_slowing_vip_only_where_it_can_tell_it_from_noise():
    clean = _decelerating_fixes(10.0, 0.0, False)
    assert all(abs(clean[round(t, 1)]) < 0.1 for t in np.arange(5.0, 9.9, 0.1))  # steady walking
    assert -1.1 < clean[11.0] < -0.5  # slowing at 0.8 m/s^2
    assert clean[15.0] == 0.0  # standing
    assert all(v == 0.0 for v in _decelerating_fixes(1.0, 0.0, False).values())  # fixes a second apart
    assert all(v == 0.0 for v in _decelerating_fixes(10.0, 1.0, False).values())  # 1 m of noise, positions only
    assert _decelerating_fixes(10.0, 1.0, True)[11.0] < -0.3  # the same noise, with the velocity in each fix


def test_a_target_reacquired_after_a_jump_starts_its_speed_change_afresh():
    """After 3 s without fixes a far-off fix restarts the filter; like a new filter, its next fix
    must not read a speed change from the velocity before the gap (it read 0.2 m/s^2 here)."""
    from controllers.vip_estimator import VipEstimator

    est = VipEstimator()
    for i in range(100):  # 10 s walking north at 1.4 m/s, clean 10 Hz fixes
        est.add_fix(i / 10, np.array([1.4 * i / 10, 0.0, 0.0]))
    fresh = VipEstimator()
    for t in (14.0, 14.1):  # re-acquired 40 m east after 4 s, walking east at 1 m/s
        fix = np.array([14.0, 40.0 + 1.0 * (t - 14.0), 0.0])
        assert est.add_fix(t, fix) and fresh.add_fix(t, fix)
    assert est.estimate(14.1).speed_m_s > 0.5  # moving: the change is read, not zeroed for standing
    assert est.estimate(14.1).speed_change_m_s2 == fresh.estimate(14.1).speed_change_m_s2 == 0.0


def test_a_side_step_from_standing_is_not_a_turn():
    """The guided walk's VIP, stopped and told "Go left" three times in a second (0.4 m steps), keeps facing
    along the footpath: followed as a turn, "behind" swung 80 deg round to their side and the local planner,
    which takes the drone's heading for the VIP's, sent them into a car.  Walking off that way is a turn."""
    from controllers.vip_estimator import VipEstimator, VipEstimatorConfig
    from sitl.route_walker import RouteWalker

    def heading_after(config: VipEstimatorConfig, walk_off_s: float = 0.0) -> float:
        walker = RouteWalker(np.array([[0.0, 0.0], [200.0, 0.0]]), speed_m_s=1.2, footpath_m=(-2.0, 2.0))
        est = VipEstimator(config)
        for i in range(300):  # 10 s north, then stopped for 20 s, told "Go left." at 13, 13.5 and 14 s
            if i == 100:
                walker.stop_for(1e9)
            if i in (130, 135, 140):
                walker.side_step(walker.side_step_target_m - 0.4)
            walker.step(0.1)
            est.add_fix(0.1 * (i + 1), np.append(walker.state().position_ned_m[:2], 0.0))
        t, north, east = 30.0, *walker.state().position_ned_m[:2]
        for k in range(1, int(round(walk_off_s / 0.1)) + 1):  # then they walk off west at 1.2 m/s
            est.add_fix(t + 0.1 * k, np.array([north, east - 1.2 * 0.1 * k, 0.0]))
        return est.estimate(t + walk_off_s).heading_rad

    config = VipEstimatorConfig()
    assert abs(heading_after(config)) < math.radians(15.0)
    assert abs(heading_after(config, walk_off_s=4.0) + math.pi / 2) < math.radians(20.0)
    # read as a turn (the rule off), the steps swing the heading round to the VIP's side
    assert abs(heading_after(VipEstimatorConfig(side_step_window_s=0.0))) > math.radians(60.0)


def test_stop_and_side_steps_while_walking_are_not_a_turn():
    """"Stop! Person 2 m ahead. Go right." to a walking VIP, three times in 0.8 s: slowing down and stepping
    right moves them through 30-60 deg off their heading below walking pace.  The rule for standing alone
    swung the heading 88 deg (the crowded walk's drone flew round to the VIP's side and its planner's lane
    went with it); counted from when they slowed, it stays within 25 deg."""
    from controllers.vip_estimator import VipEstimator, VipEstimatorConfig
    from sitl.route_walker import RouteWalker

    def heading_after(config: VipEstimatorConfig) -> float:
        walker = RouteWalker(np.array([[0.0, 0.0], [200.0, 0.0]]), speed_m_s=1.2, footpath_m=(-2.0, 2.0))
        est = VipEstimator(config)
        for i in range(200):  # 10 s north, then stopped, told "Go right." at 10, 10.4 and 10.8 s
            if i == 100:
                walker.stop_for(1e9)
            if i in (100, 104, 108):
                walker.side_step(walker.side_step_target_m + 0.4)
            walker.step(0.1)
            est.add_fix(0.1 * (i + 1), np.append(walker.state().position_ned_m[:2], 0.0))
        return est.estimate(20.0).heading_rad

    assert abs(heading_after(VipEstimatorConfig())) < math.radians(25.0)
    assert abs(heading_after(VipEstimatorConfig(side_step_window_s=0.0))) > math.radians(60.0)
