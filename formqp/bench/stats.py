"""Aggregates of the comparison's rows, as QP benchmark reports compute them.

A solve succeeds only if formqp's own residual check passes in its tier; a failure
is charged the time limit; methods are compared by shifted geometric means
normalised so that the best method scores 1.0, and by performance profiles.
"""

from __future__ import annotations

import math
import statistics
from collections import defaultdict
from collections.abc import Collection, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .config import TIER_TOLERANCE
from .methods import CLOSED_FORM, FULL_PROBLEM, REFERENCE_BACKEND

__all__ = [
    "FAILED_RESIDUAL",
    "RESIDUAL_SHIFT",
    "TIME_SHIFT",
    "Outcome",
    "SummaryRow",
    "full_problem_rows",
    "outcomes",
    "performance_profile",
    "shifted_geometric_mean",
    "summary_table",
]

#: Shift of the geometric mean of times (seconds): differences well below a
#: millisecond are call overhead and timer noise, not solver speed.
TIME_SHIFT = 1e-3
#: Residual shift, as a multiple of the tier's tolerance.
RESIDUAL_SHIFT = 10.0
#: Residual charged to a solve that returned no point at all.
FAILED_RESIDUAL = 1.0


def shifted_geometric_mean(values: Sequence[float], shift: float) -> float:
    """``exp(mean(log(v + shift))) − shift``: a mean of ratios that no single tiny or
    huge value dominates."""
    v = np.asarray(values, dtype=float)
    # Clipped at 0: for all-zero values rounding would leave −1e-19.
    return max(0.0, float(np.exp(np.mean(np.log(v + shift))) - shift))



@dataclass(frozen=True)
class Outcome:
    """All repeats of one case × solver × tier, reduced to one value per metric."""

    scenario: str
    family: str
    N: int
    K: int
    solver: str
    tier: str
    runs: int
    successes: int
    time: float  # median total time of the repeats (s)
    charged: float  # median charged time (s)
    wall: float  # median end-to-end time (s)
    primal: float
    dual: float
    gap: float
    rel_cost_error: float
    cost: float
    reference_cost: float
    failure: str
    distance_error: float
    #: What the method solved in place of the case's problem (e.g. the inscribed
    #: polygon of each cone), "" if the problem itself.
    approximation: str = ""
    #: The number of norm cones of the case's QP.
    cones: int = 0

    @property
    def success(self) -> bool:
        return self.successes == self.runs


def _median(values: list[float]) -> float:
    finite = [v for v in values if not math.isnan(v)]
    return statistics.median(finite) if finite else math.nan


def outcomes(rows: Sequence[dict[str, Any]]) -> list[Outcome]:
    """Group result rows over repeats."""
    groups: dict[tuple[str, str, str], list[dict[str, Any]]] = defaultdict(list)
    for row in rows:
        groups[(row["scenario"], row["solver"], row["tier"])].append(row)
    out = []
    for (scenario, solver, tier), rs in groups.items():
        failures = sorted({r["failure"] for r in rs if r["failure"]})
        if "time limit" in failures:
            # The repeats after a timeout are not run; the timeout says it all.
            failures = [f for f in failures if "earlier repeat" not in f]
        out.append(Outcome(
            scenario=scenario, family=rs[0]["family"], N=int(rs[0]["N"]), K=int(rs[0]["K"]),
            solver=solver, tier=tier, runs=len(rs), successes=sum(bool(r["success"]) for r in rs),
            time=_median([r["total_time"] for r in rs]),
            charged=_median([r["charged_time"] for r in rs]),
            wall=_median([r["wall_time"] for r in rs]),
            primal=_median([r["primal_residual"] for r in rs]),
            dual=_median([r["dual_residual"] for r in rs]),
            gap=_median([r["duality_gap"] for r in rs]),
            rel_cost_error=_median([r["rel_cost_error"] for r in rs]),
            cost=_median([r["cost"] for r in rs]),
            reference_cost=float(rs[0]["reference_cost"]),
            failure="; ".join(failures), distance_error=_median([r["distance_error"] for r in rs]),
            approximation=next((r["approximation"] for r in rs if r["approximation"]), ""),
            cones=int(rs[0]["n_cones"])))
    return out


def _charged_residual(o: Outcome, metric: str) -> float:
    """The residual of an outcome; NaN where it is not computed (IPOPT's dual), and
    :data:`FAILED_RESIDUAL` where the solver returned no point."""
    return FAILED_RESIDUAL if math.isnan(o.cost) else float(getattr(o, metric))


@dataclass(frozen=True)
class SummaryRow:
    """One solver's line of a tier table."""

    solver: str
    cases: int
    success_rate: float
    time_ratio: float
    time_sgm: float
    primal_ratio: float
    dual_ratio: float
    gap_ratio: float
    max_cost_error: float
    partial: bool
    #: The approximation of the case with the largest cost error ("" if none).
    cost_error_approximation: str = ""


