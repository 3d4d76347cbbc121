"""A re-plan round a closure the camera saw: close the way ahead, lead the VIP back to the last corner, plan on.

Why not "plan from where the VIP stands": the map closes whole edges, the
VIP's own included (the closure is on it, a few metres ahead), so a plan from
their position snaps them onto some other street, maybe across a road.  A
person guided round a closure turns back to the intersection they came
through and takes another way from there, so the new route starts at that
corner and the way back to it (``lead_in``) is walked first.  When that corner
is cut off too, the plan starts where the VIP stands (the planner snaps them
onto the nearest open way).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from flightstack.local_frame import LocalFrame
from mission.errors import MissionError
from mission.routing import Route, RoutePlanner

__all__ = ["CLOSURE_AHEAD_M", "CLOSURE_RADIUS_M", "ReplanResult", "replan_round_closure"]

#: The closure is taken this far ahead of the VIP along the route: inside the camera's danger distance.
CLOSURE_AHEAD_M = 4.0
#: Edges passing this close to the closure point are shut (the width of a street and its footpaths).
CLOSURE_RADIUS_M = 4.0


@dataclass(frozen=True)
class ReplanResult:
    """The new route, the way back to its start, and what was closed."""

    route: Route
    lead_in_latlon: list[tuple[float, float]]  # from the VIP to the new route's start; empty: it starts at the VIP
    lead_in_m: float
    blocked_edges: int
    closure_latlon: tuple[float, float]


def _polyline_m(frame: LocalFrame, lats: np.ndarray, lons: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    ned = np.asarray(frame.to_ned(lats, lons), float).reshape(-1, 3)[:, :2]
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(ned, axis=0).T))]) if len(ned) > 1 else np.zeros(len(ned))
    return ned, cum


def _point_at(ned: np.ndarray, cum: np.ndarray, along_m: float) -> np.ndarray:
    along = min(max(along_m, 0.0), float(cum[-1]))
    i = min(int(np.searchsorted(cum, along, side="right")) - 1, len(cum) - 2)
    i = max(i, 0)
    seg = cum[i + 1] - cum[i]
    f = 0.0 if seg <= 1e-9 else (along - cum[i]) / seg
    return ned[i] + f * (ned[i + 1] - ned[i])


def _along_of(ned: np.ndarray, cum: np.ndarray, point: np.ndarray) -> float:
    """Where ``point`` projects onto the polyline (metres along it)."""
    best, best_d = 0.0, math.inf
    for i in range(len(ned) - 1):
        a, b = ned[i], ned[i + 1]
        ab = b - a
        L2 = float(ab @ ab)
        f = 0.0 if L2 <= 1e-12 else float(np.clip((point - a) @ ab / L2, 0.0, 1.0))
        d = float(np.hypot(*(a + f * ab - point)))
        if d < best_d:
            best_d, best = d, float(cum[i] + f * math.sqrt(L2))
    return best


def replan_round_closure(planner: RoutePlanner, route: Route, vip_latlon: tuple[float, float], along_track_m: float | None,
                         destination: tuple[float, float]) -> ReplanResult:
    """Close the way ``CLOSURE_AHEAD_M`` ahead of the VIP on ``route`` and plan from the corner behind them.

    Raises :class:`mission.errors.MissionError` when no route reaches the destination any more.
    """
    lat, lon = vip_latlon
    frame = LocalFrame(lat, lon, 0.0)
    ned, cum = _polyline_m(frame, route.latitudes_deg, route.longitudes_deg)
    if len(ned) < 2:
        raise MissionError("the current route has no geometry to close")
    here = np.zeros(2)
    along = float(along_track_m) if along_track_m is not None and math.isfinite(along_track_m) else _along_of(ned, cum, here)
    ahead = _point_at(ned, cum, along + CLOSURE_AHEAD_M)
    c_lat, c_lon, _ = frame.from_ned(float(ahead[0]), float(ahead[1]), 0.0)
    closure = (float(c_lat), float(c_lon))
    blocked = planner.block_near(closure[0], closure[1], CLOSURE_RADIUS_M)
    # the corner the VIP came through: the tail of the leg they are on
    done, corner = 0.0, None
    for leg in route.legs:
        if along <= done + leg.length_m:
            corner = leg.from_node
            break
        done += leg.length_m
    net = planner.network
    node = net.node_index.get(corner) if corner is not None else None
    if node is not None:
        corner_latlon = (float(net.node_lat[node]), float(net.node_lon[node]))
        try:
            new_route = planner.route(corner_latlon, destination)
        except MissionError:
            new_route = None
        if new_route is not None:
            corner_ne = np.asarray(frame.to_ned(*corner_latlon), float)[:2]
            behind = ned[cum < along]
            if len(behind):
                k = int(np.argmin(np.hypot(*(behind - corner_ne).T)))
                back = np.vstack([here, behind[k:][::-1], corner_ne])
            else:
                back = np.vstack([here, corner_ne])
            lead_in_m = float(np.sum(np.hypot(*np.diff(back, axis=0).T)))
            points = [frame.from_ned(float(n), float(e), 0.0)[:2] for n, e in back]
            return ReplanResult(new_route, [(float(a), float(b)) for a, b in points], lead_in_m, len(blocked), closure)
    new_route = planner.route((lat, lon), destination)  # MissionError when nothing is left
    return ReplanResult(new_route, [], 0.0, len(blocked), closure)
