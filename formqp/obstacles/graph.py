r"""Adjacency of configuration-space cells and the shortest routes through them.

Two cells are adjacent when a pose lies in both: their polygons overlap (in an
area, or along an edge within one slice) and their slices are the same or
neighbours (a pose between neighbouring slices has the shared boundary heading).

Routes are searched on the graph of *crossings*: one vertex per pair of adjacent
cells, at a point of their overlap, plus the start and goal poses; two vertices are
joined when they lie in a common cell, with the length of the segment between them
in the plane of ``(c, s θ)``, ``s = √(I/M)``, in which the energy of a move at
constant rate is isotropic. A path's edges name the cells the route passes, in
order. scipy's Dijkstra gives the shortest; the alternatives come from searching
again with the cells already used made dearer (routes that pass the same cells
are counted once).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import shapely
from numpy.typing import NDArray
from scipy.sparse import csgraph

from .cells import CellSet

__all__ = ["DETOUR", "Route", "cell_routes", "crossings"]

#: Weight factor on the cells of every route found, before the next search.
DETOUR = 3.0


@dataclass(frozen=True)
class Route:
    """A sequence of cells from the start pose to the goal pose.

    Attributes
    ----------
    cells : tuple of int
        Indices into the :class:`CellSet`, consecutive ones adjacent.
    points : ndarray, shape (len(cells) + 1, 3)
        Start, one crossing point between each pair of consecutive cells, goal, as
        ``(x, y, θ)``.
    length : float
        Length of the polyline through ``points`` in the scaled plane.
    """

    cells: tuple[int, ...]
    points: NDArray[np.float64]
    length: float


def crossings(cells: CellSet, tol: float) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Pairs ``(i, j)``, i < j, of adjacent cells and a pose ``(x, y, θ)`` in both."""
    polys = np.array(cells.polygons, dtype=object)
    if not len(polys):
        return np.zeros((0, 2), int), np.zeros((0, 3))
    slc = np.array([c.slice for c in cells.cells])
    # Slice s is laid out at x + s·D, so one tree query finds the pairs within a slice,
    # and one with every polygon moved a slice on those with the next slice.
    bounds = shapely.total_bounds(polys)
    D = 2.0 * (bounds[2] - bounds[0]) + 1.0
    verts = [c.vertices for c in cells.cells]
    sizes = np.array([len(v) for v in verts])
    coords = np.concatenate(verts)
    ring_of = np.repeat(np.arange(len(verts)), sizes)

    def laid(shift: int) -> NDArray:
        moved = coords + np.stack([D * (slc[ring_of] + shift), 0 * ring_of], axis=1)
        return shapely.polygons(shapely.linearrings(moved, indices=ring_of))

    tree = shapely.STRtree(laid(0))
    i, j = tree.query(laid(0), predicate="intersects")
    keep = i < j
    i2, j2 = tree.query(laid(1), predicate="intersects")
    i, j = np.r_[i[keep], i2], np.r_[j[keep], j2]
    common = shapely.intersection(polys[i], polys[j])
    same = slc[i] == slc[j]
    size = np.where(same, shapely.length(common), shapely.area(common))
    # Within a slice a shared edge suffices; across slices the overlap must be an area,
    # so that the crossing pose is not a lone corner.
    ok = np.where(same, size > tol, size > tol * tol)
    i, j, common = i[ok], j[ok], common[ok]
    where = shapely.get_coordinates(shapely.point_on_surface(common))
    lo = np.array([c.lo for c in cells.cells])
    hi = np.array([c.hi for c in cells.cells])
    theta = np.where(slc[i] == slc[j], 0.5 * (lo[i] + hi[i]),
                     np.where(slc[i] < slc[j], hi[i], lo[i]))
    return np.stack([i, j], axis=1), np.column_stack([where, theta])


