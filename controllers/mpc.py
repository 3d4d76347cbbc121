"""Model-predictive follower: a QP over ~2 s, built once with CasADi, solved by OSQP.

Why a QP (and not an NLP through IPOPT): with the drone as a triple
integrator (jerk input, so the plan is already jerk-limited and Ruckig
downstream only has to follow it), the VIP predicted at constant velocity and the (d, h') band as
half-planes (``controllers.geometry``), every constraint is linear and the
cost quadratic, except the keep-out circles.  Those are non-convex; they are
**linearised about the previous solution** as half-planes (the tangent plane
at the point of the circle nearest the previously planned position), which is
the usual sequential-convexification step and exact to first order.  Yaw is
kept in the same QP as a decoupled double integrator that tracks the bearing
to the VIP computed from the previous plan (also a linearisation).  A QP
solves in about a millisecond (px4-facts: OSQP median 1.4 ms at N = 20; IPOPT
13 ms), which leaves room for 10-20 Hz.

Structure (built once in :meth:`MpcFollower.__init__`): decision vector
``z = [x_1..x_N, u_0..u_{N-1}, slacks]`` with ``x = (p_ned, v_ned, a_ned,
yaw, yaw_rate)`` and ``u = (jerk_ned, yaw_acc)``; the parameters (current state,
previous input, VIP position/velocity, reference heading, target (d, h'),
band rows, keep-out normals, yaw references) enter the QP matrices through
CasADi functions evaluated per solve.  A control step allocates no solver.

Soft constraints (slack, exact L1 + L2 penalty, reported): the band, the
lateral offset, the velocity, acceleration and yaw-rate limits and the
keep-out circles.  Input (jerk, yaw acceleration) limits are hard, per axis
like Ruckig's.  Therefore ``u = 0`` with large slacks is always feasible: the QP cannot be infeasible, only unsolved (iteration
limit, numerical trouble), and then the follower gets a fallback (the previous
plan shifted, or a brake-and-hold), flagged in :class:`MpcResult`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from controllers.geometry import Band

__all__ = ["BAND_ROWS", "KeepOutCircle", "MpcConfig", "MpcFollower", "MpcProblemInput", "MpcResult", "predict_vip_path"]

#: The band always has this many half-planes (``derive_band`` builds 10).
BAND_ROWS = 10
#: Number of sides of the polygons that approximate speed/acceleration discs.
_POLY_SIDES = 8


@dataclass(frozen=True)
class KeepOutCircle:
    """A vertical cylinder the drone must stay out of (obstacle), NED metres."""

    north_m: float
    east_m: float
    radius_m: float


@dataclass(frozen=True)
class MpcConfig:
    """Horizon, limits and weights.  Limits are the follower's, set at or below
    the autopilot's (``controllers.smoothing.MotionLimits``), so the Ruckig
    stage downstream rarely has to clip."""

    horizon_steps: int = 20
    step_s: float = 0.1
    max_speed_xy_m_s: float = 4.0
    max_speed_up_m_s: float = 1.5
    max_speed_down_m_s: float = 1.0
    max_accel_xy_m_s2: float = 2.0  # horizontal norm (8-sided polygon inside the disc)
    max_accel_z_m_s2: float = 1.5
    max_jerk_xy_m_s3: float = 1.8  # horizontal norm (8-sided polygon inside the disc, hard)
    max_jerk_z_m_s3: float = 1.3
    max_yaw_rate_rad_s: float = math.radians(45.0)
    max_yaw_accel_rad_s2: float = math.radians(60.0)
    max_lateral_offset_m: float = 4.0
    vip_keep_out_radius_m: float = 2.0
    max_obstacles: int = 4
    weight_position_xy: float = 1.0
    weight_position_z: float = 6.0
    weight_terminal: float = 5.0
    weight_terminal_velocity: float = 4.0
    weight_terminal_accel: float = 4.0
    weight_terminal_yaw_rate: float = 20.0
    # Matching the reference's velocity firmly (2.5, was 0.6 before the drag feed-forward) ends a
    # catch-up without the along-track overshoot that kept the drone 0.5-0.9 m off the follow
    # point for 3 s after the 90 deg turn (time back 7.3 -> 4.7 s at 10 Hz, 8.2 -> 5.1 s at 1 Hz)
    # and lowers the jerk; the firmer range weight (5, was 3) holds the radius in the U-turn's
    # orbit, which the velocity match alone let shrink to 3.6 m.
    weight_range: float = 5.0
    weight_velocity_match: float = 2.5
    weight_accel: float = 0.3
    weight_jerk: float = 1.0
    weight_yaw: float = 10.0
    weight_yaw_rate: float = 0.1
    weight_yaw_accel: float = 0.2
    weight_slack_l1: float = 200.0
    weight_slack_l2: float = 2000.0
    weight_safety_slack_l1: float = 2000.0
    qp_solver: str = "osqp"
    osqp_max_iter: int = 4000
    osqp_eps: float = 1e-4
    fallback_plan_max_age_s: float = 0.5
    max_predicted_turn_rad: float = math.radians(45.0)  # a walker finishes turns; more overshoots their end
    # the VIP's speed change is carried on this long (a stop seen coming: clean 10 Hz fixes, minimum
    # distance 3.79 -> 3.91 m, distance RMS 0.37 -> 0.30 m on the PX4 walk; 0 switches it off)
    max_predicted_speed_change_s: float = 0.5
    match_reference_velocity: bool = True  # velocity cost against the reference point's velocity (False: the VIP's)

    @property
    def horizon_s(self) -> float:
        return self.horizon_steps * self.step_s


@dataclass
class MpcProblemInput:
    """One solve's data.  NED metres, seconds, radians.

    ``vip_heading_rad``: the direction the VIP faces, already smoothed by the
    estimator (the band and "behind" are measured along it).
    ``target_distance_m`` / ``target_height_above_head_m``: the chosen point of
    the band.  ``band``: its half-planes (None = no band constraint).
    """

    time_s: float
    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    acceleration_ned_m_s2: np.ndarray
    yaw_rad: float
    yaw_rate_rad_s: float
    vip_position_ned_m: np.ndarray
    vip_velocity_ned_m_s: np.ndarray
    vip_heading_rad: float
    vip_height_m: float
    target_distance_m: float
    target_height_above_head_m: float
    band: Band | None = None
    obstacles: list[KeepOutCircle] = field(default_factory=list)
    lateral_offset_m: float = 0.0
    vip_turn_rate_rad_s: float = 0.0  # > 0: turning right; the prediction follows an arc
    vip_speed_change_m_s2: float = 0.0  # the VIP slowing (< 0) or speeding up along its velocity
    max_orbit_speed_m_s: float | None = None  # the reference swings round the VIP at most this fast (see _orbit_headings)


@dataclass
class MpcResult:
    """The plan and how it was obtained.

    ``status``: ``solved``, ``solved_inaccurate``, ``fallback_previous_plan``,
    ``fallback_brake`` or ``invalid_input``.  ``max_slack`` per group (metres,
    m/s or rad/s) shows which soft constraints were violated and by how much.
    Every array is finite.
    """

    status: str
    time_s: float
    positions_ned_m: np.ndarray  # (N+1, 3), row 0 = current
    velocities_ned_m_s: np.ndarray  # (N+1, 3)
    accelerations_ned_m_s2: np.ndarray  # (N+1, 3)
    jerks_ned_m_s3: np.ndarray  # (N, 3), piecewise constant over each step
    yaw_rad: np.ndarray  # (N+1,)
    yaw_rate_rad_s: np.ndarray  # (N+1,)
    max_slack: dict[str, float]
    solve_time_s: float
    message: str = ""

    @property
    def is_fallback(self) -> bool:
        return self.status.startswith("fallback") or self.status == "invalid_input"

    def state_at(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float]:
        """Planned (position, velocity, acceleration, yaw, yaw_rate) at absolute time t_s
        (piecewise-constant jerk, exact within a step)."""
        n = len(self.jerks_ned_m_s3)
        dt = self._step_s
        tau = float(np.clip(t_s - self.time_s, 0.0, n * dt))
        k = min(int(tau / dt), n - 1)
        s = tau - k * dt
        j = self.jerks_ned_m_s3[k]
        a0, v0 = self.accelerations_ned_m_s2[k], self.velocities_ned_m_s[k]
        p = self.positions_ned_m[k] + v0 * s + a0 * s * s / 2 + j * s**3 / 6
        v = v0 + a0 * s + j * s * s / 2
        a = a0 + j * s
        yaw_acc = (self.yaw_rate_rad_s[k + 1] - self.yaw_rate_rad_s[k]) / dt
        yaw = self.yaw_rad[k] + self.yaw_rate_rad_s[k] * s + 0.5 * yaw_acc * s * s
        yaw_rate = self.yaw_rate_rad_s[k] + yaw_acc * s
        return p, v, a, float(yaw), float(yaw_rate)

    _step_s: float = 0.1


def predict_vip_path(position_ned_m: np.ndarray, velocity_ned_m_s: np.ndarray, heading_rad: float, turn_rate_rad_s: float,
                     times_s: np.ndarray, max_turn_rad: float, speed_change_m_s2: float = 0.0,
                     max_speed_change_s: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """VIP positions, velocities and reference headings at ``times_s`` ahead.

    Constant velocity when ``turn_rate_rad_s`` is 0; otherwise a constant-turn
    arc (the velocity and the reference heading rotate together), with the
    total predicted turn capped at ``max_turn_rad`` (a walker finishes a turn).
    """
    t = np.asarray(times_s, dtype=float)
    turn = np.clip(turn_rate_rad_s * t, -max_turn_rad, max_turn_rad)
    c, s_ = np.cos(turn), np.sin(turn)
    v = np.asarray(velocity_ned_m_s, dtype=float)
    speed = float(np.linalg.norm(v[:2]))
    if speed > 1e-3 and speed_change_m_s2 != 0.0 and max_speed_change_s > 0:
        # a walker slowing to a stop or getting back up to pace, for at most max_speed_change_s
        # (and never backwards); the velocity's direction is kept
        scale = np.maximum(0.0, speed + speed_change_m_s2 * np.minimum(t, max_speed_change_s)) / speed
    else:
        scale = np.ones_like(t)
    vel = scale[:, None] * np.stack([c * v[0] - s_ * v[1], s_ * v[0] + c * v[1], np.full_like(t, v[2])], axis=1)
    dt = np.diff(np.concatenate([[0.0], t]))
    # trapezoidal integration of the rotating velocity (exact for straight lines)
    prev = np.concatenate([v[None, :], vel[:-1]], axis=0)
    pos = np.asarray(position_ned_m, dtype=float)[None, :] + np.cumsum(0.5 * (prev + vel) * dt[:, None], axis=0)
    return pos, vel, heading_rad + turn


def _step_matrices(dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The plan's model over one step, x+ = A x + B u (exact ZOH: triple integrator in xyz with
    jerk input, double integrator in yaw with yaw-acceleration input); state p, v, a, yaw, yaw rate."""
    a = np.eye(11)
    b = np.zeros((11, 4))
    for i in range(3):
        a[i, 3 + i], a[i, 6 + i], a[3 + i, 6 + i] = dt, dt**2 / 2, dt
        b[i, i], b[3 + i, i], b[6 + i, i] = dt**3 / 6, dt**2 / 2, dt
    a[9, 10] = dt
    b[9, 3], b[10, 3] = dt**2 / 2, dt
    return a, b


