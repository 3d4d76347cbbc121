"""PX4's multicopter position controller, cascaded as in ``PositionControl.cpp``.

Why a faithful cascade instead of an ideal tracker: users tune their offboard
code against PX4's response (a 5 m step rises in ~2 s, 2 m/s commanded gives
~1.75 m/s after 5 s because the velocity integrator fights SIH's drag).  The
structure is PX4's: position P -> velocity setpoint (+ feed-forward), limited
by MPC_XY_VEL_MAX / MPC_Z_VEL_MAX_*; velocity PID -> acceleration setpoint
(+ feed-forward); tilt limited by MPC_TILTMAX_AIR; integrator anti-windup.
Yaw: P on the yaw error with weight MC_YAW_WEIGHT (the attitude controller
gives yaw less authority), plus the yaw-rate feed-forward.

A component of a setpoint that is NaN is not controlled, as with PX4's
``trajectory_setpoint``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from controllers.angles import wrap_pi
from sitl.px4_params import ParameterStore
from sitl.vehicle_model import GRAVITY_M_S2

_NAN3 = np.full(3, np.nan)


@dataclass
class TrajectorySetpoint:
    """PX4's ``trajectory_setpoint``: any element may be NaN (= not controlled).

    Frames: local NED, metres, m/s, m/s^2; yaw in radians from north,
    clockwise positive.
    """

    position_ned_m: np.ndarray | None = None
    velocity_ned_m_s: np.ndarray | None = None
    acceleration_ned_m_s2: np.ndarray | None = None
    yaw_rad: float = math.nan
    yaw_rate_rad_s: float = math.nan

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity and acceleration as float arrays with NaN for "unused"."""
        def as3(v: np.ndarray | None) -> np.ndarray:
            if v is None:
                return _NAN3.copy()
            a = np.asarray(v, dtype=float).reshape(3)
            return a.copy()
        return as3(self.position_ned_m), as3(self.velocity_ned_m_s), as3(self.acceleration_ned_m_s2)

    def has_motion_part(self) -> bool:
        """True if position, velocity or acceleration has a finite element (PX4's sign of life)."""
        p, v, a = self.arrays()
        return bool(np.isfinite(p).any() or np.isfinite(v).any() or np.isfinite(a).any())


@dataclass
class PositionControlGains:
    """The MPC_* parameters the cascade uses, with PX4's defaults."""

    xy_p: float = 0.95  # MPC_XY_P, 1/s
    z_p: float = 1.0  # MPC_Z_P
    xy_vel_p: float = 1.8  # MPC_XY_VEL_P_ACC, 1/s
    xy_vel_i: float = 0.4  # MPC_XY_VEL_I_ACC, 1/s^2
    xy_vel_d: float = 0.2  # MPC_XY_VEL_D_ACC
    z_vel_p: float = 4.0  # MPC_Z_VEL_P_ACC
    z_vel_i: float = 2.0  # MPC_Z_VEL_I_ACC
    z_vel_d: float = 0.0  # MPC_Z_VEL_D_ACC
    xy_vel_max_m_s: float = 12.0  # MPC_XY_VEL_MAX
    z_vel_max_up_m_s: float = 3.0  # MPC_Z_VEL_MAX_UP
    z_vel_max_dn_m_s: float = 1.5  # MPC_Z_VEL_MAX_DN
    tilt_max_rad: float = math.radians(45.0)  # MPC_TILTMAX_AIR
    yaw_p: float = 2.8  # MC_YAW_P
    yaw_weight: float = 0.4  # MC_YAW_WEIGHT
    yaw_rate_max_rad_s: float = math.radians(200.0)  # MC_YAWRATE_MAX

    @classmethod
    def from_params(cls, params: ParameterStore) -> PositionControlGains:
        def g(name: str, default: float) -> float:
            return params.get(name) if name in params else default
        d = cls()
        return cls(
            xy_p=g("MPC_XY_P", d.xy_p), z_p=g("MPC_Z_P", d.z_p),
            xy_vel_p=g("MPC_XY_VEL_P_ACC", d.xy_vel_p), xy_vel_i=g("MPC_XY_VEL_I_ACC", d.xy_vel_i),
            xy_vel_d=g("MPC_XY_VEL_D_ACC", d.xy_vel_d), z_vel_p=g("MPC_Z_VEL_P_ACC", d.z_vel_p),
            z_vel_i=g("MPC_Z_VEL_I_ACC", d.z_vel_i), z_vel_d=g("MPC_Z_VEL_D_ACC", d.z_vel_d),
            xy_vel_max_m_s=g("MPC_XY_VEL_MAX", d.xy_vel_max_m_s),
            z_vel_max_up_m_s=g("MPC_Z_VEL_MAX_UP", d.z_vel_max_up_m_s),
            z_vel_max_dn_m_s=g("MPC_Z_VEL_MAX_DN", d.z_vel_max_dn_m_s),
            tilt_max_rad=math.radians(g("MPC_TILTMAX_AIR", 45.0)),
            yaw_p=g("MC_YAW_P", d.yaw_p),
        )


@dataclass
class ControlOutput:
    thrust_accel_ned_m_s2: np.ndarray
    yaw_rate_cmd_rad_s: float
    velocity_setpoint_ned_m_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    acceleration_setpoint_ned_m_s2: np.ndarray = field(default_factory=lambda: np.zeros(3))


