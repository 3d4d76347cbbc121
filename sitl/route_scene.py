"""The street the synthetic camera sees along a planned route, and its ground truth.

Why legs: ``sitl.world`` builds exact, fast-to-render streets that run
north.  A route is a chain of straight legs, so each leg becomes one such
street in its own frame (origin at the leg's start, "north" along the leg,
"east" to the right of the route), with seeded parked cars, trees and
pedestrians beside and on the footpath, and barriers where the way is
closed.  The camera renders the leg the VIP is on, with the drone's and the
VIP's poses rotated into that leg's frame.

One world, many views: every obstacle belongs to the leg it stands on (its
centre lies within that leg's stretch of the route) and is built there
exactly.  Each leg's street also shows the obstacles of the legs around it
(within ``VIEW_BEHIND_M`` .. ``VIEW_AHEAD_M``), moved into its frame, so
what the camera sees ahead is what the VIP meets after the next bend.
Circles and spheres move exactly; a box from a leg at another bearing is
drawn axis-aligned in the viewing leg (its length along whichever axis is
nearer its own), an approximation of a few tenths of a metre at the
route's bends, for far views only: on its own leg it is exact.

Ground truth (:meth:`RouteScene.obstacle_footprints`,
:meth:`RouteScene.clearance_m`) is computed in the walk's local NE frame
from each obstacle's own leg, exact: car bodies and barriers are rectangles
rotated with their leg, tree trunks and pedestrians are circles, and a
tree's foliage counts only where it hangs below the VIP's head
(``VipModel.height_m``).

Obstacle mix: :class:`ObstacleMix`, densities per 100 m of route by kind.
``obstacles_per_100_m`` (the old single knob) is the mix half cars, 30 %
trees, 20 % standing pedestrians.  Obstacles stay out of the first
``START_CLEAR_M`` of the route, do not overlap one another, and those meant
to stand beside the path (parked cars, trees) keep clear of the route line
of every leg, so a sharp bend does not put a roadside car across the path.
Walking pedestrians (``walking_pedestrians_per_100_m``) walk along the
footpath in lanes beside the route line, at their own pace, either way (on
a loop round the route's ends, :class:`WalkingPedestrian`); they are part of
the ground truth at a given time (``time_s``, the walk's clock).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from perception.camera import CameraModel
from perception.vip_model import VipModel
from sitl.camera import CameraFrame, SyntheticCamera
from sitl.world import (
    CAR_COLOURS,
    SHIRT_COLOURS,
    Box,
    Cylinder,
    Primitive,
    SceneObject,
    Sphere,
    StreetLayout,
    World,
    barrier,
    parked_car,
    pedestrian,
    street,
    tree,
)

__all__ = ["LAYOUT", "VIP_BODY_RADIUS_M", "WALK_WRAP_MARGIN_M", "Footprint", "ObstacleMix", "RouteScene", "SceneObstacle", "WalkingPedestrian",
           "footpath_lateral_range_m"]

LAYOUT = StreetLayout(road_east_min_m=-8.0, kerb_east_m=-2.0, footpath_east_max_m=2.5)

#: The VIP's body, seen from above, as a circle (metres): the VIP model's, the one the local planner's
#: danger zone allows for (``VipModel.body_radius_m``, 0.25 m; its ``required_width_m``, 0.8 m, is the
#: width a walker with a long cane sweeps, not the body).  The VIP the camera draws (``sitl.world.vip``)
#: has a 0.22 m torso.
VIP_BODY_RADIUS_M = VipModel().body_radius_m


def footpath_lateral_range_m(body_radius_m: float = VIP_BODY_RADIUS_M) -> tuple[float, float]:
    """Where the VIP's body centre can stand across the footpath: (left, right) offsets from the route's line,
    metres, right positive (``RouteWalker(footpath_m=...)``).

    The route's line runs along the footpath of :data:`LAYOUT`: the kerb's top edge on the left, the verge on
    the right, each less the body's radius, so a VIP told "Go left" again and again ends at the kerb, not in
    the road (Algorithm 3 warns them there).
    """
    return (LAYOUT.kerb_east_m + LAYOUT.kerb_width_m + body_radius_m, LAYOUT.footpath_east_max_m - body_radius_m)


#: No obstacle within this distance of the route's start (the VIP and the drone start there).
START_CLEAR_M = 5.0
#: A leg's street shows the other legs' obstacles from this far behind its start to this far
#: beyond its end, and this far to either side (leg frame, metres).
VIEW_BEHIND_M = 20.0
VIEW_AHEAD_M = 30.0
VIEW_SIDE_M = 20.0
#: Walking pedestrians leave the route this far past one end and come back this far beyond the other.
WALK_WRAP_MARGIN_M = 30.0
#: people walking past the VIP step aside within this distance ahead or behind them ...
GIVE_WAY_RANGE_M = 3.0
#: ... to keep this much between centres (0.25 m VIP body + 0.25 m person + half a metre of room)
GIVE_WAY_GAP_M = 1.0
#: Gap kept between obstacles when they are placed (metres).
_SPACING_M = 0.15
#: Closest that an obstacle meant to stand beside the path comes to any leg's route line (metres).
_BESIDE_CLEAR_M = {"car": 1.5, "tree": 1.5, "car on footpath": 0.6}
_TRIES = 10


@dataclass(frozen=True)
class ObstacleMix:
    """Obstacles per 100 m of route, by kind (and where each kind stands, leg frame east = right of the route).

    cars: parked in the lane beside the kerb (centre 3.4-4.6 m left of the route line);
    cars on the footpath: parked half on it (centre 1.7-2.3 m left, the inner side 0.8-1.4 m from the line);
    trees: on the verge (2.8-3.6 m right), a fraction ``low_branch_fraction`` with a branch hanging
    over the path at face height (foliage 1.3-1.6 m above ground);
    pedestrians: standing on the footpath (1.2 m left to 2.0 m right);
    walking pedestrians: walking along the footpath in a lane 0.8-1.4 m left or 0.8-2.1 m right of the
    line, 0.8-1.5 m/s, with or against the VIP.
    """

    cars_per_100_m: float = 3.0  # parked in the lane beside the kerb, 3.4-4.6 m left of the route line
    cars_on_footpath_per_100_m: float = 0.0  # parked half on the footpath, inner side 0.8-1.4 m from the line
    trees_per_100_m: float = 1.8  # on the verge, 2.8-3.6 m right of the line
    low_branch_fraction: float = 0.0  # the share of trees with a branch over the path at face height
    pedestrians_per_100_m: float = 1.2  # standing on the footpath, 1.2 m left to 2.0 m right of the line
    walking_pedestrians_per_100_m: float = 0.0  # walking along the footpath beside the line, with or against the VIP

    def __post_init__(self) -> None:
        for name in ("cars_per_100_m", "cars_on_footpath_per_100_m", "trees_per_100_m", "pedestrians_per_100_m",
                     "walking_pedestrians_per_100_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 <= value <= 200.0):
                raise ValueError(f"ObstacleMix.{name} must be within [0, 200] per 100 m, got {value!r}")
        if not 0.0 <= self.low_branch_fraction <= 1.0:
            raise ValueError(f"low_branch_fraction must be in [0, 1], got {self.low_branch_fraction!r}")

    @classmethod
    def from_total(cls, obstacles_per_100_m: float) -> ObstacleMix:
        """The old single knob: half parked cars, 30 % trees, 20 % standing pedestrians."""
        n = float(obstacles_per_100_m)
        if not (math.isfinite(n) and n >= 0.0):
            raise ValueError(f"obstacles_per_100_m must be finite and >= 0, got {obstacles_per_100_m!r}")
        return cls(cars_per_100_m=0.5 * n, trees_per_100_m=0.3 * n, pedestrians_per_100_m=0.2 * n)

    @classmethod
    def none(cls) -> ObstacleMix:
        return cls(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    @property
    def total_per_100_m(self) -> float:
        return (self.cars_per_100_m + self.cars_on_footpath_per_100_m + self.trees_per_100_m + self.pedestrians_per_100_m
                + self.walking_pedestrians_per_100_m)


@dataclass(frozen=True)
class Footprint:
    """Where an obstacle meets the ground (or the VIP's height), in the walk's local NE frame (metres).

    ``shape`` is "circle" (``centre_ne_m``, ``radius_m``) or "rectangle"
    (``centre_ne_m``, ``half_length_m`` along ``axis_rad``, the bearing of its
    leg, 0 = north, clockwise; ``half_width_m`` across).  ``obstacle`` indexes
    :attr:`RouteScene.obstacles` (walking pedestrians: ``len(obstacles) + i``);
    an obstacle may have several footprints (a tree: trunk and low foliage).
    """

    obstacle: int
    kind: str  # car, car on footpath, tree, pedestrian, walking pedestrian, barrier (or a label's name)
    name: str
    shape: str
    centre_ne_m: tuple[float, float]
    radius_m: float = 0.0
    half_length_m: float = 0.0
    half_width_m: float = 0.0
    axis_rad: float = 0.0
    moving: bool = False

    def corners_ne_m(self) -> np.ndarray:
        """A rectangle's four corners (4, 2), counter-clockwise from the front left (empty for a circle)."""
        if self.shape != "rectangle":
            return np.zeros((0, 2))
        u = np.array([math.cos(self.axis_rad), math.sin(self.axis_rad)])
        r = np.array([-math.sin(self.axis_rad), math.cos(self.axis_rad)])
        c = np.asarray(self.centre_ne_m)
        a, b = self.half_length_m, self.half_width_m
        return np.array([c + a * u - b * r, c - a * u - b * r, c - a * u + b * r, c + a * u + b * r])

    def distance_m(self, point_ne_m) -> float:
        """Signed distance from a point to this footprint (negative inside), metres."""
        p = np.asarray(point_ne_m, dtype=float)[:2] - np.asarray(self.centre_ne_m)
        if self.shape == "circle":
            return float(math.hypot(p[0], p[1]) - self.radius_m)
        x = abs(p[0] * math.cos(self.axis_rad) + p[1] * math.sin(self.axis_rad)) - self.half_length_m
        y = abs(-p[0] * math.sin(self.axis_rad) + p[1] * math.cos(self.axis_rad)) - self.half_width_m
        return float(math.hypot(max(x, 0.0), max(y, 0.0)) + min(max(x, y), 0.0))


@dataclass
class SceneObstacle:
    """One static obstacle: ``obj`` in the frame of leg ``leg``, placed ``along_m`` along the route and ``lateral_m``
    right of the leg (a car's or a person's centre, a tree's trunk; a closure's barrier: its middle)."""

    kind: str
    leg: int
    along_m: float
    lateral_m: float
    obj: SceneObject
    centre_ne_m: tuple[float, float] = (0.0, 0.0)  # the centre of its bounds, walk NE


@dataclass(frozen=True)
class WalkingPedestrian:
    """Walks the route's legs at ``speed_m_s`` (negative: towards the start), ``lateral_m`` right of the line.

    At time t (s) they are ``along0_m + speed_m_s * t`` along the route, on
    a loop: having walked ``WALK_WRAP_MARGIN_M`` past one end (on the
    straight extension of the end leg) they come back that far beyond the
    other, so the footpath stays as busy at any time of the walk (a scene
    made after a re-plan, at a later time, looks the same).
    """

    along0_m: float
    speed_m_s: float
    lateral_m: float
    shirt: int = 0
    height_m: float = 1.72
    radius_m: float = 0.22  # sitl.world.pedestrian's torso


@dataclass
class _Leg:
    start_ne_m: np.ndarray
    bearing_rad: float
    length_m: float
    along_start_m: float
    world: World
    camera: SyntheticCamera | None = None
    base_objects: list[SceneObject] = field(default_factory=list)  # the street's own (the kerb)
    static_objects: list[SceneObject] = field(default_factory=list)  # base + every obstacle in view


def _heights(prim) -> tuple[float, float]:
    """(lowest, highest) height above ground of a primitive, metres."""
    if isinstance(prim, Box):
        return -prim.max_ned_m[2], -prim.min_ned_m[2]
    if isinstance(prim, Cylinder):
        return -prim.bottom_down_m, -prim.top_down_m
    c = -prim.centre_ned_m[2]
    return c - prim.radius_m, c + prim.radius_m


class RouteScene:
    """Legs of a route as renderable streets; ``closures_ne_m`` are blocked points (local NE).

    ``mix`` sets the obstacles per kind; without it ``obstacles_per_100_m``
    gives the old mix (:meth:`ObstacleMix.from_total`).  ``vip`` gives the
    head height below which foliage is an obstacle in the ground truth.
    """

    def __init__(self, path_ne_m: np.ndarray, camera: CameraModel | None = None, seed: int = 0,
                 closures_ne_m: list[tuple[float, float]] | None = None, min_leg_m: float = 8.0,
                 obstacles_per_100_m: float = 6.0, *, mix: ObstacleMix | None = None, vip: VipModel | None = None) -> None:
        self.camera_model = camera or CameraModel()
        self._rng = np.random.default_rng(seed)
        self.closures = [np.asarray(c, dtype=float) for c in (closures_ne_m or [])]
        self.mix = mix if mix is not None else ObstacleMix.from_total(obstacles_per_100_m)
        self.obstacles_per_100_m = self.mix.total_per_100_m if mix is not None else obstacles_per_100_m
        self.vip = vip or VipModel()
        path = np.asarray(path_ne_m, dtype=float)
        if path.ndim != 2 or path.shape[1] != 2 or len(path) < 1 or not np.all(np.isfinite(path)):
            raise ValueError("a route scene needs a path of finite (north, east) points")
        self.path_ne_m = path
        self.legs = self._make_legs(path, min_leg_m)
        if not self.legs:  # a path of one point (the VIP standing at the goal): one tiny leg there, heading north
            world = street(LAYOUT, north_min_m=-30.0, north_max_m=40.0)
            self.legs = [_Leg(path[0].copy(), 0.0, 1e-3, 0.0, world, base_objects=list(world.objects))]
        self.length_m = self.legs[-1].along_start_m + self.legs[-1].length_m
        self._leg_start = np.array([leg.start_ne_m for leg in self.legs])
        self._leg_along = np.array([leg.along_start_m for leg in self.legs])
        self._leg_u = np.array([[math.cos(leg.bearing_rad), math.sin(leg.bearing_rad)] for leg in self.legs])
        self._leg_r = np.column_stack([-self._leg_u[:, 1], self._leg_u[:, 0]])
        self._route_samples = self._sample_path(path, 0.25)
        self.obstacles: list[SceneObstacle] = []
        self.walking: list[WalkingPedestrian] = []
        self._truth_static: list[Footprint] = []
        self._add_closures()  # first: nothing else is placed inside a barrier
        self._populate()
        self._rebuild()

    # --- the legs ------------------------------------------------------------------------
    def _make_legs(self, path: np.ndarray, min_leg_m: float) -> list[_Leg]:
        # Merge short wiggles into straight legs between points at least min_leg_m apart.
        corners = [path[0]]
        for p in path[1:-1]:
            if np.hypot(*(p - corners[-1])) >= min_leg_m:
                corners.append(p)
        corners.append(path[-1])
        legs, along = [], 0.0
        for a, b in zip(corners[:-1], corners[1:], strict=True):
            d = b - a
            length = float(np.hypot(*d))
            if length < 1e-3:
                continue
            bearing = math.atan2(d[1], d[0])
            world = street(LAYOUT, north_min_m=-30.0, north_max_m=length + 40.0)
            legs.append(_Leg(a.copy(), bearing, length, along, world, base_objects=list(world.objects)))
            along += length
        return legs

    @staticmethod
    def _sample_path(path: np.ndarray, step_m: float) -> np.ndarray:
        out = [path[:1]]
        for a, b in zip(path[:-1], path[1:]):
            n = max(1, int(math.ceil(float(np.hypot(*(b - a))) / step_m)))
            out.append(a + (b - a) * (np.arange(1, n + 1)[:, None] / n))
        return np.vstack(out)

    def _to_leg(self, leg_start: np.ndarray, bearing: float, ne: np.ndarray) -> np.ndarray:
        c, s = math.cos(bearing), math.sin(bearing)
        d = np.asarray(ne, dtype=float)[:2] - leg_start
        return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])

    def _from_leg(self, leg: _Leg, north_m: float, east_m: float) -> np.ndarray:
        """Leg frame (north along the leg, east to its right) to the walk's local NE."""
        c, s = math.cos(leg.bearing_rad), math.sin(leg.bearing_rad)
        return leg.start_ne_m + np.array([c * north_m - s * east_m, s * north_m + c * east_m])

    def leg_at(self, along_m: float) -> _Leg:
        return self.legs[self._leg_index(along_m)]

    def _leg_index(self, along_m: float) -> int:
        for i, leg in enumerate(self.legs):
            if along_m < leg.along_start_m + leg.length_m:
                return i
        return len(self.legs) - 1

    def route_point(self, along_m: float, lateral_m: float = 0.0) -> np.ndarray:
        """The point ``along_m`` along the scene's legs and ``lateral_m`` to their right (walk NE)."""
        leg = self.leg_at(along_m)
        return self._from_leg(leg, along_m - leg.along_start_m, lateral_m)

    # --- placing obstacles -----------------------------------------------------------------
    def _build(self, kind: str, north: float, east: float, rng: np.random.Generator | None = None, **params) -> SceneObject:
        if kind in ("car", "car on footpath"):
            colour = params.pop("colour", None)
            if colour is None:
                colour = CAR_COLOURS[int(rng.integers(len(CAR_COLOURS)))] if rng is not None else CAR_COLOURS[0]
            return parked_car(north, east, colour, name=params.pop("name", kind), **params)
        if kind == "tree":
            return tree(north, east, name=params.pop("name", "tree"), **params)
        if kind == "pedestrian":
            shirt = params.pop("shirt", None)
            if shirt is None:
                shirt = SHIRT_COLOURS[int(rng.integers(len(SHIRT_COLOURS)))] if rng is not None else SHIRT_COLOURS[0]
            return pedestrian(north, east, shirt, name=params.pop("name", "person"), **params)
        if kind == "barrier":
            half = float(params.pop("half_width_m", 1.5))
            return barrier(north, east - half, east + half, name=params.pop("name", "barrier"))
        raise ValueError(f"unknown obstacle kind {kind!r} (car, car on footpath, tree, pedestrian, barrier)")

    def _footprints_of(self, index: int, kind: str, leg: _Leg, obj: SceneObject) -> list[Footprint]:
        """The ground truth of one object built in ``leg``'s frame, in the walk frame (exact)."""
        head = self.vip.height_m
        shapes: list[Footprint] = []
        for prim in obj.primitives:
            lo, hi = _heights(prim)
            if not (lo < head and hi > 0.0):
                continue  # above the VIP's head (a crown, a high branch) or under the ground
            if isinstance(prim, Box):
                n0, e0 = prim.min_ned_m[0], prim.min_ned_m[1]
                n1, e1 = prim.max_ned_m[0], prim.max_ned_m[1]
                centre = self._from_leg(leg, (n0 + n1) / 2, (e0 + e1) / 2)
                shapes.append(Footprint(index, kind, obj.name, "rectangle", (float(centre[0]), float(centre[1])),
                                        half_length_m=(n1 - n0) / 2, half_width_m=(e1 - e0) / 2, axis_rad=leg.bearing_rad))
                continue
            if isinstance(prim, Cylinder):
                n, e, radius = prim.north_m, prim.east_m, prim.radius_m
            else:
                n, e = prim.centre_ned_m[0], prim.centre_ned_m[1]
                c = -prim.centre_ned_m[2]
                nearest = min(max(c, 0.0), head)  # the height in [0, head] where the sphere is widest
                radius = math.sqrt(max(0.0, prim.radius_m ** 2 - (c - nearest) ** 2))
                if radius <= 0.0:
                    continue
            centre = self._from_leg(leg, n, e)
            shapes.append(Footprint(index, kind, obj.name, "circle", (float(centre[0]), float(centre[1])), radius_m=radius))
        return _drop_contained(shapes)

    def _place(self, kind: str, leg_i: int, obj: SceneObject, check: bool,
               at: tuple[float, float] | None = None) -> SceneObstacle | None:
        """Add ``obj`` (built in leg ``leg_i``'s frame at ``at``, default its bounds' centre) unless ``check`` finds it in the way."""
        leg = self.legs[leg_i]
        shapes = self._footprints_of(len(self.obstacles), kind, leg, obj)
        if check and not self._fits(kind, shapes):
            return None
        lo, hi = obj.bounds_ned_m()
        centre = self._from_leg(leg, float(lo[0] + hi[0]) / 2, float(lo[1] + hi[1]) / 2)
        north, east = at if at is not None else (float(lo[0] + hi[0]) / 2, float(lo[1] + hi[1]) / 2)
        obstacle = SceneObstacle(kind, leg_i, leg.along_start_m + north, east, obj, (float(centre[0]), float(centre[1])))
        self.obstacles.append(obstacle)
        self._truth_static.extend(shapes)
        return obstacle

    def _fits(self, kind: str, shapes: list[Footprint]) -> bool:
        """No overlap with what stands already; roadside kinds keep clear of every leg's route line."""
        if not shapes:
            return True
        clear = _BESIDE_CLEAR_M.get(kind)
        if clear is not None:
            base = shapes[:1] if kind == "tree" else shapes  # a tree's trunk (low foliage may hang over the path)
            if float(np.min(_signed_distance(self._route_samples, base))) < clear:
                return False
        existing = self._truth_static
        if not existing:
            return True
        for s in shapes:
            near = [e for e in existing if math.dist(e.centre_ne_m, s.centre_ne_m) < _reach(e) + _reach(s) + _SPACING_M]
            if any(_overlap(s, e, _SPACING_M) for e in near):
                return False
        return True

    def _populate(self) -> None:
        rng, mix = self._rng, self.mix
        low = float(np.clip(mix.low_branch_fraction, 0.0, 1.0))
        for leg_i, leg in enumerate(self.legs):
            lo = max(0.0, START_CLEAR_M - leg.along_start_m)
            span = leg.length_m - lo
            if span <= 0.0:
                continue
            for kind, density in (("car", mix.cars_per_100_m), ("car on footpath", mix.cars_on_footpath_per_100_m),
                                  ("tree", mix.trees_per_100_m), ("pedestrian", mix.pedestrians_per_100_m)):
                for _ in range(int(rng.poisson(density * span / 100.0)) if density > 0 else 0):
                    for _try in range(_TRIES):
                        north = float(rng.uniform(lo, leg.length_m))
                        params: dict[str, float]
                        if kind == "car":
                            east, params = float(rng.uniform(-4.6, -3.4)), {}
                        elif kind == "car on footpath":
                            east, params = float(rng.uniform(-2.3, -1.7)), {}
                        elif kind == "tree":
                            east = float(rng.uniform(2.8, 3.6))
                            if low > 0.0 and rng.random() < low:  # a branch over the path at face height
                                params = {"overhang_east_m": -float(rng.uniform(1.2, 2.4)), "canopy_bottom_m": float(rng.uniform(1.3, 1.6))}
                            else:
                                params = {"overhang_east_m": float(rng.uniform(0.0, 1.6)), "canopy_bottom_m": 2.3}
                        else:
                            east, params = float(rng.uniform(-1.2, 2.0)), {}
                        obj = self._build(kind, north, east, rng, **params)
                        if self._place(kind, leg_i, obj, check=True, at=(north, east)) is not None:
                            break
        loop = self.length_m + 2.0 * WALK_WRAP_MARGIN_M  # the walking pedestrians' loop (see WalkingPedestrian)
        density = mix.walking_pedestrians_per_100_m
        for _ in range(int(rng.poisson(density * loop / 100.0)) if density > 0 else 0):
            lateral = -float(rng.uniform(0.8, 1.4)) if rng.random() < 0.35 else float(rng.uniform(0.8, 2.1))
            speed = float(rng.uniform(0.8, 1.5)) * (1.0 if rng.random() < 0.5 else -1.0)
            self.walking.append(WalkingPedestrian(float(rng.uniform(-WALK_WRAP_MARGIN_M, self.length_m + WALK_WRAP_MARGIN_M)), speed, lateral,
                                                  int(rng.integers(len(SHIRT_COLOURS)))))

    def _add_closures(self) -> None:
        for closure in self.closures:
            best = None
            for i, leg in enumerate(self.legs):
                local = self._to_leg(leg.start_ne_m, leg.bearing_rad, closure)
                if -5.0 <= local[1] <= 5.0 and 0.0 <= local[0] <= leg.length_m and (best is None or abs(local[1]) < abs(best[1][1])):
                    best = (i, local)
            if best is None:
                continue  # not on this route: nothing to see
            north = float(best[1][0])
            self._place("barrier", best[0], barrier(north, LAYOUT.road_east_min_m, LAYOUT.kerb_east_m + 0.1, "closure road"), check=False)
            self._place("barrier", best[0], barrier(north + 0.2, LAYOUT.kerb_east_m - 0.05, LAYOUT.footpath_east_max_m + 4.0, "closure footpath"),
                        check=False)

    def add_obstacle(self, kind: str, along_m: float, lateral_m: float, **params) -> SceneObstacle:
        """Put an obstacle ``along_m`` along the route, centred ``lateral_m`` right of the line (no checks).

        ``kind``: "car" / "car on footpath" (``colour``, ``length_m``, ``width_m``, ``name``), "tree"
        (``overhang_east_m``: positive away from the path on the right, ``canopy_bottom_m``),
        "pedestrian" (``shirt``, ``height_m``), "barrier" (``half_width_m``, across the route).
        """
        if not (math.isfinite(along_m) and math.isfinite(lateral_m) and 0.0 <= along_m <= self.length_m):
            raise ValueError(f"an obstacle must stand on the route (0..{self.length_m:.1f} m along), got {along_m!r}, {lateral_m!r}")
        leg_i = self._leg_index(along_m)
        north = along_m - self.legs[leg_i].along_start_m
        obj = self._build(kind, north, lateral_m, None, **params)
        placed = self._place(kind, leg_i, obj, check=False, at=(north, lateral_m))
        assert placed is not None  # unchecked: always placed
        self._rebuild()
        return placed

    def add_walking_pedestrian(self, along0_m: float, speed_m_s: float, lateral_m: float, shirt: int = 0) -> WalkingPedestrian:
        """A pedestrian ``along0_m`` along the route at t = 0, walking at ``speed_m_s`` (negative: towards the start)."""
        if not all(math.isfinite(v) for v in (along0_m, speed_m_s, lateral_m)):
            raise ValueError("a walking pedestrian needs finite along, speed and lateral")
        walker = WalkingPedestrian(float(along0_m), float(speed_m_s), float(lateral_m), int(shirt) % len(SHIRT_COLOURS))
        self.walking.append(walker)
        self._rebuild()
        return walker

    # --- views and ground truth ------------------------------------------------------------
    def _moved(self, obj: SceneObject, home: _Leg, view: _Leg) -> SceneObject:
        """``obj`` (built in ``home``'s frame) drawn in ``view``'s frame; boxes stay axis-aligned (see the module doc)."""
        turn = home.bearing_rad - view.bearing_rad
        swap = abs(math.sin(turn)) > abs(math.cos(turn))

        def move(n: float, e: float) -> np.ndarray:
            return self._to_leg(view.start_ne_m, view.bearing_rad, self._from_leg(home, n, e))

        prims: list[Primitive] = []
        for p in obj.primitives:
            if isinstance(p, Box):
                (n0, e0, d0), (n1, e1, d1) = p.min_ned_m, p.max_ned_m
                c = move((n0 + n1) / 2, (e0 + e1) / 2)
                hn, he = ((e1 - e0) / 2, (n1 - n0) / 2) if swap else ((n1 - n0) / 2, (e1 - e0) / 2)
                prims.append(Box((float(c[0] - hn), float(c[1] - he), d0), (float(c[0] + hn), float(c[1] + he), d1), p.material))
            elif isinstance(p, Cylinder):
                c = move(p.north_m, p.east_m)
                prims.append(Cylinder(float(c[0]), float(c[1]), p.radius_m, p.top_down_m, p.bottom_down_m, p.material))
            else:
                c = move(p.centre_ned_m[0], p.centre_ned_m[1])
                prims.append(Sphere((float(c[0]), float(c[1]), p.centre_ned_m[2]), p.radius_m, p.material))
        return SceneObject(obj.label, prims, obj.name)

    @staticmethod
    def _in_view(leg: _Leg, local: np.ndarray) -> bool:
        return -VIEW_BEHIND_M <= local[0] <= leg.length_m + VIEW_AHEAD_M and abs(local[1]) <= VIEW_SIDE_M

    def _rebuild(self) -> None:
        """Each leg's street: its own obstacles, exact, and its neighbours' in view; the ground-truth arrays."""
        for j, view in enumerate(self.legs):
            objects = list(view.base_objects)
            for o in self.obstacles:
                if o.leg == j:
                    objects.append(o.obj)
                    continue
                if self._in_view(view, self._to_leg(view.start_ne_m, view.bearing_rad, np.asarray(o.centre_ne_m))):
                    objects.append(self._moved(o.obj, self.legs[o.leg], view))
            view.static_objects = objects
            view.world.objects = list(objects)
        circles = [f for f in self._truth_static if f.shape == "circle"]
        rects = [f for f in self._truth_static if f.shape == "rectangle"]
        self._static_fp = circles + rects  # the order of obstacle_footprints() and of _distances' columns
        self._circle_n = np.array([f.centre_ne_m[0] for f in circles], dtype=float)
        self._circle_e = np.array([f.centre_ne_m[1] for f in circles], dtype=float)
        self._circle_r = np.array([f.radius_m for f in circles], dtype=float)
        self._rect_n = np.array([f.centre_ne_m[0] for f in rects], dtype=float)
        self._rect_e = np.array([f.centre_ne_m[1] for f in rects], dtype=float)
        self._rect_un = np.cos(np.array([f.axis_rad for f in rects], dtype=float))
        self._rect_ue = np.sin(np.array([f.axis_rad for f in rects], dtype=float))
        self._rect_hl = np.array([f.half_length_m for f in rects], dtype=float)
        self._rect_hw = np.array([f.half_width_m for f in rects], dtype=float)
        w = self.walking
        self._walk_along0 = np.array([p.along0_m for p in w], dtype=float)
        self._walk_speed = np.array([p.speed_m_s for p in w], dtype=float)
        self._walk_lateral = np.array([p.lateral_m for p in w], dtype=float)
        self._walk_radius = np.array([p.radius_m for p in w], dtype=float)

    def walking_positions_ne_m(self, time_s: float, give_way_to_ne_m: np.ndarray | None = None) -> np.ndarray:
        """Where the walking pedestrians are at ``time_s``: (N, 2), walk NE (see :class:`WalkingPedestrian`).

        ``give_way_to_ne_m``: the VIP's position.  People walking past a person with a white cane
        step aside: within ``GIVE_WAY_RANGE_M`` ahead or behind they keep ``GIVE_WAY_GAP_M`` between
        centres, sideways along their leg, away from the VIP (fully when level with them).  Without
        it they walk their lanes blind (the old behaviour, which walked into a VIP drifting 0.3 m).
        """
        period = self.length_m + 2.0 * WALK_WRAP_MARGIN_M
        s = np.mod(self._walk_along0 + self._walk_speed * float(time_s) + WALK_WRAP_MARGIN_M, period) - WALK_WRAP_MARGIN_M
        k = np.clip(np.searchsorted(self._leg_along, s, side="right") - 1, 0, len(self.legs) - 1)
        ne = self._leg_start[k] + (s - self._leg_along[k])[:, None] * self._leg_u[k] + self._walk_lateral[:, None] * self._leg_r[k]
        if give_way_to_ne_m is None or not len(ne):
            return ne
        rel = ne - np.asarray(give_way_to_ne_m, float)[:2]
        ahead = np.sum(rel * self._leg_u[k], axis=1)
        side = np.sum(rel * self._leg_r[k], axis=1)
        near = np.clip(1.0 - np.abs(ahead) / GIVE_WAY_RANGE_M, 0.0, 1.0)
        want = np.where(side >= 0.0, 1.0, -1.0) * GIVE_WAY_GAP_M
        shift = np.where(np.abs(side) < GIVE_WAY_GAP_M, (want - side) * np.minimum(1.0, 2.0 * near), 0.0)
        return ne + shift[:, None] * self._leg_r[k]

    def _need_time(self, time_s: float | None) -> float:
        if time_s is None:
            if self.walking:
                raise ValueError("this scene has walking pedestrians: pass time_s (the walk's time, s) for the ground truth")
            return 0.0
        if not math.isfinite(time_s):
            raise ValueError(f"time_s must be finite, got {time_s!r}")
        return float(time_s)

    def obstacle_footprints(self, time_s: float | None = None, give_way_to_ne_m: np.ndarray | None = None) -> list[Footprint]:
        """Every obstacle's footprint in the walk's local NE frame (walking pedestrians: where they are at ``time_s``,
        stepped aside for a VIP at ``give_way_to_ne_m`` if given, see :meth:`walking_positions_ne_m`).

        Parked cars and barriers: their body's rectangle (rotated with their leg); tree trunks and
        pedestrians: circles; foliage: the disc where it hangs below the VIP's head, only if it does.
        """
        out = list(self._static_fp)
        if self.walking:
            ne = self.walking_positions_ne_m(self._need_time(time_s), give_way_to_ne_m)
            base = len(self.obstacles)
            for i in range(len(ne)):
                out.append(Footprint(base + int(i), "walking pedestrian", "walking person", "circle",
                                     (float(ne[i, 0]), float(ne[i, 1])), radius_m=float(self._walk_radius[i]), moving=True))
        return out

    def _distances(self, points: np.ndarray, time_s: float | None, give_way_to_ne_m: np.ndarray | None = None) -> np.ndarray:
        """(N, M): signed distance from each point to each footprint, in the order of ``obstacle_footprints``."""
        n, e = points[:, 0:1], points[:, 1:2]
        parts = []
        if len(self._circle_r):
            parts.append(np.hypot(self._circle_n - n, self._circle_e - e) - self._circle_r)
        if len(self._rect_n):
            dn, de = n - self._rect_n, e - self._rect_e
            x = np.abs(dn * self._rect_un + de * self._rect_ue) - self._rect_hl
            y = np.abs(de * self._rect_un - dn * self._rect_ue) - self._rect_hw
            parts.append(np.hypot(np.maximum(x, 0.0), np.maximum(y, 0.0)) + np.minimum(np.maximum(x, y), 0.0))
        if len(self._walk_radius):
            ne = self.walking_positions_ne_m(self._need_time(time_s), give_way_to_ne_m)
            parts.append(np.hypot(ne[:, 0] - n, ne[:, 1] - e) - self._walk_radius)
        if not parts:
            return np.zeros((len(points), 0))
        return parts[0] if len(parts) == 1 else np.concatenate(parts, axis=1)

    def clearance_m(self, vip_ne_m, body_radius_m: float | None = None, *, time_s: float | None = None):
        """Gap between the VIP's body and the nearest obstacle, metres; <= 0 when they touch (a collision).

        ``vip_ne_m``: (north, east) in the walk's local frame (an NED position's down is ignored), or
        an (N, 2|3) array of them (returns an array).  The body is a circle of ``body_radius_m``
        (default ``VIP_BODY_RADIUS_M``, the VIP model's 0.25 m).  ``time_s`` places the
        walking pedestrians (required when the scene has any).  ``inf`` when there is no obstacle.
        Every footprint at once with numpy: ~22 us a call for the default walk's ~30 footprints, ~55 us
        in the "crowded" scenario (~100, half of them walking).
        """
        radius = VIP_BODY_RADIUS_M if body_radius_m is None else float(body_radius_m)
        p = np.asarray(vip_ne_m, dtype=float)
        # one VIP: the walking pedestrians give way to them (an array of points is asked of a blind crowd)
        d = self._distances(p.reshape(-1, p.shape[-1])[:, :2], time_s, p[:2] if p.ndim == 1 else None)
        out = (d.min(axis=1) if d.shape[1] else np.full(len(d), np.inf)) - radius
        return float(out[0]) if p.ndim == 1 else out

    def nearest_obstacle(self, vip_ne_m, body_radius_m: float | None = None, *,
                         time_s: float | None = None) -> tuple[float, Footprint | None]:
        """(clearance_m, the footprint it is measured to) for one VIP position; (inf, None) with no obstacle.

        The same distances as :meth:`clearance_m` (the walking pedestrians give way to this VIP)."""
        radius = VIP_BODY_RADIUS_M if body_radius_m is None else float(body_radius_m)
        vip = np.asarray(vip_ne_m, dtype=float).reshape(-1)[:2]
        d = self._distances(vip.reshape(1, 2), time_s, vip)[0]
        if not len(d):
            return math.inf, None
        k = int(np.argmin(d))
        return float(d[k] - radius), self.obstacle_footprints(time_s, vip)[k]

    def counts(self) -> dict[str, int]:
        """How many obstacles of each kind the scene holds."""
        out: dict[str, int] = {}
        for o in self.obstacles:
            out[o.kind] = out.get(o.kind, 0) + 1
        if self.walking:
            out["walking pedestrian"] = len(self.walking)
        return out

    # --- the camera ------------------------------------------------------------------------
    def render(self, along_m: float, vip_ne_m: np.ndarray, drone_ned_m: np.ndarray, drone_yaw_rad: float,
               time_s: float) -> CameraFrame:
        """The camera frame of the leg at ``along_m`` for the given VIP and drone poses (walk NED)."""
        leg = self.leg_at(along_m)
        if leg.camera is None:
            leg.camera = SyntheticCamera(leg.world, self.camera_model, seed=int(self._rng.integers(1 << 30)))
        if self.walking:
            objects = list(leg.static_objects)
            ne = self.walking_positions_ne_m(time_s, np.asarray(vip_ne_m, float)[:2])
            for i in range(len(ne)):
                local = self._to_leg(leg.start_ne_m, leg.bearing_rad, ne[i])
                if self._in_view(leg, local):
                    w = self.walking[i]
                    objects.append(pedestrian(float(local[0]), float(local[1]), SHIRT_COLOURS[w.shirt], w.height_m, name="walking person"))
            leg.world.objects = objects
        vip_local = self._to_leg(leg.start_ne_m, leg.bearing_rad, vip_ne_m)
        drone_local = self._to_leg(leg.start_ne_m, leg.bearing_rad, drone_ned_m[:2])
        position = np.array([drone_local[0], drone_local[1], float(drone_ned_m[2])])
        yaw = drone_yaw_rad - leg.bearing_rad
        # The VIP walks the footpath's centre line in the leg frame; the route line is their path.
        return leg.camera.render(position, yaw, (float(vip_local[0]), float(vip_local[1])), 0.0, time_s)


