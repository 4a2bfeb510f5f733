"""QP assembly: the reduced problem on a time grid, as sparse matrices plus index maps.

Everything here is vectorised and O(K) to build, whatever the number of agents.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from ..errors import FormqpError
from ..model.problem import ReducedProblem
from .canon import Quantities, read_constraints
from .rows import (
    Lin,
    PatternCache,
    RowBuilder,
    copy_replace,
    entry_columns,
    matvec,
    row_counts,
    sorted_csc,
    with_data,
)

__all__ = ["POLYGON_SIDES", "QP", "IndexMap", "VelocityQuantities", "assemble", "charge_intervals",
           "select_rows", "stack_csc", "stack_rows", "with_node_halfplanes"]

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

    @staticmethod
    def for_steps(steps: int) -> IndexMap:
        return _index_map(steps)

    @property
    def size(self) -> int:
        return int(3 * self.heading.size)


@functools.lru_cache(maxsize=64)
def _index_map(steps: int) -> IndexMap:
    """The interleaved map of ``steps`` intervals, built once per K (read only: every QP
    of that K shares it)."""
    base = 3 * np.arange(steps + 1)
    centroid, heading = np.stack([base, base + 1], axis=1), base + 2
    centroid.flags.writeable = heading.flags.writeable = False
    return IndexMap(centroid=centroid, heading=heading)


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
    row_scale, cone_scale : ndarray or None
        Set on a scaled form (:meth:`scaled`, :func:`balanced`): what each row and cone
        was divided by.
    objective_scale : float
        Set on a scaled form: its objective is the original one times this (1 on an
        original QP). With ``row_scale`` it turns the scaled form's multipliers into
        the original's (:meth:`formqp.solvers.base.Solution.row_multipliers`).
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
    row_scale: NDArray[np.float64] | None = None
    cone_scale: NDArray[np.float64] | None = None
    objective_scale: float = 1.0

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
            v = matvec(self.cost_factor, z)
            return float(0.5 * (self.cost_weights @ (v * v)) + self.q @ z)
        return float(0.5 * z @ matvec(self.P, z) + self.q @ z)

    def cone_violation(self, z: NDArray[np.float64]) -> NDArray[np.float64]:
        """Per-cone violation ``max(0, |G_j z + g_j| − (h_j·z + η_j))``."""
        if not self.n_cones:
            return np.zeros(0)
        v = (self.G @ z + self.g).reshape(-1, 2)
        return np.maximum(0.0, np.linalg.norm(v, axis=1) - (self.H @ z + self.eta))

    @cached_property
    def polygon_rows(self) -> tuple[sp.csc_matrix, NDArray[np.float64], NDArray[np.float64],
                                    NDArray[np.int64]]:
        """:meth:`polyhedral` with :data:`POLYGON_SIDES`, built once per QP (a QP of
        :meth:`with_vectors` shares the matrix of the QP it came from)."""
        source = self.__dict__.get("_polygon_source")
        if source is None or not self.n_cones:
            return self.polyhedral()
        A, _, _, owner = source.polygon_rows
        return (A, *self._polygon_bounds(POLYGON_SIDES), owner)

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
        A = stack_csc([self.A, rows])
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
        new = copy_replace(self, problem=problem, l=l, u=u, g=self.g if g is None else g,
                           eta=self.eta if eta is None else eta)
        if self.n_cones:
            # Its polygon rows, when asked for, take this QP's matrix.
            new.__dict__["_polygon_source"] = self.__dict__.get("_polygon_source", self)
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
            return _scale_columns(M, scale), matvec(M, offset) + b

        A, shift = shifted(self.A, np.zeros(self.A.shape[0]))
        G, g = shifted(self.G, self.g)
        H, eta = shifted(self.H, self.eta)
        # The cost in units of M L² / t_f, an upper bound of the unconstrained optimum,
        # so the scaled objective is O(1) too.
        sigma = self.problem.duration / (f.mass * length**2)
        P = self.P
        P = _with_data(P, P.data * sigma * scale[entry_columns(P)] * scale[P.indices])
        weights = self.cost_weights if lifted else None
        factor = self.cost_factor if lifted else None
        if factor is not None and weights is not None:
            # F S = diag(r) F̃ with rows of F̃ of unit size: the weights absorb r², so the
            # lifted unknowns F̃ ẑ are as well scaled as ẑ.
            data = np.abs(factor.data * scale[entry_columns(factor)])
            r = np.full(factor.shape[0], np.finfo(float).tiny)
            np.maximum.at(r, factor.indices, data)
            factor = _with_data(factor, np.sign(factor.data) * data / r[factor.indices])
            weights = sigma * weights * r**2
        lower, upper = self.l - shift, self.u - shift
        relative_ends(self, lower, upper)
        out = QP(P=P, q=sigma * scale * (matvec(self.P, offset) + self.q), A=A,
                 l=lower, u=upper, G=G, g=g, H=H, eta=eta,
                 row_owner=self.row_owner, cone_owner=self.cone_owner, labels=self.labels,
                 index=self.index, problem=self.problem,
                 cost_factor=factor, cost_weights=weights, row_unit=self.row_unit,
                 cone_unit=self.cone_unit, objective_scale=sigma)
        return balanced(out), offset, scale

    def complete(self, z: NDArray[np.float64]) -> None:
        """Set the auxiliary unknowns of ``z`` to their tight values, given the rest
        (this QP has none)."""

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


def relative_ends(qp: QP, lower: NDArray[np.float64], upper: NDArray[np.float64]) -> None:
    """Write the start and goal rows on the centroid of ``qp``'s scaled form (bounds
    ``lower``, ``upper``, relative to the start centroid) from the agents' own
    displacements, in place: far from the origin ``goal centroid − start centroid``
    keeps few digits of the motion, and the solver would plan another one."""
    if qp.labels[:2] != ("start pose", "goal pose"):
        return
    f, A = qp.problem.formation, qp.A
    move = f.weights @ (f.goal - f.start) / f.mass
    centroid = qp.index.centroid
    # The entries of the end nodes' centroid columns (start, then goal) at once.
    cols = np.concatenate((centroid[0], centroid[-1]))
    lo, hi = A.indptr[cols], A.indptr[cols + 1]
    entries = np.concatenate([np.arange(a, b) for a, b in zip(lo, hi, strict=True)])
    dim = centroid.shape[1]
    which = np.repeat(np.arange(2 * dim), hi - lo)
    rows = A.indices[entries]
    target = np.concatenate((np.zeros(dim), move))[which]
    mine = ((qp.row_owner[rows] == which // dim) & (row_counts(A)[rows] == 1)
            & (lower[rows] == upper[rows]))
    lower[rows[mine]] = upper[rows[mine]] = A.data[entries][mine] * target[mine]


def balanced(qp: QP) -> QP:
    """``qp`` with each row and each cone whose coefficients are all below 1 divided by
    its largest one (recorded in ``row_scale`` and ``cone_scale``): the same feasible
    set, but the rows of a formation of 1e-8 m are no longer below every solver
    tolerance. Rows are never scaled down: the user's units (metres, radians) are what
    a tolerance means, and shrinking them would hide a margin of infeasibility."""
    def largest(M: sp.csc_matrix) -> NDArray[np.float64]:
        out = np.zeros(M.shape[0])
        np.maximum.at(out, M.indices, np.abs(M.data))
        return out

    r = largest(qp.A)
    r[(r == 0.0) | (r > 1.0)] = 1.0
    c = np.maximum(largest(qp.H), largest(qp.G).reshape(-1, 2).max(axis=1, initial=0.0))
    c[(c == 0.0) | (c > 1.0)] = 1.0

    def rows(M: sp.csc_matrix, by: NDArray[np.float64]) -> sp.csc_matrix:
        return _with_data(M, M.data / by[M.indices])

    return copy_replace(qp, A=rows(qp.A, r), l=qp.l / r, u=qp.u / r,
                        G=rows(qp.G, np.repeat(c, 2)), g=qp.g / np.repeat(c, 2),
                        H=rows(qp.H, c), eta=qp.eta / c, row_scale=r, cone_scale=c)


def _with_data(M: sp.csc_matrix, data: NDArray[np.float64]) -> sp.csc_matrix:
    """A CSC matrix with ``M``'s pattern (shared, read only) and ``data``."""
    return with_data(M, data)


