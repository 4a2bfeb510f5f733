"""Formation geometry: validate start and goal, split them into centroid,
heading and body-frame offsets, and check that the goal is the start moved by a
proper rigid motion.

Agents are numbered from 0 in every message, as in the arrays.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import FormationError
from ..geometry import rotation_matrix

__all__ = [
    "ROUNDING_ULPS",
    "Formation",
    "about_centroid",
    "as_points",
    "as_weights",
    "fit_motion",
    "formation_of",
    "make_formation",
]

#: Relative tolerance of the congruence check, times the formation's size (its diameter
#: 2ρ about the centroid); the rounding of the coordinates' magnitude is added to it.
CONGRUENCE_TOL = 1e-6
# Rounding allowance, in units of the float spacing at the largest coordinate: the
# centroid, the offsets and the rotation each cost a few roundings.
ROUNDING_ULPS = 64
# Pairwise diagnostics take O(N^2) time but only O(N * _PAIR_BLOCK) memory; above
# this many agents they are skipped.
_PAIRWISE_LIMIT = 20000
_PAIR_BLOCK = 256
#: The coordinates must hold the motion and the shape to this fraction of their size:
#: far from the origin the float spacing of map coordinates grows (0.125 m at 1e15), and
#: agent paths written in them would not have the motion (nor the cost) planned.
DIGITS_TOL = 1e-5
# A radius below this makes the inertia ρ² underflow: the agents cannot be told apart.
_EPS = float(np.finfo(float).eps)
_TINY_RADIUS = float(np.sqrt(np.finfo(float).tiny)) * 1e8


@dataclass(frozen=True, eq=False)
class Formation:
    """A rigid formation and the rigid motion it must make.

    The body frame is the start frame translated to the weighted centroid, so
    the start heading is 0 and ``r_i(t) = c(t) + R(θ(t)) d_i``.

    Attributes
    ----------
    start, goal : ndarray, shape (N, 2)
        Agent positions at t = 0 and t = duration, as given.
    weights : ndarray, shape (N,)
        Energy weights m_i (all ones by default).
    offsets : ndarray, shape (N, 2)
        Body-frame offsets d_i about the weighted centroid, ``Σ m_i d_i = 0``.
    mass : float
        M = Σ m_i.
    inertia : float
        I = Σ m_i |d_i|².
    radius : float
        ρ = max_i |d_i|, the formation radius about the centroid.
    start_centroid, goal_centroid : ndarray, shape (2,)
        Weighted centroids of start and goal.
    rotation : float
        Shortest heading change from start to goal, in (-π, π].
    fit_error : float
        max_i |goal_i − (goal_centroid + R(rotation) d_i)|: how far the given goal
        is from an exact rigid image of the start (rounding in the input).
    tolerance : float
        The congruence tolerance the goal was checked against (metres): relative to
        the formation's size, plus the rounding of the coordinates' magnitude. A plan
        whose goal error exceeds ``tolerance + fit_error`` has missed the goal.
    """

    start: NDArray[np.float64]
    goal: NDArray[np.float64]
    weights: NDArray[np.float64]
    offsets: NDArray[np.float64]
    mass: float
    inertia: float
    radius: float
    start_centroid: NDArray[np.float64]
    goal_centroid: NDArray[np.float64]
    rotation: float
    fit_error: float
    tolerance: float = 0.0

    @property
    def n_agents(self) -> int:
        return int(self.offsets.shape[0])

    def heading_change(self, winding: int = 0) -> float:
        """Total heading change: the shortest turn plus ``winding`` full turns."""
        return self.rotation + 2.0 * np.pi * winding

    def place(self, centroid: ArrayLike, heading: ArrayLike) -> NDArray[np.float64]:
        """Agent positions for poses: ``centroid`` (..., 2), ``heading`` (...) → (..., N, 2)."""
        c = np.asarray(centroid, dtype=float)
        th = np.asarray(heading, dtype=float)[..., None]
        cos, sin = np.cos(th), np.sin(th)
        dx, dy = self.offsets[:, 0], self.offsets[:, 1]
        # Written out rather than as an einsum: this is the O(N·K) hot path.
        out = np.empty((*th.shape[:-1], dx.size, 2))
        out[..., 0] = c[..., 0, None] + cos * dx - sin * dy
        out[..., 1] = c[..., 1, None] + sin * dx + cos * dy
        return out


def _real_array(value: Any, name: str, what: str) -> NDArray[np.float64]:
    """``value`` as a float array; strings, booleans and complex numbers are refused
    (numbers are numbers, and a complex array would lose its imaginary part)."""
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise FormationError(f"{name}: expected {what} ({exc})") from None
    if raw.dtype.kind in "iuf" and not isinstance(value, np.ndarray) and any(
            isinstance(v, bool | np.bool_) for v in np.asarray(value, dtype=object).flat):
        # numpy casts booleans mixed with numbers to numbers without a word.
        raise FormationError(f"{name}: expected {what}, got booleans")
    if raw.dtype.kind not in "iuf" and not (raw.dtype.kind == "O" and all(
            isinstance(v, numbers.Real) and not isinstance(v, bool) for v in raw.flat)):
        kind = {"c": "complex numbers", "b": "booleans", "U": "strings", "S": "strings"}.get(
            raw.dtype.kind, f"values of type {raw.dtype}")
        raise FormationError(f"{name}: expected {what}, got {kind}")
    try:
        return np.asarray(raw, dtype=float)
    except (TypeError, ValueError) as exc:
        raise FormationError(f"{name}: expected {what} ({exc})") from None


def as_points(value: Any, name: str, dim: int = 2) -> NDArray[np.float64]:
    arr = _real_array(value, name, f"an (N, {dim}) array of numbers")
    if arr.ndim != 2 or arr.shape[1] != dim or arr.shape[0] < 1:
        raise FormationError(f"{name}: expected shape (N, {dim}) with N >= 1, got {arr.shape}")
    bad = np.flatnonzero(~np.isfinite(arr).all(axis=1))
    if bad.size:
        i = int(bad[0])
        raise FormationError(f"{name}: agent {i} has a non-finite position {arr[i].tolist()}")
    return arr


def as_weights(value: Any, n: int) -> NDArray[np.float64]:
    if value is None:
        return np.ones(n)
    w = _real_array(value, "weights", f"{n} positive numbers")
    if w.shape != (n,):
        raise FormationError(f"weights: expected shape ({n},), one per agent, got {w.shape}")
    bad = np.flatnonzero(~(np.isfinite(w) & (w > 0)))
    if bad.size:
        i = int(bad[0])
        raise FormationError(
            f"weights: agent {i} has weight {float(w[i])!r}; weights must be > 0 and finite")
    return w


def fit_motion(offsets: NDArray, moved: NDArray, weights: NDArray) -> float:
    """Weighted least-squares rotation angle taking ``offsets`` onto ``moved``."""
    dot = float(weights @ np.einsum("na,na->n", offsets, moved))
    cross = float(weights @ (offsets[:, 0] * moved[:, 1] - offsets[:, 1] * moved[:, 0]))
    if dot == 0.0 and cross == 0.0:
        return 0.0
    return math.atan2(cross, dot)


def _digits(a: float, b: float) -> tuple[str, str]:
    """``a`` and ``b`` with just enough significant digits to tell them apart."""
    for p in range(6, 18):
        x, y = f"{a:.{p}g}", f"{b:.{p}g}"
        if x != y:
            break
    return x, y


def _changed_pairs(start: NDArray, goal: NDArray, count: int = 3
                   ) -> list[tuple[float, int, int, float, float]]:
    """The ``count`` pairs whose distance changes most, as ``(change, i, j, d0, d1)``:
    O(N²) time in blocks of rows, O(N · block) memory."""
    n = start.shape[0]
    best: list[tuple[float, int, int, float, float]] = []
    cols = np.arange(n)
    for lo in range(0, n, _PAIR_BLOCK):
        rows = np.arange(lo, min(n, lo + _PAIR_BLOCK))
        d0 = np.linalg.norm(start[rows, None] - start[None], axis=-1)
        d1 = np.linalg.norm(goal[rows, None] - goal[None], axis=-1)
        change = np.where(rows[:, None] < cols[None], np.abs(d1 - d0), -1.0)
        flat = np.argsort(-change, axis=None)[:count]
        for r, j in zip(*np.unravel_index(flat, change.shape), strict=True):
            if change[r, j] >= 0.0:
                best.append((float(change[r, j]), int(rows[r]), int(j), float(d0[r, j]),
                             float(d1[r, j])))
        best = sorted(best, key=lambda b: -b[0])[:count]
    return best


def _reordering(start: NDArray, goal: NDArray, atol: float) -> list[tuple[int, int]] | None:
    """Pairs (goal agent, start agent) when the goal looks like the start with its agents
    renumbered: the sorted distances to the mean agree but not agent by agent. O(N log N)."""
    r0 = np.linalg.norm(start - start.mean(axis=0), axis=1)
    r1 = np.linalg.norm(goal - goal.mean(axis=0), axis=1)
    o0, o1 = np.argsort(r0, kind="stable"), np.argsort(r1, kind="stable")
    if np.abs(r0[o0] - r1[o1]).max() > atol or np.abs(r0 - r1).max() <= atol:
        return None
    match = np.empty(start.shape[0], dtype=int)
    match[o1] = o0
    # Only a renumbering that makes the goal congruent counts (not a moved agent
    # that happens to keep its distance to the mean).
    renumbered = np.empty_like(goal)
    renumbered[match] = goal
    a, b = start - start.mean(axis=0), renumbered - renumbered.mean(axis=0)
    one = np.ones(start.shape[0])
    fit = np.linalg.norm(b - a @ rotation_matrix(fit_motion(a, b, one)).T, axis=1)
    if fit.max() > atol:
        return None
    return [(j, int(match[j])) for j in range(start.shape[0]) if match[j] != j]


def _diagnose(start: NDArray, goal: NDArray, offsets: NDArray, moved: NDArray,
              residual: NDArray, atol: float, names: tuple[str, str] = ("start", "goal")
              ) -> str:
    """Explain why no proper rigid motion takes start onto goal, called ``names``
    (O(N) memory)."""
    a, b = names
    n = start.shape[0]
    if n <= _PAIRWISE_LIMIT:
        worst = _changed_pairs(start, goal)
        if worst and worst[0][0] > atol:
            pairs = _reordering(start, goal, atol)
            if pairs:
                text = ", ".join(f"{b} agent {j} matches {a} agent {i}" for j, i in pairs[:5])
                return f"the {b} agents appear to be reordered ({text})"
            parts = []
            for change, i, j, d0, d1 in (w for w in worst if w[0] > atol):
                x, y = _digits(d0, d1)
                parts.append(f"agents {i} and {j} are {x} apart at the {a} but {y} at the {b} "
                             f"(changed by {change:.3g})")
            return f"pairwise distances change, most for the first pair: {'; '.join(parts)}"
    # Distances agree (or N is too large to compare them all): try a reflection.
    mirrored = offsets * np.array([1.0, -1.0])
    phi = fit_motion(mirrored, moved, np.ones(n))
    rot = rotation_matrix(phi)
    mirror_residual = np.linalg.norm(moved - mirrored @ rot.T, axis=1)
    if mirror_residual.max() <= atol:
        arms = offsets[1:] - offsets[0]
        j = int(np.argmax(np.linalg.norm(arms, axis=1)))
        k = int(np.argmax(np.abs(arms[j, 0] * arms[:, 1] - arms[j, 1] * arms[:, 0])))
        return (f"the {b} is a mirror image of the {a}: all distances match, but the "
                f"triangle of agents 0, {j + 1}, {k + 1} is turned over")
    far = np.argsort(-residual)[:3]
    text = ", ".join(f"agent {int(i)} is {residual[i]:.3g} off" for i in far)
    return f"no rigid motion maps {a} onto {b} ({text})"


def about_centroid(points: NDArray, weights: NDArray, mass: float) -> tuple[NDArray, NDArray]:
    """``(centroid, offsets)`` computed from differences to the first agent, so that
    map coordinates far from the origin keep the offsets' digits."""
    rel = points - points[0]
    shift = weights @ rel / mass
    return points[0] + shift, rel - shift


