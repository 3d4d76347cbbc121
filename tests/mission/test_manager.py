"""The walk's decision core in simulated time: a fake vehicle and a VIP on a straight line, no I/O.

Why a fake world and not the mock autopilot: the manager is pure, so every
path (take-off to landing, VIP lost, link lost, a pilot taking over, a clock
fault) can be driven step by step in milliseconds, and each assertion checks
the one decision that matters at the step it matters.
"""

from __future__ import annotations

import ast
import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import pytest

from flightstack.state import FlightMode
from mission.cue_policy import CuePriority, CueScheduler, RouteFeatureLike
from mission.manager import (
    CommandKind,
    ManagerConfig,
    ManagerInputs,
    ManagerOutputs,
    Transition,
    VehicleCommand,
    VehicleSnapshot,
    VipFix,
    WalkManager,
    WalkState,
)
from perception.types import Detection, Heading, Level, LocalDecision, ObstacleAssessment, RoadEdge
from perception.vip_model import VipModel

DT_S = 0.1  # the manager runs at the VIP fix rate (10 Hz) here
ROUTE_M = 60.0
TURN_AT_M = 30.0
S = WalkState


# --- the fake world --------------------------------------------------------------------------
@dataclass(frozen=True)
class FakeCue:
    """Shaped like mission.cues.Cue (what the scheduler reads)."""

    along_m: float
    action: str
    onto: str

    def text(self, distance_m: float | None = None) -> str:
        core = "arrive at the destination" if self.action == "arrive" else (
            f"{self.action} on {self.onto}" if self.action.startswith("head") else f"{self.action} onto {self.onto}")
        if distance_m is None or distance_m < 1.0 or self.action.startswith("head"):
            return core[0].upper() + core[1:]
        return f"in {distance_m:.0f} m {core}"


@dataclass(frozen=True)
class FakeProgress:
    """Shaped like mission.cues.Progress."""

    along_track_m: float
    cross_track_m: float
    remaining_m: float
    next_cue: FakeCue | None
    distance_to_next_cue_m: float


ROUTE_CUES = (FakeCue(0.0, "head north", "Schoolhill"), FakeCue(TURN_AT_M, "turn left", "King Street"), FakeCue(ROUTE_M, "arrive", ""))


def progress_at(along_m: float, cues: tuple[FakeCue, ...] = ROUTE_CUES, length_m: float = ROUTE_M) -> FakeProgress:
    """What mission.cues.RouteTracker reports (same rule for the next cue)."""
    remaining = max(0.0, length_m - along_m)
    ahead = [c for c in cues if c.along_m > along_m + 0.5 or (c.action == "arrive" and remaining > 0.5)]
    cue = ahead[0] if ahead else None
    return FakeProgress(along_m, 0.0, remaining, cue, max(0.0, cue.along_m - along_m) if cue is not None else math.inf)


@dataclass
class FakeVehicle:
    """PX4 as the manager sees it, reacting to each command level like the shell and PX4 would."""

    connected: bool = True
    armed: bool = False
    in_air: bool = False
    mode: FlightMode = FlightMode.HOLD
    height_m: float = 0.0
    battery: float = 0.9
    offboard: bool = False
    refused: str | None = None
    refuse_offboard: str | None = None  # PX4 refuses OFFBOARD with this message
    offboard_never_starts: bool = False
    _offboard_asked_s: float | None = None
    _hold_height_m: float | None = None

    def snapshot(self) -> VehicleSnapshot:
        return VehicleSnapshot(self.connected, self.armed, self.in_air, self.mode, self.height_m, self.battery, self.offboard, self.refused)

    def apply(self, command: VehicleCommand, t: float) -> None:
        k = command.kind
        if k is CommandKind.ARM_AND_TAKEOFF:
            self.armed, self.in_air = True, True
            if self.height_m < command.metres - 0.1:
                self.mode = FlightMode.TAKEOFF
                self.height_m = min(command.metres - 0.1, self.height_m + 1.0 * DT_S)  # PX4 stops a little short
            else:
                self.mode = FlightMode.HOLD
        elif k is CommandKind.START_FOLLOWING:
            if self.refuse_offboard:
                self.refused = self.refuse_offboard
            elif self._offboard_asked_s is None:
                self._offboard_asked_s = t
            elif t - self._offboard_asked_s >= 1.5 and not self.offboard_never_starts:  # prestream, then the mode
                self.offboard, self.mode = True, FlightMode.OFFBOARD
        elif k is CommandKind.HOLD:
            self._hold_height_m = self.height_m if self._hold_height_m is None else self._hold_height_m
        elif k is CommandKind.CLIMB:
            base = self._hold_height_m if self._hold_height_m is not None else self.height_m
            self.height_m = min(base + command.metres, self.height_m + 1.0 * DT_S)
        elif k is CommandKind.FOLLOW:
            self._hold_height_m = None
        elif k is CommandKind.LAND:
            self.offboard, self.mode = False, FlightMode.LAND
            self.height_m = max(0.0, self.height_m - 1.0 * DT_S)
            if self.height_m == 0.0:
                self.in_air, self.armed = False, False
        elif k is CommandKind.STOP_COMMANDING:
            self.offboard = False


