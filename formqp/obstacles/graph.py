r"""Adjacency of configuration-space cells and the shortest routes through them.

Two cells are adjacent when a pose lies in both: their polygons overlap (in an
area, or along an edge within one slice) and their slices are the same or
neighbours (a pose between neighbouring slices has the shared boundary heading).

Routes are searched on the graph of *crossings*: one vertex per pair of adjacent
cells, at a point of their overlap, plus the start and goal poses; two vertices are
joined when they lie in a common cell, with the length of the segment between them
in the plane of ``(c, s θ)``, ``s = √(I/M)``, in which the energy of a move at
constant rate is isotropic (times :math:`\sqrt{w}` in a cell on ground of factor
:math:`w`, :func:`.cells.on_ground`). A path's edges name the cells the route passes, in
order. scipy's Dijkstra gives the shortest; the alternatives come from searching
again with the cells already used made dearer (routes that pass the same cells
are counted once).

With time phases (obstacles with windows, :func:`.cells.phased`) the graph is
time-expanded: a cell of phase ``p`` also touches the cells of phase ``p + 1`` that
share a pose with it, and the edges are directed so that a path never goes back to
an earlier phase (it passes on at the phase's last node, which lies in both cells).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import shapely
from numpy.typing import NDArray
from scipy.sparse import csgraph

from .cells import Cell, CellSet

__all__ = ["DENSE_UP_TO", "DETOUR", "NEAREST", "Graph", "Route", "cell_pairs", "cell_routes",
           "crossings", "metric", "route_graph", "with_end_cells"]

#: Weight factor on the cells of every route found, before the next search.
DETOUR = 3.0


@dataclass(frozen=True)
class Route:
    """A sequence of cells from the start pose to the goal pose.

    Attributes
    ----------
    cells : tuple of int
        Indices into the :class:`CellSet`, consecutive ones adjacent.
    points : ndarray, shape (len(cells) + 1, 3) or (len(cells) + 1, 4)
        Start, one crossing point between each pair of consecutive cells, goal, as
        ``(x, y, θ)`` (``(x, y, z, θ)`` in altitude layers).
    length : float
        Length of the polyline through ``points`` in the scaled plane.
    """

    cells: tuple[int, ...]
    points: NDArray[np.float64]
    length: float


def _laid(cells: CellSet, shift: int, D: float) -> NDArray:
    """The cells' polygons with slice ``s`` moved to ``x + (s + shift)·D``."""
    slc = np.array([c.slice for c in cells.cells])
    verts = [c.vertices for c in cells.cells]
    ring_of = np.repeat(np.arange(len(verts)), [len(v) for v in verts])
    moved = np.concatenate(verts) + np.stack([D * (slc[ring_of] + shift), 0 * ring_of], axis=1)
    return shapely.polygons(shapely.linearrings(moved, indices=ring_of))


