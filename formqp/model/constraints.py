"""Constraints on the reduced variables (centroid c and heading θ).

Each constraint is plain data, validated on construction. How it becomes rows
of the QP is written once per class in :data:`formqp.qp.canon.CANON_METHODS`, for
every kind of plan; cvxpy models it again in :mod:`formqp.solvers.cvxpy_backend`
and the IPOPT baseline in :mod:`formqp.bench.baselines.nonconvex` (independent
cross-checks), and it is checked on the recovered agent paths in
:mod:`formqp.recovery.checks`. All of them read windows through the methods here.

Time windows ``[start, end]`` are in seconds; ``None`` means the start or the
end of the horizon. A constraint holds throughout its window, between nodes too:

* a limit on rates applies to every interval that overlaps the window
  (:meth:`Constraint.interval_mask`), and a window of zero length to the
  intervals that contain it;
* a bound on the pose applies to the nodes in the window and to the whole of
  every interval that overlaps it (:meth:`Constraint.bound_nodes`): for velocity
  plans c and θ are linear between nodes, so both nodes of such an interval; for
  smooth plans (``dynamics="acceleration"``) the pose is a quadratic Bézier curve
  on each interval, so its three control points ``x_k``, ``x_k + (h/2) ẋ_k`` and
  ``x_{k+1}``. Either way the bound holds at every instant of the window, exactly;
  on an interval the window only partly covers it holds on the whole interval.

Angles are in radians.
"""

from __future__ import annotations

import math
import numbers
import warnings
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import FormqpError, UnitsWarning

__all__ = [
    "ACCELERATION_ONLY",
    "AgentAcceleration",
    "AgentSpeed",
    "AngularAcceleration",
    "CentroidAcceleration",
    "CentroidBox",
    "CentroidSpeed",
    "Constraint",
    "HeadingRange",
    "TurnRate",
    "Waypoint",
]

# Window edges within this fraction of the duration count as on the edge.
_TIME_SLACK = 1e-9
#: A heading bound beyond this many radians (two turns) is most likely in degrees.
HEADING_WARN = 4.0 * math.pi
# The default of a limit the caller must give: compared by identity, so an explicit
# nan is still "not a finite number".
_REQUIRED = float("nan")


def _number(owner: str, name: str, value: Any, *, positive: bool = False,
            allow_inf: bool = False) -> float:
    if value is _REQUIRED:
        raise FormqpError(f"{owner}.{name} is required")
    # Numbers only: a string such as "2.0" is refused, as is a complex number.
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise FormqpError(f"{owner}.{name}: expected a number, got {value!r}")
    x = float(value)
    if math.isnan(x) or (math.isinf(x) and not allow_inf):
        raise FormqpError(f"{owner}.{name}: expected a finite number, got {value!r}")
    if positive and not x > 0:
        raise FormqpError(f"{owner}.{name}: must be > 0, got {value!r}")
    return x


def _heading(owner: str, name: str, value: float) -> float:
    """Warn about a heading that is more than two turns: radians were probably meant."""
    if math.isfinite(value) and abs(value) > HEADING_WARN:
        warnings.warn(f"{owner}.{name} = {value:g} rad is {value / (2 * math.pi):.3g} turns; "
                      f"headings are in radians (math.radians({value:g}) = "
                      f"{math.radians(value):.6g})", UnitsWarning, stacklevel=4)
    return value


def _whole_heading(owner: str, name: str, value: float) -> float:
    """Warn about a heading bound that is a whole number above π (``HeadingRange(-10,
    10)``): degrees were probably meant (a bound of many turns already warned)."""
    if math.pi < abs(value) <= HEADING_WARN and value == round(value):
        warnings.warn(f"{owner}.{name} = {value:g} rad is {math.degrees(value):.4g}°; "
                      f"headings are in radians (math.radians({value:g}) = "
                      f"{math.radians(value):.6g})", UnitsWarning, stacklevel=4)
    return value


