"""The mock autopilot's navigator: what AUTO.* modes fly (PX4's ``navigator`` module).

Why it is separate from commander: commander decides *which* mode flies
(arming, failsafes), the navigator decides *where* the mode flies (takeoff
climb, hold point, mission legs, return path, landing descent), and hands a
:class:`TrajectorySetpoint` to the position controller every cycle.

The behaviours follow what real PX4 SITL recorded (px4-sih-traces):
takeoff hands over to Hold at about MIS_TAKEOFF_ALT - 0.3 m while still
climbing; waypoints count as reached inside NAV_ACC_RAD while still moving
(the trajectory is re-targeted, which cuts the corner); RTL climbs to a
cone-limited altitude first, then returns, then lands without a pause at
RTL_DESCEND_ALT (RTL_LAND_DELAY = 0); landing slows to MPC_LAND_SPEED below
MPC_LAND_ALT2 and to MPC_LAND_CRWL below MPC_LAND_ALT3.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import development as mavlink

from flightstack.local_frame import LocalFrame
from flightstack.mission_items import (
    MAV_CMD_DO_CHANGE_SPEED,
    MAV_CMD_NAV_LAND,
    MAV_CMD_NAV_LOITER_UNLIM,
    MAV_CMD_NAV_RETURN_TO_LAUNCH,
    MAV_CMD_NAV_TAKEOFF,
    MAV_CMD_NAV_WAYPOINT,
    MAV_FRAME_GLOBAL_INT,
    MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    MAV_FRAME_MISSION,
    MissionItem,
)
from flightstack.px4_modes import Px4Mode
from sitl.position_control import TrajectorySetpoint
from sitl.px4_params import ParameterStore
from sitl.status import (
    LANDED_IN_AIR,
    LANDED_LANDING,
    LANDED_ON_GROUND,
    LANDED_TAKEOFF,
    SEVERITY_INFO,
    VehicleStatus,
)
from sitl.trajectory import AutoMotionLimits, AutoTrajectory

MAV_CMD_NAV_LOITER_TURNS = mavlink.MAV_CMD_NAV_LOITER_TURNS
MAV_CMD_NAV_LOITER_TIME = mavlink.MAV_CMD_NAV_LOITER_TIME
MAV_CMD_NAV_LOITER_TO_ALT = mavlink.MAV_CMD_NAV_LOITER_TO_ALT
MAV_CMD_NAV_DELAY = mavlink.MAV_CMD_NAV_DELAY
# Items PX4 flies to (a position), beyond NAV_WAYPOINT.
POSITION_COMMANDS = {MAV_CMD_NAV_WAYPOINT, MAV_CMD_NAV_LOITER_UNLIM, MAV_CMD_NAV_LOITER_TURNS, MAV_CMD_NAV_LOITER_TIME,
                     MAV_CMD_NAV_LOITER_TO_ALT, MAV_CMD_NAV_LAND, MAV_CMD_NAV_TAKEOFF}
# "DO" and camera/gimbal items PX4 accepts in a mission; the mock has no payload, so they complete at once.
PASS_THROUGH_COMMANDS = {
    MAV_CMD_NAV_DELAY, mavlink.MAV_CMD_DO_JUMP, mavlink.MAV_CMD_DO_SET_SERVO, mavlink.MAV_CMD_DO_LAND_START,
    mavlink.MAV_CMD_DO_SET_ROI_LOCATION, mavlink.MAV_CMD_DO_SET_ROI_NONE, mavlink.MAV_CMD_DO_SET_ROI,
    mavlink.MAV_CMD_DO_MOUNT_CONTROL, mavlink.MAV_CMD_DO_SET_CAM_TRIGG_DIST, mavlink.MAV_CMD_DO_SET_CAM_TRIGG_INTERVAL,
    mavlink.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, mavlink.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE,
    mavlink.MAV_CMD_IMAGE_START_CAPTURE, mavlink.MAV_CMD_IMAGE_STOP_CAPTURE, mavlink.MAV_CMD_DO_TRIGGER_CONTROL,
    mavlink.MAV_CMD_CAMERA_TRACK_POINT, mavlink.MAV_CMD_VIDEO_START_CAPTURE, mavlink.MAV_CMD_VIDEO_STOP_CAPTURE,
    mavlink.MAV_CMD_SET_CAMERA_MODE, mavlink.MAV_CMD_SET_CAMERA_ZOOM, mavlink.MAV_CMD_SET_CAMERA_FOCUS,
    mavlink.MAV_CMD_DO_VTOL_TRANSITION,
}
# Supported mission item commands (others are refused at upload, like PX4's feasibility check).
SUPPORTED_MISSION_COMMANDS = POSITION_COMMANDS | PASS_THROUGH_COMMANDS | {MAV_CMD_NAV_RETURN_TO_LAUNCH, MAV_CMD_DO_CHANGE_SPEED}
# Frames a position item may use (global, float or integer coordinates).
_POSITION_FRAMES = (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, MAV_FRAME_GLOBAL_INT,
                    MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)


class Phase(enum.Enum):
    IDLE = "idle"
    SPOOLUP = "spoolup"
    CLIMB = "climb"
    HOLD = "hold"
    GOTO = "goto"
    RTL_CLIMB = "rtl_climb"
    RTL_RETURN = "rtl_return"
    DESCEND = "descend"
    MISSION_ITEM = "mission_item"
    MISSION_WAIT = "mission_wait"


@dataclass
class MissionExecution:
    """What MISSION_CURRENT / MISSION_ITEM_REACHED report."""

    current_seq: int = 0
    last_reached_seq: int = -1
    finished: bool = False
    started: bool = False


class Navigator:
    """Produces setpoints for the AUTO modes; one instance per vehicle."""

    def __init__(self, params: ParameterStore, frame: LocalFrame, dt_s: float) -> None:
        self.params = params
        self.frame = frame
        self.dt_s = dt_s
        self.trajectory = AutoTrajectory(dt_s)
        self.phase = Phase.IDLE
        self.mission: list[MissionItem] = []
        self.progress = MissionExecution()
        self._takeoff_target: np.ndarray | None = None
        self._goto_after_spoolup: tuple[np.ndarray, AutoMotionLimits] | None = None  # a reposition from the ground
        self._yaw_sp = math.nan
        self._phase_started_s = 0.0
        self._hold_until_s = math.nan
        self.cruise_override_m_s: float | None = None  # DO_CHANGE_SPEED (command or mission item)
        self.requested_takeoff_alt_m = math.nan  # NAV_TAKEOFF's param7 as height above home; NaN = MIS_TAKEOFF_ALT
        self._mission_takeoff = False  # the climb belongs to a NAV_TAKEOFF item (else to a first waypoint)
        self._rtl_alt_z = 0.0
        self._mode: Px4Mode | None = None
        self._descend_xy: np.ndarray | None = None
        self.events: list[str] = []  # "mission_finished", "rtl_requested", "landed_request"

    # --- limits ---------------------------------------------------------------------------
    def _limits(self, cruise_m_s: float | None = None) -> AutoMotionLimits:
        p = self.params
        return AutoMotionLimits(
            horizontal_speed_m_s=cruise_m_s or self.cruise_override_m_s or p["MPC_XY_CRUISE"],
            up_speed_m_s=p["MPC_Z_V_AUTO_UP"],
            down_speed_m_s=p["MPC_Z_V_AUTO_DN"],
            horizontal_accel_m_s2=p["MPC_ACC_HOR"],
            up_accel_m_s2=p["MPC_ACC_UP_MAX"] * 0.5,
            down_accel_m_s2=p["MPC_ACC_DOWN_MAX"] * 0.5,
            jerk_m_s3=p["MPC_JERK_AUTO"],
        )

    def _takeoff_limits(self) -> AutoMotionLimits:
        lim = self._limits()
        return AutoMotionLimits(lim.horizontal_speed_m_s, self.params["MPC_TKO_SPEED"], lim.down_speed_m_s,
                            lim.horizontal_accel_m_s2, 0.5, lim.down_accel_m_s2, 0.5)

    # --- mode entry -------------------------------------------------------------------------
    def activate(self, mode: Px4Mode, status: VehicleStatus, position: np.ndarray, velocity: np.ndarray, yaw_rad: float) -> None:
        """Called by commander when an AUTO mode starts flying."""
        self._mode = mode
        self._goto_after_spoolup = None
        self._yaw_sp = yaw_rad
        self._phase_started_s = status.time_s
        self.trajectory.reset(position, velocity)
        if mode == Px4Mode.TAKEOFF:
            # Takeoff::set_takeoff_position (on_activation) says it; the navigator runs no mode while disarmed
            # (navigator_main.cpp: "Do not execute any state machine while we are disarmed"), so an armed
            # vehicle hears it and a disarmed NAV_TAKEOFF is silent.
            if math.isfinite(self.requested_takeoff_alt_m) and self.requested_takeoff_alt_m > 0:
                self._start_takeoff(status, position, self.requested_takeoff_alt_m)
            else:
                status.announce(SEVERITY_INFO, f"Using default takeoff altitude: {self.params['MIS_TAKEOFF_ALT']:.1f} m")
                # Takeoff::set_takeoff_position: default target = the current altitude (get_takeoff_base_altitude,
                # the global altitude) + MIS_TAKEOFF_ALT, not home + MIS_TAKEOFF_ALT (home is 0.2-0.5 m off).
                home_z = status.home.local_ned_m[2] if status.home else 0.0
                self._start_takeoff(status, position, home_z - position[2] + self.params["MIS_TAKEOFF_ALT"])
        elif mode == Px4Mode.LOITER:
            if status.in_air:
                self.trajectory.brake(self._limits())
                self.phase = Phase.HOLD
            else:
                self.phase = Phase.IDLE
        elif mode == Px4Mode.LAND:
            self._start_descent(status, position)
        elif mode == Px4Mode.RTL:
            self._start_rtl(status, position)
        elif mode == Px4Mode.MISSION:
            self._start_mission(status, position)
        else:
            self.phase = Phase.IDLE

    def _takeoff_altitude_m(self, requested_m: float = math.nan) -> float:
        return requested_m if math.isfinite(requested_m) and requested_m > 0 else self.params["MIS_TAKEOFF_ALT"]


    def _start_takeoff(self, status: VehicleStatus, position: np.ndarray, altitude_above_home_m: float) -> None:
        home_z = status.home.local_ned_m[2] if status.home else 0.0
        self._takeoff_target = np.array([position[0], position[1], home_z - altitude_above_home_m])
        self.phase = Phase.SPOOLUP if not status.in_air else Phase.CLIMB
        if status.in_air:
            self.trajectory.go_to(self._takeoff_target, self._takeoff_limits())
        status.takeoff_started_s = status.time_s

    def _start_descent(self, status: VehicleStatus, position: np.ndarray) -> None:
        self._descend_xy = np.array(position[:2], dtype=float)
        self.phase = Phase.DESCEND if status.in_air else Phase.IDLE
        if status.in_air:
            status.landed_state = LANDED_LANDING

    def return_altitude_m(self, status: VehicleStatus, position: np.ndarray) -> float:
        """RTL return height above home: PX4's cone rule (rtl.cpp, calculate_return_alt_from_cone_half_angle)."""
        p = self.params
        home = status.home.local_ned_m if status.home else np.zeros(3)
        dist = float(math.hypot(position[0] - home[0], position[1] - home[1]))
        return_alt = p["RTL_RETURN_ALT"]
        acc_rad = p["NAV_ACC_RAD"]
        cone_deg = p["RTL_CONE_ANG"]
        if dist <= acc_rad:
            return_alt = 2.0 * dist
        else:
            if cone_deg > 0 and dist <= p["RTL_MIN_DIST"] * 4.0:
                return_alt = min(return_alt, dist / math.tan(math.radians(cone_deg)))
            return_alt = max(return_alt, 2.0 * acc_rad)
        current_alt = home[2] - position[2]
        return max(return_alt, current_alt)

    def _start_rtl(self, status: VehicleStatus, position: np.ndarray) -> None:
        if not status.in_air:
            self.phase = Phase.IDLE
            return
        home = status.home.local_ned_m if status.home else np.zeros(3)
        alt = self.return_altitude_m(status, position)
        amsl = (status.home.altitude_amsl_m if status.home else self.frame.altitude_amsl_m) + alt
        status.announce(SEVERITY_INFO, f"RTL: start return at {amsl:.0f} m ({alt:.0f} m above destination)")
        self._rtl_alt_z = home[2] - alt
        self.trajectory.go_to(np.array([position[0], position[1], self._rtl_alt_z]), self._limits())
        self.phase = Phase.RTL_CLIMB

    def _start_mission(self, status: VehicleStatus, position: np.ndarray) -> None:
        self.progress.started = True
        self.progress.finished = False
        status.announce(SEVERITY_INFO, "Executing Mission")
        self._begin_item(status, position)

    # --- mission ----------------------------------------------------------------------------
    def set_mission(self, items: list[MissionItem]) -> None:
        self.mission = list(items)
        self.progress = MissionExecution(current_seq=next((i.seq for i in items if i.current), 0) if items else 0)
        self.cruise_override_m_s = None

    def set_current(self, seq: int) -> bool:
        if 0 <= seq < len(self.mission):
            self.progress.current_seq = seq
            self.progress.finished = False
            return True
        return False

    def _item_target(self, status: VehicleStatus, item: MissionItem, position: np.ndarray) -> np.ndarray:
        home = status.home
        if item.frame in (MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT):
            alt_amsl = (home.altitude_amsl_m if home else self.frame.altitude_amsl_m) + item.z
        elif item.frame in (MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL):
            alt_amsl = item.z
        else:
            alt_amsl = self.frame.to_global(position)[2]
        if item.x == 0 and item.y == 0:
            lat, lon, _ = self.frame.to_global(position)
        else:
            lat, lon = item.x / 1e7, item.y / 1e7
        return self.frame.to_ned(lat, lon, alt_amsl)

    def _begin_item(self, status: VehicleStatus, position: np.ndarray) -> None:
        seq = self.progress.current_seq
        if seq >= len(self.mission):
            self._finish_mission(status)
            return
        item = self.mission[seq]
        self.phase = Phase.MISSION_ITEM
        self._hold_until_s = math.nan
        if item.command == MAV_CMD_DO_CHANGE_SPEED:
            if item.param2 > 0:
                self.cruise_override_m_s = float(item.param2)
            self._item_reached(status, position)
            return
        if item.command == MAV_CMD_NAV_RETURN_TO_LAUNCH or item.command in PASS_THROUGH_COMMANDS:
            self._item_reached(status, position)
            return
        target = self._item_target(status, item, position)
        if item.command == MAV_CMD_NAV_TAKEOFF or (not status.in_air and item.command == MAV_CMD_NAV_WAYPOINT):
            home_z = status.home.local_ned_m[2] if status.home else 0.0
            height = home_z - target[2]
            status.announce(SEVERITY_INFO, f"Climb to {height:.1f} meters above home")
            self._takeoff_target = np.array([position[0], position[1], target[2]])
            self._mission_takeoff = item.command == MAV_CMD_NAV_TAKEOFF
            if not status.in_air:
                self.phase = Phase.SPOOLUP
                status.takeoff_started_s = status.time_s
            else:
                self.trajectory.go_to(self._takeoff_target, self._limits())
            return
        self.trajectory.go_to(target, self._limits(), self._corner_velocity(status, target, position))
        if math.isfinite(item.param4) and item.command == MAV_CMD_NAV_WAYPOINT:
            self._yaw_sp = math.radians(item.param4)
        else:
            delta = target[:2] - position[:2]
            if float(np.hypot(*delta)) > 1.0:
                self._yaw_sp = math.atan2(delta[1], delta[0])

    def _corner_velocity(self, status: VehicleStatus, target: np.ndarray, position: np.ndarray) -> np.ndarray | None:
        """Speed at a waypoint that the next one follows: PX4 cuts the corner instead of stopping.

        The trajectory passes the waypoint itself at: cruise speed straight on, a quarter of
        sqrt(2 a r) for a 90-degree turn (0.9 m/s with MPC_ACC_HOR 3, NAV_ACC_RAD 2), zero for
        a U-turn.  The vehicle lags the trajectory, so it crosses the acceptance radius at
        ~3.5 m/s (SIH: 1.7-2.1 m/s) and 40 m legs take ~9.7 s (SIH: 11.8 s).
        """
        seq = self.progress.current_seq
        item = self.mission[seq]
        if item.command != MAV_CMD_NAV_WAYPOINT or item.param1 > 0:
            return None
        nxt = next((i for i in self.mission[seq + 1:] if i.command in POSITION_COMMANDS or i.command == MAV_CMD_NAV_RETURN_TO_LAUNCH), None)
        if nxt is None or nxt.command not in (MAV_CMD_NAV_WAYPOINT,):
            return None
        after = self._item_target(status, nxt, target)
        leg_in = target[:2] - position[:2]
        leg_out = after[:2] - target[:2]
        n_in, n_out = float(np.hypot(*leg_in)), float(np.hypot(*leg_out))
        if n_in < 1.0 or n_out < 1.0:
            return None
        angle = math.acos(max(-1.0, min(1.0, float(np.dot(leg_in, leg_out)) / (n_in * n_out))))
        cruise = self._limits().horizontal_speed_m_s
        if angle < math.radians(10.0):
            speed = cruise
        else:
            speed = 0.5 * min(cruise, math.sqrt(2.0 * self.params["MPC_ACC_HOR"] * self.params["NAV_ACC_RAD"])) * (1.0 - angle / math.pi)
        direction = leg_in / n_in
        return np.array([direction[0] * speed, direction[1] * speed, 0.0])

    def _item_reached(self, status: VehicleStatus, position: np.ndarray) -> None:
        seq = self.progress.current_seq
        item = self.mission[seq]
        self.progress.last_reached_seq = seq
        self._report_reached(seq)
        if item.command == MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self._finish_mission(status)
            self.events.append("rtl_requested")
            return
        if seq + 1 >= len(self.mission):
            self._finish_mission(status)
            return
        self.progress.current_seq = seq + 1
        self._begin_item(status, position)

    def _report_reached(self, seq: int) -> None:
        """Queue MISSION_ITEM_REACHED for ``seq``, superseding one queued by the same cycle.

        PX4's navigator sets ``mission_result.seq_reached`` for every item it completes
        (``MissionBase::set_mission_item_reached``), and the mavlink module sends only the
        latest value it reads (``MavlinkMissionManager::send``).  An item that completes at
        once (DO_CHANGE_SPEED, an RTL item) overwrites the waypoint reached just before it,
        which is never reported: a MAVSDK mission WP, SPEED, WP, SPEED, WP, SPEED, RTL
        reports 1, 3, 6, and the SIH mission trace skips its last waypoint before RTL.
        Events are drained every cycle, so any reached still queued belongs to this cycle.
        """
        self.events = [e for e in self.events if not e.startswith("reached:")]
        self.events.append(f"reached:{seq}")

    def _finish_mission(self, status: VehicleStatus) -> None:
        self.progress.finished = True
        self.phase = Phase.HOLD if status.in_air else Phase.IDLE
        self.trajectory.brake(self._limits())
        status.announce(SEVERITY_INFO, "Mission finished, loitering")
        self.events.append("mission_finished")

    def _mission_item_update(self, status: VehicleStatus, position: np.ndarray, velocity: np.ndarray) -> None:
        item = self.mission[self.progress.current_seq]
        if item.command == MAV_CMD_NAV_LOITER_UNLIM:
            return
        target = self.trajectory.target_position
        dist_h = float(math.hypot(*(target[:2] - position[:2])))
        dist_v = abs(target[2] - position[2])
        acc_rad = item.param2 if item.command == MAV_CMD_NAV_WAYPOINT and item.param2 > 0 else self.params["NAV_ACC_RAD"]
        if item.command == MAV_CMD_NAV_LAND:
            if dist_h < acc_rad and self.trajectory.finished:
                self._start_descent(status, position)
            return
        if dist_h <= acc_rad and dist_v <= self.params["NAV_MC_ALT_RAD"]:
            hold_s = item.param1 if item.command in (MAV_CMD_NAV_WAYPOINT, MAV_CMD_NAV_LOITER_TIME) else 0.0
            if hold_s > 0:
                if not math.isfinite(self._hold_until_s):
                    self._hold_until_s = status.time_s + hold_s
                    self.trajectory.go_to(target, self._limits())
                if status.time_s < self._hold_until_s:
                    return
            self._item_reached(status, position)

    # --- per-cycle update ---------------------------------------------------------------------
    def update(self, status: VehicleStatus, position: np.ndarray, velocity: np.ndarray, yaw_rad: float) -> TrajectorySetpoint:
        """One navigator cycle; returns the setpoint for the position controller."""
        if self.phase == Phase.IDLE:
            return TrajectorySetpoint(position_ned_m=position.copy(), yaw_rad=yaw_rad)

        if self.phase == Phase.SPOOLUP:
            return self._spoolup(status, position, yaw_rad)

        if self.phase == Phase.CLIMB:
            sp = self._climb(status, position)
            if sp is not None:
                return sp

        if self.phase == Phase.MISSION_ITEM:
            self._mission_item_update(status, position, velocity)

        if self.phase == Phase.RTL_CLIMB:
            if abs(position[2] - self._rtl_alt_z) < 0.5 or self.trajectory.finished:
                home = status.home.local_ned_m if status.home else np.zeros(3)
                self.trajectory.go_to(np.array([home[0], home[1], self._rtl_alt_z]), self._limits())
                delta = home[:2] - position[:2]
                if float(np.hypot(*delta)) > 1.0:
                    self._yaw_sp = math.atan2(delta[1], delta[0])
                self.phase = Phase.RTL_RETURN
        elif self.phase == Phase.RTL_RETURN:
            home = status.home.local_ned_m if status.home else np.zeros(3)
            if self.trajectory.finished or float(math.hypot(*(home[:2] - position[:2]))) < 0.3 and abs(velocity[0]) + abs(velocity[1]) < 0.3:
                status.announce(SEVERITY_INFO, "RTL: land at destination")
                self._descend_xy = home[:2].copy()
                self.phase = Phase.DESCEND
                status.landed_state = LANDED_LANDING
                if status.home is not None:
                    self._yaw_sp = status.home.yaw_rad if math.isfinite(status.home.yaw_rad) else self._yaw_sp

        if self.phase == Phase.DESCEND:
            return self._descend(status, position)

        pos_sp, vel_sp, acc_sp = self.trajectory.step()
        if self.phase in (Phase.MISSION_ITEM, Phase.RTL_RETURN, Phase.GOTO):
            self.trajectory.pull_towards(position, self.params["MPC_XY_TRAJ_P"], self.params["MPC_XY_ERR_MAX"], self.dt_s)
        return TrajectorySetpoint(position_ned_m=pos_sp.copy(), velocity_ned_m_s=vel_sp.copy(), acceleration_ned_m_s2=acc_sp.copy(), yaw_rad=self._yaw_sp)

    def _spoolup(self, status: VehicleStatus, position: np.ndarray, yaw_rad: float) -> TrajectorySetpoint:
        """Motors spin up, then the takeoff ramp (MPC_TKO_RAMP_T) raises the climb command.

        PX4 lifts off only near the end of the ramp (4.1 s after NAV_TAKEOFF on SIH).
        """
        spool = self.params["COM_SPOOLUP_TIME"]
        ramp = self.params["MPC_TKO_RAMP_T"]
        t_arm = status.arm_time_s if math.isfinite(status.arm_time_s) else status.time_s
        t0 = max(status.takeoff_started_s, t_arm + spool)
        elapsed = status.time_s - t0
        if elapsed >= 0.0 and status.landed_state == LANDED_ON_GROUND and status.time_s - status.takeoff_started_s >= 1.7:
            status.landed_state = LANDED_TAKEOFF
            status.announce(SEVERITY_INFO, "Takeoff detected")
        if elapsed < ramp * 0.85:
            # The ramp: thrust comes up from idle; the vehicle stays on the ground until near its end.
            return TrajectorySetpoint(position_ned_m=np.array([position[0], position[1], math.nan]),
                                      velocity_ned_m_s=np.array([math.nan, math.nan, 0.3]), yaw_rad=yaw_rad)
        self.trajectory.reset(np.array([position[0], position[1], position[2]]))
        if self._goto_after_spoolup is not None:
            target, limits = self._goto_after_spoolup
            self._goto_after_spoolup = None
            self.trajectory.go_to(target, limits)
            self.phase = Phase.GOTO
        else:
            self.trajectory.go_to(self._takeoff_target, self._takeoff_limits())
            self.phase = Phase.CLIMB
        if status.landed_state == LANDED_ON_GROUND:
            status.landed_state = LANDED_TAKEOFF
            status.announce(SEVERITY_INFO, "Takeoff detected")
        return TrajectorySetpoint(position_ned_m=position.copy(), yaw_rad=yaw_rad)

    def _climb(self, status: VehicleStatus, position: np.ndarray) -> TrajectorySetpoint | None:
        target = self._takeoff_target
        if target is None:
            return None
        if self._mode == Px4Mode.TAKEOFF:
            # PX4 hands over to Hold once the altitude is within the altitude acceptance radius, still climbing:
            # MissionBlock::is_mission_item_reached_or_completed (NAV_CMD_TAKEOFF, rotary wing) takes
            # NAV_MC_ALT_RAD (0.8 m), halved where the takeoff altitude is below it ("require only altitude").
            home_z = status.home.local_ned_m[2] if status.home else 0.0
            takeoff_alt = home_z - target[2]  # PX4: the item's altitude above home
            alt_rad = self.params["NAV_MC_ALT_RAD"]
            if 0.0 < takeoff_alt < alt_rad:
                alt_rad = takeoff_alt / 2.0
            if position[2] <= target[2] + alt_rad:
                status.landed_state = LANDED_IN_AIR
                self.events.append("takeoff_done")
                self.phase = Phase.GOTO  # keep flying the climb trajectory to the target
            return None
        # Mission takeoff: reached inside NAV_MC_ALT_RAD.
        if abs(position[2] - target[2]) <= self.params["NAV_MC_ALT_RAD"]:
            status.landed_state = LANDED_IN_AIR
            if self._mission_takeoff:
                self.phase = Phase.MISSION_ITEM
                self._item_reached(status, position)
            else:
                self.phase = Phase.MISSION_ITEM
                self._begin_item(status, position)
        return None

    def _descend(self, status: VehicleStatus, position: np.ndarray) -> TrajectorySetpoint:
        p = self.params
        home_z = status.home.local_ned_m[2] if status.home else 0.0
        height = max(0.0, -position[2])  # above the ground under the vehicle (flat world)
        alt1, alt2 = p["MPC_LAND_ALT1"], p["MPC_LAND_ALT2"]
        land_v, auto_dn = p["MPC_LAND_SPEED"], p["MPC_Z_V_AUTO_DN"]
        if height > alt1:
            vz = auto_dn
        elif height > alt2:
            vz = land_v + (auto_dn - land_v) * (height - alt2) / max(alt1 - alt2, 1e-3)
        else:
            vz = land_v
        if height < p["MPC_LAND_ALT3"] and p["MPC_LAND_CRWL"] > 0:
            vz = min(vz, p["MPC_LAND_CRWL"])
        xy = self._descend_xy if self._descend_xy is not None else position[:2]
        if status.landed_state == LANDED_ON_GROUND:
            vz = 0.3
        del home_z
        return TrajectorySetpoint(position_ned_m=np.array([xy[0], xy[1], math.nan]),
                                  velocity_ned_m_s=np.array([0.0, 0.0, vz]), yaw_rad=self._yaw_sp)

    def go_to(self, status: VehicleStatus, target_ned_m: np.ndarray, yaw_rad: float, speed_m_s: float | None) -> None:
        """DO_REPOSITION: fly to a point and hold there (PX4's ``Loiter::reposition``, in AUTO.LOITER).

        PX4 flies a reposition whenever armed: on the ground (a takeoff just begun, or
        armed in Hold) the position controller's takeoff ramp lifts the vehicle off
        towards the point, as a takeoff would, and it flies there from the climb.
        """
        limits = self._limits(speed_m_s if speed_m_s and speed_m_s > 0 else None)
        if math.isfinite(yaw_rad):
            self._yaw_sp = yaw_rad
        if not status.in_air:
            self._goto_after_spoolup = (np.array(target_ned_m, dtype=float), limits)
            self.phase = Phase.SPOOLUP
            status.takeoff_started_s = status.time_s
            return
        self.trajectory.go_to(target_ned_m, limits)
        self.phase = Phase.GOTO

    @property
    def is_landing(self) -> bool:
        return self.phase == Phase.DESCEND

    def on_landed(self) -> None:
        """Touchdown confirmed by the land detector; a mission's LAND item counts as reached then."""
        self.phase = Phase.IDLE
        if self._mode == Px4Mode.MISSION and self.mission and not self.progress.finished:
            seq = self.progress.current_seq
            if 0 <= seq < len(self.mission) and self.mission[seq].command == MAV_CMD_NAV_LAND:
                self.progress.last_reached_seq = seq
                self.progress.finished = True
                self._report_reached(seq)
                self.events.append("mission_finished")


def mission_item_supported(item: MissionItem) -> bool:
    """PX4's mission feasibility at upload: RTL must be MAV_FRAME_MISSION, commands we know, finite fields."""
    if item.command not in SUPPORTED_MISSION_COMMANDS:
        return False
    if item.command == MAV_CMD_NAV_RETURN_TO_LAUNCH and item.frame != MAV_FRAME_MISSION:
        return False
    if item.command in POSITION_COMMANDS:
        if item.frame not in _POSITION_FRAMES:
            return False
        if not (-900000000 <= item.x <= 900000000 and -1800000000 <= item.y <= 1800000000):
            return False
        if not math.isfinite(item.z):
            return False
    return True
