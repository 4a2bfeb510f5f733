"""Solver backends. Each module has ``solve(qp, **settings) -> Solution`` and declares
what it accepts in ``ACCEPTS``, a set of the :data:`FEATURES` names; callers ask
:func:`accepts` rather than test module names.

The registry is ordered fastest first, as measured by ``scripts/bench_core.py``
(PIQP about 3× Clarabel on the same linear-row QP; Clarabel well ahead of OSQP at
formqp's tolerances). ``"auto"``, the default everywhere, solves each QP with the
first installed backend that takes it exactly (:func:`pick`).
"""

from __future__ import annotations

import functools
import importlib
import sys
from collections.abc import Callable, Iterator
from dataclasses import replace
from types import ModuleType
from typing import Any

from ..errors import SolverError, SolverUnavailableError
from ..qp.assembly import QP
from .base import RESIDUAL_TOL, ReplanSession, Solution, Status

__all__ = ["AUTO", "FEATURES", "NAMES", "REGISTRY", "RESIDUAL_TOL", "Solution", "Status",
           "accepts", "auto_choices", "available_solvers", "get_session", "get_solver",
           "is_installed", "pick", "pick_for", "split_name", "unknown_message"]

#: What a backend may declare in its ``ACCEPTS``:
#: ``"matrices"``: it solves the assembled :class:`~formqp.qp.assembly.QP` as given, so any
#: QP formqp builds (the convex steps of the obstacle modes too), not only a plan's own;
#: ``"cones"``: second-order cones natively (without it, each norm cone becomes an
#: inscribed polygon, and the Solution says so).
FEATURES = frozenset({"matrices", "cones"})

#: name -> (module, pip extra that installs it)
REGISTRY: dict[str, tuple[str, str]] = {
    "piqp": ("formqp.solvers.piqp_backend", "formqp"),
    "clarabel": ("formqp.solvers.clarabel_backend", "formqp"),
    "osqp": ("formqp.solvers.osqp_backend", "formqp"),
    "cvxpy": ("formqp.solvers.cvxpy_backend", "formqp[cvxpy]"),
}


#: The name that picks a backend per QP (see :func:`pick`).
AUTO = "auto"
#: Every name ``solver=`` takes.
NAMES = (AUTO, *REGISTRY)


#: Backends whose import failed: a missing package is not looked for again on every plan.
_MISSING: set[str] = set()


def _load(name: str) -> ModuleType | None:
    path = REGISTRY[name][0]
    module = sys.modules.get(path)
    if module is not None or name in _MISSING:
        return module
    try:
        return importlib.import_module(path)
    except ImportError:
        _MISSING.add(name)
        return None


def _installed() -> Iterator[str]:
    """The installed backends in registry order, each imported only when reached (a pick
    that stops at the first need not import cvxpy)."""
    return (name for name in REGISTRY if _load(name) is not None)


def available_solvers() -> list[str]:
    """Names of the installed backends, in registry order."""
    return list(_installed())


def is_installed(name: str) -> bool:
    """Whether backend ``name`` (a :data:`REGISTRY` key) is installed, importing no other."""
    return name in REGISTRY and _load(name) is not None


def split_name(name: str) -> tuple[str, str | None]:
    """``"cvxpy/CLARABEL"`` -> ``("cvxpy", "CLARABEL")``, ``"osqp"`` -> ``("osqp", None)``.

    The part after the slash picks the solver of a modelling backend (one whose
    module names the setting that takes it in ``SUBSOLVER_SETTING``), as the
    comparison report and the Solution's ``solver`` field write it. Only the
    syntax is checked here; :func:`get_solver` checks the names.
    """
    base, slash, sub = str(name).partition("/")
    return base.lower(), (sub if slash else None)


def accepts(name: str) -> frozenset[str]:
    """What backend ``name`` declares it accepts (see :data:`FEATURES`).

    Raises
    ------
    SolverUnavailableError
        As :func:`get_solver`.
    """
    if str(name).lower() == AUTO:
        # auto hands each QP to a backend that takes it: every QP formqp builds.
        return frozenset({"matrices", "cones"})
    get_solver(name)
    module = _load(split_name(name)[0])
    assert module is not None
    declared: frozenset[str] = module.ACCEPTS
    return declared


def unknown_message(name: str) -> str:
    """What is said of a solver name that no backend has (names are case-insensitive)."""
    return (f"unknown solver {name!r}; installed: {', '.join(available_solvers()) or 'none'} "
            f"(names: {', '.join(NAMES)}, or cvxpy/NAME; any case)")


