"""The comparison report's figures, each returned as PNG bytes."""

from __future__ import annotations

import io
import math
from collections.abc import Collection, Sequence
from typing import Any

import numpy as np

from .config import TIER_TITLE
from .methods import REFERENCE_BACKEND
from .stats import Outcome, performance_profile

__all__ = ["plot_full", "plot_global_profile", "plot_profiles", "plot_scaling"]


def _figure_png(fig: Any) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    return buf.getvalue()


def _styles(solvers: Sequence[str]) -> dict[str, dict[str, Any]]:
    markers = "osD^vP*X<>"
    colours = [f"C{i}" for i in range(10)]
    return {s: {"color": colours[i % 10], "marker": markers[i % len(markers)]}
            for i, s in enumerate(solvers)}



def plot_profiles(outs: Sequence[Outcome], tiers: Sequence[str], solvers: Sequence[str],
                  partial: Collection[str] = ()) -> bytes:
    """Performance profiles of the full-coverage methods, one panel per tier."""
    import matplotlib.pyplot as plt

    full = [s for s in solvers if s not in partial]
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
                  f"Performance profile: {TIER_TITLE.get(tier, tier)}", log_y=False)
        ax.set_ylim(-0.02, 1.02)
        if curves:
            ax.legend(fontsize=8, loc="lower right")
        else:  # only methods that apply to some cases (closed form, IPOPT) were run
            ax.text(0.5, 0.5, "no method that takes every case was run", ha="center",
                    va="center", transform=ax.transAxes)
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


def plot_scaling(outs: Sequence[Outcome], family: str, axis: str, tiers: Sequence[str],
                 solvers: Sequence[str], time_limit: float) -> bytes:
    """Solver time against ``axis`` (K or N) in a generated family, one panel per tier."""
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
            if s == REFERENCE_BACKEND:
                wall = np.array([p[1].wall if p[1].success else np.nan for p in pts])
                ax.plot(x, wall, ":", color=style[s]["color"],
                        label=f"{s} end-to-end (assembly + solve + recovery)")
        ax.axhline(time_limit, color="grey", linestyle="--", linewidth=1)
        _log_axes(ax, {"K": "time intervals K", "N": "agents N"}[axis],
                  "solver time, setup + solve (s)", f"{TIER_TITLE.get(tier, tier)}")
    from matplotlib.lines import Line2D

    handles, labels = axes[0][0].get_legend_handles_labels()
    handles += [Line2D([], [], color="grey", linestyle="--"),
                Line2D([], [], color="grey", marker="x", linestyle="none", markeredgewidth=2)]
    labels += [f"time limit ({time_limit:g} s)", "failure, charged the time limit"]
    fig.legend(handles, labels, loc="lower center", ncol=4, fontsize=8,
               bbox_to_anchor=(0.5, -0.07 - 0.05 * math.ceil(len(labels) / 4)))
    return _figure_png(fig)



def plot_full(rows: list[dict[str, Any]]) -> bytes:
    """Time of the full problem and of the reduced QP against N, and the speed-up."""
    import matplotlib.pyplot as plt

    # Constrained layout: the right panel's y label must not run into the left panel.
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.6), layout="constrained")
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
    # Below the axes: inside, every corner holds some line or marker.
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.15), ncols=2)
    _log_axes(bx, "agents N", "speed-up (IPOPT / reduced QP)", "Speed-up of the reduction")
    bx.legend(fontsize=8, loc="upper left")
    return _figure_png(fig)



def plot_global_profile(rows: Sequence[dict[str, Any]], near: float) -> bytes:
    """Success against time on the global benchmark's feasible cases: per method, the
    fraction of cases it solved to within ``near`` (relative) of the best known cost
    in at most the time on the x axis."""
    import matplotlib.pyplot as plt

    feasible = sorted({r["case"] for r in rows if r["feasible"]})
    methods = list(dict.fromkeys(r["method"] for r in rows))
    style = _styles(methods)
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    times = [r["wall_time"] for r in rows if r["feasible"] and r["near_best"]]
    lo = min(times, default=1e-2) / 1.5
    hi = max([r["wall_time"] for r in rows] + [lo * 10]) * 1.5
    # Dashes of their own: equal curves (often at 0 or 1) must not hide each other.
    dashes = ["-", "--", "-.", ":", (0, (6, 2, 1, 2, 1, 2))]
    for k, m in enumerate(methods):
        t = np.sort([r["wall_time"] for r in rows
                     if r["method"] == m and r["feasible"] and r["near_best"]])
        frac = np.arange(1, t.size + 1) / max(len(feasible), 1)
        x = np.concatenate([[lo], t, [hi]])
        y = np.concatenate([[0.0], frac, [frac[-1] if frac.size else 0.0]])
        ax.step(x, y, where="post", label=f"{m} ({t.size}/{len(feasible)})",
                color=style[m]["color"], linestyle=dashes[k % len(dashes)], linewidth=1.8)
    _log_axes(ax, "wall time (s)",
              f"fraction of feasible cases within {100 * near:g} % of best known",
              f"Global benchmark: success against time ({len(feasible)} feasible cases)",
              log_y=False)
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    # Plain seconds at 1, 2, 5 × 10^k: a range of a decade or two has few powers of ten.
    ax.xaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
    ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlim(lo, hi)
    ax.legend(fontsize=8, loc="upper left", title="method (solved)", title_fontsize=8)
    return _figure_png(fig)
