"""Seeded sweeps of ``buddydrone simulate``: how often the guided VIP touches something, with its spread,
and whether a change moved it (issue 21's safety figures over many walks, not one).

One walk says little: in lockstep the walk is not bit-for-bit repeatable (telemetry reaches the loop
through MAVSDK's threads in wall time), and the same code touched 1, 2 and 5 times in three runs of one
seed.  So a change to the planner or the cues is judged over many seeds, and against the code before it
run in the same hour on the same machine: each ``--tree`` is a checkout (its own ``mission``,
``perception``... on ``PYTHONPATH``; the first is the baseline), and the walks of the trees are
interleaved seed by seed, so a busy minute hits both.

Each walk is ``python -m mission.cli simulate --scenario S --seed N --instance I --out DIR`` in its own
process (``--jobs`` at a time, each on its own mock instance from ``--instance-base``), so what is
measured is exactly what a user runs.  Printed as each walk ends: its collisions, minimum clearance and
wall time; at the end, per tree: collisions in all, per walk (mean, with a 95 % bootstrap interval
over seeds) and per 100 m walked, the share of walks without one, arrivals, the worst in-band and
in-image shares; per later tree, the paired difference against the baseline seed by seed (mean, with its
bootstrap interval: an interval over 0 says the change is within the spread).  Written to ``--out``:
``sweep.json`` (every walk's figures and the summary), ``sweep.png`` (collisions and minimum clearance
per seed, per tree) and each walk's own report folder.

Run:  .venv/bin/python bench/scenario_sweep.py --scenario crowded --seeds 0-11 [--tree . --tree /tmp/other]
      [--jobs 2] [--from LAT,LON --to LAT,LON] [--out DIR]
About a minute of wall time per walk of the 95 m default; two jobs on two cores.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
START = "57.147814,-2.102293"  # Schoolhill, Aberdeen, on the bundled map (the scenario tests' walk)
END = "57.14786,-2.10072"  # ~95 m east along the same street
SCENARIOS = ("footpath", "parked-cars", "crowded", "road-closure", "random")
BOOTSTRAP_SAMPLES = 10_000


@dataclass(frozen=True)
class WalkResult:
    """One walk's figures from its walk.json (NaN where the walk did not write one)."""

    tree: int
    seed: int
    ok: bool  # the simulate process ended with 0 and wrote walk.json
    arrived: bool
    collisions: int
    min_clearance_m: float
    in_band_share: float
    vip_in_image_share: float
    walked_m: float
    sim_time_factor: float
    wall_s: float
    error: str = ""


def parse_seeds(text: str) -> list[int]:
    """``0-11`` or ``0,3,7`` or ``0-3,9``: the seeds, in order, each once."""
    seeds: list[int] = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        lo, _, hi = part.partition("-")
        try:
            first, last = int(lo), int(hi) if hi else int(lo)
        except ValueError:
            raise argparse.ArgumentTypeError(f"seeds must be numbers or ranges like 0-11, got {part!r}") from None
        if first < 0 or last < first:
            raise argparse.ArgumentTypeError(f"seed range {part!r} must be 0 <= first <= last")
        seeds.extend(s for s in range(first, last + 1) if s not in seeds)
    if not seeds:
        raise argparse.ArgumentTypeError("no seeds given")
    return seeds


def _number(value: object) -> float:
    return float(value) if isinstance(value, (int, float)) and math.isfinite(float(value)) else math.nan


def run_walk(tree: int, tree_dir: Path, scenario: str, seed: int, instance: int, start: str, end: str,
             out: Path, timeout_s: float) -> WalkResult:
    """One ``buddydrone simulate`` walk of ``tree_dir``'s code in its own process; its figures."""
    out.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tree_dir), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep))
    cmd = [sys.executable, "-m", "mission.cli", "simulate", "--scenario", scenario, "--seed", str(seed),
           "--instance", str(instance), "--from", start, "--to", end, "--out", str(out)]
    began = time.monotonic()
    with open(out / "simulate.log", "w") as log:
        try:
            rc = subprocess.run(cmd, cwd=tree_dir, env=env, stdout=log, stderr=subprocess.STDOUT, timeout=timeout_s,
                                check=False).returncode
        except subprocess.TimeoutExpired:
            rc = None
    wall_s = time.monotonic() - began
    report = out / "walk.json"
    if rc != 0 or not report.exists():
        why = f"timed out after {timeout_s:.0f} s" if rc is None else f"exit {rc}"
        return WalkResult(tree, seed, False, False, 0, math.nan, math.nan, math.nan, math.nan, math.nan, wall_s,
                          f"{why}; see {out / 'simulate.log'}")
    data = json.loads(report.read_text())
    return WalkResult(tree, seed, True, bool(data.get("arrived")), int(data.get("vip_collisions") or 0),
                      _number(data.get("min_clearance_m")), _number(data.get("in_band_share")),
                      _number(data.get("vip_in_image_share")), _number(data.get("walked_m")),
                      _number((data.get("timing") or {}).get("sim_time_factor")), wall_s)


