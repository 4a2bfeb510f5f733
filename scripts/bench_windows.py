"""Obstacles that come and go: the global mode (cells per time phase) next to the exact
mode from the straight line and CasADi/IPOPT on the unreduced problem, in one run.

For each case it prints the phases and cells, then per method the cost, its ratio to
the known answer (closed form, where there is one) and to IPOPT, the wall time and
its ratio to the global mode's. IPOPT runs twice: from the straight line (a local
solver like the exact mode) and from the global plan (the plan's neighbourhood).
IPOPT models a moving obstacle's true motion; formqp keeps clear of its swept hull
over each interval, so on those cases IPOPT's cost is the lower bound.

    python scripts/bench_windows.py
    python scripts/bench_windows.py --steps 2     # K doubled (the windows stay on nodes)
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import formqp
from formqp import Obstacle, Region
from formqp.model.formation import make_formation
from formqp.model.problem import reduced_problem
from formqp.obstacles.clutter import convex_problem
from formqp.obstacles.global_mode import phases

SQUARE = np.array([[-0.3, -0.3], [0.3, -0.3], [0.3, 0.3], [-0.3, 0.3]])
MASS = 4.0


def _through(a: float, ta: float, b: float, duration: float) -> float:
    """Least energy of the square from 0 to ``b`` through ``a`` at ``ta``."""
    return MASS / 2 * (a * a / ta + (b - a) ** 2 / (duration - ta))


def _aisle(length: float) -> Region:
    return Region([[-1.0, -1.0], [length + 1.0, -1.0], [length + 1.0, 1.0], [-1.0, 1.0]])


def _box(x0: float, x1: float, **kw: Any) -> Obstacle:
    return Obstacle([[x0, -1.5], [x1, -1.5], [x1, 1.5], [x0, 1.5]], **kw)


@dataclass(frozen=True)
class Case:
    name: str
    start: np.ndarray
    goal: np.ndarray
    duration: float
    steps: int
    constraints: list[Any]
    known: float | None
    ipopt: bool = True


def _door() -> list[Any]:
    room = Region([[-1.5, -3.0], [11.5, -3.0], [11.5, 3.0], [-1.5, 3.0]])
    return [room, Obstacle([[4.9, 0.8], [5.1, 0.8], [5.1, 3.5], [4.9, 3.5]]),
            Obstacle([[4.9, -3.5], [5.1, -3.5], [5.1, -0.8], [4.9, -0.8]]),
            Obstacle([[4.9, -0.9], [5.1, -0.9], [5.1, 0.9], [4.9, 0.9]], end=3.0)]


def _pipe_door() -> list[Any]:
    room = Region([[-3.5, -3.0], [3.5, -3.0], [3.5, 3.0], [-3.5, 3.0]])
    return [room, Obstacle([[-0.1, 0.35], [0.1, 0.35], [0.1, 5.0], [-0.1, 5.0]]),
            Obstacle([[-0.1, -5.0], [0.1, -5.0], [0.1, -0.35], [-0.1, -0.35]]),
            Obstacle([[-0.1, -0.4], [0.1, -0.4], [0.1, 0.4], [-0.1, 0.4]], end=2.0)]


def cases(m: int) -> list[Case]:
    """The cases of tests/test_time_windows.py at ``m`` times their steps."""
    sq, far = SQUARE, SQUARE + [12.0, 0.0]
    fork = Obstacle([[5.0, -3.5], [7.0, -3.5], [7.0, -1.5], [5.0, -1.5]], start=2.0, end=5.0,
                    velocity=(0.0, 2.0))
    return [
        Case("door opens at 3 s", sq, sq + [10.0, 0.0], 5.0, 25 * m, _door(),
             _through(4.6, 3.0, 10.0, 5.0)),
        Case("forklift [2, 5] s", sq, far, 8.0, 40 * m,
             [_aisle(12.0), _box(5.0, 7.0, start=2.0, end=5.0)], _through(4.7, 5.0, 12.0, 8.0)),
        Case("forklift [3, 7.5] s", sq, far, 8.0, 40 * m,
             [_aisle(12.0), _box(5.0, 7.0, start=3.0, end=7.5)], _through(7.3, 3.0, 12.0, 8.0)),
        Case("box gone by 0.5 s", sq, far, 8.0, 40 * m,
             [_aisle(12.0), _box(4.0, 5.0, end=0.5)], MASS / 2 * 144.0 / 8.0),
        Case("pipe, door opens at 2 s", np.array([[-2.0, -0.8], [-2.0, 0.8]]),
             np.array([[2.0, -0.8], [2.0, 0.8]]), 4.0, 40 * m, _pipe_door(), None),
        Case("box moving on at 1 m/s", sq, far, 8.0, 40 * m,
             [_aisle(12.0), _box(2.0, 3.0, end=6.0, velocity=(1.0, 0.0))], None),
        Case("forklift driving across", sq, far, 8.0, 40 * m, [_aisle(12.0), fork], None),
        _warehouse(m),
    ]


def _warehouse(m: int) -> Case:
    """The shipped warehouse map, with a cart parked across the pipe's way (where the
    plan without it is at 7.5 s) from 3 to 9 s; IPOPT is left out (hundreds of
    obstacles)."""
    from formqp.io.scenario import load_scenario

    s = load_scenario(Path(__file__).resolve().parents[1] / "scenarios" / "warehouse_map.toml")
    free = formqp.plan(s.start, s.goal, s.duration, s.steps * m, constraints=s.constraints)
    x, y = free.at(np.array([7.5])).mean(axis=1)[0]
    cart = Obstacle([[x - 0.3, y - 0.3], [x + 0.3, y - 0.3], [x + 0.3, y + 0.3],
                     [x - 0.3, y + 0.3]], start=3.0, end=9.0)
    return Case("warehouse map, a cart 3-9 s", s.start, s.goal, s.duration, s.steps * m,
                [*s.constraints, cart], None, ipopt=False)


def _timed(run: Callable[[], Any]) -> tuple[Any, float, str]:
    t = time.perf_counter()
    try:
        out = run()
    except (formqp.InfeasibleError, formqp.ConvergenceError) as exc:
        return None, time.perf_counter() - t, type(exc).__name__
    except RuntimeError:  # CasADi's Opti when IPOPT stops without a solution
        return None, time.perf_counter() - t, "no solution"
    return out, time.perf_counter() - t, ""


def _ratio(a: float | None, b: float | None) -> str:
    return f"{a / b:.5f}" if a is not None and b else "-"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1, help="multiply each case's K")
    args = parser.parse_args()
    try:
        from formqp.bench.baselines.nonconvex import solve_nonconvex
    except ImportError:  # pragma: no cover
        solve_nonconvex = None
    # Import and first-call costs out of the timings.
    formqp.plan(SQUARE, SQUARE + [1.0, 0.0], 1.0, 4, constraints=[_box(0.4, 0.6, end=0.1)])
    head = f"{'method':<22}{'cost':>12}{'/known':>10}{'/IPOPT':>10}{'time s':>9}{'/global':>9}"
    for c in cases(args.steps):
        f = make_formation(c.start, c.goal)
        # The phases the global mode plans: a moving obstacle's swept hulls included.
        problem = reduced_problem(f, c.duration, c.steps, 0, c.constraints)
        nodes, _ = phases(convex_problem(problem, None, union_corridors=True).problem)
        g, t_g, err_g = _timed(lambda c=c: formqp.plan(c.start, c.goal, c.duration, c.steps,
                                                       constraints=c.constraints))
        e, t_e, err_e = _timed(lambda c=c: formqp.plan(c.start, c.goal, c.duration, c.steps,
                                                       constraints=c.constraints, mode="exact"))
        static = [k for k in c.constraints if not (isinstance(k, Obstacle | Region)
                                                   and (k.start is not None or k.end is not None
                                                        or (isinstance(k, Obstacle) and k.moving)))]
        w, t_w, err_w = _timed(lambda c=c, static=static: formqp.plan(
            c.start, c.goal, c.duration, c.steps, constraints=static))
        rows: list[tuple[str, float | None, float, str]] = [
            ("global", None if g is None else g.cost, t_g, err_g),
            ("exact (straight)", None if e is None else e.cost, t_e, err_e),
            ("global, windowed gone", None if w is None else w.cost, t_w, err_w)]
        ipopt_cost = None
        if solve_nonconvex is not None and c.ipopt:
            kw = dict(start=c.start, goal=c.goal, duration=c.duration, steps=c.steps,
                      constraints=c.constraints)
            for label, init in (("IPOPT (straight)", None),
                                ("IPOPT (from global)", None if g is None
                                 else (g.centroid, g.heading))):
                if label.endswith("global)") and init is None:
                    continue
                r, t_r, err = _timed(lambda kw=kw, init=init: solve_nonconvex(initial=init, **kw))
                cost = r.cost if r is not None and r.success else None
                rows.append((label, cost, t_r, err or ("" if cost is not None else r.status)))
                if cost is not None and (ipopt_cost is None or cost < ipopt_cost):
                    ipopt_cost = cost
        cells = g.route.cells if g is not None and g.route is not None else 0
        print(f"\n{c.name}: K = {c.steps}, {len(nodes) - 1} phase(s) (nodes {nodes[:6]}"
              f"{'…' if len(nodes) > 6 else ''}), {cells} cells"
              + (f", known answer {c.known:.6f}" if c.known is not None else ""))
        print(head)
        for label, cost, t, err in rows:
            shown = f"{cost:12.6f}" if cost is not None else f"{err or 'failed':>12}"
            print(f"{label:<22}{shown}{_ratio(cost, c.known):>10}{_ratio(cost, ipopt_cost):>10}"
                  f"{t:9.3f}{t / t_g:9.2f}")


if __name__ == "__main__":
    main()
