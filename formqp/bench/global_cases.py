"""The global-mode benchmark's cases and runs: generated obstacle cases, and each
of formqp's modes and IPOPT (from the straight line, and the best of random starts)
on them.

Cases come from seeds: pipes through doors (gaps 0.5–1.0 m for pipes 1.2–2.0 m,
walls of several thicknesses, approach angles), tables through doors, L, U and Z
passages between walls, random clutter, boxes right on the straight line, and
infeasible doors (narrower than the shape's smallest width). ``scripts/bench_global.py``
runs all 64 and prints the targets; the comparison report
(:mod:`formqp.bench.report`) tabulates a run of them; ``scripts/bench_gcs.py`` puts
Drake's GCS next to the global mode's route search on the feasible ones.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import InfeasibleError
from ..model.formation import make_formation
from ..model.problem import reduced_problem
from ..model.regions import Obstacle, Region
from ..planner import plan
from ..recovery.checks import geometric_violations
from ..recovery.trajectory import Trajectory
from .baselines.nonconvex import solve_nonconvex

__all__ = ["METHODS", "RANDOM_LIMIT", "Case", "cases", "held_out", "run", "run_formqp",
           "run_ipopt"]

METHODS = ("global", "exact", "conservative", "ipopt", "ipopt_best")
#: IPOPT's wall-time limit per random start (seconds): on an infeasible case each
#: start runs until its restoration phase gives up.
RANDOM_LIMIT = 3.0


@dataclass
class Case:
    name: str
    start: np.ndarray
    goal: np.ndarray
    duration: float
    constraints: list[Any]
    feasible: bool
    body: np.ndarray | None = None
    results: dict[str, dict[str, Any]] = field(default_factory=dict)


def _v(points: Any) -> tuple[tuple[float, float], ...]:
    """Polygon vertices as the constraint classes hold them."""
    return tuple((float(x), float(y)) for x, y in np.asarray(points, dtype=float))


def _wall(x0: float, thick: float, y_lo: float, y_hi: float, gap_lo: float, gap_hi: float
          ) -> list[Obstacle]:
    """A wall x ∈ [x0 ± thick/2] from y_lo to y_hi with a door (gap_lo, gap_hi)."""
    a, b = x0 - thick / 2, x0 + thick / 2
    out = []
    if gap_lo > y_lo:
        out.append(Obstacle(_v([[a, y_lo], [b, y_lo], [b, gap_lo], [a, gap_lo]])))
    if gap_hi < y_hi:
        out.append(Obstacle(_v([[a, gap_hi], [b, gap_hi], [b, y_hi], [a, y_hi]])))
    return out


def _pose(shape: np.ndarray, x: float, y: float, th: float) -> np.ndarray:
    c, s = math.cos(th), math.sin(th)
    return np.array([x, y]) + shape @ np.array([[c, s], [-s, c]])


def _pipe(length: float) -> np.ndarray:
    return np.array([[0.0, -length / 2], [0.0, length / 2]])


def _table(a: float, b: float) -> np.ndarray:
    return np.array([[-a / 2, -b / 2], [a / 2, -b / 2], [a / 2, b / 2], [-a / 2, b / 2]])


ROOM = Region(_v([[-3.5, -3.0], [3.5, -3.0], [3.5, 3.0], [-3.5, 3.0]]))


def door_pipe(rng: np.random.Generator, i: int) -> Case:
    length, gap = rng.uniform(1.2, 2.0), rng.uniform(0.5, 1.0)
    thick = [0.05, 0.2, 0.4][i % 3]
    y0, y1 = rng.uniform(-0.8, 0.8, 2)
    th0, th1 = rng.uniform(-0.6, 0.6, 2)
    shape = _pipe(length)
    cons = [ROOM, *_wall(0.0, thick, -3.5, 3.5, -gap / 2, gap / 2)]
    return Case(f"door_pipe_{i}", _pose(shape, -2.2, y0, th0), _pose(shape, 2.2, y1, th1),
                4.0, cons, True)


def door_table(rng: np.random.Generator, i: int, feasible: bool = True) -> Case:
    a, b = rng.uniform(1.0, 1.4), rng.uniform(0.4, 0.6)
    gap = b + rng.uniform(0.1, 0.4) if feasible else b - rng.uniform(0.03, 0.15)
    thick = [0.1, 0.2, 0.3][i % 3]
    shape = _table(a, b)
    cons = [ROOM, *_wall(0.0, thick, -3.5, 3.5, -gap / 2, gap / 2)]
    th0 = rng.uniform(-0.4, 0.4)
    return Case(f"door_table_{'' if feasible else 'infeasible_'}{i}",
                _pose(shape, -2.2, rng.uniform(-0.6, 0.6), th0),
                _pose(shape, 2.2, rng.uniform(-0.6, 0.6), th0 + rng.uniform(-0.4, 0.4)),
                5.0, cons, feasible)


def passage(rng: np.random.Generator, i: int) -> Case:
    """L, U or Z: walls that make the way bend."""
    kind = "LUZ"[i % 3]
    shape = _table(0.8, 0.4) if i % 2 else _pipe(1.0)
    if kind == "L":
        cons = [ROOM, Obstacle(_v([[-3.5, -1.0], [1.5, -1.0], [1.5, 3.5], [-3.5, 3.5]]))]
        start, goal = _pose(shape, -2.5, -2.0, 0.0), _pose(shape, 2.5, 2.2, 0.3)
    elif kind == "U":
        cons = [ROOM, Obstacle(_v([[-0.15, -3.5], [0.15, -3.5], [0.15, 1.5], [-0.15, 1.5]]))]
        start, goal = _pose(shape, -2.0, -2.0, 0.0), _pose(shape, 2.0, -2.0, 0.0)
    else:
        cons = [ROOM, *_wall(-1.0, 0.2, -3.5, 3.5, 1.2, 3.0),
                *_wall(1.0, 0.2, -3.5, 3.5, -3.0, -1.2)]
        start, goal = _pose(shape, -2.5, -2.0, 0.0), _pose(shape, 2.5, 2.0, 0.0)
    jitter = rng.uniform(-0.2, 0.2, 2)
    return Case(f"passage_{kind}_{i}", start + jitter, goal + jitter, 6.0, cons, True)


def clutter(rng: np.random.Generator, i: int) -> Case:
    shape = _table(0.7, 0.4) if i % 2 else _pipe(1.2)
    start, goal = _pose(shape, -2.6, -2.0, 0.0), _pose(shape, 2.6, 2.0, rng.uniform(-1, 1))
    boxes: list[Obstacle] = []
    while len(boxes) < 3 + i % 4:
        cx, cy = rng.uniform(-1.8, 1.8, 2)
        w, h = rng.uniform(0.3, 0.9, 2)
        box = np.array([[cx - w / 2, cy - h / 2], [cx + w / 2, cy - h / 2],
                        [cx + w / 2, cy + h / 2], [cx - w / 2, cy + h / 2]])
        if any(np.all(np.abs(p - [cx, cy]) < [w / 2 + 0.9, h / 2 + 0.9])
               for p in (start.mean(0), goal.mean(0))):
            continue
        boxes.append(Obstacle(_v(box), clearance=0.05 * (i % 2)))
    return Case(f"clutter_{i}", start, goal, 6.0, [ROOM, *boxes], True)


def box_on_line(rng: np.random.Generator, i: int) -> Case:
    shape = _pipe(rng.uniform(1.0, 1.8)) if i % 2 else _table(1.0, 0.5)
    y = rng.uniform(-0.05, 0.05)
    w, h = rng.uniform(0.4, 1.2, 2)
    box = Obstacle(_v([[-w / 2, y - h / 2], [w / 2, y - h / 2], [w / 2, y + h / 2],
                    [-w / 2, y + h / 2]]))
    return Case(f"box_on_line_{i}", _pose(shape, -2.5, 0.0, 0.0),
                _pose(shape, 2.5, 0.0, rng.uniform(-0.3, 0.3)), 4.0, [box], True)


def pipe_body_infeasible(rng: np.random.Generator, i: int) -> Case:
    """A pipe with a body 0.3 m wide through a gap narrower than that."""
    length, gap = rng.uniform(1.2, 2.0), rng.uniform(0.15, 0.27)
    shape = _pipe(length)
    start, goal = _pose(shape, -2.2, 0.0, 0.0), _pose(shape, 2.2, 0.0, 0.0)
    body = np.array([[-2.35, -length / 2], [-2.05, -length / 2], [-2.05, length / 2],
                     [-2.35, length / 2]])
    cons = [ROOM, *_wall(0.0, 0.2, -3.5, 3.5, -gap / 2, gap / 2)]
    return Case(f"pipe_body_infeasible_{i}", start, goal, 4.0, cons, False, body)


def cases(n: int, seed: int) -> list[Case]:
    rng = np.random.default_rng(seed)
    makers: list[tuple[Callable[..., Case], int]] = [
        (door_pipe, 16), (door_table, 10), (passage, 9), (clutter, 10), (box_on_line, 10),
        (lambda r, i: door_table(r, i, feasible=False), 5), (pipe_body_infeasible, 4)]
    scale = n / sum(k for _, k in makers)
    out = []
    for make, k in makers:
        out += [make(rng, i) for i in range(max(1, round(k * scale)))]
    return out


def _grid(n: int, spacing: float, x: float, y: float) -> np.ndarray:
    g = (np.arange(n) - (n - 1) / 2) * spacing
    return np.array([[x + a, y + b] for a in g for b in g])


def held_out(with_slow: bool = True) -> list[tuple[Case, int]]:
    """Cases of the kinds users bring, none generated by :func:`cases`, with their
    number of steps: a long pipe through a narrow door, a table through a door, a
    sofa carried by two agents, an 8-box warehouse, a box just off the straight
    line, a 3 × 3 drone grid through a window; and the warehouse at K = 400."""
    pipe = np.array([[-2.0, -0.8], [-2.0, 0.8]])
    thin_door = _wall(0.0, 0.2, -5.0, 5.0, -0.35, 0.35)
    table = _table(1.2, 0.6)
    sofa_agents = np.array([[-2.2, -0.9], [-2.2, 0.9]])
    sofa = np.array([[-2.6, -1.0], [-1.8, -1.0], [-1.8, 1.0], [-2.6, 1.0]])
    boxes = [Obstacle(_v(_table(0.6, 0.6) + [x, y]))
             for x in (-1.5, -0.5, 0.5, 1.5) for y in (-0.9, 0.9)]
    drones = _grid(3, 0.4, -2.2, 0.0)
    window = _wall(0.0, 0.15, -3.5, 3.5, -0.25, 0.85)
    warehouse = Case("warehouse_8_boxes", _pose(table, -3.0, 0.2, 0.0),
                     _pose(table, 3.0, -0.3, 0.4), 8.0,
                     [Region(_v([[-4.0, -2.5], [4.0, -2.5], [4.0, 2.5], [-4.0, 2.5]])),
                      *boxes], True)
    return [
        (Case("door_pipe_1.6_in_0.7", pipe, pipe + [4.0, 0.0], 4.0, [*thin_door], True), 100),
        (Case("table_through_door", _pose(table, -2.2, 0.4, 0.2),
              _pose(table, 2.2, -0.3, -0.3), 5.0, [ROOM, *_wall(0.0, 0.2, -3.5, 3.5,
                                                                -0.4, 0.4)], True), 100),
        (Case("sofa_with_body", sofa_agents, sofa_agents + [4.4, 0.2], 5.0,
              [ROOM, *_wall(0.0, 0.25, -3.5, 3.5, -0.5, 0.5)], True, sofa), 100),
        (warehouse, 120),
        (Case("box_off_the_line", pipe, pipe + [4.5, 0.0], 4.0,
              [Obstacle(_v(_table(0.8, 0.8) + [0.2, 0.15]))], True), 80),
        (Case("drone_grid_window", drones, drones + [4.4, 0.3], 5.0, [ROOM, *window], True),
         100),
    ] + ([(warehouse, 400)] if with_slow else [])


def run_formqp(case: Case, steps: int, mode: str) -> dict[str, Any]:
    t = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            p = plan(case.start, case.goal, case.duration, steps, constraints=case.constraints,
                     body=case.body, mode=mode)
    except InfeasibleError as exc:
        return {"status": "infeasible", "cost": math.nan, "time": time.perf_counter() - t,
                "no_route": "no route exists" in str(exc)}
    except Exception as exc:  # a failure is a result of the benchmark
        return {"status": f"failed: {type(exc).__name__}", "cost": math.nan,
                "time": time.perf_counter() - t}
    wall = time.perf_counter() - t
    ok = p.max_violation <= 1e-6
    return {"status": "ok" if ok else "violates", "cost": p.cost, "time": wall,
            "route_cost": p.route.route_cost if p.route else math.nan}


def run_ipopt(case: Case, steps: int, initial: Any = None, limit: float = 30.0
           ) -> dict[str, Any]:
    t, cpu = time.perf_counter(), time.process_time()
    try:
        r = solve_nonconvex(case.start, case.goal, case.duration, steps,
                            constraints=case.constraints, body=case.body, initial=initial,
                            ipopt_options={"max_wall_time": limit})
    except Exception as exc:
        return {"status": f"failed: {type(exc).__name__}", "cost": math.nan,
                "time": time.perf_counter() - t, "cpu": time.process_time() - cpu}
    wall, cpu = time.perf_counter() - t, time.process_time() - cpu
    if not r.success:
        return {"status": "failed", "cost": math.nan, "time": wall, "cpu": cpu}
    f = make_formation(case.start, case.goal)
    pr = reduced_problem(f, case.duration, steps, 0, case.constraints)
    viol = geometric_violations(Trajectory(f, pr.times, r.centroid, r.heading,
                                           pr.constraints, case.body))
    ok = max(viol.values(), default=0.0) <= 1e-6
    return {"status": "ok" if ok else "violates", "cost": r.cost if ok else math.nan,
            "time": wall, "cpu": cpu}


def _random_start(case: Case, steps: int, rng: np.random.Generator
                  ) -> tuple[np.ndarray, np.ndarray]:
    s = np.linspace(0.0, 1.0, steps + 1)
    c0, c1 = case.start.mean(0), case.goal.mean(0)
    d = c1 - c0
    normal = np.array([-d[1], d[0]]) / max(np.linalg.norm(d), 1e-9)
    bump = rng.uniform(-2.5, 2.5) * np.sin(np.pi * s)
    centroid = c0 + s[:, None] * d + bump[:, None] * normal
    v0, v1 = case.start[1] - case.start[0], case.goal[1] - case.goal[0]
    turn = math.atan2(v0[0] * v1[1] - v0[1] * v1[0], v0 @ v1)
    heading = s * turn + rng.uniform(-math.pi, math.pi) * np.sin(np.pi * s)
    return centroid, heading


def run(case: Case, steps: int, starts: int, seed: int,
        methods: tuple[str, ...] = METHODS) -> None:
    for mode in ("global", "exact", "conservative"):
        if mode in methods:
            case.results[mode] = run_formqp(case, steps, mode)
    if "ipopt" in methods:
        case.results["ipopt"] = run_ipopt(case, steps)
    if "ipopt_best" not in methods:
        return
    rng = np.random.default_rng(seed)
    best: dict[str, Any] = {"status": "failed", "cost": math.nan, "time": 0.0}
    total = 0.0
    for _ in range(starts):
        r = run_ipopt(case, steps, _random_start(case, steps, rng), limit=RANDOM_LIMIT)
        total += r["time"]
        if r["status"] == "ok" and not r["cost"] >= best["cost"]:
            best = dict(r)
    best["time"] = total
    case.results["ipopt_best"] = best
