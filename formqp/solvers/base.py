"""What every backend returns: a :class:`Solution` with a status formqp decided."""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import SolverError
from ..qp.assembly import QP

__all__ = ["RESIDUAL_TOL", "Solution", "Status", "check_settings", "judge"]

#: A solver answer counts as optimal only if formqp's own primal residual, dual
#: residual and duality gap are below this (relative to the problem's scale).
RESIDUAL_TOL = 1e-6


class Status(enum.Enum):
    """Outcome of a solve, mapped from each solver's own codes."""

    OPTIMAL = "optimal"
    INACCURATE = "inaccurate"  # the solver stopped, but formqp's residual check failed
    PRIMAL_INFEASIBLE = "primal_infeasible"
    DUAL_INFEASIBLE = "dual_infeasible"
    MAX_ITERATIONS = "max_iterations"
    TIME_LIMIT = "time_limit"
    NUMERICAL_ERROR = "numerical_error"
    UNSOLVED = "unsolved"


@dataclass(frozen=True, eq=False)
class Solution:
    """A backend's answer to a :class:`~formqp.qp.QP`.

    Attributes
    ----------
    solver : str
        Backend name (``"clarabel"``, ``"osqp"``, ``"cvxpy/CLARABEL"``, ...).
    status : Status
        OPTIMAL only when the solver reported success *and* formqp's residuals pass.
    native_status : str
        The solver's own status, verbatim.
    x : ndarray, shape (n,), or None
        The QP vector (None when the solver gave no point).
    objective : float
        ½ xᵀPx + qᵀx computed by formqp (nan without x).
    iterations : int
    setup_time, solve_time : float
        Seconds, as measured around the backend's setup and solve calls.
    primal_residual : float
        Largest violation of any row or cone, computed by formqp (absolute).
    dual_residual, duality_gap : float or None
        ``|Px + q + Aᵀy|∞`` and ``|xᵀPx + qᵀx + (support term)|`` from the solver's
        multipliers, computed by formqp; None where the backend exposes none.
    approximation : str or None
        How cones were handled when the backend has none.
    infeasible : tuple of str
        Constraints named by an infeasibility certificate.
    settings : dict
        The settings the backend ran with (defaults plus user overrides).
    """

    solver: str
    status: Status
    native_status: str
    x: NDArray[np.float64] | None
    objective: float
    iterations: int
    setup_time: float
    solve_time: float
    primal_residual: float
    dual_residual: float | None = None
    duality_gap: float | None = None
    approximation: str | None = None
    infeasible: tuple[str, ...] = ()
    settings: Mapping[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.status is Status.OPTIMAL


def check_settings(backend: str, given: Mapping[str, Any] | None,
                   defaults: Mapping[str, Any], valid: set[str]) -> dict[str, Any]:
    """Defaults updated with ``given``; an unknown name is a :class:`SolverError`."""
    given = dict(given or {})
    unknown = sorted(set(given) - valid)
    if unknown:
        raise SolverError(f"{backend}: unknown setting(s) {', '.join(map(repr, unknown))}; "
                          f"valid settings are {', '.join(sorted(valid))}")
    return {**defaults, **given}


def judge(qp: QP, solver_ok: bool, x: NDArray[np.float64] | None,
          dual_residual: float | None, duality_gap: float | None,
          primal_residual: float | None = None,
          scaled: tuple[QP, NDArray[np.float64] | None] | None = None,
          ) -> tuple[Status | None, float, float]:
    """formqp's own verdict on a point the solver called a success.

    ``x`` is in the original variables. The dual residual and gap are in the
    variables the backend solved; ``scaled = (qp, x̂)`` gives those so the
    residual's scale is measured there too.

    Returns ``(status, objective, primal_residual)``; status is None when the
    backend's own mapping stands (the solver did not claim success).
    """
    if x is None:
        return (None, float("nan"), float("inf"))
    objective = qp.objective(x)
    res = qp.primal_residual(x) if primal_residual is None else primal_residual
    if not solver_ok:
        return None, objective, res
    tol = RESIDUAL_TOL * qp.scale
    # Multipliers, and so the dual residual and the gap, live in the solved problem.
    dual_qp, dual_x = (qp, x) if scaled is None or scaled[1] is None else (scaled[0], scaled[1])
    scale = max(1.0, abs(dual_qp.objective(dual_x)))
    dual_scale = max(1.0, float(np.abs(dual_qp.P @ dual_x).max(initial=0.0)))
    accurate = (res <= tol
                and (dual_residual is None or dual_residual <= RESIDUAL_TOL * dual_scale)
                and (duality_gap is None or duality_gap <= RESIDUAL_TOL * scale))
    return (Status.OPTIMAL if accurate else Status.INACCURATE), objective, res


def certificate_owners(qp: QP, owners: NDArray[np.int64], certificate: NDArray | None) -> tuple[
        str, ...]:
    """Labels of the constraints whose rows carry weight in an infeasibility certificate."""
    if certificate is None or not np.all(np.isfinite(certificate)) or not certificate.size:
        return ()
    weight = np.abs(certificate)
    top = weight.max()
    if top == 0.0:
        return ()
    hit = np.unique(owners[(weight > 1e-6 * top) & (owners >= 0)])
    return tuple(qp.labels[i] for i in hit)
