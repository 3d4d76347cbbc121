"""A simulated PX4 multicopter without MAVLink: the airframe plus PX4's position cascade.

Why: controller tests (MPC, follower) need the same response the mock
autopilot flies with in OFFBOARD, but in simulated time and without sockets,
so that a 100 s walk runs in a second of CPU.  The mock autopilot uses this
very class for its vehicle, so both see identical dynamics.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controllers.angles import wrap_pi
from sitl.position_control import ControlOutput, PositionControlGains, PositionController, TrajectorySetpoint
from sitl.px4_params import ParameterStore
from sitl.vehicle_model import AirframeParams, MulticopterModel, TruthState, WindModel

__all__ = ["SimulatedVehicle", "TrajectorySetpoint", "VehicleLimits", "TruthState"]


@dataclass(frozen=True)
class VehicleLimits:
    """PX4 limits a planner should respect (from the autopilot's parameters)."""

    mpc_xy_vel_max_m_s: float
    mpc_xy_cruise_m_s: float
    mpc_acc_hor_max_m_s2: float
    mpc_acc_hor_m_s2: float
    mpc_jerk_auto_m_s3: float
    mpc_jerk_max_m_s3: float
    mpc_z_vel_max_up_m_s: float
    mpc_z_vel_max_dn_m_s: float
    mpc_acc_up_max_m_s2: float
    mpc_acc_down_max_m_s2: float
    mpc_tiltmax_air_deg: float

    @classmethod
    def from_params(cls, params: ParameterStore) -> VehicleLimits:
        return cls(
            mpc_xy_vel_max_m_s=params["MPC_XY_VEL_MAX"],
            mpc_xy_cruise_m_s=params["MPC_XY_CRUISE"],
            mpc_acc_hor_max_m_s2=params["MPC_ACC_HOR_MAX"],
            mpc_acc_hor_m_s2=params["MPC_ACC_HOR"],
            mpc_jerk_auto_m_s3=params["MPC_JERK_AUTO"],
            mpc_jerk_max_m_s3=params["MPC_JERK_MAX"],
            mpc_z_vel_max_up_m_s=params["MPC_Z_VEL_MAX_UP"],
            mpc_z_vel_max_dn_m_s=params["MPC_Z_VEL_MAX_DN"],
            mpc_acc_up_max_m_s2=params["MPC_ACC_UP_MAX"],
            mpc_acc_down_max_m_s2=params["MPC_ACC_DOWN_MAX"],
            mpc_tiltmax_air_deg=params["MPC_TILTMAX_AIR"],
        )


class SimulatedVehicle:
    """Tracks a :class:`TrajectorySetpoint` like PX4 in OFFBOARD, in simulated time.

    ``step(dt_s)`` sub-steps the physics at ``physics_rate_hz`` (PX4 SIH runs
    lockstep at 250 Hz; 250 is the default here too).
    """

    def __init__(
        self,
        seed: int | None = 0,
        params: ParameterStore | None = None,
        airframe: AirframeParams | None = None,
        wind: WindModel | None = None,
        physics_rate_hz: float = 250.0,
    ) -> None:
        self.params_store = params or ParameterStore()
        self.params = VehicleLimits.from_params(self.params_store)
        self.model = MulticopterModel(airframe, wind, seed)
        self.controller = PositionController(PositionControlGains.from_params(self.params_store))
        self._setpoint = TrajectorySetpoint()
        self._physics_dt_s = 1.0 / physics_rate_hz
        self._carry_s = 0.0
        self.armed = True
        self.last_output: ControlOutput | None = None

    @property
    def state(self) -> TruthState:
        return self.model.state

    def reset(self, position_ned_m: np.ndarray, yaw_rad: float = 0.0, in_air: bool = True) -> None:
        """Place the vehicle; ``in_air`` starts it hovering with thrust equal to weight."""
        self.model.reset(position_ned_m, yaw_rad, in_air)
        self.controller.reset()
        self._setpoint = TrajectorySetpoint(position_ned_m=np.array(position_ned_m, dtype=float), yaw_rad=yaw_rad)

    def set_setpoint(self, setpoint: TrajectorySetpoint) -> None:
        """Replace the setpoint; a setpoint with no finite motion part is ignored (PX4 would too)."""
        if setpoint.has_motion_part():
            self._setpoint = setpoint

    def step(self, dt_s: float) -> None:
        """Advance simulated time by ``dt_s`` seconds."""
        if not dt_s > 0.0:
            return
        self._carry_s += dt_s
        h = self._physics_dt_s
        while self._carry_s >= h * 0.999:
            self._carry_s -= h
            self.physics_step(h, self._setpoint)

    def attitude_step(self, dt_s: float, roll_rad: float, pitch_rad: float, yaw_rad: float, thrust: float) -> None:
        """One physics update under an attitude + normalised thrust command (SET_ATTITUDE_TARGET)."""
        import math as _m

        s = self.model.state
        total = max(0.0, min(1.0, thrust)) * self.model.airframe.max_thrust_accel_m_s2
        # Body z axis (thrust along -z) for yaw, then pitch, then roll (ZYX), expressed in NED.
        cr, sr, cp, sp = _m.cos(roll_rad), _m.sin(roll_rad), _m.cos(pitch_rad), _m.sin(pitch_rad)
        cy, sy = _m.cos(yaw_rad), _m.sin(yaw_rad)
        body_z = np.array([cy * sp * cr + sy * sr, sy * sp * cr - cy * sr, cp * cr])
        yaw_rate = 2.8 * wrap_pi(yaw_rad - s.yaw_rad)
        self.controller.reset()
        self.model.step(dt_s, -total * body_z, yaw_rate, self.armed)

    def physics_step(self, dt_s: float, setpoint: TrajectorySetpoint) -> None:
        """One controller + physics update with an explicit setpoint (used by the mock autopilot)."""
        s = self.model.state
        out = self.controller.update(dt_s, setpoint, s.position_ned_m, s.velocity_ned_m_s, s.yaw_rad)
        self.last_output = out
        self.model.step(dt_s, out.thrust_accel_ned_m_s2, out.yaw_rate_cmd_rad_s, self.armed)
