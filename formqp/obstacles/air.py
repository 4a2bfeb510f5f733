r"""3-D formations among obstacles and regions with altitude ranges: altitude layers.

A level formation (:class:`~formqp.model.spatial.SpatialFormation`) keeps its vertical
extent: its agents lie between ``c_z − below`` and ``c_z + above`` whatever the yaw.
The protected set is the vertical prism of its footprint (the hull of the agents'
horizontal offsets) over that extent. An obstacle ``O × [lo, hi]`` with clearance
``d`` then only matters to the footprint while the centroid's altitude is in
``(lo − d − above, hi + d + below)``: outside it every agent is more than ``d`` above
or below the prism. A region's altitude range ``[lo, hi]`` keeps ``c_z`` in
``[lo + below, hi − above]``.

Those levels (each pushed out by the cells' back-off) cut the admissible altitudes
into **layers**. Inside a layer the same obstacles reach the footprint at every
height, so the horizontal problem is the planar one (:func:`.cells.build_cells` on
the yawed footprint and the obstacles that reach into the layer), and a cell is a
polygon × a yaw slice × the layer's altitude interval: convex in ``(c, ψ)``, all of
it clear. Cells of one layer meet as in the plane; a cell meets a cell of the layer
above when their polygons overlap (and their slices are the same or neighbours), at
the altitude between the layers. One route search (:mod:`.graph`) over all layers
finds the way over a low obstacle, under an overhang or through a window, and one
QP per route (:mod:`.routes`, with the altitude rows) gives a plan that is clear by
construction: between nodes the centroid moves on a segment and the yaw at a
constant rate (the agents on helices), inside one cell.

The admissible altitudes are a band round the start, the goal and every obstacle's
levels, wide enough to pass over the highest or under the lowest one. The cheapest
route plan that passes the dense check (:func:`formqp.recovery.checks.
geometric_violations`, with its vertical test) is polished on separating planes
(:mod:`.lift`); its gap to an independent solve is measured by
:mod:`formqp.bench.baselines.full_spatial` (``scripts/bench_air.py``).
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import shapely
from numpy.typing import NDArray

from ..errors import ConvergenceError, FormqpError, InfeasibleError
from ..geometry import convex_hull, rotation_matrix
from ..model.constraints import Constraint
from ..model.problem import ReducedProblem
from ..model.regions import Corridor, Obstacle, Region
from ..qp.assembly import QP
from ..qp.spatial import assemble_spatial
from ..recovery.checks import geometric_violation
from ..recovery.info import RouteInfo
from ..recovery.plan import Plan
from ..solvers import AUTO, get_solver, pick
from ..solvers.base import Solution
from .cells import (
    BACKOFF,
    Cell,
    CellSet,
    build_cells,
    heading_cells,
    route_shapes,
    slice_edges,
)
from .global_mode import MIN_WIDTH, ROUTES, TOL, TURN_MARGIN, WIDTH, admissible_box
from .graph import Route, cell_routes, crossings, route_graph, with_end_cells
from .lift import lift
from .routes import RoutePlan, energy, route_plan_at, solve_route
from .setup import GEOMETRIC, dense_violation, require_matrices, smallest_width

__all__ = ["SHIFT_QPS", "extent", "layer_edges", "plan_air"]

#: QPs allowed to the switch-node search of each of the cheapest route plans.
SHIFT_QPS = 80

# One planar piece that the footprint must keep clear of, its clearance and levels.
_Piece = tuple[NDArray[np.float64], float, tuple[float, float]]
# A convex region's polygon and levels.
_Area = tuple[NDArray[np.float64], tuple[float, float]]


def extent(offsets: NDArray[np.float64]) -> tuple[float, float]:
    """How far the agents reach ``(below, above)`` the centroid (both >= 0)."""
    dz = offsets[:, 2]
    return max(0.0, -float(dz.min())), max(0.0, float(dz.max()))


def _refuse(problem: ReducedProblem, mode: str, initial: Any) -> None:
    """What 3-D plans among obstacles do not take yet, named by field."""
    if mode != "global":
        raise FormqpError(f"mode: 3-D formations among obstacles are planned in the global "
                          f"mode only (altitude layers of cells), got mode={mode!r}")
    if initial is not None:
        raise FormqpError("initial: 3-D plans among obstacles take no initial route (the "
                          "route search and its polish start from their own)")
    for i, con in enumerate(problem.constraints):
        if not isinstance(con, GEOMETRIC):
            continue
        why = ("corridors are planar; give their regions as one Region, or plan in 2-D"
               if isinstance(con, Corridor) else
               "time windows on regions and obstacles are not supported for 3-D formations"
               if con.start is not None or con.end is not None else
               "moving obstacles are not supported for 3-D formations"
               if isinstance(con, Obstacle) and con.moving else None)
        if why:
            raise FormqpError(f"constraints[{i}]: {con.label()}: {why}")


def _pieces(constraints: tuple[Constraint, ...]) -> tuple[list[_Piece], list[_Area]]:
    """Convex obstacle pieces with their levels, and the convex regions' polygons with
    theirs: a non-convex region is its bounding box and the walls of the box outside
    it (walls at every height, :attr:`Region.walls`)."""
    pieces: list[_Piece] = []
    regions: list[_Area] = []
    for con in constraints:
        if isinstance(con, Obstacle):
            pieces += [(p, con.clearance, con.levels) for p in con.plan_pieces]
        elif isinstance(con, Region):
            if con.convex:
                regions.append((con.array, con.levels))
            else:
                box, walls = con.walls
                regions.append((box, con.levels))
                pieces += [(w, 0.0, (-math.inf, math.inf)) for w in walls]
    return pieces, regions


def _reach(piece: _Piece, below: float, above: float, backoff: float) -> tuple[float, float]:
    """The centroid altitudes ``(a, b)`` at which the piece reaches the footprint."""
    _, d, (lo, hi) = piece
    return lo - d - above - backoff, hi + d + below + backoff


def layer_edges(problem: ReducedProblem, pieces: list[_Piece], below: float, above: float,
                length: float) -> NDArray[np.float64]:
    """The layers' altitude boundaries (increasing): the admissible band, cut at every
    level where an obstacle starts or stops reaching the footprint.

    Raises
    ------
    InfeasibleError
        The regions' altitude ranges leave the formation no height to fly at.
    """
    f = problem.formation
    backoff = BACKOFF * length
    reach = [_reach(p, below, above, backoff) for p in pieces]
    finite = [v for ab in reach for v in ab if math.isfinite(v)]
    ends = [float(f.start_centroid[2]), float(f.goal_centroid[2])]
    margin = below + above + 0.5 * length
    lo, hi = min(ends + finite) - margin, max(ends + finite) + margin
    for con in problem.constraints:
        if isinstance(con, Region) and con.z is not None:
            lo = max(lo, con.levels[0] + below + backoff)
            hi = min(hi, con.levels[1] - above - backoff)
    if not lo < hi:
        raise InfeasibleError(
            f"the regions' altitude ranges leave no height for the formation (it reaches "
            f"{below:.4g} m below and {above:.4g} m above its centroid)",
            constraints=tuple(c.label() for c in problem.constraints
                              if isinstance(c, Region) and c.z is not None))
    cuts = sorted({lo, hi, *(v for v in finite if lo < v < hi)})
    # Levels closer than the back-off are one level (no layer thinner than rounding).
    edges = [cuts[0]]
    for v in cuts[1:]:
        if v - edges[-1] > backoff:
            edges.append(v)
    edges[-1] = hi
    return np.array(edges)


def _layers(problem: ReducedProblem, shape: NDArray, pieces: list[_Piece],
            regions: list[_Area], edges: NDArray, width: float, margin: float,
            length: float, ends: list[Cell]) -> list[CellSet]:
    """The cells of each layer, their cells carrying the layer's altitudes; the cells
    of an end's own yaw, for an end that none holds, are added to ``ends``."""
    f = problem.formation
    below, above = extent(f.offsets)
    turn = problem.heading_change
    slices = slice_edges(min(0.0, turn) - margin, max(0.0, turn) + margin, width)
    flat = replace(problem, constraints=tuple(c for c in problem.constraints
                                              if isinstance(c, Obstacle)))
    box = admissible_box(flat, shape, length)
    reach = [_reach(p, below, above, BACKOFF * length) for p in pieces]
    out, reaching = [], []
    for z0, z1 in itertools.pairwise(edges):
        on = [(p[0], p[1]) for p, (a, b) in zip(pieces, reach, strict=True)
              if a < z1 and b > z0]
        reaching.append(on)
        cells = build_cells(shape, on, [r for r, _ in regions], box, slices, length)
        out.append(CellSet(tuple(replace(c, floor=float(z0), ceiling=float(z1))
                                 for c in cells.cells),
                           cells.edges, cells.width, cells.polygons))
    # An end that no cell of a yaw slice holds (close to a prism's side): the cells of
    # its own yaw in its layer (see :func:`.graph.with_end_cells`).
    tol = (1e-7 + 2.0 * BACKOFF) * length
    for c, th in ((f.start_centroid, 0.0), (f.goal_centroid, turn)):
        j = int(np.clip(np.searchsorted(edges, c[2], side="right") - 1, 0, len(out) - 1))
        if any(cell.contains(c, th, 1e-7 * length) for cell in out[j].cells):
            continue
        ends += heading_cells(shape, reaching[j], [r for r, _ in regions], box, (c, th),
                              length, tol, floor=float(edges[j]), ceiling=float(edges[j + 1]))
    return out


