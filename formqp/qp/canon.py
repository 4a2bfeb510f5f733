"""One reading of each constraint, for every kind of plan.

Each constraint class of :mod:`formqp.model.constraints` is written once, in
:data:`CANON_METHODS`, as rows on named quantities: the pose at the nodes and the
control points of the intervals its window covers, the pose at a time, the
centroid velocity and turn rate on an interval, the accelerations. Each entry says
how its window is read (see :mod:`formqp.model.constraints`). Every row carries its
unit into :attr:`~formqp.qp.assembly.QP.row_unit` (and ``cone_unit``): a quantity
states its own (rates of velocity plans are node differences, rate × h; a smooth
plan's node rates are in the user's units), and residuals judge each row in it, for
every kind of plan. Each kind of plan (planar or 3-D velocity plans, smooth plans, plans
that scale and shear) is a :class:`Quantities` that maps those quantities to its
unknowns; an assembler hands
its quantities to :func:`read_constraints`, and a constraint class without an entry
is an error, never skipped, as is a class a kind of plan refuses
(:attr:`Quantities.refused`, with the reason).

Quantities are :class:`~formqp.qp.rows.Lin` expressions. Axis ``a < dim`` is the
centroid's coordinate a, axis ``dim`` the heading.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..errors import FormqpError
from ..model.constraints import (
    AgentAcceleration,
    AgentSpeed,
    AngularAcceleration,
    CentroidAcceleration,
    CentroidBox,
    CentroidSpeed,
    Constraint,
    HeadingRange,
    TurnRate,
    Waypoint,
)
from .rows import Lin, RowBuilder

__all__ = ["CANON_METHODS", "Quantities", "Reading", "read_constraints"]


class Quantities(ABC):
    """The named quantities of one kind of plan as expressions of its unknowns.

    Attributes
    ----------
    times : ndarray, shape (K+1,)
    step : float
        h, the node spacing (s).
    dim : int
        Centroid coordinates (2 or 3).
    radius : float
        ρ = max_i |d_i|, the formation radius about the centroid.
    turns : bool
        Whether the heading may move (else its rates are 0 and turning terms drop).
    refusal : str
        Why a constraint class without an entry cannot be read here (for the error).
    refused : dict
        Classes with an entry that this kind of plan cannot read, each with the reason.
    """

    def __init__(self, times: NDArray[np.float64], dim: int, radius: float, turns: bool,
                 refusal: str, refused: Mapping[type[Constraint], str] | None = None) -> None:
        self.times = times
        self.step = float(times[1] - times[0])
        self.dim = dim
        self.radius = radius
        self.turns = turns
        self.refusal = refusal
        self.refused = dict(refused or {})

    @abstractmethod
    def pose_hull(self, axis: int, nodes: NDArray[np.int64],
                  steps: NDArray[np.int64]) -> list[Lin]:
        """Expressions whose convex hull holds the pose's ``axis`` at ``nodes`` and at
        every instant of the intervals ``steps`` (whose ends are among ``nodes``)."""

    @abstractmethod
    def pose_at(self, axis: int, k: int, alpha: float) -> Lin:
        """The pose's ``axis`` at ``t_k + alpha h`` (one expression)."""

    @abstractmethod
    def rates(self, steps: NDArray[np.int64]) -> tuple[list[Lin], Lin, float]:
        """``(centroid velocity per axis, turn rate, unit)`` at points whose convex hull
        holds the rates at every instant of the intervals ``steps``; each expression is
        ``unit`` times the rate (rad/s, length/s)."""

    def heading_bounds(self, nodes: NDArray[np.int64], steps: NDArray[np.int64],
                       lower: float, upper: float) -> list[tuple[Lin, float, float]]:
        """Rows ``(expr, lo, hi)`` that hold the heading in ``[lower, upper]`` at ``nodes``
        and on the intervals ``steps``; by default bounds on :meth:`pose_hull`."""
        return [(e, lower, upper) for e in self.pose_hull(self.dim, nodes, steps)]

    def heading_fixed(self, k: int, alpha: float, value: float
                      ) -> list[tuple[Lin, float, float]]:
        """Rows ``(expr, lo, hi)`` that fix the heading at ``t_k + alpha h`` to ``value``;
        by default :meth:`pose_at` equal to it."""
        return [(self.pose_at(self.dim, k, alpha), value, value)]

    def agent_velocities(self, steps: NDArray[np.int64]) -> tuple[list[Lin], list[Lin], float]:
        """``(axes, slack, unit)``: every agent's speed on the intervals ``steps`` is at
        most ``max`` when ``|axes| <= unit · max + s`` row by row for each ``s`` of
        ``slack``. By default ``|ċ| + ρ|θ̇| <= max`` (see :class:`AgentSpeed`), as
        ``|ċ| <= max ∓ ρ θ̇``."""
        velocity, turn, unit = self.rates(steps)
        if not self.turns:
            return velocity, [Lin.zero(turn.size)], unit
        return velocity, [sign * self.radius * turn for sign in (1.0, -1.0)], unit

    def accelerations(self, steps: NDArray[np.int64]) -> tuple[list[Lin], Lin, float]:
        """``(centroid acceleration per axis, angular acceleration, unit)`` on the
        intervals ``steps``, constant on each, ``unit`` times the acceleration."""
        raise FormqpError("acceleration limits only apply with dynamics='acceleration' "
                          "(velocity plans have no finite acceleration)")

    def turn_rate_squared(self, nodes: NDArray[np.int64]) -> Lin:
        """Upper bounds of ``θ̇²`` at ``nodes`` (rad²/s²)."""
        raise FormqpError("acceleration limits only apply with dynamics='acceleration'")


