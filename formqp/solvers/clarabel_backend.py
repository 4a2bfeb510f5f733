"""Clarabel (interior point, native cones) on the matrices formqp assembles."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import clarabel
import numpy as np
import scipy.sparse as sp

from ..errors import SolverError
from ..qp.assembly import QP, stack_rows, upper_triangle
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

NAME = "clarabel"
ACCEPTS = frozenset({"matrices", "cones"})
#: Settings of every Clarabel solve formqp makes, cvxpy's CLARABEL too.
DEFAULTS: dict[str, Any] = {"verbose": False}
#: And of the native ones, on the QPs formqp scales itself (:meth:`QP.scaled`): there
#: the iterative refinement of each KKT solve took about a third of Clarabel's time for
#: the same iterations and answers (a re-planning tick through a speed cone, 1.29 →
#: 0.88 ms; ``formqp compare --quick``, whose cases pass the same tiers either way), so
#: it is off. The end poses are pinned after the solve (:func:`.base.pin_fixed`).
NATIVE_DEFAULTS: dict[str, Any] = {**DEFAULTS, "iterative_refinement_enable": False}


def _probe(options: dict[str, Any]) -> str | None:
    """Clarabel's own complaint about a set of settings, from a fresh settings object."""
    native = clarabel.DefaultSettings()
    for key, value in options.items():
        try:
            setattr(native, key, value)
        except Exception as exc:  # the extension raises TypeError, OverflowError, ...
            return f"{key} = {value!r}: {exc}"
    return None


VALID = SettingsSpec(kinds_of(clarabel.DefaultSettings()), probe=_probe)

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


