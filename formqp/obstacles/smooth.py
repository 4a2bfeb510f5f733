r"""Smooth plans (``dynamics="acceleration"``) among regions, corridors and obstacles:
one convex problem per route through the global mode's cells.

With piecewise-constant accelerations the pose on interval :math:`k` is the
quadratic Bézier curve with control points

.. math::

    (c_k, \theta_k), \quad (c_k + \tfrac h2 v_k,\; \theta_k + \tfrac h2 \omega_k), \quad
    (c_{k+1}, \theta_{k+1}),

linear in the unknowns (:class:`~formqp.qp.acceleration.SmoothQuantities`). A
quadratic Bézier curve stays in the convex hull of its control points, and a cell
(:mod:`.cells`: a polygon of centroids times a heading slice, every pose of which
keeps the swept shape clear) is convex in ``(c, θ)``; so holding all three control
points of every interval in one cell of the route keeps the whole motion clear,
between nodes too, *exactly*: no sampling and no linearisation. Each route's
problem is the smooth problem's own (:func:`~formqp.qp.acceleration.
assemble_acceleration`, with its θ̇⁴ cones and the standard constraints read
through :data:`~formqp.qp.canon.CANON_METHODS`) plus those linear rows, so it stays
convex. The routes and switch nodes are the global mode's (:mod:`.graph`,
:mod:`.routes`); the switches start where a rest-to-rest move along the route's
length would pass each crossing (the cubic ``3s² − 2s³`` timing, else constant
speed) and are moved a few times while the cost falls.

The heading is always free here (unless the formation is a point): even without a
heading change a turn may pay, to fit through a door. The cheapest route plan that
passes the dense check is then polished (:mod:`.smooth_polish`): the exact mode's
sequential convex steps on the same smooth problem, its rows on the control points,
which removes the cells' conservatism and keeps the velocities continuous. The
polished plan is returned when it passes the dense check and costs no more, else the
route plan (:attr:`RouteInfo.polished` says which). Both are measured against the
IPOPT baseline (:mod:`formqp.bench.baselines.full_acceleration` with obstacles) by
``scripts/smooth_gap.py``, see docs/plans.md.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import replace
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from ..errors import ConvergenceError, SolverError
from ..model.dynamics import acceleration_problem
from ..model.problem import ReducedProblem
from ..qp.acceleration import AccelerationQP, SmoothQuantities, assemble_acceleration
from ..qp.assembly import QP, assemble, stack_csc
from ..recovery.info import RouteInfo
from ..recovery.plan import Plan, recover
from ..solvers import AUTO, accepts, get_solver, is_installed, pick
from ..solvers.base import Solution, Status
from .cells import BACKOFF, CellSet, route_shapes, widened
from .global_mode import (
    POLISH_STEPS,
    ROUTE_SOLVER,
    ROUTES,
    TOL,
    WIDTH,
    no_route_error,
    search_routes,
)
from .graph import Route
from .routes import RoutePlan, arc_switches, refine_switches, solve_route
from .setup import (
    GEOMETRIC,
    STEP_SETTINGS,
    check_ends,
    dense_violation,
    protected_shape,
    require_matrices,
)
from .smooth_polish import polish_smooth

__all__ = ["POLISH_ROUTES", "POLISH_WITHIN", "REFINE_QPS", "REFINE_ROUTES", "SMOOTH_ROUTES",
           "WIDEN_CELLS", "plan_smooth_global", "rest_timing", "smooth_route_qp"]

#: Routes sought by each search for alternatives (twice the velocity mode's
#: :data:`.global_mode.ROUTES`: a smooth plan's cost depends far more on the route,
#: and the polish starts from the cheapest few route plans; on the pipe through a thin
#: door the route plans cost 14.4 with 10 routes and 36.0 with 5, IPOPT 6.27).
SMOOTH_ROUTES = 2 * ROUTES
#: Cells widened (:func:`.cells.widened`) up to this many plain cells: the crossing
#: graph grows with the square of the overlaps (270 cells widened to 968 took 7 s to
#: connect on a triangle through a gap; 4380, the 30 time phases of a moving obstacle,
#: widened to 14982 and exhausted memory). Beyond it the routes use the plain cells.
WIDEN_CELLS = 600
#: Route plans polished (:func:`_polish_starts`): the cheapest, and the next cheapest
#: that cost at most ``POLISH_WITHIN`` times as much. Each polish takes about a second
#: where the cells and routes take ten or more; from door_pipe's cheapest route plan at
#: K = 100 the polish stopped at 0.19622, from the second (1.10 times dearer) at
#: 0.194806, IPOPT's cost.
POLISH_ROUTES = 3
POLISH_WITHIN = 1.25
#: Route plans whose switch nodes are refined (the cheapest first), and the QPs
#: each refinement may solve (:func:`.routes.refine_switches`).
REFINE_ROUTES = 3
REFINE_QPS = 60


def rest_timing(frac: NDArray[np.float64]) -> NDArray[np.float64]:
    """The time fraction at which a rest-to-rest move of least acceleration along a
    fixed path has covered ``frac`` of its length: the inverse of ``3t² − 2t³``."""
    s = np.clip(np.asarray(frac, dtype=float), 0.0, 1.0)
    return 0.5 - np.sin(np.arcsin(1.0 - 2.0 * s) / 3.0)


def smooth_route_qp(base: QP, cells: CellSet, route: Route, switches: tuple[int, ...]
                    ) -> QP:
    """``base`` (an :class:`AccelerationQP`) with every interval's three Bézier control
    points in its route cell: the intervals ``s_{r-1} … s_r − 1`` in cell ``r`` (so
    the switch node ``s_r`` lies in both cells)."""
    assert isinstance(base, AccelerationQP) and base.dynamics_problem is not None
    q = SmoothQuantities(base.dynamics_problem, base.index,  # type: ignore[arg-type]
                         base.rate_scale)
    K = base.problem.steps
    bounds = [0, *switches, K]
    blocks: list[sp.csr_matrix] = []
    lower: list[NDArray] = []
    upper: list[NDArray] = []
    dp = base.dynamics_problem
    # The fixed ends are clear and may touch the outside of the backed-off cell (the
    # route graph's end tolerance): their rows are left out, and so are the middle
    # control points of the end intervals at rest (c_0 + h/2 v_0 = c_0, likewise at K).
    rest = (not np.any(dp.start_velocity), not np.any(dp.goal_velocity))
    for r, ci in enumerate(route.cells):
        cell = cells.cells[ci]
        nodes = np.arange(bounds[r], bounds[r + 1] + 1)
        nodes = nodes[(nodes > 0) & (nodes < K)]
        steps = np.arange(bounds[r], bounds[r + 1])
        steps = steps[~(((steps == 0) & rest[0]) | ((steps == K - 1) & rest[1]))]
        hulls = [q.pose_hull(axis, nodes, steps) for axis in range(3)]
        for ex, ey, eth in zip(*hulls, strict=True):
            if not ex.size:
                continue
            blocks.append(_polygon_rows(ex, ey, cell.normals, base.n))
            upper.append(np.tile(cell.offsets, ex.size))
            lower.append(np.full(ex.size * cell.offsets.size, -np.inf))
            blocks.append(_lin_rows(eth.cols, eth.vals, base.n))
            lower.append(np.full(eth.size, cell.lo))
            upper.append(np.full(eth.size, cell.hi))
    extra, lo, hi = _merged(sp.vstack(blocks, format="csr"), np.concatenate(lower),
                            np.concatenate(upper), TOL * _length(base))
    label = len(base.labels)
    return replace(base, A=stack_csc([base.A, extra]),
                   l=np.concatenate([base.l, lo]), u=np.concatenate([base.u, hi]),
                   row_owner=np.concatenate([base.row_owner, np.full(extra.shape[0], label)]),
                   # Metres and radians: the user's units.
                   row_unit=None if base.row_unit is None else
                   np.concatenate([base.row_unit, np.ones(extra.shape[0])]),
                   labels=(*base.labels, "route cells (Bézier control points)"))


def _length(qp: QP) -> float:
    f = qp.problem.formation
    return max(1.0, float(np.linalg.norm(f.goal_centroid - f.start_centroid)), f.radius)


def _merged(rows: sp.csr_matrix, lower: NDArray, upper: NDArray, tol: float
            ) -> tuple[sp.csr_matrix, NDArray, NDArray]:
    """The rows with parallel ones merged into one (their bounds intersected), and an
    interval narrower than ``tol`` made an equality. A switch node lies in two cells
    that meet only on a face (the boundary heading of two slices, a shared edge):
    its two opposite half-planes leave no interior, which stalls interior-point
    backends; one equality row says the same."""
    rows = sp.csr_matrix(rows)
    rows.sum_duplicates()
    groups: dict[tuple, int] = {}
    keep: list[int] = []
    lo, hi = lower.astype(float).copy(), upper.astype(float).copy()
    scale = np.ones(rows.shape[0])
    for i in range(rows.shape[0]):
        a, b = rows.indptr[i], rows.indptr[i + 1]
        cols, vals = rows.indices[a:b], rows.data[a:b]
        order = np.argsort(cols)
        cols, vals = cols[order], vals[order]
        norm = float(np.linalg.norm(vals))
        if norm == 0.0:
            keep.append(i)
            continue
        sign = 1.0 if vals[0] > 0 else -1.0
        unit = sign * vals / norm
        key = (tuple(cols.tolist()), tuple(np.round(unit, 12).tolist()))
        # The row as unit·z in [l', u'].
        l1, u1 = (lo[i] / norm, hi[i] / norm) if sign > 0 else (-hi[i] / norm, -lo[i] / norm)
        j = groups.get(key)
        if j is None:
            groups[key] = i
            keep.append(i)
            lo[i], hi[i], scale[i] = l1, u1, norm * sign
            continue
        lo[j], hi[j] = max(lo[j], l1), min(hi[j], u1)
    out = sp.diags(1.0 / scale) @ rows
    idx = np.array(keep, dtype=int)
    lo, hi = lo[idx], hi[idx]
    thin = (hi - lo <= tol) & (hi - lo >= -tol)
    mid = 0.5 * (lo[thin] + hi[thin])
    lo[thin] = hi[thin] = mid
    return sp.csr_matrix(out[idx]), lo, hi


def _lin_rows(cols: NDArray, vals: NDArray, n: int) -> sp.csr_matrix:
    """One sparse row per row of ``cols``/``vals``."""
    rows = np.repeat(np.arange(cols.shape[0]), cols.shape[1])
    return sp.csr_matrix((vals.ravel(), (rows, cols.ravel())), shape=(cols.shape[0], n))


def _polygon_rows(ex: Any, ey: Any, normals: NDArray, n: int) -> sp.csr_matrix:
    """Rows ``normals[e] · (ex[p], ey[p])`` for every point p, then every edge e."""
    e = normals.shape[0]
    cols = np.repeat(np.concatenate([ex.cols, ey.cols], axis=1), e, axis=0)
    nx = np.repeat(normals[None, :, 0], ex.size, axis=0).reshape(-1, 1)
    ny = np.repeat(normals[None, :, 1], ex.size, axis=0).reshape(-1, 1)
    vals = np.concatenate([np.repeat(ex.vals, e, axis=0) * nx,
                           np.repeat(ey.vals, e, axis=0) * ny], axis=1)
    return _lin_rows(cols, vals, n)


def _price(qp: QP, solution: Solution, centroid: NDArray, heading: NDArray) -> float:
    """The smooth cost of a route QP's solution, as :attr:`Plan.cost` counts it."""
    assert isinstance(qp, AccelerationQP) and solution.x is not None
    velocity, rate = qp.velocities(solution.x)
    p = qp.problem
    dummy = Solution(solver="", status=Status.OPTIMAL, native_status="", x=None,
                     objective=math.nan, iterations=0, setup_time=0.0, solve_time=0.0)
    return Plan(formation=p.formation, times=p.times, centroid=centroid, heading=heading,
                solution=dummy, centroid_rate=velocity, heading_rate=rate).cost


