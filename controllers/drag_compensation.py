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
learnt from how the vehicle tracks the stream.  The tracking error is what
PX4's position cascade (MPC_XY_P, MPC_XY_VEL_P_ACC, _I_ACC, _D_ACC) makes of
the acceleration it is not told about: ``error = L[c(t) v - Kd a] - c_true L[v]``,
with ``L`` the cascade's error dynamics (linear, and zero gain in steady
flight: the integrator takes any steady disturbance).  ``L`` is run here on the
feed-forward actually sent and on the stream's velocity, and ``c_true`` is the
slope of one against the other: a normalised gradient law on the filtered
regressor, on the velocity error (vehicle minus stream).

Why a model of the cascade: the tracking error also answers the learner's own
changes of ``c``.  The first law here correlated the position error with the
stream's velocity change.  After a catch-up at 3 m/s that change stayed
negative for seconds; a lowered ``c`` made the vehicle lag, which the law read
as too much drag, so it lowered ``c`` again, down to 0.03 1/s (the MAVSDK
Hold-and-resume walk over MAVLink, SIH's 1.0 true; the drone then trailed by
up to 1.4 m).  With the feed-forward sent in the model, its own effect is
explained and only the drag is left to learn.

Why the velocity error and not the position error: the position estimate
wanders by tenths of a metre over seconds (the mock's 0.15 m, PX4's EKF
+-0.2-0.4 m), as slowly as a drag error shows, and the law learnt the wander:
on the Hold-and-resume walk the coefficient still fell from 0.95 to 0.25 with
the wander and stayed at 0.94-1.01 without.  The velocity estimate has no such
wander; on that walk the coefficient now ends at 1.02.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["DragCompensation", "DragCompensationConfig", "HorizontalLoopGains"]


@dataclass(frozen=True)
class HorizontalLoopGains:
    """PX4's horizontal position cascade (its defaults); ``from_params`` takes what the vehicle reports."""

    position_p_1_s: float = 0.95  # MPC_XY_P
    velocity_p_1_s: float = 1.8  # MPC_XY_VEL_P_ACC
    velocity_i_1_s2: float = 0.4  # MPC_XY_VEL_I_ACC
    velocity_d: float = 0.2  # MPC_XY_VEL_D_ACC

    PARAMETERS = ("MPC_XY_P", "MPC_XY_VEL_P_ACC", "MPC_XY_VEL_I_ACC", "MPC_XY_VEL_D_ACC")

    def __post_init__(self) -> None:
        values = (self.position_p_1_s, self.velocity_p_1_s, self.velocity_i_1_s2, self.velocity_d)
        if not all(math.isfinite(v) and v >= 0 for v in values) or self.position_p_1_s <= 0 or self.velocity_p_1_s <= 0:
            raise ValueError(f"bad position-loop gains {self!r}")

    @classmethod
    def from_params(cls, values: dict[str, float]) -> HorizontalLoopGains:
        """The gains the autopilot reported (missing ones keep PX4's defaults); ValueError if unusable."""
        d = cls()
        return cls(position_p_1_s=values.get("MPC_XY_P", d.position_p_1_s),
                   velocity_p_1_s=values.get("MPC_XY_VEL_P_ACC", d.velocity_p_1_s),
                   velocity_i_1_s2=values.get("MPC_XY_VEL_I_ACC", d.velocity_i_1_s2),
                   velocity_d=values.get("MPC_XY_VEL_D_ACC", d.velocity_d))


@dataclass(frozen=True)
class DragCompensationConfig:
    """The drag coefficient ``c`` (1/s: m/s^2 of drag per m/s of airspeed) and how it is learnt."""

    initial_1_s: float = 0.5  # before anything is learnt: between real quads' 0.2-0.5 and SIH's 1
    gain_1_s: float = 1.0  # how fast c adapts: with the regressor well above softening_m, an error in c decays at this rate
    min_1_s: float = 0.0  # drag never pushes the vehicle on
    max_1_s: float = 2.0  # twice SIH's 1, the most drag of any airframe known here: bounds what a disturbance can teach
    softening_m: float = 0.2  # normalisation floor of the filtered regressor L'[v] (m: c L'[v] is a velocity)
    loop: HorizontalLoopGains = field(default_factory=HorizontalLoopGains)  # PX4's position cascade the learner models (``follow`` reads the vehicle's)
    learn: bool = True  # False keeps c at initial_1_s

    def __post_init__(self) -> None:
        values = (self.initial_1_s, self.gain_1_s, self.min_1_s, self.max_1_s, self.softening_m)
        if not all(math.isfinite(v) and v >= 0 for v in values) or self.min_1_s > self.max_1_s:
            raise ValueError(f"bad drag compensation config {self!r}")
        if not self.min_1_s <= self.initial_1_s <= self.max_1_s:
            raise ValueError("initial_1_s must lie within [min_1_s, max_1_s]")
        if self.softening_m <= 0:
            raise ValueError("softening_m must be positive")


class _CascadeErrorModel:
    """PX4's horizontal cascade as a linear filter: acceleration disturbance in, the position error
    and its rate as state (the learner reads the rate).

    ``(1 + Kd) e'' = w - Kv Kp e - Kv e' + I``, ``I' = -Ki (Kp e + e')`` per axis (the D term
    acts on the vehicle's acceleration, so the plan's own acceleration enters ``w`` as ``-Kd a``)."""

    def __init__(self, gains: HorizontalLoopGains) -> None:
        self.gains = gains
        self.reset()

    def reset(self) -> None:
        self.error_m = np.zeros(2)
        self.error_rate_m_s = np.zeros(2)
        self.integral_m_s2 = np.zeros(2)

    def step(self, dt_s: float, disturbance_m_s2: np.ndarray) -> None:
        g = self.gains
        e, de = self.error_m, self.error_rate_m_s
        dde = (disturbance_m_s2 - g.velocity_p_1_s * (g.position_p_1_s * e + de) + self.integral_m_s2) / (1.0 + g.velocity_d)
        self.integral_m_s2 = self.integral_m_s2 - dt_s * g.velocity_i_1_s2 * (g.position_p_1_s * e + de)
        self.error_rate_m_s = de + dt_s * dde  # semi-implicit Euler: the poles are ~1 rad/s, the step 20 ms
        self.error_m = e + dt_s * self.error_rate_m_s


