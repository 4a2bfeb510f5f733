"""Obstacles benchmark: formqp's exact mode (sequential convex programming) per backend
next to CasADi/IPOPT on the same non-convex problem.

For the door case (``scenarios/door_pipe.toml``, by default at K = 100) it prints,
per backend, the convex steps (in all, and up to the first plan that meets the
constraints, before the line-pattern search), whether they converged, the cost, the time spent in
the QPs and the wall time of the whole plan, and their ratios to IPOPT; then, for
every obstacle scenario at its own K, the exact and conservative costs next to
IPOPT's. The runs are those of the report's section "Obstacles, regions and
corridors" (:mod:`formqp.bench.obstacle_compare`).

    python scripts/bench_obstacles.py
    python scripts/bench_obstacles.py --steps 50 --backends clarabel osqp \\
        --osqp-settings max_iter=1000000 eps_abs=1e-6 eps_rel=1e-6
"""

from __future__ import annotations

import argparse
from pathlib import Path

from formqp.bench.obstacle_compare import (
    OBSTACLE_TIME_LIMIT,
    OSQP_EXACT_SETTINGS,
    compare_scenario,
    run_ipopt,
    run_plan,
)
from formqp.io.scenario import load_scenario

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"
CASES = ("door_pipe", "table_corridor_bend", "between_obstacles")


def _settings(items: list[str]) -> dict[str, object]:
    out: dict[str, object] = {}
    for item in items:
        key, _, value = item.partition("=")
        out[key] = float(value) if any(c in value for c in ".e") else int(value)
    return out


def door(steps: int, backends: list[str], osqp_settings: dict[str, object]) -> None:
    s = load_scenario(SCENARIOS / "door_pipe.toml")
    # The first call imports the backends and compiles nothing: keep it out of the timing.
    run_plan(s, 4, "clarabel", "exact")
    r, t_ipopt = run_ipopt(s, steps, None)
    print(f"door_pipe at K = {steps}: IPOPT {r.status}, cost {r.cost:.6f}, "
          f"{r.iterations} iterations, {t_ipopt:.3f} s")
    print(f"{'backend':<10}{'steps':>6}{'first':>6}{'conv.':>7}{'cost':>12}{'cost/IPOPT':>12}"
          f"{'QP time s':>11}{'total s':>9}{'total/IPOPT':>13}")
    for name in backends:
        p, wall, status, note = run_plan(s, steps, name, "exact",
                                         osqp_settings if name == "osqp" else {})
        if p is None or p.scp is None:
            print(f"{name:<10}{status}: {note[:90]}...")
            continue
        info = p.scp
        print(f"{name:<10}{info.iterations:>6}{info.first_plan_steps:>6}"
              f"{info.converged!s:>7}{p.cost:>12.6f}"
              f"{p.cost / r.cost:>12.5f}{info.qp_time:>11.3f}{wall:>9.3f}"
              f"{wall / t_ipopt:>13.2f}")


def library() -> None:
    print()
    print(f"{'scenario':<22}{'K':>4}{'exact':>12}{'steps':>6}{'time s':>8}{'IPOPT':>12}"
          f"{'time s':>8}{'exact/IPOPT':>13}{'conservative':>14}{'saved':>8}")
    for name in CASES:
        s = load_scenario(SCENARIOS / f"{name}.toml")
        rows = compare_scenario(s, s.steps, ["clarabel"], ipopt=True,
                                time_limit=OBSTACLE_TIME_LIMIT)
        p, q, r = (next(x for x in rows if x["method"] == m)
                   for m in ("exact", "conservative", "ipopt"))
        cons = "infeasible" if q["status"] == "infeasible" else f"{q['cost']:.6f}"
        saved = "-" if q["status"] == "infeasible" else f"{100 * p['saving_vs_conservative']:.1f}%"
        print(f"{name:<22}{s.steps:>4}{p['cost']:>12.6f}{p['iterations']:>6}"
              f"{p['wall_time']:>8.3f}{r['cost']:>12.6f}{r['wall_time']:>8.3f}"
              f"{p['cost_ratio_ipopt']:>13.6f}{cons:>14}{saved:>8}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100, help="K for the door case")
    parser.add_argument("--backends", nargs="+", default=["clarabel", "osqp"])
    # OSQP needs far more than its usual iterations on these steps (see docs/benchmarks.md).
    parser.add_argument("--osqp-settings", nargs="*",
                        default=[f"{k}={v}" for k, v in OSQP_EXACT_SETTINGS.items()],
                        help="OSQP settings for the door case, as name=value")
    args = parser.parse_args()
    door(args.steps, args.backends, _settings(args.osqp_settings))
    library()


if __name__ == "__main__":
    main()