def _backend(base: AccelerationQP, solver: str) -> str:
    """The backend of the route QPs: ``solver``, or for ``"auto"`` the one that takes the
    QP exactly (its θ̇⁴ cones need one with cones)."""
    name = pick(base) if str(solver).lower() == AUTO else solver
    require_matrices(name)
    if base.quartic and "cones" not in accepts(name):
        raise SolverError(
            f"solver: {name!r} has no second-order cones, and a smooth plan among "
            f"obstacles lets the formation turn, which needs them for its θ̇⁴ terms; use "
            f"'clarabel' or solver='auto'")
    return name


def _route_plans(problem: ReducedProblem, dp: Any, cells: CellSet, found: list[Route],
                 scale: float, solve: Any, qps: tuple[QP, QP | None]
                 ) -> tuple[list[RoutePlan], int]:
    """The feasible smooth plan of each route, cheapest first, and the QPs solved.

    Each route's switches start from two splits, the cheaper kept: the route's length
    up to each crossing, and the velocity route plan's own split (its QP has linear
    rows only: cheap), both at the rest-to-rest timing when the ends are at rest."""
    base, bare = qps
    at_rest = not (np.any(dp.start_velocity) or np.any(dp.goal_velocity))
    timing = rest_timing if at_rest else None
    flat = assemble(replace(problem, constraints=()))
    flat_run = get_solver(ROUTE_SOLVER if is_installed(ROUTE_SOLVER) else AUTO)
    plans: list[RoutePlan] = []
    count = 0
    for route in found:
        tried = [solve_route(base, cells, route, scale, solve, bare, build=smooth_route_qp,
                             price=_price, timing=timing)]
        guide = solve_route(flat, cells, route, scale, flat_run)
        if guide is not None:
            count += guide.qps
            sw = arc_switches(guide.centroid, guide.heading, guide.switches, scale,
                              problem.steps, cells, route, timing)
            tried.append(solve_route(base, cells, route, scale, solve, bare,
                                     build=smooth_route_qp, price=_price, timing=timing,
                                     switches=sw))
        got = [rp for rp in tried if rp is not None]
        count += sum(rp.qps for rp in got)
        got = [rp for rp in got if rp.feasible]
        if got:
            plans.append(min(got, key=lambda rp: rp.cost))
    return sorted(plans, key=lambda rp: rp.cost), count


