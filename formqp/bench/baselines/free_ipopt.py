"""Every agent free: CasADi Opti + IPOPT on the per-agent problem with no formation at
all, only pairwise distances kept above ``lo`` times their start values, the baseline
that shows what a formation family gives up.

Each agent's position is a state at every node, the cost is the agents' chord energy
``Σ_k Σ_i m_i |r_i,k+1 − r_i,k|² / (2h)``, the ends are the start and the goal, and

- every pair keeps ``|r_i,k − r_j,k|² >= (lo · |r_i,0 − r_j,0|)²`` at the nodes (at the
  nodes only: between nodes two agents on straight segments can come closer, so this is
  a relaxation of the continuous condition, and its cost is at most the continuous
  problem's);
- obstacles are the same per-agent rows as
  :func:`~formqp.bench.baselines.deformable_ipopt.solve_deformable_ipopt`'s: a free
  separating line per agent, interval and convex piece, exact for the agent's segment.

The problem is non-convex (the distance rows and the separating lines): IPOPT returns a
local optimum from ``initial`` (default: the straight lines, the unconstrained optimum).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ...errors import FormationError
from ...model.regions import Obstacle
from ._ipopt import import_casadi, run_ipopt
from .deformable_ipopt import obstacle_rows

__all__ = ["FreeIpoptSolution", "solve_free_ipopt"]


@dataclass(frozen=True, eq=False)
class FreeIpoptSolution:
    """IPOPT's answer to the free per-agent problem.

    Attributes
    ----------
    cost : float
        The agents' chord energy of the returned path.
    positions : ndarray, shape (K+1, N, 2)
    min_distance_ratio : float
        The smallest pairwise distance over the nodes divided by its start value.
    min_segment_ratio : float
        The same over every instant (each pair's relative position moves on a straight
        line between nodes): below ``lo`` where the nodes-only rows let a pair cut closer.
    status : str
    success : bool
    iterations : int
    setup_time, solve_time : float
    """

    cost: float
    positions: NDArray[np.float64]
    min_distance_ratio: float
    min_segment_ratio: float
    status: str
    success: bool
    iterations: int
    setup_time: float
    solve_time: float


def _ends(start: ArrayLike, goal: ArrayLike,
          weights: ArrayLike | None) -> tuple[NDArray, NDArray, NDArray]:
    """Start, goal (N, 2) and weights (N,), checked."""
    try:
        p0 = np.asarray(start, dtype=float)
        p1 = np.asarray(goal, dtype=float)
        m = np.ones(len(p0)) if weights is None else np.asarray(weights, dtype=float)
    except (TypeError, ValueError) as exc:
        raise FormationError(f"start, goal and weights must be numeric arrays: {exc}") from exc
    if p0.ndim != 2 or p0.shape[1] != 2 or p0.shape != p1.shape or len(p0) < 2:
        raise FormationError(f"start and goal must both be (N, 2) with N >= 2, got "
                             f"{p0.shape} and {p1.shape}")
    if m.shape != (len(p0),) or not np.all(m > 0):
        raise FormationError(f"weights must be {len(p0)} positive numbers, got {m}")
    return p0, p1, m


def _segment_minimum(rel: NDArray[np.float64]) -> float:
    """The smallest norm over every chord between consecutive nodes of ``rel`` (K+1, P, 2)."""
    a, d = rel[:-1], np.diff(rel, axis=0)
    dd = np.einsum("kpa,kpa->kp", d, d)
    t = np.clip(-np.einsum("kpa,kpa->kp", a, d) / np.where(dd > 0, dd, 1.0), 0.0, 1.0)
    return float(np.linalg.norm(a + t[..., None] * d, axis=-1).min(initial=np.inf))


def solve_free_ipopt(start: ArrayLike, goal: ArrayLike, duration: float = 1.0,
                     steps: int = 100, lo: float = 0.0, weights: ArrayLike | None = None,
                     tol: float = 1e-10, ipopt_options: dict[str, Any] | None = None,
                     obstacles: Sequence[Obstacle] = (),
                     initial: ArrayLike | None = None) -> FreeIpoptSolution:
    """Move every agent freely from ``start`` to ``goal`` in ``duration`` with ``steps``
    intervals, pairwise distances at least ``lo`` times their start values at the nodes,
    clear of ``obstacles``; IPOPT from ``initial`` (K+1, N, 2) or the straight lines.

    Raises
    ------
    SolverUnavailableError
        casadi is not installed.
    FormationError
        Malformed start, goal, weights, ``lo``, ``steps`` or ``initial``.
    """
    ca = import_casadi("free per-agent IPOPT")
    t0 = time.perf_counter()
    p0, p1, m = _ends(start, goal, weights)
    if not (np.isfinite(lo) and 0.0 <= lo <= 1.0):
        raise FormationError(f"lo must be in [0, 1], got {lo}")
    if int(steps) != steps or steps < 1 or not duration > 0:
        raise FormationError(f"steps must be a positive integer and duration positive, got "
                             f"steps={steps}, duration={duration}")
    K, n = int(steps), len(p0)
    h = duration / K
    s = np.linspace(0.0, 1.0, K + 1)
    guess = ((1 - s)[:, None, None] * p0 + s[:, None, None] * p1 if initial is None
             else np.asarray(initial, dtype=float))
    if guess.shape != (K + 1, n, 2):
        raise FormationError(f"initial must be ({K + 1}, {n}, 2), got {guess.shape}")
    opti = ca.Opti()
    positions, cost = [], 0
    for i in range(n):
        R = opti.variable(2, K + 1)
        opti.set_initial(R, guess[:, i].T)
        opti.subject_to(R[:, 0] == p0[i])
        opti.subject_to(R[:, K] == p1[i])
        d = R[:, 1:] - R[:, :-1]
        cost = cost + m[i] * ca.sumsqr(d) / (2.0 * h)
        positions.append(R)
    if lo > 0.0:
        for a, b in zip(*np.triu_indices(n, 1), strict=True):
            floor = (lo * float(np.linalg.norm(p0[a] - p0[b])))**2
            gap = positions[int(a)][:, 1:K] - positions[int(b)][:, 1:K]
            opti.subject_to(gap[0, :]**2 + gap[1, :]**2 >= floor)
    obstacle_rows(opti, positions, guess, obstacles, duration * s)
    opti.minimize(cost)
    run = run_ipopt(opti, t0, ipopt_options, tol=tol, max_iter=3000)
    pos = np.stack([np.asarray(run.sol.value(R)).reshape(2, K + 1).T for R in positions],
                   axis=1)
    d = np.diff(pos, axis=0)
    energy = float(np.einsum("kna,kna,n->", d, d, m) / (2.0 * h))
    first, second = np.triu_indices(n, 1)
    d0 = np.linalg.norm(p0[first] - p0[second], axis=-1)
    apart = d0 > 0
    ratio = float((np.linalg.norm(pos[:, first[apart]] - pos[:, second[apart]], axis=-1)
                   / d0[apart]).min(initial=np.inf))
    rel = (pos[:, first[apart]] - pos[:, second[apart]]) / d0[apart, None]
    return FreeIpoptSolution(cost=energy, positions=pos, min_distance_ratio=ratio,
                             min_segment_ratio=_segment_minimum(rel),
                             status=run.status, success=run.success,
                             iterations=run.iterations, setup_time=run.setup_time,
                             solve_time=run.solve_time)
