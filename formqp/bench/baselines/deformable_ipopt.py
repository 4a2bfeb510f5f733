"""Formations that scale and shear, solved by CasADi Opti + IPOPT on the per-agent
problem: an independent baseline of :mod:`formqp.qp.affine`.

Every agent's position is a state at every node, tied to the family by the equalities
``r_i,k = c_k + A_k d_i``, and the cost is the agents' own chord energy
``Σ_k Σ_i m_i |r_i,k+1 − r_i,k|² / (2h)`` (not the reduced energy, so agreement checks
the reduction too). The scale bounds are written in their non-convex form, with a free
heading ψ_k per interval rather than formqp's fixed slices:

- similarity: ``|z_k|² <= hi²`` at the nodes, and both ends of interval k in the
  half-plane ``Re(z e^{−iψ_k}) >= lo`` tangent to the disc ``|z| < lo``, which holds
  exactly when the chord from z_k to z_{k+1} keeps out of that disc (so ``|z(t)| >= lo``
  at every instant, the exact condition);
- affine: ``σ_max <= hi`` as ``hi⁴ − hi² ‖A‖²_F + det(A)² >= 0`` and
  ``‖A‖²_F <= 2 hi²``, and, for both ends of interval k,
  ``Re((a + ib) e^{−iψ_k}) − lo >= ‖(p, q)‖`` (squared, with the left side >= 0): the
  same sufficient condition as formqp's, with the slice heading free.

So the similarity model is the exact continuous-time problem and its optimum is at most
formqp's (whose slices are fixed): a local optimum found by IPOPT from the straight
line, which is all a local method gives.

A heading range (``heading=(lower, upper)``, radians, ``upper − lower < π``) keeps
``arg(a + ib)`` in the range as two half-planes on ``(a, b)`` at the nodes; ``a + ib``
moves on a chord between nodes and the wedge is convex, so it holds at every instant.

Obstacles (``obstacles=``, convex pieces with a clearance) are per-agent rows with a free
separating line per agent, interval and piece: a unit normal ``n`` (``|n|² = 1``) and an
offset ``b`` with ``n · v <= b`` for the piece's vertices and ``n · r >= b + clearance`` at
both ends of the agent's segment. ``initial=`` starts IPOPT from given agent positions
(the lines start from the piece's centre towards the segment's middle).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ...errors import FormqpError
from ...model.regions import Obstacle
from ...model.transform import (
    DeformableFormation,
    deformable_problem,
    fit_map,
    make_deformable_formation,
)
from ._ipopt import import_casadi, run_ipopt

__all__ = ["DeformableIpoptSolution", "obstacle_rows", "solve_deformable_ipopt"]


@dataclass(frozen=True, eq=False)
class DeformableIpoptSolution:
    """IPOPT's answer to the per-agent problem of a scaling or shearing formation.

    Attributes
    ----------
    cost : float
        The agents' chord energy of the returned path.
    positions : ndarray, shape (K+1, N, 2)
    maps : ndarray, shape (K+1, 2, 2)
    status : str
    success : bool
    iterations : int
    setup_time, solve_time : float
    """

    cost: float
    positions: NDArray[np.float64]
    maps: NDArray[np.float64]
    status: str
    success: bool
    iterations: int
    setup_time: float
    solve_time: float


def _bounds(ca: Any, opti: Any, f: DeformableFormation, X: Any, psi0: NDArray) -> Any:
    """The scale bounds on the map coordinates X (n, K+1); returns the slice headings."""
    lo, hi = f.scale
    L = f.family.lipman
    lip: list[Any] = [sum(L[r, j] * X[j, :] for j in range(f.family.size)) for r in range(4)]
    a, b, p, q = lip
    K = X.shape[1] - 1
    if np.isfinite(hi):
        for k in range(1, K):
            if f.transform == "similarity":
                opti.subject_to(a[k]**2 + b[k]**2 <= hi**2)
            else:
                A = f.family.basis
                M: Any = sum(X[j, k] * A[j] for j in range(f.family.size))
                fro = sum(M[r, c]**2 for r in range(2) for c in range(2))
                det = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
                opti.subject_to(hi**4 - hi**2 * fro + det**2 >= 0)
                opti.subject_to(fro <= 2 * hi**2)
    if lo <= 0.0:
        return None
    psi = opti.variable(K)
    opti.set_initial(psi, psi0)
    for k in range(K):
        for node in (k, k + 1):
            re = a[node] * ca.cos(psi[k]) + b[node] * ca.sin(psi[k]) - lo
            opti.subject_to(re >= 0)
            if f.transform == "affine":
                opti.subject_to(re**2 >= p[node]**2 + q[node]**2)
    return psi


def _heading_rows(opti: Any, f: DeformableFormation, X: Any,
                  heading: tuple[float, float]) -> None:
    """``arg(a + ib)`` in ``[lower, upper]`` at every node, as two half-planes."""
    lower, upper = (float(v) for v in heading)
    if not (np.isfinite(lower) and np.isfinite(upper) and 0 <= upper - lower < np.pi):
        raise FormqpError(f"heading must be finite (lower, upper) with 0 <= upper - lower "
                          f"< π, got {heading}")
    L = f.family.lipman
    a, b = (sum(L[r, j] * X[j, :] for j in range(f.family.size)) for r in range(2))
    opti.subject_to(b * np.cos(lower) - a * np.sin(lower) >= 0)
    opti.subject_to(a * np.sin(upper) - b * np.cos(upper) >= 0)


def obstacle_rows(opti: Any, positions: list[Any], guess: NDArray,
                   obstacles: Sequence[Obstacle], times: NDArray) -> None:
    """A free separating line per agent, interval (in the window) and convex piece."""
    for con in obstacles:
        steps = np.flatnonzero(con.interval_mask(times))
        for piece in (np.asarray(p, float) for p in con.plan_pieces):
            centre = piece.mean(axis=0)
            for i, R in enumerate(positions):
                for k in steps:
                    n = opti.variable(2)
                    b = opti.variable()
                    mid = 0.5 * (guess[k, i] + guess[k + 1, i]) - centre
                    n0 = mid / max(float(np.linalg.norm(mid)), 1e-9)
                    opti.set_initial(n, n0)
                    opti.set_initial(b, float((piece @ n0).max()))
                    opti.subject_to(n[0]**2 + n[1]**2 == 1)
                    for v in piece:
                        opti.subject_to(n[0] * v[0] + n[1] * v[1] <= b)
                    for node in (k, k + 1):
                        opti.subject_to(n[0] * R[0, node] + n[1] * R[1, node]
                                        >= b + con.clearance)


def solve_deformable_ipopt(start: ArrayLike, goal: ArrayLike, duration: float = 1.0,
                           steps: int = 100, transform: str = "similarity", scale: Any = None,
                           weights: ArrayLike | None = None, winding: int = 0,
                           tol: float = 1e-10,
                           ipopt_options: dict[str, Any] | None = None,
                           obstacles: Sequence[Obstacle] = (),
                           initial: ArrayLike | None = None,
                           heading: tuple[float, float] | None = None,
                           ) -> DeformableIpoptSolution:
    """Solve the per-agent problem of a ``transform`` plan with IPOPT from the straight
    line (the unconstrained optimum), slice headings started at formqp's.

    Raises
    ------
    SolverUnavailableError
        casadi is not installed.
    FormationError, FormqpError
        As :func:`formqp.plan`.
    """
    ca = import_casadi("deformable IPOPT")
    t0 = time.perf_counter()
    f = make_deformable_formation(start, goal, weights, transform, scale)
    problem = deformable_problem(f, duration, steps, winding)
    K, h, n = problem.steps, problem.step, f.family.size
    opti = ca.Opti()
    C = opti.variable(2, K + 1)
    X = opti.variable(n, K + 1)
    x0, x1 = f.family.coordinates(np.eye(2)), f.family.coordinates(f.goal_map)
    s = np.linspace(0.0, 1.0, K + 1)
    if initial is None:
        guess = ((1 - s)[:, None, None] * f.start + s[:, None, None] * f.goal)
    else:
        guess = np.asarray(initial, dtype=float)
    c_guess = np.einsum("n,kna->ka", f.weights, guess) / f.mass
    x_guess = np.stack([f.family.coordinates(A) for A in
                        fit_map(f.family, f.offsets, guess - c_guess[:, None], f.weights)])
    opti.set_initial(C, c_guess.T)
    opti.set_initial(X, x_guess.T)
    opti.subject_to(C[:, 0] == f.start_centroid)
    opti.subject_to(C[:, K] == f.goal_centroid)
    opti.subject_to(X[:, 0] == x0)
    opti.subject_to(X[:, K] == x1)
    cost = 0
    positions = []
    for i in range(f.n_agents):
        # B_j d_i: agent i's position is C + Σ_j X_j (B_j d_i), tied to its own states.
        coef = np.einsum("jab,b->aj", f.family.basis, f.offsets[i])
        R = opti.variable(2, K + 1)
        opti.set_initial(R, guess[:, i].T)
        opti.subject_to(R == C + ca.DM(coef) @ X)
        d = R[:, 1:] - R[:, :-1]
        cost = cost + f.weights[i] * ca.sumsqr(d) / (2.0 * h)
        positions.append(R)
    _bounds(ca, opti, f, X, problem.slice_headings())
    if heading is not None:
        _heading_rows(opti, f, X, heading)
    obstacle_rows(opti, positions, guess, obstacles, problem.times)
    opti.minimize(cost)
    run = run_ipopt(opti, t0, ipopt_options, tol=tol, max_iter=3000)
    sol = run.sol
    pos = np.stack([np.asarray(sol.value(R)).reshape(2, K + 1).T for R in positions], axis=1)
    maps = f.family.maps(np.asarray(sol.value(X)).reshape(n, K + 1).T)
    d = np.diff(pos, axis=0)
    energy = float(np.einsum("kna,kna,n->", d, d, f.weights) / (2.0 * h))
    return DeformableIpoptSolution(cost=energy, positions=pos, maps=maps, status=run.status,
                                   success=run.success, iterations=run.iterations,
                                   setup_time=run.setup_time, solve_time=run.solve_time)
