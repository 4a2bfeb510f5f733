"""3-D formations among obstacles with altitude ranges: formqp's plan next to IPOPT on
the full 3N-state problem, side by side in one run, against the formula where known.

    python scripts/bench_air.py              # K = 40
    python scripts/bench_air.py --steps 80
    python scripts/bench_air.py --scaling    # 5, 10, 20 boxes: formqp's time per stage

Per case: formqp's route-plan cost, its polished cost and wall time; IPOPT
(:func:`formqp.bench.baselines.full_spatial.solve_full_spatial`, separating planes,
the formation kept level, started from formqp's plan) cost and wall time; the gap
formqp / IPOPT − 1; and the formula where there is one (the closed form under a
bridge, the shortest path's energy M L² / 2T over a wall: a lower bound).
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

import formqp
from formqp.bench.baselines.full_spatial import solve_full_spatial

T = 5.0
SQUARE = np.array([[-0.5, -0.5, 0.0], [0.5, -0.5, 0.0], [0.5, 0.5, 0.0],
                   [-0.5, 0.5, 0.0]]) + [0.0, 0.0, 2.0]
ACROSS = [(4.0, -10.0), (6.0, -10.0), (6.0, 10.0), (4.0, 10.0)]


def _block(y0: float, y1: float, z: tuple[float | None, float | None] | None = None
           ) -> formqp.Obstacle:
    return formqp.Obstacle([(4.0, y0), (6.0, y0), (6.0, y1), (4.0, y1)], z=z)


def _window() -> list[formqp.Obstacle]:
    return [_block(-10.0, -1.0), _block(1.0, 10.0), _block(-1.0, 1.0, (None, 1.5)),
            _block(-1.0, 1.0, (3.5, None))]


def _cases() -> list[tuple[str, np.ndarray, list[float], list[formqp.Obstacle], float]]:
    over = 4.0 * (2 * math.hypot(3.5, 1.0) + 3.0) ** 2 / (2 * T)
    return [
        ("under a bridge (fits)", SQUARE, [10, 0, 0],
         [formqp.Obstacle(ACROSS, z=(5.0, 8.0))], 4.0 * 100 / (2 * T)),
        ("over a wall (bound)", SQUARE, [10, 0, 0], [formqp.Obstacle(ACROSS, z=(None, 3.0))],
         over),
        ("over a wall, 0.5 m clear", SQUARE, [10, 0, 0],
         [formqp.Obstacle(ACROSS, z=(None, 3.0), clearance=0.5)], math.nan),
        ("under an overhang (bound)", SQUARE + [0, 0, 2], [10, 0, 0],
         [formqp.Obstacle(ACROSS, z=(3.0, None))], over),
        ("window, on the line", SQUARE + [0, 0, 2.5], [10, 0, -3], _window(),
         4.0 * (100 + 9) / (2 * T)),
        ("window, aside", SQUARE + [0, 3, 2.5], [10, 0, 0], _window(), math.nan),
        ("window, across", SQUARE + [0, 3, 2.5], [10, -6, -3], _window(), math.nan),
    ]


def _scaling(K: int) -> None:
    """Random boxes (seed 1) with random altitude ranges along a 20 m flight: formqp's
    wall time per stage and its cells, as the obstacles grow in number."""
    rng = np.random.default_rng(1)
    print(f"{'boxes':>5s} {'cells':>7s} {'cells s':>8s} {'graph s':>8s} {'routes s':>9s} "
          f"{'polish s':>9s} {'total s':>8s} {'cost':>9s}")
    for n in (5, 10, 20):
        boxes: list[formqp.Obstacle] = []
        while len(boxes) < n:
            cx, cy = rng.uniform(2, 18), rng.uniform(-4, 4)
            lo = rng.uniform(0, 4)
            hi = lo + rng.uniform(0.5, 3)
            if abs(cx) < 2 or abs(cx - 20) < 2:
                continue
            boxes.append(formqp.Obstacle([(cx - .7, cy - .7), (cx + .7, cy - .7),
                                          (cx + .7, cy + .7), (cx - .7, cy + .7)],
                                         z=(lo, hi)))
        t = time.perf_counter()
        plan = formqp.plan(SQUARE, SQUARE + [20, 0, 0], duration=8.0, steps=K,
                           constraints=boxes)
        r = plan.route
        assert r is not None
        print(f"{n:5d} {r.cells:7d} {r.cells_time:8.2f} {r.graph_time:8.2f} "
              f"{r.route_time:9.2f} {r.polish_time:9.2f} {time.perf_counter() - t:8.2f} "
              f"{plan.cost:9.4f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=40)
    parser.add_argument("--scaling", action="store_true")
    args = parser.parse_args()
    K = args.steps
    if args.scaling:
        _scaling(K)
        return
    print(f"K = {K}, T = {T} s, a flat 1 m square of 4 agents (1 kg each)")
    print(f"{'case':28s} {'route':>9s} {'formqp':>9s} {'s':>6s} {'IPOPT':>9s} {'s':>6s} "
          f"{'gap':>8s} {'formula':>9s}")
    for name, start, move, cons, formula in _cases():
        goal = start + move
        t = time.perf_counter()
        plan = formqp.plan(start, goal, duration=T, steps=K, constraints=cons)
        t_plan = time.perf_counter() - t
        t = time.perf_counter()
        ref = solve_full_spatial(start, goal, T, K, obstacles=tuple(cons),
                                 initial=plan.positions, level=True)
        t_ref = time.perf_counter() - t
        route = plan.route.route_cost if plan.route is not None else math.nan
        gap = plan.cost / ref.cost - 1.0 if ref.success else math.nan
        print(f"{name:28s} {route:9.4f} {plan.cost:9.4f} {t_plan:6.2f} "
              f"{ref.cost if ref.success else math.nan:9.4f} {t_ref:6.2f} {gap:8.2%} "
              f"{formula:9.4f}")


if __name__ == "__main__":
    main()
