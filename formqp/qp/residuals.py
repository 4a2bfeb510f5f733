r"""Optimality residuals of a point of a :class:`~formqp.qp.assembly.QP`, written once.

Every backend, :class:`~formqp.solvers.base.Solution` and the comparison report judge
answers with these functions. With row multipliers ``y`` and cone multipliers
``λ_j = (λ_{j0}, λ_{j1}, λ_{j2})`` in the second-order cone, the KKT conditions of

.. math::

    \min \tfrac12 z^\top P z + q^\top z \quad\text{s.t.}\quad l \le A z \le u, \quad
    \lVert G_j z + g_j \rVert \le h_j^\top z + \eta_j

are stationarity :math:`P z + q + A^\top y - \sum_j (h_j \lambda_{j0} + G_j^\top
\lambda_{j,1:2}) = 0` and a zero gap :math:`z^\top P z + q^\top z + \sigma_{[l,u]}(y)
+ \sum_j (\eta_j \lambda_{j0} + g_j^\top \lambda_{j,1:2})`, with the support function
:math:`\sigma_{[l,u]}(y) = \sum_i u_i y_i^+ - l_i y_i^-` (y > 0 on an upper bound).

The primal residual judges each row in its own units: a rate row or speed cone bounds
a displacement, rate × h, so its violation is divided by h (:attr:`QP.row_unit`), and
it is relative to the largest bound among the rows of the same unit. A limit of
5 m/s is then held to 5e-6 m/s at the tolerance 1e-6, whatever the step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import NDArray

from .assembly import POLYGON_SIDES, QP
from .rows import PatternCache, matvec, rmatvec

__all__ = ["Multipliers", "dual_checks", "dual_residual", "duality_gap", "estimated_residuals",
           "primal_residual", "violations"]


def _rows(qp: QP, polygon: bool) -> tuple[sp.csc_matrix, NDArray, NDArray, NDArray]:
    """``(A, l, u, unit)`` of the linear rows: with each cone as its inscribed polygon
    when ``polygon`` (what a backend without cones solved)."""
    row_unit = np.ones(qp.A.shape[0]) if qp.row_unit is None else qp.row_unit
    if not polygon or not qp.n_cones:
        return qp.A, qp.l, qp.u, row_unit
    A, lower, upper, _ = qp.polygon_rows
    return A, lower, upper, np.concatenate([row_unit, np.repeat(_cone_unit(qp),
                                                                POLYGON_SIDES)])


def _cone_unit(qp: QP) -> NDArray:
    return np.ones(qp.n_cones) if qp.cone_unit is None else qp.cone_unit


#: The rows of each unit, by the units' layout: the same for every plan of a layout.
_UNIT_GROUPS: PatternCache[tuple[NDArray[np.intp], NDArray[np.intp]] | None] = PatternCache(64)


def _unit_groups(unit: NDArray) -> tuple[NDArray[np.intp], NDArray[np.intp]] | None:
    """``(order, starts)``: the rows sorted by unit and where each unit's run begins in
    that order; None when every row has the same unit."""
    def build() -> tuple[NDArray[np.intp], NDArray[np.intp]] | None:
        order = np.argsort(unit, kind="stable")
        ordered = unit[order]
        starts = np.flatnonzero(np.r_[True, ordered[1:] != ordered[:-1]])
        return None if starts.size == 1 else (order, starts)

    return _UNIT_GROUPS.get(unit.tobytes(), build)


def _relative(viol: NDArray, bound: NDArray, unit: NDArray) -> float:
    """Largest ``viol_i / unit_i`` over ``max(1, bound_j / unit_j)``, the largest bound
    among the rows of the same unit (``bound``: each row's size, finite and >= 0, 0 for
    a row without a finite bound)."""
    if not viol.size:
        return 0.0
    # Dividing by a positive unit keeps the order of a unit's values, so each unit's
    # largest ratio is its largest value over the unit, as the definition reads.
    v = viol / unit
    size = bound / unit
    groups = _unit_groups(unit)
    if groups is None:
        return float(v.max()) / max(1.0, float(size.max()))
    order, starts = groups
    worst = np.maximum.reduceat(v[order], starts)
    return float((worst / np.maximum(1.0, np.maximum.reduceat(size[order], starts))).max())


def violations(qp: QP, z: NDArray, polygon: bool = False) -> tuple[NDArray, NDArray]:
    """Absolute violations at ``z``: of each linear row, and of each cone (empty with
    ``polygon``, whose rows replace the cones)."""
    A, lower, upper, _ = _rows(qp, polygon)
    az = matvec(A, z)
    rows = np.maximum(0.0, np.maximum(lower - az, az - upper))
    if polygon or not qp.n_cones:
        return rows, np.zeros(0)
    v = (matvec(qp.G, z) + qp.g).reshape(-1, 2)
    cones = np.maximum(0.0, np.hypot(v[:, 0], v[:, 1]) - (matvec(qp.H, z) + qp.eta))
    return rows, cones


def primal_residual(qp: QP, z: NDArray, polygon: bool = False) -> float:
    """Relative primal residual of ``z``: each row's and cone's violation in its own
    units, over the data's size in those units (see the module docstring)."""
    _, lower, upper, unit = _rows(qp, polygon)
    rows, cones = violations(qp, z, polygon)
    # The larger finite bound of each row (0 for a row with none).
    bound = np.maximum(np.where(np.isfinite(lower), np.abs(lower), 0.0),
                       np.where(np.isfinite(upper), np.abs(upper), 0.0))
    res = _relative(rows, bound, unit)
    if cones.size:
        g = np.abs(qp.g).reshape(-1, 2).max(axis=1)
        size = np.maximum(np.abs(qp.eta), g)
        res = max(res, _relative(cones, np.where(np.isfinite(size), size, 0.0),
                                 _cone_unit(qp)))
    return res


