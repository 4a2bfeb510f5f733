r"""The QP of one step: the base QP plus the geometric rows linearised about the
current iterate, with the named column map of its extra unknowns.

Exact mode linearises the rotation and the sagitta about the current headings, and
each obstacle line's angle too: the lines turn with the poses, within their own
trust region, as they do in the joint problem (:mod:`formqp.bench.baselines.nonconvex`);
a fixed line only lets the shape slide along it. The heading change is bounded by a
trust region ``|θ_k − θ̄_k| <= Δ``; the linearised rows of each line on each interval
share one slack ``s >= 0`` with an exact penalty ``μ Σ s`` (so every step is
feasible, whatever the iterate). A retry may add the linearisation's remainder bounds
to every row (2-D cones: ``|b| δ²/2`` for the rotation, ``|b| (Δφ)²/8`` for the
sagitta, and for the lines' turn and its product with the centroid's move), which
make each row a majorant of the true one, so a step with zero slack is truly
feasible. Conservative mode is the same QP without trust region, slacks or turning
lines, its rows on the centroid alone.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.linalg import lapack

from ..errors import InfeasibleError, SolverError
from ..geometry import rotation_matrix, sagitta
from ..qp.assembly import QP
from ..qp.rows import entry_columns, summed_csc
from ..solvers.base import Solution, Status
from .rows import Lines, Rows
from .setup import HeadingBlock, Setup

__all__ = ["HeadingCurvature", "Run", "StepColumns", "accepted_step", "heading_curvature",
           "row_curvature", "step_qp"]

#: Rows are tightened by this back-off (relative to the length scale) so that the
#: last step's linearisation error cannot show up as a violation; the dense check
#: accepts violations up to ``FEASIBLE_TOL`` (:mod:`formqp.obstacles.exact`).
BACKOFF = 1e-7

#: Whether a step QP carries the base QP's cost factor, so that a backend solves its
#: lifted form (node differences as unknowns under a diagonal cost). Measured with
#: Clarabel on door_pipe at K = 50 to 400: the same iterations, 4-36 % more time per
#: step, since the geometric rows, not the cost, decide the work; so steps are plain.
LIFTED = False

#: The share of the largest admissible weight of the rows' negative curvature that a
#: step uses (:func:`heading_curvature`): at the largest itself the step's cost would
#: be flat along one direction.
CURVATURE_MARGIN = 0.9
#: Halvings of the bisection for that weight.
CURVATURE_BISECTIONS = 8

#: The blocks of a step QP's vector, in order.
BLOCKS = ("z", "q", "w", "e", "f", "xi", "beta", "s")


@dataclass(frozen=True)
class StepColumns:
    """Where each block of unknowns sits in a step QP's vector ``(z, q, w, e, f, ξ, β, s)``.

    Attributes
    ----------
    z : slice
        The base QP's unknowns (centroids and headings, :class:`formqp.qp.IndexMap`).
    q, w : slice
        Remainder bounds ``q_k >= (θ_k − θ̄_k)²`` per node and ``w_i >= (φ_i − φ̄_i)²``
        per interval (empty unless the bounds are on).
    e, f : slice
        ``e_ℓ >= δ_ℓ²`` per line and ``f >= (Δc)²`` per node and axis (empty unless
        the bounds are on and the lines turn).
    xi, beta : slice
        Each turning line's angle times the length scale, and its offset from the
        obstacle's centroid (empty unless the lines turn).
    s : slice
        One slack per group of rows (empty in conservative mode).
    """

    z: slice
    q: slice
    w: slice
    e: slice
    f: slice
    xi: slice
    beta: slice
    s: slice
    n: int = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "n", self.s.stop)

    @classmethod
    def layout(cls, **sizes: int) -> StepColumns:
        """Consecutive blocks of the given sizes (``z`` first; absent blocks empty)."""
        edges = np.cumsum([0] + [sizes.get(b, 0) for b in BLOCKS])
        return cls(*(slice(int(a), int(b)) for a, b in itertools.pairwise(edges)))

    def read(self, x: NDArray[np.float64], block: str) -> NDArray[np.float64]:
        """The entries of block ``block`` (one of :data:`BLOCKS`) in a QP vector."""
        return x[getattr(self, block)]


class _Triplets:
    """Sparse entries of a block of ``m`` rows, gathered part by part. A step's blocks
    are joined by :func:`_join` into one matrix: one scipy construction per matrix
    and step, since a construction costs more than the arithmetic of a block."""

    def __init__(self, m: int) -> None:
        self.m = m
        self.r: list[NDArray] = []
        self.c: list[NDArray] = []
        self.v: list[NDArray] = []

    @classmethod
    def of(cls, M: sp.spmatrix) -> _Triplets:
        """The entries of a sparse matrix."""
        out = cls(M.shape[0])
        if M.format == "csc":
            out.add(M.indices, entry_columns(M), M.data)
        else:
            coo = M.tocoo()
            out.add(coo.row, coo.col, coo.data)
        return out

    def add(self, rows: NDArray, cols: NDArray, vals: NDArray | float) -> None:
        self.r.append(np.asarray(rows))
        self.c.append(np.asarray(cols))
        self.v.append(np.broadcast_to(vals, np.shape(rows)).astype(float))


def _join(blocks: list[_Triplets], n: int) -> sp.csc_matrix:
    """The blocks one above the other, ``n`` columns wide, as one CSC matrix (entries
    on one place add up)."""
    r: list[NDArray] = []
    c: list[NDArray] = []
    v: list[NDArray] = []
    start = 0
    for block in blocks:
        r.extend(x + start for x in block.r)
        c.extend(block.c)
        v.extend(block.v)
        start += block.m
    if not r:
        return sp.csc_matrix((start, n))
    return summed_csc(np.concatenate(r), np.concatenate(c), np.concatenate(v), (start, n))


@dataclass
class _Parts:
    """The step QP's rows beyond the base QP, as they are built."""

    cols: StepColumns
    main: _Triplets                   # the geometric rows, one per entry of ``rows``
    rhs: NDArray[np.float64]          # their upper bounds
    blocks: list[tuple[_Triplets, NDArray, NDArray, str]] = field(default_factory=list)
    # Rotated cones v >= d², d = d_rows x + d_off, for the remainder bounds.
    squares: list[tuple[_Triplets, NDArray, NDArray]] = field(default_factory=list)


