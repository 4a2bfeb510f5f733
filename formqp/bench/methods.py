"""The methods of the comparison: one registry entry per way of solving a case.

Every QP backend (PIQP, Clarabel, OSQP, each cvxpy solver), the closed form and the full
2N-state problem by CasADi/IPOPT is a :class:`Method` that declares its settings
per tier, the name of its native time limit, what "default" means for it, which
cases it applies to, and how it solves one. The runner and the report ask these
entries; neither knows a method by its name.
"""

from __future__ import annotations

import importlib
import math
import time
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import FormqpError
from ..planner import closed_form
from ..recovery.plan import Plan
from ..solvers import REGISTRY, available_solvers, get_solver
from ..solvers.base import Solution, Status
from .config import IPOPT_MAX_AGENTS
from .residuals import full_problem_residual, qp_residuals
from .rows import Prepared, assemble_case, judge, new_row, pack, plan_fields

__all__ = [
    "CLOSED_FORM",
    "FULL_PROBLEM",
    "REFERENCE_BACKEND",
    "SETTINGS",
    "Method",
    "available_methods",
    "select_methods",
    "skipped_parts",
]

#: The name of the analytic solution's entry.
CLOSED_FORM = "closed-form"
#: The name of the full 2N-state problem's entry (CasADi/IPOPT).
FULL_PROBLEM = "ipopt"
#: The backend whose end-to-end time the report draws against the full problem.
REFERENCE_BACKEND = "clarabel"

#: Each method's settings per tier, in the solver's own names, and the name of its
#: native time limit (seconds). "default" is what formqp ships (the backend's
#: DEFAULTS, or the solver's own defaults behind cvxpy); "high" asks for 1e-8.
# Clarabel and OSQP take the same native names whether called directly or through
# cvxpy: one entry each serves both.
_CLARABEL: dict[str, Any] = {
    "default": {}, "high": {"tol_gap_abs": 1e-8, "tol_gap_rel": 1e-8, "tol_feas": 1e-8},
    "time_limit": "time_limit"}
_OSQP: dict[str, Any] = {"default": {}, "high": {"eps_abs": 1e-8, "eps_rel": 1e-8},
                         "time_limit": "time_limit"}
# PIQP has no time limit of its own: a solve is judged against the limit after it
# returns, and one that ran over fails, charged the limit (its iterations are bounded
# by max_iter). Its own defaults are already 1e-8 absolute and 1e-9 relative; the
# high tier asks for 1e-8 on every criterion, as for the others.
_PIQP: dict[str, Any] = {"default": {}, "high": {
    "eps_abs": 1e-8, "eps_rel": 1e-8, "eps_duality_gap_abs": 1e-8,
    "eps_duality_gap_rel": 1e-8}}
SETTINGS: dict[str, dict[str, Any]] = {
    "piqp": _PIQP,
    "clarabel": _CLARABEL,
    "osqp": _OSQP,
    "cvxpy/CLARABEL": _CLARABEL,
    "cvxpy/OSQP": _OSQP,
    # cvxpy hands PIQP's names through; the duality-gap ones are left at cvxpy's.
    "cvxpy/PIQP": {"default": {}, "high": {"eps_abs": 1e-8, "eps_rel": 1e-8}},
    "cvxpy/SCS": {"default": {}, "high": {"eps_abs": 1e-8, "eps_rel": 1e-8},
                  "time_limit": "time_limit_secs"},
    FULL_PROBLEM: {"default": {}, "high": {"tol": 1e-8}, "time_limit": "max_wall_time"},
    CLOSED_FORM: {"default": {}},
}

Solve = Callable[["Prepared", "Method", str, int, float], dict[str, Any]]