@dataclass
class World:
    """A manager, a fake vehicle and a VIP who walks north along the route at VipModel's speed while followed."""

    manager: WalkManager = field(default_factory=WalkManager)
    vehicle: FakeVehicle = field(default_factory=FakeVehicle)
    t: float = 0.0
    vip_along_m: float = 0.0
    fixes: bool = True
    route_id: int = 0
    decision: LocalDecision | None = None
    abort: bool = False
    replan_failed: str | None = None
    features: tuple[RouteFeatureLike, ...] = ()
    outputs: list[ManagerOutputs] = field(default_factory=list)

    def step(self, **override) -> ManagerOutputs:
        fix = VipFix(self.t, (self.vip_along_m, 0.0, 0.0)) if self.fixes else None
        inputs = ManagerInputs(time_s=self.t, vehicle=self.vehicle.snapshot(), vip_fix=fix, decision=self.decision,
                               progress=progress_at(self.vip_along_m), route_id=self.route_id, route_features=self.features,
                               replan_failed=self.replan_failed, abort=self.abort)
        if override:
            inputs = replace(inputs, **override)
        out = self.manager.step(inputs)
        self.outputs.append(out)
        self.vehicle.apply(out.command, self.t)
        if out.command.kind is CommandKind.FOLLOW:
            self.vip_along_m += self.manager.config.vip.walking_speed_m_s * DT_S
        self.t = round(self.t + DT_S, 6)
        return out

    def run_until(self, done, max_s: float = 200.0) -> ManagerOutputs:
        end = self.t + max_s
        while self.t < end:
            out = self.step()
            if done(out):
                return out
        raise AssertionError(f"not reached within {max_s} s; state {self.manager.state}, history {self.manager.history}")

    def until_state(self, state: WalkState, max_s: float = 200.0) -> ManagerOutputs:
        return self.run_until(lambda o: o.state is state, max_s)

    def commands(self) -> list[CommandKind]:
        return [o.command.kind for o in self.outputs]

    def spoken(self) -> list[str]:
        return [c.text for o in self.outputs for c in o.cues]


def changes(kinds: list) -> list:
    """The sequence without repeats (what the shell acts on)."""
    return [k for i, k in enumerate(kinds) if i == 0 or kinds[i - 1] != k]


def car(distance_m: float, level: Level = Level.DANGER, track_id: int | None = None, kind: str = "car") -> ObstacleAssessment:
    return ObstacleAssessment(Detection(kind, (100.0, 100.0, 200.0, 200.0), track_id=track_id), distance_m, distance_m, level)


def heading(name: str = "left") -> Heading:
    return Heading({"left": 0, "straight": 1, "right": 2}[name], 3, {"left": -0.3, "straight": 0.0, "right": 0.3}[name], name, 1.5)


def decision(t: float, *obstacles: ObstacleAssessment, advice: str | None = "left", reroute: bool = False, **kw) -> LocalDecision:
    reasons = ["no partition has room for the VIP: re-route requested"] if reroute else []
    return LocalDecision(heading=None if reroute else heading(advice) if advice else None, obstacles=list(obstacles),
                         reroute=reroute, reasons=reasons, time_s=t, **kw)


def guiding_world(**vehicle) -> World:
    w = World(vehicle=FakeVehicle(**vehicle))
    w.until_state(S.GUIDE, 60.0)
    return w


def all_reasons_given(w: World) -> None:
    assert w.manager.history, "no transitions at all"
    for tr in w.manager.history:
        assert tr.reason.strip() and math.isfinite(tr.time_s), tr


# --- the nominal walk ------------------------------------------------------------------------
def test_nominal_walk_from_preflight_to_done_commands_in_order_and_cues_once():
    w = World()
    w.until_state(S.DONE, 200.0)
    states = [S.PREFLIGHT] + [tr.to_state for tr in w.manager.history]
    assert states == [S.PREFLIGHT, S.TAKEOFF, S.ACQUIRE, S.GUIDE, S.ARRIVE, S.LAND, S.DONE]
    # (NONE for the step take-off ends: PX4 loiters while the manager looks at the fix)
    assert changes(w.commands()) == [CommandKind.ARM_AND_TAKEOFF, CommandKind.NONE, CommandKind.START_FOLLOWING, CommandKind.FOLLOW,
                                     CommandKind.HOLD, CommandKind.LAND, CommandKind.NONE]
    takeoff = next(o for o in w.outputs if o.command.kind is CommandKind.ARM_AND_TAKEOFF)
    assert takeoff.command.metres == pytest.approx(3.5)
    assert sum(o.command_changed for o in w.outputs) == 7
    spoken = w.spoken()
    for text in ("I can see you. Let's go.", "in 12 m turn left onto King Street", "Turn left onto King Street", "You have arrived."):
        assert spoken.count(text) == 1, (text, spoken)
    # the lead cue came 12 m before the turn (VipModel speed x 10 s), the final one ~3 m before it
    lead = next(o for o in w.outputs for c in o.cues if c.text.startswith("in 12 m turn left"))
    final = next(o for o in w.outputs for c in o.cues if c.text == "Turn left onto King Street")
    speed = VipModel().walking_speed_m_s
    guide_start = next(tr.time_s for tr in w.manager.history if tr.to_state is S.GUIDE)
    assert (lead.time_s - guide_start) * speed == pytest.approx(TURN_AT_M - 12.0, abs=2 * speed * DT_S)
    assert (final.time_s - guide_start) * speed == pytest.approx(TURN_AT_M - 3.0, abs=2 * speed * DT_S)
    arrived = next(tr for tr in w.manager.history if tr.to_state is S.ARRIVE)
    assert (arrived.time_s - guide_start) * speed == pytest.approx(ROUTE_M - 3.0, abs=2 * speed * DT_S)
    # the route's own "arrive" cue at the lead distance, but "arrive" itself said once, by ARRIVE
    assert sum("arrive" in t.lower() for t in spoken) == 2
    all_reasons_given(w)
    # and after DONE nothing changes
    for _ in range(5):
        assert w.step().command.kind is CommandKind.NONE
    assert w.manager.state is S.DONE


