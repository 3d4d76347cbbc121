"""``buddydrone guide``'s engine: the walk manager flown through a real vehicle, fed by the VIP's phone.

Why it exists: :class:`mission.manager.WalkManager` decides, this module does.
It is the shell round the manager and its ports:

* the vehicle is a :class:`flightstack.Vehicle` behind a MAVSDK URL (real PX4,
  PX4 SITL or the mock: nothing here knows which);
* the VIP's position comes as FOLLOW_TARGET from a phone or QGroundControl
  (:class:`flightstack.follow_target.FollowTargetReceiver`, the same endpoint
  ``buddydrone follow`` listens on; in simulation the simulated walker sends
  it too, so simulation takes the real path);
* cues go to a :class:`mission.cue_sinks.CueFanout` (log, report, speech, the phone);
* an optional camera (a :class:`mission.ports.FrameSource`) feeds the paper's
  local planner at ``perception_rate_hz`` in a worker thread; without one the
  walk is guided by GPS alone (and says so);
* the clock (:class:`mission.ports.Clock`) is the wall clock, or the mock's
  simulated clock in ``buddydrone simulate``, which runs this same class.

One loop at the follower's setpoint rate (50 Hz): read the VIP's fixes and the
vehicle's telemetry, step the manager (10 Hz), act on its command (take off,
open the offboard session, follow, hold, land, or stop commanding at once),
stream the follower's setpoint (:class:`mission.follow_stream.FollowStream`, the
tick ``buddydrone follow`` streams with too).  Slow actions (take-off, entering OFFBOARD,
landing) run as tasks, so the manager keeps watching while they happen.
Every exit path leaves the vehicle landed or holding, and says which.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from controllers.autopilot_limits import read_autopilot_limits, with_autopilot_gains
from controllers.follower import STOP, VIP_LOST, Follower, FollowerConfig
from controllers.geometry import BandConfig, derive_band
from flightstack import FlightstackError, Geofence, Vehicle
from flightstack.errors import OffboardSessionEnded
from flightstack.follow_me_peer import FollowMePeerConfig
from flightstack.follow_target import FollowTargetReceiver, TargetFix
from flightstack.local_frame import LocalFrame
from flightstack.offboard import OffboardSession
from flightstack.state import VehicleState
from mission.cue_policy import CuePriority, SpokenCue
from mission.cue_sinks import CueFanout, RecordingSink, StatusTextSink
from mission.cues import RouteTracker, turn_by_turn
from mission.errors import MissionError
from mission.follow_stream import FollowStream
from mission.geodesy import distance_m
from mission.manager import (
    TERMINAL_STATES,
    CommandKind,
    ManagerConfig,
    ManagerInputs,
    ManagerOutputs,
    VehicleCommand,
    VehicleSnapshot,
    VipFix,
    WalkManager,
    WalkState,
)
from mission.osm_map import load_walk_graph
from mission.ports import Clock, FrameSource, GroundTruth, RouteListener, WallClock
from mission.routing import Route, RoutePlanner
from mission.safe_exit import leave_holding
from mission.walk_replan import ReplanResult, replan_round_closure
from perception.types import VipFromDrone

if TYPE_CHECKING:
    from perception.pipeline import PerceptionPipeline, PipelineResult

__all__ = ["GuideConfig", "GuideError", "GuideReport", "GuidedWalkOnVehicle"]

log = logging.getLogger("mission.guide")


class GuideError(MissionError):
    """The walk cannot start (bad input, no VIP, no route, vehicle unusable): the message says why."""


@dataclass(frozen=True)
class GuideConfig:
    """What to walk and the limits round it (units in the names)."""

    destination: tuple[float, float]  # where the VIP wants to go (latitude, longitude)
    start: tuple[float, float] | None = None  # where the VIP should be; None: wherever their first fix puts them
    map_path: str | None = None  # an OSM XML extract; None: the bundled Aberdeen map
    vip_start_radius_m: float = 25.0  # the first fix within this of --from: a phone's GNSS error plus a few steps
    first_fix_timeout_s: float = 30.0  # the phone's app must be sending before the drone flies anywhere
    fence_margin_m: float = 30.0  # the fence reaches this far beyond the route's farthest point: the VIP may stray, the drone follows
    fence_max_height_m: float = BandConfig().max_height_m + 2.0  # the band's ceiling plus a climb's overshoot
    px4_fence_extra_m: float = 10.0  # PX4's own fence (GF_*) this far outside ours: ours refuses first, PX4's catches the rest
    manager_rate_hz: float = 10.0  # decisions 10 times a second: a walking VIP moves 12 cm between them
    link_lost_exit_s: float = 60.0  # link lost this long: PX4's failsafe has had the vehicle for a minute; we end
    max_duration_s: float = 3600.0  # an hour's walk is the battery's limit of a small quadrotor
    # the paper's planner at 2 Hz: a walking VIP moves 0.6 m between decisions, well inside the 2.7 m lookahead
    perception_rate_hz: float = 2.0
    # simulation in lockstep only (buddydrone simulate): a frame's decision is waited for, the simulated time
    # held, this long after the frame, so perception takes the same simulated time however loaded the CPU is;
    # None on a real vehicle: real time waits for nobody
    perception_latency_s: float | None = None
    save_frames: int = 6  # annotated frames kept in out_dir/frames: the first decisions that matter, 5 s apart
    out_dir: Path | None = None  # the report folder (walk.json, walk.png); None: no files

    def __post_init__(self) -> None:
        if not (isinstance(self.save_frames, int) and self.save_frames >= 0):
            raise GuideError(f"save_frames must be a count >= 0, got {self.save_frames!r}")
        for name in ("vip_start_radius_m", "first_fix_timeout_s", "fence_margin_m", "fence_max_height_m", "px4_fence_extra_m",
                     "manager_rate_hz", "link_lost_exit_s", "max_duration_s", "perception_rate_hz"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise GuideError(f"{name} must be positive and finite, got {value}")
        if self.perception_latency_s is not None and not (math.isfinite(self.perception_latency_s) and self.perception_latency_s >= 0):
            raise GuideError(f"perception_latency_s must be None or >= 0, got {self.perception_latency_s}")


@dataclass
class GuideReport:
    """What happened, for walk.json (keys shared with ``buddydrone simulate``'s report)."""

    arrived: bool = False
    reroutes: int = 0
    walked_m: float = 0.0
    duration_s: float = 0.0
    route_length_m: float = 0.0
    end_state: str = ""
    end_reason: str = ""
    in_band_share: float = math.nan
    distance_mean_m: float = math.nan
    height_mean_m: float = math.nan
    guidance: str = "gps"
    fence: dict = field(default_factory=dict)
    transitions: list[dict] = field(default_factory=list)
    cues: list[dict] = field(default_factory=list)
    decisions: int = 0
    headings: dict[str, int] = field(default_factory=dict)
    ground_truth: dict = field(default_factory=dict)  # simulation only (mission.ports.GroundTruth)
    cue_latency: dict = field(default_factory=dict)  # camera frame seen -> its warning said (median, p95, max, count)
    timing: dict = field(default_factory=dict)  # where the time went (see GuidedWalkOnVehicle._timing)
    offboard: dict = field(default_factory=dict)
    vip_track: list[tuple[float, float]] = field(default_factory=list)
    drone_track: list[tuple[float, float]] = field(default_factory=list)
    closures: list[tuple[float, float]] = field(default_factory=list)  # where the way was found shut (lat, lon)
    band_samples: list[tuple[float, float, float, bool]] = field(default_factory=list)  # (t, d, h', in band) once settled

    def to_json(self) -> dict:
        def num(v: float) -> float | None:
            return round(v, 3) if math.isfinite(v) else None

        # measured only where the truth is known (buddydrone simulate): a real walk reports them as null
        truth = {"vip_collisions": None, "collision_events": None, "min_clearance_m": None, "vip_in_image_share": None}
        truth.update(self.ground_truth)
        truth["cue_latency_s"] = self.cue_latency.get("median_s")  # None without a camera: no warnings to time
        truth["cue_latency"] = self.cue_latency
        return {
            "arrived": self.arrived, "reroutes": self.reroutes, "walked_m": num(self.walked_m), "duration_s": num(self.duration_s),
            "route_length_m": num(self.route_length_m), "end_state": self.end_state, "end_reason": self.end_reason,
            "in_band_share": num(self.in_band_share), "distance_mean_m": num(self.distance_mean_m),
            "height_mean_m": num(self.height_mean_m), "guidance": self.guidance, "fence": self.fence,
            **truth,
            "perception": {"decisions": self.decisions, "headings": self.headings},
            "offboard_stream": self.offboard,
            "timing": self.timing,
            "closures": [list(c) for c in self.closures],
            "transitions": self.transitions, "cues": self.cues,
        }


class GuidedWalkOnVehicle:
    """One guided walk on the vehicle at ``vehicle_url``, the VIP's fixes arriving on ``vip_url``."""

    def __init__(self, config: GuideConfig, *, vehicle_url: str, vip_url: str, cues: CueFanout,
                 vip_peer: FollowMePeerConfig | None = None, say: Callable[[str], None] = print,
                 clock: Clock | None = None, frames: FrameSource | None = None, pipeline: PerceptionPipeline | None = None,
                 route_listener: RouteListener | None = None, truth: GroundTruth | None = None,
                 follower_config: FollowerConfig | None = None) -> None:
        if (frames is None) != (pipeline is None):
            raise GuideError("a camera needs a perception pipeline and a pipeline a camera: give both or neither")
        self.config = config
        self.vehicle_url = vehicle_url
        self.vip_url = vip_url
        self.cues = cues
        self.vip_peer = vip_peer or FollowMePeerConfig()
        self.say = say
        self.clock: Clock = clock or WallClock()
        self.frames = frames
        self.pipeline = pipeline
        self.route_listener = route_listener
        self.truth = truth
        self.follower_config = follower_config or FollowerConfig()
        self.report = GuideReport()
        self.state: WalkState = WalkState.PREFLIGHT  # the manager's state, for whoever watches the walk (the simulated VIP)
        self.vehicle: Vehicle | None = None  # connected: its telemetry, for whoever watches the walk
        self._cue_latencies: list[float] = []
        self._all_routes: list[Route] = []  # the first, then each re-plan's (the map draws them all)
        self._lateness_s: list[float] = []  # per tick: walk seconds behind the loop's schedule
        self._follow_stream: FollowStream | None = None  # the offboard loop's tick (fixes in, setpoint out)
        self._perception_s: dict[str, list[float]] = {}  # per frame: each pipeline stage, wall seconds
        self._perception_failed = False  # said once: the walk goes on by GPS
        self._held_for_perception_s = 0.0  # wall seconds the loop waited for a decision (lockstep simulation only)
        self._loop_wall_start_s = math.nan
        self._loop_wall_s = math.nan  # the loop's wall duration: with the walk's, the simulated-time factor achieved
        self._frames_saved: list[float] = []  # walk times of the annotated frames kept
        self._session: OffboardSession | None = None
        self._task: asyncio.Task | None = None
        self._refused: str | None = None
        self._stopped_commanding = False

    # --- the whole walk ---------------------------------------------------------------------------
    async def run(self, abort: asyncio.Event) -> GuideReport:
        """Connect, check, plan, fly the walk; ``abort`` set (Ctrl-C): Hold, then Land."""
        try:
            receiver = FollowTargetReceiver(self.vip_url, self.vip_peer)
        except (OSError, ValueError) as exc:
            raise GuideError(f"cannot listen for the VIP's FOLLOW_TARGET on {self.vip_url}: {exc}") from exc
        self.cues.sinks.append(StatusTextSink(receiver.peer.statustext))  # the cues on the VIP's phone too
        try:
            try:
                vehicle = await Vehicle.connect(self.vehicle_url, timeout_s=15.0)
            except FlightstackError as exc:
                raise GuideError(f"cannot connect to the vehicle at {self.vehicle_url}: {exc}") from exc
            self.vehicle = vehicle
            try:
                await self._walk(vehicle, receiver, abort)
            except BaseException:
                await self._end_session("the walk stopped on an error")
                await leave_holding(vehicle)
                raise
            finally:
                await self._cancel_task()
                await vehicle.close()
        finally:
            receiver.close()
        self._write_outputs()
        return self.report

    async def _walk(self, vehicle: Vehicle, receiver: FollowTargetReceiver, abort: asyncio.Event) -> None:
        origin = await vehicle.gps_global_origin()
        frame = LocalFrame(origin.latitude_deg, origin.longitude_deg, origin.altitude_m)
        try:
            limits, params, failures = await read_autopilot_limits(vehicle)
        except ValueError as exc:
            raise GuideError(f"the autopilot's motion limits are unusable: {exc}") from exc
        if failures:
            self.say(f"could not read {', '.join(failures)} from the autopilot: PX4's defaults used for them")
        first = await self._first_fix(vehicle, receiver, abort)
        route, planner = self._plan(first)
        self.report.route_length_m = route.length_m
        self._route_planner, self._route = planner, route
        self._install_route(route, [])
        fence = await self._fences(vehicle, frame, route)
        follower_cfg = with_autopilot_gains(self.follower_config, params)
        follower = await asyncio.to_thread(Follower, follower_cfg, limits)  # ~1 s of CPU: off the event loop
        target_h = follower.target_height_above_head_m + follower_cfg.vip.height_m
        manager = WalkManager(ManagerConfig(vip=follower_cfg.vip, takeoff_height_m=target_h))
        self.report.guidance = "camera" if self.frames is not None else "gps"
        seeing = ("the camera's local planner warns of obstacles" if self.frames is not None
                  else "no camera: guiding by GPS alone (no obstacle warnings)")
        self.say(f"route {route.length_m:.0f} m, {len(turn_by_turn(route))} cues; following at {follower.target_distance_m:.1f} m, "
                 f"{target_h:.1f} m high; {seeing}")
        await self._loop(vehicle, receiver, frame, fence, follower, manager, abort)

    def _install_route(self, route: Route, lead_in: list[tuple[float, float]]) -> None:
        """The route the VIP walks from now on: kept for the report and told to the route listener."""
        points = list(zip(route.latitudes_deg, route.longitudes_deg, strict=True))
        self._all_routes.append(route)
        if self.route_listener is not None:
            self.route_listener.route_installed(points, lead_in)

    # --- pre-flight -------------------------------------------------------------------------------
    async def _first_fix(self, vehicle: Vehicle, receiver: FollowTargetReceiver, abort: asyncio.Event) -> TargetFix:
        cfg = self.config
        self.say(f"waiting for the VIP's FOLLOW_TARGET on {self.vip_url} ...")
        deadline = time.monotonic() + cfg.first_fix_timeout_s
        while time.monotonic() < deadline and not abort.is_set():
            receiver.peer.armed = vehicle.state().armed
            fixes = [f for f in receiver.drain() if math.isfinite(f.latitude_deg) and math.isfinite(f.longitude_deg)]
            if fixes:
                fix = fixes[-1]
                if cfg.start is not None:
                    off = distance_m(cfg.start[0], cfg.start[1], fix.latitude_deg, fix.longitude_deg)
                    if off > cfg.vip_start_radius_m:
                        raise GuideError(f"the VIP is {off:.0f} m from the start (--from); within {cfg.vip_start_radius_m:g} m is needed")
                return fix
            await asyncio.sleep(0.1)
        raise GuideError("stopped before the VIP was heard" if abort.is_set() else
                         f"no FOLLOW_TARGET from the VIP on {self.vip_url} within {cfg.first_fix_timeout_s:g} s")

    def _plan(self, first: TargetFix) -> tuple[Route, RoutePlanner]:
        cfg = self.config
        start = cfg.start or (first.latitude_deg, first.longitude_deg)
        try:
            planner = RoutePlanner(load_walk_graph(cfg.map_path))
            return planner.route(start, cfg.destination), planner
        except MissionError as exc:
            raise GuideError(f"no walking route: {exc}") from exc

    async def _fences(self, vehicle: Vehicle, frame: LocalFrame, route: Route) -> Geofence:
        """Our fence (every setpoint checked) round the route, and PX4's own (GF_*) a little outside it."""
        cfg = self.config
        ned = frame.to_ned(route.latitudes_deg, route.longitudes_deg)
        radius = float(np.max(np.hypot(ned[:, 0], ned[:, 1]))) + cfg.fence_margin_m
        fence = Geofence(max_horizontal_distance_m=radius, max_height_m=cfg.fence_max_height_m)
        px4 = {"GF_MAX_HOR_DIST": radius + cfg.px4_fence_extra_m, "GF_MAX_VER_DIST": cfg.fence_max_height_m + cfg.px4_fence_extra_m}
        try:
            for name, value in px4.items():
                await vehicle.params.set_float(name, value)
            await vehicle.params.set_int("GF_ACTION", 2)  # breach: Hold (PX4's enum: 2 = Hold mode)
            px4_state = "set"
        except FlightstackError as exc:
            px4_state = f"not set ({exc}); our own fence still refuses every setpoint outside it"
            self.say(f"PX4's geofence {px4_state}")
        self.report.fence = {"radius_m": round(radius, 1), "max_height_m": cfg.fence_max_height_m,
                             "px4": {k: round(v, 1) for k, v in px4.items()} | {"GF_ACTION": 2}, "px4_state": px4_state}
        return fence

    # --- the loop -----------------------------------------------------------------------------------
    async def _loop(self, vehicle: Vehicle, receiver: FollowTargetReceiver, frame: LocalFrame, fence: Geofence,
                    follower: Follower, manager: WalkManager, abort: asyncio.Event) -> None:
        cfg, clock = self.config, self.clock
        period = 1.0 / follower.config.setpoint_rate_hz
        decide_every = max(1, round(follower.config.setpoint_rate_hz / cfg.manager_rate_hz))
        band = derive_band(follower.config.camera, follower.config.vip, follower.config.band)
        stream = self._follow_stream = FollowStream(follower, frame, clock)
        tracker = RouteTracker(self._route)
        await clock.sleep_until(clock.now())  # a lockstep clock (simulation) holds its time from here on: the loop leads it
        t_start = clock.now()
        self._loop_wall_start_s = time.monotonic()
        tick, route_id, replan_failed = 0, 0, None
        last_fix: VipFix | None = None
        last_latlon: tuple[float, float] | None = None
        link_lost_since: float | None = None
        settled_at: float | None = None
        out: ManagerOutputs | None = None
        perceiving: asyncio.Task | None = None
        decision = None
        next_frame_s = t_start
        frame_at = t_start
        while True:
            t = clock.now()
            if perceiving is not None and not perceiving.done() and cfg.perception_latency_s is not None \
                    and t - frame_at >= cfg.perception_latency_s:
                started = time.perf_counter()
                await asyncio.wait({perceiving})  # lockstep: the simulated time waits for the decision
                self._held_for_perception_s += time.perf_counter() - started
            self._lateness_s.append(t - (t_start + tick * period))  # > 0: the loop runs behind its 50 Hz schedule
            state = vehicle.state()
            receiver.peer.armed = state.armed
            ground_down = state.ground_down_m if math.isfinite(state.ground_down_m) else 0.0
            for fed in stream.observe(receiver.drain(), ground_down, t):
                fx = fed.fix
                if last_latlon is not None:
                    step = distance_m(last_latlon[0], last_latlon[1], fx.latitude_deg, fx.longitude_deg)
                    self.report.walked_m += step if step < 10.0 else 0.0  # a GNSS jump is not a walk
                last_fix, last_latlon = VipFix(fed.time_s, tuple(float(v) for v in fed.position_ned_m)), (fx.latitude_deg, fx.longitude_deg)
                self.report.vip_track.append(last_latlon)
            if perceiving is not None and perceiving.done():
                decision = self._perceived(perceiving)
                perceiving = None
            if (self.frames is not None and perceiving is None and t >= next_frame_s
                    and manager.state in (WalkState.GUIDE, WalkState.REROUTE)):
                next_frame_s, frame_at = t + 1.0 / cfg.perception_rate_hz, t
                # render or decode, then perceive, in a worker thread: the stream keeps its 50 Hz meanwhile
                pose = (np.array(state.position_ned_m, float), float(state.yaw_rad))  # a real camera's frame is seen from here
                perceiving = asyncio.ensure_future(asyncio.to_thread(self._perceive, t, pose, _vip_from_drone(follower, pose, t)))
            if tick % decide_every == 0:
                progress = tracker.progress(*last_latlon) if last_latlon is not None else None
                snapshot = VehicleSnapshot.from_state(state, offboard_active=self._session is not None and self._session.active,
                                                      refused=self._refused)
                out = manager.step(ManagerInputs(t, snapshot, last_fix, decision, progress, route_id, tracker.features, replan_failed,
                                                 abort.is_set()))
                self.state = out.state
                for cue in out.cues:
                    self.cues.say(cue)
                    if decision is not None and cue.priority in (CuePriority.WARNING, CuePriority.CRITICAL) \
                            and not cue.key.startswith(("route:", "feature:")):
                        self._cue_latencies.append(cue.time_s - decision.time_s)  # frame seen -> cue said
                decision = None  # each decision is used once
                for tr in out.transitions:
                    self.report.transitions.append({"time_s": round(tr.time_s, 2), "from": tr.from_state.value, "to": tr.to_state.value,
                                                    "reason": tr.reason})
                    self.say(f"{tr.time_s:7.1f} s  {tr.from_state.value} -> {tr.to_state.value}: {tr.reason}")
                    if tr.to_state == WalkState.GUIDE and settled_at is None:
                        settled_at = t + 10.0  # the drone settles behind the VIP in a few seconds; judge the band after
                if out.replan is not None:
                    route_id, replan_failed, tracker = self._replan(out, route_id, tracker)
                if out.command_changed:
                    await self._act(out.command, vehicle, follower, fence, t)
                if out.state in TERMINAL_STATES:
                    break
                if out.state in (WalkState.LINK_LOST, WalkState.LINK_RESTORED):
                    link_lost_since = t if link_lost_since is None else link_lost_since
                    if t - link_lost_since > cfg.link_lost_exit_s:
                        self.say(f"link lost {cfg.link_lost_exit_s:g} s ago: PX4's failsafe has the vehicle; ending")
                        break
                else:
                    link_lost_since = None
                if t - t_start > cfg.max_duration_s:
                    abort.set()
            if out is not None and out.command.kind in (CommandKind.FOLLOW, CommandKind.HOLD, CommandKind.CLIMB):
                await self._stream(stream, vehicle.state(), t)
            if self._session is not None and self._session.active and follower.state not in (STOP, VIP_LOST):
                est = follower.estimator.estimate(t)
                pos = np.array(state.position_ned_m, float)
                if est is not None and np.all(np.isfinite(pos)):
                    d = float(np.hypot(*(pos[:2] - est.position_ned_m[:2])))
                    h_prime = float(state.height_m) - follower.config.vip.height_m
                    if settled_at is not None and t >= settled_at and math.isfinite(h_prime) and tick % 5 == 0:
                        self.report.band_samples.append((t, d, h_prime, band.contains(d, h_prime)))
            if tick % 25 == 0 and math.isfinite(state.global_position.latitude_deg):
                self.report.drone_track.append((state.global_position.latitude_deg, state.global_position.longitude_deg))
            tick += 1
            await clock.sleep_until(t_start + tick * period)
        if perceiving is not None:
            perceiving.cancel()
            await asyncio.gather(perceiving, return_exceptions=True)
        await self._cancel_task()
        self._loop_wall_s = time.monotonic() - self._loop_wall_start_s
        self._finish(manager, clock.now() - t_start)

    # --- the camera --------------------------------------------------------------------------------
    def _perceive(self, t: float, pose: tuple[np.ndarray, float], vip_from_drone: VipFromDrone | None = None) -> PipelineResult | None:
        """One frame through the local planner (a worker thread); None: the camera had no frame.

        A simulated frame carries its own pose; a real camera's image (an ndarray) is placed at the
        vehicle's pose when the frame was asked for (``pose``: NED position, yaw) and stamped ``t``.
        ``vip_from_drone``: the follower's estimate of where the VIP stands and walks then, relative to the
        drone: the planner's reference in a frame where the camera misses them, and its "ahead".
        """
        assert self.frames is not None and self.pipeline is not None
        started = time.perf_counter()
        image = self.frames.capture(t)
        self._perception_s.setdefault("capture", []).append(time.perf_counter() - started)  # a render in simulation
        if image is None:
            return None
        if isinstance(image, np.ndarray):
            position, yaw = pose
            if not (np.all(np.isfinite(position)) and math.isfinite(yaw)):
                return None  # no estimate to place the frame at: skip it, the walk guides by GPS meanwhile
            return self.pipeline.process(image, drone_position_ned_m=position, drone_yaw_rad=yaw, time_s=t, vip_from_drone=vip_from_drone)
        return self.pipeline.process(image, vip_from_drone=vip_from_drone)

    def _perceived(self, task: asyncio.Task):
        """The finished frame's decision (None if it failed: the walk goes on by GPS, and says so once)."""
        try:
            result = task.result()
        except Exception as exc:  # a camera or model failure must not end the walk: the drone still guides by GPS
            if not self._perception_failed:
                self._perception_failed = True
                self.say(f"perception failed ({type(exc).__name__}: {exc}): guiding by GPS until it works again")
            log.debug("perception failed", exc_info=True)
            return None
        if result is None:
            return None
        decision = result.decision
        for stage, seconds in result.timings_s.items():
            self._perception_s.setdefault(stage, []).append(seconds)
        r = self.report
        r.decisions += 1
        name = decision.heading.name if decision.heading is not None else "none"
        r.headings[name] = r.headings.get(name, 0) + 1
        self._keep_frame(result)
        return decision

    def _keep_frame(self, result: PipelineResult) -> None:
        """Annotated frames of the decisions that matter (a warning, a turn off straight, a re-route), 5 s apart."""
        cfg, decision, saved = self.config, result.decision, self._frames_saved
        if cfg.out_dir is None or len(saved) >= cfg.save_frames or not decision.vip_visible:
            return
        notable = decision.reroute or (decision.heading is not None and decision.heading.name != "straight") or any(
            str(getattr(o.level, "value", o.level)) == "danger" for o in decision.obstacles)
        t = result.observation.time_s
        if not notable or (saved and t - saved[-1] < 5.0):
            return
        import cv2

        from perception.annotate import annotate

        frames_dir = cfg.out_dir / "frames"
        frames_dir.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(frames_dir / f"frame_{len(saved):02d}_{t:06.1f}s.png"), annotate(result.observation, decision))
        saved.append(t)

    def _replan(self, out: ManagerOutputs, route_id: int, tracker: RouteTracker) -> tuple[int, str | None, RouteTracker]:
        """Close the way ahead of the VIP and plan on to the destination (see :mod:`mission.walk_replan`)."""
        request = out.replan
        assert request is not None
        if not self.report.vip_track:
            return route_id, "no VIP position to plan from", tracker
        lat, lon = self.report.vip_track[-1]
        try:
            result: ReplanResult = replan_round_closure(self._route_planner, self._route, (lat, lon), request.along_track_m,
                                                        self.config.destination)
        except MissionError as exc:
            return route_id, str(exc), tracker
        self._route = result.route
        self.report.reroutes += 1
        self.report.closures.append(result.closure_latlon)
        self._install_route(result.route, result.lead_in_latlon)
        back = f"back {result.lead_in_m:.0f} m to the last corner, then " if result.lead_in_m > 1.0 else ""
        self.say(f"re-planned ({request.reason}): {result.blocked_edges} edges closed; {back}a new route of {result.route.length_m:.0f} m")
        if result.lead_in_m > 1.0:
            self.cues.say(SpokenCue(f"Turn around. Walk back {result.lead_in_m:.0f} metres to the corner.", CuePriority.TURN,
                                    f"reroute:{route_id + 1}:turn-around", self.clock.now()))
        return route_id + 1, None, RouteTracker(result.route)

    # --- acting on the manager's command ----------------------------------------------------------
    async def _act(self, command: VehicleCommand, vehicle: Vehicle, follower: Follower, fence: Geofence, t: float) -> None:
        kind = command.kind
        if self._stopped_commanding:
            return  # after a take-over or link loss nothing of ours reaches the vehicle again
        if kind is CommandKind.ARM_AND_TAKEOFF:
            await self._start(self._takeoff(vehicle, command.metres))
        elif kind is CommandKind.START_FOLLOWING:
            await self._start(self._open_session(vehicle, fence))
        elif kind is CommandKind.FOLLOW:
            if follower.state == STOP:
                follower.resume(t)
        elif kind in (CommandKind.HOLD, CommandKind.CLIMB):
            if follower.state not in (STOP, VIP_LOST):  # VIP lost: the follower holds and climbs by itself
                follower.stop(t)
        elif kind is CommandKind.LAND:
            await self._start(self._land(vehicle))
        elif kind is CommandKind.STOP_COMMANDING:
            self._stopped_commanding = True
            await self._cancel_task()
            if self._session is not None and self._session.active:
                await self._session.stop_commanding("the walk manager stopped commanding (take-over or link loss)")

    async def _start(self, action: Awaitable[None]) -> None:
        await self._cancel_task()
        self._refused = None
        self._task = asyncio.ensure_future(action)

    async def _cancel_task(self) -> None:
        task, self._task = self._task, None
        if task is not None and not task.done():
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)

    async def _takeoff(self, vehicle: Vehicle, height_m: float) -> None:
        try:
            await vehicle.arm()
            await vehicle.takeoff(height_m)
        except FlightstackError as exc:
            self._refused = f"take-off refused: {exc}"

    async def _open_session(self, vehicle: Vehicle, fence: Geofence) -> None:
        # 50 Hz of the walk's time: a mock K times faster than real time is streamed K times as often
        session = vehicle.offboard(fence=fence, rate_hz=min(200.0, 50.0 * self.clock.speedup))
        try:
            async with self.clock.real_time():  # the pre-stream and MAVSDK's mode command are timed in wall seconds
                await session.__aenter__()
        except FlightstackError as exc:
            self._refused = f"OFFBOARD refused: {exc}"
            return
        self._session = session

    async def _land(self, vehicle: Vehicle) -> None:
        try:
            await self._end_session("landing")
            await vehicle.land()
        except FlightstackError as exc:
            self._refused = f"LAND refused: {exc}"

    async def _end_session(self, why: str) -> None:
        session, self._session = self._session, None
        if session is not None:
            stats = session.stats()
            self.report.offboard = {"rate_hz": round(stats.rate_hz, 1) if math.isfinite(stats.rate_hz) else None,
                                    "interval_p99_ms": round(stats.interval_p99_ms, 1) if math.isfinite(stats.interval_p99_ms) else None,
                                    "clock_speedup": round(self.clock.speedup, 2)}
            try:
                await session.__aexit__(None, None, None)  # Hold while still streaming, then stop: no gap for the failsafe
            except FlightstackError as exc:
                log.error("leaving offboard (%s) failed: %s", why, exc)

    async def _stream(self, stream: FollowStream, state: VehicleState, t: float) -> None:
        session = self._session
        if session is None or not session.active:
            return
        try:
            await stream.send(session, state, t)
        except OffboardSessionEnded:
            pass  # PX4 left OFFBOARD or a pilot took over: the manager sees it in the next snapshot and acts

    # --- the report ---------------------------------------------------------------------------------
    def _finish(self, manager: WalkManager, duration_s: float) -> None:
        r = self.report
        r.duration_s = duration_s
        r.end_state = manager.state.value
        r.end_reason = manager.history[-1].reason if manager.history else ""
        r.arrived = any(h.to_state == WalkState.ARRIVE for h in manager.history)
        samples = np.array([row[1:] for row in r.band_samples], float).reshape(-1, 3)
        r.in_band_share = float(samples[:, 2].mean()) if len(samples) else math.nan
        r.distance_mean_m = float(samples[:, 0].mean()) if len(samples) else math.nan
        r.height_mean_m = float(samples[:, 1].mean()) + self.follower_config.vip.height_m if len(samples) else math.nan
        recording = next((s for s in self.cues.sinks if isinstance(s, RecordingSink)), None)
        r.cues = recording.to_json() if recording is not None else []
        lat = np.array(self._cue_latencies, float)
        r.cue_latency = ({"median_s": round(float(np.median(lat)), 3), "p95_s": round(float(np.percentile(lat, 95)), 3),
                          "max_s": round(float(lat.max()), 3), "warnings": int(lat.size)} if lat.size else {})
        r.timing = self._timing()
        if self.truth is not None:
            r.ground_truth = dict(self.truth.figures())
        self.say(f"walk ended in {r.end_state} after {duration_s:.0f} s: {r.end_reason}")

    def _timing(self) -> dict:
        """Where the walk's time went: the loop's lateness (walk time), the follower's step and perception (wall)."""
        def ms(values: list[float]) -> dict:
            a = np.asarray(values, float) * 1000.0
            return {"median_ms": round(float(np.median(a)), 2), "p99_ms": round(float(np.percentile(a, 99)), 2), "n": int(a.size)} if a.size else {}

        late = np.asarray(self._lateness_s, float) * 1000.0
        factor = self.report.duration_s / self._loop_wall_s if self._loop_wall_s > 0 else math.nan
        return {
            "clock_speedup": self.clock.speedup,
            "loop_wall_s": round(self._loop_wall_s, 2) if math.isfinite(self._loop_wall_s) else None,
            "sim_time_factor": round(factor, 2) if math.isfinite(factor) else None,  # walk seconds per wall second
            "loop_lateness": {"p50_ms": round(float(np.median(late)), 2), "p99_ms": round(float(np.percentile(late, 99)), 2),
                              "max_ms": round(float(late.max()), 2)} if late.size else {},
            "follower_step": ms(self._follow_stream.step_s if self._follow_stream is not None else []),
            "held_for_perception_wall_s": round(self._held_for_perception_s, 2),
            "perception": {stage: ms(v) for stage, v in self._perception_s.items()},
        }

    def _write_outputs(self) -> None:
        out_dir = self.config.out_dir
        if out_dir is None or not hasattr(self, "_route"):
            return
        from mission.plot import plot_route

        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "walk.json").write_text(json.dumps(self.report.to_json(), indent=2), encoding="utf-8")
        r = self.report
        tracks = {"VIP (FOLLOW_TARGET fixes)": tuple(zip(*r.vip_track)) if r.vip_track else ((), ()),
                  "drone": tuple(zip(*r.drone_track)) if r.drone_track else ((), ())}
        original = self._all_routes[0] if r.reroutes else None
        between = {f"re-planned route {i}": route for i, route in enumerate(self._all_routes[1:-1], start=1)}
        plot_route(out_dir / "walk.png", self._route_planner.network, self._route, original_route=original, routes=between or None,
                   closures=r.closures or None, cues=turn_by_turn(self._route),
                   title=f"guided walk: {r.end_state}, {r.walked_m:.0f} m walked", tracks=tracks, view_margin_m=40.0)



