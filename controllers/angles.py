"""Angle wrapping, defined once.

Why one module: headings are compared everywhere (the VIP's heading against the
drone's yaw, a bearing against a course, the mock's yaw integration), and four
hand-written wrappings disagreed at the edges.  ``math.remainder`` is exact, so
these never drift by a rounding step.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike


def wrap_pi(angle_rad: float) -> float:
    """``angle_rad`` brought into [-pi, pi] (the nearest equivalent angle)."""
    return math.remainder(float(angle_rad), math.tau)


def wrap_180(angle_deg: float) -> float:
    """``angle_deg`` brought into [-180, 180]."""
    return math.remainder(float(angle_deg), 360.0)


def wrap_180_array(angles_deg: ArrayLike) -> np.ndarray:
    """Element-wise :func:`wrap_180` for arrays (the same result, vectorised)."""
    return np.remainder(np.asarray(angles_deg, dtype=float) + 180.0, 360.0) - 180.0
