r"""Plans across heterogeneous terrain: routes through ground cells, one QP per route.

The plane (the hull of the start, the goal and the terrains, padded by half its size)
is cut into convex *ground cells*: the convex pieces of each terrain, with its factor,
and of the ground outside them, with factor 1 (shapely). For a route of cells
:math:`C_1, \dots, C_m` and switch nodes :math:`s_1 < \dots < s_{m-1}`, nodes
:math:`s_{r-1} \dots s_r` lie in :math:`C_r`, so every interval lies in one cell (a
switch node lies on the boundary of two) and is charged by that cell's factor
:math:`w_r`: the route QP is the problem's own with the cost

.. math::

    \tfrac12 z^\top F^\top \operatorname{diag}(w \odot \omega) F z, \qquad
    \omega_{3k + a} = w_{r(k)},

and the half-planes of the cells as extra rows. A boundary the exact optimum crosses
inside an interval is crossed at a switch node here, so the discrete cost converges to
the continuous one from above as K grows.

Routes come from a graph of crossing points (three on each edge two cells share,
plus the start and the goal), joined inside each cell with weight :math:`\sqrt{w}`
times the scaled length; the cheapest simple paths give up to :data:`ROUTES` cell
sequences. Along each, the time is split as the formula's :math:`t_r \propto \sqrt{w_r}
\ell_r` (:math:`\ell_r` the route's scaled length in cell r), then re-split to the
plan's own lengths while the cost falls: that moves the crossing points to where the
path refracts.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import shapely
from numpy.typing import NDArray

from ..errors import SolverError
from ..geometry import convex_pieces, halfplanes
from ..model.constraints import CentroidBox
from ..model.problem import ReducedProblem
from ..model.terrain import Terrain
from ..qp.assembly import QP, assemble, charge_intervals, with_node_halfplanes
from ..recovery.plan import Plan, recover
from ..solvers import AUTO, accepts, available_solvers, get_solver, pick
from ..solvers.base import Solution, Status

__all__ = ["ROUTES", "GroundCell", "ground_cells", "plan_terrain"]

#: Cell sequences tried (the cheapest by the crossing-point graph).
ROUTES = 8
#: Re-splits of the time along a route after its first solve.
RESPLITS = 8


@dataclass(frozen=True)
class GroundCell:
    """A convex polygon of ground with one factor.

    Attributes
    ----------
    vertices : ndarray, shape (M, 2)
    normals, offsets : ndarray
        Half-planes ``normals @ c <= offsets``.
    factor : float
    """

    vertices: NDArray[np.float64]
    normals: NDArray[np.float64]
    offsets: NDArray[np.float64]
    factor: float


def ground_cells(problem: ReducedProblem, terrain: tuple[Terrain, ...]) -> list[GroundCell]:
    """Convex cells of each terrain and of the ground around them (see the module)."""
    f = problem.formation
    shapes = [t.shape for t in terrain]
    ends = shapely.MultiPoint([f.start_centroid, f.goal_centroid])
    hull = shapely.union_all([ends, *shapes]).convex_hull
    x0, y0, x1, y1 = hull.bounds
    pad = 0.5 * max(x1 - x0, y1 - y0, f.radius, 1e-3)
    box = shapely.box(x0 - pad, y0 - pad, x1 + pad, y1 + pad)
    for con in problem.constraints:
        if isinstance(con, CentroidBox) and con.start is None and con.end is None:
            # A box that holds throughout bounds every route: cut the cells to it.
            lo = np.maximum(np.asarray(con.lower, float)[:2], [x0 - pad, y0 - pad])
            hi = np.minimum(np.asarray(con.upper, float)[:2], [x1 + pad, y1 + pad])
            box = box.intersection(shapely.box(*lo, *hi))
    tol = 1e-12 * box.area
    grounds = [(s.intersection(box), t.factor) for s, t in zip(shapes, terrain, strict=True)]
    grounds.append((box.difference(shapely.union_all(shapes)) if shapes else box, 1.0))
    out = []
    for ground, factor in grounds:
        for piece in convex_pieces(ground, tol):
            normals, offsets = halfplanes(piece)
            out.append(GroundCell(piece, normals, offsets, float(factor)))
    return out


def _routes(problem: ReducedProblem, cells: list[GroundCell], scale: float
            ) -> list[tuple[tuple[int, ...], NDArray[np.float64]]]:
    """Up to :data:`ROUTES` cell sequences, cheapest first, each with its polyline of
    crossing points (start, crossings, goal)."""
    f = problem.formation
    polys = [shapely.Polygon(c.vertices) for c in cells]
    tree = shapely.STRtree(polys)
    size = math.sqrt(shapely.union_all(polys).area)
    points = [np.asarray(f.start_centroid, float), np.asarray(f.goal_centroid, float)]
    for i, j in tree.query(polys, predicate="intersects").T:
        edge = polys[i].intersection(polys[j]) if i < j else None
        if edge is None or edge.length <= 1e-9 * size:
            continue
        # The ends too: a route round a corner crosses there.
        points += [np.asarray(edge.interpolate(frac, normalized=True).coords[0])
                   for frac in (0.0, 0.25, 0.5, 0.75, 1.0)]
    keys = {tuple(np.round(p / (1e-9 * size)).astype(int)): k for k, p in enumerate(points)}
    order = sorted(set(keys.values()) | {0, 1})
    points = [points[k] for k in order]
    members: list[list[int]] = [[] for _ in cells]   # crossing points on each cell
    near = tree.query(shapely.points(np.array(points)), predicate="dwithin",
                      distance=1e-9 * size)
    for k, ci in near.T:
        members[int(ci)].append(int(k))
    # Imported here: only plans across terrain need it, and it is a fifth of formqp's
    # import time.
    import networkx as nx

    g = nx.Graph()
    for ci, pts in enumerate(members):
        weight = math.sqrt(cells[ci].factor)
        for a, b in itertools.combinations(pts, 2):
            d = weight * float(np.linalg.norm(points[a] - points[b]))
            if not g.has_edge(a, b) or g[a][b]["weight"] > d:
                g.add_edge(a, b, weight=d, cell=ci)
    found: list[tuple[tuple[int, ...], NDArray[np.float64]]] = []
    seen = set()
    for path in itertools.islice(nx.shortest_simple_paths(g, 0, 1, weight="weight"), 200):
        seq = [g[a][b]["cell"] for a, b in itertools.pairwise(path)]
        keep = [k for k in range(len(seq)) if k == 0 or seq[k] != seq[k - 1]]
        route = tuple(seq[k] for k in keep)
        if route in seen:
            continue
        seen.add(route)
        corners = [path[0], *(path[k] for k in keep[1:]), path[-1]]
        found.append((route, np.array([points[p] for p in corners])))
        if len(found) == ROUTES:
            break
    return found


def _split(lengths: NDArray[np.float64], factors: NDArray[np.float64], K: int
           ) -> tuple[int, ...]:
    """Switch nodes with the time of cell r in proportion to √w_r ℓ_r (at least one
    interval each)."""
    share = np.sqrt(factors) * np.maximum(lengths, 1e-12)
    cuts = np.round(np.cumsum(share)[:-1] / share.sum() * K).astype(int)
    m = len(cuts)
    for r in range(m):
        cuts[r] = min(max(cuts[r], (cuts[r - 1] if r else 0) + 1), K - (m - r))
    return tuple(int(c) for c in cuts)


def _route_qp(base: QP, cells: list[GroundCell], route: tuple[int, ...],
              switches: tuple[int, ...]) -> tuple[QP, NDArray[np.float64]]:
    """The QP along ``route`` with ``switches``, and the factor of each interval."""
    K = base.problem.steps
    bounds = [0, *switches, K]
    factor = np.ones(K)
    for r, ci in enumerate(route):
        factor[bounds[r]:bounds[r + 1]] = cells[ci].factor
    nodes = [np.arange(bounds[r], bounds[r + 1] + 1) for r in range(len(route))]
    qp = with_node_halfplanes(charge_intervals(base, factor), nodes,
                              [cells[ci].normals for ci in route],
                              [cells[ci].offsets for ci in route], "ground cells")
    return qp, factor


@dataclass(frozen=True)
class _Best:
    cost: float
    qp: QP
    solution: Solution
    factor: NDArray[np.float64]
    route: tuple[int, ...]
    lengths: NDArray[np.float64]


def _lengths(qp: QP, x: NDArray, switches: tuple[int, ...], scale: float) -> NDArray:
    c, th = qp.unpack(x)
    step = np.hypot(np.linalg.norm(np.diff(c, axis=0), axis=1), scale * np.diff(th))
    bounds = [0, *switches, qp.problem.steps]
    return np.array([step[a:b].sum() for a, b in itertools.pairwise(bounds)])


def _crossed(cells: list[GroundCell], centroid: NDArray, heading: NDArray, scale: float
             ) -> tuple[tuple[int, ...], NDArray[np.float64]] | None:
    """The cells a path crosses, in order, and its scaled length in each (sampled 16
    times per interval); None if a sample lies in no cell."""
    t = np.linspace(0.0, 1.0, 16, endpoint=False)
    pts = (centroid[:-1, None, :] * (1 - t)[:, None] + centroid[1:, None, :] * t[:, None])
    pts = np.concatenate([pts.reshape(-1, 2), centroid[-1:]])
    polys = [shapely.Polygon(c.vertices) for c in cells]
    inside = shapely.STRtree(polys).query(shapely.points(pts), predicate="intersects")
    owner = np.full(len(pts), -1)
    owner[inside[0][::-1]] = inside[1][::-1]   # the first cell found for each sample
    if (owner < 0).any():
        return None
    step = np.hypot(np.linalg.norm(np.diff(centroid, axis=0), axis=1),
                    scale * np.diff(heading))
    per_sample = np.repeat(step / 16.0, 16)
    route: list[int] = []
    lengths: list[float] = []
    for cell, length in zip(owner[:-1], per_sample, strict=True):
        if route and route[-1] == cell:
            lengths[-1] += float(length)
        else:
            route.append(int(cell))
            lengths.append(float(length))
    return tuple(route), np.array(lengths)


def _route_lengths(base: QP, polyline: NDArray[np.float64], scale: float
                   ) -> NDArray[np.float64]:
    """Scaled length of each leg of a route's polyline, the turn shared in proportion."""
    seg = np.linalg.norm(np.diff(polyline, axis=0), axis=1)
    turn = abs(base.problem.heading_change) * scale
    return np.hypot(seg, turn * seg / max(seg.sum(), 1e-12))


