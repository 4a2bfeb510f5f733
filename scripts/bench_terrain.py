"""Terrain benchmark: formqp's route plan across terrain next to IPOPT with the ground
free (a smoothed indicator per interval, its answer charged exactly), side by side in
one run, against the formula where it is known (the cases of
:mod:`formqp.bench.terrain_compare`).

    python scripts/bench_terrain.py              # K = 200
    python scripts/bench_terrain.py --steps 400

Per case: formqp's cost and wall time; IPOPT from the straight line and from formqp's
plan (cost charged by the length on each ground, wall time); the formula's cost for
the cases that have one (J = M (Σ √w L)² / 2T for a translation along a known path).
The cases with obstacles are planned by the global mode on cells cut by the ground
(polished on the ground it chose), and IPOPT has the obstacles' non-convex rows too; a ``*``
marks an IPOPT run that did not report success. Their formula holds the heading
fixed (turning the square at the block's corners gains about 0.1 %).
"""

from __future__ import annotations

import argparse
import math
import time

import formqp
from formqp.bench.baselines.terrain_ipopt import solve_terrain_ipopt
from formqp.bench.terrain_compare import terrain_cases


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200)
    args = parser.parse_args()
    k = args.steps
    print(f"K = {k}, T = 1 s; costs, wall times in s; ratio = IPOPT time / formqp time")
    print(f"{'case':<32}{'formqp':>11}{'formula':>11}{'IPOPT line':>12}{'IPOPT warm':>12}"
          f"{'t formqp':>10}{'t IPOPT':>9}{'ratio':>7}")
    for case in terrain_cases():
        name, start, goal, formula = case.name, case.start, case.goal, case.formula
        terrain, constraints = case.terrain, case.constraints
        t0 = time.perf_counter()
        p = formqp.plan(start, goal, 1.0, k, terrain=terrain, constraints=constraints)
        t_formqp = time.perf_counter() - t0
        cold = solve_terrain_ipopt(start, goal, 1.0, k, terrain, constraints=constraints)
        warm = solve_terrain_ipopt(start, goal, 1.0, k, terrain, initial=(p.centroid, p.heading),
                                   constraints=constraints)
        shown = f"{formula:11.6f}" if math.isfinite(formula) else f"{'-':>11}"
        flag = {True: " ", False: "*"}
        print(f"{name:<32}{p.cost:11.6f}{shown}{cold.cost:11.6f}{flag[cold.success]}"
              f"{warm.cost:11.6f}{flag[warm.success]}"
              f"{t_formqp:10.3f}{cold.time:9.3f}{cold.time / t_formqp:7.2f}")


if __name__ == "__main__":
    main()
