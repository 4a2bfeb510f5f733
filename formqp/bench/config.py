"""The comparison's fixed choices: tiers and their tolerances, time limits, repeats,
the reference solve and the columns of ``results.csv``.

Each method's own settings per tier live with the method, in
:data:`formqp.bench.methods.SETTINGS`.
"""

from __future__ import annotations

from typing import Any

from ..solvers import RESIDUAL_TOL

__all__ = [
    "CSV_COLUMNS",
    "DEFAULT_REPEATS",
    "DEFAULT_TIME_LIMIT",
    "IPOPT_MAX_AGENTS",
    "QUICK_TIME_LIMIT",
    "REFERENCE_SETTINGS",
    "TIERS",
    "TIER_TITLE",
    "TIER_TOLERANCE",
]

#: The residual tolerance (relative, see
#: :func:`formqp.qp.residuals.estimated_residuals`) a solve must meet to count as a
#: success in each tier; "default" is formqp's own check.
TIER_TOLERANCE: dict[str, float] = {"default": RESIDUAL_TOL, "high": 1e-8}
#: The tiers, in report order.
TIERS: tuple[str, ...] = tuple(TIER_TOLERANCE)
#: Each tier's title in the report.
TIER_TITLE: dict[str, str] = {"default": "Default settings", "high": "High accuracy (1e-8)"}

#: The full 2N-state problem is solved by IPOPT only up to this many agents.
IPOPT_MAX_AGENTS = 100

#: Settings of the reference solve of a constrained case (Clarabel's names).
REFERENCE_SETTINGS: dict[str, Any] = {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10,
                                      "tol_feas": 1e-10, "max_iter": 500}

#: Seconds per solve, and solves per case, method and tier.
DEFAULT_TIME_LIMIT = 10.0
QUICK_TIME_LIMIT = 1.0
DEFAULT_REPEATS = 3

CSV_COLUMNS = (
    "scenario", "family", "N", "K", "n_variables", "n_constraints", "n_cones", "solver",
    "tier",
    "repeat", "status", "native_status", "success", "failure", "time_limit", "setup_time",
    "solve_time", "total_time", "charged_time", "wall_time", "iterations", "cost",
    "reference_cost", "reference_source", "rel_cost_error", "primal_residual",
    "dual_residual", "duality_gap", "residual_tol", "max_violation", "distance_error",
    "goal_error", "approximation",
)
