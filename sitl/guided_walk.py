"""The mission manager: one guided walk, end to end, on the embedded defaults.

Why it exists: every part of buddydrone is tested alone; this is where they
meet, in the data flow of DESIGN.md.  A route is planned on the bundled OSM
map (``mission.routing``); a PX4-faithful mock autopilot flies (``sitl``);
``flightstack`` connects to it over real MAVLink/UDP with MAVSDK and streams
offboard setpoints; ``controllers.Follower`` (band -> MPC -> Ruckig) keeps
the drone behind and above the VIP; the synthetic camera renders the street
(``sitl.route_scene``) and ``perception`` decides the VIP's heading, warnings
or a re-route; a re-route closes the way on the map and plans again from
where the VIP stands.  The VIP is simulated (``sitl.route_walker``): they
walk the route, step aside when told "bear left/right", and take the new
route after a re-plan.

Time: everything runs on the mock's simulated clock, ``speedup`` times faster
than the wall clock.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from controllers.autopilot_limits import read_autopilot_limits, with_autopilot_gains
from controllers.follower import FOLLOW, Follower, FollowerConfig, VehicleKinematics
from flightstack.local_frame import LocalFrame
from mission.cue_policy import CueScheduler
from mission.cues import RouteTracker, turn_by_turn
from mission.errors import MissionError
from mission.manager import ManagerConfig
from mission.osm_map import load_walk_graph
from mission.routing import Route, RoutePlanner
from mission.waypoints import route_waypoints
from perception.camera import CameraModel
from perception.vip_model import VipModel

log = logging.getLogger(__name__)

# A short default walk on the embedded Aberdeen map: along Schoolhill and Upperkirkgate, one turn.
DEFAULT_START = (57.147814, -2.102293)
DEFAULT_DESTINATION = (57.14916, -2.09757)
#: A danger ahead stops the VIP this long (the drone decides where to go) ...
DANGER_WAIT_S = 2.0
#: ... and may stop them again only after they have walked on this long.
DANGER_REARM_S = 3.0


def _perceive(pipeline, scene, along_m: float, vip_ne_m: np.ndarray, drone_ned_m: np.ndarray, yaw_rad: float, time_s: float):
    """Render the camera frame and run the perception pipeline on it (in a worker thread)."""
    return pipeline.process(scene.render(along_m, vip_ne_m, drone_ned_m, yaw_rad, time_s))


def _length(path_ne_m: np.ndarray) -> float:
    return float(np.sum(np.hypot(*np.diff(np.asarray(path_ne_m), axis=0).T))) if len(path_ne_m) > 1 else 0.0


class GuidedWalkError(MissionError):
    """The walk could not start or had to stop (the message says why)."""


@dataclass(frozen=True)
class GuidedWalkConfig:
    """What to walk and how to simulate it (units in the names)."""

    start: tuple[float, float] = DEFAULT_START
    destination: tuple[float, float] = DEFAULT_DESTINATION
    closures: tuple[tuple[float, float], ...] = ()  # points where the way is shut (lat, lon)
    vip: VipModel = field(default_factory=VipModel)  # the guided person: walker, band and planner alike
    speedup: float = 2.0
    instance: int = 0
    seed: int = 0
    perception_rate_hz: float = 2.0
    vip_fix_rate_hz: float = 10.0
    obstacles_per_100_m: float = 6.0
    max_walk_s: float = 1800.0
    ground_altitude_amsl_m: float = 60.0
    out_dir: Path | None = None
    save_frames: int = 6  # annotated frames written to out_dir/frames (the first N decisions that matter)


@dataclass
class WalkEvent:
    time_s: float
    kind: str  # cue, warning, heading, reroute, follower, flight
    text: str


@dataclass
class WalkReport:
    arrived: bool
    route_length_m: float
    walked_m: float
    walk_duration_s: float
    reroutes: int
    cues: list[str] = field(default_factory=list)
    events: list[WalkEvent] = field(default_factory=list)
    distance_mean_m: float = math.nan
    distance_max_m: float = math.nan
    height_mean_m: float = math.nan
    vip_in_image_share: float = math.nan
    decisions: int = 0
    heading_counts: dict[str, int] = field(default_factory=dict)
    offboard_rate_hz: float = math.nan
    offboard_interval_p99_ms: float = math.nan
    vip_track_ne_m: list[tuple[float, float]] = field(default_factory=list)
    drone_track_ned_m: list[tuple[float, float, float]] = field(default_factory=list)
    routes_ne_m: list[list[tuple[float, float]]] = field(default_factory=list)
    closures_ne_m: list[tuple[float, float]] = field(default_factory=list)

    def to_json(self) -> dict:
        return {
            "arrived": self.arrived,
            "route_length_m": round(self.route_length_m, 1),
            "walked_m": round(self.walked_m, 1),
            "walk_duration_s": round(self.walk_duration_s, 1),
            "reroutes": self.reroutes,
            "cues": self.cues,
            "drone": {
                "distance_to_vip_mean_m": round(self.distance_mean_m, 2),
                "distance_to_vip_max_m": round(self.distance_max_m, 2),
                "height_mean_m": round(self.height_mean_m, 2),
                "vip_in_image_share": round(self.vip_in_image_share, 3),
            },
            "perception": {"decisions": self.decisions, "headings": self.heading_counts},
            "offboard_stream": {"rate_hz": round(self.offboard_rate_hz, 1), "interval_p99_ms": round(self.offboard_interval_p99_ms, 1)},
            "events": [{"time_s": round(e.time_s, 2), "kind": e.kind, "text": e.text} for e in self.events],
        }


class GuidedWalk:
    """Runs one walk; :meth:`run` is a coroutine, ``progress`` gets the walked fraction (0..1)."""

    def __init__(self, config: GuidedWalkConfig = GuidedWalkConfig()) -> None:
        self.config = config
        if not (0.5 <= config.speedup <= 20.0):
            raise GuidedWalkError(f"speedup must be within [0.5, 20], got {config.speedup}")
        self.frame = LocalFrame(config.start[0], config.start[1], 0.0)
        self.planner = RoutePlanner(load_walk_graph())
        self.route: Route = self.planner.route(config.start, config.destination)
        self.events: list[WalkEvent] = []
        self._current_path = np.zeros((0, 2))  # the path the VIP walks now (local NE), for re-plans

    # --- geometry helpers ------------------------------------------------------------------
    def _path_ne(self, route: Route) -> np.ndarray:
        wps = route_waypoints(route, spacing_m=5.0, home=self.frame)
        return np.asarray(wps.ned_m)[:, :2]

    def _to_latlon(self, north_m: float, east_m: float) -> tuple[float, float]:
        lat, lon, _ = self.frame.from_ned(north_m, east_m, 0.0)
        return float(lat), float(lon)

    def _event(self, t: float, kind: str, text: str) -> None:
        self.events.append(WalkEvent(t, kind, text))
        log.info("%7.1f s %-8s %s", t, kind, text)

    # --- the walk ----------------------------------------------------------------------------
    async def run(self, progress: Callable[[float], None] | None = None) -> WalkReport:
        from flightstack import Geofence, OffboardSessionEnded, SetpointRejected, Vehicle
        from perception.annotate import annotate
        from perception.local_planner import PlannerConfig
        from perception.pipeline import PerceptionPipeline, PipelineConfig
        from sitl import MockAutopilot, SitlConfig
        from sitl.route_scene import RouteScene
        from sitl.route_walker import RouteWalker

        cfg = self.config
        camera = CameraModel()
        # A little inside flightstack's default speed fence (5 m/s), so the stream never hits it.
        follower_cfg = FollowerConfig(camera=camera, vip=cfg.vip, max_speed_xy_m_s=4.0)  # flown once the autopilot's limits are read
        pipeline = PerceptionPipeline(PipelineConfig(tracker="none", planner=PlannerConfig(vip=cfg.vip)), camera=camera)
        path = self._path_ne(self.route)
        closures_ne = [tuple(self.frame.to_ned(lat, lon)[:2]) for lat, lon in cfg.closures]
        scene = RouteScene(path, camera, seed=cfg.seed, closures_ne_m=closures_ne, obstacles_per_100_m=cfg.obstacles_per_100_m)
        walker = RouteWalker(path, cfg.vip.walking_speed_m_s)
        tracker = RouteTracker(self.route, turn_by_turn(self.route))
        policy = ManagerConfig(vip=cfg.vip)  # the walk manager's cue policy: priorities and rate limits
        hazard_cues = CueScheduler(lead_m=policy.turn_lead_m, final_m=policy.turn_final_m, closer_by_m=policy.warning_closer_by_m,
                                   repeat_s=policy.warning_repeat_s, forget_s=policy.warning_forget_s)
        report = WalkReport(False, self.route.length_m, 0.0, 0.0, 0)
        report.routes_ne_m.append([tuple(p) for p in path])
        report.closures_ne_m = [tuple(c) for c in closures_ne]
        frames_dir = None
        if cfg.out_dir is not None and cfg.save_frames > 0:
            frames_dir = Path(cfg.out_dir) / "frames"
            frames_dir.mkdir(parents=True, exist_ok=True)

        ap = MockAutopilot(SitlConfig(instance=cfg.instance, speedup=cfg.speedup, seed=cfg.seed,
                                      home=(cfg.start[0], cfg.start[1], cfg.ground_altitude_amsl_m)))
        try:
            ap.start()
        except OSError as exc:
            raise GuidedWalkError(f"cannot start the mock autopilot: {exc}") from None
        try:
            vehicle = await Vehicle.connect(f"udpin://0.0.0.0:{14540 + cfg.instance}", timeout_s=15.0)
        except Exception as exc:
            ap.stop()
            raise GuidedWalkError(f"cannot connect to the mock autopilot: {exc}") from None

        def sim_time() -> float:
            return ap.status.time_s  # a float read: no need for snapshot()'s locked copy on this hot path

        walked_offset = 0.0  # along-track of earlier routes (after re-plans)
        distances, heights, in_image = [], [], []
        spoken: set[str] = set()
        saved = 0
        last_saved_s = -math.inf
        last_reroute_s = -math.inf
        next_danger_wait_s = -math.inf
        try:
            await vehicle.wait_until_healthy(timeout_s=60.0)
            try:
                limits, values, failures = await read_autopilot_limits(vehicle)
            except ValueError as exc:
                raise GuidedWalkError(f"the autopilot's motion limits are unusable: {exc}") from None
            follower = Follower(with_autopilot_gains(follower_cfg, values), limits)
            if failures:
                self._event(sim_time(), "flight", f"PX4 defaults for unreadable parameters: {', '.join(failures)}")
            takeoff_alt = follower.target_height_above_head_m + follower.config.vip.height_m
            await vehicle.arm()
            self._event(sim_time(), "flight", "armed")
            await vehicle.takeoff(takeoff_alt, wait=True)
            self._event(sim_time(), "flight", f"took off to {takeoff_alt:.1f} m")
            # The fence: a cylinder around the route's bounding circle, 30 m of margin.
            centre = path.mean(axis=0)
            radius = float(np.max(np.hypot(*(path - centre).T))) + 30.0
            fence = Geofence(max_horizontal_distance_m=radius, center_ne_m=(float(centre[0]), float(centre[1])))
            refused_logged_s = -math.inf
            # Stream at 50 Hz of *simulated* time, as a companion computer would at real speed.
            async with vehicle.offboard(fence=fence, rate_hz=min(200.0, 50.0 * cfg.speedup)) as session:
                t = sim_time()
                walker.time_s = t
                next_fix = next_perception = t
                next_step = t
                period = 1.0 / follower.config.setpoint_rate_hz
                start_wall = time.monotonic()
                while True:
                    t = sim_time()
                    vip = walker.step(max(0.0, t - walker.time_s))
                    if t >= next_fix:
                        next_fix = t + 1.0 / cfg.vip_fix_rate_hz
                        follower.observe_vip(t, vip.position_ned_m, vip.velocity_ned_m_s, heading_rad=vip.heading_rad)
                    state = vehicle.state()
                    pos = np.asarray(state.position_ned_m, dtype=float)
                    vel = np.asarray(state.velocity_ned_m_s, dtype=float)
                    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(vel)) and math.isfinite(state.yaw_rad)):
                        await asyncio.sleep(0.01)
                        continue
                    # the position's own time on the simulated clock (it left the autopilot a few
                    # wall-clock ms ago, which is speedup times as much simulated time)
                    age_s = time.monotonic() - state.position_stamp_s if math.isfinite(state.position_stamp_s) else 0.0
                    kin = VehicleKinematics(t - max(0.0, age_s) * cfg.speedup, pos, vel, float(state.yaw_rad))
                    sp = None
                    while next_step <= t:
                        sp = follower.step(next_step, kin)
                        next_step += period
                    if sp is not None:
                        try:
                            await session.set(position_ned_m=tuple(sp.position_ned_m), velocity_ned_m_s=tuple(sp.velocity_ned_m_s),
                                              acceleration_ned_m_s2=tuple(sp.acceleration_ned_m_s2),
                                              yaw_rad=follower.yaw_setpoint_without_rate(sp))
                        except SetpointRejected as exc:  # the previous setpoint keeps flying; say so (once per 5 s)
                            if t - refused_logged_s > 5.0:
                                refused_logged_s = t
                                self._event(t, "flight", str(exc))
                        except OffboardSessionEnded as exc:
                            # A failsafe, a pilot or a GCS took the vehicle: stop commanding at once.
                            self._event(t, "flight", f"walk stopped: {exc}")
                            break
                    # what the camera sees, and what the drone tells the VIP
                    if t >= next_perception and follower.state == FOLLOW:
                        # Cues only once the drone is in place behind the VIP (not while it approaches).
                        next_perception = t + 1.0 / cfg.perception_rate_hz
                        distances.append(float(np.hypot(*(pos[:2] - vip.position_ned_m[:2]))))
                        heights.append(float(-pos[2]))
                        uv, _z = camera.project(np.array([[vip.position_ned_m[0], vip.position_ned_m[1], -cfg.vip.height_m],
                                                          [vip.position_ned_m[0], vip.position_ned_m[1], -0.6]]), pos, state.yaw_rad)
                        in_image.append(bool(camera.in_image(uv).all()))
                        # Render and perceive in a worker thread: numpy releases the GIL, and the event
                        # loop keeps feeding the offboard stream meanwhile (a companion computer's
                        # perception runs beside its control loop, not inside it).
                        result = await asyncio.to_thread(_perceive, pipeline, scene, vip.along_m, vip.position_ned_m[:2].copy(),
                                                         pos.copy(), float(state.yaw_rad), t)
                        decision = result.decision
                        report.decisions += 1
                        name = decision.heading.name if decision.heading is not None else "none"
                        report.heading_counts[name] = report.heading_counts.get(name, 0) + 1
                        if decision.heading is not None and decision.heading.name in ("left", "far left"):
                            walker.side_step(walker.side_step_target_m - 0.4)
                        elif decision.heading is not None and decision.heading.name in ("right", "far right"):
                            walker.side_step(walker.side_step_target_m + 0.4)
                        else:
                            walker.side_step(0.0)
                        log.debug("decision at %.1f s: %s", t, "; ".join(decision.reasons))
                        for said in hazard_cues.hazard_cues(t, decision):  # said again only if it changed or got worse
                            self._event(t, "warning", said.text)
                        for ob in decision.obstacles:
                            if str(getattr(ob.level, "value", ob.level)) == "danger":
                                if ob.ahead_m > 0.0 and t >= next_danger_wait_s:
                                    # "Stop": the VIP waits while the drone decides where to go, once; then
                                    # walks on with the decision.  A standing VIP keeps seeing the same
                                    # obstacle, and waiting on it at every frame never ended (the walk stalled).
                                    walker.stop_for(DANGER_WAIT_S)
                                    next_danger_wait_s = t + DANGER_WAIT_S + DANGER_REARM_S
                        notable = decision.reroute or (decision.heading is not None and decision.heading.name != "straight") or any(
                            str(getattr(o.level, "value", o.level)) == "danger" for o in decision.obstacles)
                        if frames_dir is not None and saved < cfg.save_frames and notable and decision.vip_visible and t - last_saved_s > 5.0:
                            last_saved_s = t
                            import cv2

                            cv2.imwrite(str(frames_dir / f"frame_{report.decisions:04d}.png"), annotate(result.observation, decision))
                            saved += 1
                        if decision.reroute:
                            log.info("perception asks for a re-route at %.1f s: %s", t, "; ".join(decision.reasons[-2:]))
                        if decision.reroute and t - last_reroute_s > 15.0:
                            # (after a re-route the VIP turns back and the camera still sees the
                            # closure for a while: one re-plan per closure)
                            last_reroute_s = t
                            self._current_path = path
                            new_path = self._replan(t, vip)
                            if new_path is not None:
                                walked_offset += vip.along_m
                                report.reroutes += 1
                                path = new_path
                                report.routes_ne_m.append([tuple(p) for p in path])
                                walker.set_path(path)
                                scene = RouteScene(path, camera, seed=cfg.seed + report.reroutes, closures_ne_m=closures_ne,
                                                   obstacles_per_100_m=cfg.obstacles_per_100_m)
                                tracker = RouteTracker(self.route, turn_by_turn(self.route))
                                follower.set_obstacles([])
                    lat, lon = self._to_latlon(*vip.position_ned_m[:2])
                    try:
                        prog = tracker.progress(lat, lon)
                    except MissionError:
                        prog = None
                    if prog is not None and prog.next_cue is not None and prog.distance_to_next_cue_m < 15.0:
                        text = prog.next_cue.text(None)
                        if text not in spoken:
                            spoken.add(text)
                            report.cues.append(text)
                            self._event(t, "cue", prog.next_cue.text(prog.distance_to_next_cue_m))
                    if len(report.vip_track_ne_m) == 0 or t - report.vip_track_ne_m[-1][0] >= 0.5:
                        report.vip_track_ne_m.append((t, float(vip.position_ned_m[0]), float(vip.position_ned_m[1])))
                        report.drone_track_ned_m.append((float(pos[0]), float(pos[1]), float(pos[2])))
                    if progress is not None:
                        progress(min(1.0, (walked_offset + vip.along_m) / max(1.0, walked_offset + walker.length_m)))
                    if vip.finished:
                        report.arrived = True
                        self._event(t, "cue", "You have arrived")
                        break
                    if t - walker.time_s > 5.0 or t > cfg.max_walk_s + 60.0:
                        self._event(t, "flight", "walk timed out")
                        break
                    await asyncio.sleep(max(0.002, period / cfg.speedup / 2))
                stats = session.stats()
                report.offboard_rate_hz = float(getattr(stats, "rate_hz", math.nan))
                report.offboard_interval_p99_ms = float(getattr(stats, "interval_p99_ms", math.nan))
                wall = time.monotonic() - start_wall
                log.info("walk took %.1f s of wall time", wall)
            self._event(sim_time(), "flight", "offboard ended; landing")
            await vehicle.land(wait=True, timeout_s=180.0)
            self._event(sim_time(), "flight", "landed and disarmed")
        finally:
            await vehicle.close()
            ap.stop()
        for e in follower.events:
            if e.kind in ("vip_lost", "mpc_fallback", "reanchored", "vip_reacquired"):
                self.events.append(WalkEvent(e.time_s, "follower", f"{e.kind}: {e.message}"))
        self.events.sort(key=lambda e: e.time_s)
        report.events = self.events
        report.walked_m = walked_offset + walker.along_m
        report.walk_duration_s = report.vip_track_ne_m[-1][0] - report.vip_track_ne_m[0][0] if report.vip_track_ne_m else 0.0
        if distances:
            report.distance_mean_m = float(np.mean(distances))
            report.distance_max_m = float(np.max(distances))
            report.height_mean_m = float(np.mean(heights))
            report.vip_in_image_share = float(np.mean(in_image))
        if cfg.out_dir is not None:
            self.write_outputs(report, Path(cfg.out_dir))
        return report

    def _replan(self, t: float, vip) -> np.ndarray | None:
        """Close the way ahead, walk back to the last intersection, and plan on from there.

        The map closes whole edges, the VIP's own included, so a plan "from where the
        VIP stands" would snap them onto some other street; instead the new path
        leads back along the way they came to the edge's tail node and continues on
        the new route from that intersection.
        """
        heading = vip.heading_rad
        ahead = vip.position_ned_m[:2] + 4.0 * np.array([math.cos(heading), math.sin(heading)])
        lat, lon = self._to_latlon(*ahead)
        blocked = self.planner.block_near(lat, lon, 4.0)
        leg = self._leg_at(vip.along_m)
        net = self.planner.network
        node = net.node_index.get(leg.from_node) if leg is not None else None
        if node is None:
            back_lat, back_lon = self._to_latlon(*vip.position_ned_m[:2])
        else:
            back_lat, back_lon = float(net.node_lat[node]), float(net.node_lon[node])
        destination = (self.route.end.latitude_deg, self.route.end.longitude_deg)
        try:
            new_route = self.planner.route((back_lat, back_lon), destination)
            back_ne = self.frame.to_ned(back_lat, back_lon)[:2]
            walked_back = self._walked_path_back_to(vip, back_ne)
        except MissionError:
            # The intersection behind is cut off too: plan from where the VIP stands (the
            # planner snaps them onto the nearest open way) and lead them straight there.
            here = self._to_latlon(*vip.position_ned_m[:2])
            try:
                new_route = self.planner.route(here, destination)
            except MissionError as exc:
                self._event(t, "reroute", f"way blocked and no other route: {exc}")
                return None
            walked_back = np.array([vip.position_ned_m[:2]])
        self._event(t, "reroute", f"way blocked ({len(blocked)} edges closed): back {_length(walked_back):.0f} m, "
                                  f"then a new route of {new_route.length_m:.0f} m")
        self.route = new_route
        return np.vstack([walked_back, self._path_ne(new_route)])

    def _leg_at(self, along_m: float):
        done = 0.0
        for leg in self.route.legs:
            if along_m <= done + leg.length_m:
                return leg
            done += leg.length_m
        return self.route.legs[-1] if self.route.legs else None

    def _walked_path_back_to(self, vip, back_ne: np.ndarray) -> np.ndarray:
        """From the VIP back along the current path to the point nearest ``back_ne``."""
        path = self._current_path
        cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path, axis=0).T))])
        behind = path[cum < vip.along_m]
        if len(behind) == 0:
            return np.array([vip.position_ned_m[:2], back_ne])
        k = int(np.argmin(np.hypot(*(behind - back_ne).T)))
        return np.vstack([vip.position_ned_m[:2], behind[k:][::-1], back_ne])

    def write_outputs(self, report: WalkReport, out_dir: Path) -> None:
        """walk.json and walk.png (map of routes, closures, VIP and drone tracks)."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "walk.json").write_text(json.dumps(report.to_json(), indent=2))
        fig, ax = plt.subplots(figsize=(8, 8))
        for i, r in enumerate(report.routes_ne_m):
            arr = np.array(r)
            ax.plot(arr[:, 1], arr[:, 0], "-", lw=3 if i == 0 else 2, alpha=0.5, label="route" if i == 0 else f"re-planned route {i}")
        if report.vip_track_ne_m:
            v = np.array(report.vip_track_ne_m)
            ax.plot(v[:, 2], v[:, 1], "b-", lw=1.5, label="VIP")
            d = np.array(report.drone_track_ned_m)
            ax.plot(d[:, 1], d[:, 0], "g--", lw=1.0, label="drone")
        for c in report.closures_ne_m:
            ax.plot(c[1], c[0], "rx", ms=12, mew=3)
        ax.set_aspect("equal")
        # At least 40 m on each axis, so a straight walk does not become a sliver.
        x0, x1 = ax.get_xlim()
        y0, y1 = ax.get_ylim()
        half = max(20.0, (x1 - x0) / 2, (y1 - y0) / 2)
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        ax.set_xlim(cx - half, cx + half)
        ax.set_ylim(cy - half, cy + half)
        ax.set_xlabel("east (m)")
        ax.set_ylabel("north (m)")
        ax.set_title(f"guided walk: {report.walked_m:.0f} m, {report.reroutes} re-route(s), arrived={report.arrived}")
        ax.legend(loc="best")
        fig.text(0.99, 0.01, "Map data © OpenStreetMap contributors (ODbL)", ha="right", fontsize=8)
        fig.savefig(out_dir / "walk.png", dpi=110)
        plt.close(fig)
