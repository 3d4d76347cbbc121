"""The guided walk's decision core: a state machine with no I/O.

Why it exists: ``sitl.guided_walk.GuidedWalk.run`` walks the VIP end to end,
but its decisions (when to take off, when the VIP counts as lost, when to
re-plan, when to land, what to say) are welded to the simulator's clock,
sockets and threads.  Here they are one pure object: :meth:`WalkManager.step`
takes everything the walk knows at one instant (:class:`ManagerInputs`) and
returns what to do now (:class:`ManagerOutputs`): one vehicle command, the
cues to speak, a re-plan request, and the transitions taken, each with its
reason.  No asyncio, no clock, no sockets: the same object runs on the drone's
companion computer, in the simulator and in the tests, in simulated time.

States (docs/mission.md has the table)::

    PREFLIGHT -> TAKEOFF -> ACQUIRE -> GUIDE <-> REROUTE
                                        GUIDE -> ARRIVE -> LAND -> DONE
    VIP lost:      GUIDE/REROUTE -> HOLD -> SEARCH (climb) -> LAND; a fresh fix -> GUIDE
    low battery:   any airborne state -> LAND
    operator:      GUIDE.. -> ABORT (hold) -> LAND
    link lost:     -> LINK_LOST (stop commanding) -> LINK_RESTORED (still not commanding)
    taken over:    -> TAKEN_OVER (stop commanding; terminal): a pilot, the GCS or a PX4 failsafe
                   changed the flight mode, or PX4 refused OFFBOARD

Commands are *levels*: :attr:`ManagerOutputs.command` says what the vehicle
should be doing now, every step; the shell acts when it changes
(:attr:`ManagerOutputs.command_changed`) and streams the follower's (FOLLOW)
or the hold point's (HOLD, CLIMB) setpoint meanwhile.  After LINK_LOST or
TAKEN_OVER the level is STOP_COMMANDING for good: the manager never fights
the pilot or PX4's failsafe, and never resumes commanding by itself.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, fields

from controllers.follower import FollowerConfig
from controllers.geometry import BandConfig
from flightstack.state import FlightMode, VehicleState
from mission.cue_policy import CuePriority, CueScheduler, RouteFeatureLike, RouteProgressLike, SpokenCue, by_priority
from perception.types import LocalDecision
from perception.vip_model import VipModel

__all__ = [
    "CommandKind",
    "ManagerConfig",
    "ManagerInputs",
    "ManagerOutputs",
    "ReplanRequest",
    "Transition",
    "VehicleCommand",
    "VehicleSnapshot",
    "VipFix",
    "WalkManager",
    "WalkState",
]


class WalkState(str, enum.Enum):
    """Where the walk is (values are plain strings for JSON logs)."""

    PREFLIGHT = "preflight"
    TAKEOFF = "takeoff"
    ACQUIRE = "acquire"
    GUIDE = "guide"
    REROUTE = "reroute"
    HOLD = "hold"  # VIP lost: braking and holding
    SEARCH = "search"  # VIP still lost: climbed to widen the view
    ARRIVE = "arrive"
    ABORT = "abort"  # the operator stopped the walk: holding, then landing
    LAND = "land"
    DONE = "done"
    LINK_LOST = "link_lost"
    LINK_RESTORED = "link_restored"  # the link is back; PX4's failsafe or the pilot has the vehicle
    TAKEN_OVER = "taken_over"


#: States in which our offboard session streams setpoints (FOLLOW, HOLD, CLIMB): the mode must stay OFFBOARD.
OFFBOARD_STATES = frozenset({WalkState.GUIDE, WalkState.REROUTE, WalkState.HOLD, WalkState.SEARCH, WalkState.ARRIVE, WalkState.ABORT})
#: States in which the vehicle is (or is getting) airborne under our command: low battery lands from these.
AIRBORNE_STATES = OFFBOARD_STATES | {WalkState.TAKEOFF, WalkState.ACQUIRE}
#: No step leaves these.
TERMINAL_STATES = frozenset({WalkState.DONE, WalkState.TAKEN_OVER})


class CommandKind(str, enum.Enum):
    """What the vehicle should be doing (see :class:`VehicleCommand`)."""

    NONE = "none"  # nothing of ours: on the ground, or PX4 flies an auto mode (loiter after take-off)
    ARM_AND_TAKEOFF = "arm_and_takeoff"  # arm, take off to ``metres`` above the take-off ground
    START_FOLLOWING = "start_following"  # open the offboard session with the follower (prestream, then OFFBOARD)
    FOLLOW = "follow"  # the follower keeps its VIP target (stream its setpoints)
    HOLD = "hold"  # brake and hold where the hold began (the follower's stop)
    CLIMB = "climb"  # hold, ``metres`` above where the hold began (a higher camera sees a wider area)
    LAND = "land"  # hand over to PX4's LAND mode (ends the offboard session)
    STOP_COMMANDING = "stop_commanding"  # send nothing more; PX4's failsafe or the pilot has the vehicle


@dataclass(frozen=True)
class VehicleCommand:
    """One command: its kind and, for ARM_AND_TAKEOFF and CLIMB, the metres (never NaN: checked here)."""

    kind: CommandKind
    metres: float = 0.0

    def __post_init__(self) -> None:
        if not math.isfinite(self.metres) or self.metres < 0.0:
            raise ValueError(f"a command's metres must be finite and >= 0, got {self.metres!r}")
        needs = self.kind in (CommandKind.ARM_AND_TAKEOFF, CommandKind.CLIMB)
        if needs and self.metres <= 0.0:
            raise ValueError(f"{self.kind.name} needs a positive height, got {self.metres!r}")
        if not needs and self.metres != 0.0:
            raise ValueError(f"{self.kind.name} takes no metres, got {self.metres!r}")


@dataclass(frozen=True)
class VehicleSnapshot:
    """What the manager reads of the vehicle at one step.

    ``height_m``: above the take-off ground (``VehicleState.height_m``), NaN
    when unknown; ``battery_fraction`` 0..1, NaN when PX4 reports none;
    ``offboard_active``: our offboard session is open and streaming;
    ``refused``: PX4 refused the last command we asked for (arm, take-off,
    OFFBOARD, LAND), and why (e.g. a ``ModeChangeRejected`` message).
    """

    connected: bool = False
    armed: bool = False
    in_air: bool = False
    flight_mode: FlightMode = FlightMode.UNKNOWN
    height_m: float = math.nan
    battery_fraction: float = math.nan
    offboard_active: bool = False
    refused: str | None = None

    @classmethod
    def from_state(cls, state: VehicleState, *, offboard_active: bool = False, refused: str | None = None) -> VehicleSnapshot:
        """The snapshot of a flightstack telemetry state (the shell adds what only it knows)."""
        return cls(connected=state.connected, armed=state.armed, in_air=state.in_air, flight_mode=state.flight_mode,
                   height_m=float(state.height_m), battery_fraction=float(state.battery_remaining_fraction),
                   offboard_active=offboard_active, refused=refused)


@dataclass(frozen=True)
class VipFix:
    """The VIP's latest position: when (the manager's clock, seconds) and where (local NED, metres)."""

    time_s: float
    position_ned_m: tuple[float, float, float]

    def usable(self) -> bool:
        """Finite time and position: a NaN fix is no fix."""
        return math.isfinite(self.time_s) and len(self.position_ned_m) == 3 and all(math.isfinite(v) for v in self.position_ned_m)


@dataclass(frozen=True)
class ManagerInputs:
    """Everything the walk knows at one step.

    ``decision``: the perception loop's latest decision (a decision is used
    once: passing the same object again is not a new decision);
    ``progress``: where the VIP is along the current route
    (:class:`mission.cues.Progress`); ``route_id``: which route that is (the
    shell changes it when it installs a new route: that answers a re-plan
    request); ``route_features``: steps, crossings, kerbs along the current
    route; ``replan_failed``: why the last re-plan found no route;
    ``abort``: the operator asked to stop (Ctrl-C).
    """

    time_s: float
    vehicle: VehicleSnapshot
    vip_fix: VipFix | None = None
    decision: LocalDecision | None = None
    progress: RouteProgressLike | None = None
    route_id: int = 0
    route_features: Sequence[RouteFeatureLike] = ()
    replan_failed: str | None = None
    abort: bool = False


@dataclass(frozen=True)
class ReplanRequest:
    """Ask the global planner for a new route: why, and from where (the VIP's last fix, NED metres; None if unknown)."""

    time_s: float
    reason: str
    vip_position_ned_m: tuple[float, float, float] | None
    along_track_m: float | None


@dataclass(frozen=True)
class Transition:
    """One state change and why (the reason is never empty: it is what a log reader needs)."""

    time_s: float
    from_state: WalkState
    to_state: WalkState
    reason: str

    def __post_init__(self) -> None:
        if not self.reason.strip():
            raise ValueError("a transition needs a reason")


@dataclass(frozen=True)
class ManagerOutputs:
    """What to do at one step. ``cues`` are most urgent first; ``transitions`` in the order taken."""

    time_s: float
    state: WalkState
    command: VehicleCommand
    command_changed: bool
    cues: tuple[SpokenCue, ...] = ()
    replan: ReplanRequest | None = None
    transitions: tuple[Transition, ...] = ()


@dataclass(frozen=True)
class ManagerConfig:
    """Every threshold of the walk, units in the names; the VIP's nominal values come from ``vip``."""

    vip: VipModel = field(default_factory=VipModel)  # walking speed and reaction time: read, never redefined here
    # the follower's band point for the default camera and VipModel (h'' 1.7 m + h' ~1.8 m); the shell passes
    # the follower's own target height so the approach starts at the height it will fly
    takeoff_height_m: float = 3.5
    # PX4's take-off ends when it loiters, within NAV_MC_ALT_RAD of a target that rides on home's altitude (which
    # real PX4 corrects by 1-2 m in the first minutes): 5.3 m asked ended 4.4-4.6 m above the ground on PX4 SITL,
    # once 2.4 m.  Clear of the VIP's head by this much is enough: the follower climbs the rest in OFFBOARD
    takeoff_head_clearance_m: float = 0.5
    takeoff_timeout_s: float = 30.0  # 3.5 m at PX4's 1 m/s take-off speed takes ~4 s; 30 s means it is stuck
    battery_takeoff_fraction: float = 0.5  # a 20-30 min walk on a small quadrotor needs at least half a battery
    # land ourselves above PX4's BAT_LOW_THR (0.15), whose failsafe may be RTL: flying home away from the VIP
    battery_land_fraction: float = 0.2
    battery_low_for_s: float = 2.0  # the voltage sags in a climb: a reading must stay low this long to count
    fix_fresh_s: float = 1.0  # a fix older than this is > 1 m behind a walking VIP: not enough to (re)start following
    vip_lost_after_s: float = FollowerConfig.vip_lost_after_s  # the follower's own: it brakes at the same moment
    vip_lost_hold_s: float = 2.0  # hold this long first: a VIP who stepped out of view often steps back
    lost_climb_m: float = FollowerConfig.lost_climb_m  # the follower's own: 2 m higher sees ~1.5x the ground
    max_search_height_m: float = BandConfig.max_height_m  # the band's ceiling: never climb out of what the band allows
    vip_lost_land_after_s: float = 30.0  # after this long without a fix the VIP needs a person, not a drone
    acquire_timeout_s: float = 60.0  # take-off done, no VIP fix for a minute: the phone/tracker is not working
    offboard_start_timeout_s: float = 8.0  # flightstack prestreams 1.2 s and waits 4 s for the mode; 8 s = refused
    mode_change_grace_s: float = 5.0  # LAND asked: telemetry shows the new mode within flightstack's 4 s mode timeout
    decision_stale_s: float = 2.0  # a perception decision older than this (4 frames at 2 Hz) describes another place
    reroute_timeout_s: float = 20.0  # the planner answers in < 50 ms; 20 s without a route means none is coming
    reroute_cooldown_s: float = 15.0  # after a re-route the VIP turns back and the camera still sees the closure
    arrive_within_m: float = 3.0  # closer than a phone's GNSS error (a few metres) the VIP is at the destination
    arrive_hold_s: float = 3.0  # hold while "You have arrived" is said and the VIP stops, then land
    abort_hold_s: float = 2.0  # brake from walking speed and settle before landing, so it lands where it stopped
    turn_lead_s: float = 10.0  # announce a turn this long before it at walking speed: time to hear, ask, slow down
    cue_speech_s: float = 0.5  # about how long a short cue ("Turn left onto King Street") takes to say
    warning_closer_by_m: float = 1.5  # above the paper's 1.2 m depth RMSE: depth noise alone never repeats a warning
    warning_repeat_s: float = 10.0  # an unchanged hazard (a VIP waiting at a parked car) is recalled this often
    warning_forget_s: float = 5.0  # a hazard unseen this long is gone; seen again later it is announced again
    # a warning that asks nothing new ("Person 9.8 m ahead.", the way round unchanged) waits this long after the last
    # hazard cue: a cue takes about 2 s to say, and in the crowd walk one came every 1.8 s (danger is never held)
    warning_gap_s: float = 3.0
    # "Stop!" for a danger still in the VIP's lane is said again this soon: by then they should have acted on it (their
    # reaction time, VipModel.t_react_s).  Said once, a VIP stood, then walked on into the person they had been warned
    # of; said again 3 s on, the repeat was heard after they had walked on (crowded seed 0)
    danger_repeat_s: float = 2.0
    fix_future_tolerance_s: float = 0.5  # a fix stamped later than now by more than this comes from another clock

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "vip":
                continue
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"ManagerConfig.{f.name} must be positive and finite, got {value!r}")
        for name in ("battery_takeoff_fraction", "battery_land_fraction"):
            if getattr(self, name) >= 1.0:
                raise ValueError(f"ManagerConfig.{name} is a fraction of a full battery, below 1")
        if self.battery_land_fraction >= self.battery_takeoff_fraction:
            raise ValueError("battery_land_fraction must be below battery_takeoff_fraction (else it lands at take-off)")
        if self.vip_lost_hold_s >= self.vip_lost_land_after_s:
            raise ValueError("vip_lost_hold_s must be shorter than vip_lost_land_after_s (else it never searches)")
        if self.turn_final_m >= self.turn_lead_m:
            raise ValueError("the final turn cue must come after the lead one: turn_lead_s too short for the VIP's reaction time")

    @property
    def turn_lead_m(self) -> float:
        """Distance before a turn for its first announcement: ``turn_lead_s`` at the VIP's walking speed (12 m)."""
        return self.vip.walking_speed_m_s * self.turn_lead_s

    @property
    def turn_final_m(self) -> float:
        """Distance for "turn now": the cue said, then the VIP's reaction time, at walking speed (3 m)."""
        return self.vip.walking_speed_m_s * (self.cue_speech_s + self.vip.t_react_s)


