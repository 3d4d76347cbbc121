"""``buddydrone follow`` against the mock autopilot (real MAVLink/UDP, real MAVSDK), with a
scripted FOLLOW_TARGET walker (turn, stop, restart, U-turn) sent over its own UDP link."""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import pytest

from mission.cli import UserError
from mission.cli import follow as follow_cli
from sitl.evaluation import PX4_FOLLOW_ME_10HZ

pytestmark = pytest.mark.timeout(240)

INSTANCE = 47  # clear of the sitl (0-3) and flightstack (20-39) suites
TARGET_PORT = 14647


def _args(**overrides) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    follow_cli.add_arguments(p)
    a = p.parse_args([])
    for k, v in overrides.items():
        setattr(a, k, v)
    return a


@pytest.mark.parametrize("overrides,match", [
    ({"distance_m": 0.2}, "--distance-m"), ({"height_m": float("nan")}, "--height-m"),
    ({"target": "serial:/dev/x"}, "--target"), ({"angle_deg": 1000.0}, "--angle-deg"),
])
def test_bad_arguments_are_refused_in_one_line(overrides, match):
    with pytest.raises(UserError, match=match):
        follow_cli.run(_args(**overrides))


def _truth_figures(sender, legs: list, target_d: float = 5.0, target_h: float = 5.0) -> dict:
    """PX4 Follow-Me's figures from the mock's ground truth and the walker, after the first 10 s of
    walking, by the bench's own definitions (``sitl.evaluation.follow_metrics``).  The truth
    carries no acceleration, so its jerk figures are NaN: the command's report gives the jerk."""
    from controllers.follower import FollowerConfig
    from sitl.evaluation import follow_metrics, log_from_truth

    log = log_from_truth("follow", sender.truth, target_d, target_h)
    figures = follow_metrics(log, legs, settle_s=10.0, config=FollowerConfig(target_distance_m=target_d, target_height_m=target_h))
    figures["samples"] = int(np.sum(log.t >= 10.0))
    return figures