def _joined(layers: list[CellSet], edges: NDArray, level: float, tol: float
            ) -> tuple[CellSet, tuple[NDArray[np.int64], NDArray[np.float64]]]:
    """All layers' cells as one set, and their crossings as poses ``(x, y, z, θ)``:
    within a layer at ``level`` clipped into it (the route QP chooses the height),
    between a layer and the next at the altitude they share."""
    first = np.cumsum([0] + [len(s) for s in layers])
    pairs, points = [np.zeros((0, 2), int)], [np.zeros((0, 4))]
    for j, s in enumerate(layers):
        inside = min(max(level, float(edges[j])), float(edges[j + 1]))
        links = [(crossings(s, tol), first[j], first[j], inside)]
        if j + 1 < len(layers):
            links.append((crossings(s, tol, layers[j + 1]), first[j], first[j + 1],
                          float(edges[j + 1])))
        for (pr, pt), a, b, z in links:
            pairs.append(np.stack([pr[:, 0] + a, pr[:, 1] + b], axis=1))
            points.append(np.column_stack([pt[:, :2], np.full(len(pt), z), pt[:, 2]]))
    cells = tuple(c for s in layers for c in s.cells)
    polys = tuple(p for s in layers for p in s.polygons)
    joined = CellSet(cells, layers[0].edges, layers[0].width, polys)
    return joined, (np.concatenate(pairs).astype(int), np.concatenate(points))


