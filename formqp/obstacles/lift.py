r"""The polish of a 3-D route plan: separating planes at the plan, one QP per step.

The cells keep a route plan clear with room to spare: the footprint swept over a
whole yaw slice, and every interval inside one layer. The polish drops the cells
and keeps, for every interval and every convex obstacle piece, one plane between the
formation's prism and the obstacle's, chosen at the current plan. Its normal is
``(cos a · n, sin a)``, ``n`` the footprints' best horizontal separating direction
(:func:`formqp.geometry.hull_separation`, of the hull of the footprints at both ends
of the interval) and the tilt ``a`` one of :data:`TILTS`, the one with the largest
gap: ``a = 0`` a vertical plane, ``a = ±π/2`` a horizontal one over or under the
piece. At both ends of the interval and for every footprint vertex ``b_j``::

    cos a · (n·(c_k + R(ψ_k) b_j) − ρ_j (1 − cos(Δψ/2))) + sin a · (c_kz + h) >= β + d

with ``h = −below`` (over) or ``+above`` (under) and ``β`` the piece's prism's
support: the sagitta pad keeps the arcs between the nodes on the plane's side (as in
the planar exact mode), and the rest is linear in time. Convex regions keep every
vertex inside with the same pad, and their altitude range bounds ``c_z``. The yaw may
move by ``δ`` within a trust region ``|δ| <= t`` about the current one: a vertex
``R(ψ + δ) b_j`` is taken linear in ``δ`` and every row padded by the rest, at most
``ρ_j t² / 2``, and the sagitta pad by a turn that may widen by ``2 t``. So every row
is linear and each step is a convex QP on the plan's own problem (energy, ends,
standard constraints); the planes are chosen again at its answer, while the cost
falls. A step that does not help is tried again with a quarter of the trust region,
last with the yaw held.
Every row holds on the whole interval, so each step's plan is clear; a step is kept
only if it passes the dense check and costs less.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import replace

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from ..geometry import halfplanes, hull_separation, rotation_matrix
from ..model.problem import ReducedProblem
from ..qp.assembly import QP, stack_csc
from ..solvers.base import Solution, Status
from .routes import energy
from .setup import dense_violation

__all__ = ["LIFT_STEPS", "MIN_TRUST", "TRUST", "lift"]

#: Tilts of the candidate planes (radians from the vertical): 0 is a vertical plane,
#: ±π/2 a horizontal one over or under the piece; each interval takes the one with
#: the largest gap at the current plan.
TILTS = tuple(np.radians(np.arange(-90.0, 91.0, 15.0)))
#: Convex steps of the polish at most.
LIFT_STEPS = 30
#: The first step's yaw trust region (radians), quartered when a step does not help,
#: down to :data:`MIN_TRUST`, then 0 (the yaw held).
TRUST = 0.1
MIN_TRUST = 1e-3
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
        return replace(base, A=stack_csc([base.A, extra]),
                       l=np.concatenate([base.l, *self.lo]),
                       u=np.concatenate([base.u, *self.hi]),
                       row_owner=np.concatenate([base.row_owner, np.full(self.n, owner)]),
                       row_unit=None if base.row_unit is None else
                       np.concatenate([base.row_unit, np.ones(self.n)]),
                       labels=(*base.labels, label))


def _step_qp(base: QP, shape: NDArray, extent: tuple[float, float], pieces: Sequence[Piece],
             regions: Sequence[tuple[NDArray, tuple[float, float]]], centroid: NDArray,
             heading: NDArray, trust: float = 0.0) -> QP:
    """The QP of one step: the planes chosen at ``(centroid, heading)``; the yaw within
    ``trust`` of ``heading`` (0: held), the vertices' positions linear in it with the
    remainder ``ρ_j trust² / 2`` as a pad."""
    below, above = extent
    cc, hh = base.index.centroid, base.index.heading
    K = centroid.shape[0] - 1
    world = np.einsum("kab,mb->kma", rotation_matrix(heading), shape)     # (K+1, m, 2)
    turn = np.stack([-world[..., 1], world[..., 0]], axis=-1)              # d/dψ of it
    rho = np.linalg.norm(shape, axis=1)                                    # (m,)
    # The sagitta of a turn the step may widen by 2 trust, and the linearisation's rest.
    sag = 1.0 - np.cos(0.5 * np.minimum(np.abs(np.diff(heading)) + 2.0 * trust, np.pi))
    rest = 0.5 * trust**2
    rows = _Rows()
    rows.add(hh[:, None], np.ones((K + 1, 1)), heading - trust, heading + trust)
    feet = centroid[:, None, :2] + world
    hull = np.concatenate([feet[:-1], feet[1:]], axis=1)                   # (K, 2m, 2)
    top, bottom = centroid[:, 2] + above, centroid[:, 2] - below
    ks = np.arange(K)
    m = len(shape)
    jj_all = np.arange(m)

    def vertex_rows(kk: NDArray, jj: NDArray, n: NDArray, bound: NDArray, sign: float,
                    pad: NDArray, up: float = 0.0) -> None:
        """``sign · n·(c_k + R(ψ_k) b_j) + up · c_kz >= bound + pad`` (sign −1: ``<=
        bound − pad``, no ``up``), linear in (c, ψ) about the current yaw."""
        slope = np.einsum("ra,ra->r", n, turn[kk, jj])
        rhs = bound - sign * (np.einsum("ra,ra->r", n, world[kk, jj]) - slope * heading[kk])
        lo, hi = (rhs + pad, np.full(rhs.size, np.inf)) if sign > 0 else \
            (np.full(rhs.size, -np.inf), rhs - pad)
        cols = [cc[kk, 0], cc[kk, 1]] + ([hh[kk]] if trust > 0.0 else []) \
            + ([cc[kk, 2]] if up else [])
        vals = [n[:, 0], n[:, 1]] + ([slope] if trust > 0.0 else []) \
            + ([np.full(kk.size, up)] if up else [])
        rows.add(np.stack(cols, axis=1), np.stack(vals, axis=1), lo, hi)

    for verts, d, (lo, hi) in pieces:
        normal, _ = hull_separation(hull, verts)
        # The footprints' and the piece's extents along the horizontal normal.
        near = np.einsum("kpa,ka->kp", feet[:-1], normal).min(axis=1), \
            np.einsum("kpa,ka->kp", feet[1:], normal).min(axis=1)
        far = (normal @ verts.T).max(axis=1)                               # (K,)
        # Each candidate plane's gap, normal (cos a · n, sin a): sin a > 0 passes over
        # the piece (the agents' lowest height counts), sin a < 0 under it.
        gaps = []
        for a in TILTS:
            ca, sa = math.cos(a), math.sin(a)
            level = hi if sa > 0 else lo if sa < 0 else 0.0
            if not math.isfinite(level):
                gaps.append(np.full(K, -np.inf))
                continue
            z = [bottom, top][sa < 0]
            ends = [ca * near[e] + sa * z[e:e + K] for e in (0, 1)]
            gaps.append(np.minimum(*ends) - ca * far - sa * level
                        - ca * rho.max() * (sag + rest))
        pick = np.argmax(np.stack(gaps), axis=0)
        for i, a in enumerate(TILTS):
            at = ks[pick == i]
            if not at.size:
                continue
            ca, sa = math.cos(a), math.sin(a)
            h = -below if sa > 0 else above
            level = hi if sa > 0 else lo if sa < 0 else 0.0
            if ca < 1e-12:
                # A horizontal plane: the heights alone, at both ends.
                k = np.r_[at, at + 1]
                rows.add(cc[k, 2][:, None], np.full((k.size, 1), sa),
                         np.full(k.size, sa * (level - h) + d), np.full(k.size, np.inf))
                continue
            jj = np.tile(jj_all, at.size)
            bound = ca * far[at] + sa * (level - h) + d
            for end in (0, 1):
                vertex_rows(np.repeat(at + end, m), jj, ca * np.repeat(normal[at], m, axis=0),
                            np.repeat(bound, m), 1.0,
                            ca * rho[jj] * (np.repeat(sag[at], m) + rest), sa)
    pad = np.maximum(np.r_[sag, 0.0], np.r_[0.0, sag]) + rest             # per node
    kk, jj = np.repeat(np.arange(K + 1), m), np.tile(jj_all, K + 1)
    for poly, (lo, hi) in regions:
        normals, offsets = halfplanes(poly)
        for n, b in zip(normals, offsets, strict=True):
            vertex_rows(kk, jj, np.broadcast_to(n, (kk.size, 2)), np.full(kk.size, b), -1.0,
                        rho[jj] * pad[kk])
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
    steps, trust = 0, TRUST
    while steps < LIFT_STEPS:
        steps += 1
        qp = _step_qp(base, shape, extent, pieces, regions, centroid, heading, trust)
        sol = solve(qp)
        got = None
        if sol.x is not None and sol.status in (Status.OPTIMAL, Status.INACCURATE):
            c, th = qp.unpack(sol.x)
            new = energy(base, c, th)
            if new < cost * (1.0 - LIFT_RTOL) and dense_violation(problem, None, c, th)[0] \
                    <= tol:
                got = c, th, new
        if got is None:
            if trust == 0.0:
                break
            # A smaller turn: its pads shrink as its square; last, the yaw held.
            trust = trust / 4.0 if trust > 4.0 * MIN_TRUST else 0.0
            continue
        centroid, heading, cost, kept = got[0], got[1], got[2], sol
    return centroid, heading, kept, steps
