"""QP assembly: the reduced problem on a time grid, as sparse matrices plus index maps.

Everything here is vectorised and O(K) to build, whatever the number of agents.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from ..errors import FormqpError
from ..model.constraints import (
    AgentSpeed,
    CentroidBox,
    CentroidSpeed,
    HeadingRange,
    TurnRate,
    Waypoint,
)
from ..model.problem import ReducedProblem

__all__ = ["POLYGON_SIDES", "QP", "IndexMap", "assemble", "stack_rows"]

#: Sides of the inscribed polygon that replaces a 2-D norm cone for backends
#: without cones (an inner approximation: speeds lose at most 1 − cos(π/64) ≈ 0.12 %).
POLYGON_SIDES = 64


@dataclass(frozen=True)
class IndexMap:
    """Where each reduced variable sits in the QP vector ``z``.

    Nodes are interleaved, ``z = (c_x0, c_y0, θ_0, c_x1, ...)``, which keeps the
    KKT matrix banded.

    Attributes
    ----------
    centroid : ndarray of int, shape (K+1, 2)
    heading : ndarray of int, shape (K+1,)
    """

    centroid: NDArray[np.int64]
    heading: NDArray[np.int64]

    @classmethod
    def for_steps(cls, steps: int) -> IndexMap:
        base = 3 * np.arange(steps + 1)
        return cls(centroid=np.stack([base, base + 1], axis=1), heading=base + 2)

    @property
    def size(self) -> int:
        return int(3 * self.heading.size)


@dataclass(frozen=True, eq=False)
class QP:
    r"""The reduced planning problem as a sparse convex QP with 2-D norm cones.

    .. math::

        \min_{z \in \mathbb{R}^{3(K+1)}} \; \tfrac12 z^\top P z + q^\top z
        \quad \text{s.t.} \quad l \le A z \le u, \qquad
        \lVert G_j z + g_j \rVert_2 \le h_j^\top z + \eta_j, \quad j = 1, \dots, p,

    with :math:`z = (c_0, \theta_0, \dots, c_K, \theta_K)`, node spacing
    :math:`h = t_f / K`, and
    :math:`\tfrac12 z^\top P z = \tfrac{1}{2h} \sum_k M \lVert c_{k+1} - c_k \rVert^2
    + I (\theta_{k+1} - \theta_k)^2`,
    which is exactly :math:`\tfrac12 \int \sum_i m_i \lVert u_i \rVert^2 dt` for
    piecewise-constant :math:`(\dot c, \dot\theta)`. Equality rows have
    :math:`l = u`; each :math:`G_j` has two rows. ``q`` is zero for every problem
    formqp builds today; it is kept so the form is the standard one.

    Attributes
    ----------
    P : scipy.sparse.csc_matrix, shape (n, n)
        Symmetric, positive semidefinite (both triangles stored).
    q : ndarray, shape (n,)
    A : scipy.sparse.csc_matrix, shape (m, n)
    l, u : ndarray, shape (m,)
        Bounds, ``±inf`` where absent.
    G : scipy.sparse.csc_matrix, shape (2p, n)
    g : ndarray, shape (2p,)
    H : scipy.sparse.csc_matrix, shape (p, n)
        Row j is :math:`h_j^\top`.
    eta : ndarray, shape (p,)
    row_owner, cone_owner : ndarray of int, shapes (m,), (p,)
        Index into ``labels`` of the constraint each row or cone comes from.
    labels : tuple of str
        ``"start pose"``, ``"goal pose"``, then one label per user constraint.
    index : IndexMap
    problem : ReducedProblem
    cost_factor : scipy.sparse.csc_matrix, shape (3K, n), or None
        F with :math:`P = F^\top \operatorname{diag}(w) F` (F takes node differences),
        when known: a backend may then solve the lifted form with v = F z, whose
        diagonal cost keeps interior-point iterations flat in K.
    cost_weights : ndarray, shape (3K,), or None
        w of that factorisation.
    row_unit, cone_unit : ndarray, shapes (m,), (p,), or None
        What one unit of each row's (cone's) value is in the user's units: the step h
        for rate rows and speed cones (they bound a displacement, rate × h), 1 for
        positions and headings; None means 1 everywhere. Residuals judge each row in
        its own units (:mod:`formqp.qp.residuals`).
    """

    P: sp.csc_matrix
    q: NDArray[np.float64]
    A: sp.csc_matrix
    l: NDArray[np.float64]  # noqa: E741 - the standard name of the lower bound
    u: NDArray[np.float64]
    G: sp.csc_matrix
    g: NDArray[np.float64]
    H: sp.csc_matrix
    eta: NDArray[np.float64]
    row_owner: NDArray[np.int64]
    cone_owner: NDArray[np.int64]
    labels: tuple[str, ...]
    index: IndexMap
    problem: ReducedProblem
    cost_factor: sp.csc_matrix | None = None
    cost_weights: NDArray[np.float64] | None = None
    row_unit: NDArray[np.float64] | None = None
    cone_unit: NDArray[np.float64] | None = None

    @property
    def n(self) -> int:
        return int(self.P.shape[0])

    @property
    def n_cones(self) -> int:
        return int(self.eta.size)

    @cached_property
    def scale(self) -> float:
        """Size of the data, for relative residual tests."""
        finite = np.concatenate([self.l[np.isfinite(self.l)], self.u[np.isfinite(self.u)],
                                 self.eta, self.g])
        return float(max(1.0, np.abs(finite).max(initial=0.0)))

    def objective(self, z: NDArray[np.float64]) -> float:
        """½ zᵀPz + qᵀz; from the node differences F z when the factor is known, so that
        large map coordinates do not cancel each other's digits in P z."""
        if self.cost_factor is not None and self.cost_weights is not None:
            v = self.cost_factor @ z
            return float(0.5 * (self.cost_weights @ (v * v)) + self.q @ z)
        return float(0.5 * z @ (self.P @ z) + self.q @ z)

    def cone_violation(self, z: NDArray[np.float64]) -> NDArray[np.float64]:
        """Per-cone violation ``max(0, |G_j z + g_j| − (h_j·z + η_j))``."""
        if not self.n_cones:
            return np.zeros(0)
        v = (self.G @ z + self.g).reshape(-1, 2)
        return np.maximum(0.0, np.linalg.norm(v, axis=1) - (self.H @ z + self.eta))

    @cached_property
    def polygon_rows(self) -> tuple[sp.csc_matrix, NDArray[np.float64], NDArray[np.float64],
                                    NDArray[np.int64]]:
        """:meth:`polyhedral` with :data:`POLYGON_SIDES`, built once per QP."""
        return self.polyhedral()

    def polyhedral(self, sides: int = POLYGON_SIDES) -> tuple[
            sp.csc_matrix, NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
        """Rows ``(A, l, u, owner)`` with each cone replaced by its inscribed ``sides``-gon.

        ``|v| <= t`` becomes ``a_s·v <= cos(π/sides) t`` for the ``sides`` unit
        normals ``a_s``: every point of the polygon lies in the disc.
        """
        if not self.n_cones:
            return self.A, self.l, self.u, self.row_owner
        ang = 2.0 * np.pi * np.arange(sides) / sides
        dirs = sp.csr_matrix(np.stack([np.cos(ang), np.sin(ang)], axis=1))
        shrink = np.cos(np.pi / sides)
        eye = sp.identity(self.n_cones, format="csr")
        rows = sp.kron(eye, dirs) @ self.G - shrink * sp.kron(eye, np.ones((sides, 1))) @ self.H
        A = sp.vstack([self.A, rows], format="csc")
        lower, upper = self._polygon_bounds(sides)
        return (A, lower, upper,
                np.concatenate([self.row_owner, np.repeat(self.cone_owner, sides)]))

    def _polygon_bounds(self, sides: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``l, u`` of :meth:`polyhedral`'s rows: the polygon rows' upper bounds are
        ``cos(π/sides) η_j − a_s·g_j``, affine in the cone vectors."""
        ang = 2.0 * np.pi * np.arange(sides) / sides
        v = self.g.reshape(-1, 2)
        poly = (np.cos(np.pi / sides) * np.repeat(self.eta, sides)
                - (np.cos(ang) * v[:, :1] + np.sin(ang) * v[:, 1:]).ravel())
        return (np.concatenate([self.l, np.full(poly.size, -np.inf)]),
                np.concatenate([self.u, poly]))

    def with_vectors(self, problem: ReducedProblem, l: NDArray[np.float64],  # noqa: E741
                     u: NDArray[np.float64], g: NDArray[np.float64] | None = None,
                     eta: NDArray[np.float64] | None = None) -> QP:
        """This QP's matrices with new bounds and cone vectors (``g``, ``eta``: these
        unless given), for another motion of the same formation, horizon and
        constraints; :attr:`polygon_rows` shares this QP's matrix (built once)."""
        new = replace(self, problem=problem, l=l, u=u, g=self.g if g is None else g,
                      eta=self.eta if eta is None else eta)
        if self.n_cones:
            # The cached property lives in the instance dict.
            A, _, _, owner = self.polygon_rows
            new.__dict__["polygon_rows"] = (A, *new._polygon_bounds(POLYGON_SIDES), owner)
        return new

    def scaled(self, lifted: bool = True, length: float | None = None) -> tuple[
            QP, NDArray[np.float64], NDArray[np.float64]]:
        """The same QP in well-scaled variables: ``(qp, offset, scale)`` with
        ``z = offset + scale * ẑ``; ``lifted=False`` leaves out the cost factor (for a
        backend that does not solve the lifted form).

        The centroid is taken relative to the start centroid and both it and the
        heading are divided by a length L (the motion or the formation size) and
        L / r_g, with r_g = sqrt(I / M) the radius of gyration. All three unknowns
        are then O(1) and weigh alike in the cost, whatever the units and the
        distance from the origin (map coordinates are large numbers). The cost is
        divided by M L² / t_f, so its optimum is O(1) as well. The native backends
        solve this form; its objective is the original one times that factor (P only
        sees differences of nodes, so the shift adds no constant).

        ``length`` fixes L instead (a re-planner keeps one L for every motion, so that
        the scaled matrices stay the same and only the bounds move with the start).
        """
        f = self.problem.formation
        offset, scale, length = self._scaling(length)

        def shifted(M: sp.csc_matrix, b: NDArray[np.float64]) -> tuple[sp.csc_matrix, NDArray]:
            return _scale_columns(M, scale), M @ offset + b

        A, shift = shifted(self.A, np.zeros(self.A.shape[0]))
        G, g = shifted(self.G, self.g)
        H, eta = shifted(self.H, self.eta)
        # The cost in units of M L² / t_f, an upper bound of the unconstrained optimum,
        # so the scaled objective is O(1) too.
        sigma = self.problem.duration / (f.mass * length**2)
        P = self.P
        P = _with_data(P, P.data * sigma * np.repeat(scale, np.diff(P.indptr))
                       * scale[P.indices])
        weights = self.cost_weights if lifted else None
        factor = self.cost_factor if lifted else None
        if factor is not None and weights is not None:
            # F S = diag(r) F̃ with rows of F̃ of unit size: the weights absorb r², so the
            # lifted unknowns F̃ ẑ are as well scaled as ẑ.
            data = np.abs(factor.data * np.repeat(scale, np.diff(factor.indptr)))
            r = np.full(factor.shape[0], np.finfo(float).tiny)
            np.maximum.at(r, factor.indices, data)
            factor = _with_data(factor, np.sign(factor.data) * data / r[factor.indices])
            weights = sigma * weights * r**2
        out = QP(P=P, q=sigma * scale * (self.P @ offset + self.q), A=A,
                 l=self.l - shift, u=self.u - shift, G=G, g=g, H=H, eta=eta,
                 row_owner=self.row_owner, cone_owner=self.cone_owner, labels=self.labels,
                 index=self.index, problem=self.problem,
                 cost_factor=factor, cost_weights=weights, row_unit=self.row_unit,
                 cone_unit=self.cone_unit)
        return out, offset, scale

    def _scaling(self, length: float | None) -> tuple[NDArray[np.float64],
                                                      NDArray[np.float64], float]:
        """``(offset, scale, L)`` of :meth:`scaled` (another kind of plan scales its own
        unknowns)."""
        f = self.problem.formation
        gyration = np.sqrt(f.inertia / f.mass)
        if length is None:
            move = float(np.linalg.norm(f.goal_centroid - f.start_centroid))
            length = max(move, gyration * abs(self.problem.heading_change), f.radius)
        length = length if length > 0.0 else 1.0
        offset = np.zeros(self.n)
        offset[self.index.centroid] = f.start_centroid
        scale = np.full(self.n, length)
        scale[self.index.heading] = length / gyration if gyration > 0.0 else 1.0
        return offset, scale, length

    def unpack(self, z: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Centroid (K+1, 2) and heading (K+1,) from a QP vector."""
        return z[self.index.centroid], z[self.index.heading]


def _with_data(M: sp.csc_matrix, data: NDArray[np.float64]) -> sp.csc_matrix:
    """A CSC matrix with ``M``'s pattern (shared, read only) and ``data``."""
    return sp.csc_matrix((data, M.indices, M.indptr), shape=M.shape)


def _scale_columns(M: sp.csc_matrix, scale: NDArray[np.float64]) -> sp.csc_matrix:
    """``M @ diag(scale)`` for a CSC matrix: its pattern with new data."""
    return _with_data(M, M.data * np.repeat(scale, np.diff(M.indptr)))


def upper_triangle(M: sp.csc_matrix) -> sp.csc_matrix:
    """The upper triangle (diagonal included) of a square CSC matrix with sorted indices,
    by one mask on its entries (what solvers that read one triangle take)."""
    col = np.repeat(np.arange(M.shape[1]), np.diff(M.indptr))
    keep = M.indices <= col
    indptr = np.zeros(M.shape[1] + 1, dtype=M.indptr.dtype)
    np.cumsum(np.bincount(col[keep], minlength=M.shape[1]), out=indptr[1:])
    return sp.csc_matrix((M.data[keep], M.indices[keep], indptr), shape=M.shape)


def _pattern_key(M: sp.spmatrix) -> tuple[object, ...]:
    return (M.format, M.shape, M.indptr.tobytes(), M.indices.tobytes())


#: Stacking patterns by layout (see :func:`stack_rows`); a few layouts recur per run.
_STACK_PLANS: dict[tuple[object, ...], tuple[NDArray, NDArray, NDArray]] = {}
_STACK_PLANS_MAX = 64


def _stack_plan(n: int, m: int, blocks: list[tuple[sp.spmatrix, NDArray, int]]) -> tuple[
        NDArray, NDArray, NDArray]:
    """Output ``(indices, indptr)`` and, for each output entry, the number of the input
    entry it comes from (the blocks' data concatenated, in their storage order)."""
    parts, start = [], 0
    for M, rows, col in blocks:
        number = start + 1.0 + np.arange(M.nnz)
        tagged = type(M)((number, M.indices, M.indptr), shape=M.shape).tocoo()
        target = rows[tagged.row]
        keep = target >= 0
        parts.append((target[keep], tagged.col[keep] + col, tagged.data[keep]))
        start += M.nnz
    if not parts:
        return np.zeros(0, np.int32), np.zeros(n + 1, np.int32), np.zeros(0, np.int64)
    r, c, v = (np.concatenate(x) for x in zip(*parts, strict=True))
    out = sp.csc_matrix((v, (r, c)), shape=(m, n))
    out.sort_indices()
    if out.nnz != v.size:  # two entries landed on one place: not a stacking
        raise FormqpError("stack_rows: blocks overlap")
    return out.indices, out.indptr, np.rint(out.data).astype(np.int64) - 1


def stack_rows(n: int, blocks: list[tuple[sp.spmatrix, NDArray[np.integer], float, int]],
               m: int) -> sp.csc_matrix:
    """An (m, n) CSC matrix: for each block ``(M, rows, sign, col)``, row r of M times
    ``sign`` lands in row ``rows[r]`` (``rows[r] < 0`` drops it), its columns shifted by
    ``col``. The pattern is built once per layout (the blocks' patterns and row maps)
    and then filled by one gather of the blocks' data."""
    blocks = [(M if M.format in ("csc", "csr") else sp.csc_matrix(M), rows, sign, col)
              for M, rows, sign, col in blocks]
    key = (n, m, tuple((_pattern_key(M), np.asarray(rows).tobytes(), col)
                       for M, rows, _, col in blocks))
    plan = _STACK_PLANS.get(key)
    if plan is None:
        if len(_STACK_PLANS) >= _STACK_PLANS_MAX:
            _STACK_PLANS.pop(next(iter(_STACK_PLANS)))
        plan = _STACK_PLANS[key] = _stack_plan(
            n, m, [(M, np.asarray(rows), col) for M, rows, _, col in blocks])
    indices, indptr, source = plan
    data = np.concatenate([sign * M.data for M, _, sign, _ in blocks]) if blocks else np.zeros(0)
    return sp.csc_matrix((data[source], indices, indptr), shape=(m, n))


class _Rows:
    """Collects sparse rows (COO triplets) and 2-D norm cones while assembling."""

    def __init__(self) -> None:
        self.rows: list[tuple[NDArray, ...]] = []
        self.cones: list[tuple[NDArray, ...]] = []
        self.m = 0
        self.p = 0

    def add(self, cols: NDArray, vals: NDArray | float, lower: NDArray, upper: NDArray,
            owner: int, unit: float = 1.0) -> None:
        """Rows ``lower[r] <= Σ_j vals[j] z[cols[r, j]] <= upper[r]``, whose value is
        ``unit`` times a quantity in the user's units (see :attr:`QP.row_unit`)."""
        cols = np.atleast_2d(cols)
        r = self.m + np.repeat(np.arange(cols.shape[0]), cols.shape[1])
        self.rows.append((r, cols.ravel(), np.broadcast_to(vals, cols.shape).ravel(),
                          np.asarray(lower, float), np.asarray(upper, float),
                          np.full(cols.shape[0], owner), np.full(cols.shape[0], unit)))
        self.m += cols.shape[0]

    def add_cones(self, gcols: NDArray, gvals: NDArray, hcols: NDArray, hvals: NDArray,
                  eta: NDArray, owner: int, unit: float = 1.0) -> None:
        """Cones ``|(gvals·z[gcols[j, 0]], gvals·z[gcols[j, 1]])|``
        ``<= hvals·z[hcols[j]] + eta[j]``."""
        p = eta.size
        gr = 2 * self.p + np.repeat(np.arange(2 * p), gcols.shape[-1])
        hr = self.p + np.repeat(np.arange(p), hcols.shape[-1])
        self.cones.append((gr, gcols.ravel(), np.broadcast_to(gvals, gcols.shape).ravel(),
                           hr, hcols.ravel(), np.broadcast_to(hvals, hcols.shape).ravel(),
                           np.asarray(eta, float), np.full(p, owner), np.full(p, unit)))
        self.p += p

    def matrices(self, n: int) -> dict[str, object]:
        """The QP fields ``A, l, u, row_owner, row_unit, G, g, H, eta, cone_owner,
        cone_unit``."""
        r, c, v, lower, upper, row_owner, row_unit = (
            np.concatenate(x) for x in zip(*self.rows, strict=True))
        out: dict[str, object] = dict(A=_csc(r, c, v, (self.m, n)), l=lower, u=upper,
                                      row_owner=row_owner, row_unit=row_unit)
        if not self.cones:
            empty = sp.csc_matrix((0, n))
            return {**out, "G": empty, "g": np.zeros(0), "H": empty, "eta": np.zeros(0),
                    "cone_owner": np.zeros(0, int), "cone_unit": np.zeros(0)}
        gr, gc, gv, hr, hc, hv, eta, cone_owner, cone_unit = (
            np.concatenate(x) for x in zip(*self.cones, strict=True))
        return {**out, "G": _csc(gr, gc, gv, (2 * self.p, n)), "g": np.zeros(2 * self.p),
                "H": _csc(hr, hc, hv, (self.p, n)), "eta": eta, "cone_owner": cone_owner,
                "cone_unit": cone_unit}


#: CSC patterns of assembled matrices by layout (see :func:`_csc`).
_PATTERNS: dict[tuple[object, ...], tuple[NDArray, NDArray, NDArray]] = {}


def _csc(r: NDArray, c: NDArray, v: NDArray, shape: tuple[int, int]) -> sp.csc_matrix:
    """The CSC matrix of COO triplets without explicit zeros. Its pattern (row indices,
    column pointers and the order of the entries) is computed once per layout, the
    same for every plan with the same K and constraint windows; a plan only gathers
    its values into it."""
    keep = v != 0.0
    r, c, v = r[keep], c[keep], v[keep]
    key = (shape, r.tobytes(), c.tobytes())
    pattern = _PATTERNS.get(key)
    if pattern is None:
        order = np.lexsort((r, c))
        rs, cs = r[order], c[order]
        if np.any((np.diff(rs) == 0) & (np.diff(cs) == 0)):  # repeated entries add up
            return sp.csc_matrix((v, (r, c)), shape=shape)
        if len(_PATTERNS) >= _STACK_PLANS_MAX:
            _PATTERNS.pop(next(iter(_PATTERNS)))
        indptr = np.zeros(shape[1] + 1, dtype=np.int32)
        np.cumsum(np.bincount(cs, minlength=shape[1]), out=indptr[1:])
        pattern = _PATTERNS[key] = (rs.astype(np.int32), indptr, order)
    indices, indptr, order = pattern
    return sp.csc_matrix((v[order], indices, indptr), shape=shape)


@functools.lru_cache(maxsize=16)
def _cost_pattern(steps: int) -> tuple[sp.csc_matrix, NDArray[np.float64], NDArray[np.int64],
                                       sp.csc_matrix]:
    """What the cost's matrices share for every problem with ``steps`` intervals: P with
    unit weights, its data, the axis (0, 1: centroid, 2: heading) of each entry, and F.
    Built once per K; a plan only writes the weights into a copy of the data."""
    n = 3 * (steps + 1)
    unit = sp.diags([np.repeat(np.r_[1.0, np.full(steps - 1, 2.0), 1.0], 3),
                     -np.ones(3 * steps), -np.ones(3 * steps)], [0, 3, -3], shape=(n, n),
                    format="csc")
    unit.eliminate_zeros()
    F = sp.diags([-np.ones(3 * steps), np.ones(3 * steps)], [0, 3], shape=(3 * steps, n),
                 format="csc")
    return unit, unit.data.copy(), unit.indices % 3, F


def _cost(problem: ReducedProblem, index: IndexMap) -> tuple[sp.csc_matrix, sp.csc_matrix,
                                                             NDArray[np.float64]]:
    """``(P, F, w)`` of ½ zᵀPz = Σ_k (M |Δc_k|² + I Δθ_k²) / (2h), with P = Fᵀ diag(w) F
    block tridiagonal and F the node differences (shared between plans with the same K:
    read only)."""
    f, h, K = problem.formation, problem.step, problem.steps
    w = np.array([f.mass, f.mass, f.inertia]) / h
    unit, data, axis, F = _cost_pattern(K)
    P = _with_data(unit, data * w[axis])
    return P, F, np.tile(w, K)


def _node_rows(out: _Rows, index: IndexMap, nodes: NDArray, lower: NDArray, upper: NDArray,
               owner: int) -> None:
    """Bounds on (c_x, c_y, θ) at nodes; ``lower``/``upper`` have shape (len(nodes), 3)."""
    cols = np.concatenate([index.centroid[nodes], index.heading[nodes, None]], axis=1)
    keep = np.isfinite(lower) | np.isfinite(upper)
    out.add(cols[keep][:, None], 1.0, lower[keep], upper[keep], owner)


def assemble(problem: ReducedProblem) -> QP:
    """Build the :class:`QP` of a :class:`ReducedProblem` (vectorised, O(K))."""
    f, times, K, h = problem.formation, problem.times, problem.steps, problem.step
    index = IndexMap.for_steps(K)
    out = _Rows()
    labels = ["start pose", "goal pose"]
    inf = np.inf

    start = np.r_[f.start_centroid, 0.0][None]
    goal = np.r_[f.goal_centroid, problem.heading_change][None]
    _node_rows(out, index, np.array([0]), start, start, 0)
    _node_rows(out, index, np.array([K]), goal, goal, 1)
    if problem.pins_heading:
        labels.append("heading of a point formation (pinned)")
        line = np.linspace(0.0, problem.heading_change, K + 1)[1:-1]
        out.add(index.heading[1:-1, None], 1.0, line, line, 2)

    free = np.full(3, inf)
    for con in problem.constraints:
        owner = len(labels)
        labels.append(con.label())
        nodes = np.flatnonzero(con.bound_nodes(times))
        steps = np.flatnonzero(con.interval_mask(times))
        if isinstance(con, CentroidBox):
            lo = np.r_[con.lower, -inf]
            hi = np.r_[con.upper, inf]
            _node_rows(out, index, nodes, np.tile(lo, (nodes.size, 1)),
                       np.tile(hi, (nodes.size, 1)), owner)
        elif isinstance(con, HeadingRange):
            lo = np.r_[-free[:2], con.lower]
            hi = np.r_[free[:2], con.upper]
            _node_rows(out, index, nodes, np.tile(lo, (nodes.size, 1)),
                       np.tile(hi, (nodes.size, 1)), owner)
        elif isinstance(con, TurnRate):
            cols = np.stack([index.heading[steps], index.heading[steps + 1]], axis=1)
            bound = np.full(steps.size, con.max * h)
            out.add(cols, np.array([-1.0, 1.0]), -bound, bound, owner, unit=h)
        elif isinstance(con, Waypoint):
            if not 0.0 <= con.time <= problem.duration:
                raise FormqpError(f"{con.label()}: time {con.time} is outside "
                                  f"[0, {problem.duration}]")
            k, alpha = con.bracket(times)
            pose = [*(con.centroid or (np.nan, np.nan)),
                    np.nan if con.heading is None else con.heading]
            for axis, value in enumerate(pose):
                if np.isnan(value):
                    continue
                col = index.centroid[:, axis] if axis < 2 else index.heading
                out.add(np.array([[col[k], col[k + 1]]]), np.array([1.0 - alpha, alpha]),
                        np.array([value]), np.array([value]), owner)
        elif isinstance(con, CentroidSpeed | AgentSpeed):
            # Δc_k as the two rows of G; for AgentSpeed, two cones |Δc| <= v h ∓ ρ Δθ.
            c0 = index.centroid[steps]
            c1 = index.centroid[steps + 1]
            gcols = np.stack([c0, c1], axis=-1)                       # (s, 2 axes, 2)
            gvals = np.array([-1.0, 1.0])
            th = np.stack([index.heading[steps], index.heading[steps + 1]], axis=1)
            eta = np.full(steps.size, con.max * h)
            if isinstance(con, CentroidSpeed):
                out.add_cones(gcols, gvals, th, np.zeros(2), eta, owner, unit=h)
            else:
                rho = f.radius
                for sign in (-1.0, 1.0):
                    out.add_cones(gcols, gvals, th, sign * rho * np.array([-1.0, 1.0]),
                                  eta, owner, unit=h)
        else:
            raise FormqpError(f"{type(con).__name__}: not a constraint formqp knows")

    n = index.size
    P, F, w = _cost(problem, index)
    return QP(P=P, q=np.zeros(n), **out.matrices(n),  # type: ignore[arg-type]
              labels=tuple(labels), index=index, problem=problem, cost_factor=F,
              cost_weights=w)
