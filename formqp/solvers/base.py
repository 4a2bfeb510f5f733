"""What every backend returns: a :class:`Solution` with a status formqp decided."""

from __future__ import annotations

import difflib
import enum
import math
import numbers
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar, Protocol

import numpy as np
from numpy.typing import NDArray

from ..errors import SolverError
from ..qp.assembly import QP
from ..qp.residuals import Multipliers, dual_checks, dual_residual, duality_gap, primal_residual
from ..qp.rows import copy_replace, entry_columns, row_counts

__all__ = ["RESIDUAL_TOL", "ReplanSession", "SettingsSpec", "Solution", "Status", "as_settings",
           "check_settings", "finish"]

#: A solver answer counts as optimal only if formqp's own primal residual, dual
#: residual and duality gap are below this (relative, see :mod:`formqp.qp.residuals`).
RESIDUAL_TOL = 1e-6


class Status(enum.Enum):
    """Outcome of a solve, mapped from each solver's own codes."""

    OPTIMAL = "optimal"
    INACCURATE = "inaccurate"  # the solver stopped, but formqp's residual check failed
    PRIMAL_INFEASIBLE = "primal_infeasible"
    DUAL_INFEASIBLE = "dual_infeasible"
    MAX_ITERATIONS = "max_iterations"
    TIME_LIMIT = "time_limit"
    NUMERICAL_ERROR = "numerical_error"
    UNSOLVED = "unsolved"


@dataclass(frozen=True, eq=False)
class Solution:
    """A backend's answer to a :class:`~formqp.qp.assembly.QP`; it judges itself from the data it
    keeps (:meth:`primal_residual`, :meth:`dual_residual`, :meth:`duality_gap`,
    :meth:`is_optimal`), all computed by :mod:`formqp.qp.residuals`.

    Attributes
    ----------
    solver : str
        Backend that ran (``"clarabel"``, ``"piqp"``, ``"cvxpy/CLARABEL"``, ...).
    status : Status
        OPTIMAL only when the solver reported success *and* :meth:`is_optimal` holds
        at :data:`RESIDUAL_TOL`.
    native_status : str
        The solver's own status, verbatim.
    x : ndarray, shape (n,), or None
        The QP vector (None when the solver gave no point).
    objective : float
        ½ xᵀPx + qᵀx computed by formqp (nan without x).
    iterations : int
    setup_time, solve_time : float
        Seconds, as measured around the backend's setup and solve calls.
    approximation : str or None
        How cones were handled when the backend has none (then the polygon rows are
        what is judged).
    infeasible : tuple of str
        Constraints named by an infeasibility certificate.
    settings : dict
        The settings the backend ran with (defaults plus user overrides).
    qp : QP or None
        The problem ``x`` answers (None for the closed form).
    solved, solved_x, multipliers : QP, ndarray, Multipliers, or None
        The problem in the variables the backend solved (well scaled), its point and
        the solver's multipliers there; None where the backend exposes none.
    scale : ndarray or None
        The scale of each unknown of ``solved_x`` (``x = offset + scale * solved_x``,
        the offset being the start centroid): ``scale * solved_x`` is the motion
        relative to the start to full precision, even where ``x``'s map-sized
        coordinates keep few digits of it.
    fallback : str or None
        With ``solver="auto"``: why the backend picked first did not give this answer
        and another one did (``"piqp: max_iterations (PIQP_MAX_ITER_REACHED)"``);
        None when the first pick answered.
    """

    solver: str
    status: Status
    native_status: str
    x: NDArray[np.float64] | None
    objective: float
    iterations: int
    setup_time: float
    solve_time: float
    approximation: str | None = None
    infeasible: tuple[str, ...] = ()
    settings: Mapping[str, Any] = field(default_factory=dict)
    qp: QP | None = field(default=None, repr=False)
    solved: QP | None = field(default=None, repr=False)
    solved_x: NDArray[np.float64] | None = field(default=None, repr=False)
    multipliers: Multipliers | None = field(default=None, repr=False)
    scale: NDArray[np.float64] | None = field(default=None, repr=False)
    fallback: str | None = None

    @property
    def ok(self) -> bool:
        return self.status is Status.OPTIMAL

    def __repr__(self) -> str:
        # The QP vector and the settings stay out: they are long, and attributes.
        n = "no x" if self.x is None else f"x: {self.x.size} values"
        extra = f", approximation={self.approximation!r}" if self.approximation else ""
        extra += f", fallback={self.fallback!r}" if self.fallback else ""
        return (f"Solution(solver={self.solver!r}, status={self.status.value}, "
                f"objective={self.objective:.10g}, iterations={self.iterations}, "
                f"solve_time={self.solve_time * 1e3:.3g} ms, "
                f"primal_residual={_fmt(self.primal_residual())}{extra}, {n})")

    def primal_residual(self) -> float | None:
        """Largest violation of a row or cone in its own units, relative (see
        :func:`formqp.qp.residuals.primal_residual`); None without a point or problem."""
        if self.x is None or self.qp is None:
            return None
        return primal_residual(self.qp, self.x, polygon=self.approximation is not None)

    def dual_residual(self) -> float | None:
        """Relative stationarity error from the solver's multipliers; None without them."""
        if self.solved is None or self.solved_x is None or self.multipliers is None:
            return None
        return dual_residual(self.solved, self.solved_x, self.multipliers)

    def duality_gap(self) -> float | None:
        """Relative duality gap from the solver's multipliers; None without them."""
        if self.solved is None or self.solved_x is None or self.multipliers is None:
            return None
        return duality_gap(self.solved, self.solved_x, self.multipliers)

    def row_multipliers(self) -> NDArray[np.float64] | None:
        """The multipliers of the rows of :attr:`qp`, in its own units (``Pz + q + Aᵀy``
        and the cones' terms vanish at the optimum; positive on an active upper
        bound), from the solver's multipliers of :attr:`solved`; None without them or
        when the backend solved another set of unknowns (a lifted form)."""
        if self.qp is None or self.solved is None or self.multipliers is None \
                or self.solved.n != self.qp.n:
            return None
        m = self.qp.A.shape[0]
        y = self.multipliers.rows[:m]
        r = self.solved.row_scale
        return y / ((1.0 if r is None else r[:m]) * self.solved.objective_scale)

    def is_optimal(self, tol: float = RESIDUAL_TOL) -> bool:
        """Whether the point passes formqp's residuals at ``tol``: primal, and dual
        residual and gap where the backend gives multipliers."""
        primal = self.primal_residual()
        if primal is None or not primal <= tol:
            return False
        if self.solved is None or self.solved_x is None or self.multipliers is None:
            return True
        dual, gap = dual_checks(self.solved, self.solved_x, self.multipliers)
        return dual <= tol and gap <= tol