def _segments(setup: Setup) -> int:
    """Segments between consecutive poses: the intervals, or a smooth plan's control
    poses less one (:class:`.setup.ControlPoses`)."""
    return int(setup.base.index.heading.size) - 1


def _columns(setup: Setup, rows: Rows, exact: bool, bounded: bool,
             turning: int) -> StepColumns:
    K = _segments(setup)
    return StepColumns.layout(
        z=setup.base.n, q=K + 1 if bounded else 0, w=K if bounded else 0,
        e=turning if bounded else 0, f=2 * (K + 1) if bounded and turning else 0,
        xi=turning, beta=turning, s=rows.groups if exact else 0)


def _linearised(setup: Setup, rows: Rows, heading: NDArray, cols: StepColumns,
                remainder: float) -> tuple[_Parts, NDArray]:
    """The rows linearised in the headings (rotation and sagitta), with their slack
    and, with ``remainder > 0``, their rotation and sagitta bounds; also ``R(θ̄)b``."""
    index = setup.base.index
    R = rows.size
    nrm = np.linalg.norm(rows.offset, axis=1)
    th = heading[rows.node]
    rb = np.einsum("rab,rb->ra", rotation_matrix(th), rows.offset)
    grad = np.einsum("ra,ra->r", rows.normal, np.stack([-rb[:, 1], rb[:, 0]], axis=1))
    rhs = rows.bound - np.einsum("ra,ra->r", rows.normal, rb) + grad * th
    rhs -= BACKOFF * setup.length_scale
    main = _Triplets(R)
    every = np.arange(R)
    main.add(every, index.centroid[rows.node, 0], rows.normal[:, 0])
    main.add(every, index.centroid[rows.node, 1], rows.normal[:, 1])
    main.add(every, index.heading[rows.node], grad)
    has = np.flatnonzero(rows.interval >= 0)
    i = rows.interval[has]
    phi = heading[i + 1] - heading[i]
    slope = nrm[has] * 0.5 * np.sin(0.5 * phi)
    rhs[has] -= nrm[has] * sagitta(phi) - slope * phi
    main.add(has, index.heading[i + 1], slope)
    main.add(has, index.heading[i], -slope)
    if cols.s.stop > cols.s.start:
        main.add(every, cols.s.start + rows.group, -1.0)
    if remainder > 0.0 and cols.q.stop > cols.q.start:
        main.add(every, cols.q.start + rows.node, 0.5 * remainder * nrm)
        main.add(has, cols.w.start + i, 0.125 * remainder * nrm[has])
    return _Parts(cols, main, rhs), rb


