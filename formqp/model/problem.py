"""The planning problem in the reduced coordinates, validated: formation, time grid,
heading change and constraints."""

from __future__ import annotations

import math
import numbers
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import FormqpError
from .constraints import Constraint
from .formation import Formation

__all__ = ["MAX_HEADING_CHANGE", "ReducedProblem", "memory_estimate", "reduced_problem"]

#: Largest |heading change| (radians) whose nodes keep the goal within the congruence
#: tolerance: a heading of size Θ is known to about Θ·ε, so the agents miss by ρ·Θ·ε
#: and more after the solver's own relative error; 10^6 turns keep that below 1e-9 ρ.
MAX_HEADING_CHANGE = 2.0 * math.pi * 1e6

# Bytes per time interval of a plan (assembly, solve, recovery and checks), measured
# with Clarabel: a base, per constraint, and per agent. The distance, goal and start
# checks work block by block of nodes (a plan at N = 10^5, K = 1000 peaks at about
# 10 MB with them), so what an agent may cost is the positions array, 16 bytes per
# node, and only when it is asked for. A 3-D formation's checks still use its whole
# positions array and their temporaries, as measured before the planar ones were made
# blockwise.
_BYTES_PER_STEP = 5000.0
# The closed form builds no QP: its nodes, the Plan's arrays and the checks, measured
# with tracemalloc at about 950 bytes per interval (two agents, checks included).
_BYTES_PER_STEP_CLOSED = 1500.0
_BYTES_PER_STEP_CONSTRAINT = 2700.0
_BYTES_PER_STEP_AGENT = 16.0
_BYTES_PER_STEP_AGENT_3D = 500.0
#: Plans estimated below this are not checked against the memory available: reading it
#: costs more than a small plan's QP solve, and every process has this much to spare.
MEMORY_CHECK_ABOVE = 64.0 * 2**20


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


def memory_estimate(steps: int, n_constraints: int, n_agents: int, dimension: int = 2,
                    solved: bool = True) -> float:
    """Bytes a plan of ``steps`` intervals needs, about (measured, see the constants);
    ``solved=False``: the closed form's, which builds and solves no QP."""
    per_agent = _BYTES_PER_STEP_AGENT if dimension == 2 else _BYTES_PER_STEP_AGENT_3D
    base = _BYTES_PER_STEP if solved else _BYTES_PER_STEP_CLOSED
    return steps * (base + _BYTES_PER_STEP_CONSTRAINT * n_constraints
                    + per_agent * n_agents)


def _available_memory() -> float | None:
    """Bytes this process may still allocate: the system's available memory, or the
    address-space limit or the cgroup's limit when lower (Linux); None where none can
    be read."""
    found: list[float] = []
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                found.append(float(line.split()[1]) * 1024.0)
    except (OSError, ValueError, IndexError):
        try:
            found.append(float(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")))
        except (OSError, ValueError, AttributeError):
            pass
    try:
        import resource

        cap = resource.getrlimit(resource.RLIMIT_AS)[0]
        if cap != resource.RLIM_INFINITY:  # ulimit -v: the address space left
            pages = int(Path("/proc/self/statm").read_text().split()[0])
            found.append(float(cap) - pages * float(os.sysconf("SC_PAGE_SIZE")))
    except (ImportError, OSError, ValueError, IndexError):
        pass
    try:
        limit = Path("/sys/fs/cgroup/memory.max").read_text().strip()
        used = Path("/sys/fs/cgroup/memory.current").read_text().strip()
        if limit != "max":
            found.append(float(limit) - float(used))
    except (OSError, ValueError):
        pass
    return min(found) if found else None


def _constraints(value: Any) -> tuple[Constraint, ...]:
    """One constraint or an iterable of them, as a tuple."""
    hint = "pass a constraint or a list of them, e.g. [formqp.TurnRate(1.0)]"
    if isinstance(value, Constraint):
        return (value,)
    if value is None or isinstance(value, str | bytes | dict):
        raise FormqpError(f"constraints: expected constraints, got {value!r}; {hint}")
    try:
        cons = tuple(value)
    except TypeError:
        raise FormqpError(f"constraints: expected constraints, got {value!r}; {hint}") from None
    for i, con in enumerate(cons):
        if not isinstance(con, Constraint):
            raise FormqpError(f"constraints[{i}]: expected a formqp constraint, got {con!r}; "
                              f"{hint}")
    return cons


def reduced_problem(formation: Formation, duration: float = 1.0, steps: int = 100,
                    winding: int = 0, constraints: Iterable[Constraint] | Constraint = (),
                    solved: bool = True) -> ReducedProblem:
    """Validate the time grid and constraints and pose the :class:`ReducedProblem`.

    One memory rule for every planner: the plan is refused before anything is
    allocated when :func:`memory_estimate` of what it builds (``solved``: a QP and its
    solve; else the closed form's nodes only) exceeds the memory available.

    Raises
    ------
    FormqpError
        A bad duration, steps or winding; a winding too large for the heading to be
        represented exactly enough; a constraint whose window lies outside the plan;
        a plan that would need more memory than is available (before allocating it).
    """
    t_f = _duration(duration)
    k = _integer("steps", steps, minimum=1)
    w = _integer("winding", winding)
    cons = _constraints(constraints)
    for con in cons:
        con.check_window(t_f)
    dim = int(formation.offsets.shape[1])
    for i, con in enumerate(cons):
        sizes = [len(v) for v in (getattr(con, "lower", None), getattr(con, "upper", None),
                                  getattr(con, "centroid", None)) if isinstance(v, tuple)]
        if any(size != dim for size in sizes):
            raise FormqpError(f"constraints[{i}]: {con.label()} has {sizes[0]} coordinates "
                              f"but the formation is {dim}-D")
        inner = getattr(con, "regions", None) or ()
        if dim == 2 and any(getattr(c, "z", None) is not None for c in (con, *inner)):
            # Dropping it would plan round an obstacle the user meant to fly over.
            raise FormqpError(f"constraints[{i}]: {con.label()} has an altitude range z, but "
                              f"the formation is planar (2-D) and has no altitude; drop z "
                              f"(planar plans keep clear of obstacles at every height) or "
                              f"give (N, 3) positions")
    heading_change = 0.0 if formation.inertia == 0.0 else formation.heading_change(w)
    if abs(heading_change) > MAX_HEADING_CHANGE:
        raise FormqpError(
            f"winding: {w} turns are more than can be represented exactly enough (at most "
            f"{MAX_HEADING_CHANGE / (2 * math.pi):.0f}: beyond, the rounding of the heading "
            f"makes the plan miss the goal)")
    need = memory_estimate(k, len(cons), formation.n_agents, formation.start.shape[1],
                           solved)
    have = _available_memory() if need > MEMORY_CHECK_ABOVE else None
    if have is not None and need > have:
        raise FormqpError(
            f"steps: {'a plan' if solved else 'the closed form'} with {k} steps needs about "
            f"{need / 2**30:.3g} GiB of memory, more "
            f"than the {have / 2**30:.3g} GiB available; use fewer steps")
    return ReducedProblem(formation=formation, times=np.linspace(0.0, t_f, k + 1),
                          heading_change=heading_change, constraints=cons)


