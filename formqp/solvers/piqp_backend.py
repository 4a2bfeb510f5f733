"""PIQP (proximal interior point, polyhedral rows only) on the matrices formqp assembles.

PIQP solves ``min ½xᵀPx + cᵀx`` s.t. ``A x = b``, ``h_l <= G x <= h_u`` through its
native sparse API. It is the fastest interior-point backend on the linear-row plans
most problems are (about 3× Clarabel on the same QP), so ``solver="auto"`` picks it
when a problem has no cones. PIQP has no cones: like OSQP it solves each 2-D norm cone
as its inscribed polygon (an inner approximation, said in ``Solution.approximation``);
``ACCEPTS`` therefore lacks ``"cones"``, and auto never picks it for a problem with
cones. Every answer is re-judged by formqp's residuals, with PIQP's multipliers.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import piqp
import scipy.sparse as sp

from ..errors import SolverError
from ..qp.assembly import POLYGON_SIDES, QP, select_rows, upper_triangle
from ..qp.residuals import Multipliers
from .base import (
    SettingsSpec,
    Solution,
    Status,
    all_finite,
    certificate_owners,
    check_settings,
    finish,
    kinds_of,
    pin_fixed,
)
from .clarabel_backend import certify_infeasible

NAME = "piqp"
#: No cones: each norm cone becomes the inscribed polygon.
ACCEPTS = frozenset({"matrices"})
DEFAULTS: dict[str, Any] = {"verbose": False}
VALID = SettingsSpec(kinds_of(piqp.SparseSolver().settings))

_STATUS = {
    "PIQP_SOLVED": Status.OPTIMAL,
    "PIQP_PRIMAL_INFEASIBLE": Status.PRIMAL_INFEASIBLE,
    "PIQP_DUAL_INFEASIBLE": Status.DUAL_INFEASIBLE,
    "PIQP_MAX_ITER_REACHED": Status.MAX_ITERATIONS,
    "PIQP_NUMERICS": Status.NUMERICAL_ERROR,
    "PIQP_UNSOLVED": Status.UNSOLVED,
}


def split_rows(A: sp.csc_matrix, lower: np.ndarray, upper: np.ndarray) -> tuple[
        sp.csc_matrix, np.ndarray, sp.csc_matrix, np.ndarray, np.ndarray, np.ndarray,
        np.ndarray]:
    """PIQP's ``(A, b, G, h_l, h_u, eq, ineq)``: equality rows to A, rows with a finite
    bound to G (rows with none are left out: PIQP would only zero them); ``eq`` and
    ``ineq`` are the row masks."""
    eq = np.isfinite(lower) & (lower == upper)
    ineq = ~eq & (np.isfinite(lower) | np.isfinite(upper))
    A_eq, G = select_rows(A, eq), select_rows(A, ineq)
    return A_eq, upper[eq], G, lower[ineq], upper[ineq], eq, ineq


def solve(qp: QP, **settings: Any) -> Solution:
    """Solve ``qp`` with PIQP; ``settings`` are PIQP's own (``eps_abs``, ``max_iter``, ...)."""
    options = check_settings(NAME, settings, DEFAULTS, VALID)
    # Solve in well-scaled variables z = offset + scale * ẑ (see QP.scaled).
    sqp, offset, scale = qp.scaled(lifted=False)
    rows, lower, upper, owner = sqp.polygon_rows
    A, b, G, h_l, h_u, eq, ineq = split_rows(rows, lower, upper)
    solver = piqp.SparseSolver()
    try:
        for key, value in options.items():
            setattr(solver.settings, key, value)
        t0 = time.perf_counter()
        solver.setup(upper_triangle(sqp.P), sqp.q, A, b, G, h_l, h_u)
        t1 = time.perf_counter()
        native = solver.solve()
        t2 = time.perf_counter()
    except Exception as exc:  # the extension raises plain Exceptions on bad data
        raise SolverError(f"piqp failed: {exc}") from exc
    return _solution(qp, sqp, offset, scale, native.name, solver.result, eq, ineq, owner,
                     options, t1 - t0, t2 - t1)


