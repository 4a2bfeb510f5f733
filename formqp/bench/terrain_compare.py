"""Heterogeneous terrain: the cases of ``scripts/bench_terrain.py`` and the rows of the
report's section on them.

Each case is planned by formqp (:func:`formqp.plan` with ``terrain=``; with obstacles,
the global mode on cells cut by the ground, polished on the ground it chose) and by IPOPT with
the ground left free (:mod:`.baselines.terrain_ipopt`, the obstacles' non-convex rows
included), from the straight line and from formqp's plan. The reference is the formula
``J = M (Σ √w_r L_r)² / 2T`` where the case has one (a translation along a known path;
with a block, the heading held fixed), else IPOPT's best start.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import FormqpError
from ..model.constraints import Constraint
from ..model.regions import Obstacle
from ..model.terrain import Terrain
from ..planner import plan

__all__ = ["QUICK_CASES", "TERRAIN_COLUMNS", "TerrainCase", "run_terrain", "terrain_cases"]

#: Columns of ``terrain.csv``.
TERRAIN_COLUMNS = ("case", "K", "method", "cost", "reference", "reference_kind", "rel_gap",
                   "wall_time", "status")
#: The cases of a quick run: one with a formula, one with obstacles.
QUICK_CASES = ("perpendicular 1 | 4", "door, grass | mud ×4")

PIPE = np.array([[0.0, -0.1], [0.0, 0.1]])                           # M = 2
SQUARE = np.array([[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]])   # M = 4
MUD = ((-0.5, -0.5), (0.5, -0.5), (0.5, 0.5), (-0.5, 0.5))
EAST = ((0, -5), (5, -5), (5, 5), (0, 5))


@dataclass(frozen=True)
class TerrainCase:
    """One benchmark case: ends, terrain, the formula's cost (NaN: none) and the
    constraints (obstacles among them)."""

    name: str
    start: NDArray[np.float64]
    goal: NDArray[np.float64]
    terrain: tuple[Terrain, ...]
    formula: float = math.nan
    constraints: tuple[Constraint, ...] = ()


def _block(factor: float) -> TerrainCase:
    # The square keeps 0.1 m from the block: round (±0.5, -0.3) on 1 m of mud, or
    # (±0.5, 0.7) on grass.
    below = 2 * math.hypot(1.5, 0.3) + math.sqrt(factor)
    above = 2 * math.hypot(1.5, 0.7) + 1
    block = Obstacle(((-0.4, -0.2), (0.4, -0.2), (0.4, 0.6), (-0.4, 0.6)))
    under = Terrain(((-0.5, -3), (0.5, -3), (0.5, -0.2), (-0.5, -0.2)), factor)
    return TerrainCase(f"block, mud ×{factor:g} under it", SQUARE + (-2, 0), SQUARE + (2, 0),
                       (under,), 4 * min(below, above) ** 2 / 2, (block,))


def terrain_cases() -> list[TerrainCase]:
    """Every case, without obstacles first."""
    rot = np.array([[0.0, -1.0], [1.0, 0.0]])
    around = 2 * math.hypot(1.5, 0.5) + 1
    wall = (Obstacle(((-0.1, 1.5), (0.1, 1.5), (0.1, 20), (-0.1, 20))),
            Obstacle(((-0.1, -20), (0.1, -20), (0.1, 0.5), (-0.1, 0.5))))   # door 0.5..1.5
    return [
        TerrainCase("perpendicular 1 | 4", PIPE + (-1, 0), PIPE + (1, 0),
                    (Terrain(EAST, 4.0),), 2 * 3.0**2 / 2),
        TerrainCase("oblique 1 | 4", PIPE + (-1, 0), PIPE + (1, 1.5), (Terrain(EAST, 4.0),)),
        TerrainCase("mud ×1.2: through", PIPE + (-2, 0), PIPE + (2, 0), (Terrain(MUD, 1.2),),
                    2 * (3 + math.sqrt(1.2)) ** 2 / 2),
        TerrainCase("mud ×2: round", PIPE + (-2, 0), PIPE + (2, 0), (Terrain(MUD, 2.0),),
                    2 * around**2 / 2),
        TerrainCase("mud ×2, off the axis, turning", PIPE + (-2, 0.1), PIPE @ rot.T + (2, 0.3),
                    (Terrain(MUD, 2.0),)),
        TerrainCase("road ×0.3 and two muds", PIPE + (-3, 0), PIPE + (3, 0.5),
                    (Terrain(((-4, 0.9), (4, 0.9), (4, 1.3), (-4, 1.3)), 0.3),
                     Terrain(((-1.5, -0.6), (-0.5, -0.6), (-0.5, 0.6), (-1.5, 0.6)), 3.0),
                     Terrain(((0.5, -0.2), (1.5, -0.2), (1.0, 0.7)), 5.0))),
        TerrainCase("door, grass | mud ×4", PIPE + (-2, 0), PIPE + (2, 0),
                    (Terrain(((0.1, -20), (5, -20), (5, 20), (0.1, 20)), 4.0),), math.nan, wall),
        _block(1.2),
        _block(3.0),
    ]


def _row(case: TerrainCase, K: int, method: str, cost: float, wall: float, status: str
         ) -> dict[str, Any]:
    return {"case": case.name, "K": K, "method": method, "cost": cost, "reference": math.nan,
            "reference_kind": "", "rel_gap": math.nan, "wall_time": wall, "status": status}


def _case_rows(case: TerrainCase, K: int, ipopt: bool, quick: bool) -> list[dict[str, Any]]:
    t0 = time.perf_counter()
    p: Any = None
    try:
        p = plan(case.start, case.goal, 1.0, K, terrain=case.terrain,
                 constraints=case.constraints)
        rows = [_row(case, K, "formqp", p.cost, time.perf_counter() - t0,
                     p.solution.status.value)]
    except FormqpError as exc:
        rows = [_row(case, K, "formqp", math.nan, time.perf_counter() - t0,
                     type(exc).__name__)]
    if ipopt:
        from .baselines.terrain_ipopt import solve_terrain_ipopt

        starts: list[tuple[str, Any]] = [] if quick else [("line", None)]
        if p is not None:
            starts.append(("from formqp's plan", (p.centroid, p.heading)))
        for label, initial in starts:
            run = solve_terrain_ipopt(case.start, case.goal, 1.0, K, case.terrain,
                                      initial=initial, constraints=case.constraints)
            rows.append(_row(case, K, f"ipopt {label}", run.cost if run.success else math.nan,
                             run.time, "success" if run.success else "failed"))
    best = min((r["cost"] for r in rows[1:] if math.isfinite(r["cost"])), default=math.nan)
    ref, kind = ((case.formula, "formula") if math.isfinite(case.formula) else
                 (best, "best IPOPT start") if math.isfinite(best) else (math.nan, ""))
    for r in rows:
        gap = (r["cost"] - ref) / ref if math.isfinite(r["cost"] * ref) and ref else math.nan
        r.update(reference=ref, reference_kind=kind, rel_gap=gap)
    return rows


def run_terrain(quick: bool = False, ipopt: bool = True,
                progress: Callable[[str], None] | None = None) -> list[dict[str, Any]]:
    """Rows of :data:`TERRAIN_COLUMNS` (see the module); ``quick``: the
    :data:`QUICK_CASES` at K = 40, IPOPT from formqp's plan only (K = 100 otherwise)."""
    K = 40 if quick else 100
    rows: list[dict[str, Any]] = []
    for case in terrain_cases():
        if quick and case.name not in QUICK_CASES:
            continue
        if progress:
            progress(f"terrain: {case.name}")
        rows += _case_rows(case, K, ipopt, quick)
    return rows
