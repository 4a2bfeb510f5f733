"""The full 3-D problem by CasADi Opti + IPOPT: an independent baseline for level
formations that yaw.

Each agent is a point in R³ (3N states per node) moving on straight chords, with cost
``Σ_k Σ_i m_i |r_i,k+1 − r_i,k|² / (2h)``, and rigidity is a minimally rigid set of
3N − 6 squared-distance equalities at every interior node (a 3-D Henneberg
construction). Nothing restricts the motion to a yaw: roll and pitch are free. When
the vertical is a principal axis of the formation (``Σ m_i d_ix d_iz = Σ m_i d_iy d_iz
= 0``), the steady yaw is a geodesic of the rigid body, and the full cost agrees with
the reduced one up to the O(h²) chord-versus-arc gap.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ...model.spatial import make_spatial_formation
from ._ipopt import distance_error, import_casadi, run_ipopt

__all__ = ["FullSpatialSolution", "rigidity_edges_3d", "solve_full_spatial"]


@dataclass(frozen=True, eq=False)
class FullSpatialSolution:
    """IPOPT's answer: chord ``cost``, ``positions`` (K+1, N, 3), ``status``,
    ``success``, ``iterations``, ``setup_time``, ``solve_time`` and the largest
    change of any pairwise distance over the nodes, ``distance_error``."""

    cost: float
    positions: NDArray[np.float64]
    status: str
    success: bool
    iterations: int
    setup_time: float
    solve_time: float
    distance_error: float


def rigidity_edges_3d(points: ArrayLike) -> NDArray[np.int64]:
    """A minimally rigid set of 3N − 6 edges (N >= 3; one edge for N = 2): agents 0, 1, 2
    form a triangle and each later agent is joined to the three earlier agents that
    span the largest tetrahedron with it."""
    p = np.asarray(points, dtype=float)
    n = p.shape[0]
    edges = [(0, 1)] if n >= 2 else []
    if n >= 3:
        edges += [(0, 2), (1, 2)]
    for i in range(3, n):
        best, pick = -1.0, (0, 1, 2)
        for a in range(i):
            for b in range(a + 1, i):
                for c in range(b + 1, i):
                    vol = abs(float(np.linalg.det(np.stack([p[a] - p[i], p[b] - p[i],
                                                            p[c] - p[i]]))))
                    if vol > best:
                        best, pick = vol, (a, b, c)
        edges += [(j, i) for j in pick]
    return np.array(edges, dtype=np.int64).reshape(-1, 2)


def solve_full_spatial(start: ArrayLike, goal: ArrayLike, duration: float = 1.0,
                       steps: int = 40, weights: ArrayLike | None = None,
                       ipopt_options: dict | None = None) -> FullSpatialSolution:
    """Solve the full 3N-state problem with CasADi Opti + IPOPT, each agent started on
    its straight line from start to goal (nothing of the reduction)."""
    casadi = import_casadi("full-problem")
    formation = make_spatial_formation(start, goal, weights)
    s, g, w = formation.start, formation.goal, formation.weights
    n, K = formation.n_agents, int(steps)
    h = float(duration) / K
    edges = rigidity_edges_3d(s)
    t0 = time.perf_counter()
    opti = casadi.Opti()
    X = opti.variable(3 * n, K + 1)
    dX = X[:, 1:] - X[:, :-1]
    opti.minimize(casadi.sum2(casadi.sum1(casadi.diag(np.repeat(w, 3)) @ (dX * dX)))
                  / (2.0 * h))
    opti.subject_to(X[:, 0] == s.ravel())
    opti.subject_to(X[:, K] == g.ravel())
    if K > 1 and edges.size:
        a, b = edges[:, 0], edges[:, 1]
        inner = X[:, 1:K]
        sq = sum((inner[3 * a + j, :] - inner[3 * b + j, :]) ** 2 for j in range(3))
        length2 = np.sum((s[a] - s[b]) ** 2, axis=1)
        opti.subject_to(sq == np.repeat(length2[:, None], K - 1, 1))
    frac = np.linspace(0.0, 1.0, K + 1)[:, None, None]
    opti.set_initial(X, ((1.0 - frac) * s + frac * g).reshape(K + 1, 3 * n).T)
    run = run_ipopt(opti, t0, ipopt_options, tol=1e-10)
    path = np.asarray(run.sol.value(X)).T.reshape(K + 1, n, 3)
    cost = float(np.sum(w * np.sum(np.diff(path, axis=0) ** 2, axis=-1)) / (2.0 * h))
    return FullSpatialSolution(
        cost=cost, positions=path, status=run.status, success=run.success,
        iterations=run.iterations, setup_time=run.setup_time, solve_time=run.solve_time,
        distance_error=distance_error(path, s))