class ReplanSession(Protocol):
    """What a backend's ``Session`` class is: built once on a scaled template QP
    (:meth:`QP.scaled` with a fixed length and ``lifted=``:attr:`lifted`), it re-solves
    QPs that share the template's matrices (:meth:`QP.with_vectors`) and returns
    Solutions judged as the backend's ``solve`` judges a cold one."""

    #: The scaled form the session solves (with the cost factor or without).
    lifted: ClassVar[bool]
    #: Whether :meth:`solve` uses ``warm`` (else the caller need not compute one).
    warm_start: ClassVar[bool]

    def __init__(self, template: QP, **settings: Any) -> None: ...

    def solve(self, qp: QP, sqp: QP, offset: NDArray[np.float64], scale: NDArray[np.float64],
              warm: NDArray[np.float64] | None = None) -> Solution:
        """Solve ``qp`` through its scaled form ``sqp`` (``z = offset + scale * ẑ``);
        ``warm`` is a starting ẑ for backends that use one."""
        ...


def _fmt(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.2g}"


#: What each kind of setting accepts, for the messages.
_KINDS = {
    "bool": "true or false",
    "flag": "true or false (or 0/1)",
    "count": "an integer from 0 to 2147483647",
    "real": "a number",
    "text": "a string",
}
# Integer settings are unsigned 32-bit in the native solvers.
_COUNT_MAX = 2**31 - 1


@dataclass(frozen=True)
class SettingsSpec:
    """The settings a backend accepts: name -> kind (``"bool"``, ``"flag"``, ``"count"``,
    ``"real"``, ``"text"`` or ``"any"``), and an optional ``probe`` that tries a complete
    set on the native solver before the solve and returns its complaint (or None)."""

    kinds: Mapping[str, str]
    probe: Callable[[dict[str, Any]], str | None] | None = None

    def __iter__(self) -> Any:
        return iter(self.kinds)

    def __contains__(self, name: object) -> bool:
        return name in self.kinds


def _kind_of(value: Any) -> str:
    """The kind of a native default value."""
    if isinstance(value, bool):
        return "bool"
    if isinstance(value, int):
        return "count"
    if isinstance(value, float):
        return "real"
    if isinstance(value, str):
        return "text"
    return "any"


def kinds_of(defaults: object, flags: frozenset[str] = frozenset()) -> dict[str, str]:
    """The kinds of a native settings object's public attributes (``flags``: integer
    attributes that are switches)."""
    out = {}
    for name in dir(defaults):
        if name.startswith("_"):
            continue
        value = getattr(defaults, name)
        if callable(value):
            continue
        out[name] = "flag" if name in flags else _kind_of(value)
    return out


