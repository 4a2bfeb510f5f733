"""The full minimum-acceleration problem by CasADi Opti + IPOPT: an independent baseline
for ``dynamics="acceleration"``.

Every agent is a double integrator with its own position, velocity and acceleration
(constant on each interval) and cost ``½ Σ_k Σ_i m_i h |a_i,k|²``; rigidity is a
minimally rigid set of 2N − 3 squared-distance equalities at every interior node.
Nothing of the reduction to (c, θ) is used, so agreement of its cost with the reduced
plan up to O(h²) (the two discretise the same continuous problem differently) checks
the reduction and the θ̇⁴ term. Only the unconstrained problem is modelled.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ...model.problem import reduced_problem
from ...model.spatial import any_formation
from ._ipopt import distance_error, import_casadi, run_ipopt
from .full_problem import rigidity_edges
from .full_spatial import rigidity_edges_3d

__all__ = ["FullAccelerationSolution", "solve_full_acceleration"]


@dataclass(frozen=True, eq=False)
class FullAccelerationSolution:
    """IPOPT's answer to the full double-integrator problem.

    Attributes
    ----------
    cost : float
        ``½ Σ_k Σ_i m_i h |a_i,k|²`` of the returned path.
    positions, velocities : ndarray, shape (K+1, N, 2) or (K+1, N, 3)
    status : str
    success : bool
    iterations : int
    setup_time, solve_time : float
    distance_error : float
        Largest change of any pairwise distance over all nodes.
    """

    cost: float
    positions: NDArray[np.float64]
    velocities: NDArray[np.float64]
    status: str
    success: bool
    iterations: int
    setup_time: float
    solve_time: float
    distance_error: float


def solve_full_acceleration(start: ArrayLike, goal: ArrayLike, duration: float = 1.0,
                            steps: int = 50, weights: ArrayLike | None = None,
                            ipopt_options: dict | None = None) -> FullAccelerationSolution:
    """Solve the full 6N-state rest-to-rest problem with CasADi Opti + IPOPT.

    The initial guess moves each agent on its straight line from start to goal with
    the smooth-step timing ``3s² − 2s³`` (nothing of the reduction).
    """
    casadi = import_casadi("full-problem")
    formation = any_formation(start, goal, weights)
    problem = reduced_problem(formation, duration, steps)
    s, g, w = formation.start, formation.goal, formation.weights
    n, K, h = formation.n_agents, problem.steps, problem.step
    d = s.shape[1]
    # 3-D: agents in R³ with roll and pitch free (3N − 6 edges).
    edges = rigidity_edges(s) if d == 2 else rigidity_edges_3d(s)

    t0 = time.perf_counter()
    opti = casadi.Opti()
    X = opti.variable(d * n, K + 1)
    U = opti.variable(d * n, K + 1)
    A = opti.variable(d * n, K)
    mass = np.repeat(w, d)
    opti.minimize(0.5 * h * casadi.sum2(casadi.sum1(casadi.diag(mass) @ (A * A))))
    opti.subject_to(X[:, 1:] == X[:, :-1] + h * U[:, :-1] + 0.5 * h**2 * A)
    opti.subject_to(U[:, 1:] == U[:, :-1] + h * A)
    opti.subject_to(X[:, 0] == s.ravel())
    opti.subject_to(X[:, K] == g.ravel())
    opti.subject_to(U[:, 0] == 0.0)
    opti.subject_to(U[:, K] == 0.0)
    if K > 1 and edges.size:
        a, b = edges[:, 0], edges[:, 1]
        inner = X[:, 1:K]
        sq = sum((inner[d * a + j, :] - inner[d * b + j, :]) ** 2 for j in range(d))
        length2 = np.sum((s[a] - s[b]) ** 2, axis=1)
        opti.subject_to(sq == np.repeat(length2[:, None], K - 1, 1))
    frac = problem.times / problem.duration
    smooth = (3.0 * frac**2 - 2.0 * frac**3)[:, None, None]
    rate = (6.0 * frac * (1.0 - frac) / problem.duration)[:, None, None]
    opti.set_initial(X, ((1.0 - smooth) * s + smooth * g).reshape(K + 1, d * n).T)
    opti.set_initial(U, (rate * (g - s)).reshape(K + 1, d * n).T)
    run = run_ipopt(opti, t0, ipopt_options, tol=1e-10)
    path = np.asarray(run.sol.value(X)).T.reshape(K + 1, n, d)
    vel = np.asarray(run.sol.value(U)).T.reshape(K + 1, n, d)
    acc = np.diff(vel, axis=0) / h
    cost = float(0.5 * h * np.sum(w * np.sum(acc**2, axis=-1)))
    return FullAccelerationSolution(
        cost=cost, positions=path, velocities=vel, status=run.status, success=run.success,
        iterations=run.iterations, setup_time=run.setup_time, solve_time=run.solve_time,
        distance_error=distance_error(path, s))
