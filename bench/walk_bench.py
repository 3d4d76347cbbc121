"""How fast the simulated guided walk runs, and where its time goes (issue 21's bench).

The walk is ``buddydrone simulate``'s: the mock autopilot in-process over real
MAVLink/UDP, MAVSDK, the walk manager and the MPC follower at 50 Hz of
simulated time, the simulated VIP's FOLLOW_TARGET at 10 Hz, the synthetic
camera (640x480) and the local planner at 2 Hz.  Each run walks the same short
route (95 m on Schoolhill) at one ``--speedup``; the first speedup is the
baseline the others are compared with, in the same process.

Printed per run: the simulated-time factor achieved (walk seconds per wall
second), the control loop's lateness behind its 50 Hz schedule (walk time,
p50/p99/max: a lagging loop streams late setpoints), the follower's step and
each perception stage (wall ms, median/p99), and the walk's outcome (arrived,
in band, VIP in the image).

Run:  .venv/bin/python bench/walk_bench.py [--speedups 2,4,8] [--scenario default] [--out DIR]
About 1 minute per run at 2x, less at higher speedups.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from flightstack.mavsdk_logs import route_mavsdk_logs  # noqa: E402
from sitl.guided_walk import GuidedWalk, GuidedWalkConfig  # noqa: E402

START = (57.147814, -2.102293)
END = (57.14786, -2.10072)  # ~95 m east along Schoolhill


def one_walk(speedup: float, scenario: str, instance: int, out: Path | None) -> dict:
    walk = GuidedWalk(GuidedWalkConfig(start=START, destination=END, speedup=speedup, scenario=scenario, instance=instance,
                                       out_dir=out, save_frames=0, speech_wavs=False))
    started = time.monotonic()
    report = asyncio.run(walk.run(say=lambda line: None))
    wall = time.monotonic() - started
    r = report.to_json()
    sim = r["duration_s"] or 0.0
    timing = r["timing"]
    return {
        "speedup_asked": speedup,
        "sim_time_factor": round(sim / max(1e-6, wall), 2),
        "walk_s": round(sim, 1), "wall_s": round(wall, 1),
        "loop_lateness_ms": timing.get("loop_lateness", {}),
        "follower_step_ms": timing.get("follower_step", {}),
        "perception_ms": {k: {"median": v.get("median_ms"), "p99": v.get("p99_ms")} for k, v in timing.get("perception", {}).items()},
        "offboard_rate_hz": r["offboard_stream"].get("rate_hz"),
        "arrived": r["arrived"], "in_band_share": r["in_band_share"], "vip_in_image_share": r["vip_in_image_share"],
        "vip_collisions": r["vip_collisions"],
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--speedups", default="2,4,8", help="comma-separated; the first is the baseline (default 2,4,8)")
    parser.add_argument("--scenario", default="default")
    parser.add_argument("--instance", type=int, default=19, help="mock instance (ports 14540+N)")
    parser.add_argument("--out", type=Path, default=Path("/tmp/buddydrone-walk-bench"))
    args = parser.parse_args()
    route_mavsdk_logs()
    speedups = [float(v) for v in args.speedups.split(",")]
    runs = []
    for k, speedup in enumerate(speedups):
        print(f"walk {k + 1}/{len(speedups)} at {speedup:g}x ...", flush=True)
        runs.append(one_walk(speedup, args.scenario, args.instance, args.out / f"x{speedup:g}"))
        print(json.dumps(runs[-1], indent=1), flush=True)
    base = runs[0]
    print("\nspeedup  achieved  vs base  loop late p99 (walk ms)  follower p99 (ms)  render p99 (ms)  in band  in image  arrived")
    for r in runs:
        ratio = r["sim_time_factor"] / max(1e-6, base["sim_time_factor"])
        late = r["loop_lateness_ms"].get("p99_ms")
        render = r["perception_ms"].get("capture", {}).get("p99")
        print(f"{r['speedup_asked']:7g}  {r['sim_time_factor']:8.2f}  {ratio:7.2f}  {late!s:>23}  {r['follower_step_ms'].get('p99_ms')!s:>17}  "
              f"{render!s:>15}  {r['in_band_share']!s:>7}  {r['vip_in_image_share']!s:>8}  {r['arrived']}")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "walk_bench.json").write_text(json.dumps(runs, indent=2))
    print(f"wrote {args.out / 'walk_bench.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
