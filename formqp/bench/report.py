"""The comparison report: ``report.md``, ``report.html`` and ``figures/*.png``.

:func:`write_report` writes one section after another, each from the rows of the
run (:mod:`formqp.bench.stats` reduces them, :mod:`formqp.bench.plots` draws them)
and from what the methods declare about themselves (:mod:`formqp.bench.methods`).
"""

from __future__ import annotations

import math
import os
import platform
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import SolverUnavailableError
from ..solvers import pick_for
from ..versions import package_version
from .config import IPOPT_MAX_AGENTS, TIER_TITLE, TIER_TOLERANCE
from .document import Document
from .methods import Method
from .plots import plot_full, plot_global_profile, plot_profiles, plot_scaling
from .stats import (
    FAILED_RESIDUAL,
    RESIDUAL_SHIFT,
    TIME_SHIFT,
    Outcome,
    full_problem_rows,
    outcomes,
    summary_table,
)

__all__ = ["RunInfo", "write_report"]

_PACKAGES = ("formqp", "numpy", "scipy", "piqp", "clarabel", "osqp", "cvxpy", "scs",
             "highspy", "casadi", "matplotlib")


@dataclass(frozen=True)
class RunInfo:
    """How the comparison was run, for the report's header.

    Attributes
    ----------
    methods : sequence of Method
        The methods of the run, in report order.
    repeats : int
    time_limit : float
        Seconds per solve.
    quick : bool
    elapsed : float
        Seconds of the whole run.
    command : str
        The command line.
    scenarios : str
        Where the scenario files were read from ("none" if from nowhere).
    warnings : sequence of str
        Shown at the top of the report (e.g. the shipped scenarios were not found).
    """

    methods: Sequence[Method]
    repeats: int
    time_limit: float
    quick: bool
    elapsed: float
    command: str
    scenarios: str = "none"
    warnings: Sequence[str] = field(default_factory=tuple)


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _fmt(x: float, digits: int = 3) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "—"
    return f"{x:.{digits}g}"


def _ms(seconds: float) -> str:
    return "—" if math.isnan(seconds) else f"{1e3 * seconds:.3g}"


def _cvxpy_left_out() -> list[str]:
    """cvxpy solvers installed here that could take the QP but that formqp's cvxpy
    backend does not offer (:func:`formqp.solvers.cvxpy_backend.qp_solvers`)."""
    try:
        import cvxpy as cp
        from cvxpy.reductions.solvers import defines

        from ..solvers.cvxpy_backend import qp_solvers
    except ImportError:
        return []
    capable = set(defines.QP_SOLVERS) | {
        name for name, cls in defines.SOLVER_MAP_CONIC.items()
        if cp.constraints.SOC in cls.SUPPORTED_CONSTRAINTS}
    offered = set(qp_solvers())
    return sorted(s for s in cp.installed_solvers() if s in capable and s not in offered)


