r"""Heading-sliced configuration-space cells: convex sets of poses that are all clear.

A pose is ``(c, θ)``; the protected shape (the agents' hull and the body, body-frame
vertices ``b_j``) then occupies ``c + R(θ) B``. The heading range is cut into
slices ``[θ_a, θ_b]``. Over a slice the shape stays inside one convex polygon
``S_ab``: the hull of ``R(θ_a) B`` and ``R(θ_b) B`` padded by the sagitta bound
``ρ (1 − cos(w/2))`` (``ρ = max_j |b_j|``, ``w = θ_b − θ_a``), since each vertex
strays from its chord by at most that while it turns.

For one slice
    * the centroids that keep ``S_ab`` clear of an obstacle ``O`` with clearance
      ``d`` are the outside of the Minkowski sum ``(O ⊕ disc(d)) ⊕ (−S_ab)``;
    * the centroids that keep ``S_ab`` inside a convex region are the region eroded
      by ``S_ab``: each edge's half-plane ``n·x <= β`` moved in by ``h_S(n)``, the
      support of ``S_ab`` in the normal's direction.

The free set of the slice is the admissible set (the eroded regions, or a box round
the problem when there are none) minus the union of the sums; shapely computes it,
and decomposes it into convex pieces (its constrained Delaunay triangles, then
adjacent pieces merged while their union stays convex). A :class:`Cell` is one piece
times the slice: convex in ``(c, θ)``, and every pose in it is clear, so a straight
move between two poses of one cell (the centroid on a segment, the heading at a
constant rate) keeps the shape clear at every instant.

The clearance disc is approximated by shapely's inscribed polygon, so its radius is
raised by ``1 / cos(π / (4 q))`` (``q`` segments per quarter circle) to make it
circumscribed; the sagitta pad (small) is added by moving every edge of the sum out
(a mitred offset, which holds the pad's disc); every sum is pushed out by a back-off
on top, so that poses on a cell's boundary are clear by a margin, not only up to
rounding.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from functools import lru_cache
from typing import Any, TypedDict

import numpy as np
import shapely
from numpy.typing import NDArray

from ..geometry import convex_hull, convex_pieces, halfplanes, rotation_matrix
from ..model.terrain import Terrain

__all__ = ["Cell", "CellSet", "build_cells", "clear_cache", "heading_cells", "on_ground", "phased",
           "route_shapes", "slice_edges", "swept_hull", "widened"]

#: Segments per quarter circle of the buffered discs.
QUAD_SEGS = 2
#: Margin added to every forbidden set, relative to the problem's length scale.
BACKOFF = 1e-6
#: Cells whose area is below this fraction of the length scale squared are dropped.
MIN_AREA = 1e-10


@dataclass(frozen=True)
class Cell:
    """A convex polygon of centroids times a heading slice; every pose in it is clear.

    Attributes
    ----------
    slice : int
        Index of the heading slice.
    lo, hi : float
        The slice's heading bounds (radians).
    vertices : ndarray, shape (M, 2)
        The polygon, counter-clockwise.
    normals, offsets : ndarray, shapes (M, 2), (M,)
        Its half-planes ``normals @ c <= offsets``.
    phase : int
        The time phase whose active obstacles and regions it keeps clear of (0 when
        no constraint has a time window; see :func:`phased`).
    floor, ceiling : float
        For 3-D formations: the centroid's altitude range (an altitude layer,
        :mod:`.air`); ±inf for planar ones.
    factor : float
        The energy factor of the ground under it (1 without terrain; see
        :func:`on_ground`).
    """

    slice: int
    lo: float
    hi: float
    vertices: NDArray[np.float64]
    normals: NDArray[np.float64]
    offsets: NDArray[np.float64]
    phase: int = 0
    floor: float = -math.inf
    ceiling: float = math.inf
    factor: float = 1.0

    def contains(self, centroid: NDArray[np.float64], heading: float, tol: float = 0.0) -> bool:
        """Whether the pose lies in the cell (up to ``tol`` metres and radians); a 3-D
        centroid's altitude within the layer too."""
        high = centroid.size < 3 or self.floor - tol <= centroid[2] <= self.ceiling + tol
        return bool(high and self.lo - tol <= heading <= self.hi + tol
                    and np.all(self.normals @ centroid[:2] <= self.offsets + tol))