def _search(problem: ReducedProblem, shape: NDArray, pieces: list[_Piece],
            regions: list[_Area], edges: NDArray, length: float, routes: int
            ) -> tuple[CellSet, list[Route], float, tuple[float, float]]:
    """Cells and routes, the yaw slices halved while none is found: ``(cells, routes,
    slice width, (seconds building cells, seconds searching))``."""
    f = problem.formation
    scale = math.sqrt(f.inertia / f.mass)
    tol = 1e-7 * length
    ends = (f.start_centroid, 0.0), (f.goal_centroid, problem.heading_change)
    level = 0.5 * float(f.start_centroid[2] + f.goal_centroid[2])
    w, t_cells, t_graph = WIDTH, 0.0, 0.0
    while True:
        t = time.perf_counter()
        own: list[Cell] = []
        layers = _layers(problem, shape, pieces, regions, edges, w, TURN_MARGIN[w < WIDTH],
                         length, own)
        t_cells += time.perf_counter() - t
        t = time.perf_counter()
        cells, crossed = _joined(layers, edges, level, tol)
        if own:
            cells, crossed = with_end_cells(cells, own, tol, crossed)
        # Such an end may touch what the backed-off cells keep away from.
        graph = route_graph(cells, *ends, scale, tol, crossed,
                            end_tol=tol + 2.0 * BACKOFF * length if own else None)
        found: list[Route] = []
        for spread in (True, False):
            for route in cell_routes(cells, *ends, scale, routes, tol, spread, None, graph):
                if all(route.cells != r.cells for r in found):
                    found.append(route)
        t_graph += time.perf_counter() - t
        if found or w <= MIN_WIDTH * (1 + 1e-9):
            return cells, found, w, (t_cells, t_graph)
        w /= 2


