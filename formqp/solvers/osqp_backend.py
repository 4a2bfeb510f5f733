"""OSQP (ADMM, polyhedral rows only) on the matrices formqp assembles.

OSQP has no cones: each 2-D norm cone is replaced by its inscribed polygon
(:meth:`formqp.qp.assembly.QP.polyhedral`), an inner approximation, and the Solution says so.
OSQP's own defaults (eps 1e-3) give costs off by ~1e-3 on constrained plans, so
formqp asks for 1e-7 tolerances with solution polishing (which recovers the
active set and solves it directly, so answers are usually exact); every answer is
then re-checked by formqp's residuals and downgraded to INACCURATE if it fails.
"""

from __future__ import annotations

import contextlib
import io
import time
from typing import Any

import numpy as np
import osqp
import scipy.sparse as sp
from numpy.typing import NDArray

from ..errors import SolverError
from ..qp.assembly import POLYGON_SIDES, QP
from ..qp.residuals import Multipliers
from .base import (
    SettingsSpec,
    Solution,
    Status,
    certificate_owners,
    check_settings,
    finish,
    kinds_of,
)
from .clarabel_backend import certify_infeasible

NAME = "osqp"
#: No cones: each norm cone becomes the inscribed polygon.
ACCEPTS = frozenset({"matrices"})
DEFAULTS: dict[str, Any] = {
    "verbose": False,
    "eps_abs": 1e-7,
    "eps_rel": 1e-7,
    "polishing": True,
    "polish_refine_iter": 10,
    "max_iter": 50_000,
}
# Integer settings of OSQP's C structure that are switches.
_FLAGS = frozenset({"verbose", "polishing", "warm_starting", "scaled_termination",
                    "check_dualgap", "rho_is_vec"})


def _probe(options: dict[str, Any]) -> str | None:
    """OSQP's own complaint about a set of settings, from a setup on a one-variable
    problem. OSQP prints its complaints to Python's standard output: they are caught
    here and become the message instead."""
    one = sp.csc_matrix(np.ones((1, 1)))
    printed = io.StringIO()
    failure = None
    with contextlib.redirect_stdout(printed):
        try:
            osqp.OSQP().setup(one, np.zeros(1), one, np.zeros(1), np.ones(1), **options)
        except Exception as exc:  # the extension raises ValueError, TypeError, ...
            failure = str(exc)
    if failure is None:
        return None
    text = printed.getvalue().strip()
    lines = [line for line in text.splitlines() if "validate_settings" in line]
    return lines[0].partition(": ")[2] if lines else (text or failure).splitlines()[0]


VALID = SettingsSpec(kinds_of(osqp.ext_builtin.OSQPSettings(), _FLAGS), probe=_probe)

_STATUS = {
    "solved": Status.OPTIMAL,
    "solved inaccurate": Status.INACCURATE,
    "primal infeasible": Status.PRIMAL_INFEASIBLE,
    "primal infeasible inaccurate": Status.PRIMAL_INFEASIBLE,
    "dual infeasible": Status.DUAL_INFEASIBLE,
    "dual infeasible inaccurate": Status.DUAL_INFEASIBLE,
    "maximum iterations reached": Status.MAX_ITERATIONS,
    "run time limit reached": Status.TIME_LIMIT,
    "problem non convex": Status.NUMERICAL_ERROR,
}


def solve(qp: QP, **settings: Any) -> Solution:
    """Solve ``qp`` with OSQP; ``settings`` are OSQP's own (``eps_abs``, ``max_iter``, ...)."""
    options = check_settings(NAME, settings, DEFAULTS, VALID)
    # Solve in well-scaled variables z = offset + scale * ẑ (see QP.scaled).
    sqp, offset, scale = qp.scaled(lifted=False)
    A, lower, upper, owner = sqp.polygon_rows
    # OSQP treats |bound| >= 1e30 as infinite.
    lower = np.maximum(lower, -osqp.constant("OSQP_INFTY"))
    upper = np.minimum(upper, osqp.constant("OSQP_INFTY"))
    try:
        t0 = time.perf_counter()
        solver = osqp.OSQP()
        solver.setup(sqp.P, sqp.q, A, lower, upper, **options)
        t1 = time.perf_counter()
        result = solver.solve(raise_error=False)
        t2 = time.perf_counter()
    except Exception as exc:
        raise SolverError(f"osqp failed: {exc}") from exc
    return _solution(qp, sqp, offset, scale, result.info, result, owner, options, t1 - t0,
                     t2 - t1)


