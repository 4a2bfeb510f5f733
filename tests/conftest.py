"""Shared fixtures: the installed backends and how closely each must match a reference."""

from __future__ import annotations

import numpy as np
import pytest

import formqp

SQRT3_2 = float(np.sqrt(3.0) / 2.0)
#: The worked example: two agents, t_f = 1, J* = 0.635526.
EXAMPLE_START = np.array([[0.0, 0.0], [0.0, 1.0]])
EXAMPLE_GOAL = np.array([[0.5, 0.0], [1.0, SQRT3_2]])
EXAMPLE_COST = 0.635526

#: backend id -> (solver, settings, relative cost tolerance against an exact reference).
#: Clarabel, PIQP and OSQP as formqp configures them (OSQP: eps 1e-7 with polishing;
#: PIQP at its own defaults, eps_abs 1e-8);
#: cvxpy with SCS is a first-order conic solver, its defaults give ~1e-6.
BACKENDS: dict[str, tuple[str, dict | None, float]] = {
    "clarabel": ("clarabel", None, 1e-8),
    "piqp": ("piqp", None, 1e-7),
    "osqp": ("osqp", None, 1e-6),
    "cvxpy-clarabel": ("cvxpy", {"solver": "CLARABEL"}, 1e-7),
    "cvxpy-osqp": ("cvxpy", {"solver": "OSQP"}, 1e-6),
}


def _installed() -> list[str]:
    have = set(formqp.available_solvers())
    return [key for key, (solver, _, _) in BACKENDS.items() if solver in have]


@pytest.fixture(params=_installed())
def backend(request: pytest.FixtureRequest) -> tuple[str, dict | None, float]:
    """Each installed backend: ``(solver, settings, rtol)``."""
    return BACKENDS[request.param]


def rotate(points: np.ndarray, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return points @ np.array([[c, -s], [s, c]]).T
