"""The exception tree of formqp, and its warnings.

Every error formqp raises on purpose is a :class:`FormqpError`, itself a
:class:`ValueError`, so ``except ValueError`` keeps working for callers that do
not care about the details::

    FormqpError
    ├── FormationError          bad start, goal or weights; a goal that is no proper rigid motion
    ├── InfeasibleError         the constraints admit no plan
    ├── SolverError             unknown settings, a failed solve
    │   ├── SolverUnavailableError   the backend is not installed
    │   └── ConvergenceError         local steps stopped without a plan (no proof that none exists)
    ├── ScenarioError           a scenario file that cannot be read or is invalid
    └── BatchUsageError         a batch that cannot start
"""

from __future__ import annotations

from typing import Any

__all__ = [
    "BatchUsageError",
    "ConvergenceError",
    "FormationError",
    "FormqpError",
    "InaccurateSolutionWarning",
    "InfeasibleError",
    "LargeOutputWarning",
    "ScenarioError",
    "ScenarioPathError",
    "SolverError",
    "SolverUnavailableError",
    "UnitsWarning",
]


class FormqpError(ValueError):
    """Base class of every error raised by formqp."""


class FormationError(FormqpError):
    """Bad start/goal/weights: wrong shapes, non-finite values, or a goal that is
    not congruent to the start by a proper rigid motion."""


class InfeasibleError(FormqpError):
    """The constraints admit no plan.

    Attributes
    ----------
    constraints : tuple of Constraint
        The constraints found to conflict (an irreducible set for a plan's own
        constraints, or those an infeasibility certificate names; empty when the
        solver named none). Where only a label was known it stands in the tuple.
    labels : tuple of str
        Their labels (``Constraint.label()``), as in the message.
    info : formqp.recovery.info.SCPInfo or None
        When the exact mode's steps settled at a violation: its steps, QP time and
        statuses, as a plan's ``scp`` would have them (else None).
    """

    def __init__(self, message: str, constraints: tuple[Any, ...] = (), *,
                 info: Any = None) -> None:
        super().__init__(message)
        self.constraints = tuple(constraints)
        self.info = info

    @property
    def labels(self) -> tuple[str, ...]:
        return tuple(c if isinstance(c, str) else c.label() for c in self.constraints)


class SolverError(FormqpError):
    """A backend failed, was given unknown settings, or returned no usable answer."""


class SolverUnavailableError(SolverError):
    """The requested backend is not installed (or not known)."""


class ConvergenceError(SolverError):
    """Local convex steps (the exact mode, a scaling formation's steps) stopped before
    they reached a plan that meets the true constraints: out of steps, or settled at a
    violation. A local search that stops is no proof that no plan exists (the global
    mode's "no route" is: an :class:`InfeasibleError`).

    Attributes
    ----------
    info : formqp.recovery.info.SCPInfo
        Iterations, final trust region, QP time and the last violation.
    """

    def __init__(self, message: str, info: Any) -> None:
        super().__init__(message)
        self.info = info


class ScenarioError(FormqpError):
    """A scenario file that cannot be read or does not describe a valid problem.

    Attributes
    ----------
    source : str
        The file (or ``"<string>"``).
    field : str or None
        The field at fault, e.g. ``"goal"``, ``"start[3]"``, ``"constraints[1].max"``.
    """

    def __init__(self, source: str, field: str | None, message: str) -> None:
        where = f"{source}: {field}" if field else source
        super().__init__(f"{where}: {message}")
        self.source = source
        self.field = field
        self.reason = message


class ScenarioPathError(FormqpError):
    """A scenario path that does not exist, or paths with no scenario file under them."""


class BatchUsageError(FormqpError):
    """The batch cannot start: no such path, no scenario found, no scheduler reachable."""


class InaccurateSolutionWarning(UserWarning):
    """The solver stopped, but formqp's residual check did not pass."""


class UnitsWarning(UserWarning):
    """A value that is valid but most likely in the wrong unit (a heading of many
    turns: degrees where radians are meant)."""


class LargeOutputWarning(UserWarning):
    """An output file that will be large (a trajectory of millions of rows): it takes
    a while and much disk; fewer steps give a smaller file."""