def _turning(setup: Setup, parts: _Parts, rows: Rows, rb: NDArray, centroid: NDArray,
             lines: Lines, line_trust: float, remainder: float) -> None:
    """Turn the obstacle rows with their lines: ``ψ_ℓ = ξ_ℓ / L`` within
    ``|ψ_ℓ − ψ̄_ℓ| <= line_trust``, free offset ``β_ℓ`` from the obstacle's centroid
    ``o_c``; ``n(ψ)·(o − o_c) <= β_ℓ`` for every obstacle vertex and
    ``n(ψ)·(p − o_c) >= β_ℓ + clearance`` for the shape, both linearised in ψ.

    With ``remainder > 0`` they carry the bounds of the line's turn: ``+ |c̄_k − o_c|
    e_ℓ / 2`` for the centroid's side, ``|(n(ψ) − n̄)·Δc| <= (L e_ℓ + |Δc|² / L) / 2``
    for the product of the two moves, ``|b| (q_k + e_ℓ)`` for the rotation (a function
    of ``θ − ψ``), and ``+ |o − o_c| e_ℓ / 2`` on the obstacle's rows.
    """
    cols, nl = parts.cols, lines.size
    L = setup.length_scale
    xi, beta, e, f = cols.xi.start, cols.beta.start, cols.e.start, cols.f.start
    on = np.flatnonzero(rows.line >= 0)
    line = rows.line[on]
    nbar = lines.normal()
    perp = np.stack([-nbar[:, 1], nbar[:, 0]], axis=1)
    # u·p with u = −n(ψ): d/dψ = −n⊥·p; the offset now comes in as β_ℓ, not as the
    # support of the current line.
    rel = centroid[rows.node[on]] + rb[on] - lines.ref[line]
    g_psi = -np.einsum("ra,ra->r", perp[line], rel) / L
    parts.rhs[on] += lines.support()[line] + g_psi * L * lines.angle[line]
    parts.main.add(on, xi + line, g_psi)
    parts.main.add(on, beta + line, 1.0)
    # n(ψ)·(o − o_c) <= β_ℓ, linearised: n̄·v + (ψ − ψ̄) n̄⊥·v <= β_ℓ.
    V = lines.verts.shape[1]
    ell = np.repeat(np.arange(nl), V)
    v = lines.verts.reshape(-1, 2)
    dv = np.einsum("ra,ra->r", perp[ell], v)
    tilt = _Triplets(ell.size)
    tilt.add(np.arange(ell.size), xi + ell, dv / L)
    tilt.add(np.arange(ell.size), beta + ell, -1.0)
    if remainder > 0.0:
        # Remainders with δ = ψ − ψ̄ (e_ℓ >= δ²), ε = θ_k − θ̄_k (q_k >= ε²) and
        # Δc = c_k − c̄_k (f_k >= Δc² per axis), for τ = L:
        #   −n(ψ)·(c̄ − o_c): |c̄ − o_c| δ²/2;   −(n(ψ) − n̄)·Δc: (τ δ² + |Δc|²/τ)/2;
        #   −n(ψ)·R(θ)b, a function of θ − ψ: |b| (ε − δ)²/2 <= |b| (ε² + δ²);
        #   n(ψ)·(o − o_c): |o − o_c| δ²/2.
        far = np.linalg.norm(centroid[rows.node[on]] - lines.ref[line], axis=1)
        nrm = np.linalg.norm(rows.offset[on], axis=1)
        node = rows.node[on]
        parts.main.add(on, e + line, remainder * (0.5 * far + 0.5 * L + nrm))
        parts.main.add(on, cols.q.start + node, 0.5 * remainder * nrm)
        parts.main.add(on, f + 2 * node, 0.5 * remainder / L)
        parts.main.add(on, f + 2 * node + 1, 0.5 * remainder / L)
        tilt.add(np.arange(ell.size), e + ell, 0.5 * remainder * np.linalg.norm(v, axis=1))
        lk = np.arange(nl)
        psi = _Triplets(nl)
        psi.add(lk, xi + lk, 1.0 / L)
        parts.squares.append((psi, -lines.angle, e + lk))
        k2 = np.arange(cols.f.stop - f)
        moved = _Triplets(k2.size)
        moved.add(k2, setup.base.index.centroid.ravel(), 1.0)
        parts.squares.append((moved, -centroid.ravel(), f + k2))
    parts.blocks.append((tilt, np.full(ell.size, -np.inf),
                         dv * lines.angle[ell] - np.einsum("ra,ra->r", nbar[ell], v),
                         "obstacle lines (linearised)"))
    turn = _Triplets(nl)
    turn.add(np.arange(nl), xi + np.arange(nl), 1.0)
    parts.blocks.append((turn, L * (lines.angle - line_trust), L * (lines.angle + line_trust),
                         f"obstacle line trust region ±{line_trust:.3g} rad"))


