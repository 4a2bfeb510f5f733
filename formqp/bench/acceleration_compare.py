"""Minimum-acceleration plans against their closed form, their bounds and the full
double-integrator problem solved by IPOPT, and 3-D formations that yaw against their
closed form and the full 3-D problem: the rows of the report's section
"Smooth plans and 3-D formations".

Each case is planned by every backend that applies (a turning formation needs
cones) and by :func:`formqp.bench.baselines.full_acceleration.solve_full_acceleration`
at two step counts, so the O(h²) gap to the full problem shows as a ratio of about 4.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import FormqpError
from ..planner import closed_form, plan

__all__ = ["ACCELERATION_COLUMNS", "AccelerationCase", "acceleration_cases", "run_acceleration",
           "run_spatial"]

#: Columns of ``acceleration.csv``.
ACCELERATION_COLUMNS = ("case", "N", "K", "method", "cost", "reference", "reference_kind",
                        "rel_gap", "lower", "upper", "wall_time", "status")


@dataclass(frozen=True)
class AccelerationCase:
    """A rest-to-rest motion, planned with ``dynamics="acceleration"``."""

    name: str
    start: NDArray[np.float64]
    goal: NDArray[np.float64]
    duration: float
    steps: tuple[int, ...]


def _turned(shape: NDArray, angle: float, shift: tuple[float, float]) -> NDArray:
    c, s = math.cos(angle), math.sin(angle)
    centre = shape.mean(axis=0)
    return (shape - centre) @ np.array([[c, -s], [s, c]]).T + centre + np.asarray(shift)


def acceleration_cases(quick: bool = False) -> list[AccelerationCase]:
    """Three robots sliding (a closed form), a square turning by 90°, and (not in a
    quick run) a 25-drone grid turning by 90°, where the full problem's size shows."""
    tri = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    square = np.array([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]])
    g = np.arange(5) * 2.0 - 4.0
    grid = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)
    steps = (20, 40) if quick else (40, 80)
    cases = [
        AccelerationCase("slide_3", tri, tri + [4.0, 3.0], 2.0, steps),
        AccelerationCase("square_turn_90", square, _turned(square, math.pi / 2, (6.0, 0.0)),
                         3.0, steps),
    ]
    if not quick:
        # IPOPT takes about a minute on the full problem here at K = 40 (2 cores).
        cases.append(AccelerationCase("grid_25_turn_90", grid,
                                      _turned(grid, math.pi / 2, (60.0, 0.0)), 30.0, (20, 40)))
    return cases


def _bounds(p: Any) -> tuple[float, float]:
    """Each term's own minimum (below) and the cubic heading (above), continuous."""
    f = p.formation
    dc = f.goal_centroid - f.start_centroid
    dth, T = float(p.heading[-1]), p.duration
    common = 6 * f.mass * float(dc @ dc) / T**3 + 6 * f.inertia * dth**2 / T**3
    return (common + 0.5 * f.inertia * dth**4 / T**3,
            common + 36.0 / 35.0 * f.inertia * dth**4 / T**3)


