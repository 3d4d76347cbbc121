"""How long the synthetic camera takes to render a walk's frame: a baseline ``sitl/camera.py`` against this one.

The frames are the guided walk's (``sitl.guided_walk``): the street along the
walk bench's route (``bench/walk_bench.py``, ~95 m on Schoolhill) built by
``sitl.route_scene.RouteScene`` for each scenario, the VIP on the footpath and
the drone 5-9 m behind them and 2.5-4.5 m up, looking at them.  Every timed
frame has its own yaw, as in a walk (the drone's yaw changes from frame to
frame, so per-yaw ray tables do not repeat); a warm-up pass first builds each
leg's cameras at other yaws.

Both implementations render the same frames in the same process, interleaved
(the order alternates from frame to frame; ``--block N``: N frames each in
turn), so a busy machine slows both alike; each leg gets one camera of each,
with the same seed, swapped in as the scene's camera for its render.  Per
frame, the baseline's memory churn (its ray-table cache) also costs the other
page faults; ``--block 50`` shows each closer to how it runs alone.  Printed: median, p99 and mean render ms
(``RouteScene.render``, as the walk calls it; wall, and the rendering
thread's CPU, which a loaded machine inflates less) of each, the ratios, the minor
page faults per frame (fresh memory: the kernel's time, not numpy's), and how
many frames differ (image, depth, labels, instances, rects; none should).

Run:  .venv/bin/python bench/camera_render_bench.py --baseline /tmp/camera_orig.py
      [--scenarios default,crowded,parked-cars] [--step 0.6] [--seed 0] [--block 1]
``--baseline`` is a copy of the old ``sitl/camera.py`` (e.g. ``git show REV:sitl/camera.py > /tmp/camera_old.py``);
without it, the camera before the speed-up (``git show 006553e:sitl/camera.py``).  About a minute.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
#: the last commit with the ray caster before the render speed-up (the default baseline)
BASELINE_REV = "006553e"
sys.path.insert(0, str(ROOT))

from flightstack.local_frame import LocalFrame  # noqa: E402
from mission.osm_map import load_walk_graph  # noqa: E402
from mission.routing import RoutePlanner  # noqa: E402
from perception.camera import CameraModel  # noqa: E402
from sitl import camera as current  # noqa: E402
from sitl.route_scene import RouteScene, footpath_lateral_range_m  # noqa: E402
from sitl.scenarios import scenario  # noqa: E402

START = (57.147814, -2.102293)  # bench/walk_bench.py's route
END = (57.14786, -2.10072)
FIELDS = ("image_bgr", "depth_m", "labels", "instances")


def load_baseline(path: str | None):
    """The baseline camera module: from ``path``, or the committed sitl/camera.py."""
    if path is None:
        text = subprocess.run(["git", "show", f"{BASELINE_REV}:sitl/camera.py"], cwd=ROOT, check=True, capture_output=True, text=True).stdout
        tmp = tempfile.NamedTemporaryFile("w", suffix="_camera_baseline.py", delete=False)
        tmp.write(text)
        tmp.close()
        path = tmp.name
    spec = importlib.util.spec_from_file_location("camera_baseline", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules["camera_baseline"] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def walk_frames(names: list[str], step_m: float, seed: int) -> list[tuple]:
    """(scene, along, vip NE, drone NED, yaw, time) of typical frames along the route, per scenario."""
    frame = LocalFrame(START[0], START[1], 0.0)
    route = RoutePlanner(load_walk_graph()).route(START, END)
    path = np.asarray(frame.to_ned(route.latitudes_deg, route.longitudes_deg), float).reshape(-1, 3)[:, :2]
    left, right = footpath_lateral_range_m()
    camera = CameraModel()
    out = []
    for k, name in enumerate(names):
        world = scenario(name, seed + k)
        scene = RouteScene(path, camera, seed=world.seed, closures_ne_m=world.closures_ne_m(frame), mix=world.obstacles)
        rng = np.random.default_rng(seed + k)
        along = 3.0
        while along < scene.length_m - 0.5:
            vip = scene.route_point(along, float(rng.uniform(left, right)))
            drone_ne = scene.route_point(max(0.0, along - float(rng.uniform(5.0, 9.0))), float(rng.uniform(-1.5, 1.5)))
            d = vip - drone_ne
            yaw = math.atan2(d[1], d[0]) + float(rng.normal(0.0, 0.1))
            drone = np.array([drone_ne[0], drone_ne[1], -float(rng.uniform(2.5, 4.5))])
            out.append((scene, along, vip, drone, yaw, along / 1.2))
            along += step_m
    return out


def differs(a, b) -> list[str]:
    bad = [f for f in FIELDS if getattr(a, f).dtype != getattr(b, f).dtype
           or not np.array_equal(getattr(a, f), getattr(b, f), equal_nan=True)]
    if a.rects != b.rects or a.vip_instance != b.vip_instance:
        bad.append("rects/vip")
    return bad


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", help="path of the old sitl/camera.py (default: git show 006553e:sitl/camera.py, before the speed-up)")
    parser.add_argument("--scenarios", default="default,crowded,parked-cars")
    parser.add_argument("--step", type=float, default=0.6, help="metres walked between frames (0.6: 2 Hz at 1.2 m/s, the walk's)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--block", type=int, default=1,
                        help="frames rendered by one implementation before the other takes its turn (1: alternate per frame)")
    args = parser.parse_args()

    baseline = load_baseline(args.baseline)
    frames = walk_frames(args.scenarios.split(","), args.step, args.seed)
    cameras: dict[int, tuple] = {}
    for scene, along, *_ in frames:
        leg = scene.leg_at(along)
        if id(leg) not in cameras:
            cameras[id(leg)] = (baseline.SyntheticCamera(leg.world, scene.camera_model, seed=1),
                                current.SyntheticCamera(leg.world, scene.camera_model, seed=1))

    faults = [0, 0]
    cpu_ms: list[list[float]] = [[], []]

    def render(which: int, scene, along, vip, drone, yaw, t):
        leg = scene.leg_at(along)
        leg.camera = cameras[id(leg)][which]
        before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        start, cpu = time.perf_counter(), time.thread_time()
        frame = scene.render(along, vip, drone, yaw, t)
        elapsed = (time.perf_counter() - start) * 1e3
        cpu_ms[which].append((time.thread_time() - cpu) * 1e3)
        faults[which] += resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before
        return frame, elapsed

    for scene, along, vip, drone, yaw, t in frames:  # warm-up: cameras, pieces, caches (at other yaws)
        for which in (0, 1):
            render(which, scene, along, vip, drone, yaw + 0.013, t)
    ms = [[], []]
    faults[:] = [0, 0]
    cpu_ms[:] = [[], []]
    bad = 0
    block = max(1, args.block)
    for start in range(0, len(frames), block):
        chunk = list(enumerate(frames[start:start + block], start))
        got: dict[int, list] = {i: [None, None] for i, _ in chunk}
        for which in ((0, 1) if (start // block) % 2 == 0 else (1, 0)):
            for i, (scene, along, vip, drone, yaw, t) in chunk:
                got[i][which], dt = render(which, scene, along, vip, drone, yaw, t)
                ms[which].append(dt)
        for i, (a, b) in got.items():
            diff = differs(a, b)
            if diff:
                bad += 1
                print(f"frame {i} differs: {', '.join(diff)}")
    old, new = np.array(ms[0]), np.array(ms[1])
    cpu_old, cpu_new = np.array(cpu_ms[0]), np.array(cpu_ms[1])
    print(f"{len(frames)} frames ({args.scenarios}, every {args.step} m), 640x480; wall ms, and the thread's CPU ms")
    print(f"{'':10s} {'median':>8s} {'p99':>8s} {'mean':>8s} {'cpu med':>8s} {'cpu p99':>8s} {'page faults/frame':>18s}")
    for which, (name, x, c) in enumerate((("baseline", old, cpu_old), ("current", new, cpu_new))):
        print(f"{name:10s} {np.median(x):8.1f} {np.percentile(x, 99):8.1f} {x.mean():8.1f} {np.median(c):8.1f} "
              f"{np.percentile(c, 99):8.1f} {faults[which] / len(x):18.0f}")
    print(f"{'ratio':10s} {np.median(old) / np.median(new):8.2f} {np.percentile(old, 99) / np.percentile(new, 99):8.2f} "
          f"{old.mean() / new.mean():8.2f} {np.median(cpu_old) / np.median(cpu_new):8.2f} "
          f"{np.percentile(cpu_old, 99) / np.percentile(cpu_new, 99):8.2f}")
    print(f"frames that differ: {bad} of {len(frames)}")


if __name__ == "__main__":
    main()