@dataclass(frozen=True)
class CellSet:
    """The cells of every slice of a heading range.

    Attributes
    ----------
    cells : tuple of Cell
    edges : ndarray
        Slice boundaries, increasing; slice ``i`` is ``[edges[i], edges[i + 1]]``.
    width : float
        The largest slice width (radians).
    polygons : tuple of shapely.Polygon
        The cells' polygons, for the adjacency search.
    phase_nodes : tuple of int
        With time phases (see :func:`phased`): the first node of each phase, then the
        last node ``K``; phase ``p`` spans the nodes ``phase_nodes[p] …
        phase_nodes[p + 1]``. Empty: one phase, the whole horizon.
    """

    cells: tuple[Cell, ...]
    edges: NDArray[np.float64]
    width: float
    polygons: tuple[shapely.Polygon, ...]
    phase_nodes: tuple[int, ...] = ()

    def __len__(self) -> int:
        return len(self.cells)

    @property
    def phases(self) -> int:
        """Number of time phases (1 without windows)."""
        return max(1, len(self.phase_nodes) - 1)

    def phase_of(self) -> NDArray[np.int64]:
        """Each cell's phase."""
        return np.array([c.phase for c in self.cells], dtype=int)

    def of_phase(self, phase: int) -> CellSet:
        """The cells of one phase (the indices change)."""
        keep = [i for i, c in enumerate(self.cells) if c.phase == phase]
        return CellSet(tuple(self.cells[i] for i in keep), self.edges, self.width,
                       tuple(self.polygons[i] for i in keep))


def slice_edges(lo: float, hi: float, width: float) -> NDArray[np.float64]:
    """Boundaries of slices of at most ``width`` covering ``[lo, hi]``, with 0 (the
    start heading) among them."""
    below = max(1, math.ceil(-lo / width - 1e-12)) if lo < 0 else 0
    above = max(1, math.ceil(hi / width - 1e-12)) if hi > 0 else 0
    return width * np.arange(-below, above + 1, dtype=float)


def swept_hull(shape: NDArray[np.float64], lo: float, hi: float
               ) -> tuple[NDArray[np.float64], float]:
    """Hull of the shape at both ends of ``[lo, hi]`` and the pad (the sagitta bound)
    that makes it cover the shape at every heading in between."""
    ends = np.einsum("tab,mb->tma", rotation_matrix(np.array([lo, hi])), shape).reshape(-1, 2)
    radius = float(np.linalg.norm(shape, axis=1).max())
    return convex_hull(ends), radius * (1.0 - math.cos(0.5 * (hi - lo)))


def _disc_radius(r: float) -> float:
    """Radius of shapely's buffer whose inscribed polygon circumscribes a disc of r."""
    return r / math.cos(math.pi / (4 * QUAD_SEGS))


def _halfplane_clip(poly: shapely.Geometry, normal: NDArray, offset: float,
                    size: float) -> shapely.Geometry:
    """``poly ∩ {x : normal·x <= offset}`` with the half-plane as a large square."""
    t = np.array([-normal[1], normal[0]])
    foot = normal * offset
    square = shapely.Polygon([foot + size * t, foot - size * t,
                              foot - size * t - 2 * size * normal,
                              foot + size * t - 2 * size * normal])
    return poly.intersection(square)


Key = tuple[tuple[float, ...], ...]


