"""Drag feed-forward for the setpoint stream, with the drag coefficient learnt in flight.

Why: PX4's offboard position control takes our acceleration as a pure
feed-forward and leaves the air drag to its velocity loop's integrator
(MPC_XY_VEL_I_ACC = 0.4 1/s^2), which learns it only slowly.  A multicopter's
drag is roughly linear in airspeed; PX4 SIH has exactly that, SIH_KDV = 1
N/(m/s) on a 1 kg airframe, i.e. 1 m/s^2 per m/s (px4-sih-traces/README.md).
So whenever the velocity changes, for example out of a U-turn, the vehicle
lags the stream until the integrator catches up.  Measured on the follow-me
walk without compensation: the vehicle was 1.4 m behind its setpoint at 2 m/s,
and the distance to the walker reached 7 m.

Sending ``a + c v`` instead of ``a`` cancels that drag.  ``c`` differs from
airframe to airframe (SIH 1 1/s, real quads about 0.2-0.5 1/s), so it is
learnt by a normalised gradient law on the tracking gap.  A drag error shows
while the velocity *changes*: PX4's integrator (time scale MPC_XY_VEL_P_ACC /
MPC_XY_VEL_I_ACC = 4.5 s) has not caught up yet, so the vehicle lags while
speeding up and runs on while slowing down.  The regressor is therefore the
stream's velocity minus its low-passed value (time constant ~ that of the
integrator).  In steady flight it is zero and nothing is learnt.  A steady
gap there is not drag: the half-period phase of a held setpoint, or old
telemetry.  Measured with the plain velocity as regressor: on a 300 s straight
walk the coefficient drifted from 0.5 down to 0.13, and with 60 ms of
unaccounted telemetry delay it ran up to the 2.0 bound.  With the high-passed
regressor it stayed within 0.74-0.92, and it learnt 0.93-0.98 on the PX4 walk
repeated three times.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["DragCompensation", "DragCompensationConfig"]


@dataclass(frozen=True)
class DragCompensationConfig:
    """``initial_1_s``: the coefficient before anything is learnt (between the
    real quads' and SIH's values); ``gain_1_s2``: how fast it adapts (a 0.5 m
    lag during a 1 m/s change of velocity moves it by ~0.24 1/s per second at
    0.5); ``learn`` False keeps it fixed."""

    initial_1_s: float = 0.5
    gain_1_s2: float = 0.5
    min_1_s: float = 0.0
    max_1_s: float = 2.0
    regressor_time_constant_s: float = 4.0  # the low-pass whose residue is the velocity change
    softening_m_s: float = 0.25  # normalisation floor of the velocity change
    learn: bool = True

    def __post_init__(self) -> None:
        values = (self.initial_1_s, self.gain_1_s2, self.min_1_s, self.max_1_s, self.regressor_time_constant_s,
                  self.softening_m_s)
        if not all(math.isfinite(v) and v >= 0 for v in values) or self.min_1_s > self.max_1_s:
            raise ValueError(f"bad drag compensation config {self!r}")
        if not self.min_1_s <= self.initial_1_s <= self.max_1_s:
            raise ValueError("initial_1_s must lie within [min_1_s, max_1_s]")
        if self.regressor_time_constant_s <= 0 or self.softening_m_s <= 0:
            raise ValueError("regressor_time_constant_s and softening_m_s must be positive")


class DragCompensation:
    """The learnt horizontal drag coefficient and the feed-forward it gives."""

    def __init__(self, config: DragCompensationConfig | None = None) -> None:
        self.config = config or DragCompensationConfig()
        self.coefficient_1_s = self.config.initial_1_s
        self._slow_velocity: np.ndarray | None = None  # the stream's horizontal velocity, low-passed

    def learn(self, dt_s: float, vehicle_position_ned_m: np.ndarray, stream_position_ned_m: np.ndarray,
              stream_velocity_ned_m_s: np.ndarray) -> float:
        """One step of the gradient law on the horizontal gap vehicle - stream; returns c.

        The vehicle's position must be for the same instant as the stream's (the
        follower extrapolates old telemetry).  Non-finite input (a telemetry
        dropout) is ignored, so c stays finite."""
        cfg = self.config
        if not cfg.learn or not (math.isfinite(dt_s) and dt_s > 0):
            return self.coefficient_1_s
        gap = np.asarray(vehicle_position_ned_m, float)[:2] - np.asarray(stream_position_ned_m, float)[:2]
        v = np.asarray(stream_velocity_ned_m_s, float)[:2]
        if not (np.all(np.isfinite(gap)) and np.all(np.isfinite(v))):
            return self.coefficient_1_s
        if self._slow_velocity is None:
            self._slow_velocity = v.copy()
        self._slow_velocity += min(1.0, dt_s / cfg.regressor_time_constant_s) * (v - self._slow_velocity)
        change = v - self._slow_velocity
        # lagging while speeding up, or running on while slowing down (gap against the change) -> more
        step = dt_s * cfg.gain_1_s2 * float(-(gap @ change)) / (float(change @ change) + cfg.softening_m_s**2)
        self.coefficient_1_s = float(np.clip(self.coefficient_1_s + step, cfg.min_1_s, cfg.max_1_s))
        return self.coefficient_1_s

    def feed_forward(self, acceleration_ned_m_s2: np.ndarray, velocity_ned_m_s: np.ndarray,
                     max_norm_m_s2: float | None = None) -> np.ndarray:
        """The acceleration to send: the planned one plus the drag at the planned velocity (horizontal).

        ``max_norm_m_s2``: the drag term is shortened so that the sum stays within it (the plan's
        own acceleration is within the limits already).  At a 5 m/s catch-up with SIH's drag the
        term alone is 5 m/s^2, and flightstack refuses a setpoint over its 5 m/s^2 (the command
        stopped, measured); PX4's velocity integrator takes the rest."""
        acc = np.array(acceleration_ned_m_s2, dtype=float)
        drag = np.zeros(3)
        drag[:2] = self.coefficient_1_s * np.asarray(velocity_ned_m_s, float)[:2]
        total = acc + drag
        if max_norm_m_s2 is not None and float(np.linalg.norm(total)) > max_norm_m_s2:
            if float(np.linalg.norm(acc)) >= max_norm_m_s2:
                return acc * (max_norm_m_s2 / float(np.linalg.norm(acc)))
            # |acc + s drag| = max: the larger root of a quadratic in s, within [0, 1)
            dd, ad, aa = float(drag @ drag), float(acc @ drag), float(acc @ acc)
            share = (-ad + math.sqrt(max(0.0, ad * ad - dd * (aa - max_norm_m_s2**2)))) / dd
            total = acc + min(1.0, max(0.0, share)) * drag
        return total
