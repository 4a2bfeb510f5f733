"""Safe regions, corridors and obstacles, and the planar geometry they need.

A :class:`Region` is a convex polygon that the whole formation (every agent and
the carried body) stays inside during its window; a :class:`Corridor` is an
ordered chain of overlapping regions traversed in order, with the time in each
region chosen by formqp; an :class:`Obstacle` is a convex polygon that no agent
and no part of the body may come within ``clearance`` of, at any time.

The carried body is the convex hull of the agents and of an optional polygon
given in the start frame: keeping every vertex of that hull on the right side
of a line keeps the whole body and every agent there, which is how all three
constraints are imposed and checked.

Polygons are given as ``(x, y)`` vertices in order, either orientation; they are
stored counter-clockwise. Vertices are numbered from 0 in every message.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .constraints import Constraint
from .errors import FormqpError

__all__ = [
    "Corridor",
    "Obstacle",
    "Region",
    "body_hull",
    "containment_violation",
    "convex_hull",
    "halfplanes",
    "hull_separation",
    "intersect_polygons",
    "sagitta",
    "separation",
]

# Relative tolerance (times the polygon's size) below which a turn at a vertex
# counts as straight: such a vertex is an error, not silently dropped.
_STRAIGHT_TOL = 1e-12


def polygon(owner: str, name: str, value: Any) -> NDArray[np.float64]:
    """Validate a convex polygon and return its vertices counter-clockwise, shape (M, 2).

    Raises
    ------
    FormqpError
        Fewer than 3 vertices, non-finite or repeated vertices, zero area, a
        vertex where the boundary goes straight on, or a reflex (non-convex) vertex;
        the message names ``owner.name`` and the vertex.
    """
    where = f"{owner}.{name}"
    try:
        v = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise FormqpError(f"{where}: expected a list of (x, y) vertices, got {value!r}") from None
    if v.ndim != 2 or v.shape[1] != 2 or v.shape[0] < 3:
        raise FormqpError(f"{where}: expected at least 3 (x, y) vertices, got shape {v.shape}")
    bad = np.flatnonzero(~np.isfinite(v).all(axis=1))
    if bad.size:
        raise FormqpError(f"{where}: vertex {int(bad[0])} is not finite: {v[bad[0]].tolist()}")
    nxt = np.roll(v, -1, axis=0)
    same = np.flatnonzero(np.all(v == nxt, axis=1))
    if same.size:
        i = int(same[0])
        raise FormqpError(f"{where}: vertices {i} and {(i + 1) % len(v)} coincide "
                          f"at {v[i].tolist()}")
    area2 = float(np.sum(v[:, 0] * nxt[:, 1] - nxt[:, 0] * v[:, 1]))
    size = float(np.ptp(v, axis=0).max())
    if abs(area2) <= _STRAIGHT_TOL * size**2:
        raise FormqpError(f"{where}: the vertices are collinear (zero area)")
    order = np.arange(len(v)) if area2 > 0 else np.arange(len(v))[::-1]
    ccw = v[order]
    prev = np.roll(ccw, 1, axis=0)
    nxt = np.roll(ccw, -1, axis=0)
    e0, e1 = ccw - prev, nxt - ccw
    turn = e0[:, 0] * e1[:, 1] - e0[:, 1] * e1[:, 0]
    scale = np.linalg.norm(e0, axis=1) * np.linalg.norm(e1, axis=1)
    for pos in range(len(v)):
        i = int(order[pos])
        if turn[pos] < -_STRAIGHT_TOL * scale[pos]:
            raise FormqpError(f"{where}: not convex: the boundary turns the wrong way at "
                              f"vertex {i} {v[i].tolist()}")
        if turn[pos] <= _STRAIGHT_TOL * scale[pos]:
            raise FormqpError(f"{where}: vertex {i} {v[i].tolist()} lies on the straight line "
                              f"through its neighbours; remove it")
    return ccw


def _polygon_key(v: NDArray[np.float64]) -> tuple[tuple[float, float], ...]:
    return tuple((float(x), float(y)) for x, y in v)


@dataclass(frozen=True)
class Region(Constraint):
    """A convex polygon that every agent and the whole body stay inside during
    ``[start, end]`` (seconds; None for the start or end of the horizon).

    Parameters
    ----------
    vertices : sequence of (x, y)
        Convex polygon, either orientation; stored counter-clockwise.
    """

    vertices: tuple[tuple[float, float], ...]

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "vertices", _polygon_key(polygon("Region", "vertices",
                                                                  self.vertices)))

    @property
    def array(self) -> NDArray[np.float64]:
        """Vertices, counter-clockwise, shape (M, 2)."""
        return np.array(self.vertices)


@dataclass(frozen=True)
class Obstacle(Constraint):
    """A convex polygon that no agent and no part of the body may come closer to than
    ``clearance`` (metres), at any time in ``[start, end]``, between nodes too.

    Parameters
    ----------
    vertices : sequence of (x, y)
        Convex polygon, either orientation; stored counter-clockwise.
    clearance : float
        Minimum distance, >= 0.
    """

    vertices: tuple[tuple[float, float], ...]
    clearance: float = 0.0

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "vertices", _polygon_key(polygon("Obstacle", "vertices",
                                                                  self.vertices)))
        try:
            clearance = float(self.clearance)
        except (TypeError, ValueError):
            raise FormqpError(f"Obstacle.clearance: expected a number, got "
                              f"{self.clearance!r}") from None
        if isinstance(self.clearance, bool) or not (math.isfinite(clearance)
                                                    and clearance >= 0.0):
            raise FormqpError(f"Obstacle.clearance: must be finite and >= 0, got "
                              f"{self.clearance!r}")
        object.__setattr__(self, "clearance", clearance)

    @property
    def array(self) -> NDArray[np.float64]:
        """Vertices, counter-clockwise, shape (M, 2)."""
        return np.array(self.vertices)


@dataclass(frozen=True)
class Corridor(Constraint):
    """An ordered chain of overlapping convex regions, traversed in order over the
    whole horizon. formqp chooses when the formation moves from one region to the
    next; the plan reports which nodes went to which region.

    Parameters
    ----------
    regions : sequence of Region or of vertex lists
        At least one region; consecutive regions must overlap. Regions in a
        corridor take no time window of their own.
    """

    regions: tuple[Region, ...]

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.start is not None or self.end is not None:
            raise FormqpError("Corridor: takes no time window; it spans the whole horizon")
        try:
            items = list(self.regions)
        except TypeError:
            raise FormqpError(f"Corridor.regions: expected a list of regions, got "
                              f"{self.regions!r}") from None
        if not items:
            raise FormqpError("Corridor.regions: give at least one region")
        regions = []
        for i, item in enumerate(items):
            if isinstance(item, Region):
                if item.start is not None or item.end is not None:
                    raise FormqpError(f"Corridor.regions[{i}]: a region in a corridor takes no "
                                      f"time window; the corridor allocates the time")
                regions.append(item)
            else:
                regions.append(Region(polygon("Corridor", f"regions[{i}]", item)))
        object.__setattr__(self, "regions", tuple(regions))

    def label(self) -> str:
        return f"Corridor({len(self.regions)} regions: " + "; ".join(
            str(list(r.vertices)) for r in self.regions) + ")"


# --------------------------------------------------------------------------------------
# Geometry
# --------------------------------------------------------------------------------------


def convex_hull(points: ArrayLike) -> NDArray[np.float64]:
    """Convex hull, counter-clockwise without repeated or collinear vertices.

    Degenerate sets give 1 vertex (all points equal) or 2 (all on a line: the
    two ends of the segment).
    """
    pts = np.unique(np.asarray(points, dtype=float).reshape(-1, 2), axis=0)  # sorted by x, y
    if len(pts) <= 2:
        return pts
    scale = max(1.0, float(np.abs(pts).max()))

    def chain(seq: NDArray[np.float64]) -> list[NDArray[np.float64]]:
        out: list[NDArray[np.float64]] = []
        for p in seq:
            while len(out) >= 2:
                a, b = out[-2], out[-1]
                if (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]) \
                        > 1e-12 * scale**2:
                    break
                out.pop()
            out.append(p)
        return out

    lower, upper = chain(pts), chain(pts[::-1])
    hull = np.array(lower[:-1] + upper[:-1])
    return hull if len(hull) >= 2 else pts[[0, -1]]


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


def validate_body(value: Any) -> NDArray[np.float64]:
    """The ``body`` argument of :func:`formqp.plan` as a counter-clockwise polygon."""
    return polygon("body", "vertices", value)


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
    T = P.shape[0]
    q_normals, _ = halfplanes(obstacle)
    # Axes: the obstacle's outward normals, and the shape's inward ones (both ways
    # for a segment, whose interior is empty).
    axes = [np.broadcast_to(q_normals, (T, *q_normals.shape))]
    e_start, e_vec = _edges(P)
    if e_vec.shape[-2]:
        inward = np.stack([-e_vec[..., 1], e_vec[..., 0]], axis=-1)
        inward /= np.linalg.norm(inward, axis=-1, keepdims=True)
        axes.append(inward)
        if P.shape[-2] == 2:
            axes.append(-inward)
    ax = np.concatenate(axes, axis=-2)                                  # (T, A, 2)
    shape_min = np.einsum("tma,tka->tmk", P, ax).min(axis=1)            # (T, A)
    obst_max = np.einsum("qa,tka->tqk", obstacle, ax).max(axis=1)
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
    if single:
        return direction[0], distance[0]
    return direction, distance


def hull_separation(points: ArrayLike, obstacle: NDArray[np.float64]
                    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """:func:`separation` between the convex hulls of point sets (T, P, 2) and a convex
    polygon, without forming the hulls.

    Every segment between two points of a set lies in its hull and the hull's edges
    are among them, so their normals (with the obstacle's) are enough axes for the
    separating-axis test, and the closest points of hull and obstacle are among
    those of the segments and the obstacle's edges.
    """
    P = np.asarray(points, dtype=float)
    T, n = P.shape[0], P.shape[1]
    i, j = np.triu_indices(n, 1)
    seg_start, seg_vec = P[:, i], P[:, j] - P[:, i]                    # (T, S, 2)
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
    direction = ax[rows, best].copy()
    distance = gap[rows, best].copy()
    apart = distance > 0
    if np.any(apart):
        Pa = P[apart]
        m = len(Pa)
        o_vec = np.roll(obstacle, -1, axis=0) - obstacle
        near_o = _closest(Pa, np.broadcast_to(obstacle, (m, *obstacle.shape)),
                          np.broadcast_to(o_vec, (m, *o_vec.shape)))
        diffs = [(Pa[:, :, None, :] - near_o).reshape(m, -1, 2)]
        if i.size:
            obs = np.broadcast_to(obstacle, (m, *obstacle.shape))
            near_s = _closest(obs, seg_start[apart], seg_vec[apart])
            diffs.append((near_s - obs[:, :, None, :]).reshape(m, -1, 2))
        diff = np.concatenate(diffs, axis=1)
        dist = np.linalg.norm(diff, axis=-1)
        k = np.argmin(dist, axis=1)
        d = dist[np.arange(m), k]
        direction[apart] = diff[np.arange(m), k] / d[:, None]
        distance[apart] = d
    return direction, distance


def intersect_polygons(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """Intersection of two convex counter-clockwise polygons (Sutherland–Hodgman),
    shape (M, 2); M < 3 when they do not overlap in an area."""
    out = a
    normals, offsets = halfplanes(b)
    for n, beta in zip(normals, offsets, strict=True):
        if len(out) == 0:
            break
        side = out @ n - beta
        nxt_side = np.roll(side, -1)
        nxt = np.roll(out, -1, axis=0)
        kept: list[NDArray[np.float64]] = []
        for p, q, sp_, sq in zip(out, nxt, side, nxt_side, strict=True):
            if sp_ <= 0:
                kept.append(p)
            if (sp_ < 0 < sq) or (sq < 0 < sp_):
                kept.append(p + (q - p) * (sp_ / (sp_ - sq)))
        out = np.array(kept).reshape(-1, 2)
    return convex_hull(out) if len(out) else out


def sagitta(angle: ArrayLike) -> NDArray[np.float64]:
    """``1 − cos(φ/2)``: the farthest a point at unit distance from the centroid
    strays from its chord while the heading turns by φ and the centroid moves
    straight, both at constant rate (the arc's sagitta; attained half-way)."""
    return 1.0 - np.cos(0.5 * np.asarray(angle, dtype=float))