def _point(owner: str, name: str, value: Any) -> tuple[float, ...]:
    """Two numbers (x, y), or three (x, y, z) for a 3-D formation."""
    if isinstance(value, str | bytes):
        raise FormqpError(f"{owner}.{name}: expected two numbers (x, y) or three (x, y, z), "
                          f"got {value!r}")
    try:
        items = list(value)
    except TypeError:
        raise FormqpError(f"{owner}.{name}: expected two numbers (x, y) or three (x, y, z), "
                          f"got {value!r}") from None
    if len(items) not in (2, 3):
        raise FormqpError(f"{owner}.{name}: expected two numbers (x, y) or three (x, y, z), "
                          f"got {value!r}")
    return tuple(_number(owner, name, v, allow_inf=True) for v in items)


@dataclass(frozen=True)
class Constraint:
    """Base class: a constraint active during the window ``[start, end]`` (seconds)."""

    start: float | None = field(default=None, kw_only=True)
    end: float | None = field(default=None, kw_only=True)

    def __post_init__(self) -> None:
        name = type(self).__name__
        for attr in ("start", "end"):
            value = getattr(self, attr)
            if value is not None:
                object.__setattr__(self, attr, _number(name, attr, value))
        if self.start is not None and self.end is not None and self.end < self.start:
            raise FormqpError(f"{name}: window end {self.end} is before its start {self.start}")

    def window(self, duration: float) -> tuple[float, float]:
        """The window clipped to ``[0, duration]``."""
        lo = 0.0 if self.start is None else self.start
        hi = duration if self.end is None else self.end
        return lo, hi

    def check_window(self, duration: float) -> None:
        """A window wholly outside ``[0, duration]`` is an error (it would constrain nothing)."""
        lo, hi = self.window(duration)
        slack = _TIME_SLACK * duration
        if lo > duration + slack or hi < -slack:
            raise FormqpError(f"{self.label()}: the window [{lo:g}, {hi:g}] s lies outside the "
                              f"plan's [0, {duration:g}] s")

    def node_mask(self, times: NDArray[np.float64]) -> NDArray[np.bool_]:
        """Nodes whose time lies in the window (where violations are measured)."""
        lo, hi = self.window(float(times[-1]))
        slack = _TIME_SLACK * float(times[-1])
        return (times >= lo - slack) & (times <= hi + slack)

    def overlap_mask(self, times: NDArray[np.float64]) -> NDArray[np.bool_]:
        """Intervals ``[t_k, t_{k+1}]`` that share more than an instant with the window."""
        lo, hi = self.window(float(times[-1]))
        slack = _TIME_SLACK * float(times[-1])
        return (times[:-1] < hi - slack) & (times[1:] > lo + slack)

    def interval_mask(self, times: NDArray[np.float64]) -> NDArray[np.bool_]:
        """Intervals ``[t_k, t_{k+1}]`` that overlap the window (for a window of zero
        length: the intervals that contain it), where a rate limit applies."""
        lo, hi = self.window(float(times[-1]))
        slack = _TIME_SLACK * float(times[-1])
        overlap = self.overlap_mask(times)
        if not overlap.any():
            overlap = (times[:-1] <= hi + slack) & (times[1:] >= lo - slack)
        return overlap

    def bound_nodes(self, times: NDArray[np.float64]) -> NDArray[np.bool_]:
        """Nodes where a bound on positions is imposed so that it holds throughout the
        window: both ends of every interval that overlaps it, and its own nodes."""
        steps = self.interval_mask(times)
        nodes = self.node_mask(times)
        nodes[:-1] |= steps
        nodes[1:] |= steps
        return nodes

    def label(self) -> str:
        """A short human-readable description, used in error messages and reports: the
        dataclass fields that are set (not the cached properties stored beside them)."""
        given = {f.name: getattr(self, f.name) for f in fields(self)}
        return f"{type(self).__name__}(" + ", ".join(
            f"{k}={v!r}" for k, v in given.items() if v is not None) + ")"


