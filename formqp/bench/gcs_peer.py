r"""Drake's graph of convex sets on formqp's configuration-space cells: a peer of
the global mode's route search, for the benchmark only (``pip install formqp[gcs]``).

The cells are the ones the global mode searches (:func:`formqp.obstacles.cells.build_cells`
at the slice width its plan reports), each a polygon of centroids times a heading
slice: a polyhedron in ``p = (c_x, c_y, θ)``. The graph has one vertex per cell,
with variables ``(p_in, p_out, t_in, t_out, z)``: the pose entering and leaving the
cell, the times of both and an energy bound. Every pose of a cell is clear and the
cell is convex, so one move at constant rate from ``p_in`` to ``p_out`` is clear; its
energy is

.. math::

    z \ge \frac{M |Δc|^2 + I Δθ^2}{2 (t_{out} - t_{in})},

a rotated Lorentz cone ``z · 2T ≥ |(√M Δc, √I Δθ)|²``. Edges join adjacent cells
(:func:`formqp.obstacles.graph.crossings`) both ways and make the pose and time
continuous; the source is the start pose at t = 0, the target the goal pose at
t = t_f. The shortest path minimises ``Σ z``: the minimum-energy path through the
cells in continuous time (the switch times are free, not on formqp's grid). Drake
solves its convex relaxation with its bundled Clarabel, then rounds it to paths and
solves each path's convex problem (:class:`GraphOfConvexSetsOptions`).

The cost is checked independently of Drake's objective: the energy of the returned
poses and times is recomputed here, and every pose is checked to lie in its cell.
The library never imports this module.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..geometry import body_hull
from ..model.problem import ReducedProblem
from ..model.regions import Obstacle, Region
from ..obstacles.cells import CellSet, build_cells, slice_edges
from ..obstacles.global_mode import WIDTH, admissible_box
from ..obstacles.graph import crossings

__all__ = ["GCS_COLUMNS", "GcsResult", "available", "compare_case", "gcs_cells", "solve_gcs"]

#: Heading range beyond the start and goal headings at the first slice width and at
#: the refined ones: the global mode's (see :mod:`formqp.obstacles.global_mode`).
TURN_MARGIN = (math.pi / 2, math.pi)
#: Paths Drake rounds the relaxation to.
ROUNDED_PATHS = 10
#: One cell's energy is bounded by this times the route plan's cost.
ZMAX_FACTOR = 10.0

GCS_COLUMNS = (
    "case", "cells", "edges", "route_cost", "polished_cost", "gcs_cost", "drake_cost",
    "gcs_on_route", "gcs_vs_route", "gcs_vs_polished", "gcs_on_route_vs_route",
    "search_time", "polish_time", "gcs_time",
    "gcs_build_time", "gcs_vs_search_time", "gcs_cells_visited", "gcs_outside", "status",
)


def _drake(module: str) -> Any:
    """A pydrake module, untyped (its stubs are not numpy's)."""
    import importlib

    return importlib.import_module(f"pydrake.{module}")


def available() -> bool:
    """Whether pydrake (the ``gcs`` extra) is installed."""
    try:
        import pydrake.geometry.optimization  # noqa: F401
    except ImportError:
        return False
    return True


@dataclass(frozen=True)
class GcsResult:
    """One GCS solve.

    Attributes
    ----------
    status : str
        ``"ok"``, ``"no path"`` or Drake's solution result.
    cost : float
        Energy of the returned path, recomputed from its poses and times.
    drake_cost : float
        Drake's objective (should equal ``cost``).
    cells : int
        Vertices of the graph (cells), edges below.
    edges : int
    path : tuple of int
        Cells visited.
    build_time, solve_time : float
        Seconds to build Drake's graph and to solve (relaxation and rounding).
    max_outside : float
        Largest distance of a returned pose outside its cell (metres or radians).
    route_cost : float
        Energy of Drake's convex problem on the given route alone (NaN without one).
    """

    status: str
    cost: float
    drake_cost: float
    cells: int
    edges: int
    path: tuple[int, ...]
    build_time: float
    solve_time: float
    max_outside: float
    route_cost: float = math.nan


def gcs_cells(problem: ReducedProblem, body: NDArray | None, width: float
              ) -> tuple[CellSet, float]:
    """The global mode's cells at slice ``width`` and its length scale."""
    f = problem.formation
    shape = body_hull(f.offsets, body, f.start_centroid)
    length = max(1e-3, float(np.linalg.norm(f.goal_centroid - f.start_centroid)),
                 float(np.linalg.norm(shape, axis=1).max()))
    obstacles = [(c.array, c.clearance) for c in problem.constraints
                 if isinstance(c, Obstacle)]
    regions = [c.array for c in problem.constraints if isinstance(c, Region)]
    turn = problem.heading_change
    margin = TURN_MARGIN[bool(width < WIDTH * (1 - 1e-9))]
    edges = slice_edges(min(0.0, turn) - margin, max(0.0, turn) + margin, width)
    return build_cells(shape, obstacles, regions, admissible_box(problem, shape, length), edges,
                       length), length


def _vertex_set(cell: Any, tf: float, zmax: float) -> Any:
    """``p_in, p_out`` in the cell, ``0 <= t_in <= t_out <= t_f``, ``0 <= z <= zmax``."""
    poly = np.zeros((len(cell.offsets) + 2, 3))
    poly[:-2, :2] = cell.normals
    poly[-2:, 2] = [1.0, -1.0]
    rhs = np.r_[cell.offsets, cell.hi, -cell.lo]
    m = len(rhs)
    A = np.zeros((2 * m + 5, 9))
    b = np.zeros(2 * m + 5)
    A[:m, 0:3], A[m:2 * m, 3:6] = poly, poly
    b[:m] = b[m:2 * m] = rhs
    rows = [([6], [-1.0], 0.0), ([6, 7], [1.0, -1.0], 0.0), ([7], [1.0], tf),
            ([8], [-1.0], 0.0), ([8], [1.0], zmax)]
    for r, (idx, coef, rhs_r) in enumerate(rows):
        A[2 * m + r, idx] = coef
        b[2 * m + r] = rhs_r
    return _drake("geometry.optimization").HPolyhedron(A, b)


def _graph(problem: ReducedProblem, cells: CellSet, zmax: float, tol: float
           ) -> tuple[Any, Any, Any, list[Any], dict[tuple[str, str], Any]]:
    """Drake's graph: the source and target vertices, one vertex per cell, and the
    edges by their ends' names."""
    opt, solvers = _drake("geometry.optimization"), _drake("solvers")
    f = problem.formation
    tf = float(problem.times[-1] - problem.times[0])
    start = np.r_[f.start_centroid, 0.0]
    goal = np.r_[f.goal_centroid, problem.heading_change]
    gcs = opt.GraphOfConvexSets()
    source = gcs.AddVertex(opt.Point(np.r_[start, 0.0]), "source")
    target = gcs.AddVertex(opt.Point(np.r_[goal, tf]), "target")
    # y = (z, 2T, √M Δc, √I Δθ) with z · 2T >= |y[2:]|²: the cell's energy bound.
    A = np.zeros((5, 9))
    A[0, 8] = 1.0
    A[1, 6], A[1, 7] = -2.0, 2.0
    A[2:5, 0:3] = -np.diag([math.sqrt(f.mass), math.sqrt(f.mass), math.sqrt(f.inertia)])
    A[2:5, 3:6] = -A[2:5, 0:3]
    cone = solvers.RotatedLorentzConeConstraint(A, np.zeros(5))
    cost = solvers.LinearCost(np.eye(9)[8], 0.0)
    verts = []
    for i, cell in enumerate(cells.cells):
        v = gcs.AddVertex(_vertex_set(cell, tf, zmax), f"cell{i}")
        v.AddConstraint(solvers.Binding[solvers.Constraint](cone, v.x()))
        v.AddCost(solvers.Binding[solvers.Cost](cost, v.x()))
        verts.append(v)
    # Leaving pose and time of one vertex (x[3:6], x[7]) = entering ones of the next.
    out, into = [3, 4, 5, 7], [0, 1, 2, 6]
    edges: dict[tuple[str, str], Any] = {}

    def join(u: Any, v: Any, head: list[int], tail: list[int]) -> None:
        e = gcs.AddEdge(u, v)
        for a, b in zip(head, tail, strict=True):
            e.AddConstraint(u.x()[a] == v.x()[b])
        edges[u.name(), v.name()] = e

    pairs, _ = crossings(cells, tol)
    for i, j in pairs:
        join(verts[i], verts[j], out, into)
        join(verts[j], verts[i], out, into)
    for i, cell in enumerate(cells.cells):
        if cell.contains(start[:2], 0.0, tol):
            join(source, verts[i], [0, 1, 2, 3], into)
        if cell.contains(goal[:2], float(goal[2]), tol):
            join(verts[i], target, out, [0, 1, 2, 3])
    return gcs, source, target, verts, edges


def _energy(problem: ReducedProblem, cells: CellSet, verts: list[Any], ids: Sequence[int],
            result: Any, tol: float) -> tuple[float, float]:
    """Energy of the moves of a solved path, from its poses and times, and the
    largest distance of a pose outside its cell."""
    f = problem.formation
    energy, outside = 0.0, 0.0
    for i in ids:
        x = verts[i].GetSolution(result)
        d, T = x[3:6] - x[0:3], x[7] - x[6]
        if T > 0.0:
            energy += (f.mass * (d[0] ** 2 + d[1] ** 2) + f.inertia * d[2] ** 2) / (2.0 * T)
        elif np.linalg.norm(d) > tol:
            energy = math.inf
        c = cells.cells[i]
        for p in (x[0:3], x[3:6]):
            outside = max(outside, float((c.normals @ p[:2] - c.offsets).max()),
                          c.lo - p[2], p[2] - c.hi)
    return energy, max(outside, 0.0)


def solve_gcs(problem: ReducedProblem, body: NDArray | None, width: float,
              zmax: float, route: Sequence[int] = ()) -> GcsResult:
    """Minimum-energy path through the cells by GCS (relaxation and rounding).

    Parameters
    ----------
    problem : ReducedProblem
    body : ndarray, optional
        Body polygon (start frame), as given to :func:`formqp.plan`.
    width : float
        Slice width of the cells (the global mode's ``route.slice_width``).
    zmax : float
        Upper bound on one cell's energy (keeps the sets bounded, which the
        relaxation needs to be tight); a known plan's cost times a margin.
    route : sequence of int, optional
        A cell sequence (the global mode's route): Drake's convex problem on that
        path alone is solved too (``route_cost``), which tells the relaxation's and
        rounding's loss from the cells' own.
    """
    opt, solvers = _drake("geometry.optimization"), _drake("solvers")
    t0 = time.perf_counter()
    cells, length = gcs_cells(problem, body, width)
    tol = 1e-7 * length
    gcs, source, target, verts, edges = _graph(problem, cells, zmax, tol)
    options = opt.GraphOfConvexSetsOptions()
    options.convex_relaxation = True
    options.preprocessing = False  # one small program per edge: slower than it saves here
    options.max_rounded_paths = ROUNDED_PATHS
    options.solver = solvers.ClarabelSolver()
    t1 = time.perf_counter()
    result = gcs.SolveShortestPath(source, target, options)
    t2 = time.perf_counter()
    restricted = math.nan
    names = ["source", *(f"cell{i}" for i in route), "target"]
    if route and all(k in edges for k in itertools.pairwise(names)):
        res = gcs.SolveConvexRestriction([edges[k] for k in itertools.pairwise(names)],
                                         options)
        if res.is_success():
            restricted = _energy(problem, cells, verts, route, res, tol)[0]
    if not result.is_success():
        return GcsResult(str(result.get_solution_result()), math.nan, math.nan, len(cells),
                         gcs.num_edges(), (), t1 - t0, t2 - t1, math.nan, restricted)
    path = gcs.GetSolutionPath(source, target, result)
    ids = tuple(int(e.v().name()[4:]) for e in path[:-1])
    energy, outside = _energy(problem, cells, verts, ids, result, tol)
    return GcsResult("ok", energy, float(result.get_optimal_cost()), len(cells),
                     gcs.num_edges(), ids, t1 - t0, t2 - t1, outside, restricted)


def compare_case(case: Any, steps: int) -> dict[str, Any]:
    """The global mode and GCS on one case of :mod:`formqp.bench.global_cases`.

    The global mode plans first (which also fills the cells' cache, so GCS's build
    time is Drake's graph, not the polygon algebra); GCS then searches the same cells
    (same slice width, checked by their count).

    Returns
    -------
    dict
        A row of :data:`GCS_COLUMNS`. ``search_time`` is the global mode's cells,
        graph and route-QP stages, ``gcs_time`` Drake's build and solve;
        ``gcs_vs_route`` and ``gcs_vs_polished`` are GCS's cost over the route
        plan's and the polished plan's; ``gcs_on_route`` is Drake's convex problem
        on the global mode's route alone (not timed), over the route plan's in
        ``gcs_on_route_vs_route``.
    """
    import warnings

    from ..model.formation import make_formation
    from ..model.problem import reduced_problem
    from ..planner import plan

    row: dict[str, Any] = dict.fromkeys(GCS_COLUMNS, math.nan)
    row.update(case=case.name, status="")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        p = plan(case.start, case.goal, case.duration, steps, constraints=case.constraints,
                 body=case.body, mode="global")
    info = p.route
    if info is None:
        row["status"] = "no route info (the global mode ran the exact mode)"
        return row
    row.update(route_cost=info.route_cost, polished_cost=p.cost,
               search_time=info.cells_time + info.graph_time + info.route_time,
               polish_time=info.polish_time)
    f = make_formation(case.start, case.goal)
    problem = reduced_problem(f, case.duration, steps, 0, case.constraints)
    bound = ZMAX_FACTOR * (info.route_cost if math.isfinite(info.route_cost) else p.cost)
    r = solve_gcs(problem, case.body, info.slice_width, bound, info.route)
    row.update(cells=r.cells, edges=r.edges, gcs_cost=r.cost, drake_cost=r.drake_cost,
               gcs_time=r.build_time + r.solve_time, gcs_build_time=r.build_time,
               gcs_cells_visited=len(r.path), gcs_outside=r.max_outside, status=r.status)
    if r.cells != info.cells:
        row["status"] = f"cells differ: {r.cells} here, {info.cells} in the global mode"
    row["gcs_on_route"] = r.route_cost
    row["gcs_on_route_vs_route"] = r.route_cost / info.route_cost
    row["gcs_vs_route"] = r.cost / info.route_cost
    row["gcs_vs_polished"] = r.cost / p.cost
    row["gcs_vs_search_time"] = row["gcs_time"] / row["search_time"]
    return row