def crossings(cells: CellSet, tol: float, other: CellSet | None = None
              ) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Pairs ``(i, j)``, i < j, of adjacent cells and a pose ``(x, y, θ)`` in both.

    With ``other``: the pairs of a cell ``i`` of ``cells`` and a cell ``j`` of
    ``other`` (indices of each set) that share a pose, by the same rule (the next
    time phase's cells, where a route passes on at the phase's last node).
    """
    b = cells if other is None else other
    if not len(cells) or not len(b):
        return np.zeros((0, 2), int), np.zeros((0, 3))
    polys = np.array(cells.polygons, dtype=object)
    polys_b = np.array(b.polygons, dtype=object)
    slc = np.array([c.slice for c in cells.cells])
    slc_b = np.array([c.slice for c in b.cells])
    # Slice s is laid out at x + s·D, so one tree query finds the pairs within a slice,
    # and one with every polygon moved a slice on those with the next slice.
    bounds = shapely.total_bounds(np.concatenate([polys, polys_b]))
    D = 2.0 * (bounds[2] - bounds[0]) + 1.0
    tree = shapely.STRtree(_laid(b, 0, D))
    i, j = tree.query(_laid(cells, 0, D), predicate="intersects")
    if other is None:
        keep = i < j
        i, j = i[keep], j[keep]
    i2, j2 = tree.query(_laid(cells, 1, D), predicate="intersects")
    i, j = np.r_[i, i2], np.r_[j, j2]
    if other is not None:
        i3, j3 = tree.query(_laid(cells, -1, D), predicate="intersects")
        i, j = np.r_[i, i3], np.r_[j, j3]
    common = shapely.intersection(polys[i], polys_b[j])
    same = slc[i] == slc_b[j]
    size = np.where(same, shapely.length(common), shapely.area(common))
    # Within a slice a shared edge suffices; across slices the overlap must be an area,
    # so that the crossing pose is not a lone corner.
    ok = np.where(same, size > tol, size > tol * tol)
    i, j, common = i[ok], j[ok], common[ok]
    where = shapely.get_coordinates(shapely.point_on_surface(common))
    lo = np.array([c.lo for c in cells.cells])
    hi = np.array([c.hi for c in cells.cells])
    theta = np.where(slc[i] == slc_b[j], 0.5 * (lo[i] + hi[i]),
                     np.where(slc[i] < slc_b[j], hi[i], lo[i]))
    return np.stack([i, j], axis=1), np.column_stack([where, theta])


def _phase_crossings(cells: CellSet, tol: float
                     ) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """The crossings of every phase, and between each phase and the next (indices of
    the whole set)."""
    if cells.phases == 1:
        return crossings(cells, tol)
    phase = cells.phase_of()
    ids = [np.flatnonzero(phase == p) for p in range(cells.phases)]
    parts = [cells.of_phase(p) for p in range(cells.phases)]
    pairs, points = [], []
    for p in range(cells.phases):
        got = [(crossings(parts[p], tol), ids[p], ids[p])]
        if p + 1 < cells.phases:
            got.append((crossings(parts[p], tol, parts[p + 1]), ids[p], ids[p + 1]))
        for (pr, pt), a, b in got:
            pairs.append(np.stack([a[pr[:, 0]], b[pr[:, 1]]], axis=1))
            points.append(pt)
    return np.concatenate(pairs).astype(int), np.concatenate(points)


def with_end_cells(cells: CellSet, ends: Sequence[Cell], tol: float,
                   crossed: tuple[NDArray[np.int64], NDArray[np.float64]] | None = None
                   ) -> tuple[CellSet, tuple[NDArray[np.int64], NDArray[np.float64]]]:
    """``cells`` with the cells of single headings ``ends`` (an end pose's own heading,
    ``lo == hi``) appended, and the crossings of them all for :func:`route_graph`
    (``crossed``: those of ``cells`` when found otherwise, as poses ``(x, y, z, θ)`` of
    altitude layers; an end cell then meets the cells of its own layer).

    A cell of a slice is clear over the slice, so an end close to an obstacle or a
    region's edge lies in none (the shape turned within the slice would not be
    clear). The free centroids at the end's heading alone contain it; such a cell
    meets every cell of a slice that holds that heading, at that heading.
    """
    pairs, points = _phase_crossings(cells, tol) if crossed is None else crossed
    layered = points.shape[1] == 4
    polys = tuple(shapely.Polygon(e.vertices) for e in ends)
    more_pairs, more_points = [], []
    for j, (e, pe) in enumerate(zip(ends, polys, strict=True)):
        for i, c in enumerate(cells.cells):
            if (c.phase != e.phase or not c.lo <= e.lo <= c.hi
                    or (layered and (c.floor, c.ceiling) != (e.floor, e.ceiling))):
                continue
            common = shapely.intersection(pe, cells.polygons[i])
            if shapely.area(common) > tol * tol:
                x, y = shapely.get_coordinates(shapely.point_on_surface(common))[0]
                more_pairs.append((i, len(cells) + j))
                more_points.append((x, y, 0.5 * (e.floor + e.ceiling), e.lo) if layered
                                   else (x, y, e.lo))
    joined = CellSet((*cells.cells, *ends), cells.edges, cells.width,
                     (*cells.polygons, *polys), cells.phase_nodes)
    if more_pairs:
        pairs = np.concatenate([pairs, np.array(more_pairs, dtype=int)])
        points = np.concatenate([points, np.array(more_points, dtype=float)])
    return joined, (pairs, points)


#: A cell with at most this many vertices (crossings, start, goal) joins every pair;
#: beyond it each vertex joins its NEAREST nearest (see :func:`cell_pairs`).
DENSE_UP_TO, NEAREST = 16, 8


def metric(width: int, scale: float) -> NDArray[np.float64]:
    """Weights of a pose's coordinates ``(x, y[, z], θ)`` in the scaled distance."""
    return np.r_[np.ones(width - 1), scale]


