"""Planar geometry: rotations, convex hulls, half-planes, separation and the arc's
sagitta. A leaf module: it imports nothing of formqp.

Polygons are ``(M, 2)`` vertex arrays, counter-clockwise; polygon algebra is
shapely's.
"""

from __future__ import annotations

import math

import numpy as np
import shapely
import shapely.geometry
import shapely.validation
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "body_hull",
    "containment_violation",
    "convex_hull",
    "convex_pieces",
    "halfplanes",
    "hull_separation",
    "intersect_polygons",
    "outer_simplified",
    "rotation_matrix",
    "sagitta",
    "separation",
]


def convex_hull(points: ArrayLike) -> NDArray[np.float64]:
    """Convex hull, counter-clockwise without repeated or collinear vertices.

    Degenerate sets give 1 vertex (all points equal) or 2 (all on a line: the
    two ends of the segment).
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    hull = shapely.MultiPoint(pts).convex_hull
    if isinstance(hull, shapely.Point):
        return np.array([[hull.x, hull.y]])
    if isinstance(hull, shapely.LineString):
        ends = np.asarray(hull.coords)
        return ends[[0, -1]]
    ring = shapely.geometry.polygon.orient(hull, sign=1.0)
    return np.asarray(ring.exterior.coords)[:-1]


def is_simple_polygon(vertices: NDArray[np.float64]) -> bool:
    """Whether the closed ring through ``vertices`` (M, 2) is a valid simple polygon:
    it does not cross or touch itself (a pentagram, a square wound twice are not)."""
    ring = shapely.geometry.Polygon(vertices)
    return bool(ring.is_valid and ring.exterior.is_simple)


def self_crossing(vertices: NDArray[np.float64]) -> str:
    """Where the closed ring through ``vertices`` crosses or touches itself, as shapely
    explains it (``""`` when it is simple)."""
    if is_simple_polygon(vertices):
        return ""
    ring = shapely.geometry.Polygon(vertices)
    why = shapely.validation.explain_validity(ring) if not ring.is_valid else ""
    return why if why and why != "Valid Geometry" else "the boundary touches itself"


def convex_pieces(region: shapely.Geometry, tol: float) -> list[NDArray[np.float64]]:
    """Convex pieces covering a polygon (holes and several parts allowed): its
    constrained Delaunay triangles, merged across their shared edges (longest first)
    while the union stays convex (within ``tol`` of area). Pieces are counter-clockwise;
    pieces of area below ``tol`` are dropped."""
    if region.is_empty:
        return []
    tris = [t for t in shapely.constrained_delaunay_triangles(region).geoms if t.area > tol]
    pieces: list[shapely.Polygon] = list(tris)
    parent = list(range(len(tris)))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    owners: dict[tuple[tuple[float, float], tuple[float, float]], list[int]] = {}
    for i, tri in enumerate(tris):
        ring = [tuple(p) for p in np.asarray(tri.exterior.coords)[:3]]
        for a in range(3):
            key = tuple(sorted((ring[a], ring[(a + 1) % 3])))
            owners.setdefault(key, []).append(i)  # type: ignore[arg-type]
    shared = [(math.dist(*k), v) for k, v in owners.items() if len(v) == 2]
    for _, (i, j) in sorted(shared, key=lambda e: -e[0]):
        a, b = find(i), find(j)
        if a == b:
            continue
        merged = pieces[a].union(pieces[b])
        if merged.geom_type == "Polygon" and merged.convex_hull.area - merged.area <= tol:
            pieces[a] = merged.convex_hull
            parent[b] = a
    return [convex_hull(np.asarray(pieces[r].exterior.coords)[:-1])
            for r in sorted({find(i) for i in range(len(tris))})]


def outer_simplified(vertices: NDArray[np.float64], tol: float) -> NDArray[np.float64]:
    """A polygon with fewer vertices that contains the simple polygon ``vertices`` and
    lies within ``1.5 tol`` of it: the polygon grown by ``tol`` (mitred), then
    simplified within ``tol / 2`` (its boundary stays at least ``tol / 2`` outside the
    original), and for a convex input its convex hull. Containment is checked; the
    original is returned when the check fails."""
    poly = shapely.geometry.Polygon(vertices)
    grown = poly.buffer(tol, join_style="mitre", mitre_limit=2.0).simplify(0.5 * tol)
    convex = poly.convex_hull.area - poly.area <= 1e-12 * max(poly.area, 1e-300)
    if convex:
        grown = grown.convex_hull
    if grown.geom_type != "Polygon" or not grown.is_valid or not grown.contains(poly) \
            or len(grown.exterior.coords) - 1 >= len(vertices):
        return vertices
    if convex:
        return convex_hull(np.asarray(grown.exterior.coords)[:-1])
    ring = shapely.geometry.polygon.orient(grown, sign=1.0)
    return np.asarray(ring.exterior.coords)[:-1]


def rotation_matrix(theta: ArrayLike) -> NDArray[np.float64]:
    """Rotation matrices R(θ), shape ``theta.shape + (2, 2)``."""
    th = np.asarray(theta, dtype=float)
    c, s = np.cos(th), np.sin(th)
    out = np.empty((*th.shape, 2, 2))
    out[..., 0, 0] = c
    out[..., 0, 1] = -s
    out[..., 1, 0] = s
    out[..., 1, 1] = c
    return out


def body_hull(offsets: ArrayLike, body: ArrayLike | None = None,
              start_centroid: ArrayLike | None = None) -> NDArray[np.float64]:
    """Vertices (counter-clockwise) of the protected shape in the body frame.

    The shape is the convex hull of the agents' offsets and, when given, of the
    body polygon (start-frame coordinates, moved to the body frame by subtracting
    ``start_centroid``).
    """
    pts = np.asarray(offsets, dtype=float)
    if body is not None:
        pts = np.concatenate([pts, np.asarray(body, dtype=float)
                              - np.asarray(start_centroid, dtype=float)])
    return convex_hull(pts)


def halfplanes(vertices: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Outward unit normals (M, 2) and offsets (M,) of a counter-clockwise polygon:
    the polygon is ``{x : normals @ x <= offsets}``."""
    edge = np.roll(vertices, -1, axis=0) - vertices
    normals = np.stack([edge[:, 1], -edge[:, 0]], axis=1)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return normals, np.einsum("ma,ma->m", normals, vertices)