@lru_cache(maxsize=4096)
def _free_set(shape: Key, lo: float, hi: float, obstacles: tuple[tuple[Key, float], ...],
              regions: tuple[Key, ...], box: tuple[float, float, float, float],
              backoff: float) -> shapely.Geometry:
    """The centroids that keep the shape clear over the slice (cached per shape,
    obstacles, regions and slice)."""
    hull, pad = swept_hull(np.array(shape), lo, hi)
    size = 10.0 * max(box[2] - box[0], box[3] - box[1], 1.0)
    admissible: shapely.Geometry = shapely.box(*box)
    for region in regions:
        normals, offsets = halfplanes(np.array(region))
        support = (hull @ normals.T).max(axis=0) + pad + backoff
        for n, beta in zip(normals, offsets - support, strict=True):
            admissible = _halfplane_clip(admissible, n, float(beta), size)
    if admissible.is_empty:
        return admissible
    sums = []
    for verts, clearance in obstacles:
        obst = np.array(verts)
        if clearance > 0.0:
            grown = shapely.Polygon(obst).buffer(_disc_radius(clearance), quad_segs=QUAD_SEGS)
            obst = np.asarray(grown.exterior.coords)[:-1]
        pairs = (obst[:, None, :] - hull[None, :, :]).reshape(-1, 2)
        total = shapely.MultiPoint(pairs).convex_hull
        # The pad by mitred offsets: each edge moved out by it, which holds the disc
        # of that radius round every vertex (a bevel cuts no nearer than that either).
        sums.append(total.buffer(pad + backoff, join_style="mitre", mitre_limit=2.0))
    if not sums:
        return admissible
    return admissible.difference(shapely.union_all(sums))


def clear_cache() -> None:
    """Forget the free sets kept between plans (:func:`_free_set`): a benchmark of cold
    plans starts each one without them."""
    _free_set.cache_clear()


def _key(poly: NDArray[np.float64]) -> Key:
    return tuple(tuple(float(x) for x in p) for p in poly)


def build_cells(shape: NDArray[np.float64], obstacles: Sequence[tuple[NDArray, float]],
                regions: Sequence[NDArray], box: tuple[float, float, float, float],
                edges: NDArray[np.float64], length_scale: float) -> CellSet:
    """Cells of every slice between consecutive ``edges``.

    Parameters
    ----------
    shape : ndarray, shape (m, 2)
        Body-frame vertices of the protected shape.
    obstacles : sequence of (vertices, clearance)
    regions : sequence of vertex arrays
        Convex regions the shape must stay inside (all of them at once).
    box : (xmin, ymin, xmax, ymax)
        The admissible centroids when there is no region (else intersected with it).
    edges : ndarray
        Slice boundaries, increasing.
    length_scale : float
        Sets the back-off and the smallest area kept.
    """
    key_shape = _key(shape)
    key_obst = tuple((_key(v), float(d)) for v, d in obstacles)
    key_regions = tuple(_key(r) for r in regions)
    tol = MIN_AREA * length_scale**2
    cells: list[Cell] = []
    polys: list[shapely.Polygon] = []
    for i, (lo, hi) in enumerate(itertools.pairwise(edges)):
        free = _free_set(key_shape, float(lo), float(hi), key_obst, key_regions, box,
                         BACKOFF * length_scale)
        for verts in convex_pieces(free, tol):
            if len(verts) < 3:
                continue
            normals, offsets = halfplanes(verts)
            cells.append(Cell(i, float(lo), float(hi), verts, normals, offsets))
            polys.append(shapely.Polygon(verts))
    width = float(np.diff(edges).max()) if edges.size > 1 else 0.0
    return CellSet(tuple(cells), edges, width, tuple(polys))


def heading_cells(shape: NDArray[np.float64], obstacles: Sequence[tuple[NDArray, float]],
                  regions: Sequence[NDArray], box: tuple[float, float, float, float],
                  pose: tuple[NDArray[np.float64], float], length_scale: float, tol: float,
                  terrain: Sequence[Terrain] = (), **marks: Any) -> list[Cell]:
    """The cells of one heading alone (a slice of zero width, ``slice = -1``) that hold
    ``pose`` within ``tol``: for an end pose that no slice's cell holds (see
    :func:`.graph.with_end_cells`). ``terrain`` cuts them as :func:`on_ground`;
    ``marks`` are further fields (a phase, a layer's altitudes)."""
    centroid, heading = pose
    own = on_ground(build_cells(shape, obstacles, regions, box, np.array([heading, heading]),
                                length_scale), terrain, length_scale)
    cells = [replace(e, slice=-1, **marks) for e in own.cells]
    return [e for e in cells if e.contains(centroid, heading, tol)]