@dataclass(frozen=True, eq=False)
class Multipliers:
    """A solver's multipliers, in the sign convention of the module docstring.

    Attributes
    ----------
    rows : ndarray, shape (m,)
        One per linear row (of the polygon rows with ``polygon``).
    cones : ndarray, shape (p, 3), or None
        ``(λ0, λ1, λ2)`` per cone; None with ``polygon``.
    polygon : bool
        The backend solved the inscribed polygons instead of the cones.
    """

    rows: NDArray[np.float64]
    cones: NDArray[np.float64] | None = None
    polygon: bool = False


def _stationarity(qp: QP, z: NDArray, mult: Multipliers, pz: NDArray | None = None
                  ) -> NDArray:
    """``Pz + q + Aᵀy − Σ (h_j λ_j0 + G_jᵀ λ_j,1:2)`` (``pz``: P z when known), the
    transposes applied through the matrices' patterns, never built."""
    A = _rows(qp, mult.polygon)[0]
    r = (matvec(qp.P, z) if pz is None else pz) + qp.q + rmatvec(A, mult.rows)
    if mult.cones is not None and mult.cones.size:
        r -= rmatvec(qp.H, mult.cones[:, 0]) + rmatvec(qp.G, mult.cones[:, 1:].ravel())
    return np.asarray(r)


def dual_residual(qp: QP, z: NDArray, mult: Multipliers) -> float:
    """``‖Pz + q + Aᵀy − Σ (h_j λ_j0 + G_jᵀ λ_j,1:2)‖∞ / max(1, ‖Pz‖∞)``."""
    return dual_checks(qp, z, mult)[0]


def duality_gap(qp: QP, z: NDArray, mult: Multipliers) -> float:
    """``|zᵀPz + qᵀz + σ(y) + Σ (η_j λ_j0 + g_jᵀ λ_j,1:2)| / max(1, |½zᵀPz + qᵀz|)``;
    a multiplier on an absent (infinite) bound adds nothing."""
    return dual_checks(qp, z, mult)[1]