Held = tuple[NDArray[np.int64], NDArray[np.int64]]


@dataclass(frozen=True)
class Reading:
    """How one constraint class becomes rows.

    Attributes
    ----------
    rows : callable
        ``rows(con, held, quantities, out, owner)`` writes the rows into ``out``.
    window : {"pose", "rate", "instant"}
        ``"pose"``: a bound on the pose at every instant of the window, imposed on the
        nodes in it and on the whole of every interval it overlaps
        (:meth:`~formqp.model.constraints.Constraint.bound_nodes`,
        :meth:`~formqp.model.constraints.Constraint.interval_mask`); ``"rate"``: on
        every interval it overlaps; ``"instant"``: at the constraint's own time.
        ``held`` is ``(nodes, intervals)`` of that reading.
    """

    rows: Callable[[Constraint, Held, Quantities, RowBuilder, int], None]
    window: str


def _held(con: Constraint, window: str, times: NDArray[np.float64]) -> Held:
    if window == "instant":
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    steps = np.flatnonzero(con.interval_mask(times))
    nodes = np.flatnonzero(con.bound_nodes(times)) if window == "pose" else steps
    return nodes, steps


def _pose_bound(q: Quantities, out: RowBuilder, axis: int, held: Held, lower: float,
                upper: float, owner: int) -> None:
    if np.isfinite(lower) or np.isfinite(upper):
        for expr in q.pose_hull(axis, *held):
            out.bound(expr, lower, upper, owner)


def _centroid_box(con: Constraint, held: Held, q: Quantities, out: RowBuilder,
                  owner: int) -> None:
    assert isinstance(con, CentroidBox)
    for axis, (lo, hi) in enumerate(zip(con.lower, con.upper, strict=True)):
        _pose_bound(q, out, axis, held, lo, hi, owner)


def _heading_range(con: Constraint, held: Held, q: Quantities, out: RowBuilder,
                   owner: int) -> None:
    assert isinstance(con, HeadingRange)
    if np.isfinite(con.lower) or np.isfinite(con.upper):
        for expr, lo, hi in q.heading_bounds(*held, con.lower, con.upper):
            out.bound(expr, lo, hi, owner)


def _waypoint(con: Constraint, held: Held, q: Quantities, out: RowBuilder,
              owner: int) -> None:
    assert isinstance(con, Waypoint)
    duration = float(q.times[-1])
    if not 0.0 <= con.time <= duration:
        raise FormqpError(f"{con.label()}: time {con.time} is outside [0, {duration}]")
    k, alpha = con.bracket(q.times)
    for axis, value in enumerate(con.centroid or ()):
        out.bound(q.pose_at(axis, k, alpha), value, value, owner)
    if con.heading is not None:
        for expr, lo, hi in q.heading_fixed(k, alpha, con.heading):
            out.bound(expr, lo, hi, owner)


