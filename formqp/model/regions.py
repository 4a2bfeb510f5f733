"""Safe regions, corridors and obstacles: the geometric constraints, as validated data.

A :class:`Region` is a simple polygon that the whole formation (every agent and the
carried body) stays inside during its window; a :class:`Corridor` is a chain of
overlapping regions whose union the formation stays inside over the whole horizon;
an :class:`Obstacle` is a simple polygon that no agent and no part of the body may
come within ``clearance`` of, at any time.

Polygons need not be convex (an L-shaped room or obstacle): the planners see a
non-convex one as its convex pieces (shapely's constrained Delaunay triangles,
merged while convex), an obstacle as the union of its pieces, a region as its
bounding box minus the pieces of what lies outside it (its *walls*). An obstacle
with more than :data:`SIMPLIFY_VERTICES` vertices (a circle drawn as 2000 points) is
planned round a polygon with fewer vertices that contains it (within
:data:`SIMPLIFY_TOL` of its size); the checks of a plan use the polygon as given.

The carried body is the convex hull of the agents and of an optional polygon
given in the start frame: keeping every vertex of that hull on the right side
of a line keeps the whole body and every agent there, which is how all three
constraints are imposed and checked.

Polygons are given as ``(x, y)`` vertices in order, either orientation; they are
stored counter-clockwise. Vertices are numbered from 0 in every message.

For 3-D formations an obstacle or region may take an altitude range ``z=(lo, hi)``:
the vertical prism of its polygon between those heights (``None`` for either end: no
floor or no ceiling; ``z=None``, the default, is ground to sky). Planar formations
have no altitude: a finite range on their constraints is refused
(:func:`formqp.model.problem.reduced_problem`), never silently dropped.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
import shapely
from numpy.typing import NDArray

from ..errors import FormqpError
from ..geometry import (
    convex_hull,
    convex_pieces,
    is_simple_polygon,
    outer_simplified,
    self_crossing,
)
from .constraints import Constraint

__all__ = ["SIMPLIFY_TOL", "SIMPLIFY_VERTICES", "Corridor", "Obstacle", "Region", "altitudes",
           "polygon", "validate_body"]

#: Obstacles with more vertices than this are planned round a simpler outer polygon.
SIMPLIFY_VERTICES = 32
#: How far (relative to the obstacle's size) that polygon may lie outside the obstacle,
#: times 1.5 (see :func:`formqp.geometry.outer_simplified`).
SIMPLIFY_TOL = 5e-3

# Relative tolerance (times the polygon's size) below which a turn at a vertex
# counts as straight: such a vertex is an error, not silently dropped.
_STRAIGHT_TOL = 1e-12


def polygon(owner: str, name: str, value: Any, convex: bool = True) -> NDArray[np.float64]:
    """Validate a simple polygon and return its vertices counter-clockwise, shape (M, 2).

    Raises
    ------
    FormqpError
        Fewer than 3 vertices, non-finite or repeated vertices, zero area, a
        vertex where the boundary goes straight on, a boundary that crosses or
        touches itself, or (with ``convex``) a reflex vertex; the message names
        ``owner.name`` and the vertex or the crossing.
    """
    where = f"{owner}.{name}"
    try:
        raw = np.array(value)
    except (TypeError, ValueError):
        raise FormqpError(f"{where}: expected a list of (x, y) vertices, got {value!r}") from None
    # Numbers only: strings, booleans and complex numbers are refused.
    if raw.dtype.kind not in "iuf" and not (raw.dtype.kind == "O" and raw.size and all(
            isinstance(x, numbers.Real) and not isinstance(x, bool) for x in raw.flat)):
        raise FormqpError(f"{where}: expected a list of (x, y) vertices of numbers, got "
                          f"{value!r}")
    try:
        v = np.array(raw, dtype=float)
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
        if not is_simple_polygon(v) and np.ptp(v @ np.array([-(v[1] - v[0])[1],
                                                            (v[1] - v[0])[0]])) > 0:
            raise FormqpError(f"{where}: the boundary crosses itself ({self_crossing(v)}): "
                              f"a polygon must be simple, its boundary one loop that does "
                              f"not cross or touch itself; got {v.tolist()}")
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
        if convex and turn[pos] < -_STRAIGHT_TOL * scale[pos]:
            raise FormqpError(f"{where}: not convex: the boundary turns the wrong way at "
                              f"vertex {i} {v[i].tolist()}")
        if abs(turn[pos]) <= _STRAIGHT_TOL * scale[pos]:
            raise FormqpError(f"{where}: vertex {i} {v[i].tolist()} lies on the straight line "
                              f"through its neighbours; remove it")
    # Turning the same way at every vertex also holds for a star or a ring wound twice.
    if not is_simple_polygon(ccw):
        raise FormqpError(f"{where}: the boundary crosses itself ({self_crossing(ccw)}): a "
                          f"polygon must be simple, its boundary one loop that does not "
                          f"cross or touch itself; got {v.tolist()}")
    return ccw


def altitudes(owner: str, value: Any) -> tuple[float | None, float | None] | None:
    """Validate an altitude range ``(lo, hi)``: two numbers or None (no floor, no
    ceiling), ``lo < hi``; None as a whole is ground to sky.

    Raises
    ------
    FormqpError
        Not a pair, a value that is not a finite number or None, or ``lo >= hi``; the
        message names ``owner.z`` and the value.
    """
    if value is None:
        return None
    where = f"{owner}.z"
    try:
        items = list(value) if not isinstance(value, str | bytes) else [value]
    except TypeError:
        raise FormqpError(f"{where}: expected (lo, hi) heights in metres (None for no floor "
                          f"or no ceiling), got {value!r}") from None
    if len(items) != 2:
        raise FormqpError(f"{where}: expected (lo, hi) heights in metres (None for no floor "
                          f"or no ceiling), got {value!r}")
    out: list[float | None] = []
    for name, v in zip(("lo", "hi"), items, strict=True):
        if v is None:
            out.append(None)
            continue
        if isinstance(v, bool) or not isinstance(v, numbers.Real):
            raise FormqpError(f"{where}: {name} must be a number or None, got {v!r}")
        if not math.isfinite(float(v)):
            raise FormqpError(f"{where}: {name} must be finite (None for no bound), got {v!r}")
        out.append(float(v))
    lo, hi = out
    if lo is not None and hi is not None and not lo < hi:
        raise FormqpError(f"{where}: lo must be below hi, got lo={lo:g}, hi={hi:g}")
    if lo is None and hi is None:
        return None
    return lo, hi


def _levels(z: tuple[float | None, float | None] | None) -> tuple[float, float]:
    if z is None:
        return -math.inf, math.inf
    return (-math.inf if z[0] is None else z[0]), (math.inf if z[1] is None else z[1])


def _is_convex(v: NDArray[np.float64]) -> bool:
    hull = shapely.Polygon(v).convex_hull
    return bool(hull.area - shapely.Polygon(v).area <= 1e-12 * hull.area)


def _pieces(v: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
    """Convex pieces whose union is the polygon (itself when convex)."""
    if _is_convex(v):
        return (v,)
    poly = shapely.Polygon(v)
    return tuple(convex_pieces(poly, 1e-12 * poly.area))


def _walls(area: shapely.Geometry) -> tuple[NDArray[np.float64], tuple[NDArray[np.float64], ...]]:
    """The bounding box of ``area`` (counter-clockwise) and convex pieces covering the
    box minus ``area``: the shape is inside ``area`` exactly when it is inside the box
    and clear of every piece."""
    x0, y0, x1, y1 = area.bounds
    box = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    rest = shapely.box(x0, y0, x1, y1).difference(area)
    return box, tuple(convex_pieces(rest, 1e-12 * area.area))


def _polygon_key(v: NDArray[np.float64]) -> tuple[tuple[float, float], ...]:
    return tuple((float(x), float(y)) for x, y in v)


@dataclass(frozen=True)
class Region(Constraint):
    """A simple polygon that every agent and the whole body stay inside during
    ``[start, end]`` (seconds; None for the start or end of the horizon).

    Parameters
    ----------
    vertices : sequence of (x, y)
        Simple polygon, either orientation, convex or not (an L-shaped room); stored
        counter-clockwise. A self-crossing boundary is an error.
    z : (lo, hi), optional
        3-D formations: the altitudes the whole formation stays between (None for
        either end: no bound); default no bound (see the module's notes).
    """

    vertices: tuple[tuple[float, float], ...]
    z: tuple[float | None, float | None] | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "vertices", _polygon_key(polygon("Region", "vertices",
                                                                  self.vertices, convex=False)))
        object.__setattr__(self, "z", altitudes("Region", self.z))

    @property
    def levels(self) -> tuple[float, float]:
        """``(lo, hi)`` with ±inf for no bound."""
        return _levels(self.z)

    @property
    def array(self) -> NDArray[np.float64]:
        """Vertices, counter-clockwise, shape (M, 2)."""
        return np.array(self.vertices)

    @cached_property
    def convex(self) -> bool:
        """Whether the polygon is convex."""
        return _is_convex(self.array)

    @cached_property
    def walls(self) -> tuple[NDArray[np.float64], tuple[NDArray[np.float64], ...]]:
        """The bounding box and the convex pieces of the box outside the region (none
        for a rectangle): inside the region is inside the box and clear of them."""
        return _walls(shapely.Polygon(self.array))


@dataclass(frozen=True)
class Obstacle(Constraint):
    """A simple polygon that no agent and no part of the body may come closer to than
    ``clearance`` (metres), at any time in ``[start, end]``, between nodes too.

    Parameters
    ----------
    vertices : sequence of (x, y)
        Simple polygon, either orientation, convex or not; stored counter-clockwise.
        A self-crossing boundary is an error.
    clearance : float
        Minimum distance, >= 0.
    velocity : (vx, vy), optional
        A moving obstacle (m/s): at the window's start (0 s without one) it is at
        ``vertices``, and it moves on a straight line at this velocity until the
        window ends, when it goes. The planners keep the formation clear, over each
        interval that overlaps the window, of the hull of the polygon's placements at
        that interval's ends in the window (the set it sweeps meanwhile).
    z : (lo, hi), optional
        3-D formations: the obstacle is the vertical prism of the polygon between these
        heights (None for either end: from the ground, or up to the sky); default
        ground to sky. The clearance holds in 3-D (above and below the prism too).
    """

    vertices: tuple[tuple[float, float], ...]
    clearance: float = 0.0
    velocity: tuple[float, float] | None = None
    z: tuple[float | None, float | None] | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "vertices", _polygon_key(polygon("Obstacle", "vertices",
                                                                  self.vertices, convex=False)))
        if isinstance(self.clearance, bool) or not isinstance(self.clearance, numbers.Real):
            raise FormqpError(f"Obstacle.clearance: expected a number, got "
                              f"{self.clearance!r}")
        clearance = float(self.clearance)
        if not (math.isfinite(clearance) and clearance >= 0.0):
            raise FormqpError(f"Obstacle.clearance: must be finite and >= 0, got "
                              f"{self.clearance!r}")
        object.__setattr__(self, "clearance", clearance)
        if self.velocity is not None:
            object.__setattr__(self, "velocity", _velocity(self.velocity))
        object.__setattr__(self, "z", altitudes("Obstacle", self.z))

    @property
    def levels(self) -> tuple[float, float]:
        """``(lo, hi)`` with ±inf for no bound."""
        return _levels(self.z)

    @property
    def array(self) -> NDArray[np.float64]:
        """Vertices, counter-clockwise, shape (M, 2)."""
        return np.array(self.vertices)

    @property
    def moving(self) -> bool:
        """Whether the obstacle moves (a velocity other than zero)."""
        return self.velocity is not None and any(v != 0.0 for v in self.velocity)

    def displacement(self, times: NDArray[np.float64], duration: float) -> NDArray[np.float64]:
        """Where the obstacle is at ``times`` (T,), as a shift of :attr:`vertices`
        (T, 2): the velocity times the time since the window's start, the times clipped
        to the window of a plan of ``duration`` seconds."""
        t = np.asarray(times, dtype=float)
        if not self.moving:
            return np.zeros((t.size, 2))
        lo, hi = self.window(duration)
        return (np.clip(t, lo, hi) - lo)[:, None] * np.asarray(self.velocity)[None, :]

    def swept(self, t0: float, t1: float, duration: float) -> tuple[NDArray[np.float64], ...]:
        """Convex polygons that cover the obstacle at every time of ``[t0, t1]``: for
        each of :attr:`plan_pieces`, the hull of its placements at both ends (a
        translating convex polygon sweeps exactly that)."""
        d = self.displacement(np.array([t0, t1]), duration)
        if not self.moving:
            return self.plan_pieces
        return tuple(convex_hull(np.concatenate([piece + d[0], piece + d[1]]))
                     for piece in self.plan_pieces)

    @cached_property
    def pieces(self) -> tuple[NDArray[np.float64], ...]:
        """Convex pieces whose union is the obstacle (the obstacle itself when convex)."""
        return _pieces(self.array)

    @cached_property
    def plan_pieces(self) -> tuple[NDArray[np.float64], ...]:
        """Convex pieces whose union contains the obstacle, as the planners see it: with
        more than :data:`SIMPLIFY_VERTICES` vertices, those of a simpler polygon that
        contains it (see :func:`formqp.geometry.outer_simplified`), else :attr:`pieces`."""
        v = self.array
        if len(v) <= SIMPLIFY_VERTICES:
            return self.pieces
        size = float(np.ptp(v, axis=0).max())
        return _pieces(outer_simplified(v, SIMPLIFY_TOL * size))


@dataclass(frozen=True)
class Corridor(Constraint):
    """A chain of overlapping regions whose union the formation stays inside over the
    whole horizon: a body may turn a corner of an L corridor even where it fits in
    neither leg alone.

    The global mode (the default of :func:`formqp.plan`) plans in the union itself,
    on configuration-space cells of it. The local modes (``mode="exact"`` or
    ``"conservative"``) keep the formation inside one region at a time, in order, and
    choose when it passes from one to the next (the plan's ``scp.corridors`` says which
    nodes went to which region): a stricter plan, inside the union too, which their
    convex regions need.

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
                regions.append(Region(polygon("Corridor", f"regions[{i}]", item,
                                              convex=False)))
        object.__setattr__(self, "regions", tuple(regions))

    @cached_property
    def union(self) -> shapely.Geometry:
        """The union of the regions (shapely)."""
        return shapely.union_all([shapely.Polygon(r.array) for r in self.regions])

    @cached_property
    def walls(self) -> tuple[NDArray[np.float64], tuple[NDArray[np.float64], ...]]:
        """The union's bounding box and the convex pieces of the box outside the union:
        inside the union is inside the box and clear of them."""
        return _walls(self.union)

    def label(self) -> str:
        return f"Corridor({len(self.regions)} regions: " + "; ".join(
            str(list(r.vertices)) for r in self.regions) + ")"


def _velocity(value: Any) -> tuple[float, float]:
    """An obstacle's velocity as two finite floats."""
    try:
        items = list(value)
    except TypeError:
        raise FormqpError(f"Obstacle.velocity: expected (vx, vy) in m/s, got {value!r}") from None
    if len(items) != 2 or not all(isinstance(v, numbers.Real) and not isinstance(v, bool)
                                  for v in items):
        raise FormqpError(f"Obstacle.velocity: expected (vx, vy) in m/s, got {value!r}")
    out = (float(items[0]), float(items[1]))
    if not all(math.isfinite(v) for v in out):
        raise FormqpError(f"Obstacle.velocity: must be finite, got {value!r}")
    return out


def validate_body(value: Any) -> NDArray[np.float64]:
    """The ``body`` argument of :func:`formqp.plan` as a counter-clockwise polygon."""
    return polygon("body", "vertices", value)
