"""Which cues the VIP hears, and when: priorities, de-duplication, lead distances.

Why a policy of its own: the perception loop decides twice a second and the
route tracker at every step, but a person cannot listen to a cue per
decision.  The guided walk said "car 2.8 m ahead" four times in 2 s; a
visually impaired walker who hears the same sentence again has to wonder
whether it is a second car.  So a warning is spoken again only when it is
news: another object, another way round it, a higher level, markedly nearer,
or a long time since it was said.  Route cues are the opposite problem: they
must come *before* the VIP reaches the turn (a lead distance that leaves time
to hear and act), and once more when it is time to act.

Nothing here reads a clock: every call gets the time, so the policy runs in
simulated time in the tests exactly as on the drone.
"""

from __future__ import annotations

import enum
import itertools
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Protocol

from perception.types import SAME_OBSTACLE_M, Level, LocalDecision, ObstacleAssessment

__all__ = ["CuePriority", "CueScheduler", "RouteCueLike", "RouteFeatureLike", "RouteProgressLike", "SpokenCue", "by_priority"]


class CuePriority(enum.IntEnum):
    """How urgent a cue is; a speaker interrupts lower priorities for CRITICAL (higher value = more urgent)."""

    INFO = 0
    TURN = 1
    WARNING = 2
    CRITICAL = 3


@dataclass(frozen=True)
class SpokenCue:
    """One sentence to say now. ``key`` names what it is about (the de-duplication identity), for logs and tests."""

    text: str
    priority: CuePriority
    key: str
    time_s: float

    def __post_init__(self) -> None:
        if not self.text.strip():
            raise ValueError("a spoken cue needs text")


class RouteFeatureLike(Protocol):
    """What the scheduler reads of something on the route the VIP must know about before reaching it: steps,
    a crossing, a kerb (:class:`mission.route_features.RouteFeature` has it; a protocol for the reason
    :class:`RouteProgressLike` is one).

    ``along_m`` is measured along the route like :attr:`mission.cues.Cue.along_m`; ``text(distance)`` is the
    first announcement ("Steps down in 10 m, 12 steps"; "... ahead" without a distance), ``final_text()`` the
    second, just before it ("Steps down now"; None: announced once).
    """

    @property
    def along_m(self) -> float: ...

    @property
    def kind(self) -> str: ...

    def text(self, distance_m: float | None = None) -> str: ...

    def final_text(self) -> str | None: ...


class RouteCueLike(Protocol):
    """What the scheduler reads of a route cue (:class:`mission.cues.Cue` has it)."""

    @property
    def along_m(self) -> float: ...

    @property
    def action(self) -> str: ...

    @property
    def onto(self) -> str: ...

    def text(self, distance_m: float | None = None) -> str: ...


class RouteProgressLike(Protocol):
    """What the scheduler and the manager read of route progress (:class:`mission.cues.Progress` has it).

    A protocol, not the class: importing ``mission.cues`` loads osmnx (about 3 s),
    and the decision core must stay cheap to import and to test.
    """

    @property
    def along_track_m(self) -> float: ...

    @property
    def remaining_m(self) -> float: ...

    @property
    def next_cue(self) -> RouteCueLike | None: ...

    @property
    def distance_to_next_cue_m(self) -> float: ...


_LEVEL_RANK = {Level.CLEAR: 0, Level.WARNING: 1, Level.DANGER: 2}


@dataclass
class _Said:
    """What was last said about one hazard, and when it was last seen."""

    level_rank: int
    distance_m: float
    advice: str | None
    said_s: float
    seen_s: float
    ground_ne_m: tuple[float, float] | None = None  # where it was last seen (untracked obstacles: its identity)


def _finite(*values: float) -> bool:
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in values)


#: "straight" with the way's gap this far off the VIP's line (0.1 rad: 0.4 m at 4 m) is said as "slightly left/right":
#: the centre partition is wide at a distance, and its free gap may pass beside what stands on the line
BEAR_MIN_RAD = 0.1