@dataclass(frozen=True)
class Method:
    """A way of solving the comparison's cases.

    Attributes
    ----------
    name : str
        The report's name (``"clarabel"``, ``"cvxpy/SCS"``, ``"closed-form"``...).
    solve : callable
        ``solve(prep, method, tier, repeat, time_limit) -> row`` (a row of
        :data:`formqp.bench.config.CSV_COLUMNS`); it never raises for a failed solve.
    tiers : mapping
        Tier name -> settings in the solver's own names.
    time_limit : str or None
        The native setting that takes the time limit (seconds); None if there is none.
    defaults : str
        What the default tier means, for the report.
    applies : callable or None
        ``applies(prep) -> bool``: whether the method takes part in a case; None for
        every case.
    backend : str or None
        The formqp backend a QP method calls, and ``extra`` its fixed settings.
    """

    name: str
    solve: Solve
    tiers: Mapping[str, Mapping[str, Any]]
    time_limit: str | None
    defaults: str
    applies: Callable[[Prepared], bool] | None = None
    backend: str | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)

    @property
    def partial(self) -> bool:
        """Whether the method takes part in some cases only."""
        return self.applies is not None

    def takes(self, prep: Prepared) -> bool:
        """Whether the method takes part in ``prep``'s case."""
        return self.applies is None or self.applies(prep)

    def run(self, prep: Prepared, tier: str, repeat: int, time_limit: float
            ) -> dict[str, Any]:
        """One solve of ``prep``'s case in ``tier``: its result row."""
        return self.solve(prep, self, tier, repeat, time_limit)

    def options(self, tier: str, time_limit: float | None = None) -> dict[str, Any]:
        """The method's settings in ``tier``, with the time limit under its native name."""
        options = {**self.extra, **self.tiers.get(tier, {})}
        if time_limit is not None and self.time_limit is not None:
            options[self.time_limit] = time_limit
        return options


def _show(settings: Mapping[str, Any]) -> str:
    shown = {k: v for k, v in settings.items() if k != "verbose"}
    return ", ".join(f"`{k}={v!r}`" for k, v in shown.items()) or "the solver's own defaults"


def _piqp_defaults() -> str:
    """PIQP's own defaults of the settings the high tier names, read from PIQP."""
    import piqp

    own = piqp.SparseSolver().settings
    names = [*_PIQP["high"], "max_iter"]
    return "PIQP's own: " + _show({k: getattr(own, k) for k in names})


def _defaults(backend: str) -> str:
    """What the default tier means for a method on formqp backend ``backend``."""
    if backend == "cvxpy":
        return "cvxpy's / the solver's own defaults"
    if backend == "clarabel":
        from ..solvers import clarabel_backend

        return _show(clarabel_backend.NATIVE_DEFAULTS)
    if backend == "osqp":
        from ..solvers import osqp_backend

        return "formqp's: " + _show(osqp_backend.DEFAULTS)
    if backend == "piqp":
        return _piqp_defaults()
    return "the backend's defaults"


def _qp_method(name: str, backend: str, extra: Mapping[str, Any] | None = None) -> Method:
    entry = SETTINGS.get(name, {"default": {}, "high": {}})
    defaults = _defaults(backend)
    return Method(name=name, solve=_solve_qp,
                  tiers={k: v for k, v in entry.items() if k != "time_limit"},
                  time_limit=entry.get("time_limit"), defaults=defaults, backend=backend,
                  extra=dict(extra or {}))


def _unconstrained_small(prep: Prepared) -> bool:
    c = prep.case
    return (not c.constraints and 2 <= c.n_agents <= IPOPT_MAX_AGENTS
            and prep.formation.inertia > 0.0)


def _closed_form_applies(prep: Prepared) -> bool:
    return prep.closed_form is not None


