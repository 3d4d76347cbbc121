"""Per-stage timings of the perception pipeline at 640x480 on this CPU.

Prints median and p99 per stage (render, detect, track, depth, segment,
planner) and frames per second for the default (synthetic) pipeline and
for each real backend that is installed, plus each pipeline's frame time as
a ratio to the default one measured in the same process.  Writes JSON and a
PNG bar chart into --out.

    .venv/bin/python bench/perception_bench.py [--frames 90] [--out bench-out] [--onnx PATH]

Targets (issue 5): planner under 2 ms per frame, default pipeline >= 30 fps.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from perception.pipeline import PerceptionPipeline, PipelineConfig
from sitl.camera import SyntheticCamera
from sitl.world import scenario_parked_cars

STAGES = ("render", "detect", "track", "depth", "segment", "planner")


def available_configs(onnx_path: str | None) -> dict[str, PipelineConfig]:
    configs = {"default (synthetic)": PipelineConfig()}
    configs["yolo-fastest + ground-plane"] = PipelineConfig(detector="yolo-fastest", depth="ground-plane")
    configs["yolo-fastest-xl + ground-plane"] = PipelineConfig(detector="yolo-fastest-xl", depth="ground-plane")
    try:
        import ai_edge_litert  # noqa: F401

        configs["synthetic + pydnet"] = PipelineConfig(depth="pydnet")
        configs["yolo-fastest-xl + pydnet"] = PipelineConfig(detector="yolo-fastest-xl", depth="pydnet")
    except ImportError:
        print("ai-edge-litert not installed: skipping the PyDNet backend")
    if onnx_path:
        configs[f"onnx {Path(onnx_path).name}"] = PipelineConfig(detector=f"onnx:{onnx_path}", depth="ground-plane")
    return configs


def run_config(name: str, config: PipelineConfig, frames: int, warmup: int = 5) -> dict:
    scenario = scenario_parked_cars()
    camera = SyntheticCamera(scenario.world)
    pipeline = PerceptionPipeline(config)
    per_stage: dict[str, list[float]] = {s: [] for s in STAGES}
    totals: list[float] = []
    dn = scenario.drone_position_ned_m
    for k in tqdm(range(frames + warmup), desc=name, leave=False):
        t = k / 30.0
        north = 0.5 * t  # VIP and drone walk north slowly
        t0 = time.perf_counter()
        frame = camera.render((dn[0] + north, dn[1], dn[2]), 0.0, (scenario.vip_north_m + north, scenario.vip_east_m), 0.0, t)
        render_s = time.perf_counter() - t0
        result = pipeline.process(frame)
        total = time.perf_counter() - t0
        if k < warmup:
            continue
        per_stage["render"].append(render_s)
        for s in STAGES[1:]:
            per_stage[s].append(result.timings_s.get(s, 0.0))
        totals.append(total)
    summary = {s: {"median_ms": statistics.median(v) * 1e3, "p99_ms": float(np.percentile(v, 99)) * 1e3} for s, v in per_stage.items()}
    frame_ms = statistics.median(totals) * 1e3
    return {"name": name, "stages": summary, "frame_median_ms": frame_ms,
            "frame_p99_ms": float(np.percentile(totals, 99)) * 1e3, "fps": 1000.0 / frame_ms, "frames": frames}


def plot(results: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 0.6 * len(results) + 1.8))
    left = np.zeros(len(results))
    for stage in STAGES:
        values = np.array([r["stages"][stage]["median_ms"] for r in results])
        ax.barh([r["name"] for r in results], values, left=left, label=stage)
        left += values
    ax.axvline(1000 / 30, color="k", ls="--", lw=1, label="30 fps budget")
    ax.set_xlabel("median time per 640x480 frame (ms)")
    ax.invert_yaxis()
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=90)
    parser.add_argument("--out", default="bench-out")
    parser.add_argument("--onnx", default=None, help="a YOLOv8 ONNX export to time as well")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    results = [run_config(name, cfg, args.frames) for name, cfg in available_configs(args.onnx).items()]
    base = results[0]["frame_median_ms"]
    header = f"{'pipeline':32s} " + " ".join(f"{s:>15s}" for s in STAGES) + f" {'frame':>14s} {'fps':>6s} {'x default':>9s}"
    print("median / p99 ms per stage, 640x480, this CPU")
    print(header)
    for r in results:
        cells = " ".join(f"{r['stages'][s]['median_ms']:6.2f} /{r['stages'][s]['p99_ms']:6.2f}" for s in STAGES)
        r["ratio_to_default"] = r["frame_median_ms"] / base
        print(f"{r['name']:32s} {cells} {r['frame_median_ms']:6.2f} /{r['frame_p99_ms']:6.2f} {r['fps']:6.1f} {r['ratio_to_default']:9.2f}")
    planner = results[0]["stages"]["planner"]
    print(f"planner (default): median {planner['median_ms']:.2f} ms, p99 {planner['p99_ms']:.2f} ms (target < 2 ms)")
    print(f"default pipeline incl. render: {results[0]['fps']:.1f} fps (target >= 30)")
    (out / "perception_bench.json").write_text(json.dumps(results, indent=2) + "\n")
    plot(results, out / "perception_bench.png")
    print(f"wrote {out / 'perception_bench.json'} and {out / 'perception_bench.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
