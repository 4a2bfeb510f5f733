"""The top-level pipeline: formation geometry → QP assembly → solver → recovery and checks."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import replace
from typing import Any, Literal, overload

import numpy as np
from numpy.typing import ArrayLike

from .errors import ConvergenceError, FormqpError, InfeasibleError, SolverError
from .model.bounds import least_duration
from .model.constraints import ACCELERATION_ONLY, Constraint
from .model.dynamics import DYNAMICS, acceleration_problem
from .model.problem import ReducedProblem, reduced_problem
from .model.regions import validate_body
from .model.spatial import SpatialFormation, any_formation
from .model.terrain import Terrain, validate_terrain
from .model.transform import deformable_problem, make_deformable_formation
from .obstacles import GEOMETRIC, MODES, plan_geometric, plan_global
from .obstacles.air import plan_air
from .obstacles.clutter import ConvexProblem, convex_problem
from .obstacles.deformable import plan_deformable_geometric
from .obstacles.smooth import plan_smooth_global
from .obstacles.terrain import plan_terrain
from .qp.acceleration import assemble_acceleration
from .qp.affine import assemble_deformable
from .qp.assembly import QP, assemble
from .qp.spatial import assemble_spatial
from .recovery.affine import DeformablePlan, recover_deformable
from .recovery.checks import constraint_violations, geometric_violations
from .recovery.plan import Plan, recover
from .solvers import AUTO, accepts, available_solvers, get_solver, pick, pick_for
from .solvers.base import Solution, Status, as_settings

__all__ = ["closed_form", "conflicting", "plan", "plan_tick", "plan_with_geometry"]

#: A geometric plan holds when its dense check is within this (relative to its size).
DENSE_TOL = 1e-6


#: Whether ``solver="auto"`` picks a backend per convex step of the geometric modes
#: (the linear-row backend for most steps, which have no cones). PIQP solves the door
#: steps about three times faster than Clarabel (scripts/bench_global.py --levers).
PER_STEP = True


def conflicting(problem: ReducedProblem, solve: Callable[..., Solution],
                settings: Mapping[str, Any]) -> tuple[Constraint, ...]:
    """An irreducible set of the user's constraints that admits no plan (deletion filter).

    Each constraint in turn is dropped; if the rest is still infeasible it stays
    dropped. What remains is infeasible, and removing any one of it makes it
    feasible. Costs one solve per constraint.
    """
    return _conflicting(problem, lambda p: solve(assemble(p), **settings))


def _conflicting(problem: ReducedProblem,
                 resolve: Callable[[ReducedProblem], Solution]) -> tuple[Constraint, ...]:
    needed = list(problem.constraints)
    for con in list(needed):
        trial = [c for c in needed if c is not con]
        sol = resolve(replace(problem, constraints=tuple(trial)))
        if sol.status is Status.PRIMAL_INFEASIBLE:
            needed = trial
    return tuple(needed)


@overload
def plan(start: ArrayLike, goal: ArrayLike, duration: float = ..., steps: int = ...,
         solver: str = ..., constraints: Iterable[Constraint] = ...,
         weights: ArrayLike | None = ..., winding: int = ...,
         settings: Mapping[str, Any] | None = ..., body: ArrayLike | None = ...,
         mode: str = ..., initial: Any = ..., dynamics: str = ...,
         start_velocity: ArrayLike | None = ..., goal_velocity: ArrayLike | None = ..., *,
         transform: Literal["rigid"] = ..., scale: Any = ...,
         terrain: Iterable[Terrain] = ...) -> Plan: ...


@overload
def plan(start: ArrayLike, goal: ArrayLike, duration: float = ..., steps: int = ...,
         solver: str = ..., constraints: Iterable[Constraint] = ...,
         weights: ArrayLike | None = ..., winding: int = ...,
         settings: Mapping[str, Any] | None = ..., body: ArrayLike | None = ...,
         mode: str = ..., initial: Any = ..., dynamics: str = ...,
         start_velocity: ArrayLike | None = ..., goal_velocity: ArrayLike | None = ..., *,
         transform: Literal["similarity", "affine"], scale: Any = ...,
         terrain: Iterable[Terrain] = ...) -> DeformablePlan: ...


@overload
def plan(start: ArrayLike, goal: ArrayLike, duration: float = ..., steps: int = ...,
         solver: str = ..., constraints: Iterable[Constraint] = ...,
         weights: ArrayLike | None = ..., winding: int = ...,
         settings: Mapping[str, Any] | None = ..., body: ArrayLike | None = ...,
         mode: str = ..., initial: Any = ..., dynamics: str = ...,
         start_velocity: ArrayLike | None = ..., goal_velocity: ArrayLike | None = ..., *,
         transform: str = ..., scale: Any = ...,
         terrain: Iterable[Terrain] = ...) -> Plan | DeformablePlan: ...


def plan(start: ArrayLike, goal: ArrayLike, duration: float = 1.0, steps: int = 100,
         solver: str = "auto", constraints: Iterable[Constraint] = (),
         weights: ArrayLike | None = None, winding: int = 0,
         settings: Mapping[str, Any] | None = None, body: ArrayLike | None = None,
         mode: str = "global", initial: Any = None, dynamics: str = "velocity",
         start_velocity: ArrayLike | None = None,
         goal_velocity: ArrayLike | None = None, *, transform: str = "rigid",
         scale: Any = None, terrain: Iterable[Terrain] = ()) -> Plan | DeformablePlan:
    """Plan the minimum-energy motion of a formation from ``start`` to ``goal``: rigid by
    default, or one that may scale (``transform="similarity"``) or scale and shear
    (``transform="affine"``) within ``scale``.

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
        Backend name (:func:`formqp.available_solvers`); ``"auto"`` (default): per QP
        (per convex step with obstacles) the fastest installed backend that takes it
        exactly (:func:`formqp.solvers.pick`), named in ``plan.solution.solver``.
    constraints : iterable of Constraint
        Limits on the centroid, heading and agent speeds, and regions, corridors and
        obstacles for the formation and its body (non-convex polygons are split; a
        corridor is the union of its regions: :mod:`formqp.obstacles.clutter`).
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
    mode : {"global", "exact", "conservative"}
        With regions, corridors or obstacles: a route through cells then the exact
        polish (:mod:`formqp.obstacles.global_mode`); sequential convex programming from
        the straight line or ``initial``; one QP keeping a disc about the centroid clear.
        Names of modes, dynamics, transforms and solvers take any case.
    initial : Plan or (centroid, heading), optional
        A route to start the exact mode from (default: the unconstrained optimum);
        in the global mode a further start for the polish.
    dynamics : {"velocity", "acceleration"}
        ``"velocity"``: the paper's problem, min ½ ∫ Σ m_i |ṙ_i|² dt; ``"acceleration"``:
        smooth plans, min ½ ∫ Σ m_i |r̈_i|² dt (:class:`~formqp.qp.acceleration.
        AccelerationQP`; a turning formation needs cones). Among obstacles: the global
        mode's cheapest route plan, polished by sequential convex steps on the same
        smooth problem (:mod:`formqp.obstacles.smooth`).
    start_velocity, goal_velocity : array_like, shape (3,), optional
        ``(ċ_x, ċ_y, θ̇)``, centroid velocity and turn rate at the ends, for
        ``dynamics="acceleration"`` (default: at rest).
    transform : {"rigid", "similarity", "affine"}
        ``r_i = c + A d_i`` with A a rotation (default), a turn and a scale, or any map
        with ``det A > 0`` (:mod:`formqp.model.transform`, docs/plans.md).
    scale : (float, float), optional
        ``(lo, hi)``, ``0 <= lo <= 1 <= hi``: bounds on |z| (similarity) or both singular
        values of A (affine) relative to the start; no pair comes closer than ``lo``
        times its start distance. Default: no bounds.
    terrain : iterable of Terrain
        Ground that multiplies the energy where the centroid is
        (:mod:`formqp.model.terrain`); planar rigid velocity plans without a body; with
        obstacles, the global mode on cells cut by the ground (:mod:`formqp.obstacles`).

    Returns
    -------
    Plan or DeformablePlan
        A :class:`~formqp.recovery.affine.DeformablePlan` for a similarity or affine
        transform. With geometric constraints, ``solution.status`` is OPTIMAL when the
        plan passed the dense check of the constraints as given and the steps converged
        (or the global mode's route plan stood), whatever the last convex step's QP
        reported; that QP's status is in ``scp.qp_status``.

    Raises
    ------
    FormationError
        Bad start, goal or weights.
    InfeasibleError
        The constraints admit no plan (with obstacles too, when the standard
        constraints alone admit none: the same error, with their conflicting set).
    ConvergenceError
        Local steps stopped without a plan, which proves nothing (a :class:`SolverError`;
        it names the standard constraints that the plan round the geometric ones breaks).
    SolverError
        Unknown settings, or the backend failed.
    SolverUnavailableError
        The backend is not installed.
    FormqpError
        Any other bad argument (duration, steps, winding, a constraint).
    """
    transform = _lower(transform)
    ground = validate_terrain(terrain)
    if ground:
        return _plan_terrain(start, goal, duration, steps, solver, constraints, weights,
                             winding, as_settings(str(solver), settings), ground,
                             dict(body=body, initial=initial, dynamics=_lower(dynamics),
                                  mode=_lower(mode), transform=transform, scale=scale,
                                  start_velocity=start_velocity, goal_velocity=goal_velocity))
    if transform != "rigid" or scale is not None:
        return _plan_deformable(start, goal, duration, steps, solver, constraints, weights,
                                winding, as_settings(str(solver), settings), body, dynamics,
                                transform, scale)
    problem = reduced_problem(any_formation(start, goal, weights), duration, steps, winding,
                              constraints)
    settings = as_settings(str(solver), settings)
    mode, dynamics = _lower(mode), _lower(dynamics)
    _check_arguments(problem, body, mode, dynamics, start_velocity, goal_velocity)
    if dynamics == "acceleration":
        return _plan_smooth(problem, solver, settings, body, mode, start_velocity, goal_velocity)
    if any(isinstance(c, GEOMETRIC) for c in problem.constraints):
        return plan_with_geometry(problem, solver, settings, body, mode, initial)
    spatial = isinstance(problem.formation, SpatialFormation)
    build = assemble_spatial if spatial else assemble
    qp = build(problem)
    solution = _solve(qp, problem, solver, settings, build)
    return recover(qp, solution)


def _plan_terrain(start: ArrayLike, goal: ArrayLike, duration: float, steps: int,
                  solver: str, constraints: Iterable[Constraint], weights: ArrayLike | None,
                  winding: int, settings: Mapping[str, Any], terrain: tuple[Terrain, ...],
                  others: Mapping[str, Any]) -> Plan:
    """A plan across terrain (see :func:`plan`); what it cannot combine with is refused."""
    defaults = {"body": None, "initial": None, "dynamics": "velocity", "mode": "global",
                "transform": "rigid",
                "scale": None, "start_velocity": None, "goal_velocity": None}
    for key, value in others.items():
        if (value is not None if defaults[key] is None else value != defaults[key]):
            raise FormqpError(f"terrain: plans across terrain take no {key}={value!r} yet "
                              f"(planar velocity plans of a rigid formation)")
    problem = reduced_problem(any_formation(start, goal, weights), duration, steps, winding,
                              constraints)
    if isinstance(problem.formation, SpatialFormation):
        raise FormqpError("terrain: plans across terrain are planar; got a 3-D formation")
    if any(isinstance(c, GEOMETRIC) for c in problem.constraints):
        # Regions, corridors and obstacles: the global mode's route plan on cells cut
        # by the ground (formqp.obstacles.global_mode).
        return plan_with_geometry(problem, solver, settings, None, "global", None, terrain)
    if problem.constraints:
        # No plan without the terrain: the error of a plain plan, its conflicting set.
        _solve(assemble(problem), problem, pick(assemble(problem))
               if str(solver).lower() == AUTO else solver, settings, assemble)
    return plan_terrain(problem, terrain, solver, settings)


def _lower(name: Any) -> Any:
    """A name in lower case: solver, mode and dynamics names take any case."""
    return name.lower() if isinstance(name, str) else name


def _plan_deformable(start: ArrayLike, goal: ArrayLike, duration: float, steps: int,
                     solver: str, constraints: Iterable[Constraint],
                     weights: ArrayLike | None, winding: int, settings: Mapping[str, Any],
                     body: ArrayLike | None, dynamics: str, transform: str,
                     scale: Any) -> DeformablePlan:
    """A plan of a formation that may scale and shear (see :func:`plan`)."""
    if transform == "rigid":
        raise FormqpError("scale: only applies with transform='similarity' or 'affine' (a "
                          "rigid formation keeps its size)")
    if body is not None:
        raise FormqpError(f"body: a carried body cannot follow a formation that changes "
                          f"shape (transform={transform!r}); plan without it, or use "
                          f"transform='rigid'")
    if dynamics != "velocity":
        raise FormqpError(f"dynamics: transform={transform!r} plans minimum-velocity "
                          f"motions only, got dynamics={dynamics!r}")
    formation = make_deformable_formation(start, goal, weights, transform, scale)
    problem = deformable_problem(formation, duration, steps, winding, constraints)
    geometric = any(isinstance(c, GEOMETRIC) for c in problem.constraints)
    if geometric:
        # Every step has slack rows on agents' positions; cones may come with them.
        name = (pick_for(frozenset({"matrices", "cones"})) if str(solver).lower() == AUTO
                else solver)
        _check_matrices(name, transform)
        qp, solution, info = plan_deformable_geometric(problem, name, get_solver(name),
                                                       settings, plan)
        return recover_deformable(qp, solution, constraints=problem.constraints, scp=info)
    qp = assemble_deformable(problem)
    name = pick(qp) if str(solver).lower() == AUTO else solver
    _check_matrices(name, transform)
    solve = get_solver(name)
    solution = solve(qp, **settings)
    _raise_infeasible(problem, solution,
                      lambda p: solve(assemble_deformable(p), **settings))
    return recover_deformable(qp, solution)


def _check_matrices(name: str, transform: str) -> None:
    """A backend that solves formqp's matrices (the cvxpy one models rigid plans only)."""
    if "matrices" not in accepts(name):
        native = [n for n in available_solvers() if "matrices" in accepts(n)]
        raise SolverError(f"solver: {name!r} models the rigid problem from its constraints "
                          f"and has no model of transform={transform!r}; use a backend that "
                          f"solves formqp's matrices: {', '.join(native) or 'none installed'}")


def _check_arguments(problem: ReducedProblem, body: ArrayLike | None, mode: str,
                     dynamics: str, start_velocity: ArrayLike | None,
                     goal_velocity: ArrayLike | None) -> None:
    """The arguments of :func:`plan` that only some kinds of problem take."""
    if body is not None:
        validate_body(body)  # also when no region or obstacle uses it: junk is an error
    if dynamics not in DYNAMICS:
        raise FormqpError(f"dynamics: expected 'velocity' or 'acceleration', got {dynamics!r}")
    if mode not in MODES:
        raise FormqpError(f"mode: expected one of {', '.join(map(repr, MODES))}, got {mode!r}")
    if isinstance(problem.formation, SpatialFormation) and body is not None:
        raise FormqpError("body: a carried body is planar; it is not supported for 3-D "
                          "formations (obstacles and regions are, with altitude ranges z)")
    if dynamics == "acceleration":
        return
    if start_velocity is not None or goal_velocity is not None:
        raise FormqpError("start_velocity, goal_velocity: only apply with "
                          "dynamics='acceleration' (velocity plans jump to their rates)")
    extra = [c for c in problem.constraints if isinstance(c, ACCELERATION_ONLY)]
    if extra:
        raise FormqpError(f"{extra[0].label()}: only applies with dynamics='acceleration' "
                          f"(velocity plans have no finite acceleration)")


def _solve(qp: QP, problem: ReducedProblem, solver: str, settings: Mapping[str, Any] | None,
           build: Callable[[ReducedProblem], QP]) -> Solution:
    """Solve ``qp``; an infeasible one raises :class:`InfeasibleError` naming an
    irreducible conflicting set (``build`` poses each trial problem)."""
    solve = get_solver(solver)
    options = dict(settings or {})
    solution = solve(qp, **options)
    _raise_infeasible(problem, solution, lambda p: solve(build(p), **options))
    return solution


def plan_with_geometry(problem: ReducedProblem, solver: str, settings: Mapping[str, Any] | None,
                    body: ArrayLike | None, mode: str, initial: Any,
                    terrain: tuple[Terrain, ...] = ()) -> Plan:
    """A plan with regions, corridors or obstacles, in ``mode`` (see :func:`plan`;
    across ``terrain`` only the global mode)."""
    if isinstance(problem.formation, SpatialFormation):
        return _plan_air(problem, solver, settings, mode, initial)
    if str(solver).lower() == AUTO and (settings or not PER_STEP):
        # Settings are for one backend: that one (with cones) solves every step.
        solver = pick_for(frozenset({"matrices", "cones"}))
    convex = _convex(problem, body, mode)
    by_label = {**convex.origin, **{c.label(): c for c in problem.constraints}}
    standard = tuple(c for c in problem.constraints if not isinstance(c, GEOMETRIC))
    if standard:
        # The standard constraints alone: no plan there is the error of a plan
        # without obstacles, with its irreducible conflicting set.
        _solve(assemble(replace(problem, constraints=standard)),
               replace(problem, constraints=standard), solver, settings, assemble)
    try:
        if mode == "global":
            found = plan_global(convex.problem, solver, settings, body, initial,
                                terrain=terrain)
        else:
            found = plan_geometric(convex.problem, solver, settings, body, mode, initial)
    except InfeasibleError as exc:
        _name_objects(exc, by_label)
        raise
    except ConvergenceError as exc:
        if not standard or terrain:
            raise
        outcome = _binding(problem, solver, settings, body, mode, standard, exc)
        if isinstance(outcome, ConvergenceError):
            raise outcome from exc
        found = outcome
    return _judged(replace(found, constraints=problem.constraints))


def _name_objects(exc: InfeasibleError, by_label: Mapping[str, Constraint]) -> None:
    """The geometric modes name constraints by label: give the caller the objects, each
    once (a moving obstacle stands behind one piece per interval)."""
    named = [by_label.get(c, c) if isinstance(c, str) else c for c in exc.constraints]
    exc.constraints = tuple(c for i, c in enumerate(named) if not any(c is d for d in named[:i]))


def _convex(problem: ReducedProblem, body: ArrayLike | None, mode: str) -> ConvexProblem:
    """The problem with convex geometric constraints: corridors are planned in the union
    of their regions on the global mode's cells (time windows have cells too)."""
    return convex_problem(problem, body, union_corridors=mode == "global")


def plan_tick(problem: ReducedProblem, solver: str, settings: Mapping[str, Any] | None,
              body: ArrayLike | None, initial: Any, max_steps: int) -> Plan:
    """A re-planning tick: the exact mode from ``initial`` (the last plan moved to the
    new ends) within ``max_steps`` convex steps, on the constraints the global mode
    plans (corridors as unions), without the line-pattern search; the plan has the
    status of :func:`plan` (see :func:`_judged`).

    Raises
    ------
    InfeasibleError, ConvergenceError, SolverError
        As the exact mode: the tick lost its route (the caller searches again).
    """
    convex = _convex(problem, body, "global")
    found = plan_geometric(convex.problem, solver, settings, body, mode="exact",
                           initial=initial, max_steps=max_steps, screen=True, search=False)
    return _judged(replace(found, constraints=problem.constraints))


def _binding(problem: ReducedProblem, solver: str, settings: Mapping[str, Any] | None,
             body: ArrayLike | None, mode: str, standard: tuple[Constraint, ...],
             exc: ConvergenceError) -> ConvergenceError | Plan:
    """The error when the standard constraints have plans alone and so do the geometric
    ones, but none was found with both: it names the standard constraints that the
    plan with the geometric ones alone breaks (they bind on the way round). When that
    plan breaks none of them, it is the plan."""
    geometric = tuple(c for c in problem.constraints if isinstance(c, GEOMETRIC))
    try:
        free = plan_with_geometry(replace(problem, constraints=geometric), solver, settings,
                               body, mode, None)
    except (InfeasibleError, SolverError):
        return exc
    # One fit of the agents for all the constraints (it reads the positions only).
    viol = {c.label(): v for c, v in ((c, constraint_violations(
        replace(free, constraints=(c,)), fit=free.node_fit).get(c.label(), 0.0))
        for c in standard) if v > 1e-6 * max(1.0, _size(problem))}
    if not viol:
        return free
    names = "; ".join(f"{k} (exceeded by {v:.3g})" for k, v in viol.items())
    return ConvergenceError(
        f"no plan found that meets both the geometric and the standard constraints, though "
        f"each set alone has one: the plan round the geometric ones breaks {names}; relax "
        f"it, allow more time, or give initial= (a local failure, not a proof that no plan "
        f"exists)", exc.info)


def _size(problem: ReducedProblem) -> float:
    f = problem.formation
    return float(np.linalg.norm(f.goal_centroid - f.start_centroid))


def _judged(found: Plan) -> Plan:
    """The plan with a status that says whether it holds: OPTIMAL when it passes the
    dense check of the user's geometric constraints (the steps converged, or the
    route plan stood), whatever the last convex step's QP reported; that QP's status
    is kept in ``scp.qp_status``."""
    viol = geometric_violations(found)
    worst = max(viol.values(), default=0.0)
    f = found.formation
    length = max(1e-3, _size_of(found), float(np.max(np.linalg.norm(f.offsets, axis=1))))
    sol = found.solution
    qp = f"{sol.solver} {sol.status.value} ({sol.native_status})"
    held = worst <= DENSE_TOL * length and (found.scp is None or found.scp.converged)
    how = ("route plan" if found.route is not None and not found.route.polished else
           f"{found.scp.mode} mode converged in {found.scp.iterations} convex steps"
           if found.scp is not None else "plan")
    native = (f"{how}; dense check passed (worst {worst:.2g} m); last QP: {qp}" if held else
              f"{how}; dense check failed by {worst:.3g} m; last QP: {qp}")
    status = Status.OPTIMAL if held else Status.INACCURATE
    scp = found.scp if found.scp is None else replace(found.scp, qp_status=qp)
    return replace(found, solution=replace(sol, status=status, native_status=native),
                   scp=scp)


def _size_of(found: Plan) -> float:
    return float(np.linalg.norm(found.centroid[-1] - found.centroid[0]))


def _plan_acceleration(problem: ReducedProblem, solver: str,
                       settings: Mapping[str, Any] | None, start_velocity: ArrayLike | None,
                       goal_velocity: ArrayLike | None) -> Plan:
    """The minimum-acceleration plan of ``problem`` (see :func:`plan`)."""
    dp = acceleration_problem(problem, start_velocity, goal_velocity)
    qp = assemble_acceleration(dp)
    if qp.quartic and str(solver).lower() == AUTO:
        solver = pick_for(frozenset({"matrices", "cones"}))  # the θ̇⁴ cones need cones
    solve = get_solver(solver)
    if qp.quartic and "cones" not in accepts(solver):
        raise SolverError(
            f"solver: {solver!r} has no second-order cones, and a turning formation with "
            f"dynamics='acceleration' needs them for its θ̇⁴ terms; use 'clarabel' or "
            f"'cvxpy' (without rotation the problem is a QP that {solver!r} solves)")
    options = dict(settings or {})
    solution = solve(qp, **options)

    def feasible(p: ReducedProblem) -> Solution:
        # Feasibility alone, without the θ̇⁴ cones: on an infeasible problem the
        # interior point may stall on them instead of finding the certificate.
        return solve(assemble_acceleration(replace(dp, problem=p), feasibility=True), **options)

    if qp.quartic and solution.status in (Status.NUMERICAL_ERROR, Status.MAX_ITERATIONS):
        probe = feasible(problem)
        if probe.status is Status.PRIMAL_INFEASIBLE:
            solution = probe
    _raise_infeasible(problem, solution, feasible)
    return recover(qp, solution)


def _plan_smooth(problem: ReducedProblem, solver: str, settings: Mapping[str, Any] | None,
                 body: ArrayLike | None, mode: str, start_velocity: ArrayLike | None,
                 goal_velocity: ArrayLike | None) -> Plan:
    """A smooth plan (see :func:`plan`), among regions, corridors and obstacles too."""
    if any(isinstance(c, GEOMETRIC) for c in problem.constraints):
        return _plan_smooth_geometry(problem, solver, settings, body, mode,
                                     (start_velocity, goal_velocity))
    return _plan_acceleration(problem, solver, settings, start_velocity, goal_velocity)


def _plan_smooth_geometry(problem: ReducedProblem, solver: str,
                          settings: Mapping[str, Any] | None, body: ArrayLike | None,
                          mode: str, rates: tuple[ArrayLike | None, ArrayLike | None]) -> Plan:
    """A smooth plan among regions, corridors and obstacles: the cheapest route plan
    through the global mode's cells, then its polish (:mod:`formqp.obstacles.smooth`)."""
    if mode != "global":
        raise FormqpError(f"mode: dynamics='acceleration' with regions, corridors or "
                          f"obstacles plans through the global mode's cells only; got "
                          f"mode={mode!r}, use mode='global'")
    convex = _convex(problem, body, mode)
    by_label = {**convex.origin, **{c.label(): c for c in problem.constraints}}
    standard = tuple(c for c in problem.constraints if not isinstance(c, GEOMETRIC))
    if standard:
        # No smooth plan without the obstacles: that error, with its conflicting set.
        _plan_acceleration(replace(problem, constraints=standard), solver, settings, *rates)
    try:
        found = plan_smooth_global(convex.problem, solver, settings, body, *rates)
    except InfeasibleError as exc:
        _name_objects(exc, by_label)
        raise
    return _judged(replace(found, constraints=problem.constraints))


def _raise_infeasible(problem: ReducedProblem, solution: Solution,
                      resolve: Callable[[ReducedProblem], Solution]) -> None:
    """An :class:`InfeasibleError` naming an irreducible conflicting set, if infeasible."""
    if solution.status is Status.PRIMAL_INFEASIBLE:
        culprits = _conflicting(problem, resolve)
        labels = tuple(c.label() for c in culprits)
        what = ("the start and the goal cannot be joined" if not labels else
                f"{labels[0]} cannot hold" if len(labels) == 1 else
                f"{' + '.join(labels)} cannot all hold (removing any one of them makes the "
                f"problem feasible)")
        need, limit = least_duration(problem.formation, problem.heading_change, culprits)
        least = ("" if limit is None else
                 f"; {limit.label()} needs at least {need:.6g} s (distance over speed, a "
                 f"lower bound: formqp.shortest_duration finds the shortest that works)")
        raise InfeasibleError(
            f"the constraints admit no plan ({solution.solver}: {solution.native_status}): "
            f"{what} on a path from the start pose to the goal pose in {problem.duration} s"
            f"{least}", constraints=culprits)


def closed_form(start: ArrayLike, goal: ArrayLike, duration: float = 1.0, steps: int = 100,
                weights: ArrayLike | None = None, winding: int = 0,
                dynamics: str = "velocity") -> Plan:
    """The analytic optimum without constraints: c at constant velocity, θ at constant rate,
    ``J* = (M |Δc|² + I Δθ²) / (2 t_f)``. No solver is involved.

    With ``dynamics="acceleration"`` (rest to rest, a formation that does not turn):
    the optimum over piecewise-constant accelerations, node velocities
    ``v_k = α k (K − k)`` (a constant second difference solves its Lagrange condition),
    ``J_K = 6 M |Δc|² / t_f³ · K² / (K² − 1)``, which tends to the cubic's
    ``6 M |Δc|² / t_f³``. A turning formation has no closed form (a FormqpError).
    """
    formation = any_formation(start, goal, weights)
    problem = reduced_problem(formation, duration, steps, winding, solved=False)
    dynamics = _lower(dynamics)
    if dynamics not in DYNAMICS:
        raise FormqpError(f"dynamics: expected 'velocity' or 'acceleration', got {dynamics!r}")
    # From the agents' own displacements: map coordinates far from the origin would
    # cost the difference of two centroids its digits.
    dc = formation.weights @ (formation.goal - formation.start) / formation.mass
    T, K = problem.duration, problem.steps
    extra: dict[str, Any] = {}
    if dynamics == "acceleration":
        if acceleration_problem(problem).turns:
            raise FormqpError("closed_form: a turning formation with dynamics='acceleration' "
                              "has no closed form (θ̇⁴ couples the heading); use plan()")
        k = np.arange(K + 1)
        if K < 2 and float(dc @ dc) > 0.0:
            raise FormqpError("steps: a rest-to-rest move with dynamics='acceleration' needs "
                              "at least 2 intervals, got 1")
        h = T / K
        profile = k * (K - k) * 6.0 / (h * K * (K**2 - 1.0)) if K > 1 else np.zeros(K + 1)
        frac = np.concatenate([[0.0], np.cumsum(0.5 * h * (profile[1:] + profile[:-1]))])
        centroid = formation.start_centroid + frac[:, None] * dc
        heading = np.zeros(K + 1)
        extra = {"centroid_rate": profile[:, None] * dc, "heading_rate": np.zeros(K + 1)}
        objective = (6.0 * formation.mass * float(dc @ dc) / T**3 * K**2 / (K**2 - 1.0)
                     if K > 1 else 0.0)
    else:
        s = (problem.times / T)[:, None]
        centroid = (1.0 - s) * formation.start_centroid + s * formation.goal_centroid
        heading = s[:, 0] * problem.heading_change
        extra = {"shift": s * dc}
        objective = (formation.mass * float(dc @ dc)
                     + formation.inertia * problem.heading_change**2) / (2.0 * T)
    solution = Solution(solver="closed-form", status=Status.OPTIMAL, native_status="analytic",
                        x=None, objective=objective, iterations=0, setup_time=0.0,
                        solve_time=0.0)
    return Plan(formation=formation, times=problem.times, centroid=centroid, heading=heading,
                solution=solution, **extra)


def _plan_air(problem: ReducedProblem, solver: str, settings: Mapping[str, Any] | None,
              mode: str, initial: Any) -> Plan:
    """A 3-D formation among obstacles and regions (:mod:`formqp.obstacles.air`); no
    plan under the standard constraints alone is the error of a plan without them."""
    standard = replace(problem, constraints=tuple(
        c for c in problem.constraints if not isinstance(c, GEOMETRIC)))
    if standard.constraints:
        qp = assemble_spatial(standard)
        _solve(qp, standard, pick(qp) if str(solver).lower() == AUTO else solver, settings,
               assemble_spatial)
    return _judged(plan_air(problem, solver, settings, mode, initial))