def _end_violation(problem: ReducedProblem, shape: NDArray) -> tuple[float, str, str]:
    """The worst violation at the fixed start and goal poses: ``(metres, pose, label)``."""
    f = problem.formation
    below, above = extent(f.offsets)
    worst = (0.0, "", "")
    for name, t, c, th in (("start", 0.0, f.start_centroid, 0.0),
                           ("goal", problem.duration, f.goal_centroid, problem.heading_change)):
        pts = c[:2] + shape @ rotation_matrix(np.asarray(th)).T
        heights = np.array([[c[2] - below, c[2] + above]])
        for con in problem.constraints:
            if isinstance(con, Region | Obstacle):
                bad = geometric_violation(con, np.array([t]), pts[None], heights)
                if bad > worst[0]:
                    worst = (bad, name, con.label())
    return worst


def _meet(a: Cell, b: Cell, pa: shapely.Polygon, pb: shapely.Polygon, tol: float) -> bool:
    """Whether two cells share a pose (the rule of :func:`.graph.crossings`, with the
    layers: the same or next to each other)."""
    if abs(a.slice - b.slice) > 1 or not (a.floor == b.floor or a.ceiling == b.floor
                                          or b.ceiling == a.floor):
        return False
    common = pa.intersection(pb)
    flat = a.slice == b.slice and a.floor == b.floor
    return bool(common.length > tol if flat else common.area > tol * tol)


def _shortcut(cells: CellSet, route: Route, tol: float) -> Route:
    """The route without the cells it can skip (their neighbours share a pose): the
    crossings' cells are triangles and slices, and a route through many of them ties
    the plan to more than the obstacles do."""
    ids, pts = list(route.cells), list(route.points)
    r = 1
    while r < len(ids) - 1:
        a, b = ids[r - 1], ids[r + 1]
        if a == b or _meet(cells.cells[a], cells.cells[b], cells.polygons[a],
                           cells.polygons[b], tol):
            # The two crossings round the skipped cell become one, between them.
            pts[r:r + 2] = [0.5 * (pts[r] + pts[r + 1])]
            del ids[r]
            if a == b:
                del ids[r]
                pts[r - 1:r + 1] = [0.5 * (pts[r - 1] + pts[r])]
            r = max(1, r - 1)
        else:
            r += 1
    return Route(tuple(ids), np.array(pts), route.length)


def _shifted(base: Any, cells: CellSet, rp: RoutePlan, solve: Any) -> RoutePlan:
    """The route plan with its switch nodes moved one at a time, by 4, 2 then 1 nodes,
    while that lowers the cost (within :data:`SHIFT_QPS` QPs): the constant-speed
    re-split of :func:`.routes.solve_route` keeps where a layer is entered, which is
    what a route over or under an obstacle most depends on."""
    K = base.problem.steps
    best, qps = rp, rp.qps
    for step in (4, 2, 1):
        moved = True
        while moved and qps - rp.qps < SHIFT_QPS:
            moved = False
            for r in range(len(best.switches)):
                for d in (-step, step):
                    sw = list(best.switches)
                    sw[r] += d
                    if not 0 < sw[r] < K or sorted(sw) != sw:
                        continue
                    got = route_plan_at(base, cells, best.route, tuple(sw), solve)
                    qps += 1
                    if got is not None and got.cost < best.cost * (1.0 - 1e-9):
                        best, moved = got, True
    return replace(best, qps=qps)


@dataclass(frozen=True)
class _Solve:
    """The problem's QP without the geometry (and without any constraint, when it has
    standard ones), and the backend that solves each route's and step's QP."""

    base: QP
    bare: QP | None
    run: Callable[[QP], Solution]


