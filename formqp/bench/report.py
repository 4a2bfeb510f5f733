"""The comparison report: statistics, figures, ``report.md`` and ``report.html``.

Aggregates follow the practice of QP benchmark reports: a solve succeeds only if
formqp's own residual check passes in its tier; a failure is charged the time
limit; solvers are compared by shifted geometric means normalised so that the
best solver scores 1.0, and by performance profiles.
"""

from __future__ import annotations

import base64
import html
import io
import math
import os
import platform
import statistics
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from .compare import IPOPT_MAX_AGENTS, SOLVER_SETTINGS, TIER_TOLERANCE

__all__ = ["TIME_SHIFT", "shifted_geometric_mean", "summary_table", "write_report"]

#: Shift of the geometric mean of times (seconds): differences well below a
#: millisecond are call overhead and timer noise, not solver speed.
TIME_SHIFT = 1e-3
#: Residual shift, as a multiple of the tier's tolerance.
RESIDUAL_SHIFT = 10.0
#: Residual charged to a solve that returned no point at all.
FAILED_RESIDUAL = 1.0
# Solvers that take part in some cases only.
_PARTIAL = ("closed-form", "ipopt")
_PACKAGES = ("formqp", "numpy", "scipy", "clarabel", "osqp", "cvxpy", "scs", "highspy",
             "casadi", "matplotlib")
_TIER_TITLE = {"default": "Default settings", "high": "High accuracy (1e-8)"}


def shifted_geometric_mean(values: Sequence[float], shift: float) -> float:
    """``exp(mean(log(v + shift))) − shift``: a mean of ratios that no single tiny or
    huge value dominates."""
    v = np.asarray(values, dtype=float)
    # Clipped at 0: for all-zero values rounding would leave −1e-19.
    return max(0.0, float(np.exp(np.mean(np.log(v + shift))) - shift))


# ---------------------------------------------------------------------------
# Aggregation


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
            failure="; ".join(failures), distance_error=_median([r["distance_error"] for r in rs])))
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


def summary_table(outs: Sequence[Outcome], tier: str, solvers: Sequence[str]
                  ) -> list[SummaryRow]:
    """Success rate and shifted geometric means per solver, 1.0 = best.

    Solvers that take part in every case are normalised by the best of them; the
    closed form and IPOPT, which apply to some cases only, by the best full-coverage
    solver on those same cases.
    """
    tol = TIER_TOLERANCE[tier]
    by: dict[str, dict[str, Outcome]] = defaultdict(dict)
    for o in outs:
        if o.tier == tier:
            by[o.solver][o.scenario] = o
    present = [s for s in solvers if s in by]
    full = [s for s in present if s not in _PARTIAL]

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
        errors = [by[solver][c].rel_cost_error for c in cases if by[solver][c].success]
        errors = [e for e in errors if not math.isnan(e)]
        runs = sum(by[solver][c].runs for c in cases)
        wins = sum(by[solver][c].successes for c in cases)
        table.append(SummaryRow(
            solver=solver, cases=len(cases), success_rate=wins / runs if runs else math.nan,
            time_ratio=ratios["time"], time_sgm=sgm(solver, cases, "time"),
            primal_ratio=ratios["primal"], dual_ratio=ratios["dual"], gap_ratio=ratios["gap"],
            max_cost_error=max(errors) if errors else math.nan, partial=solver in _PARTIAL))
    return table


# ---------------------------------------------------------------------------
# Figures


def _figure_png(fig: Any) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    return buf.getvalue()


def _styles(solvers: Sequence[str]) -> dict[str, dict[str, Any]]:
    markers = "osD^vP*X<>"
    colours = [f"C{i}" for i in range(10)]
    return {s: {"color": colours[i % 10], "marker": markers[i % len(markers)]}
            for i, s in enumerate(solvers)}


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


