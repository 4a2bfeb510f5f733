"""The entry point of the geometric modes: a first run, the searches, the outcome."""

from __future__ import annotations

import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any, NoReturn

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import ConvergenceError, FormqpError, InfeasibleError, SolverError
from ..model.problem import ReducedProblem
from ..model.regions import Obstacle
from ..recovery.info import SCPInfo
from ..recovery.plan import Plan
from .conservative import run_conservative
from .exact import SAME_POSE, TRUST_START, near_poses, run_exact
from .rows import build_rows
from .searches import MAX_TOTAL_STEPS, line_search, region_of_nodes, switch_search
from .setup import (
    Ground,
    Setup,
    check_setup_ends,
    corridor_route,
    initial_route,
    make_setup,
    narrow_gaps,
    straight_route,
)
from .step import Run

__all__ = ["LOCAL_MODES", "FirstPlan", "finish_plan", "first_plan", "plan_geometric"]

#: The modes :func:`plan_geometric` runs (the global mode is :func:`~formqp.obstacles.plan_global`;
#: every mode: :data:`formqp.obstacles.MODES`).
LOCAL_MODES = ("exact", "conservative")
#: Convex steps allowed for one SCP run (half of it for a corridor move).
MAX_STEPS = 150
#: Largest heading bump (radians) of the retries from a turned route.
TURN_BUMP = 0.2
#: With ``search_below``, the first run stops once the cost is farther above it than
#: this many times the last three accepted steps' gain (:func:`.exact._out_of_reach`)
#: or no longer falls (:func:`.exact._hopeless`): a plan at or above it would get no
#: search and lose to the plan it is measured against. (A later start of the global
#: mode: on the box off the line the second route's run took 21 steps to converge
#: 12 % above the first's plan.) None: every first run converges. 3, as for a shifted
#: pattern's run (:data:`.searches.SHIFT_REACH`), since the steps carry the rows'
#: curvature (:data:`.exact.CURVATURE`): on the 55 generated and 6 held-out cases of
#: ``scripts/bench_global.py`` the same plans as at 10, with 27 of 4 024 QPs fewer (the
#: box off the line 66 against 71: the later start stops after 4 steps, not 6).
REACH: float | None = 3.0
#: Two first plans are one when their costs agree to this (relative) and their poses to
#: :data:`.exact.SAME_POSE`: converged runs from different routes that end at one local
#: optimum agree far closer (a passage: the two routes' first plans to 1e-7 in cost),
#: while distinct optima differ in cost by a fraction of a percent.
SAME_COST = 1e-6
#: Whether a first plan that a line-pattern search already started from or ended at
#: gets no second search (``searched``). On passage_L_0 of ``scripts/bench_global.py``
#: (K = 50) the second route's first plan is the first route's, whose search was then
#: run again step for step. False: every first plan is searched.
SEARCH_ONCE = True


def plan_geometric(problem: ReducedProblem, solver: str = "clarabel",
                   settings: Mapping[str, Any] | None = None, body: ArrayLike | None = None,
                   mode: str = "exact", initial: Any = None, *,
                   max_steps: int | None = None, screen: bool = False,
                   search: bool = True, search_below: float | None = None,
                   ground: Ground | None = None) -> Plan:
    """Plan under :class:`Region`, :class:`Corridor` and :class:`Obstacle` constraints.

    Parameters
    ----------
    problem : ReducedProblem
        The problem with its constraints, geometric and standard.
    solver : str
        A backend that reads the assembled matrices (``"clarabel"`` or ``"osqp"``).
    settings : mapping, optional
        The backend's own settings, for every QP, over :data:`STEP_SETTINGS` (OSQP's
        iteration limit raised to 10⁶).
    body : array_like, shape (M, 2), optional
        Convex polygon of the carried body, in start-frame coordinates. The protected
        shape is the convex hull of it and the agents; without it, of the agents.
    mode : {"exact", "conservative"}
        Sequential convex programming, or one QP with a disc of the shape's radius.
    initial : Plan or (centroid, heading), optional
        Route to start from (its lines, in conservative mode); default the
        unconstrained optimum, or with a corridor the route through the overlaps.
    max_steps : int, optional
        Convex steps allowed in all, the searches included (default
        :data:`MAX_TOTAL_STEPS`); the first run gets at most :data:`MAX_STEPS` of them.
        The searches only ever replace the plan by a cheaper converged one, so a
        budget that ends them early still returns a plan that passed the dense check.
    screen : bool
        Leave far region rows out of the first run's steps too (see
        :data:`.exact.SCREEN`): for a start that is already a plan, such as a route
        plan of the global mode.
    search : bool
        After the first converged plan, search other line patterns round the
        obstacles (:func:`.searches.line_search`); a re-planning tick from the last
        plan skips it.
    search_below : float, optional
        Run the line-pattern search only if the first plan costs less than this (the
        global mode's other starts, against the plan it already has: the search
        gains fractions of a percent); the first run stops early once out of reach
        of it (:data:`REACH`), and then raises :class:`ConvergenceError`.
    ground : optional
        Across terrain: each interval's factor and the convex ground that holds it
        (:data:`.setup.Ground`); the cost is charged by it and each interval kept on it.

    Returns
    -------
    Plan
        With ``mode``, ``body`` and ``scp`` (an :class:`SCPInfo`) filled in.

    Raises
    ------
    InfeasibleError
        A start or goal pose violates a constraint, corridor regions do not
        overlap, or the conservative QP is infeasible.
    ConvergenceError
        The exact mode ran out of steps (or of ``max_steps``) before converging, or
        its steps settled where the constraints are still violated (the message says
        what was tried); without ``initial``, only once the runs from the alternative
        starts (the heading turned either way, by up to :data:`TURN_BUMP`, and the
        violated lines pushing to either side) end so too.
    """
    stage = first_plan(problem, solver, settings, body, mode, initial, max_steps=max_steps,
                       screen=screen, search_below=search_below, ground=ground)
    return finish_plan(stage, search=search, search_below=search_below)


