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

Structure (built once in :meth:`MpcFollower.__init__`, by ``controllers.mpc_solver``
from the model ``controllers.mpc_model``, the rows ``controllers.mpc_constraints`` and the
cost ``controllers.mpc_cost``, laid out by ``controllers.mpc_layout``): decision vector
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

import numpy as np

from controllers.geometry import Band
from controllers.mpc_constraints import band_parameters, linearise_keep_out
from controllers.mpc_cost import yaw_references
from controllers.mpc_layout import BAND_ROWS, pack_parameters
from controllers.mpc_model import NU, NX, range_directions, rollout_matrices
from controllers.mpc_solver import build_qp, make_qp_solver, solve_qp

__all__ = ["BAND_ROWS", "KeepOutCircle", "MpcConfig", "MpcFollower", "MpcProblemInput", "MpcResult", "predict_vip_path"]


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
    stage downstream rarely has to clip.

    The defaults are a standalone MPC's (tests, bench); ``Follower`` sets the
    horizon, the step, every limit, the slack weights and ``osqp_eps`` from its
    own config and the stream's limits.
    """

    horizon_steps: int = 20  # 2 s at 0.1 s steps: a walker's stop or turn is seen through; ~4 ms median solve (40 steps: ~10 ms)
    step_s: float = 0.1  # one MPC period at 10 Hz, so each warm start is the last plan shifted by exactly one step
    # horizontal speed norm (soft); the follower sets 0.9 of the stream's per-axis limit (norm / sqrt(2)),
    # so Ruckig need not clip the plan; 4 m/s is three times a walker's pace, room for a catch-up
    max_speed_xy_m_s: float = 4.0
    max_speed_up_m_s: float = 1.5  # climb (soft): the camera's height changes slowly; the follower sets 0.9 of the stream's 1.5
    max_speed_down_m_s: float = 1.0  # descent (soft), slower than the climb as in PX4 (sinking into its own downwash unsettles a multicopter)
    max_accel_xy_m_s2: float = 2.0  # horizontal norm (8-sided polygon inside the disc)
    max_accel_z_m_s2: float = 1.5  # vertical, either way (soft); the follower sets 0.85 of the stream's smaller one (up or down)
    max_jerk_xy_m_s3: float = 1.8  # horizontal norm (8-sided polygon inside the disc, hard)
    max_jerk_z_m_s3: float = 1.3  # vertical (hard): a calm height for the camera; the follower sets 0.9 of the stream's 2
    max_yaw_rate_rad_s: float = math.radians(45.0)  # soft: the camera's turn rate; the follower sets 0.9 of MPC_YAWRAUTO_MAX (60 deg/s)
    max_yaw_accel_rad_s2: float = math.radians(60.0)  # hard; the follower sets 0.95 of the stream's (FollowerConfig.max_yaw_accel_deg_s2)
    # sideways offset from straight behind (soft): the band's far-ground and width rows assume
    # the drone is roughly behind the VIP; more lets the orbit cut wider of it
    max_lateral_offset_m: float = 4.0
    # the plan keeps out of this circle round the VIP (soft, paid like a collision): twice the band's
    # 1 m safety distance; more leaves room for the VIP's position error, less lets the orbit pass closer
    vip_keep_out_radius_m: float = 2.0
    max_obstacles: int = 4  # keep-out circles the QP has room for besides the VIP's (fixed when it is built; each adds rows to every step)
    weight_position_xy: float = 1.0  # 1/m^2: horizontal distance to the target point, the unit the other weights are set against
    weight_position_z: float = 6.0  # 1/m^2: heavier in height, which sets the camera's view down on the VIP and the way ahead
    weight_terminal: float = 5.0  # the last step's position, range and yaw terms weigh this much more: a terminal cost instead of a terminal set
    weight_terminal_velocity: float = 4.0  # s^2/m^2: at the horizon's end moving with the reference point, so the plan ends settled
    weight_terminal_accel: float = 4.0  # s^4/m^2: and not accelerating there
    weight_terminal_yaw_rate: float = 20.0  # s^2/rad^2: the camera's yaw rate settled at the horizon's end
    # (d - d*)^2, 1/m^2: holds the radius in an orbit (a U-turn), which position tracking and the
    # velocity match alone let shrink (see "Tuning history" in docs/controllers.md)
    weight_range: float = 5.0
    # |v - v_ref|^2, s^2/m^2: matching the reference point's velocity firmly ends a catch-up
    # without along-track overshoot and lowers the jerk
    weight_velocity_match: float = 2.5
    weight_accel: float = 0.3  # s^4/m^2: a calm plan; more smooths, less tracks tighter
    weight_jerk: float = 1.0  # s^6/m^2: smoothness against tracking (the sparse-fix MPC uses 1.5)
    weight_yaw: float = 10.0  # 1/rad^2: 6 deg off the bearing to the VIP costs what 0.3 m off the target point does: the camera must see the VIP
    weight_yaw_rate: float = 0.1  # s^2/rad^2: light damping of the yaw
    weight_yaw_accel: float = 0.2  # s^4/rad^2: on the yaw acceleration and its change from step to step: a smooth yaw for the camera
    weight_slack_l1: float = 200.0  # per unit of slack of every soft row (exact L1 penalty): what the band and lateral offset cost; the follower uses 50
    weight_slack_l2: float = 2000.0  # per unit of slack squared: keeps the QP strictly convex; the follower uses 50
    weight_safety_slack_l1: float = 2000.0  # per unit, on top, for the dynamic limits and keep-out circles: safety first, then view
    qp_solver: str = "osqp"  # CasADi conic plugin: OSQP solves this QP in milliseconds, warm-started (proxqp ~26x slower, bench)
    osqp_max_iter: int = 4000  # OSQP's iteration cap: a solve that hits it gets the fallback plan; more spends more of the period on a hard solve
    osqp_eps: float = 1e-4  # OSQP's absolute and relative tolerance; the follower uses 1e-3 (the plan is re-integrated exactly after the solve)
    # a failed solve reuses the previous plan if it is at most this old (five 10 Hz periods), else the plan brakes to a hover
    fallback_plan_max_age_s: float = 0.5
    max_predicted_turn_rad: float = math.radians(45.0)  # a walker finishes turns; more overshoots their end
    # seconds the VIP's speed change is carried on in its prediction (a stop seen coming; 0
    # switches it off)
    max_predicted_speed_change_s: float = 0.5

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


@dataclass(frozen=True)
class _Reference:
    """One solve's prediction, rows per step k = 1..N: the VIP's position ``vip_k``, the unit
    reference heading ``heads_k``, the target point ``ref_k`` and the velocity to match
    ``ref_vel_k``; ``target`` = (d*, h'*, lateral*)."""

    target: np.ndarray
    vip_k: np.ndarray
    heads_k: np.ndarray
    ref_k: np.ndarray
    ref_vel_k: np.ndarray


def _clip_norm(rows: np.ndarray, limit: float) -> np.ndarray:
    """Scale each row (a horizontal vector) down to at most ``limit`` in norm."""
    norm = np.linalg.norm(rows, axis=1, keepdims=True)
    return rows * np.minimum(1.0, limit / np.maximum(norm, 1e-12))


class MpcFollower:
    """The QP, built once; :meth:`solve` re-solves it with new parameters."""

    def __init__(self, config: MpcConfig | None = None) -> None:
        self.config = cfg = config or MpcConfig()
        if cfg.horizon_steps < 2 or cfg.step_s <= 0:
            raise ValueError("need horizon_steps >= 2 and step_s > 0")
        n = cfg.horizon_steps
        self._nx, self._nu, self._n = NX, NU, n
        self._n_circ = 1 + cfg.max_obstacles  # the VIP's keep-out circle, then the obstacles
        self._rollout_x0, self._rollout_u = rollout_matrices(n, cfg.step_s)
        qp = build_qp(cfg, self._n_circ)
        self._qp_data = qp.qp_data
        self._hess_sparsity, self._a_sparsity = qp.hess_sparsity, qp.a_sparsity
        self._nz, self._slack_slices, self._param_sizes = qp.n_z, qp.slack_slices, qp.param_sizes
        self._solver = make_qp_solver(cfg, qp)
        self._z_warm: np.ndarray | None = None
        self._lam_a: np.ndarray | None = None
        self._lam_x: np.ndarray | None = None
        self._last_result: MpcResult | None = None
        self._u_prev = np.zeros(NU)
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
        t_start = time.perf_counter()
        rejected = self._reject_invalid(inp, t_start)
        if rejected is not None:
            return rejected
        x0 = np.concatenate([inp.position_ned_m, inp.velocity_ned_m_s, inp.acceleration_ned_m_s2,
                             [inp.yaw_rad, inp.yaw_rate_rad_s]]).astype(float)
        ref = self._reference(inp)
        p_vec = self._parameters(inp, x0, ref)
        sol, zsol, status_text, ok = self._run_qp(p_vec, x0)
        self.solve_count += 1
        if not ok and not (np.all(np.isfinite(zsol)) and "inaccurate" in status_text):
            return self._fallback_from_failure(inp, f"OSQP: {status_text}", t_start)
        return self._accept(inp, x0, sol, zsol, status_text, ok, t_start)

    def _reject_invalid(self, inp: MpcProblemInput, t_start: float) -> MpcResult | None:
        """A brake plan for non-finite input (it would reach OSQP as NaN bounds), else None.

        Without a finite vehicle state even once there is no plan to brake on: that raises."""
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
        return None

    def _reference(self, inp: MpcProblemInput) -> _Reference:
        """The VIP's predicted path over the horizon and the target point's path and velocity
        (updates the orbit's way round, see :func:`_orbit_headings`)."""
        cfg, n = self.config, self._n
        vip_p = np.asarray(inp.vip_position_ned_m, dtype=float)
        vip_v = np.asarray(inp.vip_velocity_ned_m_s, dtype=float)
        target = np.array([inp.target_distance_m, inp.target_height_above_head_m, inp.lateral_offset_m])
        t_k = (np.arange(n) + 1) * cfg.step_s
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
        ref_vel_k[:, 0:2] -= rate_k[:, None] * (target[0] * normals_k + target[2] * heads_k)
        return _Reference(target, vip_k, heads_k, ref_k, ref_vel_k)

    def _parameters(self, inp: MpcProblemInput, x0: np.ndarray, ref: _Reference) -> np.ndarray:
        """The QP's parameter vector: the reference, the band rows and the linearisations of the
        keep-out circles, the range and the yaw about the previous plan (or the reference point
        on a cold start)."""
        cfg = self.config
        if self._z_warm is not None:
            xs_prev, _ = self._unpack(self._z_warm, x0)
            lin_k = xs_prev[1:, 0:3]
        else:
            lin_k = ref.ref_k
        band_a, band_b = band_parameters(inp.band)
        circles = [(None, cfg.vip_keep_out_radius_m)] + [((c.north_m, c.east_m), c.radius_m) for c in inp.obstacles[: cfg.max_obstacles]]
        normals, rhs = linearise_keep_out(circles, ref.vip_k, lin_k, ref.ref_k, ref.heads_k, self._n_circ)
        range_dir = range_directions(lin_k, ref.vip_k, ref.heads_k)
        yaw_ref = yaw_references(ref.vip_k, lin_k, inp.vip_heading_rad, inp.yaw_rad)
        return pack_parameters(x0, self._u_prev, ref.vip_k, ref.ref_vel_k, ref.heads_k, ref.target, inp.vip_height_m,
                               band_a, band_b, cfg.max_lateral_offset_m, yaw_ref, normals, rhs, range_dir)

    def _run_qp(self, p_vec: np.ndarray, x0: np.ndarray) -> tuple[dict, np.ndarray, str, bool]:
        """Evaluate the QP's matrices and solve it, warm-started from the shifted previous
        solution and its multipliers.  Returns the raw solution, z, the solver's status and
        whether it succeeded with a finite z."""
        hess, grad, a_mat, lba, uba = self._qp_data(p_vec)
        args = {"h": hess, "g": grad, "a": a_mat, "lba": lba, "uba": uba}
        if self._z_warm is not None:
            args["x0"] = self._shifted_warm_start(x0)
            if self._lam_a is not None:
                args["lam_a0"] = self._lam_a
                args["lam_x0"] = self._lam_x
        sol = solve_qp(self._solver, args)
        if sol is None:  # a Ctrl-C OSQP caught, passed on (mpc_solver.solve_qp)
            return {}, np.full(self._nz, np.nan), "interrupted (SIGINT)", False
        stats = self._solver.stats()
        zsol = np.asarray(sol["x"]).ravel()
        status_text = str(stats.get("return_status", ""))
        ok = bool(stats.get("success", False)) and bool(np.all(np.isfinite(zsol)))
        return sol, zsol, status_text, ok

    def _accept(self, inp: MpcProblemInput, x0: np.ndarray, sol: dict, zsol: np.ndarray, status_text: str, ok: bool,
                t_start: float) -> MpcResult:
        """The plan from a (possibly inaccurate) solution, re-integrated exactly; it becomes the
        next warm start and the fallback plan."""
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
        result._step_s = self.config.step_s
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
        assert self._z_warm is not None, "a warm start needs a previous solution"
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
            assert last is not None, "_reject_invalid raises before braking without a plan"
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
