"""Residuals of a point on a QP, computed from the problem data and the point alone.

The comparison judges every answer by these, never by the solver's own report:
:func:`optimality_residuals` for a point of the reduced QP, :func:`qp_residuals` on
the problem a backend actually solved, :func:`full_problem_residual` for a path of
the full 2N-state problem.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import NDArray

from ..qp.assembly import QP

__all__ = ["full_problem_residual", "optimality_residuals", "qp_residuals"]

# Constraints within this slack (relative to the data scale, on top of the primal
# residual) may carry a multiplier; the complementarity gap charges any slack.
_ACTIVE_TOL = 1e-4
# Tikhonov weight (relative) that keeps JJᵀ invertible with redundant active rows.
_REGULARISATION = 1e-15


def optimality_residuals(P: sp.spmatrix, q: NDArray, A: sp.spmatrix, lower: NDArray,
                         upper: NDArray, z: NDArray, scale: float,
                         G: sp.spmatrix | None = None, g: NDArray | None = None,
                         H: sp.spmatrix | None = None, eta: NDArray | None = None
                         ) -> tuple[float, float, float]:
    r"""Relative primal residual, dual residual and complementarity gap of ``z``.

    Computed from the problem data and ``z`` alone, without the solver's multipliers:
    the constraints nearly active at ``z`` (slack within ``1e-4·scale`` plus the
    primal residual) get multipliers ``y`` that minimise the squared relative
    stationarity error ``‖Pz + q + Jᵀy‖`` plus the squared relative complementarity
    error, with ``y >= 0`` on inequalities (a multiplier that comes out negative is
    dropped and the rest solved again) and cone multipliers in the dual cone. The
    returned values are

    - primal: largest row or cone violation / ``scale``;
    - dual: ``‖Pz + q + Jᵀy‖∞ / max(1, ‖Pz + q‖∞)``;
    - gap: the complementarity ``Σ y_i |slack_i| + Σ_j |s_jᵀλ_j|`` over
      ``max(1, |½zᵀPz + qᵀz|)``, with ``s_j = (H_j z + η_j, G_j z + g_j)``.

    Since ``y`` is one admissible choice, dual and gap are upper bounds on what the
    best multipliers would give: a small value certifies near-optimality, a large
    one may overstate the error only where the active set is degenerate.

    Parameters
    ----------
    P, q, A, lower, upper
        The QP ``min ½zᵀPz + qᵀz`` s.t. ``lower <= Az <= upper``.
    z : ndarray
        The point to judge.
    scale : float
        Size of the data (:attr:`formqp.qp.QP.scale`).
    G, g, H, eta : optional
        Norm cones ``‖G_j z + g_j‖ <= H_j z + η_j`` (two rows of G per cone).
    """
    A = sp.csr_matrix(A)
    az = A @ z
    grad = P @ z + q
    objective = float(0.5 * z @ (P @ z) + q @ z)
    viol = float(np.maximum(lower - az, az - upper).max(initial=0.0))
    has_cones = eta is not None and eta.size > 0
    if has_cones:
        assert G is not None and g is not None and H is not None
        v = (G @ z + g).reshape(-1, 2)
        norm = np.linalg.norm(v, axis=1)
        t = H @ z + eta
        viol = max(viol, float(np.maximum(0.0, norm - t).max(initial=0.0)))
    primal = max(0.0, viol)
    active = _ACTIVE_TOL * scale + primal
    eq = np.isfinite(lower) & (lower == upper)
    up = ~eq & np.isfinite(upper) & (upper - az <= active)
    lo = ~eq & np.isfinite(lower) & (az - lower <= active)
    blocks: list[sp.spmatrix] = [A[eq], A[up], -A[lo]]
    slacks = [np.zeros(int(eq.sum())), np.abs(upper[up] - az[up]), np.abs(az[lo] - lower[lo])]
    free_parts = [np.ones(int(eq.sum()), bool), np.zeros(int(up.sum() + lo.sum()), bool)]
    on = np.zeros(0, dtype=np.int64)
    if has_cones:
        assert G is not None and H is not None
        # A cone multiplier (λ0, λ1) with |λ1| <= λ0 is written λ1 = −μ v̂ + ν v̂⊥,
        # λ0 = √(μ² + ν²): μ >= 0 along the gradient of |v| − t, ν free. The gap
        # then charges a misaligned λ1 quadratically, as conic solvers' own gap does.
        on = np.flatnonzero((t - norm <= active) & (norm > 0.0))
        unit = v[on] / norm[on, None]
        cols = np.stack([2 * on, 2 * on + 1], 1).ravel()
        rows = np.repeat(np.arange(on.size), 2)
        along = sp.csr_matrix((unit.ravel(), (rows, cols)), shape=(on.size, G.shape[0]))
        perp = sp.csr_matrix((np.stack([-unit[:, 1], unit[:, 0]], 1).ravel(), (rows, cols)),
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
    y = _multipliers(J, grad, free, weight)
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
    return primal / scale, dual, gap


def _multipliers(J: sp.csr_matrix, grad: NDArray, free: NDArray[np.bool_],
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


def qp_residuals(qp: QP, z: NDArray, polygon: bool) -> tuple[float, float, float]:
    """Residuals of ``z`` on the problem the backend solved: with the inscribed
    polygons in place of the cones when it has no cones."""
    if polygon and qp.n_cones:
        A, lower, upper, _ = qp.polyhedral()
        return optimality_residuals(qp.P, qp.q, A, lower, upper, z, qp.scale)
    return optimality_residuals(qp.P, qp.q, qp.A, qp.l, qp.u, z, qp.scale,
                                qp.G, qp.g, qp.H, qp.eta)


def full_problem_residual(start: NDArray, goal: NDArray, positions: NDArray,
                          edges: NDArray) -> float:
    """Relative primal residual of a full-problem path: start and goal positions and
    the squared lengths of the rigidity edges at every node, over the data scale."""
    s, g = start, goal
    err = max(float(np.abs(positions[0] - s).max()), float(np.abs(positions[-1] - g).max()))
    if edges.size:
        a, b = edges[:, 0], edges[:, 1]
        d0 = np.sum((s[a] - s[b]) ** 2, axis=1)
        d = np.sum((positions[:, a] - positions[:, b]) ** 2, axis=-1)
        err = max(err, float(np.abs(d - d0).max()))
        scale = max(1.0, float(np.abs(np.concatenate([s.ravel(), g.ravel()])).max()),
                    float(d0.max()))
    else:
        scale = max(1.0, float(np.abs(np.concatenate([s.ravel(), g.ravel()])).max()))
    return err / scale
