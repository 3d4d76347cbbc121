"""The MPC's cost: tracking of the band's target point, settling at the horizon's end,
smoothness, yaw towards the VIP and the slacks' penalties.

Everything is quadratic in the decision variables (the range is linearised, the yaw
reference is a parameter), so the problem is a QP.  The terms are added in a fixed order
(``stage_cost_terms`` per step, then ``slack_penalty_terms``) so that the symbolic cost,
and with it the QP's matrices, stay the same expression.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np

from controllers.mpc_layout import QpParameters, QpVariables
from controllers.mpc_model import StepGeometry

if TYPE_CHECKING:
    from controllers.mpc import MpcConfig

__all__ = ["slack_penalty_terms", "stage_cost_terms", "total_cost", "yaw_references"]


def position_tracking(cfg: MpcConfig, pk: ca.SX, geo: StepGeometry, w_end: float) -> ca.SX:
    """Distance to the target point (d*, h'*, lateral*) moving with the VIP, heavier in z
    (the height above the head sets the camera's view down)."""
    return w_end * (cfg.weight_position_xy * ca.sumsqr(pk[0:2] - geo.ref_xy) + cfg.weight_position_z * (pk[2] - geo.ref_z) ** 2)


def range_tracking(cfg: MpcConfig, geo: StepGeometry, target: ca.SX, w_end: float) -> ca.SX:
    """(d - d*)^2 on the linearised range: holds the radius when the VIP turns and the
    reference swings round (position tracking alone lets the orbit shrink)."""
    return w_end * cfg.weight_range * (geo.range_m - target[0]) ** 2


def velocity_match(cfg: MpcConfig, vk: ca.SX, match_vel: ca.SX) -> ca.SX:
    """Match the reference point's velocity: ends a catch-up without along-track overshoot."""
    return cfg.weight_velocity_match * ca.sumsqr(vk - match_vel)


def terminal_settling(cfg: MpcConfig, vk: ca.SX, ak: ca.SX, match_vel: ca.SX) -> ca.SX:
    """At the horizon's end: moving with the reference, not accelerating (a terminal cost in
    place of a terminal set)."""
    return cfg.weight_terminal_velocity * ca.sumsqr(vk - match_vel) + cfg.weight_terminal_accel * ca.sumsqr(ak)


def terminal_yaw(cfg: MpcConfig, xk: ca.SX, yaw_ref: ca.SX) -> ca.SX:
    """At the horizon's end: facing the VIP, yaw rate settled."""
    return cfg.weight_terminal_yaw_rate * xk[10] ** 2 + cfg.weight_terminal * cfg.weight_yaw * (xk[9] - yaw_ref) ** 2


def smoothness(cfg: MpcConfig, ak: ca.SX, uk: ca.SX) -> ca.SX:
    """Acceleration and jerk regularisation (a calm plan, little for Ruckig to clip)."""
    return cfg.weight_accel * ca.sumsqr(ak) + cfg.weight_jerk * ca.sumsqr(uk[0:3])


def yaw_tracking(cfg: MpcConfig, xk: ca.SX, yaw_ref: ca.SX) -> ca.SX:
    """Face the VIP (the bearing from the previous plan, ``yaw_references``), damped by the yaw rate."""
    return cfg.weight_yaw * (xk[9] - yaw_ref) ** 2 + cfg.weight_yaw_rate * xk[10] ** 2


def yaw_accel_regularisation(cfg: MpcConfig, uk: ca.SX, u_last: ca.SX) -> ca.SX:
    """Yaw acceleration and its change from the previous step's (``u_prev`` at k = 0): a smooth
    yaw for the camera."""
    return cfg.weight_yaw_accel * (uk[3] ** 2 + (uk[3] - u_last[3]) ** 2)


def stage_cost_terms(cfg: MpcConfig, par: QpParameters, var: QpVariables, geo: StepGeometry, k: int, n: int,
                     u_last: ca.SX) -> list[ca.SX]:
    """The cost terms of step ``k`` in the order they are summed.  The last step's position
    and range terms weigh ``weight_terminal`` times more and it adds the settling terms."""
    xk, uk = var.xs[:, k], var.us[:, k]
    pk, vk, ak = xk[0:3], xk[3:6], xk[6:9]
    match_vel = par.vip_vel[:, k]
    last = k == n - 1
    w_end = cfg.weight_terminal if last else 1.0
    terms = [position_tracking(cfg, pk, geo, w_end), range_tracking(cfg, geo, par.target, w_end),
             velocity_match(cfg, vk, match_vel)]
    if last:
        terms += [terminal_settling(cfg, vk, ak, match_vel), terminal_yaw(cfg, xk, par.yaw_ref[k])]
    terms += [smoothness(cfg, ak, uk), yaw_tracking(cfg, xk, par.yaw_ref[k]), yaw_accel_regularisation(cfg, uk, u_last)]
    return terms


def slack_penalty_terms(cfg: MpcConfig, var: QpVariables) -> list[ca.SX]:
    """Exact (L1) penalties: the dynamic limits and the keep-out circles (collisions) weigh far
    more than the wishes (band, lateral offset), so they are met whenever they can be; a
    small L2 term keeps the QP strictly convex."""
    all_slack = var.all_slack()
    return [cfg.weight_slack_l1 * ca.sum1(all_slack) + cfg.weight_slack_l2 * ca.sumsqr(all_slack),
            cfg.weight_safety_slack_l1 * ca.sum1(var.safety_slack())]


def total_cost(terms: list[ca.SX]) -> ca.SX:
    """The terms summed left to right (the order fixes the expression, see the module doc)."""
    cost: Any = 0  # int 0 + SX: CasADi folds it away, so the expression is the terms' sum
    for term in terms:
        cost += term
    return cost


def yaw_references(vip_k: np.ndarray, lin_k: np.ndarray, vip_heading_rad: float, yaw_rad: float) -> np.ndarray:
    """The yaw to track at each step (``yaw_ref`` in ``p``): the bearing from the linearisation
    point to the predicted VIP, unwrapped step by step from the current yaw so that the
    quadratic yaw cost never asks for a turn the long way round.  Within 0.5 m of the VIP the
    bearing is undefined and the VIP's heading is used."""
    n = len(vip_k)
    rel = vip_k[:, 0:2] - lin_k[:, 0:2]
    bearing = np.arctan2(rel[:, 1], rel[:, 0])
    close = np.linalg.norm(rel, axis=1) < 0.5
    bearing[close] = vip_heading_rad
    yaw_ref = np.empty(n)
    prev = yaw_rad
    for k in range(n):
        prev = prev + math.remainder(bearing[k] - prev, 2 * math.pi)
        yaw_ref[k] = prev
    return yaw_ref
