"""Problems with known solutions and the backends' tolerances, shared by every test
module (``from solved_problems import ...``), like qpsolvers' ``tests/solved_problems``.

Each solution is known independently of any solver: the closed form
``J* = (M |Δc|² + I Δθ²) / (2 t_f)`` of the unconstrained problem.
"""

from __future__ import annotations

import numpy as np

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


def installed_backends() -> list[str]:
    """The ids of :data:`BACKENDS` whose solver is installed here."""
    have = set(formqp.available_solvers())
    return [key for key, (solver, _, _) in BACKENDS.items() if solver in have]


def rotate(points: np.ndarray, angle: float) -> np.ndarray:
    """Points turned by ``angle`` about the origin."""
    c, s = np.cos(angle), np.sin(angle)
    return points @ np.array([[c, -s], [s, c]]).T


def closed_form_cost(start: np.ndarray, goal: np.ndarray, duration: float,
                     weights: np.ndarray | None = None) -> float:
    """J* of the unconstrained problem, from the geometry alone (the shortest turn)."""
    m = np.ones(len(start)) if weights is None else np.asarray(weights, float)
    c0, c1 = m @ start / m.sum(), m @ goal / m.sum()
    d0, d1 = start - c0, goal - c1
    inertia = float(m @ np.sum(d0 * d0, axis=1))
    turn = float(np.arctan2(m @ (d0[:, 0] * d1[:, 1] - d0[:, 1] * d1[:, 0]),
                            m @ np.sum(d0 * d1, axis=1)))
    return (m.sum() * float(np.sum((c1 - c0) ** 2)) + inertia * turn**2) / (2.0 * duration)


#: A 7 m × 6 m room, and the pieces of the door scenes that plan through it.
ROOM = formqp.Region([[-3.5, -3.0], [3.5, -3.0], [3.5, 3.0], [-3.5, 3.0]])


def table(a: float, b: float, x: float, y: float = 0.0) -> np.ndarray:
    """The corners of an ``a`` × ``b`` table centred at ``(x, y)``: four agents."""
    return np.array([[x - a / 2, y - b / 2], [x + a / 2, y - b / 2], [x + a / 2, y + b / 2],
                     [x - a / 2, y + b / 2]])


def wall(thick: float, gap: float) -> list[formqp.Obstacle]:
    """A wall across x = 0, ``thick`` thick, with a door ``gap`` wide about y = 0."""
    t, g = thick / 2, gap / 2
    return [formqp.Obstacle([[-t, g], [t, g], [t, 3.5], [-t, 3.5]]),
            formqp.Obstacle([[-t, -3.5], [t, -3.5], [t, -g], [-t, -g]])]
