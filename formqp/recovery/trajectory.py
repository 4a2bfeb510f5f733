"""A rigid formation's motion as arrays: nodes of (c, θ) and the way it moves between them."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..model.constraints import Constraint
from ..model.formation import Formation

__all__ = ["Trajectory"]


@dataclass(frozen=True, eq=False)
class Trajectory:
    """Centroid and heading at time nodes, linear in between: the centroid moves on a
    straight segment, the heading turns at a constant rate, and each agent moves on a
    circular arc. Every position is ``c(t) + R(θ(t)) d_i``, rigid at any time.

    Attributes
    ----------
    formation : Formation
        Geometry, weights and the requested rigid motion.
    times : ndarray, shape (K+1,)
        Time nodes, 0 to duration.
    centroid : ndarray, shape (K+1, 2)
        Weighted centroid at the nodes.
    heading : ndarray, shape (K+1,)
        Heading relative to the start heading (radians, unwrapped), at the nodes.
    constraints : tuple of Constraint
        The constraints the motion is meant to meet.
    body : ndarray, shape (M, 2), or None
        The carried body polygon in start-frame coordinates (None: the convex hull of
        the agents is the body).
    """

    formation: Formation
    times: NDArray[np.float64]
    centroid: NDArray[np.float64]
    heading: NDArray[np.float64]
    constraints: tuple[Constraint, ...] = ()
    body: NDArray[np.float64] | None = None

    @property
    def duration(self) -> float:
        return float(self.times[-1])

    @property
    def steps(self) -> int:
        return int(self.times.size - 1)

    @cached_property
    def positions(self) -> NDArray[np.float64]:
        """Agent positions at the nodes, shape (K+1, N, 2)."""
        return self.formation.place(self.centroid, self.heading)

    def pose(self, t: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Centroid (..., 2) and heading (...) at times ``t`` in [0, duration]."""
        tt = np.asarray(t, dtype=float)
        if np.any(~np.isfinite(tt)) or np.any(tt < 0.0) or np.any(tt > self.duration):
            raise ValueError(f"t: times must lie in [0, {self.duration}]")
        k = np.clip(np.searchsorted(self.times, tt, side="right") - 1, 0, self.steps - 1)
        a = (tt - self.times[k]) / (self.times[k + 1] - self.times[k])
        c = (1.0 - a)[..., None] * self.centroid[k] + a[..., None] * self.centroid[k + 1]
        th = (1.0 - a) * self.heading[k] + a * self.heading[k + 1]
        return c, th

    def at(self, t: ArrayLike) -> NDArray[np.float64]:
        """Agent positions at time(s) ``t``: shape (N, 2) for a scalar, (T, N, 2) for T times."""
        c, th = self.pose(t)
        return self.formation.place(c, th)