def _rollout_matrices(n: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The horizon's states as linear maps of the start state and the inputs (_step_matrices):
    states[1:] = P x0 + G u, flattened step by step."""
    a, b = _step_matrices(dt)
    nx, nu = b.shape
    powers = [np.eye(nx)]
    for _ in range(n):
        powers.append(a @ powers[-1])
    p_x0 = np.vstack(powers[1:])
    g_u = np.zeros((n * nx, n * nu))
    for k in range(n):
        for i in range(k + 1):
            g_u[k * nx:(k + 1) * nx, i * nu:(i + 1) * nu] = powers[k - i] @ b
    return p_x0, g_u


def _orbit_headings(inp: MpcProblemInput, psi_k: np.ndarray, rate_k: np.ndarray, t_k: np.ndarray,
                    previous_sign: float = 0.0) -> tuple[np.ndarray, np.ndarray, float]:
    """The reference's headings and rates when the drone is round the VIP from "behind": an orbit.

    Why: a reference placed straight behind a VIP who turns jumps round the circle faster
    than the drone can follow, and the plan cuts inside (minimum distance 3.36 m in the
    U-turn).  With ``inp.max_orbit_speed_m_s`` the reference starts at the drone's own
    bearing and swings towards behind at most at that speed along the circle (the way the
    VIP turns when it is half a turn away), with that speed in its velocity, so the QP is
    asked for an orbit it can fly (PX4 Follow-Me rate-limits its orbit angle the same way).
    Half a turn away the way round is ambiguous: the orbit keeps going the way it went
    (``previous_sign``), else the way the VIP turns; the sign it took is returned.
    """
    speed = inp.max_orbit_speed_m_s
    if speed is None or not (math.isfinite(speed) and speed > 0 and inp.target_distance_m > 0):
        return psi_k, rate_k, 0.0
    rel0 = np.asarray(inp.position_ned_m, float)[0:2] - np.asarray(inp.vip_position_ned_m, float)[0:2]
    if float(np.hypot(*rel0)) < 0.5:
        return psi_k, rate_k, 0.0
    heading0 = math.atan2(rel0[1], rel0[0]) + math.pi  # the heading the drone is behind now
    gap = np.empty_like(psi_k)
    gap[0] = math.remainder(float(psi_k[0]) - heading0, 2 * math.pi)
    turn = inp.vip_turn_rate_rad_s
    way = previous_sign or (math.copysign(1.0, turn) if abs(turn) > math.radians(5.0) else 0.0)
    if abs(gap[0]) > math.radians(150.0) and gap[0] * way < 0:
        gap[0] += math.copysign(2 * math.pi, way)
    for k in range(1, len(psi_k)):
        gap[k] = gap[k - 1] + math.remainder(float(psi_k[k] - psi_k[k - 1]), 2 * math.pi)
    w_max = speed / inp.target_distance_m
    limit = w_max * t_k
    clipped = np.abs(gap) > limit
    sign = math.copysign(1.0, gap[0]) if abs(gap[0]) > math.radians(90.0) else 0.0
    return heading0 + np.clip(gap, -limit, limit), np.where(clipped, np.sign(gap) * w_max, rate_k), sign


def _clip_norm(rows: np.ndarray, limit: float) -> np.ndarray:
    """Scale each row (a horizontal vector) down to at most ``limit`` in norm."""
    norm = np.linalg.norm(rows, axis=1, keepdims=True)
    return rows * np.minimum(1.0, limit / np.maximum(norm, 1e-12))


def _unit_polygon(sides: int) -> np.ndarray:
    angles = np.arange(sides) * 2 * math.pi / sides
    return np.stack([np.cos(angles), np.sin(angles)], axis=1)


class MpcFollower:
    """The QP, built once; :meth:`solve` re-solves it with new parameters."""

    def __init__(self, config: MpcConfig | None = None) -> None:
        self.config = cfg = config or MpcConfig()
        if cfg.horizon_steps < 2 or cfg.step_s <= 0:
            raise ValueError("need horizon_steps >= 2 and step_s > 0")
        n, m_obs = cfg.horizon_steps, cfg.max_obstacles
        dt = cfg.step_s
        nx, nu = 11, 4
        self._nx, self._nu, self._n = nx, nu, n
        self._rollout_x0, self._rollout_u = _rollout_matrices(n, dt)

        # --- parameters -----------------------------------------------------------
        x0 = ca.SX.sym("x0", nx)
        u_prev = ca.SX.sym("u_prev", nu)
        vip_path = ca.SX.sym("vip_path", 3, n)  # predicted VIP position at each step
        vip_vel = ca.SX.sym("vip_vel", 3, n)  # predicted VIP velocity at each step
        heads = ca.SX.sym("heads", 2, n)  # unit vector of the reference heading at each step
        target = ca.SX.sym("target", 3)  # d*, h'*, lateral*
        vip_h = ca.SX.sym("vip_h", 1)
        band_a = ca.SX.sym("band_a", BAND_ROWS, 2)
        band_b = ca.SX.sym("band_b", BAND_ROWS)
        lat_max = ca.SX.sym("lat_max", 1)
        yaw_ref = ca.SX.sym("yaw_ref", n)
        n_circ = 1 + m_obs
        circ_normal = ca.SX.sym("circ_normal", 2, n * n_circ)  # per step, per circle
        circ_rhs = ca.SX.sym("circ_rhs", n * n_circ)  # normal . centre + radius
        range_dir = ca.SX.sym("range_dir", 2, n)  # unit VIP -> drone, from the previous plan
        params = [x0, u_prev, ca.vec(vip_path), ca.vec(vip_vel), ca.vec(heads), target, vip_h, ca.vec(band_a), band_b, lat_max, yaw_ref,
                  ca.vec(circ_normal), circ_rhs, ca.vec(range_dir)]
        self._param_sizes = [int(p.numel()) for p in params]
        p_all = ca.vertcat(*params)

        # --- decision variables ---------------------------------------------------------
        xs = ca.SX.sym("x", nx, n)
        us = ca.SX.sym("u", nu, n)
        s_band = ca.SX.sym("s_band", n)
        s_lat = ca.SX.sym("s_lat", n)
        s_vel = ca.SX.sym("s_vel", n)
        s_acc = ca.SX.sym("s_acc", n)
        s_yaw = ca.SX.sym("s_yaw", n)
        s_circ = ca.SX.sym("s_circ", n * n_circ)
        slack_groups = {"band_m": s_band, "lateral_m": s_lat, "speed_m_s": s_vel, "accel_m_s2": s_acc,
                        "yaw_rate_rad_s": s_yaw, "keep_out_m": s_circ}
        z = ca.vertcat(ca.vec(xs), ca.vec(us), s_band, s_lat, s_vel, s_acc, s_yaw, s_circ)
        self._nz = int(z.numel())
        self._slack_slices: dict[str, slice] = {}
        offset = nx * n + nu * n
        for name, sym in slack_groups.items():
            self._slack_slices[name] = slice(offset, offset + int(sym.numel()))
            offset += int(sym.numel())

        # --- dynamics (_step_matrices, with only their nonzeros as structure) ------------------
        a_step, b_step = (ca.sparsify(ca.DM(m)) for m in _step_matrices(dt))

        def f(x: ca.SX, u: ca.SX) -> ca.SX:
            return ca.mtimes(a_step, x) + ca.mtimes(b_step, u)

        g_eq, g_ineq, lb_ineq, ub_ineq = [], [], [], []
        cost = 0
        poly = _unit_polygon(_POLY_SIDES)
        poly_scale = math.cos(math.pi / _POLY_SIDES)  # vertices on the disc: norm <= limit exactly
        x_prev = x0
        u_last = u_prev
        inf = ca.inf

        def within_polygon(vec: ca.SX, limit: float, slack) -> None:
            """Horizontal norm of ``vec[0:2]`` <= limit (+ slack), as rows of the polygon."""
            for c in poly:
                g_ineq.append(c[0] * vec[0] + c[1] * vec[1] - slack)
                lb_ineq.append(-inf)
                ub_ineq.append(limit * poly_scale)
        for k in range(n):
            xk, uk = xs[:, k], us[:, k]
            g_eq.append(xk - f(x_prev, uk))
            vip_k = vip_path[:, k]
            vip_v = vip_vel[:, k]
            head = heads[:, k]
            normal_lat = ca.vertcat(-head[1], head[0])
            pk, vk = xk[0:3], xk[3:6]
            rel = vip_k[0:2] - pk[0:2]
            # horizontal range to the VIP, linearised along the previous plan's direction
            # (a projection: exact at the linearisation point, a lower bound elsewhere)
            d_k = -ca.dot(range_dir[:, k], rel)
            hp_k = (vip_k[2] - pk[2]) - vip_h
            lat_k = -ca.dot(normal_lat, rel)  # drone's offset to the VIP's right
            # reference: the target point, moving with the VIP
            ref_xy = vip_k[0:2] - target[0] * head + target[2] * normal_lat
            ref_z = vip_k[2] - vip_h - target[1]
            w_end = cfg.weight_terminal if k == n - 1 else 1.0
            cost += w_end * (cfg.weight_position_xy * ca.sumsqr(pk[0:2] - ref_xy) + cfg.weight_position_z * (pk[2] - ref_z) ** 2)
            cost += w_end * cfg.weight_range * (d_k - target[0]) ** 2
            cost += cfg.weight_velocity_match * ca.sumsqr(vk - vip_v)
            ak = xk[6:9]
            if k == n - 1:  # end the plan settled: moving with the VIP, not accelerating
                cost += cfg.weight_terminal_velocity * ca.sumsqr(vk - vip_v) + cfg.weight_terminal_accel * ca.sumsqr(ak)
                cost += cfg.weight_terminal_yaw_rate * xk[10] ** 2 + cfg.weight_terminal * cfg.weight_yaw * (xk[9] - yaw_ref[k]) ** 2
            cost += cfg.weight_accel * ca.sumsqr(ak) + cfg.weight_jerk * ca.sumsqr(uk[0:3])
            cost += cfg.weight_yaw * (xk[9] - yaw_ref[k]) ** 2 + cfg.weight_yaw_rate * xk[10] ** 2
            cost += cfg.weight_yaw_accel * (uk[3] ** 2 + (uk[3] - u_last[3]) ** 2)
            # band rows: A [d, h'] <= b + s |a_i|
            for i in range(BAND_ROWS):
                row_norm = ca.sqrt(band_a[i, 0] ** 2 + band_a[i, 1] ** 2 + 1e-12)
                g_ineq.append(band_a[i, 0] * d_k + band_a[i, 1] * hp_k - band_b[i] - s_band[k] * row_norm)
                lb_ineq.append(-inf)
                ub_ineq.append(0)
            # lateral offset
            g_ineq += [lat_k - s_lat[k], lat_k + s_lat[k]]
            lb_ineq += [-inf, -lat_max]
            ub_ineq += [lat_max, inf]
            # speed polygon (soft) and vertical speed (soft)
            within_polygon(vk, cfg.max_speed_xy_m_s, s_vel[k])
            g_ineq += [vk[2] - s_vel[k], vk[2] + s_vel[k]]
            lb_ineq += [-inf, -cfg.max_speed_up_m_s]
            ub_ineq += [cfg.max_speed_down_m_s, inf]
            g_ineq += [xk[10] - s_yaw[k], xk[10] + s_yaw[k]]
            lb_ineq += [-inf, -cfg.max_yaw_rate_rad_s]
            ub_ineq += [cfg.max_yaw_rate_rad_s, inf]
            # acceleration: horizontal polygon and vertical box (soft: the stream's current
            # acceleration may sit on the limit)
            within_polygon(ak, cfg.max_accel_xy_m_s2, s_acc[k])
            g_ineq += [ak[2] - s_acc[k], ak[2] + s_acc[k]]
            lb_ineq += [-inf, -cfg.max_accel_z_m_s2]
            ub_ineq += [cfg.max_accel_z_m_s2, inf]
            # jerk: horizontal polygon, vertical and yaw-acceleration boxes (hard; u = 0 meets them)
            within_polygon(uk, cfg.max_jerk_xy_m_s3, 0)
            g_ineq += [uk[2], uk[3]]
            lb_ineq += [-cfg.max_jerk_z_m_s3, -cfg.max_yaw_accel_rad_s2]
            ub_ineq += [cfg.max_jerk_z_m_s3, cfg.max_yaw_accel_rad_s2]
            # keep-out circles, linearised: n . p >= n . c + r - s
            for j in range(n_circ):
                idx = k * n_circ + j
                g_ineq.append(ca.dot(circ_normal[:, idx], pk[0:2]) + s_circ[idx] - circ_rhs[idx])
                lb_ineq.append(0)
                ub_ineq.append(inf)
            x_prev, u_last = xk, uk
        all_slack = ca.vertcat(s_band, s_lat, s_vel, s_acc, s_yaw, s_circ)
        # Exact (L1) penalties: the dynamic limits and the keep-out circles (collisions) weigh far
        # more than the wishes (band, lateral offset), so they are met whenever they can be; a
        # small L2 term keeps the QP strictly convex.
        dyn_slack = ca.vertcat(s_vel, s_acc, s_yaw, s_circ)
        cost += cfg.weight_slack_l1 * ca.sum1(all_slack) + cfg.weight_slack_l2 * ca.sumsqr(all_slack)
        cost += cfg.weight_safety_slack_l1 * ca.sum1(dyn_slack)
        # slacks >= 0
        g_ineq.append(all_slack)
        n_sl = int(all_slack.numel())
        lb_ineq += [0] * n_sl
        ub_ineq += [inf] * n_sl

        g_all = ca.vertcat(*g_eq, *g_ineq)
        n_eq = nx * n
        lb = ca.vertcat(ca.SX.zeros(n_eq), *[v if isinstance(v, ca.SX) else ca.SX(v) for v in lb_ineq])
        ub = ca.vertcat(ca.SX.zeros(n_eq), *[v if isinstance(v, ca.SX) else ca.SX(v) for v in ub_ineq])

        hess, grad = ca.hessian(cost, z)
        zero = ca.DM.zeros(self._nz)
        a_mat = ca.jacobian(g_all, z)
        g_at_zero = ca.substitute(g_all, z, zero)
        grad_at_zero = ca.substitute(grad, z, zero)
        if ca.depends_on(hess, z):
            raise AssertionError("the cost must be quadratic in the decision variables")
        # The Hessian depends on the range directions (a parameter), so it is evaluated per solve
        # with a fixed sparsity, like the constraint matrix.
        self._qp_data = ca.Function("qp_data", [p_all], [hess, grad_at_zero, a_mat, lb - g_at_zero, ub - g_at_zero])
        self._hess_sparsity = hess.sparsity()
        self._a_sparsity = a_mat.sparsity()
        if cfg.qp_solver == "osqp":
            opts = {
                "error_on_fail": False,
                "warm_start_primal": True,
                "warm_start_dual": True,
                "osqp": {
                    "verbose": False, "eps_abs": cfg.osqp_eps, "eps_rel": cfg.osqp_eps,
                    "max_iter": cfg.osqp_max_iter, "polish": False, "adaptive_rho": True,
                },
            }
        else:  # other casadi conic plugins (bench comparisons): their defaults
            opts = {"error_on_fail": False}
            if cfg.qp_solver in ("qrqp", "qpoases"):
                opts["print_iter" if cfg.qp_solver == "qrqp" else "printLevel"] = False if cfg.qp_solver == "qrqp" else "none"
        self._solver = ca.conic("mpc", cfg.qp_solver, {"h": self._hess_sparsity, "a": self._a_sparsity}, opts)
        self._n_circ = n_circ
        self._z_warm: np.ndarray | None = None
        self._lam_a: np.ndarray | None = None
        self._lam_x: np.ndarray | None = None
        self._last_result: MpcResult | None = None
        self._u_prev = np.zeros(nu)
        self.solve_count = 0
        self.fallback_count = 0
        self._orbit_sign = 0.0  # the way the reference last went round the VIP (see _orbit_headings)

    # --- helpers -------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the warm start and the previous plan (e.g. after a mode change)."""
        self._z_warm = self._lam_a = self._lam_x = None
        self._last_result = None
        self._u_prev = np.zeros(self._nu)
        self._orbit_sign = 0.0

    def _unpack(self, zsol: np.ndarray, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n, nx, nu = self._n, self._nx, self._nu
        xs = zsol[: nx * n].reshape(n, nx)
        us = zsol[nx * n: nx * n + nu * n].reshape(n, nu)
        return np.vstack([x0, xs]), us

    @staticmethod
    def _finite(*arrays) -> bool:
        return all(np.all(np.isfinite(np.asarray(a, dtype=float))) for a in arrays)

    # --- solve ---------------------------------------------------------------------------
    def solve(self, inp: MpcProblemInput) -> MpcResult:
        """One MPC step.  Never returns a non-finite plan; see :class:`MpcResult`."""
        cfg, n = self.config, self._n
        t_start = time.perf_counter()
        state_ok = self._finite(inp.position_ned_m, inp.velocity_ned_m_s, inp.acceleration_ned_m_s2, inp.yaw_rad,
                                inp.yaw_rate_rad_s, inp.time_s)
        vip_ok = self._finite(inp.vip_position_ned_m, inp.vip_velocity_ned_m_s, inp.vip_heading_rad, inp.vip_height_m,
                              inp.target_distance_m, inp.target_height_above_head_m, inp.lateral_offset_m,
                              inp.vip_turn_rate_rad_s, inp.vip_speed_change_m_s2)
        if not state_ok:
            if self._last_result is None:
                raise ValueError("MPC needs a finite vehicle state at least once; got NaN/inf")
            return self._brake(inp, "invalid_input", "non-finite vehicle state: braking on the last plan", t_start)
        if not vip_ok:
            return self._brake(inp, "invalid_input", "non-finite VIP estimate or target: brake and hold", t_start)

        x0 = np.concatenate([inp.position_ned_m, inp.velocity_ned_m_s, inp.acceleration_ned_m_s2,
                             [inp.yaw_rad, inp.yaw_rate_rad_s]]).astype(float)
        vip_p = np.asarray(inp.vip_position_ned_m, dtype=float)
        vip_v = np.asarray(inp.vip_velocity_ned_m_s, dtype=float)
        target = np.array([inp.target_distance_m, inp.target_height_above_head_m, inp.lateral_offset_m])
        dt = cfg.step_s
        t_k = (np.arange(n) + 1) * dt
        vip_k, vel_k, psi_k = predict_vip_path(vip_p, vip_v, inp.vip_heading_rad, inp.vip_turn_rate_rad_s, t_k,
                                               cfg.max_predicted_turn_rad, inp.vip_speed_change_m_s2,
                                               cfg.max_predicted_speed_change_s)
        turning = np.abs(inp.vip_turn_rate_rad_s * t_k) < cfg.max_predicted_turn_rad
        rate_k = np.where(turning, inp.vip_turn_rate_rad_s, 0.0)
        psi_k, rate_k, self._orbit_sign = _orbit_headings(inp, psi_k, rate_k, t_k, self._orbit_sign)
        heads_k = np.stack([np.cos(psi_k), np.sin(psi_k)], axis=1)
        normals_k = np.stack([-heads_k[:, 1], heads_k[:, 0]], axis=1)
        ref_k = np.column_stack([vip_k[:, 0:2] - target[0] * heads_k + target[2] * normals_k,
                                 vip_k[:, 2] - inp.vip_height_m - target[1]])
        # The velocity to match is the reference point's (it orbits while the VIP turns), not the VIP's:
        # d/dt (p - d h + l n) = v - d psi' n - l psi' h, with psi' the predicted turn rate while it lasts
        # (or the orbit's rate).
        ref_vel_k = vel_k.copy()
        if cfg.match_reference_velocity:
            ref_vel_k[:, 0:2] -= rate_k[:, None] * (target[0] * normals_k + target[2] * heads_k)
        if self._z_warm is not None:
            xs_prev, _ = self._unpack(self._z_warm, x0)
            lin_k = xs_prev[1:, 0:3]
        else:
            lin_k = ref_k

        # band rows
        if inp.band is not None:
            if len(inp.band.b) != BAND_ROWS:
                raise ValueError(f"band must have {BAND_ROWS} rows, got {len(inp.band.b)}")
            band_a, band_b = inp.band.a, inp.band.b
        else:
            band_a, band_b = np.zeros((BAND_ROWS, 2)), np.ones(BAND_ROWS)

        # keep-out circles: VIP (moving) + obstacles, linearised about lin_k
        normals = np.zeros((2, n * self._n_circ))
        rhs = np.full(n * self._n_circ, -1e6)
        circles = [(None, cfg.vip_keep_out_radius_m)] + [((c.north_m, c.east_m), c.radius_m) for c in inp.obstacles[: cfg.max_obstacles]]
        for j, (centre, radius) in enumerate(circles):
            if radius <= 0:
                continue
            c_k = vip_k[:, 0:2] if centre is None else np.broadcast_to(np.asarray(centre, float), (n, 2))
            away = lin_k[:, 0:2] - c_k
            dist = np.linalg.norm(away, axis=1)
            fallback_dir = ref_k[:, 0:2] - c_k
            fb_norm = np.linalg.norm(fallback_dir, axis=1)
            use_fb = dist < 1e-3
            away[use_fb] = np.where(fb_norm[use_fb, None] > 1e-3, fallback_dir[use_fb], -heads_k[use_fb])
            unit = away / np.linalg.norm(away, axis=1, keepdims=True)
            idx = np.arange(n) * self._n_circ + j
            normals[:, idx] = unit.T
            rhs[idx] = np.sum(unit * c_k, axis=1) + radius

        # range directions (VIP -> drone) about the linearisation point; behind the VIP if too close
        away = lin_k[:, 0:2] - vip_k[:, 0:2]
        dist = np.linalg.norm(away, axis=1)
        away[dist < 0.5] = -heads_k[dist < 0.5]
        range_dir = (away / np.linalg.norm(away, axis=1, keepdims=True)).T

        # yaw references: bearing from the linearisation point to the VIP, unwrapped near current yaw
        rel = vip_k[:, 0:2] - lin_k[:, 0:2]
        bearing = np.arctan2(rel[:, 1], rel[:, 0])
        close = np.linalg.norm(rel, axis=1) < 0.5
        bearing[close] = inp.vip_heading_rad
        yaw_ref = np.empty(n)
        prev = inp.yaw_rad
        for k in range(n):
            prev = prev + math.remainder(bearing[k] - prev, 2 * math.pi)
            yaw_ref[k] = prev

        p_vec = np.concatenate([
            x0, self._u_prev, vip_k.T.reshape(-1, order="F"), ref_vel_k.T.reshape(-1, order="F"),
            heads_k.T.reshape(-1, order="F"), target, [inp.vip_height_m], band_a.reshape(-1, order="F"), band_b,
            [cfg.max_lateral_offset_m], yaw_ref, normals.reshape(-1, order="F"), rhs, range_dir.reshape(-1, order="F"),
        ])
        hess, grad, a_mat, lba, uba = self._qp_data(p_vec)
        args = {"h": hess, "g": grad, "a": a_mat, "lba": lba, "uba": uba}
        if self._z_warm is not None:
            args["x0"] = self._shifted_warm_start(x0)
            if self._lam_a is not None:
                args["lam_a0"] = self._lam_a
                args["lam_x0"] = self._lam_x
        sol = self._solver(**args)
        stats = self._solver.stats()
        zsol = np.asarray(sol["x"]).ravel()
        status_text = str(stats.get("return_status", ""))
        ok = bool(stats.get("success", False)) and np.all(np.isfinite(zsol))
        self.solve_count += 1
        if not ok and not (np.all(np.isfinite(zsol)) and "inaccurate" in status_text):
            return self._fallback_from_failure(inp, f"OSQP: {status_text}", t_start)
        xs, us = self._unpack(zsol, x0)
        xs, us = self._exact_rollout(x0, us)
        max_slack = {name: float(max(0.0, np.max(zsol[sl]))) for name, sl in self._slack_slices.items()}
        self._z_warm = zsol
        self._lam_a = np.asarray(sol["lam_a"]).ravel()
        self._lam_x = np.asarray(sol["lam_x"]).ravel()
        self._u_prev = us[0].copy()
        result = MpcResult(
            status="solved" if ok else "solved_inaccurate", time_s=inp.time_s,
            positions_ned_m=xs[:, 0:3], velocities_ned_m_s=xs[:, 3:6], accelerations_ned_m_s2=xs[:, 6:9],
            jerks_ned_m_s3=us[:, 0:3], yaw_rad=xs[:, 9], yaw_rate_rad_s=xs[:, 10], max_slack=max_slack,
            solve_time_s=time.perf_counter() - t_start, message=status_text,
        )
        result._step_s = dt
        self._last_result = result
        return result

    def _exact_rollout(self, x0: np.ndarray, us: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Clip the inputs into their hard bounds (OSQP meets them only to its tolerance) and
        re-integrate the model, so the plan is exactly dynamically consistent and within limits."""
        cfg = self.config
        us = us.copy()
        us[:, 0:2] = _clip_norm(us[:, 0:2], cfg.max_jerk_xy_m_s3)
        us[:, 2] = np.clip(us[:, 2], -cfg.max_jerk_z_m_s3, cfg.max_jerk_z_m_s3)
        us[:, 3] = np.clip(us[:, 3], -cfg.max_yaw_accel_rad_s2, cfg.max_yaw_accel_rad_s2)
        # the model is linear: the whole horizon at once, x_{k+1} = A^(k+1) x0 + sum_i A^(k-i) B u_i
        # (the same arithmetic as stepping it, 20 small numpy steps cost 0.4 ms of a 5 ms solve)
        xs = np.empty((len(us) + 1, len(x0)))
        xs[0] = x0
        xs[1:] = (self._rollout_x0 @ x0 + self._rollout_u @ us.ravel()).reshape(len(us), len(x0))
        return xs, us

    def _shifted_warm_start(self, x0: np.ndarray) -> np.ndarray:
        """Previous solution shifted one step (last step repeated): the usual MPC warm start."""
        n, nx, nu = self._n, self._nx, self._nu
        z = self._z_warm.copy()
        xs = z[: nx * n].reshape(n, nx)
        us = z[nx * n: nx * n + nu * n].reshape(n, nu)
        xs = np.vstack([xs[1:], xs[-1:]])
        us = np.vstack([us[1:], us[-1:]])
        z[: nx * n] = xs.ravel()
        z[nx * n: nx * n + nu * n] = us.ravel()
        return z

    def _fallback_from_failure(self, inp: MpcProblemInput, why: str, t_start: float) -> MpcResult:
        self.fallback_count += 1
        self._z_warm = self._lam_a = self._lam_x = None  # a failed warm start must not poison the next solve
        last = self._last_result
        if last is not None and 0.0 <= inp.time_s - last.time_s <= self.config.fallback_plan_max_age_s:
            shifted = self._resample(last, inp.time_s)
            shifted.status = "fallback_previous_plan"
            shifted.message = why
            shifted.solve_time_s = time.perf_counter() - t_start
            return shifted
        return self._brake(inp, "fallback_brake", why, t_start)

    def _resample(self, plan: MpcResult, t0_s: float) -> MpcResult:
        n, dt = self._n, self.config.step_s
        ps, vs, accs, yaws, yrs = [], [], [], [], []
        for k in range(n + 1):
            p, v, a, y, yr = plan.state_at(t0_s + k * dt)
            ps.append(p)
            vs.append(v)
            accs.append(a)
            yaws.append(y)
            yrs.append(yr)
        accs_a = np.array(accs)
        jerks = np.diff(accs_a, axis=0) / dt
        r = MpcResult("fallback_previous_plan", t0_s, np.array(ps), np.array(vs), accs_a, jerks,
                      np.array(yaws), np.array(yrs), dict(plan.max_slack), 0.0)
        r._step_s = dt
        return r

    def _brake(self, inp: MpcProblemInput, status: str, why: str, t_start: float) -> MpcResult:
        """Decelerate (jerk- and acceleration-limited) to a hover, yaw rate to zero: always finite."""
        self.fallback_count += 1
        cfg, n, dt = self.config, self._n, self.config.step_s
        if self._finite(inp.position_ned_m, inp.velocity_ned_m_s, inp.acceleration_ned_m_s2, inp.yaw_rad, inp.yaw_rate_rad_s):
            p = np.asarray(inp.position_ned_m, float).copy()
            v = np.asarray(inp.velocity_ned_m_s, float).copy()
            a = np.asarray(inp.acceleration_ned_m_s2, float).copy()
            yaw, yr = float(inp.yaw_rad), float(inp.yaw_rate_rad_s)
        else:
            last = self._last_result
            p, v, a, yaw, yr = last.state_at(inp.time_s if math.isfinite(inp.time_s) else last.time_s)
        ps, vs, accs, jerks, yaws, yrs = [p.copy()], [v.copy()], [a.copy()], [], [yaw], [yr]
        for _ in range(n):
            a_wanted = np.append(_clip_norm(-v[None, 0:2], cfg.max_accel_xy_m_s2)[0],
                                 np.clip(-v[2], -cfg.max_accel_z_m_s2, cfg.max_accel_z_m_s2))
            j_raw = (a_wanted - a) / dt
            j = np.append(_clip_norm(j_raw[None, 0:2], cfg.max_jerk_xy_m_s3)[0],
                          np.clip(j_raw[2], -cfg.max_jerk_z_m_s3, cfg.max_jerk_z_m_s3))
            p = p + v * dt + a * dt**2 / 2 + j * dt**3 / 6
            v = v + a * dt + j * dt**2 / 2
            a = a + j * dt
            ya = float(np.clip(-yr / dt, -cfg.max_yaw_accel_rad_s2, cfg.max_yaw_accel_rad_s2))
            yaw, yr = yaw + yr * dt + 0.5 * ya * dt * dt, yr + ya * dt
            ps.append(p.copy())
            vs.append(v.copy())
            accs.append(a.copy())
            jerks.append(j)
            yaws.append(yaw)
            yrs.append(yr)
        t = inp.time_s if math.isfinite(inp.time_s) else (self._last_result.time_s if self._last_result else 0.0)
        r = MpcResult(status, t, np.array(ps), np.array(vs), np.array(accs), np.array(jerks), np.array(yaws), np.array(yrs),
                      {}, time.perf_counter() - t_start, why)
        r._step_s = dt
        self._u_prev = np.zeros(self._nu)
        return r
