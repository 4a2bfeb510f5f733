r"""The global mode: a route through configuration-space cells, then the exact polish.

1. **Cells** (:mod:`.cells`): the heading range (both turning directions, a
   quarter turn beyond the start and goal headings, half a turn once refined) cut
   into slices of at most ``width``; per slice the free centroids decomposed into
   convex polygons.
2. **Routes** (:mod:`.graph`): the k shortest cell sequences from the start pose
   to the goal pose, in the plane of ``(c, s θ)``, ``s = √(I/M)``.
3. **One QP per route** (:mod:`.routes`): linear rows only; the cheapest route
   plan is clear by construction, between nodes too.
4. **Polish**: the exact mode (:func:`plan_geometric` with ``mode="exact"``)
   started from that plan (and from the next cheapest route's, when it goes
   another way at a similar cost) removes the cells' conservatism. The result is
   never worse than the route plan: if the polish fails or costs more, the route
   plan is returned (checked densely like every plan). When no route plan meets the
   standard constraints (a speed limit with too little time in some cell), the
   polish starts from a route plan without them, and last from the straight line.
   Each polish from a route plan has a budget of :data:`POLISH_STEPS` convex steps.
   Each start's first run comes first, then the line-pattern searches from the
   cheapest first plan up.

When the cell graph has no route, the slices are halved, down to
:data:`MIN_WIDTH`; only when even the finest has no route is the problem reported
infeasible, with the narrowest passage and the shape's smallest width. A failure of
the QPs or of the polish is never reported as infeasibility.

Regions and obstacles with a time window are active in *phases*
(:func:`phases`): the runs of intervals that overlap the same windows, since an
interval that overlaps a window is bound by it for all of it. Each phase has its own
cells (:func:`.cells.phased`), a route visits the phases in order, passing from a
cell of one to an overlapping cell of the next at the phase's last node
(:mod:`.graph`), and the route QP pins every node to a cell of its phase
(:mod:`.routes`). A window of one instant at a node binds that node alone: a phase of
that one node. With corridors kept as chains of regions visited in order, the global
mode runs the exact mode and the plan says ``mode="exact"``.
:func:`formqp.plan` hands a corridor to the global mode as the union of its regions
(:mod:`.clutter`), which has cells.

Across terrain (``terrain=``) each cell is cut by the ground under it
(:func:`.cells.on_ground`): a cell of free poses on one kind of ground, with its
factor :math:`w`. Routes weigh lengths by :math:`\sqrt{w}` and each route QP charges
every interval by its cell's factor (:mod:`.routes`). The polish starts from the
cheapest route plan with every interval kept on ground of its factor there (a convex
piece of the ground, :func:`.terrain.ground_cells`, that holds both its nodes, else
its route cell) and charged by it, so its cost stays exact; it removes the free
cells' conservatism, not the choice of ground. Ground of factor 1 everywhere is no
terrain: the plan is the plain global mode's.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import ConvergenceError, FormqpError, InfeasibleError, SolverError
from ..geometry import halfplanes, separation
from ..model.constraints import Constraint
from ..model.problem import ReducedProblem
from ..model.regions import Obstacle, Region
from ..model.terrain import Terrain
from ..qp.assembly import QP, assemble
from ..recovery.info import RouteInfo
from ..recovery.plan import Plan
from ..solvers import get_solver, is_installed
from ..solvers.base import Solution
from .cells import (
    BACKOFF,
    Cell,
    CellSet,
    build_cells,
    heading_cells,
    on_ground,
    phased,
    route_shapes,
    slice_edges,
)
from .graph import Route, cell_routes, route_graph, with_end_cells
from .modes import FirstPlan, finish_plan, first_plan, plan_geometric
from .routes import RESPLITS, RoutePlan, resplit, solve_route
from .searches import MAX_TOTAL_STEPS
from .setup import (
    GEOMETRIC,
    STEP_SETTINGS,
    Ground,
    check_ends,
    dense_violation,
    protected_shape,
    require_matrices,
    smallest_width,
)
from .terrain import ground_cells

__all__ = ["MIN_WIDTH", "POLISH_STEPS", "ROUTES", "WIDTH", "admissible_box", "no_route_error",
           "phases", "plan_global", "search_routes"]

#: Default and finest heading slice width (radians).
WIDTH = math.radians(10.0)
MIN_WIDTH = WIDTH / 8
#: Routes solved (distinct cell sequences among the shortest).
ROUTES = 5
#: Convex steps allowed to each polish, its line-pattern search included (else up to
#: the exact mode's 400): on scripts/bench_global.py 150 lost no cost against the
#: unbounded search, 80 lost 0.45 % on a Z passage, whose first plan took 63 steps.
POLISH_STEPS = 150
#: Backend of the route QPs when installed (linear rows only; PIQP solves them about
#: three times faster than Clarabel at K = 100 and the polish starts from its plan).
ROUTE_SOLVER = "piqp"
#: A second route is polished too when its plan costs at most this times the first's.
SECOND = 1.25
#: The line-pattern search from a dearer start's first plan (the searches run from the
#: cheapest first plan up) runs only when that plan is within this (relative) of the
#: best polished plan so far, since the search gains fractions of a percent (at most
#: 0.9 % on the held-out cases and 0.6 % on a door, from plans that the first start's
#: polish already beat); None: always.
SEARCH_WITHIN: float | None = 5e-3
#: Move the switches of a route plan to its own arc length (:func:`.routes.resplit`)
#: only when its first solve costs at most this times the cheapest route's: the others
#: cannot be polished (:data:`SECOND`) and the moves gain a few percent. None: every
#: route's.
RESPLIT_WITHIN: float | None = 1.5
#: Heading range beyond the start and goal headings, both ways (radians): a quarter
#: turn at the first resolution (a shape symmetric under a half turn, such as a pipe
#: or a table, takes every orientation in it), a half turn at the finer ones.
TURN_MARGIN = (math.pi / 2, math.pi)
#: Containment tolerance relative to the length scale; the dense check's too.
TOL = 1e-9


def _supported(problem: ReducedProblem) -> bool:
    """Whether the constraints have cells: convex regions and obstacles (corridors
    come as the walls of their union)."""
    geo = [c for c in problem.constraints if isinstance(c, GEOMETRIC)]
    return all(isinstance(c, Region | Obstacle) for c in geo)


def _lone_nodes(con: Constraint, times: NDArray[np.float64]) -> NDArray[np.bool_]:
    """The nodes of the window that are an end of no interval that overlaps it (a
    window of one instant at a node binds that node alone)."""
    nodes = con.node_mask(times)
    covered = np.zeros(times.size, bool)
    steps = con.overlap_mask(times)
    covered[:-1] |= steps
    covered[1:] |= steps
    return nodes & ~covered


def phases(problem: ReducedProblem) -> tuple[tuple[int, ...], list[list[Any]]]:
    """The time phases: runs of intervals over which the same regions and obstacles
    are active (an interval that overlaps a constraint's window is bound by it for all
    of it, :meth:`Constraint.overlap_mask`), and a phase of one node where a window of
    one instant binds that node alone (with what binds the intervals beside it).

    Returns
    -------
    nodes : tuple of int
        The first node of each phase, then ``K``: phase ``p`` spans the nodes
        ``nodes[p] … nodes[p + 1]`` (one node, ``nodes[p] == nodes[p + 1]``, for a
        phase of one instant).
    active : list of list
        The constraints active in each phase.
    """
    geo = [c for c in problem.constraints if isinstance(c, Region | Obstacle)]
    K = problem.steps
    if not geo:
        return (0, K), [[]]
    on = np.stack([c.overlap_mask(problem.times) for c in geo], axis=1)      # (K, G)
    lone = np.stack([_lone_nodes(c, problem.times) for c in geo], axis=1)   # (K+1, G)
    side = np.zeros((K + 2, len(geo)), bool)
    side[1:-1] = on
    at_node = side[:-1] | side[1:] | lone            # node k: the intervals beside it
    cuts = set(int(k) for k in np.flatnonzero(np.any(on[1:] != on[:-1], axis=1)) + 1)
    instants = set(int(k) for k in np.flatnonzero(lone.any(axis=1)))
    bounds = sorted(cuts | instants | {0, K})
    nodes: list[int] = []
    active: list[NDArray[np.bool_]] = []
    for k0 in bounds[:-1]:
        if k0 in instants:
            nodes.append(k0)
            active.append(at_node[k0])
        nodes.append(k0)
        active.append(on[k0])
    if K in instants:
        nodes.append(K)
        active.append(at_node[K])
    return (*nodes, K), [[c for c, a in zip(geo, on_p, strict=True) if a] for on_p in active]


def _narrowest(obstacles: list[Obstacle], regions: list[Region]) -> tuple[float, str]:
    """The smallest gap between two obstacles, or an obstacle and a region's edge."""
    best, where = math.inf, ""
    for i, a in enumerate(obstacles):
        for b in obstacles[i + 1:]:
            gap = float(separation(a.array, b.array)[1]) - a.clearance - b.clearance
            if 0.0 < gap < best:
                best, where = gap, f"between {a.label()} and {b.label()}"
        for r in regions:
            normals, offsets = halfplanes(r.array)
            gaps = offsets - (a.array @ normals.T).max(axis=0) - a.clearance
            gap = float(gaps.min())
            if 0.0 < gap < best:
                best, where = gap, f"between {a.label()} and the edge of {r.label()}"
    return best, where


