"""The street the synthetic camera sees along a planned route.

Why legs: ``sitl.world`` builds exact, fast-to-render streets that run
north.  A route is a chain of straight legs, so each leg becomes one such
street in its own frame (origin at the leg's start, "north" along the leg),
with seeded parked cars, trees and pedestrians beside the footpath, and
barriers where the way is closed.  The camera renders the leg the VIP is on,
with the drone's and the VIP's poses rotated into that leg's frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from perception.camera import CameraModel
from sitl.camera import CameraFrame, SyntheticCamera
from sitl.world import CAR_COLOURS, SHIRT_COLOURS, StreetLayout, World, barrier, parked_car, pedestrian, street, tree

LAYOUT = StreetLayout(road_east_min_m=-8.0, kerb_east_m=-2.0, footpath_east_max_m=2.5)


@dataclass
class _Leg:
    start_ne_m: np.ndarray
    bearing_rad: float
    length_m: float
    along_start_m: float
    world: World
    camera: SyntheticCamera | None = None


class RouteScene:
    """Legs of a route as renderable streets; ``closures_ne_m`` are blocked points (local NE)."""

    def __init__(self, path_ne_m: np.ndarray, camera: CameraModel | None = None, seed: int = 0,
                 closures_ne_m: list[tuple[float, float]] | None = None, min_leg_m: float = 8.0,
                 obstacles_per_100_m: float = 6.0) -> None:
        self.camera_model = camera or CameraModel()
        self._rng = np.random.default_rng(seed)
        self.closures = [np.asarray(c, dtype=float) for c in (closures_ne_m or [])]
        self.obstacles_per_100_m = obstacles_per_100_m
        self.legs = self._make_legs(np.asarray(path_ne_m, dtype=float), min_leg_m)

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
            legs.append(_Leg(a.copy(), bearing, length, along, self._street_for(a, bearing, length)))
            along += length
        return legs

    def _to_leg(self, leg_start: np.ndarray, bearing: float, ne: np.ndarray) -> np.ndarray:
        c, s = math.cos(bearing), math.sin(bearing)
        d = np.asarray(ne, dtype=float)[:2] - leg_start
        return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])

    def _street_for(self, start: np.ndarray, bearing: float, length: float) -> World:
        world = street(LAYOUT, north_min_m=-30.0, north_max_m=length + 40.0)
        rng = self._rng
        n_obstacles = int(rng.poisson(self.obstacles_per_100_m * length / 100.0))
        for _ in range(n_obstacles):
            north = float(rng.uniform(5.0, max(6.0, length + 20.0)))
            kind = rng.choice(["car", "tree", "pedestrian"], p=[0.5, 0.3, 0.2])
            if kind == "car":
                world.add(parked_car(north, float(rng.uniform(-4.6, -3.4)), CAR_COLOURS[int(rng.integers(len(CAR_COLOURS)))]))
            elif kind == "tree":
                world.add(tree(north, float(rng.uniform(2.8, 3.6)), overhang_east_m=float(rng.uniform(0.0, 1.6)), canopy_bottom_m=2.3))
            else:
                world.add(pedestrian(north, float(rng.uniform(-1.2, 2.0)), SHIRT_COLOURS[int(rng.integers(len(SHIRT_COLOURS)))]))
        for closure in self.closures:
            local = self._to_leg(start, bearing, closure)
            if -5.0 <= local[1] <= 5.0 and 0.0 <= local[0] <= length:
                world.add(barrier(float(local[0]), LAYOUT.road_east_min_m, LAYOUT.kerb_east_m + 0.1, "closure road"))
                world.add(barrier(float(local[0]) + 0.2, LAYOUT.kerb_east_m - 0.05, LAYOUT.footpath_east_max_m + 4.0, "closure footpath"))
        return world

    def leg_at(self, along_m: float) -> _Leg:
        for leg in self.legs:
            if along_m < leg.along_start_m + leg.length_m:
                return leg
        return self.legs[-1]

    def render(self, along_m: float, vip_ne_m: np.ndarray, drone_ned_m: np.ndarray, drone_yaw_rad: float,
               time_s: float) -> CameraFrame:
        """The camera frame of the leg at ``along_m`` for the given VIP and drone poses (walk NED)."""
        leg = self.leg_at(along_m)
        if leg.camera is None:
            leg.camera = SyntheticCamera(leg.world, self.camera_model, seed=int(self._rng.integers(1 << 30)))
        vip_local = self._to_leg(leg.start_ne_m, leg.bearing_rad, vip_ne_m)
        drone_local = self._to_leg(leg.start_ne_m, leg.bearing_rad, drone_ned_m[:2])
        position = np.array([drone_local[0], drone_local[1], float(drone_ned_m[2])])
        yaw = drone_yaw_rad - leg.bearing_rad
        # The VIP walks the footpath's centre line in the leg frame; the route line is their path.
        return leg.camera.render(position, yaw, (float(vip_local[0]), float(vip_local[1])), 0.0, time_s)
