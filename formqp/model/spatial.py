"""Formations in 3-D that stay level and turn about the vertical (yaw).

Agents are ``r_i = c + R_z(ψ) d_i`` with c ∈ R³ and ψ the yaw. The energy is exactly
``½ ∫ M |ċ|² + I_z ψ̇² dt`` with ``I_z = Σ m_i (d_ix² + d_iy²)``: the vertical
offsets add nothing to the turning energy, so the reduced problem is the planar
one with a third centroid coordinate, and ψ plays the heading's part.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import FormationError
from .formation import (
    CONGRUENCE_TOL,
    ROUNDING_ULPS,
    Formation,
    about_centroid,
    as_points,
    as_weights,
    check_digits,
    fit_motion,
    make_formation,
)

__all__ = ["SpatialFormation", "any_formation", "make_spatial_formation"]

# Pairwise diagnostics are O(N²): only for formations up to this size.
_PAIRWISE_LIMIT = 2000


@dataclass(frozen=True, eq=False)
class SpatialFormation(Formation):
    """A :class:`Formation` in 3-D: positions, offsets and centroids have three
    coordinates, ``inertia`` is I_z = Σ m_i (d_ix² + d_iy²), ``radius`` is the
    horizontal radius ρ = max_i |(d_ix, d_iy)| (what a turn moves an agent by), and
    ``rotation`` is the yaw change in (−π, π]."""

    @property
    def dimension(self) -> int:
        return 3

    def place(self, centroid: ArrayLike, heading: ArrayLike) -> NDArray[np.float64]:
        """Agent positions for poses: ``centroid`` (..., 3), yaw ``heading`` (...) →
        (..., N, 3)."""
        c = np.asarray(centroid, dtype=float)
        # A yaw turns the horizontal coordinates as in the plane and leaves the heights.
        flat = super().place(c[..., :2], heading)
        up = c[..., 2, None] + self.offsets[:, 2]
        return np.concatenate([flat, up[..., None]], axis=-1)


def _yaw(angle: float) -> NDArray[np.float64]:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _tilt(rotation: NDArray[np.float64]) -> tuple[float, str]:
    """How far ``rotation`` takes the vertical off the vertical, and about which axis."""
    up = rotation[:, 2]
    angle = float(np.degrees(np.arccos(np.clip(up[2], -1.0, 1.0))))
    axis = np.cross([0.0, 0.0, 1.0], up)
    norm = float(np.linalg.norm(axis))
    if norm < 1e-12:
        return angle, "a horizontal axis"
    axis /= norm
    for name, unit in (("x", (1.0, 0.0, 0.0)), ("y", (0.0, 1.0, 0.0))):
        if abs(abs(float(axis @ unit)) - 1.0) < 1e-6:
            return angle, f"the {name} axis"
    return angle, f"the axis ({axis[0]:.3g}, {axis[1]:.3g}, 0)"


def _diagnose(start: NDArray, goal: NDArray, offsets: NDArray, moved: NDArray,
              weights: NDArray, atol: float) -> str:
    """Why no yaw-and-translation takes start onto goal."""
    n = start.shape[0]
    if n <= _PAIRWISE_LIMIT and n > 1:
        d0 = np.linalg.norm(start[:, None] - start[None], axis=-1)
        d1 = np.linalg.norm(goal[:, None] - goal[None], axis=-1)
        change = np.abs(d1 - d0)
        if change.max() > atol:
            i, j = (int(v) for v in np.unravel_index(np.argmax(change), change.shape))
            return (f"pairwise distances change: agents {min(i, j)} and {max(i, j)} are "
                    f"{d0[i, j]:.6g} apart at the start but {d1[i, j]:.6g} at the goal")
    if n > 1:
        # Imported here: only this diagnosis needs it, and it is a third of formqp's import.
        from scipy.spatial.transform import Rotation

        with warnings.catch_warnings():
            # A line of agents leaves the turn about itself free: any fit will do.
            warnings.simplefilter("ignore", UserWarning)
            rot, _ = Rotation.align_vectors(moved, offsets, weights=weights)
        matrix = rot.as_matrix()
        if np.linalg.norm(moved - offsets @ matrix.T, axis=1).max() <= atol:
            angle, axis = _tilt(matrix)
            return (f"goal is tilted by {angle:.1f}° about {axis}: only turns about the "
                    f"vertical are supported")
    return "no rigid motion of the start matches the goal (a mirror image?)"


def make_spatial_formation(start: ArrayLike, goal: ArrayLike,
                           weights: ArrayLike | None = None,
                           tol: float = CONGRUENCE_TOL) -> SpatialFormation:
    """Validate (N, 3) start and goal and build their :class:`SpatialFormation`.

    Raises
    ------
    FormationError
        Wrong shapes, non-finite values, bad weights, or a goal that is not the start
        moved by a translation and a yaw; a goal that needs roll or pitch names the tilt
        ("goal is tilted by 11.5° about the x axis: ...").
    """
    s = as_points(start, "start", dim=3)
    g = as_points(goal, "goal", dim=3)
    if g.shape != s.shape:
        raise FormationError(f"goal: has {g.shape[0]} agents but start has {s.shape[0]}")
    w = as_weights(weights, s.shape[0])
    mass = float(w.sum())
    c0, offsets = about_centroid(s, w, mass)
    c1, moved = about_centroid(g, w, mass)
    phi = fit_motion(offsets[:, :2], moved[:, :2], w)
    residual = np.linalg.norm(moved - offsets @ _yaw(phi).T, axis=1)
    flat = np.linalg.norm(offsets[:, :2], axis=1)
    # As for planar formations: relative to the size, plus the coordinates' rounding.
    size = 2.0 * float(np.linalg.norm(offsets, axis=1).max())
    magnitude = float(max(np.abs(s).max(), np.abs(g).max()))
    atol = tol * size + ROUNDING_ULPS * float(np.finfo(float).eps) * magnitude
    check_digits(magnitude, size, c0, c1)
    if residual.max() > atol:
        raise FormationError("goal: not the start moved by a translation and a turn about "
                             "the vertical: " + _diagnose(s, g, offsets, moved, w, atol)
                             + f" (tolerance {atol:.3g})")
    if phi <= -np.pi:
        phi += 2.0 * np.pi
    return SpatialFormation(
        start=s, goal=g, weights=w, offsets=offsets, mass=mass,
        inertia=float(np.sum(w * flat**2)), radius=float(flat.max()), start_centroid=c0,
        goal_centroid=c1, rotation=phi, fit_error=float(residual.max()), tolerance=atol)


def any_formation(start: ArrayLike, goal: ArrayLike,
                  weights: ArrayLike | None = None) -> Formation:
    """A :class:`SpatialFormation` for (N, 3) positions, else the planar
    :func:`~formqp.model.formation.make_formation` (with its own errors)."""
    try:
        shape = np.shape(start)
    except (TypeError, ValueError):
        shape = ()
    if len(shape) == 2 and shape[1] == 3:
        try:
            other = np.shape(goal)
        except (TypeError, ValueError):
            other = ()
        if len(other) == 2 and other[1] != 3:
            raise FormationError(f"start: has 3 coordinates per agent but the goal has "
                                 f"{other[1]}: give both as (N, 2) or both as (N, 3)")
        return make_spatial_formation(start, goal, weights)
    if len(shape) == 2 and shape[1] not in (2, 3):
        raise FormationError(f"start: expected shape (N, 2) or (N, 3) with N >= 1, got "
                             f"{tuple(shape)}")
    return make_formation(start, goal, weights)
