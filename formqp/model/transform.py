"""Formations that may scale and shear: ``r_i = c + A d_i`` with A in a linear family.

``"similarity"``: ``A = [[a, −b], [b, a]]``, i.e. ``z = a + ib = s e^{iθ}``, a turn and a
uniform scale. ``"affine"``: any A with ``det A > 0``. Both families are linear, so
every agent's position is linear in the unknowns ``(c, A)`` and the energy

    ½ ∫ Σ m_i |ṙ_i|² dt = ½ ∫ M |ċ|² + tr(Ȧ D Ȧᵀ) dt,    D = Σ m_i d_i d_iᵀ,

is a convex quadratic in them. A map is written in Lipman's split
``A = [[a, −b], [b, a]] + [[p, q], [q, −p]]``: its singular values are
``‖(a, b)‖ ± ‖(p, q)‖`` and its heading (the angle of its polar decomposition) is
``arg(a + ib)``. ``scale = (lo, hi)`` bounds ``|z|`` (similarity) or both singular
values (affine), relative to the start shape, whose map is the identity.

Agents are numbered from 0 in every message, as in the arrays.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import FormationError, FormqpError
from .constraints import Constraint
from .formation import (
    CONGRUENCE_TOL,
    ROUNDING_ULPS,
    Formation,
    about_centroid,
    as_points,
    as_weights,
)
from .problem import ReducedProblem, reduced_problem

__all__ = ["FAMILIES", "TRANSFORMS", "DeformableFormation", "DeformableProblem", "Family",
           "deformable_problem", "fit_map", "lipman", "make_deformable_formation",
           "parse_scale", "singular_values", "unconstrained_cost"]

#: Every ``transform=`` name; ``"rigid"`` is the default and the rigid planner's.
TRANSFORMS = ("rigid", "similarity", "affine")

_J = np.array([[0.0, -1.0], [1.0, 0.0]])


@dataclass(frozen=True)
class Family:
    """A linear family of 2 × 2 maps ``A = Σ_j x_j B_j``.

    Attributes
    ----------
    name : str
    basis : ndarray, shape (n, 2, 2)
        The B_j.
    lipman : ndarray, shape (4, n)
        ``(a, b, p, q) = lipman @ x``: Lipman's coordinates of the map.
    """

    name: str
    basis: NDArray[np.float64]
    lipman: NDArray[np.float64]

    @property
    def size(self) -> int:
        return int(self.basis.shape[0])

    def coordinates(self, A: NDArray[np.float64]) -> NDArray[np.float64]:
        """x with ``Σ_j x_j B_j = A`` (the least-squares x for a map outside the family)."""
        flat = self.basis.reshape(self.size, 4).T
        return np.asarray(np.linalg.lstsq(flat, np.asarray(A, float).reshape(4), rcond=None)[0])

    def maps(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """The maps of coordinates ``x`` (..., n) → (..., 2, 2)."""
        return np.einsum("...j,jab->...ab", x, self.basis)


_E = np.eye(4).reshape(4, 2, 2)
#: The families by name.
FAMILIES: dict[str, Family] = {
    "similarity": Family("similarity", np.stack([np.eye(2), _J]),
                         np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0], [0.0, 0.0]])),
    # Entries in the order A11, A12, A21, A22.
    "affine": Family("affine", _E, 0.5 * np.array([[1.0, 0.0, 0.0, 1.0],
                                                   [0.0, -1.0, 1.0, 0.0],
                                                   [1.0, 0.0, 0.0, -1.0],
                                                   [0.0, 1.0, 1.0, 0.0]])),
}


def lipman(A: ArrayLike) -> NDArray[np.float64]:
    """Lipman's ``(a, b, p, q)`` of maps ``A`` (..., 2, 2) → (..., 4)."""
    M = np.asarray(A, dtype=float)
    return np.einsum("ij,...j->...i", FAMILIES["affine"].lipman, M.reshape(*M.shape[:-2], 4))


def singular_values(A: ArrayLike) -> NDArray[np.float64]:
    """``(σ_max, σ_min)`` of maps (..., 2, 2) from Lipman's split; σ_min is negative for
    a map that turns the formation over (``det A < 0``)."""
    c = lipman(A)
    w, s = np.hypot(c[..., 0], c[..., 1]), np.hypot(c[..., 2], c[..., 3])
    return np.stack([w + s, w - s], axis=-1)


def parse_scale(value: Any) -> tuple[float, float]:
    """``scale=(lo, hi)`` validated: ``0 <= lo <= 1 <= hi`` (the start's scale is 1), ``hi``
    may be ``inf``; None means no bounds, ``(0, inf)``."""
    if value is None:
        return 0.0, math.inf
    if isinstance(value, str | bytes) or not isinstance(value, Iterable):
        raise FormqpError(f"scale: expected two numbers (lo, hi), got {value!r}")
    items = list(value)
    if len(items) != 2:
        raise FormqpError(f"scale: expected two numbers (lo, hi), got {value!r}")
    out = []
    for name, v in zip(("lower", "upper"), items, strict=True):
        if isinstance(v, bool) or not isinstance(v, numbers.Real) or math.isnan(float(v)):
            raise FormqpError(f"scale: the {name} bound must be a number, got {v!r}")
        out.append(float(v))
    lo, hi = out
    if not 0.0 <= lo <= 1.0:
        raise FormqpError(f"scale: the lower bound must be in [0, 1] (the start is the "
                          f"shape at scale 1), got {lo:g}")
    if not hi >= 1.0:
        raise FormqpError(f"scale: the upper bound must be >= 1 (the start is the shape at "
                          f"scale 1), got {hi:g}")
    return lo, hi


