r"""Assembly of plans whose formation may scale and shear (``transform="similarity"`` or
``"affine"``): a sparse convex QP in the centroid and the linear map at each node.

Every agent is ``r_i = c + A d_i`` with ``A = Σ_j x_j B_j`` (see
:mod:`formqp.model.transform`), so its position, and its velocity on an interval, is
*linear* in the unknowns. Each constraint class is read once, through
:data:`formqp.qp.canon.CANON_METHODS`, on :class:`DeformableQuantities`; a class the family
cannot read (:data:`REFUSED`, or without an entry) is an error naming why.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from ..errors import FormqpError, InfeasibleError
from ..model.constraints import Constraint, TurnRate
from ..model.problem import ReducedProblem
from ..model.transform import DeformableFormation, DeformableProblem
from .assembly import QP, IndexMap
from .canon import Quantities, read_constraints
from .rows import Lin, RowBuilder

__all__ = ["REFUSED", "DeformableIndex", "DeformableQP", "DeformableQuantities",
           "assemble_deformable", "scale_label"]


@dataclass(frozen=True)
class DeformableIndex(IndexMap):
    """Per node ``(c_x, c_y, x_1, …, x_n)`` (the map's coordinates in its family), then
    the auxiliaries (one per interior node for an affine upper scale bound).

    ``heading`` is empty: a map's heading is not an unknown of this QP.

    Attributes
    ----------
    maps : ndarray of int, shape (K+1, n)
    n : int
        Number of unknowns.
    auxiliary : ndarray of int
        Columns of the auxiliaries (in map units: they bound ‖(p, q)‖).
    """

    maps: NDArray[np.int64] = field(default_factory=lambda: np.zeros((0, 0), np.int64))
    n: int = 0
    auxiliary: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))

    @property
    def size(self) -> int:
        return self.n


@dataclass(frozen=True, eq=False)
class DeformableQP(QP):
    r"""A plan of a formation that may scale and shear, as a sparse convex QP with 2-D
    norm cones:

    .. math::

        \min_{z} \; \tfrac12 z^\top P z
        \quad \text{s.t.} \quad l \le A z \le u, \qquad
        \lVert G_j z + g_j \rVert_2 \le h_j^\top z + \eta_j, \quad j = 1, \dots, p,

    with :math:`z = (c_0, x_0, \dots, c_K, x_K, t_1, \dots)`, the map at node k
    :math:`A_k = \sum_j x_{kj} B_j` (similarity: :math:`B = (I, J)`, so
    :math:`x = (a, b)`; affine: the four entries), and

    .. math::

        \tfrac12 z^\top P z = \sum_{k=0}^{K-1} \frac{M \lVert c_{k+1} - c_k \rVert^2
        + \operatorname{tr}\!\big((A_{k+1} - A_k) D (A_{k+1} - A_k)^\top\big)}{2h},
        \qquad D = \textstyle\sum_i m_i d_i d_i^\top,

    exactly :math:`\tfrac12 \int \sum_i m_i |\dot r_i|^2 dt` for
    :math:`r_i = c + A d_i` with :math:`(c, A)` linear between nodes (for a similarity,
    :math:`\operatorname{tr}(\cdot) = I |z_{k+1} - z_k|^2`). With Lipman's split
    :math:`A = [[a, -b], [b, a]] + [[p, q], [q, -p]]` the scale bounds are, at every
    interior node,

    .. math::

        \lVert (a, b) \rVert \le \mathrm{hi} \;\text{(similarity)}, \qquad
        \lVert (p, q) \rVert \le t, \;\; \lVert (a, b) \rVert \le \mathrm{hi} - t
        \;\text{(affine: } \sigma_{\max} \le \mathrm{hi}\text{)},

    and, for each interval k and both its ends, with the slice heading
    :math:`\psi_k`,

    .. math::

        a \cos\psi_k + b \sin\psi_k \ge \mathrm{lo} \;\text{(similarity)}, \qquad
        \lVert (p, q) \rVert \le a \cos\psi_k + b \sin\psi_k - \mathrm{lo}
        \;\text{(affine)},

    which imply :math:`|z| \ge \mathrm{lo}` (resp. :math:`\sigma_{\min} \ge
    \mathrm{lo}`) at every instant of the interval: the ends lie in one convex set
    that holds the bound, and the map moves on the segment between them.
    """

    def _scaling(self, length: float | None) -> tuple[NDArray[np.float64],
                                                      NDArray[np.float64], float]:
        """The centroid relative to its start over L, the map relative to the identity
        over L / r_g (so that a map coordinate times the radius of gyration is a length)."""
        problem = self.problem
        assert isinstance(problem, DeformableProblem)
        f = problem.deformable
        index = self.index
        assert isinstance(index, DeformableIndex)
        gyration = float(np.sqrt(f.inertia / f.mass))
        if length is None:
            move = float(np.linalg.norm(f.goal_centroid - f.start_centroid))
            change = float(np.linalg.norm(f.goal_map - np.eye(2)))
            length = max(move, gyration * change, f.radius)
        length = length if length > 0.0 else 1.0
        offset = np.zeros(self.n)
        offset[index.centroid] = f.start_centroid
        offset[index.maps] = f.family.coordinates(np.eye(2))
        scale = np.full(self.n, length / gyration)
        scale[index.centroid] = length
        return offset, scale, length

    def unpack(self, z: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Centroid (K+1, 2) and maps (K+1, 2, 2) from a QP vector."""
        problem = self.problem
        assert isinstance(problem, DeformableProblem) and isinstance(self.index, DeformableIndex)
        return z[self.index.centroid], problem.deformable.family.maps(z[self.index.maps])


#: Why plans that scale and shear refuse a class that has a reading in CANON_METHODS.
REFUSED: dict[type[Constraint], str] = {
    TurnRate: "not supported with a formation that scales or shears: the turn rate of a "
              "scaling map, Im(ż / z), is not convex in the map; bound AgentSpeed instead "
              "(exact for these plans)",
}


class DeformableQuantities(Quantities):
    """The quantities of a plan that scales and shears, for :mod:`formqp.qp.canon`.

    The centroid and the map are linear between nodes, so the pose hull is the node
    values and rates are node differences (rate × h). The heading ``arg z`` of the map's
    similarity part ``z = a + ib`` is not linear in the unknowns, but a heading range of
    at most π is the wedge between two half-planes through 0 (convex, and z is linear
    between nodes), and a heading at a time is z on a ray. Every agent's velocity is
    linear in the unknowns: :class:`AgentSpeed` is one exact cone per agent and interval.
    """

    def __init__(self, problem: DeformableProblem, index: DeformableIndex) -> None:
        f = problem.deformable
        super().__init__(problem.times, 2, f.radius, True,
                         f"not read by this assembly with transform={f.transform!r} "
                         f"(obstacles and convex regions are planned by "
                         f"formqp.obstacles.deformable)", REFUSED)
        self.centroid = index.centroid
        self.maps = index.maps
        self.formation = f

    def pose_hull(self, axis: int, nodes: NDArray[np.int64],
                  steps: NDArray[np.int64]) -> list[Lin]:
        if axis == self.dim:
            raise FormqpError("the heading of a scaling map is not linear in it")
        return [Lin.of(self.centroid[nodes, axis])]

    def pose_at(self, axis: int, k: int, alpha: float) -> Lin:
        if axis == self.dim:
            raise FormqpError("the heading of a scaling map is not linear in it")
        return Lin.of([[self.centroid[k, axis], self.centroid[k + 1, axis]]],
                      [1.0 - alpha, alpha])

    def rates(self, steps: NDArray[np.int64]) -> tuple[list[Lin], Lin, float]:
        """Centroid velocities × h; the turn rate is not linear here (zero rows: its
        constraint is refused, :data:`REFUSED`)."""
        diff = [Lin.of(np.stack([col[steps], col[steps + 1]], axis=1), [-1.0, 1.0])
                for col in self.centroid.T]
        return diff, Lin.zero(steps.size), self.step

    def lipman_at(self, part: int, nodes: NDArray[np.int64],
                  weights: NDArray[np.float64] | float = 1.0) -> Lin:
        """Lipman's coordinate ``part`` (0..3: a, b, p, q) of the map at ``nodes``, times
        ``weights`` per node."""
        row = self.formation.family.lipman[part]
        w = np.broadcast_to(np.asarray(weights, float), nodes.shape)
        return Lin(self.maps[nodes].reshape(nodes.size, -1), w[:, None] * row[None, :])

    def direction(self, nodes: NDArray[np.int64], angle: float | NDArray[np.float64],
                  part: str, weights: NDArray[np.float64] | float = 1.0) -> Lin:
        """``Re(z e^{−i·angle})`` (part "re") or ``Im(z e^{−i·angle})`` (part "im") of
        the similarity part z = a + ib at ``nodes`` (angle scalar or per node)."""
        c, s = np.cos(angle), np.sin(angle)
        ca, sa = (c, s) if part == "re" else (-s, c)
        return (self.lipman_at(0, nodes, ca * np.asarray(weights))
                + self.lipman_at(1, nodes, sa * np.asarray(weights)))

    def heading_bounds(self, nodes: NDArray[np.int64], steps: NDArray[np.int64],
                       lower: float, upper: float) -> list[tuple[Lin, float, float]]:
        if not upper - lower <= math.pi:
            raise FormqpError(f"with transform={self.formation.transform!r} a heading range "
                              f"must be at most π wide (the maps whose heading lies in a "
                              f"wider range are not a convex set)")
        return [(self.direction(nodes, lower, "im"), 0.0, math.inf),
                (self.direction(nodes, upper, "im"), -math.inf, 0.0)]

    def heading_fixed(self, k: int, alpha: float, value: float
                      ) -> list[tuple[Lin, float, float]]:
        # The map's heading is the value (up to whole turns): z on the ray e^{i·value}.
        pair, weight = np.array([k, k + 1]), np.array([1.0 - alpha, alpha])
        return [(_one_row(self.direction(pair, value, "im", weight)), 0.0, 0.0),
                (_one_row(self.direction(pair, value, "re", weight)), 0.0, math.inf)]

    def agent_velocities(self, steps: NDArray[np.int64]) -> tuple[list[Lin], list[Lin], float]:
        """``r_i,k+1 − r_i,k = Δc + Σ_j Δx_j (B_j d_i)`` per axis for every agent and
        interval (agents fastest): exact, with no slack."""
        return [self._agent_steps(axis, steps) for axis in (0, 1)], \
            [Lin.zero(steps.size * self.formation.n_agents)], self.step

    def agent_positions(self, agents: NDArray[np.int64], nodes: NDArray[np.int64],
                        direction: NDArray[np.float64]) -> Lin:
        """``direction_r · r_{agents[r]}`` at ``nodes[r]``, row by row (direction (p, 2)):
        ``n · (c_k + Σ_j x_kj B_j d_i)``."""
        basis = self.formation.family.basis
        coef = np.einsum("jab,nb->naj", basis, self.formation.offsets)       # (N, 2, n)
        along = np.einsum("pa,paj->pj", direction, coef[agents])
        cols = np.concatenate([self.centroid[nodes], self.maps[nodes]], axis=1)
        return Lin(cols, np.concatenate([direction, along], axis=1))

    def _agent_steps(self, axis: int, steps: NDArray[np.int64]) -> Lin:
        basis = self.formation.family.basis
        coef = np.einsum("jb,nb->nj", basis[:, axis, :], self.formation.offsets)  # (N, n)
        N = coef.shape[0]
        c0 = np.repeat(self.centroid[steps, axis], N)
        c1 = np.repeat(self.centroid[steps + 1, axis], N)
        m0 = np.repeat(self.maps[steps], N, axis=0)
        m1 = np.repeat(self.maps[steps + 1], N, axis=0)
        cols = np.concatenate([c0[:, None], c1[:, None], m0, m1], axis=1)
        tiled = np.tile(coef, (steps.size, 1))
        ones = np.ones((cols.shape[0], 1))
        return Lin(cols, np.concatenate([-ones, ones, -tiled, tiled], axis=1))


def _one_row(expr: Lin) -> Lin:
    """The rows of ``expr`` summed into one."""
    return Lin(expr.cols.reshape(1, -1), expr.vals.reshape(1, -1))


def scale_label(scale: tuple[float, float]) -> str:
    return f"scale=({scale[0]:g}, {scale[1]:g})"


def _check_slices(problem: DeformableProblem) -> None:
    """The heading slices of a lower bound admit a plan only if consecutive slices meet
    inside the upper bound: ``lo <= hi cos(δ/2)`` for slices δ apart; with one interval,
    both ends must lie in its slice. An :class:`InfeasibleError` that says what to change."""
    f = problem.deformable
    lo, hi = f.scale
    K, theta = problem.steps, problem.heading_change
    if K == 1:
        half = math.cos(0.5 * theta)
        sv = _goal_sv(f)
        if half < lo or sv[0] * half - sv[1] < lo:  # start (scale 1) and goal in the slice
            raise InfeasibleError(
                f"{scale_label(f.scale)}: with one interval the map moves on one chord, and "
                f"turning {theta:.3g} rad takes it below the lower bound {lo:g}; use more "
                f"steps")
        return
    delta = abs(theta) / (K - 1)
    if lo <= hi * math.cos(0.5 * delta):
        return
    if lo >= hi:
        raise InfeasibleError(
            f"{scale_label(f.scale)}: a scale fixed at {lo:g} leaves no room to turn: between "
            f"nodes the map moves on a chord, whose middle is inside the circle |z| = {lo:g}; "
            f"turning {theta:.3g} rad needs a lower bound below the upper one, or "
            f"transform='rigid' (which turns on arcs)")
    need = 1 + math.ceil(abs(theta) / (2.0 * math.acos(lo / hi)))
    raise InfeasibleError(
        f"{scale_label(f.scale)}: the lower bound cannot hold while the formation turns "
        f"{theta:.3g} rad in {K} steps: between nodes the map moves on a chord, and heading "
        f"slices {delta:.3g} rad apart need lo <= hi cos({delta / 2:.3g}) = "
        f"{hi * math.cos(0.5 * delta):.6g}; use at least {need} steps or a lower bound "
        f"<= {hi * math.cos(0.5 * delta):.6g}")


def _goal_sv(f: DeformableFormation) -> tuple[float, float]:
    """``(‖(a, b)‖, ‖(p, q)‖)`` of the goal map."""
    a, b, p, q = f.family.lipman @ f.family.coordinates(f.goal_map)
    return float(math.hypot(a, b)), float(math.hypot(p, q))


def _scale_rows(problem: DeformableProblem, q: DeformableQuantities, out: RowBuilder,
                owner: int) -> None:
    """The rows and cones of ``scale=(lo, hi)`` (see :class:`DeformableQP`); an affine
    upper bound adds one auxiliary per interior node (``out.n`` grows)."""
    f = problem.deformable
    lo, hi = f.scale
    K = problem.steps
    inner = np.arange(1, K)
    if lo == hi:  # (1, 1): the map is the identity throughout (a turn was refused)
        _check_slices(problem)
        x0 = f.family.coordinates(np.eye(2))
        out.fix(q.maps[inner].ravel(), np.tile(x0, inner.size), owner)
        return
    if lo > 0.0:
        _check_slices(problem)
    affine = f.transform == "affine"
    if math.isfinite(hi) and inner.size:
        ab = [q.lipman_at(part, inner) for part in (0, 1)]
        limit = np.full(inner.size, hi)
        if affine:
            aux = Lin.of(out.n + np.arange(inner.size))
            out.n += inner.size
            out.norm_le([q.lipman_at(part, inner) for part in (2, 3)],
                        [(aux, np.zeros(inner.size))], owner)
            out.norm_le(ab, [(-aux, limit)], owner)
        else:
            out.norm_le(ab, [(Lin.zero(inner.size), limit)], owner)
    if lo > 0.0:
        psi = problem.slice_headings()
        for end in (0, 1):
            steps = np.arange(K)
            nodes = steps + end
            keep = (nodes > 0) & (nodes < K)
            nodes, steps = nodes[keep], steps[keep]
            if not nodes.size:
                continue
            re = q.direction(nodes, psi[steps], "re")
            if affine:
                out.norm_le([q.lipman_at(part, nodes) for part in (2, 3)],
                            [(re, np.full(nodes.size, -lo))], owner)
            else:
                out.bound(re, lo, math.inf, owner)


def _cost(problem: DeformableProblem, nv: int, K: int, n: int) -> tuple[
        sp.csc_matrix, sp.csc_matrix, NDArray[np.float64]]:
    """``(P, F, w)`` with ``P = Fᵀ diag(w) F``: F takes node differences of the centroid
    and of the map's coordinates along the eigenvectors of ``Q_jl = tr(B_j D B_lᵀ)``."""
    f = problem.deformable
    basis = f.family.basis
    Q = np.einsum("jab,bc,lac->jl", basis, f.second_moment, basis)
    lam, V = np.linalg.eigh(0.5 * (Q + Q.T))
    T = sp.block_diag([sp.identity(2), sp.csr_matrix(V.T)], format="csr")
    diff = sp.diags([-np.ones(K), np.ones(K)], [0, 1], shape=(K, K + 1), format="csr")
    F = sp.hstack([sp.kron(diff, T), sp.csr_matrix((K * nv, n - nv * (K + 1)))], format="csc")
    F.eliminate_zeros()
    w = np.tile(np.r_[f.mass, f.mass, np.maximum(lam, 0.0)] / problem.step, K)
    P = sp.csc_matrix(F.T @ sp.diags(w) @ F)
    P.eliminate_zeros()
    return P, F, w


#: Rows a caller adds after the constraints' (the obstacle steps): ``extra(q, out, labels)``
#: writes them into ``out`` (new unknowns through ``out.n``) and returns the linear cost
#: ``(columns, weights)`` of any it added (slack penalties).
Extra = Callable[["DeformableQuantities", RowBuilder, list[str]],
                 tuple[NDArray[np.int64], NDArray[np.float64]]]


def assemble_deformable(problem: ReducedProblem, extra: Extra | None = None) -> DeformableQP:
    """Build the :class:`DeformableQP` of a :class:`DeformableProblem` (vectorised), with
    the rows of ``extra`` (see :data:`Extra`) after the constraints'.

    Raises
    ------
    FormqpError
        A constraint class the family cannot read (see :data:`REFUSED`) or without a
        reading in :data:`formqp.qp.canon.CANON_METHODS`.
    InfeasibleError
        A lower scale bound whose heading slices cannot meet (too few steps for the
        turn; the message says how many).
    """
    assert isinstance(problem, DeformableProblem)
    f = problem.deformable
    K, nb = problem.steps, f.family.size
    nv = 2 + nb
    base = nv * np.arange(K + 1)
    centroid = base[:, None] + np.arange(2)
    maps = base[:, None] + 2 + np.arange(nb)
    n = nv * (K + 1)
    index = DeformableIndex(centroid=centroid, heading=np.zeros(0, np.int64), maps=maps)
    q = DeformableQuantities(problem, index)
    out = RowBuilder(n)
    labels = ["start pose", "goal pose"]
    out.fix(np.r_[centroid[0], maps[0]],
            np.r_[f.start_centroid, f.family.coordinates(np.eye(2))], 0)
    out.fix(np.r_[centroid[K], maps[K]],
            np.r_[f.goal_centroid, f.family.coordinates(f.goal_map)], 1)
    lo, hi = f.scale
    if lo > 0.0 or math.isfinite(hi):
        labels.append(scale_label(f.scale))
        _scale_rows(problem, q, out, len(labels) - 1)
    read_constraints(problem.constraints, q, out, labels)
    linear = (np.zeros(0, np.int64), np.zeros(0)) if extra is None else extra(q, out, labels)
    nodes_n, n = n, out.n
    mats = out.matrices(n)
    P, F, w = _cost(problem, nv, K, n)
    cost = np.zeros(n)
    np.add.at(cost, linear[0], linear[1])
    index = DeformableIndex(centroid=centroid, heading=np.zeros(0, np.int64), maps=maps, n=n,
                            auxiliary=np.arange(nodes_n, n))
    return DeformableQP(
        P=P, q=cost, A=mats["A"], l=mats["l"], u=mats["u"], G=mats["G"], g=mats["g"],
        H=mats["H"], eta=mats["eta"], row_owner=mats["row_owner"],
        cone_owner=mats["cone_owner"], labels=tuple(labels), index=index, problem=problem,
        cost_factor=F, cost_weights=w, row_unit=mats.get("row_unit"),
        cone_unit=mats.get("cone_unit"))