class PositionController:
    """One instance per vehicle; ``update`` once per control period."""

    def __init__(self, gains: PositionControlGains | None = None) -> None:
        self.gains = gains or PositionControlGains()
        self._vel_int = [0.0, 0.0, 0.0]
        self._last_velocity: np.ndarray | None = None
        self._vel_dot = [0.0, 0.0, 0.0]
        self._yaw_hold_rad: float | None = None

    def reset(self) -> None:
        self._vel_int = [0.0, 0.0, 0.0]
        self._last_velocity = None
        self._vel_dot = [0.0, 0.0, 0.0]
        self._yaw_hold_rad = None

    def update(
        self,
        dt_s: float,
        setpoint: TrajectorySetpoint,
        position_ned_m: np.ndarray,
        velocity_ned_m_s: np.ndarray,
        yaw_rad: float,
    ) -> ControlOutput:
        # Per-axis scalar arithmetic on purpose: numpy's per-call overhead on 3-vectors would
        # dominate the mock's CPU use at 200 updates per simulated second.
        g = self.gains
        isfinite = math.isfinite
        pos_sp, vel_ff, acc_ff = setpoint.arrays()
        pos = [float(v) for v in position_ned_m]
        vel = [float(v) for v in velocity_ned_m_s]
        vel_dot = self._vel_dot
        last = self._last_velocity
        if last is not None and dt_s > 0:
            k = min(1.0, dt_s / 0.05)  # low-pass of the velocity derivative (PX4's vel_dot)
            for i in range(3):
                vel_dot[i] += k * ((vel[i] - last[i]) / dt_s - vel_dot[i])
        self._last_velocity = np.array(vel)

        # --- position loop -------------------------------------------------------------------
        kp = (g.xy_p, g.xy_p, g.z_p)
        vel_sp = [0.0, 0.0, 0.0]
        controlled = [False, False, False]
        for i in range(3):
            p_ok, v_ok = isfinite(pos_sp[i]), isfinite(vel_ff[i])
            vel_sp[i] = ((pos_sp[i] - pos[i]) * kp[i] if p_ok else 0.0) + (float(vel_ff[i]) if v_ok else 0.0)
            controlled[i] = p_ok or v_ok
        # Horizontal limit (ControlMath::constrainXY keeps the direction).
        norm = math.hypot(vel_sp[0], vel_sp[1])
        if norm > g.xy_vel_max_m_s:
            k = g.xy_vel_max_m_s / norm
            vel_sp[0] *= k
            vel_sp[1] *= k
        vel_sp[2] = min(max(vel_sp[2], -g.z_vel_max_up_m_s), g.z_vel_max_dn_m_s)

        # --- velocity loop ------------------------------------------------------------------
        kv = (g.xy_vel_p, g.xy_vel_p, g.z_vel_p)
        ki = (g.xy_vel_i, g.xy_vel_i, g.z_vel_i)
        kd = (g.xy_vel_d, g.xy_vel_d, g.z_vel_d)
        vel_int = self._vel_int
        vel_err = [0.0, 0.0, 0.0]
        acc_sp = [0.0, 0.0, 0.0]
        for i in range(3):
            a_ok = isfinite(acc_ff[i])
            if controlled[i]:
                vel_err[i] = vel_sp[i] - vel[i]
                acc_sp[i] = vel_err[i] * kv[i] + vel_int[i] - vel_dot[i] * kd[i]
            if a_ok:
                acc_sp[i] += float(acc_ff[i])
            # An axis with no position, velocity or acceleration setpoint holds zero acceleration.

        # --- thrust and tilt limit --------------------------------------------------------------
        tx, ty, tz = acc_sp[0], acc_sp[1], acc_sp[2] - GRAVITY_M_S2
        vertical = max(-tz, 0.1 * GRAVITY_M_S2)
        max_horizontal = vertical * math.tan(g.tilt_max_rad)
        horizontal = math.hypot(tx, ty)
        saturated_xy = horizontal > max_horizontal
        if saturated_xy:
            k = max_horizontal / horizontal
            tx *= k
            ty *= k
        thrust = np.array([tx, ty, -vertical])

        # Anti-windup: integrate only where not saturated (PX4 uses a tracking scheme).
        limit = GRAVITY_M_S2 * 0.5
        for i in range(3):
            if controlled[i] and not (saturated_xy and i < 2):
                vel_int[i] = min(max(vel_int[i] + vel_err[i] * ki[i] * dt_s, -limit), limit)

        # --- yaw ---------------------------------------------------------------------------
        yaw_sp = setpoint.yaw_rad
        if math.isfinite(yaw_sp):
            self._yaw_hold_rad = yaw_sp
        elif self._yaw_hold_rad is None or math.isfinite(setpoint.yaw_rate_rad_s):
            self._yaw_hold_rad = yaw_rad if not math.isfinite(setpoint.yaw_rate_rad_s) else None
        yaw_rate = 0.0
        if self._yaw_hold_rad is not None:  # with a yaw rate too: P on the yaw plus the rate as feed-forward
            # MC_YAW_P scaled by MC_YAW_WEIGHT as PX4's attitude controller does; the 2.5 restores
            # the gain the attitude loop's reduced-yaw quaternion error loses (tuned on the 90° step).
            yaw_rate = g.yaw_p * g.yaw_weight * 2.5 * wrap_pi(self._yaw_hold_rad - yaw_rad)
        if math.isfinite(setpoint.yaw_rate_rad_s):
            yaw_rate += setpoint.yaw_rate_rad_s
        yaw_rate = max(-g.yaw_rate_max_rad_s, min(g.yaw_rate_max_rad_s, yaw_rate))

        return ControlOutput(thrust, yaw_rate, np.array(vel_sp), np.array(acc_sp))
