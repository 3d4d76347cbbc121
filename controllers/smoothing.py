"""Jerk-limited setpoints: Ruckig turns each MPC target into a 50 Hz stream of
position/velocity/acceleration/yaw setpoints PX4 can track without jerks.

Why Ruckig: PX4 in OFFBOARD applies no jerk limit of its own to a
position+velocity+acceleration setpoint, so any step in our stream goes
straight to the motors (the "jerky following" of PX4 #15363/#19356).  Ruckig
computes, every 20 ms, the time-optimal jerk-limited trajectory from the last
setpoint to the current target, so the stream is continuous in acceleration
and bounded in jerk *by construction*.

Limits (:class:`MotionLimits`) come from the autopilot's parameters
(MPC_XY_VEL_MAX, MPC_ACC_HOR, MPC_JERK_AUTO, MPC_Z_VEL_MAX_UP/DN,
MPC_ACC_UP_MAX/DOWN_MAX, MPC_YAWRAUTO_MAX/ACC), optionally capped lower by the
follower.  PX4's horizontal limits bound the *norm*; Ruckig bounds each axis,
so each horizontal axis gets ``limit / sqrt(2)`` and the norm never exceeds
the limit (documented conservatism).  In NED, "up" is negative z, so the z
axis has asymmetric limits (``min_velocity = -up``).

Shape (as Ruckig's own API): :meth:`SetpointSmoother.set_target` with a
target state and the time it should be reached; :meth:`SetpointSmoother.step`
once per output period returns a :class:`Setpoint`.  No threads, no clocks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from ruckig import InputParameter, OutputParameter, Result, Ruckig, RuckigError

__all__ = ["MotionLimits", "Setpoint", "SetpointSmoother", "follower_limits"]


@dataclass(frozen=True)
class MotionLimits:
    """Velocity/acceleration/jerk limits of the setpoint stream (norms for xy)."""

    max_speed_xy_m_s: float = 12.0
    max_accel_xy_m_s2: float = 3.0
    max_jerk_xy_m_s3: float = 4.0
    max_speed_up_m_s: float = 3.0
    max_speed_down_m_s: float = 1.5
    max_accel_up_m_s2: float = 4.0
    max_accel_down_m_s2: float = 3.0
    max_jerk_z_m_s3: float = 4.0
    max_yaw_rate_rad_s: float = math.radians(60.0)
    max_yaw_accel_rad_s2: float = math.radians(20.0)
    max_yaw_jerk_rad_s3: float = math.radians(60.0)

    def __post_init__(self) -> None:
        for name, value in vars(self).items():
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"MotionLimits.{name} must be positive and finite, got {value!r}")

    @classmethod
    def from_px4(cls, params: Any) -> "MotionLimits":
        """From PX4 parameters: a mapping by PX4 name (``params["MPC_JERK_AUTO"]``),
        or ``sitl.simulated_vehicle.VehicleLimits`` (attribute names).  Missing
        yaw parameters get PX4's defaults (MPC_YAWRAUTO_MAX 60 deg/s, _ACC 20 deg/s^2)."""

        def get(px4_name: str, attr: str, default: float) -> float:
            if hasattr(params, attr):
                return float(getattr(params, attr))
            try:
                return float(params[px4_name])
            except (KeyError, TypeError, IndexError):
                return default

        return cls(
            max_speed_xy_m_s=get("MPC_XY_VEL_MAX", "mpc_xy_vel_max_m_s", 12.0),
            max_accel_xy_m_s2=get("MPC_ACC_HOR", "mpc_acc_hor_m_s2", 3.0),
            max_jerk_xy_m_s3=get("MPC_JERK_AUTO", "mpc_jerk_auto_m_s3", 4.0),
            max_speed_up_m_s=get("MPC_Z_VEL_MAX_UP", "mpc_z_vel_max_up_m_s", 3.0),
            max_speed_down_m_s=get("MPC_Z_VEL_MAX_DN", "mpc_z_vel_max_dn_m_s", 1.5),
            max_accel_up_m_s2=get("MPC_ACC_UP_MAX", "mpc_acc_up_max_m_s2", 4.0),
            max_accel_down_m_s2=get("MPC_ACC_DOWN_MAX", "mpc_acc_down_max_m_s2", 3.0),
            max_jerk_z_m_s3=get("MPC_JERK_AUTO", "mpc_jerk_auto_m_s3", 4.0),
            max_yaw_rate_rad_s=math.radians(get("MPC_YAWRAUTO_MAX", "mpc_yawrauto_max_deg_s", 60.0)),
            max_yaw_accel_rad_s2=math.radians(get("MPC_YAWRAUTO_ACC", "mpc_yawrauto_acc_deg_s2", 20.0)),
        )

    def capped(self, other: "MotionLimits") -> "MotionLimits":
        """Element-wise minimum (the autopilot's limits capped by the follower's)."""
        return MotionLimits(**{k: min(v, getattr(other, k)) for k, v in vars(self).items()})

    def scaled(self, factor: float) -> "MotionLimits":
        return MotionLimits(**{k: v * factor for k, v in vars(self).items()})


