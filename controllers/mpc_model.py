"""The MPC's prediction model: the drone's dynamics and its (d, h', lateral) band coordinates.

The plan's state is ``x = (p_ned, v_ned, a_ned, yaw, yaw_rate)`` (``NX`` = 11) and its
input ``u = (jerk_ned, yaw_acc)`` (``NU`` = 4): a triple integrator per axis with jerk
input (so the plan is jerk-limited and Ruckig downstream only samples it) and a double
integrator in yaw.  The step is the exact zero-order-hold discretisation, so the QP's
equality rows and the numeric re-integration of the solution (``rollout_matrices``) are
the same model.

The band coordinates are the camera-geometry quantities the band and the cost are written
in (``controllers.geometry``): the horizontal range ``d`` to the VIP, the height above the
head ``h'`` and the lateral offset, with the range linearised along a direction taken from
the previous plan so that everything stays linear in the decision variables.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np

__all__ = ["NU", "NX", "StepGeometry", "dynamics", "dynamics_defects", "range_directions", "rollout_matrices",
           "step_geometry", "step_matrices"]

#: State size: p (3), v (3), a (3), yaw, yaw rate.
NX = 11
#: Input size: jerk (3), yaw acceleration.
NU = 4


def step_matrices(dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The plan's model over one step, x+ = A x + B u (exact ZOH: triple integrator in xyz with
    jerk input, double integrator in yaw with yaw-acceleration input); state p, v, a, yaw, yaw rate."""
    a = np.eye(NX)
    b = np.zeros((NX, NU))
    for i in range(3):
        a[i, 3 + i], a[i, 6 + i], a[3 + i, 6 + i] = dt, dt**2 / 2, dt
        b[i, i], b[3 + i, i], b[6 + i, i] = dt**3 / 6, dt**2 / 2, dt
    a[9, 10] = dt
    b[9, 3], b[10, 3] = dt**2 / 2, dt
    return a, b


def rollout_matrices(n: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The horizon's states as linear maps of the start state and the inputs (step_matrices):
    states[1:] = P x0 + G u, flattened step by step.

    Why: the solution's inputs are clipped into their hard bounds and re-integrated with this
    (``MpcFollower._exact_rollout``), so the plan handed on is exactly dynamically consistent."""
    a, b = step_matrices(dt)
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


def dynamics(dt: float) -> Callable[[ca.SX, ca.SX], ca.SX]:
    """``f(x, u) = A x + B u``, the symbolic one-step model (step_matrices).

    A and B are sparsified so that only their nonzeros enter the QP's constraint matrix as
    structure (the equality rows' sparsity is the integrator chain's, not dense)."""
    a_step, b_step = (ca.sparsify(ca.DM(m)) for m in step_matrices(dt))

    def f(x: ca.SX, u: ca.SX) -> ca.SX:
        return ca.mtimes(a_step, x) + ca.mtimes(b_step, u)

    return f


def dynamics_defects(f: Callable[[ca.SX, ca.SX], ca.SX], x0: ca.SX, xs: ca.SX, us: ca.SX) -> list[ca.SX]:
    """The equality rows ``x_{k+1} - f(x_k, u_k) = 0`` for k = 0..N-1 (x_0 the measured state).

    Why: the states are decision variables (a sparse, multiple-shooting QP rather than a dense
    condensed one), tied to the inputs by these NX * N rows, which come first in the QP."""
    rows = []
    x_prev = x0
    for k in range(xs.shape[1]):
        xk = xs[:, k]
        rows.append(xk - f(x_prev, us[:, k]))
        x_prev = xk
    return rows


@dataclass(frozen=True)
class StepGeometry:
    """The drone's band coordinates and the reference point at one step, linear in the state.

    ``range_m``: the horizontal range d to the VIP (projected on the previous plan's
    VIP -> drone direction: exact at the linearisation point, a lower bound elsewhere);
    ``height_above_head_m``: h'; ``lateral_m``: the offset to the VIP's right;
    ``ref_xy`` / ``ref_z``: the target point (d*, h'*, lateral*) moving with the VIP;
    ``normal_lat``: the unit vector to the right of the reference heading."""

    range_m: ca.SX
    height_above_head_m: ca.SX
    lateral_m: ca.SX
    ref_xy: ca.SX
    ref_z: ca.SX
    normal_lat: ca.SX


def step_geometry(pk: ca.SX, vip_k: ca.SX, head: ca.SX, range_dir: ca.SX, target: ca.SX, vip_h: ca.SX) -> StepGeometry:
    """The paper's (d, h') coordinates and the lateral offset of the planned position ``pk``
    relative to the predicted VIP ``vip_k`` facing ``head``, and the reference point.

    ``target`` = (d*, h'*, lateral*), ``vip_h`` the VIP's height (the head is ``vip_h`` above
    the feet, NED down is positive)."""
    normal_lat = ca.vertcat(-head[1], head[0])
    rel = vip_k[0:2] - pk[0:2]
    # horizontal range to the VIP, linearised along the previous plan's direction
    # (a projection: exact at the linearisation point, a lower bound elsewhere)
    d_k = -ca.dot(range_dir, rel)
    hp_k = (vip_k[2] - pk[2]) - vip_h
    lat_k = -ca.dot(normal_lat, rel)  # drone's offset to the VIP's right
    # reference: the target point, moving with the VIP
    ref_xy = vip_k[0:2] - target[0] * head + target[2] * normal_lat
    ref_z = vip_k[2] - vip_h - target[1]
    return StepGeometry(d_k, hp_k, lat_k, ref_xy, ref_z, normal_lat)


def range_directions(lin_k: np.ndarray, vip_k: np.ndarray, heads_k: np.ndarray) -> np.ndarray:
    """Unit VIP -> drone directions (2, N) about the linearisation points, the ``range_dir``
    parameter that linearises d (step_geometry).  Where the point is within 0.5 m of the VIP
    the direction is undefined and "behind the VIP" is used."""
    away = lin_k[:, 0:2] - vip_k[:, 0:2]
    dist = np.linalg.norm(away, axis=1)
    away[dist < 0.5] = -heads_k[dist < 0.5]
    return (away / np.linalg.norm(away, axis=1, keepdims=True)).T