def no_route_error(problem: ReducedProblem, shape: NDArray, width: float) -> InfeasibleError:
    """The error when the cells at slices down to ``width`` connect no route."""
    obstacles = [c for c in problem.constraints if isinstance(c, Obstacle)]
    regions = [c for c in problem.constraints if isinstance(c, Region)]
    gap, where = _narrowest(obstacles, regions)
    passage = (f"the narrowest passage is {gap:.4g} m ({where})" if where else
               "no passage between the constraints was found")
    labels = tuple(c.label() for c in (*obstacles, *regions))
    return InfeasibleError(
        f"no route exists: the configuration-space cells (heading slices down to "
        f"{math.degrees(width):.3g}°) connect no path from the start pose to the goal "
        f"pose; {passage}, and the protected shape's smallest width is "
        f"{smallest_width(shape):.4g} m", constraints=labels)


def admissible_box(problem: ReducedProblem, shape: NDArray, length: float
         ) -> tuple[float, float, float, float]:
    """Admissible centroids without a region: a box round the start, goal and
    obstacles, wide enough for the shape to pass round any of them."""
    f = problem.formation
    pts = [f.start_centroid[None, :2], f.goal_centroid[None, :2]]
    pts += [c.array for c in problem.constraints if isinstance(c, Obstacle)]
    clear = max((c.clearance for c in problem.constraints if isinstance(c, Obstacle)),
                default=0.0)
    allp = np.concatenate(pts)
    margin = 2.0 * float(np.linalg.norm(shape, axis=1).max()) + clear + 0.5 * length
    lo, hi = allp.min(axis=0) - margin, allp.max(axis=0) + margin
    return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