def _trust_and_slack(setup: Setup, parts: _Parts, heading: NDArray, trust: float) -> None:
    """The heading trust region on the inner nodes and the slacks' sign."""
    cols = parts.cols
    index, K = setup.base.index, _segments(setup)
    inner = np.arange(1, K)
    ns = cols.s.stop - cols.s.start
    region = _Triplets(inner.size)
    region.add(np.arange(inner.size), index.heading[inner], 1.0)
    parts.blocks.append((region, heading[inner] - trust, heading[inner] + trust,
                         f"heading trust region ±{trust:.3g} rad"))
    sign = _Triplets(ns)
    sign.add(np.arange(ns), cols.s.start + np.arange(ns), 1.0)
    parts.blocks.append((sign, np.zeros(ns), np.full(ns, np.inf), "slack >= 0"))


def _remainder_cones(setup: Setup, parts: _Parts, heading: NDArray
                     ) -> tuple[_Triplets, NDArray, _Triplets, NDArray]:
    """``(G, g, H, η)`` of the rotated cones ``v >= d²`` of the remainder bounds, as
    ``|(2d, v − 1)| <= v + 1``: the turning lines' (if any), then ``q`` and ``w``."""
    cols = parts.cols
    index, K = setup.base.index, _segments(setup)
    k, kk = np.arange(K + 1), np.arange(K)
    node = _Triplets(K + 1)
    node.add(k, index.heading, 1.0)
    turn = _Triplets(K)
    turn.add(kk, index.heading[1:], 1.0)
    turn.add(kk, index.heading[:-1], -1.0)
    squares = [*parts.squares, (node, -heading, cols.q.start + k),
               (turn, -np.diff(heading), cols.w.start + kk)]
    d_off = np.concatenate([o for _, o, _ in squares])
    v_col = np.concatenate([c for _, _, c in squares])
    m = v_col.size
    # Cone j's rows are 2j (2d_j) and 2j + 1 (v_j − 1).
    G, start = _Triplets(2 * m), 0
    for d, _, _ in squares:
        for r, c, v in zip(d.r, d.c, d.v, strict=True):
            G.add(2 * (r + start), c, 2.0 * v)
        start += d.m
    G.add(2 * np.arange(m) + 1, v_col, 1.0)
    H = _Triplets(m)
    H.add(np.arange(m), v_col, 1.0)
    return G, np.stack([2.0 * d_off, np.full(m, -1.0)], axis=1).ravel(), H, np.ones(m)