def _timed(fn: Callable[[], Any]) -> tuple[Any, float]:
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def run_acceleration(quick: bool = False, backends: tuple[str, ...] = (
        "clarabel", "osqp", "cvxpy"), ipopt: bool = True,
        progress: Callable[[str], None] | None = None) -> list[dict[str, Any]]:
    """Rows of :data:`ACCELERATION_COLUMNS`: every case at every K, by every backend
    that applies and by IPOPT on the full problem. ``reference`` is the closed form
    where there is one (no turn), else the IPOPT cost of the same K."""
    rows: list[dict[str, Any]] = []
    for case in acceleration_cases(quick):
        for K in case.steps:
            if progress:
                progress(f"acceleration: {case.name} K = {K}")
            try:
                exact = closed_form(case.start, case.goal, case.duration, K,
                                    dynamics="acceleration").cost
            except FormqpError:
                exact = math.nan
            full_cost, full_time, full_status = math.nan, math.nan, "not run"
            if ipopt:
                from .baselines.full_acceleration import solve_full_acceleration

                full, full_time = _timed(partial(solve_full_acceleration, case.start,
                                                 case.goal, case.duration, K))
                full_cost = full.cost if full.success else math.nan
                full_status = full.status
            ref, kind = (exact, "closed form") if math.isfinite(exact) else (full_cost, "IPOPT")
            lower = upper = math.nan
            for solver in backends:
                try:
                    p, wall = _timed(partial(plan, case.start, case.goal, case.duration, K,
                                             solver=solver, dynamics="acceleration"))
                except FormqpError as exc:
                    rows.append(_row(case, K, solver, math.nan, ref, kind, math.nan,
                                     math.nan, math.nan, type(exc).__name__))
                    continue
                lower, upper = _bounds(p)
                rows.append(_row(case, K, solver, p.cost, ref, kind, lower, upper, wall,
                                 p.solution.status.value))
            if ipopt:
                rows.append(_row(case, K, "ipopt (full problem)", full_cost, ref, kind,
                                 lower, upper, full_time, full_status))
    return rows


def _row(case: AccelerationCase, K: int, method: str, cost: float, ref: float, kind: str,
         lower: float, upper: float, wall: float, status: str) -> dict[str, Any]:
    gap = (cost - ref) / ref if math.isfinite(cost) and math.isfinite(ref) and ref else math.nan
    return {"case": case.name, "N": int(case.start.shape[0]), "K": K, "method": method,
            "cost": cost, "reference": ref, "reference_kind": kind, "rel_gap": gap,
            "lower": lower, "upper": upper, "wall_time": wall, "status": status}


def run_spatial(quick: bool = False, backends: tuple[str, ...] = ("clarabel", "osqp", "cvxpy"),
                ipopt: bool = True,
                progress: Callable[[str], None] | None = None) -> list[dict[str, Any]]:
    """Rows of :data:`ACCELERATION_COLUMNS` for a level 3-D tetrahedron that climbs and
    yaws by 60°: every backend against the closed form (M|Δc|² + I_z Δψ²)/(2T), and
    IPOPT on the full 3-D problem (3N states, 3N − 6 distance equalities, roll and
    pitch free) at two step counts."""
    from scipy.spatial.transform import Rotation

    tetra = np.array([[1.0, 0.0, 0.5], [-1.0, 0.0, 0.5], [0.0, 1.2, -0.5], [0.0, -1.2, -0.5]])
    goal = tetra @ Rotation.from_euler("z", math.pi / 3).as_matrix().T + [4.0, 2.0, 6.0]
    case = AccelerationCase("tetra_3d_climb_yaw_60", tetra, goal, 3.0,
                            (20, 40) if quick else (40, 80))
    rows: list[dict[str, Any]] = []
    for K in case.steps:
        if progress:
            progress(f"3-D: {case.name} K = {K}")
        exact = closed_form(tetra, goal, case.duration, K).cost
        for solver in backends:
            try:
                p, wall = _timed(partial(plan, tetra, goal, case.duration, K, solver=solver))
            except FormqpError as exc:
                rows.append(_row(case, K, solver, math.nan, exact, "closed form", math.nan,
                                 math.nan, math.nan, type(exc).__name__))
                continue
            rows.append(_row(case, K, solver, p.cost, exact, "closed form", math.nan,
                             math.nan, wall, p.solution.status.value))
        if ipopt:
            from .baselines.full_spatial import solve_full_spatial

            full, wall = _timed(partial(solve_full_spatial, tetra, goal, case.duration, K))
            rows.append(_row(case, K, "ipopt (full 3-D problem)",
                             full.cost if full.success else math.nan, exact, "closed form",
                             math.nan, math.nan, wall, full.status))
    return rows