def _solver(problem: ReducedProblem, solver: str, settings: Mapping[str, Any] | None
            ) -> _Solve:
    standard = tuple(c for c in problem.constraints if not isinstance(c, GEOMETRIC))
    base = assemble_spatial(replace(problem, constraints=standard))
    bare = assemble_spatial(replace(problem, constraints=())) if standard else None
    name = pick(base) if str(solver).lower() == AUTO else solver
    require_matrices(name)
    run = get_solver(name)
    options = dict(settings or {})

    def solve(qp: QP) -> Solution:
        return run(qp, **options)

    return _Solve(base, bare, solve)


def _best(problem: ReducedProblem, cells: CellSet, found: list[Route], how: _Solve,
          length: float) -> tuple[RoutePlan | None, RoutePlan | None, int]:
    """The cheapest route plan that passes the dense check, the cheapest one that
    ignores the standard constraints (a start for the polish, when no route plan meets
    them), and the QPs solved."""
    f = problem.formation
    base, bare, solve = how.base, how.bare, how.run
    scale = math.sqrt(f.inertia / f.mass)
    plans, qps, loose = [], 0, None
    short = [_shortcut(cells, r, 1e-7 * length) for r in found]
    for route in found + [r for r in short if all(r.cells != q.cells for q in found)]:
        rp = solve_route(base, cells, route, scale, solve, bare)
        if rp is None:
            continue
        qps += rp.qps
        if rp.feasible:
            plans.append(rp)
        elif loose is None or rp.cost < loose.cost:
            loose = rp
    plans = sorted(plans, key=lambda p: p.cost)
    for i, rp in enumerate(plans[:2]):
        plans[i] = _shifted(base, cells, rp, solve)
        qps += plans[i].qps - rp.qps
    for rp in sorted(plans, key=lambda p: p.cost):
        # Clear by construction; the check guards the construction.
        if dense_violation(problem, None, rp.centroid, rp.heading)[0] <= TOL * length:
            return rp, loose, qps
    return None, loose, qps


def plan_air(problem: ReducedProblem, solver: str = AUTO,
             settings: Mapping[str, Any] | None = None, mode: str = "global",
             initial: Any = None, routes: int = ROUTES) -> Plan:
    """Plan a 3-D formation among obstacles and regions with altitude ranges: the
    cheapest route plan through the altitude layers' cells (see the module's notes).

    Parameters
    ----------
    problem : ReducedProblem
        Of a :class:`~formqp.model.spatial.SpatialFormation`, with convex or
        non-convex regions and obstacles (no corridors, windows or moving obstacles).
    solver, settings
        The backend of the route QPs and the polish's (``"auto"``:
        :func:`formqp.solvers.pick`).
    mode, initial
        Only ``"global"`` and None are taken.
    routes : int
        Distinct cell sequences sought by each of the two searches.

    Returns
    -------
    Plan
        ``mode="global"``, with ``route`` (:class:`RouteInfo`; ``polished`` when a
        step of the polish gave the plan).

    Raises
    ------
    FormqpError
        A mode, ``initial`` or constraint that 3-D plans do not take.
    InfeasibleError
        The start or goal pose is not clear, or no route exists at the finest slices.
    ConvergenceError
        Routes exist but neither a route QP nor the polish gave a plan that passes the
        dense check and meets the standard constraints.
    """
    _refuse(problem, mode, initial)
    f = problem.formation
    shape = convex_hull(f.offsets[:, :2])
    length = max(1e-3, float(np.linalg.norm(f.goal_centroid - f.start_centroid)),
                 float(np.linalg.norm(f.offsets, axis=1).max()))
    bad, pose, label = _end_violation(problem, shape)
    if bad > 1e-9 * length:
        raise InfeasibleError(f"the {pose} pose is not clear of {label} (by {bad:.4g} m): "
                              f"the formation reaches from {extent(f.offsets)[0]:.4g} m "
                              f"below to {extent(f.offsets)[1]:.4g} m above its centroid",
                              constraints=(label,))
    pieces, regions = _pieces(problem.constraints)
    below, above = extent(f.offsets)
    edges = layer_edges(problem, pieces, below, above, length)
    cells, found, w, (t_cells, t_graph) = _search(problem, shape, pieces, regions, edges,
                                                  length, routes)
    geometric = tuple(c.label() for c in problem.constraints if isinstance(c, GEOMETRIC))
    if not found:
        raise InfeasibleError(
            f"no route exists: the cells of {len(edges) - 1} altitude layers (yaw slices "
            f"down to {math.degrees(w):.3g}°) connect no path from the start pose to the "
            f"goal pose; the footprint's smallest width is {smallest_width(shape):.4g} m "
            f"and its height {below + above:.4g} m", constraints=geometric)
    t = time.perf_counter()
    how = _solver(problem, solver, settings)
    best, loose, qps = _best(problem, cells, found, how, length)
    t_route = time.perf_counter() - t
    t = time.perf_counter()
    start = best or loose
    centroid, heading, step, steps = _polish(problem, how, shape, pieces, regions, best,
                                             loose, TOL * length)
    if start is None or (best is None and step is None):
        raise ConvergenceError(f"3-D global mode: {len(found)} route(s) through the cells "
                               f"exist, but no route QP gave a plan that passes the dense "
                               f"check and meets the standard constraints ({qps} QPs), nor "
                               f"did the polish", None)
    ids = start.route.cells
    info = RouteInfo(
        cells=len(cells), slice_width=w, route=ids,
        **route_shapes(cells, ids),
        switch_nodes=start.switches, routes_tried=len(found), route_qps=qps,
        route_cost=best.cost if best is not None else math.nan,
        polished=step is not None, polish_steps=steps,
        polish_error="" if step is not None else "no step of the polish lowered the cost",
        cells_time=t_cells, graph_time=t_graph, route_time=t_route,
        polish_time=time.perf_counter() - t, polishes=1, polish_qps=steps)
    return Plan(formation=f, times=problem.times, centroid=centroid, heading=heading,
                solution=start.solution if step is None else step,
                constraints=problem.constraints, mode="global", route=info)


