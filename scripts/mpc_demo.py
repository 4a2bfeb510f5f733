"""A formation tracks a moving goal under disturbances, re-planning every tick.

    python scripts/mpc_demo.py [--ticks 260] [--solver osqp] [--out out/mpc_demo] [--no-gif]
    python scripts/mpc_demo.py --scene door [--ticks 40] [--out out/mpc_demo]

Receding horizon: every tick a :class:`formqp.Replanner` plans from the current pose to
where the goal is now, over the same horizon T; the formation moves along the first
interval of that plan, then a disturbance (a random push and twist of the whole
formation, a rigid motion) moves it off the plan. The goal circles the workspace and
turns, and crosses the workspace's upper wall: a centroid box holds over the near part
of every plan's horizon, and a turn-rate limit over all of it.

Writes ``mpc.png`` (paths, snapshots, per-tick solve times) and ``mpc.gif`` to ``--out``,
and prints each tick's solve time.

``--scene door``: a triangle of robots re-plans through a door in a wall (K = 50)
towards a goal beyond it, moving two intervals along each plan. Each tick is timed,
and so is a cold :func:`formqp.plan` of the same motion, side by side in one run; it
prints their ratio and checks every tick's plan on the dense check. Writes
``door.png``.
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


DOOR_SHAPE = np.array([[-0.5, 0.0], [0.5, 0.0], [0.0, 0.3]])
DOOR_ROOM = formqp.Region([(-3.5, -3.0), (3.5, -3.0), (3.5, 3.0), (-3.5, 3.0)])
#: A wall at x = 0 with a door 0.9 m wide; the triangle is 1 m wide.
DOOR_WALL = (formqp.Obstacle([(-0.1, 0.45), (0.1, 0.45), (0.1, 3.0), (-0.1, 3.0)]),
             formqp.Obstacle([(-0.1, -3.0), (0.1, -3.0), (0.1, -0.45), (-0.1, -0.45)]))


def door(ticks: int, solver: str, path: Path) -> None:
    """Re-planning through the door: tick time against a cold plan of the same motion."""
    T, K = 4.0, 50
    cons = [DOOR_ROOM, *DOOR_WALL]
    rp = formqp.Replanner(DOOR_SHAPE, T, K, constraints=cons, solver=solver)
    pose, goal = DOOR_SHAPE + [-2.5, 1.2], DOOR_SHAPE + [2.5, -0.8]
    warm, cold, centroids = [], [], []
    for tick in range(ticks):
        t0 = time.perf_counter()
        p = rp.plan(pose, goal)
        t_tick = time.perf_counter() - t0
        t0 = time.perf_counter()
        q = formqp.plan(pose, goal, T, K, constraints=cons, solver=solver)
        t_cold = time.perf_counter() - t0
        if p.max_violation > 1e-9 or p.solution.status.value != "optimal":
            raise SystemExit(f"tick {tick}: the plan fails the dense check "
                             f"({p.max_violation:.3g} m, {p.solution.status.value})")
        if tick:  # the first tick is the cold plan itself
            warm.append(t_tick)
            cold.append(t_cold)
        centroids.append(p.centroid.copy())
        print(f"tick {tick:3d}  re-plan {1e3 * t_tick:7.1f} ms  cold {1e3 * t_cold:7.1f} ms  "
              f"ratio {t_cold / t_tick:5.1f}x  cost {p.cost:.5f} (cold {q.cost:.5f})  "
              f"{p.scp.iterations if p.scp else 0} convex steps")
        pose = p.at(2 * T / K)
    ratio = np.array(cold) / np.array(warm)
    print(f"\n{ticks} ticks at K = {K} through the door with {rp.solver}: re-plan median "
          f"{1e3 * np.median(warm):.1f} ms, cold plan median {1e3 * np.median(cold):.1f} ms; "
          f"cold / re-plan: median {np.median(ratio):.1f}x, smallest {ratio.min():.1f}x; "
          f"{rp._clutter.cold if rp._clutter else 0} tick(s) planned cold; every tick "
          f"passed the dense check")
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 4.8))
    for obstacle in DOOR_WALL:
        ax.fill(*obstacle.array.T, color="0.4")
    for c in centroids[::max(1, ticks // 10)]:
        ax.plot(*c.T, color="tab:green", lw=0.8)
    ax.set_aspect("equal")
    ax.set_title("planned centroid, some ticks")
    bx.plot(1e3 * np.array(warm), label="re-plan tick")
    bx.plot(1e3 * np.array(cold), label="cold plan, same motion")
    bx.set_yscale("log")
    bx.set_xlabel("tick")
    bx.set_ylabel("ms")
    bx.legend()
    bx.set_title(f"median ratio {np.median(ratio):.1f}x")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", choices=("track", "door"), default="track")
    parser.add_argument("--ticks", type=int, default=None)
    parser.add_argument("--solver", default="osqp")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--out", type=Path, default=Path("out/mpc_demo"))
    parser.add_argument("--no-gif", action="store_true")
    args = parser.parse_args()
    if args.scene == "door":
        door(args.ticks or 40, "auto" if args.solver == "osqp" else args.solver,
             args.out / "door.png")
        return
    args.ticks = args.ticks or 260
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
