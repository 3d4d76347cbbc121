"""``buddydrone guide``: the guided walk on a real vehicle (PX4 on hardware, PX4 SITL, or the mock over its URL).

The VIP's phone (or QGroundControl) sends FOLLOW_TARGET to ``--vip``; the drone
takes off, finds them, keeps them in view from behind and guides them along the
OpenStreetMap route to ``--to`` with spoken cues, then lands.  Pre-flight: the
vehicle healthy (GPS, home, armable), a battery for the walk, the VIP near
``--from`` if given, a route on the map; a geofence round the route (ours on
every setpoint, PX4's GF_* set a little outside it).  With ``--camera`` the
paper's local planner looks through a real camera (:mod:`mission.camera_source`)
and warns of obstacles; without one the walk is guided by GPS alone.  Ctrl-C:
Hold, then Land; a second Ctrl-C ends at once, leaving the vehicle in Hold.  The
report folder is the same as ``buddydrone simulate``'s (walk.json, walk.png).
"""

from __future__ import annotations

import argparse
import asyncio
import signal
from pathlib import Path
from typing import TYPE_CHECKING

from mission.cli import UserError

if TYPE_CHECKING:
    from mission.camera_source import OpenCvCamera
    from mission.guide import GuideConfig, GuideReport
    from perception.pipeline import PerceptionPipeline

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from mission.cli.plan import parse_lat_lon

    parser.add_argument("--connect", required=True, help="vehicle MAVSDK URL, e.g. udpin://0.0.0.0:14540 (PX4 SITL) or serial:///dev/ttyUSB0:57600")
    parser.add_argument("--to", dest="destination", type=parse_lat_lon, required=True, metavar="LAT,LON", help="the destination")
    parser.add_argument("--from", dest="start", type=parse_lat_lon, default=None, metavar="LAT,LON",
                        help="where the VIP starts (checked against their first fix); default: their first fix")
    parser.add_argument("--vip", default="udpin://0.0.0.0:14560", help="where the VIP's FOLLOW_TARGET arrives (default udpin://0.0.0.0:14560)")
    parser.add_argument("--camera", default=None, metavar="SOURCE",
                        help="camera for the local planner: a device index (0), a video file or a stream URL (rtsp://, http://, udp://); "
                             "its intrinsics and mount are perception.camera.CameraModel's defaults (69 deg wide, 30 deg down); "
                             "default: none, the walk is guided by GPS alone and says so")
    parser.add_argument("--map", dest="map_path", default=None, metavar="FILE.osm", help="OSM XML extract (default: the bundled Aberdeen map)")
    parser.add_argument("--out", type=Path, default=Path("buddydrone-guide"), help="report folder (default buddydrone-guide)")
    parser.add_argument("--speak", action="store_true", help="say the cues aloud with espeak-ng (when installed)")
    parser.add_argument("--first-fix-timeout-s", type=float, default=30.0, help="wait this long for the VIP's first fix (default 30)")
    parser.add_argument("--max-duration-s", type=float, default=3600.0, help="end the walk (Hold, Land) after this long (default 3600)")


def run(args: argparse.Namespace) -> int:
    from flightstack import FlightstackError
    from flightstack.follow_target import to_pymavlink_url
    from flightstack.link import check_connection_url
    from flightstack.mavsdk_logs import route_mavsdk_logs
    from mission.guide import GuideConfig, GuideError

    try:
        check_connection_url(args.connect)
        to_pymavlink_url(args.vip)
    except (ValueError, FlightstackError) as exc:
        raise UserError(str(exc), 2) from None
    try:
        config = GuideConfig(destination=args.destination, start=args.start, map_path=args.map_path, out_dir=args.out,
                             first_fix_timeout_s=args.first_fix_timeout_s, max_duration_s=args.max_duration_s)
    except GuideError as exc:
        raise UserError(str(exc), 2) from None
    frames, pipeline = _open_camera(args.camera, config.perception_rate_hz) if args.camera is not None else (None, None)  # before any vehicle is touched
    route_mavsdk_logs()
    try:
        report = asyncio.run(_guide(args, config, frames, pipeline))
    except GuideError as exc:
        raise UserError(str(exc), 4) from None
    except FlightstackError as exc:  # the vehicle was left holding or landed (mission.safe_exit said which)
        raise UserError(f"flight stack: {exc}", 5) from None
    finally:
        if frames is not None:
            frames.close()
    print(f"report: {args.out / 'walk.json'}, map: {args.out / 'walk.png'}")
    return 0 if report.arrived else 1


def _open_camera(source: str, perception_rate_hz: float) -> tuple[OpenCvCamera, PerceptionPipeline]:
    """The camera and the local planner behind it, as ``buddydrone simulate`` builds them, with backends for real images."""
    from mission.camera_source import OpenCvCamera
    from mission.errors import CameraError
    from perception.camera import CameraModel
    from perception.detectors.base import ModelFileMissing
    from perception.local_planner import PlannerConfig
    from perception.pipeline import PerceptionPipeline, PipelineConfig
    from perception.vip_model import VipModel

    vip = VipModel()
    # real images: the bundled detector and ground-plane depth (the simulator's ground-truth backends need its frames)
    config = PipelineConfig(detector="yolo-fastest-xl", depth="ground-plane", segmentation="none", tracker="none",
                            planner=PlannerConfig.for_guided_walk(vip, perception_rate_hz))
    try:
        pipeline = PerceptionPipeline(config, camera=CameraModel())
    except ModelFileMissing as exc:
        raise UserError(f"--camera: {exc}", 3) from None
    except RuntimeError as exc:  # an OpenCV without the darknet reader (5.x)
        raise UserError(f"--camera: the local planner cannot start: {exc}", 2) from None
    try:
        frames = OpenCvCamera(source)
    except CameraError as exc:
        raise UserError(str(exc), 2) from None
    return frames, pipeline


async def _guide(args: argparse.Namespace, config: GuideConfig, frames: OpenCvCamera | None = None,
                 pipeline: PerceptionPipeline | None = None) -> GuideReport:
    from mission.cue_sinks import CueFanout, EspeakSink, LogSink, RecordingSink, espeak_available
    from mission.guide import GuidedWalkOnVehicle

    abort = asyncio.Event()
    loop = asyncio.get_running_loop()
    walk_task: asyncio.Task | None = None

    def interrupt() -> None:
        if abort.is_set() and walk_task is not None:
            print("second interrupt: ending now, the vehicle is left in Hold", flush=True)
            walk_task.cancel()
        else:
            print("interrupt: holding, then landing (Ctrl-C again to end at once in Hold)", flush=True)
            abort.set()

    try:
        loop.add_signal_handler(signal.SIGINT, interrupt)
        loop.add_signal_handler(signal.SIGTERM, interrupt)
    except (NotImplementedError, RuntimeError):
        pass
    sinks = [LogSink(), RecordingSink()]
    if args.speak:
        speaker = espeak_available()
        if speaker is None:
            print("--speak: espeak-ng is not installed (apt install espeak-ng): cues are printed only", flush=True)
        else:
            sinks.append(EspeakSink(speaker))
    fanout = CueFanout(sinks)
    walk = GuidedWalkOnVehicle(config, vehicle_url=args.connect, vip_url=args.vip, cues=fanout, frames=frames, pipeline=pipeline)
    walk_task = asyncio.ensure_future(walk.run(abort))
    try:
        return await walk_task
    except asyncio.CancelledError:
        raise UserError("ended by a second interrupt; the vehicle was left in Hold", 130) from None