def dual_checks(qp: QP, z: NDArray, mult: Multipliers) -> tuple[float, float]:
    """:func:`dual_residual` and :func:`duality_gap` in one pass (one product P z, the
    rows read once): what a solve's verdict asks for."""
    _, lower, upper, _ = _rows(qp, mult.polygon)
    pz = matvec(qp.P, z)
    scale = max(1.0, float(np.abs(pz).max(initial=0.0)))
    dual = float(np.abs(_stationarity(qp, z, mult, pz)).max(initial=0.0)) / scale
    y = mult.rows
    up, lo = np.isfinite(upper), np.isfinite(lower)
    support = upper[up] @ np.maximum(y[up], 0.0) + lower[lo] @ np.minimum(y[lo], 0.0)
    zpz, qz = float(z @ pz), float(qp.q @ z)
    gap = zpz + qz + float(support)
    if mult.cones is not None and mult.cones.size:
        gap += float(qp.eta @ mult.cones[:, 0] + qp.g @ mult.cones[:, 1:].ravel())
    return dual, abs(gap) / max(1.0, abs(0.5 * zpz + qz))


# ---------------------------------------------------------------------------
# Without the solver's multipliers (the comparison report judges every solver alike)

#: Constraints within this slack (relative to the data scale, on top of the violation)
#: may carry a multiplier; the complementarity gap charges any slack.
_ACTIVE_TOL = 1e-4
#: Tikhonov weight (relative) that keeps JJᵀ invertible with redundant active rows.
_REGULARISATION = 1e-15