def cell_pairs(pts: NDArray[np.float64]) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """The pairs ``a < b`` of a cell's vertices that get an edge: all of them, or with
    more than :data:`DENSE_UP_TO` vertices each one's :data:`NEAREST` nearest and the
    vertex nearest their mean (which keeps the cell's vertices connected). A path
    between two far vertices then hops through others of the same convex cell: it stays
    in the cell and is a little longer, where all pairs would be quadratic in the
    vertices (widened cells overlap many others: 6.7 million edges for 968 cells)."""
    g = pts.shape[0]
    if g <= DENSE_UP_TO:
        return np.triu_indices(g, 1)
    d = np.linalg.norm(pts[:, None, :] - pts[None, :, :], axis=2)
    near = np.argpartition(d, NEAREST, axis=1)[:, :NEAREST + 1]
    hub = int(np.argmin(np.linalg.norm(pts - pts.mean(axis=0), axis=1)))
    a = np.r_[np.repeat(np.arange(g), NEAREST + 1), np.full(g, hub)]
    b = np.r_[near.ravel(), np.arange(g)]
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    key = np.unique(lo[lo < hi].astype(np.int64) * g + hi[lo < hi])
    return key // g, key % g


def _graph(cells: CellSet, start: tuple[NDArray, float], goal: tuple[NDArray, float],
           scale: float, tol: float,
           crossed: tuple[NDArray[np.int64], NDArray[np.float64]] | None = None,
           end_tol: float | None = None
           ) -> tuple[sp.csr_matrix, NDArray, NDArray, NDArray]:
    """The crossing graph: its weights (scaled lengths), its edges ``(from, to)``, the
    vertices' poses and the cell of each edge.

    An edge runs from one vertex of a cell to another when the second is no earlier
    in time: a vertex inside a phase is at that phase, a crossing to the next phase
    half a phase later, the start before every phase and the goal after; so every
    path visits the phases in order (without windows: both ways, but for the start
    and goal). ``crossed``: the crossings found otherwise (pairs and poses: the
    altitude layers' of :mod:`.air`, whose poses are ``(x, y, z, θ)``). ``end_tol``
    (default ``tol``): how far outside a cell the start or goal may be and still be
    in it; cells are backed off from the free set, so an end that touches an
    obstacle or a region's edge lies just outside every cell."""
    pairs, points = _phase_crossings(cells, tol) if crossed is None else crossed
    ends = np.array([[*start[0], start[1]], [*goal[0], goal[1]]], dtype=float)
    pts = np.concatenate([ends, points])             # 0: start, 1: goal, then crossings
    phase = cells.phase_of()
    when = np.r_[-1.0, float(cells.phases),
                 0.5 * (phase[pairs[:, 0]] + phase[pairs[:, 1]]) if len(pairs) else []]
    cell_of = np.concatenate([pairs[:, 0], pairs[:, 1]])
    vert_of = np.concatenate([np.arange(len(pairs)), np.arange(len(pairs))]) + 2
    for v, (c, th), p in zip((0, 1), (start, goal), (0, cells.phases - 1), strict=True):
        inside = [ci for ci, cell in enumerate(cells.cells)
                  if cell.phase == p and cell.contains(np.asarray(c, float), float(th),
                                                       tol if end_tol is None else end_tol)]
        cell_of = np.concatenate([cell_of, inside]).astype(int)
        vert_of = np.concatenate([vert_of, np.full(len(inside), v)]).astype(int)
    order = np.argsort(cell_of, kind="stable")
    cell_of, vert_of = cell_of[order], vert_of[order]
    cuts = np.flatnonzero(np.diff(cell_of)) + 1
    heads, tails, owner = [], [], []
    weigh = metric(pts.shape[1], scale)
    for group, ci in zip(np.split(vert_of, cuts), cell_of[np.r_[0, cuts]] if cell_of.size
                         else [], strict=True):
        if group.size < 2:
            continue
        a, b = cell_pairs(pts[group] * weigh)
        heads.append(group[a])
        tails.append(group[b])
        owner.append(np.full(a.size, ci))
    n = len(pts)
    if not heads:
        return sp.csr_matrix((n, n)), np.zeros((0, 0)), pts, np.zeros(0, int)
    h, t, c = np.concatenate(heads), np.concatenate(tails), np.concatenate(owner)
    fwd, back = when[h] <= when[t], when[t] <= when[h]
    u, v, c = np.r_[h[fwd], t[back]], np.r_[t[fwd], h[back]], np.r_[c[fwd], c[back]]
    w = np.linalg.norm((pts[u] - pts[v]) * metric(pts.shape[1], scale), axis=1)
    # Across terrain a length in a cell of factor w costs √w times more: at the best
    # split of the time, the energy is M (Σ √w_r ℓ_r)² / 2T.
    w = w * np.sqrt(np.array([cell.factor for cell in cells.cells]))[c]
    # The shortest edge of a pair of vertices (they may share two cells) is kept.
    keep = np.lexsort((w, v, u))
    u, v, c, w = u[keep], v[keep], c[keep], w[keep]
    first = np.r_[True, (np.diff(u) != 0) | (np.diff(v) != 0)]
    u, v, c, w = u[first], v[first], c[first], w[first]
    return sp.csr_matrix((w + 1e-12, (u, v)), shape=(n, n)), np.stack([u, v], axis=1), pts, c


