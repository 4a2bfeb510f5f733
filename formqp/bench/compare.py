"""Solver comparison report (``formqp compare``).

Every case (a shipped scenario or a member of a generated family) is posed once
as the reduced QP and then solved by every backend, in two tolerance tiers and
for a number of repeats. Each answer is judged by formqp itself, from the QP and
the solution vector alone: primal residual, a dual residual and a
complementarity gap from least-squares multipliers (:func:`optimality_residuals`),
and the cost against a reference (the closed form where no constraint binds,
else a Clarabel solve at 1e-10). The unconstrained cases with up to
:data:`IPOPT_MAX_AGENTS` agents are also solved as the full 2N-state problem by
CasADi/IPOPT (:func:`formqp.baseline.solve_full`).

A failure, an error or a timeout is a row like any other, charged the time
limit. Results go to ``results.csv``; scenarios with regions, corridors or
obstacles are planned by :mod:`formqp.obstacle_compare` into ``obstacles.csv``;
:mod:`formqp.report` turns both into ``report.md`` and ``report.html``.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
import time
import warnings
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import NDArray

from ..errors import FormqpError
from ..geometry import rotation_matrix
from ..model.constraints import (
    CentroidBox,
    CentroidSpeed,
    Constraint,
    TurnRate,
)
from ..model.formation import Formation, make_formation
from ..model.problem import reduced_problem
from ..planner import closed_form
from ..qp.assembly import QP, assemble
from ..recovery.plan import Plan
from ..solvers import RESIDUAL_TOL, available_solvers, get_solver
from ..solvers.base import Solution, Status

__all__ = [
    "CSV_COLUMNS",
    "IPOPT_MAX_AGENTS",
    "SOLVER_SETTINGS",
    "TIER_TOLERANCE",
    "Case",
    "add_parser",
    "generated_cases",
    "library_cases",
    "main",
    "optimality_residuals",
    "run",
    "run_comparison",
]

#: Each solver's settings per tier, in the solver's own names, and the name of its
#: native time limit (seconds). "default" is what formqp ships (the backend's
#: DEFAULTS, or the solver's own defaults behind cvxpy); "high" asks for 1e-8.
# Clarabel and OSQP take the same native names whether called directly or through
# cvxpy: one entry each serves both.
_CLARABEL = {"default": {}, "high": {"tol_gap_abs": 1e-8, "tol_gap_rel": 1e-8, "tol_feas": 1e-8},
             "time_limit": "time_limit"}
_OSQP = {"default": {}, "high": {"eps_abs": 1e-8, "eps_rel": 1e-8}, "time_limit": "time_limit"}
SOLVER_SETTINGS: dict[str, dict[str, Any]] = {
    "clarabel": _CLARABEL,
    "osqp": _OSQP,
    "cvxpy/CLARABEL": _CLARABEL,
    "cvxpy/OSQP": _OSQP,
    # PIQP has no time limit of its own.
    "cvxpy/PIQP": {"default": {}, "high": {"eps_abs": 1e-8, "eps_rel": 1e-8}},
    "cvxpy/SCS": {
        "default": {},
        "high": {"eps_abs": 1e-8, "eps_rel": 1e-8},
        "time_limit": "time_limit_secs",
    },
    "ipopt": {
        "default": {},
        "high": {"tol": 1e-8},
        "time_limit": "max_wall_time",
    },
}

#: The residual tolerance (relative, see :func:`optimality_residuals`) a solve must
#: meet to count as a success in each tier; "default" is formqp's own check.
TIER_TOLERANCE: dict[str, float] = {"default": RESIDUAL_TOL, "high": 1e-8}

#: The full 2N-state problem is solved by IPOPT only up to this many agents.
IPOPT_MAX_AGENTS = 100

#: Settings of the reference solve of a constrained case.
REFERENCE_SETTINGS: dict[str, Any] = {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10,
                                      "tol_feas": 1e-10, "max_iter": 500}

# Constraints within this slack (relative to the data scale, on top of the primal
# residual) may carry a multiplier; the complementarity gap charges any slack.
_ACTIVE_TOL = 1e-4
# Tikhonov weight (relative) that keeps JJᵀ invertible with redundant active rows.
_REGULARISATION = 1e-15
# The closed form is the reference when its primal residual is below this (relative).
_CLOSED_FORM_TOL = 1e-12

CSV_COLUMNS = (
    "scenario", "family", "N", "K", "n_variables", "n_constraints", "solver", "tier",
    "repeat", "status", "native_status", "success", "failure", "time_limit", "setup_time",
    "solve_time", "total_time", "charged_time", "wall_time", "iterations", "cost",
    "reference_cost", "reference_source", "rel_cost_error", "primal_residual",
    "dual_residual", "duality_gap", "residual_tol", "max_violation", "distance_error",
    "goal_error", "approximation",
)

DEFAULT_TIME_LIMIT = 10.0
QUICK_TIME_LIMIT = 1.0
DEFAULT_REPEATS = 3
_LIBRARY = Path(__file__).resolve().parents[2] / "scenarios"


# ---------------------------------------------------------------------------
# Cases


@dataclass(frozen=True, eq=False)
class Case:
    """One planning problem of the comparison.

    Attributes
    ----------
    name : str
    family : str
        ``"library"`` for scenario files, else the generated family (``"scale-K"``,
        ``"scale-N"``, ``"full-problem"``, ``"reference"``). Families other than the
        library are listed in increasing size.
    start, goal : ndarray, shape (N, 2)
    duration : float
    steps : int
    weights : ndarray or None
    winding : int
    constraints : tuple of Constraint
    """

    name: str
    family: str
    start: NDArray[np.float64]
    goal: NDArray[np.float64]
    duration: float
    steps: int
    weights: NDArray[np.float64] | None = None
    winding: int = 0
    constraints: tuple[Constraint, ...] = ()

    @property
    def n_agents(self) -> int:
        return int(self.start.shape[0])


def _disc(n: int, radius: float, seed: int) -> NDArray[np.float64]:
    """``n`` agents spread uniformly over a disc (a fixed seed keeps runs comparable)."""
    if n == 2:
        return np.array([[-0.5 * radius, 0.0], [0.5 * radius, 0.0]])
    rng = np.random.default_rng(seed)
    r = radius * np.sqrt(rng.uniform(0.0, 1.0, n))
    a = rng.uniform(0.0, 2.0 * np.pi, n)
    return np.stack([r * np.cos(a), r * np.sin(a)], axis=1)


def _moved(shape: NDArray, dx: float, dy: float, turn: float) -> tuple[NDArray, NDArray]:
    return shape.copy(), shape @ rotation_matrix(turn).T + np.array([dx, dy])


def _crossing(name: str, family: str, n: int, steps: int) -> Case:
    """A formation crosses 10 m × 4 m in 10 s and turns 90°, with three binding
    constraints of different kinds: a box (rows), a speed zone (cones) and a late
    turn (rows)."""
    start, goal = _moved(_disc(n, 1.0, seed=n), 10.0, 4.0, 0.5 * np.pi)
    cons = (CentroidBox(upper=(math.inf, 1.0), end=5.0),
            CentroidSpeed(0.6, start=3.0, end=6.0),
            TurnRate(0.05, end=4.0))
    return Case(name=name, family=family, start=start, goal=goal, duration=10.0, steps=steps,
                constraints=cons)


def _example1() -> Case:
    """Example 1 of the paper: J = 0.635526 in closed form."""
    return Case(name="paper-example-1", family="reference",
                start=np.array([[0.0, 0.0], [0.0, 1.0]]),
                goal=np.array([[0.5, 0.0], [1.0, math.sqrt(3.0) / 2.0]]),
                duration=1.0, steps=100)


def generated_cases(quick: bool = False) -> list[Case]:
    """The families generated in code.

    ``scale-K``: 9 agents, the crossing of :func:`_crossing`, K = 10 … 10 000.
    ``scale-N``: the same crossing at K = 100 with N = 2 … 10 000 agents.
    ``full-problem``: unconstrained rigid motions, K = 50, N = 2 … 100, for the
    comparison with the unreduced problem. ``reference``: the paper's example 1.
    ``quick`` keeps the small members only.
    """
    ks = (10, 100) if quick else (10, 30, 100, 300, 1000, 3000, 10_000)
    ns = (2, 1000) if quick else (2, 10, 100, 1000, 10_000)
    full = (2, 10) if quick else (2, 3, 5, 10, 20, 50, 100)
    cases = [_example1()]
    cases += [_crossing(f"crossing-K{k}", "scale-K", 9, k) for k in ks]
    cases += [_crossing(f"crossing-N{n}", "scale-N", n, 100) for n in ns]
    for n in full:
        start, goal = _moved(_disc(n, 1.0, seed=100 + n), 2.0, 1.0, 1.2)
        cases.append(Case(name=f"rigid-N{n}", family="full-problem", start=start, goal=goal,
                          duration=1.0, steps=50))
    return cases


def _scenario_files(paths: Sequence[Path]) -> list[Path]:
    files: list[Path] = []
    for p in paths:
        if p.is_dir():
            files += sorted(p.glob("*.toml"))
        elif p.is_file():
            files.append(p)
        else:
            raise FormqpError(f"{p}: no such file or folder")
    return files


def library_cases(paths: Sequence[Path]) -> tuple[list[Case], list[tuple[str, str]],
                                                 list[tuple[str, str]]]:
    """Cases from scenario files; ``(file, reason)`` for the scenarios left out, and for
    the files that could not be read.

    Scenarios with regions, corridors or obstacles are left out: they are solved
    by sequential convex programming, not as one QP, and compared on their own
    (:mod:`formqp.obstacle_compare`).
    """
    from ..errors import ScenarioError
    from ..io.scenario import load_scenario

    cases: list[Case] = []
    left_out: list[tuple[str, str]] = []
    broken: list[tuple[str, str]] = []
    for path in _scenario_files(paths):
        try:
            s = load_scenario(path)
        except ScenarioError as exc:
            broken.append((str(path), str(exc)))
            continue
        qp_kinds = tuple(c for c in s.constraints if type(c).__module__ == Constraint.__module__)
        if len(qp_kinds) != len(s.constraints) or getattr(s, "body", None) is not None:
            left_out.append((s.name, "regions, corridors or obstacles: sequential convex "
                                     "programming, not a single QP"))
            continue
        cases.append(Case(name=s.name, family="library", start=s.start, goal=s.goal,
                          duration=s.duration, steps=s.steps, weights=s.weights,
                          winding=s.winding, constraints=s.constraints))
    return cases, left_out, broken


# ---------------------------------------------------------------------------
# Residuals


def optimality_residuals(P: sp.spmatrix, q: NDArray, A: sp.spmatrix, lower: NDArray,
                         upper: NDArray, z: NDArray, scale: float,
                         G: sp.spmatrix | None = None, g: NDArray | None = None,
                         H: sp.spmatrix | None = None, eta: NDArray | None = None
                         ) -> tuple[float, float, float]:
    r"""Relative primal residual, dual residual and complementarity gap of ``z``.

    Computed from the problem data and ``z`` alone, without the solver's multipliers:
    the constraints nearly active at ``z`` (slack within ``1e-4·scale`` plus the
    primal residual) get multipliers ``y`` that minimise the squared relative
    stationarity error ``‖Pz + q + Jᵀy‖`` plus the squared relative complementarity
    error, with ``y >= 0`` on inequalities (a multiplier that comes out negative is
    dropped and the rest solved again) and cone multipliers in the dual cone. The
    returned values are

    - primal: largest row or cone violation / ``scale``;
    - dual: ``‖Pz + q + Jᵀy‖∞ / max(1, ‖Pz + q‖∞)``;
    - gap: the complementarity ``Σ y_i |slack_i| + Σ_j |s_jᵀλ_j|`` over
      ``max(1, |½zᵀPz + qᵀz|)``, with ``s_j = (H_j z + η_j, G_j z + g_j)``.

    Since ``y`` is one admissible choice, dual and gap are upper bounds on what the
    best multipliers would give: a small value certifies near-optimality, a large
    one may overstate the error only where the active set is degenerate.

    Parameters
    ----------
    P, q, A, lower, upper
        The QP ``min ½zᵀPz + qᵀz`` s.t. ``lower <= Az <= upper``.
    z : ndarray
        The point to judge.
    scale : float
        Size of the data (:attr:`formqp.qp.QP.scale`).
    G, g, H, eta : optional
        Norm cones ``‖G_j z + g_j‖ <= H_j z + η_j`` (two rows of G per cone).
    """
    A = sp.csr_matrix(A)
    az = A @ z
    grad = P @ z + q
    objective = float(0.5 * z @ (P @ z) + q @ z)
    viol = float(np.maximum(lower - az, az - upper).max(initial=0.0))
    has_cones = eta is not None and eta.size > 0
    if has_cones:
        assert G is not None and g is not None and H is not None
        v = (G @ z + g).reshape(-1, 2)
        norm = np.linalg.norm(v, axis=1)
        t = H @ z + eta
        viol = max(viol, float(np.maximum(0.0, norm - t).max(initial=0.0)))
    primal = max(0.0, viol)
    active = _ACTIVE_TOL * scale + primal
    eq = np.isfinite(lower) & (lower == upper)
    up = ~eq & np.isfinite(upper) & (upper - az <= active)
    lo = ~eq & np.isfinite(lower) & (az - lower <= active)
    blocks: list[sp.spmatrix] = [A[eq], A[up], -A[lo]]
    slacks = [np.zeros(int(eq.sum())), np.abs(upper[up] - az[up]), np.abs(az[lo] - lower[lo])]
    free_parts = [np.ones(int(eq.sum()), bool), np.zeros(int(up.sum() + lo.sum()), bool)]
    on = np.zeros(0, dtype=np.int64)
    if has_cones:
        assert G is not None and H is not None
        # A cone multiplier (λ0, λ1) with |λ1| <= λ0 is written λ1 = −μ v̂ + ν v̂⊥,
        # λ0 = √(μ² + ν²): μ >= 0 along the gradient of |v| − t, ν free. The gap
        # then charges a misaligned λ1 quadratically, as conic solvers' own gap does.
        on = np.flatnonzero((t - norm <= active) & (norm > 0.0))
        unit = v[on] / norm[on, None]
        cols = np.stack([2 * on, 2 * on + 1], 1).ravel()
        rows = np.repeat(np.arange(on.size), 2)
        along = sp.csr_matrix((unit.ravel(), (rows, cols)), shape=(on.size, G.shape[0]))
        perp = sp.csr_matrix((np.stack([-unit[:, 1], unit[:, 0]], 1).ravel(), (rows, cols)),
                             shape=(on.size, G.shape[0]))
        Hon = sp.csr_matrix(H)[on]
        blocks += [along @ G - Hon, -(perp @ G)]
        free_parts += [np.zeros(on.size, bool), np.ones(on.size, bool)]
    J = sp.vstack(blocks, format="csr")
    free = np.concatenate(free_parts)
    m = J.shape[0] - 2 * on.size
    row_slack = np.concatenate([*slacks, np.abs(t[on] - norm[on]) if on.size else [],
                                np.zeros(on.size)])
    # Weight on a slack row's multiplier, in the units of the relative dual residual.
    weight = row_slack * max(1.0, float(np.abs(grad).max(initial=0.0))) / max(
        1.0, abs(objective))
    y = _multipliers(J, grad, free, weight)
    residual = grad + J.T @ y
    gap = float(np.abs(y[:m]) @ row_slack[:m])
    if on.size:
        mu, nu = y[m:m + on.size], y[m + on.size:]
        lam0 = np.hypot(mu, nu)
        # The λ0 actually needed is √(μ² + ν²), not μ: charge the difference.
        residual -= Hon.T @ (lam0 - mu)
        gap += float(np.abs(t[on] * lam0 - norm[on] * mu).sum())
    dual = float(np.abs(residual).max(initial=0.0)) / max(
        1.0, float(np.abs(grad).max(initial=0.0)))
    gap /= max(1.0, abs(objective))
    return primal / scale, dual, gap


def _multipliers(J: sp.csr_matrix, grad: NDArray, free: NDArray[np.bool_],
                 weight: NDArray, rounds: int = 20) -> NDArray:
    """``y`` minimising ``‖grad + Jᵀy‖² + Σ (weight_i y_i)²`` with ``y >= 0`` where not
    ``free``: stationarity and complementarity (weight ∝ slack) at once, so that rows
    that are nearly but not quite active get a multiplier only where it pays."""
    y = np.zeros(J.shape[0])
    keep = np.ones(J.shape[0], dtype=bool)
    for _ in range(rounds):
        rows = np.flatnonzero(keep)
        if not rows.size:
            break
        Jk = J[rows]
        M = (Jk @ Jk.T + sp.diags(weight[rows] ** 2)).tocsc()
        b = -(Jk @ grad)
        delta = _REGULARISATION * max(1.0, float(M.diagonal().max(initial=0.0)))
        solve = spla.factorized((M + delta * sp.identity(rows.size, format="csc")).tocsc())
        yk = solve(b)
        # One step of iterative refinement recovers what the regularisation costs.
        yk += solve(b - M @ yk)
        negative = (yk < 0.0) & ~free[rows]
        y[:] = 0.0
        y[rows] = yk
        if not negative.any():
            break
        keep[rows[negative]] = False
    y[~free & (y < 0.0)] = 0.0
    return y


def _qp_residuals(qp: QP, z: NDArray, polygon: bool) -> tuple[float, float, float]:
    """Residuals of ``z`` on the problem the backend solved: with the inscribed
    polygons in place of the cones when it has no cones."""
    if polygon and qp.n_cones:
        A, lower, upper, _ = qp.polyhedral()
        return optimality_residuals(qp.P, qp.q, A, lower, upper, z, qp.scale)
    return optimality_residuals(qp.P, qp.q, qp.A, qp.l, qp.u, z, qp.scale,
                                qp.G, qp.g, qp.H, qp.eta)


# ---------------------------------------------------------------------------
# Running


@dataclass(eq=False)
class _Prepared:
    """What every solve of a case shares: the QP, its reference and the closed form."""

    case: Case
    formation: Formation
    qp: QP
    reference_cost: float
    reference_source: str
    infeasible: bool
    closed_form: Plan | None
    polygon_rows: int


def _pack(qp: QP, centroid: NDArray, heading: NDArray) -> NDArray:
    z = np.empty(qp.n)
    z[qp.index.centroid] = centroid
    z[qp.index.heading] = heading
    return z


def _assemble(case: Case) -> tuple[Formation, QP, float]:
    """Formation and QP of ``case``, and the seconds it took to build them."""
    t0 = time.perf_counter()
    formation = make_formation(case.start, case.goal, case.weights)
    qp = assemble(reduced_problem(formation, case.duration, case.steps, case.winding,
                                  case.constraints))
    return formation, qp, time.perf_counter() - t0


def _prepare(case: Case) -> _Prepared:
    formation, qp, _ = _assemble(case)
    cf = closed_form(case.start, case.goal, case.duration, case.steps, case.weights,
                     case.winding)
    z = _pack(qp, cf.centroid, cf.heading)
    applies = qp.primal_residual(z) <= _CLOSED_FORM_TOL * qp.scale
    infeasible = False
    if applies:
        reference, source = cf.cost, "closed form"
    else:
        reference, source, infeasible = _reference(qp)
    polygon_rows = qp.polyhedral()[0].shape[0] if qp.n_cones else qp.A.shape[0]
    return _Prepared(case=case, formation=formation, qp=qp,
                     reference_cost=reference, reference_source=source, infeasible=infeasible,
                     closed_form=cf if applies else None, polygon_rows=polygon_rows)


def _reference(qp: QP) -> tuple[float, str, bool]:
    """The tightest solve: Clarabel at 1e-10, then cvxpy's Clarabel model."""
    for backend, extra in (("clarabel", {}), ("cvxpy", {"solver": "CLARABEL"})):
        try:
            sol = get_solver(backend)(qp, **REFERENCE_SETTINGS, **extra)
        except FormqpError:
            continue
        if sol.status is Status.PRIMAL_INFEASIBLE:
            return math.nan, f"{sol.solver} (tol 1e-10): infeasible", True
        if sol.status is Status.OPTIMAL:
            return sol.objective, f"{sol.solver} (tol 1e-10)", False
    return math.nan, "none (no reference solve succeeded)", False


