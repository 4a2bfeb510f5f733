"""The cvxpy model of the minimum-acceleration problem, written from the constraint
objects (not from formqp's matrices), for the cvxpy backend.

It integrates ``θ̇⁴`` with the four-point Gauss–Lobatto rule (exact to degree 5)
where the matrices use three-point Gauss–Legendre, and lets cvxpy reduce
``power(·, 4)`` to cones itself: both exact, so the two agree to solver tolerance
only if both are right.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import cvxpy as cp
import numpy as np
from numpy.typing import NDArray

from ..errors import SolverError
from ..model.constraints import (
    AgentAcceleration,
    AgentSpeed,
    AngularAcceleration,
    CentroidAcceleration,
    CentroidBox,
    CentroidSpeed,
    HeadingRange,
    TurnRate,
    Waypoint,
)
from ..qp.acceleration import AccelerationIndex, AccelerationQP

__all__ = ["build_acceleration"]

_LOBATTO_NODES = np.array([0.0, 0.5 - 0.5 / np.sqrt(5.0), 0.5 + 0.5 / np.sqrt(5.0), 1.0])
_LOBATTO_WEIGHTS = np.array([1.0, 5.0, 5.0, 1.0]) / 12.0


@dataclass(frozen=True)
class _Smooth:
    """The model's expressions and the time grid, for the constraint functions. The
    window is read as :mod:`formqp.model.constraints` says: a pose bound on the nodes
    in the window and on the whole of every interval it overlaps, a rate limit on
    every interval it overlaps."""

    c: cp.Expression
    v: cp.Expression
    th: cp.Expression
    w: cp.Expression
    times: np.ndarray
    h: float
    radius: float

    def steps(self, con: Any) -> NDArray[np.int64]:
        return np.flatnonzero(con.interval_mask(self.times))

    def ends(self, con: Any) -> NDArray[np.int64]:
        steps = self.steps(con)
        return np.unique(np.r_[steps, steps + 1])

    def bezier(self, con: Any, pos: cp.Expression, vel: cp.Expression, lower: float,
               upper: float) -> list[cp.Constraint]:
        """A quadratic piece stays in the hull of its Bézier control points: the nodes
        and the middle points x_k + (h/2) ẋ_k."""
        nodes = np.flatnonzero(con.bound_nodes(self.times))
        steps = self.steps(con)
        out = []
        for expr in (pos[nodes], pos[steps] + 0.5 * self.h * vel[steps]):
            if np.isfinite(lower):
                out.append(expr >= lower)
            if np.isfinite(upper):
                out.append(expr <= upper)
        return out

    @property
    def acc(self) -> cp.Expression:
        return (self.v[1:] - self.v[:-1]) / self.h

    @property
    def alpha(self) -> cp.Expression:
        return (self.w[1:] - self.w[:-1]) / self.h


def _box(con: Any, m: _Smooth) -> list[cp.Constraint]:
    return [r for axis, (lo, hi) in enumerate(zip(con.lower, con.upper, strict=True))
            for r in m.bezier(con, m.c[:, axis], m.v[:, axis], lo, hi)]


def _heading(con: Any, m: _Smooth) -> list[cp.Constraint]:
    return m.bezier(con, m.th, m.w, con.lower, con.upper)


def _waypoint(con: Any, m: _Smooth) -> list[cp.Constraint]:
    k, a = con.bracket(m.times)
    tau, h = a * m.h, m.h
    out = []
    if con.centroid is not None:
        out.append(m.c[k] + tau * m.v[k] + tau**2 / (2 * h) * (m.v[k + 1] - m.v[k])
                   == np.asarray(con.centroid))
    if con.heading is not None:
        out.append(m.th[k] + tau * m.w[k] + tau**2 / (2 * h) * (m.w[k + 1] - m.w[k])
                   == con.heading)
    return out


def _agent_acceleration(con: Any, m: _Smooth) -> list[cp.Constraint]:
    steps = m.steps(con)
    peak = cp.maximum(cp.square(m.w[steps]), cp.square(m.w[steps + 1]))
    return [cp.norm(m.acc[steps], 2, axis=1) + m.radius * (cp.abs(m.alpha[steps]) + peak)
            <= con.max]


#: This model's own reading of each constraint class (a cross-check of
#: :data:`formqp.qp.canon.CANON_METHODS`, written independently of it).
MODELS: dict[type, Callable[[Any, _Smooth], list[cp.Constraint]]] = {
    CentroidBox: _box,
    HeadingRange: _heading,
    Waypoint: _waypoint,
    TurnRate: lambda con, m: [cp.abs(m.w[m.ends(con)]) <= con.max],
    CentroidSpeed: lambda con, m: [cp.norm(m.v[m.ends(con)], 2, axis=1) <= con.max],
    AgentSpeed: lambda con, m: [cp.norm(m.v[m.ends(con)], 2, axis=1)
                                + m.radius * cp.abs(m.w[m.ends(con)]) <= con.max],
    CentroidAcceleration: lambda con, m: [cp.norm(m.acc[m.steps(con)], 2, axis=1) <= con.max],
    AngularAcceleration: lambda con, m: [cp.abs(m.alpha[m.steps(con)]) <= con.max],
    AgentAcceleration: _agent_acceleration,
}


def build_acceleration(qp: AccelerationQP, cones: bool) -> tuple[
        cp.Problem, Callable[[], NDArray[np.float64] | None]]:
    """``(problem, point)``: the cvxpy model and a function giving the QP vector of its
    solution (with the cone auxiliaries at their tight values)."""
    dp, prob = qp.dynamics_problem, qp.problem
    assert dp is not None and isinstance(qp.index, AccelerationIndex)
    if qp.quartic and not cones:
        raise SolverError("cvxpy: a turning formation with dynamics='acceleration' needs a "
                          "conic solver for its θ̇⁴ terms (CLARABEL, ECOS, SCS), not this one")
    f, times, K, h = prob.formation, prob.times, prob.steps, prob.step
    dim = int(f.start_centroid.size)
    rel = cp.Variable((K + 1, dim), name="centroid_offset")
    c = rel + np.broadcast_to(f.start_centroid, (K + 1, dim))
    v = cp.Variable((K + 1, dim), name="centroid_velocity")
    th = cp.Variable(K + 1, name="heading")
    w = cp.Variable(K + 1, name="turn_rate")
    acc = (v[1:] - v[:-1]) / h
    alpha = (w[1:] - w[:-1]) / h
    cost = 0.5 * h * (f.mass * cp.sum_squares(acc) + f.inertia * cp.sum_squares(alpha))
    cons: list[cp.Constraint] = [
        rel[0] == 0.0, th[0] == 0.0, v[0] == dp.start_velocity[:dim],
        w[0] == dp.start_velocity[dim], c[K] == f.goal_centroid, th[K] == prob.heading_change,
        v[K] == dp.goal_velocity[:dim], w[K] == dp.goal_velocity[dim],
        # Constant acceleration on each interval: the position gains the mean velocity.
        c[1:] - c[:-1] == 0.5 * h * (v[1:] + v[:-1]),
        th[1:] - th[:-1] == 0.5 * h * (w[1:] + w[:-1]),
    ]
    if qp.quartic:
        for s, weight in zip(_LOBATTO_NODES, _LOBATTO_WEIGHTS, strict=True):
            rate = (1.0 - s) * w[:-1] + s * w[1:]
            cost += 0.5 * f.inertia * h * weight * cp.sum(cp.power(rate, 4))
    if not dp.turns:
        cons += [th[1:K] == 0.0, w[1:K] == 0.0]
    model = _Smooth(c=c, v=v, th=th, w=w, times=times, h=h, radius=f.radius)
    for con in prob.constraints:
        write = MODELS.get(type(con))
        if write is None:
            raise SolverError(f"cvxpy backend: no model for {type(con).__name__} with "
                              f"dynamics='acceleration'")
        cons += write(con, model)
    problem = cp.Problem(cp.Minimize(cost), cons)

    def point() -> NDArray[np.float64] | None:
        if any(x.value is None for x in (rel, v, th, w)):
            return None
        idx = qp.index
        assert isinstance(idx, AccelerationIndex)
        x = np.zeros(qp.n)
        x[idx.centroid] = np.asarray(c.value)
        x[idx.velocity] = v.value
        x[idx.heading] = th.value
        x[idx.rate] = w.value
        qp.complete(x)
        return x

    return problem, point
