"""Jerk-limited motion towards a target, as PX4's auto flight tasks fly it.

Why Ruckig: PX4's ``FlightTaskAuto`` feeds the position controller with a
jerk-limited trajectory (MPC_JERK_AUTO, MPC_ACC_HOR, MPC_XY_CRUISE...), which
is why missions cruise below MPC_XY_CRUISE on short legs and why waypoints are
reached while still moving.  Ruckig computes exactly that kind of time-optimal
jerk-limited profile, from the current (possibly moving) state.

Horizontal limits are split over the two horizontal axes along the direction
of travel so that the straight-line speed, not each axis, respects the
cruise speed (Ruckig limits are per axis).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from ruckig import ControlInterface, InputParameter, OutputParameter, Result, Ruckig


@dataclass(frozen=True)
class AutoMotionLimits:
    """Limits of one auto manoeuvre (m/s, m/s^2, m/s^3; up/down are positive numbers)."""

    horizontal_speed_m_s: float
    up_speed_m_s: float
    down_speed_m_s: float
    horizontal_accel_m_s2: float
    up_accel_m_s2: float
    down_accel_m_s2: float
    jerk_m_s3: float


class AutoTrajectory:
    """A 3-DoF Ruckig generator stepped at the controller rate."""

    def __init__(self, dt_s: float) -> None:
        self._otg = Ruckig(3, dt_s)
        self._inp = InputParameter(3)
        self._out = OutputParameter(3)
        self._dt_s = dt_s
        self.position = np.zeros(3)
        self.velocity = np.zeros(3)
        self.acceleration = np.zeros(3)
        self._target_position = np.zeros(3)
        self._mode = ControlInterface.Position
        self.finished = True

    def reset(self, position_ned_m: np.ndarray, velocity_ned_m_s: np.ndarray | None = None) -> None:
        """Start from the vehicle's state (the acceleration is taken as zero)."""
        self.position = np.array(position_ned_m, dtype=float)
        self.velocity = np.zeros(3) if velocity_ned_m_s is None else np.array(velocity_ned_m_s, dtype=float)
        self.acceleration = np.zeros(3)
        self._target_position = self.position.copy()
        self.finished = True

    @property
    def target_position(self) -> np.ndarray:
        return self._target_position.copy()

    def go_to(self, target_ned_m: np.ndarray, limits: AutoMotionLimits, arrival_velocity_ned_m_s: np.ndarray | None = None) -> None:
        """Fly to ``target_ned_m``; stop there, or pass it at ``arrival_velocity_ned_m_s`` (a mission corner)."""
        target = np.asarray(target_ned_m, dtype=float)
        if not np.all(np.isfinite(target)):
            return
        self._mode = ControlInterface.Position
        self._target_position = target.copy()
        delta = target - self.position
        dist_h = float(math.hypot(delta[0], delta[1]))
        ux, uy = (abs(delta[0]) / dist_h, abs(delta[1]) / dist_h) if dist_h > 1e-6 else (0.7071, 0.7071)
        inp = self._inp
        inp.control_interface = ControlInterface.Position
        inp.target_position = target.tolist()
        self._apply_limits(limits, ux, uy)
        arrival = [0.0, 0.0, 0.0]
        if arrival_velocity_ned_m_s is not None and np.all(np.isfinite(arrival_velocity_ned_m_s)):
            arrival = [float(min(max(v, lo * 0.99), hi * 0.99)) for v, lo, hi in zip(arrival_velocity_ned_m_s, inp.min_velocity, inp.max_velocity, strict=True)]
        inp.target_velocity = arrival
        inp.target_acceleration = [0.0, 0.0, 0.0]
        self.finished = False

    def pull_towards(self, vehicle_position_ned_m: np.ndarray, gain_per_s: float, max_error_m: float, dt_s: float) -> None:
        """Slow the trajectory down when the vehicle lags behind it (PX4's MPC_XY_TRAJ_P / MPC_XY_ERR_MAX).

        Without this the position controller "catches up" after each acceleration and
        overshoots the cruise speed; PX4 instead lets the trajectory wait for the vehicle.
        """
        ex = float(self.position[0] - vehicle_position_ned_m[0])
        ey = float(self.position[1] - vehicle_position_ned_m[1])
        err = math.hypot(ex, ey)
        if err < 1e-6 or self.finished:
            return
        shrink = min(1.0, gain_per_s * dt_s)
        if err > max_error_m:
            shrink = max(shrink, 1.0 - max_error_m / err)
        self.position[0] -= ex * shrink
        self.position[1] -= ey * shrink

    def brake(self, limits: AutoMotionLimits) -> None:
        """Come to a stop as PX4's Hold does, then hold where it stopped."""
        self._mode = ControlInterface.Velocity
        inp = self._inp
        inp.control_interface = ControlInterface.Velocity
        inp.target_velocity = [0.0, 0.0, 0.0]
        inp.target_acceleration = [0.0, 0.0, 0.0]
        self._apply_limits(limits, 0.7071, 0.7071)
        self.finished = False

    def _apply_limits(self, lim: AutoMotionLimits, ux: float, uy: float) -> None:
        # A floor of 30 % on each axis: the vehicle may still move along an axis the new
        # leg does not use (a cut corner), and a near-zero limit there makes the profile
        # absurdly long.  It lets a diagonal run ~4 % faster than the nominal speed.
        ux, uy = max(ux, 0.3), max(uy, 0.3)
        floor = 0.05
        inp = self._inp
        inp.max_velocity = [max(lim.horizontal_speed_m_s * ux, floor), max(lim.horizontal_speed_m_s * uy, floor), lim.down_speed_m_s]
        inp.min_velocity = [-max(lim.horizontal_speed_m_s * ux, floor), -max(lim.horizontal_speed_m_s * uy, floor), -lim.up_speed_m_s]
        inp.max_acceleration = [max(lim.horizontal_accel_m_s2 * ux, floor), max(lim.horizontal_accel_m_s2 * uy, floor), lim.down_accel_m_s2]
        inp.min_acceleration = [-max(lim.horizontal_accel_m_s2 * ux, floor), -max(lim.horizontal_accel_m_s2 * uy, floor), -lim.up_accel_m_s2]
        inp.max_jerk = [max(lim.jerk_m_s3 * ux, floor), max(lim.jerk_m_s3 * uy, floor), lim.jerk_m_s3]

    def step(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Advance one period; returns position, velocity and acceleration setpoints."""
        if self.finished and self._mode == ControlInterface.Position:
            self.position = self._target_position.copy()
            self.velocity = np.zeros(3)
            self.acceleration = np.zeros(3)
            return self.position, self.velocity, self.acceleration
        inp = self._inp
        inp.current_position = self.position.tolist()
        inp.current_velocity = self.velocity.tolist()
        inp.current_acceleration = self.acceleration.tolist()
        try:
            result = self._otg.update(inp, self._out)
        except (ValueError, RuntimeError):  # error codes the binding cannot map; treat as invalid input
            result = None
        if result in (Result.Working, Result.Finished):
            self.position = np.array(self._out.new_position)
            self.velocity = np.array(self._out.new_velocity)
            self.acceleration = np.array(self._out.new_acceleration)
            if result == Result.Finished:
                self.finished = True
                if self._mode == ControlInterface.Velocity:
                    # Hold where the brake ended.
                    self._mode = ControlInterface.Position
                    self._target_position = self.position.copy()
                    self.velocity = np.zeros(3)
                    self.acceleration = np.zeros(3)
        else:
            # Invalid input (should not happen with finite limits): hold the current point.
            self._mode = ControlInterface.Position
            self._target_position = self.position.copy()
            self.velocity = np.zeros(3)
            self.acceleration = np.zeros(3)
            self.finished = True
        return self.position, self.velocity, self.acceleration
