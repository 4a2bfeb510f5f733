r"""Assembly of plans whose formation may scale and shear (``transform="similarity"`` or
``"affine"``): a sparse convex QP in the centroid and the linear map at each node.

Every agent is ``r_i = c + A d_i`` with ``A = Σ_j x_j B_j`` (see
:mod:`formqp.model.transform`), so its position, and its velocity on an interval, is
*linear* in the unknowns. Each constraint class is read once, through
:data:`DEFORMABLE_METHODS`; a class without an entry is an error naming why.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from ..errors import FormqpError, InfeasibleError
from ..model.constraints import (
    AgentSpeed,
    CentroidBox,
    CentroidSpeed,
    Constraint,
    HeadingRange,
    TurnRate,
    Waypoint,
)
from ..model.problem import ReducedProblem
from ..model.transform import DeformableFormation, DeformableProblem
from .assembly import QP, IndexMap
from .rows import RowBuilder

__all__ = ["DEFORMABLE_METHODS", "DeformableIndex", "DeformableQP", "Reading",
           "assemble_deformable"]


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


Expr = tuple[NDArray[np.int64], NDArray[np.float64]]


class Terms:
    """The quantities the readings write rows on, as ``(cols (p, a), vals (p, a))``
    expressions of the unknowns.

    Attributes
    ----------
    times : ndarray, shape (K+1,)
    step : float
    centroid : ndarray of int, shape (K+1, 2)
    maps : ndarray of int, shape (K+1, n)
    formation : DeformableFormation
    transform : str
    """

    def __init__(self, problem: DeformableProblem, index: DeformableIndex) -> None:
        self.times = problem.times
        self.step = problem.step
        self.centroid = index.centroid
        self.maps = index.maps
        self.formation = problem.deformable
        self.transform = self.formation.transform

    def centroid_at(self, axis: int, nodes: NDArray[np.int64]) -> Expr:
        return self.centroid[nodes, axis][:, None], np.ones((nodes.size, 1))

    def lipman_at(self, part: int, nodes: NDArray[np.int64], weights: NDArray | None = None
                  ) -> Expr:
        """Lipman's coordinate ``part`` (0..3: a, b, p, q) of the map at ``nodes``, times
        ``weights`` per node."""
        row = self.formation.family.lipman[part]
        vals = np.tile(row, (nodes.size, 1))
        if weights is not None:
            vals = vals * np.asarray(weights)[:, None]
        return self.maps[nodes], vals

    def centroid_step(self, axis: int, steps: NDArray[np.int64]) -> Expr:
        """``c_{k+1} − c_k`` along ``axis``: h times the centroid velocity on interval k."""
        cols = np.stack([self.centroid[steps, axis], self.centroid[steps + 1, axis]], axis=1)
        return cols, np.tile([-1.0, 1.0], (steps.size, 1))

    def agent_steps(self, axis: int, steps: NDArray[np.int64]) -> Expr:
        """``r_i,k+1 − r_i,k`` along ``axis`` for every agent and interval, agents fastest:
        ``Δc + Σ_j Δx_j (B_j d_i)``."""
        basis = self.formation.family.basis
        coef = np.einsum("jb,nb->nj", basis[:, axis, :], self.formation.offsets)  # (N, n)
        N = coef.shape[0]
        c0 = np.repeat(self.centroid[steps, axis], N)
        c1 = np.repeat(self.centroid[steps + 1, axis], N)
        m0 = np.repeat(self.maps[steps], N, axis=0)
        m1 = np.repeat(self.maps[steps + 1], N, axis=0)
        cols = np.concatenate([c0[:, None], c1[:, None], m0, m1], axis=1)
        tiled = np.tile(coef, (steps.size, 1))
        vals = np.concatenate([-np.ones((cols.shape[0], 1)), np.ones((cols.shape[0], 1)),
                               -tiled, tiled], axis=1)
        return cols, vals


Held = tuple[NDArray[np.int64], NDArray[np.int64]]


@dataclass(frozen=True)
class Reading:
    """How one constraint class becomes rows of a :class:`DeformableQP`.

    Attributes
    ----------
    rows : callable
        ``rows(con, held, terms, out, owner)`` writes the rows into ``out``.
    window : {"pose", "rate", "instant"}
        ``"pose"``: a bound at every instant of the window, imposed on the nodes of every
        interval it overlaps (the quantity is linear between nodes); ``"rate"``: on every
        interval it overlaps; ``"instant"``: at the constraint's own time. ``held`` is
        ``(nodes, intervals)`` of that reading.
    units : str
        What the rows bound, in the user's units.
    """

    rows: Callable[[Constraint, Held, Terms, RowBuilder, int], None]
    window: str
    units: str


def _held(con: Constraint, window: str, times: NDArray[np.float64]) -> Held:
    if window == "instant":
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    steps = np.flatnonzero(con.interval_mask(times))
    nodes = np.flatnonzero(con.bound_nodes(times)) if window == "pose" else steps
    return nodes, steps


def _zero_h(cols: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """A cone's right-hand side without unknowns (one column with coefficient 0)."""
    return cols[:, :1], np.zeros((cols.shape[0], 1))