def as_settings(backend: str, given: Any) -> dict[str, Any]:
    """``given`` (None or a mapping of setting names) as a dict; anything else is a
    :class:`SolverError` that says what to pass."""
    if given is None:
        return {}
    if not isinstance(given, Mapping):
        raise SolverError(f"{backend}: settings: expected a mapping of setting names to values, "
                          f"e.g. {{'max_iter': 200}}, got {given!r}")
    bad = [k for k in given if not isinstance(k, str)]
    if bad:
        raise SolverError(f"{backend}: settings: names must be strings, got {bad[0]!r}")
    return dict(given)


def _check_value(backend: str, name: str, kind: str, value: Any) -> None:
    ok = True
    if kind == "bool":
        ok = isinstance(value, bool)
    elif kind == "flag":
        ok = isinstance(value, bool) or (isinstance(value, numbers.Integral)
                                         and int(value) in (0, 1))
    elif kind == "count":
        ok = (isinstance(value, numbers.Integral) and not isinstance(value, bool)
              and 0 <= int(value) <= _COUNT_MAX)
    elif kind == "real":
        ok = (isinstance(value, numbers.Real) and not isinstance(value, bool)
              and not math.isnan(float(value)))
    elif kind == "text":
        ok = isinstance(value, str)
    if not ok:
        raise SolverError(f"{backend}: setting {name!r}: expected {_KINDS[kind]}, got {value!r}")


def check_settings(backend: str, given: Mapping[str, Any] | None,
                   defaults: Mapping[str, Any], valid: set[str] | SettingsSpec
                   ) -> dict[str, Any]:
    """Defaults updated with ``given``, checked before any solve: an unknown name (with
    the closest valid one), a value of the wrong type or range, or a set the native
    solver refuses, is a :class:`SolverError` naming the setting."""
    given = as_settings(backend, given)
    names = sorted(valid)
    for name in sorted(given):
        if name not in valid:
            close = difflib.get_close_matches(name, names, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise SolverError(f"{backend}: unknown setting {name!r}{hint} (valid settings: "
                              f"{', '.join(names)})")
    if isinstance(valid, SettingsSpec):
        for name, value in given.items():
            _check_value(backend, name, valid.kinds[name], value)
    options = {**defaults, **given}
    if given and isinstance(valid, SettingsSpec) and valid.probe is not None:
        complaint = valid.probe(options)
        if complaint:
            raise SolverError(f"{backend}: the settings are refused: {complaint}")
    return options


def finish(solution: Solution, solver_ok: bool) -> Solution:
    """``solution`` with formqp's verdict: a point the solver called a success is
    OPTIMAL only if :meth:`Solution.is_optimal`, else INACCURATE; the objective is
    computed here from ``x``."""
    x, qp = solution.x, solution.qp
    objective = qp.objective(x) if x is not None and qp is not None else float("nan")
    status = solution.status
    if solver_ok and x is not None:
        status = Status.OPTIMAL if solution.is_optimal() else Status.INACCURATE
    return copy_replace(solution, status=status, objective=objective)


def all_finite(*arrays: NDArray[np.float64]) -> bool:
    """Whether every entry of ``arrays`` is finite, in one sum each: a sum is finite only
    if every term is (it overflows only for a point too large to mean anything)."""
    return math.isfinite(float(sum(float(a.sum()) for a in arrays)))


def pin_fixed(qp: QP, x: NDArray[np.float64]) -> None:
    """Set the unknowns that an equality row fixes alone (the start and goal poses) to
    their value, in place. An interior point meets equalities to its tolerance (about
    1e-10 to 1e-13 here); these values are data, and a plan should start and end
    exactly where it was told."""
    A = qp.A
    fixed = (row_counts(A) == 1) & (qp.l == qp.u)
    col = entry_columns(A)
    on = fixed[A.indices] & (A.data != 0.0)
    x[col[on]] = qp.u[A.indices[on]] / A.data[on]


def certificate_owners(qp: QP, owners: NDArray[np.int64], certificate: NDArray | None) -> tuple[
        str, ...]:
    """Labels of the constraints whose rows carry weight in an infeasibility certificate."""
    if certificate is None or not np.all(np.isfinite(certificate)) or not certificate.size:
        return ()
    weight = np.abs(certificate)
    top = weight.max()
    if top == 0.0:
        return ()
    hit = np.unique(owners[(weight > 1e-6 * top) & (owners >= 0)])
    return tuple(qp.labels[i] for i in hit)
