"""Safe regions, corridors and obstacles: the geometric constraints, as validated data.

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
import numbers
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import FormqpError
from ..geometry import is_simple_polygon
from .constraints import Constraint

__all__ = ["Corridor", "Obstacle", "Region", "polygon", "validate_body"]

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
    # Turning the same way at every vertex also holds for a star or a ring wound twice.
    if not is_simple_polygon(ccw):
        raise FormqpError(f"{where}: the boundary crosses itself (a convex polygon winds "
                          f"once around its inside)")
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
        if isinstance(self.clearance, bool) or not isinstance(self.clearance, numbers.Real):
            raise FormqpError(f"Obstacle.clearance: expected a number, got "
                              f"{self.clearance!r}")
        clearance = float(self.clearance)
        if not (math.isfinite(clearance)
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


def validate_body(value: Any) -> NDArray[np.float64]:
    """The ``body`` argument of :func:`formqp.plan` as a counter-clockwise polygon."""
    return polygon("body", "vertices", value)
