"""Plans of formations that scale and shear: agent paths from the QP's answer, and the
checks on them.

Between nodes the centroid and the map move linearly, so every agent moves on a
*straight segment* at constant velocity: :meth:`DeformablePlan.at` interpolates the
node positions linearly, and the checks here use that exactly. They read agent
positions only; centroids and maps are fitted again from them, not taken from the
solver's vector.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray

from ..errors import FormqpError
from ..model.constraints import (
    AgentSpeed,
    CentroidBox,
    CentroidSpeed,
    Constraint,
    HeadingRange,
    Waypoint,
)
from ..model.regions import Obstacle, Region
from ..model.transform import DeformableFormation, fit_map, lipman, singular_values
from ..qp.affine import DeformableQP, scale_label
from ..solvers.base import Solution
from .plan import accept, recovered_shift

__all__ = ["CHECKS", "DeformablePlan", "closest_approach", "recover_deformable"]

# Pairs times nodes per block of the pairwise-distance check (memory stays O(block)).
_PAIR_BLOCK_POINTS = 1 << 18


def _segment_minimum(u0: NDArray, u1: NDArray) -> tuple[NDArray, NDArray]:
    """Smallest |u| on each segment from ``u0`` to ``u1`` (..., 2), and where (0..1)."""
    d = u1 - u0
    dd = np.einsum("...a,...a->...", d, d)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(dd > 0.0, -np.einsum("...a,...a->...", u0, d) / dd, 0.0)
    s = np.clip(s, 0.0, 1.0)
    return np.linalg.norm(u0 + s[..., None] * d, axis=-1), s


def closest_approach(positions: NDArray, start: NDArray) -> tuple[float, float, tuple[int, int],
                                                                  int, float]:
    """Exact smallest pairwise distance of agents that move on straight segments between
    nodes: ``(distance, ratio, (i, j), k, s)``, the distance at ``t_k + s h`` and the
    smallest ratio to the pair's start distance over all pairs and times (pairs that
    start together are left out of the ratio). O(N² K) time, in blocks of pairs."""
    n = positions.shape[1]
    if n < 2:
        return math.inf, math.inf, (0, 0), 0, 0.0
    i, j = np.triu_indices(n, 1)
    d0 = np.linalg.norm(start[j] - start[i], axis=-1)
    block = max(1, _PAIR_BLOCK_POINTS // positions.shape[0])
    best = (math.inf, math.inf, (0, 0), 0, 0.0)
    for lo in range(0, i.size, block):
        a, b = i[lo:lo + block], j[lo:lo + block]
        u = positions[:, b] - positions[:, a]                      # (K+1, p, 2)
        dist, where = _segment_minimum(u[:-1], u[1:])                # (K, p)
        k, p = np.unravel_index(int(np.argmin(dist)), dist.shape)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(d0[lo:lo + block] > 0.0, dist.min(axis=0) / d0[lo:lo + block],
                             np.inf)
        if dist[k, p] < best[0]:
            best = (float(dist[k, p]), best[1], (int(a[p]), int(b[p])), int(k),
                    float(where[k, p]))
        best = (best[0], min(best[1], float(ratio.min(initial=np.inf))), *best[2:])
    return best


@dataclass(frozen=True, eq=False)
class DeformablePlan:
    """A minimum-energy plan of a formation that may scale and shear.

    Every position is ``c(t) + A(t) d_i`` with c and A linear between nodes, so each
    agent moves on a straight segment at constant velocity there.

    Attributes
    ----------
    formation : DeformableFormation
    times : ndarray, shape (K+1,)
    centroid : ndarray, shape (K+1, 2)
        Weighted centroid at the nodes.
    maps : ndarray, shape (K+1, 2, 2)
        The linear map A_k at each node (the start's is the identity).
    solution : Solution
    constraints : tuple of Constraint
    shift : ndarray, shape (K+1, 2), or None
        The centroid minus the start centroid at the nodes to full precision, when known
        (the cost uses it).
    scp : DeformableSCPInfo or None
        How a plan among obstacles was found (None without obstacles or regions).
    """

    formation: DeformableFormation
    times: NDArray[np.float64]
    centroid: NDArray[np.float64]
    maps: NDArray[np.float64]
    solution: Solution = field(kw_only=True)
    constraints: tuple[Constraint, ...] = field(default=(), kw_only=True)
    shift: NDArray[np.float64] | None = field(default=None, kw_only=True)
    scp: Any = field(default=None, kw_only=True)

    @property
    def transform(self) -> str:
        return self.formation.transform

    @property
    def steps(self) -> int:
        return int(self.times.size - 1)

    @property
    def duration(self) -> float:
        return float(self.times[-1])

    @cached_property
    def positions(self) -> NDArray[np.float64]:
        """Agent positions at the nodes, (K+1, N, 2)."""
        return self.formation.place_maps(self.centroid, self.maps)

    def _bracket(self, t: ArrayLike) -> tuple[NDArray, NDArray, NDArray]:
        tt = np.asarray(t, dtype=float)
        if np.any(~np.isfinite(tt)) or np.any(tt < 0.0) or np.any(tt > self.duration):
            raise FormqpError(f"t: expected times in [0, {self.duration:g}] s")
        k = np.clip(np.searchsorted(self.times, tt, side="right") - 1, 0, self.steps - 1)
        s = (tt - self.times[k]) / (self.times[k + 1] - self.times[k])
        return tt, k, s

    def at(self, t: ArrayLike) -> NDArray[np.float64]:
        """Agent positions at times ``t`` (...) → (..., N, 2), linear between nodes."""
        _, k, s = self._bracket(t)
        p = self.positions
        return (1.0 - s)[..., None, None] * p[k] + s[..., None, None] * p[k + 1]

    def map_at(self, t: ArrayLike) -> NDArray[np.float64]:
        """The linear map at times ``t`` (...) → (..., 2, 2)."""
        _, k, s = self._bracket(t)
        return (1.0 - s)[..., None, None] * self.maps[k] + s[..., None, None] * self.maps[k + 1]

    @cached_property
    def velocities(self) -> NDArray[np.float64]:
        """Agent velocities on each interval (constant there), (K, N, 2)."""
        return np.diff(self.positions, axis=0) / np.diff(self.times)[:, None, None]

    @cached_property
    def singular_values(self) -> NDArray[np.float64]:
        """``(σ_max, σ_min)`` of the map at each node, (K+1, 2): for a similarity both are
        its scale |z|."""
        return singular_values(self.maps)

    @cached_property
    def scale(self) -> NDArray[np.float64]:
        """|z|, the scale of the map's similarity part ‖(a, b)‖, at each node (K+1,)."""
        c = lipman(self.maps)
        return np.asarray(np.hypot(c[:, 0], c[:, 1]))

    @cached_property
    def heading(self) -> NDArray[np.float64]:
        """The map's heading arg(a + ib) at each node, unwrapped (K+1,)."""
        c = lipman(self.maps)
        return np.asarray(np.unwrap(np.arctan2(c[:, 1], c[:, 0])))

    @cached_property
    def cost(self) -> float:
        """J = Σ_k (M |Δc_k|² + tr(ΔA_k D ΔA_kᵀ)) / (2h_k), exact for the plan's
        piecewise-constant rates."""
        f = self.formation
        dt = np.diff(self.times)
        dc = np.diff(self.centroid if self.shift is None else self.shift, axis=0)
        dA = np.diff(self.maps, axis=0)
        shape = np.einsum("kab,bc,kac->k", dA, f.second_moment, dA)
        return float(np.sum((f.mass * np.einsum("ka,ka->k", dc, dc) + shape) / (2.0 * dt)))

    @cached_property
    def agent_cost(self) -> float:
        """J from the agents' own motion, ``Σ_k Σ_i m_i |Δr_i,k|² / (2h_k)``: equal to
        :attr:`cost` by the energy identity (a check of the reduction)."""
        d = np.diff(self.positions, axis=0)
        dt = np.diff(self.times)
        return float(np.sum(np.einsum("kna,kna,n->k", d, d, self.formation.weights)
                            / (2.0 * dt)))

    @cached_property
    def _closest(self) -> tuple[float, float, tuple[int, int], int, float]:
        return closest_approach(self.positions, self.formation.start)

    @property
    def min_distance(self) -> float:
        """The smallest distance between two agents at any time (exact: agents move on
        straight segments between nodes)."""
        return self._closest[0]

    @property
    def min_distance_ratio(self) -> float:
        """The smallest ratio of a pair's distance at any time to its start distance;
        ``scale=(lo, hi)`` promises at least lo."""
        return self._closest[1]

    @property
    def closest_pair(self) -> tuple[tuple[int, int], float]:
        """``((i, j), t)``: the agents and the time of :attr:`min_distance`."""
        _, _, pair, k, s = self._closest
        return pair, float(self.times[k] + s * (self.times[k + 1] - self.times[k]))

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
        """Largest violation of each constraint and of the scale bounds, measured on the
        agent positions (see :func:`deformable_violations`)."""
        return deformable_violations(self)

    @property
    def max_violation(self) -> float:
        return max(self.violations.values(), default=0.0)

    def summary(self) -> dict[str, object]:
        """The plan's headline numbers as plain Python values."""
        s = self.solution
        sv = self.singular_values
        return {
            "agents": self.formation.n_agents, "steps": self.steps, "duration": self.duration,
            "transform": self.transform, "cost": self.cost,
            "scale": list(self.formation.scale), "min_sigma": float(sv[:, 1].min()),
            "max_sigma": float(sv[:, 0].max()), "min_distance": self.min_distance,
            "min_distance_ratio": self.min_distance_ratio, "goal_error": self.goal_error,
            "max_violation": self.max_violation, "solver": s.solver, "status": s.status.value,
            "iterations": s.iterations, "setup_time": s.setup_time, "solve_time": s.solve_time,
            "primal_residual": s.primal_residual(), "approximation": s.approximation,
            "convex_steps": None if self.scp is None else self.scp.iterations,
            "converged": None if self.scp is None else self.scp.converged,
        }

    def __repr__(self) -> str:
        return (f"DeformablePlan(transform={self.transform!r}, agents="
                f"{self.formation.n_agents}, steps={self.steps}, cost={self.cost:.6g}, "
                f"solver={self.solution.solver!r}, status={self.solution.status.value!r})")


@dataclass(frozen=True)
class _Fitted:
    """Centroid, map and heading fitted from agent positions at some times."""

    times: NDArray[np.float64]
    centroid: NDArray[np.float64]
    maps: NDArray[np.float64]

    @cached_property
    def heading(self) -> NDArray[np.float64]:
        c = lipman(self.maps)
        return np.asarray(np.arctan2(c[:, 1], c[:, 0]))


def _fit(plan: DeformablePlan, times: NDArray[np.float64]) -> _Fitted:
    f = plan.formation
    pts = plan.at(times)
    c = np.einsum("n,tna->ta", f.weights, pts) / f.mass
    maps = fit_map(f.family, f.offsets, pts - c[:, None, :], f.weights)
    return _Fitted(times, c, maps)


Check = Callable[[Constraint, DeformablePlan, _Fitted, _Fitted], float]


def _box(con: Constraint, plan: DeformablePlan, dense: _Fitted, nodes: _Fitted) -> float:
    assert isinstance(con, CentroidBox)
    c = dense.centroid[con.node_mask(dense.times)]
    lo, hi = np.asarray(con.lower), np.asarray(con.upper)
    return float(np.maximum(np.maximum(lo - c, c - hi), 0.0).max(initial=0.0))


def _rate_steps(con: Constraint, plan: DeformablePlan) -> NDArray[np.int64]:
    return np.flatnonzero(con.interval_mask(plan.times))


def _centroid_speed(con: Constraint, plan: DeformablePlan, dense: _Fitted,
                    nodes: _Fitted) -> float:
    assert isinstance(con, CentroidSpeed)
    steps = _rate_steps(con, plan)
    v = np.linalg.norm(np.diff(nodes.centroid, axis=0), axis=1) / np.diff(plan.times)
    return float(np.maximum(v[steps] - con.max, 0.0).max(initial=0.0))


def _agent_speed(con: Constraint, plan: DeformablePlan, dense: _Fitted,
                 nodes: _Fitted) -> float:
    assert isinstance(con, AgentSpeed)
    steps = _rate_steps(con, plan)
    speed = np.linalg.norm(plan.velocities[steps], axis=-1)
    return float(np.maximum(speed - con.max, 0.0).max(initial=0.0))


def _wrapped(angle: NDArray | float) -> NDArray:
    return np.asarray(np.abs(np.angle(np.exp(1j * np.asarray(angle)))))


def _waypoint(con: Constraint, plan: DeformablePlan, dense: _Fitted, nodes: _Fitted) -> float:
    assert isinstance(con, Waypoint)
    at = _fit(plan, np.array([con.time]))
    worst = 0.0
    if con.centroid is not None:
        worst = float(np.linalg.norm(at.centroid[0] - np.asarray(con.centroid)))
    if con.heading is not None:
        worst = max(worst, float(_wrapped(at.heading[0] - con.heading)))
    return worst


def _heading_range(con: Constraint, plan: DeformablePlan, dense: _Fitted,
                   nodes: _Fitted) -> float:
    assert isinstance(con, HeadingRange)
    th = dense.heading[con.node_mask(dense.times)]
    # Up to whole turns: how far the heading is from the arc [lower, upper].
    over = np.mod(th - con.lower, 2.0 * math.pi)
    width = con.upper - con.lower
    out = np.where(over <= width, 0.0, np.minimum(over - width, 2.0 * math.pi - over))
    return float(out.max(initial=0.0))


def _obstacle(con: Constraint, plan: DeformablePlan, dense: _Fitted, nodes: _Fitted
              ) -> float:
    assert isinstance(con, Obstacle)
    steps = np.flatnonzero(con.interval_mask(plan.times))
    if not steps.size:
        return 0.0
    pos = plan.positions
    seg = np.stack([pos[steps], pos[steps + 1]], axis=2).reshape(-1, 2, 2)
    gap = shapely.distance(shapely.linestrings(seg), shapely.Polygon(con.array))
    return float(max(0.0, con.clearance - float(np.min(gap))))


def _region(con: Constraint, plan: DeformablePlan, dense: _Fitted, nodes: _Fitted) -> float:
    assert isinstance(con, Region)
    pts = plan.at(dense.times[con.node_mask(dense.times)]).reshape(-1, 2)
    if not pts.size:
        return 0.0
    shape = shapely.Polygon(con.array)
    points = shapely.points(pts)
    outside = ~shapely.covers(shape, points)
    if not outside.any():
        return 0.0
    return float(np.max(shapely.distance(shape, points[outside])))


#: How each constraint class is checked on a plan's agent positions (the checks'
#: own reading of the classes :data:`formqp.qp.canon.CANON_METHODS` writes as rows for
#: these plans).
CHECKS: dict[type[Constraint], Check] = {
    CentroidBox: _box,
    CentroidSpeed: _centroid_speed,
    AgentSpeed: _agent_speed,
    Waypoint: _waypoint,
    HeadingRange: _heading_range,
    Obstacle: _obstacle,
    Region: _region,
}


def deformable_violations(plan: DeformablePlan, samples: int = 8) -> dict[str, float]:
    """Largest violation (>= 0, in the constraint's units) of each constraint, and of the
    scale bounds, from the agent positions.

    Positions, centroids and maps are checked at the nodes, ``samples`` points inside each
    interval and the windows' edges; rates on each interval (constant there). The scale:
    σ_max at the nodes (exact: it is convex and the map linear between nodes), σ_min at
    the dense points, and the exact smallest ratio of a pairwise distance to its start
    value against the lower bound.
    """
    times = plan.times
    h = float(times[1] - times[0])
    frac = (np.arange(samples) + 0.5) / samples
    edges = [t for con in plan.constraints if not isinstance(con, Waypoint)
             for t in con.window(plan.duration)]
    dense_t = np.unique(np.concatenate([times, (times[:-1, None] + h * frac).ravel(),
                                        np.clip(edges, 0.0, plan.duration)]))
    dense, nodes = _fit(plan, dense_t), _fit(plan, times)
    out: dict[str, float] = {}
    for con in plan.constraints:
        check = CHECKS.get(type(con))
        if check is None:
            raise FormqpError(f"{type(con).__name__}: no check for transform={plan.transform!r}")
        out[con.label()] = check(con, plan, dense, nodes)
    lo, hi = plan.formation.scale
    if lo > 0.0 or math.isfinite(hi):
        big = singular_values(nodes.maps)[:, 0]
        small = singular_values(dense.maps)[:, 1]
        out[scale_label(plan.formation.scale)] = float(max(
            0.0, big.max() - hi, lo - small.min(), lo - plan.min_distance_ratio))
    return out


def recover_deformable(qp: DeformableQP, solution: Solution,
                       constraints: tuple[Constraint, ...] | None = None,
                       scp: Any = None) -> DeformablePlan:
    """The :class:`DeformablePlan` of an accepted solution; failures are errors (as
    :func:`formqp.recovery.plan.recover`). ``constraints`` are the plan's when the QP's
    problem holds only some of them (the obstacle steps), ``scp`` how it was found."""
    accept(qp, solution)
    assert solution.x is not None
    problem = qp.problem
    formation = problem.formation
    assert isinstance(formation, DeformableFormation)
    centroid, maps = qp.unpack(solution.x)
    # The ends are the given poses, exactly.
    maps = maps.copy()
    maps[0], maps[-1] = np.eye(2), formation.goal_map
    return DeformablePlan(formation=formation, times=problem.times, centroid=centroid,
                          maps=maps, solution=solution,
                          constraints=problem.constraints if constraints is None
                          else constraints, shift=recovered_shift(qp, solution), scp=scp)
