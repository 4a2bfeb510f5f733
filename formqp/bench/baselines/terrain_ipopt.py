"""An independent baseline for plans across terrain: IPOPT on the same weighted problem
with the assignment of intervals to ground left free.

Each interval is charged by a smoothed indicator of the ground under its midpoint,
``w̃(x) = 1 + Σ_pieces (w − 1) Π_j σ((o_j − n_j·x) / ε)`` over the convex pieces of each
terrain (σ the logistic function), solved for decreasing ε from a start path; the
answer is then charged exactly: each straight segment by the share of its length on
each ground (:func:`formqp.model.terrain.segment_factor`). Nothing of formqp's route
layer is used: no cells, no routes, no switch nodes. With ``constraints`` (obstacles,
regions, standard constraints) their non-convex rows are those of
:mod:`.nonconvex` (a separating line per obstacle and interval, the shape's vertices
at both ends of each interval with the sagitta margin).
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ...geometry import body_hull, halfplanes
from ...model.constraints import Constraint
from ...model.formation import make_formation
from ...model.problem import reduced_problem
from ...model.terrain import Terrain, segment_factor
from ._ipopt import import_casadi, run_ipopt
from .nonconvex import constraint_rows

__all__ = ["TerrainRun", "solve_terrain_ipopt"]


@dataclass(frozen=True)
class TerrainRun:
    """IPOPT's path across terrain: nodes, the exact cost of that path (each segment
    charged by its length on each ground), the smoothed cost IPOPT minimised at the
    last width, whether every solve succeeded, and the time."""

    centroid: NDArray[np.float64]
    heading: NDArray[np.float64]
    cost: float
    smoothed_cost: float
    success: bool
    iterations: int
    time: float


def solve_terrain_ipopt(start: ArrayLike, goal: ArrayLike, duration: float, steps: int,
                        terrain: Sequence[Terrain], *, initial: tuple[ArrayLike, ArrayLike]
                        | None = None, widths: Sequence[float] = (0.05, 0.01, 0.002),
                        ipopt_options: dict[str, Any] | None = None,
                        constraints: Iterable[Constraint] = ()) -> TerrainRun:
    """Minimise ``Σ_k w̃(c_{k+½}) (M|Δc_k|² + I Δθ_k²) / 2h`` by IPOPT (see the module),
    from ``initial`` (centroid (K+1, 2), heading (K+1,); default the straight line),
    once per smoothing width in ``widths`` (metres, each from the previous answer),
    subject to ``constraints`` (no corridors: they need switch nodes)."""
    ca = import_casadi("terrain")
    f = make_formation(start, goal)
    problem = reduced_problem(f, duration, int(steps), 0, constraints)
    shape = body_hull(f.offsets, None, f.start_centroid)
    K, h = int(steps), float(duration) / int(steps)
    if initial is None:
        s = np.linspace(0.0, 1.0, K + 1)
        c0 = f.start_centroid + s[:, None] * (f.goal_centroid - f.start_centroid)
        th0 = s * f.heading_change()
    else:
        c0, th0 = (np.asarray(a, float) for a in initial)
    pieces = [(t.factor, *halfplanes(np.asarray(p))) for t in terrain
              for p in t.convex_pieces]
    began = time.perf_counter()
    centroid, heading, iterations, success, smoothed = c0, th0, 0, True, float("nan")
    for eps in widths:
        opti = ca.Opti()
        c = opti.variable(K + 1, 2)
        th = opti.variable(K + 1)
        opti.subject_to(c[0, :].T == f.start_centroid)
        opti.subject_to(c[K, :].T == f.goal_centroid)
        opti.subject_to(th[0] == 0.0)
        opti.subject_to(th[K] == f.heading_change())
        mid = 0.5 * (c[:-1, :] + c[1:, :])
        weight = ca.DM.ones(K, 1)
        for factor, normals, offsets in pieces:
            inside = ca.DM.ones(K, 1)
            for n, o in zip(normals, offsets, strict=True):
                z = (o - (mid[:, 0] * n[0] + mid[:, 1] * n[1])) / eps
                inside = inside * 0.5 * (1 + ca.tanh(0.5 * z))
            weight = weight + (factor - 1.0) * inside
        dc, dth = c[1:, :] - c[:-1, :], th[1:] - th[:-1]
        energy = (f.mass * ca.sum2(dc * dc) + f.inertia * dth * dth) / (2.0 * h)
        opti.minimize(ca.sum1(weight * energy))
        if problem.constraints:
            C, TH = c.T, th.T
            constraint_rows(opti, ca, problem, shape,
                            (C, TH, C[:, 1:] - C[:, :-1], TH[1:] - TH[:-1]), centroid, None)
        opti.set_initial(c, centroid)
        opti.set_initial(th, heading)
        run = run_ipopt(opti, time.perf_counter(), ipopt_options, tol=1e-10, max_iter=3000)
        centroid = np.array(run.sol.value(c)).reshape(K + 1, 2)
        heading = np.array(run.sol.value(th)).reshape(K + 1)
        smoothed = float(run.sol.value(opti.f))
        iterations += run.iterations
        success = success and run.success
    charge = np.array([segment_factor(terrain, centroid[k], centroid[k + 1])
                       for k in range(K)])
    dc, dth = np.diff(centroid, axis=0), np.diff(heading)
    cost = float(np.sum(charge * (f.mass * np.sum(dc * dc, axis=1) + f.inertia * dth**2))
                 / (2.0 * h))
    return TerrainRun(centroid, heading, cost, smoothed, success, iterations,
                      time.perf_counter() - began)
