"""A simulated VIP who walks a planned route and follows the drone's cues.

Why a second walker (``sitl.walker`` scripts turns and stops for controller
tests): the guided walk needs a pedestrian who follows the *route* the
mission planner made, takes a new route when the drone re-plans, steps
aside when told "bear left/right" and stops when told to.  Positions are in
the local NED frame of the walk (metres, ``down`` = 0 on the ground).

Two ways to steer the walker:

* direct commands, acted on at once (:meth:`RouteWalker.side_step`,
  :meth:`RouteWalker.stop_for`): what the guided walk has always used;
* spoken cues, :meth:`RouteWalker.hear`: the walker understands a few words
  ("stop", "go on", "left", "right", "straight", "clear") and reacts
  ``reaction_s`` after hearing, as a person does.

A real person does not walk like a metronome either: ``WalkerImperfection``
adds a wandering pace, stops of their own and a slow sideways drift, all
from a seeded numpy Generator.  The default is the perfect walker (the
behaviour this module always had).
"""

from __future__ import annotations

import heapq
import itertools
import math
import re
from dataclasses import dataclass

import numpy as np

from perception.vip_model import VipModel

__all__ = ["CueReaction", "RouteWalker", "RouteWalkerState", "WalkerImperfection", "parse_cue"]


@dataclass(frozen=True)
class RouteWalkerState:
    time_s: float
    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    heading_rad: float  # direction of the path here, 0 = north, clockwise positive
    along_m: float  # distance walked along the current path
    lateral_offset_m: float  # to the right of the path (a "bear right" cue moves it positive); drift included
    finished: bool


