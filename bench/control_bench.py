"""Benchmark of the controllers: MPC solve time per horizon, Ruckig step time, the
follower's 50 Hz step, and closed-loop runs side by side with the PD baseline and
with a model of PX4 Follow-Me on the same walk (``controllers.px4_follow_me``).

Run:  .venv/bin/python bench/control_bench.py [--out DIR] [--quick]

Prints medians and p99 (milliseconds / microseconds) and ratios against
baselines run in the same process (cold-started OSQP, the proxqp QP solver),
and writes ``control_bench.json``, ``closed_loop.png`` and ``band.png`` to
``--out`` (default: /tmp/buddydrone-control-bench).  Target (issue 6): MPC
median under 5 ms and p99 under 15 ms at horizon 20 on this CPU.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from controllers.follower import Follower, FollowerConfig, VehicleKinematics
from controllers.geometry import derive_band, paper_segment, plot_band
from controllers.mpc import MpcFollower, MpcProblemInput
from controllers.smoothing import MotionLimits, SetpointSmoother, follower_limits
from sitl.evaluation import (
    PX4_FOLLOW_ME_1HZ,
    PX4_FOLLOW_ME_10HZ,
    PX4_FOLLOW_ME_NOISY,
    FixStream,
    follow_metrics,
    plot_runs,
    run_closed_loop,
)
from sitl.walker import Walker, px4_followme_walk


def _beats(ours: float, px4: float, figure: str) -> bool:
    """Strictly better than PX4 Follow-Me (a larger minimum distance, a smaller anything else)."""
    return ours > px4 if figure == "distance_min_m" else ours < px4


def _stats(samples_s: list[float], scale: float) -> dict[str, float]:
    a = np.asarray(samples_s) * scale
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)), "max": float(a.max()), "n": len(a)}


def mpc_solve_times(horizon: int, cold: bool = False, solver: str = "osqp", walk_s: float | None = None) -> dict:
    """Solve along the PX4 walk (ideal tracking of the plan), as the follower would at 10 Hz."""
    base = Follower(FollowerConfig(horizon_steps=horizon)).mpc.config
    from dataclasses import replace

    mpc = MpcFollower(replace(base, qp_solver=solver))
    cfg = FollowerConfig()
    band = derive_band(cfg.camera, cfg.vip, cfg.band)
    target = band.largest_margin_point()
    walker = Walker(px4_followme_walk(), seed=0)
    p, v, a, yaw, yr = np.array([-6.0, 2.0, -4.5]), np.zeros(3), np.zeros(3), 0.0, 0.0
    heading = 0.0
    times, statuses = [], {}
    t = 0.0
    while not walker.state.finished and (walk_s is None or t < walk_s):
        s = walker.step(0.1)
        t = s.time_s
        if np.linalg.norm(s.velocity_ned_m_s[:2]) > 0.3:
            want = math.atan2(s.velocity_ned_m_s[1], s.velocity_ned_m_s[0])
            heading += float(np.clip(math.remainder(want - heading, 2 * math.pi), -0.06, 0.06))
        if cold:
            mpc.reset()
        plan = mpc.solve(MpcProblemInput(t, p, v, a, yaw, yr, s.position_ned_m, s.velocity_ned_m_s, heading, cfg.vip.height_m,
                                         target.distance_m, target.height_above_head_m, band))
        times.append(plan.solve_time_s)
        statuses[plan.status] = statuses.get(plan.status, 0) + 1
        p, v, a, yaw, yr = plan.state_at(t + base.step_s)
    out = _stats(times, 1e3)
    out["statuses"] = statuses
    return out


def ruckig_step_times(n: int = 20000) -> dict:
    sm = SetpointSmoother(follower_limits(MotionLimits()), 0.02)
    sm.reset(0.0, np.zeros(3), np.zeros(3), np.zeros(3), 0.0)
    rng = np.random.default_rng(0)
    times = []
    for i in range(n):
        if i % 5 == 0:
            sm.set_target(rng.uniform(-5, 5, 3), rng.uniform(-1, 1, 3), np.zeros(3), rng.uniform(-3, 3), 0.0, arrive_in_s=0.1)
        t0 = time.perf_counter()
        sm.step()
        times.append(time.perf_counter() - t0)
    return _stats(times, 1e6)


def follower_step_times(seconds: float = 60.0) -> dict:
    """The whole 50 Hz step (estimator, MPC every 5th step, Ruckig) against a vehicle that tracks perfectly."""
    f = Follower(FollowerConfig())
    walker = Walker(px4_followme_walk(), seed=1)
    times = []
    p, v, yaw = np.array([-7.0, 0.0, -5.3]), np.zeros(3), 0.0
    for i in range(int(seconds / 0.02)):
        t = i * 0.02
        if i % 5 == 0:
            f.observe_vip(t, walker.state.position_ned_m)
        t0 = time.perf_counter()
        sp = f.step(t, VehicleKinematics(t, p, v, yaw))
        times.append(time.perf_counter() - t0)
        p, v, yaw = sp.position_ned_m, sp.velocity_ned_m_s, sp.yaw_rad
        walker.step(0.02)
    return _stats(times, 1e3)


# PX4's figures the model of PX4 Follow-Me can be compared on: it has no home-altitude drift, so
# its height error is 0 and that figure is the table's alone
_MODEL_FIGURES = [k for k in PX4_FOLLOW_ME_10HZ if k != "height_rms_m"]


def fix_phase_sweep(legs: list, config: FollowerConfig, phases: int = 10) -> dict:
    """The 1 Hz column at ``phases`` phases of the fixes against the walk (FixStream.phase_s).

    Why: at 1 Hz the figures hang on how far into a turn the first fix that shows it comes
    (a live FOLLOW_TARGET stream has any phase); one phase alone flatters or wrongs a follower.
    Our follower and the PX4 model fly the same phases; each is counted against PX4's 1 Hz column.
    """
    out: dict = {}
    for kind in ("mpc", "px4"):
        per_phase = []
        for i in tqdm(range(phases), desc=f"1 Hz fix phases ({kind})", unit="run"):
            phase = i / phases
            m = follow_metrics(run_closed_loop(kind, legs, seed=0, config=config, fixes=FixStream(rate_hz=1.0, phase_s=phase)),
                               legs, config=config)
            lost = [k for k in _MODEL_FIGURES if not _beats(m[k], PX4_FOLLOW_ME_1HZ[k], k)]
            per_phase.append({"phase_s": phase, "figures": m, "lost": lost})
        out[kind] = per_phase
    print(f"\n1 Hz column over {phases} fix phases (PX4 walk; figures beaten of PX4's {len(_MODEL_FIGURES)},"
          " the height left out as the model has none):")
    print(f"{'figure':28s}{'mpc median':>12s}{'mpc worst':>11s}{'model median':>14s}{'model worst':>13s}{'PX4 table':>11s}")
    for k in _MODEL_FIGURES:
        worst = min if k == "distance_min_m" else max
        cells = []
        for kind in ("mpc", "px4"):
            values = [r["figures"][k] for r in out[kind]]
            cells += [float(np.median(values)), worst(values)]
        print(f"{k:28s}{cells[0]:12.2f}{cells[1]:11.2f}{cells[2]:14.2f}{cells[3]:13.2f}{PX4_FOLLOW_ME_1HZ[k]:11.2f}")
    for kind, label in (("mpc", "mpc 5m/5m 1 Hz"), ("px4", "px4 model 1 Hz")):
        won = [len(_MODEL_FIGURES) - len(r["lost"]) for r in out[kind]]
        print(f"{label}: beats PX4's 1 Hz column on {' / '.join(map(str, won))} of {len(_MODEL_FIGURES)} figures (phases 0 .. {(phases - 1) / phases:g} s)")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="/tmp/buddydrone-control-bench", help="folder for JSON and PNG results")
    ap.add_argument("--quick", action="store_true", help="shorter runs (about a quarter of the walk)")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    walk_s = 25.0 if args.quick else None
    results: dict = {}

    jobs = [(f"mpc_osqp_warm_N{n}", {"horizon": n}) for n in (10, 20, 40)]
    jobs += [("mpc_osqp_cold_N20", {"horizon": 20, "cold": True}), ("mpc_proxqp_warm_N20", {"horizon": 20, "solver": "proxqp"})]
    # on a shared 2-core machine one run's median moves by 30 % with the load: N=20 is timed three
    # times and judged on the middle run
    jobs += [(f"mpc_osqp_warm_N20_repeat{i}", {"horizon": 20}) for i in (2, 3)]
    for name, kw in tqdm(jobs, desc="MPC solve times", unit="config"):
        results[name] = mpc_solve_times(walk_s=walk_s, **kw)
    results["ruckig_step_us"] = ruckig_step_times(5000 if args.quick else 20000)
    results["follower_step_ms"] = follower_step_times(15.0 if args.quick else 60.0)

    print("\nMPC solve time (ms), PX4 Follow-Me walk, 10 Hz, warm-started OSQP unless named:")
    print(f"{'config':28s}{'median':>9s}{'p99':>9s}{'max':>9s}{'solves':>8s}  statuses")
    for name, _kw in jobs:
        r = results[name]
        print(f"{name:28s}{r['median']:9.2f}{r['p99']:9.2f}{r['max']:9.2f}{r['n']:8d}  {r['statuses']}")
    w20 = results["mpc_osqp_warm_N20"]
    print(f"ratio cold/warm (N=20, median): {results['mpc_osqp_cold_N20']['median'] / w20['median']:.2f}x;"
          f" proxqp/osqp: {results['mpc_proxqp_warm_N20']['median'] / w20['median']:.2f}x")
    repeats = [results[n] for n in ("mpc_osqp_warm_N20", "mpc_osqp_warm_N20_repeat2", "mpc_osqp_warm_N20_repeat3")]
    medians = sorted(r["median"] for r in repeats)
    p99s = sorted(r["p99"] for r in repeats)
    results["mpc_osqp_warm_N20_over_repeats"] = {"median_of_medians": medians[1], "median_of_p99s": p99s[1],
                                                  "medians": medians, "p99s": p99s}
    print(f"N=20 warm, three runs: medians {' / '.join(f'{m:.2f}' for m in medians)} ms, "
          f"p99 {' / '.join(f'{q:.2f}' for q in p99s)} ms")
    target_ok = medians[1] < 5.0 and p99s[1] < 15.0
    print(f"target at N=20 (middle run's median < 5 ms, p99 < 15 ms): {'met' if target_ok else 'NOT met'}")
    r = results["ruckig_step_us"]
    print(f"Ruckig step (xyz + yaw): median {r['median']:.1f} us, p99 {r['p99']:.1f} us")
    r = results["follower_step_ms"]
    print(f"Follower 50 Hz step (MPC every 5th): median {r['median']:.3f} ms, p99 {r['p99']:.2f} ms, max {r['max']:.2f} ms")

    # closed loop, the PX4 comparison set-up (5 m / 5 m) and the band target
    legs = px4_followme_walk()
    rows = {}
    logs = []
    px4 = FollowerConfig(target_distance_m=5.0, target_height_m=5.0)
    # (name, config, controller, fix rate Hz, fix noise m, fix velocity noise m/s or None for
    # positions only, the PX4 column it is compared with).  The "+vel" runs send each fix with
    # the walker's velocity, as FOLLOW_TARGET does with its velocity bit set (QGroundControl,
    # when the phone reports a ground speed and direction; MAVSDK's follow_me sets only the
    # position bit): 5 cm/s from a tracker, 0.3 m/s with the 1 m of position noise of a phone,
    # whose GNSS Doppler speed is good to a few tenths of a m/s.
    runs = [("mpc 5m/5m", px4, "mpc", 10.0, 0.0, None, "px4 follow-me 10 Hz"),
            ("pd 5m/5m", px4, "pd", 10.0, 0.0, None, None),
            ("mpc band target", FollowerConfig(), "mpc", 10.0, 0.0, None, None),
            ("mpc 5m/5m 1 Hz", px4, "mpc", 1.0, 0.0, None, "px4 follow-me 1 Hz"),
            ("mpc 5m/5m 1 m noise", px4, "mpc", 10.0, 1.0, None, "px4 10 Hz 1 m noise"),
            ("mpc +vel 10 Hz", px4, "mpc", 10.0, 0.0, 0.05, "px4 follow-me 10 Hz"),
            ("mpc +vel 1 Hz", px4, "mpc", 1.0, 0.0, 0.05, "px4 follow-me 1 Hz"),
            ("mpc +vel 1 m noise", px4, "mpc", 10.0, 1.0, 0.3, "px4 10 Hz 1 m noise"),
            # PX4 Follow-Me's algorithm on the same walk (controllers.px4_follow_me, through the
            # same mock position controller): the same-process baseline beside the table's figures
            ("px4 model 10 Hz", px4, "px4", 10.0, 0.0, None, None),
            ("px4 model 1 Hz", px4, "px4", 1.0, 0.0, None, None),
            ("px4 model 1 m noise", px4, "px4", 10.0, 1.0, None, None)]
    same_walk = {"mpc 5m/5m": "px4 model 10 Hz", "mpc 5m/5m 1 Hz": "px4 model 1 Hz", "mpc 5m/5m 1 m noise": "px4 model 1 m noise"}
    for name, cfg, kind, rate, noise, vel_noise, _ref in tqdm(runs, desc="closed-loop runs", unit="run"):
        log = run_closed_loop(kind, legs, seed=0, config=cfg, fixes=FixStream(rate_hz=rate, noise_m=noise, velocity_noise_m_s=vel_noise))
        log.name = name
        rows[name] = follow_metrics(log, legs, config=cfg)
        logs.append(log)
    rows["px4 follow-me 10 Hz"] = PX4_FOLLOW_ME_10HZ
    rows["px4 follow-me 1 Hz"] = PX4_FOLLOW_ME_1HZ
    rows["px4 10 Hz 1 m noise"] = PX4_FOLLOW_ME_NOISY
    results["closed_loop"] = rows
    keys = list(PX4_FOLLOW_ME_10HZ) + ["in_band_share", "vip_in_image_share", "min_horizontal_clearance_m"]
    # the PX4 model's runs on the same walk, then the table's columns
    px4_names = [*same_walk.values(), "px4 follow-me 10 Hz", "px4 follow-me 1 Hz", "px4 10 Hz 1 m noise"]
    with_vel = [name for name, *_rest, vel_noise, _ref in runs if vel_noise is not None]
    positions_only = [name for name, _cfg, kind, *_rest, vel_noise, _ref in runs if vel_noise is None and kind != "px4"]
    for title, names in (("positions only", positions_only), ("fixes with the velocity", with_vel)):
        print(f"\nClosed loop on the PX4 Follow-Me walk, {title} (figures after 10 s; PX4 columns from px4-facts.md):")
        print(f"{'figure':28s}" + "".join(f"{n:>21s}" for n in names + px4_names))
        for k in keys:
            print(f"{k:28s}" + "".join(f"{rows[n].get(k, float('nan')):21.2f}" for n in names + px4_names))
    results["losses_to_px4"] = {}
    for name, _cfg, _kind, _rate, _noise, _vel_noise, ref in runs:
        if ref is None:
            continue
        lost = [k for k in PX4_FOLLOW_ME_10HZ if not _beats(rows[name][k], rows[ref][k], k)]
        results["losses_to_px4"][name] = lost
        print(f"{name} vs {ref}: beats PX4 on {len(PX4_FOLLOW_ME_10HZ) - len(lost)} of {len(PX4_FOLLOW_ME_10HZ)} figures"
              + (f"; not on {', '.join(lost)}" if lost else ""))
    results["losses_to_px4_model_same_walk"] = {}
    for name, model in same_walk.items():
        lost = [k for k in _MODEL_FIGURES if not _beats(rows[name][k], rows[model][k], k)]
        results["losses_to_px4_model_same_walk"][name] = lost
        print(f"{name} vs {model} (same walk): beats it on {len(_MODEL_FIGURES) - len(lost)} of {len(_MODEL_FIGURES)} figures"
              + (f"; not on {', '.join(lost)}" if lost else ""))
    results["fix_phase_sweep_1hz"] = fix_phase_sweep(legs, px4, phases=5 if args.quick else 10)
    shown = [logs[0], logs[1], next(log for log in logs if log.name == "px4 model 10 Hz")]
    plot_runs(shown, [rows[log.name] for log in shown], str(out / "closed_loop.png"),
              "MPC follower vs PD baseline and the PX4 Follow-Me model, PX4 Follow-Me walk, 5 m / 5 m, 10 Hz")
    cfg = FollowerConfig()
    band = derive_band(cfg.camera, cfg.vip, cfg.band)
    plot_band(band, str(out / "band.png"), band.largest_margin_point())
    seg = paper_segment(band)
    results["band"] = {"target": vars(band.largest_margin_point()),
                       "paper_segment": None if seg is None else {k: float(v) if isinstance(v, (int, float, np.floating)) else v
                                                                  for k, v in vars(seg).items()}}
    (out / "control_bench.json").write_text(json.dumps(results, indent=2, default=float))
    print(f"\nwrote {out / 'control_bench.json'}, {out / 'closed_loop.png'}, {out / 'band.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
