"""Checks on recovered agent paths, independent of the solver and of the QP.

Everything here reads agent positions only (through ``Trajectory.at``, for a
:class:`~formqp.recovery.trajectory.Trajectory` such as a Plan or an SCP iterate);
centroids and headings are re-derived from those positions, not taken from the
solver's vector.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import FormqpError
from ..geometry import containment_violation, convex_hull, rotation_matrix, separation
from ..model.constraints import (
    AgentAcceleration,
    AgentSpeed,
    AngularAcceleration,
    CentroidAcceleration,
    CentroidBox,
    CentroidSpeed,
    Constraint,
    HeadingRange,
    TurnRate,
    Waypoint,
)
from ..model.regions import Corridor, Obstacle, Region
from .trajectory import BLOCK_POINTS, Trajectory

__all__ = ["EXACT_PAIRS_LIMIT", "NodeFit", "constraint_violations", "distance_bound",
           "distance_error", "geometric_violation", "geometric_violations", "heights_at",
           "node_fit", "path_distance_error", "prism_distance", "rigid_fit", "rigid_fit_xy",
           "shape_at"]

#: Up to this many agents distance_error compares every pair; above it, it is a bound.
EXACT_PAIRS_LIMIT = 50


def rigid_fit(reference: NDArray, points: NDArray) -> tuple[NDArray, NDArray, NDArray]:
    """Best proper rigid motion (unweighted) taking ``reference`` (N, 2) onto each of
    ``points`` (..., N, 2): returns ``(angle (...), centroid (..., 2), residual (...))``
    with residual ``max_i |points_i − (centroid + R(angle)(reference_i − mean))|``."""
    return rigid_fit_xy(reference, points[..., 0], points[..., 1])


def rigid_fit_xy(reference: NDArray, px: NDArray, py: NDArray, overwrite: bool = False
                 ) -> tuple[NDArray, NDArray, NDArray]:
    """:func:`rigid_fit` with the points' coordinates apart: ``px``, ``py`` (..., N);
    ``overwrite`` works in their memory (no temporary of their size but one)."""
    ref = reference - reference.mean(axis=0)
    return _fit_centred(np.ascontiguousarray(ref[:, 0]), np.ascontiguousarray(ref[:, 1]),
                        px, py, overwrite)


def _fit_centred(rx: NDArray, ry: NDArray, px: NDArray, py: NDArray, overwrite: bool
                 ) -> tuple[NDArray, NDArray, NDArray]:
    """:func:`rigid_fit_xy` for a reference already centred, as (rx, ry)."""
    # Sums over the agent axis as einsum's own loops: as fast as a BLAS product on one
    # core, and unlike threaded BLAS, not slowed down many times when the machine's
    # cores are all busy.
    mean = np.full(rx.size, 1.0 / rx.size)
    cx, cy = np.einsum("...n,n->...", px, mean), np.einsum("...n,n->...", py, mean)
    centre = np.stack([cx, cy], axis=-1)
    if overwrite:
        mx, my = px, py
        mx -= cx[..., None]
        my -= cy[..., None]
    else:
        mx = px - cx[..., None]
        my = py - cy[..., None]
    dot = np.einsum("...n,n->...", mx, rx) + np.einsum("...n,n->...", my, ry)
    cross = np.einsum("...n,n->...", my, rx) - np.einsum("...n,n->...", mx, ry)
    angle = np.arctan2(cross, dot)
    c, s = np.cos(angle)[..., None], np.sin(angle)[..., None]
    # In place: (mx, my) -= R(angle) ref, then the squared distance.
    tmp = np.multiply(c, rx)
    mx -= tmp
    np.multiply(s, ry, out=tmp)
    mx += tmp
    np.multiply(s, rx, out=tmp)
    my -= tmp
    np.multiply(c, ry, out=tmp)
    my -= tmp
    mx *= mx
    my *= my
    mx += my
    return angle, centre, np.sqrt(mx.max(axis=-1))


@functools.lru_cache(maxsize=64)
def _pairs(n: int) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Every pair (i < j) of ``n`` agents (read only)."""
    i, j = np.triu_indices(n, 1)
    i.flags.writeable = j.flags.writeable = False
    return i, j