def _refined(plans: list[RoutePlan], base: QP, cells: CellSet, solve: Any
             ) -> tuple[list[RoutePlan], int]:
    """The cheapest few route plans with their switch nodes refined by
    :func:`.routes.refine_switches`, all cheapest first, and the QPs that took. Only
    for a route plan that is returned as it is: a polished plan does not depend on
    the switches (on the smooth-gap cases the same polished costs without it, in half
    the route time)."""
    refined = [refine_switches(base, cells, rp, solve, REFINE_QPS, build=smooth_route_qp,
                               price=_price) for rp in plans[:REFINE_ROUTES]]
    extra = sum(a.qps - b.qps for a, b in zip(refined, plans, strict=False))
    return sorted(refined + plans[REFINE_ROUTES:], key=lambda rp: rp.cost), extra


def _clear_plan(problem: ReducedProblem, base: AccelerationQP, body: NDArray | None,
                plans: list[RoutePlan], tol: float) -> RoutePlan | None:
    """The cheapest route plan that passes the dense check (clear by construction; the
    check guards the construction itself)."""
    for rp in plans:
        assert rp.solution.x is not None
        rates = base.velocities(rp.solution.x)
        if dense_violation(problem, body, rp.centroid, rp.heading, rates)[0] <= tol:
            return rp
    return None