def available_methods() -> list[Method]:
    """Every method installed here, in report order: the QP backends, the closed form,
    then the full problem if CasADi is installed."""
    methods: list[Method] = []
    installed = available_solvers()
    # The native backends in registry (auto's) order; a modelling backend (cvxpy) is
    # one method per solver it offers, below.
    for name in installed:
        if not hasattr(importlib.import_module(REGISTRY[name][0]), "SUBSOLVER_SETTING"):
            methods.append(_qp_method(name, name))
    if "cvxpy" in installed:
        from ..solvers.cvxpy_backend import qp_solvers

        methods += [_qp_method(f"cvxpy/{s}", "cvxpy", {"solver": s}) for s in qp_solvers()]
    methods.append(Method(name=CLOSED_FORM, solve=_solve_closed_form, tiers=SETTINGS[CLOSED_FORM],
                          time_limit=None, defaults="analytic: no settings",
                          applies=_closed_form_applies))
    try:
        import casadi  # noqa: F401
    except ImportError:
        pass
    else:
        entry = SETTINGS[FULL_PROBLEM]
        methods.append(Method(
            name=FULL_PROBLEM, solve=_solve_full_problem,
            tiers={k: v for k, v in entry.items() if k != "time_limit"},
            time_limit=entry["time_limit"],
            defaults="formqp.bench.baselines.full_problem's: `tol=1e-10`",
            applies=_unconstrained_small))
    return methods


def skipped_parts() -> list[str]:
    """What the comparison leaves out because an optional package is missing, each with
    the pip line that adds it."""
    missing = []
    if "cvxpy" not in available_solvers():
        missing.append('skipped the cvxpy solvers (cvxpy/CLARABEL, cvxpy/OSQP, ...): cvxpy is '
                       'not installed; pip install "formqp[cvxpy]"')
    try:
        import casadi  # noqa: F401
    except ImportError:
        missing.append('skipped IPOPT (the full-problem section and the obstacle baseline): '
                       'casadi is not installed; pip install "formqp[baseline]"')
    return missing


def select_methods(text: str | None) -> list[Method]:
    """The methods named in a comma-separated list (``cvxpy`` means all cvxpy solvers).

    Raises
    ------
    FormqpError
        A name that is unknown or not installed.
    """
    methods = available_methods()
    if not text:
        return methods
    chosen: list[Method] = []
    for raw in (t.strip() for t in text.split(",") if t.strip()):
        key = raw.lower()
        hit = [m for m in methods if m.name.lower() == key
               or (key == "cvxpy" and m.backend == "cvxpy")]
        if not hit:
            raise FormqpError(f"--solvers: unknown or not installed: {raw!r} "
                              f"(available: {', '.join(m.name for m in methods)})")
        chosen += [m for m in hit if m not in chosen]
    return chosen


# ---------------------------------------------------------------------------
# How each kind of method solves a case


def _failed(row: dict[str, Any], exc: Exception, elapsed: float, wall: float) -> dict[str, Any]:
    row.update(status="error", native_status=f"{type(exc).__name__}: {exc}"[:200],
               total_time=elapsed, wall_time=wall)
    judge(row, solver_ok=False)
    return row


def _solve_qp(prep: Prepared, method: Method, tier: str, repeat: int,
              time_limit: float) -> dict[str, Any]:
    row = new_row(prep, method.name, tier, repeat, time_limit)
    # Built again for every solve, so that the end-to-end time is measured each time.
    _, qp, assemble_time = assemble_case(prep.case)
    assert method.backend is not None
    settings = method.options(tier, time_limit)
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            sol = get_solver(method.backend)(qp, **settings)
    except Exception as exc:  # any failure of the solver is a result, never a crash
        elapsed = time.perf_counter() - t0
        return _failed(row, exc, elapsed, assemble_time + elapsed)
    wall = assemble_time + time.perf_counter() - t0
    # A backend without cones solved the polygon rows: count and judge those.
    polygon = sol.approximation is not None
    row.update(status=sol.status.value, native_status=sol.native_status,
               setup_time=sol.setup_time, solve_time=sol.solve_time,
               total_time=sol.setup_time + sol.solve_time, iterations=sol.iterations,
               approximation=sol.approximation or "")
    if polygon:
        row["n_constraints"] = prep.polygon_rows
    if sol.x is not None and np.all(np.isfinite(sol.x)):
        t1 = time.perf_counter()
        plan = _plan(prep, sol)
        _ = plan.positions  # recovery is part of the end-to-end time, checks are not
        row["wall_time"] = wall + time.perf_counter() - t1
        row["primal_residual"], row["dual_residual"], row["duality_gap"] = qp_residuals(
            qp, sol.x, polygon)
        plan_fields(row, prep, plan)
    else:
        row["wall_time"] = wall
    if prep.infeasible:
        solver_ok = sol.status is Status.PRIMAL_INFEASIBLE
        row.update(primal_residual=math.nan, dual_residual=math.nan, duality_gap=math.nan)
    else:
        solver_ok = sol.status is Status.OPTIMAL
    judge(row, solver_ok)
    return row


