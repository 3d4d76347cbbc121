"""Routing and re-planning speed: our planner against plain ``networkx.shortest_path``, same graph, same run.

Two graphs: the shipped Aberdeen map, and a synthetic city-scale grid of
100,000+ intersections (317 x 317 blocks of ~80 m with jittered corners, so
lengths differ and shortest paths are unique).  For each graph it times

* route:  a shortest path between random intersection pairs
          (ours: SciPy Dijkstra and haversine A*; baseline: nx.shortest_path, weight="length");
* replan: close an edge in the middle of the current route, then plan again from
          the VIP's position a quarter of the way along (ours: RoutePlanner.replan;
          baseline: nx.shortest_path with a weight function hiding closed edges).

It prints median and p99 in milliseconds and the speed-up (baseline median /
ours).  Target: re-plan under 50 ms on the 100k-node grid.

    .venv/bin/python bench/routing_bench.py [--trials 40] [--grid-side 317] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import math
import random
import sys
import time
from pathlib import Path

import networkx as nx
import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mission.errors import NoRouteError  # noqa: E402
from mission.geodesy import WGS84  # noqa: E402
from mission.network import WalkNetwork  # noqa: E402
from mission.osm_map import load_walk_graph  # noqa: E402
from mission.routing import RoutePlanner  # noqa: E402


def synthetic_city(side: int, block_m: float = 80.0, seed: int = 0) -> nx.MultiDiGraph:
    """A side x side street grid near Aberdeen's latitude, as an osmnx-style MultiDiGraph (both directions)."""
    rng = np.random.default_rng(seed)
    lat0, lon0 = 57.10, -2.20
    rows, cols = np.divmod(np.arange(side * side), side)
    # place corners with pyproj (north then east of the origin), then jitter them by up to 8 m
    lon_n, lat_n, _ = WGS84.fwd(np.full(side * side, lon0), np.full(side * side, lat0), np.zeros(side * side), rows * block_m)
    lon, lat, _ = WGS84.fwd(lon_n, lat_n, np.full(side * side, 90.0), cols * block_m)
    lon_j, lat_j, _ = WGS84.fwd(lon, lat, rng.uniform(0, 360, side * side), rng.uniform(0, 8.0, side * side))
    ids = np.arange(side * side).reshape(side, side)
    u = np.concatenate([ids[:, :-1].ravel(), ids[:-1, :].ravel()])
    v = np.concatenate([ids[:, 1:].ravel(), ids[1:, :].ravel()])
    _, _, length = WGS84.inv(lon_j[u], lat_j[u], lon_j[v], lat_j[v])
    highway = np.where(rng.random(len(u)) < 0.1, "primary", np.where(rng.random(len(u)) < 0.3, "footway", "residential"))
    graph = nx.MultiDiGraph(crs="epsg:4326")
    graph.add_nodes_from((int(i), {"y": float(lat_j[i]), "x": float(lon_j[i])}) for i in range(side * side))
    for a, b, d, h in zip(u.tolist(), v.tolist(), length.tolist(), highway.tolist()):
        attrs = {"length": d, "highway": h, "name": f"Street {a % 97}"}
        graph.add_edge(a, b, **attrs)
        graph.add_edge(b, a, **attrs)
    return graph


