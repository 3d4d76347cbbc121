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

The three translational axes are one time-synchronised Ruckig instance (they
arrive together, so the path is the planned one); yaw is a separate 1-DoF
instance, so a slow yaw never stretches the position trajectory.

Shape (as Ruckig's own API): :meth:`SetpointSmoother.set_target` with a
target state and the time it should be reached; :meth:`SetpointSmoother.step`
once per output period returns a :class:`SmoothedSetpoint`.  No threads, no clocks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from ruckig import (
    ControlInterface,
    InputParameter,
    OutputParameter,
    Result,
    Ruckig,
    RuckigError,
)

from controllers.angles import wrap_pi

__all__ = ["PX4_LIMIT_PARAMETERS", "MotionLimits", "SmoothedSetpoint", "SetpointSmoother", "follower_limits"]

#: The PX4 parameters :meth:`MotionLimits.from_px4` reads (a client asks the autopilot for these).
PX4_LIMIT_PARAMETERS = ("MPC_XY_VEL_MAX", "MPC_ACC_HOR", "MPC_JERK_AUTO", "MPC_Z_VEL_MAX_UP", "MPC_Z_VEL_MAX_DN",
                        "MPC_ACC_UP_MAX", "MPC_ACC_DOWN_MAX", "MPC_YAWRAUTO_MAX", "MPC_YAWRAUTO_ACC")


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
    max_yaw_jerk_rad_s3: float = math.radians(200.0)

    def __post_init__(self) -> None:
        for name, value in vars(self).items():
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"MotionLimits.{name} must be positive and finite, got {value!r}")

    @classmethod
    def from_px4(cls, params: Any) -> MotionLimits:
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

    def capped(self, other: MotionLimits) -> MotionLimits:
        """Element-wise minimum (the autopilot's limits capped by the follower's)."""
        return MotionLimits(**{k: min(v, getattr(other, k)) for k, v in vars(self).items()})

    def scaled(self, factor: float) -> MotionLimits:
        return MotionLimits(**{k: v * factor for k, v in vars(self).items()})


@dataclass(frozen=True)
class SmoothedSetpoint:
    """One offboard setpoint (PX4 trajectory_setpoint), NED; yaw wrapped to (-pi, pi]."""

    time_s: float
    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    acceleration_ned_m_s2: np.ndarray
    yaw_rad: float
    yaw_rate_rad_s: float


class _Axis:
    """One Ruckig instance over some DoFs, with the error handling both instances share."""

    def __init__(self, dofs: int, period_s: float, vmin, vmax, amin, amax, jmax) -> None:
        self.otg = Ruckig(dofs, period_s)
        self.inp = InputParameter(dofs)
        self.out = OutputParameter(dofs)
        self.dofs = dofs
        self.period_s = period_s
        self.vmin, self.vmax = np.asarray(vmin, float), np.asarray(vmax, float)
        self.amin, self.amax = np.asarray(amin, float), np.asarray(amax, float)
        self.jmax = np.asarray(jmax, float)
        inp = self.inp
        inp.max_velocity, inp.min_velocity = self.vmax.tolist(), self.vmin.tolist()
        inp.max_acceleration, inp.min_acceleration = self.amax.tolist(), self.amin.tolist()
        inp.max_jerk = self.jmax.tolist()
        self.error_count = 0
        self.last_result: Result | None = None

    def reset(self, p: np.ndarray, v: np.ndarray, a: np.ndarray) -> None:
        v = np.clip(v, self.vmin, self.vmax)
        a = np.clip(a, self.amin, self.amax)
        inp = self.inp
        inp.current_position, inp.current_velocity, inp.current_acceleration = list(map(float, p)), list(map(float, v)), list(map(float, a))
        inp.target_position, inp.target_velocity, inp.target_acceleration = list(map(float, p)), [0.0] * self.dofs, [0.0] * self.dofs
        inp.minimum_duration = None

    def set_target(self, p: np.ndarray, v: np.ndarray, a: np.ndarray, arrive_in_s: float | None) -> None:
        v = np.clip(v, self.vmin * 0.999, self.vmax * 0.999)
        a = np.clip(a, self.amin * 0.999, self.amax * 0.999)
        inp = self.inp
        inp.target_position, inp.target_velocity, inp.target_acceleration = list(map(float, p)), list(map(float, v)), list(map(float, a))
        inp.minimum_duration = arrive_in_s

    def count_down(self, elapsed_s: float) -> None:
        """Shorten the minimum duration by the time already flown towards this target.

        Ruckig re-plans whenever its input changes, and passing the new state to the input
        changes it every period; without the count-down each period would ask for the full
        duration again, the target would stay ``arrive_in_s`` away for ever and the stream
        would chase it with bang-bang jerk instead of arriving on time.
        """
        if self.inp.minimum_duration is not None:
            self.inp.minimum_duration = max(self.period_s, float(self.inp.minimum_duration) - elapsed_s)

    def state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        inp = self.inp
        return np.array(inp.current_position), np.array(inp.current_velocity), np.array(inp.current_acceleration)

    def step(self) -> None:
        inp, out = self.inp, self.out
        try:
            result = self.otg.update(inp, out)
        except RuckigError:
            # A target whose acceleration would inevitably carry it past the velocity
            # limit is invalid for Ruckig: aim at the same state with zero acceleration.
            inp.target_acceleration = [0.0] * self.dofs
            try:
                result = self.otg.update(inp, out)
            except RuckigError:
                result = Result.ErrorInvalidInput
        self.last_result = result
        if result in (Result.Working, Result.Finished) and all(
            math.isfinite(x) for x in (*out.new_position, *out.new_velocity, *out.new_acceleration)
        ):
            out.pass_to_input(inp)
            return
        # Keep the stream continuous: coast with the acceleration ramped towards zero at the
        # jerk limit, and retry next period.
        self.error_count += 1
        p, v, a = self.state()
        dt = self.period_s
        a_new = a - np.clip(a, -self.jmax * dt, self.jmax * dt)
        v_new = np.clip(v + 0.5 * (a + a_new) * dt, self.vmin, self.vmax)
        p_new = p + 0.5 * (v + v_new) * dt
        inp.current_position, inp.current_velocity, inp.current_acceleration = p_new.tolist(), v_new.tolist(), a_new.tolist()


