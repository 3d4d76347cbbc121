"""The MPC's inequality rows: the (d, h') band, the lateral offset, the dynamic limits, the
keep-out circles and the slacks' signs.

Every row is linear in the decision variables.  Soft rows carry a slack (>= 0, paid for in
the cost, ``controllers.mpc_cost``): the band, the lateral offset, speed, acceleration and
yaw rate, and the keep-out circles.  The inputs' rows (jerk, yaw acceleration) are hard;
``u = 0`` meets them, so with large slacks the QP is always feasible.  Horizontal norms
(speed, acceleration, jerk) are 8-sided polygons inscribed in the disc, so ``|v_xy| <= limit``
is never exceeded.  The keep-out circles are non-convex; they enter as the tangent
half-plane at the point of the circle nearest the previous plan (``linearise_keep_out``),
the usual sequential-convexification step.

Row order matters for the solver's result only to its tolerance, but it is kept fixed
(per step: band, lateral, speed, vertical speed, yaw rate, acceleration, vertical
acceleration, jerk, vertical jerk and yaw acceleration, keep-out; then the slacks >= 0).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from controllers.geometry import Band
from controllers.mpc_layout import BAND_ROWS, QpParameters, QpVariables
from controllers.mpc_model import StepGeometry

if TYPE_CHECKING:
    from controllers.mpc import MpcConfig

__all__ = ["POLY_SIDES", "ConstraintRows", "band_parameters", "linearise_keep_out", "slack_sign_rows", "step_constraints",
           "unit_polygon"]

#: Number of sides of the polygons that approximate speed/acceleration/jerk discs.
POLY_SIDES = 8

_Bound = float | ca.SX


def unit_polygon(sides: int) -> np.ndarray:
    """Unit outward normals of a regular polygon (one row per side, the first along +north)."""
    angles = np.arange(sides) * 2 * math.pi / sides
    return np.stack([np.cos(angles), np.sin(angles)], axis=1)


class ConstraintRows:
    """The inequality rows ``lb <= g(z, p) <= ub`` collected in order.

    Bounds are numbers or parameter expressions (the band's and the lateral limit enter
    through ``p``)."""

    def __init__(self) -> None:
        self.g: list[ca.SX] = []
        self.lb: list[_Bound] = []
        self.ub: list[_Bound] = []
        self._poly = unit_polygon(POLY_SIDES)
        self._poly_scale = math.cos(math.pi / POLY_SIDES)  # vertices on the disc: norm <= limit exactly

    def add(self, g: ca.SX, lb: _Bound, ub: _Bound) -> None:
        """One row (or one block of rows sharing the bounds' shape)."""
        self.g.append(g)
        self.lb.append(lb)
        self.ub.append(ub)

    def add_pair(self, g: Sequence[ca.SX], lb: Sequence[_Bound], ub: Sequence[_Bound]) -> None:
        """Several rows at once, e.g. the two sides of a soft box ``-lim <= x +- s``."""
        self.g += list(g)
        self.lb += list(lb)
        self.ub += list(ub)

    def within_polygon(self, vec: ca.SX, limit: float, slack: ca.SX | float) -> None:
        """Horizontal norm of ``vec[0:2]`` <= limit (+ slack), as rows of the polygon."""
        for c in self._poly:
            self.add(c[0] * vec[0] + c[1] * vec[1] - slack, -ca.inf, limit * self._poly_scale)

    def bounds(self, n_eq: int) -> tuple[ca.SX, ca.SX]:
        """``lb`` and ``ub`` for ``[equalities (n_eq zeros); these rows]`` as SX vectors."""
        def column(values: list[_Bound]) -> ca.SX:
            return ca.vertcat(ca.SX.zeros(n_eq), *[v if isinstance(v, ca.SX) else ca.SX(v) for v in values])

        return column(self.lb), column(self.ub)


def band_rows(rows: ConstraintRows, par: QpParameters, geo: StepGeometry, slack: ca.SX) -> None:
    """The camera-geometry band, ``A [d, h'] <= b + s |a_i|`` (controllers.geometry.Band).

    The slack is scaled by each row's norm so that it is a distance in the (d, h') plane,
    in metres, whatever the row's scaling."""
    for i in range(BAND_ROWS):
        row_norm = ca.sqrt(par.band_a[i, 0] ** 2 + par.band_a[i, 1] ** 2 + 1e-12)
        rows.add(par.band_a[i, 0] * geo.range_m + par.band_a[i, 1] * geo.height_above_head_m - par.band_b[i]
                 - slack * row_norm, -ca.inf, 0)


def lateral_rows(rows: ConstraintRows, par: QpParameters, geo: StepGeometry, slack: ca.SX) -> None:
    """``|lateral offset| <= lat_max + s``: the far-ground and width rows of the band assume the
    drone is roughly behind the VIP."""
    lat_k = geo.lateral_m
    rows.add_pair([lat_k - slack, lat_k + slack], [-ca.inf, -par.lat_max], [par.lat_max, ca.inf])


def speed_rows(rows: ConstraintRows, cfg: MpcConfig, vk: ca.SX, slack: ca.SX) -> None:
    """Soft speed limits: the horizontal polygon and the climb / descent box (NED: up is -z)."""
    rows.within_polygon(vk, cfg.max_speed_xy_m_s, slack)
    rows.add_pair([vk[2] - slack, vk[2] + slack], [-ca.inf, -cfg.max_speed_up_m_s], [cfg.max_speed_down_m_s, ca.inf])


def yaw_rate_rows(rows: ConstraintRows, cfg: MpcConfig, yaw_rate: ca.SX, slack: ca.SX) -> None:
    """Soft ``|yaw rate| <= max_yaw_rate_rad_s``."""
    rows.add_pair([yaw_rate - slack, yaw_rate + slack], [-ca.inf, -cfg.max_yaw_rate_rad_s],
                  [cfg.max_yaw_rate_rad_s, ca.inf])


def accel_rows(rows: ConstraintRows, cfg: MpcConfig, ak: ca.SX, slack: ca.SX) -> None:
    """Acceleration: horizontal polygon and vertical box, soft because the stream's current
    acceleration (the first state) may sit on the limit."""
    rows.within_polygon(ak, cfg.max_accel_xy_m_s2, slack)
    rows.add_pair([ak[2] - slack, ak[2] + slack], [-ca.inf, -cfg.max_accel_z_m_s2], [cfg.max_accel_z_m_s2, ca.inf])


def input_rows(rows: ConstraintRows, cfg: MpcConfig, uk: ca.SX) -> None:
    """Jerk: horizontal polygon, vertical and yaw-acceleration boxes, hard (like Ruckig's
    per-axis limits; ``u = 0`` meets them, which keeps the QP feasible)."""
    rows.within_polygon(uk, cfg.max_jerk_xy_m_s3, 0)
    rows.add_pair([uk[2], uk[3]], [-cfg.max_jerk_z_m_s3, -cfg.max_yaw_accel_rad_s2],
                  [cfg.max_jerk_z_m_s3, cfg.max_yaw_accel_rad_s2])


def keep_out_rows(rows: ConstraintRows, par: QpParameters, pk: ca.SX, slack: ca.SX, k: int, n_circ: int) -> None:
    """Keep-out circles (the VIP, then the obstacles), linearised: ``n . p >= n . c + r - s``."""
    for j in range(n_circ):
        idx = k * n_circ + j
        rows.add(ca.dot(par.circ_normal[:, idx], pk[0:2]) + slack[idx] - par.circ_rhs[idx], 0, ca.inf)


def step_constraints(rows: ConstraintRows, cfg: MpcConfig, par: QpParameters, var: QpVariables, geo: StepGeometry,
                     k: int, n_circ: int) -> None:
    """All inequality rows of step ``k`` (state x_{k+1}, input u_k), in the fixed order."""
    xk, uk = var.xs[:, k], var.us[:, k]
    pk, vk, ak = xk[0:3], xk[3:6], xk[6:9]
    band_rows(rows, par, geo, var.s_band[k])
    lateral_rows(rows, par, geo, var.s_lat[k])
    speed_rows(rows, cfg, vk, var.s_vel[k])
    yaw_rate_rows(rows, cfg, xk[10], var.s_yaw[k])
    accel_rows(rows, cfg, ak, var.s_acc[k])
    input_rows(rows, cfg, uk)
    keep_out_rows(rows, par, pk, var.s_circ, k, n_circ)


def slack_sign_rows(rows: ConstraintRows, var: QpVariables) -> None:
    """Every slack >= 0 (one block of rows, after all the steps')."""
    all_slack = var.all_slack()
    n_sl = int(all_slack.numel())
    rows.g.append(all_slack)
    rows.lb += [0] * n_sl
    rows.ub += [ca.inf] * n_sl


def band_parameters(band: Band | None) -> tuple[np.ndarray, np.ndarray]:
    """The band's rows for ``p``; without a band, rows ``0 <= 1`` that never bind."""
    if band is not None:
        if len(band.b) != BAND_ROWS:
            raise ValueError(f"band must have {BAND_ROWS} rows, got {len(band.b)}")
        return band.a, band.b
    return np.zeros((BAND_ROWS, 2)), np.ones(BAND_ROWS)


def linearise_keep_out(circles: Sequence[tuple[tuple[float, float] | None, float]], vip_k: np.ndarray, lin_k: np.ndarray,
                       ref_k: np.ndarray, heads_k: np.ndarray, n_circ: int) -> tuple[np.ndarray, np.ndarray]:
    """The keep-out half-planes for ``p``: per step and circle, the unit normal (2, N * n_circ)
    from the centre towards the linearisation point and ``n . c + r``.

    ``circles``: (centre or None for the moving VIP, radius); unused slots (and radius <= 0)
    get ``n = 0``, ``rhs = -1e6``, which never binds.  At a linearisation point on the centre
    the direction is taken towards the reference point, else "behind the VIP"."""
    n = len(vip_k)
    normals = np.zeros((2, n * n_circ))
    rhs = np.full(n * n_circ, -1e6)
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
        idx = np.arange(n) * n_circ + j
        normals[:, idx] = unit.T
        rhs[idx] = np.sum(unit * c_k, axis=1) + radius
    return normals, rhs