@dataclass
class FirstPlan:
    """A geometric mode's first plan (:func:`first_plan`) and what the line-pattern
    search and the outcome need of it (:func:`finish_plan`)."""

    setup: Setup
    mode: str
    solver: str
    best: Run
    switches: list[list[int]]
    penalty: float
    budget: int
    tried: int
    first_plan_steps: int
    first_plan_time: float
    corridor_time: float


def first_plan(problem: ReducedProblem, solver: str = "clarabel",
               settings: Mapping[str, Any] | None = None, body: ArrayLike | None = None,
               mode: str = "exact", initial: Any = None, *, max_steps: int | None = None,
               screen: bool = False, search_below: float | None = None,
               ground: Ground | None = None) -> FirstPlan:
    """The first run of :func:`plan_geometric` (with its other starts) and the corridor
    search: the parameters are its own."""
    if mode not in LOCAL_MODES:
        raise FormqpError(f"mode: expected one of {', '.join(map(repr, LOCAL_MODES))}, "
                          f"got {mode!r}")
    setup = make_setup(problem, solver, settings, body, ground)
    check_setup_ends(setup)
    if setup.corridors and initial is None:
        start, switches = corridor_route(setup)
    else:
        start = straight_route(setup) if initial is None else initial_route(setup, initial)
        switches = corridor_route(setup)[1]
    penalty = 1e3 * setup.cost_scale / setup.length_scale

    def run(sw: list[list[int]], frm: tuple[NDArray, NDArray], steps: int,
            beat: float | None = None) -> Run:
        if mode == "conservative":
            return run_conservative(setup, start, sw)
        return run_exact(setup, *frm, sw, penalty, max_steps=steps, screen=screen, beat=beat,
                      reach=REACH)

    budget = MAX_TOTAL_STEPS if max_steps is None else max_steps
    t0 = time.perf_counter()
    best = run(switches, start, min(MAX_STEPS, budget),
               search_below if REACH is not None and not setup.corridors else None)
    if mode == "exact" and initial is None and not best.converged and best.stalled:
        # The steps settled short of a plan, which is no proof that none exists.
        best = _other_starts(setup, best, switches, start, penalty, budget)
    first_plan_steps = setup.steps if best.converged else 0
    t1 = time.perf_counter()
    tried = 1
    if setup.corridors and (best.converged or mode == "conservative"):
        best, switches, tried = switch_search(setup, run, best, switches, MAX_STEPS // 2,
                                               budget)
    return FirstPlan(setup, mode, solver, best, switches, penalty, budget, tried,
                     first_plan_steps, t1 - t0, time.perf_counter() - t1)


def finish_plan(stage: FirstPlan, search: bool = True, search_below: float | None = None,
                searched: list[Run] | None = None) -> Plan:
    """The line-pattern search from a first plan (as :func:`plan_geometric` runs it, with
    its ``search`` and ``search_below``) and the outcome: the plan, or the error of a
    first run that found none.

    ``searched`` holds the plans a line-pattern search has started from or ended at
    (the global mode's earlier starts). A first plan that is one of them
    (:func:`_same_plan`) gets no search: from a start it would repeat that search, and
    from an end it would try the shifts that already failed there. A search run here
    appends its start and end."""
    setup, mode, best = stage.setup, stage.mode, stage.best
    t1 = time.perf_counter()
    shifts = 0
    if mode == "exact" and best.converged and search \
            and any(isinstance(c, Obstacle) for c in setup.geometric) \
            and (search_below is None or best.cost < search_below) \
            and not (SEARCH_ONCE and any(_same_plan(setup, best, other)
                                         for other in searched or ())):
        first = best
        best, shifts = line_search(setup, best, stage.switches, stage.penalty, stage.budget)
        if searched is not None:
            searched.extend((first, best))
    K = setup.problem.steps
    switches = stage.switches
    info = SCPInfo(
        mode=mode, converged=best.converged, iterations=setup.steps, accepted=best.accepted,
        trust_region=best.trust, qp_time=setup.qp_time, max_violation=best.violation,
        penalty=stage.penalty if mode == "exact" else 0.0, history=tuple(best.history),
        corridors=region_of_nodes(switches, K) if setup.corridors else (),
        switch_nodes=tuple(tuple(int(s) for s in sw) for sw in switches)
        if setup.corridors else (), assignments_tried=stage.tried, line_shifts_tried=shifts,
        first_plan_steps=stage.first_plan_steps, first_plan_time=stage.first_plan_time,
        search_time=stage.corridor_time + time.perf_counter() - t1,
        qp_statuses=tuple(sorted(setup.statuses.items())))
    if not best.converged:
        _fail(setup, best, mode, stage.solver, stage.tried, info)
    return setup.plan_of(best.centroid, best.heading, best.solution, mode, info)


