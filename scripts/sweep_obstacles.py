"""Random obstacle cases: formqp's exact mode next to CasADi/IPOPT on the same
non-convex problem (``formqp.bench.baselines.nonconvex``).

Each case is a random formation of 2 to 4 agents (random shape, size and start and
goal headings) crossing from x = -4 to x = 4 past 1 to 3 random axis-aligned
boxes, with a clearance of 0.05. Both methods start from the unconstrained
optimum. It prints one line per case and a summary: how often formqp's cost is the
same as IPOPT's (to 1e-5), lower or higher, and how often either fails. Both are
local methods, so neither is always the lower one; a case where one fails and the
other does not is worth a look.

    python scripts/sweep_obstacles.py --cases 30 --seed 2
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np

import formqp
from formqp.bench.baselines.nonconvex import solve_nonconvex

SAME = 1e-5


def random_case(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, list]:
    n = int(rng.integers(2, 5))
    shape = rng.normal(size=(n, 2)) * rng.uniform(0.3, 1.0)
    shape -= shape.mean(axis=0)

    def pose(x: float) -> np.ndarray:
        t = rng.uniform(-np.pi, np.pi)
        rot = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
        return np.array([x, rng.uniform(-1.0, 1.0)]) + shape @ rot.T

    start, goal = pose(-4.0), pose(4.0)
    boxes = []
    for _ in range(int(rng.integers(1, 4))):
        cx, cy = rng.uniform(-1.5, 1.5, size=2)
        w, h = rng.uniform(0.2, 1.0, size=2)
        boxes.append(formqp.Obstacle([[cx - w, cy - h], [cx + w, cy - h], [cx + w, cy + h],
                                      [cx - w, cy + h]], clearance=0.05))
    return start, goal, boxes


def _show(value: float | str) -> str:
    return f"{value:.6f}" if isinstance(value, float) else value


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--steps", type=int, default=40, help="K (default 40)")
    ap.add_argument("--duration", type=float, default=8.0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    tally = {"same": 0, "lower": 0, "higher": 0, "formqp only": 0, "ipopt only": 0,
             "neither": 0}
    for case in range(args.cases):
        start, goal, boxes = random_case(rng)
        t0 = time.perf_counter()
        try:
            p = formqp.plan(start, goal, duration=args.duration, steps=args.steps,
                            constraints=boxes)
            ours: float | str = p.cost
            steps = p.scp.iterations if p.scp else 0
        except formqp.FormqpError as exc:
            ours, steps = type(exc).__name__, 0
        t1 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                r = solve_nonconvex(start, goal, args.duration, args.steps, boxes)
                theirs: float | str = r.cost if r.success else r.status
            except RuntimeError:
                theirs = "failed"
        t2 = time.perf_counter()
        if isinstance(ours, float) and isinstance(theirs, float):
            rel = (ours - theirs) / theirs
            verdict = "same" if abs(rel) <= SAME else ("lower" if rel < 0 else "higher")
            gap = f"{rel:+.2e}"
        else:
            verdict = ("formqp only" if isinstance(ours, float) else
                       "ipopt only" if isinstance(theirs, float) else "neither")
            gap = "-"
        tally[verdict] += 1
        print(f"case {case:3d}: N={len(start)} boxes={len(boxes)}  formqp {_show(ours)} "
              f"({steps} steps, {t1 - t0:.2f} s)  IPOPT {_show(theirs)} ({t2 - t1:.2f} s)  "
              f"{gap}  {verdict}", flush=True)
    print()
    print(f"{args.cases} cases, K = {args.steps}: "
          + ", ".join(f"{k} {v}" for k, v in tally.items()))


if __name__ == "__main__":
    main()
