"""Solver backends. Each module has ``solve(qp, **settings) -> Solution`` and declares
what it accepts in ``ACCEPTS``, a set of the :data:`FEATURES` names; callers ask
:func:`accepts` rather than test module names.

The registry is ordered: the first installed backend is the default one.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from types import ModuleType

from ..errors import SolverUnavailableError
from .base import RESIDUAL_TOL, Solution, Status

__all__ = ["FEATURES", "REGISTRY", "RESIDUAL_TOL", "Solution", "Status", "accepts",
           "available_solvers", "get_solver"]

#: What a backend may declare in its ``ACCEPTS``:
#: ``"matrices"``: it solves the assembled :class:`~formqp.qp.assembly.QP` as given, so any
#: QP formqp builds (the convex steps of the obstacle modes too), not only a plan's own;
#: ``"cones"``: second-order cones natively (without it, each norm cone becomes an
#: inscribed polygon, and the Solution says so).
FEATURES = frozenset({"matrices", "cones"})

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


def accepts(name: str) -> frozenset[str]:
    """What backend ``name`` declares it accepts (see :data:`FEATURES`).

    Raises
    ------
    SolverUnavailableError
        As :func:`get_solver`.
    """
    get_solver(name)
    module = _load(str(name).lower())
    assert module is not None
    declared: frozenset[str] = module.ACCEPTS
    return declared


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
