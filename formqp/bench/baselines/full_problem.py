"""The full, unreduced problem solved by CasADi Opti + IPOPT: an independent baseline.

Each agent's position is a state at every node (2N states), the agents move on
straight chords between nodes with cost ``Σ_k Σ_i m_i |r_i,k+1 − r_i,k|² / (2h)``,
and rigidity is imposed as a minimally rigid set of 2N − 3 squared-distance
equalities at every interior node. No reduction to (c, θ) is used, so agreement
of its cost with the reduced QP (up to the O(h²) chord-versus-arc gap: chords are
shorter, so this cost is the lower one) checks the reduction itself.

Only the unconstrained problem is modelled; constraints are a :class:`FormqpError`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ...errors import FormqpError
from ...model.formation import make_formation
from ...model.problem import reduced_problem
from ._ipopt import distance_error, import_casadi, run_ipopt

__all__ = ["FullSolution", "rigidity_edges", "solve_full"]


@dataclass(frozen=True, eq=False)
class FullSolution:
    """IPOPT's answer to the full problem.

    Attributes
    ----------
    cost : float
        Chord energy of the returned path.
    times : ndarray, shape (K+1,)
    positions : ndarray, shape (K+1, N, 2)
    edges : ndarray of int, shape (2N − 3, 2)
        The rigidity constraints used (pairs of agents).
    status : str
        IPOPT's return status.
    success : bool
    iterations : int
    setup_time, solve_time : float
        Seconds to build the Opti model and to solve it.
    distance_error : float
        Largest change of any pairwise distance over all nodes (every pair, not only
        the constrained ones).
    n_variables, n_constraints : int
    """

    cost: float
    times: NDArray[np.float64]
    positions: NDArray[np.float64]
    edges: NDArray[np.int64]
    status: str
    success: bool
    iterations: int
    setup_time: float
    solve_time: float
    distance_error: float
    n_variables: int
    n_constraints: int

    @property
    def total_time(self) -> float:
        return self.setup_time + self.solve_time


def rigidity_edges(points: ArrayLike) -> NDArray[np.int64]:
    """A minimally rigid set of 2N − 3 edges (a Henneberg construction).

    Agents 0 and 1 are joined; each later agent is joined to the two earlier
    agents that make the fattest triangle with it (largest sine of the angle at
    the new agent), which keeps the rigidity Jacobian well conditioned for
    generic formations. Collinear formations are infinitesimally flexible
    whatever edges are chosen.
    """
    p = np.asarray(points, dtype=float)
    n = p.shape[0]
    edges = [(0, 1)] if n >= 2 else []
    for i in range(2, n):
        v = p[:i] - p[i]
        length = np.linalg.norm(v, axis=1)
        length[length == 0.0] = np.inf
        unit = v / length[:, None]
        sine = np.abs(unit[:, None, 0] * unit[None, :, 1] - unit[:, None, 1] * unit[None, :, 0])
        a, b = (int(x) for x in np.unravel_index(np.argmax(sine), sine.shape))
        if a == b:  # every earlier agent coincides with agent i
            a, b = 0, 1
        edges += [(a, i), (b, i)]
    return np.array(edges, dtype=np.int64).reshape(-1, 2)


def solve_full(start: ArrayLike, goal: ArrayLike, duration: float = 1.0, steps: int = 100,
               weights: ArrayLike | None = None, initial: str = "linear",
               winding: int = 0, ipopt_options: dict | None = None) -> FullSolution:
    """Solve the full 2N-state problem with CasADi Opti + IPOPT.

    Parameters
    ----------
    start, goal : array_like, shape (N, 2)
    duration : float
    steps : int
    weights : array_like, shape (N,), optional
    initial : {"linear", "rigid"}
        Initial guess: each agent on its straight line from start to goal
        ("linear", which uses nothing of the reduction), or the closed-form rigid
        motion with ``winding`` ("rigid", to steer IPOPT into a chosen winding).
    winding : int
        Only used by ``initial="rigid"``.
    ipopt_options : dict, optional
        Extra IPOPT options (``{"tol": 1e-10}``...).

    Returns
    -------
    FullSolution
    """
    casadi = import_casadi("full-problem")
    if initial not in ("linear", "rigid"):
        raise FormqpError(f"initial: expected 'linear' or 'rigid', got {initial!r}")
    formation = make_formation(start, goal, weights)
    problem = reduced_problem(formation, duration, steps, winding)
    s, g, w = formation.start, formation.goal, formation.weights
    n, K, h = formation.n_agents, problem.steps, problem.step
    edges = rigidity_edges(s)

    t0 = time.perf_counter()
    opti = casadi.Opti()
    X = opti.variable(2 * n, K + 1)  # column k = (x_0, y_0, x_1, y_1, ...) at node k
    dX = X[:, 1:] - X[:, :-1]
    mass = np.repeat(w, 2)
    opti.minimize(casadi.sum2(casadi.sum1(casadi.diag(mass) @ (dX * dX))) / (2.0 * h))
    opti.subject_to(X[:, 0] == s.ravel())
    opti.subject_to(X[:, K] == g.ravel())
    if K > 1 and edges.size:
        a, b = edges[:, 0], edges[:, 1]
        inner = X[:, 1:K]
        diff_x = inner[2 * a, :] - inner[2 * b, :]
        diff_y = inner[2 * a + 1, :] - inner[2 * b + 1, :]
        length2 = np.sum((s[a] - s[b]) ** 2, axis=1)
        opti.subject_to(diff_x * diff_x + diff_y * diff_y == np.repeat(length2[:, None], K - 1, 1))
    frac = (problem.times / problem.duration)[:, None, None]
    if initial == "linear":
        guess = (1.0 - frac) * s + frac * g
    else:
        c = ((1.0 - frac[:, :, 0]) * formation.start_centroid
             + frac[:, :, 0] * formation.goal_centroid)
        guess = formation.place(c, frac[:, 0, 0] * problem.heading_change)
    opti.set_initial(X, guess.reshape(K + 1, 2 * n).T)
    run = run_ipopt(opti, t0, ipopt_options, tol=1e-10)
    path = np.asarray(run.sol.value(X)).reshape(2 * n, K + 1).T.reshape(K + 1, n, 2)
    step = np.diff(path, axis=0)
    cost = float(np.sum(w * np.sum(step**2, axis=-1)) / (2.0 * h))
    return FullSolution(
        cost=cost, times=problem.times, positions=path, edges=edges, status=run.status,
        success=run.success, iterations=run.iterations, setup_time=run.setup_time,
        solve_time=run.solve_time, distance_error=distance_error(path, s),
        n_variables=int(opti.nx), n_constraints=int(opti.ng))
