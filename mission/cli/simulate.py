"""``buddydrone simulate``: a whole guided walk on the embedded defaults.

Bundled OSM map, mock PX4 autopilot over real MAVLink/UDP, MAVSDK offboard,
the MPC follower, the synthetic camera and the local planner: see
``sitl.guided_walk``.  Prints the cues and a summary, writes walk.json,
walk.png and a few annotated frames into ``--out``.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
from pathlib import Path

from mission.cli import UserError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from mission.cli.plan import parse_lat_lon as _lat_lon
    from perception.vip_model import VipModel
    from sitl.guided_walk import DEFAULT_DESTINATION, DEFAULT_START

    parser.add_argument("--from", dest="start", type=_lat_lon, default=DEFAULT_START, metavar="LAT,LON",
                        help=f"where the VIP starts (default {DEFAULT_START[0]},{DEFAULT_START[1]}, Aberdeen)")
    parser.add_argument("--to", dest="destination", type=_lat_lon, default=DEFAULT_DESTINATION, metavar="LAT,LON",
                        help="destination (default: ~420 m away on the embedded map)")
    parser.add_argument("--block", type=_lat_lon, action="append", default=[], metavar="LAT,LON",
                        help="a closure on the way (barriers the camera sees; the drone re-plans); repeatable")
    parser.add_argument("--speedup", type=float, default=2.0,
                        help="simulated time runs K times faster (default 2; above ~4 the 2-core CPU starts to lag the control loop)")
    parser.add_argument("--walking-speed", type=float, default=VipModel().walking_speed_m_s,
                        help="the VIP's walking speed, m/s: the simulated walker, the band's look-ahead and the planner's danger zone (default %(default)g)")
    parser.add_argument("--seed", type=int, default=0, help="seed for obstacles, noise and wind")
    parser.add_argument("--instance", type=int, default=0, help="mock autopilot instance (ports 14540+N)")
    parser.add_argument("--out", type=Path, default=Path("buddydrone-walk"), help="output folder (default ./buddydrone-walk)")


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from mission.errors import MissionError
    from perception.vip_model import VipModel
    from sitl.guided_walk import GuidedWalk, GuidedWalkConfig

    try:
        config = GuidedWalkConfig(start=args.start, destination=args.destination, closures=tuple(args.block),
                                  vip=VipModel(walking_speed_m_s=args.walking_speed), speedup=args.speedup, seed=args.seed,
                                  instance=args.instance, out_dir=args.out)
        walk = GuidedWalk(config)
    except (MissionError, ValueError) as exc:
        raise UserError(str(exc), 4 if "route" in str(exc).lower() else 2) from None
    print(f"buddydrone simulate: {walk.route.length_m:.0f} m walk on the embedded map (© OpenStreetMap contributors), "
          f"speedup {config.speedup:g}; mock PX4 on udp 14540+{config.instance}")
    from flightstack.mavsdk_logs import route_mavsdk_logs

    route_mavsdk_logs()
    if args.verbose == 0:
        logging.getLogger("sitl").setLevel(logging.WARNING)
        logging.getLogger("sitl.guided_walk").setLevel(logging.WARNING)
    bar = tqdm(total=100, unit="%", desc="walking", bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f}% [{elapsed}]", mininterval=0.5)

    def progress(fraction: float) -> None:
        percent = int(100 * fraction)
        if percent != bar.n:
            bar.update(percent - bar.n)

    try:
        report = asyncio.run(walk.run(progress))
    except MissionError as exc:
        raise UserError(str(exc), 5) from None
    finally:
        bar.close()
    summary = report.to_json()
    for event in report.events:
        if event.kind in ("cue", "reroute", "warning"):
            print(f"  {event.time_s:7.1f} s  {event.kind:8s} {event.text}")
    print(json.dumps({k: summary[k] for k in ("arrived", "route_length_m", "walked_m", "walk_duration_s", "reroutes", "drone", "perception")}, indent=2))
    print(f"wrote {args.out / 'walk.json'}, {args.out / 'walk.png'} and annotated frames in {args.out / 'frames'}")
    return 0 if report.arrived else 5
