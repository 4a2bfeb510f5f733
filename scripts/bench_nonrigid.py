"""Formations that scale and shear, formqp next to IPOPT, three cases (``--case``):

- ``window`` (default): a 5 × 5 drone grid (1 m spacing, 4 m wide) flies 10 m across a
  room through a 2 m window in a wall. Rigid it cannot pass ("no route"); as a
  similarity with ``scale=(0.4, 1)`` it may shrink to 1.6 m, pass and spread out again.
  Also the free per-agent problem (each agent free, pairwise distances >= 0.4 × start,
  the same walls) by IPOPT: what the family gives up.
- ``two-windows``: 100 drones (a 10 × 10 grid, 9 m wide) through two 4 m windows in two
  walls, 6 m apart sideways, as a similarity with ``scale=(0.3, 1)``.
- ``shear``: a 2 × 4 grid (2 m wide, 4 m deep... 1 m × 3 m between centres) through a
  channel slanted at atan(0.5) in a 3 m thick wall, heading kept within ±0.3 rad. A
  similarity would have to shrink to 0.79 (the grid turned by 0.3 rad still spans 1.48 m
  across the channel's 1.16 m), below ``lo = 0.85``; an affine map leans the columns
  (a shear) and passes with both singular values in ``(0.85, 1/0.85)``. (A line of
  drones would not do: its affine images are its similarities.)

Measured side by side in one run: formqp's cost, time, convex steps and dense checks
(obstacles as exact segment-to-polygon distances, distances >= lo × start), IPOPT on the
non-convex formulation of the same family (``|z| >= lo`` or ``σ_min >= lo`` in free
heading slices, a free separating line per agent, interval and obstacle piece) from
formqp's initial path and from formqp's answer, and the unconstrained closed form.

    python scripts/bench_nonrigid.py                        # window, K = 40
    python scripts/bench_nonrigid.py --case two-windows
    python scripts/bench_nonrigid.py --case shear
"""

from __future__ import annotations

import argparse
import time

import formqp
from formqp.bench.baselines.deformable_ipopt import solve_deformable_ipopt
from formqp.bench.baselines.free_ipopt import solve_free_ipopt
from formqp.bench.nonrigid_cases import NONRIGID_CASES, ipopt_starts
from formqp.model.transform import make_deformable_formation, unconstrained_cost
from formqp.obstacles.deformable import obstacle_violation


def _timed(fn, repeat: int):
    best, out = float("inf"), None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return out, best


def _attempt(label: str, fn) -> None:
    t = time.perf_counter()
    try:
        fn()
        out = "a plan (unexpected)"
    except formqp.FormqpError as exc:
        out = f"{type(exc).__name__}: {str(exc)[:70]}..."
    print(f"{label:<20} {out}  ({time.perf_counter() - t:.2f} s)")


def _report(plan, ours: float, obstacles, lo: float, transform: str) -> None:
    scp = plan.scp
    worst = max(obstacle_violation(c, plan.positions, plan.times) for c in obstacles)
    print(f"formqp {transform:<13} cost {plan.cost:.6f}  time {ours:.3f} s  ({scp.iterations} "
          f"convex steps, QPs {scp.qp_time:.3f} s, initial path {scp.initial_time:.3f} s "
          f"from the {scp.initial}, converged {scp.converged})")
    if transform == "affine":
        sv = plan.singular_values
        shape = (f"singular values {sv.min():.4f}–{sv.max():.4f}, largest σ_max/σ_min "
                 f"{(sv[:, 0] / sv[:, 1]).max():.4f}")
    else:
        shape = f"scale {plan.scale.min():.4f}–{plan.scale.max():.4f}"
    print(f"  checks             max violation {plan.max_violation:.2e}, obstacle "
          f"{worst:.2e}, min distance {plan.min_distance:.4f} m, ratio "
          f"{plan.min_distance_ratio:.4f} (>= {lo}), {shape}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--case", choices=sorted(NONRIGID_CASES), default="window")
    parser.add_argument("--steps", type=int, default=40)
    parser.add_argument("--repeat", type=int, default=1, help="best of R timings (formqp)")
    args = parser.parse_args()
    c = NONRIGID_CASES[args.case]()
    K, T, lo = args.steps, c.duration, c.scale[0]
    cons = c.constraints
    obstacles = list(c.obstacles)
    common = {"duration": T, "steps": K, "constraints": cons, "solver": "clarabel"}
    print(f"case {args.case}: {len(c.start)} agents, K = {K}, T = {T} s")

    _attempt("rigid", lambda: formqp.plan(c.start, c.goal, **common))
    if c.also is not None:
        other, scale = c.also
        _attempt(f"formqp {other}", lambda: formqp.plan(c.start, c.goal, **common,
                                                        transform=other, scale=scale))
    plan, ours = _timed(lambda: formqp.plan(c.start, c.goal, **common,
                                            transform=c.transform, scale=c.scale),
                        args.repeat)
    assert plan is not None
    _report(plan, ours, obstacles, lo, c.transform)

    runs = {}
    for name, init in ipopt_starts(c, plan.positions, K):
        sol = solve_deformable_ipopt(c.start, c.goal, duration=T, steps=K,
                                     transform=c.transform, scale=c.scale,
                                     obstacles=obstacles, initial=init,
                                     heading=c.heading)
        runs[name] = sol
        print(f"IPOPT {name:<27} cost {sol.cost:.6f}  time {sol.setup_time + sol.solve_time:.2f} s"
              f" (setup {sol.setup_time:.2f}, solve {sol.solve_time:.2f}, {sol.iterations} "
              f"iterations, {sol.status})")
    ok = [s for s in runs.values() if s.success]
    if ok:
        best = min(ok, key=lambda s: s.cost)
        first = next(iter(runs.values()))
        one = first.setup_time + first.solve_time
        print(f"ratio                formqp / best IPOPT cost {plan.cost / best.cost:.6f} "
              f"({100 * (plan.cost / best.cost - 1):+.4f} %); time formqp / one IPOPT start "
              f"{ours / one:.3f}")
    if c.free:
        for name, init in ipopt_starts(c, plan.positions, K):
            sol = solve_free_ipopt(c.start, c.goal, duration=T, steps=K, lo=lo,
                                   obstacles=obstacles, initial=init)
            print(f"free IPOPT {name:<22} cost {sol.cost:.6f}  formqp / free "
                  f"{plan.cost / sol.cost:.4f}, node distance ratio "
                  f"{sol.min_distance_ratio:.4f} (between nodes {sol.min_segment_ratio:.4f}),"
                  f" time {sol.setup_time + sol.solve_time:.2f} s"
                  f" ({sol.iterations} iterations, {sol.status})")
    f = make_deformable_formation(c.start, c.goal, transform=c.transform,
                                  scale=c.scale)
    print(f"closed form          {unconstrained_cost(f, T):.6f} (no obstacles, no scale "
          f"bound: a lower bound)")


if __name__ == "__main__":
    main()
