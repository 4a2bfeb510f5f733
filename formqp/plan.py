"""Recovery: agent paths from the reduced solution, and the Plan that carries them."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .checks import EXACT_PAIRS_LIMIT, constraint_violations, distance_error
from .constraints import Constraint
from .formation import Formation, rotation_matrix
from .solvers.base import Solution

if TYPE_CHECKING:
    from .scp import SCPInfo

__all__ = ["Plan"]


@dataclass(frozen=True, eq=False)
class Plan:
    """A minimum-energy plan for a rigid formation.

    Between nodes the centroid velocity and the turn rate are constant, so the
    centroid moves on a straight segment, the heading changes linearly, and each
    agent moves on a circular arc. Every position this class returns is
    ``c(t) + R(θ(t)) d_i``: exactly rigid at any time, not only at the nodes.

    Attributes
    ----------
    formation : Formation
        Geometry, weights and the requested rigid motion.
    times : ndarray, shape (K+1,)
        Time nodes, 0 to duration.
    centroid : ndarray, shape (K+1, 2)
        Weighted centroid at the nodes.
    heading : ndarray, shape (K+1,)
        Heading relative to the start heading (radians, unwrapped), at the nodes.
    solution : Solution
        The solver result (``solver="closed-form"`` for :func:`formqp.closed_form`).
    constraints : tuple of Constraint
        The constraints the plan was computed under.
    body : ndarray, shape (M, 2), or None
        The carried body polygon in start-frame coordinates (None: the convex hull of
        the agents is the body). Obstacles, regions and corridors apply to the convex
        hull of the body and the agents.
    mode : str or None
        ``"exact"`` or ``"conservative"`` for plans with obstacles, regions or
        corridors; None otherwise.
    scp : SCPInfo or None
        How such a plan was found: convex steps, final trust region, QP time,
        convergence, corridor nodes per region (see :class:`formqp.scp.SCPInfo`).
    """

    formation: Formation
    times: NDArray[np.float64]
    centroid: NDArray[np.float64]
    heading: NDArray[np.float64]
    solution: Solution
    constraints: tuple[Constraint, ...] = ()
    body: NDArray[np.float64] | None = None
    mode: str | None = None
    scp: SCPInfo | None = None

    @property
    def duration(self) -> float:
        return float(self.times[-1])

    @property
    def steps(self) -> int:
        return int(self.times.size - 1)

    @cached_property
    def cost(self) -> float:
        """J = ½ ∫ Σ_i m_i |u_i|² dt, exact for the piecewise-constant rates:
        ``Σ_k (M |Δc_k|² + I Δθ_k²) / (2h_k)``, from the recovered nodes."""
        f = self.formation
        dt = np.diff(self.times)
        dc = np.diff(self.centroid, axis=0)
        dth = np.diff(self.heading)
        return float(np.sum((f.mass * np.einsum("ka,ka->k", dc, dc) + f.inertia * dth**2)
                            / (2.0 * dt)))

    @cached_property
    def positions(self) -> NDArray[np.float64]:
        """Agent positions at the nodes, shape (K+1, N, 2)."""
        return self.formation.place(self.centroid, self.heading)

    @cached_property
    def centroid_velocity(self) -> NDArray[np.float64]:
        """Constant centroid velocity on each interval, shape (K, 2)."""
        return np.diff(self.centroid, axis=0) / np.diff(self.times)[:, None]

    @cached_property
    def turn_rate(self) -> NDArray[np.float64]:
        """Constant turn rate dθ/dt on each interval, shape (K,)."""
        return np.diff(self.heading) / np.diff(self.times)

    @cached_property
    def velocities(self) -> NDArray[np.float64]:
        """Agent velocities at the midpoint of each interval, shape (K, N, 2).

        Agents move on arcs, so their velocity turns within an interval:
        ``u_i(t) = dc/dt + (dθ/dt) J R(θ(t)) d_i`` with J the quarter turn.
        """
        mid = 0.5 * (self.heading[1:] + self.heading[:-1])
        rotated = np.einsum("kab,nb->kna", rotation_matrix(mid), self.formation.offsets)
        perp = np.stack([-rotated[..., 1], rotated[..., 0]], axis=-1)
        return self.centroid_velocity[:, None, :] + self.turn_rate[:, None, None] * perp

    def pose(self, t: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Centroid (..., 2) and heading (...) at times ``t`` in [0, duration]."""
        tt = np.asarray(t, dtype=float)
        if np.any(~np.isfinite(tt)) or np.any(tt < 0.0) or np.any(tt > self.duration):
            raise ValueError(f"t: times must lie in [0, {self.duration}]")
        k = np.clip(np.searchsorted(self.times, tt, side="right") - 1, 0, self.steps - 1)
        a = (tt - self.times[k]) / (self.times[k + 1] - self.times[k])
        c = (1.0 - a)[..., None] * self.centroid[k] + a[..., None] * self.centroid[k + 1]
        th = (1.0 - a) * self.heading[k] + a * self.heading[k + 1]
        return c, th

    def at(self, t: ArrayLike) -> NDArray[np.float64]:
        """Agent positions at time(s) ``t``: shape (N, 2) for a scalar, (T, N, 2) for T times."""
        c, th = self.pose(t)
        return self.formation.place(c, th)

    @cached_property
    def distance_error(self) -> float:
        """Largest |d_ij(t_k) − d_ij(0)| over all pairs and nodes.

        Exact for N <= :data:`formqp.checks.EXACT_PAIRS_LIMIT`; above it a rigorous
        O(N·K) upper bound (see :func:`formqp.checks.distance_error`).
        """
        return distance_error(self.formation.start, self.positions)

    @property
    def distance_error_is_bound(self) -> bool:
        return self.formation.n_agents > EXACT_PAIRS_LIMIT

    @cached_property
    def goal_error(self) -> float:
        """max_i |r_i(duration) − goal_i| against the goal as given."""
        return float(np.linalg.norm(self.positions[-1] - self.formation.goal, axis=1).max())

    @cached_property
    def start_error(self) -> float:
        """max_i |r_i(0) − start_i|."""
        return float(np.linalg.norm(self.positions[0] - self.formation.start, axis=1).max())

    @cached_property
    def violations(self) -> dict[str, float]:
        """Largest violation of each constraint, measured on the recovered agent paths
        (nodes plus 8 samples per interval); see :func:`formqp.checks.constraint_violations`."""
        return constraint_violations(self)

    @property
    def max_violation(self) -> float:
        return max(self.violations.values(), default=0.0)

    def summary(self) -> dict[str, object]:
        """The plan's headline numbers as plain Python values."""
        s = self.solution
        return {
            "agents": self.formation.n_agents, "steps": self.steps, "duration": self.duration,
            "cost": self.cost, "heading_change": float(self.heading[-1] - self.heading[0]),
            "distance_error": self.distance_error,
            "distance_error_is_bound": self.distance_error_is_bound,
            "goal_error": self.goal_error, "solver": s.solver, "status": s.status.value,
            "iterations": s.iterations, "setup_time": s.setup_time, "solve_time": s.solve_time,
            "primal_residual": s.primal_residual, "approximation": s.approximation,
            "mode": self.mode,
            "convex_steps": None if self.scp is None else self.scp.iterations,
            "first_plan_steps": None if self.scp is None else self.scp.first_plan_steps,
            "converged": None if self.scp is None else self.scp.converged,
            "qp_time": None if self.scp is None else self.scp.qp_time,
        }

    def __repr__(self) -> str:
        return (f"Plan(agents={self.formation.n_agents}, steps={self.steps}, cost={self.cost:.6g}, "
                f"solver={self.solution.solver!r}, status={self.solution.status.value!r})")
