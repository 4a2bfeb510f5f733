"""How far smooth plans among obstacles are from IPOPT on the same smooth problem.

For each case: the route plan and the polished plan (``formqp.plan(...,
dynamics="acceleration")``, whose ``route.route_cost`` is the route plan's cost), and
the full double-integrator problem with obstacle rows solved by IPOPT
(:func:`formqp.bench.baselines.full_acceleration.solve_full_acceleration`), started from
the velocity plan round the same obstacles (an independent start); the gaps are
``route / IPOPT − 1`` and ``polished / IPOPT − 1``, with every time from this one run
(the route time is the cells, routes and route QPs; the polish time the polish's
alone). ``IPOPT+`` is IPOPT started from the polished plan's agent paths: where it
agrees with the polished plan, that is a local optimum of the same problem. Each case
runs once.

    PYTHONPATH=$PWD python scripts/smooth_gap.py [--quick]
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np

import formqp
from formqp import Obstacle, Region
from formqp.bench.baselines.full_acceleration import solve_full_acceleration


def _table(a: float, b: float, x: float, y: float = 0.0) -> np.ndarray:
    return np.array([[x - a / 2, y - b / 2], [x + a / 2, y - b / 2], [x + a / 2, y + b / 2],
                     [x - a / 2, y + b / 2]])


def _wall(thick: float, gap: float, reach: float = 3.5) -> list[Obstacle]:
    t, g = thick / 2, gap / 2
    return [Obstacle([[-t, g], [t, g], [t, reach], [-t, reach]]),
            Obstacle([[-t, -reach], [t, -reach], [t, -g], [-t, -g]])]


ROOM = Region([[-3.5, -3.0], [3.5, -3.0], [3.5, 3.0], [-3.5, 3.0]])
BOX = Obstacle([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]])
CASES = {
    "pipe past a box": ([[-2.5, -0.6], [-2.5, 0.6]], [[2.5, -0.6], [2.5, 0.6]], 4.0, 30,
                        [BOX]),
    "table through a 0.75 m door": (_table(1.2, 0.5, -2.0), _table(1.2, 0.5, 2.0, 0.3), 5.0,
                                    30, [ROOM, *_wall(0.2, 0.75)]),
    "triangle through a 1 m gap": ([[-2.5, 0.0], [-2.0, 0.3], [-2.0, -0.3]],
                                   [[2.0, 0.0], [2.5, 0.3], [2.5, -0.3]], 4.0, 30,
                                   _wall(0.3, 1.0)),
    "1.6 m pipe through a 0.7 m door": ([[-2.0, -0.8], [-2.0, 0.8]], [[2.0, -0.8], [2.0, 0.8]],
                                        4.0, 40, _wall(0.2, 0.7, 5.0)),
    # scenarios/door_pipe.toml: a 2 m pipe through a 1 m door in a 0.3 m wall, turning 30°.
    "door_pipe scenario": ([[-1.8, -1.5], [0.2, -1.5]],
                           [[0.6 - np.cos(np.pi / 6), 1.6 - np.sin(np.pi / 6)],
                            [0.6 + np.cos(np.pi / 6), 1.6 + np.sin(np.pi / 6)]], 10.0, 50,
                           [Region([[-3.0, -3.0], [3.0, -3.0], [3.0, 3.0], [-3.0, 3.0]]),
                            Obstacle([[-3.5, -0.15], [-0.5, -0.15], [-0.5, 0.15], [-3.5, 0.15]]),
                            Obstacle([[0.5, -0.15], [3.5, -0.15], [3.5, 0.15], [0.5, 0.15]])]),
}
# The same at K = 100: there the cheapest route plan's polish alone stops 0.7 % above
# IPOPT; the other route plans' and the line-pattern search reach it.
CASES["door_pipe scenario, K = 100"] = (*CASES["door_pipe scenario"][:3], 100,
                                        CASES["door_pipe scenario"][4])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="the first two cases only")
    parser.add_argument("--only", default="", help="the cases whose name holds this")
    parser.add_argument("--skip-slow", action="store_true", help="leave out the K = 100 case")
    args = parser.parse_args()
    warnings.simplefilter("ignore", formqp.InaccurateSolutionWarning)
    names = [n for n in (list(CASES)[:2] if args.quick else CASES) if args.only in n
             and not (args.skip_slow and "K = 100" in n)]
    print(f"{'case':<34} {'K':>3} {'free':>8} {'route':>9} {'polished':>9} {'IPOPT':>9} "
          f"{'route gap':>9} {'gap':>7} {'route s':>8} {'polish s':>8} {'IPOPT s':>8} "
          f"{'IPOPT+':>9}")
    for name in names:
        start, goal, duration, steps, cons = CASES[name]
        free = formqp.plan(start, goal, duration, steps, dynamics="acceleration")
        smooth = formqp.plan(start, goal, duration, steps, constraints=cons,
                             dynamics="acceleration")
        info = smooth.route
        t_route = info.cells_time + info.graph_time + info.route_time
        velocity = formqp.plan(start, goal, duration, steps, constraints=cons)
        t = time.perf_counter()
        ref = solve_full_acceleration(start, goal, duration, steps, constraints=cons,
                                      initial=velocity.positions)
        t_ipopt = time.perf_counter() - t
        # IPOPT again from the polished plan: a local optimum of the same problem stays
        # put, so a polished plan below the first IPOPT run is a better local optimum
        # (not a constraint the polish missed) when this one agrees with it.
        again = solve_full_acceleration(start, goal, duration, steps, constraints=cons,
                                        initial=smooth.positions)
        flag = "" if ref.success and again.success else \
            f"  (IPOPT: {ref.status}, from the polished plan: {again.status})"
        flag += "" if info.polished else f"  (route plan kept: {info.polish_error})"
        print(f"{name:<34} {steps:>3} {free.cost:>8.4f} {info.route_cost:>9.4f} "
              f"{smooth.cost:>9.4f} {ref.cost:>9.4f} "
              f"{100 * (info.route_cost / ref.cost - 1.0):>8.1f}% "
              f"{100 * (smooth.cost / ref.cost - 1.0):>6.2f}% {t_route:>8.2f} "
              f"{info.polish_time:>8.2f} {t_ipopt:>8.2f} {again.cost:>9.4f}{flag}")


if __name__ == "__main__":
    main()
