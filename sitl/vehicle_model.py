"""Rigid-body multicopter model behind the mock autopilot (PX4 SIH-like).

Why this level of detail: clients judge an autopilot by how its telemetry
moves, so the model reproduces what PX4's SIH quad shows on the wire
(``px4-sih-traces``): a 1 kg quad with linear drag (SIH_KDV = 1 N/(m/s)),
rotors that cannot pull more than 4 x SIH_T_MAX, a thrust/attitude loop that
answers with a first-order lag, a ground it cannot sink into, and a battery
that drains with thrust.  Rotational dynamics are reduced to that lag: the
position controller asks for a thrust vector and the airframe tilts towards it
with time constant ``attitude_time_constant_s``; yaw is a rate loop with its
own lag.  These are the assumptions; ``docs/sitl.md`` lists them.

Frames: local NED in metres about the EKF origin (= home on the ground),
gravity +z.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from controllers.angles import wrap_pi

GRAVITY_M_S2 = 9.80665


@dataclass
class AirframeParams:
    """Physical constants (SIH defaults) and the assumed loop lags."""

    mass_kg: float = 1.0
    linear_drag_n_per_m_s: float = 1.0  # SIH_KDV
    max_thrust_per_rotor_n: float = 5.0  # SIH_T_MAX
    rotor_count: int = 4
    idle_thrust_fraction: float = 0.05
    attitude_time_constant_s: float = 0.12
    yaw_rate_time_constant_s: float = 0.28
    max_yaw_rate_rad_s: float = math.radians(200.0)
    # Battery: 4S LiPo, 5 Ah; hover draws ~ 12 A.
    battery_cells: int = 4
    battery_capacity_mah: float = 5000.0
    hover_current_a: float = 12.0
    cell_full_v: float = 4.2
    cell_empty_v: float = 3.5

    @property
    def max_thrust_accel_m_s2(self) -> float:
        return self.rotor_count * self.max_thrust_per_rotor_n / self.mass_kg


@dataclass
class WindModel:
    """Mean wind plus a seeded Ornstein-Uhlenbeck gust (m/s, NED)."""

    mean_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_std_m_s: float = 0.0
    gust_time_constant_s: float = 3.0


@dataclass
class TruthState:
    """Ground-truth kinematic state (what SIH's HIL_STATE_QUATERNION shows)."""

    time_s: float = 0.0
    position_ned_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    velocity_ned_m_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    acceleration_ned_m_s2: np.ndarray = field(default_factory=lambda: np.zeros(3))
    thrust_accel_ned_m_s2: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, -GRAVITY_M_S2]))
    yaw_rad: float = 0.0
    yaw_rate_rad_s: float = 0.0
    on_ground: bool = True
    battery_used_mah: float = 0.0
    current_a: float = 0.0

    @property
    def roll_pitch_rad(self) -> tuple[float, float]:
        """Roll and pitch that point the body z axis along the thrust vector."""
        t = -self.thrust_accel_ned_m_s2  # thrust is along -body z
        norm = math.sqrt(t[0] * t[0] + t[1] * t[1] + t[2] * t[2])
        if norm < 1e-6:
            return 0.0, 0.0
        # t is the body z axis (scaled): rotate it into the yaw frame, then read ZYX angles off it.
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        fwd = c * t[0] + s * t[1]
        right = -s * t[0] + c * t[1]
        down = t[2]
        pitch = math.atan2(fwd, down)  # nose down (negative) when accelerating forward
        roll = math.atan2(-right, math.hypot(fwd, down))
        return roll, pitch


