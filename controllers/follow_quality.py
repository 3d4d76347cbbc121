"""How well the drone follows, per sample: the angles PX4 Follow-Me is judged on.

Why in controllers: ``buddydrone follow`` reports them from telemetry and the
simulated runs (``sitl.evaluation``) from ground truth; one definition judges
both alike, as PX4 Follow-Me's table is.
"""

from __future__ import annotations

import numpy as np

from controllers.angles import wrap_180_array


def behind_angle_deg(drone_ned_m: np.ndarray, vip_ned_m: np.ndarray, vip_heading_rad: np.ndarray) -> np.ndarray:
    """Per sample, the angle (deg, 0..180) between "VIP -> drone" and directly behind the VIP."""
    rel = np.asarray(drone_ned_m)[:, :2] - np.asarray(vip_ned_m)[:, :2]
    behind = -np.stack([np.cos(vip_heading_rad), np.sin(vip_heading_rad)], axis=1)
    return np.abs(np.degrees(np.arctan2(behind[:, 0] * rel[:, 1] - behind[:, 1] * rel[:, 0], np.sum(behind * rel, axis=1))))


def yaw_error_deg(drone_ned_m: np.ndarray, vip_ned_m: np.ndarray, drone_yaw_rad: np.ndarray) -> np.ndarray:
    """Per sample, how far (deg, 0..180) the drone's yaw is off the bearing to the VIP."""
    rel = np.asarray(drone_ned_m)[:, :2] - np.asarray(vip_ned_m)[:, :2]
    bearing = np.degrees(np.arctan2(-rel[:, 1], -rel[:, 0]))
    return np.abs(wrap_180_array(np.degrees(drone_yaw_rad) - bearing))
