"""Formations that scale: a 5 × 5 drone grid through a 2 m window, formqp next to IPOPT.

The grid (1 m spacing, 4 m wide) flies 10 m across a room whose middle is a wall with a
2 m window. Rigid it cannot pass: formqp reports "no route". As a similarity with
``scale=(0.4, 1)`` it may shrink to 1.6 m, pass and spread out again. Measured side by
side in one run:

- rigid: the error and its time;
- formqp, ``transform="similarity"``: cost, time, convex steps, the dense checks
  (obstacles as exact segment-to-polygon distances, distances >= 0.4 × start);
- IPOPT on the non-convex similarity formulation (``|z| >= lo`` in free heading
  slices, a free separating line per agent, interval and wall piece), from formqp's
  initial path (the shrunk rigid plan) and from formqp's answer (a local-optimality
  check); the best IPOPT start's cost is the reference;
- the unconstrained similarity closed form (a lower bound).

    python scripts/bench_nonrigid.py              # K = 40
    python scripts/bench_nonrigid.py --steps 60 --repeat 3
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import formqp
from formqp.bench.baselines.deformable_ipopt import solve_deformable_ipopt
from formqp.model.transform import make_deformable_formation, unconstrained_cost
from formqp.obstacles.deformable import obstacle_violation

LO = 0.4


def case() -> tuple[np.ndarray, np.ndarray, list]:
    xs = np.arange(5) - 2.0
    grid = np.array([(x, y) for y in xs for x in xs])
    room = formqp.Region([[-8, -9], [8, -9], [8, 9], [-8, 9]])
    walls = [formqp.Obstacle([[-8, -0.1], [-1, -0.1], [-1, 0.1], [-8, 0.1]]),
             formqp.Obstacle([[1, -0.1], [8, -0.1], [8, 0.1], [1, 0.1]])]
    return grid + [0, -5], grid + [0, 5], [room, *walls]


def _timed(fn, repeat: int):
    best, out = float("inf"), None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return out, best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=40)
    parser.add_argument("--duration", type=float, default=10.0)
    parser.add_argument("--repeat", type=int, default=1, help="best of R timings (formqp)")
    args = parser.parse_args()
    start, goal, cons = case()
    K, T = args.steps, args.duration
    obstacles = [c for c in cons if isinstance(c, formqp.Obstacle)]

    t = time.perf_counter()
    try:
        formqp.plan(start, goal, duration=T, steps=K, constraints=cons)
        rigid = "a plan (unexpected)"
    except formqp.InfeasibleError as exc:
        rigid = f"InfeasibleError: {str(exc)[:60]}..."
    rigid_time = time.perf_counter() - t
    print(f"rigid                {rigid}  ({rigid_time:.2f} s)")

    plan, ours = _timed(lambda: formqp.plan(start, goal, duration=T, steps=K,
                                            constraints=cons, transform="similarity",
                                            scale=(LO, 1.0), solver="clarabel"), args.repeat)
    assert plan is not None
    scp = plan.scp
    worst = max(obstacle_violation(c, plan.positions, plan.times) for c in obstacles)
    print(f"formqp similarity    cost {plan.cost:.6f}  time {ours:.3f} s  ({scp.iterations} "
          f"convex steps, QPs {scp.qp_time:.3f} s, initial path {scp.initial_time:.3f} s "
          f"from the {scp.initial}, converged {scp.converged})")
    print(f"  checks             max violation {plan.max_violation:.2e}, obstacle "
          f"{worst:.2e}, min distance {plan.min_distance:.4f} m, ratio "
          f"{plan.min_distance_ratio:.4f} (>= {LO}), scale {plan.scale.min():.4f}–"
          f"{plan.scale.max():.4f}")

    f = make_deformable_formation(start, goal, transform="similarity", scale=(LO, 1.0))
    free = unconstrained_cost(f, T)
    # IPOPT's first start: formqp's own initial path (the shrunk rigid plan), rebuilt.
    shrunk = formqp.plan(f.start_centroid + LO * f.offsets, f.goal_centroid + LO * f.offsets,
                         duration=T, steps=K, constraints=cons)
    guess = shrunk.positions.copy()
    guess[0], guess[-1] = start, goal
    runs = {}
    for name, init in (("from the shrunk rigid plan", guess),
                       ("from formqp's answer", plan.positions)):
        sol = solve_deformable_ipopt(start, goal, duration=T, steps=K,
                                     transform="similarity", scale=(LO, 1.0),
                                     obstacles=obstacles, initial=init)
        runs[name] = sol
        print(f"IPOPT {name:<27} cost {sol.cost:.6f}  time {sol.setup_time + sol.solve_time:.2f} s"
              f" (setup {sol.setup_time:.2f}, solve {sol.solve_time:.2f}, {sol.iterations} "
              f"iterations, {sol.status})")
    ok = [s for s in runs.values() if s.success]
    if ok:
        best = min(ok, key=lambda s: s.cost)
        first = runs["from the shrunk rigid plan"]
        one = first.setup_time + first.solve_time
        print(f"ratio                formqp / best IPOPT cost {plan.cost / best.cost:.6f} "
              f"({100 * (plan.cost / best.cost - 1):+.4f} %); time formqp / one IPOPT start "
              f"{ours / one:.3f}")
    print(f"closed form          {free:.6f} (no walls, no scale bound: a lower bound)")


if __name__ == "__main__":
    main()