def _plot_profiles(outs: Sequence[Outcome], tiers: Sequence[str], solvers: Sequence[str]
                   ) -> bytes:
    import matplotlib.pyplot as plt

    full = [s for s in solvers if s not in _PARTIAL]
    style = _styles(solvers)
    fig, axes = plt.subplots(1, len(tiers), figsize=(5.5 * len(tiers), 4), squeeze=False)
    for ax, tier in zip(axes[0], tiers, strict=True):
        curves = performance_profile(outs, tier, full)
        top = max([float(t.max()) for t, _ in curves.values() if t.size] + [2.0])
        for s, (tau, frac) in curves.items():
            x = np.concatenate([[1.0], tau, [top * 1.5]])
            y = np.concatenate([[0.0], frac, [frac[-1] if frac.size else 0.0]])
            ax.step(x, y, where="post", label=s, color=style[s]["color"])
        _log_axes(ax, "τ (time / fastest successful solver's time)",
                  "fraction of cases solved within τ",
                  f"Performance profile: {_TIER_TITLE.get(tier, tier)}", log_y=False)
        ax.set_ylim(-0.02, 1.02)
        ax.legend(fontsize=8, loc="lower right")
    return _figure_png(fig)


def _log_axes(ax: Any, xlabel: str, ylabel: str, title: str, log_y: bool = True) -> None:
    """Log-scaled axes with labels, title and the report's grid."""
    ax.set_xscale("log")
    if log_y:
        ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)


def _plot_scaling(outs: Sequence[Outcome], family: str, axis: str, tiers: Sequence[str],
                  solvers: Sequence[str], time_limit: float) -> bytes:
    import matplotlib.pyplot as plt

    style = _styles(solvers)
    fig, axes = plt.subplots(1, len(tiers), figsize=(5.5 * len(tiers), 4), squeeze=False,
                             sharey=True)
    for ax, tier in zip(axes[0], tiers, strict=True):
        for s in solvers:
            pts = sorted(((getattr(o, axis), o) for o in outs
                          if o.family == family and o.tier == tier and o.solver == s),
                         key=lambda p: p[0])
            if not pts:
                continue
            x = np.array([p[0] for p in pts], dtype=float)
            ok = np.array([p[1].success for p in pts])
            t = np.array([p[1].time if p[1].success else time_limit for p in pts])
            ax.plot(x, t, "-", color=style[s]["color"], alpha=0.8, label=s,
                    marker=style[s]["marker"], markersize=5, markevery=list(np.flatnonzero(ok)))
            ax.plot(x[~ok], t[~ok], linestyle="none", marker="x", color=style[s]["color"],
                    markersize=9, markeredgewidth=2)
            if s == "clarabel":
                wall = np.array([p[1].wall if p[1].success else np.nan for p in pts])
                ax.plot(x, wall, ":", color=style[s]["color"],
                        label="clarabel end-to-end (assembly + solve + recovery)")
        ax.axhline(time_limit, color="grey", linestyle="--", linewidth=1)
        _log_axes(ax, {"K": "time intervals K", "N": "agents N"}[axis],
                  "solver time, setup + solve (s)", f"{_TIER_TITLE.get(tier, tier)}")
    from matplotlib.lines import Line2D

    handles, labels = axes[0][0].get_legend_handles_labels()
    handles += [Line2D([], [], color="grey", linestyle="--"),
                Line2D([], [], color="grey", marker="x", linestyle="none", markeredgewidth=2)]
    labels += [f"time limit ({time_limit:g} s)", "failure, charged the time limit"]
    fig.legend(handles, labels, loc="lower center", ncol=4, fontsize=8,
               bbox_to_anchor=(0.5, -0.07 - 0.05 * math.ceil(len(labels) / 4)))
    return _figure_png(fig)


def _full_problem_rows(outs: Sequence[Outcome]) -> list[dict[str, Any]]:
    by = {(o.scenario, o.solver): o for o in outs if o.tier == "default"}
    rows = []
    for (scenario, solver), ipopt in sorted(by.items(), key=lambda kv: (kv[1].N, kv[0][0])):
        if solver != "ipopt":
            continue
        red = by.get((scenario, "clarabel"))
        cf = by.get((scenario, "closed-form"))
        if red is None:
            continue
        rows.append({"scenario": scenario, "family": ipopt.family, "N": ipopt.N, "K": ipopt.K,
                     "reduced": red, "closed": cf, "ipopt": ipopt})
    return rows


