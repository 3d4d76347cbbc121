"""Assembly of the MPC's QP and its solver: the model's equality rows, the constraint rows and
the cost over the horizon, turned into one CasADi function of the parameters and a conic
(QP) solver built once.

The QP is ``min 1/2 z'Hz + g'z  s.t.  lba <= A z <= uba`` with ``H``, ``g``, ``A``, ``lba``,
``uba`` functions of the parameter vector ``p`` (``controllers.mpc_layout``) evaluated per
solve with a fixed sparsity; a control step allocates no solver.  ``H`` depends on ``p``
(through the range directions), not on ``z``: the cost is checked to be quadratic.
"""

from __future__ import annotations

import signal
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import casadi as ca

from controllers.mpc_constraints import (
    ConstraintRows,
    slack_sign_rows,
    step_constraints,
)
from controllers.mpc_cost import slack_penalty_terms, stage_cost_terms, total_cost
from controllers.mpc_layout import QpParameters, QpVariables
from controllers.mpc_model import NX, dynamics, dynamics_defects, step_geometry

if TYPE_CHECKING:
    from controllers.mpc import MpcConfig

__all__ = ["QpProblem", "build_qp", "conic_options", "make_qp_solver", "solve_qp"]


@dataclass(frozen=True)
class QpProblem:
    """The built QP: ``qp_data(p) -> (H, g, A, lba, uba)`` with their sparsities, and the layout
    the follower needs to read a solution (``z``'s size, the slack groups' slices, ``p``'s blocks)."""

    qp_data: ca.Function
    hess_sparsity: ca.Sparsity
    a_sparsity: ca.Sparsity
    n_z: int
    slack_slices: dict[str, slice]
    param_sizes: list[int]


def symbolic_problem(cfg: MpcConfig, par: QpParameters, var: QpVariables, n_circ: int) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX]:
    """The cost, the constraint vector ``[dynamics (NX * N); inequalities]`` and its bounds.

    Each step's band coordinates (``step_geometry``) are built once and shared by its cost
    and its band row."""
    n = cfg.horizon_steps
    f = dynamics(cfg.step_s)
    g_eq = dynamics_defects(f, par.x0, var.xs, var.us)
    rows = ConstraintRows()
    terms: list[ca.SX] = []
    u_last = par.u_prev
    for k in range(n):
        pk = var.xs[0:3, k]
        geo = step_geometry(pk, par.vip_path[:, k], par.heads[:, k], par.range_dir[:, k], par.target, par.vip_h)
        terms += stage_cost_terms(cfg, par, var, geo, k, n, u_last)
        step_constraints(rows, cfg, par, var, geo, k, n_circ)
        u_last = var.us[:, k]
    terms += slack_penalty_terms(cfg, var)
    slack_sign_rows(rows, var)
    g_all = ca.vertcat(*g_eq, *rows.g)
    lb, ub = rows.bounds(NX * n)
    return total_cost(terms), g_all, lb, ub


def build_qp(cfg: MpcConfig, n_circ: int) -> QpProblem:
    """The QP's data as a CasADi function of ``p``: the cost's Hessian and its gradient at
    ``z = 0``, the constraints' Jacobian and the bounds shifted by ``g(0)``."""
    par = QpParameters.symbols(cfg.horizon_steps, n_circ)
    var = QpVariables.symbols(cfg.horizon_steps, n_circ)
    p_all = par.vector()
    z = var.vector()
    n_z = int(z.numel())
    cost, g_all, lb, ub = symbolic_problem(cfg, par, var, n_circ)
    hess, grad = ca.hessian(cost, z)
    zero = ca.DM.zeros(n_z)
    a_mat = ca.jacobian(g_all, z)
    g_at_zero = ca.substitute(g_all, z, zero)
    grad_at_zero = ca.substitute(grad, z, zero)
    if ca.depends_on(hess, z):
        raise AssertionError("the cost must be quadratic in the decision variables")
    # The Hessian depends on the range directions (a parameter), so it is evaluated per solve
    # with a fixed sparsity, like the constraint matrix.
    qp_data = ca.Function("qp_data", [p_all], [hess, grad_at_zero, a_mat, lb - g_at_zero, ub - g_at_zero])
    return QpProblem(qp_data, hess.sparsity(), a_mat.sparsity(), n_z, var.slack_slices(),
                     [int(p.numel()) for p in par.parts()])


def conic_options(cfg: MpcConfig) -> dict[str, Any]:
    """The conic plugin's options.  OSQP: warm-started primal and dual (the shifted previous
    plan), no polishing, ``osqp_eps`` absolute and relative tolerance, at most
    ``osqp_max_iter`` iterations; a failure is reported, not raised (the follower falls back).
    Other plugins (bench comparisons) keep their defaults, quiet."""
    if cfg.qp_solver == "osqp":
        return {
            "error_on_fail": False,
            "warm_start_primal": True,
            "warm_start_dual": True,
            "osqp": {
                "verbose": False, "eps_abs": cfg.osqp_eps, "eps_rel": cfg.osqp_eps,
                "max_iter": cfg.osqp_max_iter, "polish": False, "adaptive_rho": True,
            },
        }
    opts: dict[str, Any] = {"error_on_fail": False}
    if cfg.qp_solver in ("qrqp", "qpoases"):
        opts["print_iter" if cfg.qp_solver == "qrqp" else "printLevel"] = False if cfg.qp_solver == "qrqp" else "none"
    return opts


def make_qp_solver(cfg: MpcConfig, qp: QpProblem) -> ca.Function:
    """The conic solver for the QP's sparsity, built once per follower."""
    return ca.conic("mpc", cfg.qp_solver, {"h": qp.hess_sparsity, "a": qp.a_sparsity}, conic_options(cfg))


# CasADi's wording when osqp_solve returns non-zero; after a successful setup OSQP (0.6 and 1.x)
# returns non-zero from a solve only when its own SIGINT listener fired ("Solver interrupted").
_OSQP_INTERRUPTED = "Problem in osqp_solve"


def solve_qp(solver: ca.Function, args: dict[str, Any]) -> dict | None:
    """One call of the conic solver; None when OSQP swallowed a Ctrl-C.

    Why: OSQP installs its own SIGINT handler for the length of a solve and, when it fires,
    stops and returns an error instead of passing the signal on.  A Ctrl-C that lands during a
    solve (a few per cent of the walk loop's time) would reach the caller as a RuntimeError and
    never reach the program's own SIGINT handler, which is the one that holds and lands.  So
    the signal is raised again here, after OSQP has put the program's handler back, and the
    step reports an unsolved QP (the follower takes its fallback plan for this one step)."""
    try:
        return solver(**args)
    except RuntimeError as exc:
        if _OSQP_INTERRUPTED not in str(exc):
            raise
        signal.raise_signal(signal.SIGINT)
        return None
