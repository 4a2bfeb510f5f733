"""Solver backends. Each module has ``solve(qp, **settings) -> Solution``.

The registry is ordered: the first installed backend is the default one.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from types import ModuleType

from ..errors import SolverUnavailableError
from .base import RESIDUAL_TOL, Solution, Status

__all__ = ["REGISTRY", "RESIDUAL_TOL", "Solution", "Status", "available_solvers", "get_solver"]

#: name -> (module, pip extra that installs it)
REGISTRY: dict[str, tuple[str, str]] = {
    "clarabel": ("formqp.solvers.clarabel_backend", "formqp"),
    "osqp": ("formqp.solvers.osqp_backend", "formqp"),
    "cvxpy": ("formqp.solvers.cvxpy_backend", "formqp[cvxpy]"),
}


def _load(name: str) -> ModuleType | None:
    try:
        return importlib.import_module(REGISTRY[name][0])
    except ImportError:
        return None


def available_solvers() -> list[str]:
    """Names of the installed backends, in registry order."""
    return [name for name in REGISTRY if _load(name) is not None]


def get_solver(name: str) -> Callable[..., Solution]:
    """The ``solve`` function of backend ``name``.

    Raises
    ------
    SolverUnavailableError
        ``name`` is unknown or its package is missing; the message names the
        installed backends and the pip extra to add.
    """
    key = str(name).lower()
    # Only an error lists the installed backends: that imports all of them (cvxpy too).
    if key not in REGISTRY:
        raise SolverUnavailableError(
            f"solver: unknown backend {name!r}; known: {', '.join(REGISTRY)}; "
            f"installed: {', '.join(available_solvers()) or 'none'}")
    module = _load(key)
    if module is None:
        raise SolverUnavailableError(
            f"solver: backend {key!r} is not installed (installed: "
            f"{', '.join(available_solvers()) or 'none'}); "
            f"install it with: pip install \"{REGISTRY[key][1]}\"")
    solve: Callable[..., Solution] = module.solve
    return solve