@dataclass(frozen=True)
class SolverSpec:
    """A solver of the comparison: its report name and how to call it."""

    name: str
    backend: str | None  # None for the closed form and IPOPT
    extra: dict[str, Any] = field(default_factory=dict)


def all_solvers() -> list[SolverSpec]:
    """Every solver installed here, in report order."""
    specs: list[SolverSpec] = []
    installed = available_solvers()
    for name in ("clarabel", "osqp"):
        if name in installed:
            specs.append(SolverSpec(name, name))
    if "cvxpy" in installed:
        from ..solvers.cvxpy_backend import qp_solvers

        specs += [SolverSpec(f"cvxpy/{s}", "cvxpy", {"solver": s}) for s in qp_solvers()]
    specs.append(SolverSpec("closed-form", None))
    try:
        import casadi  # noqa: F401
    except ImportError:
        pass
    else:
        specs.append(SolverSpec("ipopt", None))
    return specs


def select_solvers(text: str | None) -> list[SolverSpec]:
    """The solvers named in a comma-separated list (``cvxpy`` means all cvxpy solvers)."""
    specs = all_solvers()
    if not text:
        return specs
    chosen: list[SolverSpec] = []
    for raw in (t.strip() for t in text.split(",") if t.strip()):
        key = raw.lower()
        hit = [s for s in specs if s.name.lower() == key
               or (key == "cvxpy" and s.name.startswith("cvxpy/"))]
        if not hit:
            raise FormqpError(f"--solvers: unknown or not installed: {raw!r} "
                              f"(available: {', '.join(s.name for s in specs)})")
        chosen += [s for s in hit if s not in chosen]
    return chosen