@dataclass(frozen=True)
class Setpoint:
    """One offboard setpoint (PX4 trajectory_setpoint), NED; yaw wrapped to (-pi, pi]."""

    time_s: float
    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    acceleration_ned_m_s2: np.ndarray
    yaw_rad: float
    yaw_rate_rad_s: float


class SetpointSmoother:
    """4-DoF Ruckig (north, east, down, unwrapped yaw) at a fixed output period."""

    def __init__(self, limits: MotionLimits, period_s: float = 0.02) -> None:
        if not (math.isfinite(period_s) and period_s > 0):
            raise ValueError(f"period_s must be positive, got {period_s!r}")
        self.limits = limits
        self.period_s = period_s
        self._otg = Ruckig(4, period_s)
        self._inp = InputParameter(4)
        self._out = OutputParameter(4)
        s2 = math.sqrt(2.0)
        lim = limits
        self._vmax = np.array([lim.max_speed_xy_m_s / s2, lim.max_speed_xy_m_s / s2, lim.max_speed_down_m_s, lim.max_yaw_rate_rad_s])
        self._vmin = -np.array([lim.max_speed_xy_m_s / s2, lim.max_speed_xy_m_s / s2, lim.max_speed_up_m_s, lim.max_yaw_rate_rad_s])
        self._amax = np.array([lim.max_accel_xy_m_s2 / s2, lim.max_accel_xy_m_s2 / s2, lim.max_accel_down_m_s2, lim.max_yaw_accel_rad_s2])
        self._amin = -np.array([lim.max_accel_xy_m_s2 / s2, lim.max_accel_xy_m_s2 / s2, lim.max_accel_up_m_s2, lim.max_yaw_accel_rad_s2])
        self._jmax = np.array([lim.max_jerk_xy_m_s3 / s2, lim.max_jerk_xy_m_s3 / s2, lim.max_jerk_z_m_s3, lim.max_yaw_jerk_rad_s3])
        inp = self._inp
        inp.max_velocity = self._vmax.tolist()
        inp.min_velocity = self._vmin.tolist()
        inp.max_acceleration = self._amax.tolist()
        inp.min_acceleration = self._amin.tolist()
        inp.max_jerk = self._jmax.tolist()
        self._time_s = 0.0
        self._initialised = False
        self.error_count = 0
        self.last_result: Result | None = None

    @property
    def initialised(self) -> bool:
        return self._initialised

    @property
    def state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Current (position, velocity, acceleration) of the stream, 4-vectors (yaw unwrapped)."""
        inp = self._inp
        return np.array(inp.current_position), np.array(inp.current_velocity), np.array(inp.current_acceleration)

    def reset(self, time_s: float, position_ned_m: np.ndarray, velocity_ned_m_s: np.ndarray,
              acceleration_ned_m_s2: np.ndarray, yaw_rad: float, yaw_rate_rad_s: float = 0.0) -> None:
        """Start the stream from a (measured) state; values are clipped into the limits."""
        values = [position_ned_m, velocity_ned_m_s, acceleration_ned_m_s2, yaw_rad, yaw_rate_rad_s, time_s]
        if not all(np.all(np.isfinite(np.asarray(v, dtype=float))) for v in values):
            raise ValueError("cannot start the setpoint stream from a non-finite state")
        p = np.append(np.asarray(position_ned_m, float), yaw_rad)
        v = np.clip(np.append(np.asarray(velocity_ned_m_s, float), yaw_rate_rad_s), self._vmin, self._vmax)
        a = np.clip(np.append(np.asarray(acceleration_ned_m_s2, float), 0.0), self._amin, self._amax)
        inp = self._inp
        inp.current_position, inp.current_velocity, inp.current_acceleration = p.tolist(), v.tolist(), a.tolist()
        inp.target_position, inp.target_velocity, inp.target_acceleration = p.tolist(), [0.0] * 4, [0.0] * 4
        inp.minimum_duration = None
        self._time_s = float(time_s)
        self._initialised = True

    def set_target(self, position_ned_m: np.ndarray, velocity_ned_m_s: np.ndarray, acceleration_ned_m_s2: np.ndarray,
                   yaw_rad: float, yaw_rate_rad_s: float = 0.0, arrive_in_s: float | None = None) -> bool:
        """Aim the stream at a target state; False (and the old target kept) if it is non-finite.

        The target is clipped into the limits (Ruckig rejects a target
        velocity above them); ``yaw_rad`` is unwrapped to the branch nearest
        the stream's yaw; ``arrive_in_s`` sets Ruckig's minimum duration so
        the stream follows the MPC plan's timing instead of racing ahead.
        """
        if not self._initialised:
            raise RuntimeError("call reset() before set_target()")
        values = [position_ned_m, velocity_ned_m_s, acceleration_ned_m_s2, yaw_rad, yaw_rate_rad_s]
        if not all(np.all(np.isfinite(np.asarray(v, dtype=float))) for v in values):
            return False
        inp = self._inp
        yaw_now = inp.current_position[3]
        yaw_target = yaw_now + math.remainder(float(yaw_rad) - yaw_now, 2 * math.pi)
        p = np.append(np.asarray(position_ned_m, float), yaw_target)
        v = np.clip(np.append(np.asarray(velocity_ned_m_s, float), yaw_rate_rad_s), self._vmin * 0.999, self._vmax * 0.999)
        a = np.clip(np.append(np.asarray(acceleration_ned_m_s2, float), 0.0), self._amin * 0.999, self._amax * 0.999)
        inp.target_position, inp.target_velocity, inp.target_acceleration = p.tolist(), v.tolist(), a.tolist()
        inp.minimum_duration = None if arrive_in_s is None or not math.isfinite(arrive_in_s) or arrive_in_s <= 0 else float(arrive_in_s)
        return True

    def step(self) -> Setpoint:
        """Advance one period and return the setpoint for the new time (always finite)."""
        if not self._initialised:
            raise RuntimeError("call reset() before step()")
        inp, out = self._inp, self._out
        try:
            result = self._otg.update(inp, out)
        except RuckigError:
            # A target whose acceleration would inevitably carry it past the velocity
            # limit is invalid for Ruckig: aim at the same state with zero acceleration.
            inp.target_acceleration = [0.0] * 4
            try:
                result = self._otg.update(inp, out)
            except RuckigError:
                result = Result.ErrorInvalidInput
        self.last_result = result
        if result in (Result.Working, Result.Finished) and all(
            math.isfinite(x) for x in (*out.new_position, *out.new_velocity, *out.new_acceleration)
        ):
            out.pass_to_input(inp)
        else:
            # Keep the stream continuous: coast on the current state with the acceleration
            # ramped towards zero at the jerk limit, and retry next period.
            self.error_count += 1
            p, v, a = (np.array(x) for x in (inp.current_position, inp.current_velocity, inp.current_acceleration))
            dt = self.period_s
            a_new = a - np.clip(a, -self._jmax * dt, self._jmax * dt)
            v_new = np.clip(v + 0.5 * (a + a_new) * dt, self._vmin, self._vmax)
            p_new = p + 0.5 * (v + v_new) * dt
            inp.current_position, inp.current_velocity, inp.current_acceleration = p_new.tolist(), v_new.tolist(), a_new.tolist()
        self._time_s += self.period_s
        p, v, a = (np.array(x) for x in (inp.current_position, inp.current_velocity, inp.current_acceleration))
        yaw = math.remainder(p[3], 2 * math.pi)
        return Setpoint(self._time_s, p[:3].copy(), v[:3].copy(), a[:3].copy(), float(yaw), float(v[3]))

    @property
    def time_s(self) -> float:
        return self._time_s


def follower_limits(autopilot: MotionLimits, max_speed_xy_m_s: float = 4.0, max_jerk_xy_m_s3: float = 2.0) -> MotionLimits:
    """The autopilot's limits capped for following a pedestrian (calm, below PX4 Follow-Me's jerk)."""
    return autopilot.capped(replace(autopilot, max_speed_xy_m_s=max_speed_xy_m_s, max_jerk_xy_m_s3=max_jerk_xy_m_s3,
                                    max_speed_up_m_s=1.5, max_speed_down_m_s=1.0, max_accel_up_m_s2=2.0,
                                    max_accel_down_m_s2=2.0, max_jerk_z_m_s3=2.0))
