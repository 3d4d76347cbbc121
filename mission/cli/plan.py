"""``buddydrone plan``: plan a walking route on OpenStreetMap, re-plan around closures, export it.

Why a CLI: a user plans, inspects and exports routes before any flight.  Every
bad input ends as one line and a distinct exit code (2 bad usage or
coordinates, 3 missing or corrupt map or unwritable output, 4 no route),
never a traceback.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mission.cli import UserError
from mission.errors import InvalidCoordinateError, MapLoadError, MissionError, NoRouteError, PointOffMapError
from mission.geodesy import check_lat_lon
from perception.vip_model import VipModel

DEMO_START = (57.147814, -2.102293)
"""Schoolhill, Aberdeen (on the embedded map)."""
DEMO_DESTINATION = (57.154677, -2.091661)
"""Urquhart Road, Aberdeen."""
DEFAULT_CLOSURE_RADIUS_M = 15.0

EXIT_USAGE, EXIT_FILE, EXIT_NO_ROUTE = 2, 3, 4


@dataclass(frozen=True)
class Closure:
    latitude_deg: float
    longitude_deg: float
    radius_m: float


def _floats(text: str, what: str, counts: tuple[int, ...]) -> list[float]:
    parts = [p.strip() for p in text.split(",")]
    if len(parts) not in counts:
        raise argparse.ArgumentTypeError(f"{what} must be {' or '.join(str(c) for c in counts)} comma-separated numbers, got {text!r}")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{what} must be numbers, got {text!r}") from None
    if not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"{what} must be finite numbers, got {text!r}")
    return values


def parse_lat_lon(text: str) -> tuple[float, float]:
    """``LAT,LON`` in degrees."""
    lat, lon = _floats(text, "a position (LAT,LON)", (2,))
    try:
        check_lat_lon(lat, lon, "position")
    except InvalidCoordinateError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return lat, lon


def parse_closure(text: str) -> Closure:
    """``LAT,LON[,RADIUS_M]``."""
    values = _floats(text, "a closure (LAT,LON[,RADIUS_M])", (2, 3))
    try:
        check_lat_lon(values[0], values[1], "closure")
    except InvalidCoordinateError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    radius = values[2] if len(values) == 3 else DEFAULT_CLOSURE_RADIUS_M
    if not (0.0 <= radius <= 5000.0):
        raise argparse.ArgumentTypeError(f"closure radius must be within [0, 5000] m, got {radius}")
    return Closure(values[0], values[1], radius)


def parse_bbox(text: str) -> tuple[float, float, float, float]:
    """``WEST,SOUTH,EAST,NORTH`` in degrees."""
    west, south, east, north = _floats(text, "a bounding box (WEST,SOUTH,EAST,NORTH)", (4,))
    return west, south, east, north


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = (
        "Plan a walking route on OpenStreetMap (default: a demo route on the embedded Aberdeen map), "
        "re-plan it around closures and export it. Write negative numbers as --from=-33.9,151.2."
    )
    parser.add_argument("--from", dest="start", type=parse_lat_lon, metavar="LAT,LON", help="start position (degrees)")
    parser.add_argument("--to", dest="destination", type=parse_lat_lon, metavar="LAT,LON", help="destination (degrees)")
    source = parser.add_mutually_exclusive_group()
    source.add_argument("--map", type=Path, metavar="FILE", help="OSM XML file (.osm, .osm.gz, .osm.bz2); default: the embedded Aberdeen extract")
    source.add_argument("--place", metavar="NAME", help="download the walking network of a place (needs the internet)")
    source.add_argument("--address", metavar="TEXT", help="download the walking network around an address (needs the internet), see --radius")
    source.add_argument("--bbox", type=parse_bbox, metavar="W,S,E,N", help="download the walking network in a bounding box (needs the internet)")
    parser.add_argument("--radius", type=_positive, default=1000.0, metavar="M", help="download radius around --address (m)")
    parser.add_argument("--block", type=parse_closure, action="append", default=[], metavar="LAT,LON[,RADIUS_M]",
                        help=f"close every way within RADIUS_M (default {DEFAULT_CLOSURE_RADIUS_M:g} m) of a point and re-plan; repeatable")
    parser.add_argument("--replan-from", type=parse_lat_lon, metavar="LAT,LON", help="the VIP's position when the closures are seen (default: the start)")
    parser.add_argument("--cost", choices=("distance", "walkable"), default="distance", help="route by length (paper) or by the walkability cost")
    parser.add_argument("--algorithm", choices=("dijkstra", "astar"), default="dijkstra", help="search algorithm (same result)")
    parser.add_argument("--max-snap", type=_positive, default=50.0, metavar="M", help="refuse points farther than this from any walkable way (m)")
    parser.add_argument("--spacing", type=_positive, default=10.0, metavar="M", help="waypoint spacing (m)")
    parser.add_argument("--altitude", type=_positive, default=4.0, metavar="M", help="flight altitude above home for the mission (m)")
    parser.add_argument("--rtl", action="store_true", help="end the mission with RETURN_TO_LAUNCH")
    parser.add_argument("--walking-speed", type=_positive, default=VipModel().walking_speed_m_s, metavar="M_S",
                        help="walking speed for the time estimate, m/s (default: the VIP model's %(default)g)")
    parser.add_argument("--out", type=Path, metavar="FILE.geojson", help="write the route, waypoints, cues and closures as GeoJSON")
    parser.add_argument("--plan", type=Path, metavar="FILE.plan", help="write a QGroundControl mission plan")
    parser.add_argument("--gpx", type=Path, metavar="FILE.gpx", help="write a GPX route and track")
    parser.add_argument("--png", type=Path, metavar="FILE.png", help="draw the map, the route, the closures and the re-planned route")
    parser.add_argument("--json", type=Path, metavar="FILE.json", help="write the summary as JSON")
    parser.add_argument("--cache-dir", type=Path, metavar="DIR", help="GraphML cache folder (default: ~/.cache/buddydrone/maps)")
    parser.add_argument("--no-cache", action="store_true", help="neither read nor write the map cache")


def _user_error(exc: MissionError) -> UserError:
    if isinstance(exc, MapLoadError):
        return UserError(str(exc), EXIT_FILE)
    if isinstance(exc, NoRouteError):
        return UserError(str(exc), EXIT_NO_ROUTE)
    if isinstance(exc, (PointOffMapError, InvalidCoordinateError)):
        return UserError(str(exc), EXIT_USAGE)
    return UserError(str(exc), EXIT_USAGE)


def run(args: argparse.Namespace) -> int:
    try:
        return _run(args)
    except MissionError as exc:
        raise _user_error(exc) from exc


def _load_graph(args: argparse.Namespace):
    from mission.osm_map import download_walk_graph, load_walk_graph

    options = {"cache_dir": args.cache_dir, "use_cache": not args.no_cache}
    if args.place:
        return download_walk_graph(place=args.place, **options), args.place
    if args.address:
        return download_walk_graph(address=args.address, radius_m=args.radius, **options), f"{args.radius:g} m around {args.address}"
    if args.bbox:
        return download_walk_graph(bbox=args.bbox, **options), "bbox " + ",".join(f"{v:g}" for v in args.bbox)
    graph = load_walk_graph(args.map, **options)
    return graph, str(args.map) if args.map else "embedded Aberdeen city centre map"


def _write(kind: str, path: Path, writer) -> None:
    try:
        writer()
    except OSError as exc:
        raise UserError(f"cannot write {kind} file {path}: {exc.strerror or exc}", EXIT_FILE) from exc
    print(f"wrote {kind}: {path}")


def _run(args: argparse.Namespace) -> int:
    from mission.cues import count_turns, turn_by_turn
    from mission.export import mission_items, qgc_plan, route_geojson, route_gpx, write_geojson, write_gpx, write_qgc_plan
    from mission.osm_map import OSM_ATTRIBUTION
    from mission.routing import RoutePlanner
    from mission.waypoints import route_waypoints

    if (args.start is None) != (args.destination is None):
        raise UserError("give both --from and --to (or neither, for the demo route)", EXIT_USAGE)
    demo = args.start is None
    if demo and (args.map or args.place or args.address or args.bbox):
        raise UserError("--from and --to are needed with --map, --place, --address or --bbox (the demo route is on the embedded map)", EXIT_USAGE)
    start = DEMO_START if demo else args.start
    destination = DEMO_DESTINATION if demo else args.destination
    graph, map_label = _load_graph(args)
    planner = RoutePlanner(graph, args.cost, max_snap_distance_m=args.max_snap)
    first = planner.route(start, destination, args.algorithm)
    route, original = first, None
    closed: list[dict[str, Any]] = []
    if args.block:
        for closure in args.block:
            edges = planner.block_near(closure.latitude_deg, closure.longitude_deg, closure.radius_m)
            closed.append({"latitude_deg": closure.latitude_deg, "longitude_deg": closure.longitude_deg,
                           "radius_m": closure.radius_m, "edges_closed": len(edges)})
        route = planner.replan(args.replan_from or start, first)
        original = first
    cues = turn_by_turn(route)
    waypoints = route_waypoints(route, spacing_m=args.spacing)
    summary = {
        "map": map_label,
        "demo": demo,
        "cost_model": route.cost_model,
        "algorithm": route.algorithm,
        "length_m": route.length_m,
        "cost": route.cost,
        "walking_time_s": route.walking_time_s(args.walking_speed),
        "turns": count_turns(cues),
        "waypoints": len(waypoints),
        "cues": [{"along_m": c.along_m, "text": c.text()} for c in cues],
        "closures": closed,
        "first_route_length_m": first.length_m if original is not None else None,
        "attribution": OSM_ATTRIBUTION,
    }
    _print_summary(summary, route, first if original is not None else None, args)
    if args.out:
        document = route_geojson(route, waypoints=waypoints, cues=cues, network=planner.network, original_route=original, walking_speed_m_s=args.walking_speed)
        _write("GeoJSON", args.out, lambda: write_geojson(args.out, document))
    if args.plan:
        items = mission_items(waypoints, args.altitude, takeoff=True, return_to_launch=args.rtl)
        plan = qgc_plan(items, float(waypoints.latitudes_deg[0]), float(waypoints.longitudes_deg[0]),
                        cruise_speed_m_s=args.walking_speed, hover_speed_m_s=args.walking_speed)
        _write("QGroundControl plan", args.plan, lambda: write_qgc_plan(args.plan, plan))
    if args.gpx:
        tree = route_gpx(route, waypoints, cues)
        _write("GPX", args.gpx, lambda: write_gpx(args.gpx, tree))
    if args.png:
        from mission.plot import plot_route

        _write("PNG", args.png, lambda: plot_route(args.png, planner.network, route, original_route=original, cues=cues))
    if args.json:
        _write("JSON summary", args.json, lambda: args.json.write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n", encoding="utf-8"))
    return 0


def _print_summary(summary: dict[str, Any], route, first, args: argparse.Namespace) -> None:
    minutes = summary["walking_time_s"] / 60.0
    print(f"{'Demo route' if summary['demo'] else 'Route'} on {summary['map']} ({summary['cost_model']} cost, {summary['algorithm']})")
    print(f"  length {route.length_m:.0f} m, about {minutes:.0f} min at {args.walking_speed:g} m/s, {summary['turns']} turns, {summary['waypoints']} waypoints")
    if route.cost_model != "distance":
        print(f"  walkability cost {route.cost:.0f} (equivalent metres) for {route.length_m:.0f} m walked")
    for closure in summary["closures"]:
        print(f"  closed {closure['edges_closed']} edges within {closure['radius_m']:g} m of ({closure['latitude_deg']:.6f}, {closure['longitude_deg']:.6f})")
    if first is not None:
        print(f"  re-planned from the VIP's position: {route.length_m:.0f} m to go (the first route was {first.length_m:.0f} m from the start)")
    print("Cues:")
    for cue in summary["cues"]:
        print(f"  {cue['along_m']:6.0f} m  {cue['text']}")
    print(f"Map data {summary['attribution']} (ODbL)")