def test_takeoff_waits_for_height_and_acquire_waits_for_a_fresh_fix():
    w = World(fixes=False)
    w.until_state(S.ACQUIRE, 30.0)
    assert w.vehicle.height_m >= 3.5 - 0.3
    for _ in range(20):
        assert w.step().command.kind is CommandKind.NONE  # PX4 loiters; nothing to follow yet
    w.fixes = True
    assert w.step().command.kind is CommandKind.START_FOLLOWING
    out = w.until_state(S.GUIDE, 10.0)
    assert out.command.kind is CommandKind.FOLLOW


# --- re-route --------------------------------------------------------------------------------
def test_reroute_requests_once_and_guides_again_on_the_new_route():
    w = guiding_world()
    w.run_until(lambda o: w.vip_along_m > 10.0, 30.0)
    w.decision = decision(w.t, reroute=True)
    out = w.step()
    assert out.state is S.REROUTE and out.replan is not None
    assert "re-route" in out.replan.reason and out.replan.vip_position_ned_m is not None
    assert out.replan.along_track_m == pytest.approx(w.vip_along_m, abs=0.2)
    assert out.command.kind is CommandKind.FOLLOW  # the drone keeps the VIP in view meanwhile
    assert any("blocked" in c.text for c in out.cues)
    # the same decision again, and a new one asking again, while waiting: no second request
    assert w.step().replan is None
    w.decision = decision(w.t, reroute=True)
    assert w.step().replan is None and w.manager.state is S.REROUTE
    w.route_id = 1  # the shell installed a new route
    out = w.step()
    assert out.state is S.GUIDE and out.transitions[-1].from_state is S.REROUTE and "new route" in out.transitions[-1].reason
    # the camera still sees the closure right after: no new request within the cooldown ...
    w.decision = decision(w.t, reroute=True)
    assert w.step().state is S.GUIDE
    # ... but after it, a new closure is a new request
    w.run_until(lambda o: o.time_s > out.time_s + ManagerConfig().reroute_cooldown_s, 30.0)
    w.decision = decision(w.t, reroute=True)
    assert w.step().replan is not None
    all_reasons_given(w)


def test_reroute_without_a_route_lands():
    w = guiding_world()
    w.decision = decision(w.t, reroute=True)
    w.step()
    w.replan_failed = "no walkable path between the points"
    out = w.step()
    assert out.state is S.LAND and "no walkable path" in out.transitions[-1].reason
    assert out.command.kind is CommandKind.LAND and out.cues[0].priority is CuePriority.CRITICAL


def test_a_stale_reroute_decision_is_ignored():
    w = guiding_world()
    w.decision = decision(w.t - 5.0, reroute=True)  # perception from 5 s ago
    assert w.step().state is S.GUIDE


# --- VIP lost --------------------------------------------------------------------------------
def test_vip_lost_holds_then_climbs_then_lands():
    cfg = ManagerConfig()
    w = guiding_world()
    w.run_until(lambda o: w.vip_along_m > 5.0, 30.0)
    w.fixes = False
    last_fix_s = w.t - DT_S
    hold = w.until_state(S.HOLD, 10.0)
    assert hold.time_s - last_fix_s == pytest.approx(cfg.vip_lost_after_s, abs=1.5 * DT_S)
    assert hold.command.kind is CommandKind.HOLD and hold.cues[0].priority is CuePriority.CRITICAL
    search = w.until_state(S.SEARCH, 10.0)
    assert search.time_s - hold.time_s == pytest.approx(cfg.vip_lost_hold_s, abs=1.5 * DT_S)
    assert search.command == VehicleCommand(CommandKind.CLIMB, cfg.lost_climb_m)
    land = w.until_state(S.LAND, 60.0)
    assert land.time_s - hold.time_s == pytest.approx(cfg.vip_lost_land_after_s, abs=1.5 * DT_S)
    assert land.command.kind is CommandKind.LAND
    assert changes(w.commands()[-int((land.time_s - hold.time_s) / DT_S) - 2:]) == [CommandKind.FOLLOW, CommandKind.HOLD, CommandKind.CLIMB,
                                                                                   CommandKind.LAND]
    assert w.vehicle.height_m < 3.5 + cfg.lost_climb_m + 0.01
    w.until_state(S.DONE, 60.0)
    all_reasons_given(w)


@pytest.mark.parametrize("found_in", [S.HOLD, S.SEARCH])
def test_vip_reacquired_before_the_timeout_guides_again(found_in):
    w = guiding_world()
    w.fixes = False
    w.until_state(found_in, 20.0)
    w.step()
    w.fixes = True
    out = w.step()
    assert out.state is S.GUIDE and out.command.kind is CommandKind.FOLLOW
    assert "re-acquired" in out.transitions[-1].reason
    assert "I can see you again." in [c.text for c in out.cues]


