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
import sys
from pathlib import Path

from mission.cli import UserError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from mission.cli.plan import parse_lat_lon as _lat_lon
    from perception.vip_model import VipModel
    from sitl.guided_walk import DEFAULT_DESTINATION, DEFAULT_START
    from sitl.scenarios import SCENARIO_NAMES

    parser.add_argument("--from", dest="start", type=_lat_lon, default=DEFAULT_START, metavar="LAT,LON",
                        help=f"where the VIP starts (default {DEFAULT_START[0]},{DEFAULT_START[1]}, Aberdeen)")
    parser.add_argument("--to", dest="destination", type=_lat_lon, default=DEFAULT_DESTINATION, metavar="LAT,LON",
                        help="destination (default: ~420 m away on the embedded map)")
    parser.add_argument("--scenario", default="default", choices=SCENARIO_NAMES,
                        help="the world and the person: footpath (clear), parked-cars, crowded, road-closure (a closure on the "
                             "default route: re-plan), random (a seeded mix); all but default walk imperfectly (default: %(default)s)")
    parser.add_argument("--block", type=_lat_lon, action="append", default=[], metavar="LAT,LON",
                        help="a closure on the way (barriers the camera sees; the drone re-plans); repeatable")
    parser.add_argument("--speedup", type=float, default=10.0,
                        help="the most the mock's simulated time may run faster than real time (default %(default)g); in lockstep "
                             "(the default) it waits for the walk loop, so the speed reached is what the CPU allows "
                             "(walk.json's timing.sim_time_factor) and the loop never lags")
    parser.add_argument("--no-lockstep", dest="lockstep", action="store_false",
                        help="let the mock run free at --speedup (a busy loop then runs late: timing.loop_lateness)")
    parser.add_argument("--walking-speed", type=float, default=VipModel().walking_speed_m_s,
                        help="the VIP's walking speed, m/s: the simulated walker, the band's look-ahead and the planner's danger zone (default %(default)g)")
    parser.add_argument("--seed", type=int, default=0, help="seed for obstacles, noise and wind")
    parser.add_argument("--instance", type=int, default=0, help="mock autopilot instance (ports 14540+N)")
    parser.add_argument("--connect", default=None, metavar="URL",
                        help="fly an autopilot that is already running (real PX4 SITL: ../shared/px4-sitl/run-px4-sitl, "
                             "udpin://0.0.0.0:14540) instead of the in-process mock; real time")
    parser.add_argument("--out", type=Path, default=Path("buddydrone-walk"), help="output folder (default ./buddydrone-walk)")


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from flightstack import FlightstackError
    from flightstack.link import check_connection_url
    from mission.errors import MissionError
    from perception.vip_model import VipModel
    from sitl.guided_walk import GuidedWalk, GuidedWalkConfig

    if args.connect is not None:
        try:
            check_connection_url(args.connect)
        except (ValueError, FlightstackError) as exc:
            raise UserError(str(exc), 2) from None
    try:
        config = GuidedWalkConfig(start=args.start, destination=args.destination, closures=tuple(args.block),
                                  vip=VipModel(walking_speed_m_s=args.walking_speed), speedup=args.speedup, lockstep=args.lockstep, seed=args.seed,
                                  instance=args.instance, out_dir=args.out, connect_url=args.connect, scenario=args.scenario)
        walk = GuidedWalk(config)
    except (MissionError, ValueError) as exc:
        raise UserError(str(exc), 4 if "route" in str(exc).lower() else 2) from None
    world = walk.scenario
    print(f"scenario {world.name}: {world.description}" if world.description else f"scenario {world.name}")
    pace = f"lockstep, at most {config.speedup:g}x" if config.lockstep else f"speedup {config.speedup:g}"
    where = f"the autopilot at {args.connect} (real time)" if args.connect else f"mock PX4 on udp 14540+{config.instance}, {pace}"
    print(f"buddydrone simulate: {walk.route.length_m:.0f} m walk on the embedded map (© OpenStreetMap contributors); {where}")
    from flightstack.mavsdk_logs import route_mavsdk_logs

    route_mavsdk_logs()
    if args.verbose == 0:
        logging.getLogger("sitl").setLevel(logging.WARNING)
    bar = tqdm(total=100, unit="%", desc="walking", bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f}% [{elapsed}]", mininterval=0.5)

    def say(line: str) -> None:
        """The walk's transitions as they happen ("acquire -> guide: ..."), above the progress bar."""
        tqdm.write(f"  {line}", file=sys.stdout)
        sys.stdout.flush()

    def progress(fraction: float) -> None:
        percent = int(100 * fraction)
        if percent != bar.n:
            bar.update(percent - bar.n)

    try:
        report = asyncio.run(_walk_with_interrupts(walk, progress, say))
    except (MissionError, FlightstackError) as exc:
        raise UserError(str(exc), 5) from None
    finally:
        bar.close()
    for cue in report.cues:
        print(f"  {cue['time_s']:7.1f} s  [{cue['priority']}] {cue['text']}")
    summary = report.to_json()
    keys = ("arrived", "end_state", "route_length_m", "walked_m", "duration_s", "reroutes", "vip_collisions", "min_clearance_m",
            "vip_in_image_share", "in_band_share", "cue_latency_s", "distance_mean_m", "height_mean_m", "perception")
    print(json.dumps({k: summary[k] for k in keys}, indent=2))
    print(f"wrote {args.out / 'walk.json'}, {args.out / 'walk.png'} and annotated frames in {args.out / 'frames'}")
    return 0 if report.arrived else 5


async def _walk_with_interrupts(walk, progress, say):
    """Ctrl-C (or SIGTERM): Hold, then Land, as on a real vehicle; the walk's report still comes back."""
    import signal

    abort = asyncio.Event()

    def interrupt() -> None:
        print("\ninterrupt: holding, then landing", flush=True)
        abort.set()

    loop = asyncio.get_running_loop()
    try:
        loop.add_signal_handler(signal.SIGINT, interrupt)
        loop.add_signal_handler(signal.SIGTERM, interrupt)
    except (NotImplementedError, RuntimeError):
        pass
    return await walk.run(progress, say=say, abort=abort)