@dataclass(frozen=True, eq=False)
class DeformableFormation(Formation):
    """A :class:`Formation` whose shape may change by maps of a family: the start is
    the identity map, the goal ``goal_map``.

    Attributes (besides those of :class:`Formation`)
    --------------------------------------------------
    transform : str
        ``"similarity"`` or ``"affine"``.
    second_moment : ndarray, shape (2, 2)
        D = Σ m_i d_i d_iᵀ; ``inertia`` is its trace I.
    goal_map : ndarray, shape (2, 2)
        The map of the family taking the start offsets onto the goal's.
    scale : (float, float)
        The bounds ``(lo, hi)`` on |z| or on the singular values.

    ``rotation`` is the goal map's heading ``arg(a + ib)`` in (−π, π].
    """

    transform: str = "similarity"
    second_moment: NDArray[np.float64] = field(default_factory=lambda: np.zeros((2, 2)))
    goal_map: NDArray[np.float64] = field(default_factory=lambda: np.eye(2))
    scale: tuple[float, float] = (0.0, math.inf)

    @property
    def family(self) -> Family:
        return FAMILIES[self.transform]

    def place_maps(self, centroid: ArrayLike, maps: ArrayLike) -> NDArray[np.float64]:
        """Agent positions ``c + A d_i``: ``centroid`` (..., 2), ``maps`` (..., 2, 2) →
        (..., N, 2)."""
        c = np.asarray(centroid, dtype=float)
        A = np.asarray(maps, dtype=float)
        return c[..., None, :] + np.einsum("...ab,nb->...na", A, self.offsets)


def unconstrained_cost(formation: DeformableFormation, duration: float) -> float:
    """The optimum without constraints or scale bounds, ``(M |Δc|² + tr(ΔA D ΔAᵀ)) / (2T)``
    (c and A move linearly in time): a lower bound of every plan of ``formation``."""
    dc = formation.goal_centroid - formation.start_centroid
    dA = formation.goal_map - np.eye(2)
    shape = float(np.trace(dA @ formation.second_moment @ dA.T))
    return (formation.mass * float(dc @ dc) + shape) / (2.0 * duration)


def fit_map(family: Family, offsets: NDArray, moved: NDArray, weights: NDArray
            ) -> NDArray[np.float64]:
    """The weighted least-squares maps of ``family`` taking ``offsets`` (N, 2) onto
    ``moved`` (..., N, 2), shape (..., 2, 2)."""
    # Normal equations of min Σ m_i |moved_i − Σ_j x_j B_j d_i|²: G x = r.
    cols = np.einsum("jab,nb->jna", family.basis, offsets)          # B_j d_i
    gram = np.einsum("jna,kna,n->jk", cols, cols, weights)
    rhs = np.einsum("jna,...na,n->...j", cols, moved, weights)
    return family.maps(np.linalg.solve(gram, rhs[..., None])[..., 0])


def _describe(A: NDArray) -> str:
    sv = singular_values(A)
    return f"singular values {sv[0]:.3g} and {abs(sv[1]):.3g}"


def _check_scale(transform: str, A: NDArray, lo: float, hi: float, rtol: float) -> None:
    """The goal's scale within ``(lo, hi)`` up to the relative fit tolerance ``rtol``."""
    sv = singular_values(A)
    lo_t, hi_t = lo * (1.0 - rtol), hi * (1.0 + rtol)
    if transform == "similarity":
        s = float(sv[0])
        if s > hi_t:
            raise FormationError(f"goal: the goal is {s:.3g}× the start, above scale's upper "
                                 f"bound {hi:g}")
        if s < lo_t:
            raise FormationError(f"goal: the goal is {s:.3g}× the start, below scale's lower "
                                 f"bound {lo:g}")
        return
    big, small = float(sv[0]), float(sv[1])
    if big > hi_t:
        raise FormationError(f"goal: the goal stretches the start by up to {big:.3g}× "
                             f"({_describe(A)}), above scale's upper bound {hi:g}")
    if small < lo_t:
        raise FormationError(f"goal: the goal shrinks the start to {small:.3g}× along one "
                             f"axis ({_describe(A)}), below scale's lower bound {lo:g}")