def test_search_climb_stays_under_the_ceiling():
    cfg = ManagerConfig(takeoff_height_m=9.0)
    w = World(manager=WalkManager(cfg))
    w.until_state(S.GUIDE, 60.0)
    w.fixes = False
    w.until_state(S.HOLD, 20.0)
    held_at_m = w.vehicle.height_m
    out = w.until_state(S.SEARCH, 20.0)
    assert out.command.kind is CommandKind.CLIMB and out.command.metres == pytest.approx(cfg.max_search_height_m - held_at_m, abs=1e-9)
    assert out.command.metres < cfg.lost_climb_m


# --- battery ---------------------------------------------------------------------------------
def test_low_battery_lands_and_says_so_but_a_dip_or_nan_does_not():
    cfg = ManagerConfig()
    w = guiding_world()
    w.vehicle.battery = math.nan  # no battery telemetry: not a reason to land
    for _ in range(30):
        assert w.step().state is S.GUIDE
    w.vehicle.battery = 0.1  # a sag shorter than battery_low_for_s
    for _ in range(int(cfg.battery_low_for_s / DT_S) - 2):
        assert w.step().state is S.GUIDE
    w.vehicle.battery = 0.6
    assert w.step().state is S.GUIDE
    w.vehicle.battery = 0.15
    out = w.until_state(S.LAND, 5.0)
    assert out.command.kind is CommandKind.LAND
    assert "battery" in out.transitions[-1].reason and "Battery low" in out.cues[0].text and out.cues[0].priority is CuePriority.CRITICAL


def test_low_battery_before_takeoff_never_arms():
    w = World(vehicle=FakeVehicle(battery=0.3))
    out = w.step()
    assert out.state is S.DONE and "battery" in out.transitions[-1].reason
    assert all(o.command.kind is CommandKind.NONE for o in [w.step() for _ in range(5)])


# --- link lost, taken over, refused ----------------------------------------------------------
def test_link_lost_stops_commanding_at_once_and_never_commands_again():
    w = guiding_world()
    w.vehicle.connected = False
    out = w.step()
    assert out.state is S.LINK_LOST and out.command.kind is CommandKind.STOP_COMMANDING and out.command_changed
    for _ in range(20):
        assert w.step().command.kind is CommandKind.STOP_COMMANDING
    w.vehicle.connected = True  # the link comes back: still hands off, whatever happens
    w.vehicle.mode = FlightMode.HOLD
    out = w.step()
    assert out.state is S.LINK_RESTORED
    w.decision = decision(w.t, reroute=True)
    w.vehicle.battery = 0.05
    w.vip_along_m += 3.0
    for _ in range(100):
        out = w.step()
        assert out.command.kind is CommandKind.STOP_COMMANDING and out.replan is None and out.state is S.LINK_RESTORED
    w.vehicle.in_air = w.vehicle.armed = False  # PX4's failsafe landed it
    assert w.step().state is S.DONE
    assert all(k in (CommandKind.STOP_COMMANDING, CommandKind.NONE) for k in w.commands()[w.commands().index(CommandKind.STOP_COMMANDING):])
    all_reasons_given(w)


def test_after_the_link_returns_only_the_operator_can_ask_to_land():
    w = guiding_world()
    w.vehicle.connected = False
    w.step()
    w.vehicle.connected = True
    w.step()
    w.abort = True
    out = w.step()
    assert out.state is S.LAND and out.command.kind is CommandKind.LAND and "operator" in out.transitions[-1].reason


@pytest.mark.parametrize("mode", [FlightMode.HOLD, FlightMode.RETURN_TO_LAUNCH, FlightMode.POSCTL, FlightMode.LAND])
def test_taken_over_while_following_stops_commanding_in_the_same_step(mode):
    w = guiding_world()
    w.step()
    w.vehicle.mode = mode  # a pilot, the GCS or a PX4 failsafe
    out = w.step()
    assert out.state is S.TAKEN_OVER and out.command.kind is CommandKind.STOP_COMMANDING
    assert mode.name in out.transitions[-1].reason
    w.vehicle.mode, w.vehicle.offboard = FlightMode.OFFBOARD, True  # even if it comes back: terminal
    w.abort = True
    for _ in range(30):
        assert w.step().command.kind is CommandKind.STOP_COMMANDING
    assert w.manager.state is S.TAKEN_OVER


@pytest.mark.parametrize("state", [S.HOLD, S.ABORT, S.REROUTE])
def test_taken_over_in_every_offboard_state(state):
    w = guiding_world()
    if state is S.HOLD:
        w.fixes = False
    elif state is S.ABORT:
        w.abort = True
    else:
        w.decision = decision(w.t, reroute=True)
    w.until_state(state, 10.0)
    w.vehicle.mode = FlightMode.POSCTL
    assert w.step().command.kind is CommandKind.STOP_COMMANDING


def test_offboard_session_ending_under_us_is_a_takeover():
    w = guiding_world()
    w.vehicle.offboard = False  # flightstack's session ended (OffboardSessionEnded)
    out = w.step()
    assert out.state is S.TAKEN_OVER and out.command.kind is CommandKind.STOP_COMMANDING and "session ended" in out.transitions[-1].reason


def test_pilot_taking_over_during_landing_is_respected():
    w = guiding_world()
    w.abort = True
    w.until_state(S.LAND, 10.0)
    w.step()
    w.vehicle.mode = FlightMode.POSCTL
    out = w.step()
    assert out.state is S.TAKEN_OVER and out.command.kind is CommandKind.STOP_COMMANDING


