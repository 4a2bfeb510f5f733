r"""The polish of a 3-D route plan: separating planes at the plan, one QP per step.

The cells keep a route plan clear with room to spare: the footprint swept over a
whole yaw slice, and every interval inside one layer. The polish drops the cells
and keeps, for every interval and every convex obstacle piece, one plane between the
formation's prism and the obstacle's, chosen at the current plan:

* a vertical plane (the footprints' best separating line, :func:`formqp.geometry.
  hull_separation`, of the hull of the footprints at both ends of the interval):
  ``n·(c_k + R(ψ_k) b_j) − ρ_j (1 − cos(Δψ/2)) >= β + d`` at both ends, for every
  footprint vertex ``b_j`` (the sagitta pad keeps the arcs between the nodes on the
  plane's side, as in the planar exact mode);
* or a horizontal one: ``c_z − below >= hi + d`` (over the prism) or
  ``c_z + above <= lo − d`` (under it) at both ends, linear in ``c_z`` between them;

whichever leaves the larger gap. Convex regions keep every vertex inside with the
same pad, and their altitude range bounds ``c_z``. The yaw stays that of the plan it
starts from, so every row is linear and each step is a convex QP on the plan's own
problem (energy, ends, standard constraints); the planes are chosen again at its
answer, while the cost falls. Every row holds on the whole interval, so each step's
plan is clear; a step is kept only if it passes the dense check and costs less.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import replace

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from ..geometry import halfplanes, hull_separation, rotation_matrix
from ..model.problem import ReducedProblem
from ..qp.assembly import QP
from ..solvers.base import Solution, Status
from .routes import energy
from .setup import dense_violation

__all__ = ["LIFT_STEPS", "lift"]

#: Convex steps of the polish at most.
LIFT_STEPS = 30
#: A step that lowers the cost by less than this (relative) ends the polish.
LIFT_RTOL = 1e-7

# A convex obstacle piece: vertices, clearance, (lo, hi) with ±inf for no bound.
Piece = tuple[NDArray[np.float64], float, tuple[float, float]]


class _Rows:
    """Rows ``lo <= a·z <= hi`` gathered as triplets."""

    def __init__(self) -> None:
        self.r: list[NDArray] = []
        self.c: list[NDArray] = []
        self.v: list[NDArray] = []
        self.lo: list[NDArray] = []
        self.hi: list[NDArray] = []
        self.n = 0

    def add(self, cols: NDArray, vals: NDArray, lo: NDArray, hi: NDArray) -> None:
        """Rows of ``cols``/``vals`` (rows × terms) with their bounds (rows,)."""
        rows = self.n + np.arange(cols.shape[0])
        self.r.append(np.repeat(rows, cols.shape[1]))
        self.c.append(cols.ravel())
        self.v.append(vals.ravel())
        self.lo.append(np.asarray(lo, float))
        self.hi.append(np.asarray(hi, float))
        self.n += cols.shape[0]

    def onto(self, base: QP, label: str) -> QP:
        """``base`` with these rows appended, owned by one new label."""
        if not self.n:
            return base
        extra = sp.csr_matrix((np.concatenate(self.v), (np.concatenate(self.r),
                                                         np.concatenate(self.c))),
                              shape=(self.n, base.n))
        owner = len(base.labels)
        return replace(base, A=sp.vstack([base.A, extra], format="csc"),
                       l=np.concatenate([base.l, *self.lo]),
                       u=np.concatenate([base.u, *self.hi]),
                       row_owner=np.concatenate([base.row_owner, np.full(self.n, owner)]),
                       row_unit=None if base.row_unit is None else
                       np.concatenate([base.row_unit, np.ones(self.n)]),
                       labels=(*base.labels, label))


def _step_qp(base: QP, shape: NDArray, extent: tuple[float, float], pieces: Sequence[Piece],
             regions: Sequence[tuple[NDArray, tuple[float, float]]], centroid: NDArray,
             heading: NDArray) -> QP:
    """The QP of one step: the planes chosen at ``(centroid, heading)``."""
    below, above = extent
    cc, hh = base.index.centroid, base.index.heading
    K = centroid.shape[0] - 1
    world = np.einsum("kab,mb->kma", rotation_matrix(heading), shape)     # (K+1, m, 2)
    rho = np.linalg.norm(shape, axis=1)                                    # (m,)
    sag = 1.0 - np.cos(0.5 * np.diff(heading))                             # (K,)
    rows = _Rows()
    rows.add(hh[:, None], np.ones((K + 1, 1)), heading, heading)           # the yaw stays
    feet = centroid[:, None, :2] + world
    hull = np.concatenate([feet[:-1], feet[1:]], axis=1)                   # (K, 2m, 2)
    top, bottom = centroid[:, 2] + above, centroid[:, 2] - below
    ks = np.arange(K)
    for verts, d, (lo, hi) in pieces:
        normal, gap = hull_separation(hull, verts)
        gaps = np.stack([gap - rho.max() * sag,
                         np.minimum(bottom[:-1], bottom[1:]) - hi,
                         lo - np.maximum(top[:-1], top[1:])])
        pick = np.argmax(np.where(np.isfinite(gaps), gaps, -np.inf), axis=0)
        flat = ks[pick == 0]
        if flat.size:
            beta = (normal[flat] @ verts.T).max(axis=1)                    # (f,)
            for end in (0, 1):
                k = flat + end
                n = np.repeat(normal[flat], len(shape), axis=0)            # (f m, 2)
                kk = np.repeat(k, len(shape))
                jj = np.tile(np.arange(len(shape)), flat.size)
                rhs = (np.repeat(beta + d, len(shape)) + rho[jj] * sag[np.repeat(flat,
                       len(shape))] - np.einsum("ra,ra->r", n, world[kk, jj]))
                rows.add(np.stack([cc[kk, 0], cc[kk, 1]], axis=1), n, rhs,
                         np.full(rhs.size, np.inf))
        for side, sign, bound in ((1, 1.0, hi + d + below), (2, -1.0, -(lo - d - above))):
            at = ks[pick == side]
            if at.size:
                k = np.r_[at, at + 1]
                rows.add(cc[k, 2][:, None], np.full((k.size, 1), sign),
                         np.full(k.size, bound), np.full(k.size, np.inf))
    pad = np.maximum(np.r_[sag, 0.0], np.r_[0.0, sag])                     # per node
    for poly, (lo, hi) in regions:
        normals, offsets = halfplanes(poly)
        for n, b in zip(normals, offsets, strict=True):
            rhs = b - (world @ n + rho[None, :] * pad[:, None])            # (K+1, m)
            rows.add(np.stack([cc[:, 0], cc[:, 1]], axis=1),
                     np.broadcast_to(n, (K + 1, 2)), np.full(K + 1, -np.inf),
                     rhs.min(axis=1))
        if np.isfinite(lo) or np.isfinite(hi):
            rows.add(cc[:, 2][:, None], np.ones((K + 1, 1)), np.full(K + 1, lo + below),
                     np.full(K + 1, hi - above))
    return rows.onto(base, "separating planes")


def lift(problem: ReducedProblem, base: QP, shape: NDArray, extent: tuple[float, float],
         pieces: Sequence[Piece], regions: Sequence[tuple[NDArray, tuple[float, float]]],
         centroid: NDArray, heading: NDArray, solve: Callable[[QP], Solution],
         tol: float, clear: bool = True) -> tuple[NDArray, NDArray, Solution | None, int]:
    """Polish a clear plan (see the module's notes): ``(centroid, heading, the last
    kept step's solution or None, steps)``; the plan as given when no step helps.
    ``clear=False``: a start that need not be clear (the straight line), whose first
    step is kept if it passes the dense check, whatever it costs."""
    cost = energy(base, centroid, heading) if clear else np.inf
    kept: Solution | None = None
    steps = 0
    while steps < LIFT_STEPS:
        steps += 1
        qp = _step_qp(base, shape, extent, pieces, regions, centroid, heading)
        sol = solve(qp)
        if sol.x is None or sol.status not in (Status.OPTIMAL, Status.INACCURATE):
            break
        c, th = qp.unpack(sol.x)
        new = energy(base, c, th)
        if new >= cost * (1.0 - LIFT_RTOL):
            break
        if dense_violation(problem, None, c, th)[0] > tol:
            break
        centroid, heading, cost, kept = c, th, new, sol
    return centroid, heading, kept, steps
