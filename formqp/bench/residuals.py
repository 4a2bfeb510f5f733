"""Residuals of a point on a QP, computed from the problem data and the point alone.

The comparison judges every answer by these, never by the solver's own report:
:func:`qp_residuals` on the problem a backend actually solved (written once, in
:mod:`formqp.qp.residuals`), :func:`full_problem_residual` for a path of the full
2N-state problem.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..qp.assembly import QP
from ..qp.residuals import estimated_residuals

__all__ = ["full_problem_residual", "qp_residuals"]

def qp_residuals(qp: QP, z: NDArray, polygon: bool) -> tuple[float, float, float]:
    """Residuals of ``z`` on the problem the backend solved: with the inscribed
    polygons in place of the cones when it has no cones (the library's own
    :func:`formqp.qp.residuals.estimated_residuals`, which the backends share)."""
    return estimated_residuals(qp, z, polygon=polygon and qp.n_cones > 0)


def full_problem_residual(start: NDArray, goal: NDArray, positions: NDArray,
                          edges: NDArray) -> float:
    """Relative primal residual of a full-problem path: start and goal positions and
    the squared lengths of the rigidity edges at every node, over the data scale."""
    s, g = start, goal
    err = max(float(np.abs(positions[0] - s).max()), float(np.abs(positions[-1] - g).max()))
    if edges.size:
        a, b = edges[:, 0], edges[:, 1]
        d0 = np.sum((s[a] - s[b]) ** 2, axis=1)
        d = np.sum((positions[:, a] - positions[:, b]) ** 2, axis=-1)
        err = max(err, float(np.abs(d - d0).max()))
        scale = max(1.0, float(np.abs(np.concatenate([s.ravel(), g.ravel()])).max()),
                    float(d0.max()))
    else:
        scale = max(1.0, float(np.abs(np.concatenate([s.ravel(), g.ravel()])).max()))
    return err / scale
