"""The layout of the MPC's QP: the parameter vector ``p`` and the decision vector ``z``.

``z = [x_1..x_N, u_0..u_{N-1}, slacks]`` (states and inputs column by column, then the
slack groups in the order of ``QpVariables.slack_groups``).  ``p`` holds everything a
solve changes (current state, previous input, predicted VIP path, reference heading and
velocity, target, band rows, keep-out linearisation, range directions, yaw references),
so the QP is built once and a control step only evaluates its matrices.  The symbolic side
(``QpParameters.symbols``) and the numeric side (``pack_parameters``) are kept next to each
other because they must agree element for element.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from controllers.mpc_model import NU, NX

__all__ = ["BAND_ROWS", "QpParameters", "QpVariables", "pack_parameters"]

#: The band always has this many half-planes (``derive_band`` builds 10).
BAND_ROWS = 10


@dataclass(frozen=True)
class QpParameters:
    """The per-solve parameters as CasADi symbols (``vector()`` is their layout in ``p``).

    ``vip_vel`` is the velocity the drone is asked to match at each step (the reference
    point's); ``heads`` the unit reference heading; ``target`` = (d*, h'*, lateral*); ``circ_normal`` / ``circ_rhs``
    the keep-out half-planes n . p >= n . c + r per step and circle; ``range_dir`` the unit
    VIP -> drone direction d is measured along."""

    x0: ca.SX
    u_prev: ca.SX
    vip_path: ca.SX
    vip_vel: ca.SX
    heads: ca.SX
    target: ca.SX
    vip_h: ca.SX
    band_a: ca.SX
    band_b: ca.SX
    lat_max: ca.SX
    yaw_ref: ca.SX
    circ_normal: ca.SX
    circ_rhs: ca.SX
    range_dir: ca.SX

    @classmethod
    def symbols(cls, n: int, n_circ: int) -> QpParameters:
        """Fresh symbols for a horizon of ``n`` steps and ``n_circ`` keep-out circles per step."""
        return cls(
            x0=ca.SX.sym("x0", NX),
            u_prev=ca.SX.sym("u_prev", NU),
            vip_path=ca.SX.sym("vip_path", 3, n),  # predicted VIP position at each step
            vip_vel=ca.SX.sym("vip_vel", 3, n),  # velocity to match at each step
            heads=ca.SX.sym("heads", 2, n),  # unit vector of the reference heading at each step
            target=ca.SX.sym("target", 3),  # d*, h'*, lateral*
            vip_h=ca.SX.sym("vip_h", 1),
            band_a=ca.SX.sym("band_a", BAND_ROWS, 2),
            band_b=ca.SX.sym("band_b", BAND_ROWS),
            lat_max=ca.SX.sym("lat_max", 1),
            yaw_ref=ca.SX.sym("yaw_ref", n),
            circ_normal=ca.SX.sym("circ_normal", 2, n * n_circ),  # per step, per circle
            circ_rhs=ca.SX.sym("circ_rhs", n * n_circ),  # normal . centre + radius
            range_dir=ca.SX.sym("range_dir", 2, n),  # unit VIP -> drone, from the previous plan
        )

    def parts(self) -> list[ca.SX]:
        """The blocks of ``p`` in order (matrices column-major, as ``pack_parameters`` lays them out)."""
        return [self.x0, self.u_prev, ca.vec(self.vip_path), ca.vec(self.vip_vel), ca.vec(self.heads), self.target,
                self.vip_h, ca.vec(self.band_a), self.band_b, self.lat_max, self.yaw_ref, ca.vec(self.circ_normal),
                self.circ_rhs, ca.vec(self.range_dir)]

    def vector(self) -> ca.SX:
        """The parameter vector ``p`` the QP-data function takes."""
        return ca.vertcat(*self.parts())


def pack_parameters(x0: np.ndarray, u_prev: np.ndarray, vip_k: np.ndarray, match_vel_k: np.ndarray, heads_k: np.ndarray,
                    target: np.ndarray, vip_height_m: float, band_a: np.ndarray, band_b: np.ndarray, lat_max_m: float,
                    yaw_ref: np.ndarray, circ_normals: np.ndarray, circ_rhs: np.ndarray, range_dir: np.ndarray) -> np.ndarray:
    """The numeric ``p`` for one solve, in ``QpParameters.parts`` order.

    Per-step arrays come as (N, 3) / (N, 2) rows and are transposed, then flattened
    column-major, which is CasADi's ``vec`` of the (3, N) / (2, N) symbols."""
    return np.concatenate([
        x0, u_prev, vip_k.T.reshape(-1, order="F"), match_vel_k.T.reshape(-1, order="F"),
        heads_k.T.reshape(-1, order="F"), target, [vip_height_m], band_a.reshape(-1, order="F"), band_b,
        [lat_max_m], yaw_ref, circ_normals.reshape(-1, order="F"), circ_rhs, range_dir.reshape(-1, order="F"),
    ])


@dataclass(frozen=True)
class QpVariables:
    """The decision variables: states, inputs and the slacks of the soft constraints.

    One slack per step and group (``s_circ``: per step and circle); each is >= 0 and paid for
    in the cost (exact L1 + L2), so the soft constraints can always be met and the QP is
    never infeasible.  ``slack_groups`` names them as ``MpcResult.max_slack`` reports them."""

    xs: ca.SX
    us: ca.SX
    s_band: ca.SX
    s_lat: ca.SX
    s_vel: ca.SX
    s_acc: ca.SX
    s_yaw: ca.SX
    s_circ: ca.SX

    @classmethod
    def symbols(cls, n: int, n_circ: int) -> QpVariables:
        """Fresh symbols for a horizon of ``n`` steps and ``n_circ`` keep-out circles per step."""
        return cls(
            xs=ca.SX.sym("x", NX, n),
            us=ca.SX.sym("u", NU, n),
            s_band=ca.SX.sym("s_band", n),
            s_lat=ca.SX.sym("s_lat", n),
            s_vel=ca.SX.sym("s_vel", n),
            s_acc=ca.SX.sym("s_acc", n),
            s_yaw=ca.SX.sym("s_yaw", n),
            s_circ=ca.SX.sym("s_circ", n * n_circ),
        )

    def slack_groups(self) -> dict[str, ca.SX]:
        """The slack groups by report name, in their order in ``z``."""
        return {"band_m": self.s_band, "lateral_m": self.s_lat, "speed_m_s": self.s_vel, "accel_m_s2": self.s_acc,
                "yaw_rate_rad_s": self.s_yaw, "keep_out_m": self.s_circ}

    def vector(self) -> ca.SX:
        """The decision vector ``z``."""
        return ca.vertcat(ca.vec(self.xs), ca.vec(self.us), *self.slack_groups().values())

    def slack_slices(self) -> dict[str, slice]:
        """Where each slack group sits in ``z`` (after the NX * N states and NU * N inputs)."""
        slices: dict[str, slice] = {}
        offset = int(self.xs.numel()) + int(self.us.numel())
        for name, sym in self.slack_groups().items():
            slices[name] = slice(offset, offset + int(sym.numel()))
            offset += int(sym.numel())
        return slices

    def all_slack(self) -> ca.SX:
        """Every slack, for the >= 0 rows and the shared L1 + L2 penalty."""
        return ca.vertcat(*self.slack_groups().values())

    def safety_slack(self) -> ca.SX:
        """The slacks of the dynamic limits and the keep-out circles (collisions), which pay an
        extra exact penalty (``MpcConfig.weight_safety_slack_l1``) on top of the shared one."""
        return ca.vertcat(self.s_vel, self.s_acc, self.s_yaw, self.s_circ)