class RouteShapes(TypedDict):
    """A route's cells as :class:`~formqp.recovery.info.RouteInfo` keeps them."""

    route_cells: tuple[tuple[tuple[float, float], ...], ...]
    route_slices: tuple[tuple[float, float], ...]


def route_shapes(cells: CellSet, ids: Sequence[int]) -> RouteShapes:
    """The polygons and heading slices of the cells ``ids`` (for figures)."""
    return {"route_cells": tuple(tuple((float(x), float(y)) for x, y in cells.cells[i].vertices)
                                 for i in ids),
            "route_slices": tuple((cells.cells[i].lo, cells.cells[i].hi) for i in ids)}


def phased(sets: Sequence[CellSet], nodes: Sequence[int]) -> CellSet:
    """One cell set of the time phases' cell sets, each cell marked with its phase.

    Parameters
    ----------
    sets : sequence of CellSet
        The cells of each phase (built on the same slice edges), in time order.
    nodes : sequence of int
        The first node of each phase, then ``K``.
    """
    if len(nodes) != len(sets) + 1:
        raise ValueError("phased: give one more node than phases")
    cells = tuple(replace(c, phase=p) for p, s in enumerate(sets) for c in s.cells)
    polys = tuple(poly for s in sets for poly in s.polygons)
    first = sets[0]
    return CellSet(cells, first.edges, first.width, polys, tuple(int(k) for k in nodes))




def widened(cells: CellSet, tol: float) -> CellSet:
    """The cells and, beside them, large convex cells that overlap them, for routes of
    plans whose cost punishes sudden changes (smooth plans).

    * Per slice, one about each cell's centroid ``x``: the obstacles are the convex
      pieces of the hull of the slice's free set (the union of its cells) outside it,
      and each piece that the polygon still meets, nearest first, is cut off by the
      half-plane through its point ``y`` nearest ``x``, normal to ``y − x`` (which holds
      the whole convex piece beyond it). What is left is convex and free. A convex
      decomposition cuts a passage into slivers, each of which a route must pass in a
      node or two; these cells overlap in areas, so a route needs fewer switches and
      has room to time them.
    * Per pair of neighbouring slices, the same in the intersection of their free
      sets, about the centroids of its convex pieces: such a cell is clear over both
      slices, so it overlaps the cells of either in a range of headings, and a switch
      to or from it leaves the heading free there (between two cells of neighbouring
      slices it is pinned to their common boundary).

    Pieces below ``tol`` of area are seams of the unions, not obstacles.
    """
    groups: dict[tuple[int, int], list[int]] = {}
    for i, c in enumerate(cells.cells):
        groups.setdefault((c.slice, c.phase), []).append(i)
    free = {key: shapely.union_all([cells.polygons[i] for i in ids])
            for key, ids in groups.items()}
    made: list[tuple[Cell, shapely.Polygon]] = []
    for (sl, phase), ids in groups.items():
        first = cells.cells[ids[0]]
        seeds = [cells.polygons[i].centroid for i in ids]
        made += _widen_in(free[(sl, phase)], seeds, first, first.hi, tol)
        if (sl + 1, phase) not in groups:
            continue
        both = free[(sl, phase)].intersection(free[(sl + 1, phase)])
        if both.is_empty or both.area <= tol:
            continue
        seeds = [shapely.Polygon(v).centroid for v in convex_pieces(both, tol)]
        upper = cells.cells[groups[(sl + 1, phase)][0]].hi
        made += _widen_in(both, seeds, first, upper, tol)
    return CellSet((*cells.cells, *(c for c, _ in made)), cells.edges, cells.width,
                   (*cells.polygons, *(p for _, p in made)), cells.phase_nodes)


