"""Turn-by-turn cues from the OSM street names, and where the VIP is along the route.

Why cues are computed from the route's real shape: the heading change at a
junction is the angle between the last metres of one way and the first
metres of the next, which for curved OSM ways can differ a lot from the
node-to-node direction.  A cue is placed wherever the walker must act:
a turn sharper than a threshold, or a change of street while going straight.
A cue onto steps says so ("continue straight; steps ahead"); the steps,
crossings and kerbs themselves are announced by :mod:`mission.route_features`,
and :class:`RouteTracker` reports the next one with the next cue.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import LineString, Point

from flightstack.local_frame import LocalFrame
from mission.errors import InvalidCoordinateError
from mission.geodesy import WGS84, check_lat_lon, signed_turn_deg
from mission.route_features import PASSED_M, RouteFeature, route_features
from mission.routing import Route, RouteLeg

UNNAMED_WAY = {
    "footway": "the footway",
    "pedestrian": "the pedestrian street",
    "path": "the path",
    "steps": "the steps",
    "service": "the service road",
    "living_street": "the living street",
    "track": "the track",
}
COMPASS = ("north", "north-east", "east", "south-east", "south", "south-west", "west", "north-west")


def way_label(leg: RouteLeg) -> str:
    """What to call a way in a cue: its OSM name, else its kind ("the footway", "the steps")."""
    if leg.name:
        return leg.name
    return UNNAMED_WAY.get(leg.highway, "the unnamed way" if leg.highway not in ("residential", "unclassified") else "the unnamed street")


def turn_word(turn_deg: float, straight_threshold_deg: float) -> str:
    """Words for a heading change (positive = right)."""
    size = abs(turn_deg)
    side = "right" if turn_deg > 0 else "left"
    if size <= straight_threshold_deg:
        return "continue straight"
    if size <= 60.0:
        return f"bear {side}"
    if size <= 135.0:
        return f"turn {side}"
    return f"turn sharp {side}"


def _leg_bearings(leg: RouteLeg) -> tuple[float, float] | None:
    lat, lon = leg.latitudes_deg, leg.longitudes_deg
    if len(lat) < 2:
        return None
    az, _, dist = WGS84.inv(lon[:-1], lat[:-1], lon[1:], lat[1:])
    az, dist = np.atleast_1d(az), np.atleast_1d(dist)
    moving = np.nonzero(dist > 0.05)[0]
    if len(moving) == 0:
        return None
    return float(az[moving[0]]) % 360.0, float(az[moving[-1]]) % 360.0


@dataclass(frozen=True)
class Cue:
    """One instruction, placed ``along_m`` metres from the route's start."""

    along_m: float
    turn_deg: float
    action: str
    onto: str
    latitude_deg: float
    longitude_deg: float
    onto_steps: bool = False
    """The way the cue leads onto is a flight of steps (``highway=steps``)."""

    def text(self, distance_m: float | None = None) -> str:
        """The spoken cue, e.g. "in 20 m turn left onto King Street", "continue straight; steps ahead"."""
        if self.action == "arrive":
            core = "arrive at the destination"
        elif self.action.startswith("head"):
            core = f"{self.action} on {self.onto}"
        elif self.onto_steps:
            core = (f"{self.action}; steps ahead" if self.onto == UNNAMED_WAY["steps"]
                    else f"{self.action} onto {self.onto}; steps ahead")
        else:
            core = f"{self.action} onto {self.onto}"
        if distance_m is None or distance_m < 1.0 or self.action.startswith("head"):
            return core[0].upper() + core[1:]
        return f"in {distance_m:.0f} m {core}"