# --- footprint geometry ------------------------------------------------------------------
def _reach(f: Footprint) -> float:
    return f.radius_m if f.shape == "circle" else math.hypot(f.half_length_m, f.half_width_m)


def _signed_distance(points: np.ndarray, shapes: list[Footprint]) -> np.ndarray:
    """(N,) signed distance from each point to the nearest of ``shapes``."""
    best = np.full(len(points), np.inf)
    for f in shapes:
        rel = points - np.asarray(f.centre_ne_m)
        if f.shape == "circle":
            d = np.hypot(rel[:, 0], rel[:, 1]) - f.radius_m
        else:
            c, s = math.cos(f.axis_rad), math.sin(f.axis_rad)
            x = np.abs(rel[:, 0] * c + rel[:, 1] * s) - f.half_length_m
            y = np.abs(-rel[:, 0] * s + rel[:, 1] * c) - f.half_width_m
            d = np.hypot(np.maximum(x, 0.0), np.maximum(y, 0.0)) + np.minimum(np.maximum(x, y), 0.0)
        best = np.minimum(best, d)
    return best


def _overlap(a: Footprint, b: Footprint, margin: float) -> bool:
    """Do two footprints come within ``margin`` of each other (exact for circles and rectangles)?"""
    if a.shape == "circle" and b.shape == "circle":
        return math.dist(a.centre_ne_m, b.centre_ne_m) < a.radius_m + b.radius_m + margin
    if a.shape == "circle" or b.shape == "circle":
        circle, rect = (a, b) if a.shape == "circle" else (b, a)
        return rect.distance_m(circle.centre_ne_m) < circle.radius_m + margin
    # Two rectangles: separating axes (their four edge normals), the gap inflated by the margin.
    d = np.subtract(b.centre_ne_m, a.centre_ne_m)
    axes = []
    for f in (a, b):
        u = np.array([math.cos(f.axis_rad), math.sin(f.axis_rad)])
        axes += [u, np.array([-u[1], u[0]])]
    for axis in axes:
        ra = sum(h * abs(float(np.dot(axis, v))) for h, v in ((a.half_length_m, axes[0]), (a.half_width_m, axes[1])))
        rb = sum(h * abs(float(np.dot(axis, v))) for h, v in ((b.half_length_m, axes[2]), (b.half_width_m, axes[3])))
        if abs(float(np.dot(d, axis))) >= ra + rb + margin:
            return False
    return True