@dataclass(frozen=True)
class HeadingCurvature:
    r"""The heading block of a step's Lagrangian Hessian, ``W = Σ_r λ_r ∇²_θθ g_r``
    over the geometric rows ``g_r <= 0`` at the current headings, with their
    multipliers ``λ_r`` from the last accepted step: a symmetric tridiagonal matrix
    over the poses, ``diag`` (K + 1) and ``off`` (K), built by
    :func:`heading_curvature`.

    The step QP adds ``½ (θ − θ̄)ᵀ W (θ − θ̄)`` to its cost, which makes it the SQP
    step in the headings. (Without it the rows' curvature is missing from the model:
    where a plan slides along an obstacle, as the pipe under the box off the line,
    each step was 0.65 of the one before, along one direction.)
    """

    diag: NDArray[np.float64]
    off: NDArray[np.float64]

    def times(self, d: NDArray[np.float64]) -> NDArray[np.float64]:
        """``W d``."""
        out = self.diag * d
        out[:-1] += self.off * d[1:]
        out[1:] += self.off * d[:-1]
        return out

    def quadratic(self, d: NDArray[np.float64]) -> float:
        """``½ dᵀ W d``."""
        return float(0.5 * (d @ self.times(d)))

    def added(self, block: HeadingBlock, data: NDArray[np.float64]) -> NDArray[np.float64]:
        """The data of the base cost plus ``W`` (``data``: the base cost's, whose
        pattern holds the heading tridiagonal, :class:`.setup.HeadingBlock`)."""
        out = data.copy()
        out[block.diag] += self.diag
        out[block.up] += self.off
        out[block.lo] += self.off
        return out


