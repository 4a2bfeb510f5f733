"""What every solve of a case shares, and the result row each solve fills.

:func:`prepare` poses a case once (formation, QP, reference cost, closed form);
:func:`new_row` starts a row of :data:`formqp.bench.config.CSV_COLUMNS` and
:func:`judge` decides its success from the measured fields alone.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import FormqpError
from ..model.formation import Formation, make_formation
from ..model.problem import reduced_problem
from ..planner import closed_form
from ..qp.assembly import QP, assemble
from ..qp.residuals import primal_residual
from ..recovery.plan import Plan
from ..solvers import get_solver
from ..solvers.base import Status
from .cases import Case
from .config import REFERENCE_SETTINGS, TIER_TOLERANCE

__all__ = ["Prepared", "assemble_case", "judge", "new_row", "pack", "plan_fields", "prepare"]

# The closed form is the reference when its primal residual is below this (relative).
_CLOSED_FORM_TOL = 1e-12


@dataclass(eq=False)
class Prepared:
    """What every solve of a case shares: the QP, its reference and the closed form."""

    case: Case
    formation: Formation
    qp: QP
    reference_cost: float
    reference_source: str
    infeasible: bool
    closed_form: Plan | None
    polygon_rows: int


def pack(qp: QP, centroid: NDArray, heading: NDArray) -> NDArray:
    """The QP's vector of unknowns for a centroid path and a heading path."""
    z = np.empty(qp.n)
    z[qp.index.centroid] = centroid
    z[qp.index.heading] = heading
    return z


def assemble_case(case: Case) -> tuple[Formation, QP, float]:
    """Formation and QP of ``case``, and the seconds it took to build them."""
    t0 = time.perf_counter()
    formation = make_formation(case.start, case.goal, case.weights)
    qp = assemble(reduced_problem(formation, case.duration, case.steps, case.winding,
                                  case.constraints))
    return formation, qp, time.perf_counter() - t0


def prepare(case: Case) -> Prepared:
    """Pose ``case`` once: its QP, the closed form where it meets every constraint
    (then also the reference cost), else a tight Clarabel solve as the reference."""
    formation, qp, _ = assemble_case(case)
    cf = closed_form(case.start, case.goal, case.duration, case.steps, case.weights,
                     case.winding)
    z = pack(qp, cf.centroid, cf.heading)
    applies = primal_residual(qp, z) <= _CLOSED_FORM_TOL
    infeasible = False
    if applies:
        reference, source = cf.cost, "closed form"
    else:
        reference, source, infeasible = _reference(qp)
    polygon_rows = qp.polyhedral()[0].shape[0] if qp.n_cones else qp.A.shape[0]
    return Prepared(case=case, formation=formation, qp=qp,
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


def new_row(prep: Prepared, method: str, tier: str, repeat: int,
            time_limit: float) -> dict[str, Any]:
    """A row of ``method`` on ``prep``'s case with nothing measured yet."""
    c, qp = prep.case, prep.qp
    return {
        "scenario": c.name, "family": c.family, "N": c.n_agents, "K": c.steps,
        "n_variables": qp.n, "n_constraints": qp.A.shape[0] + qp.n_cones,
        # The case's own cones (what auto picks by), whatever the method solved.
        "n_cones": qp.n_cones,
        "solver": method, "tier": tier, "repeat": repeat, "status": "", "native_status": "",
        "success": False, "failure": "", "time_limit": time_limit,
        "setup_time": math.nan, "solve_time": math.nan, "total_time": math.nan,
        "charged_time": time_limit, "wall_time": math.nan, "iterations": 0,
        "cost": math.nan, "reference_cost": prep.reference_cost,
        "reference_source": prep.reference_source, "rel_cost_error": math.nan,
        "primal_residual": math.nan, "dual_residual": math.nan, "duality_gap": math.nan,
        "residual_tol": TIER_TOLERANCE[tier], "max_violation": math.nan,
        "distance_error": math.nan, "goal_error": math.nan, "approximation": "",
    }


def judge(row: dict[str, Any], solver_ok: bool) -> None:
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


def plan_fields(row: dict[str, Any], prep: Prepared, plan: Plan) -> None:
    """Cost, its error against the reference, and the checks of ``plan``'s agent paths."""
    row["cost"] = plan.cost
    ref = prep.reference_cost
    if math.isfinite(ref):
        row["rel_cost_error"] = abs(plan.cost - ref) / max(1.0, abs(ref))
    row["max_violation"] = plan.max_violation
    row["distance_error"] = plan.distance_error
    row["goal_error"] = plan.goal_error