def _row_kinds(qp: QP) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Row masks of ``qp``: equalities, finite upper bounds, finite lower bounds (the
    last two without the equalities)."""
    finite_l, finite_u = np.isfinite(qp.l), np.isfinite(qp.u)
    eq = finite_l & finite_u & (qp.l == qp.u)
    return eq, finite_u & ~eq, finite_l & ~eq


def _conic_b(qp: QP, eq: np.ndarray, up: np.ndarray, lo: np.ndarray, lifting: int
             ) -> np.ndarray:
    """The ``b`` of :func:`conic_form` for the row masks of :func:`_row_kinds` and
    ``lifting`` rows of the lifted form."""
    cone_b = np.empty(3 * qp.n_cones)
    cone_b[0::3] = qp.eta
    cone_b[1::3] = qp.g[0::2]
    cone_b[2::3] = qp.g[1::2]
    return np.concatenate([np.zeros(lifting), qp.u[eq], qp.u[up], -qp.l[lo], cone_b])


def conic_form(qp: QP, lifted: bool = True) -> tuple[
        sp.csc_matrix, np.ndarray, sp.csc_matrix, np.ndarray, list[Any], np.ndarray,
        Callable[[np.ndarray], Multipliers]]:
    """Clarabel's data ``(P, q, A, b, cones, owner, multipliers)``: min ½xᵀPx + qᵀx,
    ``A x + s = b``, s in zero × nonnegative × SOC(3)^p; ``owner`` labels each row
    (−1: lifting rows); ``multipliers(z)`` maps Clarabel's z to formqp's
    :class:`Multipliers` of ``qp`` (a two-sided row has an upper and a lower row here,
    the lower one written −a·x ≤ −l).

    When the QP knows its cost as ``Fᵀ diag(w) F`` and ``lifted``, the node differences
    v = F z are extra unknowns with the diagonal cost ½ vᵀ diag(w) v and rows
    F z − v = 0: the same optimum, but Clarabel's iterations stay flat in K instead of
    growing with it. The first ``qp.n`` entries of x are z.
    """
    n = qp.n
    eq, up, lo = _row_kinds(qp)
    p = qp.n_cones
    lifted = lifted and qp.cost_factor is not None and qp.cost_weights is not None
    m = qp.cost_factor.shape[0] if lifted and qp.cost_factor is not None else 0
    n_eq = m + int(eq.sum())
    n_up, n_lo = int(up.sum()), int(lo.sum())

    def place(mask: np.ndarray, offset: int) -> np.ndarray:
        rows = np.full(mask.size, -1)
        rows[mask] = offset + np.arange(int(mask.sum()))
        return rows

    # Each cone's rows in Clarabel's order (t, v_x, v_y), with s = (h·z + η, G z + g).
    base = n_eq + n_up + n_lo
    cone_t = base + 3 * np.arange(p)
    cone_v = (cone_t[:, None] + np.arange(1, 3)).ravel()
    at_eq, at_up, at_lo = place(eq, m), place(up, n_eq), place(lo, n_eq + n_up)
    blocks = [(qp.A, at_eq, 1.0, 0), (qp.A, at_up, 1.0, 0), (qp.A, at_lo, -1.0, 0),
              (qp.H, cone_t, -1.0, 0), (qp.G, cone_v, -1.0, 0)]
    if lifted and qp.cost_factor is not None and qp.cost_weights is not None:
        eye = np.arange(m)
        blocks += [(qp.cost_factor, eye, 1.0, 0),
                   (sp.csc_matrix((np.ones(m), eye, np.arange(m + 1)), shape=(m, m)), eye,
                    -1.0, n)]
        indptr = np.r_[np.zeros(n, dtype=np.int64), np.arange(m + 1)]
        P = sp.csc_matrix((qp.cost_weights, n + eye, indptr), shape=(n + m, n + m))
        q = np.concatenate([qp.q, np.zeros(m)])
    else:
        P = upper_triangle(qp.P)
        q = qp.q
    A = stack_rows(n + m, blocks, base + 3 * p)
    b = _conic_b(qp, eq, up, lo, m)
    cones: list[Any] = []
    if n_eq:
        cones.append(clarabel.ZeroConeT(n_eq))
    if n_up + n_lo:
        cones.append(clarabel.NonnegativeConeT(n_up + n_lo))
    cones += [clarabel.SecondOrderConeT(3) for _ in range(p)]
    owner = np.concatenate([np.full(m, -1), qp.row_owner[eq], qp.row_owner[up],
                            qp.row_owner[lo], np.repeat(qp.cone_owner, 3)])
    # Where each row's multipliers sit in z: picked once, read at every solve of a session.
    i_eq, i_up, i_lo = np.flatnonzero(eq), np.flatnonzero(up), np.flatnonzero(lo)
    z_eq, z_up, z_lo = at_eq[i_eq], at_up[i_up], at_lo[i_lo]

    def multipliers(z: np.ndarray) -> Multipliers:
        y = np.zeros(qp.A.shape[0])
        y[i_eq] = z[z_eq]
        y[i_up] += z[z_up]
        y[i_lo] -= z[z_lo]
        return Multipliers(rows=y, cones=z[base:].reshape(-1, 3))

    return P, q, A, b, cones, owner, multipliers


def solve(qp: QP, **settings: Any) -> Solution:
    """Solve ``qp`` with Clarabel; ``settings`` are Clarabel's own (``tol_gap_rel``, ...)."""
    options = check_settings(NAME, settings, NATIVE_DEFAULTS, VALID)
    # Solve in well-scaled variables z = offset + scale * ẑ; residuals are then judged
    # on the original problem.
    sqp, offset, scale = qp.scaled(lifted=LIFTED)
    P, q, A, b, cones, owner, multipliers = conic_form(sqp, lifted=LIFTED)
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
    return _solution(qp, sqp, offset, scale, result, owner, multipliers, options, t1 - t0,
                     t2 - t1)


def _solution(qp: QP, sqp: QP, offset: np.ndarray, scale: np.ndarray, result: Any,
              owner: np.ndarray, multipliers: Callable[[np.ndarray], Multipliers],
              options: dict[str, Any], setup_time: float, solve_time: float) -> Solution:
    """The :class:`Solution` of ``qp`` from Clarabel's ``result`` on the
    :func:`conic_form` of its scaled form ``sqp`` (``z = offset + scale * ẑ``), with that
    form's row ``owner`` and ``multipliers``."""
    native_status = str(result.status)
    status = _STATUS.get(native_status, Status.UNSOLVED)
    point = (np.asarray(result.x, dtype=float) if status is not Status.PRIMAL_INFEASIBLE
             else None)
    z = np.asarray(result.z, dtype=float)
    x = xs = mult = None
    if point is not None and all_finite(point, z):
        xs = point[:sqp.n]
        x = offset + scale * xs
        pin_fixed(qp, x)
        # Multipliers of the plain problem (the lifting rows only define v = F z).
        mult = multipliers(z)
    return finish(Solution(
        solver=NAME, status=status, native_status=native_status, x=x,
        objective=float("nan"), iterations=int(result.iterations), setup_time=setup_time,
        solve_time=solve_time, qp=qp, solved=sqp, solved_x=xs, multipliers=mult, scale=scale,
        infeasible=certificate_owners(sqp, owner, z) if status is Status.PRIMAL_INFEASIBLE
        else (), settings=options), status is Status.OPTIMAL)