class SetpointSmoother:
    """Ruckig over (north, east, down), time-synchronised, plus a separate 1-DoF Ruckig
    for the unwrapped yaw (so a slow yaw never stretches the position trajectory)."""

    def __init__(self, limits: MotionLimits, period_s: float = 0.02) -> None:
        if not (math.isfinite(period_s) and period_s > 0):
            raise ValueError(f"period_s must be positive, got {period_s!r}")
        self.limits = lim = limits
        self.period_s = period_s
        s2 = math.sqrt(2.0)
        self._xyz = _Axis(
            3, period_s,
            vmin=[-lim.max_speed_xy_m_s / s2, -lim.max_speed_xy_m_s / s2, -lim.max_speed_up_m_s],
            vmax=[lim.max_speed_xy_m_s / s2, lim.max_speed_xy_m_s / s2, lim.max_speed_down_m_s],
            amin=[-lim.max_accel_xy_m_s2 / s2, -lim.max_accel_xy_m_s2 / s2, -lim.max_accel_up_m_s2],
            amax=[lim.max_accel_xy_m_s2 / s2, lim.max_accel_xy_m_s2 / s2, lim.max_accel_down_m_s2],
            jmax=[lim.max_jerk_xy_m_s3 / s2, lim.max_jerk_xy_m_s3 / s2, lim.max_jerk_z_m_s3],
        )
        self._yaw = _Axis(1, period_s, [-lim.max_yaw_rate_rad_s], [lim.max_yaw_rate_rad_s],
                          [-lim.max_yaw_accel_rad_s2], [lim.max_yaw_accel_rad_s2], [lim.max_yaw_jerk_rad_s3])
        # Yaw is driven through Ruckig's velocity interface: a position target with a
        # non-zero target rate makes a time-optimal profile back up to gain run-up, which
        # re-targeting at 10 Hz would repeat forever.  A rate target (plan rate + P on the
        # yaw error) is jerk-limited and never backs up.
        self._yaw.inp.control_interface = ControlInterface.Velocity
        self.yaw_gain_1_s = 1.5
        self._time_s = 0.0
        self._counting_down = False
        self._yaw_goal: tuple[float, float, float] | None = None
        self._initialised = False

    @property
    def error_count(self) -> int:
        return self._xyz.error_count + self._yaw.error_count

    @property
    def last_result(self) -> Result | None:
        return self._xyz.last_result

    @property
    def initialised(self) -> bool:
        return self._initialised

    @property
    def state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Current (position, velocity, acceleration) of the stream, 4-vectors (yaw unwrapped last)."""
        p, v, a = self._xyz.state()
        yp, yv, ya = self._yaw.state()
        return np.append(p, yp), np.append(v, yv), np.append(a, ya)

    def reset(self, time_s: float, position_ned_m: np.ndarray, velocity_ned_m_s: np.ndarray,
              acceleration_ned_m_s2: np.ndarray, yaw_rad: float, yaw_rate_rad_s: float = 0.0) -> None:
        """Start the stream from a (measured) state; values are clipped into the limits."""
        values = [position_ned_m, velocity_ned_m_s, acceleration_ned_m_s2, yaw_rad, yaw_rate_rad_s, time_s]
        if not all(np.all(np.isfinite(np.asarray(v, dtype=float))) for v in values):
            raise ValueError("cannot start the setpoint stream from a non-finite state")
        self._xyz.reset(np.asarray(position_ned_m, float), np.asarray(velocity_ned_m_s, float),
                        np.asarray(acceleration_ned_m_s2, float))
        self._yaw.reset(np.array([yaw_rad], float), np.array([yaw_rate_rad_s], float), np.zeros(1))
        self._time_s = float(time_s)
        self._yaw_goal = None
        self._initialised = True

    def set_target(self, position_ned_m: np.ndarray, velocity_ned_m_s: np.ndarray, acceleration_ned_m_s2: np.ndarray,
                   yaw_rad: float, yaw_rate_rad_s: float = 0.0, arrive_in_s: float | None = None) -> bool:
        """Aim the stream at a target state; False (and the old target kept) if it is non-finite.

        The target is clipped into the limits (Ruckig rejects a target
        velocity above them); ``yaw_rad`` is unwrapped to the branch nearest
        the stream's yaw; ``arrive_in_s`` sets Ruckig's minimum duration so
        the stream follows the MPC plan's timing instead of racing ahead.
        Yaw goes through Ruckig's velocity interface: target rate =
        ``yaw_rate_rad_s`` + a braking-curve correction on the yaw error,
        recomputed every period (see ``_update_yaw_rate_target``); with
        ``yaw_gain_1_s = 0`` the rate is passed as is (the MPC closes the loop).
        """
        if not self._initialised:
            raise RuntimeError("call reset() before set_target()")
        values = [position_ned_m, velocity_ned_m_s, acceleration_ned_m_s2, yaw_rad, yaw_rate_rad_s]
        if not all(np.all(np.isfinite(np.asarray(v, dtype=float))) for v in values):
            return False
        arrive = None if arrive_in_s is None or not math.isfinite(arrive_in_s) or arrive_in_s <= 0 else float(arrive_in_s)
        self._xyz.set_target(np.asarray(position_ned_m, float), np.asarray(velocity_ned_m_s, float),
                             np.asarray(acceleration_ned_m_s2, float), arrive)
        self._counting_down = False  # the first period after a new target flies its full duration
        yaw_now = float(self._yaw.inp.current_position[0])
        self._yaw_goal = (yaw_now + wrap_pi(float(yaw_rad) - yaw_now), float(yaw_rate_rad_s), self._time_s)
        self._update_yaw_rate_target()
        return True

    def _update_yaw_rate_target(self) -> None:
        """Rate target = goal rate + a braking-curve correction towards the (moving) goal yaw.

        The correction is min(k |e|, 0.8 sqrt(2 a_max |e|)): the square-root branch is the
        rate from which the yaw can still stop at the goal, so the stream never overshoots.
        """
        if self._yaw_goal is None:
            return
        goal, rate, t_set = self._yaw_goal
        yaw_now = float(self._yaw.inp.current_position[0])
        err = goal + rate * (self._time_s - t_set) - yaw_now
        corr = math.copysign(min(self.yaw_gain_1_s * abs(err),
                                 0.8 * math.sqrt(2.0 * self.limits.max_yaw_accel_rad_s2 * abs(err))), err)
        self._yaw.set_target(np.array([goal]), np.array([rate + corr]), np.zeros(1), None)

    def step(self) -> SmoothedSetpoint:
        """Advance one period and return the setpoint for the new time (always finite)."""
        if not self._initialised:
            raise RuntimeError("call reset() before step()")
        if self._counting_down:
            self._xyz.count_down(self.period_s)
        self._counting_down = True
        self._xyz.step()
        if self.yaw_gain_1_s > 0.0:
            self._update_yaw_rate_target()
        self._yaw.step()
        self._time_s += self.period_s
        p, v, a = self.state
        yaw = wrap_pi(p[3])
        return SmoothedSetpoint(self._time_s, p[:3].copy(), v[:3].copy(), a[:3].copy(), float(yaw), float(v[3]))

    @property
    def time_s(self) -> float:
        return self._time_s


def follower_limits(autopilot: MotionLimits, max_speed_xy_m_s: float = 4.0, max_jerk_xy_m_s3: float = 2.0) -> MotionLimits:
    """The autopilot's limits capped for following a pedestrian (calm, below PX4 Follow-Me's jerk)."""
    return autopilot.capped(replace(autopilot, max_speed_xy_m_s=max_speed_xy_m_s, max_jerk_xy_m_s3=max_jerk_xy_m_s3,
                                    max_speed_up_m_s=1.5, max_speed_down_m_s=1.0, max_accel_up_m_s2=2.0,
                                    max_accel_down_m_s2=2.0, max_jerk_z_m_s3=2.0))
