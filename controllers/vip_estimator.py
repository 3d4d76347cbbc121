"""VIP state from sparse, noisy position fixes: a constant-velocity Kalman filter
plus a rate-limited heading.

Why: a follow target arrives at 1-10 Hz with metres of noise (a phone's GPS in
FOLLOW_TARGET, a detector's box).  PX4 Follow-Me passes that noise almost
straight into the motion (jerk x6 with 1 m noise) and takes its heading from
a velocity it does not know well (PX4 #17473).  Here the filter gives a
position and velocity at any query time, and the heading that defines
"behind" turns at most ``max_heading_rate_rad_s`` and only while the VIP
actually walks, so a standing VIP does not spin the drone around and a U-turn
becomes an orbit, not a jump.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["VipEstimate", "VipEstimator", "VipEstimatorConfig"]


@dataclass(frozen=True)
class VipEstimatorConfig:
    """Noise model and heading behaviour.

    ``accel_noise_m_s2``: white-acceleration spectral density of a walker
    (turns, stops); ``position_noise_m``: default fix std when a fix has none.
    """

    accel_noise_m_s2: float = 0.7
    position_noise_m: float = 0.5
    min_walking_speed_m_s: float = 0.35
    max_heading_rate_rad_s: float = math.radians(35.0)
    gate_sigma: float = 6.0
    turn_rate_time_constant_s: float = 0.4
    max_turn_rate_rad_s: float = math.radians(90.0)


@dataclass(frozen=True)
class VipEstimate:
    time_s: float
    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    heading_rad: float  # the smoothed, rate-limited heading ("behind" is opposite to it)
    position_std_m: float
    age_s: float  # time since the last accepted fix
    turn_rate_rad_s: float = 0.0  # low-passed rate of the velocity direction (0 unless walking)

    @property
    def speed_m_s(self) -> float:
        return float(np.linalg.norm(self.velocity_ned_m_s[:2]))


class VipEstimator:
    """Per-axis CV Kalman filter (north, east, down) with a heading filter."""

    def __init__(self, config: VipEstimatorConfig | None = None) -> None:
        self.config = config or VipEstimatorConfig()
        self._x = np.zeros(6)  # p(3), v(3)
        self._p = np.eye(6)
        self._t: float | None = None
        self._last_fix_s: float | None = None
        self._heading: float | None = None
        self._heading_t: float | None = None
        self._raw_heading: float | None = None
        self._raw_heading_t: float | None = None
        self._turn_rate = 0.0
        self.rejected_count = 0
        self.fix_count = 0

    @property
    def has_fix(self) -> bool:
        return self._last_fix_s is not None

    def reset(self) -> None:
        self.__init__(self.config)

    def _predict(self, t_s: float) -> None:
        dt = t_s - self._t
        if dt <= 0:
            return
        q = self.config.accel_noise_m_s2**2
        f = np.eye(6)
        f[0:3, 3:6] = np.eye(3) * dt
        q1 = np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]]) * q
        qm = np.zeros((6, 6))
        for i in range(3):
            qm[np.ix_([i, i + 3], [i, i + 3])] = q1
        self._x = f @ self._x
        self._p = f @ self._p @ f.T + qm
        self._t = t_s

    def add_fix(self, t_s: float, position_ned_m: np.ndarray, velocity_ned_m_s: np.ndarray | None = None,
                position_std_m: float | None = None, velocity_std_m_s: float = 0.5,
                heading_rad: float | None = None) -> bool:
        """Fuse one position fix (optionally with a velocity and heading); False if rejected.

        Non-finite or out-of-gate fixes are rejected and counted (never fused).
        Fixes older than the filter time are fused at the filter time (they are
        rare and late by less than a period).
        """
        pos = np.asarray(position_ned_m, dtype=float).reshape(3)
        if not (math.isfinite(t_s) and np.all(np.isfinite(pos))):
            self.rejected_count += 1
            return False
        std = self.config.position_noise_m if position_std_m is None or not math.isfinite(position_std_m) else max(0.05, position_std_m)
        vel = None if velocity_ned_m_s is None else np.asarray(velocity_ned_m_s, dtype=float).reshape(3)
        if vel is not None and not np.all(np.isfinite(vel)):
            vel = None
        if self._t is None:
            self._x = np.concatenate([pos, vel if vel is not None else np.zeros(3)])
            self._p = np.diag([std**2] * 3 + [(velocity_std_m_s if vel is not None else 1.5) ** 2] * 3)
            self._t = t_s
            self._last_fix_s = t_s
            self.fix_count += 1
            if heading_rad is not None and math.isfinite(heading_rad):
                self._heading, self._heading_t = float(heading_rad), t_s
            return True
        self._predict(max(t_s, self._t))
        if vel is not None:
            h = np.eye(6)
            z = np.concatenate([pos, vel])
            r = np.diag([std**2] * 3 + [velocity_std_m_s**2] * 3)
        else:
            h = np.hstack([np.eye(3), np.zeros((3, 3))])
            z = pos
            r = np.eye(3) * std**2
        innov = z - h @ self._x
        s = h @ self._p @ h.T + r
        d2 = float(innov @ np.linalg.solve(s, innov))
        if d2 > self.config.gate_sigma**2 * len(z):
            # a wild jump: accept only if nothing was heard for long (target re-acquired)
            if self._last_fix_s is not None and t_s - self._last_fix_s < 3.0:
                self.rejected_count += 1
                return False
            self._t = None
            return self.add_fix(t_s, pos, vel, std, velocity_std_m_s, heading_rad)
        k = self._p @ h.T @ np.linalg.inv(s)
        self._x = self._x + k @ innov
        self._p = (np.eye(6) - k @ h) @ self._p
        self._last_fix_s = t_s
        self.fix_count += 1
        self._update_heading(t_s, heading_rad)
        return True

    def _update_turn_rate(self, t_s: float, speed: float) -> None:
        """Low-passed rate of the velocity direction: how fast the VIP is turning now."""
        cfg = self.config
        if speed < cfg.min_walking_speed_m_s:
            self._raw_heading = None
            self._turn_rate = 0.0
            return
        raw = math.atan2(self._x[4], self._x[3])
        if self._raw_heading is not None and t_s > self._raw_heading_t:
            dt = t_s - self._raw_heading_t
            rate = math.remainder(raw - self._raw_heading, 2 * math.pi) / dt
            k = min(1.0, dt / cfg.turn_rate_time_constant_s)
            self._turn_rate += k * (float(np.clip(rate, -cfg.max_turn_rate_rad_s, cfg.max_turn_rate_rad_s)) - self._turn_rate)
        self._raw_heading, self._raw_heading_t = raw, t_s

    def _update_heading(self, t_s: float, heading_hint_rad: float | None, new_fix: bool = True) -> None:
        cfg = self.config
        v = self._x[3:5]
        speed = float(np.linalg.norm(v))
        if new_fix:
            self._update_turn_rate(t_s, speed)
        if speed >= cfg.min_walking_speed_m_s:
            wanted = math.atan2(v[1], v[0])
        elif heading_hint_rad is not None and math.isfinite(heading_hint_rad) and self._heading is None:
            wanted = float(heading_hint_rad)
        else:
            self._heading_t = t_s if self._heading is not None else self._heading_t
            return
        if self._heading is None:
            self._heading, self._heading_t = wanted, t_s
            return
        dt = max(0.0, t_s - (self._heading_t or t_s))
        step = math.remainder(wanted - self._heading, 2 * math.pi)
        max_step = cfg.max_heading_rate_rad_s * dt
        self._heading = math.remainder(self._heading + float(np.clip(step, -max_step, max_step)), 2 * math.pi)
        self._heading_t = t_s

    def estimate(self, t_s: float) -> VipEstimate | None:
        """The state predicted to ``t_s`` (None before the first fix).  Does not change the filter."""
        if self._t is None:
            return None
        dt = max(0.0, t_s - self._t)
        pos = self._x[0:3] + self._x[3:6] * dt
        vel = self._x[3:6].copy()
        pos_var = float(np.trace(self._p[0:2, 0:2])) / 2 + (self.config.accel_noise_m_s2 * dt**1.5) ** 2 / 3
        heading = self._heading
        if heading is None:
            heading = math.atan2(vel[1], vel[0]) if np.linalg.norm(vel[:2]) > 1e-6 else 0.0
        return VipEstimate(t_s, pos, vel, float(heading), math.sqrt(max(pos_var, 0.0)), t_s - (self._last_fix_s or t_s),
                           self._turn_rate)

    def advance_heading(self, t_s: float) -> None:
        """Let the rate-limited heading keep turning between fixes (called by the follower)."""
        if self._t is not None:
            self._update_heading(t_s, None, new_fix=False)
