"""``buddydrone simulate``: the guided walk of ``buddydrone guide``, on simulated ports.

Why it exists: the walk is one class, :class:`mission.guide.GuidedWalkOnVehicle`,
that flies a :class:`flightstack.Vehicle` behind a MAVSDK URL and takes the
VIP as FOLLOW_TARGET.  Here it gets simulated ports and nothing else changes:

* the vehicle: the mock autopilot started in-process (its URL), or an
  autopilot already running (``connect_url``: real PX4 SITL, real time);
* the VIP: :class:`sitl.simulated_vip.SimulatedVip`, a person whose phone
  sends FOLLOW_TARGET over UDP, who hears the cues (with a reaction time) and
  walks each route the walk installs;
* the camera: :class:`sitl.synthetic_frames.SyntheticFrames`, the street along
  the VIP's path rendered from the true poses, with the scenario's obstacles;
* the clock: the mock's simulated clock (``speedup`` times real time);
* the truth: :class:`sitl.walk_truth.WalkTruth` measures collisions,
  clearance and the VIP in the image for ``walk.json``.
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from controllers.follower import FollowerConfig
from flightstack.local_frame import LocalFrame
from mission.cue_sinks import CueFanout, EspeakSink, LogSink, RecordingSink, espeak_available
from mission.errors import MissionError
from mission.guide import GuideConfig, GuidedWalkOnVehicle, GuideReport
from mission.manager import WalkState
from mission.osm_map import load_walk_graph
from mission.ports import WallClock
from mission.routing import Route, RoutePlanner
from perception.camera import CameraModel
from perception.vip_model import VipModel
from sitl.scenarios import SCENARIO_NAMES, WalkScenario, scenario

log = logging.getLogger(__name__)

# A short default walk on the embedded Aberdeen map: along Schoolhill and Upperkirkgate, one turn.
DEFAULT_START = (57.147814, -2.102293)
DEFAULT_DESTINATION = (57.14916, -2.09757)
#: where the simulated VIP's phone sends FOLLOW_TARGET: this + the mock's instance, above every
#: PX4 SITL port of instances 0-99 (API 14540-14679, GCS 18570-18669)
VIP_PORT_BASE = 14760


class GuidedWalkError(MissionError):
    """The walk could not start or had to stop (the message says why)."""


@dataclass(frozen=True)
class GuidedWalkConfig:
    """What to walk and how to simulate it (units in the names)."""

    start: tuple[float, float] = DEFAULT_START  # where the VIP stands and the mock's home (lat, lon)
    destination: tuple[float, float] = DEFAULT_DESTINATION  # where the VIP asks to go (lat, lon)
    closures: tuple[tuple[float, float], ...] = ()  # points where the way is shut (lat, lon), besides the scenario's own
    vip: VipModel = field(default_factory=VipModel)  # the guided person: walker, band and planner alike
    # the world and the person (sitl.scenarios): "default" is the perfect walker among 6 obstacles per 100 m;
    # the others add an imperfect walker (speed changes, stops, drift) and their own obstacles or closure
    scenario: str = "default"
    # lockstep (sitl.lockstep): the mock's time waits for the walk loop, so the loop never lags and speedup is a
    # ceiling (the speed achieved is what the CPU allows); off: the mock runs free at speedup, a busy loop runs late
    lockstep: bool = True
    speedup: float = 10.0  # the mock's simulated time runs (at most, in lockstep) this many times faster than the wall clock
    # in lockstep, a frame's decision comes this long after the frame whatever the CPU's load: the local planner's
    # latency on the vehicle (detector, depth, masks and planner on an embedded GPU at 2 Hz)
    perception_latency_s: float = 0.15
    instance: int = 0  # the mock's instance: its ports are PX4 SITL's for this instance (API 14540+N)
    seed: int = 0  # obstacles, the walker's imperfection, the mock's noise and wind
    connect_url: str | None = None  # an autopilot already running (real PX4 SITL): no mock, the wall clock
    vip_port: int | None = None  # where the phone's FOLLOW_TARGET goes; default VIP_PORT_BASE + instance
    perception_rate_hz: float = 2.0  # the local planner's rate, as on the vehicle (GuideConfig.perception_rate_hz)
    vip_fix_rate_hz: float = 10.0  # the phone's fixes fused with the camera's track: 10 Hz
    max_walk_s: float = 1800.0  # the walk ends (Hold, then Land) after this long, arrived or not
    ground_altitude_amsl_m: float = 60.0  # the ground's altitude at the start (Aberdeen's centre is ~60 m AMSL)
    out_dir: Path | None = None  # the report folder: walk.json, walk.png, band.png, clearance.png, frames/, cues/
    save_frames: int = 6  # annotated frames written to out_dir/frames (the first N decisions that matter)
    speech_wavs: bool = True  # with espeak-ng installed and out_dir set: one WAV per cue in out_dir/cues

    def __post_init__(self) -> None:
        if not (math.isfinite(self.speedup) and 0.5 <= self.speedup <= 50.0):
            raise GuidedWalkError(f"speedup must be within [0.5, 50], got {self.speedup}")
        if not (math.isfinite(self.perception_latency_s) and 0.0 <= self.perception_latency_s <= 1.0):
            raise GuidedWalkError(f"perception_latency_s must be within [0, 1], got {self.perception_latency_s}")
        if not (0 <= self.instance <= 99):
            raise GuidedWalkError(f"instance must be within [0, 99], got {self.instance}")
        if self.scenario not in SCENARIO_NAMES:
            raise GuidedWalkError(f"unknown scenario {self.scenario!r}: one of {', '.join(SCENARIO_NAMES)}")


class GuidedWalk:
    """One simulated walk; :meth:`run` is a coroutine, ``progress`` gets the walked fraction (0..1)."""

    def __init__(self, config: GuidedWalkConfig = GuidedWalkConfig()) -> None:
        self.config = config
        self.scenario: WalkScenario = scenario(config.scenario, config.seed)
        self.closures = tuple(config.closures) + tuple(self.scenario.closures)
        self.frame = LocalFrame(config.start[0], config.start[1], 0.0)
        self.planner = RoutePlanner(load_walk_graph())
        self.route: Route = self.planner.route(config.start, config.destination)
        self.truth = None
        self.vip = None
        self.gate = None  # the lockstep gate of the last run (its stalls and the mock's waits, for the bench)

    def _path_ne(self, route: Route) -> np.ndarray:
        return np.asarray(self.frame.to_ned(route.latitudes_deg, route.longitudes_deg), float).reshape(-1, 3)[:, :2]

    async def run(self, progress: Callable[[float], None] | None = None, say: Callable[[str], None] = log.info,
                  abort: asyncio.Event | None = None) -> GuideReport:
        """The walk; ``abort`` set (Ctrl-C): Hold, then Land, as ``buddydrone guide`` does."""
        from perception.local_planner import PlannerConfig
        from perception.pipeline import PerceptionPipeline, PipelineConfig
        from sitl import MockAutopilot, SitlConfig
        from sitl.lockstep import LockstepGate
        from sitl.route_scene import RouteScene, footpath_lateral_range_m
        from sitl.sim_clock import LockstepClock, MockClock
        from sitl.simulated_vip import SimulatedVip
        from sitl.synthetic_frames import SyntheticFrames
        from sitl.walk_truth import WalkTruth

        cfg = self.config
        camera = CameraModel()
        ap = None
        gate = LockstepGate() if cfg.lockstep and cfg.connect_url is None else None
        self.gate = gate
        if cfg.connect_url is None:
            ap = MockAutopilot(SitlConfig(instance=cfg.instance, speedup=cfg.speedup, seed=cfg.seed,
                                          home=(cfg.start[0], cfg.start[1], cfg.ground_altitude_amsl_m)), lockstep=gate)
            try:
                ap.start()
            except OSError as exc:
                raise GuidedWalkError(f"cannot start the mock autopilot: {exc}") from None
            url = f"udpin://0.0.0.0:{14540 + cfg.instance}"
            clock = LockstepClock(ap, gate) if gate is not None else MockClock(ap)
        else:
            url, clock = cfg.connect_url, WallClock()
        # the walk loop leads the lockstep; the VIP and the truth live on the same time and only wait for it
        others = clock.follower() if isinstance(clock, LockstepClock) else clock
        walk: GuidedWalkOnVehicle | None = None

        def drone_pose() -> tuple[np.ndarray, float] | None:
            if ap is not None:  # the mock's truth (its home is the walk's start: the same local frame)
                snap = ap.snapshot()
                return snap.position_ned_m, float(snap.yaw_rad)
            vehicle = walk.vehicle if walk is not None else None
            if vehicle is None:
                return None
            st = vehicle.state()  # real PX4: its estimate, in the walk's frame through latitude and longitude
            if not (st.global_position.valid and math.isfinite(st.height_m) and math.isfinite(st.yaw_rad)):
                return None
            n, e, _ = self.frame.to_ned(st.global_position.latitude_deg, st.global_position.longitude_deg)
            return np.array([float(n), float(e), -float(st.height_m)]), float(st.yaw_rad)

        def guiding() -> bool:
            return walk is not None and walk.state in (WalkState.GUIDE, WalkState.REROUTE)

        port = cfg.vip_port or VIP_PORT_BASE + cfg.instance
        world = self.scenario
        vip = SimulatedVip(self.frame, others, self._path_ne(self.route), port, speed_m_s=cfg.vip.walking_speed_m_s,
                           imperfection=world.imperfection, seed=world.seed, vip=cfg.vip, fix_rate_hz=cfg.vip_fix_rate_hz,
                           walk_when=guiding, ground_altitude_amsl_m=cfg.ground_altitude_amsl_m,
                           footpath_m=footpath_lateral_range_m(cfg.vip.body_radius_m))
        closures_ne = [tuple(float(v) for v in self.frame.to_ned(lat, lon)[:2]) for lat, lon in self.closures]
        frames = SyntheticFrames(vip, drone_pose, lambda path, version: RouteScene(
            path, camera, seed=world.seed + version, closures_ne_m=closures_ne, mix=world.obstacles, vip=cfg.vip), camera)
        truth = WalkTruth(vip, frames, drone_pose, guiding, camera=camera, vip_model=cfg.vip)
        self.truth, self.vip = truth, vip
        sinks: list = [LogSink(echo=False), RecordingSink(), vip]
        speaker = espeak_available()
        if cfg.speech_wavs and speaker is not None and cfg.out_dir is not None:
            sinks.append(EspeakSink(speaker, wav_dir=Path(cfg.out_dir) / "cues"))
        planner = PlannerConfig.for_guided_walk(cfg.vip, cfg.perception_rate_hz)
        pipeline = PerceptionPipeline(PipelineConfig(tracker="none", planner=planner), camera=camera)
        # A little inside flightstack's default speed fence (5 m/s), so the stream never hits it.
        follower = FollowerConfig(camera=camera, vip=cfg.vip, max_speed_xy_m_s=4.0)
        guide = GuideConfig(destination=cfg.destination, start=cfg.start, out_dir=Path(cfg.out_dir) if cfg.out_dir else None,
                            max_duration_s=cfg.max_walk_s, perception_rate_hz=cfg.perception_rate_hz, save_frames=cfg.save_frames,
                            perception_latency_s=cfg.perception_latency_s if gate is not None else None)
        walk = GuidedWalkOnVehicle(guide, vehicle_url=url, vip_url=f"udpin://0.0.0.0:{port}", cues=CueFanout(sinks),
                                   say=say, clock=clock, frames=frames, pipeline=pipeline, route_listener=vip, truth=truth,
                                   follower_config=follower)
        background = [asyncio.ensure_future(vip.run()), asyncio.ensure_future(truth.run(others))]
        if progress is not None:
            background.append(asyncio.ensure_future(self._report_progress(vip, progress)))
        try:
            report = await walk.run(abort or asyncio.Event())
        finally:
            vip.stop()
            truth.stop()
            for task in background:
                task.cancel()
            await asyncio.gather(*background, return_exceptions=True)
            if ap is not None:
                ap.stop()
            if gate is not None:
                gate.close()
        if cfg.out_dir is not None:
            self._write_pictures(report, Path(cfg.out_dir))
        return report

    @staticmethod
    async def _report_progress(vip, progress: Callable[[float], None]) -> None:
        while True:
            total = vip.walked_before_m + vip.walker.length_m
            progress(min(1.0, vip.walked_m / max(1.0, total)))
            await asyncio.sleep(0.5)

    def _write_pictures(self, report: GuideReport, out_dir: Path) -> None:
        """h' and d over time with the band, and the VIP's clearance over time (beside walk.png)."""
        from controllers.geometry import derive_band
        from mission import walk_plots

        cfg = self.config
        follower = FollowerConfig(camera=CameraModel(), vip=cfg.vip)
        band = derive_band(follower.camera, follower.vip, follower.band)
        if report.band_samples:
            rows = np.array([r[:3] for r in report.band_samples], float)
            walk_plots.plot_band_over_time(out_dir / "band.png", rows[:, 0], rows[:, 1], rows[:, 2], band)
        if self.truth is not None:
            t, clearance = self.truth.clearance_series()
            if len(t):
                warned = [c["time_s"] for c in report.cues if c["priority"] in ("warning", "critical")]
                walk_plots.plot_clearance_over_time(out_dir / "clearance.png", t, clearance, warnings_s=warned)