def test_offboard_refused_stops_commanding_with_the_reason():
    w = World(vehicle=FakeVehicle(refuse_offboard="OFFBOARD rejected: no local position"))
    out = w.until_state(S.TAKEN_OVER, 60.0)
    assert out.command.kind is CommandKind.STOP_COMMANDING
    assert "offboard refused" in out.transitions[-1].reason and "no local position" in out.transitions[-1].reason
    assert CommandKind.FOLLOW not in w.commands()


def test_offboard_never_confirmed_counts_as_refused():
    cfg = ManagerConfig()
    w = World(vehicle=FakeVehicle(offboard_never_starts=True))
    w.run_until(lambda o: o.command.kind is CommandKind.START_FOLLOWING, 60.0)
    asked = w.t - DT_S
    out = w.until_state(S.TAKEN_OVER, 20.0)
    assert out.time_s - asked == pytest.approx(cfg.offboard_start_timeout_s, abs=1.5 * DT_S)
    assert "offboard refused" in out.transitions[-1].reason and out.command.kind is CommandKind.STOP_COMMANDING


def test_takeoff_refused_lands_and_ends():
    w = World()
    w.step()
    w.vehicle.refused = "arming denied: preflight checks"
    w.vehicle.armed = w.vehicle.in_air = False
    out = w.step()
    assert out.state is S.LAND and "preflight checks" in out.transitions[-1].reason
    # the shell still reports that (old) refusal: it is not taken for a refused LAND
    assert w.step().state is S.DONE


def test_takeoff_that_never_reaches_height_lands():
    cfg = ManagerConfig(takeoff_height_m=50.0)  # the fake stops at 49.9 m only after 50 s
    w = World(manager=WalkManager(cfg))
    out = w.until_state(S.LAND, cfg.takeoff_timeout_s + 1.0)
    assert "take-off did not reach" in out.transitions[-1].reason


# --- operator abort --------------------------------------------------------------------------
def test_operator_abort_holds_then_lands():
    cfg = ManagerConfig()
    w = guiding_world()
    w.run_until(lambda o: w.vip_along_m > 5.0, 30.0)
    w.abort = True
    out = w.step()
    assert out.state is S.ABORT and out.command.kind is CommandKind.HOLD and "operator" in out.transitions[-1].reason
    land = w.until_state(S.LAND, 10.0)
    assert land.time_s - out.time_s == pytest.approx(cfg.abort_hold_s, abs=1.5 * DT_S)
    w.until_state(S.DONE, 30.0)
    assert changes(w.commands())[-4:] == [CommandKind.FOLLOW, CommandKind.HOLD, CommandKind.LAND, CommandKind.NONE]


def test_operator_abort_before_takeoff_never_arms():
    w = World(abort=True)
    assert w.step().state is S.DONE
    assert CommandKind.ARM_AND_TAKEOFF not in w.commands()


# --- bad inputs ------------------------------------------------------------------------------
def test_nan_fixes_are_no_fix():
    w = World(fixes=False)
    w.until_state(S.ACQUIRE, 30.0)
    for _ in range(20):  # a NaN fix never starts the follower
        out = w.step(vip_fix=VipFix(w.t, (math.nan, 0.0, 0.0)))
        assert out.command.kind is CommandKind.NONE
    w.step(vip_fix=VipFix(math.nan, (1.0, 0.0, 0.0)))
    w.step(vip_fix=VipFix(w.t + 60.0, (1.0, 0.0, 0.0)))  # stamped a minute in the future: another clock
    assert w.manager.state is S.ACQUIRE and w.manager.rejected_fixes == 22
    w.fixes = True
    w.until_state(S.GUIDE, 10.0)
    w.fixes = False  # now only NaN fixes: the VIP is lost, as with no fix at all
    for _ in range(int(ManagerConfig().vip_lost_after_s / DT_S) + 2):
        out = w.step(vip_fix=VipFix(w.t, (math.nan, math.nan, math.nan)))
    assert out.state is S.HOLD


@pytest.mark.parametrize("bad_time", [math.nan, math.inf, "backwards"])
def test_a_bad_time_lands_without_a_nan_anywhere(bad_time):
    w = guiding_world()
    last = w.t - DT_S
    t = last - 1.0 if bad_time == "backwards" else bad_time
    out = w.step(time_s=t)
    assert out.state is S.LAND and out.command == VehicleCommand(CommandKind.LAND)
    assert "clock fault" in out.transitions[-1].reason
    assert math.isfinite(out.time_s) and math.isfinite(out.transitions[-1].time_s) and out.time_s == pytest.approx(last)
    w.until_state(S.DONE, 30.0)


def test_a_bad_time_before_takeoff_does_not_take_off():
    out = WalkManager().step(ManagerInputs(time_s=math.nan, vehicle=VehicleSnapshot(connected=True)))
    assert out.state is S.DONE and out.command.kind is CommandKind.NONE and out.time_s == 0.0


def test_commands_never_carry_nan_and_transitions_need_reasons():
    with pytest.raises(ValueError):
        VehicleCommand(CommandKind.CLIMB, math.nan)
    with pytest.raises(ValueError):
        VehicleCommand(CommandKind.ARM_AND_TAKEOFF, 0.0)
    with pytest.raises(ValueError):
        VehicleCommand(CommandKind.HOLD, 2.0)
    with pytest.raises(ValueError):
        Transition(0.0, S.GUIDE, S.HOLD, "  ")


