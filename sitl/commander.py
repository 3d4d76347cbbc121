"""The mock autopilot's commander: arming, mode switching, failsafes, land detection.

Why these rules: they are what real PX4 does on the wire (px4-facts.md and
the SIH recordings), including the surprising parts a docs-only mock gets
wrong:

* OFFBOARD is accepted while disarmed on the ground even with no setpoint
  stream (arming is then refused: "Arming denied: Resolve system health
  failures first"); in the air it needs a live stream.
* Offboard loss: after COM_OF_LOSS_T without a setpoint, "Failsafe
  activated", then the COM_OBL_RC_ACT action; with no RC, the Position,
  Altitude and Manual actions become Return.  The intended mode stays
  OFFBOARD, system_status becomes CRITICAL.
* After a landing auto-disarm the displayed mode reverts to the last mode the
  user chose.
* Land detection lags touchdown (~3.6 s on SIH), then COM_DISARM_LAND.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import development as mavlink

from flightstack.px4_modes import Px4Mode
from sitl.px4_params import ParameterStore
from sitl.status import (
    LANDED_IN_AIR,
    LANDED_LANDING,
    LANDED_ON_GROUND,
    LANDED_TAKEOFF,
    SEVERITY_CRITICAL,
    SEVERITY_INFO,
    SEVERITY_WARNING,
    VehicleStatus,
)

# MAV_RESULT: commander's verdicts, which the receiver sends back as the COMMAND_ACK.
ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
TEMPORARILY_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = mavlink.MAV_RESULT_DENIED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
FAILED = mavlink.MAV_RESULT_FAILED
IN_PROGRESS = mavlink.MAV_RESULT_IN_PROGRESS

# Modes that need a pilot's sticks; the mock has no RC or MANUAL_CONTROL source.
MANUAL_MODES = {Px4Mode.MANUAL, Px4Mode.ALTCTL, Px4Mode.POSCTL, Px4Mode.STABILIZED, Px4Mode.ACRO}

_PX4_MODE_WORDS = {
    Px4Mode.OFFBOARD: "Offboard",
    Px4Mode.MISSION: "Mission",
    Px4Mode.RTL: "Return",
    Px4Mode.LAND: "Land",
    Px4Mode.TAKEOFF: "Takeoff",
    Px4Mode.LOITER: "Hold",
    Px4Mode.POSCTL: "Position",
    Px4Mode.ALTCTL: "Altitude",
    Px4Mode.MANUAL: "Manual",
    Px4Mode.STABILIZED: "Stabilized",
    Px4Mode.ACRO: "Acro",
    Px4Mode.FOLLOW_TARGET: "Follow Target",
    Px4Mode.PRECLAND: "Precision Landing",
}

# PX4 notices the lost offboard signal ~50 ms after COM_OF_LOSS_T ("Failsafe activated" at 1.05 s on SIH).
OFFBOARD_LOSS_DETECTION_DELAY_S = 0.05

# Time from touchdown to landed_state ON_GROUND, as measured on SIH (9.3 s - 5.6 s).
LAND_DETECT_DELAY_S = 3.6


@dataclass
class ModeChange:
    """What the autopilot must do after a decision: (re)activate the navigator for a mode."""

    mode: Px4Mode


class Commander:
    """Decides arming and modes; the autopilot applies the results to the navigator."""

    def __init__(self, params: ParameterStore, status: VehicleStatus) -> None:
        self.params = params
        self.status = status
        self.last_offboard_setpoint_s = -math.inf
        self._ground_contact_since_s = math.nan
        self._landed_since_s = math.nan
        self._failsafe_pending_s = math.nan
        self._failsafe_action_mode: Px4Mode | None = None
        self._battery_warned = 0
        self.pending_activation: Px4Mode | None = None
        self.flight_terminated = False
        self.mission_valid = False  # a feasible mission is stored (AUTO.MISSION needs one)
        self._landed_after_flight = False  # airborne since arming: the next landing auto-disarms

    # --- helpers ---------------------------------------------------------------------------
    def offboard_signal_present(self) -> bool:
        return (self.status.time_s - self.last_offboard_setpoint_s) <= self.params["COM_OF_LOSS_T"]

    def preflight_ok(self) -> tuple[bool, str]:
        s = self.status
        if not s.gps_ok:
            return False, "Arming denied: GPS fix too low"
        if not s.estimator_ok or s.home is None:
            return False, "Arming denied: Resolve system health failures first"
        return True, ""

    def _activate(self, mode: Px4Mode) -> None:
        self.pending_activation = mode

    # --- arming ----------------------------------------------------------------------------
    def arm(self, force: bool) -> int:
        s = self.status
        if s.armed:
            return ACCEPTED
        if not force:
            ok, reason = self.preflight_ok()
            if not ok:
                s.announce(SEVERITY_CRITICAL, reason)
                return TEMPORARILY_REJECTED
            if s.nav_mode == Px4Mode.OFFBOARD and not self.offboard_signal_present():
                s.announce(SEVERITY_CRITICAL, "Arming denied: Resolve system health failures first")
                return TEMPORARILY_REJECTED
            if s.nav_mode in MANUAL_MODES:
                s.announce(SEVERITY_CRITICAL, "Arming denied: manual control lost")
                return TEMPORARILY_REJECTED
        s.armed = True
        s.arm_time_s = s.time_s
        s.landed_state = LANDED_ON_GROUND
        s.mode_changed = True
        self._landed_since_s = s.time_s
        self._ground_contact_since_s = s.time_s
        s.announce(SEVERITY_INFO, "Armed by external command")
        self._activate(s.nav_mode)
        return ACCEPTED

    def disarm(self, force: bool, reason: str = "Disarmed by external command") -> int:
        s = self.status
        if not s.armed:
            return ACCEPTED
        if not force and s.landed_state not in (LANDED_ON_GROUND,) and s.in_air:
            s.announce(SEVERITY_CRITICAL, "Disarming denied: not landed")
            return DENIED
        self._do_disarm(reason)
        return ACCEPTED

    def _do_disarm(self, reason: str) -> None:
        s = self.status
        s.armed = False
        s.arm_time_s = math.nan
        s.mode_changed = True
        s.announce(SEVERITY_INFO, reason)
        # The displayed mode reverts to the user's intended mode; a failsafe is over.
        s.failsafe = False
        self._failsafe_pending_s = math.nan
        s.set_nav_mode(s.user_mode)
        self._activate(s.user_mode)

    # --- modes ----------------------------------------------------------------------------
    def set_mode(self, mode: Px4Mode, intended: bool = True) -> int:
        """Commander's verdict on a mode request (for DO_SET_MODE, the second COMMAND_ACK).

        ``intended=False`` is for NAV_TAKEOFF/NAV_LAND/NAV_RETURN_TO_LAUNCH: PX4
        flies the mode but keeps the user's intended mode, which is what the
        vehicle shows again after a landing auto-disarm.
        """
        s = self.status
        word = _PX4_MODE_WORDS.get(mode, mode.px4_name)
        if mode in MANUAL_MODES or mode in (Px4Mode.FOLLOW_TARGET, Px4Mode.PRECLAND):
            s.announce(SEVERITY_CRITICAL, f"Switching to {word} is currently not available")
            return TEMPORARILY_REJECTED
        if mode == Px4Mode.OFFBOARD and s.in_air and not self.offboard_signal_present():
            s.announce(SEVERITY_CRITICAL, f"Switching to {word} is currently not available")
            return TEMPORARILY_REJECTED
        if mode != Px4Mode.LOITER and mode != Px4Mode.OFFBOARD and (not s.gps_ok or s.home is None):
            s.announce(SEVERITY_CRITICAL, f"Switching to {word} is currently not available")
            return TEMPORARILY_REJECTED
        if mode == Px4Mode.MISSION and not self.mission_valid:
            s.announce(SEVERITY_CRITICAL, f"Switching to {word} is currently not available")
            return TEMPORARILY_REJECTED
        # TAKEOFF/LAND/RTL while disarmed are accepted, as PX4 does: the mode shows and nothing
        # moves until the vehicle is armed (arming in AUTO.TAKEOFF then takes off).
        s.failsafe = False
        self._failsafe_pending_s = math.nan
        if intended:
            s.set_user_mode(mode)
        else:
            s.set_nav_mode(mode)
        self._activate(mode)
        return ACCEPTED

    def failsafe_mode_for_offboard_loss(self) -> Px4Mode | None:
        """COM_OBL_RC_ACT mapped as PX4 does without RC (None: disarm/terminate)."""
        action = int(self.params["COM_OBL_RC_ACT"])
        if action in (0, 1, 2, 3):
            return Px4Mode.RTL
        if action == 4:
            return Px4Mode.LAND
        if action == 5:
            return Px4Mode.LOITER
        return None

    # --- periodic checks ------------------------------------------------------------------
    def update(self, on_ground_contact: bool, battery_fraction: float, gps_available: bool) -> None:
        s = self.status
        self._update_gps(gps_available)
        if s.armed:
            self._update_offboard_failsafe()
            self._update_land_detector(on_ground_contact)
            self._update_battery(battery_fraction)
        s.offboard_signal = self.offboard_signal_present()

    def _update_gps(self, gps_available: bool) -> None:
        s = self.status
        if s.gps_ok and not gps_available:
            s.announce(SEVERITY_CRITICAL, "GPS lost")
            s.gps_ok = False
            if s.armed and s.in_air and s.nav_mode not in (Px4Mode.LAND,):
                # Without a position estimate PX4 can only descend: Land (it would use Descend).
                s.failsafe = True
                s.announce(SEVERITY_CRITICAL, "Failsafe activated")
                s.set_nav_mode(Px4Mode.LAND)
                self._activate(Px4Mode.LAND)
        elif not s.gps_ok and gps_available and s.estimator_ok:
            s.gps_ok = True

    def _update_offboard_failsafe(self) -> None:
        s = self.status
        if s.nav_mode != Px4Mode.OFFBOARD or s.failsafe:
            return
        age = s.time_s - self.last_offboard_setpoint_s
        loss_t = self.params["COM_OF_LOSS_T"] + OFFBOARD_LOSS_DETECTION_DELAY_S
        if age <= loss_t:
            self._failsafe_pending_s = math.nan
            return
        if not math.isfinite(self._failsafe_pending_s):
            self._failsafe_pending_s = s.time_s
            s.announce(SEVERITY_CRITICAL, "Failsafe activated")
            s.failsafe = True
            s.mode_changed = True
            self._failsafe_action_mode = self.failsafe_mode_for_offboard_loss()
            return

    def apply_pending_failsafe(self) -> None:
        """The mode change lands ~40 ms after "Failsafe activated" (1.05 s -> 1.09 s on SIH)."""
        s = self.status
        if not (s.failsafe and math.isfinite(self._failsafe_pending_s)):
            return
        if s.time_s - self._failsafe_pending_s < 0.04:
            return
        self._failsafe_pending_s = math.nan
        action = self._failsafe_action_mode
        if action is None:
            code = int(self.params["COM_OBL_RC_ACT"])
            if code == 6:
                self.flight_terminated = True
                self._do_disarm("Flight termination active")
            else:
                self._do_disarm("Disarmed by failsafe")
            return
        s.set_nav_mode(action)
        self._activate(action)

    def _update_land_detector(self, on_ground_contact: bool) -> None:
        s = self.status
        t = s.time_s
        if s.landed_state in (LANDED_IN_AIR, LANDED_LANDING):
            if on_ground_contact:
                if not math.isfinite(self._ground_contact_since_s):
                    self._ground_contact_since_s = t
                if t - self._ground_contact_since_s >= LAND_DETECT_DELAY_S:
                    s.landed_state = LANDED_ON_GROUND
                    self._landed_since_s = t
                    s.announce(SEVERITY_INFO, "Landing detected")
            else:
                self._ground_contact_since_s = math.nan
        elif s.landed_state == LANDED_TAKEOFF and not on_ground_contact and s.nav_mode != Px4Mode.TAKEOFF:
            s.landed_state = LANDED_IN_AIR
        if s.landed_state == LANDED_ON_GROUND:
            if not math.isfinite(self._landed_since_s):
                self._landed_since_s = t
            took_off = math.isfinite(s.takeoff_started_s) and s.takeoff_started_s >= s.arm_time_s
            if took_off and t - self._landed_since_s >= self.params["COM_DISARM_LAND"] and self._landed_after_flight:
                self._landed_after_flight = False
                self._do_disarm("Disarmed by landing")
            elif not took_off and t - s.arm_time_s >= self.params["COM_DISARM_PRFLT"] > 0:
                self._do_disarm("Disarmed by auto preflight disarming")
        else:
            self._landed_since_s = math.nan
            self._landed_after_flight = True

    def _update_battery(self, fraction: float) -> None:
        s = self.status
        low, crit = self.params["BAT_LOW_THR"], self.params["BAT_CRIT_THR"]
        if fraction <= crit and self._battery_warned < 2:
            self._battery_warned = 2
            s.announce(SEVERITY_CRITICAL, "Critical battery level!")
            if int(self.params["COM_LOW_BAT_ACT"]) in (1, 3) and s.in_air and s.nav_mode not in (Px4Mode.RTL, Px4Mode.LAND):
                s.failsafe = True
                s.announce(SEVERITY_CRITICAL, "Failsafe activated")
                s.set_nav_mode(Px4Mode.RTL)
                self._activate(Px4Mode.RTL)
        elif fraction <= low and self._battery_warned < 1:
            self._battery_warned = 1
            s.announce(SEVERITY_WARNING, "Low battery level!")