@dataclass(frozen=True)
class WalkerImperfection:
    """How the simulated VIP departs from a perfect walker (units in the names; all zero = perfect).

    Pace: an Ornstein-Uhlenbeck variation of the speed about the nominal one,
    stationary std ``speed_sigma_m_s``, correlation time
    ``speed_time_constant_s``, clipped to +-``max_speed_change_m_s`` (and never
    below 0.1 m/s).  Stops of their own: a Poisson process of
    ``stops_per_min`` (per minute walked or stood), each lasting a uniform
    draw in ``stop_duration_s``.  Sideways drift: an OU process of the lateral
    offset, std ``drift_sigma_m``, correlation time ``drift_time_constant_s``,
    clipped to +-``max_drift_m``; it evolves only while walking (a person
    standing still does not wander off).

    Hearing (:meth:`RouteWalker.hear`): the reaction comes ``reaction_s``
    after the cue is heard; None takes :attr:`perception.vip_model.VipModel.t_react_s`
    (the paper's t_rea, "cue heard to the VIP reacting", 2.0 s; its other
    latency, t_detect, is the camera's frame-to-obstacle time, not the
    person's).  A side-step cue moves the target ``cue_side_step_m`` that way
    ("far left": twice that), a stop cue stops them for ``cue_stop_s`` unless
    a "go" cue comes first.  ``cue_miss_probability`` is the chance that an
    understood cue goes unheeded (noise, inattention).
    """

    speed_sigma_m_s: float = 0.0  # std of the pace's slow variation about the nominal speed (0: steady)
    speed_time_constant_s: float = 8.0  # how long a faster or slower pace lasts (OU correlation time)
    max_speed_change_m_s: float = 0.2  # the pace never strays further than this from the nominal speed
    stops_per_min: float = 0.0  # stops of the VIP's own (a phone, a shop window), per minute
    stop_duration_s: tuple[float, float] = (1.0, 3.0)  # each such stop lasts a uniform draw in this range
    drift_sigma_m: float = 0.0  # std of the slow sideways wander off the path's line while walking
    drift_time_constant_s: float = 10.0  # how long a wander to one side lasts (OU correlation time)
    max_drift_m: float = 0.8  # the wander stays within this of the line (a footpath's half width)
    reaction_s: float | None = None  # cue heard to reaction; None: VipModel.t_react_s (the paper's 2 s)
    cue_side_step_m: float = 0.4  # "Go left." moves the VIP this far that way ("far left": twice)
    cue_stop_s: float = 2.0  # "Stop!" stands the VIP still this long, unless a "go" cue comes first
    cue_miss_probability: float = 0.0  # the chance an understood cue goes unheeded (noise, inattention)

    def __post_init__(self) -> None:
        for name in ("speed_sigma_m_s", "max_speed_change_m_s", "stops_per_min", "drift_sigma_m", "max_drift_m",
                     "cue_side_step_m", "cue_stop_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"WalkerImperfection.{name} must be finite and >= 0, got {value!r}")
        for name in ("speed_time_constant_s", "drift_time_constant_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"WalkerImperfection.{name} must be finite and > 0, got {value!r}")
        lo, hi = self.stop_duration_s
        if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 <= lo <= hi):
            raise ValueError(f"stop_duration_s must be (low, high) with 0 <= low <= high, got {self.stop_duration_s!r}")
        if self.reaction_s is not None and not (math.isfinite(self.reaction_s) and self.reaction_s >= 0.0):
            raise ValueError(f"reaction_s must be finite and >= 0 (or None), got {self.reaction_s!r}")
        if not 0.0 <= self.cue_miss_probability <= 1.0:
            raise ValueError(f"cue_miss_probability must be in [0, 1], got {self.cue_miss_probability!r}")

    @property
    def perfect(self) -> bool:
        """True when pace, stops and drift are all off (hearing may still take its reaction time)."""
        return self.speed_sigma_m_s == 0.0 and self.stops_per_min == 0.0 and self.drift_sigma_m == 0.0

    @classmethod
    def typical(cls) -> WalkerImperfection:
        """A plausible guided VIP: pace +-0.2 m/s (std 0.1), a stop of 1-3 s every two minutes, 0.3 m drift (std)."""
        return cls(speed_sigma_m_s=0.1, max_speed_change_m_s=0.2, stops_per_min=0.5, stop_duration_s=(1.0, 3.0),
                   drift_sigma_m=0.3, drift_time_constant_s=10.0, max_drift_m=0.8)


@dataclass(frozen=True)
class CueReaction:
    """A cue the walker understood: heard at ``heard_s``, acted on at ``react_s`` (walker's clock)."""

    heard_s: float
    react_s: float
    text: str
    actions: tuple[str, ...]  # of "stop", "go", "left", "right", "far left", "far right", "centre"


# --- what the walker understands -------------------------------------------------------
# Route instructions ("in 12 m bear left onto King Street", "Head east on Schoolhill", "You have arrived"):
# the path the walker follows already makes the turn, so these are not side steps.
_ROUTE_CUE = re.compile(r"\b(onto|turn|head|arrive|arrived|destination|roundabout|exit)\b")
_STOP = re.compile(r"\b(stop|halt|wait|freeze)\b")
_GO = re.compile(r"\b(go|continue|walk on|carry on|keep going|resume|move on)\b")
# "on your left" / "to the right" describe where something is; they are not instructions.
_WHERE = re.compile(r"\b(on|to|at|from)\s+(your|the)\s+(far\s+)?(left|right)\b")
_DIRECTION = re.compile(r"\b(far\s+left|far\s+right|left|right|straight|clear|centre|center|middle)\b")


def parse_cue(text: str) -> tuple[str, ...]:
    """What a spoken cue asks of the walker: a tuple of "stop", "go", "left", "right", "far left",
    "far right", "centre"; empty when the walker does not understand it (or it is a route instruction).

    A stop in the cue wins over a "go" in the same cue ("Stop! Person 2 m ahead. Go left." stops, then
    steps left); the last direction word counts ("Edge of the path on your left: move right." -> right).
    """
    if not isinstance(text, str):
        return ()
    t = text.lower()
    if _ROUTE_CUE.search(t):
        return ()
    actions: list[str] = []
    if _STOP.search(t):
        actions.append("stop")
    elif _GO.search(t):
        actions.append("go")
    directions = _DIRECTION.findall(_WHERE.sub(" ", t))
    if directions:
        last = " ".join(directions[-1].split())
        actions.append("centre" if last in ("straight", "clear", "centre", "center", "middle") else last)
    return tuple(actions)


class RouteWalker:
    """Walks a polyline at ``speed_m_s``; cues shift it sideways or stop it for a while.

    ``imperfection`` (default: perfect) and ``seed`` make the walk human;
    ``vip`` supplies the reaction time to spoken cues when the imperfection
    does not set one.  With the defaults the walker moves exactly as it
    always did.
    """

    def __init__(self, path_ne_m: np.ndarray, speed_m_s: float = 1.2, max_side_step_m: float = 0.8,
                 side_step_time_constant_s: float = 1.0, *, imperfection: WalkerImperfection | None = None,
                 seed: int | None = 0, vip: VipModel | None = None, footpath_m: tuple[float, float] | None = None) -> None:
        if not (math.isfinite(speed_m_s) and 0.1 <= speed_m_s <= 3.0):
            raise ValueError(f"walking speed must be within [0.1, 3] m/s, got {speed_m_s}")
        self.speed_m_s = float(speed_m_s)
        self.max_side_step_m = float(max_side_step_m)
        if footpath_m is not None:
            left, right = (float(v) for v in footpath_m)
            if not (math.isfinite(left) and math.isfinite(right) and left <= 0.0 <= right):
                raise ValueError(f"footpath_m must be finite (left, right) offsets with the line between them, got {footpath_m!r}")
            footpath_m = (left, right)
        # (left, right) offsets of the line the body centre stays within (None: +-max_side_step_m for a cue's step,
        # the drift on its own): a VIP steps where they are told, as far as the footpath goes, and their cane keeps
        # them off the road and the verge
        self.footpath_m = footpath_m
        self.side_step_time_constant_s = float(side_step_time_constant_s)
        self.imperfection = imperfection if imperfection is not None else WalkerImperfection()
        imp = self.imperfection
        self.reaction_s = float(imp.reaction_s if imp.reaction_s is not None else (vip or VipModel()).t_react_s)
        # One stream per process, so that (say) the cues heard do not change the pace's noise.
        streams = np.random.SeedSequence(seed).spawn(4)
        self._rng_speed, self._rng_stops, self._rng_drift, self._rng_cues = (np.random.default_rng(s) for s in streams)
        self.time_s = 0.0
        self._offset_m = 0.0
        self._offset_target_m = 0.0
        self._stopped_until_s = -math.inf  # stop_for(): the direct command, as it always behaved
        self._cue_stop = (math.inf, -math.inf)  # (start, end) of a stop asked for by a cue
        self._own_stop = (math.inf, -math.inf)  # (start, end) of a stop of their own
        self._speed_dev_m_s = 0.0  # OU state: pace minus nominal
        self._drift_m = 0.0  # OU state: sideways drift
        self._pending: list[tuple[float, int, CueReaction]] = []
        self._counter = itertools.count()
        self.reactions: list[CueReaction] = []  # cues acted on, in order
        self._last_position: np.ndarray | None = None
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
        if len(self._path) < 2:
            raise ValueError("a path needs at least two distinct points")
        seg = np.diff(self._path, axis=0)
        self._seg_len = np.hypot(seg[:, 0], seg[:, 1])
        self._cum = np.concatenate([[0.0], np.cumsum(self._seg_len)])
        self.length_m = float(self._cum[-1])
        self.along_m = 0.0

    # --- cues --------------------------------------------------------------------------
    def side_step(self, offset_m: float) -> None:
        """Move to ``offset_m`` right of the path (negative: left), within ``max_side_step_m`` (or the footpath)."""
        if math.isfinite(offset_m):
            left, right = self._side_limits_m
            self._offset_target_m = max(left, min(right, offset_m))

    @property
    def _side_limits_m(self) -> tuple[float, float]:
        return self.footpath_m if self.footpath_m is not None else (-self.max_side_step_m, self.max_side_step_m)

    @property
    def side_step_target_m(self) -> float:
        """Where the VIP is heading sideways (right of the path), metres."""
        return self._offset_target_m

    def stop_for(self, seconds: float) -> None:
        if math.isfinite(seconds) and seconds > 0:
            self._stopped_until_s = max(self._stopped_until_s, self.time_s + seconds)

    def hear(self, text: str, *, now_s: float | None = None) -> tuple[str, ...]:
        """Hear a spoken cue at ``now_s`` (walker's clock, default :attr:`time_s`); react ``reaction_s`` later.

        Returns what the walker will do (see :func:`parse_cue`); empty when it
        did not understand the cue, or missed it (``cue_miss_probability``),
        and then nothing happens.  "stop" stands them still for
        ``cue_stop_s`` (a later "stop" prolongs it), "go" ends a cue's stop
        (not :meth:`stop_for`'s, nor a stop of their own), "left"/"right" move
        the side-step target by ``cue_side_step_m`` (capped at
        ``max_side_step_m``, or at the footpath's edge when ``footpath_m`` is given),
        "centre" brings it back to the path's line.
        """
        actions = parse_cue(text)
        if not actions:
            return ()
        if self.imperfection.cue_miss_probability > 0.0 and self._rng_cues.random() < self.imperfection.cue_miss_probability:
            return ()
        heard = self.time_s if now_s is None else float(now_s)
        if not math.isfinite(heard):
            raise ValueError(f"now_s must be finite, got {now_s!r}")
        reaction = CueReaction(heard, heard + self.reaction_s, text, actions)
        heapq.heappush(self._pending, (reaction.react_s, next(self._counter), reaction))
        return actions

    @property
    def pending_reactions(self) -> tuple[CueReaction, ...]:
        """Cues heard and not yet acted on, soonest first."""
        return tuple(r for _, _, r in sorted(self._pending))

    def _react(self, reaction: CueReaction) -> None:
        imp, t = self.imperfection, reaction.react_s
        for action in reaction.actions:
            if action == "stop":
                start, end = self._cue_stop
                if end > t:  # already stopped by a cue: stand a while longer
                    self._cue_stop = (min(start, t), max(end, t + imp.cue_stop_s))
                else:
                    self._cue_stop = (t, t + imp.cue_stop_s)
            elif action == "go":
                start, end = self._cue_stop
                if end > t:
                    self._cue_stop = (start, t) if start < t else (math.inf, -math.inf)
            elif action in ("left", "right", "far left", "far right"):
                step = imp.cue_side_step_m * (2.0 if action.startswith("far") else 1.0)
                self.side_step(self._offset_target_m + (step if action.endswith("right") else -step))
            elif action == "centre":
                self.side_step(0.0)
        self.reactions.append(reaction)

    @property
    def finished(self) -> bool:
        return self.along_m >= self.length_m - 1e-6

    @property
    def current_speed_m_s(self) -> float:
        """The pace the walker keeps now when walking (nominal plus the imperfect variation)."""
        imp = self.imperfection
        dev = max(-imp.max_speed_change_m_s, min(imp.max_speed_change_m_s, self._speed_dev_m_s))
        return max(0.1, self.speed_m_s + dev)

    @property
    def stopped(self) -> bool:
        """Standing still now (a direct stop, a cue's stop or one of their own)."""
        t = self.time_s
        return t < self._stopped_until_s or any(a <= t < b for a, b in (self._cue_stop, self._own_stop))

    # --- motion ------------------------------------------------------------------------
    def _point(self, along_m: float) -> tuple[np.ndarray, float]:
        i = int(np.searchsorted(self._cum, along_m, side="right")) - 1
        i = min(max(i, 0), len(self._seg_len) - 1)
        d = self._path[i + 1] - self._path[i]
        frac = (along_m - self._cum[i]) / self._seg_len[i]
        return self._path[i] + frac * d, math.atan2(d[1], d[0])

    def _stopped_time(self, a: float, b: float) -> float:
        """How long of [a, b] the cue's stop and the walker's own stop cover (their union)."""
        spans = sorted((max(a, s), min(b, e)) for s, e in (self._cue_stop, self._own_stop))
        total, reach = 0.0, a
        for s, e in spans:
            s = max(s, reach)
            if e > s:
                total += e - s
                reach = e
        return total

    def _advance(self, a: float, b: float, speed: float, dt: float | None = None) -> float:
        """Walk from time a to b (no cue reaction inside; ``dt``: b - a as the caller has it); returns the time spent walking."""
        dt = b - a if dt is None else dt
        # stop_for() keeps its old meaning: a step ending before the stop's end is spent standing.
        walking = 0.0 if b < self._stopped_until_s or self.finished else dt - self._stopped_time(a, b)
        if walking > 0.0:
            self.along_m = min(self.length_m, self.along_m + speed * walking)
        k = min(1.0, dt / self.side_step_time_constant_s) if dt > 0 else 0.0
        self._offset_m += k * (self._offset_target_m - self._offset_m)
        return walking

    def step(self, dt_s: float) -> RouteWalkerState:
        if not (math.isfinite(dt_s) and dt_s >= 0):
            raise ValueError(f"dt_s must be finite and >= 0, got {dt_s}")
        imp = self.imperfection
        t0 = self.time_s
        t1 = t0 + dt_s
        if imp.speed_sigma_m_s > 0.0 and dt_s > 0.0:  # exact OU step of the pace
            decay = math.exp(-dt_s / imp.speed_time_constant_s)
            self._speed_dev_m_s = (self._speed_dev_m_s * decay
                                   + imp.speed_sigma_m_s * math.sqrt(1.0 - decay * decay) * float(self._rng_speed.standard_normal()))
            self._speed_dev_m_s = max(-imp.max_speed_change_m_s, min(imp.max_speed_change_m_s, self._speed_dev_m_s))
        speed = self.current_speed_m_s
        # Split the step at each reaction due within it: the reaction takes effect exactly then.
        walking, t = 0.0, t0
        while self._pending and self._pending[0][0] <= t1:
            due, _, reaction = heapq.heappop(self._pending)
            if due > t:
                walking += self._advance(t, due, speed)
                t = due
            self.time_s = t
            self._react(reaction)
        walking += self._advance(t, t1, speed, dt_s if t == t0 else None)
        self.time_s = t1
        if imp.drift_sigma_m > 0.0 and dt_s > 0.0:  # exact OU step of the drift, over the time spent walking
            decay = math.exp(-walking / imp.drift_time_constant_s)
            noise = float(self._rng_drift.standard_normal())  # drawn every step: the stream does not depend on stops
            self._drift_m = self._drift_m * decay + imp.drift_sigma_m * math.sqrt(max(0.0, 1.0 - decay * decay)) * noise
            self._drift_m = max(-imp.max_drift_m, min(imp.max_drift_m, self._drift_m))
        if imp.stops_per_min > 0.0 and dt_s > 0.0:  # a stop of their own begins at the end of this step
            u, duration = float(self._rng_stops.random()), float(self._rng_stops.uniform(*imp.stop_duration_s))
            if not (self._own_stop[0] <= t1 < self._own_stop[1]) and u < -math.expm1(-imp.stops_per_min * dt_s / 60.0):
                self._own_stop = (t1, t1 + duration)
        return self.state(dt_s)

    def state(self, dt_s: float = 0.0) -> RouteWalkerState:
        centre, heading = self._point(self.along_m)
        right = np.array([-math.sin(heading), math.cos(heading)])
        lateral = self._offset_m + self._drift_m
        if self.footpath_m is not None:
            lateral = max(self.footpath_m[0], min(self.footpath_m[1], lateral))
        ne = centre + lateral * right
        position = np.array([ne[0], ne[1], 0.0])
        if self._last_position is not None and dt_s > 0:
            velocity = (position - self._last_position) / dt_s
        else:
            moving = not self.stopped and not self.finished
            velocity = np.array([math.cos(heading), math.sin(heading), 0.0]) * (self.current_speed_m_s if moving else 0.0)
        if dt_s > 0:
            self._last_position = position
        return RouteWalkerState(self.time_s, position, velocity, heading, self.along_m, lateral, self.finished)