def test_nan_height_in_search_holds_instead_of_climbing_blind():
    w = guiding_world()
    w.fixes = False
    w.until_state(S.HOLD, 10.0)
    w.vehicle.height_m = math.nan
    out = w.until_state(S.SEARCH, 10.0)
    assert out.command.kind is CommandKind.HOLD


def test_config_is_checked_and_reads_the_vip_model():
    cfg = ManagerConfig()
    vip = VipModel()
    assert cfg.turn_lead_m == pytest.approx(vip.walking_speed_m_s * cfg.turn_lead_s)
    assert cfg.turn_final_m == pytest.approx(vip.walking_speed_m_s * (cfg.cue_speech_s + vip.t_react_s))
    assert ManagerConfig(vip=VipModel(walking_speed_m_s=0.8)).turn_lead_m == pytest.approx(8.0)
    for bad in ({"vip_lost_after_s": math.nan}, {"battery_land_fraction": 0.6}, {"abort_hold_s": -1.0}, {"vip_lost_hold_s": 40.0}):
        with pytest.raises(ValueError):
            ManagerConfig(**bad)


# --- cues ------------------------------------------------------------------------------------
def scheduler() -> CueScheduler:
    cfg = ManagerConfig()
    return CueScheduler(lead_m=cfg.turn_lead_m, final_m=cfg.turn_final_m, closer_by_m=cfg.warning_closer_by_m,
                        repeat_s=cfg.warning_repeat_s, forget_s=cfg.warning_forget_s)


def test_car_at_2_8_m_four_times_in_2_s_is_said_once():
    cues = scheduler()
    said = [c for i, d in enumerate((2.8, 2.9, 2.7, 2.8)) for c in cues.hazard_cues(10.0 + 0.5 * i, decision(10.0 + 0.5 * i, car(d)))]
    assert [c.text for c in said] == ["Stop! Car 2.8 m ahead. Go left."]
    assert said[0].priority is CuePriority.CRITICAL


def test_a_worse_or_different_warning_is_said_again():
    cues = scheduler()
    t = 0.0

    def say(*obs: ObstacleAssessment, advice: str | None = "left") -> list[str]:
        nonlocal t
        t += 0.5
        return [c.text for c in cues.hazard_cues(t, decision(t, *obs, advice=advice))]

    assert say(car(4.5, Level.WARNING)) == ["Car 4.5 m ahead. Go left."]
    assert say(car(4.2, Level.WARNING)) == []
    assert say(car(2.6, Level.DANGER)) == ["Stop! Car 2.6 m ahead. Go left."]  # level up
    assert say(car(2.5, Level.DANGER)) == []
    assert say(car(0.9, Level.DANGER)) == ["Stop! Car 0.9 m ahead. Go left."]  # 1.6 m nearer than said
    assert say(car(0.9, Level.DANGER), advice="right") == ["Stop! Car 0.9 m ahead. Go right."]  # another way round
    assert say(car(0.9, Level.DANGER), advice=None) == ["Stop! Car 0.9 m ahead. No way past."]
    assert say(car(0.9, Level.DANGER), car(1.5, Level.DANGER, kind="bicycle"), advice=None) == []  # the worst one is unchanged
    assert say(car(2.0, Level.DANGER, kind="bicycle"), advice=None) == ["Stop! Bicycle 2.0 m ahead. No way past."]  # another object


def test_tracked_objects_of_one_kind_are_told_apart_and_warnings_repeat_after_a_while():
    cues = scheduler()
    assert len(cues.hazard_cues(0.0, decision(0.0, car(2.0, track_id=1)))) == 1
    assert len(cues.hazard_cues(0.5, decision(0.5, car(2.0, track_id=1)))) == 0
    assert len(cues.hazard_cues(1.0, decision(1.0, car(1.9, track_id=2)))) == 1  # a second car
    for i in range(2, 20):
        assert cues.hazard_cues(0.5 * i + 1.0, decision(0.5 * i + 1.0, car(1.9, track_id=2))) == []
    assert len(cues.hazard_cues(11.0, decision(11.0, car(1.9, track_id=2)))) == 1  # repeat_s since it was said
    # gone for longer than forget_s, then back: news again
    cues.hazard_cues(20.0, decision(20.0))
    assert len(cues.hazard_cues(20.5, decision(20.5, car(1.9, track_id=2)))) == 1


def test_untracked_people_are_told_apart_by_where_they_stand():
    """Without a tracker a crowd is not one "person": the crowd walk said "Stop! Person 1.1 m ahead", then
    walked into the next person 3 s later, unwarned (by kind alone it was not news for 10 s)."""
    cues = scheduler()

    def person(distance_m: float, north_m: float, east_m: float) -> ObstacleAssessment:
        return replace(car(distance_m, kind="person"), ground_ne_m=(north_m, east_m))

    assert [c.text for c in cues.hazard_cues(0.0, decision(0.0, person(1.1, 0.0, 10.0)))] == ["Stop! Person 1.1 m ahead. Go left."]
    # the same person, a little further round their body as the VIP passes: not news
    assert cues.hazard_cues(0.5, decision(0.5, person(0.9, 0.3, 10.1))) == []
    # the next person, 3 m on, standing still while the first is passed: news as soon as they are the nearest
    # (one obstacle per decision: the nearest, still the first, is not news)
    assert cues.hazard_cues(1.0, decision(1.0, person(0.9, 0.3, 10.2), person(3.0, 0.1, 13.0))) == []
    said = cues.hazard_cues(1.5, decision(1.5, person(2.9, 0.1, 13.0)))
    assert [c.text for c in said] == ["Stop! Person 2.9 m ahead. Go left."]
    # a person seen walking (0.6 m a decision) keeps their name: not said again
    assert cues.hazard_cues(2.0, decision(2.0, person(2.5, 0.1, 12.4))) == []
    # and with no ground position (no depth, box above the horizon) they are told apart by kind, as before
    assert cues.hazard_cues(2.5, decision(2.5, car(2.0, kind="person"))) != []
    assert cues.hazard_cues(3.0, decision(3.0, car(2.0, kind="person"))) == []


