"""A formation tracks a moving goal under disturbances, re-planning every tick.

    python scripts/mpc_demo.py [--ticks 260] [--solver osqp] [--out out/mpc_demo] [--no-gif]

Receding horizon: every tick a :class:`formqp.Replanner` plans from the current pose to
where the goal is now, over the same horizon T; the formation moves along the first
interval of that plan, then a disturbance (a random push and twist of the whole
formation, a rigid motion) moves it off the plan. The goal circles the workspace and
turns, and crosses the workspace's upper wall: a centroid box holds over the near part
of every plan's horizon, and a turn-rate limit over all of it.

Writes ``mpc.png`` (paths, snapshots, per-tick solve times) and ``mpc.gif`` to ``--out``,
and prints each tick's solve time.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.animation import FuncAnimation, PillowWriter

import formqp
from formqp.geometry import rotation_matrix

SHAPE = np.array([[0.0, 0.0], [0.6, 0.35], [0.6, -0.35], [1.2, 0.7], [1.2, -0.7]])
HORIZON, STEPS = 2.0, 40
#: Drawing order of the agents around the formation's outline.
OUTLINE = [0, 2, 4, 3, 1]
#: A workspace whose upper wall (y = 1.2) the goal crosses: the plans keep the centroid
#: inside it for the near part of the horizon (from the second node to 1 s ahead), so
#: the formation slides along the wall while the goal is beyond it.
BOX = ((-3.4, -2.2), (3.4, 1.2))
CONSTRAINTS = (formqp.CentroidBox(lower=BOX[0], upper=BOX[1], start=HORIZON / STEPS, end=1.0),
               formqp.TurnRate(1.2))


def place(centroid: np.ndarray, heading: float) -> np.ndarray:
    body = SHAPE - SHAPE.mean(axis=0)
    return body @ rotation_matrix(heading).T + centroid


def goal_at(t: float) -> np.ndarray:
    """The moving goal: a figure-of-eight through the workspace, facing along it."""
    c = np.array([2.6 * np.sin(0.5 * t), 1.7 * np.sin(1.0 * t)])
    v = np.array([2.6 * 0.5 * np.cos(0.5 * t), 1.7 * 1.0 * np.cos(1.0 * t)])
    return place(c, float(np.arctan2(v[1], v[0])))


def run(ticks: int, solver: str, seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    rp = formqp.Replanner(SHAPE, duration=HORIZON, steps=STEPS, constraints=CONSTRAINTS,
                          solver=solver)
    dt = HORIZON / STEPS
    pose = place(np.array([-2.5, -1.5]), 0.0)
    poses, goals, times, iters, costs, plans = [pose], [], [], [], [], []
    for tick in range(ticks):
        goal = goal_at(tick * dt)
        t0 = time.perf_counter()
        plan = rp.plan(pose, goal)
        times.append(time.perf_counter() - t0)
        iters.append(plan.solution.iterations)
        costs.append(plan.cost)
        goals.append(goal)
        plans.append(plan.centroid.copy())
        print(f"tick {tick:4d}  solve {1e3 * times[-1]:6.3f} ms  {iters[-1]:4d} it  "
              f"cost {plan.cost:9.4f}  {plan.solution.status.value}")
        # Apply the first interval, then a random push and twist of the whole formation.
        moved = plan.at(dt)
        centre = moved.mean(axis=0)
        twist = rotation_matrix(rng.normal(0.0, 0.02))
        pose = (moved - centre) @ twist.T + centre + rng.normal(0.0, 0.02, size=2)
        poses.append(pose)
    return {"poses": np.array(poses), "goals": np.array(goals), "times": np.array(times),
            "iterations": np.array(iters), "costs": np.array(costs),
            "plans": np.array(plans)}


def figure(out: dict[str, np.ndarray], path: Path, solver: str) -> None:
    poses, goals = out["poses"], out["goals"]
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(13, 5.2),
                                 gridspec_kw={"width_ratios": [1.35, 1.0]})
    (lo_x, lo_y), (hi_x, hi_y) = BOX
    ax.add_patch(plt.Rectangle((lo_x, lo_y), hi_x - lo_x, hi_y - lo_y, fill=False,
                               ls="--", color="0.5", label="centroid box (near horizon)"))
    ax.plot(goals.mean(axis=1)[:, 0], goals.mean(axis=1)[:, 1], color="tab:red", lw=1,
            alpha=0.6, label="goal centroid")
    for i in range(SHAPE.shape[0]):
        ax.plot(poses[:, i, 0], poses[:, i, 1], lw=0.8, color="tab:blue", alpha=0.5)
    for k in range(0, len(goals), max(1, len(goals) // 8)):
        ax.fill(*poses[k][OUTLINE].T, color="tab:blue", alpha=0.3)
        ax.plot(*poses[k].T, ".", color="tab:blue", ms=3)
        ax.fill(*goals[k][OUTLINE].T, color="tab:red", alpha=0.15)
        ax.plot(*out["plans"][k].T, color="tab:green", lw=0.8, alpha=0.8)
    ax.plot([], [], color="tab:blue", lw=0.8, label="agent paths (applied, disturbed)")
    ax.plot([], [], color="tab:green", lw=0.8, label="planned centroid, some ticks")
    ax.set_aspect("equal")
    ax.set_title(f"receding horizon T = {HORIZON} s, K = {STEPS}, {len(goals)} ticks")
    ax.legend(loc="upper left", fontsize=8)
    ticks = np.arange(len(out["times"]))
    bx.plot(ticks, 1e3 * out["times"], color="tab:blue", lw=0.9, label="solve time [ms]")
    bx.set_xlabel("tick")
    bx.set_ylabel("re-plan time per tick [ms]")
    # Log scale: on a busy machine a few ticks wait for the CPU many times longer.
    bx.set_yscale("log")
    bx.axhline(1e3 * float(np.median(out["times"])), color="tab:blue", ls=":", lw=0.8)
    bx.grid(alpha=0.3)
    cx = bx.twinx()
    cx.plot(ticks, out["iterations"], color="tab:orange", lw=0.7, alpha=0.7)
    cx.set_ylabel(f"{solver} iterations", color="tab:orange")
    bx.set_title(f"Replanner ({solver}): median {1e3 * np.median(out['times']):.2f} ms")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def animation(out: dict[str, np.ndarray], path: Path) -> None:
    poses, goals, plans = out["poses"], out["goals"], out["plans"]
    fig, ax = plt.subplots(figsize=(6.4, 4.6))
    (lo_x, lo_y), (hi_x, hi_y) = BOX
    ax.add_patch(plt.Rectangle((lo_x, lo_y), hi_x - lo_x, hi_y - lo_y, fill=False,
                               ls="--", color="0.5"))
    ax.set_xlim(lo_x - 1.2, hi_x + 1.2)
    ax.set_ylim(lo_y - 1.2, hi_y + 1.2)
    ax.set_aspect("equal")
    body = ax.fill(*poses[0][OUTLINE].T, color="tab:blue", alpha=0.5)[0]
    target = ax.fill(*goals[0][OUTLINE].T, color="tab:red", alpha=0.3)[0]
    (route,) = ax.plot([], [], color="tab:green", lw=1)
    (trail,) = ax.plot([], [], color="tab:blue", lw=0.6, alpha=0.6)
    label = ax.set_title("")

    def frame(k: int) -> tuple:
        body.set_xy(poses[k][OUTLINE])
        target.set_xy(goals[k][OUTLINE])
        route.set_data(plans[k][:, 0], plans[k][:, 1])
        trail.set_data(poses[:k + 1].mean(axis=1)[:, 0], poses[:k + 1].mean(axis=1)[:, 1])
        label.set_text(f"tick {k}: re-plan {1e3 * out['times'][k]:.2f} ms")
        return body, target, route, trail, label

    frames = range(0, len(goals), 2)
    FuncAnimation(fig, frame, frames=frames, blit=False).save(
        path, writer=PillowWriter(fps=12))
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=260)
    parser.add_argument("--solver", default="osqp")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--out", type=Path, default=Path("out/mpc_demo"))
    parser.add_argument("--no-gif", action="store_true")
    args = parser.parse_args()
    out = run(args.ticks, args.solver, args.seed)
    args.out.mkdir(parents=True, exist_ok=True)
    figure(out, args.out / "mpc.png", args.solver)
    if not args.no_gif:
        animation(out, args.out / "mpc.gif")
    t = 1e3 * out["times"]
    print(f"\n{args.ticks} ticks with {args.solver}: re-plan median {statistics.median(t):.3f} ms, "
          f"95th percentile {np.percentile(t, 95):.3f} ms, max {t.max():.3f} ms (the first "
          f"tick starts cold); wrote {args.out / 'mpc.png'}"
          + ("" if args.no_gif else f" and {args.out / 'mpc.gif'}"))


if __name__ == "__main__":
    main()