def estimated_residuals(qp: QP, z: NDArray, polygon: bool = False) -> tuple[float, float,
                                                                             float]:
    r"""Relative primal residual, dual residual and complementarity gap of ``z``,
    computed from the problem data and ``z`` alone, without the solver's multipliers.

    The constraints nearly active at ``z`` (slack within ``1e-4·scale`` plus the
    violation) get multipliers ``y`` that minimise the squared relative stationarity
    error ``‖Pz + q + Jᵀy‖`` plus the squared relative complementarity error, with
    ``y >= 0`` on inequalities (a multiplier that comes out negative is dropped and
    the rest solved again) and cone multipliers in the dual cone. The returned values
    are

    - primal: :func:`primal_residual`;
    - dual: ``‖Pz + q + Jᵀy‖∞ / max(1, ‖Pz + q‖∞)``;
    - gap: the complementarity ``Σ y_i |slack_i| + Σ_j |s_jᵀλ_j|`` over
      ``max(1, |½zᵀPz + qᵀz|)``, with ``s_j = (H_j z + η_j, G_j z + g_j)``.

    Since ``y`` is one admissible choice, dual and gap are upper bounds on what the
    best multipliers would give: a small value certifies near-optimality, a large
    one may overstate the error only where the active set is degenerate.
    ``polygon``: judge the inscribed polygon rows instead of the cones.
    """
    A, lower, upper, _ = _rows(qp, polygon)
    A = sp.csr_matrix(A)
    P, q, scale = qp.P, qp.q, qp.scale
    az = A @ z
    grad = P @ z + q
    objective = float(0.5 * z @ (P @ z) + q @ z)
    rows, cones = violations(qp, z, polygon)
    has_cones = cones.size > 0
    active = _ACTIVE_TOL * scale + max(float(rows.max(initial=0.0)),
                                       float(cones.max(initial=0.0)))
    eq = np.isfinite(lower) & (lower == upper)
    up = ~eq & np.isfinite(upper) & (upper - az <= active)
    lo = ~eq & np.isfinite(lower) & (az - lower <= active)
    blocks: list[sp.spmatrix] = [A[eq], A[up], -A[lo]]
    slacks = [np.zeros(int(eq.sum())), np.abs(upper[up] - az[up]), np.abs(az[lo] - lower[lo])]
    free_parts = [np.ones(int(eq.sum()), bool), np.zeros(int(up.sum() + lo.sum()), bool)]
    on = np.zeros(0, dtype=np.int64)
    if has_cones:
        G, H = qp.G, qp.H
        v = (G @ z + qp.g).reshape(-1, 2)
        norm = np.linalg.norm(v, axis=1)
        t = H @ z + qp.eta
        # A cone multiplier (λ0, λ1) with |λ1| <= λ0 is written λ1 = −μ v̂ + ν v̂⊥,
        # λ0 = √(μ² + ν²): μ >= 0 along the gradient of |v| − t, ν free. The gap
        # then charges a misaligned λ1 quadratically, as conic solvers' own gap does.
        on = np.flatnonzero((t - norm <= active) & (norm > 0.0))
        unit = v[on] / norm[on, None]
        cols = np.stack([2 * on, 2 * on + 1], 1).ravel()
        rr = np.repeat(np.arange(on.size), 2)
        along = sp.csr_matrix((unit.ravel(), (rr, cols)), shape=(on.size, G.shape[0]))
        perp = sp.csr_matrix((np.stack([-unit[:, 1], unit[:, 0]], 1).ravel(), (rr, cols)),
                             shape=(on.size, G.shape[0]))
        Hon = sp.csr_matrix(H)[on]
        blocks += [along @ G - Hon, -(perp @ G)]
        free_parts += [np.zeros(on.size, bool), np.ones(on.size, bool)]
    J = sp.vstack(blocks, format="csr")
    free = np.concatenate(free_parts)
    m = J.shape[0] - 2 * on.size
    row_slack = np.concatenate([*slacks, np.abs(t[on] - norm[on]) if on.size else [],
                                np.zeros(on.size)])
    # Weight on a slack row's multiplier, in the units of the relative dual residual.
    weight = row_slack * max(1.0, float(np.abs(grad).max(initial=0.0))) / max(
        1.0, abs(objective))
    y = _least_squares_multipliers(J, grad, free, weight)
    residual = grad + J.T @ y
    gap = float(np.abs(y[:m]) @ row_slack[:m])
    if on.size:
        mu, nu = y[m:m + on.size], y[m + on.size:]
        lam0 = np.hypot(mu, nu)
        # The λ0 actually needed is √(μ² + ν²), not μ: charge the difference.
        residual -= Hon.T @ (lam0 - mu)
        gap += float(np.abs(t[on] * lam0 - norm[on] * mu).sum())
    dual = float(np.abs(residual).max(initial=0.0)) / max(
        1.0, float(np.abs(grad).max(initial=0.0)))
    gap /= max(1.0, abs(objective))
    return primal_residual(qp, z, polygon), dual, gap


def _least_squares_multipliers(J: sp.csr_matrix, grad: NDArray, free: NDArray[np.bool_],
                               weight: NDArray, rounds: int = 20) -> NDArray:
    """``y`` minimising ``‖grad + Jᵀy‖² + Σ (weight_i y_i)²`` with ``y >= 0`` where not
    ``free``: stationarity and complementarity (weight ∝ slack) at once, so that rows
    that are nearly but not quite active get a multiplier only where it pays."""
    y = np.zeros(J.shape[0])
    keep = np.ones(J.shape[0], dtype=bool)
    for _ in range(rounds):
        rows = np.flatnonzero(keep)
        if not rows.size:
            break
        Jk = J[rows]
        M = (Jk @ Jk.T + sp.diags(weight[rows] ** 2)).tocsc()
        b = -(Jk @ grad)
        delta = _REGULARISATION * max(1.0, float(M.diagonal().max(initial=0.0)))
        solve = spla.factorized((M + delta * sp.identity(rows.size, format="csc")).tocsc())
        yk = solve(b)
        # One step of iterative refinement recovers what the regularisation costs.
        yk += solve(b - M @ yk)
        negative = (yk < 0.0) & ~free[rows]
        y[:] = 0.0
        y[rows] = yk
        if not negative.any():
            break
        keep[rows[negative]] = False
    y[~free & (y < 0.0)] = 0.0
    return y
