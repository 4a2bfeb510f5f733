"""Assembly of the minimum-acceleration problem (``dynamics="acceleration"``).

The accelerations ``(c̈, θ̈)`` are constant on each interval, so c and θ are
piecewise quadratic with continuous velocities, and the node velocities are
unknowns beside the node poses. Every cost integral is then exact for the very
paths :class:`~formqp.recovery.trajectory.Trajectory` interpolates, and every
agent path ``c(t) + R(θ(t)) d_i`` is exactly rigid.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from ..errors import FormqpError, SolverError
from ..model.constraints import (
    AgentAcceleration,
    AgentSpeed,
    AngularAcceleration,
    CentroidAcceleration,
    CentroidBox,
    CentroidSpeed,
    HeadingRange,
    TurnRate,
    Waypoint,
)
from ..model.dynamics import AccelerationProblem
from .assembly import QP, IndexMap, balanced, relative_ends
from .rows import RowBuilder

__all__ = ["GAUSS_NODES", "GAUSS_WEIGHTS", "AccelerationIndex", "AccelerationQP",
           "assemble_acceleration"]

#: Three-point Gauss–Legendre rule on [0, 1]: exact for polynomials of degree <= 5, so
#: for the quartic ``θ̇(t)⁴`` of a turn rate that is linear on the interval.
GAUSS_NODES = 0.5 + np.array([-1.0, 0.0, 1.0]) * np.sqrt(0.15)
GAUSS_WEIGHTS = np.array([5.0, 8.0, 5.0]) / 18.0
_R2 = np.sqrt(0.5)


@dataclass(frozen=True)
class AccelerationIndex(IndexMap):
    """Where each unknown sits: per node ``(c, θ, ċ, θ̇)`` (c in R² or R³), then the
    auxiliary unknowns of the θ̇⁴ cones and of the 3-D norm cones.

    Attributes
    ----------
    velocity : ndarray of int, shape (K+1, 2) or (K+1, 3)
    rate : ndarray of int, shape (K+1,)
    square, fourth : ndarray of int, shape (K, 3)
        σ_kj >= (y_kj / W)² and ε_kj >= σ_kj² at the Gauss points of interval k
        (empty when the formation does not turn).
    node_square : ndarray of int, shape (K+1,)
        σ_k >= (θ̇_k / W)² at the nodes, for :class:`AgentAcceleration` (or empty).
    n : int
        Number of unknowns.
    norms : ndarray of int, shape (a, 2)
        ``(column, j)``: a 3-D norm ``|(x, y, z)| <= t`` is the pair of cones
        ``|(x, y)| <= s``, ``|(s, z)| <= t``; the auxiliary s in that column is bounded
        by cone j.
    """

    velocity: NDArray[np.int64]
    rate: NDArray[np.int64]
    square: NDArray[np.int64]
    fourth: NDArray[np.int64]
    node_square: NDArray[np.int64]
    n: int
    norms: NDArray[np.int64] = field(default_factory=lambda: np.zeros((0, 2), np.int64))

    @classmethod
    def layout(cls, steps: int, quartic: bool, node_square: bool,
               dim: int = 2) -> AccelerationIndex:
        block = 2 * dim + 2
        base = block * np.arange(steps + 1)
        nxt = block * (steps + 1)
        square = fourth = np.zeros((0, 3), dtype=np.int64)
        if quartic:
            square = nxt + np.arange(3 * steps).reshape(steps, 3)
            fourth = square + 3 * steps
            nxt += 6 * steps
        nodes = np.zeros(0, dtype=np.int64)
        if node_square:
            nodes = nxt + np.arange(steps + 1)
            nxt += steps + 1
        axes = np.arange(dim)
        return cls(centroid=base[:, None] + axes, heading=base + dim,
                   velocity=base[:, None] + dim + 1 + axes, rate=base + 2 * dim + 1,
                   square=square, fourth=fourth, node_square=nodes, n=nxt)

    @property
    def size(self) -> int:
        return self.n


@dataclass(frozen=True, eq=False)
class AccelerationQP(QP):
    r"""The minimum-acceleration problem as a sparse convex QP with 3-D second-order cones.

    .. math::

        \min_{z} \; \tfrac12 z^\top P z + q^\top z
        \quad \text{s.t.} \quad l \le A z \le u, \qquad
        \lVert G_j z + g_j \rVert_2 \le h_j^\top z + \eta_j, \quad j = 1, \dots, p,

    with per node :math:`(c_k, \theta_k, v_k, \omega_k)` (pose and velocity), and the
    accelerations :math:`a_k = (v_{k+1} - v_k)/h`, :math:`\alpha_k = (\omega_{k+1} -
    \omega_k)/h` constant on :math:`[t_k, t_{k+1}]`. The rows hold the start and goal
    poses and rates and the dynamics
    :math:`c_{k+1} - c_k = \tfrac h2 (v_k + v_{k+1})`,
    :math:`\theta_{k+1} - \theta_k = \tfrac h2 (\omega_k + \omega_{k+1})`. The cost is

    .. math::

        \tfrac12 z^\top P z = \sum_k \frac{M \lVert v_{k+1} - v_k \rVert^2
        + I (\omega_{k+1} - \omega_k)^2}{2h}, \qquad
        q^\top z = \sum_k \sum_{j=1}^{3} \tfrac12 I h w_j W^4 \varepsilon_{kj},

    and the rotated cones
    :math:`(y_{kj}/W)^2 \le \sigma_{kj}`, :math:`\sigma_{kj}^2 \le \varepsilon_{kj}`
    (each written as :math:`\lVert (x, (s - \tfrac12)/\sqrt2) \rVert \le (s + \tfrac12)
    /\sqrt2`), with :math:`y_{kj} = (1 - s_j)\omega_k + s_j \omega_{k+1}` the turn
    rate at the Gauss point :math:`s_j` of weight :math:`w_j`, and W a rate scale.
    The three-point Gauss rule integrates the quartic :math:`\dot\theta^4` exactly,
    so the optimum is exactly :math:`\tfrac12 \int M |\ddot c|^2 + I(\ddot\theta^2 +
    \dot\theta^4)\,dt` of the recovered piecewise-quadratic path. Without rotation
    (``quartic`` False) the heading is pinned at 0 and there are no rotated cones:
    a QP whose only cones are the speed and acceleration limits.

    Attributes
    ----------
    dynamics_problem : AccelerationProblem
    rate_scale : float
        W (rad/s).
    quartic : bool
        Whether the θ̇⁴ cones are present; they have no polygon form, so backends
        without cones (OSQP) cannot solve such a problem.
    """

    dynamics_problem: AccelerationProblem | None = None
    rate_scale: float = 1.0
    quartic: bool = False

    def polyhedral(self, sides: int = 64) -> tuple[
            sp.csc_matrix, NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
        """As :meth:`QP.polyhedral`; the θ̇⁴ cones have no such form (an error)."""
        if self.quartic:
            raise SolverError(
                "dynamics='acceleration' with a turning formation needs a backend with "
                "second-order cones (clarabel, or cvxpy with a conic solver): the θ̇⁴ "
                "terms are rotated cones with no polygon form")
        return super().polyhedral(sides)

    def complete(self, z: NDArray[np.float64]) -> None:
        """Set the auxiliaries of ``z`` (poses and rates given) to their tight values."""
        idx = self.index
        assert isinstance(idx, AccelerationIndex)
        W, rate = self.rate_scale, z[idx.rate]
        if idx.square.size:
            y = ((1.0 - GAUSS_NODES) * rate[:-1, None] + GAUSS_NODES * rate[1:, None]) / W
            z[idx.square] = y**2
            z[idx.fourth] = y**4
        if idx.node_square.size:
            z[idx.node_square] = (rate / W) ** 2
        if idx.norms.size:
            z[idx.norms[:, 0]] = 0.0
            inner = (self.G @ z + self.g).reshape(-1, 2)
            z[idx.norms[:, 0]] = np.linalg.norm(inner[idx.norms[:, 1]], axis=1)

    def velocities(self, z: NDArray[np.float64]) -> tuple[NDArray[np.float64],
                                                          NDArray[np.float64]]:
        """Centroid velocity (K+1, 2) and turn rate (K+1,) at the nodes."""
        assert isinstance(self.index, AccelerationIndex)
        return z[self.index.velocity], z[self.index.rate]

    def scaled(self, lifted: bool = True, length: float | None = None) -> tuple[
            QP, NDArray[np.float64], NDArray[np.float64]]:
        """As :meth:`QP.scaled`: lengths in L, headings in L / r_g, rates divided by
        t_f as well, the cone auxiliaries already O(1), and the cost in units of
        M L² / t_f³; ``lifted=False`` leaves out the cost factor, ``length`` fixes L."""
        assert isinstance(self.index, AccelerationIndex)
        prob = self.problem
        f, T = prob.formation, prob.duration
        gyration = float(np.sqrt(f.inertia / f.mass))
        if length is None:
            move = float(np.linalg.norm(f.goal_centroid - f.start_centroid))
            length = max(move, gyration * abs(prob.heading_change), f.radius)
        length = length if length > 0.0 else 1.0
        turn = length / gyration if gyration > 0.0 else 1.0
        idx = self.index
        offset = np.zeros(self.n)
        offset[idx.centroid] = f.start_centroid
        scale = np.ones(self.n)
        scale[idx.centroid] = length
        scale[idx.heading] = turn
        scale[idx.velocity] = length / T
        scale[idx.rate] = turn / T
        scale[idx.norms[:, 0]] = length / T
        sigma = T**3 / (f.mass * length**2)

        def columns(M: sp.csc_matrix) -> sp.csc_matrix:
            out = sp.csc_matrix(M, copy=True)
            out.data *= np.repeat(scale, np.diff(out.indptr))
            return out

        P = columns(self.P)
        P.data *= sigma * scale[P.indices]
        factor = self.cost_factor if lifted else None
        weights = self.cost_weights if lifted else None
        if factor is not None and weights is not None:
            factor = columns(factor)
            r = np.maximum(abs(factor).max(axis=1).toarray().ravel(), np.finfo(float).tiny)
            factor = sp.csc_matrix(sp.diags(1.0 / r) @ factor)
            weights = sigma * weights * r**2
        shift = self.A @ offset
        lower, upper = self.l - shift, self.u - shift
        relative_ends(self, lower, upper)
        out = AccelerationQP(
            P=P, q=sigma * scale * (self.P @ offset + self.q), A=columns(self.A),
            l=lower, u=upper, G=columns(self.G), g=self.G @ offset + self.g,
            H=columns(self.H), eta=self.H @ offset + self.eta, row_owner=self.row_owner,
            cone_owner=self.cone_owner, labels=self.labels, index=self.index,
            problem=self.problem, cost_factor=factor, cost_weights=weights,
            row_unit=self.row_unit, cone_unit=self.cone_unit,
            dynamics_problem=self.dynamics_problem, rate_scale=self.rate_scale,
            quartic=self.quartic)
        return balanced(out), offset, scale


def _rate_scale(dp: AccelerationProblem) -> float:
    """W: the typical turn rate, so the cone auxiliaries are O(1)."""
    T = dp.problem.duration
    return float(max(abs(dp.problem.heading_change) / T, abs(dp.start_velocity[-1]),
                     abs(dp.goal_velocity[-1]), 1.0 / T))


def _square_cones(out: RowBuilder, x_cols: NDArray, x_vals: NDArray, s_cols: NDArray,
                  owner: int) -> None:
    """Rotated cones ``(Σ x_vals·z[x_cols])² <= z[s_cols]`` (one per row of x_cols)."""
    p = s_cols.size
    rows = [(x_cols, x_vals, np.zeros(p)), (s_cols, np.full(1, _R2), np.full(p, -0.5 * _R2))]
    out.add_cones(rows, (s_cols, np.full(1, _R2)), np.full(p, 0.5 * _R2), owner)


class _Columns:
    """Hands out auxiliary columns after the fixed layout and records the 3-D norms."""

    def __init__(self, start: int) -> None:
        self.next = start
        self.norms: list[NDArray[np.int64]] = [np.zeros((0, 2), np.int64)]

    def norm_cones(self, out: RowBuilder, rows: list[tuple[NDArray, NDArray, NDArray]],
                   bounds: list[tuple[tuple[NDArray, NDArray], NDArray]], owner: int) -> None:
        """``|rows| <= h·z + η`` for each ``(h, η)`` of ``bounds``, with 2 or 3 rows;
        three become nested 2-D cones, ``|(x, y)| <= s`` once and ``|(s, z)| <= h·z + η``
        per bound (exact)."""
        if len(rows) == 2:
            for h, eta in bounds:
                out.add_cones(rows, h, eta, owner)
            return
        p = bounds[0][1].size
        aux = self.next + np.arange(p)
        self.next += p
        self.norms.append(np.stack([aux, out.p + np.arange(p)], axis=1))
        out.add_cones(rows[:2], (aux[:, None], np.ones(1)), np.zeros(p), owner)
        for h, eta in bounds:
            out.add_cones([(aux[:, None], np.ones(1), np.zeros(p)), rows[2]], h, eta, owner)


def _ends(steps: NDArray) -> NDArray:
    """Nodes at either end of the given intervals."""
    return np.unique(np.concatenate([steps, steps + 1])).astype(np.int64)


def _pose_rows(out: RowBuilder, con: CentroidBox | HeadingRange, idx: AccelerationIndex,
               times: NDArray, h: float, owner: int) -> None:
    """Bounds at the nodes in the window and at the middle Bézier control points
    ``x_k + (h/2) ẋ_k`` of the intervals between two such nodes: a quadratic stays in
    the hull of its control points, so the bound then holds at every instant."""
    bound = con.node_mask(times)
    nodes = np.flatnonzero(bound)
    inner = np.flatnonzero(bound[:-1] & bound[1:])
    if isinstance(con, CentroidBox):
        axes = [(idx.centroid[:, a], idx.velocity[:, a], con.lower[a], con.upper[a])
                for a in range(len(con.lower))]
    else:
        axes = [(idx.heading, idx.rate, con.lower, con.upper)]
    for pos, vel, lo, hi in axes:
        if not (np.isfinite(lo) or np.isfinite(hi)):
            continue
        out.add(pos[nodes, None], np.ones(1), np.full(nodes.size, lo), np.full(nodes.size, hi),
                owner)
        out.add(np.stack([pos[inner], vel[inner]], axis=1), np.array([1.0, 0.5 * h]),
                np.full(inner.size, lo), np.full(inner.size, hi), owner)


def _waypoint_rows(out: RowBuilder, con: Waypoint, idx: AccelerationIndex, times: NDArray,
                   h: float, owner: int) -> None:
    """``x(t) = x_k + τ ẋ_k + τ²/(2h) (ẋ_{k+1} − ẋ_k)`` with τ = t − t_k: linear rows."""
    if not 0.0 <= con.time <= float(times[-1]):
        raise FormqpError(f"{con.label()}: time {con.time} is outside [0, {times[-1]}]")
    k, alpha = con.bracket(times)
    tau = alpha * h
    coef = np.array([1.0, tau - tau**2 / (2.0 * h), tau**2 / (2.0 * h)])
    targets = []
    if con.centroid is not None:
        targets += [(idx.centroid[:, a], idx.velocity[:, a], value)
                    for a, value in enumerate(con.centroid)]
    if con.heading is not None:
        targets.append((idx.heading, idx.rate, con.heading))
    for pos, vel, value in targets:
        out.add(np.array([[pos[k], vel[k], vel[k + 1]]]), coef, np.array([value]),
                np.array([value]), owner)


def _rate_limits(out: RowBuilder, cols: _Columns, con: object, idx: AccelerationIndex,
                 times: NDArray, h: float, rho: float, owner: int, turns: bool,
                 W: float) -> None:
    """Speed and acceleration limits. Velocities are linear on each interval, so a
    convex bound on them holds on the interval iff it holds at both ends."""
    assert isinstance(con, TurnRate | CentroidSpeed | AgentSpeed | CentroidAcceleration
                      | AngularAcceleration | AgentAcceleration)
    steps = np.flatnonzero(con.interval_mask(times))
    nodes = _ends(steps)
    zero = np.zeros(nodes.size)
    if isinstance(con, TurnRate):
        out.add(idx.rate[nodes, None], np.ones(1), np.full(nodes.size, -con.max),
                np.full(nodes.size, con.max), owner)
    elif isinstance(con, CentroidSpeed | AgentSpeed):
        dim = idx.velocity.shape[1]
        g = [(idx.velocity[nodes, a, None], np.ones(1), zero) for a in range(dim)]
        signs = (1.0, -1.0) if isinstance(con, AgentSpeed) and turns else (0.0,)
        # |ċ| <= max ∓ ρ θ̇ at each node: |ċ| + ρ|θ̇| <= max.
        cols.norm_cones(out, g, [((idx.rate[nodes, None], np.full(1, sign * rho)),
                                  np.full(nodes.size, con.max)) for sign in signs], owner)
    elif isinstance(con, AngularAcceleration):
        out.add(np.stack([idx.rate[steps], idx.rate[steps + 1]], axis=1), np.array([-1.0, 1.0]),
                np.full(steps.size, -con.max * h), np.full(steps.size, con.max * h), owner)
    else:
        dv = [(np.stack([idx.velocity[steps, a], idx.velocity[steps + 1, a]], axis=1),
               np.array([-1.0, 1.0]), np.zeros(steps.size))
              for a in range(idx.velocity.shape[1])]
        bound = np.full(steps.size, con.max * h)
        if isinstance(con, CentroidAcceleration) or not turns:
            cols.norm_cones(out, dv, [((idx.rate[steps, None], np.zeros(1)), bound)], owner)
            return
        # |Δv| <= a h ∓ ρ Δω − ρ h W² σ_j at both ends j of each interval.
        bounds = [((np.stack([idx.rate[steps], idx.rate[steps + 1], idx.node_square[end]],
                             axis=1), np.array([sign * rho, -sign * rho, -rho * h * W**2])),
                   bound) for end in (steps, steps + 1) for sign in (1.0, -1.0)]
        cols.norm_cones(out, dv, bounds, owner)


def assemble_acceleration(dp: AccelerationProblem, feasibility: bool = False) -> AccelerationQP:
    """Build the :class:`AccelerationQP` of an :class:`AccelerationProblem` (vectorised).

    ``feasibility=True`` leaves out the θ̇⁴ term and its cones: the same feasible set
    (their auxiliaries are free otherwise), for telling an infeasible problem from a
    solver that stalled on the full one.
    """
    prob = dp.problem
    f, times, K, h = prob.formation, prob.times, prob.steps, prob.step
    turns = dp.turns
    quartic = turns and not feasibility
    needs_nodes = turns and any(isinstance(c, AgentAcceleration) for c in prob.constraints)
    dim = int(f.offsets.shape[1])
    idx = AccelerationIndex.layout(K, quartic, needs_nodes, dim)
    cols = _Columns(idx.n)
    W = _rate_scale(dp)
    out = RowBuilder()
    labels = ["start pose", "goal pose", "dynamics (piecewise-constant acceleration)"]
    ends = [(0, f.start_centroid, 0.0, dp.start_velocity, 0),
            (K, f.goal_centroid, prob.heading_change, dp.goal_velocity, 1)]
    for node, c, th, vel, owner in ends:
        out.fix(np.r_[idx.centroid[node], idx.heading[node], idx.velocity[node], idx.rate[node]],
                np.r_[c, th, vel], owner)
    k = np.arange(K)
    axes = [(idx.centroid[:, a], idx.velocity[:, a]) for a in range(dim)]
    if turns:
        # A held heading has every node fixed: its dynamics rows would be redundant
        # (a singular KKT system that hides infeasibility).
        axes.append((idx.heading, idx.rate))
    for pos, speed in axes:
        out.add(np.stack([pos[k + 1], pos[k], speed[k], speed[k + 1]], axis=1),
                np.array([1.0, -1.0, -0.5 * h, -0.5 * h]), np.zeros(K), np.zeros(K), 2)
    if not turns:
        labels.append("heading held (the formation does not turn)")
        inner = np.arange(1, K)
        out.fix(np.r_[idx.heading[inner], idx.rate[inner]], np.zeros(2 * inner.size), 3)
    else:
        labels.append("θ̇⁴ epigraph (rotated cones)")
        owner = len(labels) - 1
        rates = np.stack([idx.rate[k], idx.rate[k + 1]], axis=1)
        for j, s in enumerate(GAUSS_NODES if quartic else ()):
            _square_cones(out, rates, np.array([1.0 - s, s]) / W, idx.square[:, j], owner)
            _square_cones(out, idx.square[:, j, None], np.ones(1), idx.fourth[:, j], owner)
        if needs_nodes:
            _square_cones(out, idx.rate[:, None], np.full(1, 1.0 / W), idx.node_square, owner)

    for con in prob.constraints:
        owner = len(labels)
        labels.append(con.label())
        if isinstance(con, CentroidBox | HeadingRange):
            _pose_rows(out, con, idx, times, h, owner)
        elif isinstance(con, Waypoint):
            _waypoint_rows(out, con, idx, times, h, owner)
        elif isinstance(con, TurnRate | CentroidSpeed | AgentSpeed | CentroidAcceleration
                        | AngularAcceleration | AgentAcceleration):
            _rate_limits(out, cols, con, idx, times, h, f.radius, owner, turns, W)
        else:
            raise FormqpError(f"{type(con).__name__}: not supported with "
                              f"dynamics='acceleration' (regions, corridors and obstacles "
                              f"are planned with the paper's velocity dynamics only)")

    idx = replace(idx, n=cols.next, norms=np.concatenate(cols.norms))
    n = idx.size
    mats = out.matrices(n)
    # P = Fᵀ diag(w) F with F the velocity differences per interval.
    vel_cols = np.concatenate([idx.velocity, idx.rate[:, None]], axis=1)   # (K+1, dim + 1)
    m = (dim + 1) * K
    rows = np.arange(m)
    F = sp.csc_matrix((np.r_[-np.ones(m), np.ones(m)],
                       (np.r_[rows, rows], np.r_[vel_cols[:-1].ravel(), vel_cols[1:].ravel()])),
                      shape=(m, n))
    w = np.tile(np.r_[np.full(dim, f.mass), f.inertia] / h, K)
    P = sp.csc_matrix(F.T @ sp.diags(w) @ F)
    q = np.zeros(n)
    if quartic:
        q[idx.fourth] = 0.5 * f.inertia * h * W**4 * GAUSS_WEIGHTS
    return AccelerationQP(
        P=P, q=q, A=mats["A"], l=mats["l"], u=mats["u"], G=mats["G"], g=mats["g"],
        H=mats["H"], eta=mats["eta"], row_owner=mats["row_owner"],
        cone_owner=mats["cone_owner"], labels=tuple(labels), index=idx, problem=prob,
        cost_factor=F, cost_weights=w, dynamics_problem=dp, rate_scale=W, quartic=quartic)