def _same_plan(setup: Setup, a: Run, b: Run) -> bool:
    """Whether two converged runs ended at one plan: costs equal to
    :data:`SAME_COST` (relative) and poses within :data:`.exact.SAME_POSE`."""
    if a.centroid.shape != b.centroid.shape \
            or abs(a.cost - b.cost) > SAME_COST * max(abs(a.cost), setup.cost_scale):
        return False
    return near_poses(setup, (a.centroid, a.heading), (b.centroid, b.heading), SAME_POSE)


def _other_starts(setup: Setup, best: Run, switches: list[list[int]],
                  start: tuple[NDArray, NDArray], penalty: float, limit: int) -> Run:
    """Exact runs from the alternatives to the default start (:func:`_alternatives`),
    within ``limit`` steps in all: the first that converges, else the run that failed."""
    for (centroid, heading), angles in _alternatives(setup, switches, start):
        if setup.steps >= limit:
            break
        try:
            res = run_exact(setup, centroid, heading, switches, penalty,
                         min(MAX_STEPS, limit - setup.steps),
                         angles=angles)
        except (InfeasibleError, SolverError):
            continue
        if res.converged:
            return res
    return best


def _alternatives(setup: Setup, switches: list[list[int]], start: tuple[NDArray, NDArray]
                  ) -> Iterator[tuple[tuple[NDArray, NDArray], NDArray | None]]:
    """Starts (route, line angles or None) where the default one settled short of a plan.

    * The route with the heading bumped one way, then the other: on a symmetric
      passage (a pipe through a door) the straight route gives the heading no
      first-order gradient, so the steps cannot choose a side.
    * The route with every line it violates pushing the shape to one side of it, then
      the other: a line on an interval where the shape overlaps an obstacle starts
      pushing it away from the obstacle's centroid, so on a route through a box's
      centre the lines before and after the centre point against each other and
      wedge the path there.
    """
    centroid, heading = start
    s = setup.problem.times / setup.problem.duration
    for sign in (1.0, -1.0):
        yield (centroid, heading + sign * TURN_BUMP * np.sin(np.pi * s)), None
    rows, lines = build_rows(setup, centroid, heading, switches, conservative=False)
    bad = lines.violation(rows, centroid, heading) > 0.0
    if not bad.any():
        return
    d = centroid[-1] - centroid[0]
    side = np.array([-d[1], d[0]]) / max(float(np.linalg.norm(d)), 1e-300)
    for sign in (1.0, -1.0):
        yield start, np.where(bad, np.arctan2(sign * side[1], sign * side[0]), lines.angle)


def _fail(setup: Setup, best: Run, mode: str, solver: str, tried: int,
          info: SCPInfo) -> NoReturn:
    """The error for a run that found no plan: infeasible where the steps settled at a
    violation (or the conservative plan violates), else not converged."""
    where = f" ({best.worst})" if best.worst else ""
    summary = (f"after {setup.steps} convex steps ({best.accepted} accepted) with "
               f"{solver}, heading trust region {TRUST_START:g} rad at the start and "
               f"{best.trust:.3g} rad at the end, {tried} corridor assignment(s) tried")
    if mode == "conservative":
        raise InfeasibleError(
            f"conservative mode: the plan violates a constraint by {best.violation:.3g} m"
            f"{where}; try mode='exact'", constraints=(best.worst,))
    if best.stalled and best.slack > 1e-6 * setup.length_scale:
        # Local steps that settle prove nothing about other routes: not an InfeasibleError.
        hints = narrow_gaps(setup)
        raise ConvergenceError(
            f"exact mode found no plan that meets the constraints: {summary}; the "
            f"steps settled where the rows are still violated by {best.slack:.3g} m "
            f"(summed over lines), worst violation {best.violation:.3g} m{where}"
            + ("; " + "; ".join(hints) if hints else "")
            + "; a local search that stops does not show that no plan exists: "
              "mode='global' searches every route (or give an initial route)", info)
    raise ConvergenceError(
        f"exact mode did not converge: {summary}; last violation "
        f"{best.violation:.3g} m{where}", info)
