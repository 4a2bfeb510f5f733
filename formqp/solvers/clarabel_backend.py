"""Clarabel (interior point, native cones) on the matrices formqp assembles."""

from __future__ import annotations

import time
from typing import Any

import clarabel
import numpy as np
import scipy.sparse as sp

from ..errors import SolverError
from ..qp import QP, stack_rows
from .base import Solution, Status, certificate_owners, check_settings, judge

NAME = "clarabel"
DEFAULTS: dict[str, Any] = {"verbose": False}
VALID = {name for name in dir(clarabel.DefaultSettings()) if not name.startswith("_")}

_STATUS = {
    "Solved": Status.OPTIMAL,
    "AlmostSolved": Status.INACCURATE,
    "PrimalInfeasible": Status.PRIMAL_INFEASIBLE,
    "AlmostPrimalInfeasible": Status.PRIMAL_INFEASIBLE,
    "DualInfeasible": Status.DUAL_INFEASIBLE,
    "AlmostDualInfeasible": Status.DUAL_INFEASIBLE,
    "MaxIterations": Status.MAX_ITERATIONS,
    "MaxTime": Status.TIME_LIMIT,
    "NumericalError": Status.NUMERICAL_ERROR,
    "InsufficientProgress": Status.NUMERICAL_ERROR,
}


def conic_form(qp: QP) -> tuple[sp.csc_matrix, np.ndarray, list[Any], np.ndarray]:
    """``(A, b, cones, owner)`` with ``A z + s = b``, s in zero × nonnegative × SOC(3)^p."""
    finite_l, finite_u = np.isfinite(qp.l), np.isfinite(qp.u)
    eq = finite_l & finite_u & (qp.l == qp.u)
    up = finite_u & ~eq
    lo = finite_l & ~eq
    p = qp.n_cones
    n_eq, n_up, n_lo = int(eq.sum()), int(up.sum()), int(lo.sum())

    def place(mask: np.ndarray, offset: int) -> np.ndarray:
        rows = np.full(mask.size, -1)
        rows[mask] = offset + np.arange(int(mask.sum()))
        return rows

    # Each cone's rows in Clarabel's order (t, v_x, v_y), with s = (h·z + η, G z + g).
    base = n_eq + n_up + n_lo
    cone_t = base + 3 * np.arange(p)
    cone_v = (cone_t[:, None] + np.arange(1, 3)).ravel()
    A = stack_rows(qp.n, [(qp.A, place(eq, 0), 1.0), (qp.A, place(up, n_eq), 1.0),
                          (qp.A, place(lo, n_eq + n_up), -1.0),
                          (qp.H, cone_t, -1.0), (qp.G, cone_v, -1.0)], base + 3 * p)
    cone_b = np.empty(3 * p)
    cone_b[0::3] = qp.eta
    cone_b[1::3] = qp.g[0::2]
    cone_b[2::3] = qp.g[1::2]
    b = np.concatenate([qp.u[eq], qp.u[up], -qp.l[lo], cone_b])
    cones: list[Any] = []
    if eq.any():
        cones.append(clarabel.ZeroConeT(int(eq.sum())))
    if up.any() or lo.any():
        cones.append(clarabel.NonnegativeConeT(int(up.sum() + lo.sum())))
    cones += [clarabel.SecondOrderConeT(3) for _ in range(p)]
    owner = np.concatenate([qp.row_owner[eq], qp.row_owner[up], qp.row_owner[lo],
                            np.repeat(qp.cone_owner, 3)])
    return A, b, cones, owner


def solve(qp: QP, **settings: Any) -> Solution:
    """Solve ``qp`` with Clarabel; ``settings`` are Clarabel's own (``tol_gap_rel``, ...)."""
    options = check_settings(NAME, settings, DEFAULTS, VALID)
    # Solve in well-scaled variables z = offset + scale * ẑ; residuals are then judged
    # on the original problem.
    sqp, offset, scale = qp.scaled()
    A, b, cones, owner = conic_form(sqp)
    P = sp.triu(sqp.P, format="csc")
    q = sqp.q
    n = sqp.n
    if sqp.cost_factor is not None and sqp.cost_weights is not None:
        # Lifted form: v = F ẑ as extra unknowns with a diagonal cost. Same optimum,
        # but Clarabel's iterations stay flat in K instead of growing with it.
        F, w = sqp.cost_factor, sqp.cost_weights
        m = F.shape[0]
        P = sp.block_diag([sp.csc_matrix((n, n)), sp.diags(w)], format="csc")
        q = np.concatenate([sqp.q, np.zeros(m)])
        A = sp.vstack([sp.hstack([F, -sp.identity(m)]),
                       sp.hstack([A, sp.csc_matrix((A.shape[0], m))])], format="csc")
        b = np.concatenate([np.zeros(m), b])
        cones = [clarabel.ZeroConeT(m), *cones]
        owner = np.concatenate([np.full(m, -1), owner])
    native = clarabel.DefaultSettings()
    for key, value in options.items():
        setattr(native, key, value)
    try:
        t0 = time.perf_counter()
        solver = clarabel.DefaultSolver(P, q, A, b, cones, native)
        t1 = time.perf_counter()
        result = solver.solve()
        t2 = time.perf_counter()
    except Exception as exc:  # the extension raises plain Exceptions on bad data
        raise SolverError(f"clarabel failed: {exc}") from exc
    native_status = str(result.status)
    status = _STATUS.get(native_status, Status.UNSOLVED)
    lifted = (np.asarray(result.x, dtype=float) if status is not Status.PRIMAL_INFEASIBLE
              else None)
    z = np.asarray(result.z, dtype=float)
    x = xs = dual_res = gap = None
    if lifted is not None and np.all(np.isfinite(lifted)):
        # Residuals of the problem Clarabel solved (lifted or not), computed here.
        dual_res = float(np.abs(P @ lifted + P.T @ lifted - sp.diags(P.diagonal()) @ lifted
                                + q + A.T @ z).max(initial=0.0))
        gap = float(abs(lifted @ (P @ lifted + P.T @ lifted - P.diagonal() * lifted)
                        + q @ lifted + b @ z))
        xs = lifted[:n]
        x = offset + scale * xs
    verdict, objective, residual = judge(qp, status is Status.OPTIMAL, x, dual_res, gap,
                                         scaled=(sqp, xs))
    return Solution(
        solver=NAME, status=verdict or status, native_status=native_status, x=x,
        objective=objective, iterations=int(result.iterations), setup_time=t1 - t0,
        solve_time=t2 - t1, primal_residual=residual, dual_residual=dual_res,
        duality_gap=gap,
        infeasible=certificate_owners(sqp, owner, z) if status is Status.PRIMAL_INFEASIBLE
        else (), settings=options)
