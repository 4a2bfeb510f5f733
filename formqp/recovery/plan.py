"""Recovery: agent paths from the reduced solution, and the Plan that carries them."""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import InaccurateSolutionWarning, InfeasibleError, SolverError
from ..geometry import rotation_matrix
from ..model.terrain import Terrain
from ..qp.acceleration import AccelerationQP
from ..qp.assembly import QP
from ..solvers.base import Solution, Status
from .checks import EXACT_PAIRS_LIMIT, NodeFit, constraint_violations, node_fit, path_distance_error
from .info import RouteInfo, SCPInfo
from .trajectory import Trajectory

__all__ = ["Plan", "accept", "recover", "recovered_shift"]


@dataclass(frozen=True, eq=False)
class Plan(Trajectory):
    """A minimum-energy plan for a rigid formation: a :class:`Trajectory` with the
    solver's answer and how it was found.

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
        convergence, corridor nodes per region (see :class:`formqp.SCPInfo`).
    shift : ndarray, shape (K+1, 2), or None
        The centroid minus the start centroid at the nodes, to full precision, when
        the planner knows it (:func:`formqp.closed_form`): far from the origin the
        absolute nodes keep few digits of a small motion, and the cost uses it.
    route : RouteInfo or None
        In the global mode: the cells, the route, the routes tried, the polish and
        each stage's time (see :class:`formqp.RouteInfo`).
    ground : ndarray, shape (K,), or None
        Across terrain (``terrain=``): the energy factor charged on each interval, by
        the ground its centroid crosses; the cost is weighted by it. None: 1.
    terrain : tuple of Terrain
        The terrains the plan was computed across (for figures and reports).
    """

    solution: Solution = field(kw_only=True)
    shift: NDArray[np.float64] | None = field(default=None, kw_only=True)
    mode: str | None = field(default=None, kw_only=True)
    scp: SCPInfo | None = field(default=None, kw_only=True)
    route: RouteInfo | None = field(default=None, kw_only=True)
    ground: NDArray[np.float64] | None = field(default=None, kw_only=True)
    terrain: tuple[Terrain, ...] = field(default=(), kw_only=True)

    @cached_property
    def cost(self) -> float:
        """J = ½ ∫ Σ_i m_i |u_i|² dt, exact for the piecewise-constant rates:
        ``Σ_k (M |Δc_k|² + I Δθ_k²) / (2h_k)``, from the differences of the recovered
        nodes (of ``shift`` when known).

        For ``dynamics="acceleration"``, J = ½ ∫ Σ_i m_i |r̈_i|² dt
        = ½ ∫ M |c̈|² + I (θ̈² + θ̇⁴) dt, exact for the piecewise-constant
        accelerations: ``Σ_k (M |Δv_k|² + I Δω_k²) / (2h_k)`` plus, for θ̇ linear
        from a to b on the interval, ``½ I h_k (a⁴ + a³b + a²b² + ab³ + b⁴) / 5``.

        Across terrain each interval's term is multiplied by its :attr:`ground` factor.
        """
        f = self.formation
        dt = np.diff(self.times)
        if self.centroid_rate is not None and self.heading_rate is not None:
            dv = np.diff(self.centroid_rate, axis=0)
            a, b = self.heading_rate[:-1], self.heading_rate[1:]
            quartic = dt * (a**4 + a**3 * b + a**2 * b**2 + a * b**3 + b**4) / 5.0
            return float(np.sum((f.mass * np.einsum("ka,ka->k", dv, dv)
                                 + f.inertia * np.diff(self.heading_rate)**2) / (2.0 * dt))
                         + 0.5 * f.inertia * np.sum(quartic))
        dc = np.diff(self.centroid if self.shift is None else self.shift, axis=0)
        dth = np.diff(self.heading)
        ground = 1.0 if self.ground is None else self.ground
        return float(np.sum(ground * (f.mass * np.einsum("ka,ka->k", dc, dc)
                                      + f.inertia * dth**2) / (2.0 * dt)))

    @cached_property
    def centroid_velocity(self) -> NDArray[np.float64]:
        """Mean centroid velocity on each interval (constant there for velocity plans),
        shape (K, 2)."""
        return np.diff(self.centroid, axis=0) / np.diff(self.times)[:, None]

    @cached_property
    def turn_rate(self) -> NDArray[np.float64]:
        """Mean turn rate dθ/dt on each interval (constant there for velocity plans),
        shape (K,)."""
        return np.diff(self.heading) / np.diff(self.times)

    @cached_property
    def velocities(self) -> NDArray[np.float64]:
        """Agent velocities at the midpoint of each interval, shape (K, N, 2).

        Agents move on arcs, so their velocity turns within an interval:
        ``u_i(t) = dc/dt + (dθ/dt) J R(θ(t)) d_i`` with J the quarter turn.
        """
        if self.heading_rate is not None or self.formation.offsets.shape[1] == 3:
            return self.velocity_at(0.5 * (self.times[1:] + self.times[:-1]))
        mid = 0.5 * (self.heading[1:] + self.heading[:-1])
        rotated = np.einsum("kab,nb->kna", rotation_matrix(mid), self.formation.offsets)
        perp = np.stack([-rotated[..., 1], rotated[..., 0]], axis=-1)
        return self.centroid_velocity[:, None, :] + self.turn_rate[:, None, None] * perp

    @cached_property
    def distance_error(self) -> float:
        """Largest |d_ij(t_k) − d_ij(0)| over all pairs and nodes.

        Exact for N <= :data:`formqp.recovery.checks.EXACT_PAIRS_LIMIT`; above it a rigorous
        O(N·K) upper bound (see :func:`formqp.recovery.checks.distance_error`).
        """
        return path_distance_error(self, self.node_fit if self.formation.n_agents
                                   > EXACT_PAIRS_LIMIT else None)

    @cached_property
    def node_fit(self) -> NodeFit:
        """The poses re-derived from the agent positions at the nodes, with how far the
        agents lie from a rigid image of the start: computed once, read by
        :attr:`distance_error` and :attr:`violations` (see
        :func:`formqp.recovery.checks.node_fit`)."""
        return node_fit(self)

    @property
    def distance_error_is_bound(self) -> bool:
        return self.formation.n_agents > EXACT_PAIRS_LIMIT

    @cached_property
    def goal_error(self) -> float:
        """max_i |r_i(duration) − goal_i| against the goal as given."""
        return float(np.linalg.norm(self._node(-1) - self.formation.goal, axis=1).max())

    @cached_property
    def start_error(self) -> float:
        """max_i |r_i(0) − start_i|."""
        return float(np.linalg.norm(self._node(0) - self.formation.start, axis=1).max())

    def _node(self, k: int) -> NDArray[np.float64]:
        """Positions at node ``k``, (N, 2), equal to ``positions[k]`` without the others."""
        if "positions" in self.__dict__:
            return self.positions[k]
        return self.formation.place(self.centroid[k], self.heading[k])

    @cached_property
    def violations(self) -> dict[str, float]:
        """Largest violation of each constraint, measured on the recovered agent paths
        (nodes plus 8 samples per interval); see
        :func:`formqp.recovery.checks.constraint_violations`."""
        return constraint_violations(self, fit=self.node_fit) if self.constraints else {}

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
            "primal_residual": s.primal_residual(), "approximation": s.approximation,
            "mode": self.mode, "dynamics": self.dynamics,
            "convex_steps": None if self.scp is None else self.scp.iterations,
            "first_plan_steps": None if self.scp is None else self.scp.first_plan_steps,
            "converged": None if self.scp is None else self.scp.converged,
            "qp_time": None if self.scp is None else self.scp.qp_time,
        }

    def plot(self, ax: Any = None, *, snapshots: int | None = None) -> Any:
        """Draw the plan on matplotlib axes and return them (for notebooks and scripts).

        A planar plan draws the trajectory panel of :func:`formqp.io.figures.plan_figure`:
        the scene (regions, obstacles and their clearance, route cells, boxes,
        waypoints), the agents' paths, formation snapshots, start and goal, with a
        legend. A 3-D plan draws its perspective view on 3-D axes, else its top view.

        Parameters
        ----------
        ax : matplotlib Axes, optional
            Where to draw; default a new figure of ``matplotlib.pyplot`` (shown inline
            in a notebook).
        snapshots : int, optional
            Formation snapshots along the path (default 5, or 3 above twelve agents).

        Returns
        -------
        matplotlib Axes
        """
        from ..io import figures  # matplotlib is loaded for figures only

        spatial = self.formation.offsets.shape[1] == 3
        if ax is None:
            import matplotlib.pyplot as plt

            fig = plt.figure(figsize=(7.0, 5.5))
            ax = fig.add_subplot(projection="3d" if spatial else None)
        if spatial:
            figures.draw_plan_3d(ax, self, snapshots=snapshots)
        else:
            figures.draw_plan(ax, self, snapshots=snapshots)
        return ax

    def __repr__(self) -> str:
        return (f"Plan(agents={self.formation.n_agents}, steps={self.steps}, cost={self.cost:.6g}, "
                f"solver={self.solution.solver!r}, status={self.solution.status.value!r})")