def _settings(spec: SolverSpec, tier: str, time_limit: float) -> dict[str, Any]:
    entry = SOLVER_SETTINGS.get(spec.name, {})
    options = dict(entry.get(tier, {}))
    if "time_limit" in entry:
        options[entry["time_limit"]] = time_limit
    return options


def applies(spec: SolverSpec, prep: _Prepared) -> bool:
    """Whether ``spec`` takes part in ``prep``'s case."""
    if spec.name == "closed-form":
        return prep.closed_form is not None
    if spec.name == "ipopt":
        c = prep.case
        return (not c.constraints and c.n_agents <= IPOPT_MAX_AGENTS and c.n_agents >= 2
                and prep.formation.inertia > 0.0)
    return True


def _row(prep: _Prepared, spec: SolverSpec, tier: str, repeat: int,
         time_limit: float) -> dict[str, Any]:
    c, qp = prep.case, prep.qp
    return {
        "scenario": c.name, "family": c.family, "N": c.n_agents, "K": c.steps,
        "n_variables": qp.n, "n_constraints": qp.A.shape[0] + qp.n_cones,
        "solver": spec.name, "tier": tier, "repeat": repeat, "status": "", "native_status": "",
        "success": False, "failure": "", "time_limit": time_limit,
        "setup_time": math.nan, "solve_time": math.nan, "total_time": math.nan,
        "charged_time": time_limit, "wall_time": math.nan, "iterations": 0,
        "cost": math.nan, "reference_cost": prep.reference_cost,
        "reference_source": prep.reference_source, "rel_cost_error": math.nan,
        "primal_residual": math.nan, "dual_residual": math.nan, "duality_gap": math.nan,
        "residual_tol": TIER_TOLERANCE[tier], "max_violation": math.nan,
        "distance_error": math.nan, "goal_error": math.nan, "approximation": "",
    }