def _along(base: QP, cells: list[GroundCell], route: tuple[int, ...],
           lengths: NDArray[np.float64], solve: Callable[[QP], Solution], scale: float
           ) -> tuple[_Best | None, int]:
    """The cheapest plan found along one route (``lengths``: the scaled length of each
    of its cells, for the first split), and the QPs solved."""
    K = base.problem.steps
    if len(route) > K:
        return None, 0
    factors = np.array([cells[ci].factor for ci in route])
    switches = _split(lengths, factors, K)
    best: _Best | None = None
    seen: set[tuple[int, ...]] = set()
    qps = 0
    for _ in range(RESPLITS + 1):
        if switches in seen:
            break
        seen.add(switches)
        qp, factor = _route_qp(base, cells, route, switches)
        sol = solve(qp)
        qps += 1
        if sol.x is None or sol.status not in (Status.OPTIMAL, Status.INACCURATE):
            even = _split(lengths, np.ones(len(route)), K)
            if best is not None or even in seen:
                break
            # A speed limit may refuse the split by √w: constant speed suits it best.
            switches = even
            continue
        cost = qp.objective(sol.x)
        if best is not None and cost >= best.cost:
            break
        best = _Best(cost, qp, sol, factor, route, _lengths(qp, sol.x, switches, scale))
        switches = _split(best.lengths, factors, K)
    if best is None or len(route) == 1:
        return best, qps
    # A cell the plan only touches (the route dipped into it at a corner) wastes its
    # intervals: drop it, merge its neighbours when they are one cell, plan again.
    touched = best.lengths <= 1e-9 * max(best.lengths.sum(), 1e-12)
    if not touched.any():
        return best, qps
    shorter: list[int] = []
    kept: list[float] = []
    for ci, length, gone in zip(route, best.lengths, touched, strict=True):
        if gone:
            continue
        if shorter and shorter[-1] == ci:
            kept[-1] += float(length)
        else:
            shorter.append(ci)
            kept.append(float(length))
    got, more = _along(base, cells, tuple(shorter), np.array(kept), solve, scale)
    return (got if got is not None and got.cost < best.cost else best), qps + more


