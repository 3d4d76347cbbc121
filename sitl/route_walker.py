"""A simulated VIP who walks a planned route and follows the drone's cues.

Why a second walker (``sitl.walker`` scripts turns and stops for controller
tests): the guided walk needs a pedestrian who follows the *route* the
mission planner made, takes a new route when the drone re-plans, steps
aside when told "bear left/right" and stops when told to.  Positions are in
the local NED frame of the walk (metres, ``down`` = 0 on the ground).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RouteWalkerState:
    time_s: float
    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    heading_rad: float  # direction of the path here, 0 = north, clockwise positive
    along_m: float  # distance walked along the current path
    lateral_offset_m: float  # to the right of the path (a "bear right" cue moves it positive)
    finished: bool


class RouteWalker:
    """Walks a polyline at ``speed_m_s``; cues shift it sideways or stop it for a while."""

    def __init__(self, path_ne_m: np.ndarray, speed_m_s: float = 1.2, max_side_step_m: float = 0.8,
                 side_step_time_constant_s: float = 1.0) -> None:
        if not (math.isfinite(speed_m_s) and 0.1 <= speed_m_s <= 3.0):
            raise ValueError(f"walking speed must be within [0.1, 3] m/s, got {speed_m_s}")
        self.speed_m_s = float(speed_m_s)
        self.max_side_step_m = float(max_side_step_m)
        self.side_step_time_constant_s = float(side_step_time_constant_s)
        self.time_s = 0.0
        self._offset_m = 0.0
        self._offset_target_m = 0.0
        self._stopped_until_s = -math.inf
        self._last_position = None
        self.set_path(path_ne_m)

    def set_path(self, path_ne_m: np.ndarray) -> None:
        """Walk a new path from its start (a re-route starts where the VIP stands)."""
        path = np.asarray(path_ne_m, dtype=float)
        if path.ndim != 2 or path.shape[1] != 2 or len(path) < 2 or not np.all(np.isfinite(path)):
            raise ValueError("a path needs at least two finite (north, east) points")
        seg = np.diff(path, axis=0)
        lengths = np.hypot(seg[:, 0], seg[:, 1])
        keep = np.concatenate([[True], lengths > 1e-6])
        self._path = path[keep]
        seg = np.diff(self._path, axis=0)
        self._seg_len = np.hypot(seg[:, 0], seg[:, 1])
        self._cum = np.concatenate([[0.0], np.cumsum(self._seg_len)])
        self.length_m = float(self._cum[-1])
        self.along_m = 0.0

    # --- cues --------------------------------------------------------------------------
    def side_step(self, offset_m: float) -> None:
        """Move to ``offset_m`` right of the path (negative: left), within ``max_side_step_m``."""
        if math.isfinite(offset_m):
            self._offset_target_m = max(-self.max_side_step_m, min(self.max_side_step_m, offset_m))

    @property
    def side_step_target_m(self) -> float:
        """Where the VIP is heading sideways (right of the path), metres."""
        return self._offset_target_m

    def stop_for(self, seconds: float) -> None:
        if math.isfinite(seconds) and seconds > 0:
            self._stopped_until_s = max(self._stopped_until_s, self.time_s + seconds)

    @property
    def finished(self) -> bool:
        return self.along_m >= self.length_m - 1e-6

    # --- motion ------------------------------------------------------------------------
    def _point(self, along_m: float) -> tuple[np.ndarray, float]:
        i = int(np.searchsorted(self._cum, along_m, side="right")) - 1
        i = min(max(i, 0), len(self._seg_len) - 1)
        d = self._path[i + 1] - self._path[i]
        frac = (along_m - self._cum[i]) / self._seg_len[i]
        return self._path[i] + frac * d, math.atan2(d[1], d[0])

    def step(self, dt_s: float) -> RouteWalkerState:
        if not (math.isfinite(dt_s) and dt_s >= 0):
            raise ValueError(f"dt_s must be finite and >= 0, got {dt_s}")
        self.time_s += dt_s
        if self.time_s >= self._stopped_until_s and not self.finished:
            self.along_m = min(self.length_m, self.along_m + self.speed_m_s * dt_s)
        k = min(1.0, dt_s / self.side_step_time_constant_s) if dt_s > 0 else 0.0
        self._offset_m += k * (self._offset_target_m - self._offset_m)
        return self.state(dt_s)

    def state(self, dt_s: float = 0.0) -> RouteWalkerState:
        centre, heading = self._point(self.along_m)
        right = np.array([-math.sin(heading), math.cos(heading)])
        ne = centre + self._offset_m * right
        position = np.array([ne[0], ne[1], 0.0])
        if self._last_position is not None and dt_s > 0:
            velocity = (position - self._last_position) / dt_s
        else:
            moving = self.time_s >= self._stopped_until_s and not self.finished
            velocity = np.array([math.cos(heading), math.sin(heading), 0.0]) * (self.speed_m_s if moving else 0.0)
        if dt_s > 0:
            self._last_position = position
        return RouteWalkerState(self.time_s, position, velocity, heading, self.along_m, self._offset_m, self.finished)