def _vip_from_drone(follower: Follower, pose: tuple[np.ndarray, float], t: float) -> VipFromDrone | None:
    """The follower's estimate of the VIP at ``t`` relative to the drone (``pose``: its local NED position and
    yaw): (ahead, right) metres of its heading and the VIP's heading less its yaw (:class:`VipFromDrone`; no
    heading before the VIP was seen walking).  None without an estimate, with one the follower counts as lost
    (no fix for ``vip_lost_after_s``), or without a finite pose.  Relative to the drone, the local planner can
    place it in the frame's own coordinates (a simulated street's, or PX4's local frame)."""
    est = follower.estimator.estimate(t)
    position, yaw = pose
    if (est is None or est.age_s > follower.config.vip_lost_after_s
            or not (np.all(np.isfinite(position[:2])) and math.isfinite(yaw))):
        return None
    rel = np.asarray(est.position_ned_m[:2], float) - np.asarray(position[:2], float)
    ahead = float(rel[0] * math.cos(yaw) + rel[1] * math.sin(yaw))
    right = float(-rel[0] * math.sin(yaw) + rel[1] * math.cos(yaw))
    heading = math.remainder(est.heading_rad - yaw, math.tau) if est.heading_known else None
    found = VipFromDrone(ahead, right, heading)
    return found if found.finite() else None
