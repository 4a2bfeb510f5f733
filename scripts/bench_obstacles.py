"""Obstacles benchmark: formqp's exact mode (sequential convex programming) per backend
next to CasADi/IPOPT on the same non-convex problem.

For the door case (``scenarios/door_pipe.toml``, by default at K = 100) it prints,
per backend, the convex steps, whether they converged, the cost, the time spent in
the QPs and the wall time of the whole plan, and their ratios to IPOPT; then, for
every obstacle scenario at its own K, the exact and conservative costs next to
IPOPT's.

    python scripts/bench_obstacles.py
    python scripts/bench_obstacles.py --steps 50 --backends clarabel osqp \\
        --osqp-settings max_iter=1000000 eps_abs=1e-6 eps_rel=1e-6
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import formqp
from formqp.nonconvex_baseline import solve_nonconvex
from formqp.scenario import Scenario, load_scenario

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"
CASES = ("door_pipe", "table_corridor_bend", "between_obstacles")


def _settings(items: list[str]) -> dict[str, object]:
    out: dict[str, object] = {}
    for item in items:
        key, _, value = item.partition("=")
        out[key] = float(value) if any(c in value for c in ".e") else int(value)
    return out


def _plan(s: Scenario, steps: int, solver: str, mode: str,
          settings: dict[str, object]) -> tuple[formqp.Plan | None, float, str]:
    began = time.perf_counter()
    try:
        p = formqp.plan(s.start, s.goal, duration=s.duration, steps=steps, solver=solver,
                        constraints=s.constraints, body=s.body, mode=mode, settings=settings)
    except formqp.InfeasibleError as exc:
        return None, time.perf_counter() - began, f"infeasible: {str(exc)[:60]}..."
    except formqp.SolverError as exc:
        return None, time.perf_counter() - began, f"failed: {str(exc)[:90]}..."
    return p, time.perf_counter() - began, ""


def _ipopt(s: Scenario, steps: int, switch_nodes: object) -> tuple[object, float]:
    began = time.perf_counter()
    r = solve_nonconvex(s.start, s.goal, duration=s.duration, steps=steps,
                        constraints=s.constraints, body=s.body,
                        switch_nodes=switch_nodes or None)  # type: ignore[arg-type]
    return r, time.perf_counter() - began


def door(steps: int, backends: list[str], osqp_settings: dict[str, object]) -> None:
    s = load_scenario(SCENARIOS / "door_pipe.toml")
    # The first call imports the backends and compiles nothing: keep it out of the timing.
    formqp.plan(s.start, s.goal, duration=s.duration, steps=4)
    r, t_ipopt = _ipopt(s, steps, None)
    print(f"door_pipe at K = {steps}: IPOPT {r.status}, cost {r.cost:.6f}, "
          f"{r.iterations} iterations, {t_ipopt:.3f} s")
    print(f"{'backend':<10}{'steps':>6}{'conv.':>7}{'cost':>12}{'cost/IPOPT':>12}"
          f"{'QP time s':>11}{'total s':>9}{'total/IPOPT':>13}")
    for name in backends:
        p, wall, note = _plan(s, steps, name, "exact",
                              osqp_settings if name == "osqp" else {})
        if p is None or p.scp is None:
            print(f"{name:<10}{note}")
            continue
        info = p.scp
        print(f"{name:<10}{info.iterations:>6}{info.converged!s:>7}{p.cost:>12.6f}"
              f"{p.cost / r.cost:>12.5f}{info.qp_time:>11.3f}{wall:>9.3f}"
              f"{wall / t_ipopt:>13.2f}")


def library() -> None:
    print()
    print(f"{'scenario':<22}{'K':>4}{'exact':>12}{'steps':>6}{'time s':>8}{'IPOPT':>12}"
          f"{'time s':>8}{'exact/IPOPT':>13}{'conservative':>14}{'saved':>8}")
    for name in CASES:
        s = load_scenario(SCENARIOS / f"{name}.toml")
        p, wall, _ = _plan(s, s.steps, "clarabel", "exact", {})
        assert p is not None and p.scp is not None
        r, t_ipopt = _ipopt(s, s.steps, p.scp.switch_nodes)
        q, _, _ = _plan(s, s.steps, "clarabel", "conservative", {})
        cons = "infeasible" if q is None else f"{q.cost:.6f}"
        saved = "-" if q is None else f"{100 * (1 - p.cost / q.cost):.1f}%"
        print(f"{name:<22}{s.steps:>4}{p.cost:>12.6f}{p.scp.iterations:>6}{wall:>8.3f}"
              f"{r.cost:>12.6f}{t_ipopt:>8.3f}{p.cost / r.cost:>13.6f}{cons:>14}{saved:>8}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100, help="K for the door case")
    parser.add_argument("--backends", nargs="+", default=["clarabel", "osqp"])
    # OSQP needs far more than its usual iterations on these steps (see the README).
    parser.add_argument("--osqp-settings", nargs="*", default=["max_iter=1000000"],
                        help="OSQP settings for the door case, as name=value")
    args = parser.parse_args()
    door(args.steps, args.backends, _settings(args.osqp_settings))
    library()


if __name__ == "__main__":
    main()