def _centroid_box(con: Constraint, held: Held, q: Terms, out: RowBuilder, owner: int) -> None:
    assert isinstance(con, CentroidBox)
    nodes = held[0]
    for axis, (lo, hi) in enumerate(zip(con.lower, con.upper, strict=True)):
        if np.isfinite(lo) or np.isfinite(hi):
            cols, vals = q.centroid_at(axis, nodes)
            out.add(cols, vals, np.full(nodes.size, lo), np.full(nodes.size, hi), owner)


def _centroid_speed(con: Constraint, held: Held, q: Terms, out: RowBuilder,
                    owner: int) -> None:
    assert isinstance(con, CentroidSpeed)
    steps = held[1]
    g = [(*q.centroid_step(axis, steps), np.zeros(steps.size)) for axis in (0, 1)]
    out.add_cones(g, _zero_h(g[0][0]), np.full(steps.size, con.max * q.step), owner)


def _agent_speed(con: Constraint, held: Held, q: Terms, out: RowBuilder, owner: int) -> None:
    # Exact: every agent moves at constant velocity on an interval, one cone each.
    assert isinstance(con, AgentSpeed)
    steps = q.agent_steps(0, held[1]), q.agent_steps(1, held[1])
    p = steps[0][0].shape[0]
    g = [(cols, vals, np.zeros(p)) for cols, vals in steps]
    out.add_cones(g, _zero_h(steps[0][0]), np.full(p, con.max * q.step), owner)


def _direction(q: Terms, nodes: NDArray[np.int64], angle: float, part: str) -> Expr:
    """``Re(z e^{−i·angle})`` (part "re") or ``Im(z e^{−i·angle})`` (part "im") of the
    map's similarity part z = a + ib at ``nodes``."""
    c, s = math.cos(angle), math.sin(angle)
    ca, sa = (c, s) if part == "re" else (-s, c)
    cols_a, vals_a = q.lipman_at(0, nodes, np.full(nodes.size, ca))
    cols_b, vals_b = q.lipman_at(1, nodes, np.full(nodes.size, sa))
    return np.concatenate([cols_a, cols_b], axis=1), np.concatenate([vals_a, vals_b], axis=1)


def _waypoint(con: Constraint, held: Held, q: Terms, out: RowBuilder, owner: int) -> None:
    assert isinstance(con, Waypoint)
    duration = float(q.times[-1])
    if not 0.0 <= con.time <= duration:
        raise FormqpError(f"{con.label()}: time {con.time} is outside [0, {duration}]")
    k, alpha = con.bracket(q.times)
    pair = np.array([k, k + 1])
    weight = np.array([1.0 - alpha, alpha])
    for axis, value in enumerate(con.centroid or ()):
        cols, vals = q.centroid_at(axis, pair)
        out.add(cols.reshape(1, -1), (vals[:, 0] * weight)[None], np.array([value]),
                np.array([value]), owner)
    if con.heading is not None:
        # The map's heading is θ (up to whole turns): z on the ray e^{iθ}, two rows.
        for part, lo, hi in (("im", 0.0, 0.0), ("re", 0.0, math.inf)):
            cols, vals = _direction(q, pair, con.heading, part)
            out.add(cols.reshape(1, -1), (vals * weight[:, None]).reshape(1, -1),
                    np.array([lo]), np.array([hi]), owner)


def _heading_range(con: Constraint, held: Held, q: Terms, out: RowBuilder,
                   owner: int) -> None:
    # arg z in [lower, upper] up to whole turns is the wedge between two half-planes
    # through 0: convex for a range of at most π, and z is linear between nodes.
    assert isinstance(con, HeadingRange)
    if not con.upper - con.lower <= math.pi:
        raise FormqpError(f"{con.label()}: with transform={q.transform!r} a heading range "
                          f"must be at most π wide (the maps whose heading lies in a wider "
                          f"range are not a convex set)")
    nodes = held[0]
    for angle, lo, hi in ((con.lower, 0.0, math.inf), (con.upper, -math.inf, 0.0)):
        cols, vals = _direction(q, nodes, angle, "im")
        out.add(cols, vals, np.full(nodes.size, lo), np.full(nodes.size, hi), owner)


#: The one reading of each constraint class for plans that scale and shear (as cvxpy's
#: ``CANON_METHODS``). Missing on purpose: TurnRate (the turn rate of a map,
#: ``Im(ż / z)``, is not convex in it) and the limits of smooth plans.
DEFORMABLE_METHODS: dict[type[Constraint], Reading] = {
    CentroidBox: Reading(_centroid_box, "pose", "length"),
    CentroidSpeed: Reading(_centroid_speed, "rate", "length/s"),
    AgentSpeed: Reading(_agent_speed, "rate", "length/s"),
    Waypoint: Reading(_waypoint, "instant", "length, rad (up to whole turns)"),
    HeadingRange: Reading(_heading_range, "pose", "rad (up to whole turns)"),
}

_WHY_NOT: dict[type[Constraint], str] = {
    TurnRate: "the turn rate of a scaling map, Im(ż / z), is not convex in the map; "
              "bound AgentSpeed instead (exact for these plans)",
}