def _solution(qp: QP, sqp: QP, offset: np.ndarray, scale: np.ndarray, native_status: str,
              result: Any, eq: np.ndarray, ineq: np.ndarray, owner: np.ndarray,
              options: dict[str, Any], setup_time: float, solve_time: float) -> Solution:
    """The :class:`Solution` of ``qp`` from PIQP's ``result`` on its scaled form ``sqp``
    (``z = offset + scale * ẑ``), with ``eq``/``ineq`` the row masks of
    :func:`split_rows` and ``owner`` the polygon rows' owners."""
    if native_status == "PIQP_INVALID_SETTINGS":
        raise SolverError(f"piqp: invalid settings {options}")
    status = _STATUS.get(native_status, Status.UNSOLVED)
    # formqp's row multipliers: y on equalities, z_u − z_l (positive on an upper bound).
    y = np.zeros(eq.size)
    y[eq] = result.y
    y[ineq] = np.asarray(result.z_u) - np.asarray(result.z_l)
    x = xs = mult = None
    # A copy: a session's next solve writes into the solver's result.
    point = np.array(result.x, dtype=float)
    if (status not in (Status.PRIMAL_INFEASIBLE, Status.DUAL_INFEASIBLE)
            and all_finite(point, y)):
        xs, x = point, offset + scale * point
        pin_fixed(qp, x)
        mult = Multipliers(rows=y, polygon=sqp.n_cones > 0)
    infeasible = (certificate_owners(sqp, owner, y) if status is Status.PRIMAL_INFEASIBLE
                  else ())
    if status is Status.MAX_ITERATIONS:
        # An infeasible problem can also stall PIQP: ask Clarabel for a certificate.
        rows, lower, upper, _ = sqp.polygon_rows
        certified, named = certify_infeasible(sqp, rows, lower, upper, owner)
        if certified:
            status, infeasible = Status.PRIMAL_INFEASIBLE, named
            native_status += "; primal infeasible (certified by clarabel)"
            x = xs = mult = None
    return finish(Solution(
        solver=NAME, status=status, native_status=native_status, x=x,
        objective=float("nan"), iterations=int(result.info.iter), setup_time=setup_time,
        solve_time=solve_time, qp=qp, solved=sqp, solved_x=xs, multipliers=mult, scale=scale,
        approximation=f"inscribed {POLYGON_SIDES}-gon per norm cone" if qp.n_cones else None,
        infeasible=infeasible, settings=options), status is Status.OPTIMAL)


class Session:
    """One PIQP solver for fixed scaled matrices, re-solved after updates of ``c``, ``b``,
    ``h_l`` and ``h_u``.

    ``template`` is a scaled QP (see :meth:`QP.scaled` with a fixed length and
    ``lifted=False``); every QP given to :meth:`solve` must share its P, A, G and H and
    differ only in ``q``, ``l``, ``u``, ``g`` and ``eta`` (see :meth:`QP.with_vectors`),
    with the same rows equalities and the same rows bounded. PIQP's ``update`` of the
    vectors keeps its KKT pattern and symbolic factorisation (and, with the setting
    ``preconditioner_reuse_on_update``, its scaling); an interior-point method has no use
    for a warm start, so ``warm`` is ignored. Answers are judged as :func:`solve` judges
    a cold one.
    """

    #: The scaled form this session solves (as :func:`solve`: without the cost factor).
    lifted = False
    warm_start = False

    def __init__(self, template: QP, **settings: Any) -> None:
        self.options = check_settings(NAME, settings, DEFAULTS, VALID)
        rows, lower, upper, self.owner = template.polygon_rows
        A, b, G, h_l, h_u, self._eq, self._ineq = split_rows(rows, lower, upper)
        self.solver = piqp.SparseSolver()
        try:
            for key, value in self.options.items():
                setattr(self.solver.settings, key, value)
            self.solver.setup(upper_triangle(template.P), template.q, A, b, G, h_l, h_u)
        except Exception as exc:  # the extension raises plain Exceptions on bad data
            raise SolverError(f"piqp failed: {exc}") from exc

    def solve(self, qp: QP, sqp: QP, offset: np.ndarray, scale: np.ndarray,
              warm: np.ndarray | None = None) -> Solution:
        """Solve ``qp`` (original variables) through its scaled form ``sqp`` with
        ``z = offset + scale * ẑ``."""
        del warm  # see the class docstring
        _, lower, upper, _ = sqp.polygon_rows
        try:
            t0 = time.perf_counter()
            self.solver.update(c=sqp.q, b=upper[self._eq], h_l=lower[self._ineq],
                               h_u=upper[self._ineq])
            t1 = time.perf_counter()
            native = self.solver.solve()
            t2 = time.perf_counter()
        except Exception as exc:
            raise SolverError(f"piqp failed: {exc}") from exc
        return _solution(qp, sqp, offset, scale, native.name, self.solver.result, self._eq,
                         self._ineq, self.owner, self.options, t1 - t0, t2 - t1)