def _cells(problem: ReducedProblem, shape: NDArray, width: float, margin: float,
           length: float) -> CellSet:
    """The cells of every time phase (one phase without windows), on one box and one
    set of heading slices."""
    turn = problem.heading_change
    edges = slice_edges(min(0.0, turn) - margin, max(0.0, turn) + margin, width)
    box = admissible_box(problem, shape, length)
    nodes, active = phases(problem)
    sets = [build_cells(shape, [(c.array, c.clearance) for c in on if isinstance(c, Obstacle)],
                        [c.array for c in on if isinstance(c, Region)], box, edges, length)
            for on in active]
    return sets[0] if len(sets) == 1 else phased(sets, nodes)


def _end_cells(problem: ReducedProblem, shape: NDArray, cells: CellSet,
               ends: tuple[tuple[NDArray, float], tuple[NDArray, float]], length: float,
               tol: float, terrain: tuple[Terrain, ...] = ()) -> list[Cell]:
    """For an end pose that no cell of its phase holds: the convex pieces of the free
    centroids at its own heading that hold it (see :func:`.graph.with_end_cells`)."""
    box = admissible_box(problem, shape, length)
    _, active = phases(problem)
    out: list[Cell] = []
    for (c, th), phase in zip(ends, (0, cells.phases - 1), strict=True):
        centroid = np.asarray(c, float)
        if any(cell.phase == phase and cell.contains(centroid, th, tol)
               for cell in cells.cells):
            continue
        on = active[phase]
        out += heading_cells(shape, [(o.array, o.clearance) for o in on
                                     if isinstance(o, Obstacle)],
                             [r.array for r in on if isinstance(r, Region)], box,
                             (centroid, th), length, tol, terrain, phase=phase)
    return out