def bootstrap_mean_ci(values: np.ndarray, rng: np.random.Generator) -> tuple[float, float, float]:
    """The mean of ``values`` and its 95 % percentile-bootstrap interval (resampling the seeds)."""
    values = np.asarray(values, float)
    if values.size == 0:
        return math.nan, math.nan, math.nan
    means = rng.choice(values, size=(BOOTSTRAP_SAMPLES, values.size), replace=True).mean(axis=1)
    return float(values.mean()), float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))


def summarise(results: list[WalkResult], n_trees: int, rng: np.random.Generator) -> dict:
    """Per tree: collisions in all, per walk (bootstrap interval) and per 100 m, and the paired change."""
    summary: dict = {"trees": []}
    by_tree = [sorted((r for r in results if r.tree == k and r.ok), key=lambda r: r.seed) for k in range(n_trees)]
    for k, rows in enumerate(by_tree):
        hits = np.array([r.collisions for r in rows], float)
        walked = float(np.nansum([r.walked_m for r in rows]))
        mean, lo, hi = bootstrap_mean_ci(hits, rng)
        summary["trees"].append({
            "tree": k, "walks": len(rows), "failed": sum(1 for r in results if r.tree == k and not r.ok),
            "arrived": sum(r.arrived for r in rows), "collisions": int(hits.sum()),
            "collisions_per_walk": mean, "collisions_per_walk_ci95": [lo, hi],
            "collisions_per_100m": 100.0 * float(hits.sum()) / walked if walked > 0 else math.nan,
            "collision_free_share": float(np.mean(hits == 0)) if hits.size else math.nan,
            "min_clearance_median_m": float(np.nanmedian([r.min_clearance_m for r in rows])) if rows else math.nan,
            "in_band_share_min": float(np.nanmin([r.in_band_share for r in rows])) if rows else math.nan,
            "vip_in_image_share_min": float(np.nanmin([r.vip_in_image_share for r in rows])) if rows else math.nan,
            "sim_time_factor_median": float(np.nanmedian([r.sim_time_factor for r in rows])) if rows else math.nan,
            "wall_s_median": float(np.median([r.wall_s for r in rows])) if rows else math.nan,
        })
    base = {r.seed: r.collisions for r in by_tree[0]}
    summary["paired"] = []
    for k in range(1, n_trees):
        diffs = np.array([r.collisions - base[r.seed] for r in by_tree[k] if r.seed in base], float)
        mean, lo, hi = bootstrap_mean_ci(diffs, rng)
        summary["paired"].append({"tree": k, "seeds": int(diffs.size), "difference_per_walk": mean,
                                  "difference_per_walk_ci95": [lo, hi],
                                  "within_spread": bool(diffs.size == 0 or lo <= 0.0 <= hi)})
    return summary


def plot(results: list[WalkResult], trees: list[Path], seeds: list[int], scenario: str, path: Path) -> None:
    """Collisions and minimum clearance per seed, one bar per tree."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    fig, (top, bottom) = plt.subplots(2, 1, figsize=(max(6.0, 0.6 * len(seeds) * len(trees)), 6.0), sharex=True)
    width = 0.8 / len(trees)
    x = np.arange(len(seeds))
    for k, tree in enumerate(trees):
        rows = {r.seed: r for r in results if r.tree == k}
        hits = [rows[s].collisions if s in rows and rows[s].ok else np.nan for s in seeds]
        clear = [rows[s].min_clearance_m if s in rows else np.nan for s in seeds]
        label = f"tree {k}: {tree.name or tree}" + (" (baseline)" if k == 0 and len(trees) > 1 else "")
        top.bar(x + (k - (len(trees) - 1) / 2) * width, hits, width, label=label)
        bottom.bar(x + (k - (len(trees) - 1) / 2) * width, clear, width, label=label)
    top.set_ylabel("VIP collisions")
    top.set_ylim(0.0, max(1.0, max((r.collisions for r in results), default=0) + 0.5))
    top.yaxis.set_major_locator(MaxNLocator(integer=True))
    top.set_title(f"buddydrone simulate --scenario {scenario}: {len(seeds)} seeds")
    top.legend(fontsize=8)
    bottom.axhline(0.0, color="k", lw=0.8)
    bottom.set_ylabel("min clearance (m)")
    bottom.set_xlabel("seed")
    bottom.set_xticks(x, [str(s) for s in seeds])
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _jsonable(value: object) -> object:
    """NaN and infinity as null: JSON has no NaN, and a reader should not meet one."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    return value