_STREAMING = {
    WalkState.GUIDE: CommandKind.FOLLOW,
    WalkState.REROUTE: CommandKind.FOLLOW,
    WalkState.HOLD: CommandKind.HOLD,
    WalkState.ARRIVE: CommandKind.HOLD,
    WalkState.ABORT: CommandKind.HOLD,
    WalkState.LAND: CommandKind.LAND,
    WalkState.LINK_LOST: CommandKind.STOP_COMMANDING,
    WalkState.LINK_RESTORED: CommandKind.STOP_COMMANDING,
    WalkState.TAKEN_OVER: CommandKind.STOP_COMMANDING,
    WalkState.PREFLIGHT: CommandKind.NONE,
    WalkState.DONE: CommandKind.NONE,
}


def _finite(value: float | None) -> bool:
    return value is not None and isinstance(value, (int, float)) and math.isfinite(value)


class WalkManager:
    """The guided walk as a state machine: call :meth:`step` with each step's inputs, in time order."""

    def __init__(self, config: ManagerConfig | None = None) -> None:
        self.config = config if config is not None else ManagerConfig()
        cfg = self.config
        self.cues = CueScheduler(lead_m=cfg.turn_lead_m, final_m=cfg.turn_final_m, closer_by_m=cfg.warning_closer_by_m,
                                 repeat_s=cfg.warning_repeat_s, forget_s=cfg.warning_forget_s, warning_gap_s=cfg.warning_gap_s,
                                 danger_repeat_s=cfg.danger_repeat_s)
        self._state = WalkState.PREFLIGHT
        self._entered_s = 0.0
        self._last_time_s: float | None = None
        self._history: list[Transition] = []
        self._command = VehicleCommand(CommandKind.NONE)
        # what the manager remembers between steps
        self._fix_time_s = -math.inf
        self._fix_position: tuple[float, float, float] | None = None
        self._last_decision: LocalDecision | None = None
        self._route_id: int | None = None
        self._reroute_route_id: int | None = None
        self._reroute_cooldown_until_s = -math.inf
        self._battery_low_since_s: float | None = None
        self._takeoff_seen = False
        self._following_requested_s: float | None = None
        self._lost_since_s = math.nan
        self._climb_m = 0.0
        self._land_mode_seen = False
        self._handled_refusal: str | None = None  # a refusal already acted on (the shell may keep reporting it)
        self._vehicle = VehicleSnapshot()
        self.rejected_fixes = 0
        """How many steps carried an unusable fix (NaN time or position, from the future): treated as no fix."""
        # per step
        self._now = 0.0
        self._step_cues: list[SpokenCue] = []
        self._step_transitions: list[Transition] = []
        self._step_replan: ReplanRequest | None = None

    @property
    def state(self) -> WalkState:
        return self._state

    @property
    def history(self) -> tuple[Transition, ...]:
        """Every transition taken so far."""
        return tuple(self._history)

    # --- the step ----------------------------------------------------------------------------
    def step(self, inputs: ManagerInputs) -> ManagerOutputs:
        """One decision: the inputs of this instant in, what to do now out (never raises on bad inputs)."""
        self._step_cues, self._step_transitions, self._step_replan = [], [], None
        t = inputs.time_s
        if not _finite(t) or (self._last_time_s is not None and t < self._last_time_s):
            self._clock_fault(t)
        else:
            self._now = t
            self._last_time_s = t
            self._vehicle = inputs.vehicle
            self._ingest_fix(inputs.vip_fix)
            if inputs.route_id != self._route_id:  # a new route: its cues are new
                self._route_id = inputs.route_id
                self.cues.reset_route()
            decision = self._new_decision(inputs.decision)
            self._update(inputs, decision)
        command = self._command_now()
        changed = command != self._command
        self._command = command
        return ManagerOutputs(self._now, self._state, command, changed, by_priority(self._step_cues), self._step_replan,
                              tuple(self._step_transitions))

    # --- bookkeeping -------------------------------------------------------------------------
    def _go(self, to: WalkState, reason: str, cue: tuple[str, CuePriority] | None = None) -> None:
        tr = Transition(self._now, self._state, to, reason)
        self._step_transitions.append(tr)
        self._history.append(tr)
        self._state = to
        self._entered_s = self._now
        self._handled_refusal = self._vehicle.refused  # what PX4 refused before this state asked anything
        if to is WalkState.LAND:
            self._land_mode_seen = False
        if cue is not None:
            self._step_cues.append(self.cues.say(self._now, f"state:{to.value}", cue[0], cue[1]))

    def _clock_fault(self, t: float) -> None:
        """A NaN time, or one that went back: the timers that keep the VIP safe cannot run on it.

        Why land rather than wait: the inputs come from one clock; one that fails
        once cannot be trusted for the next step's "VIP lost for 3 s" either.
        The transition carries the last good time (never NaN).
        """
        why = f"clock fault: time_s={t!r}" + (f" after {self._last_time_s!r}" if self._last_time_s is not None else "")
        if self._state is WalkState.PREFLIGHT:
            self._go(WalkState.DONE, why + "; not taking off")
        elif self._state in AIRBORNE_STATES:
            self._go(WalkState.LAND, why + "; landing", ("The drone has a fault and is landing. Please stop and wait.", CuePriority.CRITICAL))

    def _ingest_fix(self, fix: VipFix | None) -> None:
        if fix is None:
            return
        if not fix.usable() or fix.time_s > self._now + self.config.fix_future_tolerance_s:
            self.rejected_fixes += 1
            return
        if fix.time_s >= self._fix_time_s:
            self._fix_time_s = fix.time_s
            p = fix.position_ned_m
            self._fix_position = (float(p[0]), float(p[1]), float(p[2]))

    @property
    def _fix_age_s(self) -> float:
        return self._now - self._fix_time_s

    def _new_decision(self, decision: LocalDecision | None) -> LocalDecision | None:
        """The decision if it is new and fresh (the shell passes the latest one at every step)."""
        if decision is None or decision is self._last_decision:
            return None
        self._last_decision = decision
        if not _finite(decision.time_s) or self._now - decision.time_s > self.config.decision_stale_s:
            return None
        return decision

    def _battery_low(self, v: VehicleSnapshot) -> bool:
        b = v.battery_fraction
        if _finite(b) and b < self.config.battery_land_fraction:
            if self._battery_low_since_s is None:
                self._battery_low_since_s = self._now
            return self._now - self._battery_low_since_s >= self.config.battery_low_for_s
        self._battery_low_since_s = None
        return False

    # --- the machine -------------------------------------------------------------------------
    def _update(self, inputs: ManagerInputs, decision: LocalDecision | None) -> None:
        s = self._state
        v = inputs.vehicle
        battery_low = self._battery_low(v)
        if s in TERMINAL_STATES:
            return
        if self._link(v, inputs.abort):
            return
        if self._autopilot_took_over(v):
            return
        if s in AIRBORNE_STATES and battery_low:
            self._go(WalkState.LAND, f"battery {v.battery_fraction:.0%} below {self.config.battery_land_fraction:.0%} for "
                                     f"{self.config.battery_low_for_s:.0f} s: landing",
                     ("Battery low: the drone is landing. Please stop and wait.", CuePriority.CRITICAL))
            return
        if inputs.abort and self._operator_abort():
            return
        handler = {
            WalkState.PREFLIGHT: self._preflight,
            WalkState.TAKEOFF: self._takeoff,
            WalkState.ACQUIRE: self._acquire,
            WalkState.GUIDE: self._guide,
            WalkState.REROUTE: self._reroute,
            WalkState.HOLD: self._vip_lost,
            WalkState.SEARCH: self._vip_lost,
            WalkState.ARRIVE: self._arrive,
            WalkState.ABORT: self._abort_hold,
            WalkState.LAND: self._land,
        }.get(self._state)
        if handler is not None:
            handler(inputs, decision)

    def _link(self, v: VehicleSnapshot, abort: bool) -> bool:
        """Link lost: stop commanding at once (PX4's failsafe acts). Link back: still hands off. True: step done."""
        s = self._state
        if not v.connected:
            if s is WalkState.PREFLIGHT:
                return True  # not connected yet: wait
            if s is WalkState.LINK_LOST:
                return True
            self._go(WalkState.LINK_LOST, f"link lost in {s.value}: stopped commanding; PX4's own failsafe acts",
                     ("Connection to the drone lost. Please stop and wait.", CuePriority.CRITICAL))
            return True
        if s is WalkState.LINK_LOST:
            self._go(WalkState.LINK_RESTORED, "link back: not commanding again by itself (PX4's failsafe or the pilot has the vehicle)")
            return True
        if s is WalkState.LINK_RESTORED:
            if not v.in_air and not v.armed:
                self._go(WalkState.DONE, "on the ground and disarmed after the link loss")
            elif abort:
                self._go(WalkState.LAND, "operator abort after the link loss: landing on the operator's word",
                         ("The drone is landing. Please stop and wait.", CuePriority.CRITICAL))
            return True
        return False

    def _taken_over(self, reason: str) -> None:
        self._go(WalkState.TAKEN_OVER, reason + ": stopped commanding, never fighting the pilot",
                 ("The drone's pilot has taken control. Please stop and wait.", CuePriority.CRITICAL))

    def _autopilot_took_over(self, v: VehicleSnapshot) -> bool:
        """Someone else flies now (a mode we did not ask for), or PX4 refused what we asked. True: step done."""
        s, mode = self._state, v.flight_mode
        refused = v.refused if v.refused != self._handled_refusal else None
        if s in OFFBOARD_STATES:
            if mode is not FlightMode.OFFBOARD:
                self._taken_over(f"flight mode changed to {mode.name} while we were commanding (a pilot, the GCS or a PX4 failsafe)")
                return True
            if not v.offboard_active:
                self._taken_over("our offboard session ended while we were commanding")
                return True
            return False
        if s is WalkState.TAKEOFF:
            if refused:
                self._go(WalkState.LAND, f"take-off refused: {refused}; landing (PX4 disarms on the ground)")
                return True
            self._takeoff_seen = self._takeoff_seen or mode is FlightMode.TAKEOFF or v.in_air
            if self._takeoff_seen and mode not in (FlightMode.TAKEOFF, FlightMode.HOLD, FlightMode.READY):
                self._taken_over(f"flight mode changed to {mode.name} during our take-off")
                return True
            return False
        if s is WalkState.ACQUIRE:
            requested = self._following_requested_s
            if requested is not None and refused:
                self._taken_over(f"offboard refused: {refused}")
                return True
            allowed = (FlightMode.HOLD, FlightMode.TAKEOFF) + ((FlightMode.OFFBOARD,) if requested is not None else ())
            if mode not in allowed:
                self._taken_over(f"flight mode changed to {mode.name} while PX4 held after take-off")
                return True
            if requested is not None and not (v.offboard_active and mode is FlightMode.OFFBOARD) \
                    and self._now - requested > self.config.offboard_start_timeout_s:
                self._taken_over(f"offboard refused: not active {self.config.offboard_start_timeout_s:.0f} s after we asked (mode {mode.name})")
                return True
            return False
        if s is WalkState.LAND:
            if refused:
                self._taken_over(f"LAND refused: {refused}")
                return True
            self._land_mode_seen = self._land_mode_seen or mode is FlightMode.LAND
            if v.in_air and mode is not FlightMode.LAND:
                if self._land_mode_seen:
                    self._taken_over(f"flight mode changed to {mode.name} while PX4 was landing")
                    return True
                if self._now - self._entered_s > self.config.mode_change_grace_s:
                    self._taken_over(f"LAND not confirmed {self.config.mode_change_grace_s:.0f} s after we asked (mode {mode.name})")
                    return True
        return False

    def _operator_abort(self) -> bool:
        """Ctrl-C: hold, then land (on the ground: do not start). True: step done."""
        s = self._state
        say = ("Walk stopped: the drone will land. Please stop.", CuePriority.CRITICAL)
        if s is WalkState.PREFLIGHT:
            self._go(WalkState.DONE, "operator abort before take-off")
        elif s in (WalkState.TAKEOFF, WalkState.ACQUIRE, WalkState.ARRIVE):
            self._go(WalkState.LAND, f"operator abort in {s.value}: landing (already holding)", say)
        elif s in OFFBOARD_STATES and s is not WalkState.ABORT:
            self._go(WalkState.ABORT, f"operator abort in {s.value}: holding, then landing", say)
        else:
            return False
        return True

    def _preflight(self, inputs: ManagerInputs, decision: LocalDecision | None) -> None:
        v, cfg = inputs.vehicle, self.config
        if v.in_air:
            self._go(WalkState.DONE, "the vehicle is already in the air: a walk starts from the ground")
        elif _finite(v.battery_fraction) and v.battery_fraction < cfg.battery_takeoff_fraction:
            self._go(WalkState.DONE, f"battery {v.battery_fraction:.0%} below the {cfg.battery_takeoff_fraction:.0%} a walk needs: not taking off",
                     ("The drone's battery is too low for a walk.", CuePriority.INFO))
        else:
            self._takeoff_seen = False
            self._go(WalkState.TAKEOFF, f"connected and on the ground: arming and taking off to {cfg.takeoff_height_m:.1f} m",
                     ("The drone is taking off.", CuePriority.INFO))

    def _takeoff(self, inputs: ManagerInputs, decision: LocalDecision | None) -> None:
        v, cfg = inputs.vehicle, self.config
        done = v.in_air and v.flight_mode == FlightMode.HOLD  # PX4's take-off is over: it loiters
        enough = min(cfg.takeoff_height_m - 0.3, cfg.vip.height_m + cfg.takeoff_head_clearance_m)
        if done and _finite(v.height_m) and v.height_m >= enough:
            self._following_requested_s = None
            self._go(WalkState.ACQUIRE, f"take-off done at {v.height_m:.1f} m: looking for the VIP")
        elif self._now - self._entered_s > cfg.takeoff_timeout_s:
            self._go(WalkState.LAND, f"take-off did not reach {cfg.takeoff_height_m:.1f} m within {cfg.takeoff_timeout_s:.0f} s "
                                     f"({v.height_m:.1f} m, {v.flight_mode.value}, {'in the air' if v.in_air else 'on the ground'}): landing")

    def _acquire(self, inputs: ManagerInputs, decision: LocalDecision | None) -> None:
        v, cfg = inputs.vehicle, self.config
        if self._following_requested_s is None:
            if self._fix_age_s <= cfg.fix_fresh_s:
                self._following_requested_s = self._now  # START_FOLLOWING from this step on
            elif self._now - self._entered_s > cfg.acquire_timeout_s:
                self._go(WalkState.LAND, f"no VIP fix within {cfg.acquire_timeout_s:.0f} s of take-off: landing",
                         ("I cannot find you: the drone is landing.", CuePriority.CRITICAL))
            return
        if v.offboard_active and v.flight_mode is FlightMode.OFFBOARD:
            if self._fix_age_s <= cfg.vip_lost_after_s:
                self._go(WalkState.GUIDE, f"offboard active, VIP fix {self._fix_age_s:.1f} s old: guiding",
                         ("I can see you. Let's go.", CuePriority.INFO))
            else:
                self._vip_lost_now("offboard active but the VIP fix is gone")

    def _vip_lost_now(self, why: str) -> None:
        self._lost_since_s = self._now
        self._go(WalkState.HOLD, f"{why}: no fresh VIP fix for {self._fix_age_s:.1f} s: holding",
                 ("Please stop: I have lost sight of you.", CuePriority.CRITICAL))

    def _guide(self, inputs: ManagerInputs, decision: LocalDecision | None) -> None:
        cfg, progress = self.config, inputs.progress
        if self._fix_age_s > cfg.vip_lost_after_s:
            self._vip_lost_now("VIP lost")
            return
        if progress is not None and _finite(progress.remaining_m) and progress.remaining_m <= cfg.arrive_within_m:
            self._go(WalkState.ARRIVE, f"{progress.remaining_m:.1f} m from the destination (within {cfg.arrive_within_m:.0f} m)")
            self._step_cues += self.cues.once(self._now, "arrived", "You have arrived.", CuePriority.TURN)
            return
        if decision is not None:
            self._step_cues += self.cues.hazard_cues(self._now, decision)
            if decision.reroute and self._now >= self._reroute_cooldown_until_s:
                self._request_replan(inputs, decision)
                return
        self._step_cues += self.cues.route_cues(self._now, progress, inputs.route_features)

    def _request_replan(self, inputs: ManagerInputs, decision: LocalDecision) -> None:
        said = [r for r in decision.reasons if "re-route" in r] or decision.reasons[-1:]
        reason = "; ".join(said) if said else "perception asked for a re-route"
        progress = inputs.progress
        along = float(progress.along_track_m) if progress is not None and _finite(progress.along_track_m) else None
        self._step_replan = ReplanRequest(self._now, reason, self._fix_position, along)
        self._reroute_route_id = self._route_id
        self._go(WalkState.REROUTE, f"way blocked ({reason}): asking the planner for a new route",
                 ("The way ahead is blocked. Please stop: I am finding another way.", CuePriority.WARNING))

    def _reroute(self, inputs: ManagerInputs, decision: LocalDecision | None) -> None:
        cfg = self.config
        if self._fix_age_s > cfg.vip_lost_after_s:
            self._vip_lost_now("VIP lost while re-routing")
            return
        if self._route_id != self._reroute_route_id:
            self._reroute_cooldown_until_s = self._now + cfg.reroute_cooldown_s
            self._go(WalkState.GUIDE, f"new route {self._route_id} installed: guiding on it",
                     ("New route found. Follow the new directions.", CuePriority.TURN))
            self._step_cues += self.cues.route_cues(self._now, inputs.progress, inputs.route_features)
            return
        if inputs.replan_failed:
            self._go(WalkState.LAND, f"no other route: {inputs.replan_failed}; landing",
                     ("There is no other way to the destination. The drone is landing. Please wait.", CuePriority.CRITICAL))
            return
        if self._now - self._entered_s > cfg.reroute_timeout_s:
            self._go(WalkState.LAND, f"no new route within {cfg.reroute_timeout_s:.0f} s: landing",
                     ("I cannot find another way. The drone is landing. Please wait.", CuePriority.CRITICAL))
            return
        if decision is not None:
            self._step_cues += [c for c in self.cues.hazard_cues(self._now, decision) if c.priority is CuePriority.CRITICAL]

    def _vip_lost(self, inputs: ManagerInputs, decision: LocalDecision | None) -> None:
        cfg = self.config
        lost_for = self._now - self._lost_since_s
        if self._fix_age_s <= cfg.fix_fresh_s:
            self._go(WalkState.GUIDE, f"VIP re-acquired after {lost_for:.1f} s", ("I can see you again.", CuePriority.INFO))
        elif lost_for >= cfg.vip_lost_land_after_s:
            self._go(WalkState.LAND, f"VIP not re-acquired within {cfg.vip_lost_land_after_s:.0f} s: landing",
                     ("I cannot find you: the drone is landing. Please stop and call for help.", CuePriority.CRITICAL))
        elif self._state is WalkState.HOLD and self._now - self._entered_s >= cfg.vip_lost_hold_s:
            height = inputs.vehicle.height_m
            room = cfg.max_search_height_m - height if _finite(height) else 0.0
            self._climb_m = max(0.0, min(cfg.lost_climb_m, room))
            what = f"climbing {self._climb_m:.1f} m to widen the view" if self._climb_m > 0 else "holding (no room, or no height, to climb)"
            self._go(WalkState.SEARCH, f"VIP still lost after {lost_for:.1f} s: {what}")

    def _arrive(self, inputs: ManagerInputs, decision: LocalDecision | None) -> None:
        if self._now - self._entered_s >= self.config.arrive_hold_s:
            self._go(WalkState.LAND, "arrived: landing")

    def _abort_hold(self, inputs: ManagerInputs, decision: LocalDecision | None) -> None:
        if self._now - self._entered_s >= self.config.abort_hold_s:
            self._go(WalkState.LAND, f"operator abort: held {self.config.abort_hold_s:.0f} s, landing")

    def _land(self, inputs: ManagerInputs, decision: LocalDecision | None) -> None:
        v = inputs.vehicle
        if not v.in_air and not v.armed:
            self._go(WalkState.DONE, "landed and disarmed", ("The drone has landed.", CuePriority.INFO))

    # --- the command -------------------------------------------------------------------------
    def _command_now(self) -> VehicleCommand:
        s = self._state
        if s is WalkState.TAKEOFF:
            return VehicleCommand(CommandKind.ARM_AND_TAKEOFF, self.config.takeoff_height_m)
        if s is WalkState.ACQUIRE:
            return VehicleCommand(CommandKind.START_FOLLOWING if self._following_requested_s is not None else CommandKind.NONE)
        if s is WalkState.SEARCH:
            return VehicleCommand(CommandKind.CLIMB, self._climb_m) if self._climb_m > 0 else VehicleCommand(CommandKind.HOLD)
        return VehicleCommand(_STREAMING[s])
