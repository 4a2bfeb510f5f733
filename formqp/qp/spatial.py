"""Assembly of the 3-D problem: a level formation that translates in R³ and yaws."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from ..model.problem import ReducedProblem
from .assembly import QP, IndexMap, VelocityQuantities
from .canon import read_constraints
from .rows import RowBuilder, fill_norms

__all__ = ["SpatialIndex", "SpatialQP", "assemble_spatial"]


@dataclass(frozen=True)
class SpatialIndex(IndexMap):
    """Per node ``(c_x, c_y, c_z, ψ)``, then one auxiliary per 3-D norm cone.

    Attributes
    ----------
    n : int
        Number of unknowns.
    norms : ndarray of int, shape (a, 2)
        ``(column, j)``: the auxiliary in that column bounds the horizontal part of a
        3-D norm, ``s >= |(x, y)|``, the two rows of cone j
        (:meth:`~formqp.qp.rows.RowBuilder.norm_le`).
    """

    n: int = 0
    norms: NDArray[np.int64] = field(default_factory=lambda: np.zeros((0, 2), np.int64))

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

    def complete(self, z: NDArray[np.float64]) -> None:
        """Set the auxiliaries of ``z`` (poses given) to their tight values."""
        assert isinstance(self.index, SpatialIndex)
        fill_norms(z, self.index.norms, self.G, self.g)


def assemble_spatial(problem: ReducedProblem) -> SpatialQP:
    """Build the :class:`SpatialQP` of a 3-D :class:`ReducedProblem` (vectorised, O(K))."""
    f, K, h = problem.formation, problem.steps, problem.step
    base = 4 * np.arange(K + 1)
    centroid = np.stack([base, base + 1, base + 2], axis=1)
    heading = base + 3
    out = RowBuilder(4 * (K + 1))
    labels = ["start pose", "goal pose"]
    out.fix(np.r_[centroid[0], heading[0]], np.r_[f.start_centroid, 0.0], 0)
    out.fix(np.r_[centroid[K], heading[K]], np.r_[f.goal_centroid, problem.heading_change], 1)
    if problem.pins_heading:
        labels.append("heading of a formation with I_z = 0 (pinned)")
        line = np.linspace(0.0, problem.heading_change, K + 1)[1:-1]
        out.fix(heading[1:-1], line, 2)
    quantities = VelocityQuantities(
        problem, centroid, heading,
        "not supported for 3-D formations (obstacles, regions and corridors are planar)")
    read_constraints(problem.constraints, quantities, out, labels)
    n = out.n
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
        P=P, q=np.zeros(n), **mats, labels=tuple(labels),
        index=SpatialIndex(centroid=centroid, heading=heading, n=n,
                           norms=out.norm_columns()), problem=problem,
        cost_factor=F, cost_weights=w)