def get_solver(name: str) -> Callable[..., Solution]:
    """The ``solve`` function of backend ``name`` (any case: ``"Clarabel"`` is
    ``"clarabel"``).

    Raises
    ------
    SolverError
        ``name`` is no backend's (the message names the installed ones).
    SolverUnavailableError
        The backend's package is missing; the message names the installed backends
        and the pip extra to add.
    """
    key, sub = split_name(name)
    if key == AUTO and sub is None:
        return _auto_solve
    # Only an error lists the installed backends: that imports all of them (cvxpy too).
    if key not in REGISTRY:
        raise SolverError(f"solver: {unknown_message(name)}")
    module = _load(key)
    if module is None:
        raise SolverUnavailableError(
            f"solver: backend {key!r} is not installed (installed: "
            f"{', '.join(available_solvers()) or 'none'}); "
            f"install it with: pip install \"{REGISTRY[key][1]}\"")
    solve: Callable[..., Solution] = module.solve
    if sub is None:
        return solve
    setting = getattr(module, "SUBSOLVER_SETTING", None)
    if setting is None or not sub:
        raise SolverUnavailableError(
            f"solver: {name!r}: backend {key!r} takes no solver after '/' (only "
            f"{', '.join(n + '/NAME' for n in _modelling()) or 'none installed'})")
    # The name's solver wins over one in the settings: it is what the caller asked for.
    return functools.partial(_with_setting, solve, setting, sub)


def _with_setting(solve: Callable[..., Solution], setting: str, value: str, qp: Any,
                  **settings: Any) -> Solution:
    return solve(qp, **{**settings, setting: value})


def _modelling() -> list[str]:
    """Installed backends that take a solver name after a slash."""
    return [n for n in available_solvers() if hasattr(_load(n), "SUBSOLVER_SETTING")]


def _needs(qp: QP) -> frozenset[str]:
    """What solving ``qp`` exactly takes: its matrices, and cones if it has any."""
    return frozenset({"matrices", "cones"} if qp.n_cones else {"matrices"})


def pick(qp: QP) -> str:
    """The backend ``"auto"`` uses for ``qp``: the first installed one in registry
    (speed) order whose ``ACCEPTS`` covers what ``qp`` needs (its matrices, and
    native cones when it has cones, so that no cone becomes a polygon).

    Raises
    ------
    SolverUnavailableError
        No installed backend solves ``qp`` exactly.
    """
    return pick_for(_needs(qp))


def pick_for(needs: frozenset[str]) -> str:
    """The first installed backend in registry order that accepts all of ``needs``
    (:data:`FEATURES` names); raises as :func:`pick`."""
    for name in _installed():
        if needs <= accepts(name):
            return name
    raise SolverUnavailableError(
        f"solver: auto found no installed backend that accepts {', '.join(sorted(needs))} "
        f"(installed: {', '.join(available_solvers()) or 'none'}); name one with solver=")


def auto_choices() -> dict[str, str | None]:
    """What auto picks for a QP without cones and for one with cones (None: nothing)."""
    out: dict[str, str | None] = {}
    for kind, needs in (("linear rows only", frozenset({"matrices"})),
                        ("with norm cones", frozenset({"matrices", "cones"}))):
        out[kind] = next((n for n in available_solvers() if needs <= accepts(n)), None)
    return out


#: Outcomes after which auto tries the next backend that accepts the QP: the first one
#: stopped without an answer or a verdict (not infeasibility, which is an answer).
_GAVE_UP = frozenset({Status.MAX_ITERATIONS, Status.NUMERICAL_ERROR, Status.UNSOLVED,
                      Status.INACCURATE})


def _auto_solve(qp: QP, **settings: Any) -> Solution:
    """Solve ``qp`` with :func:`pick`'s backend; ``settings`` go to it (so name the
    backend when you pass settings: each has its own). Without settings, a backend that
    gives up (:data:`_GAVE_UP`) hands the QP to the next one that accepts it, and the
    answer says so in ``Solution.fallback``."""
    first = pick(qp)
    solution = get_solver(first)(qp, **settings)
    if settings or solution.status not in _GAVE_UP:
        return solution
    needs = _needs(qp)
    why = f"{first}: {solution.status.value} ({solution.native_status})"
    for name in _installed():
        if name == first or not needs <= accepts(name):
            continue
        other = get_solver(name)(qp)
        if other.status is Status.OPTIMAL:
            return replace(other, fallback=why)
    return solution


def get_session(name: str) -> type[ReplanSession]:
    """The re-planning session class of backend ``name``: built once on a scaled
    template QP, it re-solves after vector updates (see :class:`formqp.Replanner`).

    Raises
    ------
    SolverUnavailableError
        As :func:`get_solver`.
    SolverError
        The backend has no data-update API formqp uses, or ``name`` is ``"auto"``
        (which picks per QP: resolve it with :func:`pick` first).
    """
    if split_name(name) == (AUTO, None):
        raise SolverError("solver: a re-planning session needs a backend; 'auto' picks one "
                          "per QP (see pick)")
    get_solver(name)
    module = _load(split_name(name)[0])
    session: type[ReplanSession] | None = getattr(module, "Session", None)
    if session is None:
        have = [n for n in available_solvers() if getattr(_load(n), "Session", None)]
        raise SolverError(f"solver: backend {name!r} cannot re-plan by updating its data; "
                          f"backends that can: {', '.join(have) or 'none'}")
    return session