def _jobs(trees: list[Path], seeds: list[int]) -> Iterator[tuple[int, Path, int]]:
    """Seed by seed, every tree: a busy minute of the machine hits the trees alike."""
    for seed in seeds:
        for k, tree in enumerate(trees):
            yield k, tree, seed


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", choices=SCENARIOS, default="crowded")
    parser.add_argument("--seeds", type=parse_seeds, default=parse_seeds("0-11"), help="e.g. 0-11 or 0,3,7 (default 0-11)")
    parser.add_argument("--tree", action="append", type=Path, default=None,
                        help="a checkout whose code walks (repeatable; the first is the baseline; default: this one)")
    parser.add_argument("--jobs", type=int, default=2, help="walks at a time (default 2: one per core here)")
    parser.add_argument("--instance-base", type=int, default=90, help="mock instances used: this and the next --jobs - 1")
    parser.add_argument("--from", dest="start", default=START, help=f"LAT,LON (default {START})")
    parser.add_argument("--to", dest="end", default=END, help=f"LAT,LON (default {END}, ~95 m)")
    parser.add_argument("--timeout", type=float, default=1200.0, help="seconds one walk may take (default 1200)")
    parser.add_argument("--out", type=Path, default=Path("buddydrone-sweep"))
    args = parser.parse_args(argv)
    trees = [t.resolve() for t in (args.tree or [REPO])]
    for tree in trees:
        if not (tree / "mission" / "cli").is_dir():
            parser.error(f"{tree} is not a buddydrone checkout (no mission/cli)")
    if not 1 <= args.jobs <= 8 or not 0 <= args.instance_base <= 99 - (args.jobs - 1):
        parser.error("--jobs must be 1-8 and the instances within 0-99")
    args.out.mkdir(parents=True, exist_ok=True)

    todo = list(_jobs(trees, args.seeds))
    free = list(range(args.instance_base, args.instance_base + args.jobs))
    results: list[WalkResult] = []
    print(f"{len(todo)} walks of {args.scenario} ({len(args.seeds)} seeds x {len(trees)} trees), {args.jobs} at a time", flush=True)
    with ThreadPoolExecutor(max_workers=args.jobs) as pool:
        running: dict[Future, int] = {}
        while todo or running:
            while todo and free:
                k, tree, seed = todo.pop(0)
                instance = free.pop(0)
                out = args.out / f"tree{k}" / f"{args.scenario}_{seed}"
                running[pool.submit(run_walk, k, tree, args.scenario, seed, instance, args.start, args.end, out,
                                    args.timeout)] = instance
            done, _ = wait(running, return_when=FIRST_COMPLETED)
            for fut in done:
                free.append(running.pop(fut))
                r = fut.result()
                results.append(r)
                what = (f"collisions {r.collisions}  min clearance {r.min_clearance_m:.2f} m  "
                        f"{'arrived' if r.arrived else 'DID NOT ARRIVE'}") if r.ok else f"FAILED: {r.error}"
                print(f"[{len(results)}/{len(results) + len(todo) + len(running)}] tree {r.tree} seed {r.seed}: {what}  "
                      f"({r.wall_s:.0f} s)", flush=True)

    summary = summarise(results, len(trees), np.random.default_rng(0))
    for tree, row in zip(trees, summary["trees"]):
        lo, hi = row["collisions_per_walk_ci95"]
        print(f"tree {row['tree']} ({tree}): {row['collisions']} collisions in {row['walks']} walks "
              f"({row['failed']} failed), {row['collisions_per_walk']:.2f} per walk [95 % {lo:.2f}-{hi:.2f}], "
              f"{row['collisions_per_100m']:.2f} per 100 m; collision-free {100 * row['collision_free_share']:.0f} %; "
              f"arrived {row['arrived']}/{row['walks']}; in band >= {row['in_band_share_min']:.3f}, "
              f"VIP in image >= {row['vip_in_image_share_min']:.3f}; sim-time factor {row['sim_time_factor_median']:.2f}x; "
              f"{row['wall_s_median']:.0f} s a walk")
    for row in summary["paired"]:
        lo, hi = row["difference_per_walk_ci95"]
        verdict = "within the spread" if row["within_spread"] else ("fewer" if hi < 0 else "more")
        print(f"tree {row['tree']} - tree 0, seed by seed ({row['seeds']} seeds): {row['difference_per_walk']:+.2f} collisions "
              f"per walk [95 % {lo:+.2f} to {hi:+.2f}]: {verdict}")
    (args.out / "sweep.json").write_text(json.dumps(_jsonable({
        "scenario": args.scenario, "seeds": args.seeds, "trees": [str(t) for t in trees], "start": args.start,
        "end": args.end, "walks": [asdict(r) for r in results], "summary": summary}), indent=1, allow_nan=False))
    plot(results, trees, args.seeds, args.scenario, args.out / "sweep.png")
    print(f"wrote {args.out / 'sweep.json'} and {args.out / 'sweep.png'}")
    return 0 if all(r.ok for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