def certify_infeasible(sqp: QP, rows: sp.csc_matrix, lower: np.ndarray, upper: np.ndarray,
                       owner: np.ndarray) -> tuple[bool, tuple[str, ...]]:
    """Whether Clarabel certifies the linear rows ``lower <= rows z <= upper`` of the
    scaled QP ``sqp`` (a backend's polygon rows, ``owner`` their owners) infeasible, and
    the labels its certificate names. For a backend that stopped at its limit: a
    first-order method may run out of iterations on an infeasible problem before its
    own certificate converges; an interior point finds one in a few iterations."""
    empty = sp.csc_matrix((0, sqp.n))
    rows_qp = QP(P=sp.csc_matrix((sqp.n, sqp.n)), q=np.zeros(sqp.n), A=sp.csc_matrix(rows),
                 l=lower, u=upper, G=empty, g=np.zeros(0), H=empty, eta=np.zeros(0),
                 row_owner=owner, cone_owner=np.zeros(0, np.int64), labels=sqp.labels,
                 index=sqp.index, problem=sqp.problem)
    P, q, A, b, cones, kinds, _ = conic_form(rows_qp, lifted=False)
    native = clarabel.DefaultSettings()
    native.verbose = False
    try:
        result = clarabel.DefaultSolver(P, q, A, b, cones, native).solve()
    except Exception:  # no certificate is no verdict
        return False, ()
    if _STATUS.get(str(result.status)) is not Status.PRIMAL_INFEASIBLE:
        return False, ()
    return True, certificate_owners(sqp, kinds, np.asarray(result.z, dtype=float))


#: Whether Clarabel gets the lifted form (see :func:`conic_form`). The lifted form
#: takes a few fewer iterations at large K, but each is dearer: side by side
#: (scripts/bench_core.py) the plain form was faster at K = 300 to 3000 (about 1.5× at
#: K = 1000 on a four-agent plan) and equal at 10 000, so it is the default.
LIFTED = False


class Session:
    """One Clarabel solver for fixed scaled matrices, re-solved after updates of ``q``
    and ``b``.

    ``template`` is a scaled QP (see :meth:`QP.scaled` with a fixed length and ``lifted``
    as :attr:`lifted`); every QP given to :meth:`solve` must share its P, A, G and H and
    differ only in ``q``, ``l``, ``u``, ``g`` and ``eta`` (see :meth:`QP.with_vectors`),
    with the same rows finite and the same rows equalities. Clarabel keeps its
    equilibration, KKT pattern and symbolic factorisation across updates; an
    interior-point method has no use for a warm start, so ``warm`` is ignored. Answers
    are judged as :func:`solve` judges a cold one.
    """

    #: The scaled form this session solves (as :func:`solve`).
    lifted = LIFTED
    warm_start = False

    def __init__(self, template: QP, **settings: Any) -> None:
        self.options = check_settings(NAME, settings, NATIVE_DEFAULTS, VALID)
        P, q, A, b, cones, self.owner, self._multipliers = conic_form(template, self.lifted)
        self._eq, self._up, self._lo = _row_kinds(template)
        # The lifted form's extra unknowns v = F z, one per lifting row (none if plain).
        self._lifting = P.shape[0] - template.n
        native = clarabel.DefaultSettings()
        for key, value in self.options.items():
            setattr(native, key, value)
        try:
            self.solver = clarabel.DefaultSolver(P, q, A, b, cones, native)
        except Exception as exc:
            raise SolverError(f"clarabel failed: {exc}") from exc
        if not self.solver.is_data_update_allowed():
            raise SolverError("clarabel: data updates are not allowed with these settings "
                              "(presolve removed rows, or structural zeros were dropped)")

    def solve(self, qp: QP, sqp: QP, offset: np.ndarray, scale: np.ndarray,
              warm: np.ndarray | None = None) -> Solution:
        """Solve ``qp`` (original variables) through its scaled form ``sqp`` with
        ``z = offset + scale * ẑ``."""
        del warm  # see the class docstring
        b = _conic_b(sqp, self._eq, self._up, self._lo, self._lifting)
        try:
            t0 = time.perf_counter()
            self.solver.update(q=np.concatenate([sqp.q, np.zeros(self._lifting)]), b=b)
            t1 = time.perf_counter()
            result = self.solver.solve()
            t2 = time.perf_counter()
        except Exception as exc:
            raise SolverError(f"clarabel failed: {exc}") from exc
        return _solution(qp, sqp, offset, scale, result, self.owner, self._multipliers,
                         self.options, t1 - t0, t2 - t1)