def _refusal(con: Constraint, transform: str) -> str:
    name = type(con).__name__
    why = _WHY_NOT.get(type(con))
    if why is None:
        why = (f"plans with transform={transform!r} have no reading of it (they take "
               f"{', '.join(c.__name__ for c in DEFORMABLE_METHODS)})")
    return f"{name}: not supported with transform={transform!r}: {why}"


def read_constraints(problem: DeformableProblem, q: Terms, out: RowBuilder,
                     labels: list[str]) -> None:
    """Write each constraint's rows into ``out``, owned by a new entry of ``labels``; a
    class without an entry in :data:`DEFORMABLE_METHODS` is an error."""
    for con in problem.constraints:
        reading = DEFORMABLE_METHODS.get(type(con))
        if reading is None:
            raise FormqpError(_refusal(con, q.transform))
        owner = len(labels)
        labels.append(con.label())
        reading.rows(con, _held(con, reading.window, q.times), q, out, owner)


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


def _scale_rows(problem: DeformableProblem, q: Terms, out: RowBuilder, owner: int,
                n: int) -> int:
    """The rows and cones of ``scale=(lo, hi)`` (see :class:`DeformableQP`); returns the
    number of unknowns with the auxiliaries added."""
    f = problem.deformable
    lo, hi = f.scale
    K = problem.steps
    inner = np.arange(1, K)
    if lo == hi:  # (1, 1): the map is the identity throughout (a turn was refused)
        _check_slices(problem)
        x0 = f.family.coordinates(np.eye(2))
        out.fix(q.maps[inner].ravel(), np.tile(x0, inner.size), owner)
        return n
    if lo > 0.0:
        _check_slices(problem)
    affine = f.transform == "affine"
    if math.isfinite(hi) and inner.size:
        ab = [(*q.lipman_at(part, inner), np.zeros(inner.size)) for part in (0, 1)]
        if affine:
            aux = n + np.arange(inner.size)
            n += inner.size
            pq = [(*q.lipman_at(part, inner), np.zeros(inner.size)) for part in (2, 3)]
            out.add_cones(pq, (aux[:, None], np.ones((inner.size, 1))), np.zeros(inner.size),
                          owner)
            out.add_cones(ab, (aux[:, None], -np.ones((inner.size, 1))),
                          np.full(inner.size, hi), owner)
        else:
            out.add_cones(ab, _zero_h(ab[0][0]), np.full(inner.size, hi), owner)
    if lo > 0.0:
        psi = problem.slice_headings()
        for end in (0, 1):
            steps = np.arange(K)
            nodes = steps + end
            keep = (nodes > 0) & (nodes < K)
            nodes, steps = nodes[keep], steps[keep]
            if not nodes.size:
                continue
            c, s = np.cos(psi[steps]), np.sin(psi[steps])
            ca, va = q.lipman_at(0, nodes, c)
            cb, vb = q.lipman_at(1, nodes, s)
            re = (np.concatenate([ca, cb], axis=1), np.concatenate([va, vb], axis=1))
            if affine:
                pq = [(*q.lipman_at(part, nodes), np.zeros(nodes.size)) for part in (2, 3)]
                out.add_cones(pq, re, np.full(nodes.size, -lo), owner)
            else:
                out.add(re[0], re[1], np.full(nodes.size, lo), np.full(nodes.size, math.inf),
                        owner)
    return n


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


def assemble_deformable(problem: ReducedProblem) -> DeformableQP:
    """Build the :class:`DeformableQP` of a :class:`DeformableProblem` (vectorised).

    Raises
    ------
    FormqpError
        A constraint class without a reading (see :data:`DEFORMABLE_METHODS`).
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
    q = Terms(problem, index)
    out = RowBuilder()
    labels = ["start pose", "goal pose"]
    out.fix(np.r_[centroid[0], maps[0]],
            np.r_[f.start_centroid, f.family.coordinates(np.eye(2))], 0)
    out.fix(np.r_[centroid[K], maps[K]],
            np.r_[f.goal_centroid, f.family.coordinates(f.goal_map)], 1)
    lo, hi = f.scale
    nodes_n = n
    if lo > 0.0 or math.isfinite(hi):
        labels.append(scale_label(f.scale))
        n = _scale_rows(problem, q, out, len(labels) - 1, n)
    read_constraints(problem, q, out, labels)
    mats = out.matrices(n)
    P, F, w = _cost(problem, nv, K, n)
    index = DeformableIndex(centroid=centroid, heading=np.zeros(0, np.int64), maps=maps, n=n,
                            auxiliary=np.arange(nodes_n, n))
    return DeformableQP(
        P=P, q=np.zeros(n), A=mats["A"], l=mats["l"], u=mats["u"], G=mats["G"], g=mats["g"],
        H=mats["H"], eta=mats["eta"], row_owner=mats["row_owner"],
        cone_owner=mats["cone_owner"], labels=tuple(labels), index=index, problem=problem,
        cost_factor=F, cost_weights=w, row_unit=mats.get("row_unit"),
        cone_unit=mats.get("cone_unit"))
