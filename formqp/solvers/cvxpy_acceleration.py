"""The cvxpy model of the minimum-acceleration problem, written from the constraint
objects (not from formqp's matrices), for the cvxpy backend.

It integrates ``θ̇⁴`` with the four-point Gauss–Lobatto rule (exact to degree 5)
where the matrices use three-point Gauss–Legendre, and lets cvxpy reduce
``power(·, 4)`` to cones itself: both exact, so the two agree to solver tolerance
only if both are right.
"""

from __future__ import annotations

from collections.abc import Callable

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
    rho = f.radius
    for con in prob.constraints:
        # The window read as model/constraints.py says: a pose bound on the nodes
        # in the window and on the whole of every interval it overlaps, a rate limit
        # on every interval it overlaps.
        nodes = np.flatnonzero(con.bound_nodes(times))
        steps = np.flatnonzero(con.interval_mask(times))
        ends = np.unique(np.r_[steps, steps + 1])
        if isinstance(con, CentroidBox | HeadingRange):
            # A quadratic piece stays in the hull of its Bézier control points: the
            # nodes and the middle points x_k + (h/2) ẋ_k.
            pos, vel = (c, v) if isinstance(con, CentroidBox) else (th, w)
            lo = np.atleast_1d(con.lower)
            hi = np.atleast_1d(con.upper)
            for axis in range(lo.size):
                p = pos[:, axis] if isinstance(con, CentroidBox) else pos
                dv = vel[:, axis] if isinstance(con, CentroidBox) else vel
                for expr in (p[nodes], p[steps] + 0.5 * h * dv[steps]):
                    if np.isfinite(lo[axis]):
                        cons.append(expr >= lo[axis])
                    if np.isfinite(hi[axis]):
                        cons.append(expr <= hi[axis])
        elif isinstance(con, Waypoint):
            k, a = con.bracket(times)
            tau = a * h
            if con.centroid is not None:
                cons.append(c[k] + tau * v[k] + tau**2 / (2 * h) * (v[k + 1] - v[k])
                            == np.asarray(con.centroid))
            if con.heading is not None:
                cons.append(th[k] + tau * w[k] + tau**2 / (2 * h) * (w[k + 1] - w[k])
                            == con.heading)
        elif isinstance(con, TurnRate):
            cons.append(cp.abs(w[ends]) <= con.max)
        elif isinstance(con, CentroidSpeed):
            cons.append(cp.norm(v[ends], 2, axis=1) <= con.max)
        elif isinstance(con, AgentSpeed):
            cons.append(cp.norm(v[ends], 2, axis=1) + rho * cp.abs(w[ends]) <= con.max)
        elif isinstance(con, CentroidAcceleration):
            cons.append(cp.norm(acc[steps], 2, axis=1) <= con.max)
        elif isinstance(con, AngularAcceleration):
            cons.append(cp.abs(alpha[steps]) <= con.max)
        elif isinstance(con, AgentAcceleration):
            peak = cp.maximum(cp.square(w[steps]), cp.square(w[steps + 1]))
            cons.append(cp.norm(acc[steps], 2, axis=1) + rho * (cp.abs(alpha[steps]) + peak)
                        <= con.max)
        else:
            raise SolverError(f"cvxpy backend: no model for {type(con).__name__} with "
                              f"dynamics='acceleration'")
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
