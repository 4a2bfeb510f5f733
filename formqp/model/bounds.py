"""The least duration that speed limits allow: distance over speed, a lower bound on the
duration of any plan that meets them (obstacles only lengthen the path)."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from .constraints import AgentSpeed, CentroidSpeed, Constraint, TurnRate
from .formation import Formation

__all__ = ["least_duration"]


def least_duration(formation: Formation, heading_change: float,
                   constraints: Iterable[Constraint]) -> tuple[float, Constraint | None]:
    """The largest of the speed limits' lower bounds on the duration, and the limit that
    gives it (0 and None without a limit over the whole horizon).

    Over the whole horizon a limit ``|ċ| <= v`` needs ``T >= |Δc| / v``, ``|θ̇| <= ω``
    needs ``T >= |Δθ| / ω``, and :class:`AgentSpeed` as formqp imposes it,
    ``|ċ| + ρ |θ̇| <= v``, needs ``T >= (|Δc| + ρ |Δθ|) / v``. A limit with a window
    bounds only part of the motion and is left out.
    """
    dc = float(np.linalg.norm(formation.weights @ (formation.goal - formation.start)
                              / formation.mass))
    turn = abs(float(heading_change))
    best, which = 0.0, None
    for con in constraints:
        if con.start is not None or con.end is not None:
            continue
        if isinstance(con, CentroidSpeed):
            need = dc / con.max
        elif isinstance(con, TurnRate):
            need = turn / con.max
        elif isinstance(con, AgentSpeed):
            need = (dc + formation.radius * turn) / con.max
        else:
            continue
        if need > best:
            best, which = need, con
    return best, which