@dataclass(frozen=True)
class CentroidBox(Constraint):
    """Keep the centroid in the box ``lower <= c <= upper`` (use ±inf for no bound);
    three bounds each for a 3-D formation (the third: altitude limits).

    Exact: it is imposed where the centroid's path between nodes is the convex hull
    of (the nodes, or a smooth plan's Bézier control points), so it holds at all
    times of the window.
    """

    lower: tuple[float, ...] = (-math.inf, -math.inf)
    upper: tuple[float, ...] = (math.inf, math.inf)

    def __post_init__(self) -> None:
        super().__post_init__()
        lo = _point("CentroidBox", "lower", self.lower)
        hi = _point("CentroidBox", "upper", self.upper)
        # A bound left at its default follows the other's dimension.
        if len(lo) != len(hi):
            if all(v == -math.inf for v in lo):
                lo = (-math.inf,) * len(hi)
            elif all(v == math.inf for v in hi):
                hi = (math.inf,) * len(lo)
            else:
                raise FormqpError(f"CentroidBox: lower {lo} and upper {hi} have different "
                                  f"lengths")
        for axis in range(len(lo)):
            if lo[axis] == math.inf or hi[axis] == -math.inf:
                raise FormqpError(
                    f"CentroidBox.{'lower' if lo[axis] == math.inf else 'upper'}: the bound "
                    f"{lo[axis] if lo[axis] == math.inf else hi[axis]} on axis {'xyz'[axis]} "
                    f"can never hold (use -inf for no lower bound, inf for no upper bound)")
            if lo[axis] > hi[axis]:
                raise FormqpError(
                    f"CentroidBox: lower {lo} exceeds upper {hi} on axis {'xyz'[axis]}")
        object.__setattr__(self, "lower", lo)
        object.__setattr__(self, "upper", hi)


@dataclass(frozen=True)
class CentroidSpeed(Constraint):
    """Limit the centroid speed, ``|dc/dt| <= max`` (Euclidean norm).

    A second-order cone per interval. Backends without cones (OSQP) use the
    inscribed regular polygon of :data:`formqp.qp.POLYGON_SIDES` sides: an inner
    approximation, so the plan is still feasible but may be slightly slower.
    """

    max: float = _REQUIRED

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "max", _number("CentroidSpeed", "max", self.max, positive=True))


@dataclass(frozen=True)
class TurnRate(Constraint):
    """Limit the turn rate, ``|dθ/dt| <= max`` (rad/s)."""

    max: float = _REQUIRED

    def __post_init__(self) -> None:
        super().__post_init__()
        rate = _number("TurnRate", "max", self.max, positive=True)
        if math.isfinite(rate) and rate > 2.0 * math.pi:
            warnings.warn(f"TurnRate.max = {rate:g} rad/s is {rate / (2 * math.pi):.3g} turns "
                          f"per second; turn rates are in radians per second "
                          f"(math.radians({rate:g}) = {math.radians(rate):.6g})", UnitsWarning,
                          stacklevel=3)
        object.__setattr__(self, "max", rate)


@dataclass(frozen=True)
class HeadingRange(Constraint):
    """Keep the heading, relative to the start heading, in ``[lower, upper]`` (radians)."""

    lower: float = -math.inf
    upper: float = math.inf

    def __post_init__(self) -> None:
        super().__post_init__()
        lo = _whole_heading("HeadingRange", "lower", _heading(
            "HeadingRange", "lower", _number("HeadingRange", "lower", self.lower, allow_inf=True)))
        hi = _whole_heading("HeadingRange", "upper", _heading(
            "HeadingRange", "upper", _number("HeadingRange", "upper", self.upper, allow_inf=True)))
        if lo == math.inf or hi == -math.inf:
            name, value = ("lower", lo) if lo == math.inf else ("upper", hi)
            raise FormqpError(f"HeadingRange.{name}: the bound {value} can never hold (use "
                              f"-inf for no lower bound, inf for no upper bound)")
        if lo > hi:
            raise FormqpError(f"HeadingRange: lower {lo} exceeds upper {hi}")
        object.__setattr__(self, "lower", lo)
        object.__setattr__(self, "upper", hi)