def row_curvature(rows: Rows, multipliers: NDArray[np.float64], heading: NDArray[np.float64]
                  ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The second derivatives in the headings of ``Σ_r λ_r g_r``: per pose, the rows'
    rotation ``Σ λ_r (−u_r·R(θ_k) b_r)``, and per interval, the sagittas'
    ``Σ λ_r |b_r| cos(φ_i / 2) / 4`` (its Hessian block is that times
    ``[[1, −1], [−1, 1]]`` on the interval's two poses)."""
    active = multipliers > 0.0
    lam, node = multipliers[active], rows.node[active]
    rb = np.einsum("rab,rb->ra", rotation_matrix(heading[node]), rows.offset[active])
    rotation = np.bincount(node, lam * -np.einsum("ra,ra->r", rows.normal[active], rb),
                           minlength=heading.size).astype(float, copy=False)
    interval = rows.interval[active]
    has = interval >= 0
    i = interval[has]
    bend = lam[has] * np.linalg.norm(rows.offset[active][has], axis=1) \
        * 0.25 * np.cos(0.5 * (heading[i + 1] - heading[i]))
    return rotation, np.bincount(i, bend, minlength=heading.size - 1).astype(float, copy=False)


def heading_curvature(setup: Setup, rows: Rows, multipliers: NDArray[np.float64],
                      heading: NDArray[np.float64]) -> HeadingCurvature | None:
    """The curvature of ``rows`` (:class:`HeadingCurvature`) at ``heading``, with
    ``multipliers`` one per row; None when the base cost's heading block is not its
    own (:attr:`.setup.Setup.heading_block`) or no row is active.

    Row r's rotation ``u·R(θ_k) b`` has second derivative ``−u·R(θ̄_k) b`` in
    ``θ_k``; its sagitta ``|b| (1 − cos(φ/2))`` has ``|b| cos(φ/2) / 4`` in
    ``φ = θ_{i+1} − θ_i`` (:func:`row_curvature`). The sagitta's part and the
    rotation's positive part are
    positive semidefinite; the rotation's negative part (a row that bends away from
    its line) is weighted by :data:`CURVATURE_MARGIN` times the largest weight in
    [0, 1] that keeps the base cost plus ``W`` positive definite on the inner
    headings (a bisection, each trial a banded Cholesky factorisation), so that the
    step QP stays convex.
    """
    block = setup.heading_block
    if block is None or not (multipliers > 0.0).any():
        return None
    band = block.band
    rotation, sag = row_curvature(rows, multipliers, heading)
    firm = np.maximum(rotation, 0.0)
    firm[:-1] += sag
    firm[1:] += sag
    soft = np.minimum(rotation, 0.0)
    width = band.shape[0] - 1

    def definite(weight: float) -> bool:
        ab = band.copy()
        ab[width] += (firm + weight * soft)[1:-1]
        ab[width - 1, 1:] -= sag[1:-1]
        return int(lapack.dpbtrf(ab, lower=0, overwrite_ab=1)[1]) == 0

    weight = 1.0
    if soft[1:-1].any() and not definite(1.0):
        lo, hi = 0.0, 1.0
        for _ in range(CURVATURE_BISECTIONS):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if definite(mid) else (lo, mid)
        weight = CURVATURE_MARGIN * lo
    return HeadingCurvature(firm + weight * soft, -sag)


def _pad(P: sp.spmatrix, n: int, data: NDArray[np.float64] | None = None) -> sp.csc_matrix:
    """Square ``P`` (with ``data`` instead of its own, if given) with zero rows and
    columns up to ``n``."""
    P = sp.csc_matrix(P)
    indptr = np.concatenate([P.indptr, np.full(n - P.shape[1], P.indptr[-1])])
    return sp.csc_matrix((P.data if data is None else data, P.indices, indptr), shape=(n, n))


def step_qp(setup: Setup, rows: Rows, centroid: NDArray, heading: NDArray,
             trust: float | None, penalty: float, remainder: float = 1.0,
             lines: Lines | None = None, line_trust: float = 0.0, lifted: bool = LIFTED,
             curvature: HeadingCurvature | None = None) -> tuple[QP, StepColumns]:
    r"""The base QP plus the rows linearised about (centroid, heading), and its columns.

    .. math::

        \min_x \; \tfrac12 z^\top P z + \tfrac12 (θ − θ̄)^\top W (θ − θ̄)
        + μ \textstyle\sum_g s_g \quad \text{s.t.} \quad
        \text{the base rows and cones}, \quad
        a_r^\top x \le γ_r - \text{back-off} \;\; (\text{one per geometric row } r), \\
        |θ_k − θ̄_k| \le Δ, \quad s \ge 0, \quad
        |ξ_ℓ / L − ψ̄_ℓ| \le Δ_ψ, \quad \text{the lines' tilt rows}, \quad
        \lVert (2 d_j, v_j − 1) \rVert_2 \le v_j + 1 \;\; (v_j \ge d_j^2),

    with ``x = (z, q, w, e, f, ξ, β, s)`` (:class:`StepColumns`). With ``trust``
    (exact mode) the heading trust region ``Δ`` and one slack ``s_g >= 0`` per group
    of rows (one line or region edge on one interval, at both ends and every vertex),
    penalised by ``penalty · s_g``. With ``lines`` and ``line_trust > 0`` the
    obstacle lines turn too (:func:`_turning`). With ``remainder > 0`` each row
    carries the bounds that make it a majorant of the true row for any step:

    * rotation: ``|u·(R(θ)b − R(θ̄)b − ε J R(θ̄)b)| <= |b| ε²/2``, so ``+ |b| q_k / 2``
      on a fixed line (``|b| (q_k + e_ℓ)`` on a turning one);
    * sagitta: its second derivative is at most 1/4, so ``+ |b| w_i / 8``;

    so a step with zero slack meets the true rows, not only their linearisation, and
    the bounds vanish as the steps shrink. With ``lifted`` the QP carries the base
    QP's cost factor ``P = Fᵀ diag(w) F``, widened by zero columns, so a backend can
    solve its lifted form (see :data:`LIFTED`). ``W`` is ``curvature``
    (:class:`HeadingCurvature`; zero without it), written without its constant
    ``½ θ̄ᵀ W θ̄``; with it the QP carries no cost factor.
    """
    base = setup.base
    exact = trust is not None
    # The remainder cones are only needed while the bounds are on.
    bounded = exact and remainder > 0.0
    turning = exact and lines is not None and lines.size > 0 and line_trust > 0.0
    cols = _columns(setup, rows, exact, bounded,
                    lines.size if turning and lines is not None else 0)
    n = cols.n
    parts, rb = _linearised(setup, rows, heading, cols, remainder if bounded else 0.0)
    if exact:
        assert trust is not None
        _trust_and_slack(setup, parts, heading, trust)
    if turning:
        assert lines is not None
        _turning(setup, parts, rows, rb, centroid, lines, line_trust,
                 remainder if bounded else 0.0)
    names = [what for _, _, _, what in parts.blocks]
    if exact:
        # After the trust region and the slacks, whether or not its cones are there.
        names.insert(2, "remainder bounds of the linearisation")
    labels = (*base.labels, *names)
    blocks = [_Triplets.of(base.A), parts.main]
    lower, upper = [base.l, np.full(rows.size, -np.inf)], [base.u, parts.rhs]
    owner = [base.row_owner, rows.owner]
    for i, (block, lo, hi, _) in enumerate(parts.blocks):
        blocks.append(block)
        lower.append(lo)
        upper.append(hi)
        owner.append(np.full(block.m, len(base.labels) + i + (exact and i >= 2)))
    G, g, H, eta, cone_owner = [_Triplets.of(base.G)], base.g, [_Triplets.of(base.H)], \
        base.eta, base.cone_owner
    if bounded:
        G2, g2, H2, eta2 = _remainder_cones(setup, parts, heading)
        G.append(G2)
        H.append(H2)
        g, eta = np.r_[g, g2], np.r_[eta, eta2]
        cone_owner = np.r_[cone_owner, np.full(eta2.size, len(base.labels) + 2)]
    q = np.zeros(n)
    q[cols.z] = base.q
    q[cols.s] = penalty
    data = None
    if curvature is not None:
        heading_block = setup.heading_block
        assert heading_block is not None, "a step's curvature comes with its block"
        data = curvature.added(heading_block, sp.csc_matrix(base.P).data)
        q[base.index.heading] -= curvature.times(heading)
    P = _pad(base.P, n, data)
    factor = None if base.cost_factor is None or not lifted or curvature is not None \
        else _join([_Triplets.of(base.cost_factor)], n)
    qp = QP(P=P, q=q, A=_join(blocks, n), l=np.concatenate(lower),
            u=np.concatenate(upper), G=_join(G, n), g=g, H=_join(H, n), eta=eta,
            row_owner=np.concatenate(owner), cone_owner=cone_owner, labels=labels,
            index=base.index, problem=setup.problem, cost_factor=factor,
            cost_weights=None if factor is None else base.cost_weights)
    return qp, cols


def accepted_step(setup: Setup, solution: Solution, what: str) -> NDArray[np.float64]:
    """The QP vector of a usable step, else the matching error."""
    if solution.status is Status.PRIMAL_INFEASIBLE:
        named = solution.infeasible
        raise InfeasibleError(
            f"{what}: the constraints admit no plan ({solution.solver}: "
            f"{solution.native_status}); constraints involved: "
            f"{', '.join(named) or 'not named by the solver'}", constraints=named)
    if solution.x is None or solution.status not in (Status.OPTIMAL, Status.INACCURATE):
        hint = ("; raise its iteration limit in settings"
                if solution.status is Status.MAX_ITERATIONS else "")
        raise SolverError(f"{what}: {solution.solver} returned no usable step: status "
                          f"{solution.status.value} ({solution.native_status}){hint}")
    return solution.x


@dataclass
class Run:
    """What one run of a mode (a single QP, or an SCP run) ends with."""

    centroid: NDArray[np.float64]
    heading: NDArray[np.float64]
    cost: float
    solution: Solution
    converged: bool
    trust: float
    accepted: int
    violation: float
    worst: str
    slack: float
    history: list[float]
    stalled: bool = False            # the steps settled (or could not go on)
    angles: NDArray[np.float64] | None = None   # the obstacle lines at the end