def _polish(problem: ReducedProblem, how: _Solve, shape: NDArray, pieces: list[_Piece],
            regions: list[_Area], best: RoutePlan | None, loose: RoutePlan | None,
            tol: float) -> tuple[NDArray, NDArray, Solution | None, int]:
    """The cheapest polish (:func:`.lift.lift`) that passes the dense check, from the
    route plan (or, when no route plan met the standard constraints, the one that
    ignores them), from it with the unconstrained yaw (a constant rate: the cells'
    yaw slices leave their mark on the route's yaw, which a polish keeps) and from
    the unconstrained optimum itself (the planes chosen where it runs into the
    obstacles): ``(centroid, heading, its last step's solution or None, steps)``."""
    f = problem.formation
    extent_ = extent(f.offsets)
    line = np.linspace(0.0, problem.heading_change, problem.steps + 1)
    s = (problem.times / problem.duration)[:, None]
    straight = (1.0 - s) * f.start_centroid + s * f.goal_centroid
    start = best or loose
    centroid = straight if start is None else start.centroid
    heading = line if start is None else start.heading
    if best is None and loose is not None and how.bare is not None:
        # Planes at the loose plan may leave the standard constraints no room: first
        # the polish without them, whose planes are chosen nearer the optimum.
        centroid, heading = lift(problem, how.bare, shape, extent_, pieces, regions,
                                 centroid, heading, how.run, tol)[:2]
    step: Solution | None = None
    steps = 0
    cost = np.inf if best is None else best.cost
    for c0, th0, clear in ((centroid, heading, best is not None), (None, line, True),
                           (straight, line, False)):
        if c0 is None:
            # The first polish's centroids (the route's, if it gave no step).
            c0, clear = centroid, step is not None or best is not None
        got = lift(problem, how.base, shape, extent_, pieces, regions, c0, th0, how.run,
                   tol, clear)
        steps += got[3]
        if got[2] is not None and energy(how.base, *got[:2]) < cost:
            centroid, heading, step = got[0], got[1], got[2]
            cost = energy(how.base, centroid, heading)
    return centroid, heading, step, steps