def _plot_full(rows: list[dict[str, Any]]) -> bytes:
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4))
    # The generated family makes the lines; scenario files are single points.
    for members, line in (([r for r in rows if r["family"] == "full-problem"], "-"),
                          ([r for r in rows if r["family"] != "full-problem"], "none")):
        if not members:
            continue
        members = sorted(members, key=lambda r: r["N"])
        n = np.array([r["N"] for r in members], dtype=float)
        ipopt = np.array([r["ipopt"].wall for r in members])
        reduced = np.array([r["reduced"].wall for r in members])
        fill = "none" if line == "none" else "full"
        # Labels once: open markers are explained by their own legend entry.
        own = line != "none"
        ax.plot(n, ipopt, linestyle=line, marker="o", color="C0", fillstyle=fill,
                label="full 2N-state problem, CasADi + IPOPT" if own else None)
        ax.plot(n, reduced, linestyle=line, marker="s", color="C1", fillstyle=fill,
                label="reduced QP, Clarabel, end-to-end" if own else None)
        closed = [(x, r["closed"].wall) for x, r in zip(n, members, strict=True) if r["closed"]]
        if closed:
            cx, cy = zip(*closed, strict=True)
            ax.plot(cx, cy, linestyle=line, marker="^", color="C2", fillstyle=fill,
                    label="closed form" if own else None)
        if not own:
            ax.plot([], [], linestyle="none", marker="o", color="grey", fillstyle="none",
                    label="open markers: scenario files")
        bx.plot(n, ipopt / reduced, linestyle=line, marker="o", color="C3", fillstyle=fill,
                label="generated family" if own else "scenario files")
    _log_axes(ax, "agents N", "time (s)", "The full problem against the reduced QP")
    ax.legend(fontsize=8)
    _log_axes(bx, "agents N", "speed-up (IPOPT time / reduced QP time)",
              "Speed-up of the reduction")
    bx.legend(fontsize=8)
    return _figure_png(fig)


# ---------------------------------------------------------------------------
# Document model: rendered to Markdown and to HTML