def _judge(row: dict[str, Any], solver_ok: bool) -> None:
    """Fill ``success``/``failure``/``charged_time`` from the measured fields."""
    tol = row["residual_tol"]
    if row["total_time"] > row["time_limit"]:
        row["failure"] = "time limit"
    elif not solver_ok:
        row["failure"] = f"status {row['status']}"
    elif row["status"] == Status.PRIMAL_INFEASIBLE.value:
        row["failure"] = ""
    else:
        worst = {k: row[k] for k in ("primal_residual", "dual_residual", "duality_gap")
                 if not math.isnan(row[k]) and row[k] > tol}
        if worst:
            row["failure"] = ", ".join(f"{k} {v:.2g} > {tol:.0e}" for k, v in worst.items())
    row["success"] = not row["failure"]
    row["charged_time"] = row["total_time"] if row["success"] else row["time_limit"]


def _plan_fields(row: dict[str, Any], prep: _Prepared, plan: Plan) -> None:
    row["cost"] = plan.cost
    ref = prep.reference_cost
    if math.isfinite(ref):
        row["rel_cost_error"] = abs(plan.cost - ref) / max(1.0, abs(ref))
    row["max_violation"] = plan.max_violation
    row["distance_error"] = plan.distance_error
    row["goal_error"] = plan.goal_error