def _scale_columns(M: sp.csc_matrix, scale: NDArray[np.float64]) -> sp.csc_matrix:
    """``M @ diag(scale)`` for a CSC matrix: its pattern with new data."""
    return _with_data(M, M.data * scale[entry_columns(M)])


def upper_triangle(M: sp.csc_matrix) -> sp.csc_matrix:
    """The upper triangle (diagonal included) of a square CSC matrix with sorted indices,
    by one mask on its entries (what solvers that read one triangle take)."""
    kept = M.__dict__.get("_formqp_upper")
    if kept is None or kept[0] is not M.indices or kept[1] is not M.indptr:
        # Once per pattern (copies by with_data carry it): the mask and the triangle's
        # pattern.
        col = np.repeat(np.arange(M.shape[1]), np.diff(M.indptr))
        keep = M.indices <= col
        indptr = np.zeros(M.shape[1] + 1, dtype=M.indptr.dtype)
        np.cumsum(np.bincount(col[keep], minlength=M.shape[1]), out=indptr[1:])
        template = sp.csc_matrix((M.data[keep], M.indices[keep], indptr), shape=M.shape)
        kept = (M.indices, M.indptr, keep, template)
        M.__dict__["_formqp_upper"] = kept
    return with_data(kept[3], M.data[kept[2]])


