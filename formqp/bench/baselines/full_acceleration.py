"""The full minimum-acceleration problem by CasADi Opti + IPOPT: an independent baseline
for ``dynamics="acceleration"``.

Every agent is a double integrator with its own position, velocity and acceleration
(constant on each interval) and cost ``½ Σ_k Σ_i m_i h |a_i,k|²``; rigidity is a
minimally rigid set of 2N − 3 squared-distance equalities at every interior node.
Nothing of the reduction to (c, θ) is used, so agreement of its cost with the reduced
plan up to O(h²) (the two discretise the same continuous problem differently) checks
the reduction and the θ̇⁴ term.

With ``constraints`` (convex, still :class:`~formqp.model.regions.Obstacle` and convex
:class:`~formqp.model.regions.Region`; planar, no carried body) each agent's own
path is kept clear at the nodes and at ``samples`` instants inside each interval
(its quadratic ``x_k + τ u_k + τ²/2 a_k``), as :mod:`.nonconvex` writes the rows: an
obstacle gets one separating line per interval, ``a·o + clearance <= β`` for its
vertices ``o`` and ``a·p_i(t) >= β`` for every agent at every sample (all agents on
the far side keeps their hull there); a region ``n_e·p_i(t) <= β_e``. Sampled, not
enclosed: slightly less conservative than the exact condition, so against a plan
that is clear at every instant its cost errs low (besides the O(h²) of the two
discretisations).
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ...errors import FormqpError
from ...geometry import halfplanes
from ...model.constraints import Constraint
from ...model.problem import reduced_problem
from ...model.regions import Obstacle, Region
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
                            ipopt_options: dict | None = None,
                            constraints: Iterable[Constraint] = (),
                            initial: ArrayLike | None = None,
                            samples: int = 4) -> FullAccelerationSolution:
    """Solve the full 6N-state rest-to-rest problem with CasADi Opti + IPOPT.

    The initial guess moves each agent on its straight line from start to goal with
    the smooth-step timing ``3s² − 2s³`` (nothing of the reduction), or follows
    ``initial``: agent positions (K+1, N, 2) at the nodes (velocities from their
    differences), such as ``plan.positions`` of any plan round the obstacles.

    ``constraints``: still convex obstacles and regions, kept at the nodes and at
    ``samples`` instants inside each interval (see the module's notes); anything else
    is a :class:`FormqpError`.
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
    guess = (1.0 - smooth) * s + smooth * g
    guess_u = rate * (g - s)
    if initial is not None:
        guess = np.asarray(initial, dtype=float)
        if guess.shape != (K + 1, n, d):
            raise FormqpError(f"initial: expected agent positions of shape {(K + 1, n, d)}, "
                              f"got {guess.shape}")
        guess_u = np.gradient(guess, problem.times, axis=0)
        guess_u[[0, -1]] = 0.0
    geometric = tuple(constraints)
    if geometric:
        _geometric_rows(casadi, opti, (X, U, A), geometric, problem.times, guess, samples)
    opti.set_initial(X, guess.reshape(K + 1, d * n).T)
    opti.set_initial(U, guess_u.reshape(K + 1, d * n).T)
    run = run_ipopt(opti, t0, ipopt_options, tol=1e-10)
    path = np.asarray(run.sol.value(X)).T.reshape(K + 1, n, d)
    vel = np.asarray(run.sol.value(U)).T.reshape(K + 1, n, d)
    acc = np.diff(vel, axis=0) / h
    cost = float(0.5 * h * np.sum(w * np.sum(acc**2, axis=-1)))
    return FullAccelerationSolution(
        cost=cost, positions=path, velocities=vel, status=run.status, success=run.success,
        iterations=run.iterations, setup_time=run.setup_time, solve_time=run.solve_time,
        distance_error=distance_error(path, s))


def _geometric_rows(casadi: Any, opti: Any, states: tuple[Any, Any, Any],
                    constraints: tuple[Constraint, ...], times: NDArray[np.float64],
                    guess: NDArray[np.float64], samples: int) -> None:
    """The rows of still convex obstacles and regions on every agent's quadratic path,
    at both ends and ``samples`` instants inside each interval they overlap; each
    obstacle's lines start normal to the direction from it to the guess."""
    X, U, A = states
    if guess.shape[2] != 2:
        raise FormqpError("constraints: obstacles and regions are planar; got a 3-D formation")
    h = float(times[1] - times[0])
    taus = h * np.linspace(0.0, 1.0, samples + 2)

    def at(k: int, tau: float) -> tuple[Any, Any]:
        """Every agent's (x, y) at t_k + tau: two column expressions of n rows."""
        p = X[:, k] + tau * U[:, k] + 0.5 * tau**2 * A[:, k]
        return p[0::2], p[1::2]

    for con in constraints:
        steps = np.flatnonzero(con.overlap_mask(times)).tolist()
        if isinstance(con, Region) and con.convex:
            normals, offsets = halfplanes(con.array)
            for k in steps:
                for tau in taus:
                    px, py = at(k, tau)
                    for (nx, ny), beta in zip(normals, offsets, strict=True):
                        opti.subject_to(float(nx) * px + float(ny) * py <= float(beta))
        elif isinstance(con, Obstacle) and not con.moving and len(con.pieces) == 1:
            obst = con.array
            for k in steps:
                psi, beta = opti.variable(), opti.variable()
                ax, ay = casadi.cos(psi), casadi.sin(psi)
                for ox, oy in obst.tolist():
                    opti.subject_to(ax * ox + ay * oy + con.clearance <= beta)
                for tau in taus:
                    px, py = at(k, tau)
                    opti.subject_to(ax * px + ay * py >= beta)
                away = guess[k:k + 2].mean(axis=(0, 1)) - obst.mean(axis=0)
                psi0 = float(np.arctan2(away[1], away[0]))
                opti.set_initial(psi, psi0)
                opti.set_initial(beta, float((obst @ [np.cos(psi0), np.sin(psi0)]).max())
                                 + con.clearance)
        else:
            raise FormqpError(f"{con.label()}: the double-integrator baseline models still "
                              f"convex obstacles and convex regions only")