@pytest.mark.slow
def test_follow_flies_the_px4_walk_and_beats_px4_follow_me(tmp_path, capsys):
    """The walk PX4 Follow-Me was measured on (90 deg turn, stop, restart, U-turn; ~86 s), flown by
    the command over real MAVLink/UDP against PX4's 10 Hz column (px4-facts.md, last section).

    Measured here (tenth session): distance RMS 0.34-0.35 m, max 5.99-6.01 m, height RMS 0.06 m
    (from the landed position), yaw 2.5 / 12.0 deg, setpoint jerk peak 2.44 m/s^3: beaten with a
    margin the wall-clock run keeps, so asserted against PX4's figures.  The behind angle (17.8-18.1 /
    95-95.5 deg against 19 / 98), the minimum distance (3.65-3.66 against 3.6 m), the jerk RMS (0.68
    against 0.7) and the time back (7.14-7.15 against 7.4 s) are within a few per cent of PX4's
    either way and move by as much between runs (the in-process bench compares them exactly, seed by
    seed), so they are held to 10 % of PX4's.
    """
    from flightstack.local_frame import LocalFrame
    from flightstack.px4_modes import Px4Mode
    from sitl import MockAutopilot, SitlConfig
    from sitl.target_sender import TargetSender
    from sitl.walker import px4_followme_walk

    # a speed limit other than PX4's default (12 m/s): the command must read it from the autopilot
    ap = MockAutopilot(SitlConfig(instance=INSTANCE, params={"MPC_XY_VEL_MAX": 8.0})).start()
    legs = px4_followme_walk()
    home = SitlConfig().home
    # FOLLOW_TARGET at 10 Hz, stamped, NaN for every unknown field (velocity, accuracy, attitude): the
    # follower must work from positions and ignore the rest
    sender = TargetSender(ap, LocalFrame(*home), legs, (6.0, 0.0, 0.0), TARGET_PORT, rate_hz=10.0)
    sender.start()
    report = tmp_path / "follow.json"
    try:
        rc = follow_cli.run(_args(connect=f"udpin://0.0.0.0:{14540 + INSTANCE}", target=f"udpin://0.0.0.0:{TARGET_PORT}",
                                  distance_m=5.0, height_m=5.0, duration_s=95.0, report=str(report)))
        assert rc == 0
        time.sleep(1.0)
        assert ap.snapshot().mode == Px4Mode.LOITER  # Hold afterwards
        assert not ap.snapshot().failsafe
    finally:
        sender.stop()
        ap.stop()
    out = capsys.readouterr().out
    print(out)
    assert "Hold: duration reached" in out
    figures = json.loads(report.read_text())
    assert figures["autopilot_limits"]["MPC_XY_VEL_MAX"] == 8.0
    assert figures["autopilot_limits"]["MPC_JERK_AUTO"] == 4.0
    assert "autopilot limits: MPC_XY_VEL_MAX 8," in out
    assert "high (above take-off ground, local down" in out  # the mock's home is 0.3 m up
    assert figures["height_reference"]["from"] == "take-off ground" and abs(figures["height_reference"]["down_m"]) < 0.25
    # the mock flies SIH's drag (1 m/s^2 per m/s); its reported position wanders (+-0.15 m, 4 s), which
    # the first drag law partly read as lag (learnt 1.0-1.6 here); learnt on the velocity error: 1.00
    assert 0.75 < figures["drag_coefficient_1_s"] < 1.25
    assert sender.walking_since is not None
    assert sender.error is None
    truth = _truth_figures(sender, legs)
    print("\nbuddydrone follow vs mock autopilot, ground truth after 10 s:", json.dumps({k: round(v, 2) for k, v in truth.items()}))
    print("command's own report:", json.dumps({k: (round(v, 2) if isinstance(v, float) else v) for k, v in figures.items()}))
    assert truth["samples"] > 3000  # the whole walk, at the sender's 50 Hz sampling
    px4 = PX4_FOLLOW_ME_10HZ
    assert truth["distance_rms_m"] < px4["distance_rms_m"]
    assert truth["distance_max_m"] < px4["distance_max_m"]
    assert truth["height_rms_m"] < px4["height_rms_m"]
    # measured from the landed position, not from home (the mock's home is 0.3 m up, as PX4's is
    # 0.2-0.5 m: height RMS 0.30 m when it was the reference)
    assert truth["height_rms_m"] < 0.15
    # the yaw led by PX4's yaw lag (no yaw rate goes through MAVSDK's offboard)
    assert truth["yaw_error_rms_deg"] < px4["yaw_error_rms_deg"] and truth["yaw_error_max_deg"] < px4["yaw_error_max_deg"]
    assert figures["setpoint_jerk_peak_m_s3"] < px4["jerk_peak_m_s3"]
    # within 10 % of PX4's (see the docstring); never close to the walker (PX4 passes within ~1 m on activation)
    assert truth["behind_angle_rms_deg"] < 1.1 * px4["behind_angle_rms_deg"]
    assert truth["behind_angle_max_deg"] < 1.1 * px4["behind_angle_max_deg"]
    assert truth["distance_min_m"] > 0.9 * px4["distance_min_m"]
    assert figures["setpoint_jerk_rms_m_s3"] < 1.1 * px4["jerk_rms_m_s3"]
    assert truth["time_back_after_turn_s"] < 1.1 * px4["time_back_after_turn_s"]


