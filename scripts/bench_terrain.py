"""Terrain benchmark: formqp's route plan across terrain next to IPOPT with the ground
free (a smoothed indicator per interval, its answer charged exactly), side by side in
one run, against the formula where it is known.

    python scripts/bench_terrain.py              # K = 200
    python scripts/bench_terrain.py --steps 400

Per case: formqp's cost and wall time; IPOPT from the straight line and from formqp's
plan (cost charged by the length on each ground, wall time); the formula's cost for
the cases that have one (J = M (Σ √w L)² / 2T for a translation along a known path).
The cases with obstacles are planned by the global mode's route plan on cells cut by
the ground (not polished), and IPOPT has the obstacles' non-convex rows too; a ``*``
marks an IPOPT run that did not report success. Their formula holds the heading
fixed (turning the square at the block's corners gains about 0.1 %).
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

import formqp
from formqp.bench.baselines.terrain_ipopt import solve_terrain_ipopt

PIPE = np.array([[0.0, -0.1], [0.0, 0.1]])
SQ = np.array([[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]])
WALL = [formqp.Obstacle([(-0.1, 1.5), (0.1, 1.5), (0.1, 20), (-0.1, 20)]),
        formqp.Obstacle([(-0.1, -20), (0.1, -20), (0.1, 0.5), (-0.1, 0.5)])]
BLOCK = formqp.Obstacle([(-0.4, -0.2), (0.4, -0.2), (0.4, 0.6), (-0.4, 0.6)])
UNDER = [(-0.5, -3), (0.5, -3), (0.5, -0.2), (-0.5, -0.2)]
Case = tuple[str, np.ndarray, np.ndarray, list[formqp.Terrain], float,
             list[formqp.Constraint]]
SQUARE = [(-0.5, -0.5), (0.5, -0.5), (0.5, 0.5), (-0.5, 0.5)]
EAST = [(0, -5), (5, -5), (5, 5), (0, 5)]


def _block(factor: float) -> Case:
    below = 2 * math.hypot(1.5, 0.3) + math.sqrt(factor)
    above = 2 * math.hypot(1.5, 0.7) + 1
    return (f"block, mud ×{factor:g} under it", SQ + (-2, 0), SQ + (2, 0),
            [formqp.Terrain(UNDER, factor)], 4 * min(below, above) ** 2 / 2, [BLOCK])


def obstacle_cases() -> list[Case]:
    """The cases with obstacles (a door between grass and mud; a block with mud under
    it, through or over)."""
    door = ("door, grass | mud ×4", PIPE + (-2, 0), PIPE + (2, 0),
            [formqp.Terrain([(0.1, -20), (5, -20), (5, 20), (0.1, 20)], 4.0)], math.nan,
            list(WALL))
    return [door, _block(1.2), _block(3.0)]


def _cases() -> list[Case]:
    rot = np.array([[0.0, -1.0], [1.0, 0.0]])
    around = 2 * math.hypot(1.5, 0.5) + 1
    plain: list[tuple[str, np.ndarray, np.ndarray, list[formqp.Terrain], float]] = [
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
    return [(*case, []) for case in plain] + obstacle_cases()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200)
    args = parser.parse_args()
    k = args.steps
    print(f"K = {k}, T = 1 s; costs, wall times in s; ratio = IPOPT time / formqp time")
    print(f"{'case':<32}{'formqp':>11}{'formula':>11}{'IPOPT line':>12}{'IPOPT warm':>12}"
          f"{'t formqp':>10}{'t IPOPT':>9}{'ratio':>7}")
    for name, start, goal, terrain, formula, constraints in _cases():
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