def _polish_starts(plans: list[RoutePlan], chosen: RoutePlan) -> list[RoutePlan]:
    """The route plans the polish starts from: ``chosen`` (the cheapest that passed the
    dense check), then up to :data:`POLISH_ROUTES` − 1 more among the next cheapest that
    cost at most :data:`POLISH_WITHIN` times as much."""
    rest = [rp for rp in plans if rp is not chosen and rp.cost <= POLISH_WITHIN * chosen.cost]
    return [chosen, *rest[:POLISH_ROUTES - 1]]


def _polish_refused(problem: ReducedProblem, body: NDArray | None, polished: Plan,
                    route_cost: float, tol: float) -> str:
    """Why the polished plan does not replace the route plan ("" when it does): it
    fails the dense check, or costs more."""
    assert polished.centroid_rate is not None and polished.heading_rate is not None
    viol = dense_violation(problem, body, polished.centroid, polished.heading,
                           (polished.centroid_rate, polished.heading_rate))[0]
    if viol > tol:
        return f"the polished plan fails the dense check by {viol:.3g} m"
    if polished.cost > route_cost:
        return (f"the polished plan costs {polished.cost:.10g}, no less than the route "
                f"plan's {route_cost:.10g}")
    return ""


def plan_smooth_global(problem: ReducedProblem, solver: str = AUTO,
                       settings: Mapping[str, Any] | None = None,
                       body: ArrayLike | None = None, start_velocity: ArrayLike | None = None,
                       goal_velocity: ArrayLike | None = None, width: float = WIDTH,
                       routes: int = SMOOTH_ROUTES, polish_steps: int | None = None) -> Plan:
    """The cheapest smooth route plan under convex regions and obstacles (corridors as
    the walls of their union, :mod:`.clutter`), clear by construction, then its polish
    (:mod:`.smooth_polish`) when that passes the dense check and costs no more.

    Parameters
    ----------
    problem : ReducedProblem
        With its constraints, geometric and standard.
    solver, settings, body, start_velocity, goal_velocity
        As for :func:`formqp.plan` (the settings are the backend's, for every route QP).
    width, routes
        As for :func:`.global_mode.plan_global` (``routes`` default
        :data:`SMOOTH_ROUTES`).
    polish_steps : int, optional
        Convex steps allowed to each run of the polish (one per route plan it starts
        from, :func:`_polish_starts`) and to its line-pattern search (default
        :data:`.global_mode.POLISH_STEPS`); a run that has not converged when they run
        out gives nothing, and when none converged the route plan stands.

    Returns
    -------
    Plan
        ``mode="global"``, ``dynamics="acceleration"``, with ``route`` (a
        :class:`RouteInfo`) and, when the polish gave the plan, ``scp``.

    Raises
    ------
    InfeasibleError
        A start or goal pose is not clear, or no route exists at the finest slices.
    ConvergenceError
        Routes exist but no route QP gave a plan that meets the standard constraints
        (the cells are conservative: not a proof that no plan exists).
    """
    f = problem.formation
    body_arr, shape, length = protected_shape(problem, body)
    check_ends(problem, shape, length, body_arr)
    standard = tuple(c for c in problem.constraints if not isinstance(c, GEOMETRIC))
    dp = replace(acceleration_problem(replace(problem, constraints=standard), start_velocity,
                                      goal_velocity), free_heading=True)
    base = assemble_acceleration(dp)
    bare = (assemble_acceleration(replace(dp, problem=replace(dp.problem, constraints=())))
            if standard else None)
    name = _backend(base, solver)
    run = get_solver(name)
    options = {**STEP_SETTINGS.get(name, {}), **(settings or {})}

    def solve(qp: QP) -> Solution:
        return run(qp, **options)

    scale = math.sqrt(f.inertia / f.mass)
    # Whether a route exists, on the plain cells (the widened ones lie in the same free
    # sets); then the routes on the widened cells of the slices that have one.
    cells, found, w, t_cells, t_graph = search_routes(problem, shape, width, routes, scale,
                                                      length)
    if not found:
        raise no_route_error(problem, shape, w)
    if len(cells) <= WIDEN_CELLS:
        wide = search_routes(problem, shape, w, routes, scale, length,
                             adapt=lambda cs: widened(cs, (BACKOFF * length) ** 2))
        if wide[1]:
            cells, found = wide[0], wide[1]
        t_cells, t_graph = t_cells + wide[3], t_graph + wide[4]
    t = time.perf_counter()
    plans, qps = _route_plans(problem, dp, cells, found, scale, solve, (base, bare))
    chosen = _clear_plan(problem, base, body_arr, plans, TOL * length)
    t_route = time.perf_counter() - t
    if chosen is None:
        raise ConvergenceError(
            f"smooth plan among obstacles: {len(found)} route(s) through the cells exist, "
            f"but no route QP gave a plan ({qps} QPs with {name}) that meets the standard "
            f"constraints and passes the dense check; the cells are conservative, so this "
            f"is no proof that no plan exists: allow more time or more steps", None)
    t = time.perf_counter()
    budget = POLISH_STEPS if polish_steps is None else polish_steps
    starts = _polish_starts(plans, chosen)
    polished, error, steps = polish_smooth(
        problem, base, [rp.solution.x for rp in starts if rp.solution.x is not None],
        (shape, body_arr, length), run, options, budget, chosen.cost)
    if polished is not None:
        error = _polish_refused(problem, body_arr, polished, chosen.cost, TOL * length)
        if error:
            polished = None
    t_polish = time.perf_counter() - t
    if polished is None:
        # The route plan stands: its switch nodes are worth refining now.
        t = time.perf_counter()
        plans, extra = _refined(plans, base, cells, solve)
        qps += extra
        chosen = _clear_plan(problem, base, body_arr, plans, TOL * length) or chosen
        t_route += time.perf_counter() - t
    ids = chosen.route.cells
    info = RouteInfo(
        cells=len(cells), slice_width=w, route=ids,
        **route_shapes(cells, ids),
        switch_nodes=chosen.switches, routes_tried=len(found), route_qps=qps,
        route_cost=chosen.cost, polished=polished is not None,
        polish_steps=steps, polish_error=error,
        cells_time=t_cells, graph_time=t_graph, route_time=t_route, polish_time=t_polish,
        polish_qps=steps, polishes=len(starts) if budget > 0 else 0)
    plan = polished if polished is not None else recover(base, chosen.solution)
    return replace(plan, constraints=problem.constraints, body=body_arr, mode="global",
                   route=info)