class MulticopterModel:
    """Integrates the airframe under a thrust-vector and yaw-rate command."""

    def __init__(
        self,
        airframe: AirframeParams | None = None,
        wind: WindModel | None = None,
        seed: int | None = 0,
    ) -> None:
        self.airframe = airframe or AirframeParams()
        self.wind = wind or WindModel()
        self._rng = np.random.default_rng(seed)
        self._gust = np.zeros(3)
        self.state = TruthState()
        self.state.thrust_accel_ned_m_s2 = np.array([0.0, 0.0, -GRAVITY_M_S2 * self.airframe.idle_thrust_fraction])

    def reset(self, position_ned_m: np.ndarray, yaw_rad: float = 0.0, in_air: bool = False) -> None:
        self.state = TruthState(
            time_s=self.state.time_s,
            position_ned_m=np.array(position_ned_m, dtype=float),
            yaw_rad=float(yaw_rad),
            on_ground=not in_air,
            battery_used_mah=self.state.battery_used_mah,
        )
        if in_air:
            self.state.thrust_accel_ned_m_s2 = np.array([0.0, 0.0, -GRAVITY_M_S2])
        else:
            self.state.thrust_accel_ned_m_s2 = np.array([0.0, 0.0, -GRAVITY_M_S2 * self.airframe.idle_thrust_fraction])

    def step(self, dt_s: float, thrust_accel_cmd_ned_m_s2: np.ndarray, yaw_rate_cmd_rad_s: float, armed: bool) -> None:
        """Advance by ``dt_s`` seconds.

        ``thrust_accel_cmd_ned_m_s2`` is the specific force the rotors should
        produce (acceleration setpoint minus gravity).  Disarmed rotors give no
        thrust.  Non-finite commands are treated as "idle" so that a bug
        upstream can never fling the simulated vehicle away.
        """
        # Scalar arithmetic on purpose: this runs 200 times per simulated second and numpy's
        # per-call overhead on 3-vectors would dominate the mock's CPU use.
        a = self.airframe
        s = self.state
        cx, cy, cz = (float(v) for v in thrust_accel_cmd_ned_m_s2)
        if not armed or not (math.isfinite(cx) and math.isfinite(cy) and math.isfinite(cz)):
            cx, cy, cz = 0.0, 0.0, (0.0 if not armed else -GRAVITY_M_S2 * a.idle_thrust_fraction)
        if not math.isfinite(yaw_rate_cmd_rad_s) or not armed:
            yaw_rate_cmd_rad_s = 0.0
        # Rotors push only "up" along body z: clamp the magnitude, never a downward push.
        cz = min(cz, 0.0)
        mag = math.sqrt(cx * cx + cy * cy + cz * cz)
        max_acc = a.max_thrust_accel_m_s2
        min_acc = GRAVITY_M_S2 * a.idle_thrust_fraction if armed else 0.0
        if mag > max_acc:
            k = max_acc / mag
            cx, cy, cz = cx * k, cy * k, cz * k
        elif mag < min_acc:
            cx, cy, cz = 0.0, 0.0, -min_acc
        alpha = min(1.0, dt_s / a.attitude_time_constant_s)
        tx, ty, tz = (float(v) for v in s.thrust_accel_ned_m_s2)
        tx += alpha * (cx - tx)
        ty += alpha * (cy - ty)
        tz += alpha * (cz - tz)
        s.thrust_accel_ned_m_s2 = np.array([tx, ty, tz])

        # Wind gusts (OU process), seeded.
        if self.wind.gust_std_m_s > 0.0:
            tau = self.wind.gust_time_constant_s
            self._gust += (-self._gust * dt_s / tau) + self.wind.gust_std_m_s * math.sqrt(2.0 * dt_s / tau) * self._rng.standard_normal(3)
            self._gust[2] *= 0.3
        wn, we, wd = self.wind.mean_ned_m_s
        gn, ge, gd = (float(v) for v in self._gust)
        vx, vy, vz = (float(v) for v in s.velocity_ned_m_s)
        kd = a.linear_drag_n_per_m_s / a.mass_kg
        ax = tx - kd * (vx - wn - gn)
        ay = ty - kd * (vy - we - ge)
        az = tz + GRAVITY_M_S2 - kd * (vz - wd - gd)

        if s.on_ground:
            # Lift off only when thrust beats gravity.
            if az < -1e-3:
                s.on_ground = False
            else:
                ax = ay = az = 0.0
                vx = vy = vz = 0.0
        nvx, nvy, nvz = vx + ax * dt_s, vy + ay * dt_s, vz + az * dt_s
        px, py, pz = (float(v) for v in s.position_ned_m)
        px += (vx + nvx) * 0.5 * dt_s
        py += (vy + nvy) * 0.5 * dt_s
        pz += (vz + nvz) * 0.5 * dt_s
        if pz >= 0.0 and not s.on_ground:
            # Touchdown: the ground stops the vertical motion, and friction the horizontal.
            pz = 0.0
            if nvz > 0.0:
                nvx = nvy = nvz = 0.0
                s.on_ground = True
        s.acceleration_ned_m_s2 = np.array([ax, ay, az])
        s.velocity_ned_m_s = np.array([nvx, nvy, nvz])
        s.position_ned_m = np.array([px, py, pz])

        beta = min(1.0, dt_s / a.yaw_rate_time_constant_s)
        rate_cmd = max(-a.max_yaw_rate_rad_s, min(a.max_yaw_rate_rad_s, yaw_rate_cmd_rad_s))
        s.yaw_rate_rad_s += beta * (rate_cmd - s.yaw_rate_rad_s)
        if s.on_ground:
            s.yaw_rate_rad_s = 0.0
        s.yaw_rad = wrap_pi(s.yaw_rad + s.yaw_rate_rad_s * dt_s)

        thrust_fraction = math.sqrt(tx * tx + ty * ty + tz * tz) / GRAVITY_M_S2 if armed else 0.0
        s.current_a = (a.hover_current_a * thrust_fraction**1.5 + 0.5) if armed else 0.3
        s.battery_used_mah += s.current_a * dt_s / 3.6
        s.time_s += dt_s

    # --- battery ----------------------------------------------------------------------
    def battery_remaining_fraction(self) -> float:
        a = self.airframe
        return max(0.0, 1.0 - self.state.battery_used_mah / a.battery_capacity_mah)

    def battery_voltage_v(self) -> float:
        a = self.airframe
        frac = self.battery_remaining_fraction()
        cell = a.cell_empty_v + (a.cell_full_v - a.cell_empty_v) * frac - 0.004 * self.state.current_a
        return a.battery_cells * cell