def _route_plan(problem: ReducedProblem, rp: RoutePlan, body: NDArray | None,
                terrain: tuple[Terrain, ...] = ()) -> Plan:
    return Plan(formation=problem.formation, times=problem.times, centroid=rp.centroid,
                heading=rp.heading, solution=rp.solution, constraints=problem.constraints,
                body=body, mode="global", terrain=terrain,
                ground=(None if not terrain else
                        np.ones(problem.steps) if rp.factor is None else rp.factor))


def _best_route(problem: ReducedProblem, cells: CellSet, routes: list[Route], scale: float,
                solve: Any, body: NDArray | None, tol: float
                ) -> tuple[list[RoutePlan], RoutePlan | None, int]:
    """The feasible route plans that the polish and the outcome use (those
    :func:`_starts` picks), cheapest first, each clear on the dense check; the
    cheapest loose one (standard constraints ignored, a start for the polish); and
    the QPs solved."""
    standard = tuple(c for c in problem.constraints if not isinstance(c, GEOMETRIC))
    base = assemble(replace(problem, constraints=standard))
    bare = assemble(replace(problem, constraints=())) if standard else None
    plans: list[RoutePlan] = []
    loose: RoutePlan | None = None
    qps = 0
    resplits = 0 if RESPLIT_WITHIN is not None else RESPLITS
    for route in routes:
        rp = solve_route(base, cells, route, scale, solve, bare, resplits=resplits)
        if rp is None:
            continue
        qps += rp.qps
        if not rp.feasible:
            if loose is None or rp.cost < loose.cost:
                loose = rp
            continue
        plans.append(rp)
    if RESPLIT_WITHIN is not None and plans:
        # Only the routes that may end up polished are worth moving their switches.
        bar = RESPLIT_WITHIN * min(rp.cost for rp in plans)
        for i, rp in enumerate(plans):
            if rp.cost <= bar:
                plans[i] = resplit(base, cells, rp, scale, solve)
                qps += plans[i].qps - rp.qps
    radius = float(np.linalg.norm(protected_shape(problem, body)[1], axis=1).max())
    return _clear(problem, body, tol, sorted(plans, key=lambda rp: rp.cost), radius), \
        loose, qps


def _clear(problem: ReducedProblem, body: NDArray | None, tol: float,
           plans: list[RoutePlan], radius: float) -> list[RoutePlan]:
    """The plans :func:`_starts` takes from ``plans`` (cheapest first) once those that
    fail the dense check are left out, checking only the candidates: route plans are
    clear by construction, and the check guards the construction itself."""

    def clear(rp: RoutePlan) -> bool:
        return dense_violation(problem, body, rp.centroid, rp.heading)[0] <= tol

    at = next((i for i, rp in enumerate(plans) if clear(rp)), None)
    if at is None:
        return []
    first = plans[at]
    for rp in plans[at + 1:]:
        apart = float(np.linalg.norm(rp.centroid - first.centroid, axis=1).max())
        if rp.cost <= SECOND * first.cost and apart > radius and clear(rp):
            return [first, rp]
    return [first]


def _starts(plans: list[RoutePlan], loose: RoutePlan | None, radius: float
            ) -> list[RoutePlan]:
    """Route plans to polish: the cheapest, and the next cheapest when it is within
    :data:`SECOND` of it and goes another way (its path strays from the first's by
    more than the shape's radius): the polish keeps a route's side of each obstacle,
    and the cells' conservatism may rank the two sides wrongly."""
    if not plans:
        return [] if loose is None else [loose]
    out = [plans[0]]
    for rp in plans[1:]:
        apart = float(np.linalg.norm(rp.centroid - plans[0].centroid, axis=1).max())
        if rp.cost <= SECOND * plans[0].cost and apart > radius:
            out.append(rp)
            break
    return out