@dataclass
class _Doc:
    blocks: list[tuple[str, Any]]

    def h(self, level: int, text: str) -> None:
        self.blocks.append(("h", (level, text)))

    def p(self, text: str) -> None:
        self.blocks.append(("p", text))

    def items(self, lines: Sequence[str]) -> None:
        self.blocks.append(("ul", list(lines)))

    def table(self, header: Sequence[str], rows: Sequence[Sequence[str]]) -> None:
        self.blocks.append(("table", (list(header), [list(r) for r in rows])))

    def figure(self, name: str, alt: str, png: bytes) -> None:
        self.blocks.append(("img", (name, alt, png)))

    def markdown(self) -> str:
        out = []
        for kind, data in self.blocks:
            if kind == "h":
                out.append("#" * data[0] + " " + data[1])
            elif kind == "p":
                out.append(data)
            elif kind == "ul":
                out.append("\n".join(f"- {line}" for line in data))
            elif kind == "table":
                header, rows = data
                lines = ["| " + " | ".join(header) + " |",
                         "|" + "|".join("---" if i == 0 else "---:" for i in range(len(header)))
                         + "|"]
                lines += ["| " + " | ".join(r) + " |" for r in rows]
                out.append("\n".join(lines))
            elif kind == "img":
                out.append(f"![{data[1]}](figures/{data[0]})")
        return "\n\n".join(out) + "\n"

    def html(self, title: str) -> str:
        def inline(text: str) -> str:
            # The Markdown text uses `code` and **bold** only.
            parts = html.escape(text).split("`")
            text = "".join(f"<code>{p}</code>" if i % 2 else p for i, p in enumerate(parts))
            parts = text.split("**")
            return "".join(f"<b>{p}</b>" if i % 2 else p for i, p in enumerate(parts))

        body = []
        for kind, data in self.blocks:
            if kind == "h":
                body.append(f"<h{data[0]}>{inline(data[1])}</h{data[0]}>")
            elif kind == "p":
                body.append(f"<p>{inline(data)}</p>")
            elif kind == "ul":
                body.append("<ul>" + "".join(f"<li>{inline(x)}</li>" for x in data) + "</ul>")
            elif kind == "table":
                header, rows = data
                head = "".join(f"<th>{inline(x)}</th>" for x in header)
                cells = "".join("<tr>" + "".join(f"<td>{inline(x)}</td>" for x in r) + "</tr>"
                                for r in rows)
                body.append(f"<table><thead><tr>{head}</tr></thead><tbody>{cells}</tbody>"
                            "</table>")
            elif kind == "img":
                data64 = base64.b64encode(data[2]).decode("ascii")
                body.append(f'<figure><img alt="{html.escape(data[1])}" '
                            f'src="data:image/png;base64,{data64}"><figcaption>'
                            f"{inline(data[1])}</figcaption></figure>")
        style = ("body{font-family:sans-serif;max-width:1150px;margin:2em auto;padding:0 1em;"
                 "line-height:1.4}table{border-collapse:collapse;margin:1em 0;font-size:90%}"
                 "th,td{border:1px solid #ccc;padding:3px 8px;text-align:right}"
                 "th:first-child,td:first-child{text-align:left}th{background:#f3f3f3}"
                 "img{max-width:100%}code{background:#f3f3f3;padding:0 3px}")
        return (f"<!DOCTYPE html>\n<html><head><meta charset='utf-8'><title>"
                f"{html.escape(title)}</title><style>{style}</style></head><body>\n"
                + "\n".join(body) + "\n</body></html>\n")


# ---------------------------------------------------------------------------
# The report


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _version(name: str) -> str:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return "not installed"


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


def _default_settings(solver: str) -> str:
    """What "default" means for each solver, read from the backends themselves."""
    from ..solvers import clarabel_backend, osqp_backend

    def show(d: dict[str, Any]) -> str:
        d = {k: v for k, v in d.items() if k != "verbose"}
        return ", ".join(f"`{k}={v!r}`" for k, v in d.items()) or "the solver's own defaults"

    if solver in ("clarabel", "cvxpy/CLARABEL"):
        return show(clarabel_backend.DEFAULTS)
    if solver in ("osqp", "cvxpy/OSQP"):
        return "formqp's: " + show(osqp_backend.DEFAULTS)
    if solver == "ipopt":
        return "formqp.baseline's: `tol=1e-10`"
    if solver == "closed-form":
        return "analytic: no settings"
    return "cvxpy's / the solver's own defaults"


def _method(row: dict[str, Any]) -> str:
    return "ipopt" if row["method"] == "ipopt" else f"{row['method']} / {row['solver']}"


def _obstacles_section(doc: _Doc, rows: Sequence[dict[str, Any]]) -> None:
    """The table of :mod:`formqp.obstacle_compare`'s rows, and their failures."""
    from .obstacle_compare import OSQP_EXACT_SETTINGS

    limit = max(r["time_limit"] for r in rows)
    osqp = ", ".join(f"`{k}={v!r}`" for k, v in OSQP_EXACT_SETTINGS.items())
    doc.h(2, "Obstacles, regions and corridors")
    doc.p("Scenarios with Region, Corridor or Obstacle constraints are not one QP: formqp "
          "solves them by sequential convex programming. Each is planned in the **exact** "
          "mode on every QP backend (OSQP with " + osqp + "), in the **conservative** mode "
          "(the disc round the formation kept clear of every obstacle, one QP), and by "
          "CasADi + IPOPT on the same non-convex problem "
          "(`formqp.nonconvex_baseline.solve_nonconvex`, started from the unconstrained "
          "optimum; a corridor's switch nodes are the exact plan's). One run each, no "
          "repeats. Time is the wall time of the whole plan (every convex step, assembly "
          "and the dense check) or of IPOPT (model building and solve); the limit is "
          f"{limit:g} s per plan, passed natively to every convex step and to IPOPT, and a "
          "failure is charged the limit. Steps: convex steps (QPs) for formqp, iterations "
          "for IPOPT. Saved = 1 − exact / conservative cost. Rows: `obstacles.csv`.")
    table, fails = [], []
    for r in rows:
        ok = r["success"]
        if r["method"] == "exact":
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