class DragCompensation:
    """The learnt horizontal drag coefficient and the feed-forward it gives."""

    def __init__(self, config: DragCompensationConfig | None = None) -> None:
        self.config = config or DragCompensationConfig()
        self.coefficient_1_s = self.config.initial_1_s
        self._known = _CascadeErrorModel(self.config.loop)  # L[c v - Kd a]: the gap the sent feed-forward explains
        self._regressor = _CascadeErrorModel(self.config.loop)  # L[v]: the gap per unit of drag
        self._sent_drag_m_s2 = np.zeros(2)  # the drag term of the last setpoint (after any cap)
        self._sent_plan_accel_m_s2 = np.zeros(2)
        self._model_started = False

    def reset_model(self) -> None:
        """Forget the cascade's state: the next ``learn`` starts it in steady flight at the stream's
        velocity (the stream restarted from the vehicle, which had long been flying like that)."""
        self._model_started = False

    def _start_model(self, stream_velocity_m_s: np.ndarray) -> None:
        # steady flight: no error, and the integrators holding whatever the inputs were all along
        self._known.reset()
        self._regressor.reset()
        self._known.integral_m_s2 = -self.coefficient_1_s * stream_velocity_m_s
        self._regressor.integral_m_s2 = -stream_velocity_m_s.copy()
        self._sent_drag_m_s2 = self.coefficient_1_s * stream_velocity_m_s
        self._sent_plan_accel_m_s2 = np.zeros(2)
        self._model_started = True

    def learn(self, dt_s: float, vehicle_velocity_ned_m_s: np.ndarray, stream_velocity_ned_m_s: np.ndarray,
              update: bool = True) -> float:
        """One stream period: runs the cascade model, and with ``update`` one gradient step; returns c.

        ``update`` False (holding) still runs the model, as PX4's integrator runs on.  Non-finite
        input (a telemetry dropout) is ignored, so c stays finite."""
        cfg = self.config
        if not (math.isfinite(dt_s) and dt_s > 0):
            return self.coefficient_1_s
        v = np.asarray(stream_velocity_ned_m_s, float)[:2]
        if not np.all(np.isfinite(v)):
            return self.coefficient_1_s
        if not self._model_started:
            self._start_model(v)
        self._known.step(dt_s, self._sent_drag_m_s2 - cfg.loop.velocity_d * self._sent_plan_accel_m_s2)
        self._regressor.step(dt_s, v)
        if not (cfg.learn and update):
            return self.coefficient_1_s
        gap_rate = np.asarray(vehicle_velocity_ned_m_s, float)[:2] - v
        if not np.all(np.isfinite(gap_rate)):
            return self.coefficient_1_s
        # gap' = explained' - c_true phi': the residual of the current estimate, against the regressor
        phi = self._regressor.error_rate_m_s
        residual = self._known.error_rate_m_s - gap_rate - self.coefficient_1_s * phi
        step = dt_s * cfg.gain_1_s * float(residual @ phi) / (float(phi @ phi) + cfg.softening_m**2)
        self.coefficient_1_s = float(np.clip(self.coefficient_1_s + step, cfg.min_1_s, cfg.max_1_s))
        return self.coefficient_1_s

    def feed_forward(self, acceleration_ned_m_s2: np.ndarray, velocity_ned_m_s: np.ndarray,
                     max_norm_m_s2: float | None = None) -> np.ndarray:
        """The acceleration to send: the planned one plus the drag at the planned velocity (horizontal).

        ``max_norm_m_s2``: the drag term is shortened so that the sum stays within it (the plan's
        own acceleration is within the limits already).  At a 5 m/s catch-up with SIH's drag the
        term alone is 5 m/s^2, and flightstack refuses a setpoint over its 5 m/s^2 (the command
        stopped, measured); PX4's velocity integrator takes the rest (and the learner's model
        is told what was sent)."""
        acc = np.array(acceleration_ned_m_s2, dtype=float)
        drag = np.zeros(3)
        drag[:2] = self.coefficient_1_s * np.asarray(velocity_ned_m_s, float)[:2]
        total = acc + drag
        if max_norm_m_s2 is not None and float(np.linalg.norm(total)) > max_norm_m_s2:
            if float(np.linalg.norm(acc)) >= max_norm_m_s2:
                total = acc * (max_norm_m_s2 / float(np.linalg.norm(acc)))
            else:
                # |acc + s drag| = max: the larger root of a quadratic in s, within [0, 1)
                dd, ad, aa = float(drag @ drag), float(acc @ drag), float(acc @ acc)
                share = (-ad + math.sqrt(max(0.0, ad * ad - dd * (aa - max_norm_m_s2**2)))) / dd
                total = acc + min(1.0, max(0.0, share)) * drag
        if np.all(np.isfinite(total[:2])) and np.all(np.isfinite(acc[:2])):
            self._sent_drag_m_s2 = total[:2] - acc[:2]
            self._sent_plan_accel_m_s2 = acc[:2].copy()
        return total