def _drop_contained(shapes: list[Footprint]) -> list[Footprint]:
    """An object's shapes less those inside another of its shapes (a car's cabin, a person's legs and head)."""
    keep = []
    for i, s in enumerate(shapes):
        inside = False
        for j, o in enumerate(shapes):
            if i == j or (j > i and _same(s, o)):
                continue
            if _contains(o, s):
                inside = True
                break
        if not inside:
            keep.append(s)
    return keep  # in the primitives' order: a tree's trunk comes first


def _same(a: Footprint, b: Footprint) -> bool:
    return a.shape == b.shape and a.centre_ne_m == b.centre_ne_m and a.radius_m == b.radius_m and (
        a.half_length_m, a.half_width_m, a.axis_rad) == (b.half_length_m, b.half_width_m, b.axis_rad)


def _contains(outer: Footprint, inner: Footprint, tol: float = 1e-9) -> bool:
    if outer.shape == "circle":
        if inner.shape == "circle":
            return math.dist(outer.centre_ne_m, inner.centre_ne_m) + inner.radius_m <= outer.radius_m + tol
        return all(math.dist(outer.centre_ne_m, c) <= outer.radius_m + tol for c in inner.corners_ne_m())
    if inner.shape == "circle":
        return outer.distance_m(inner.centre_ne_m) <= -inner.radius_m + tol
    return all(outer.distance_m(c) <= tol for c in inner.corners_ne_m())