def _turn_rate(con: Constraint, held: Held, q: Quantities, out: RowBuilder,
               owner: int) -> None:
    assert isinstance(con, TurnRate)
    _, turn, unit = q.rates(held[1])
    out.bound(turn, -con.max * unit, con.max * unit, owner, unit)


def _speed(con: Constraint, held: Held, q: Quantities, out: RowBuilder, owner: int) -> None:
    # AgentSpeed: as the kind of plan bounds its agents' velocities
    # (Quantities.agent_velocities); CentroidSpeed: |ċ| <= max.
    assert isinstance(con, CentroidSpeed | AgentSpeed)
    if isinstance(con, AgentSpeed):
        axes, slack, unit = q.agent_velocities(held[1])
    else:
        axes, turn, unit = q.rates(held[1])
        slack = [Lin.zero(turn.size)]
    out.norm_le(axes, [(s, np.full(s.size, con.max * unit)) for s in slack], owner, unit)


def _angular_acceleration(con: Constraint, held: Held, q: Quantities, out: RowBuilder,
                          owner: int) -> None:
    assert isinstance(con, AngularAcceleration)
    _, turn, unit = q.accelerations(held[1])
    out.bound(turn, -con.max * unit, con.max * unit, owner, unit)


def _acceleration(con: Constraint, held: Held, q: Quantities, out: RowBuilder,
                  owner: int) -> None:
    # AgentAcceleration: |c̈| + ρ(|θ̈| + θ̇²) <= max with θ̇² at both ends of the interval
    # (θ̇ is linear on it), as |c̈| <= max ∓ ρ θ̈ − ρ θ̇²_end (see its docstring).
    assert isinstance(con, CentroidAcceleration | AgentAcceleration)
    steps = held[1]
    acc, turn, unit = q.accelerations(steps)
    limit = np.full(steps.size, con.max * unit)
    if isinstance(con, CentroidAcceleration) or not q.turns:
        out.norm_le(acc, [(Lin.zero(steps.size), limit)], owner, unit)
        return
    bounds = [(sign * q.radius * turn - q.radius * unit * q.turn_rate_squared(end), limit)
              for end in (steps, steps + 1) for sign in (-1.0, 1.0)]
    out.norm_le(acc, bounds, owner, unit)


#: The one reading of each constraint class (like cvxpy's ``CANON_METHODS``).
CANON_METHODS: dict[type[Constraint], Reading] = {
    CentroidBox: Reading(_centroid_box, "pose"),
    HeadingRange: Reading(_heading_range, "pose"),
    Waypoint: Reading(_waypoint, "instant"),
    TurnRate: Reading(_turn_rate, "rate"),
    CentroidSpeed: Reading(_speed, "rate"),
    AgentSpeed: Reading(_speed, "rate"),
    AngularAcceleration: Reading(_angular_acceleration, "rate"),
    CentroidAcceleration: Reading(_acceleration, "rate"),
    AgentAcceleration: Reading(_acceleration, "rate"),
}


def read_constraints(constraints: Iterable[Constraint], q: Quantities, out: RowBuilder,
                     labels: list[str]) -> None:
    """Write each constraint's rows into ``out``, owned by a new entry of ``labels``
    (its label); a class without an entry in :data:`CANON_METHODS` is an error."""
    for con in constraints:
        reading = CANON_METHODS.get(type(con))
        if type(con) in q.refused:
            raise FormqpError(f"{type(con).__name__}: {q.refused[type(con)]}")
        if reading is None:
            raise FormqpError(f"{type(con).__name__}: {q.refusal}")
        owner = len(labels)
        labels.append(con.label())
        try:
            reading.rows(con, _held(con, reading.window, q.times), q, out, owner)
        except FormqpError as exc:
            if str(exc).startswith(con.label()):
                raise
            raise FormqpError(f"{con.label()}: {exc}") from exc
