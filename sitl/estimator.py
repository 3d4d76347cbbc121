"""What the mock reports as its position estimate (PX4's EKF2 output, in small).

Why not report the truth: on real PX4 the local position wanders by
+-0.2-0.4 m while hovering, so code tested only on a perfect mock breaks on
the first real flight.  The error is a seeded Ornstein-Uhlenbeck process;
``noise_std_m = 0`` turns it off for tests that need exact numbers.
"""

from __future__ import annotations

import math

import numpy as np


class PositionEstimator:
    def __init__(self, noise_std_m: float = 0.15, time_constant_s: float = 4.0, seed: int | None = 0) -> None:
        self.noise_std_m = noise_std_m
        self.time_constant_s = time_constant_s
        self._rng = np.random.default_rng(seed)
        self._error = np.zeros(3)

    def update(self, dt_s: float, true_position_ned_m: np.ndarray) -> np.ndarray:
        if self.noise_std_m > 0.0 and dt_s > 0.0:
            tau = self.time_constant_s
            scale = self.noise_std_m * math.sqrt(2.0 * dt_s / tau)
            self._error += -self._error * dt_s / tau + scale * self._rng.standard_normal(3) * np.array([1.0, 1.0, 0.5])
        return true_position_ned_m + self._error

    @property
    def error_ned_m(self) -> np.ndarray:
        return self._error.copy()
