"""The cases of the comparison: the shipped scenarios that are one QP, and the
families generated in code.

A scenario with a Region, Corridor or Obstacle constraint (or a carried body) is
planned by sequential convex programming, not as one QP: it is left out here and
compared by :mod:`formqp.bench.obstacle_compare`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..errors import ScenarioError
from ..geometry import rotation_matrix
from ..io.discovery import scenario_files
from ..io.schema import load_scenario
from ..model.constraints import CentroidBox, CentroidSpeed, Constraint, TurnRate
from ..obstacles import GEOMETRIC

__all__ = ["Case", "generated_cases", "library_cases"]


@dataclass(frozen=True, eq=False)
class Case:
    """One planning problem of the comparison.

    Attributes
    ----------
    name : str
    family : str
        ``"library"`` for scenario files, else the generated family (``"scale-K"``,
        ``"scale-N"``, ``"full-problem"``, ``"reference"``). Families other than the
        library are listed in increasing size.
    start, goal : ndarray, shape (N, 2)
    duration : float
    steps : int
    weights : ndarray or None
    winding : int
    constraints : tuple of Constraint
    """

    name: str
    family: str
    start: NDArray[np.float64]
    goal: NDArray[np.float64]
    duration: float
    steps: int
    weights: NDArray[np.float64] | None = None
    winding: int = 0
    constraints: tuple[Constraint, ...] = ()

    @property
    def n_agents(self) -> int:
        return int(self.start.shape[0])


def _disc(n: int, radius: float, seed: int) -> NDArray[np.float64]:
    """``n`` agents spread uniformly over a disc (a fixed seed keeps runs comparable)."""
    if n == 2:
        return np.array([[-0.5 * radius, 0.0], [0.5 * radius, 0.0]])
    rng = np.random.default_rng(seed)
    r = radius * np.sqrt(rng.uniform(0.0, 1.0, n))
    a = rng.uniform(0.0, 2.0 * np.pi, n)
    return np.stack([r * np.cos(a), r * np.sin(a)], axis=1)


def _moved(shape: NDArray, dx: float, dy: float, turn: float) -> tuple[NDArray, NDArray]:
    return shape.copy(), shape @ rotation_matrix(turn).T + np.array([dx, dy])


def _crossing(name: str, family: str, n: int, steps: int) -> Case:
    """A formation crosses 10 m × 4 m in 10 s and turns 90°, with three binding
    constraints of different kinds: a box (rows), a speed zone (cones) and a late
    turn (rows)."""
    start, goal = _moved(_disc(n, 1.0, seed=n), 10.0, 4.0, 0.5 * np.pi)
    cons = (CentroidBox(upper=(math.inf, 1.0), end=5.0),
            CentroidSpeed(0.6, start=3.0, end=6.0),
            TurnRate(0.05, end=4.0))
    return Case(name=name, family=family, start=start, goal=goal, duration=10.0, steps=steps,
                constraints=cons)


def _example1() -> Case:
    """Example 1 of the paper: J = 0.635526 in closed form."""
    return Case(name="paper-example-1", family="reference",
                start=np.array([[0.0, 0.0], [0.0, 1.0]]),
                goal=np.array([[0.5, 0.0], [1.0, math.sqrt(3.0) / 2.0]]),
                duration=1.0, steps=100)


def generated_cases(quick: bool = False) -> list[Case]:
    """The families generated in code.

    ``scale-K``: 9 agents, the crossing of :func:`_crossing`, K = 10 … 10 000.
    ``scale-N``: the same crossing at K = 100 with N = 2 … 10 000 agents.
    ``full-problem``: unconstrained rigid motions, K = 50, N = 2 … 100, for the
    comparison with the unreduced problem. ``reference``: the paper's example 1.
    ``quick`` keeps the small members only.
    """
    ks = (10, 100) if quick else (10, 30, 100, 300, 1000, 3000, 10_000)
    ns = (2, 1000) if quick else (2, 10, 100, 1000, 10_000)
    full = (2, 10) if quick else (2, 3, 5, 10, 20, 50, 100)
    cases = [_example1()]
    cases += [_crossing(f"crossing-K{k}", "scale-K", 9, k) for k in ks]
    cases += [_crossing(f"crossing-N{n}", "scale-N", n, 100) for n in ns]
    for n in full:
        start, goal = _moved(_disc(n, 1.0, seed=100 + n), 2.0, 1.0, 1.2)
        cases.append(Case(name=f"rigid-N{n}", family="full-problem", start=start, goal=goal,
                          duration=1.0, steps=50))
    return cases



def library_cases(paths: Sequence[Path]) -> tuple[list[Case], list[tuple[str, str]],
                                                 list[tuple[str, str]]]:
    """Cases from the scenario files under ``paths``; ``(name, reason)`` for the
    scenarios left out, and ``(file, reason)`` for the files that could not be read.

    Scenarios with regions, corridors or obstacles (the constraint classes of
    :data:`formqp.obstacles.GEOMETRIC`) or a carried body are left out: they are
    solved by sequential convex programming, not as one QP, and compared on their
    own (:mod:`formqp.bench.obstacle_compare`).

    Raises
    ------
    ScenarioPathError
        A path does not exist, or there is no scenario file under them.
    """
    cases: list[Case] = []
    left_out: list[tuple[str, str]] = []
    broken: list[tuple[str, str]] = []
    for path in scenario_files(paths):
        try:
            s = load_scenario(path)
        except ScenarioError as exc:
            broken.append((str(path), str(exc)))
            continue
        if s.transform != "rigid":
            left_out.append((s.name, f"transform = {s.transform!r}: compared in the section "
                                     f"on formations that scale and shear"))
            continue
        if s.start.shape[1] == 3:
            left_out.append((s.name, "a 3-D formation: compared in the section on smooth "
                                     "plans and 3-D formations"))
            continue
        if s.dynamics != "velocity":
            left_out.append((s.name, f"dynamics = {s.dynamics!r}: compared in the section "
                                     f"on smooth plans"))
            continue
        if s.terrain:
            left_out.append((s.name, "terrain: one QP per route through the ground cells, "
                                     "not a single QP"))
            continue
        if any(isinstance(c, GEOMETRIC) for c in s.constraints) or s.body is not None:
            left_out.append((s.name, "regions, corridors or obstacles: sequential convex "
                                     "programming, not a single QP"))
            continue
        cases.append(Case(name=s.name, family="library", start=s.start, goal=s.goal,
                          duration=s.duration, steps=s.steps, weights=s.weights,
                          winding=s.winding, constraints=s.constraints))
    return cases, left_out, broken