def _polish(problem: ReducedProblem, solver: str, settings: Mapping[str, Any] | None,
            body: ArrayLike | None, start: Any, steps: int, ground: Ground | None = None
            ) -> tuple[Plan | None, str, int]:
    """The exact mode from ``start`` (across terrain on ``ground``): ``(plan or None,
    error or "", QPs if known)``."""
    try:
        # A start from a plan: far region rows can be screened from the first step.
        p = plan_geometric(problem, solver, settings, body, mode="exact",
                           initial=start, max_steps=steps, screen=start is not None,
                           ground=ground)
        return p, "", p.scp.iterations if p.scp is not None else 0
    except (InfeasibleError, ConvergenceError, SolverError) as exc:
        info = getattr(exc, "info", None)
        return None, f"{type(exc).__name__}: {exc}", getattr(info, "iterations", 0)


def plan_global(problem: ReducedProblem, solver: str = "clarabel",
                settings: Mapping[str, Any] | None = None, body: ArrayLike | None = None,
                initial: Any = None, width: float = WIDTH, routes: int = ROUTES,
                polish_steps: int | None = None, terrain: tuple[Terrain, ...] = ()) -> Plan:
    """Plan under regions and obstacles by a global route, then the exact polish.

    Parameters
    ----------
    problem, solver, settings, body
        As for :func:`plan_geometric`.
    initial : Plan or (centroid, heading), optional
        A further start for the polish; the cheaper polished plan is kept.
    width : float
        Largest heading slice (radians); halved while no route is found, down to
        ``width / 8``.
    routes : int
        Distinct cell sequences sought by each of the two searches for alternatives
        (see :func:`.graph.cell_routes`); the union is solved.
    polish_steps : int, optional
        Convex steps allowed to each polish, its first run and its line-pattern
        search (default :data:`POLISH_STEPS`). A polish that has not converged when
        they run out gives nothing and the route plan stands; one cut short in its
        search gives its best converged plan. Either way the plan passed the dense
        check and costs no more than the route plan.
    terrain : tuple of Terrain
        Ground with energy factors (see the module); the plan has ``ground`` and
        ``terrain`` set.

    Returns
    -------
    Plan
        ``mode="global"`` with ``route`` (a :class:`RouteInfo`), and ``scp`` when the
        polish gave the plan; ``mode="exact"`` when the constraints have no cells
        (corridors as chains), see the module's notes.

    Raises
    ------
    InfeasibleError
        A start or goal pose is not clear, or no route exists at the finest slices.
    ConvergenceError
        Routes exist but no route QP gave a plan and neither did the polish from the
        straight line (a local failure, not a proof of infeasibility).
    """
    if not _supported(problem):
        if terrain:
            raise FormqpError("terrain: these regions have no cells for the global mode "
                              "(corridors as chains), and the exact mode has no model of "
                              "terrain")
        return plan_geometric(problem, solver, settings, body, mode="exact", initial=initial)
    require_matrices(solver)
    f = problem.formation
    body_arr, shape, length = protected_shape(problem, body)
    tol = TOL * length
    check_ends(problem, shape, length, body_arr)
    scale = math.sqrt(f.inertia / f.mass)
    route_solver = ROUTE_SOLVER if is_installed(ROUTE_SOLVER) else solver
    run = get_solver(route_solver)
    # The user's settings are for their backend, the polish's.
    options = ({**STEP_SETTINGS.get(solver, {}), **(settings or {})}
               if route_solver == solver else {})

    def solve(qp: QP) -> Solution:
        return run(qp, **options)

    cells, found, w, t_cells, t_graph = search_routes(problem, shape, width, routes, scale,
                                                      length, terrain=terrain)
    if not found:
        raise no_route_error(problem, shape, w)
    t = time.perf_counter()
    plans, loose, qps = _best_route(problem, cells, found, scale, solve, body_arr, tol)
    t_route = time.perf_counter() - t
    t = time.perf_counter()
    best = plans[0] if plans else None
    budget = POLISH_STEPS if polish_steps is None else polish_steps
    # Ground of factor 1 everywhere is no terrain: the plain polish.
    rough = any(float(t.factor) != 1.0 for t in terrain)
    polished, polished_from, errors, counts = (
        _polish_terrain(problem, solver, settings, body, best or loose, cells, terrain,
                        length, budget)
        if rough else
        _polish_routes(problem, solver, settings, body, plans, loose, shape, initial, budget))
    if best is None and polished is None and not rough:
        # No route plan met the standard constraints and no polish of a loose one
        # converged: the exact mode from the straight line is the last try.
        polished, err, n = _polish(problem, solver, settings, body, None, MAX_TOTAL_STEPS)
        counts = (counts[0] + 1, counts[1] + n)
        if err:
            errors.append(err)
    t_polish = time.perf_counter() - t
    if best is None and polished is None:
        raise ConvergenceError(
            f"global mode: {len(found)} route(s) through the cells exist, but no route QP "
            f"gave a plan ({qps} QPs with {route_solver})"
            + (" across the terrain" if terrain else ", and no polish did")
            + (f" ({'; '.join(errors)})" if errors else ""), None)
    use_polish = polished is not None and (best is None or polished.cost <= best.cost)
    chosen = (polished_from or best or loose) if use_polish else best
    ids = chosen.route.cells if chosen is not None else ()
    info = RouteInfo(
        cells=len(cells), slice_width=w, route=ids,
        **route_shapes(cells, ids),
        switch_nodes=chosen.switches if chosen is not None else (),
        routes_tried=len(found), route_qps=qps,
        route_cost=best.cost if best is not None else math.nan,
        polished=use_polish,
        polish_steps=polished.scp.iterations if polished is not None and polished.scp else 0,
        polish_error="; ".join(errors) if not use_polish else "",
        cells_time=t_cells, graph_time=t_graph, route_time=t_route, polish_time=t_polish,
        polishes=counts[0], polish_qps=counts[1])
    if use_polish:
        assert polished is not None
        return replace(polished, mode="global", route=info, terrain=terrain,
                       ground=np.ones(problem.steps) if terrain and not rough
                       else polished.ground)
    assert best is not None
    return replace(_route_plan(problem, best, body_arr, terrain), route=info)