def _advice(decision: LocalDecision) -> str | None:
    """The local planner's way round (``left``, ``straight``, ``right``...), None when no way is free."""
    heading = decision.heading
    if heading is None:
        return None
    if heading.name == "straight" and decision.passing is not None and decision.passing.side:
        # straight on past something in the VIP's lane: a step its way round, however small the angle
        return "slightly right" if decision.passing.side > 0 else "slightly left"
    if heading.name == "straight" and _finite(heading.angle_rad) and abs(heading.angle_rad) >= BEAR_MIN_RAD:
        return "slightly right" if heading.angle_rad > 0 else "slightly left"
    return heading.name


def _advice_text(advice: str | None) -> str:
    if advice is None:
        return " No way past."
    if advice == "straight":
        return ""
    return f" Go {advice}."


class CueScheduler:
    """Decides which cues to speak at each step; keeps only what it said and when.

    Arguments (units in the names): ``lead_m`` and ``final_m``, the distances
    before a turn or a route feature at which it is announced ("in 12 m turn
    left onto ...") and announced again ("Turn left onto ..."); ``closer_by_m``,
    how much nearer a hazard must be to be news; ``repeat_s``, after how long
    an unchanged hazard is said again; ``forget_s``, how long a hazard may go
    unseen before it counts as gone (seen again later: announced again);
    ``warning_gap_s``, how long a warning that asks nothing new waits after
    the last hazard cue (0: never); ``danger_repeat_s``, how soon a danger
    still in the VIP's lane is said again (inf: only after ``repeat_s``).
    """

    def __init__(self, *, lead_m: float, final_m: float, closer_by_m: float, repeat_s: float, forget_s: float,
                 warning_gap_s: float = 0.0, danger_repeat_s: float = math.inf) -> None:
        for name, value in (("lead_m", lead_m), ("final_m", final_m), ("closer_by_m", closer_by_m), ("repeat_s", repeat_s), ("forget_s", forget_s)):
            if not (_finite(value) and value > 0):
                raise ValueError(f"CueScheduler {name} must be positive and finite, got {value!r}")
        if not (_finite(warning_gap_s) and warning_gap_s >= 0):
            raise ValueError(f"CueScheduler warning_gap_s must be finite and >= 0, got {warning_gap_s!r}")
        if not (isinstance(danger_repeat_s, (int, float)) and danger_repeat_s > 0 and not math.isnan(danger_repeat_s)):
            raise ValueError(f"CueScheduler danger_repeat_s must be positive (inf: never sooner than repeat_s), got {danger_repeat_s!r}")
        if final_m >= lead_m:
            raise ValueError(f"final_m ({final_m}) must be below lead_m ({lead_m})")
        self.lead_m = lead_m
        self.final_m = final_m
        self.closer_by_m = closer_by_m
        self.repeat_s = repeat_s
        self.forget_s = forget_s
        self.warning_gap_s = warning_gap_s
        self.danger_repeat_s = danger_repeat_s
        self._last_hazard: tuple[float, str | None] = (-math.inf, None)  # when the last hazard cue was said, its advice
        self._once: set[str] = set()
        self._route_said: set[str] = set()
        self._hazards: dict[str, _Said] = {}
        self._untracked = itertools.count(1)  # names for untracked obstacles not said before

    # --- one-off and state messages ---------------------------------------------------------
    def say(self, time_s: float, key: str, text: str, priority: CuePriority) -> SpokenCue:
        """A cue said now, whatever was said before (state changes: each is news by definition)."""
        return SpokenCue(text, priority, key, time_s)

    def once(self, time_s: float, key: str, text: str, priority: CuePriority) -> list[SpokenCue]:
        """A cue said the first time ``key`` comes up and never again (arrival)."""
        if key in self._once:
            return []
        self._once.add(key)
        return [SpokenCue(text, priority, key, time_s)]

    # --- the route ---------------------------------------------------------------------------
    def reset_route(self) -> None:
        """A new route: its cues are new, even those at the same place as the old route's."""
        self._route_said.clear()

    def route_cues(self, time_s: float, progress: RouteProgressLike | None, features: Sequence[RouteFeatureLike] = ()) -> list[SpokenCue]:
        """The next turn and the route features ahead, each at ``lead_m`` and again at ``final_m``.

        "head <compass> on <street>" is said once (the start); the route's own
        "arrive" cue only at the lead distance (the manager says "You have arrived"
        once, on arrival).  A cue first seen already inside ``final_m`` (just after a
        re-route) gets only the final announcement: "in 2 m" followed by "now" is noise.
        """
        if progress is None or not _finite(progress.along_track_m):
            return []
        out: list[SpokenCue] = []
        cue = progress.next_cue
        distance = progress.distance_to_next_cue_m
        if cue is not None and _finite(distance, cue.along_m):
            key = f"route:{cue.action}:{cue.onto}:{cue.along_m:.1f}"
            if cue.action.startswith("head"):
                out += self._route_once(time_s, key, cue.text(None), CuePriority.INFO)
            elif distance <= self.final_m:
                self._route_said.add(key + ":lead")
                if cue.action != "arrive":
                    out += self._route_once(time_s, key + ":final", cue.text(None), CuePriority.TURN)
            elif distance <= self.lead_m:
                out += self._route_once(time_s, key + ":lead", cue.text(distance), CuePriority.TURN)
        for feature in features:
            ahead = feature.along_m - progress.along_track_m
            if not _finite(ahead) or ahead < 0.0:
                continue
            key = f"feature:{feature.kind}:{feature.along_m:.1f}"
            if ahead <= self.final_m:
                first_seen_here = key + ":lead" not in self._route_said
                self._route_said.add(key + ":lead")
                # steps: "Steps down now"; a crossing or kerb was said once, at the lead distance (final_text None);
                # first seen this close (just after a re-route): the first announcement, "Steps ahead"
                text = feature.text(None) if first_seen_here else feature.final_text()
                if text is not None:
                    out += self._route_once(time_s, key + ":final", f"{text}.", CuePriority.WARNING)
            elif ahead <= self.lead_m:
                out += self._route_once(time_s, key + ":lead", f"{feature.text(ahead)}.", CuePriority.WARNING)
        return out

    def _route_once(self, time_s: float, key: str, text: str, priority: CuePriority) -> list[SpokenCue]:
        if key in self._route_said:
            return []
        self._route_said.add(key)
        return [SpokenCue(text, priority, key, time_s)]

    # --- hazards from the local planner ------------------------------------------------------
    def hazard_cues(self, time_s: float, decision: LocalDecision) -> list[SpokenCue]:
        """At most one obstacle cue (the most urgent obstacle) and the road-edge cues, each only when news.

        News: an object not said before (or gone for ``forget_s``), another way
        round it (the planner's heading changed), a higher level (warning ->
        danger), ``closer_by_m`` nearer than when last said, ``repeat_s``
        since it was last said, or a danger still in the VIP's lane
        ``danger_repeat_s`` after it was said.  A warning that asks for nothing new (the way
        round as in the last hazard cue) waits ``warning_gap_s`` after that cue.  One obstacle per decision: a list of every car
        in view is more than anyone can act on in the time there is.
        """
        self._forget(time_s)
        out: list[SpokenCue] = []
        advice = _advice(decision)
        urgent = [o for o in decision.obstacles if o.level in (Level.DANGER, Level.WARNING) and _finite(o.distance_m)]
        keys = [self._identity(o) for o in urgent]  # all matched before any moves: two people never swap names
        for key, o in zip(keys, urgent):  # every urgent obstacle in view stays "seen", said or not
            said = self._hazards.get(key)
            if said is not None:
                said.seen_s = time_s
                said.ground_ne_m = o.ground_ne_m if o.ground_ne_m is not None else said.ground_ne_m
        if urgent:
            worst = max(range(len(urgent)), key=lambda i: (_LEVEL_RANK[urgent[i].level], -urgent[i].distance_m))
            cue = self._hazard(time_s, keys[worst], urgent[worst], advice)
            if cue is not None:
                out.append(cue)
        for edge in decision.road_edges:
            if not edge.warning:
                continue
            away = "right" if edge.side == "left" else "left"
            key = f"edge:{edge.side}"
            said = self._hazards.get(key)
            if said is None or time_s - said.said_s >= self.repeat_s:
                self._hazards[key] = _Said(1, 0.0, None, time_s, time_s)
                # no step away from the edge towards a danger just beside the lane: at the verge's edge,
                # "move left" stepped the crowd walk's VIP into the person standing 0.7 m to their left
                step = "" if decision.flank == (-1 if away == "left" else 1) else f": move {away}"
                out.append(SpokenCue(f"Edge of the path on your {edge.side}{step}.", CuePriority.WARNING, key, time_s))
            else:
                said.seen_s = time_s
        return out

    def _identity(self, o: ObstacleAssessment) -> str:
        """A tracked object keeps its track's identity.  An untracked one is the hazard of its kind last seen
        within :data:`SAME_OBSTACLE_M` of where it stands (the nearest such), else a new one; with no ground
        position either, it is told apart by its kind only."""
        det = o.detection
        kind_key = f"obstacle:{det.kind}"
        if det.track_id is not None:
            return f"{kind_key}#{det.track_id}"
        where = o.ground_ne_m
        if where is None or not _finite(*where):
            return kind_key
        best, best_m = None, SAME_OBSTACLE_M
        for key, said in self._hazards.items():
            if said.ground_ne_m is None or not key.startswith(kind_key + "@"):
                continue
            apart_m = math.hypot(where[0] - said.ground_ne_m[0], where[1] - said.ground_ne_m[1])
            if apart_m <= best_m:
                best, best_m = key, apart_m
        return best if best is not None else f"{kind_key}@{next(self._untracked)}"

    def _hazard(self, time_s: float, key: str, o: ObstacleAssessment, advice: str | None) -> SpokenCue | None:
        rank = _LEVEL_RANK[o.level]
        said = self._hazards.get(key)
        # still in their way after the VIP had time to act on "Stop!": nobody stays stopped for ever, so say it again
        blocking = o.level is Level.DANGER and o.in_lane and time_s - (said.said_s if said else -math.inf) >= self.danger_repeat_s
        news = (said is None or rank > said.level_rank or advice != said.advice or blocking
                or o.distance_m < said.distance_m - self.closer_by_m or time_s - said.said_s >= self.repeat_s)
        if not news:
            return None
        last_s, last_advice = self._last_hazard
        if o.level is Level.WARNING and advice == last_advice and time_s - last_s < self.warning_gap_s:
            return None  # nothing new to do, and the last cue has hardly been said: news later, if still news
        self._last_hazard = (time_s, advice)
        self._hazards[key] = _Said(rank, o.distance_m, advice, time_s, time_s, o.ground_ne_m)
        what = f"{o.detection.kind[:1].upper()}{o.detection.kind[1:]} {o.distance_m:.1f} m ahead."
        if o.level is Level.DANGER:
            return SpokenCue(f"Stop! {what}{_advice_text(advice)}", CuePriority.CRITICAL, key, time_s)
        return SpokenCue(f"{what}{_advice_text(advice)}", CuePriority.WARNING, key, time_s)

    def _forget(self, time_s: float) -> None:
        for key in [k for k, s in self._hazards.items() if time_s - s.seen_s > self.forget_s]:
            del self._hazards[key]


def by_priority(cues: Iterable[SpokenCue]) -> tuple[SpokenCue, ...]:
    """Most urgent first; equal priorities keep the order they were decided in."""
    return tuple(sorted(cues, key=lambda c: -int(c.priority)))