def _pattern_key(M: sp.spmatrix) -> tuple[object, ...]:
    return (M.format, M.shape, M.indptr.tobytes(), M.indices.tobytes())


#: Stacking patterns by layout (see :func:`stack_rows`); a few layouts recur per run.
STACK_PLANS: PatternCache[tuple[sp.csc_matrix, NDArray]] = PatternCache(64)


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


def stack_csc(blocks: list[sp.spmatrix]) -> sp.csc_matrix:
    """The blocks one above the other, as CSC. Stacked as CSR, which scipy joins by
    concatenating arrays (about three times faster than a CSC stack, which goes
    through triplets): the step QPs of the polish stack a new matrix every step."""
    return sp.vstack([sp.csr_matrix(M) for M in blocks], format="csr").tocsc()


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
    template, source = STACK_PLANS.get(key, lambda: _stack_template(
        n, m, [(M, np.asarray(rows), col) for M, rows, _, col in blocks]))
    data = np.concatenate([sign * M.data for M, _, sign, _ in blocks]) if blocks else np.zeros(0)
    return with_data(template, data[source])


def select_rows(A: sp.csc_matrix, mask: NDArray[np.bool_]) -> sp.csc_matrix:
    """The rows of a CSC matrix where ``mask`` holds, in their order. One pass over the
    entries, no pattern to look up: the rows kept keep their order, so each column's
    entries stay sorted."""
    keep = mask[A.indices]
    kept = np.zeros(A.nnz + 1, dtype=A.indptr.dtype)
    np.cumsum(keep, out=kept[1:])
    number = np.cumsum(mask) - 1
    return sorted_csc(A.data[keep], number[A.indices[keep]].astype(A.indices.dtype),
                      kept[A.indptr], (int(number[-1]) + 1 if mask.size else 0, A.shape[1]))


def _stack_template(n: int, m: int, blocks: list[tuple[sp.spmatrix, NDArray, int]]) -> tuple[
        sp.csc_matrix, NDArray]:
    """:func:`_stack_plan` as a matrix with the pattern (its values unused) and the
    source of each entry."""
    indices, indptr, source = _stack_plan(n, m, blocks)
    template = sp.csc_matrix((np.zeros(source.size), indices, indptr), shape=(m, n))
    row_counts(template)  # kept with the pattern: every copy shares them
    return template, source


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
    row_counts(unit)  # kept with the pattern: every plan's P shares them
    upper_triangle(unit)  # and the triangle a solver reads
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


