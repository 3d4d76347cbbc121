"""``buddydrone simulate --connect``: the simulated walk (simulated VIP, synthetic camera, local planner) flown
by real PX4 SITL, home at the walk's start, a ground station connected; PX4 is the clock (real time)."""

from __future__ import annotations

import json

from mission.cli import main

START = (57.1478141, -2.1022926)  # Schoolhill, Aberdeen (on the bundled map)
END = (57.14786, -2.10072)  # ~95 m east along the same street


def test_simulate_flies_the_walk_on_real_px4_with_the_camera_and_the_truth(px4_factory, tmp_path, capsys):
    sim, gcs = px4_factory(home=(START[0], START[1], 60.0))
    out = tmp_path / "walk"
    code = main(["simulate", "--connect", sim.ports.api_url, "--from", f"{START[0]},{START[1]}", "--to", f"{END[0]},{END[1]}",
                 "--instance", str(40 + sim.instance), "--out", str(out)])  # --instance: the VIP's port only (no mock)
    printed = capsys.readouterr().out
    print(printed[-3000:])
    report = json.loads((out / "walk.json").read_text())
    assert code == 0 and report["arrived"] and report["end_state"] == "done", report["transitions"][-3:]
    assert report["timing"]["clock_speedup"] == 1.0  # PX4's real time, not the mock's clock
    assert report["guidance"] == "camera" and report["perception"]["decisions"] > 100
    # the truth from PX4's own estimate; 1 touch (-0.04 m) in the run that set this bound, as on the mock
    # (ALLOWED_COLLISIONS in tests/integration/test_simulate_scenarios.py)
    assert report["vip_collisions"] <= 2 and report["vip_in_image_share"] >= 0.95
    assert report["in_band_share"] > 0.9, report["in_band_share"]
    assert not gcs.snapshot().armed  # landed and disarmed by PX4 at the destination
