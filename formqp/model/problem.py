"""The planning problem in the reduced coordinates, validated: formation, time grid,
heading change and constraints."""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import FormqpError
from .constraints import Constraint
from .formation import Formation

__all__ = ["ReducedProblem", "reduced_problem"]


@dataclass(frozen=True, eq=False)
class ReducedProblem:
    """The planning problem in the reduced coordinates (centroid c, heading θ).

    Attributes
    ----------
    formation : Formation
        Geometry of the formation and of its start and goal.
    times : ndarray, shape (K+1,)
        Uniform time nodes from 0 to the duration.
    heading_change : float
        θ(duration) − θ(0): the shortest turn plus the requested winding.
    constraints : tuple of Constraint
        Extra constraints, in the order given.
    """

    formation: Formation
    times: NDArray[np.float64]
    heading_change: float
    constraints: tuple[Constraint, ...]

    @property
    def steps(self) -> int:
        return int(self.times.size - 1)

    @property
    def duration(self) -> float:
        return float(self.times[-1])

    @property
    def step(self) -> float:
        return self.duration / self.steps

    @property
    def pins_heading(self) -> bool:
        """True for a point formation (I = 0), whose heading is undefined and is pinned."""
        return self.formation.inertia == 0.0



def _duration(value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise FormqpError(f"duration: expected a number of seconds, got {value!r}")
    seconds = float(value)
    if not (math.isfinite(seconds) and seconds > 0):
        raise FormqpError(f"duration: must be finite and > 0, got {value!r}")
    return seconds


def _integer(name: str, value: Any, minimum: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise FormqpError(f"{name}: expected an integer, got {value!r}")
    if minimum is not None and int(value) < minimum:
        raise FormqpError(f"{name}: must be >= {minimum}, got {value!r}")
    return int(value)


def reduced_problem(formation: Formation, duration: float = 1.0, steps: int = 100,
                    winding: int = 0, constraints: Iterable[Constraint] = ()) -> ReducedProblem:
    """Validate the time grid and constraints and pose the :class:`ReducedProblem`."""
    t_f = _duration(duration)
    k = _integer("steps", steps, minimum=1)
    w = _integer("winding", winding)
    cons = tuple(constraints)
    for i, con in enumerate(cons):
        if not isinstance(con, Constraint):
            raise FormqpError(f"constraints[{i}]: expected a formqp constraint, got {con!r}")
    heading_change = 0.0 if formation.inertia == 0.0 else formation.heading_change(w)
    return ReducedProblem(formation=formation, times=np.linspace(0.0, t_f, k + 1),
                          heading_change=heading_change, constraints=cons)