class VelocityQuantities(Quantities):
    """The quantities of a velocity plan (planar or 3-D): the pose is linear between
    nodes, the rates constant on each interval, written as node differences (rate × h).
    """

    def __init__(self, problem: ReducedProblem, centroid: NDArray[np.int64],
                 heading: NDArray[np.int64], refusal: str) -> None:
        f = problem.formation
        super().__init__(problem.times, int(centroid.shape[1]), f.radius, True, refusal)
        self.axes = [*centroid.T, heading]

    def pose_hull(self, axis: int, nodes: NDArray[np.int64],
                  steps: NDArray[np.int64]) -> list[Lin]:
        return [Lin.of(self.axes[axis][nodes])]

    def pose_at(self, axis: int, k: int, alpha: float) -> Lin:
        col = self.axes[axis]
        return Lin.of([[col[k], col[k + 1]]], [1.0 - alpha, alpha])

    def rates(self, steps: NDArray[np.int64]) -> tuple[list[Lin], Lin, float]:
        diff = [Lin.of(np.stack([col[steps], col[steps + 1]], axis=1), [-1.0, 1.0])
                for col in self.axes]
        return diff[:-1], diff[-1], self.step


def assemble(problem: ReducedProblem) -> QP:
    """Build the :class:`QP` of a :class:`ReducedProblem` (vectorised, O(K))."""
    f, K = problem.formation, problem.steps
    index = IndexMap.for_steps(K)
    out = RowBuilder(index.size)
    labels = ["start pose", "goal pose"]
    c0, c1 = f.start_centroid, f.goal_centroid
    out.fix(index.centroid[0].tolist() + [int(index.heading[0])],
            np.array([c0[0], c0[1], 0.0]), 0)
    out.fix(index.centroid[K].tolist() + [int(index.heading[K])],
            np.array([c1[0], c1[1], problem.heading_change]), 1)
    if problem.pins_heading:
        labels.append("heading of a point formation (pinned)")
        line = np.linspace(0.0, problem.heading_change, K + 1)[1:-1]
        out.fix(index.heading[1:-1], line, 2)
    quantities = VelocityQuantities(
        problem, index.centroid, index.heading,
        "not read by the QP assembly (regions, corridors and obstacles are planned by "
        "formqp.obstacles)")
    read_constraints(problem.constraints, quantities, out, labels)
    n = index.size
    P, F, w = _cost(problem, index)
    return QP(P=P, q=np.zeros(n), **out.matrices(n), labels=tuple(labels), index=index,
              problem=problem, cost_factor=F, cost_weights=w)


def charge_intervals(qp: QP, factor: NDArray[np.float64]) -> QP:
    """``qp`` with interval k's energy multiplied by ``factor[k]`` (ground of that
    factor under it, :mod:`formqp.model.terrain`)."""
    assert qp.cost_factor is not None and qp.cost_weights is not None
    weights = qp.cost_weights * np.repeat(factor, 3)
    F = qp.cost_factor
    return dataclasses.replace(qp, P=sp.csc_matrix(F.T @ sp.diags(weights) @ F),
                               cost_weights=weights)


def with_node_halfplanes(qp: QP, nodes: Sequence[NDArray[np.integer]],
                         normals: Sequence[NDArray[np.float64]],
                         offsets: Sequence[NDArray[np.float64]], label: str) -> QP:
    """``qp`` with the rows ``normals[r] @ c_k <= offsets[r]`` for every node k of
    ``nodes[r]``, owned by one new label (metres, the user's units)."""
    rows, cols, vals, upper = [], [], [], []
    count = 0
    for ks, nn, oo in zip(nodes, normals, offsets, strict=True):
        e = nn.shape[0]
        rr = count + np.arange(len(ks) * e)
        kk = np.repeat(ks, e)
        tiled = np.tile(nn, (len(ks), 1))
        rows += [rr, rr]
        cols += [qp.index.centroid[kk, 0], qp.index.centroid[kk, 1]]
        vals += [tiled[:, 0], tiled[:, 1]]
        upper.append(np.tile(oo, len(ks)))
        count += rr.size
    extra = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                          shape=(count, qp.n))
    return dataclasses.replace(
        qp, A=stack_csc([qp.A, extra]),
        l=np.concatenate([qp.l, np.full(count, -np.inf)]),
        u=np.concatenate([qp.u, np.concatenate(upper)]),
        row_owner=np.concatenate([qp.row_owner, np.full(count, len(qp.labels))]),
        row_unit=None if qp.row_unit is None else np.concatenate([qp.row_unit, np.ones(count)]),
        labels=(*qp.labels, label))