def summary_table(outs: Sequence[Outcome], tier: str, solvers: Sequence[str],
                  partial: Collection[str] = ()) -> list[SummaryRow]:
    """Success rate and shifted geometric means per solver, 1.0 = best.

    Solvers that take part in every case are normalised by the best of them; the
    ``partial`` ones, which apply to some cases only (the closed form, IPOPT), by the
    best full-coverage solver on those same cases.
    """
    tol = TIER_TOLERANCE[tier]
    by: dict[str, dict[str, Outcome]] = defaultdict(dict)
    for o in outs:
        if o.tier == tier:
            by[o.solver][o.scenario] = o
    present = [s for s in solvers if s in by]
    full = [s for s in present if s not in partial]

    def sgm(solver: str, cases: Sequence[str], metric: str) -> float:
        got = [by[solver][c] for c in cases if c in by[solver]]
        if metric == "time":
            return shifted_geometric_mean([o.charged for o in got], TIME_SHIFT)
        values = [_charged_residual(o, metric) for o in got]
        values = [v for v in values if not math.isnan(v)]
        # The shift is kept in: residuals below it are all at the tier's noise floor,
        # and a ratio of round-off values would mean nothing.
        shift = RESIDUAL_SHIFT * tol
        return shifted_geometric_mean(values, shift) + shift if values else math.nan

    table = []
    for solver in present:
        cases = sorted(by[solver])
        # Infeasible cases have no residuals: leave them out of the residual means.
        judged = [c for c in cases if not math.isnan(by[solver][c].reference_cost)]
        ratios = {}
        for metric in ("time", "primal", "dual", "gap"):
            pool = cases if metric == "time" else judged
            mine = sgm(solver, pool, metric)
            best = [sgm(s, pool, metric) for s in full if all(c in by[s] for c in pool)]
            best = [b for b in best if not math.isnan(b)]
            ratios[metric] = mine / min(best) if best and min(best) > 0 else math.nan
        solved = [by[solver][c] for c in cases if by[solver][c].success
                  and not math.isnan(by[solver][c].rel_cost_error)]
        worst = max(solved, key=lambda o: o.rel_cost_error, default=None)
        runs = sum(by[solver][c].runs for c in cases)
        wins = sum(by[solver][c].successes for c in cases)
        table.append(SummaryRow(
            solver=solver, cases=len(cases), success_rate=wins / runs if runs else math.nan,
            time_ratio=ratios["time"], time_sgm=sgm(solver, cases, "time"),
            primal_ratio=ratios["primal"], dual_ratio=ratios["dual"], gap_ratio=ratios["gap"],
            max_cost_error=worst.rel_cost_error if worst else math.nan,
            partial=solver in partial,
            cost_error_approximation=worst.approximation if worst else ""))
    return table



def performance_profile(outs: Sequence[Outcome], tier: str, solvers: Sequence[str]
                        ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Dolan–Moré profile: for each solver, the fraction of cases solved within τ
    times the fastest successful solver, as steps ``(τ, fraction)``."""
    by: dict[str, dict[str, Outcome]] = defaultdict(dict)
    for o in outs:
        if o.tier == tier and o.solver in solvers:
            by[o.solver][o.scenario] = o
    cases = sorted(set.intersection(*(set(by[s]) for s in by))) if by else []
    best = {}
    for c in cases:
        done = [by[s][c].time for s in by if by[s][c].success]
        best[c] = min(done) if done else math.nan
    curves = {}
    for s in by:
        ratios = np.array([by[s][c].time / max(best[c], 1e-12)
                           if by[s][c].success and math.isfinite(best[c]) else np.inf
                           for c in cases])
        tau = np.sort(ratios[np.isfinite(ratios)])
        frac = np.arange(1, tau.size + 1) / max(len(cases), 1)
        curves[s] = (tau, frac)
    return curves


def full_problem_rows(outs: Sequence[Outcome]) -> list[dict[str, Any]]:
    by = {(o.scenario, o.solver): o for o in outs if o.tier == "default"}
    rows = []
    for (scenario, solver), ipopt in sorted(by.items(), key=lambda kv: (kv[1].N, kv[0][0])):
        if solver != FULL_PROBLEM:
            continue
        red = by.get((scenario, REFERENCE_BACKEND))
        cf = by.get((scenario, CLOSED_FORM))
        if red is None:
            continue
        rows.append({"scenario": scenario, "family": ipopt.family, "N": ipopt.N, "K": ipopt.K,
                     "reduced": red, "closed": cf, "ipopt": ipopt})
    return rows

