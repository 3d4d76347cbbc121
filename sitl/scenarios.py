"""Walk scenarios: the simulated world and the simulated VIP for a guided walk.

Why: one guided walk on one seeded street says little; the paper's claims
are about kinds of streets (a clear footpath, parked cars, a crowd, a
closure) and about a person who is not a metronome.  A :class:`WalkScenario`
names both halves: the obstacle mix per 100 m of route
(:class:`sitl.route_scene.ObstacleMix`), the closures on the way (as
``(lat, lon)``, what ``buddydrone simulate --block LAT,LON`` takes) and the
VIP's imperfection (:class:`sitl.route_walker.WalkerImperfection`), plus the
seed that draws the rest.

Scenarios (:data:`SCENARIOS`, and "default", today's walk):

==============  ==================================================================
default         the old mix, 6 obstacles per 100 m (3 cars, 1.8 trees, 1.2 people), a perfect VIP
footpath        a clear footpath: cars parked on the road and trees on the verge only, a few
                people walking past in lanes beside the VIP's line; a typical VIP
parked-cars     14 cars per 100 m parked beside the footpath and 4 half on it, a typical VIP
crowded         10 people standing on the footpath and 15 walking along it per 100 m, a typical VIP
road-closure    the default mix and a closure ~60 % along the default route (Schoolhill, which
                the planner detours round by Flourmill Lane), a typical VIP
random          a seeded draw of all the above: densities between the scenarios' extremes, a
                closure in two draws out of five, an imperfect VIP of random degree
==============  ==================================================================

The default route (:func:`default_route`) runs from
(57.147814, -2.102293) to (57.14916, -2.09757) on the bundled map, the walk
``sitl.guided_walk`` makes by default; its path is in the walk's local NE
frame (origin at the start), route points every 5 m.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from flightstack.local_frame import LocalFrame
from perception.camera import CameraModel
from perception.vip_model import VipModel
from sitl.route_scene import ObstacleMix, RouteScene, footpath_lateral_range_m
from sitl.route_walker import RouteWalker, WalkerImperfection

__all__ = ["DEFAULT_DESTINATION", "DEFAULT_START", "ROAD_CLOSURE", "SCENARIOS", "SCENARIO_NAMES", "WalkRoute", "WalkScenario",
           "default_route", "scenario"]

SCENARIOS = ("footpath", "parked-cars", "crowded", "road-closure", "random")
#: Every name :func:`scenario` takes: "default" (today's walk) and :data:`SCENARIOS`.
SCENARIO_NAMES = ("default",) + SCENARIOS

# The guided walk's default route (sitl.guided_walk.DEFAULT_START / DEFAULT_DESTINATION; not imported
# from there, which imports this module's neighbours and is being reworked).
DEFAULT_START = (57.147814, -2.102293)
DEFAULT_DESTINATION = (57.14916, -2.09757)
#: On Schoolhill, 59 % (200 m) along the default route; closing it, the planner detours by Flourmill
#: Lane (377 m instead of 337 m).  ``buddydrone simulate --block 57.148311,-2.099222``.
ROAD_CLOSURE = (57.148311, -2.099222)


@dataclass(frozen=True)
class WalkScenario:
    """A world and a VIP for a guided walk.

    ``obstacles``: what stands along the route, per 100 m by kind;
    ``closures``: where the way is shut, (lat, lon) each, as ``--block`` takes them;
    ``imperfection``: how the simulated VIP walks and hears;
    ``seed``: draws the obstacles (``RouteScene``) and the VIP's noise (``RouteWalker``).
    """

    name: str
    obstacles: ObstacleMix = field(default_factory=ObstacleMix)
    closures: tuple[tuple[float, float], ...] = ()
    imperfection: WalkerImperfection = field(default_factory=WalkerImperfection)
    seed: int = 0
    description: str = ""

    @property
    def obstacles_per_100_m(self) -> float:
        """All obstacles per 100 m of route (the old single knob's meaning)."""
        return self.obstacles.total_per_100_m

    def closures_ne_m(self, frame: LocalFrame) -> list[tuple[float, float]]:
        """The closures in the walk's local NE frame (metres), as ``RouteScene(closures_ne_m=...)`` takes them."""
        out = []
        for lat, lon in self.closures:
            ned = frame.to_ned(lat, lon, 0.0)
            out.append((float(ned[0]), float(ned[1])))
        return out

    def route_scene(self, path_ne_m: np.ndarray, frame: LocalFrame | None = None, camera: CameraModel | None = None, *,
                    seed: int | None = None, vip: VipModel | None = None) -> RouteScene:
        """The street along ``path_ne_m`` (walk NE); ``frame`` places the closures (needed when there are any).

        ``seed`` overrides the scenario's (a re-planned route's scene takes a new one)."""
        if self.closures and frame is None:
            raise ValueError(f"scenario {self.name!r} has closures: pass the walk's LocalFrame to place them")
        closures = self.closures_ne_m(frame) if frame is not None else []
        return RouteScene(path_ne_m, camera, seed=self.seed if seed is None else int(seed), closures_ne_m=closures,
                          mix=self.obstacles, vip=vip)

    def route_walker(self, path_ne_m: np.ndarray, speed_m_s: float | None = None, *, vip: VipModel | None = None,
                     seed: int | None = None, **kwargs) -> RouteWalker:
        """The simulated VIP on ``path_ne_m`` at ``speed_m_s`` (default ``vip.walking_speed_m_s``), with this imperfection,
        on the scene's footpath (:func:`sitl.route_scene.footpath_lateral_range_m`)."""
        vip = vip or VipModel()
        speed = vip.walking_speed_m_s if speed_m_s is None else float(speed_m_s)
        kwargs.setdefault("footpath_m", footpath_lateral_range_m(vip.body_radius_m))
        return RouteWalker(path_ne_m, speed, imperfection=self.imperfection, seed=self.seed if seed is None else int(seed),
                           vip=vip, **kwargs)


def _named(name: str, seed: int) -> WalkScenario:
    typical = WalkerImperfection.typical()
    if name == "default":
        return WalkScenario("default", ObstacleMix.from_total(6.0), (), WalkerImperfection(), seed,
                            "today's walk: 6 obstacles per 100 m (half cars, 30 % trees, 20 % people), a perfect VIP")
    if name == "footpath":
        return WalkScenario("footpath", ObstacleMix(cars_per_100_m=2.0, trees_per_100_m=2.0, pedestrians_per_100_m=0.0,
                                                    walking_pedestrians_per_100_m=1.0), (), typical, seed,
                            "a clear footpath: cars on the road, trees on the verge, a few people walking past beside the line")
    if name == "parked-cars":
        return WalkScenario("parked-cars", ObstacleMix(cars_per_100_m=14.0, cars_on_footpath_per_100_m=4.0, trees_per_100_m=1.0,
                                                       pedestrians_per_100_m=0.5), (), typical, seed,
                            "cars parked all along beside the footpath, some half on it")
    if name == "crowded":
        return WalkScenario("crowded", ObstacleMix(cars_per_100_m=2.0, trees_per_100_m=1.0, pedestrians_per_100_m=10.0,
                                                   walking_pedestrians_per_100_m=15.0), (), typical, seed,
                            "a busy footpath: people standing on it and walking along it both ways")
    if name == "road-closure":
        return WalkScenario("road-closure", ObstacleMix.from_total(6.0), (ROAD_CLOSURE,), typical, seed,
                            "the default street with Schoolhill closed ~60 % along the default route (a detour exists)")
    if name == "random":
        return _random(seed)
    raise ValueError(f"unknown scenario {name!r}; choose one of {', '.join(SCENARIO_NAMES)}")


def _random(seed: int) -> WalkScenario:
    """A seeded draw of the scenarios' parameters (each density between the scenarios' extremes)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 21]))
    mix = ObstacleMix(cars_per_100_m=float(rng.uniform(0.0, 14.0)), cars_on_footpath_per_100_m=float(rng.uniform(0.0, 4.0)),
                      trees_per_100_m=float(rng.uniform(0.5, 3.0)), low_branch_fraction=float(rng.uniform(0.0, 0.3)),
                      pedestrians_per_100_m=float(rng.uniform(0.0, 10.0)), walking_pedestrians_per_100_m=float(rng.uniform(0.0, 15.0)))
    closures = (ROAD_CLOSURE,) if rng.random() < 0.4 else ()
    imperfection = WalkerImperfection(speed_sigma_m_s=float(rng.uniform(0.0, 0.12)), max_speed_change_m_s=0.2,
                                      stops_per_min=float(rng.uniform(0.0, 1.0)), stop_duration_s=(1.0, 3.0),
                                      drift_sigma_m=float(rng.uniform(0.0, 0.35)), reaction_s=float(rng.uniform(1.5, 2.5)),
                                      cue_miss_probability=float(rng.uniform(0.0, 0.1)))
    text = (f"random #{seed}: {mix.cars_per_100_m:.1f} cars (+{mix.cars_on_footpath_per_100_m:.1f} on the footpath), "
            f"{mix.trees_per_100_m:.1f} trees, {mix.pedestrians_per_100_m:.1f} standing and {mix.walking_pedestrians_per_100_m:.1f} "
            f"walking people per 100 m{', a closure' if closures else ''}; VIP reacts in {imperfection.reaction_s:.1f} s")
    return WalkScenario("random", mix, closures, imperfection, int(seed), text)


def scenario(name: str = "default", seed: int = 0) -> WalkScenario:
    """The scenario ``name`` (one of :data:`SCENARIO_NAMES`) with ``seed``; "random" draws its parameters from the seed."""
    if not isinstance(name, str):
        raise ValueError(f"a scenario name is a string, got {name!r}")
    return _named(name.strip().lower(), int(seed))


@dataclass(frozen=True)
class WalkRoute:
    """A planned walk: its local frame (origin at the start), the route, and the path in that frame (walk NE, metres)."""

    frame: LocalFrame
    route: object  # mission.routing.Route
    path_ne_m: np.ndarray

    @property
    def length_m(self) -> float:
        return float(np.sum(np.hypot(*np.diff(self.path_ne_m, axis=0).T)))


@functools.lru_cache(maxsize=8)
def default_route(start: tuple[float, float] = DEFAULT_START, destination: tuple[float, float] = DEFAULT_DESTINATION) -> WalkRoute:
    """The walk from ``start`` to ``destination`` on the bundled map, as ``sitl.guided_walk`` plans it (cached; read-only path)."""
    from mission.osm_map import load_walk_graph
    from mission.routing import RoutePlanner
    from mission.waypoints import route_waypoints

    frame = LocalFrame(start[0], start[1], 0.0)
    route = RoutePlanner(load_walk_graph()).route(start, destination)
    path = np.array(np.asarray(route_waypoints(route, spacing_m=5.0, home=frame).ned_m)[:, :2], dtype=float)
    path.setflags(write=False)
    return WalkRoute(frame, route, path)
