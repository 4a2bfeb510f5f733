"""Formation geometry: validate start and goal, split them into centroid,
heading and body-frame offsets, and check that the goal is the start moved by a
proper rigid motion.

Agents are numbered from 0 in every message, as in the arrays.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import FormationError
from ..geometry import rotation_matrix

__all__ = ["Formation", "make_formation"]

#: Relative tolerance of the congruence check (times max(1, formation radius)).
CONGRUENCE_TOL = 1e-6
# Pairwise diagnostics are O(N^2): only run them for formations up to this size.
_PAIRWISE_LIMIT = 2000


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


def _as_points(value: Any, name: str) -> NDArray[np.float64]:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise FormationError(f"{name}: expected an (N, 2) array of numbers ({exc})") from None
    if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] < 1:
        raise FormationError(f"{name}: expected shape (N, 2) with N >= 1, got {arr.shape}")
    bad = np.flatnonzero(~np.isfinite(arr).all(axis=1))
    if bad.size:
        i = int(bad[0])
        raise FormationError(f"{name}: agent {i} has a non-finite position {arr[i].tolist()}")
    return arr


def _as_weights(value: Any, n: int) -> NDArray[np.float64]:
    if value is None:
        return np.ones(n)
    try:
        w = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise FormationError(f"weights: expected {n} positive numbers ({exc})") from None
    if w.shape != (n,):
        raise FormationError(f"weights: expected shape ({n},), one per agent, got {w.shape}")
    bad = np.flatnonzero(~(np.isfinite(w) & (w > 0)))
    if bad.size:
        i = int(bad[0])
        raise FormationError(
            f"weights: agent {i} has weight {float(w[i])!r}; weights must be > 0 and finite")
    return w


def _fit(offsets: NDArray, moved: NDArray, weights: NDArray) -> float:
    """Weighted least-squares rotation angle taking ``offsets`` onto ``moved``."""
    dot = float(np.sum(weights * np.einsum("na,na->n", offsets, moved)))
    cross = float(np.sum(weights * (offsets[:, 0] * moved[:, 1] - offsets[:, 1] * moved[:, 0])))
    if dot == 0.0 and cross == 0.0:
        return 0.0
    return float(np.arctan2(cross, dot))


def _diagnose(start: NDArray, goal: NDArray, offsets: NDArray, moved: NDArray,
              residual: NDArray, atol: float) -> str:
    """Explain why no proper rigid motion takes start onto goal."""
    n = start.shape[0]
    if n <= _PAIRWISE_LIMIT:
        d0 = np.linalg.norm(start[:, None] - start[None], axis=-1)
        d1 = np.linalg.norm(goal[:, None] - goal[None], axis=-1)
        change = np.abs(d1 - d0)
        if change.max() > atol:
            # Same distance rows up to a permutation: the agents were reordered.
            sig0 = np.sort(d0, axis=1)
            sig1 = np.sort(d1, axis=1)
            match = np.abs(sig1[:, None, :] - sig0[None, :, :]).max(axis=-1) <= atol
            if match.any(axis=1).all() and not match[np.arange(n), np.arange(n)].all():
                pairs = [(j, int(np.flatnonzero(match[j])[0])) for j in range(n)
                         if not match[j, j]][:5]
                text = ", ".join(f"goal agent {j} matches start agent {i}" for j, i in pairs)
                return f"the goal agents appear to be reordered ({text})"
            rows, cols = np.unravel_index(np.argsort(-change, axis=None), change.shape)
            worst = [(int(i), int(j)) for i, j in zip(rows, cols, strict=True) if i < j][:3]
            text = "; ".join(
                f"agents {i} and {j} are {d0[i, j]:.6g} apart at the start but "
                f"{d1[i, j]:.6g} at the goal" for i, j in worst)
            return f"pairwise distances change: {text}"
    # Distances agree (or N is too large to compare them all): try a reflection.
    mirrored = offsets * np.array([1.0, -1.0])
    phi = _fit(mirrored, moved, np.ones(n))
    rot = rotation_matrix(phi)
    mirror_residual = np.linalg.norm(moved - mirrored @ rot.T, axis=1)
    if mirror_residual.max() <= atol:
        arms = offsets[1:] - offsets[0]
        j = int(np.argmax(np.linalg.norm(arms, axis=1)))
        k = int(np.argmax(np.abs(arms[j, 0] * arms[:, 1] - arms[j, 1] * arms[:, 0])))
        return (f"the goal is a mirror image of the start: all distances match, but the "
                f"triangle of agents 0, {j + 1}, {k + 1} is turned over")
    far = np.argsort(-residual)[:3]
    text = ", ".join(f"agent {int(i)} is {residual[i]:.3g} off" for i in far)
    return f"no rigid motion maps start onto goal ({text})"


def make_formation(start: ArrayLike, goal: ArrayLike, weights: ArrayLike | None = None,
                   tol: float = CONGRUENCE_TOL) -> Formation:
    """Validate start and goal and build their :class:`Formation`.

    Parameters
    ----------
    start, goal : array_like, shape (N, 2)
        Agent positions at the start and at the goal.
    weights : array_like, shape (N,), optional
        Positive energy weights m_i; default all ones.
    tol : float
        Congruence tolerance, relative to ``max(1, radius)``.

    Raises
    ------
    FormationError
        Wrong shapes, non-finite values, non-positive weights, or a goal that is not
        the start moved by a proper rigid motion (the message says which agents).
    """
    s = _as_points(start, "start")
    g = _as_points(goal, "goal")
    if g.shape != s.shape:
        raise FormationError(f"goal: has {g.shape[0]} agents but start has {s.shape[0]}")
    w = _as_weights(weights, s.shape[0])
    mass = float(w.sum())
    c0 = w @ s / mass
    c1 = w @ g / mass
    offsets = s - c0
    moved = g - c1
    phi = _fit(offsets, moved, w)
    residual = np.linalg.norm(moved - offsets @ rotation_matrix(phi).T, axis=1)
    radius = float(np.linalg.norm(offsets, axis=1).max())
    atol = tol * max(1.0, radius)
    if residual.max() > atol:
        reason = _diagnose(s, g, offsets, moved, residual, atol)
        raise FormationError(
            f"goal: not congruent to start by a proper rigid motion: {reason} "
            f"(tolerance {atol:.3g})")
    if phi <= -np.pi:
        phi += 2.0 * np.pi
    return Formation(
        start=s, goal=g, weights=w, offsets=offsets, mass=mass,
        inertia=float(np.sum(w * np.einsum("na,na->n", offsets, offsets))),
        radius=radius, start_centroid=c0, goal_centroid=c1, rotation=phi,
        fit_error=float(residual.max()))