def search_routes(problem: ReducedProblem, shape: NDArray[np.float64], width: float,
                  routes: int, scale: float, length: float,
                  adapt: Callable[[CellSet], CellSet] | None = None,
                  terrain: tuple[Terrain, ...] = ()
                  ) -> tuple[Any, list[Route], float, float, float]:
    """Cells (cut by the ground of ``terrain``, then passed through ``adapt`` when
    given) and routes through them, the slices halved while none is found: ``(cells,
    routes, slice width, cells time, graph time)``."""
    f = problem.formation
    t_cells = t_graph = 0.0
    w = width
    while True:
        t = time.perf_counter()
        cells = on_ground(_cells(problem, shape, w, TURN_MARGIN[w < width], length),
                          terrain, length)
        if adapt is not None:
            cells = adapt(cells)
        t_cells += time.perf_counter() - t
        t = time.perf_counter()
        # Alternatives that go round the other way, and ones that turn otherwise.
        found: list[Route] = []
        # With time phases, also routes that weigh each phase's lengths by the time
        # it has (see :func:`.graph.cell_routes`).
        timed: list[NDArray[np.float64] | None] = [None]
        if cells.phases > 1:
            # A phase of one instant has no time to move in: its lengths count most.
            spans = np.diff(problem.times[list(cells.phase_nodes)])
            timed.append(np.maximum(spans, 1e-3 * spans.max()))
        ends = (f.start_centroid, 0.0), (f.goal_centroid, problem.heading_change)
        # An end may touch what the backed-off cells keep away from, or lie where no
        # slice is clear but its own heading is.
        end_tol = (1e-7 + 2.0 * BACKOFF) * length
        cells, crossed = with_end_cells(cells, _end_cells(problem, shape, cells, ends,
                                                          length, end_tol, terrain),
                                        1e-7 * length)
        graph = route_graph(cells, *ends, scale, 1e-7 * length, crossed, end_tol)
        for durations in timed:
            for spread in (True, False):
                for route in cell_routes(cells, *ends, scale, routes, 1e-7 * length, spread,
                                         durations, graph):
                    if all(route.cells != r.cells for r in found):
                        found.append(route)
        t_graph += time.perf_counter() - t
        if found or w <= MIN_WIDTH * (1 + 1e-9):
            return cells, found, w, t_cells, t_graph
        w /= 2