def _solve_qp(prep: _Prepared, spec: SolverSpec, tier: str, repeat: int,
              time_limit: float) -> dict[str, Any]:
    row = _row(prep, spec, tier, repeat, time_limit)
    # Built again for every solve, so that the end-to-end time is measured each time.
    _, qp, assemble_time = _assemble(prep.case)
    assert spec.backend is not None
    settings = {**spec.extra, **_settings(spec, tier, time_limit)}
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            sol = get_solver(spec.backend)(qp, **settings)
    except Exception as exc:  # any failure of the solver is a result, never a crash
        elapsed = time.perf_counter() - t0
        row.update(status="error", native_status=f"{type(exc).__name__}: {exc}"[:200],
                   total_time=elapsed, wall_time=assemble_time + elapsed)
        _judge(row, solver_ok=False)
        return row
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
        row["primal_residual"], row["dual_residual"], row["duality_gap"] = _qp_residuals(
            qp, sol.x, polygon)
        _plan_fields(row, prep, plan)
    else:
        row["wall_time"] = wall
    if prep.infeasible:
        solver_ok = sol.status is Status.PRIMAL_INFEASIBLE
        row.update(primal_residual=math.nan, dual_residual=math.nan, duality_gap=math.nan)
    else:
        solver_ok = sol.status is Status.OPTIMAL
    _judge(row, solver_ok)
    return row


