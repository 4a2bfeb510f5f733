"""What the CasADi Opti + IPOPT baselines share: importing CasADi, running IPOPT with
formqp's options and reading its statistics, and the rigidity error of a path."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ...errors import SolverUnavailableError

__all__ = ["IpoptRun", "distance_error", "import_casadi", "run_ipopt"]


def import_casadi(baseline: str) -> Any:
    """The ``casadi`` module, or :class:`SolverUnavailableError` naming the ``baseline``
    that needs it."""
    try:
        import casadi
    except ImportError as exc:
        raise SolverUnavailableError(
            f'the {baseline} baseline needs casadi: pip install "formqp[baseline]"') from exc
    return casadi


@dataclass(frozen=True, eq=False)
class IpoptRun:
    """One IPOPT solve of an Opti model: the solution ``sol`` (to read values from),
    IPOPT's return ``status``, ``success``, ``iterations``, and the seconds spent
    building the model (``setup_time``) and solving it (``solve_time``)."""

    sol: Any
    status: str
    success: bool
    iterations: int
    setup_time: float
    solve_time: float


def run_ipopt(opti: Any, started: float, ipopt_options: dict[str, Any] | None,
              **defaults: Any) -> IpoptRun:
    """Solve ``opti`` (built since ``time.perf_counter() == started``) with IPOPT, quiet,
    with the baseline's ``defaults`` (``tol=...``) overridden by ``ipopt_options``;
    ``solve_limited`` so that a failed solve still returns its last point."""
    options = {"print_level": 0, "sb": "yes", **defaults, **(ipopt_options or {})}
    opti.solver("ipopt", {"print_time": False}, options)
    t1 = time.perf_counter()
    sol = opti.solve_limited()
    t2 = time.perf_counter()
    stats = opti.stats()
    return IpoptRun(
        sol=sol, status=str(stats.get("return_status", "")),
        success=bool(stats.get("success", False)), iterations=int(stats.get("iter_count", 0)),
        setup_time=t1 - started, solve_time=t2 - t1)


def distance_error(path: NDArray[np.float64], start: NDArray[np.float64]) -> float:
    """Largest change of any pairwise distance of ``path`` (K+1, N, d) from ``start``
    (N, d) over all nodes (every pair, not only the constrained ones)."""
    n = start.shape[0]
    i, j = np.triu_indices(n, 1)
    d0 = np.linalg.norm(start[i] - start[j], axis=-1)
    return float(np.abs(np.linalg.norm(path[:, i] - path[:, j], axis=-1) - d0).max(initial=0.0))