def distance_error(start: NDArray, positions: NDArray, exact_limit: int = EXACT_PAIRS_LIMIT,
                   chunk: int | None = None) -> float:
    """Largest change of any pairwise distance over all nodes.

    For ``N <= exact_limit`` every pair at every node is compared. Above it the
    value is the rigorous O(N·K) bound ``2 max_k ε_k``, where ε_k is how far the
    positions at node k lie from the best rigid image of the start: if
    ``r_i = T(s_i) + e_i`` with T rigid, then ``||r_i − r_j| − |s_i − s_j|| <= |e_i| + |e_j|``.
    """
    n = start.shape[0]
    if n < 2:
        return 0.0
    # Blocks of about 2^18 points keep the temporaries in cache.
    chunk = chunk or max(1, (1 << 18) // n)
    if n <= exact_limit:
        i, j = _pairs(n)
        d0 = np.linalg.norm(start[i] - start[j], axis=-1)
        worst = 0.0
        for lo in range(0, positions.shape[0], chunk):
            block = positions[lo:lo + chunk]
            d = np.linalg.norm(block[:, i] - block[:, j], axis=-1)
            worst = max(worst, float(np.abs(d - d0).max()))
        return worst
    if start.shape[1] == 3:
        return _distance_bound_3d(start, positions, chunk)
    # Copies of each block's coordinates: the bound works in place.
    return distance_bound(start, ((positions[lo:lo + chunk, :, 0].copy(),
                                   positions[lo:lo + chunk, :, 1].copy())
                                  for lo in range(0, positions.shape[0], chunk)))


def distance_bound(start: NDArray, blocks: Iterable[tuple[NDArray, NDArray]]) -> float:
    """The O(N·K) bound of :func:`distance_error` from blocks ``(x, y)`` of positions,
    each (k, N): ``2 max_k ε_k``, one block at a time (the fit of :func:`rigid_fit`,
    in place: it overwrites the blocks)."""
    ref = start - start.mean(axis=0)
    rx, ry = np.ascontiguousarray(ref[:, 0]), np.ascontiguousarray(ref[:, 1])
    worst = 0.0
    for x, y in blocks:
        worst = max(worst, float(_fit_centred(rx, ry, x, y, overwrite=True)[2].max()))
    return 2.0 * worst


def _distance_bound_3d(start: NDArray, positions: NDArray, chunk: int) -> float:
    """The bound of :func:`distance_error` for a level 3-D formation, block by block of
    ``chunk`` nodes: the yaw fit of the horizontal positions, and the vertical offsets
    about the mean, give the rigid image (T(s_i) for a yaw)."""
    worst = 0.0
    for lo in range(0, positions.shape[0], chunk):
        block = positions[lo:lo + chunk]
        flat = rigid_fit(start[:, :2], block[..., :2])[2]
        dz = (block[..., 2] - block[..., 2].mean(axis=-1, keepdims=True)
              - (start[:, 2] - start[:, 2].mean()))
        fit = np.sqrt(flat**2 + np.abs(dz).max(axis=-1) ** 2)
        worst = max(worst, float(fit.max()))
    return 2.0 * worst


@dataclass(frozen=True)
class NodeFit:
    """Poses re-derived from the agent positions at the nodes, in one pass over them.

    Attributes
    ----------
    centroid : ndarray, shape (K+1, 2) or (K+1, 3)
        Weighted centroid of the agents at each node.
    heading : ndarray, shape (K+1,)
        Rotation of the best rigid fit of the agents (their horizontal positions in
        3-D) to the start, unwrapped along the nodes, 0 at t = 0.
    residual : ndarray, shape (K+1,)
        How far the agents at each node lie from that rigid image of the start,
        ``max_i |r_i − (c + R(θ)(s_i − s̄))|`` (in 3-D with the vertical offsets about
        the mean): :func:`distance_error`'s bound is twice its largest value.
    """

    centroid: NDArray[np.float64]
    heading: NDArray[np.float64]
    residual: NDArray[np.float64]


def node_fit(path: Trajectory) -> NodeFit:
    """The rigid fit of the agents at every node of ``path``, vectorised and block by
    block of nodes (:meth:`Trajectory.node_blocks`; positions are never held whole):
    what :func:`path_distance_error` and :func:`constraint_violations` both read."""
    f = path.formation
    w = f.weights
    # Equal weights: the weighted centroid is the fit's own mean.
    weighted = None if np.all(w == w[0]) else w / w.sum()
    ref = f.start[:, :2] - f.start[:, :2].mean(axis=0)
    rx, ry = np.ascontiguousarray(ref[:, 0]), np.ascontiguousarray(ref[:, 1])
    centroids, angles, residuals = [], [], []
    for x, y, z in _node_coordinates(path):
        c = [] if weighted is None else [np.einsum("...n,n->...", v, weighted) for v in (x, y)]
        angle, centre, fit = _fit_centred(rx, ry, x, y, overwrite=True)
        if z is not None:
            dz = z - z.mean(axis=-1, keepdims=True) - (f.start[:, 2] - f.start[:, 2].mean())
            fit = np.sqrt(fit**2 + np.abs(dz).max(axis=-1) ** 2)
            c = [*(c or [centre[:, 0], centre[:, 1]]), np.einsum(
                "...n,n->...", z, w / w.sum())]
        centroids.append(np.stack(c, axis=-1) if c else centre)
        angles.append(angle)
        residuals.append(fit)
    angle = np.concatenate(angles)
    return NodeFit(np.concatenate(centroids), np.unwrap(angle) - angle[0],
                   np.concatenate(residuals))


def _node_coordinates(path: Trajectory) -> Iterator[tuple[NDArray, NDArray, NDArray | None]]:
    """The agents' coordinates at the nodes, block by block: (x, y, z or None), each
    (k, N), buffers the fit may overwrite."""
    if "positions" in path.__dict__ or path.formation.start.shape[1] == 3:
        step = max(1, BLOCK_POINTS // path.formation.n_agents)
        for lo in range(0, path.times.size, step):
            pts = (path.positions[lo:lo + step] if "positions" in path.__dict__
                   else path.at(path.times[lo:lo + step]))
            yield (pts[..., 0].copy(), pts[..., 1].copy(),
                   pts[..., 2].copy() if pts.shape[-1] == 3 else None)
        return
    for _, x, y in path.node_blocks():
        yield x, y, None


def path_distance_error(path: Trajectory, fit: NodeFit | None = None) -> float:
    """:func:`distance_error` of a path's nodes; above the exact limit the bound of the
    rigid fit at the nodes (``fit``, else :func:`node_fit`), whose positions are computed
    block by block, never all at once."""
    start = path.formation.start
    if start.shape[0] < 2:
        return 0.0
    if start.shape[0] <= EXACT_PAIRS_LIMIT:
        return distance_error(start, path.positions)
    return 2.0 * float((fit or node_fit(path)).residual.max())


def _poses(path: Trajectory, times: NDArray) -> tuple[NDArray, NDArray]:
    """Weighted centroid and unwrapped heading re-derived from agent positions at ``times``,
    block by block of times (the positions at every sample would be 16 N T bytes)."""
    w = path.formation.weights
    step = max(1, BLOCK_POINTS // w.size)
    centroids, angles = [], []
    for lo in range(0, times.size, step):
        pts = path.at(times[lo:lo + step])
        centroids.append(np.einsum("n,...na->...a", w, pts) / w.sum())
        # In 3-D the yaw is the rotation of the horizontal positions.
        angles.append(rigid_fit(path.formation.start[:, :2], pts[..., :2])[0])
    centroid, angle = np.concatenate(centroids), np.concatenate(angles)
    return centroid, np.unwrap(angle) - (angle[0] if times[0] == 0 else 0.0)


def constraint_violations(path: Trajectory, samples: int = 8,
                          fit: NodeFit | None = None) -> dict[str, float]:
    """Largest violation (>= 0, in the constraint's units) of each constraint, measured
    on its window itself.

    Position constraints are checked at every node in their window, at ``samples``
    points inside each interval and at the window's edges; rate constraints on chords
    between nodes (the centroid and heading move linearly there) for every interval
    that overlaps the window and, for AgentSpeed, on central differences of the agent
    positions at the sample points in the window.

    The poses are re-derived from the agent positions once: the rigid fit at the nodes
    (``fit``, else :func:`node_fit`). Between the nodes a velocity plan moves the
    centroid and the heading linearly (each agent on an arc), so its poses at the
    samples are those of the fitted nodes, interpolated; a path that moves otherwise (a
    smooth plan) is fitted at the samples too, in one pass. Headings are unwrapped along
    the nodes.
    """
    if not path.constraints:
        return {}
    times = path.times
    h = float(times[1] - times[0])
    frac = (np.arange(samples) + 0.5) / samples
    edges = [t for con in path.constraints if not isinstance(con, Waypoint)
             for t in con.window(path.duration)]
    dense = np.unique(np.concatenate([times, (times[:-1, None] + h * frac).ravel(),
                                      np.clip(edges, 0.0, path.duration)]))
    fit = fit or node_fit(path)
    if _moves_linearly(path):
        centroid, heading = _interpolated(times, fit, dense)
    else:
        centroid, heading = _poses(path, dense)
    at = _Samples(path, dense, centroid, heading, fit.centroid, fit.heading, h)
    return {con.label(): _violation(path, con, at) for con in path.constraints}


def _moves_linearly(path: Trajectory) -> bool:
    """Whether ``path`` is a velocity plan that moves as :class:`Trajectory` does between
    its nodes (centroid and heading linear in time)."""
    return (path.dynamics == "velocity" and type(path).pose is Trajectory.pose
            and type(path).at is Trajectory.at)


def _interpolated(times: NDArray, fit: NodeFit, t: NDArray) -> tuple[NDArray, NDArray]:
    """The poses at times ``t`` of a path whose centroid and heading are linear between
    the fitted nodes: the formula of :meth:`Trajectory.pose` on the fit's poses."""
    k = np.clip(np.searchsorted(times, t, side="right") - 1, 0, times.size - 2)
    a = (t - times[k]) / (times[k + 1] - times[k])
    c = (1.0 - a)[:, None] * fit.centroid[k] + a[:, None] * fit.centroid[k + 1]
    return c, (1.0 - a) * fit.heading[k] + a * fit.heading[k + 1]


def shape_at(path: Trajectory, times: NDArray) -> NDArray:
    """World vertices (T, m, 2) of the convex hull of the agents and the body at ``times``,
    placed by the best rigid fit of the agent positions ``path.at(times)`` to the start
    (in 3-D: of their horizontal positions, the footprint)."""
    start = path.formation.start[:, :2]
    pts = start if path.body is None else np.concatenate([start, path.body])
    hull = convex_hull(pts) - start.mean(axis=0)
    angle, centre, _ = rigid_fit(start, path.at(times)[..., :2])
    return centre[:, None, :] + np.einsum("tab,mb->tma", rotation_matrix(angle), hull)


def heights_at(path: Trajectory, times: NDArray) -> NDArray | None:
    """The lowest and highest agent's altitude (T, 2) at ``times``; None for a planar
    path. With :func:`shape_at` they bound the 3-D formation by a vertical prism, the
    set the checks keep clear (a level formation's hull lies inside it)."""
    if path.formation.start.shape[1] != 3:
        return None
    step = max(1, BLOCK_POINTS // path.formation.n_agents)
    out = [np.stack([z.min(axis=-1), z.max(axis=-1)], axis=-1)
           for z in (path.at(times[lo:lo + step])[..., 2]
                     for lo in range(0, times.size, step))]
    return np.concatenate(out) if out else np.zeros((0, 2))


def _vertical(heights: NDArray | None, levels: tuple[float, float]
              ) -> tuple[NDArray | float, NDArray | float]:
    """``(gap, overlap)`` between the formation's altitudes (T, 2) and a prism's
    ``levels``: the gap (>= 0) when they are apart, else how deep they overlap (both 0
    without heights or for a prism from ground to sky: no vertical escape)."""
    lo, hi = levels
    if heights is None or (lo == -np.inf and hi == np.inf):
        return 0.0, np.inf
    gap = np.maximum(0.0, np.maximum(lo - heights[:, 1], heights[:, 0] - hi))
    overlap = np.maximum(0.0, np.minimum(heights[:, 1] - lo, hi - heights[:, 0]))
    return gap, overlap


def prism_distance(gap: NDArray, heights: NDArray | None,
                   levels: tuple[float, float]) -> NDArray:
    """Signed distance between the formation's prism and an obstacle's, from the
    signed horizontal ``gap`` (T,) of their footprints, the formation's ``heights``
    (T, 2) and the obstacle's ``levels``: ``√(max(gap, 0)² + v²)`` when they are
    apart vertically by ``v``, else the horizontal gap (a penetration no deeper than
    the vertical overlap). Exact for a product of a polygon and an interval."""
    v, overlap = _vertical(heights, levels)
    apart = np.hypot(np.maximum(gap, 0.0), v)
    return np.where(np.asarray(v) > 0.0, apart, np.maximum(gap, -np.asarray(overlap)))


def geometric_violations(path: Trajectory, samples: int = 8) -> dict[str, float]:
    """Largest violation (metres) of each Region, Corridor and Obstacle, at the nodes and
    ``samples`` points inside each interval, from the agent positions and the body.

    A convex region is violated by how far a vertex of the shape (the hull of agents and
    body) pokes out of it; a non-convex region and a corridor (the union of its
    regions) by how far the shape pokes out of its bounding box or into a piece of
    the box outside it (see :attr:`Region.walls`); an obstacle by ``clearance``
    minus the signed distance between the shape and the nearest of its convex pieces.
    """
    times = path.times
    h = float(times[1] - times[0])
    frac = (np.arange(samples) + 0.5) / samples
    dense = np.sort(np.concatenate([times, (times[:-1, None] + h * frac).ravel()]))
    geometric = [c for c in path.constraints if isinstance(c, Region | Corridor | Obstacle)]
    if not geometric:
        return {}
    shapes = shape_at(path, dense)
    heights = heights_at(path, dense)
    return {con.label(): _geometric(con, dense, shapes, heights) for con in geometric}


def geometric_violation(con: Constraint, times: NDArray, shapes: NDArray,
                        heights: NDArray | None = None) -> float:
    """Largest violation (metres) of one Region, Corridor or Obstacle by shapes (T, m, 2)
    at ``times`` (T,), as :func:`geometric_violations` measures it; ``heights`` (T, 2):
    a 3-D formation's lowest and highest altitude (:func:`heights_at`)."""
    return _geometric(con, times, shapes, heights)


def _geometric(con: Constraint, dense: NDArray, shapes: NDArray,
               heights: NDArray | None = None) -> float:
    mask = con.node_mask(dense)
    if isinstance(con, Region):
        flat = (_outside(con.walls, shapes[mask]) if not con.convex else
                float(containment_violation(shapes[mask], con.array).max(initial=0.0)))
        if heights is None or con.z is None:
            return flat
        lo, hi = con.levels
        up = heights[mask]
        # The vertical test: how far the lowest agent sinks below the floor, or the
        # highest rises above the ceiling.
        return max(flat, float(np.maximum(lo - up[:, 0], up[:, 1] - hi).max(initial=0.0)))
    if isinstance(con, Corridor):
        return _outside(con.walls, shapes)
    assert isinstance(con, Obstacle)
    if not mask.any():
        return 0.0
    near = shapes[mask]
    high = None if heights is None or con.z is None else heights[mask]
    if con.moving:
        # Where the obstacle is at each time: the shapes moved back by as much.
        near = near - con.displacement(dense[mask], float(dense[-1]))[:, None, :]
    if con.plan_pieces is not con.pieces:
        # The simpler polygon contains the obstacle: a shape clear of it by the
        # clearance is clear of the obstacle, and only the others need its own pieces.
        close = np.zeros(len(near), dtype=bool)
        for piece in con.plan_pieces:
            maybe = _within_reach(near, piece, con.clearance)
            close[maybe] |= separation(near[maybe], piece)[1] < con.clearance
        near = near[close]
        high = None if high is None else high[close]
        if not len(near):
            return 0.0
    worst = 0.0
    for piece in con.pieces:
        maybe = _within_reach(near, piece, con.clearance)
        if not maybe.any():
            continue
        gap = separation(near[maybe], piece)[1]
        if high is not None:
            gap = prism_distance(gap, high[maybe], con.levels)
        worst = max(worst, float(np.maximum(0.0, con.clearance - gap).max()))
    return worst


def _within_reach(shapes: NDArray, piece: NDArray, clearance: float) -> NDArray[np.bool_]:
    """The shapes (T, m, 2) whose bounding disc comes within ``clearance`` of the
    piece's (with a margin): the others are farther than that from the piece, since
    the distance of two discs bounds that of what they hold from below."""
    centre = shapes.mean(axis=1)
    radius = np.linalg.norm(shapes - centre[:, None, :], axis=2).max(axis=1)
    mid = piece.mean(axis=0)
    reach = float(np.linalg.norm(piece - mid, axis=1).max())
    apart = np.linalg.norm(centre - mid, axis=1) - radius - reach
    return apart < clearance + 1e-9 * (1.0 + reach + radius)


def _outside(walls: tuple[NDArray, tuple[NDArray, ...]], shapes: NDArray) -> float:
    """How far shapes (T, m, 2) leave a union of polygons given as its bounding box and
    the convex pieces of the box outside it: the most a vertex pokes out of the box or a
    shape overlaps a piece (its penetration depth)."""
    if not shapes.size:
        return 0.0
    box, pieces = walls
    worst = float(containment_violation(shapes, box).max(initial=0.0))
    for piece in pieces:
        worst = max(worst, float(np.maximum(0.0, -separation(shapes, piece)[1]).max()))
    return worst


@dataclass(frozen=True)
class _Samples:
    """What the checks of one path share: the dense times (nodes, samples inside each
    interval, window edges), the poses there and at the nodes, re-derived from the
    agent positions."""

    path: Trajectory
    dense: NDArray
    centroid: NDArray
    heading: NDArray
    node_c: NDArray
    node_th: NDArray
    h: float

    def inside(self, con: Constraint) -> NDArray[np.bool_]:
        """The dense times in the window."""
        return con.node_mask(self.dense)

    @cached_property
    def shapes(self) -> NDArray:
        """The hull of the agents and the body at the dense times (T, m, 2), placed by
        the poses (a path that does not move linearly: by the fit of its agents there,
        :func:`shape_at`); computed once for all geometric constraints. In 3-D: the
        footprint."""
        if not _moves_linearly(self.path):
            return shape_at(self.path, self.dense)
        f = self.path.formation
        start = f.start[:, :2]
        pts = start if self.path.body is None else np.concatenate([start, self.path.body])
        hull = convex_hull(pts) - f.weights @ start / f.mass
        return self.centroid[:, None, :2] + np.einsum(
            "tab,mb->tma", rotation_matrix(self.heading), hull)

    @cached_property
    def heights(self) -> NDArray | None:
        """A 3-D formation's lowest and highest altitude at the dense times (T, 2)."""
        return heights_at(self.path, self.dense)

    def interval(self) -> NDArray[np.int64]:
        """The interval of each dense time."""
        times = self.path.times
        return np.clip(np.searchsorted(times, self.dense, side="right") - 1, 0, times.size - 2)


def _waypoint(con: Any, s: _Samples) -> float:
    times = s.path.times
    c, th = _poses(s.path, np.array([0.0, con.time]))
    err = 0.0
    if con.centroid is not None:
        err = max(err, float(np.linalg.norm(c[1] - np.asarray(con.centroid))))
    if con.heading is not None:
        # Unwrap through the node headings so that whole turns count.
        node = int(np.clip(np.searchsorted(times, con.time) - 1, 0, times.size - 2))
        base = s.node_th[node]
        turn = np.angle(np.exp(1j * (th[1] - base)))
        err = max(err, abs(float(base + turn) - con.heading))
    return err


def _box(con: Any, s: _Samples) -> float:
    c = s.centroid[s.inside(con)]
    lo, hi = np.asarray(con.lower), np.asarray(con.upper)
    return float(np.maximum(0.0, np.maximum(lo - c, c - hi)).max(initial=0.0))


def _heading_range(con: Any, s: _Samples) -> float:
    th = s.heading[s.inside(con)]
    return float(np.maximum(0.0, np.maximum(con.lower - th, th - con.upper)).max(initial=0.0))


def _centroid_speed(con: Any, s: _Samples) -> float:
    steps = con.interval_mask(s.path.times)
    speed = np.linalg.norm(np.diff(s.node_c, axis=0), axis=1)[steps] / s.h
    return float(np.maximum(0.0, speed - con.max).max(initial=0.0))


def _turn_rate(con: Any, s: _Samples) -> float:
    steps = con.interval_mask(s.path.times)
    rate = np.abs(np.diff(s.node_th))[steps] / s.h
    return float(np.maximum(0.0, rate - con.max).max(initial=0.0))


def _agent_speed(con: Any, s: _Samples) -> float:
    inside = ~np.isin(s.dense, s.path.times)
    t = s.dense[s.inside(con) & inside]
    if not t.size:  # a window of zero length at a node: the intervals beside it
        t = s.dense[con.interval_mask(s.path.times)[s.interval()] & inside]
    if not t.size:
        return 0.0
    delta = 1e-4 * s.h
    vel = (s.path.at(t + delta) - s.path.at(t - delta)) / (2 * delta)
    return float(np.maximum(0.0, np.linalg.norm(vel, axis=-1).max(axis=-1) - con.max).max())


def _smooth(con: Any, s: _Samples) -> float:
    """Rate limits of a minimum-acceleration plan: at the samples of every interval
    that overlaps the window and at its nodes."""
    times = s.path.times
    steps = con.interval_mask(times)
    inside = s.dense[steps[s.interval()] & ~np.isin(s.dense, times)]
    at = np.unique(np.concatenate([inside, times[np.flatnonzero(steps)],
                                   times[np.flatnonzero(steps) + 1]]))
    return _smooth_violation(s.path, con, inside, at, s.h, s.dense.size // times.size)


_Check = Callable[[Any, _Samples], float]
#: Each constraint class checked on the agent paths, for velocity and for smooth
#: plans (the positions' checks are the same for both; rates differ; None: the
#: constraint does not apply to velocity plans).
CHECKS: dict[type, tuple[_Check | None, _Check]] = {
    Waypoint: (_waypoint, _waypoint),
    CentroidBox: (_box, _box),
    HeadingRange: (_heading_range, _heading_range),
    CentroidSpeed: (_centroid_speed, _smooth),
    TurnRate: (_turn_rate, _smooth),
    AgentSpeed: (_agent_speed, _smooth),
    CentroidAcceleration: (None, _smooth),
    AngularAcceleration: (None, _smooth),
    AgentAcceleration: (None, _smooth),
}


def _violation(path: Trajectory, con: Constraint, samples: _Samples) -> float:
    if isinstance(con, Region | Corridor | Obstacle):
        return _geometric(con, samples.dense, samples.shapes, samples.heights)
    # A new constraint class must get a check here, never be skipped.
    check = CHECKS.get(type(con), (None, None))[path.dynamics == "acceleration"]
    if check is None:
        raise FormqpError(f"{type(con).__name__}: no check of this constraint on the agent "
                          f"paths of a plan with dynamics={path.dynamics!r}")
    return check(con, samples)


def _derivative(path: Trajectory, t: NDArray, delta: float, order: int) -> tuple[
        NDArray, NDArray, NDArray]:
    """Finite differences of the agent positions (T, N, 2), of the weighted centroid
    (T, 2) and of the heading (T,) re-derived from them, of order 1 or 2.

    Order 1 is taken one-sided on either side of each time (second-order stencils,
    both sides stacked: 2T values): at a node the accelerations jump, and a central
    difference across it would be off by ``delta`` times the jump. Order 2 is central
    (it is only asked inside intervals)."""
    steps = np.arange(-2, 3) if order == 1 else np.arange(-1, 2)
    pts = path.at(np.clip((t[None, :] + delta * steps[:, None]).ravel(), 0.0, path.duration))
    pts = pts.reshape(steps.size, t.size, *pts.shape[1:])
    w = path.formation.weights
    centre = np.einsum("n,...na->...a", w, pts) / w.sum()
    angle = rigid_fit(path.formation.start[:, :2], pts[..., :2])[0]
    mid = steps.size // 2
    turn = np.angle(np.exp(1j * (angle - angle[mid])))  # relative to the middle time
    if order == 1:
        def both(x: NDArray) -> NDArray:
            right = (-3.0 * x[2] + 4.0 * x[3] - x[4]) / (2 * delta)
            left = (3.0 * x[2] - 4.0 * x[1] + x[0]) / (2 * delta)
            return np.concatenate([left, right])

        return both(pts), both(centre), both(turn)
    return ((pts[2] - 2 * pts[1] + pts[0]) / delta**2,
            (centre[2] - 2 * centre[1] + centre[0]) / delta**2,
            (turn[2] + turn[0]) / delta**2)


def _rate_excess(con: TurnRate | CentroidSpeed | AgentSpeed | AngularAcceleration
                 | CentroidAcceleration | AgentAcceleration, agents: NDArray, centre: NDArray,
                 turn: NDArray) -> float:
    """How far the largest rate ``con`` limits (of the heading, of the centroid, or of
    the fastest agent, from :func:`_derivative`) exceeds ``con.max``; 0 when it does not."""
    if isinstance(con, TurnRate | AngularAcceleration):
        value = np.abs(turn)
    elif isinstance(con, CentroidSpeed | CentroidAcceleration):
        value = np.linalg.norm(centre, axis=-1)
    else:
        value = np.linalg.norm(agents, axis=-1).max(axis=-1)
    return float(np.maximum(0.0, value - con.max).max(initial=0.0))


def _smooth_violation(path: Trajectory, con: Constraint, inside: NDArray, at: NDArray,
                      h: float, samples: int) -> float:
    """Rate limits of a minimum-acceleration plan, on central differences of the agent
    positions: speeds at the nodes and samples of the window (velocities are
    continuous), accelerations at the samples inside its intervals (the accelerations
    jump at nodes). Second differences reach h / (4 samples) either side of a sample,
    which keeps them inside its interval."""
    if isinstance(con, TurnRate | CentroidSpeed | AgentSpeed):
        return _rate_excess(con, *_derivative(path, at, 1e-4 * h, 1))
    if isinstance(con, CentroidAcceleration | AngularAcceleration | AgentAcceleration):
        if not inside.size:
            return 0.0
        return _rate_excess(con, *_derivative(path, inside, h / (4.0 * samples), 2))
    raise FormqpError(f"{type(con).__name__}: no check of this constraint on the agent paths")