#: The crossing graph of :func:`route_graph`: weights, edges, vertex poses, edge cells.
Graph = tuple[sp.csr_matrix, NDArray, NDArray, NDArray]


def route_graph(cells: CellSet, start: tuple[NDArray, float], goal: tuple[NDArray, float],
                scale: float, tol: float,
                crossed: tuple[NDArray[np.int64], NDArray[np.float64]] | None = None,
                end_tol: float | None = None) -> Graph:
    """The crossing graph of ``cells`` from ``start`` to ``goal``, for
    :func:`cell_routes` to search (several times, with other weights); ``crossed``:
    the crossings, when found otherwise, and ``end_tol`` (see :func:`_graph`)."""
    return _graph(cells, start, goal, scale, tol, crossed, end_tol)


def cell_routes(cells: CellSet, start: tuple[NDArray, float], goal: tuple[NDArray, float],
                scale: float, k: int, tol: float, spread: bool = True,
                durations: NDArray[np.float64] | None = None,
                graph: Graph | None = None) -> list[Route]:
    """Up to ``k`` routes (distinct cell sequences) from start to goal: the shortest,
    then each next one the shortest once the cells used so far, and the cells their
    centroid paths cross in other slices, cost :data:`DETOUR` times more, which
    finds the other ways round an obstacle rather than near copies of the first
    route.

    Parameters
    ----------
    cells : CellSet
    start, goal : (centroid, heading)
    scale : float
        ``s = √(I/M)``: the heading's weight in the distance.
    k : int
        Routes wanted.
    tol : float
        Containment and overlap tolerance (metres).
    spread : bool
        Make the crossed cells of other slices dearer too (else only the route's own
        cells: the alternatives then mostly differ in heading).
    durations : ndarray, optional
        With time phases: each phase's duration; a length in phase ``p`` then counts
        ``mean(durations) / durations[p]`` times (a move costs less where there is
        more time for it), so the route moves on in the long phases and waits in the
        short ones. Default: lengths alone.
    graph : optional
        :func:`route_graph` of the same arguments, when it was built already.
    """
    weights, edges, pts, owner = (graph if graph is not None
                                  else _graph(cells, start, goal, scale, tol))
    if not edges.size:
        return []
    polys = np.array(cells.polygons, dtype=object)
    ends = np.unique(owner[(edges[:, 0] < 2) | (edges[:, 1] < 2)])
    # Edges are sorted by (from, to): an edge's cell is found by bisection.
    n = weights.shape[0]
    keys = edges[:, 0].astype(np.int64) * n + edges[:, 1]
    w = metric(pts.shape[1], scale)
    factor = np.ones(len(cells))
    if durations is not None and cells.phases > 1:
        factor = float(np.mean(durations)) / np.asarray(durations, float)[cells.phase_of()]
    routes: list[Route] = []
    seen: set[tuple[int, ...]] = set()
    for _ in range(2 * k):
        graph = sp.csr_matrix((weights.data * factor[owner], weights.indices, weights.indptr),
                              shape=weights.shape)
        dist, pred = csgraph.dijkstra(graph, directed=True, indices=0,
                                      return_predecessors=True)
        if not np.isfinite(dist[1]):
            break
        path = [1]
        while path[-1] != 0:
            path.append(int(pred[path[-1]]))
        path.reverse()
        steps = np.array(path[:-1], dtype=np.int64) * n + np.array(path[1:], dtype=np.int64)
        seq = owner[np.searchsorted(keys, steps)].tolist()
        keep = [0] + [n for n in range(1, len(seq)) if seq[n] != seq[n - 1]]
        route = tuple(seq[n] for n in keep)
        via = (pts[[path[n] for n in keep[1:]]] if len(keep) > 1
               else np.zeros((0, pts.shape[1])))
        poly = np.concatenate([pts[:1], via, pts[1:2]])
        # Dearer: every cell the route's centroid path crosses, in any slice, but the
        # cells of the start and goal poses, which every route shares.
        if spread:
            crossed = shapely.intersects(polys, shapely.LineString(poly[:, :2]))
            crossed[ends] = False
            factor[crossed] *= DETOUR
        factor[list(route)] *= DETOUR
        if route in seen:
            continue
        seen.add(route)
        length = float(np.linalg.norm(np.diff(poly * w, axis=0), axis=1).sum())
        routes.append(Route(route, poly, length))
        if len(routes) >= k:
            break
    return routes