def make_deformable_formation(start: ArrayLike, goal: ArrayLike,
                              weights: ArrayLike | None = None, transform: str = "similarity",
                              scale: Any = None, tol: float = CONGRUENCE_TOL
                              ) -> DeformableFormation:
    """Validate start and goal for a family of maps and build their
    :class:`DeformableFormation`.

    Raises
    ------
    FormationError
        Wrong shapes, non-finite values, bad weights; agents that all coincide (no shape
        to scale) or, for ``"affine"``, lie on one line (an affine map of a line is a
        similarity of it: use ``"similarity"``); a goal that is not the start under the
        family, a mirror image (``det A < 0``), or a goal whose scale is outside
        ``scale`` (the message says which bound).
    FormqpError
        A bad ``scale`` or ``transform``.
    """
    if transform not in FAMILIES:
        raise FormqpError(f"transform: expected one of {', '.join(map(repr, TRANSFORMS))}, "
                          f"got {transform!r}")
    lo, hi = parse_scale(scale)
    s = as_points(start, "start")
    g = as_points(goal, "goal")
    if g.shape != s.shape:
        raise FormationError(f"goal: has {g.shape[0]} agents but start has {s.shape[0]}")
    w = as_weights(weights, s.shape[0])
    mass = float(w.sum())
    c0, offsets = about_centroid(s, w, mass)
    c1, moved = about_centroid(g, w, mass)
    D = np.einsum("n,na,nb->ab", w, offsets, offsets)
    inertia = float(np.trace(D))
    radius = float(np.linalg.norm(offsets, axis=1).max())
    magnitude = float(max(np.abs(s).max(), np.abs(g).max()))
    size = 2.0 * max(radius, float(np.linalg.norm(moved, axis=1).max()))
    atol = tol * size + ROUNDING_ULPS * float(np.finfo(float).eps) * magnitude
    if radius <= atol:
        raise FormationError(f"start: the agents coincide: there is no shape to {transform} "
                             f"(use the default transform='rigid')")
    eig = np.linalg.eigvalsh(D)
    if transform == "affine" and eig[0] <= 1e-12 * eig[1]:
        raise FormationError("start: the agents lie on one line, whose affine images are its "
                             "similarities; use transform='similarity'")
    family = FAMILIES[transform]
    A = fit_map(family, offsets, moved, w)
    residual = np.linalg.norm(moved - offsets @ A.T, axis=1)
    if residual.max() > atol:
        far = np.argsort(-residual)[:3]
        text = ", ".join(f"agent {int(i)} is {residual[i]:.3g} off" for i in far)
        hint = ""
        if transform == "similarity" and eig[0] > 1e-12 * eig[1]:
            general = fit_map(FAMILIES["affine"], offsets, moved, w)
            if np.linalg.norm(moved - offsets @ general.T, axis=1).max() <= atol:
                hint = (f"; it is an affine image with {_describe(general)} (a stretch "
                        f"or shear): use transform='affine'")
        raise FormationError(f"goal: not the start under a {transform} map: the best one "
                             f"leaves {text} (tolerance {atol:.3g}){hint}")
    det = float(np.linalg.det(A))
    if transform == "affine" and det <= 0.0:
        raise FormationError(f"goal: a mirror image of the start (the map's determinant is "
                             f"{det:.3g}): an affine motion keeps det A > 0, it cannot turn "
                             f"the formation over")
    _check_scale(transform, A, lo, hi, atol / radius)
    a, b = lipman(A)[:2]
    return DeformableFormation(
        start=s, goal=g, weights=w, offsets=offsets, mass=mass, inertia=inertia,
        radius=radius, start_centroid=c0, goal_centroid=c1, rotation=float(np.arctan2(b, a)),
        fit_error=float(residual.max()), tolerance=atol, transform=transform,
        second_moment=D, goal_map=A, scale=(lo, hi))


@dataclass(frozen=True, eq=False)
class DeformableProblem(ReducedProblem):
    """The planning problem of a :class:`DeformableFormation` on a time grid.

    ``heading_change`` is the heading the reference path turns through: the goal map's
    heading plus ``winding`` full turns. It only matters with a lower scale bound, whose
    heading slices follow it (see :func:`slice_headings`), and for heading constraints.
    """

    @property
    def deformable(self) -> DeformableFormation:
        f = self.formation
        assert isinstance(f, DeformableFormation)
        return f

    def slice_headings(self) -> NDArray[np.float64]:
        """ψ_k, one per interval: the direction of the half-plane ``Re(z e^{−iψ_k}) >= lo``
        that both ends of interval k keep. ``ψ_k = Θ k / (K − 1)`` from the start heading 0
        to the goal heading Θ, so that the ends need no more than their own scale bound
        (with one interval, ``Θ / 2``)."""
        K, theta = self.steps, self.heading_change
        if K == 1:
            return np.array([0.5 * theta])
        return theta * np.arange(K) / (K - 1)


def deformable_problem(formation: DeformableFormation, duration: float = 1.0,
                       steps: int = 100, winding: int = 0,
                       constraints: Iterable[Constraint] | Constraint = ()
                       ) -> DeformableProblem:
    """Validate the time grid and constraints (as :func:`reduced_problem`) and pose the
    :class:`DeformableProblem`."""
    base = reduced_problem(formation, duration, steps, winding, constraints)
    return DeformableProblem(formation=formation, times=base.times,
                             heading_change=base.heading_change, constraints=base.constraints)