def _polish_routes(problem: ReducedProblem, solver: str, settings: Mapping[str, Any] | None,
                   body: ArrayLike | None, plans: list[RoutePlan], loose: Any,
                   shape: NDArray[np.float64], initial: Any, steps: int
                   ) -> tuple[Plan | None, RoutePlan | None, list[str], tuple[int, int]]:
    """The cheapest polish of the route plans worth polishing (and of ``initial``):
    ``(plan or None, the route plan it came from, the polishes' errors, (polishes,
    their QPs))``.

    Every start's first run comes first; the line-pattern searches then run from the
    cheapest first plan up, each later one only within :data:`SEARCH_WITHIN` of the
    best plan so far: the route that ranks first need not give the cheaper first
    plan."""
    radius = float(np.linalg.norm(shape, axis=1).max())
    starts: list[Any] = [(rp, (rp.centroid, rp.heading))
                         for rp in _starts(plans, loose, radius)]
    if initial is not None:
        starts.append((None, initial))
    errors: list[str] = []
    firsts: list[tuple[RoutePlan | None, FirstPlan]] = []
    qps = 0
    for rp, start in starts:
        converged = [st.best.cost for _, st in firsts if st.best.converged]
        below = None if not converged or SEARCH_WITHIN is None \
            else min(converged) * (1.0 + SEARCH_WITHIN)
        try:
            # A start from a plan: far region rows can be screened from the first step.
            firsts.append((rp, first_plan(problem, solver, settings, body, "exact", start,
                                          max_steps=steps, screen=True, search_below=below)))
        except (InfeasibleError, ConvergenceError, SolverError) as exc:
            errors.append(f"{type(exc).__name__}: {exc}")
    firsts.sort(key=lambda f: f[1].best.cost if f[1].best.converged else math.inf)
    polished: Plan | None = None
    polished_from: RoutePlan | None = None
    searched: list[Any] = []  # the plans a line-pattern search started from or ended at
    for rp, stage in firsts:
        below = None if polished is None or SEARCH_WITHIN is None \
            else polished.cost * (1.0 + SEARCH_WITHIN)
        try:
            p = finish_plan(stage, search_below=below, searched=searched)
        except (InfeasibleError, ConvergenceError, SolverError) as exc:
            errors.append(f"{type(exc).__name__}: {exc}")
            continue
        finally:
            qps += stage.setup.steps
        if polished is None or p.cost < polished.cost:
            polished, polished_from = p, rp
    return polished, polished_from, errors, (len(starts), qps)


def _ground_of(problem: ReducedProblem, terrain: tuple[Terrain, ...], cells: CellSet,
               rp: RoutePlan, length: float) -> Ground:
    """Each interval's factor in the route plan and a convex set of ground of that
    factor that holds both its nodes: a convex piece of the ground
    (:func:`.terrain.ground_cells`) when one does, else the interval's route cell."""
    pieces = ground_cells(problem, terrain)
    K = problem.steps
    factor = np.ones(K) if rp.factor is None else rp.factor
    bounds = [0, *rp.switches, K]
    tol = TOL * length
    out = []
    for r, ci in enumerate(rp.route.cells):
        for k in range(bounds[r], bounds[r + 1]):
            ends = rp.centroid[k:k + 2]
            held = next((g for g in pieces if g.factor == factor[k]
                         and np.all(ends @ g.normals.T <= g.offsets + tol)), cells.cells[ci])
            out.append((held.normals, held.offsets))
    return factor, out


def _polish_terrain(problem: ReducedProblem, solver: str, settings: Mapping[str, Any] | None,
                    body: ArrayLike | None, best: RoutePlan | None, cells: CellSet,
                    terrain: tuple[Terrain, ...], length: float, steps: int
                    ) -> tuple[Plan | None, RoutePlan | None, list[str], tuple[int, int]]:
    """The exact mode from the cheapest route plan (a loose one when none met the
    standard constraints) with each interval kept on the convex ground that holds it
    there and charged by its factor (the polish across terrain): as
    :func:`_polish_routes`."""
    if best is None:
        return None, None, [], (0, 0)
    p, err, n = _polish(problem, solver, settings, body, (best.centroid, best.heading), steps,
                        ground=_ground_of(problem, terrain, cells, best, length))
    return (None if p is None else replace(p, terrain=terrain)), best, \
        [err] if err else [], (1, n)
