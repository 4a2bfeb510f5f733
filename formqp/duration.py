"""The shortest duration that meets a problem's limits, by bisection on feasibility."""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any, NamedTuple

from numpy.typing import ArrayLike

from .errors import ConvergenceError, FormqpError, InfeasibleError
from .model.bounds import least_duration
from .model.constraints import Constraint
from .model.spatial import any_formation
from .planner import plan
from .recovery.plan import Plan

__all__ = ["ShortestDuration", "shortest_duration"]

# Doublings (or halvings) tried to bracket the shortest duration.
_BRACKET_STEPS = 40


class ShortestDuration(NamedTuple):
    """What :func:`shortest_duration` found.

    Attributes
    ----------
    duration : float
        The shortest duration found to admit a plan (within ``rtol`` of the true one,
        above it).
    plan : Plan
        The plan at that duration.
    lower_bound : float
        The speed limits' bound, distance over speed (0 without one); the duration
        is never below it.
    infeasible_below : float
        The longest duration tried that admitted no plan (or the lower bound).
    solves : int
        Plans tried.
    """

    duration: float
    plan: Plan
    lower_bound: float
    infeasible_below: float
    solves: int


def shortest_duration(start: ArrayLike, goal: ArrayLike, *,
                      constraints: Iterable[Constraint] = (), steps: int = 100,
                      rtol: float = 1e-3, winding: int = 0,
                      weights: ArrayLike | None = None, **options: Any) -> ShortestDuration:
    """The shortest duration for which :func:`formqp.plan` finds a plan that meets
    ``constraints``: bisection on the feasibility of the same problem at K = ``steps``.

    The bracket starts at the speed limits' lower bound (the distance over each limit,
    see :func:`formqp.model.bounds.least_duration`) and doubles until a plan exists.
    Feasibility is taken to grow with the duration, as it does for speed, turn-rate and
    acceleration limits, regions and obstacles over the whole horizon (a slower motion
    along the same path meets them too); constraints with time windows or waypoints
    fixed in seconds may break that, and so may the exact mode's local steps, whose
    stop (a :class:`ConvergenceError`) counts as no plan.

    Parameters
    ----------
    start, goal : array_like
        As for :func:`formqp.plan`.
    constraints : iterable of Constraint
    steps : int
        Time intervals K of every plan tried.
    rtol : float
        Stop when the bracket is narrower than ``rtol`` times the duration.
    winding, weights, **options
        The other arguments of :func:`formqp.plan` (solver, settings, body, mode,
        dynamics, ...), the same for every plan tried.

    Returns
    -------
    ShortestDuration

    Raises
    ------
    FormqpError
        Nothing limits the duration (every duration tried admits a plan), or a bad
        argument.
    InfeasibleError
        No duration up to 2⁴⁰ times the first one tried admits a plan.
    """
    cons = tuple(constraints)
    if not (isinstance(rtol, float | int) and 0.0 < rtol < 1.0):
        raise FormqpError(f"rtol: expected a number in (0, 1), got {rtol!r}")
    formation = any_formation(start, goal, weights)
    turn = 0.0 if formation.inertia == 0.0 else formation.heading_change(winding)
    bound, _ = least_duration(formation, turn, cons)
    solves = 0

    def attempt(duration: float) -> Plan | None:
        nonlocal solves
        solves += 1
        try:
            return plan(start, goal, duration=duration, steps=steps, constraints=cons,
                        winding=winding, weights=weights, **options)
        except (InfeasibleError, ConvergenceError):
            return None

    first = bound * (1.0 + rtol) if bound > 0 else 1.0
    found = attempt(first)
    lo, hi = bound, first
    if found is None:
        lo = first
        for _ in range(_BRACKET_STEPS):
            hi = 2.0 * lo
            found = attempt(hi)
            if found is not None:
                break
            lo = hi
        else:
            raise InfeasibleError(f"shortest_duration: no duration up to {hi:.6g} s admits "
                                  f"a plan", constraints=cons)
    elif bound == 0.0:
        # No speed limit to start from: halve until a duration admits no plan.
        for _ in range(_BRACKET_STEPS):
            trial = attempt(0.5 * hi)
            if trial is None:
                lo = 0.5 * hi
                break
            hi, found = 0.5 * hi, trial
        else:
            raise FormqpError(f"shortest_duration: every duration down to {hi:.3g} s admits "
                              f"a plan; no constraint limits the duration")
    assert found is not None
    while hi - lo > rtol * hi:
        mid = math.sqrt(lo * hi) if lo > 0 else 0.5 * hi
        trial = attempt(mid)
        if trial is None:
            lo = mid
        else:
            hi, found = mid, trial
    return ShortestDuration(duration=hi, plan=found, lower_bound=bound, infeasible_below=lo,
                            solves=solves)