def stats_ms(samples_s: list[float]) -> dict[str, float]:
    ms = np.asarray(samples_s) * 1e3
    return {"median_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99)), "n": int(len(ms))}


def timed(fn):
    start = time.perf_counter()
    result = fn()
    return time.perf_counter() - start, result


def bench_graph(name: str, graph: nx.MultiDiGraph, trials: int, seed: int) -> dict[str, dict]:
    build_s, network = timed(lambda: WalkNetwork(graph))
    planner_s, planner = timed(lambda: RoutePlanner(network, "distance"))
    print(f"\n== {name}: {graph.number_of_nodes():,} nodes, {graph.number_of_edges():,} edges "
          f"(network arrays {build_s:.2f} s, search graph {planner_s:.2f} s, once per map)")
    rng = random.Random(seed)
    nodes = list(graph.nodes)
    pairs = [tuple(rng.sample(nodes, 2)) for _ in range(trials)]  # both graphs are one connected network
    results: dict[str, dict] = {}
    samples: dict[str, list[float]] = {"route dijkstra": [], "route astar": [], "route nx.shortest_path": []}
    for a, b in tqdm(pairs, desc=f"{name} route", leave=False):
        t_d, ours = timed(lambda a=a, b=b: planner.route_between_nodes(a, b, "dijkstra"))
        t_a, ours_a = timed(lambda a=a, b=b: planner.route_between_nodes(a, b, "astar"))
        t_n, path = timed(lambda a=a, b=b: nx.shortest_path(graph, a, b, weight="length"))
        expected = sum(min(d["length"] for d in graph[x][y].values()) for x, y in zip(path, path[1:]))
        if not (math.isclose(ours.length_m, ours_a.length_m, rel_tol=1e-9) and math.isclose(ours.length_m, expected, rel_tol=1e-6)):
            raise SystemExit(f"route mismatch {a}->{b}: ours {ours.length_m} / {ours_a.length_m}, networkx {expected}")
        samples["route dijkstra"].append(t_d)
        samples["route astar"].append(t_a)
        samples["route nx.shortest_path"].append(t_n)
    replan: dict[str, list[float]] = {"replan dijkstra": [], "replan astar": [], "replan nx.shortest_path": []}
    # one walk-long planner: closures accumulate over the trials, as they do during a walk
    local = RoutePlanner(network, "distance")
    for a, b in tqdm(pairs, desc=f"{name} replan", leave=False):
        first_node = planner.route_between_nodes(a, b)
        if len(first_node.legs) < 4:
            continue
        start = (float(first_node.legs[0].latitudes_deg[0]), float(first_node.legs[0].longitudes_deg[0]))
        end = (float(first_node.legs[-1].latitudes_deg[-1]), float(first_node.legs[-1].longitudes_deg[-1]))
        try:
            first = local.route(start, end)
        except NoRouteError:
            continue  # earlier closures cut this pair apart (happens on the small real map)
        quarter = first.legs[len(first.legs) // 4]
        current = (float(quarter.latitudes_deg[-1]), float(quarter.longitudes_deg[-1]))
        local.block_edges([first.legs[len(first.legs) // 2].edge])
        closed = set(local.blocked_edges)
        try:
            t_d, new = timed(lambda current=current, first=first: local.replan(current, first, "dijkstra"))
            t_a, new_a = timed(lambda current=current, first=first: local.replan(current, first, "astar"))
        except NoRouteError:
            continue
        if set(new.edges) & closed or not math.isclose(new.cost, new_a.cost, rel_tol=1e-9):
            raise SystemExit("re-plan used a closed edge or A* disagreed with Dijkstra")
        closed_pairs = {(network.node_ids[int(network.edge_tail[e])], network.node_ids[int(network.edge_head[e])]) for e in closed}
        source = quarter.to_node

        def hide_closed(u, v, parallel, closed_pairs=closed_pairs):
            return None if (u, v) in closed_pairs else min(d["length"] for d in parallel.values())

        t_n, _ = timed(lambda source=source, target=first.legs[-1].from_node, weight=hide_closed: nx.shortest_path(graph, source, target, weight=weight))
        replan["replan dijkstra"].append(t_d)
        replan["replan astar"].append(t_a)
        replan["replan nx.shortest_path"].append(t_n)
    samples.update(replan)
    for key, values in samples.items():
        results[key] = stats_ms(values)
    for kind in ("route", "replan"):
        baseline = results[f"{kind} nx.shortest_path"]["median_ms"]
        for algorithm in ("dijkstra", "astar", "nx.shortest_path"):
            row = results[f"{kind} {algorithm}"]
            row["speedup_vs_networkx"] = baseline / row["median_ms"] if row["median_ms"] > 0 else math.inf
            print(f"  {kind:6s} {algorithm:17s} median {row['median_ms']:8.2f} ms   p99 {row['p99_ms']:8.2f} ms   "
                  f"x{row['speedup_vs_networkx']:.1f} vs networkx   (n={row['n']})")
    results["graph"] = {"nodes": graph.number_of_nodes(), "edges": graph.number_of_edges(), "network_build_s": build_s, "planner_build_s": planner_s}
    return results


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trials", type=int, default=40)
    parser.add_argument("--grid-side", type=int, default=317, help="grid of side^2 intersections (317 -> 100,489)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--json", type=Path, help="also write the figures as JSON")
    args = parser.parse_args()
    report = {"shipped_map": bench_graph("shipped map (Aberdeen)", load_walk_graph(), args.trials, args.seed)}
    build_s, grid = timed(lambda: synthetic_city(args.grid_side))
    print(f"\n(synthetic grid built in {build_s:.1f} s)")
    report["synthetic_grid"] = bench_graph(f"synthetic grid {args.grid_side}x{args.grid_side}", grid, args.trials, args.seed)
    replan_ms = report["synthetic_grid"]["replan dijkstra"]["median_ms"]
    print(f"\nre-plan on the {grid.number_of_nodes():,}-node grid: median {replan_ms:.1f} ms "
          f"(target < 50 ms: {'met' if replan_ms < 50 else 'NOT met'})")
    if args.json:
        args.json.write_text(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
