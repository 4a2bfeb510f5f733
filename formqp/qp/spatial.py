"""Assembly of the 3-D problem: a level formation that translates in R³ and yaws."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from ..errors import FormqpError
from ..model.constraints import (
    AgentSpeed,
    CentroidBox,
    CentroidSpeed,
    HeadingRange,
    TurnRate,
    Waypoint,
)
from ..model.problem import ReducedProblem
from .assembly import QP, IndexMap
from .rows import RowBuilder

__all__ = ["SpatialIndex", "SpatialQP", "assemble_spatial"]


@dataclass(frozen=True)
class SpatialIndex(IndexMap):
    """Per node ``(c_x, c_y, c_z, ψ)``, then one auxiliary per 3-D norm cone.

    Attributes
    ----------
    n : int
        Number of unknowns.
    auxiliary : ndarray of int, shape (a, 2)
        ``(column, k)``: the auxiliary in that column bounds the horizontal centroid
        step of interval k, ``s >= |(Δc_x, Δc_y)|``.
    """

    n: int = 0
    auxiliary: NDArray[np.int64] = field(default_factory=lambda: np.zeros((0, 2), np.int64))

    def fill(self, z: NDArray[np.float64]) -> None:
        """Set the auxiliaries of ``z`` to their tight values, from its centroid nodes."""
        c = z[self.centroid]
        step = np.linalg.norm(np.diff(c[:, :2], axis=0), axis=1)
        z[self.auxiliary[:, 0]] = step[self.auxiliary[:, 1]]

    @property
    def size(self) -> int:
        return self.n


@dataclass(frozen=True, eq=False)
class SpatialQP(QP):
    r"""The 3-D reduced problem as a sparse convex QP with 2-D norm cones.

    .. math::

        \min_{z} \; \tfrac12 z^\top P z
        \quad \text{s.t.} \quad l \le A z \le u, \qquad
        \lVert G_j z \rVert_2 \le h_j^\top z + \eta_j, \quad j = 1, \dots, p,

    with :math:`z = (c_0, \psi_0, \dots, c_K, \psi_K, s_1, \dots)`, :math:`c_k \in
    \mathbb{R}^3`, the yaw :math:`\psi_k`, and

    .. math::

        \tfrac12 z^\top P z = \sum_k \frac{M \lVert c_{k+1} - c_k \rVert^2
        + I_z (\psi_{k+1} - \psi_k)^2}{2h}, \qquad
        I_z = \textstyle\sum_i m_i (d_{ix}^2 + d_{iy}^2),

    exactly :math:`\tfrac12 \int \sum_i m_i |\dot r_i|^2 dt` for
    :math:`r_i = c + R_z(\psi) d_i` with piecewise-constant rates. A 3-D norm limit
    :math:`\lVert \Delta c_k \rVert \le t` is the pair of 2-D cones
    :math:`\lVert (\Delta c_{kx}, \Delta c_{ky}) \rVert \le s_k`,
    :math:`\lVert (s_k, \Delta c_{kz}) \rVert \le t` with an auxiliary :math:`s_k`:
    exact, and every backend that takes 2-D cones (or their inscribed polygons)
    takes it.
    """


def assemble_spatial(problem: ReducedProblem) -> SpatialQP:
    """Build the :class:`SpatialQP` of a 3-D :class:`ReducedProblem` (vectorised, O(K))."""
    f, times, K, h = problem.formation, problem.times, problem.steps, problem.step
    base = 4 * np.arange(K + 1)
    centroid = np.stack([base, base + 1, base + 2], axis=1)
    heading = base + 3
    out = RowBuilder()
    labels = ["start pose", "goal pose"]
    out.fix(np.r_[centroid[0], heading[0]], np.r_[f.start_centroid, 0.0], 0)
    out.fix(np.r_[centroid[K], heading[K]], np.r_[f.goal_centroid, problem.heading_change], 1)
    if problem.pins_heading:
        labels.append("heading of a formation with I_z = 0 (pinned)")
        line = np.linspace(0.0, problem.heading_change, K + 1)[1:-1]
        out.fix(heading[1:-1], line, 2)
    n = 4 * (K + 1)
    auxiliary = [np.zeros((0, 2), np.int64)]
    for con in problem.constraints:
        owner = len(labels)
        labels.append(con.label())
        nodes = np.flatnonzero(con.node_mask(times))
        steps = np.flatnonzero(con.interval_mask(times))
        if isinstance(con, CentroidBox | HeadingRange):
            bounds = (zip(con.lower, con.upper, strict=True) if isinstance(con, CentroidBox)
                      else [(con.lower, con.upper)])
            cols = centroid.T if isinstance(con, CentroidBox) else heading[None]
            for col, (lo, hi) in zip(cols, bounds, strict=True):
                if np.isfinite(lo) or np.isfinite(hi):
                    out.add(col[nodes, None], np.ones(1), np.full(nodes.size, lo),
                            np.full(nodes.size, hi), owner)
        elif isinstance(con, TurnRate):
            out.add(np.stack([heading[steps], heading[steps + 1]], axis=1),
                    np.array([-1.0, 1.0]), np.full(steps.size, -con.max * h),
                    np.full(steps.size, con.max * h), owner)
        elif isinstance(con, Waypoint):
            if not 0.0 <= con.time <= problem.duration:
                raise FormqpError(f"{con.label()}: time {con.time} is outside "
                                  f"[0, {problem.duration}]")
            k, a = con.bracket(times)
            targets = [] if con.centroid is None else list(zip(centroid.T, con.centroid,
                                                               strict=True))
            if con.heading is not None:
                targets.append((heading, con.heading))
            for col, value in targets:
                out.add(np.array([[col[k], col[k + 1]]]), np.array([1.0 - a, a]),
                        np.array([value]), np.array([value]), owner)
        elif isinstance(con, CentroidSpeed | AgentSpeed):
            aux = n + np.arange(steps.size)
            n += steps.size
            auxiliary.append(np.stack([aux, steps], axis=1))
            diff = [(np.stack([centroid[steps, a], centroid[steps + 1, a]], axis=1),
                     np.array([-1.0, 1.0]), np.zeros(steps.size)) for a in range(3)]
            # |(Δc_x, Δc_y)| <= s, then |(s, Δc_z)| <= v h (∓ ρ Δψ for AgentSpeed).
            out.add_cones(diff[:2], (aux[:, None], np.ones(1)), np.zeros(steps.size), owner)
            outer = [(aux[:, None], np.ones(1), np.zeros(steps.size)), diff[2]]
            turn = np.stack([heading[steps], heading[steps + 1]], axis=1)
            signs = (1.0, -1.0) if isinstance(con, AgentSpeed) else (0.0,)
            for sign in signs:
                out.add_cones(outer, (turn, sign * f.radius * np.array([1.0, -1.0])),
                              np.full(steps.size, con.max * h), owner)
        else:
            raise FormqpError(f"{type(con).__name__}: not supported for 3-D formations "
                              f"(obstacles, regions and corridors are planar)")
    mats = out.matrices(n)
    nodes4 = np.concatenate([centroid, heading[:, None]], axis=1)
    rows = np.arange(4 * K)
    F = sp.csc_matrix((np.r_[-np.ones(4 * K), np.ones(4 * K)],
                       (np.r_[rows, rows], np.r_[nodes4[:-1].ravel(), nodes4[1:].ravel()])),
                      shape=(4 * K, n))
    w = np.tile(np.array([f.mass, f.mass, f.mass, f.inertia]) / h, K)
    P = sp.csc_matrix(F.T @ sp.diags(w) @ F)
    P.eliminate_zeros()
    return SpatialQP(
        P=P, q=np.zeros(n), A=mats["A"], l=mats["l"], u=mats["u"], G=mats["G"], g=mats["g"],
        H=mats["H"], eta=mats["eta"], row_owner=mats["row_owner"],
        cone_owner=mats["cone_owner"], labels=tuple(labels),
        index=SpatialIndex(centroid=centroid, heading=heading, n=n,
                           auxiliary=np.concatenate(auxiliary)), problem=problem,
        cost_factor=F, cost_weights=w)
