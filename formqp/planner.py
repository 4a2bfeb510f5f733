"""The top-level pipeline: formation geometry → QP assembly → solver → recovery and checks."""

from __future__ import annotations

import math
import numbers
import warnings
from collections.abc import Callable, Iterable, Mapping
from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .constraints import Constraint
from .errors import FormqpError, InfeasibleError, SolverError
from .formation import Formation, make_formation
from .plan import Plan
from .qp import QP, ReducedProblem, assemble
from .scp import GEOMETRIC, MODES, plan_geometric
from .solvers import get_solver
from .solvers.base import Solution, Status

__all__ = ["InaccurateSolutionWarning", "closed_form", "conflicting", "plan", "reduced_problem"]


class InaccurateSolutionWarning(UserWarning):
    """The solver stopped, but formqp's residual check did not pass."""


def _duration(value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise FormqpError(f"duration: expected a number of seconds, got {value!r}")
    seconds = float(value)
    if not (math.isfinite(seconds) and seconds > 0):
        raise FormqpError(f"duration: must be finite and > 0, got {value!r}")
    return seconds


def _integer(name: str, value: Any, minimum: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise FormqpError(f"{name}: expected an integer, got {value!r}")
    if minimum is not None and int(value) < minimum:
        raise FormqpError(f"{name}: must be >= {minimum}, got {value!r}")
    return int(value)


def reduced_problem(formation: Formation, duration: float = 1.0, steps: int = 100,
                    winding: int = 0, constraints: Iterable[Constraint] = ()) -> ReducedProblem:
    """Validate the time grid and constraints and pose the :class:`ReducedProblem`."""
    t_f = _duration(duration)
    k = _integer("steps", steps, minimum=1)
    w = _integer("winding", winding)
    cons = tuple(constraints)
    for i, con in enumerate(cons):
        if not isinstance(con, Constraint):
            raise FormqpError(f"constraints[{i}]: expected a formqp constraint, got {con!r}")
    heading_change = 0.0 if formation.inertia == 0.0 else formation.heading_change(w)
    return ReducedProblem(formation=formation, times=np.linspace(0.0, t_f, k + 1),
                          heading_change=heading_change, constraints=cons)


def conflicting(problem: ReducedProblem, solve: Callable[..., Solution],
                settings: Mapping[str, Any]) -> tuple[Constraint, ...]:
    """An irreducible set of the user's constraints that admits no plan (deletion filter).

    Each constraint in turn is dropped; if the rest is still infeasible it stays
    dropped. What remains is infeasible, and removing any one of it makes it
    feasible. Costs one solve per constraint.
    """
    needed = list(problem.constraints)
    for con in list(needed):
        trial = [c for c in needed if c is not con]
        sol = solve(assemble(replace(problem, constraints=tuple(trial))), **settings)
        if sol.status is Status.PRIMAL_INFEASIBLE:
            needed = trial
    return tuple(needed)


def recover(qp: QP, solution: Solution) -> Plan:
    """The :class:`Plan` of an accepted solution; failures are errors.

    A primal infeasible solution raises :class:`InfeasibleError` naming the
    constraints of the solver's certificate; :func:`plan` refines that to an
    irreducible conflicting set.
    """
    problem = qp.problem
    status = solution.status
    if status is Status.PRIMAL_INFEASIBLE:
        named = solution.infeasible or tuple(qp.labels[2:])
        raise InfeasibleError(
            f"the constraints admit no plan ({solution.solver}: {solution.native_status}); "
            f"the certificate involves: {', '.join(named)}", constraints=named)
    if solution.x is None or status not in (Status.OPTIMAL, Status.INACCURATE):
        raise SolverError(
            f"{solution.solver} returned no usable plan: status {status.value} "
            f"({solution.native_status}) after {solution.iterations} iterations")
    if status is Status.INACCURATE:
        def fmt(value: float | None) -> str:
            return "n/a" if value is None else f"{value:.3g}"

        warnings.warn(
            f"{solution.solver}: the answer is not accurate (solver status "
            f"{solution.native_status!r}; primal residual {fmt(solution.primal_residual)}, "
            f"dual residual {fmt(solution.dual_residual)}, gap {fmt(solution.duality_gap)}); "
            f"the plan's status is 'inaccurate'", InaccurateSolutionWarning, stacklevel=3)
    centroid, heading = qp.unpack(solution.x)
    return Plan(formation=problem.formation, times=problem.times, centroid=centroid,
                heading=heading, solution=solution, constraints=problem.constraints)


def plan(start: ArrayLike, goal: ArrayLike, duration: float = 1.0, steps: int = 100,
         solver: str = "clarabel", constraints: Iterable[Constraint] = (),
         weights: ArrayLike | None = None, winding: int = 0,
         settings: Mapping[str, Any] | None = None, body: ArrayLike | None = None,
         mode: str = "exact", initial: Any = None) -> Plan:
    """Plan the minimum-energy motion of a rigid formation from ``start`` to ``goal``.

    Parameters
    ----------
    start, goal : array_like, shape (N, 2)
        Agent positions at t = 0 and t = duration; the goal must be the start moved
        by a proper rigid motion.
    duration : float
        t_f in seconds, > 0.
    steps : int
        Number K of time intervals, >= 1.
    solver : str
        Backend name, see :func:`formqp.available_solvers`.
    constraints : iterable of Constraint
        Extra constraints on the centroid, heading and agent speeds, and
        :class:`~formqp.Region`, :class:`~formqp.Corridor` and
        :class:`~formqp.Obstacle` constraints on the formation and its body.
    weights : array_like, shape (N,), optional
        Positive energy weights m_i: J = ½ ∫ Σ m_i |u_i|² dt.
    winding : int
        Extra full turns added to the shortest heading change.
    settings : mapping, optional
        The backend's own settings; unknown names are an error.
    body : array_like, shape (M, 2), optional
        The carried body: a convex polygon in start-frame coordinates. Regions,
        corridors and obstacles apply to the convex hull of the body and the agents
        (without a body, of the agents: the segment of a two-agent pipe).
    mode : {"exact", "conservative"}
        With regions, corridors or obstacles: sequential convex programming on the
        true constraints, or a single QP that keeps a disc of the body's radius
        about the centroid clear (see :mod:`formqp.scp`). Recorded in the plan.
    initial : Plan or (centroid, heading), optional
        A route to start the exact mode from (default: the unconstrained optimum).

    Returns
    -------
    Plan

    Raises
    ------
    FormationError
        Bad start, goal or weights.
    InfeasibleError
        The constraints admit no plan.
    ConvergenceError
        The exact mode did not converge (a :class:`SolverError`).
    SolverError
        Unknown settings, or the backend failed.
    SolverUnavailableError
        The backend is not installed.
    FormqpError
        Any other bad argument (duration, steps, winding, a constraint).
    """
    formation = make_formation(start, goal, weights)
    problem = reduced_problem(formation, duration, steps, winding, constraints)
    if mode not in MODES:
        raise FormqpError(f"mode: expected 'exact' or 'conservative', got {mode!r}")
    if any(isinstance(c, GEOMETRIC) for c in problem.constraints):
        return plan_geometric(problem, solver, settings, body, mode, initial)
    qp = assemble(problem)
    solve = get_solver(solver)
    options = dict(settings or {})
    solution = solve(qp, **options)
    if solution.status is Status.PRIMAL_INFEASIBLE:
        culprits = conflicting(problem, solve, options)
        labels = tuple(c.label() for c in culprits)
        what = (f"{labels[0]} cannot hold" if len(labels) == 1 else
                f"{' + '.join(labels)} cannot all hold (removing any one of them makes the "
                f"problem feasible)")
        raise InfeasibleError(
            f"the constraints admit no plan ({solution.solver}: {solution.native_status}): "
            f"{what} on a path from the start pose to the goal pose in {problem.duration} s",
            constraints=labels)
    return recover(qp, solution)


def closed_form(start: ArrayLike, goal: ArrayLike, duration: float = 1.0, steps: int = 100,
                weights: ArrayLike | None = None, winding: int = 0) -> Plan:
    """The analytic optimum without constraints: c at constant velocity, θ at constant rate,
    ``J* = (M |Δc|² + I Δθ²) / (2 t_f)``. No solver is involved."""
    formation = make_formation(start, goal, weights)
    problem = reduced_problem(formation, duration, steps, winding)
    s = (problem.times / problem.duration)[:, None]
    centroid = (1.0 - s) * formation.start_centroid + s * formation.goal_centroid
    heading = s[:, 0] * problem.heading_change
    dc = formation.goal_centroid - formation.start_centroid
    objective = (formation.mass * float(dc @ dc) + formation.inertia * problem.heading_change**2
                 ) / (2.0 * problem.duration)
    solution = Solution(solver="closed-form", status=Status.OPTIMAL, native_status="analytic",
                        x=None, objective=objective, iterations=0, setup_time=0.0,
                        solve_time=0.0, primal_residual=0.0)
    return Plan(formation=formation, times=problem.times, centroid=centroid, heading=heading,
                solution=solution)
