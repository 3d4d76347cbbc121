"""How fast the simulated guided walk runs, and where its time goes (issue 21's bench).

The walk is ``buddydrone simulate``'s: the mock autopilot in-process over real
MAVLink/UDP, MAVSDK, the walk manager and the MPC follower at 50 Hz of
simulated time, the simulated VIP's FOLLOW_TARGET at 10 Hz, the synthetic
camera (640x480) and the local planner at 2 Hz.  Each run walks the same short
route (95 m on Schoolhill) in one mode: ``free:K`` (the mock runs free at K
times real time, as before lockstep) or ``lockstep:K`` (the mock waits for the
walk loop, K the ceiling; sitl.lockstep).  The first run is the baseline the
others are compared with, in the same process.

Printed per run: the simulated-time factor of the walk loop (walk seconds per
wall second, take-off to landing) and of the whole run (with connecting and
building the MPC); the loop's lateness behind its 50 Hz schedule (walk time,
p50/p99/max: a lagging loop streams late setpoints); the follower's step and
the camera render (wall ms, median/p99); where the CPU went, per thread (the
walk loop and MAVSDK's callbacks, the mock, the camera and planner workers),
and how much of one core the Python threads took together: they share one
interpreter lock, so near 1.0 the process is bound by it; CPU milliseconds per
simulated second, of the process and by thread (a walk at K times real time
needs K times that per wall second: a target the machine's cores cannot pay
for needs less work per simulated second, not better pacing); the walk's outcome
(arrived, collisions, in band, VIP in the image).

Run:  .venv/bin/python bench/walk_bench.py [--modes free:2,lockstep:4,lockstep:10,lockstep:20] [--out DIR]
About 40 s to a minute per run.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from flightstack.mavsdk_logs import route_mavsdk_logs  # noqa: E402
from sitl.guided_walk import GuidedWalk, GuidedWalkConfig  # noqa: E402

START = (57.147814, -2.102293)
END = (57.14786, -2.10072)  # ~95 m east along Schoolhill
_TICK = os.sysconf("SC_CLK_TCK")


class ThreadCpu:
    """CPU seconds per Python thread (from /proc), sampled while the walk runs: threads that end keep their last figure."""

    def __init__(self) -> None:
        self.seconds: dict[int, tuple[str, float]] = {}
        self._before: dict[int, float] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="bench-cpu", daemon=True)

    def __enter__(self) -> ThreadCpu:
        self._sample()
        self._before = {tid: seconds for tid, (_, seconds) in self.seconds.items()}  # the main thread outlives a run
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._sample()
        self._stop.set()
        self._thread.join()

    def _run(self) -> None:
        while not self._stop.wait(0.25):
            self._sample()

    def _sample(self) -> None:
        for th in threading.enumerate():
            if th.native_id is None or th.name == "bench-cpu":
                continue
            try:
                fields = Path(f"/proc/self/task/{th.native_id}/stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            total = (int(fields[11]) + int(fields[12])) / _TICK
            self.seconds[th.native_id] = (th.name, total - self._before.get(th.native_id, 0.0))

    def by_role(self) -> dict[str, float]:
        roles: dict[str, float] = {}
        for name, seconds in self.seconds.values():
            role = ("mock autopilot" if name.startswith("sitl-") else "walk loop + MAVSDK asyncio" if name == "MainThread"
                    else "camera render + planner (workers)" if name.startswith("asyncio_")
                    else "MAVSDK callbacks" if name.startswith("Dummy") else name)
            roles[role] = roles.get(role, 0.0) + seconds
        return {k: round(v, 1) for k, v in sorted(roles.items(), key=lambda kv: -kv[1])}


def one_walk(mode: str, speedup: float, instance: int, out: Path | None) -> dict:
    walk = GuidedWalk(GuidedWalkConfig(start=START, destination=END, speedup=speedup, lockstep=mode == "lockstep", instance=instance,
                                       out_dir=out, save_frames=0, speech_wavs=False))
    cpu_before = os.times()
    started = time.monotonic()
    with ThreadCpu() as threads:
        report = asyncio.run(walk.run(say=lambda line: None))
    wall = time.monotonic() - started
    cpu = os.times()
    process_cpu = (cpu.user - cpu_before.user) + (cpu.system - cpu_before.system)
    r = report.to_json()
    timing = r["timing"]
    python_cpu = sum(s for _, s in threads.seconds.values())
    gate = walk.gate
    return {
        "mode": f"{mode}:{speedup:g}",
        "loop_sim_time_factor": timing.get("sim_time_factor"),
        "run_sim_time_factor": round((r["duration_s"] or 0.0) / max(1e-6, wall), 2),
        "walk_s": r["duration_s"], "wall_s": round(wall, 1),
        "loop_lateness_ms": timing.get("loop_lateness", {}),
        "follower_step_ms": timing.get("follower_step", {}),
        "render_ms": timing.get("perception", {}).get("capture", {}),
        "held_for_perception_wall_s": timing.get("held_for_perception_wall_s"),
        "lockstep": {"stalls": gate.stalls, "mock_waited_wall_s": round(gate.held_wall_s, 1)} if gate is not None else None,
        "cpu_s": {"process": round(process_cpu, 1), "python_threads": round(python_cpu, 1), "by_thread": threads.by_role()},
        "python_cores": round(python_cpu / max(1e-6, wall), 2),
        # CPU per simulated second over the whole run (set-up included: connecting, building the MPC): a walk at
        # K times real time needs K times this per wall second, and the machine has os.cpu_count() cores' worth
        "cpu_ms_per_sim_s": {"process": round(1000.0 * process_cpu / max(1e-6, r["duration_s"] or 0.0), 1),
                             **{role: round(1000.0 * s / max(1e-6, r["duration_s"] or 0.0), 1)
                                for role, s in threads.by_role().items()}},
        "arrived": r["arrived"], "vip_collisions": r["vip_collisions"], "in_band_share": r["in_band_share"],
        "vip_in_image_share": r["vip_in_image_share"], "cue_latency_s": r["cue_latency_s"],
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--modes", default="free:2,lockstep:4,lockstep:10,lockstep:20",
                        help="comma-separated MODE:K, MODE free or lockstep; the first is the baseline (default %(default)s)")
    parser.add_argument("--instance", type=int, default=19, help="mock instance (ports 14540+N)")
    parser.add_argument("--out", type=Path, default=Path("/tmp/buddydrone-walk-bench"))
    args = parser.parse_args()
    route_mavsdk_logs()
    modes = []
    for item in args.modes.split(","):
        mode, _, k = item.partition(":")
        if mode not in ("free", "lockstep") or not k:
            parser.error(f"a mode is free:K or lockstep:K, got {item!r}")
        modes.append((mode, float(k)))
    runs = []
    for i, (mode, speedup) in enumerate(modes):
        print(f"walk {i + 1}/{len(modes)}: {mode} at {speedup:g}x ...", flush=True)
        runs.append(one_walk(mode, speedup, args.instance, args.out / f"{mode}{speedup:g}"))
        print(json.dumps(runs[-1], indent=1), flush=True)
    base = runs[0]
    print("\nmode           loop x  vs base  run x  late p99/max (walk ms)  follower p99  render med  python cores  "
          "collisions  in band  in image  arrived")
    for r in runs:
        ratio = (r["loop_sim_time_factor"] or 0.0) / max(1e-6, base["loop_sim_time_factor"] or 0.0)
        late = r["loop_lateness_ms"]
        print(f"{r['mode']:<13} {r['loop_sim_time_factor']!s:>7} {ratio:8.2f} {r['run_sim_time_factor']:6.2f}  "
              f"{late.get('p99_ms')!s:>10}/{late.get('max_ms')!s:<11}  {r['follower_step_ms'].get('p99_ms')!s:>12}  "
              f"{r['render_ms'].get('median_ms')!s:>10}  {r['python_cores']:12.2f}  {r['vip_collisions']!s:>10}  "
              f"{r['in_band_share']!s:>7}  {r['vip_in_image_share']!s:>8}  {r['arrived']}")
    print("\nCPU seconds by thread:")
    for r in runs:
        print(f"  {r['mode']:<13} process {r['cpu_s']['process']:5.1f}  {r['cpu_s']['by_thread']}")
    cores = os.cpu_count() or 1
    print(f"\nCPU ms per simulated second (whole run, set-up included); at 10x real time this machine has at most "
          f"{100 * cores} ms ({cores} cores) for the process:")
    for r in runs:
        print(f"  {r['mode']:<13} {r['cpu_ms_per_sim_s']}")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "walk_bench.json").write_text(json.dumps(runs, indent=2))
    print(f"wrote {args.out / 'walk_bench.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