def check_digits(magnitude: float, size: float, c0: NDArray, c1: NDArray,
                 names: tuple[str, str] = ("start", "goal")) -> None:
    """Refuse coordinates of ``magnitude`` whose float spacing exceeds :data:`DIGITS_TOL`
    of the larger of the formation's ``size`` and its motion ``|c1 − c0|``."""
    length = max(size, math.dist(c0, c1))
    spacing = float(np.spacing(magnitude))
    if length > 0.0 and spacing > DIGITS_TOL * length:
        raise FormationError(
            f"{names[0]}, {names[1]}: coordinates of magnitude {magnitude:.3g} are held to "
            f"steps of {spacing:.3g} only, more than {DIGITS_TOL:g} of the formation's size "
            f"and motion ({length:.3g}): the agents' paths could not carry the motion planned "
            f"nor its cost; give the positions relative to a point near the formation")


def make_formation(start: ArrayLike, goal: ArrayLike, weights: ArrayLike | None = None,
                   tol: float = CONGRUENCE_TOL, *,
                   names: tuple[str, str] = ("start", "goal")) -> Formation:
    """Validate start and goal and build their :class:`Formation`.

    Parameters
    ----------
    start, goal : array_like, shape (N, 2)
        Agent positions at the start and at the goal.
    weights : array_like, shape (N,), optional
        Positive energy weights m_i; default all ones.
    tol : float
        Congruence tolerance, relative to the formation's size 2ρ; the rounding of
        the coordinates' magnitude is added to it. Agents closer together than
        about 1e-146 (where ρ² underflows) count as coincident: a point formation.
    names : (str, str)
        What to call start and goal in messages (a re-planner checks poses against
        its shape).

    Raises
    ------
    FormationError
        Wrong shapes, non-finite values, non-positive weights, or a goal that is not
        the start moved by a proper rigid motion (the message says which agents).
    """
    a, b = names
    s = as_points(start, a)
    g = as_points(goal, b)
    if g.shape != s.shape:
        raise FormationError(f"{b}: has {g.shape[0]} agents but {a} has {s.shape[0]}")
    return formation_of(s, g, as_weights(weights, s.shape[0]), tol, names)