def _graph(cells: CellSet, start: tuple[NDArray, float], goal: tuple[NDArray, float],
           scale: float, tol: float) -> tuple[sp.csr_matrix, NDArray, NDArray, NDArray]:
    """The crossing graph: its weights (scaled lengths), the cell of each edge (as a
    matrix of the same pattern), and the vertices' poses."""
    pairs, points = crossings(cells, tol)
    ends = np.array([[*start[0], start[1]], [*goal[0], goal[1]]], dtype=float)
    pts = np.concatenate([ends, points])             # 0: start, 1: goal, then crossings
    cell_of = np.concatenate([pairs[:, 0], pairs[:, 1]])
    vert_of = np.concatenate([np.arange(len(pairs)), np.arange(len(pairs))]) + 2
    for v, (c, th) in enumerate((start, goal)):
        inside = [ci for ci, cell in enumerate(cells.cells)
                  if cell.contains(np.asarray(c, float), float(th), tol)]
        cell_of = np.concatenate([cell_of, inside]).astype(int)
        vert_of = np.concatenate([vert_of, np.full(len(inside), v)]).astype(int)
    order = np.argsort(cell_of, kind="stable")
    cell_of, vert_of = cell_of[order], vert_of[order]
    cuts = np.flatnonzero(np.diff(cell_of)) + 1
    heads, tails, owner = [], [], []
    for group, ci in zip(np.split(vert_of, cuts), cell_of[np.r_[0, cuts]] if cell_of.size
                         else [], strict=True):
        if group.size < 2:
            continue
        a, b = np.triu_indices(group.size, 1)
        heads.append(group[a])
        tails.append(group[b])
        owner.append(np.full(a.size, ci))
    n = len(pts)
    if not heads:
        return sp.csr_matrix((n, n)), np.zeros((0, 0)), pts, np.zeros(0, int)
    h, t, c = np.concatenate(heads), np.concatenate(tails), np.concatenate(owner)
    u, v = np.minimum(h, t), np.maximum(h, t)
    w = np.linalg.norm((pts[u] - pts[v]) * np.array([1.0, 1.0, scale]), axis=1)
    # The shortest edge of a pair of vertices (they may share two cells) is kept.
    keep = np.lexsort((w, v, u))
    u, v, c, w = u[keep], v[keep], c[keep], w[keep]
    first = np.r_[True, (np.diff(u) != 0) | (np.diff(v) != 0)]
    u, v, c, w = u[first], v[first], c[first], w[first]
    return sp.csr_matrix((w + 1e-12, (u, v)), shape=(n, n)), np.stack([u, v], axis=1), pts, c


def cell_routes(cells: CellSet, start: tuple[NDArray, float], goal: tuple[NDArray, float],
                scale: float, k: int, tol: float, spread: bool = True) -> list[Route]:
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
    """
    weights, edges, pts, owner = _graph(cells, start, goal, scale, tol)
    if not edges.size:
        return []
    polys = np.array(cells.polygons, dtype=object)
    ends = np.unique(owner[(edges[:, 0] < 2) | (edges[:, 1] < 2)])
    cell_of = {(int(a), int(b)): int(c) for (a, b), c in zip(edges, owner, strict=True)}
    w = np.array([1.0, 1.0, scale])
    factor = np.ones(len(cells))
    routes: list[Route] = []
    seen: set[tuple[int, ...]] = set()
    for _ in range(2 * k):
        graph = sp.csr_matrix((weights.data * factor[owner], weights.indices, weights.indptr),
                              shape=weights.shape)
        dist, pred = csgraph.dijkstra(graph, directed=False, indices=0,
                                      return_predecessors=True)
        if not np.isfinite(dist[1]):
            break
        path = [1]
        while path[-1] != 0:
            path.append(int(pred[path[-1]]))
        path.reverse()
        seq = [cell_of[(min(a, b), max(a, b))] for a, b in itertools.pairwise(path)]
        keep = [0] + [n for n in range(1, len(seq)) if seq[n] != seq[n - 1]]
        route = tuple(seq[n] for n in keep)
        via = pts[[path[n] for n in keep[1:]]] if len(keep) > 1 else np.zeros((0, 3))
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
