"""``buddydrone follow`` against the mock autopilot (real MAVLink/UDP, real MAVSDK), with a
scripted FOLLOW_TARGET walker (turn, stop, restart, U-turn) sent over its own UDP link."""

from __future__ import annotations

import argparse
import json
import math
import threading
import time

import numpy as np
import pytest

from controllers import follow_cli
from mission.cli import UserError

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


class _TargetSender(threading.Thread):
    """A phone walking the route: FOLLOW_TARGET at 10 Hz, wall-clock time, filled in as MAVSDK's
    follow_me fills it: the position bit only, NaN for every unknown field (its velocity, accuracy,
    attitude), so the follower must work from positions and ignore the rest."""

    def __init__(self, ap, frame, legs, start_ned) -> None:
        super().__init__(daemon=True)
        from pymavlink import mavutil

        from sitl.walker import Walker

        self.ap, self.frame = ap, frame
        self.walker = Walker(legs, start_ned_m=np.array(start_ned, float), seed=7)
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{TARGET_PORT}", source_system=200)
        self.stop_evt = threading.Event()
        self.truth: list[tuple] = []  # (monotonic, drone truth p, yaw, vip p, vip heading)
        self.walking_since: float | None = None

    def run(self) -> None:
        from sitl.px4_modes import FlightMode as Px4Mode

        last = time.monotonic()
        while not self.stop_evt.is_set():
            time.sleep(0.1)
            now = time.monotonic()
            snap = self.ap.snapshot()
            if self.walking_since is None and snap.mode == Px4Mode.OFFBOARD:
                self.walking_since = now
            if self.walking_since is not None:
                self.walker.step(now - last)
            last = now
            w = self.walker.state
            lat, lon, _alt = self.frame.from_ned(w.position_ned_m[0], w.position_ned_m[1], 0.0)
            nan = float("nan")
            self.conn.mav.follow_target_send(int(now * 1000), 1, int(float(lat) * 1e7), int(float(lon) * 1e7),
                                             488.0, [nan] * 3, [nan] * 3, [1.0, nan, nan, nan], [nan] * 3, [nan] * 3, 0)
            if self.walking_since is not None:
                self.truth.append((now, snap.position_ned_m.copy(), snap.yaw_rad, w.position_ned_m.copy(), w.heading_rad))


@pytest.mark.slow
def test_follow_flies_the_walk_and_reports_the_px4_figures(tmp_path, capsys):
    from mission.geodesy import LocalFrame
    from sitl import MockAutopilot, SitlConfig
    from sitl.px4_modes import FlightMode as Px4Mode
    from sitl.walker import Stop, Turn, Walk

    # a speed limit other than PX4's default (12 m/s): the command must read it from the autopilot
    ap = MockAutopilot(SitlConfig(instance=INSTANCE, params={"MPC_XY_VEL_MAX": 8.0})).start()
    legs = [Walk(12.0, 1.3), Turn(90.0, 45.0, 1.2), Walk(8.0, 1.3), Stop(4.0), Walk(6.0, 1.2),
            Turn(180.0, 60.0, 0.6), Walk(8.0, 1.3)]
    home = SitlConfig().home
    sender = _TargetSender(ap, LocalFrame(*home), legs, start_ned=(6.0, 0.0, 0.0))
    sender.start()
    report = tmp_path / "follow.json"
    try:
        rc = follow_cli.run(_args(connect=f"udpin://0.0.0.0:{14540 + INSTANCE}", target=f"udpin://0.0.0.0:{TARGET_PORT}",
                                  distance_m=5.0, height_m=5.0, duration_s=58.0, report=str(report)))
        assert rc == 0
        time.sleep(1.0)
        assert ap.snapshot().mode == Px4Mode.LOITER  # Hold afterwards
        assert not ap.snapshot().failsafe
    finally:
        sender.stop_evt.set()
        sender.join(timeout=2.0)
        ap.stop()
    out = capsys.readouterr().out
    print(out)
    assert "Hold: duration reached" in out
    figures = json.loads(report.read_text())
    assert figures["autopilot_limits"]["MPC_XY_VEL_MAX"] == 8.0
    assert figures["autopilot_limits"]["MPC_JERK_AUTO"] == 4.0
    assert "autopilot limits: MPC_XY_VEL_MAX 8," in out
    assert figures["setpoint_jerk_peak_m_s3"] < 2.8  # PX4 Follow-Me: 2.8 m/s^3 at 10 Hz
    # the mock flies SIH's drag (1 m/s^2 per m/s); its reported position wanders (+-0.15 m, 4 s) while
    # its controller tracks the truth, which the law partly reads as lag: learnt 1.3-1.6 here, 1.12
    # with the wander off (the recorded SIH flights wander too: +-0.3 m, truth and estimate together)
    assert 0.6 < figures["drag_coefficient_1_s"] < 1.9
    # ground truth from the mock, after the first 10 s of walking
    t0 = sender.walking_since
    rows = [r for r in sender.truth if r[0] - t0 > 10.0]
    assert len(rows) > 300
    dp = np.array([r[1] for r in rows])
    vp = np.array([r[3] for r in rows])
    dist = np.linalg.norm(dp[:, :2] - vp[:, :2], axis=1)
    height = -dp[:, 2] - 0.0
    yaw = np.array([r[2] for r in rows])
    rel = vp[:, :2] - dp[:, :2]
    yaw_err = np.abs(np.degrees([math.remainder(y - math.atan2(r[1], r[0]), 2 * math.pi) for y, r in zip(yaw, rel)]))
    truth = {"distance_rms_m": float(np.sqrt(np.mean((dist - 5.0) ** 2))), "distance_min_m": float(dist.min()),
             "distance_max_m": float(dist.max()), "height_rms_m": float(np.sqrt(np.mean((height - 5.0) ** 2))),
             "yaw_error_rms_deg": float(np.sqrt(np.mean(yaw_err**2))), "yaw_error_max_deg": float(yaw_err.max())}
    print("\nbuddydrone follow vs mock autopilot, ground truth after 10 s:", json.dumps({k: round(v, 2) for k, v in truth.items()}))
    print("command's own report:", json.dumps({k: (round(v, 2) if isinstance(v, float) else v) for k, v in figures.items()}))
    assert dist.min() > 2.5  # never close to the walker (PX4: passes within ~1 m on activation)
    assert truth["height_rms_m"] < 0.8  # PX4 Follow-Me: 0.80-0.89 m
    # the yaw led by PX4's yaw lag (no yaw rate goes through MAVSDK's offboard): PX4 Follow-Me 6.5 / 20 deg
    assert truth["yaw_error_rms_deg"] < 6.5 and truth["yaw_error_max_deg"] < 20.0