def containment_violation(points: NDArray[np.float64], vertices: NDArray[np.float64]
                          ) -> NDArray[np.float64]:
    """How far any of ``points`` (..., m, 2) lies outside the convex polygon, per leading
    index: ``max(0, max_{j,e} n_e·p_j − β_e)`` (zero exactly when all are inside)."""
    normals, offsets = halfplanes(vertices)
    excess = np.einsum("...ja,ea->...je", points, normals) - offsets
    return np.maximum(0.0, excess.max(axis=(-2, -1)))


def _edges(shapes: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Edge starts and vectors of polygons (T, m, 2): m edges for m >= 3, one for a
    segment, none for a point."""
    m = shapes.shape[-2]
    if m == 1:
        empty = np.zeros((*shapes.shape[:-2], 0, 2))
        return empty, empty
    if m == 2:
        return shapes[..., :1, :], shapes[..., 1:, :] - shapes[..., :1, :]
    return shapes, np.roll(shapes, -1, axis=-2) - shapes


def _closest(points: NDArray[np.float64], start: NDArray[np.float64], vec: NDArray[np.float64]
             ) -> NDArray[np.float64]:
    """Closest points on segments ``start + s vec`` (…, e, 2) to ``points`` (…, p, 2):
    shape (…, p, e, 2)."""
    rel = points[..., :, None, :] - start[..., None, :, :]
    length2 = np.einsum("...ea,...ea->...e", vec, vec)[..., None, :]
    s = np.clip(np.einsum("...pea,...ea->...pe", rel, vec) / np.maximum(length2, 1e-300), 0, 1)
    return start[..., None, :, :] + s[..., None] * vec[..., None, :, :]


def _separation(P: NDArray[np.float64], obstacle: NDArray[np.float64]
                ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """:func:`separation` of shapes (T, m, 2)."""
    T = P.shape[0]
    q_normals, q_offsets = halfplanes(obstacle)
    # Axes: the obstacle's outward normals, and the shape's inward ones (both ways
    # for a segment, whose interior is empty). On its own outward normal a convex
    # polygon reaches its edge's offset: no need to project all its vertices.
    axes = [np.broadcast_to(q_normals, (T, *q_normals.shape))]
    e_start, e_vec = _edges(P)
    shape_axes = np.zeros((T, 0, 2))
    if e_vec.shape[-2]:
        inward = np.stack([-e_vec[..., 1], e_vec[..., 0]], axis=-1)
        inward /= np.linalg.norm(inward, axis=-1, keepdims=True)
        shape_axes = np.concatenate([inward, -inward], axis=-2) if P.shape[-2] == 2 else inward
        axes.append(shape_axes)
    ax = np.concatenate(axes, axis=-2)                                  # (T, A, 2)
    shape_min = np.einsum("tma,tka->tmk", P, ax).min(axis=1)            # (T, A)
    obst_max = np.concatenate(
        [np.broadcast_to(q_offsets, (T, q_offsets.size)),
         np.einsum("qa,tka->tqk", obstacle, shape_axes).max(axis=1, initial=-np.inf)],
        axis=1)
    gap = shape_min - obst_max
    best = np.argmax(gap, axis=1)
    direction = ax[np.arange(T), best]
    distance = gap[np.arange(T), best]
    apart = distance > 0
    if np.any(apart):
        Pa = P[apart]
        o_start, o_vec = obstacle, np.roll(obstacle, -1, axis=0) - obstacle
        # Shape vertices against obstacle edges, and obstacle vertices against shape edges.
        near_o = _closest(Pa, np.broadcast_to(o_start, (len(Pa), *o_start.shape)),
                          np.broadcast_to(o_vec, (len(Pa), *o_vec.shape)))
        diff1 = (Pa[:, :, None, :] - near_o).reshape(len(Pa), -1, 2)
        diffs = [diff1]
        if e_vec.shape[-2]:
            obs = np.broadcast_to(obstacle, (len(Pa), *obstacle.shape))
            near_s = _closest(obs, e_start[apart], e_vec[apart])
            diffs.append((near_s - obs[:, :, None, :]).reshape(len(Pa), -1, 2))
        diff = np.concatenate(diffs, axis=1)
        length = np.linalg.norm(diff, axis=-1)
        k = np.argmin(length, axis=1)
        d = length[np.arange(len(Pa)), k]
        direction = direction.copy()
        distance = distance.copy()
        direction[apart] = diff[np.arange(len(Pa)), k] / d[:, None]
        distance[apart] = d
    return direction, distance


def separation(shapes: ArrayLike, obstacle: NDArray[np.float64]
               ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The best separating direction between convex shapes and a convex polygon.

    Parameters
    ----------
    shapes : array_like, shape (T, m, 2) or (m, 2)
        Vertices of convex shapes in counter-clockwise order (m = 1: a point,
        m = 2: a segment).
    obstacle : ndarray, shape (q, 2)
        Counter-clockwise polygon.

    Returns
    -------
    direction : ndarray, shape (T, 2) (or (2,))
        Unit vector pointing from the obstacle towards the shape: the direction
        between the closest points when they are apart, otherwise the axis of least
        penetration (separating-axis theorem on both shapes' edge normals).
    distance : ndarray, shape (T,) (or scalar)
        Signed distance: the gap when apart, minus the penetration depth when they
        overlap.
    """
    arr = np.asarray(shapes, dtype=float)
    single = arr.ndim == 2
    P = arr[None] if single else arr
    # Blocks of shapes keep the (T, q, m) temporaries near 2^22 numbers: O(T·q·m)
    # time, memory bounded whatever the vertex count.
    block = max(1, (1 << 22) // (obstacle.shape[0] * (P.shape[-2] + 1)))
    parts = [_separation(P[lo:lo + block], obstacle) for lo in range(0, P.shape[0], block)]
    direction = np.concatenate([d for d, _ in parts]) if parts else np.zeros((0, 2))
    distance = np.concatenate([g for _, g in parts]) if parts else np.zeros(0)
    if single:
        return direction[0], distance[0]
    return direction, distance


def hull_separation(points: ArrayLike, obstacle: NDArray[np.float64]
                    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """:func:`separation` between the convex hulls of point sets (T, P, 2) and a convex
    polygon.

    Hulls apart from the polygon get the direction of their closest points (shapely's
    shortest line, vectorised over the sets: the difference of two disjoint convex
    sets' closest points is unique). For the others the separating-axis test runs
    without forming the hulls: every segment between two points of a set lies in its
    hull and the hull's edges are among them, so their normals (with the obstacle's)
    are enough axes.
    """
    P = np.asarray(points, dtype=float)
    T = P.shape[0]
    direction, distance = np.empty((T, 2)), np.empty(T)
    hulls, polygon = shapely.convex_hull(shapely.multipoints(P)), shapely.Polygon(obstacle)
    apart = ~shapely.intersects(hulls, polygon)
    if np.any(apart):
        ends = shapely.get_coordinates(
            shapely.shortest_line(hulls[apart], polygon)).reshape(-1, 2, 2)
        diff = ends[:, 0] - ends[:, 1]
        distance[apart] = np.linalg.norm(diff, axis=1)
        direction[apart] = diff / distance[apart][:, None]
    if not np.all(apart):
        direction[~apart], distance[~apart] = _axis_of_least_overlap(P[~apart], obstacle)
    return direction, distance


def _axis_of_least_overlap(P: NDArray[np.float64], obstacle: NDArray[np.float64]
                           ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The separating-axis test between the hulls of point sets (T, P, 2) and a convex
    polygon: per set, the axis of largest gap and the gap (<= 0 when they overlap)."""
    T, n = P.shape[0], P.shape[1]
    i, j = np.triu_indices(n, 1)
    seg_vec = P[:, j] - P[:, i]                                        # (T, S, 2)
    length = np.linalg.norm(seg_vec, axis=-1, keepdims=True)
    real = length[..., 0] > 1e-12 * (1.0 + np.abs(P).max())
    normal = np.stack([-seg_vec[..., 1], seg_vec[..., 0]], axis=-1) / np.maximum(length, 1e-300)
    q_normals, _ = halfplanes(obstacle)
    ax = np.concatenate([np.broadcast_to(q_normals, (T, *q_normals.shape)), normal, -normal],
                        axis=1)
    valid = np.concatenate([np.ones((T, len(q_normals)), bool), real, real], axis=1)
    gap = (np.einsum("tpa,tka->tpk", P, ax).min(axis=1)
           - np.einsum("qa,tka->tqk", obstacle, ax).max(axis=1))
    gap = np.where(valid, gap, -np.inf)
    best = np.argmax(gap, axis=1)
    rows = np.arange(T)
    return ax[rows, best], gap[rows, best]


def intersect_polygons(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """Intersection of two convex polygons, counter-clockwise, shape (M, 2); M < 3 when
    they do not overlap in an area."""
    common = shapely.Polygon(a).intersection(shapely.Polygon(b))
    if common.is_empty or common.area <= 0.0:
        return np.zeros((0, 2))
    return convex_hull(np.asarray(common.exterior.coords))


def sagitta(angle: ArrayLike) -> NDArray[np.float64]:
    """``1 − cos(φ/2)``: the farthest a point at unit distance from the centroid
    strays from its chord while the heading turns by φ and the centroid moves
    straight, both at constant rate (the arc's sagitta; attained half-way)."""
    return 1.0 - np.cos(0.5 * np.asarray(angle, dtype=float))