def recover(qp: QP, solution: Solution) -> Plan:
    """The :class:`Plan` of an accepted solution; failures are errors.

    A primal infeasible solution raises :class:`InfeasibleError` naming the
    constraints of the solver's certificate; :func:`plan` refines that to an
    irreducible conflicting set.
    """
    accept(qp, solution)
    assert solution.x is not None
    problem = qp.problem
    centroid, heading = qp.unpack(solution.x)
    velocity = rate = None
    if isinstance(qp, AccelerationQP):
        velocity, rate = qp.velocities(solution.x)
    return Plan(formation=problem.formation, times=problem.times, centroid=centroid,
                heading=heading, solution=solution, constraints=problem.constraints,
                centroid_rate=velocity, heading_rate=rate, shift=recovered_shift(qp, solution))


def accept(qp: QP, solution: Solution) -> None:
    """Refuse a solution no plan can be read from (an error), and warn about an
    inaccurate one (see :func:`recover`)."""
    status = solution.status
    if status is Status.PRIMAL_INFEASIBLE:
        named = solution.infeasible or tuple(qp.labels[2:])
        raise InfeasibleError(
            f"the constraints admit no plan ({solution.solver}: {solution.native_status}); "
            f"the certificate involves: {', '.join(named)}", constraints=named)
    if solution.x is None or status not in (Status.OPTIMAL, Status.INACCURATE):
        raise SolverError(
            f"{solution.solver} returned no usable plan: status {status.value} "
            f"({solution.native_status}) after {solution.iterations} iterations")
    if status is Status.INACCURATE:
        def fmt(value: float | None) -> str:
            return "n/a" if value is None else f"{value:.3g}"

        warnings.warn(
            f"{solution.solver}: the answer is not accurate (solver status "
            f"{solution.native_status!r}; primal residual {fmt(solution.primal_residual())}, "
            f"dual residual {fmt(solution.dual_residual())}, gap "
            f"{fmt(solution.duality_gap())}); "
            f"the plan's status is 'inaccurate'", InaccurateSolutionWarning, stacklevel=4)


def recovered_shift(qp: QP, solution: Solution) -> NDArray[np.float64] | None:
    """The centroid relative to its start at the nodes, from the scaled point the
    backend solved: far from the origin the absolute nodes keep few digits of the
    motion. The ends are the given poses' (from the agents' own displacements)."""
    xs, scale = solution.solved_x, solution.scale
    if xs is None or scale is None or xs.size < qp.n or scale.size != qp.n:
        return None
    shift = (scale * xs[:qp.n])[qp.index.centroid]
    f = qp.problem.formation
    shift[0] = 0.0
    shift[-1] = f.weights @ (f.goal - f.start) / f.mass
    return shift
