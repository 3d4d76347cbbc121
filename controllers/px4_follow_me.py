"""A model of PX4's Follow-Me (AUTO.FOLLOW_TARGET), to run as a baseline beside ours.

Why: px4-facts.md gives PX4 Follow-Me's figures on *its* walk, recorded on real
PX4 SITL; our bench walks a scripted walker whose turns we chose.  A figure
lost or won against the table may be the walk, not the follower.  This model
flies PX4's algorithm on the same walk, in the same process, through the same
mock position controller (``sitl.position_control``, PX4's cascade), so the
two followers meet on equal terms.  It follows PX4's ``TargetEstimator`` and
``FlightTaskAutoFollowTarget`` (src/modules/flight_mode_manager/tasks/
AutoFollowTarget, main branch), re-written here from their description:

* target estimator: an alpha-beta-gamma filter predicted every 10 ms; a
  FOLLOW_TARGET position is fused at most every 500 ms (and a velocity at
  most every 100 ms), with gains from the responsiveness FLW_TGT_RS (0.1:
  beta = RS^(1/3); G = 1 - beta^3, H = 1.5 (1-beta)^2 (1+beta),
  K = 0.5 (1-beta)^3); acceleration saturated at 20 m/s^2; velocity and
  acceleration zeroed after 3 s without a message;
* a second-order reference model on the estimate (natural frequency 1 rad/s,
  damping 0.7071, the estimate's velocity as the rate feed-forward);
* the target's course from the filtered velocity, frozen while the filtered or
  the estimated speed is below 1 m/s;
* the orbit angle (course + FLW_TGT_FA) followed by a jerk-limited trajectory
  (tangential limits FLW_TGT_MAX_VEL 5 m/s, 2 m/s^2, 4 m/s^3 over the follow
  distance), here Ruckig's time-optimal profile in place of PX4's
  VelocitySmoothing;
* setpoints: position on the orbit around the filtered target at the height
  FLW_TGT_HT above home, velocity = filtered target velocity + orbit
  tangential velocity, acceleration = the orbit's radial + tangential
  acceleration, yaw towards the filtered target.

Not modelled: the home-altitude drift of a real PX4 (px4-facts: up to 1.6 m
height error), RC adjustments, the gimbal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from ruckig import InputParameter, OutputParameter, Result, Ruckig

from controllers.angles import wrap_pi

__all__ = ["Px4FollowMeConfig", "Px4FollowMeModel", "Px4FollowMeSetpoint"]

_PREDICTION_PERIOD_S = 0.01
_MIN_POSITION_FUSION_INTERVAL_S = 0.5
_MIN_VELOCITY_FUSION_INTERVAL_S = 0.1
_ACCELERATION_SATURATION_M_S2 = 20.0
_STALE_AFTER_S = 3.0
_FILTER_NATURAL_FREQUENCY_RAD_S = 1.0
_FILTER_DAMPING = 0.7071
_COURSE_SPEED_DEADZONE_M_S = 1.0
_ORBIT_MAX_ACCEL_M_S2 = 2.0
_ORBIT_MAX_JERK_M_S3 = 4.0
_ALTITUDE_ACCEPTANCE_M = 3.0
_MIN_DISTANCE_FOR_YAW_M = 1.0


@dataclass(frozen=True)
class Px4FollowMeConfig:
    """PX4's FLW_TGT_* parameters (defaults as PX4's, distance and height as in the table's run)."""

    distance_m: float = 5.0  # FLW_TGT_DST
    height_m: float = 5.0  # FLW_TGT_HT, above home
    follow_angle_deg: float = 180.0  # FLW_TGT_FA (180 = behind)
    responsiveness: float = 0.1  # FLW_TGT_RS
    max_orbit_speed_m_s: float = 5.0  # FLW_TGT_MAX_VEL
    initial_orbit_angle_rad: float = 0.0  # px4-facts: on activation the orbit angle starts at north

    def __post_init__(self) -> None:
        for name in ("distance_m", "height_m", "max_orbit_speed_m_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"Px4FollowMeConfig.{name} must be positive and finite, got {value!r}")


@dataclass(frozen=True)
class Px4FollowMeSetpoint:
    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    acceleration_ned_m_s2: np.ndarray
    yaw_rad: float


class _TargetEstimator:
    """PX4's alpha-beta-gamma follow-target estimator (see the module docstring)."""

    def __init__(self, responsiveness: float) -> None:
        rs = min(1.0, max(0.1, responsiveness))
        beta_p = rs ** (1.0 / 3.0)
        beta_v = 0.9 * beta_p
        self.g_p = 1.0 - beta_p**3
        self.h_p = 1.5 * (1.0 - beta_p) ** 2 * (1.0 + beta_p)
        self.k_p = 0.5 * (1.0 - beta_p) ** 3
        self.g_v = 1.0 - beta_v**2
        self.h_v = (1.0 - beta_v) ** 2
        self.pos: np.ndarray | None = None
        self.vel = np.zeros(3)
        self.acc = np.zeros(3)
        self._t: float | None = None
        self._last_message_s: float | None = None
        self._last_pos_fusion_s = -math.inf
        self._last_vel_fusion_s = -math.inf
        self._last_pos_measurement: np.ndarray | None = None
        self._last_vel_measurement: np.ndarray | None = None

    def predict_to(self, t_s: float) -> None:
        if self._t is None:
            self._t = t_s
            return
        while self._t + _PREDICTION_PERIOD_S <= t_s + 1e-9:
            dt = _PREDICTION_PERIOD_S
            if self.pos is not None:
                self.pos = self.pos + dt * self.vel + 0.5 * dt * dt * self.acc
                self.vel = self.vel + dt * self.acc
            self._t += dt
        if self._last_message_s is not None and t_s - self._last_message_s >= _STALE_AFTER_S:
            self.vel[:] = 0.0
            self.acc[:] = 0.0

    @staticmethod
    def _fusable(value: np.ndarray, previous: np.ndarray | None, t_s: float, last_s: float, min_interval_s: float) -> bool:
        changed = previous is None or bool(np.linalg.norm(value - previous) > 1e-6)
        old_enough = t_s - last_s > min_interval_s
        too_old = t_s - last_s > 2 * min_interval_s
        return bool(np.all(np.isfinite(value))) and old_enough and (changed or too_old)

    @staticmethod
    def _fusion_interval(t_s: float, last_s: float) -> float:
        """Time since the last fusion, bounded as PX4 bounds it (1 ms ... 20 s; 20 s before any)."""
        return min(20.0, max(1e-3, t_s - last_s)) if math.isfinite(last_s) else 20.0

    def fuse(self, t_s: float, position_ned_m: np.ndarray, velocity_ned_m_s: np.ndarray | None) -> None:
        pos = np.asarray(position_ned_m, dtype=float).reshape(3)
        vel = None if velocity_ned_m_s is None else np.asarray(velocity_ned_m_s, dtype=float).reshape(3)
        if not np.all(np.isfinite(pos)):
            return
        self.predict_to(t_s)
        if self.pos is None:
            self.pos = pos.copy()
            self.vel = vel.copy() if vel is not None and np.all(np.isfinite(vel)) else np.zeros(3)
            self.acc = np.zeros(3)
            self._last_pos_measurement, self._last_vel_measurement = pos.copy(), vel
        self._last_message_s = t_s
        if self._fusable(pos, self._last_pos_measurement, t_s, self._last_pos_fusion_s, _MIN_POSITION_FUSION_INTERVAL_S):
            dt = self._fusion_interval(t_s, self._last_pos_fusion_s)
            self._last_pos_fusion_s = t_s
            innovation = pos - self.pos
            self.pos = self.pos + self.g_p * innovation
            self.vel = self.vel + self.h_p / dt * innovation
            self.acc = self.acc + 2.0 * self.k_p / (dt * dt) * innovation
            self._last_pos_measurement = pos.copy()
        if vel is not None and np.all(np.isfinite(vel)) and self._fusable(
                vel, self._last_vel_measurement, t_s, self._last_vel_fusion_s, _MIN_VELOCITY_FUSION_INTERVAL_S):
            dt = self._fusion_interval(t_s, self._last_vel_fusion_s)
            self._last_vel_fusion_s = t_s
            innovation = vel - self.vel
            self.vel = self.vel + self.g_v * innovation
            self.acc = self.acc + self.h_v / dt * innovation
            self._last_vel_measurement = vel.copy()
        norm = float(np.linalg.norm(self.acc))
        if norm > _ACCELERATION_SATURATION_M_S2:
            self.acc *= _ACCELERATION_SATURATION_M_S2 / norm


class Px4FollowMeModel:
    """PX4's Follow-Me flight task and target estimator, stepped in simulated time."""

    def __init__(self, config: Px4FollowMeConfig | None = None, home_z_m: float = 0.0) -> None:
        self.config = cfg = config or Px4FollowMeConfig()
        self.home_z_m = home_z_m
        self.estimator = _TargetEstimator(cfg.responsiveness)
        self._filter_pos: np.ndarray | None = None
        self._filter_rate = np.zeros(3)
        self._course_rad = 0.0
        self._t: float | None = None
        r = cfg.distance_m
        self._orbit = Ruckig(1)
        self._orbit_in = InputParameter(1)
        self._orbit_out = OutputParameter(1)
        self._orbit_in.current_position = [cfg.initial_orbit_angle_rad]
        self._orbit_in.current_velocity = [0.0]
        self._orbit_in.current_acceleration = [0.0]
        self._orbit_in.max_velocity = [cfg.max_orbit_speed_m_s / r]
        self._orbit_in.max_acceleration = [_ORBIT_MAX_ACCEL_M_S2 / r]
        self._orbit_in.max_jerk = [_ORBIT_MAX_JERK_M_S3 / r]
        self.target_position_filtered: np.ndarray | None = None

    def observe_target(self, t_s: float, position_ned_m: np.ndarray, velocity_ned_m_s: np.ndarray | None = None) -> None:
        """One FOLLOW_TARGET message (position, and velocity if it carries one)."""
        if math.isfinite(t_s):
            self.estimator.fuse(t_s, position_ned_m, velocity_ned_m_s)

    def _update_filter(self, dt: float) -> None:
        est = self.estimator
        assert est.pos is not None  # step() holds until the first target message
        if self._filter_pos is None:
            self._filter_pos, self._filter_rate = est.pos.copy(), est.vel.copy()
            return
        w, z = _FILTER_NATURAL_FREQUENCY_RAD_S, _FILTER_DAMPING
        steps = max(1, math.ceil(dt / 0.005))
        h = dt / steps
        for _ in range(steps):
            acc = w * w * (est.pos - self._filter_pos) + 2.0 * z * w * (est.vel - self._filter_rate)
            self._filter_rate = self._filter_rate + h * acc
            self._filter_pos = self._filter_pos + h * self._filter_rate

    def _step_orbit(self, dt: float) -> tuple[float, float, float]:
        follow = math.radians(self.config.follow_angle_deg)
        current = float(self._orbit_in.current_position[0])
        target = current + wrap_pi(self._course_rad + follow - current)
        self._orbit.delta_time = dt
        self._orbit_in.target_position = [target]
        self._orbit_in.target_velocity = [0.0]
        self._orbit_in.target_acceleration = [0.0]
        result = self._orbit.update(self._orbit_in, self._orbit_out)
        if result in (Result.Working, Result.Finished):
            self._orbit_out.pass_to_input(self._orbit_in)
        return (float(self._orbit_in.current_position[0]), float(self._orbit_in.current_velocity[0]),
                float(self._orbit_in.current_acceleration[0]))

    def step(self, t_s: float, vehicle_position_ned_m: np.ndarray) -> Px4FollowMeSetpoint | None:
        """The trajectory setpoint at ``t_s`` (None before the first target message: hold)."""
        dt = 0.02 if self._t is None else max(1e-3, t_s - self._t)
        self._t = t_s
        est = self.estimator
        est.predict_to(t_s)
        if est.pos is None:
            return None
        self._update_filter(dt)
        pos, rate = self._filter_pos, self._filter_rate
        assert pos is not None  # _update_filter sets it
        self.target_position_filtered = pos.copy()
        if (np.linalg.norm(rate[:2]) >= _COURSE_SPEED_DEADZONE_M_S and np.linalg.norm(est.vel[:2]) >= _COURSE_SPEED_DEADZONE_M_S):
            self._course_rad = math.atan2(rate[1], rate[0])
        angle, angle_rate, angle_acc = self._step_orbit(dt)
        r = self.config.distance_m
        radial = np.array([math.cos(angle), math.sin(angle)])
        tangent = np.array([-math.sin(angle), math.cos(angle)])
        desired = np.array([pos[0] + r * radial[0], pos[1] + r * radial[1], self.home_z_m - self.config.height_m])
        veh = np.asarray(vehicle_position_ned_m, dtype=float)
        to_target = pos[:2] - veh[:2]
        yaw = math.atan2(to_target[1], to_target[0]) if np.linalg.norm(to_target) > _MIN_DISTANCE_FOR_YAW_M else math.nan
        if abs(desired[2] - veh[2]) >= _ALTITUDE_ACCEPTANCE_M:  # PX4 climbs to the follow height first
            return Px4FollowMeSetpoint(np.array([veh[0], veh[1], desired[2]]), np.array([math.nan, math.nan, math.nan]),
                                       np.full(3, math.nan), yaw)
        tangential_velocity = tangent * angle_rate * r
        accel_xy = -radial * (angle_rate * r) ** 2 / r + tangent * angle_acc * r
        velocity = np.array([rate[0] + tangential_velocity[0], rate[1] + tangential_velocity[1], math.nan])
        accel = np.array([accel_xy[0], accel_xy[1], math.nan])
        return Px4FollowMeSetpoint(desired, velocity, accel, yaw)