def _plan(prep: Prepared, sol: Solution) -> Plan:
    assert sol.x is not None
    centroid, heading = prep.qp.unpack(sol.x)
    problem = prep.qp.problem
    return Plan(formation=prep.formation, times=problem.times, centroid=centroid,
                heading=heading, solution=sol, constraints=problem.constraints)


def _solve_closed_form(prep: Prepared, method: Method, tier: str, repeat: int,
                       time_limit: float) -> dict[str, Any]:
    row = new_row(prep, method.name, tier, repeat, time_limit)
    c = prep.case
    t0 = time.perf_counter()
    plan = closed_form(c.start, c.goal, c.duration, c.steps, c.weights, c.winding)
    _ = plan.positions
    elapsed = time.perf_counter() - t0
    row.update(status=Status.OPTIMAL.value, native_status="analytic", setup_time=0.0,
               solve_time=elapsed, total_time=elapsed, wall_time=elapsed)
    z = pack(prep.qp, plan.centroid, plan.heading)
    row["primal_residual"], row["dual_residual"], row["duality_gap"] = qp_residuals(
        prep.qp, z, polygon=False)
    plan_fields(row, prep, Plan(formation=plan.formation, times=plan.times,
                                centroid=plan.centroid, heading=plan.heading,
                                solution=plan.solution, constraints=c.constraints))
    judge(row, solver_ok=True)
    return row


def _solve_full_problem(prep: Prepared, method: Method, tier: str, repeat: int,
                        time_limit: float) -> dict[str, Any]:
    from .baselines.full_problem import solve_full

    c = prep.case
    row = new_row(prep, method.name, tier, repeat, time_limit)
    n = c.n_agents
    row["n_variables"] = 2 * n * (c.steps + 1)
    t0 = time.perf_counter()
    try:
        fs = solve_full(c.start, c.goal, c.duration, c.steps, c.weights,
                        initial="rigid" if c.winding else "linear", winding=c.winding,
                        ipopt_options=method.options(tier, time_limit))
    except Exception as exc:  # a crash of the baseline is a failed row
        elapsed = time.perf_counter() - t0
        return _failed(row, exc, elapsed, elapsed)
    wall = time.perf_counter() - t0
    ok = fs.success
    row.update(status=Status.OPTIMAL.value if ok else "failed", native_status=fs.status,
               setup_time=fs.setup_time, solve_time=fs.solve_time, total_time=fs.total_time,
               wall_time=wall, iterations=fs.iterations, n_variables=fs.n_variables,
               n_constraints=fs.n_constraints, cost=fs.cost,
               primal_residual=full_problem_residual(c.start, c.goal, fs.positions, fs.edges),
               distance_error=fs.distance_error, max_violation=0.0,
               goal_error=float(np.linalg.norm(fs.positions[-1] - c.goal, axis=1).max()),
               approximation="chords between nodes (O(h²) below the arc cost)")
    if math.isfinite(prep.reference_cost):
        row["rel_cost_error"] = abs(fs.cost - prep.reference_cost) / max(
            1.0, abs(prep.reference_cost))
    judge(row, solver_ok=ok)
    return row