def _plan(prep: _Prepared, sol: Solution) -> Plan:
    assert sol.x is not None
    centroid, heading = prep.qp.unpack(sol.x)
    problem = prep.qp.problem
    return Plan(formation=prep.formation, times=problem.times, centroid=centroid,
                heading=heading, solution=sol, constraints=problem.constraints)


def _solve_closed_form(prep: _Prepared, spec: SolverSpec, tier: str, repeat: int,
                       time_limit: float) -> dict[str, Any]:
    row = _row(prep, spec, tier, repeat, time_limit)
    c = prep.case
    t0 = time.perf_counter()
    plan = closed_form(c.start, c.goal, c.duration, c.steps, c.weights, c.winding)
    _ = plan.positions
    elapsed = time.perf_counter() - t0
    row.update(status=Status.OPTIMAL.value, native_status="analytic", setup_time=0.0,
               solve_time=elapsed, total_time=elapsed, wall_time=elapsed)
    z = _pack(prep.qp, plan.centroid, plan.heading)
    row["primal_residual"], row["dual_residual"], row["duality_gap"] = _qp_residuals(
        prep.qp, z, polygon=False)
    _plan_fields(row, prep, Plan(formation=plan.formation, times=plan.times,
                                 centroid=plan.centroid, heading=plan.heading,
                                 solution=plan.solution, constraints=c.constraints))
    _judge(row, solver_ok=True)
    return row


def full_problem_residual(case: Case, positions: NDArray, edges: NDArray) -> float:
    """Relative primal residual of a full-problem path: start and goal positions and
    the squared lengths of the rigidity edges at every node, over the data scale."""
    s, g = case.start, case.goal
    err = max(float(np.abs(positions[0] - s).max()), float(np.abs(positions[-1] - g).max()))
    if edges.size:
        a, b = edges[:, 0], edges[:, 1]
        d0 = np.sum((s[a] - s[b]) ** 2, axis=1)
        d = np.sum((positions[:, a] - positions[:, b]) ** 2, axis=-1)
        err = max(err, float(np.abs(d - d0).max()))
        scale = max(1.0, float(np.abs(np.concatenate([s.ravel(), g.ravel()])).max()),
                    float(d0.max()))
    else:
        scale = max(1.0, float(np.abs(np.concatenate([s.ravel(), g.ravel()])).max()))
    return err / scale