def formation_of(s: NDArray[np.float64], g: NDArray[np.float64], w: NDArray[np.float64],
                 tol: float = CONGRUENCE_TOL,
                 names: tuple[str, str] = ("start", "goal")) -> Formation:
    """:func:`make_formation` of start and goal arrays already read: float arrays of one
    shape (N, 2), finite, and valid weights (a re-planner that has read them checks
    only what changes per call: the congruence and the digits).

    Raises
    ------
    FormationError
        A goal that is not the start moved by a proper rigid motion, or coordinates
        whose digits cannot hold the motion.
    """
    b = names[1]
    a = names[0]
    mass = float(w.sum())
    c0, offsets = about_centroid(s, w, mass)
    c1, moved = about_centroid(g, w, mass)
    squares = np.einsum("na,na->n", offsets, offsets)
    radius = math.sqrt(float(squares.max()))
    magnitude = float(max(np.abs(s).max(), np.abs(g).max()))
    atol = tol * 2.0 * radius + ROUNDING_ULPS * _EPS * magnitude
    check_digits(magnitude, 2.0 * radius, c0, c1, names)
    if radius < _TINY_RADIUS:
        # Too close to tell apart (ρ² underflows): the agents coincide, at the goal too.
        offsets = np.zeros_like(offsets)
        squares = np.zeros_like(squares)
        radius = 0.0
        atol += 2.0 * _TINY_RADIUS
    phi = fit_motion(offsets, moved, w)
    cos, sin = math.cos(phi), math.sin(phi)
    err = moved - offsets @ np.array([[cos, sin], [-sin, cos]])
    residual = np.sqrt(np.einsum("na,na->n", err, err))
    worst = float(residual.max())
    if not worst <= atol:
        reason = _diagnose(s, g, offsets, moved, residual, atol, names)
        raise FormationError(
            f"{b}: not congruent to {a} by a proper rigid motion: {reason} "
            f"(tolerance {atol:.3g})")
    if phi <= -math.pi:
        phi += 2.0 * math.pi
    return Formation(
        start=s, goal=g, weights=w, offsets=offsets, mass=mass,
        inertia=float(w @ squares), radius=radius, start_centroid=c0, goal_centroid=c1,
        rotation=phi, fit_error=worst, tolerance=atol)
