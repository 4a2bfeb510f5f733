"""The exception tree of formqp.

Every error formqp raises on purpose is a :class:`FormqpError`, itself a
:class:`ValueError`, so ``except ValueError`` keeps working for callers that do
not care about the details.
"""

from __future__ import annotations

__all__ = [
    "FormationError",
    "FormqpError",
    "InfeasibleError",
    "SolverError",
    "SolverUnavailableError",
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
    constraints : tuple of str
        Labels of the constraints named by the solver's infeasibility
        certificate (empty when the solver gave none).
    """

    def __init__(self, message: str, constraints: tuple[str, ...] = ()) -> None:
        super().__init__(message)
        self.constraints = constraints


class SolverError(FormqpError):
    """A backend failed, was given unknown settings, or returned no usable answer."""


class SolverUnavailableError(SolverError):
    """The requested backend is not installed (or not known)."""