def _solve_ipopt(prep: _Prepared, spec: SolverSpec, tier: str, repeat: int,
                 time_limit: float) -> dict[str, Any]:
    from .baselines.full_problem import solve_full

    c = prep.case
    row = _row(prep, spec, tier, repeat, time_limit)
    n = c.n_agents
    row["n_variables"] = 2 * n * (c.steps + 1)
    t0 = time.perf_counter()
    try:
        fs = solve_full(c.start, c.goal, c.duration, c.steps, c.weights,
                        initial="rigid" if c.winding else "linear", winding=c.winding,
                        ipopt_options=_settings(spec, tier, time_limit))
    except Exception as exc:  # a crash of the baseline is a failed row
        elapsed = time.perf_counter() - t0
        row.update(status="error", native_status=f"{type(exc).__name__}: {exc}"[:200],
                   total_time=elapsed, wall_time=elapsed)
        _judge(row, solver_ok=False)
        return row
    wall = time.perf_counter() - t0
    ok = fs.success
    row.update(status=Status.OPTIMAL.value if ok else "failed", native_status=fs.status,
               setup_time=fs.setup_time, solve_time=fs.solve_time, total_time=fs.total_time,
               wall_time=wall, iterations=fs.iterations, n_variables=fs.n_variables,
               n_constraints=fs.n_constraints, cost=fs.cost,
               primal_residual=full_problem_residual(c, fs.positions, fs.edges),
               distance_error=fs.distance_error, max_violation=0.0,
               goal_error=float(np.linalg.norm(fs.positions[-1] - c.goal, axis=1).max()),
               approximation="chords between nodes (O(h²) below the arc cost)")
    if math.isfinite(prep.reference_cost):
        row["rel_cost_error"] = abs(fs.cost - prep.reference_cost) / max(
            1.0, abs(prep.reference_cost))
    _judge(row, solver_ok=ok)
    return row


def _solve(prep: _Prepared, spec: SolverSpec, tier: str, repeat: int,
           time_limit: float) -> dict[str, Any]:
    if spec.name == "closed-form":
        return _solve_closed_form(prep, spec, tier, repeat, time_limit)
    if spec.name == "ipopt":
        return _solve_ipopt(prep, spec, tier, repeat, time_limit)
    return _solve_qp(prep, spec, tier, repeat, time_limit)


def _skipped(prep: _Prepared, spec: SolverSpec, tier: str, repeat: int, time_limit: float,
             why: str) -> dict[str, Any]:
    row = _row(prep, spec, tier, repeat, time_limit)
    row.update(status="not run", native_status=why, failure=f"time limit ({why})")
    return row


def _warm_up(specs: Sequence[SolverSpec]) -> None:
    """One untimed solve per solver, so that imports and first-call set-up are not
    charged to the first case."""
    case = Case(name="warm-up", family="warm-up", start=np.array([[0.0, 0.0], [0.0, 1.0]]),
                goal=np.array([[0.5, 0.0], [1.0, math.sqrt(3.0) / 2.0]]), duration=1.0,
                steps=10, constraints=(CentroidSpeed(0.8),))
    free = Case(name="warm-up", family="warm-up", start=case.start, goal=case.goal,
                duration=1.0, steps=10)
    prep, prep_free = _prepare(case), _prepare(free)
    for spec in specs:
        target = prep_free if spec.name in ("closed-form", "ipopt") else prep
        _solve(target, spec, "default", 0, DEFAULT_TIME_LIMIT)


def run_comparison(cases: Sequence[Case], specs: Sequence[SolverSpec], repeats: int,
                   time_limit: float, tiers: Sequence[str] = ("default", "high"),
                   progress: Callable[[str], None] | None = None) -> Iterator[dict[str, Any]]:
    """Yield one result row per case × solver × tier × repeat (see :data:`CSV_COLUMNS`).

    Generated families are run in increasing size; once a solver hits the time
    limit in a family (or in an earlier repeat), its later runs there are recorded
    as ``not run``, charged the time limit.
    """
    _warm_up(specs)
    timed_out: set[tuple[str, str, str]] = set()
    for i, case in enumerate(cases):
        if progress:
            progress(f"[{i + 1}/{len(cases)}] {case.name} (N={case.n_agents}, K={case.steps})")
        prep = _prepare(case)
        for spec in specs:
            if not applies(spec, prep):
                continue
            for tier in tiers:
                key = (case.family, spec.name, tier)
                for repeat in range(repeats):
                    if key in timed_out and case.family != "library":
                        why = "timed out on a smaller case of this family"
                        yield _skipped(prep, spec, tier, repeat, time_limit, why)
                        continue
                    row = _solve(prep, spec, tier, repeat, time_limit)
                    yield row
                    if (row["failure"].startswith("time limit")
                            or row["status"] == Status.TIME_LIMIT.value):
                        if case.family != "library":
                            timed_out.add(key)
                        for later in range(repeat + 1, repeats):
                            yield _skipped(prep, spec, tier, later, time_limit,
                                           "timed out in an earlier repeat")
                        break


