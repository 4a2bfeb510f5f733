"""Assembly of the minimum-acceleration problem (``dynamics="acceleration"``).

The accelerations ``(c̈, θ̈)`` are constant on each interval, so c and θ are
piecewise quadratic with continuous velocities, and the node velocities are
unknowns beside the node poses. Every cost integral is then exact for the very
paths :class:`~formqp.recovery.trajectory.Trajectory` interpolates, and every
agent path ``c(t) + R(θ(t)) d_i`` is exactly rigid.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from ..errors import SolverError
from ..model.constraints import AgentAcceleration
from ..model.dynamics import AccelerationProblem
from .assembly import QP, IndexMap, balanced, relative_ends
from .canon import Quantities, read_constraints
from .rows import Lin, RowBuilder, fill_norms

__all__ = ["GAUSS_NODES", "GAUSS_WEIGHTS", "AccelerationIndex", "AccelerationQP",
           "SmoothQuantities", "assemble_acceleration"]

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
        fill_norms(z, idx.norms, self.G, self.g)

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
            quartic=self.quartic, objective_scale=sigma)
        return balanced(out), offset, scale


def _rate_scale(dp: AccelerationProblem) -> float:
    """W: the typical turn rate, so the cone auxiliaries are O(1) (a free heading may
    turn by a quarter turn and back, round obstacles, even without a heading change)."""
    T = dp.problem.duration
    free = math.pi / T if dp.free_heading else 0.0
    return float(max(abs(dp.problem.heading_change) / T, abs(dp.start_velocity[-1]),
                     abs(dp.goal_velocity[-1]), 1.0 / T, free))


def _square_cones(out: RowBuilder, x_cols: NDArray, x_vals: NDArray, s_cols: NDArray,
                  owner: int) -> None:
    """Rotated cones ``(Σ x_vals·z[x_cols])² <= z[s_cols]`` (one per row of x_cols)."""
    p = s_cols.size
    rows = [(x_cols, x_vals, np.zeros(p)), (s_cols, np.full(1, _R2), np.full(p, -0.5 * _R2))]
    out.add_cones(rows, (s_cols, np.full(1, _R2)), np.full(p, 0.5 * _R2), owner)


class SmoothQuantities(Quantities):
    """The quantities of a smooth plan: on each interval the pose is the quadratic
    Bézier curve with control points ``x_k``, ``x_k + (h/2) ẋ_k``, ``x_{k+1}`` (in whose
    hull it stays), the rates are linear (in the hull of their node values) and the
    accelerations constant, ``(ẋ_{k+1} − ẋ_k) / h``."""

    def __init__(self, dp: AccelerationProblem, idx: AccelerationIndex, rate_scale: float
                 ) -> None:
        f = dp.problem.formation
        super().__init__(dp.problem.times, int(idx.centroid.shape[1]), f.radius, dp.turns,
                         "not read by the smooth QP assembly (regions, corridors and "
                         "obstacles are planned by formqp.obstacles.smooth, through the "
                         "global mode's cells)")
        self.pos = [*idx.centroid.T, idx.heading]
        self.vel = [*idx.velocity.T, idx.rate]
        self.node_square = idx.node_square
        self.rate_scale = rate_scale

    def pose_hull(self, axis: int, nodes: NDArray[np.int64],
                  steps: NDArray[np.int64]) -> list[Lin]:
        pos, vel = self.pos[axis], self.vel[axis]
        return [Lin.of(pos[nodes]),
                Lin.of(np.stack([pos[steps], vel[steps]], axis=1), [1.0, 0.5 * self.step])]

    def pose_at(self, axis: int, k: int, alpha: float) -> Lin:
        # x(t) = x_k + τ ẋ_k + τ²/(2h) (ẋ_{k+1} − ẋ_k) with τ = t − t_k.
        tau, h = alpha * self.step, self.step
        return Lin.of([[self.pos[axis][k], self.vel[axis][k], self.vel[axis][k + 1]]],
                      [1.0, tau - tau**2 / (2.0 * h), tau**2 / (2.0 * h)])

    def rates(self, steps: NDArray[np.int64]) -> tuple[list[Lin], Lin, float]:
        nodes = _ends(steps)
        return [Lin.of(v[nodes]) for v in self.vel[:-1]], Lin.of(self.vel[-1][nodes]), 1.0

    def accelerations(self, steps: NDArray[np.int64]) -> tuple[list[Lin], Lin, float]:
        diff = [Lin.of(np.stack([v[steps], v[steps + 1]], axis=1), [-1.0, 1.0])
                for v in self.vel]
        return diff[:-1], diff[-1], self.step

    def turn_rate_squared(self, nodes: NDArray[np.int64]) -> Lin:
        # σ_k >= (θ̇_k / W)² (rotated cones of the assembler).
        return Lin.of(self.node_square[nodes], self.rate_scale**2)


def _ends(steps: NDArray) -> NDArray:
    """Nodes at either end of the given intervals."""
    return np.unique(np.concatenate([steps, steps + 1])).astype(np.int64)


def assemble_acceleration(dp: AccelerationProblem, feasibility: bool = False) -> AccelerationQP:
    """Build the :class:`AccelerationQP` of an :class:`AccelerationProblem` (vectorised).

    ``feasibility=True`` leaves out the θ̇⁴ term and its cones: the same feasible set
    (their auxiliaries are free otherwise), for telling an infeasible problem from a
    solver that stalled on the full one.
    """
    prob = dp.problem
    f, K, h = prob.formation, prob.steps, prob.step
    turns = dp.turns
    quartic = turns and not feasibility
    needs_nodes = turns and any(isinstance(c, AgentAcceleration) for c in prob.constraints)
    dim = int(f.offsets.shape[1])
    idx = AccelerationIndex.layout(K, quartic, needs_nodes, dim)
    W = _rate_scale(dp)
    out = RowBuilder(idx.n)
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

    read_constraints(prob.constraints, SmoothQuantities(dp, idx, W), out, labels)

    idx = replace(idx, n=out.n, norms=out.norm_columns())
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
        cost_factor=F, cost_weights=w, row_unit=mats["row_unit"], cone_unit=mats["cone_unit"],
        dynamics_problem=dp, rate_scale=W, quartic=quartic)