@dataclass(frozen=True)
class Waypoint(Constraint):
    """Pass through a pose at ``time``: the centroid ``(x, y)`` (``(x, y, z)`` in 3-D),
    the heading (radians, relative to the start heading), or both.

    ``time`` need not be a node: c and θ are linear between nodes, so the pose at
    any time is an exact linear function of the two neighbouring nodes.
    """

    time: float = 0.0
    centroid: tuple[float, ...] | None = None
    heading: float | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "time", _number("Waypoint", "time", self.time))
        if self.start is not None or self.end is not None:
            raise FormqpError("Waypoint: start and end do not apply (a waypoint holds at "
                              f"its time, {self.time:g} s)")
        if self.centroid is None and self.heading is None:
            raise FormqpError("Waypoint: give a centroid, a heading or both")
        if self.centroid is not None:
            c = _point("Waypoint", "centroid", self.centroid)
            if not all(math.isfinite(v) for v in c):
                raise FormqpError(f"Waypoint.centroid: expected finite numbers, got {c}")
            object.__setattr__(self, "centroid", c)
        if self.heading is not None:
            object.__setattr__(self, "heading", _heading(
                "Waypoint", "heading", _number("Waypoint", "heading", self.heading)))

    def check_window(self, duration: float) -> None:
        """A waypoint's time must lie in ``[0, duration]``."""
        if not 0.0 <= self.time <= duration:
            raise FormqpError(f"{self.label()}: time {self.time} is outside [0, {duration}] "
                              f"(the plan's duration)")

    def bracket(self, times: NDArray[np.float64]) -> tuple[int, float]:
        """``(k, a)`` with ``t_k <= time <= t_{k+1}`` and ``a = (time − t_k) / (t_{k+1} − t_k)``:
        c and θ are linear between nodes, so the pose at ``time`` is
        ``(1 − a) x_k + a x_{k+1}``."""
        k = min(int(np.searchsorted(times, self.time, side="right")) - 1, times.size - 2)
        return k, float((self.time - times[k]) / (times[k + 1] - times[k]))


@dataclass(frozen=True)
class AgentSpeed(Constraint):
    """Limit every agent's speed, ``|dr_i/dt| <= max``.

    Not convex in θ as it stands. formqp imposes the conservative convex bound
    ``|dc/dt| + ρ |dθ/dt| <= max`` with ρ = max_i |d_i| the formation radius
    about the centroid: since ``dr_i/dt = dc/dt + (dθ/dt) J R(θ) d_i``, every
    agent then keeps under the limit at every instant. The bound is tight for the
    agent at distance ρ when it moves along the centroid velocity; elsewhere it
    is cautious. It is written as two cones per interval,
    ``|Δc| <= max·h ∓ ρ Δθ``.
    """

    max: float = _REQUIRED

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "max", _number("AgentSpeed", "max", self.max, positive=True))


@dataclass(frozen=True)
class CentroidAcceleration(Constraint):
    """Limit the centroid acceleration, ``|d²c/dt²| <= max`` (Euclidean norm).

    For ``dynamics="acceleration"`` only, where the acceleration is constant on
    each interval: one second-order cone per interval inside the window, exact.
    """

    max: float = math.inf

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "max",
                           _number("CentroidAcceleration", "max", self.max, positive=True))


@dataclass(frozen=True)
class AngularAcceleration(Constraint):
    """Limit the angular acceleration, ``|d²θ/dt²| <= max`` (rad/s²).

    For ``dynamics="acceleration"`` only: two linear rows per interval, exact.
    """

    max: float = math.inf

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "max",
                           _number("AngularAcceleration", "max", self.max, positive=True))


@dataclass(frozen=True)
class AgentAcceleration(Constraint):
    """Limit every agent's acceleration, ``|d²r_i/dt²| <= max``.

    For ``dynamics="acceleration"`` only. Agent i accelerates by
    ``c̈ + R(θ)(θ̈ J − θ̇²) d_i`` (J the quarter turn), and the second term has
    length ``|d_i| sqrt(θ̈² + θ̇⁴) <= ρ (|θ̈| + θ̇²)`` with ρ = max_i |d_i|. formqp
    imposes the convex bound ``|c̈| + ρ (|θ̈| + θ̇²) <= max``, so every agent keeps
    under the limit at every instant: conservative, tight for a formation that does
    not turn. On each interval c̈ and θ̈ are constant and θ̇ is linear, so θ̇² peaks
    at an end: the bound is imposed with θ̇² at both ends (four cones per interval).
    """

    max: float = math.inf

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "max",
                           _number("AgentAcceleration", "max", self.max, positive=True))


#: Constraints that only exist for ``dynamics="acceleration"``.
ACCELERATION_ONLY = (CentroidAcceleration, AngularAcceleration, AgentAcceleration)
