r"""Heterogeneous terrain: ground where moving costs more (or less) than elsewhere.

A :class:`Terrain` is a simple polygon where the energy density is multiplied by its
``factor``; outside every terrain the factor is 1. The factor applies by where the
formation's *centroid* is (the ground under the vehicle or the load), so along a fixed
assignment of intervals to ground the reduced cost stays a convex quadratic,

.. math::

    J = \sum_k w_k \, \frac{M \lVert c_{k+1} - c_k \rVert^2 + I (\theta_{k+1} -
    \theta_k)^2}{2 h},

with :math:`w_k` the factor of the ground that holds interval k. For a translation
over lengths :math:`L_r` of ground :math:`w_r` in a total time T, the best split of the
time is :math:`t_r \propto \sqrt{w_r} L_r`, giving :math:`J = M (\sum_r \sqrt{w_r}
L_r)^2 / (2T)`: the best path is the weighted-region shortest path with weights
:math:`\sqrt{w}`, and it refracts at a boundary, :math:`\sqrt{w_1} \sin\alpha_1 =
\sqrt{w_2} \sin\alpha_2`. Terrain is a term of the cost, not a constraint: it goes to
:func:`formqp.plan` as ``terrain=``.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import shapely
from numpy.typing import NDArray

from ..errors import FormqpError
from ..geometry import convex_pieces
from .regions import polygon

__all__ = ["Terrain", "ground_factor", "segment_factor", "validate_terrain"]


@dataclass(frozen=True)
class Terrain:
    """Ground on which the energy density is ``factor`` times that elsewhere.

    Parameters
    ----------
    vertices : sequence of (x, y)
        A simple polygon (convex or not), either orientation; stored counter-clockwise.
    factor : float
        Energy multiplier, finite and > 0 (4: moving costs four times as much; 0.5:
        half).
    """

    vertices: tuple[tuple[float, float], ...]
    factor: float

    def __post_init__(self) -> None:
        v = polygon("Terrain", "vertices", self.vertices, convex=False)
        object.__setattr__(self, "vertices", tuple((float(x), float(y)) for x, y in v))
        if isinstance(self.factor, bool) or not isinstance(self.factor, numbers.Real):
            raise FormqpError(f"Terrain.factor: expected a number, got {self.factor!r}")
        if not (math.isfinite(self.factor) and self.factor > 0.0):
            raise FormqpError(f"Terrain.factor: must be finite and > 0, got {self.factor!r}")
        object.__setattr__(self, "factor", float(self.factor))

    @property
    def array(self) -> NDArray[np.float64]:
        """Vertices, counter-clockwise, shape (M, 2)."""
        return np.array(self.vertices)

    @property
    def shape(self) -> shapely.Polygon:
        return shapely.Polygon(self.vertices)

    @cached_property
    def convex_pieces(self) -> tuple[NDArray[np.float64], ...]:
        """Convex pieces whose union is the terrain (counter-clockwise)."""
        shape = self.shape
        return tuple(convex_pieces(shape, 1e-12 * shape.area))

    def label(self) -> str:
        return f"Terrain(factor={self.factor:g}, vertices={list(self.vertices)})"


def validate_terrain(terrain: Iterable[Terrain]) -> tuple[Terrain, ...]:
    """The terrains as a tuple, refused when one is not a :class:`Terrain` or two
    overlap (the factor of a point must be one number)."""
    out = tuple(terrain)
    for i, t in enumerate(out):
        if not isinstance(t, Terrain):
            raise FormqpError(f"terrain[{i}]: expected a formqp.Terrain, got {t!r}")
    for i, a in enumerate(out):
        for j in range(i + 1, len(out)):
            common = a.shape.intersection(out[j].shape).area
            if common > 1e-9 * min(a.shape.area, out[j].shape.area):
                raise FormqpError(f"terrain[{i}] and terrain[{j}] overlap (area {common:.3g}):"
                                  f" terrains must not overlap; {a.label()}, {out[j].label()}")
    return out


def ground_factor(terrain: Iterable[Terrain], points: NDArray[np.float64],
                  tol: float = 0.0) -> NDArray[np.float64]:
    """The factor of the ground at each point: 1 outside every terrain, a terrain's own
    factor inside it, and on a boundary (within ``tol``) the smallest factor of the
    grounds that meet there, since a path along a boundary may keep to its cheaper side.
    """
    shapes = [t.shape for t in terrain]
    pts = shapely.points(np.asarray(points, float).reshape(-1, 2))
    out = np.full(len(pts), np.inf)
    for t, shape in zip(terrain, shapes, strict=True):
        out = np.where(shapely.distance(shape, pts) <= tol, np.minimum(out, t.factor), out)
    if shapes:
        union = shapely.union_all(shapes)
        outside = ~shapely.contains(union, pts) | (shapely.distance(union.boundary, pts) <= tol)
    else:
        outside = np.ones(len(pts), bool)
    return np.where(outside, np.minimum(out, 1.0), out)


def segment_factor(terrain: Iterable[Terrain], a: NDArray[np.float64],
                   b: NDArray[np.float64]) -> float:
    """The factor that charges a straight segment from ``a`` to ``b`` crossed at constant
    speed: each ground's factor weighted by the share of the length inside it (the
    parts on a boundary count as outside); a point's :func:`ground_factor` when the
    segment has no length."""
    segment = shapely.LineString([a, b])
    total = segment.length
    if total <= 0.0:
        return float(ground_factor(terrain, np.asarray(a)[None])[0])
    charged, inside = 0.0, 0.0
    for t in terrain:
        shape = t.shape
        length = (segment.intersection(shape).length
                  - segment.intersection(shape.boundary).length)
        charged += t.factor * length
        inside += length
    return float((charged + (total - inside)) / total)