def test_a_warning_that_asks_nothing_new_waits_for_the_last_cue_to_be_said():
    cfg = ManagerConfig()
    cues = CueScheduler(lead_m=cfg.turn_lead_m, final_m=cfg.turn_final_m, closer_by_m=cfg.warning_closer_by_m,
                        repeat_s=cfg.warning_repeat_s, forget_s=cfg.warning_forget_s, warning_gap_s=cfg.warning_gap_s)

    def said(t: float, *obs: ObstacleAssessment, advice: str = "left") -> list[str]:
        return [c.text for c in cues.hazard_cues(t, decision(t, *obs, advice=advice))]

    def person(track_id: int, distance_m: float, level: Level = Level.WARNING) -> ObstacleAssessment:
        return car(distance_m, level, track_id=track_id, kind="person")

    assert said(0.0, person(1, 9.0)) == ["Person 9.0 m ahead. Go left."]
    assert said(0.5, person(2, 8.0)) == []  # another person, the same way round: after the last cue is said
    assert said(1.0, person(3, 7.0), advice="right") == ["Person 7.0 m ahead. Go right."]  # a new instruction: at once
    assert said(1.5, person(4, 3.0, Level.DANGER), advice="right") == ["Stop! Person 3.0 m ahead. Go right."]  # danger
    assert said(2.0, person(2, 7.5), advice="right") == []
    assert said(4.5, person(2, 7.0), advice="right") == ["Person 7.0 m ahead. Go right."]  # still news 3 s on


def test_a_danger_still_in_the_vips_way_is_said_again_after_they_had_time_to_act():
    """"Stop! Person 1.1 m ahead." said once: the VIP stood, then walked on into that person 4.5 s later
    (crowded seed 1).  Still in their lane ``danger_repeat_s`` on, it is said again; beside them, it is not."""
    cfg = ManagerConfig()
    cues = CueScheduler(lead_m=cfg.turn_lead_m, final_m=cfg.turn_final_m, closer_by_m=cfg.warning_closer_by_m,
                        repeat_s=cfg.warning_repeat_s, forget_s=cfg.warning_forget_s, danger_repeat_s=cfg.danger_repeat_s)

    def person(distance_m: float, in_lane: bool) -> ObstacleAssessment:
        return replace(car(distance_m, kind="person", track_id=7), in_lane=in_lane)

    def said(t: float, o: ObstacleAssessment) -> list[str]:
        return [c.text for c in cues.hazard_cues(t, decision(t, o, advice="right"))]

    assert said(0.0, person(1.1, True)) == ["Stop! Person 1.1 m ahead. Go right."]
    assert said(0.5 * cfg.danger_repeat_s, person(1.1, True)) == []
    assert said(cfg.danger_repeat_s, person(1.0, True)) == ["Stop! Person 1.0 m ahead. Go right."]
    # stepped out of their way: passing beside the person is not a reason to stop again
    assert said(2.0 * cfg.danger_repeat_s + 0.1, person(0.8, False)) == []
    with pytest.raises(ValueError, match="danger_repeat_s"):
        CueScheduler(lead_m=12.0, final_m=3.0, closer_by_m=1.5, repeat_s=10.0, forget_s=5.0, danger_repeat_s=float("nan"))


def test_road_edge_warning_once_per_interval():
    cues = scheduler()
    edge = [RoadEdge("left", (0.0, 0.0, 10.0, 10.0), 20.0, True)]
    first = cues.hazard_cues(0.0, decision(0.0, advice="straight", road_edges=edge))
    assert [c.text for c in first] == ["Edge of the path on your left: move right."]
    assert all(cues.hazard_cues(0.5 * i, decision(0.5 * i, advice="straight", road_edges=edge)) == [] for i in range(1, 15))


def test_no_step_away_from_the_edge_towards_a_danger_just_beside_the_lane():
    """At the verge's edge, "move left" stepped the crowd walk's VIP into the person 0.7 m to their left: with
    a danger just beside the lane on that side (LocalDecision.flank) the edge is said, no step."""
    edge = [RoadEdge("right", (0.0, 0.0, 10.0, 10.0), 20.0, True)]
    texts = [c.text for c in scheduler().hazard_cues(0.0, decision(0.0, advice="straight", road_edges=edge, flank=-1))]
    assert texts == ["Edge of the path on your right."]
    texts = [c.text for c in scheduler().hazard_cues(0.0, decision(0.0, advice="straight", road_edges=edge, flank=1))]
    assert texts == ["Edge of the path on your right: move left."]


def test_manager_says_the_car_once_in_guide():
    w = guiding_world()
    for _ in range(4):  # four decisions, 0.5 s apart
        w.decision = decision(w.t, car(2.8))
        for _ in range(5):
            w.step()
    assert w.spoken().count("Stop! Car 2.8 m ahead. Go left.") == 1


