"""Terrain benchmark: formqp's route plan across terrain next to IPOPT with the ground
free (a smoothed indicator per interval, its answer charged exactly), side by side in
one run, against the formula where it is known.

    python scripts/bench_terrain.py              # K = 200
    python scripts/bench_terrain.py --steps 400

Per case: formqp's cost and wall time; IPOPT from the straight line and from formqp's
plan (cost charged by the length on each ground, wall time); the formula's cost for
the cases that have one (J = M (Σ √w L)² / 2T for a translation along a known path).
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

import formqp
from formqp.bench.baselines.terrain_ipopt import solve_terrain_ipopt

PIPE = np.array([[0.0, -0.1], [0.0, 0.1]])
SQUARE = [(-0.5, -0.5), (0.5, -0.5), (0.5, 0.5), (-0.5, 0.5)]
EAST = [(0, -5), (5, -5), (5, 5), (0, 5)]


def _cases() -> list[tuple[str, np.ndarray, np.ndarray, list[formqp.Terrain], float]]:
    rot = np.array([[0.0, -1.0], [1.0, 0.0]])
    around = 2 * math.hypot(1.5, 0.5) + 1
    return [
        ("perpendicular 1 | 4", PIPE + (-1, 0), PIPE + (1, 0),
         [formqp.Terrain(EAST, 4.0)], 2 * 3.0**2 / 2),
        ("oblique 1 | 4", PIPE + (-1, 0), PIPE + (1, 1.5), [formqp.Terrain(EAST, 4.0)],
         math.nan),
        ("mud ×1.2: through", PIPE + (-2, 0), PIPE + (2, 0), [formqp.Terrain(SQUARE, 1.2)],
         2 * (3 + math.sqrt(1.2)) ** 2 / 2),
        ("mud ×2: round", PIPE + (-2, 0), PIPE + (2, 0), [formqp.Terrain(SQUARE, 2.0)],
         2 * around**2 / 2),
        ("mud ×2, off the axis, turning", PIPE + (-2, 0.1), PIPE @ rot.T + (2, 0.3),
         [formqp.Terrain(SQUARE, 2.0)], math.nan),
        ("road ×0.3 and two muds", PIPE + (-3, 0), PIPE + (3, 0.5),
         [formqp.Terrain([(-4, 0.9), (4, 0.9), (4, 1.3), (-4, 1.3)], 0.3),
          formqp.Terrain([(-1.5, -0.6), (-0.5, -0.6), (-0.5, 0.6), (-1.5, 0.6)], 3.0),
          formqp.Terrain([(0.5, -0.2), (1.5, -0.2), (1.0, 0.7)], 5.0)], math.nan),
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200)
    args = parser.parse_args()
    k = args.steps
    print(f"K = {k}, T = 1 s; costs, wall times in s; ratio = IPOPT time / formqp time")
    print(f"{'case':<32}{'formqp':>11}{'formula':>11}{'IPOPT line':>12}{'IPOPT warm':>12}"
          f"{'t formqp':>10}{'t IPOPT':>9}{'ratio':>7}")
    for name, start, goal, terrain, formula in _cases():
        t0 = time.perf_counter()
        p = formqp.plan(start, goal, 1.0, k, terrain=terrain)
        t_formqp = time.perf_counter() - t0
        cold = solve_terrain_ipopt(start, goal, 1.0, k, terrain)
        warm = solve_terrain_ipopt(start, goal, 1.0, k, terrain, initial=(p.centroid, p.heading))
        shown = f"{formula:11.6f}" if math.isfinite(formula) else f"{'-':>11}"
        print(f"{name:<32}{p.cost:11.6f}{shown}{cold.cost:12.6f}{warm.cost:12.6f}"
              f"{t_formqp:10.3f}{cold.time:9.3f}{cold.time / t_formqp:7.2f}")


if __name__ == "__main__":
    main()
