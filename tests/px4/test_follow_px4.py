"""``buddydrone follow`` on real PX4 SITL with a ground station connected: it engages, follows a
FOLLOW_TARGET walker through PX4 Follow-Me's walk (90 deg turn, stop, restart, U-turn), reports its
figures, and ends in Hold on target loss and on Ctrl-C.

The positions judged are what the ground station sees (PX4's estimate; SIH's truth is not on the
link), and PX4 SITL runs at ~0.7x real time here while the walker walks on the wall clock, so the
drone follows a walker that is 1.4x faster in PX4's own time: the bounds are those of a safe,
working follower, not the margins of the in-process bench (docs/controllers.md).
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from flightstack.local_frame import LocalFrame
from flightstack.px4_modes import Px4Mode
from mission.cli import follow as follow_cli
from sitl.target_sender import TargetSender
from sitl.walker import Walk, px4_followme_walk

pytestmark = pytest.mark.timeout(400)


def _args(**overrides) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    follow_cli.add_arguments(parser)
    args = parser.parse_args([])
    for key, value in overrides.items():
        setattr(args, key, value)
    return args


def _sender(sim, gcs, legs, port: int, **kwargs) -> TargetSender:
    origin = gcs.global_origin()
    assert origin is not None, "PX4 did not send GPS_GLOBAL_ORIGIN on request"
    sender = TargetSender(gcs, LocalFrame(*origin), legs, (6.0, 0.0, 0.0), port, **kwargs)
    sender.start()
    return sender


def test_follow_flies_the_px4_walk_on_real_px4_and_holds_on_target_loss(px4, tmp_path, capsys):
    sim, gcs = px4
    port = 14670 + sim.instance
    legs = px4_followme_walk()
    sender = _sender(sim, gcs, legs, port, rate_hz=10.0, silent_after_walk=True)
    report = tmp_path / "follow.json"
    try:
        rc = follow_cli.run(_args(connect=sim.ports.api_url, target=f"udpin://0.0.0.0:{port}", distance_m=5.0,
                                  height_m=5.0, lost_timeout_s=3.0, duration_s=150.0, report=str(report)))
    finally:
        sender.stop()
    out = capsys.readouterr().out
    print(out)
    assert rc == 0, out
    assert sender.error is None
    assert "Hold: target lost" in out
    time.sleep(1.5)
    assert gcs.snapshot().mode == Px4Mode.LOITER  # PX4 holds; nothing of ours is commanding
    figures = json.loads(report.read_text())
    assert figures["end_reason"].startswith("target lost")
    assert figures["height_reference"]["from"] == "take-off ground"
    truth = sender.truth
    t = np.array([r.time_s for r in truth])
    assert sender.walker.state.finished and t[-1] > 80.0  # the whole walk was followed
    drone = np.array([r.drone_position_ned_m for r in truth])
    vip = np.array([r.vip_position_ned_m for r in truth])
    dist = np.linalg.norm(drone[:, :2] - vip[:, :2], axis=1)
    walking = np.array([r.vip_leg[1] != "done" for r in truth])
    settled = (t > 10.0) & walking  # after the walk the target is lost: the drone holds and climbs to look
    height = -drone[settled, 2] + figures["height_reference"]["down_m"]
    print(f"real PX4: distance {dist[settled].min():.2f}-{dist[settled].max():.2f} m, RMS error "
          f"{np.sqrt(np.mean((dist[settled] - 5.0) ** 2)):.2f} m; height {height.min():.2f}-{height.max():.2f} m")
    homes = gcs.messages("HOME_POSITION")
    home_alt = np.array([h.fields["altitude"] * 1e-3 for h in homes])
    home_down = np.array([h.fields["z"] for h in homes])
    print(f"HOME_POSITION over the flight ({len(homes)} messages): altitude moved {np.ptp(home_alt):.2f} m, "
          f"local down {np.ptp(home_down):.2f} m (heights are measured from the take-off ground instead)")
    assert dist.min() > 2.0  # never close to the walker, approach included (PX4 Follow-Me: ~1 m)
    assert np.sqrt(np.mean((dist[settled] - 5.0) ** 2)) < 1.5
    assert dist[settled].max() < 9.0
    assert np.all(np.abs(height - 5.0) < 1.5)
    assert figures["setpoint_jerk_peak_m_s3"] < 5.0
    assert all(m in (Px4Mode.OFFBOARD, None) for m, ti in zip([r.mode for r in truth], t) if 1.0 < ti < 80.0)


def test_follow_ctrl_c_on_real_px4_leaves_the_vehicle_holding(px4):
    sim, gcs = px4
    port = 14680 + sim.instance
    sender = _sender(sim, gcs, [Walk(80.0, 1.2)], port, rate_hz=10.0)
    proc = subprocess.Popen([sys.executable, "-m", "mission.cli", "follow", "--connect", sim.ports.api_url,
                             "--target", f"udpin://0.0.0.0:{port}", "--distance-m", "5", "--height-m", "5"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 90.0
        while sender.walking_since is None and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.2)
        assert sender.walking_since is not None, "follow never engaged"
        time.sleep(12.0)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        sender.stop()
    print(out, err)
    assert proc.returncode == 0, err
    assert "Hold: stopped" in out
    assert "Traceback" not in err
    time.sleep(1.5)
    seen = gcs.snapshot()
    assert seen.mode == Px4Mode.LOITER and seen.armed and -seen.position_ned_m[2] > 3.0