@pytest.mark.slow
def test_mavsdk_follow_me_drives_follow_and_its_stop_holds_and_its_start_resumes(tmp_path, capsys):
    """`buddydrone follow` driven by an unmodified MAVSDK follow_me sender at its 1 Hz: the sender
    finds a PX4 vehicle in AUTO.FOLLOW_TARGET on the target endpoint and sends; its stop() holds
    the drone where it is (still in Offboard, the stream braking to a standstill); its start()
    makes the drone catch up with the walker and follow behind it again."""
    from flightstack.local_frame import LocalFrame
    from flightstack.px4_modes import Px4Mode
    from sitl import MockAutopilot, SitlConfig
    from sitl.target_sender import TargetSender
    from sitl.walker import Walk

    instance, port = 46, 14646
    ap = MockAutopilot(SitlConfig(instance=instance)).start()

    # set_target_location once a second, stop() 16 s into the walk, start() at 24 s; the walker walks on
    sender = TargetSender(ap, LocalFrame(*SitlConfig().home), [Walk(120.0, 1.2)], (6.0, 0.0, 0.0), port, rate_hz=1.0,
                          via="mavsdk", seed=3, hold_s=(16.0, 24.0))
    sender.start()
    try:
        rc = follow_cli.run(_args(connect=f"udpin://0.0.0.0:{14540 + instance}", target=f"udpin://0.0.0.0:{port}",
                                  distance_m=5.0, height_m=5.0, duration_s=52.0, report=str(tmp_path / "follow.json")))
        assert rc == 0
        time.sleep(1.0)
        assert ap.snapshot().mode == Px4Mode.LOITER and not ap.snapshot().failsafe
    finally:
        sender.stop()
        ap.stop()
    out = capsys.readouterr().out
    print(out)
    assert sender.error is None and sender.results == ["start ok", "stop ok", "start ok"]
    assert "Hold requested by the target's sender" in out and "following again" in out
    assert "Hold: duration reached" in out
    t = np.array([r.time_s for r in sender.truth])
    speed = np.array([np.linalg.norm(r.drone_velocity_ned_m_s[:2]) for r in sender.truth])
    dist = np.array([np.linalg.norm(r.drone_position_ned_m[:2] - r.vip_position_ned_m[:2]) for r in sender.truth])
    modes = [r.mode for r in sender.truth]
    following = (t > 8.0) & (t < 16.0)
    # followed from the 1 Hz fixes: 5.2-5.4 m here; 6.0-6.2 m with MAVSDK's re-sent copies fused as new
    assert np.all(np.abs(dist[following] - 5.0) < 0.9)
    held = (t > 20.0) & (t < 24.0)
    assert held.sum() > 150 and np.all(speed[held] < 0.3)  # braked and held while the walker walked on
    assert all(m == Px4Mode.OFFBOARD for m, h in zip(modes, held) if h)
    assert dist[held].max() > 8.0  # so the resume has ground to make up
    end = max(ti for ti, m in zip(t, modes) if m == Px4Mode.OFFBOARD)  # the command's own Hold follows
    caught_up = (t > end - 6.0) & (t <= end)  # some 20 s after the resume
    print(f"following: {dist[following].min():.2f}-{dist[following].max():.2f} m; held: speed max {speed[held].max():.2f} m/s, "
          f"walker {dist[held].max():.1f} m off; last 6 s: {dist[caught_up].min():.2f}-{dist[caught_up].max():.2f} m")
    # caught up from 14 m: 5.1-5.4 m (the drag learner of before ran down to 0.03-0.31 1/s in the
    # catch-up, SIH's being 1, and the drone trailed at 5.6-5.8 m for seconds)
    assert caught_up.sum() > 200 and np.all(np.abs(dist[caught_up] - 5.0) < 1.0)
    report = json.loads((tmp_path / "follow.json").read_text())
    assert 0.75 < report["drag_coefficient_1_s"] < 1.25
    # the command's own figures leave the pause out, and its jerk is not taken across it.  The peak
    # is bounded by the stream's limit, PX4's MPC_JERK_AUTO (4 m/s^3 as a norm: 2.83 per axis);
    # the plan's own cap is 2.5 (measured 2.50 here); CI once measured 4.000: the stream left the plan
    # for a moment (a late solve on a busy machine) and braked at its limit, which is still PX4's
    jerk_limit = report["autopilot_limits"]["MPC_JERK_AUTO"]
    assert report["setpoint_jerk_peak_m_s3"] <= jerk_limit + 1e-6 and report["setpoint_jerk_rms_m_s3"] < 1.5