def turn_by_turn(route: Route, straight_threshold_deg: float = 30.0) -> list[Cue]:
    """Cues for a route: "head <compass> on <street>", one per turn or change of street, then "arrive"."""
    if not (0.0 <= straight_threshold_deg < 180.0):
        raise InvalidCoordinateError(f"straight threshold must be in [0, 180) degrees, got {straight_threshold_deg}")
    cues: list[Cue] = []
    legs = [leg for leg in route.legs if _leg_bearings(leg) is not None]
    if not legs:  # start and destination (almost) coincide
        if route.legs:
            leg = route.legs[-1]
            cues.append(Cue(route.length_m, 0.0, "arrive", "", float(leg.latitudes_deg[-1]), float(leg.longitudes_deg[-1])))
        return cues
    first_bearing = _leg_bearings(legs[0])[0]
    compass = COMPASS[int(((first_bearing + 22.5) % 360.0) // 45.0)]
    cues.append(Cue(0.0, 0.0, f"head {compass}", way_label(legs[0]), float(legs[0].latitudes_deg[0]), float(legs[0].longitudes_deg[0])))
    along = 0.0
    previous = None
    for leg in route.legs:
        bearings = _leg_bearings(leg)
        if bearings is not None and previous is not None:
            turn = signed_turn_deg(_leg_bearings(previous)[1], bearings[0])
            same_way = way_label(previous) == way_label(leg)
            if not (abs(turn) <= straight_threshold_deg and (same_way or way_label(leg).startswith("the unnamed"))):
                cues.append(Cue(along, turn, turn_word(turn, straight_threshold_deg), way_label(leg),
                                float(leg.latitudes_deg[0]), float(leg.longitudes_deg[0]), onto_steps=leg.highway == "steps"))
        if bearings is not None:
            previous = leg
        along += leg.length_m
    cues.append(Cue(along, 0.0, "arrive", "", float(legs[-1].latitudes_deg[-1]), float(legs[-1].longitudes_deg[-1])))
    return cues


def count_turns(cues: list[Cue]) -> int:
    """Turns the walker makes (cues that change heading, not "continue straight", "head", "arrive")."""
    return sum(1 for c in cues if c.action.startswith(("turn", "bear")))


@dataclass(frozen=True)
class Progress:
    """Where a position is relative to the route.

    along_track_m: distance from the route's start to the closest point on it.
    cross_track_m: distance from the route, positive when right of the direction of travel.
    remaining_m: distance left to the destination along the route.
    next_cue: the next cue ahead (None once past the last one), ``distance_to_next_cue_m`` away.
    next_feature: the next step, crossing or kerb ahead (:mod:`mission.route_features`; None when
    there is none), ``distance_to_next_feature_m`` to where it begins (0 once there; inf when none).
    """

    along_track_m: float
    cross_track_m: float
    remaining_m: float
    next_cue: Cue | None
    distance_to_next_cue_m: float
    next_feature: RouteFeature | None = None
    distance_to_next_feature_m: float = math.inf

    def announcement(self) -> str:
        if self.next_cue is None:
            return "You have arrived"
        return self.next_cue.text(self.distance_to_next_cue_m)

    def feature_announcement(self) -> str | None:
        """The next feature as it would be announced from here ("Steps in 8 m"), None when there is none."""
        if self.next_feature is None:
            return None
        return self.next_feature.text(self.distance_to_next_feature_m)


class RouteTracker:
    """Measures a live position against a route (in a local metric frame about the route's start).

    ``features``: the route's steps, crossings and kerbs (default :func:`mission.route_features.route_features`);
    :meth:`mission.cue_policy.CueScheduler.route_cues` says when to announce them.
    """

    def __init__(self, route: Route, cues: list[Cue] | None = None, features: list[RouteFeature] | None = None) -> None:
        lat, lon = route.latitudes_deg, route.longitudes_deg
        if len(lat) < 2:
            raise InvalidCoordinateError("cannot track progress on an empty route")
        self.route = route
        self.cues = cues if cues is not None else turn_by_turn(route)
        self.features = sorted(features if features is not None else route_features(route), key=lambda f: f.along_m)
        self.frame = LocalFrame(float(lat[0]), float(lon[0]), 0.0)
        enu = self.frame.to_enu(lat, lon)[:, :2]
        self._line = LineString(enu)
        self._enu = enu
        self._scale = route.length_m / self._line.length if self._line.length > 0 else 1.0
        """local-plane metres to route metres (the route's length is geodesic)."""

    def progress(self, latitude_deg: float, longitude_deg: float) -> Progress:
        """Along-track and cross-track distance of a position, and the next cue ahead of it."""
        check_lat_lon(latitude_deg, longitude_deg, "position")
        east, north, _ = self.frame.to_enu(latitude_deg, longitude_deg)
        point = Point(float(east), float(north))
        along_plane = float(self._line.project(point))
        distance = float(shapely.distance(self._line, point))
        # side: sign of the cross product of the local segment direction and the offset
        seg_index = int(np.searchsorted(np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(self._enu, axis=0).T))]), along_plane, side="right")) - 1
        seg_index = min(max(seg_index, 0), len(self._enu) - 2)
        a, b = self._enu[seg_index], self._enu[seg_index + 1]
        nearest = self._line.interpolate(along_plane)
        cross = (b[0] - a[0]) * (point.y - nearest.y) - (b[1] - a[1]) * (point.x - nearest.x)
        cross_track = -distance if cross > 0 else distance  # left of travel is a positive cross product
        along = along_plane * self._scale
        remaining = max(0.0, self.route.length_m - along)
        ahead = [c for c in self.cues if c.along_m > along + 0.5 or (c.action == "arrive" and remaining > 0.5)]
        next_cue = ahead[0] if ahead else None
        to_cue = max(0.0, next_cue.along_m - along) if next_cue is not None else math.inf
        # a feature stays "next" until the VIP is past its start (on the steps: still the steps)
        next_feature = next((f for f in self.features if f.along_m >= along - PASSED_M), None)
        to_feature = max(0.0, next_feature.along_m - along) if next_feature is not None else math.inf
        return Progress(along, cross_track, remaining, next_cue, to_cue, next_feature, to_feature)