def write_report(out: Path, rows: Sequence[dict[str, Any]], *, specs: Sequence[str],
                 repeats: int, time_limit: float, quick: bool,
                 left_out: Sequence[tuple[str, str]], elapsed: float, command: str,
                 obstacles: Sequence[dict[str, Any]] = ()) -> None:
    """Write ``report.md``, ``report.html`` and ``figures/*.png`` to ``out``; with
    ``obstacles`` (rows of :data:`formqp.obstacle_compare.OBSTACLE_COLUMNS`) also the
    section "Obstacles, regions and corridors"."""
    import matplotlib

    matplotlib.use("Agg")
    outs = outcomes(rows)
    tiers = [t for t in TIER_TOLERANCE if any(o.tier == t for o in outs)]
    solvers = [s for s in specs if any(o.solver == s for o in outs)]
    figures = out / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    doc = _Doc([])
    doc.h(1, "formqp solver comparison")
    cases = sorted({(o.family, o.scenario) for o in outs})
    size = {o.scenario: (o.N, o.K) for o in outs}
    doc.table(["", ""], [
        ["Date", datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")],
        ["Command", f"`{command}`"],
        ["CPU", _cpu()], ["Cores", str(os.cpu_count())],
        ["OS", platform.platform()], ["Python", platform.python_version()],
        ["Cases", f"{len(cases)} ({', '.join(sorted({f for f, _ in cases}))})"],
        ["Rows", f"{len(rows)} (case × solver × tier × repeat)"],
        ["Repeats", str(repeats)], ["Time limit", f"{time_limit:g} s per solve"],
        ["Run time", f"{elapsed:.0f} s" + (" (--quick)" if quick else "")]])
    doc.p("Package versions: " + ", ".join(f"{p} {_version(p)}" for p in _PACKAGES) + ".")

    doc.h(2, "Settings")
    doc.p("Each tier's settings, in each solver's own names (the single table "
          "`formqp.compare.SOLVER_SETTINGS`). The time limit is passed through the named "
          "native setting. A solve succeeds when formqp's status is optimal **and** formqp's "
          "own residuals, recomputed from the QP and the solution vector, are within the "
          f"tier's tolerance: default {TIER_TOLERANCE['default']:g} (formqp's own check), "
          f"high {TIER_TOLERANCE['high']:g}.")
    settings_rows = []
    for s in solvers:
        entry = SOLVER_SETTINGS.get(s, {})
        high = entry.get("high", {})
        settings_rows.append([s, _default_settings(s),
                              ", ".join(f"`{k}={v!r}`" for k, v in high.items())
                              or ("as default" if s != "closed-form" else "—"),
                              f"`{entry['time_limit']}`" if "time_limit" in entry else "—"])
    doc.table(["solver", "default tier", "high tier", "time limit setting"], settings_rows)
    doc.p("Residuals (all relative): primal = largest row or cone violation / max(1, |data|∞); "
          "dual = |Pz + q + Jᵀy|∞ / max(1, |Pz + q|∞) and gap = Σ y·|slack| / max(1, |J|), "
          "with y least-squares multipliers (sign-constrained) of the constraints active at "
          "the solution (`formqp.compare.optimality_residuals`): the solver's own multipliers "
          "are not used. For solvers without cones (OSQP) the residuals are those of "
          "the problem they solve, with each cone replaced by its inscribed 64-gon; what that "
          "costs shows in the cost error. The reference cost is the closed form when it "
          "satisfies every constraint, else a Clarabel solve at 1e-10.")

    doc.h(2, "Known limitations")
    doc.items([
        "Cold starts: one untimed solve per solver precedes the measurements, so imports and "
        "first-call set-up are not charged; every measured solve still builds its solver "
        "from scratch (no warm start, no reuse of a factorisation between repeats).",
        "Time is wall-clock on a shared machine, median of the repeats; solver time is the "
        "backend's setup + solve (for cvxpy: model building and compilation + solve); "
        "end-to-end adds formation, QP assembly and recovery of the agent paths.",
        "Native time limits bound the solve phase only; cvxpy's compilation and the setup "
        "of OSQP are not interrupted. A solve that ran over is still a failure charged the "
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
    ] + [f"cvxpy/{name} is installed but formqp's cvxpy backend does not offer it, so it "
         "is not compared." for name in _cvxpy_left_out()]
      + [f"Left out: `{name}`: {why}." for name, why in left_out])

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
        doc.h(3, _TIER_TITLE.get(tier, tier))
        table = summary_table(outs, tier, solvers)
        doc.table(["solver", "cases", "success", "time (ratio)", "time SGM (ms)",
                   "primal res. (ratio)", "dual res. (ratio)", "gap (ratio)",
                   "max cost error (successes)"],
                  [[r.solver + (" †" if r.partial else ""), str(r.cases),
                    f"{100 * r.success_rate:.0f} %", _fmt(r.time_ratio), _ms(r.time_sgm),
                    _fmt(r.primal_ratio), _fmt(r.dual_ratio), _fmt(r.gap_ratio),
                    _fmt(r.max_cost_error, 2)] for r in table])
    png = _plot_profiles(outs, tiers, solvers)
    (figures / "performance_profile.png").write_bytes(png)
    doc.figure("performance_profile.png",
               "Performance profiles of the QP backends (charged time, failures never reach 1)",
               png)

    doc.h(2, "Every case")
    doc.p("Solver time (setup + solve) in ms of each case, default and high tier "
          "(`default / high`); ✗ marks a failure, with its reason listed below.")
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
        png = _plot_scaling(outs, family, axis, tiers, solvers, time_limit)
        name = f"scaling_{axis}.png"
        (figures / name).write_bytes(png)
        doc.figure(name, f"{title}: solver time per backend", png)

    full_rows = _full_problem_rows(outs)
    if full_rows:
        doc.h(2, "The full problem")
        doc.p("The reduced QP (Clarabel, default tier, end-to-end: formation, assembly, solve "
              "and recovery) against the unreduced problem with 2N agent states per node and "
              "2N − 3 rigidity equalities solved by CasADi + IPOPT (`formqp.baseline`). Cost "
              "gap = (J_reduced − J_full) / J_reduced: positive and O(h²), because the full "
              "problem's agents move on chords.")
        full_table = []
        for r in full_rows:
            red, ip, cf = r["reduced"], r["ipopt"], r["closed"]
            gap = (red.cost - ip.cost) / red.cost if red.cost else math.nan
            full_table.append([r["scenario"], str(r["N"]), str(r["K"]), _fmt(red.cost, 8),
                          _fmt(cf.cost, 8) if cf else "—", _fmt(ip.cost, 8), _fmt(gap, 3),
                          _fmt(ip.distance_error, 2), _ms(red.wall), _ms(ip.wall),
                          _fmt(ip.wall / red.wall, 3) if red.success and ip.success else
                          "✗ " + (ip.failure or red.failure)])
        doc.table(["case", "N", "K", "J reduced", "J closed form", "J full (IPOPT)",
                   "cost gap", "IPOPT distance error", "reduced (ms)", "IPOPT (ms)",
                   "speed-up"], full_table)
        png = _plot_full(full_rows)
        (figures / "full_problem.png").write_bytes(png)
        doc.figure("full_problem.png", "The full problem: time and speed-up against N", png)

    if obstacles:
        _obstacles_section(doc, obstacles)

    (out / "report.md").write_text(doc.markdown())
    (out / "report.html").write_text(doc.html("formqp solver comparison"))