def plan_terrain(problem: ReducedProblem, terrain: tuple[Terrain, ...], solver: str,
                 settings: Mapping[str, Any] | None = None) -> Plan:
    """The plan of ``problem`` (standard constraints only) across ``terrain``: the
    cheapest of the route plans (see the module). ``plan.ground`` holds the factor of
    each interval and ``plan.cost`` the weighted energy.

    Raises
    ------
    SolverError
        No route tried had a plan (the standard constraints bind on every one).
    """
    base = assemble(problem)
    f = problem.formation
    scale = math.sqrt(f.inertia / f.mass) if f.mass > 0 else 0.0
    cells = ground_cells(problem, terrain)
    name = pick(base) if str(solver).lower() == AUTO else solver
    if "matrices" not in accepts(name):
        native = [n for n in available_solvers() if "matrices" in accepts(n)]
        raise SolverError(f"{name}: this backend models the problem again from the "
                          f"constraint objects and has no model of terrain; use one that "
                          f"solves formqp's matrices ({', '.join(native)})")
    run = get_solver(name)

    def solve(qp: QP) -> Solution:
        return run(qp, **dict(settings or {}))

    candidates = [(route, _route_lengths(base, polyline, scale))
                  for route, polyline in _routes(problem, cells, scale)]
    # The cells the plan on uniform ground crosses: a route that meets the standard
    # constraints, whatever the graph ranks first.
    uniform = solve(base)
    if uniform.x is not None and uniform.status in (Status.OPTIMAL, Status.INACCURATE):
        c, th = base.unpack(uniform.x)
        crossed = _crossed(cells, c, th, scale)
        if crossed is not None and all(crossed[0] != r for r, _ in candidates):
            candidates.append(crossed)
    best: _Best | None = None
    tried, qps = 0, 1
    for route, lengths in candidates:
        got, n = _along(base, cells, route, lengths, solve, scale)
        tried, qps = tried + 1, qps + n
        if got is not None and (best is None or got.cost < best.cost):
            best = got
    if best is None:
        # The routes are a sample, not all of them: this is no proof that none exists.
        raise SolverError(
            f"no plan across the terrain met the constraints on any of the {tried} routes "
            f"tried ({qps} QPs), though the constraints have plans without the terrain; "
            f"the constraints bind on those routes: "
            f"{', '.join(c.label() for c in problem.constraints)}")
    return replace(recover(best.qp, best.solution), ground=best.factor, terrain=terrain)