def _widen_in(free: shapely.Geometry, seeds: list[shapely.Point], like: Cell, hi: float,
              tol: float) -> list[tuple[Cell, shapely.Polygon]]:
    """The distinct widened cells of ``free`` about ``seeds`` (see :func:`widened`),
    with the slice and phase of ``like`` and headings ``like.lo … hi``."""
    hull = free.convex_hull
    if hull.geom_type != "Polygon":
        return []
    pieces = [shapely.Polygon(v) for v in convex_pieces(hull.difference(free), tol)]
    size = 10.0 * max(float(np.ptp(np.asarray(hull.exterior.coords), axis=0).max()), 1.0)
    out: list[tuple[Cell, shapely.Polygon]] = []
    seen: set[tuple[float, ...]] = set()
    for seed in seeds:
        verts = _widest(seed, hull, pieces, size, tol)
        if verts is None:
            continue
        key = tuple(np.round(verts, 9).ravel().tolist())
        if key in seen:
            continue
        seen.add(key)
        normals, offsets = halfplanes(verts)
        out.append((Cell(like.slice, like.lo, hi, verts, normals, offsets, like.phase),
                    shapely.Polygon(verts)))
    return out

def _widest(seed: shapely.Point, hull: shapely.Polygon, pieces: list[shapely.Polygon],
            size: float, tol: float) -> NDArray[np.float64] | None:
    """The hull cut by one half-plane per piece it meets, nearest first (see
    :func:`widened`); None when the seed touches a piece or little is left."""
    poly: shapely.Geometry = hull
    x = np.array([seed.x, seed.y])
    order: NDArray[np.intp] = (np.argsort(shapely.distance(seed, pieces)) if pieces
                               else np.zeros(0, np.intp))
    for k in order:
        piece = pieces[int(k)]
        if poly.intersection(piece).area <= tol:
            continue
        y = np.asarray(shapely.shortest_line(seed, piece).coords)[1]
        normal = y - x
        gap = float(np.linalg.norm(normal))
        if gap <= 0.0:
            return None
        normal /= gap
        poly = _halfplane_clip(poly, normal, float(normal @ y), size)
    if poly.is_empty or poly.geom_type != "Polygon" or poly.area <= tol:
        return None
    verts = convex_hull(np.asarray(poly.exterior.coords)[:-1])
    return verts if len(verts) >= 3 else None


def on_ground(cells: CellSet, terrain: Sequence[Terrain], length_scale: float) -> CellSet:
    """The cells cut by the ground under them: each cell that overlaps a terrain of
    factor other than 1 becomes the convex pieces of its parts on each kind of
    ground, each with that ground's factor; the others stay as they are (factor 1),
    so ground of factor 1 everywhere leaves the cells unchanged.

    Parameters
    ----------
    cells : CellSet
    terrain : sequence of Terrain
        Non-overlapping terrains; outside them the factor is 1.
    length_scale : float
        Sets the smallest area kept.
    """
    by_factor: dict[float, list[shapely.Geometry]] = {}
    for t in terrain:
        if float(t.factor) != 1.0:
            by_factor.setdefault(float(t.factor), []).append(t.shape)
    if not by_factor:
        return cells
    grounds = [(shapely.union_all(s), w) for w, s in by_factor.items()]
    rough = shapely.union_all([g for g, _ in grounds])
    tol = MIN_AREA * length_scale**2
    out: list[Cell] = []
    polys: list[shapely.Polygon] = []
    for cell, poly in zip(cells.cells, cells.polygons, strict=True):
        if poly.intersection(rough).area <= tol:
            out.append(cell)
            polys.append(poly)
            continue
        # Cutting each cell (not the slice's whole free set again) measured cheaper
        # route plans through a door: the free set's own pieces stay as they were.
        parts = [(poly.difference(rough), 1.0), *((poly.intersection(g), w) for g, w in grounds)]
        for part, w in parts:
            for verts in convex_pieces(part, tol):
                if len(verts) < 3:
                    continue
                normals, offsets = halfplanes(verts)
                out.append(replace(cell, vertices=verts, normals=normals, offsets=offsets,
                                   factor=w))
                polys.append(shapely.Polygon(verts))
    return replace(cells, cells=tuple(out), polygons=tuple(polys))
