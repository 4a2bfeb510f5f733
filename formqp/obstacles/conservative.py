"""Conservative mode: one QP per corridor assignment.

The shape lies in the disc of radius ``ρ_B = max_j |b_j|`` about the centroid
whatever the heading, so a region becomes the region shrunk by ``ρ_B`` and an
obstacle a half-plane for the centroid pushed out by ``ρ_B + clearance``: both
linear in ``c`` and exact between nodes, as the centroid moves straight. The
obstacle's line is fixed once, from the unconstrained optimum (or given route): per
interval, the separating direction between the obstacle and the centroid's segment,
placed to touch the obstacle. Exact for round formations, cautious for long ones.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from numpy.typing import NDArray

from .exact import FEASIBLE_TOL
from .rows import build_rows
from .setup import Setup, path_cost
from .step import Run, accepted_step, step_qp

__all__ = ["run_conservative"]


def run_conservative(setup: Setup, lines_from: tuple[NDArray, NDArray],
                  switches: Sequence[Sequence[int]]) -> Run:
    rows, _ = build_rows(setup, *lines_from, switches, conservative=True)
    qp, _ = step_qp(setup, rows, *lines_from, trust=None, penalty=0.0)
    solution = setup.run_qp(qp)
    x = accepted_step(setup, solution, "conservative mode (disc of the body's radius "
                  f"{setup.radius:.4g} m about the centroid; try mode='exact')")
    c, th = qp.unpack(x)
    viol, worst = setup.dense_violation(c, th)
    return Run(c, th, path_cost(setup, c, th), solution, viol <= FEASIBLE_TOL * setup.length_scale,
                math.nan, 1, viol, worst, 0.0, [path_cost(setup, c, th)])
