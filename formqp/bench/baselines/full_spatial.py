"""The full 3-D problem by CasADi Opti + IPOPT: an independent baseline for level
formations that yaw.

Each agent is a point in R³ (3N states per node) moving on straight chords, with cost
``Σ_k Σ_i m_i |r_i,k+1 − r_i,k|² / (2h)``, and rigidity is a minimally rigid set of
3N − 6 squared-distance equalities at every interior node (a 3-D Henneberg
construction). Nothing restricts the motion to a yaw: roll and pitch are free. When
the vertical is a principal axis of the formation (``Σ m_i d_ix d_iz = Σ m_i d_iy d_iz
= 0``), the steady yaw is a geodesic of the rigid body, and the full cost agrees with
the reduced one up to the O(h²) chord-versus-arc gap.

Obstacles (:class:`~formqp.model.regions.Obstacle`, with altitude ranges ``z``) are
rows of their own: for every convex piece of an obstacle and every interval, a
separating plane with unit normal ``a`` (``|a|² = 1``, a variable) and offset ``β``:
``a·o + clearance <= β`` for every vertex ``o`` of the piece's prism (an end at
infinity instead bounds ``a_z``: ``a_z >= 0`` for a prism from the ground, ``a_z <= 0``
for one up to the sky), and ``a·r_i >= β`` for every agent at both ends of the
interval, which keeps the agents' hull clear throughout it (the agents move on
chords). That is formqp's constraint on a flat formation, whose hull is its
footprint; nothing of formqp's cells or layers is used.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ...errors import FormqpError
from ...model.regions import Obstacle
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
                       ipopt_options: dict | None = None,
                       obstacles: tuple[Obstacle, ...] = (),
                       initial: ArrayLike | None = None,
                       level: bool = False) -> FullSpatialSolution:
    """Solve the full 3N-state problem with CasADi Opti + IPOPT, each agent started on
    its straight line from start to goal (nothing of the reduction), or on
    ``initial`` (K+1, N, 3) positions; with ``obstacles``, their separating-plane rows
    (see the module's notes; IPOPT is local: a start on the right side of each
    obstacle, such as a formqp plan's positions, picks the way round). ``level``: every
    agent keeps its height relative to agent 0 (no roll or pitch, as formqp's 3-D
    formations; without it a formation may tilt to pass an edge)."""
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
    guess = ((1.0 - frac) * s + frac * g if initial is None
             else np.asarray(initial, dtype=float).reshape(K + 1, n, 3))
    opti.set_initial(X, guess.reshape(K + 1, 3 * n).T)
    for con in obstacles:
        _obstacle_rows(casadi, opti, X, con, guess)
    if level and n > 1 and K > 1:
        for i in range(1, n):
            opti.subject_to(X[3 * i + 2, 1:K] - X[2, 1:K] == float(s[i, 2] - s[0, 2]))
    run = run_ipopt(opti, t0, ipopt_options, tol=1e-10)
    path = np.asarray(run.sol.value(X)).T.reshape(K + 1, n, 3)
    cost = float(np.sum(w * np.sum(np.diff(path, axis=0) ** 2, axis=-1)) / (2.0 * h))
    return FullSpatialSolution(
        cost=cost, positions=path, status=run.status, success=run.success,
        iterations=run.iterations, setup_time=run.setup_time, solve_time=run.solve_time,
        distance_error=distance_error(path, s))


def _obstacle_rows(casadi: Any, opti: Any, X: Any, con: Obstacle,
                   guess: NDArray[np.float64]) -> None:
    """The separating planes of ``con``'s pieces on every interval, started normal to
    the way from the piece's prism to the agents' mean on ``guess`` at mid-interval."""
    if not isinstance(con, Obstacle) or con.moving or con.start is not None \
            or con.end is not None:
        raise FormqpError(f"obstacles: the full 3-D baseline takes fixed obstacles without "
                          f"a window, got {con!r}")
    K, n = guess.shape[0] - 1, guess.shape[1]
    lo, hi = con.levels
    levels = [v for v in (lo, hi) if np.isfinite(v)] or [0.0]
    mid = 0.5 * (guess[:-1] + guess[1:]).mean(axis=1)                  # (K, 3)
    for piece in con.pieces:
        verts = np.array([(x, y, z) for z in levels for x, y in piece])
        A = opti.variable(3, K)
        beta = opti.variable(1, K)
        opti.subject_to(casadi.sum1(A * A) == 1.0)
        opti.subject_to(casadi.vec(casadi.mtimes(casadi.DM(verts), A) + con.clearance
                                   - casadi.repmat(beta, verts.shape[0], 1)) <= 0.0)
        if lo == -np.inf:
            opti.subject_to(A[2, :] >= 0.0)
        if hi == np.inf:
            opti.subject_to(A[2, :] <= 0.0)
        for i in range(n):
            agent = X[3 * i:3 * i + 3, :]
            opti.subject_to(casadi.sum1(A * agent[:, :-1]) >= beta)
            opti.subject_to(casadi.sum1(A * agent[:, 1:]) >= beta)
        # The nearest point of the (box round the) prism, then the way from it.
        box_lo = np.r_[piece.min(axis=0), lo]
        box_hi = np.r_[piece.max(axis=0), hi]
        way = mid - np.clip(mid, box_lo, box_hi)
        way[np.linalg.norm(way, axis=1) == 0.0] = [1.0, 0.0, 0.0]
        way /= np.linalg.norm(way, axis=1, keepdims=True)
        if lo == -np.inf:
            way[:, 2] = np.maximum(way[:, 2], 0.0)
        if hi == np.inf:
            way[:, 2] = np.minimum(way[:, 2], 0.0)
        way /= np.maximum(np.linalg.norm(way, axis=1, keepdims=True), 1e-12)
        opti.set_initial(A, way.T)
        opti.set_initial(beta, (way @ verts.T).max(axis=1)[None, :] + con.clearance)