def _solution(qp: QP, sqp: QP, offset: NDArray[np.float64], scale: NDArray[np.float64],
              info: Any, result: Any, owner: NDArray[np.int64], options: dict[str, Any],
              setup_time: float, solve_time: float) -> Solution:
    """The :class:`Solution` of ``qp`` from OSQP's ``info`` and ``result`` on the polygon
    rows of its scaled form ``sqp`` (``z = offset + scale * ẑ``), ``owner`` their owners."""
    native_status = str(info.status)
    status = _STATUS.get(native_status, Status.UNSOLVED)
    x = xs = mult = None
    if status not in (Status.PRIMAL_INFEASIBLE, Status.DUAL_INFEASIBLE):
        # Copies: a session's next solve writes into the extension's buffers.
        point = np.array(result.x, dtype=float)
        y = np.array(result.y, dtype=float)
        if np.all(np.isfinite(point)) and np.all(np.isfinite(y)):
            xs, x = point, offset + scale * point
            # OSQP's y is formqp's convention (positive on an upper bound); the rows
            # are the polygon rows when there are cones.
            mult = Multipliers(rows=y, polygon=sqp.n_cones > 0)
    cert = (np.asarray(result.prim_inf_cert, dtype=float)
            if status is Status.PRIMAL_INFEASIBLE else None)
    infeasible = certificate_owners(sqp, owner, cert)
    if status in (Status.MAX_ITERATIONS, Status.TIME_LIMIT):
        # ADMM's certificate (the limit of its multipliers' steps) may not have
        # converged at the limit: ask an interior point whether the rows admit a point.
        A, lower, upper, _ = sqp.polygon_rows
        certified, named = certify_infeasible(sqp, A, lower, upper, owner)
        if certified:
            status, infeasible = Status.PRIMAL_INFEASIBLE, named
            native_status += "; primal infeasible (certified by clarabel)"
            x = xs = mult = None
    return finish(Solution(
        solver=NAME, status=status, native_status=native_status, x=x,
        objective=float("nan"), iterations=int(info.iter), setup_time=setup_time,
        solve_time=solve_time, qp=qp, solved=sqp, solved_x=xs, multipliers=mult, scale=scale,
        approximation=f"inscribed {POLYGON_SIDES}-gon per norm cone" if qp.n_cones else None,
        infeasible=infeasible, settings=options),
        status is Status.OPTIMAL)


class Session:
    """One OSQP workspace for a fixed set of scaled matrices, re-solved after vector updates.

    ``template`` is a scaled QP (see :meth:`QP.scaled` with a fixed length and ``lifted``
    as :attr:`lifted`); every QP given to :meth:`solve` must share its P, A, G and H and
    differ only in ``q``, ``l``, ``u``, ``g`` and ``eta`` (see :meth:`QP.with_vectors`).
    The factorisation is computed once, each solve starts from the previous answer (or
    the point given), and the answer is judged as :func:`solve` judges a cold one.
    """

    #: The scaled form this session solves (as :func:`solve`: without the cost factor).
    lifted = False
    warm_start = True

    def __init__(self, template: QP, **settings: Any) -> None:
        self.options = check_settings(NAME, settings, DEFAULTS, VALID)
        A, lower, upper, self.owner = template.polygon_rows
        self._infinity = osqp.constant("OSQP_INFTY")
        self._y: NDArray[np.float64] | None = None
        try:
            self.solver = osqp.OSQP()
            self.solver.setup(template.P, template.q, A, *self._clip(lower, upper),
                              **self.options)
        except Exception as exc:
            raise SolverError(f"osqp failed: {exc}") from exc

    def _clip(self, lower: NDArray, upper: NDArray) -> tuple[NDArray, NDArray]:
        # OSQP treats |bound| >= 1e30 as infinite.
        return np.maximum(lower, -self._infinity), np.minimum(upper, self._infinity)

    def solve(self, qp: QP, sqp: QP, offset: NDArray[np.float64], scale: NDArray[np.float64],
              warm: NDArray[np.float64] | None = None) -> Solution:
        """Solve ``qp`` (original variables) through its scaled form ``sqp`` with
        ``z = offset + scale * ẑ``; ``warm`` is a starting ẑ (default: the last answer)."""
        _, lower, upper, _ = sqp.polygon_rows
        try:
            t0 = time.perf_counter()
            # The public update clips the bounds to OSQP's infinity itself.
            self.solver.update(q=sqp.q, l=lower, u=upper)
            if warm is not None:
                self.solver.warm_start(x=warm, y=self._y)
            t1 = time.perf_counter()
            result = self.solver.solve(raise_error=False)
            t2 = time.perf_counter()
        except Exception as exc:
            raise SolverError(f"osqp failed: {exc}") from exc
        solution = _solution(qp, sqp, offset, scale, result.info, result, self.owner,
                             self.options, t1 - t0, t2 - t1)
        # Only an accepted answer's multipliers seed the next solve.
        mult = solution.multipliers
        self._y = (mult.rows if mult is not None
                   and solution.status in (Status.OPTIMAL, Status.INACCURATE) else None)
        return solution