def write_csv(path: Path, rows: Iterable[dict[str, Any]],
              columns: Sequence[str] = CSV_COLUMNS) -> list[dict[str, Any]]:
    """Write ``results.csv`` (or another table of ``columns``) row by row as ``rows``
    come (floats in full precision, NaN as empty), so that an interrupted run keeps
    what it measured; return the rows."""
    done = []
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=columns)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: ("" if isinstance(v, float) and math.isnan(v)
                                 else repr(v) if isinstance(v, float) else v)
                             for k, v in row.items()})
            fh.flush()
            done.append(row)
    return done


# ---------------------------------------------------------------------------
# Command line


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def _positive_float(text: str) -> float:
    value = float(text)
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a positive number of seconds, got {text}")
    return value


def _configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("paths", metavar="PATH", nargs="*", type=Path,
                        help="scenario files or folders (default: the shipped library)")
    parser.add_argument("--solvers", metavar="LIST",
                        help="comma-separated solvers (default: all installed; 'cvxpy' means "
                             "every cvxpy solver)")
    parser.add_argument("--out", metavar="DIR", type=Path, default=Path("out/compare"),
                        help="output folder (default: out/compare)")
    parser.add_argument("--repeats", metavar="R", type=_positive_int, default=None,
                        help=f"solves per case, solver and tier (default {DEFAULT_REPEATS}; "
                             f"1 with --quick)")
    parser.add_argument("--time-limit", metavar="SECONDS", type=_positive_float, default=None,
                        help=f"per solve (default {DEFAULT_TIME_LIMIT:g}; "
                             f"{QUICK_TIME_LIMIT:g} with --quick)")
    parser.add_argument("--quick", action="store_true",
                        help="small families and one repeat: a run of under a minute")
    parser.set_defaults(func=run)


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register the ``compare`` subcommand."""
    parser = subparsers.add_parser(
        "compare", help="write the solver comparison report",
        description="Solve every case with every backend in two tolerance tiers and write "
                    "results.csv, obstacles.csv, report.md and report.html to DIR.")
    _configure(parser)


def run(args: argparse.Namespace) -> int:
    """Run the comparison for parsed arguments; 0 on success (failed solves are
    results), 1 if a scenario file could not be read, 2 for a usage error."""
    from .obstacle_compare import (
        EXACT_BACKENDS,
        OBSTACLE_COLUMNS,
        obstacle_scenarios,
        run_obstacles,
    )
    from .report import write_report

    try:
        specs = select_solvers(args.solvers)
        paths = list(args.paths) or ([_LIBRARY] if _LIBRARY.is_dir() else [])
        library, left_out, broken = library_cases(paths)
    except FormqpError as exc:
        print(f"formqp compare: error: {exc}", file=sys.stderr)
        return 2
    repeats = args.repeats or (1 if args.quick else DEFAULT_REPEATS)
    limit = args.time_limit or (QUICK_TIME_LIMIT if args.quick else DEFAULT_TIME_LIMIT)
    cases = library + generated_cases(args.quick)
    started = time.time()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    def progress(message: str) -> None:
        print(message, file=sys.stderr, flush=True)

    rows = write_csv(out / "results.csv", run_comparison(cases, specs, repeats, limit,
                                                         progress=progress))
    backends = [s.name for s in specs if s.name in EXACT_BACKENDS]
    ipopt = any(s.name == "ipopt" for s in specs)
    geometric = obstacle_scenarios(paths) if backends else []
    obstacles = write_csv(out / "obstacles.csv", run_obstacles(
        geometric, backends, ipopt, args.quick, progress=progress), columns=OBSTACLE_COLUMNS)
    # The scenarios of the obstacles section are no longer left out of the report.
    covered = {s.name for s in geometric}
    left_out = [(name, why) for name, why in left_out if name not in covered]
    command = getattr(args, "command_line", None) or _command_line(sys.argv)
    write_report(out, rows, specs=[s.name for s in specs], repeats=repeats, time_limit=limit,
                 quick=args.quick, left_out=left_out + broken, elapsed=time.time() - started,
                 command=command, obstacles=obstacles)
    print(f"wrote {out / 'results.csv'}, {out / 'obstacles.csv'}, {out / 'report.md'}, "
          f"{out / 'report.html'} ({len(rows)} + {len(obstacles)} rows, "
          f"{time.time() - started:.0f} s)")
    for _, reason in broken:
        print(f"formqp compare: error: {reason}", file=sys.stderr)
    return 1 if broken else 0


def _command_line(argv: Sequence[str]) -> str:
    """``formqp compare ...`` as this process was started."""
    words = list(argv)
    rest = words[words.index("compare") + 1:] if "compare" in words else words[1:]
    return " ".join(["formqp compare", *rest])


def main(argv: Sequence[str] | None = None) -> int:
    """``formqp compare`` as a standalone program; returns the exit code."""
    parser = argparse.ArgumentParser(prog="formqp compare",
                                     description="Write the solver comparison report.")
    _configure(parser)
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:
        return exc.code if isinstance(exc.code, int) else 2
    args.command_line = _command_line(["compare", *(sys.argv[1:] if argv is None else argv)])
    code: int = args.func(args)
    return code
