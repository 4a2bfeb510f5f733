"""A rigid formation's motion as arrays: nodes of (c, θ) and the way it moves between them."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import FormqpError
from ..model.constraints import Constraint
from ..model.formation import Formation

__all__ = ["BLOCK_POINTS", "Trajectory"]

#: Agent positions per block of :meth:`Trajectory.node_blocks` (512 kB per coordinate):
#: large enough for numpy to run at full speed, small enough to stay in cache.
BLOCK_POINTS = 1 << 16


@dataclass(frozen=True, eq=False)
class Trajectory:
    """Centroid and heading at time nodes and how they move in between. Without node
    rates they are linear in between: the centroid moves on a straight segment, the
    heading turns at a constant rate, and each agent moves on a circular arc. With
    node rates (``centroid_rate``, ``heading_rate``: minimum-acceleration plans) the
    accelerations are constant on each interval, so c and θ are the quadratics
    ``x_k + τ ẋ_k + τ²/(2h) (ẋ_{k+1} − ẋ_k)`` with continuous velocities (plus the
    node's rounding gap spread linearly, so paths are continuous). Every
    position is ``c(t) + R(θ(t)) d_i``, rigid at any time.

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
    centroid_rate : ndarray, shape (K+1, 2), or None
        Centroid velocity at the nodes (piecewise-quadratic interpolation), or None.
    heading_rate : ndarray, shape (K+1,), or None
        Turn rate at the nodes, given together with ``centroid_rate``.
    """

    formation: Formation
    times: NDArray[np.float64]
    centroid: NDArray[np.float64]
    heading: NDArray[np.float64]
    constraints: tuple[Constraint, ...] = ()
    body: NDArray[np.float64] | None = None
    centroid_rate: NDArray[np.float64] | None = None
    heading_rate: NDArray[np.float64] | None = None

    @property
    def dynamics(self) -> str:
        """``"velocity"`` (piecewise-linear poses) or ``"acceleration"`` (piecewise quadratic)."""
        return "velocity" if self.heading_rate is None else "acceleration"

    @property
    def duration(self) -> float:
        return float(self.times[-1])

    @property
    def steps(self) -> int:
        return int(self.times.size - 1)

    @cached_property
    def _gaps(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """How far each node misses the quadratic from the one before,
        ``x_{k+1} − x_k − (h/2)(ẋ_k + ẋ_{k+1})``: zero for an exact solution, solver
        tolerance in practice. Spread linearly over the interval, it keeps the path
        through every node (continuous), at a velocity error of gap / h."""
        assert self.centroid_rate is not None and self.heading_rate is not None
        half = 0.5 * np.diff(self.times)
        v, w = self.centroid_rate, self.heading_rate
        return (np.diff(self.centroid, axis=0) - half[:, None] * (v[1:] + v[:-1]),
                np.diff(self.heading) - half * (w[1:] + w[:-1]))

    @cached_property
    def positions(self) -> NDArray[np.float64]:
        """Agent positions at the nodes, shape (K+1, N, 2): 16 N (K+1) bytes, 1.6 GB at
        N = 10⁵, K = 1000; :meth:`agent` and :meth:`node_blocks` give parts of it."""
        return self.formation.place(self.centroid, self.heading)

    def pose(self, t: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Centroid (..., 2) and heading (...) at times ``t`` in [0, duration]."""
        tt = np.asarray(t, dtype=float)
        if np.any(~np.isfinite(tt)) or np.any(tt < 0.0) or np.any(tt > self.duration):
            raise ValueError(f"t: times must lie in [0, {self.duration}]")
        k = np.clip(np.searchsorted(self.times, tt, side="right") - 1, 0, self.steps - 1)
        if self.centroid_rate is not None and self.heading_rate is not None:
            dt = self.times[k + 1] - self.times[k]
            a = (tt - self.times[k]) / dt
            gap_c, gap_th = self._gaps
            v, w = self.centroid_rate, self.heading_rate
            tau = a * dt
            half = 0.5 * tau * a
            c = (self.centroid[k] + tau[..., None] * v[k] + half[..., None] * (v[k + 1] - v[k])
                 + a[..., None] * gap_c[k])
            th = self.heading[k] + tau * w[k] + half * (w[k + 1] - w[k]) + a * gap_th[k]
            return c, th
        a = (tt - self.times[k]) / (self.times[k + 1] - self.times[k])
        c = (1.0 - a)[..., None] * self.centroid[k] + a[..., None] * self.centroid[k + 1]
        th = (1.0 - a) * self.heading[k] + a * self.heading[k + 1]
        return c, th

    def rates(self, t: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Centroid velocity (..., 2) and turn rate (...) at times ``t`` (inside an
        interval; at a node of a velocity plan, the rate of the interval after it)."""
        tt = np.asarray(t, dtype=float)
        self.pose(tt)  # validates t
        k = np.clip(np.searchsorted(self.times, tt, side="right") - 1, 0, self.steps - 1)
        dt = self.times[k + 1] - self.times[k]
        if self.centroid_rate is not None and self.heading_rate is not None:
            a = (tt - self.times[k]) / dt
            v, w = self.centroid_rate, self.heading_rate
            gap_c, gap_th = self._gaps
            return ((1.0 - a)[..., None] * v[k] + a[..., None] * v[k + 1]
                    + gap_c[k] / dt[..., None],
                    (1.0 - a) * w[k] + a * w[k + 1] + gap_th[k] / dt)
        return ((self.centroid[k + 1] - self.centroid[k]) / dt[..., None],
                (self.heading[k + 1] - self.heading[k]) / dt)

    def second_rates(self, t: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Centroid acceleration (..., 2) and turn acceleration (...) at times ``t`` of a
        smooth plan: constant on each interval, ``(ẋ_{k+1} − ẋ_k) / h`` (at a node, the
        interval after it; the rounding gap is linear in time and adds nothing).

        Raises
        ------
        FormqpError
            A velocity plan: its rates jump at the nodes (no finite acceleration).
        """
        if self.centroid_rate is None or self.heading_rate is None:
            raise FormqpError("accelerations: a velocity plan's rates jump at the nodes; "
                              "plan with dynamics='acceleration' for finite accelerations")
        tt = np.asarray(t, dtype=float)
        self.pose(tt)  # validates t
        k = np.clip(np.searchsorted(self.times, tt, side="right") - 1, 0, self.steps - 1)
        dt = self.times[k + 1] - self.times[k]
        v, w = self.centroid_rate, self.heading_rate
        return (v[k + 1] - v[k]) / dt[..., None], (w[k + 1] - w[k]) / dt

    def acceleration_at(self, t: ArrayLike) -> NDArray[np.float64]:
        """Agent accelerations ``c̈ + θ̈ J R(θ) d_i − θ̇² R(θ) d_i`` at time(s) ``t`` of a
        smooth plan: (N, 2) or (T, N, 2) ((..., 3) in 3-D, the turn about the vertical).

        Raises
        ------
        FormqpError
            A velocity plan (see :meth:`second_rates`).
        """
        a, alpha = self.second_rates(t)
        c, th = self.pose(t)
        _, w = self.rates(t)
        arm = self.formation.place(np.zeros_like(c), th)
        if arm.shape[-1] == 3:
            arm[..., 2] = 0.0  # the turn moves the horizontal part of the offset only
        perp = np.stack([-arm[..., 1], arm[..., 0], *([np.zeros_like(arm[..., 0])]
                                                      if arm.shape[-1] == 3 else [])], axis=-1)
        w = np.asarray(w)[..., None, None]
        return a[..., None, :] + np.asarray(alpha)[..., None, None] * perp - w**2 * arm

    def velocity_at(self, t: ArrayLike) -> NDArray[np.float64]:
        """Agent velocities ``ċ + θ̇ J R(θ) d_i`` at time(s) ``t``: (N, 2) or (T, N, 2)."""
        c, th = self.pose(t)
        v, w = self.rates(t)
        arm = self.formation.place(np.zeros_like(c), th)
        # J R(θ) d_i: the quarter turn about the vertical (no vertical part in 3-D).
        perp = np.stack([-arm[..., 1], arm[..., 0], *([np.zeros_like(arm[..., 0])]
                                                      if arm.shape[-1] == 3 else [])], axis=-1)
        return v[..., None, :] + np.asarray(w)[..., None, None] * perp

    def at(self, t: ArrayLike) -> NDArray[np.float64]:
        """Agent positions at time(s) ``t``: shape (N, 2) for a scalar, (T, N, 2) for T times
        ((N, 3), (T, N, 3) for a 3-D formation)."""
        c, th = self.pose(t)
        return self.formation.place(c, th)

    def agent(self, i: int) -> NDArray[np.float64]:
        """Agent ``i``'s positions at the nodes, shape (K+1, 2) ((K+1, 3) for a 3-D
        formation), equal to ``positions[:, i]`` without computing the other agents."""
        n = self.formation.n_agents
        if isinstance(i, bool) or not isinstance(i, int | np.integer) or not -n <= i < n:
            raise IndexError(f"agent: expected an agent number in [0, {n}), got {i!r}")
        d = self.formation.offsets[i]
        dx, dy = d[0], d[1]
        cos, sin = np.cos(self.heading), np.sin(self.heading)
        out = np.empty((self.times.size, d.size))
        # The operations of Formation.place, in its order, so the numbers are the same.
        out[:, 0] = self.centroid[:, 0] + cos * dx - sin * dy
        out[:, 1] = self.centroid[:, 1] + sin * dx + cos * dy
        if d.size == 3:
            out[:, 2] = self.centroid[:, 2] + d[2]
        return out

    def node_blocks(self, points: int = BLOCK_POINTS) -> Iterator[
            tuple[slice, NDArray[np.float64], NDArray[np.float64]]]:
        """Agent positions block by block of nodes, about ``points`` positions per block:
        ``(nodes, x, y)`` with ``x`` and ``y`` of shape (k, N), equal to
        ``positions[nodes, :, 0]`` and ``positions[nodes, :, 1]`` (the operations of
        :meth:`Formation.place`, in its order). The whole array is never held; the
        blocks are buffers that the next block overwrites. Planar formations only.

        Raises
        ------
        FormqpError
            A 3-D formation (its positions have a third coordinate; use
            :attr:`positions` or :meth:`agent`).
        """
        if self.formation.offsets.shape[1] != 2:
            raise FormqpError("node_blocks: planar formations only; a 3-D formation's "
                              "positions are in positions or agent(i)")
        dx, dy = self.formation.offsets[:, 0], self.formation.offsets[:, 1]
        step = max(1, points // dx.size)
        x = np.empty((step, dx.size))
        y = np.empty((step, dx.size))
        tmp = np.empty((step, dx.size))
        for lo in range(0, self.times.size, step):
            nodes = slice(lo, min(lo + step, self.times.size))
            k = nodes.stop - lo
            bx, by, bt = x[:k], y[:k], tmp[:k]
            th = self.heading[nodes, None]
            cos, sin = np.cos(th), np.sin(th)
            np.multiply(cos, dx, out=bx)
            np.add(self.centroid[nodes, 0, None], bx, out=bx)
            np.multiply(sin, dy, out=bt)
            bx -= bt
            np.multiply(sin, dx, out=by)
            np.add(self.centroid[nodes, 1, None], by, out=by)
            np.multiply(cos, dy, out=bt)
            by += bt
            yield nodes, bx, by
