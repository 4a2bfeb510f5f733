"""Benchmark of the core planner, measured side by side in one run.

    python scripts/bench_core.py [--repeats R] [--quick]

1. Native Clarabel plan (build + solve + recovery + checks) against the cvxpy
   backend on the same problem with the same solver, K = 100 and 1000, with a
   few active constraints.
2. Flat in N: the QP part (assembly + solve) at N = 10 000 against N = 2
   (K = 1000); the whole plan at N = 10 000, K = 1000, and its time per N·K.
3. Reduced QP against the full 2N-state problem by CasADi/IPOPT, K = 200.

Each timing is the median of R runs; runs of the things compared are
interleaved so that machine noise hits both alike.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import numpy as np

import formqp
from formqp.bench.baselines.full_problem import solve_full
from formqp.model.problem import reduced_problem
from formqp.qp.assembly import assemble
from formqp.solvers import get_solver


def motion(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    start = rng.normal(size=(n, 2)) * 2.0
    start -= start.mean(axis=0)
    angle = 1.2
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    goal = (start - start.mean(0)) @ rot.T + start.mean(0) + [6.0, 2.0]
    return start, goal


CONSTRAINTS = (
    formqp.CentroidSpeed(5.0, end=0.5),
    formqp.TurnRate(1.0, start=0.5),
    formqp.CentroidBox(lower=(-10.0, -1.0), upper=(10.0, 3.0)),
    formqp.Waypoint(0.3, centroid=(1.0, 0.6)),
)


def full_plan(start, goal, steps, solver="clarabel", settings=None, constraints=CONSTRAINTS):
    plan = formqp.plan(start, goal, 1.0, steps, solver=solver, constraints=constraints,
                       settings=settings)
    # Recovery and checks are part of the job: touch them.
    _ = plan.positions, plan.distance_error, plan.goal_error
    return plan


def timed(fn: Callable[[], object]) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def side_by_side(fns: dict[str, Callable[[], object]], repeats: int) -> dict[str, float]:
    for fn in fns.values():  # warm up imports and caches
        fn()
    samples: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(repeats):
        for key, fn in fns.items():
            samples[key].append(timed(fn))
    return {k: statistics.median(v) for k, v in samples.items()}


def bench_cvxpy(repeats: int) -> None:
    print("\n## native Clarabel vs the cvxpy backend (same problem, same solver)\n")
    print("| K | native plan [ms] | cvxpy plan [ms] | ratio | costs agree |")
    print("|---|---|---|---|---|")
    start, goal = motion(4)
    for steps in (100, 1000):
        native = full_plan(start, goal, steps)
        model = full_plan(start, goal, steps, "cvxpy", {"solver": "CLARABEL"})
        assert native.cost > formqp.closed_form(start, goal, 1.0, steps).cost * 1.001
        t = side_by_side({
            "native": lambda s=steps: full_plan(start, goal, s),
            "cvxpy": lambda s=steps: full_plan(start, goal, s, "cvxpy", {"solver": "CLARABEL"}),
        }, repeats)
        agree = abs(native.cost - model.cost) <= 1e-7 * native.cost
        print(f"| {steps} | {1e3 * t['native']:.2f} | {1e3 * t['cvxpy']:.1f} | "
              f"{t['cvxpy'] / t['native']:.1f}x | {agree} |")


def qp_part(start, goal, steps):
    problem = reduced_problem(formqp.make_formation(start, goal), 1.0, steps, 0, CONSTRAINTS)
    return get_solver("clarabel")(assemble(problem))


def bench_agents(repeats: int, big: int) -> None:
    print(f"\n## flat in N (K = 1000, Clarabel, {len(CONSTRAINTS)} constraints)\n")
    small, large = motion(2), motion(big)
    # Only the formation geometry differs; build it outside the timed QP part.
    t = side_by_side({"N=2": lambda: qp_part(*small, 1000),
                      f"N={big}": lambda: qp_part(*large, 1000)}, repeats)
    print(f"QP part (assembly + solve): N=2 {1e3 * t['N=2']:.1f} ms, N={big} "
          f"{1e3 * t[f'N={big}']:.1f} ms, ratio {t[f'N={big}'] / t['N=2']:.2f}")
    print("\nwhole plan (formation + QP + recovery of all positions + distance and goal checks):\n")
    print("| N | K | time [ms] | ns per agent-node |")
    print("|---|---|---|---|")
    for n in (big // 10, big // 3, big):
        for steps in (250, 500, 1000):
            s, g = motion(n)
            sec = side_by_side({"plan": lambda s=s, g=g, k=steps: full_plan(s, g, k)},
                               max(1, repeats // 2))["plan"]
            print(f"| {n} | {steps} | {1e3 * sec:.0f} | {1e9 * sec / (n * (steps + 1)):.1f} |")


def bench_full(repeats: int, sizes: tuple[int, ...]) -> None:
    print("\n## reduced QP vs the full 2N-state problem (IPOPT), K = 200, no constraints\n")
    print("| N | reduced plan [ms] | full IPOPT [ms] | ratio | cost gap (reduced − full) |")
    print("|---|---|---|---|---|")
    for n in sizes:
        start, goal = motion(n, seed=n)
        reduced = full_plan(start, goal, 200, constraints=())
        full = solve_full(start, goal, 1.0, 200)
        t = side_by_side({
            "reduced": lambda s=start, g=goal: full_plan(s, g, 200, constraints=()),
            "full": lambda s=start, g=goal: solve_full(s, g, 1.0, 200),
        }, repeats if n <= 30 else 1)
        print(f"| {n} | {1e3 * t['reduced']:.2f} | {1e3 * t['full']:.0f} | "
              f"{t['full'] / t['reduced']:.0f}x | {reduced.cost - full.cost:.2e} "
              f"({full.status}) |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--quick", action="store_true", help="small sizes, for a smoke run")
    args = parser.parse_args()
    print(f"formqp {formqp.__version__}; median of {args.repeats} interleaved runs")
    bench_cvxpy(args.repeats)
    bench_agents(args.repeats, 1000 if args.quick else 10_000)
    bench_full(args.repeats, (2, 4, 10) if args.quick else (2, 4, 10, 30, 100))


if __name__ == "__main__":
    main()
