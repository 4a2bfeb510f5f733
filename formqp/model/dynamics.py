"""Minimum-acceleration planning: the reduced problem with end rates.

With ``dynamics="acceleration"`` formqp minimises ``½ ∫ Σ m_i |r̈_i|² dt``. For
``r_i = c + R(θ) d_i`` the agent accelerations are
``r̈_i = c̈ + R(θ)(θ̈ J − θ̇²) d_i`` (J the quarter turn); the cross terms vanish
because ``Σ m_i d_i = 0`` and ``d·Jd = 0``, so the cost is exactly
``½ ∫ M |c̈|² + I (θ̈² + θ̇⁴) dt``: convex in (c, θ), since θ̇⁴ is a convex function
of a linear one. The plan starts and ends at given rates (at rest by default).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import FormqpError
from .constraints import HeadingRange, Waypoint
from .problem import ReducedProblem

__all__ = ["DYNAMICS", "HELD_HEADING", "AccelerationProblem", "acceleration_problem"]

#: Heading changes up to this (radians) count as none: the heading is then held at 0
#: and the goal heading is off by at most this much.
HELD_HEADING = 1e-12

#: The values of ``dynamics``: the paper's single integrators, or double integrators.
DYNAMICS = ("velocity", "acceleration")


@dataclass(frozen=True, eq=False)
class AccelerationProblem:
    """A :class:`ReducedProblem` with the centroid velocity and turn rate at both ends.

    Attributes
    ----------
    problem : ReducedProblem
    start_velocity, goal_velocity : ndarray, shape (3,) or (4,)
        ``(ċ_x, ċ_y, θ̇)`` at t = 0 and t = duration (``(ċ_x, ċ_y, ċ_z, ψ̇)`` in 3-D).
    free_heading : bool
        Let the heading move even when nothing else asks for it (obstacles may make
        a turn pay: a pipe through a door); a point formation still holds it.
    """

    problem: ReducedProblem
    start_velocity: NDArray[np.float64]
    goal_velocity: NDArray[np.float64]
    free_heading: bool = False

    @property
    def turns(self) -> bool:
        """False when the optimum provably keeps θ ≡ 0: a point formation, or no
        heading change, no end turn rates, and no heading constraint away from 0.

        θ ≡ 0 then minimises the heading's part of the cost (which is >= 0) and makes
        the agent speed and acceleration bounds as loose as they can be, so pinning
        it loses nothing and leaves a QP without the θ̇⁴ cones.
        """
        p = self.problem
        if p.pins_heading:
            return False
        if self.free_heading:
            return True
        # A heading change at rounding level (a fit of a pure translation) is no turn.
        if (abs(p.heading_change) > HELD_HEADING or self.start_velocity[-1]
                or self.goal_velocity[-1]):
            return True
        for con in p.constraints:
            if isinstance(con, Waypoint) and con.heading not in (None, 0.0):
                return True
            if isinstance(con, HeadingRange) and not con.lower <= 0.0 <= con.upper:
                return True
        return False


def _rate(name: str, value: Any, dim: int) -> NDArray[np.float64]:
    what = "(v_x, v_y, turn rate)" if dim == 2 else "(v_x, v_y, v_z, yaw rate)"
    if value is None:
        return np.zeros(dim + 1)
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise FormqpError(f"{name}: expected {what}, got {value!r}") from None
    if arr.shape != (dim + 1,):
        raise FormqpError(f"{name}: expected {dim + 1} numbers {what}, got shape {arr.shape}")
    if not all(math.isfinite(v) for v in arr):
        raise FormqpError(f"{name}: expected finite numbers, got {arr.tolist()}")
    return arr


def acceleration_problem(problem: ReducedProblem, start_velocity: Any = None,
                         goal_velocity: Any = None) -> AccelerationProblem:
    """Validate the end rates (None: at rest) and pose the :class:`AccelerationProblem`.

    A point formation (I = 0) has no heading, so a turn rate there must be 0.
    """
    dim = int(problem.formation.offsets.shape[1])
    start = _rate("start_velocity", start_velocity, dim)
    goal = _rate("goal_velocity", goal_velocity, dim)
    if problem.pins_heading:
        for name, rate in (("start_velocity", start), ("goal_velocity", goal)):
            if rate[-1] != 0.0:
                raise FormqpError(f"{name}: a point formation has no heading, so its turn "
                                  f"rate must be 0, got {rate[-1]!r}")
    return AccelerationProblem(problem=problem, start_velocity=start, goal_velocity=goal)
