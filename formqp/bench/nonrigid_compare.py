"""Formations that scale and shear: the rows of the report's section on them.

Two kinds of rows:

- the closed form: a similarity that turns and grows, an affine map that stretches and
  shears, unconstrained, by every backend that solves formqp's matrices, against
  ``(M|Δc|² + tr(ΔA D ΔAᵀ)) / (2T)``;
- the 5 × 5 grid through a 2 m window (:mod:`.nonrigid_cases`): rigid (no route), as a
  similarity with ``scale=(0.4, 1)`` on Clarabel, and IPOPT on the non-convex similarity
  formulation of the same walls (:mod:`.baselines.deformable_ipopt`), whose best start is
  the reference.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from functools import partial
from typing import Any

import numpy as np

from ..errors import FormqpError
from ..model.transform import make_deformable_formation, unconstrained_cost
from ..planner import plan
from ..solvers import accepts
from .nonrigid_cases import NONRIGID_CASES, ipopt_starts

__all__ = ["NONRIGID_COLUMNS", "run_nonrigid"]

#: Columns of ``nonrigid.csv``.
NONRIGID_COLUMNS = ("case", "N", "K", "transform", "method", "cost", "reference",
                    "reference_kind", "rel_gap", "min_distance_ratio", "wall_time", "status")


def _closed_form_cases() -> list[tuple[str, np.ndarray, np.ndarray, str, tuple[float, float]]]:
    tri = np.array([[0.0, 0.0], [2.0, 0.0], [0.5, 1.5]])
    turn = np.array([[0.0, -1.5], [1.5, 0.0]])      # a quarter turn, 1.5 times larger
    square = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    shear = np.array([[1.4, 0.3], [0.0, 0.9]])
    return [("similarity_turn_grow", tri, tri @ turn.T + [5.0, 2.0], "similarity", (0.5, 2.0)),
            ("affine_stretch_shear", square, square @ shear.T + [3.0, -4.0], "affine",
             (0.5, 2.0))]


def _row(case: str, n: int, K: int, transform: str, method: str, cost: float, ref: float,
         kind: str, ratio: float, wall: float, status: str) -> dict[str, Any]:
    gap = (cost - ref) / ref if math.isfinite(cost) and math.isfinite(ref) and ref else math.nan
    return {"case": case, "N": n, "K": K, "transform": transform, "method": method,
            "cost": cost, "reference": ref, "reference_kind": kind, "rel_gap": gap,
            "min_distance_ratio": ratio, "wall_time": wall, "status": status}


def _planned(case: str, n: int, K: int, transform: str, method: str, ref: float, kind: str,
             call: Callable[[], Any]) -> tuple[dict[str, Any], Any]:
    """The row of one formqp plan and the plan (None after an error, whose type is the
    row's status)."""
    t0 = time.perf_counter()
    try:
        p = call()
    except FormqpError as exc:
        return _row(case, n, K, transform, method, math.nan, ref, kind, math.nan,
                    time.perf_counter() - t0, type(exc).__name__), None
    wall = time.perf_counter() - t0
    ratio = getattr(p, "min_distance_ratio", math.nan)
    return _row(case, n, K, transform, method, p.cost, ref, kind, ratio, wall,
                p.solution.status.value), p


def _closed_form_rows(K: int, backends: tuple[str, ...]) -> list[dict[str, Any]]:
    rows = []
    for name, start, goal, transform, scale in _closed_form_cases():
        ref = unconstrained_cost(make_deformable_formation(start, goal, transform=transform,
                                                           scale=scale), 2.0)
        for solver in backends:
            if "matrices" not in accepts(solver):
                continue
            rows.append(_planned(name, len(start), K, transform, solver, ref, "closed form",
                                 partial(plan, start, goal, 2.0, K, solver=solver,
                                         transform=transform, scale=scale))[0])
    return rows


def _window_rows(K: int, ipopt: bool, quick: bool,
                 progress: Callable[[str], None] | None) -> list[dict[str, Any]]:
    case = NONRIGID_CASES["window"]()
    common = {"duration": case.duration, "steps": K, "constraints": list(case.constraints),
              "solver": "clarabel"}
    n = len(case.start)
    rigid, _ = _planned(case.name, n, K, "rigid", "formqp (clarabel)", math.nan, "",
                        partial(plan, case.start, case.goal, **common))
    ours, answer = _planned(case.name, n, K, case.transform, "formqp (clarabel)", math.nan, "",
                            partial(plan, case.start, case.goal, **common,
                                    transform=case.transform, scale=case.scale))
    rows = [rigid, ours]
    if ipopt:
        from .baselines.deformable_ipopt import solve_deformable_ipopt

        answer = None if quick or answer is None else answer.positions
        for label, init in ipopt_starts(case, answer, K):
            if progress:
                progress(f"non-rigid: {case.name} IPOPT {label}")
            sol = solve_deformable_ipopt(case.start, case.goal, duration=case.duration,
                                         steps=K, transform=case.transform, scale=case.scale,
                                         obstacles=case.obstacles, initial=init)
            rows.append(_row(case.name, n, K, case.transform, f"ipopt {label}",
                             sol.cost if sol.success else math.nan, math.nan, "",
                             math.nan, sol.setup_time + sol.solve_time, sol.status))
        best = min((r["cost"] for r in rows[2:] if math.isfinite(r["cost"])),
                   default=math.nan)
        for r in rows:
            gap = (r["cost"] - best) / best if math.isfinite(r["cost"] * best) else math.nan
            r.update(reference=best, reference_kind="best IPOPT start", rel_gap=gap)
    return rows


def run_nonrigid(quick: bool = False, backends: tuple[str, ...] = ("piqp", "clarabel", "osqp"),
                 ipopt: bool = True,
                 progress: Callable[[str], None] | None = None) -> list[dict[str, Any]]:
    """Rows of :data:`NONRIGID_COLUMNS` (see the module's docstring); ``quick``: fewer
    steps and one IPOPT start."""
    K = 20 if quick else 40
    if progress:
        progress("non-rigid: closed forms")
    rows = _closed_form_rows(K, backends)
    if progress:
        progress("non-rigid: the grid through a window")
    return rows + _window_rows(K, ipopt, quick, progress)