def test_route_features_are_announced_ahead_and_again_close():
    from mission.route_features import RouteFeature

    w = guiding_world()
    w.features = (RouteFeature("steps", 20.0, 57.0, -2.0),)
    w.run_until(lambda o: w.vip_along_m > 25.0, 60.0)
    spoken = w.spoken()
    assert spoken.count("Steps in 12 m.") == 1 and spoken.count("Steps now.") == 1
    cue = next(c for o in w.outputs for c in o.cues if c.text == "Steps in 12 m.")
    assert cue.priority is CuePriority.WARNING


def test_osm_route_features_are_said_in_their_own_words():
    """A feature from the map (mission.route_features) says what its tags say, and steps get "now" at the last metres."""
    from mission.route_features import RouteFeature

    w = guiding_world()
    w.features = (RouteFeature("steps", 20.0, 57.0, -2.0, {"incline": "down", "step_count": 12}),
                  RouteFeature("crossing", 40.0, 57.0, -2.0, {"signals": True, "type": "traffic_signals"}))
    w.run_until(lambda o: w.vip_along_m > 45.0, 80.0)
    said = [t for t in w.spoken() if "teps" in t or "rossing" in t]
    assert said[0].startswith("Steps down in 12 m") and "12 steps" in said[0]
    assert said[1] == "Steps down now."
    assert said[2].startswith("Crossing with traffic lights in 12 m") and len(said) == 3  # a crossing: one announcement


def test_cues_come_most_urgent_first():
    w = guiding_world()
    w.run_until(lambda o: TURN_AT_M - w.vip_along_m <= 12.0, 60.0)  # the next step's progress is inside the lead distance
    w.decision = decision(w.t, car(2.0))
    out = w.step()
    assert len(out.cues) == 2
    assert [c.priority for c in out.cues] == sorted((c.priority for c in out.cues), reverse=True)
    assert out.cues[0].priority is CuePriority.CRITICAL


def test_protocols_match_mission_cues():
    """The manager reads mission.cues.Progress and Cue, and mission.route_features.RouteFeature, through protocols
    (importing mission.cues loads osmnx, ~3 s):
    check the names here so a renamed field fails a test, not a walk."""
    tree = ast.parse((Path(__file__).resolve().parents[2] / "mission" / "cues.py").read_text())
    classes = {n.name: n for n in tree.body if isinstance(n, ast.ClassDef)}
    progress_fields = {n.target.id for n in classes["Progress"].body if isinstance(n, ast.AnnAssign)}
    cue_fields = {n.target.id for n in classes["Cue"].body if isinstance(n, ast.AnnAssign)}
    assert {"along_track_m", "remaining_m", "next_cue", "distance_to_next_cue_m"} <= progress_fields
    assert {"along_m", "action", "onto"} <= cue_fields
    assert "text" in {n.name for n in classes["Cue"].body if isinstance(n, ast.FunctionDef)}
    features = ast.parse((Path(__file__).resolve().parents[2] / "mission" / "route_features.py").read_text())
    feature = next(n for n in features.body if isinstance(n, ast.ClassDef) and n.name == "RouteFeature")
    assert {"along_m", "kind"} <= {n.target.id for n in feature.body if isinstance(n, ast.AnnAssign)}
    assert {"text", "final_text"} <= {n.name for n in feature.body if isinstance(n, ast.FunctionDef)}


def test_route_cues_head_once_and_again_on_a_new_route():
    cues = scheduler()
    head = FakeProgress(0.0, 0.0, ROUTE_M, ROUTE_CUES[0], 0.0)
    assert [c.text for c in cues.route_cues(0.0, head)] == ["Head north on Schoolhill"]
    assert cues.route_cues(0.1, head) == []
    near = progress_at(TURN_AT_M - 2.0)  # first seen inside the final distance: only "now"
    assert [c.text for c in cues.route_cues(1.0, near)] == ["Turn left onto King Street"]
    assert cues.route_cues(1.1, progress_at(TURN_AT_M - 1.0)) == []
    cues.reset_route()
    assert [c.text for c in cues.route_cues(2.0, near)] == ["Turn left onto King Street"]
    assert cues.route_cues(3.0, FakeProgress(math.nan, 0.0, math.nan, None, math.inf)) == []


def test_straight_on_past_something_in_the_lane_is_said_as_a_step_its_way_round():
    """The centre partition's gap on the way round may be only 0.36 m off the VIP's line (under the 0.1 rad
    at which "straight" becomes "slightly left"); said "straight", the VIP walks on into what is in their lane."""
    from mission.cue_policy import _advice
    from perception.types import PassingSide

    straight = Heading(1, 3, -0.05, "straight", 1.0)
    assert _advice(LocalDecision(heading=straight)) == "straight"
    assert _advice(LocalDecision(heading=straight, passing=PassingSide(-1, (3.0, 0.3)))) == "slightly left"
    assert _advice(LocalDecision(heading=straight, passing=PassingSide(1, (3.0, -0.3)))) == "slightly right"
    # dead ahead (either side as near): the angle decides, as before
    assert _advice(LocalDecision(heading=Heading(1, 3, 0.2, "straight", 1.0), passing=PassingSide(0, (3.0, 0.0)))) == "slightly right"
    assert _advice(LocalDecision(heading=Heading(0, 3, -0.4, "left", 1.0), passing=PassingSide(1, (3.0, -0.3)))) == "left"