def _header(doc: Document, outs: Sequence[Outcome], n_rows: int, info: RunInfo) -> None:
    doc.h(1, "formqp solver comparison")
    for message in info.warnings:
        doc.p(f"**Warning:** {message}.")
    cases = sorted({(o.family, o.scenario) for o in outs})
    doc.table(["", ""], [
        ["Date", datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")],
        ["Command", f"`{info.command}`"],
        ["CPU", _cpu()], ["Cores", str(os.cpu_count())],
        ["OS", platform.platform()], ["Python", platform.python_version()],
        ["Scenario files", info.scenarios],
        ["Cases", f"{len(cases)} ({', '.join(sorted({f for f, _ in cases}))})"],
        ["Rows", f"{n_rows} (case × solver × tier × repeat)"],
        ["Repeats", str(info.repeats)], ["Time limit", f"{info.time_limit:g} s per solve"],
        ["Run time", f"{info.elapsed:.0f} s" + (" (--quick)" if info.quick else "")]])
    doc.p("Package versions: " + ", ".join(f"{p} {package_version(p) or 'not installed'}"
                                           for p in _PACKAGES) + ".")


def _polygon_methods(rows: Sequence[dict[str, Any]], methods: Sequence[Method]) -> list[str]:
    """The QP methods that solved some case's cones as polygons, as their rows say."""
    said = {r["solver"] for r in rows if r["approximation"]}
    return [m.name for m in methods if m.backend is not None and m.name in said]


def _short(approximation: str) -> str:
    """``"inscribed 64-gon per norm cone"`` -> ``"64-gon"``; else the first word."""
    polygon = re.search(r"\d+-gon", approximation)
    return polygon.group(0) if polygon else approximation.split()[0]


def _settings_section(doc: Document, methods: Sequence[Method],
                      polygon: Sequence[str]) -> None:
    doc.h(2, "Settings")
    doc.p("Each tier's settings, in each solver's own names (the single table "
          "`formqp.bench.methods.SETTINGS`). The time limit is passed through the named "
          "native setting; a solver without one (—) runs to its own end (its iteration "
          "limit), and is judged against the time limit after it returns, as every solve "
          "is. A solve succeeds when formqp's status is optimal **and** formqp's "
          "own residuals, recomputed from the QP and the solution vector, are within the "
          f"tier's tolerance: default {TIER_TOLERANCE['default']:g} (formqp's own check), "
          f"high {TIER_TOLERANCE['high']:g}.")
    rows = []
    for m in methods:
        high = m.tiers.get("high")
        rows.append([m.name, m.defaults,
                     ", ".join(f"`{k}={v!r}`" for k, v in (high or {}).items())
                     or ("as default" if high is not None else "—"),
                     f"`{m.time_limit}`" if m.time_limit
                     else "— (none: over the limit after the solve = failure)"])
    doc.table(["solver", "default tier", "high tier", "time limit setting"], rows)
    doc.p("Residuals (all relative): primal = largest row or cone violation in the row's own "
          "units (rate rows and speed cones divided by h) / max(1, largest bound of that "
          "unit); "
          "dual = |Pz + q + Jᵀy|∞ / max(1, |Pz + q|∞) and gap = Σ y·|slack| / max(1, |J|), "
          "with y least-squares multipliers (sign-constrained) of the constraints active at "
          "the solution (`formqp.qp.residuals.estimated_residuals`): the solver's own "
          "multipliers are not used. For solvers without cones ("
          + (", ".join(polygon) or "none in this run")
          + ") the residuals are those of the problem they solve, with each cone replaced "
          "by its inscribed polygon (`approximation` in the rows); what that costs shows in "
          "the cost error, marked with the polygon in the tables. The reference cost is the "
          "closed form when it satisfies every constraint, else a Clarabel solve at 1e-10.")


#: The two kinds of QP auto tells apart, and what each needs (as ``formqp.solvers.pick``).
_AUTO_KINDS = (("linear rows only", False, frozenset({"matrices"})),
               ("with norm cones", True, frozenset({"matrices", "cones"})))


def _auto_section(doc: Document, outs: Sequence[Outcome], methods: Sequence[Method]) -> None:
    """Which backend ``solver="auto"`` (formqp's default) picks, as the solvers say, and
    how each native backend did on the cases of each kind."""
    doc.h(2, "What `auto` picks")
    doc.p("`solver=\"auto\"`, formqp's default, solves each QP with the first installed "
          "backend in registry (speed) order whose `ACCEPTS` covers what the QP needs "
          "(`formqp.solvers.pick_for`, as `formqp solvers` prints it), so that no cone "
          "becomes a polygon. Per kind of case in this run: the default tier's time "
          "(shifted geometric mean of the charged time, ms) and success rate of each native "
          "backend; the one auto picks is in bold.")
    native = [m.name for m in methods if m.backend is not None and m.backend == m.name]
    rows = []
    for kind, cones, needs in _AUTO_KINDS:
        try:
            chosen: str | None = pick_for(needs)
        except SolverUnavailableError:
            chosen = None
        mine = [o for o in outs if (o.cones > 0) == cones]
        table = {r.solver: r for r in summary_table(mine, "default", native)}
        cells = []
        for name in native:
            r = table.get(name)
            cell = (f"{_ms(r.time_sgm)} ({100 * r.success_rate:.0f} %)" if r else "—")
            cells.append(f"**{cell}**" if name == chosen else cell)
        rows.append([kind, str(len({o.scenario for o in mine})),
                     f"`{chosen}`" if chosen else "none installed", *cells])
    doc.table(["QP", "cases", "auto picks", *native], rows)


def _limitations_section(doc: Document, left_out: Sequence[tuple[str, str]],
                         warnings: Sequence[str]) -> None:
    doc.h(2, "Known limitations")
    doc.items([
        *(f"**Warning:** {message}." for message in warnings),
        "Cold starts: one untimed solve per solver precedes the measurements, so imports and "
        "first-call set-up are not charged; every measured solve still builds its solver "
        "from scratch (no warm start, no reuse of a factorisation between repeats).",
        "Time is wall-clock on a shared machine, median of the repeats; solver time is the "
        "backend's setup + solve (for cvxpy: model building and compilation + solve); "
        "end-to-end adds formation, QP assembly and recovery of the agent paths.",
        "Native time limits bound the solve phase only; cvxpy's compilation and the setup "
        "of OSQP are not interrupted, and PIQP has no time limit at all (its solve runs "
        "to its iteration limit). A solve that ran over is still a failure charged the "
        "limit. In a generated family, once a solver times out, its larger cases are "
        "recorded as `not run` and charged the limit too.",
        "The full problem (IPOPT) puts agents on chords between nodes while the reduced plan "
        "moves them on arcs: its cost is lower by O(h²); its dual residual is not computed.",
        f"IPOPT takes part only in unconstrained cases with 2 ≤ N ≤ {IPOPT_MAX_AGENTS}; the "
        "closed form only where no constraint binds. Their ratios are against the best "
        "full-coverage solver on the same cases.",
        "Dual residual and gap use multipliers formqp computes itself; they bound the best "
        "achievable values from above and may overstate the error at degenerate vertices.",
        "A scenario file's own `solver` and `settings` are not used: every solver runs with "
        "its tier's settings. Infeasible scenarios count as solved when the solver reports "
        "primal infeasibility.",
        *(f"cvxpy/{name} is installed but formqp's cvxpy backend does not offer it, so it "
          "is not compared." for name in _cvxpy_left_out()),
        *(f"Left out: `{name}`: {why}." for name, why in left_out)])


def _tiers_section(doc: Document, outs: Sequence[Outcome], tiers: Sequence[str],
                   methods: Sequence[Method], time_limit: float) -> bytes:
    """The summary table of each tier; returns the performance profiles' PNG."""
    solvers = [m.name for m in methods]
    partial = {m.name for m in methods if m.partial}
    doc.h(2, "Results by tier")
    doc.p(f"Shifted geometric means over cases, normalised so that the best full-coverage "
          f"solver is 1.0 (lower is better). Time: charged time (failures count as the "
          f"{time_limit:g} s limit), shift {TIME_SHIFT * 1e3:g} ms. Residuals: ratios of "
          f"exp(mean(log(r + s))) with shift s = {RESIDUAL_SHIFT:g} × the tier's tolerance, so "
          f"that residuals far below the tolerance count as equal; a failure without a point "
          f"counts as r = {FAILED_RESIDUAL:g}; infeasible cases are left out of the residual "
          f"columns. Success rate is over all runs (cases × repeats). † applies to "
          f"some cases only.")
    for tier in tiers:
        doc.h(3, TIER_TITLE.get(tier, tier))
        table = summary_table(outs, tier, solvers, partial)
        doc.table(["solver", "cases", "success", "time (ratio)", "time SGM (ms)",
                   "primal res. (ratio)", "dual res. (ratio)", "gap (ratio)",
                   "max cost error (successes)"],
                  [[r.solver + (" †" if r.partial else ""), str(r.cases),
                    f"{100 * r.success_rate:.0f} %", _fmt(r.time_ratio), _ms(r.time_sgm),
                    _fmt(r.primal_ratio), _fmt(r.dual_ratio), _fmt(r.gap_ratio),
                    _fmt(r.max_cost_error, 2) + (f" ({_short(r.cost_error_approximation)})"
                                                 if r.cost_error_approximation else "")]
                   for r in table])
    return plot_profiles(outs, tiers, solvers, partial)


def _cases_section(doc: Document, outs: Sequence[Outcome], tiers: Sequence[str],
                   solvers: Sequence[str]) -> None:
    doc.h(2, "Every case")
    doc.p("Solver time (setup + solve) in ms of each case, default and high tier "
          "(`default / high`); ✗ marks a failure, with its reason listed below.")
    cases = sorted({(o.family, o.scenario) for o in outs})
    size = {o.scenario: (o.N, o.K) for o in outs}
    by = {(o.scenario, o.solver, o.tier): o for o in outs}
    case_rows = []
    fails = []
    for _, scenario in sorted(cases, key=lambda fc: (fc[0] != "library", fc[0],
                                                     size[fc[1]], fc[1])):
        any_o = next(o for o in outs if o.scenario == scenario)
        cells = [f"{scenario}", str(any_o.N), str(any_o.K)]
        for s in solvers:
            parts = []
            for tier in tiers:
                o = by.get((scenario, s, tier))
                if o is None:
                    parts.append("·")
                elif o.success:
                    parts.append(_ms(o.time))
                else:
                    parts.append("✗")
                    fails.append([scenario, s, tier, o.failure or "—"])
            cells.append(" / ".join(parts) if any(p != "·" for p in parts) else "n/a")
        case_rows.append(cells)
    doc.table(["case", "N", "K", *solvers], case_rows)
    if fails:
        doc.h(3, "Failures")
        doc.table(["case", "solver", "tier", "reason"], fails)


def _scaling_sections(doc: Document, outs: Sequence[Outcome], tiers: Sequence[str],
                      solvers: Sequence[str], time_limit: float, figures: Path) -> None:
    for family, axis, title in (("scale-K", "K", "Scaling with the number of time intervals"),
                                ("scale-N", "N", "Scaling with the number of agents")):
        if not any(o.family == family for o in outs):
            continue
        doc.h(2, title)
        members = sorted({(getattr(o, axis), o.scenario) for o in outs if o.family == family})
        if family == "scale-K":
            doc.p("9 agents cross 10 m × 4 m in 10 s and turn 90°, under a centroid box "
                  "(rows), a speed-limited zone (cones) and a late turn limit (rows), all "
                  f"binding; K = {', '.join(str(m[0]) for m in members)}.")
        else:
            doc.p("The same crossing at K = 100 with N = "
                  f"{', '.join(str(m[0]) for m in members)} agents. The QP has 3(K+1) "
                  "unknowns whatever N is: only the recovery of the agent paths grows with N "
                  "(dotted line).")
        png = plot_scaling(outs, family, axis, tiers, solvers, time_limit)
        name = f"scaling_{axis}.png"
        (figures / name).write_bytes(png)
        doc.figure(name, f"{title}: solver time per backend", png)


def _full_problem_section(doc: Document, outs: Sequence[Outcome], figures: Path) -> None:
    rows = full_problem_rows(outs)
    if not rows:
        return
    doc.h(2, "The full problem")
    doc.p("The reduced QP (Clarabel, default tier, end-to-end: formation, assembly, solve "
          "and recovery) against the unreduced problem with 2N agent states per node and "
          "2N − 3 rigidity equalities solved by CasADi + IPOPT "
          "(`formqp.bench.baselines.full_problem`). Cost gap = (J_reduced − J_full) / "
          "J_reduced: positive and O(h²), because the full problem's agents move on chords.")
    table = []
    for r in rows:
        red, ip, cf = r["reduced"], r["ipopt"], r["closed"]
        gap = (red.cost - ip.cost) / red.cost if red.cost else math.nan
        table.append([r["scenario"], str(r["N"]), str(r["K"]), _fmt(red.cost, 8),
                      _fmt(cf.cost, 8) if cf else "—", _fmt(ip.cost, 8), _fmt(gap, 3),
                      _fmt(ip.distance_error, 2), _ms(red.wall), _ms(ip.wall),
                      _fmt(ip.wall / red.wall, 3) if red.success and ip.success else
                      "✗ " + (ip.failure or red.failure)])
    doc.table(["case", "N", "K", "J reduced", "J closed form", "J full (IPOPT)",
               "cost gap", "IPOPT distance error", "reduced (ms)", "IPOPT (ms)",
               "speed-up"], table)
    png = plot_full(rows)
    (figures / "full_problem.png").write_bytes(png)
    doc.figure("full_problem.png", "The full problem: time and speed-up against N", png)


def _method(row: dict[str, Any]) -> str:
    """``mode / backend`` for formqp's plans, the solver alone for a baseline."""
    if row["method"] == row["solver"]:
        return str(row["method"])
    return f"{row['method']} / {row['solver']}"


def _obstacles_section(doc: Document, rows: Sequence[dict[str, Any]]) -> None:
    """The table of :mod:`formqp.bench.obstacle_compare`'s rows, and their failures."""
    from .obstacle_compare import OSQP_EXACT_SETTINGS

    limit = max(r["time_limit"] for r in rows)
    osqp = ", ".join(f"`{k}={v!r}`" for k, v in OSQP_EXACT_SETTINGS.items())
    doc.h(2, "Obstacles, regions and corridors")
    doc.p("Scenarios with Region, Corridor or Obstacle constraints are not one QP: formqp "
          "solves them by sequential convex programming. Each is planned in the **exact** "
          "mode on every QP backend (OSQP with " + osqp + "), in the **conservative** mode "
          "(the disc round the formation kept clear of every obstacle, one QP), in the "
          "**global** mode (the default: configuration-space cells and routes, then the "
          "exact polish; a local mode that stops proves nothing, the global one says when "
          "no route exists), and by "
          "CasADi + IPOPT on the same non-convex problem "
          "(`formqp.bench.baselines.nonconvex.solve_nonconvex`, started from the "
          "unconstrained optimum; a corridor's switch nodes are the exact plan's). Smooth "
          "and 3-D scenarios take the global mode only and are compared with IPOPT on the "
          "full problem of their kind (`formqp.bench.baselines.full_acceleration`, "
          "`full_spatial`, the same obstacles, started from formqp's plan). One run "
          "each, no repeats. Time is the wall time of the whole plan (every convex step, "
          "assembly and the dense check) or of IPOPT (model building and solve); the limit is "
          f"{limit:g} s per plan, passed natively to every convex step and to IPOPT, and a "
          "failure is charged the limit. Steps: convex steps (QPs) for formqp, iterations "
          "for IPOPT. Saved = 1 − exact / conservative cost. Rows: `obstacles.csv`.")
    table, fails = [], []
    for r in rows:
        ok = r["success"]
        if r["method"] in ("exact", "global"):
            ratio = ("—" if math.isnan(r["cost_ratio_ipopt"])
                     else f"{r['cost_ratio_ipopt']:.6f}")
            cons = next((c for c in rows if c["scenario"] == r["scenario"]
                         and c["method"] == "conservative"), None)
            if cons is not None and cons["status"] == "infeasible":
                saved = "infeasible"
            elif math.isnan(r["saving_vs_conservative"]):
                saved = "—"
            else:
                saved = f"{100 * r['saving_vs_conservative']:.2f} %"
        else:
            ratio = saved = "—"
        table.append([r["scenario"], str(r["N"]), str(r["K"]), _method(r), r["status"],
                      str(r["iterations"]), "yes" if r["converged"] else "no",
                      "—" if math.isnan(r["cost"]) else f"{r['cost']:.6f}",
                      f"{r['wall_time']:.3g}" if ok else "✗",
                      ratio, saved])
        if not ok:
            fails.append([r["scenario"], _method(r), r["failure"], r["native_status"] or "—"])
    doc.table(["scenario", "N", "K", "method", "status", "steps", "converged", "cost",
               "time (s)", "cost / IPOPT", "saved vs conservative"], table)
    if fails:
        doc.h(3, "Failures (obstacles)")
        doc.table(["scenario", "method", "failure", "reason"], fails)


def _global_summary(rows: Sequence[dict[str, Any]], methods: Sequence[str]) -> list[list[str]]:
    """Per method: plans on feasible cases, right answers on infeasible ones, plans
    within :data:`~formqp.bench.obstacle_compare.NEAR_BEST` of the best known, the
    cost ratio's median and worst, the median wall time and its ratio to IPOPT's."""
    feasible = {r["case"] for r in rows if r["feasible"]}
    infeasible = {r["case"] for r in rows if not r["feasible"]}
    ipopt = {r["case"]: r["wall_time"] for r in rows if r["method"] == "ipopt"}
    table = []
    for m in methods:
        mine = [r for r in rows if r["method"] == m]
        feas = [r for r in mine if r["feasible"]]
        ratios = [r["cost_vs_best"] for r in feas if r["success"]]
        vs_ipopt = [r["wall_time"] / ipopt[r["case"]] for r in mine if ipopt.get(r["case"])]
        table.append([
            m, f"{sum(r['success'] for r in feas)}/{len(feasible)}",
            f"{sum(r['success'] for r in mine if not r['feasible'])}/{len(infeasible)}",
            f"{sum(r['near_best'] for r in feas)}/{len(feasible)}",
            f"{_median(ratios):.6f}" if ratios else "—",
            f"{max(ratios):.6f}" if ratios else "—",
            f"{_median([r['wall_time'] for r in mine]):.3g}",
            f"{_median(vs_ipopt):.3g}" if vs_ipopt else "—"])
    return table


def _median(values: Sequence[float]) -> float:
    return float(np.median(np.asarray(values, dtype=float)))


def _global_section(doc: Document, rows: Sequence[dict[str, Any]], figures: Path) -> None:
    """The tables and the success-against-time profile of the global benchmark's rows
    (:func:`formqp.bench.obstacle_compare.run_global`)."""
    from .obstacle_compare import NEAR_BEST

    methods = list(dict.fromkeys(r["method"] for r in rows))
    cases = list(dict.fromkeys(r["case"] for r in rows))
    n_feas = len({r["case"] for r in rows if r["feasible"]})
    steps = ", ".join(sorted({str(r["K"]) for r in rows}))
    doc.h(3, "Global benchmark")
    doc.p(f"{len(cases)} generated cases ({n_feas} feasible, {len(cases) - n_feas} "
          f"infeasible: a door narrower than the shape's smallest width), K = {steps}: pipes "
          "and tables through doors, L, U and Z passages, clutter, boxes on the straight "
          "line (`formqp.bench.global_cases`, also run by `scripts/bench_global.py`). "
          "Methods: the **global** mode (a route through configuration-space cells, then "
          "the exact polish), the **exact** and **conservative** modes from the straight "
          "line, IPOPT from the straight line (**ipopt**) and the best of random starts "
          "(**ipopt_best**, its time the sum of the starts'). A plan counts when the dense "
          "check passes; on an infeasible case the right answer is an `InfeasibleError` "
          "(IPOPT can only fail). Best known: the cheapest plan of any method on the case. "
          "Time: the wall time of the whole call, one run each. Rows: `global.csv`.")
    doc.table(["method", "plans (feasible)", "right answer (infeasible)",
               f"within {100 * NEAR_BEST:g} % of best", "median cost / best",
               "worst cost / best", "median time (s)", "median time / IPOPT"],
              _global_summary(rows, methods))
    no_route = sum(r["no_route"] for r in rows if r["method"] == "global" and not r["feasible"])
    if "global" in methods:
        doc.p(f"The global mode said 'no route exists' on {no_route} of "
              f"{len(cases) - n_feas} infeasible cases.")
    png = plot_global_profile(rows, NEAR_BEST)
    (figures / "global_profile.png").write_bytes(png)
    doc.figure("global_profile.png",
               f"Global benchmark: fraction of the feasible cases solved within "
               f"{100 * NEAR_BEST:g} % of the best known cost, against wall time", png)
    table = []
    for case in cases:
        mine = {r["method"]: r for r in rows if r["case"] == case}
        first = next(iter(mine.values()))
        cells = []
        for m in methods:
            r = mine[m]
            what = (f"{r['cost_vs_best']:.6f}" if r["feasible"] and r["success"]
                    else str(r["status"]))
            cells.append(f"{what} ({r['wall_time']:.3g} s)")
        best = first["best_known"]
        table.append([case, "yes" if first["feasible"] else "no",
                      f"{best:.6f}" if math.isfinite(best) else "—", *cells])
    doc.p("Per case: cost over the best known (or the status) and wall time.")
    doc.table(["case", "feasible", "best known", *methods], table)


def _acceleration_section(doc: Document, rows: Sequence[dict[str, Any]]) -> None:
    """The table of :mod:`formqp.bench.acceleration_compare`'s rows."""
    doc.h(2, "Smooth plans and 3-D formations")
    doc.p("3-D rows: a level formation that climbs and yaws, every backend against the "
          "closed form (M|Δc|² + I_z Δψ²)/(2T), and IPOPT on the full 3-D problem (3N "
          "states, 3N − 6 distance equalities, roll and pitch free; "
          "`formqp.bench.baselines.full_spatial`), whose chords are O(h²) cheaper than "
          "the arcs. Minimum-acceleration plans, ½ ∫ Σ m_i |r̈_i|² dt rest to rest, by "
          "every backend that applies (a turning formation needs cones: PIQP and OSQP are "
          "refused) "
          "and by IPOPT on the full double-integrator problem (6N states per node, 2N − 3 distance "
          "equalities; `formqp.bench.baselines.full_acceleration`). The reference is the "
          "closed form 6M|Δc|²/T³ · K²/(K² − 1) without a turn, else IPOPT at the same K; "
          "the gap to IPOPT is O(h²) (the two discretise the continuous problem "
          "differently). Lower: each term's own minimum; upper: the continuous cubic "
          "heading. One run each; wall time of the whole plan or of IPOPT's model and "
          "solve. Rows: `acceleration.csv`.")
    table = []
    for r in rows:
        ok = math.isfinite(r["cost"])
        table.append([r["case"], str(r["N"]), str(r["K"]), r["method"], r["status"],
                      f"{r['cost']:.9f}" if ok else "—",
                      f"{r['reference']:.9f} ({r['reference_kind']})"
                      if math.isfinite(r["reference"]) else "—",
                      _fmt(r["rel_gap"], 3) if math.isfinite(r["rel_gap"]) else "—",
                      f"{r['lower']:.6f} – {r['upper']:.6f}" if math.isfinite(r["lower"])
                      else "—",
                      _ms(r["wall_time"]) if ok else "✗"])
    doc.table(["case", "N", "K", "method", "status", "cost", "reference", "relative gap",
               "bounds (continuous)", "time (ms)"], table)


def _nonrigid_section(doc: Document, rows: Sequence[dict[str, Any]]) -> None:
    """The table of :mod:`formqp.bench.nonrigid_compare`'s rows."""
    doc.h(2, "Formations that scale and shear")
    doc.p("Closed-form rows: a similarity that turns by 90° and grows 1.5 times, and an "
          "affine map that stretches and shears a square, without constraints, by every "
          "backend that solves formqp's matrices, against (M|Δc|² + tr(ΔA D ΔAᵀ))/(2T). "
          "Window rows: a 5 × 5 grid (1 m spacing) through a 2 m window in a wall, rigid "
          "(no route) and as a similarity with scale=(0.4, 1), against IPOPT on the "
          "non-convex similarity formulation of the same walls "
          "(`formqp.bench.baselines.deformable_ipopt`); the reference is IPOPT's best "
          "start. Distance ratio: the smallest pairwise distance over its start value, "
          "checked densely (at least the lower scale bound). One run each. Rows: "
          "`nonrigid.csv`.")
    table = []
    for r in rows:
        ok = math.isfinite(r["cost"])
        table.append([r["case"], str(r["N"]), str(r["K"]), r["transform"], r["method"],
                      r["status"], f"{r['cost']:.9f}" if ok else "—",
                      f"{r['reference']:.9f} ({r['reference_kind']})"
                      if math.isfinite(r["reference"]) else "—",
                      _fmt(r["rel_gap"], 3) if math.isfinite(r["rel_gap"]) else "—",
                      f"{r['min_distance_ratio']:.4f}"
                      if math.isfinite(r["min_distance_ratio"]) else "—",
                      _ms(r["wall_time"])])
    doc.table(["case", "N", "K", "transform", "method", "status", "cost", "reference",
               "relative gap", "distance ratio", "time (ms)"], table)


def _terrain_section(doc: Document, rows: Sequence[dict[str, Any]]) -> None:
    """The table of :mod:`formqp.bench.terrain_compare`'s rows."""
    doc.h(2, "Heterogeneous terrain")
    doc.p("Plans across ground whose energy factor w multiplies the cost where the "
          "centroid is (`formqp.Terrain`). Reference: the formula J = M (Σ √w L)² / (2T) "
          "where the case has one (a translation along a known path; under the block, "
          "the heading held fixed), else IPOPT's best start with the ground free (a "
          "smoothed indicator per interval, its answer charged exactly; "
          "`formqp.bench.baselines.terrain_ipopt`, with the obstacles' non-convex rows). "
          "With obstacles formqp plans by the global mode on cells cut by the ground, "
          "polished with each interval kept on the ground it chose. One run each. Rows: "
          "`terrain.csv`.")
    table = []
    for r in rows:
        ok = math.isfinite(r["cost"])
        table.append([r["case"], str(r["K"]), r["method"], r["status"],
                      f"{r['cost']:.9f}" if ok else "—",
                      f"{r['reference']:.9f} ({r['reference_kind']})"
                      if math.isfinite(r["reference"]) else "—",
                      _fmt(r["rel_gap"], 3) if math.isfinite(r["rel_gap"]) else "—",
                      _ms(r["wall_time"])])
    doc.table(["case", "K", "method", "status", "cost", "reference", "relative gap",
               "time (ms)"], table)


def write_report(out: Path, rows: Sequence[dict[str, Any]], info: RunInfo, *,
                 left_out: Sequence[tuple[str, str]] = (),
                 obstacles: Sequence[dict[str, Any]] = (),
                 global_rows: Sequence[dict[str, Any]] = (),
                 acceleration: Sequence[dict[str, Any]] = (),
                 nonrigid: Sequence[dict[str, Any]] = (),
                 terrain: Sequence[dict[str, Any]] = ()) -> None:
    """Write ``report.md``, ``report.html`` and ``figures/*.png`` to ``out``.

    Parameters
    ----------
    out : Path
    rows : sequence of dict
        Rows of :data:`formqp.bench.config.CSV_COLUMNS`.
    info : RunInfo
        How the run was made.
    left_out : sequence of (str, str)
        Scenarios or files not compared, with the reason.
    obstacles : sequence of dict
        Rows of :data:`formqp.bench.obstacle_compare.OBSTACLE_COLUMNS`: with them, the
        section "Obstacles, regions and corridors".
    global_rows : sequence of dict
        Rows of :data:`formqp.bench.obstacle_compare.GLOBAL_COLUMNS`: with them, the
        global benchmark's tables and profile in that section.
    acceleration : sequence of dict
        Rows of :data:`formqp.bench.acceleration_compare.ACCELERATION_COLUMNS`: with them,
        the section on smooth plans.
    nonrigid : sequence of dict
        Rows of :data:`formqp.bench.nonrigid_compare.NONRIGID_COLUMNS`: with them, the
        section on formations that scale and shear.
    terrain : sequence of dict
        Rows of :data:`formqp.bench.terrain_compare.TERRAIN_COLUMNS`: with them, the
        section on heterogeneous terrain.
    """
    import matplotlib

    matplotlib.use("Agg")
    outs = outcomes(rows)
    tiers = [t for t in TIER_TOLERANCE if any(o.tier == t for o in outs)]
    methods = [m for m in info.methods if any(o.solver == m.name for o in outs)]
    solvers = [m.name for m in methods]
    figures = out / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    doc = Document()
    _header(doc, outs, len(rows), info)
    _settings_section(doc, methods, _polygon_methods(rows, methods))
    _auto_section(doc, outs, methods)
    _limitations_section(doc, left_out, info.warnings)
    png = _tiers_section(doc, outs, tiers, methods, info.time_limit)
    (figures / "performance_profile.png").write_bytes(png)
    doc.figure("performance_profile.png",
               "Performance profiles of the QP backends (charged time, failures never reach 1)",
               png)
    _cases_section(doc, outs, tiers, solvers)
    _scaling_sections(doc, outs, tiers, solvers, info.time_limit, figures)
    _full_problem_section(doc, outs, figures)
    if obstacles:
        _obstacles_section(doc, obstacles)
    if global_rows:
        _global_section(doc, global_rows, figures)
    if acceleration:
        _acceleration_section(doc, acceleration)
    if nonrigid:
        _nonrigid_section(doc, nonrigid)
    if terrain:
        _terrain_section(doc, terrain)
    (out / "report.md").write_text(doc.markdown())
    (out / "report.html").write_text(doc.html("formqp solver comparison"))
