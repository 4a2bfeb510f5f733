"""Benchmark of the core planner, measured side by side in one run.

    python scripts/bench_core.py [--repeats R] [--quick] [--targets-only | --replanner-only]
                                 [--before DIR [--before-only]]

1. The reference problem (4 agents, T = 2, a centroid box on [0.5, 1.5] s and a turn
   limit on [0, 1] s, both binding): the default plan (``solver="auto"``: build, solve,
   recovery, checks) against an independent cvxpy + CLARABEL model of the same problem
   written here, K = 100 and 1000; costs compared. Then formqp's own share of the default
   plan (whole plan minus the backend's setup and solve), and each backend and form
   (Clarabel lifted / plain, PIQP, OSQP) on the same plan.
2. Flat in N: the QP part (assembly + solve) at N = 10 000 against N = 2
   (K = 1000); the whole plan at N = 10 000, K = 1000, and its time per N·K.
3. Reduced QP against the full 2N-state problem by CasADi/IPOPT, K = 200.
4. Replanner (OSQP, Clarabel, PIQP) against a cold formqp.plan with the same solver, tick
   by tick of a control loop, K = 50 and 100.
5. One plan at N = 100 000, K = 1000 with its checks, never holding the positions array:
   time and peak memory.
6. The checks at scale (N = 10 000 and 100 000, K = 1000, CentroidSpeed and TurnRate,
   inactive): the plan, the distance check, the violations, and the former violations
   (a rigid fit of every agent at every sample; at N = 100 000 only with
   ``--old-checks-at-scale``, about a minute).
7. formqp's own share of a Replanner tick at K = 50 (tick − backend update and solve):
   PIQP on linear rows, Clarabel with a speed cone; the cost gap to a cold plan.

8. With ``--before DIR``: import and a first plan in a new process, the default plan (K = 100,
   1000) and both ticks of section 7,
   CPU time per call, of the formqp under DIR (an earlier commit, e.g.
   ``git archive <commit> formqp | tar -x -C DIR``) against this one, in alternating
   child processes.

``--checks-only``, ``--ticks-only`` and ``--before-only`` run sections 6, 7 and 8 alone.

Each timing is the median of R runs; runs of the things compared are
interleaved so that machine noise hits both alike.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import numpy as np

import formqp
from formqp.bench.baselines.full_problem import solve_full
from formqp.model.problem import reduced_problem
from formqp.qp.assembly import assemble
from formqp.solvers import get_solver


def motion(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    start = rng.normal(size=(n, 2)) * 2.0
    start -= start.mean(axis=0)
    angle = 1.2
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    goal = (start - start.mean(0)) @ rot.T + start.mean(0) + [6.0, 2.0]
    return start, goal


CONSTRAINTS = (
    formqp.CentroidSpeed(5.0, end=0.5),
    formqp.TurnRate(1.0, start=0.5),
    formqp.CentroidBox(lower=(-10.0, -1.0), upper=(10.0, 3.0)),
    formqp.Waypoint(0.3, centroid=(1.0, 0.6)),
)


def full_plan(start, goal, steps, solver="auto", settings=None, constraints=CONSTRAINTS):
    plan = formqp.plan(start, goal, 1.0, steps, solver=solver, constraints=constraints,
                       settings=settings)
    # Recovery and checks are part of the job: touch them.
    _ = plan.positions, plan.distance_error, plan.goal_error
    return plan


def timed(fn: Callable[[], object]) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def side_by_side(fns: dict[str, Callable[[], object]], repeats: int,
                 cpu: dict[str, float] | None = None) -> dict[str, float]:
    """Median wall time of each function, run in interleaved rounds; ``cpu`` receives
    the median CPU time of the process (all its threads) for each."""
    for fn in fns.values():  # warm up imports and caches
        fn()
    samples: dict[str, list[float]] = {k: [] for k in fns}
    cpus: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(repeats):
        for key, fn in fns.items():
            c0 = time.process_time()
            samples[key].append(timed(fn))
            cpus[key].append(time.process_time() - c0)
    if cpu is not None:
        cpu.update({k: statistics.median(v) for k, v in cpus.items()})
    return {k: statistics.median(v) for k, v in samples.items()}


ISSUE_CONSTRAINTS = (
    formqp.CentroidBox(lower=(-10.0, -10.0), upper=(10.0, 0.8), start=0.5, end=1.5),
    formqp.TurnRate(0.5, start=0.0, end=1.0),
)
ISSUE_DURATION = 2.0


def reference_plan(start, goal, steps, solver="auto"):
    plan = formqp.plan(start, goal, ISSUE_DURATION, steps, solver=solver,
                       constraints=ISSUE_CONSTRAINTS)
    _ = plan.positions, plan.distance_error, plan.goal_error
    return plan


def cvxpy_model(start, goal, steps) -> float:
    """The same problem written directly in cvxpy (nodes as unknowns), solved by
    CLARABEL; returns the cost. Only the formation's geometry is taken from formqp."""
    import cvxpy as cp

    f = formqp.make_formation(start, goal)
    times = np.linspace(0.0, ISSUE_DURATION, steps + 1)
    h = ISSUE_DURATION / steps
    c = cp.Variable((steps + 1, 2))
    th = cp.Variable(steps + 1)
    box, turn = ISSUE_CONSTRAINTS
    nodes = np.flatnonzero(box.node_mask(times))
    steps_in = np.flatnonzero(turn.interval_mask(times))
    cons = [c[0] == f.start_centroid, th[0] == 0.0, c[steps] == f.goal_centroid,
            th[steps] == f.heading_change(),
            c[nodes] >= np.asarray(box.lower)[None], c[nodes] <= np.asarray(box.upper)[None],
            cp.abs(th[steps_in + 1] - th[steps_in]) <= turn.max * h]
    cost = (f.mass * cp.sum_squares(c[1:] - c[:-1])
            + f.inertia * cp.sum_squares(th[1:] - th[:-1])) / (2.0 * h)
    problem = cp.Problem(cp.Minimize(cost), cons)
    problem.solve(solver="CLARABEL")
    return float(problem.value)


def bench_default(repeats: int) -> None:
    print("\n## default plan vs an independent cvxpy + CLARABEL model (reference problem)\n")
    print("Wall time, and CPU time of the process (on a loaded machine the wall time of a "
          "call also holds the time other jobs had the cores).\n")
    print("| K | default plan (backend) [ms] | cvxpy + CLARABEL [ms] | ratio | CPU [ms]: plan "
          "/ cvxpy | CPU ratio | target | cost difference (relative) |")
    print("|---|---|---|---|---|---|---|---|")
    start, goal = motion(4)
    for steps, target in ((100, 10.0), (1000, 5.0)):
        plan = reference_plan(start, goal, steps)
        free = formqp.closed_form(start, goal, ISSUE_DURATION, steps).cost
        assert plan.cost > free * 1.001, "the constraints must bind"
        ref = cvxpy_model(start, goal, steps)
        cpu: dict[str, float] = {}
        t = side_by_side({"plan": lambda s=steps: reference_plan(start, goal, s),
                          "cvxpy": lambda s=steps: cvxpy_model(start, goal, s)}, repeats, cpu)
        diff = abs(plan.cost - ref) / max(1.0, abs(ref))
        ratio = t["cvxpy"] / t["plan"]
        print(f"| {steps} | {1e3 * t['plan']:.2f} ({plan.solution.solver}) | "
              f"{1e3 * t['cvxpy']:.1f} | {ratio:.1f}x | {1e3 * cpu['plan']:.2f} / "
              f"{1e3 * cpu['cvxpy']:.1f} | {cpu['cvxpy'] / cpu['plan']:.1f}x | {target:.0f}x "
              f"{'met' if ratio >= target else 'not met'} (wall) | {diff:.1e} |")


def bench_overhead(repeats: int) -> None:
    from formqp.solvers import clarabel_backend

    print("\n## formqp's own share of a plan (whole plan − backend setup − solve)\n")
    print("| K | backend / form | whole plan [ms] | setup + solve [ms] | iterations | "
          "formqp's share | target |")
    print("|---|---|---|---|---|---|---|")
    start, goal = motion(4)
    default = clarabel_backend.LIFTED
    runs = [("auto (default)", "auto", default), ("piqp", "piqp", default),
            ("clarabel lifted", "clarabel", True), ("clarabel plain", "clarabel", False),
            ("osqp", "osqp", default)]
    for steps, target in ((100, 0.20), (1000, 0.10)):
        whole: dict[str, list[float]] = {label: [] for label, _, _ in runs}
        inner: dict[str, list[float]] = {label: [] for label, _, _ in runs}
        iters: dict[str, int] = {}
        # Interleaved: every backend and form once per round, so load hits all alike.
        for _ in range(repeats + 1):
            for label, solver, lifted in runs:
                clarabel_backend.LIFTED = lifted
                t0 = time.perf_counter()
                plan = reference_plan(start, goal, steps, solver)
                whole[label].append(time.perf_counter() - t0)
                inner[label].append(plan.solution.setup_time + plan.solution.solve_time)
                iters[label] = plan.solution.iterations
        clarabel_backend.LIFTED = default
        for label, solver, _ in runs:
            w = statistics.median(whole[label][1:])  # the first round warms up
            i = statistics.median(inner[label][1:])
            share = (w - i) / w
            mark = (f"{target:.0%} {'met' if share <= target else 'not met'}"
                    if solver == "auto" else "")
            print(f"| {steps} | {label} | {1e3 * w:.2f} | {1e3 * i:.2f} | {iters[label]} | "
                  f"{share:.0%} | {mark} |")


def qp_part(start, goal, steps):
    problem = reduced_problem(formqp.make_formation(start, goal), 1.0, steps, 0, CONSTRAINTS)
    return get_solver("auto")(assemble(problem))


def bench_agents(repeats: int, big: int) -> None:
    print(f"\n## flat in N (K = 1000, auto: Clarabel for the cones, {len(CONSTRAINTS)} "
          "constraints)\n")
    small, large = motion(2), motion(big)
    # Only the formation geometry differs; build it outside the timed QP part.
    t = side_by_side({"N=2": lambda: qp_part(*small, 1000),
                      f"N={big}": lambda: qp_part(*large, 1000)}, repeats)
    print(f"QP part (assembly + solve): N=2 {1e3 * t['N=2']:.1f} ms, N={big} "
          f"{1e3 * t[f'N={big}']:.1f} ms, ratio {t[f'N={big}'] / t['N=2']:.2f}")
    print("\nwhole plan (formation + QP + recovery of all positions + distance and goal checks):\n")
    print("| N | K | time [ms] | ns per agent-node |")
    print("|---|---|---|---|")
    for n in (big // 10, big // 3, big):
        for steps in (250, 500, 1000):
            s, g = motion(n)
            sec = side_by_side({"plan": lambda s=s, g=g, k=steps: full_plan(s, g, k)},
                               max(1, repeats // 2))["plan"]
            print(f"| {n} | {steps} | {1e3 * sec:.0f} | {1e9 * sec / (n * (steps + 1)):.1f} |")


def bench_full(repeats: int, sizes: tuple[int, ...]) -> None:
    print("\n## reduced QP vs the full 2N-state problem (IPOPT), K = 200, no constraints\n")
    print("| N | reduced plan [ms] | full IPOPT [ms] | ratio | cost gap (reduced − full) |")
    print("|---|---|---|---|---|")
    for n in sizes:
        start, goal = motion(n, seed=n)
        reduced = full_plan(start, goal, 200, constraints=())
        full = solve_full(start, goal, 1.0, 200)
        t = side_by_side({
            "reduced": lambda s=start, g=goal: full_plan(s, g, 200, constraints=()),
            "full": lambda s=start, g=goal: solve_full(s, g, 1.0, 200),
        }, repeats if n <= 30 else 1)
        print(f"| {n} | {1e3 * t['reduced']:.2f} | {1e3 * t['full']:.0f} | "
              f"{t['full'] / t['reduced']:.0f}x | {reduced.cost - full.cost:.2e} "
              f"({full.status}) |")


# ---------------------------------------------------------------------------
# Re-planning in a control loop, and one very large plan

#: The control-loop problem: 4 agents, T = 2 s, a centroid box on [0.5, 1.5] s and a
#: turn-rate limit on [0, 1] s.
LOOP_SHAPE = np.array([[0.0, 0.0], [0.8, 0.0], [0.8, 0.5], [0.0, 0.5]])
LOOP_CONSTRAINTS = (
    formqp.CentroidBox(lower=(-1.0, -1.0), upper=(1.6, 1.6), start=0.5, end=1.5),
    formqp.TurnRate(0.8, start=0.0, end=1.0),
)


def loop_goal(tick: int, dt: float = 0.02) -> np.ndarray:
    """The goal of the control loop at a tick: it circles and turns."""
    from formqp.geometry import rotation_matrix

    t = tick * dt
    body = LOOP_SHAPE - LOOP_SHAPE.mean(axis=0)
    return (body @ rotation_matrix(1.2 + 0.8 * np.sin(0.4 * t)).T
            + [2.5 + np.cos(0.6 * t), 1.0 + np.sin(0.6 * t)])


def push(pose: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A random rigid disturbance of a pose: a twist about its centroid and a shift."""
    from formqp.geometry import rotation_matrix

    centre = pose.mean(axis=0)
    return ((pose - centre) @ rotation_matrix(rng.normal(0.0, 0.01)).T + centre
            + rng.normal(0.0, 0.01, size=2))


def bench_replanner(ticks: int) -> None:
    print(f"\n## Replanner against cold formqp.plan, {ticks} ticks of a control loop, "
          "side by side\n")
    print("4 agents, T = 2 s, centroid box on [0.5, 1.5] s, turn-rate limit on [0, 1] s. "
          "Each tick plans from the current pose to the goal's, moves along the plan's first "
          "interval and is pushed at random; the cold plan solves the same start and goal. "
          "Medians per tick, and the fastest tick of each.\n")
    print("| solver | K | Replanner [ms] | cold plan [ms] | ratio | best of each [ms] | "
          "best ratio | max rel. cost gap | iterations (re / cold) | ticks with a binding "
          "constraint |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for solver in ("osqp", "clarabel", "piqp"):
        for steps in (50, 100):
            rng = np.random.default_rng(7)
            rp = formqp.Replanner(LOOP_SHAPE, duration=2.0, steps=steps,
                                  constraints=LOOP_CONSTRAINTS, solver=solver)
            start = LOOP_SHAPE - LOOP_SHAPE.mean(axis=0)
            rp.plan(start, loop_goal(0))  # the first plan of a session starts cold
            fast, slow, gaps, its, bind = [], [], [], [], 0
            for tick in range(ticks):
                goal = loop_goal(tick)
                t0 = time.perf_counter()
                warm = rp.plan(start, goal)
                t1 = time.perf_counter()
                cold = formqp.plan(start, goal, 2.0, steps, solver=solver,
                                   constraints=LOOP_CONSTRAINTS)
                t2 = time.perf_counter()
                fast.append(t1 - t0)
                slow.append(t2 - t1)
                gaps.append(abs(warm.cost - cold.cost) / cold.cost)
                its.append((warm.solution.iterations, cold.solution.iterations))
                free = formqp.closed_form(start, goal, 2.0, steps).cost
                bind += cold.cost > free * (1.0 + 1e-6)
                start = push(warm.at(warm.times[1]), rng)
            f, c = statistics.median(fast), statistics.median(slow)
            # The fastest tick of each is what an unloaded core gives.
            bf, bc = min(fast), min(slow)
            print(f"| {solver} | {steps} | {1e3 * f:.3f} | {1e3 * c:.2f} | {c / f:.1f}x | "
                  f"{1e3 * bf:.3f} / {1e3 * bc:.2f} | {bc / bf:.1f}x | "
                  f"{max(gaps):.1e} | {statistics.median(i for i, _ in its):.0f} / "
                  f"{statistics.median(j for _, j in its):.0f} | {bind} of {ticks} |")


def bench_scale(n: int, steps: int, repeats: int) -> None:
    import resource
    import tracemalloc

    print(f"\n## one plan at N = {n}, K = {steps} without the positions array\n")
    start, goal = motion(n)

    def job() -> formqp.Plan:
        plan = formqp.plan(start, goal, 1.0, steps, constraints=CONSTRAINTS)
        _ = plan.distance_error, plan.goal_error, plan.start_error, plan.agent(n - 1)
        return plan

    walls, cpus = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        plan = job()
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    tracemalloc.start()
    job()
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    whole = 16 * n * (steps + 1)
    print(f"plan + distance bound + goal and start errors + one agent's path: "
          f"wall {statistics.median(walls):.2f} s (median of {repeats}), "
          f"CPU {statistics.median(cpus):.2f} s; distance error {plan.distance_error:.1e}, "
          f"goal error {plan.goal_error:.1e}")
    print(f"peak traced memory of one such plan {peak / 2**20:.0f} MiB (the positions array "
          f"would be {whole / 2**30:.2f} GiB); process peak RSS "
          f"{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**10:.0f} MiB")


# ---------------------------------------------------------------------------
# The checks at scale, and formqp's share of a re-planning tick

SCALE_CONSTRAINTS = (formqp.CentroidSpeed(100.0), formqp.TurnRate(6.0))


def former_violations(path: formqp.Plan, samples: int = 8) -> dict[str, float]:
    """The violations as they were computed before the poses were fitted once: a rigid
    fit of every agent at every sample time (nodes, samples, window edges), and again
    at the nodes."""
    from formqp.recovery import checks

    times, h = path.times, float(path.times[1] - path.times[0])
    frac = (np.arange(samples) + 0.5) / samples
    edges = [t for c in path.constraints if not isinstance(c, formqp.Waypoint)
             for t in c.window(path.duration)]
    dense = np.unique(np.concatenate([times, (times[:-1, None] + h * frac).ravel(),
                                      np.clip(edges, 0.0, path.duration)]))
    centroid, heading = checks._poses(path, dense)
    node_c, node_th = checks._poses(path, times)
    at = checks._Samples(path, dense, centroid, heading, node_c, node_th, h)
    return {c.label(): checks.CHECKS[type(c)][0](c, at) for c in path.constraints}


def bench_checks(sizes: tuple[int, ...], old_up_to: int, steps: int = 1000) -> None:
    import dataclasses

    print(f"\n## the checks at scale (K = {steps}, CentroidSpeed and TurnRate, inactive)\n")
    print("| N | plan [s] | distance_error [s] | violations alone [s] | violations after "
          "distance_error [s] | former violations [s] | violations / distance | "
          "former / now |")
    print("|---|---|---|---|---|---|---|---|")
    for n in sizes:
        start, goal = motion(n)
        t0 = time.perf_counter()
        plan = formqp.plan(start, goal, 1.0, steps, constraints=SCALE_CONSTRAINTS)
        t_plan = time.perf_counter() - t0
        # Fresh copies, so that nothing cached by one timing serves another.
        a, b, c = (dataclasses.replace(plan) for _ in range(3))
        t_dist = timed(lambda a=a: a.distance_error)
        t_alone = timed(lambda b=b: b.violations)
        t_after = timed(lambda a=a: a.violations)
        now = b.violations
        if n <= old_up_to:
            t_old = timed(lambda c=c: former_violations(c))
            old = former_violations(c)
            assert all(abs(now[k] - old[k]) <= 1e-9 * max(1.0, abs(old[k])) for k in old)
            former, ratio = f"{t_old:.2f}", f"{t_old / t_alone:.0f}x"
        else:
            former = ratio = "not run"
        print(f"| {n} | {t_plan:.2f} | {t_dist:.2f} | {t_alone:.2f} | {t_after:.3f} | "
              f"{former} | {t_alone / t_dist:.2f} | {ratio} |")


def bench_ticks(ticks: int, steps: int = 50) -> None:
    print(f"\n## formqp's own share of a Replanner tick (K = {steps}, {ticks} ticks)\n")
    print("Share = (tick − the backend's update and solve, as the Solution reports them) / "
          "tick, medians over the ticks; the cost gap is to a cold formqp.plan of the same "
          "start and goal.\n")
    print("| solver | rows | tick [ms] | backend [ms] | formqp's share | target | "
          "tick target | max rel. cost gap |")
    print("|---|---|---|---|---|---|---|---|")
    cone = (*LOOP_CONSTRAINTS, formqp.CentroidSpeed(5.0))
    for solver, constraints, label, target, tick_target in (
            ("piqp", LOOP_CONSTRAINTS, "linear (box, turn rate)", 0.25, None),
            ("clarabel", cone, "box, turn rate, speed cone", 0.20, 1e-3)):
        rng = np.random.default_rng(7)
        rp = formqp.Replanner(LOOP_SHAPE, duration=2.0, steps=steps, constraints=constraints,
                              solver=solver)
        start = LOOP_SHAPE - LOOP_SHAPE.mean(axis=0)
        rp.plan(start, loop_goal(0))
        whole, inner, gaps = [], [], []
        for tick in range(ticks):
            goal = loop_goal(tick)
            t0 = time.perf_counter()
            warm = rp.plan(start, goal)
            whole.append(time.perf_counter() - t0)
            inner.append(warm.solution.setup_time + warm.solution.solve_time)
            if tick % 10 == 0:
                cold = formqp.plan(start, goal, 2.0, steps, solver=solver,
                                   constraints=constraints)
                gaps.append(abs(warm.cost - cold.cost) / cold.cost)
            start = push(warm.at(warm.times[1]), rng)
        w, i = statistics.median(whole), statistics.median(inner)
        share = (w - i) / w
        mark = f"{target:.0%} {'met' if share <= target else 'not met'}"
        tick_mark = ("" if tick_target is None else
                     f"{1e3 * tick_target:.0f} ms {'met' if w <= tick_target else 'not met'}")
        print(f"| {solver} | {label} | {1e3 * w:.3f} | {1e3 * i:.3f} | {share:.0%} | {mark} | "
              f"{tick_mark} | {max(gaps):.1e} |")


#: One workload of the before/after section, run in a child process: it imports formqp
#: from the PYTHONPATH it is given and prints the CPU seconds per call.
_WORKLOAD = r"""
import json, sys, time
T0, C0 = time.perf_counter(), time.process_time()
import numpy as np
sys.path.insert(0, sys.argv[3])
import formqp
from pathlib import Path
# The tree under test, not one found on the way (such as the current directory's).
assert Path(formqp.__file__).resolve().is_relative_to(Path(sys.argv[4]).resolve()), \
    formqp.__file__
kind, n = sys.argv[1], int(sys.argv[2])
if kind == "first":
    # A new process: import formqp and make its first plan (what a script pays once).
    formqp.plan([(0, 0), (0, 1)], [(0.5, 0), (1, 3 ** 0.5 / 2)], 1.0, 100,
                constraints=[formqp.TurnRate(1.0)])
    print(json.dumps([time.process_time() - C0, 0.0]))
    sys.exit()
from bench_core import (LOOP_CONSTRAINTS, LOOP_SHAPE, loop_goal, motion, push,
                        reference_plan)
if kind.startswith("plan"):
    steps = int(kind[4:])
    start, goal = motion(4)
    reference_plan(start, goal, steps)
    c0 = time.process_time()
    for _ in range(n):
        reference_plan(start, goal, steps)
    print(json.dumps([(time.process_time() - c0) / n, 0.0]))
else:
    cons = (LOOP_CONSTRAINTS if kind == "piqp"
            else (*LOOP_CONSTRAINTS, formqp.CentroidSpeed(5.0)))
    rp = formqp.Replanner(LOOP_SHAPE, duration=2.0, steps=50, constraints=cons, solver=kind)
    start = LOOP_SHAPE - LOOP_SHAPE.mean(axis=0)
    rp.plan(start, loop_goal(0))
    rng = np.random.default_rng(7)
    whole = inner = 0.0
    for tick in range(n):
        goal = loop_goal(tick)
        c0 = time.process_time()
        warm = rp.plan(start, goal)
        whole += time.process_time() - c0
        inner += warm.solution.setup_time + warm.solution.solve_time
        start = push(warm.at(warm.times[1]), rng)
    print(json.dumps([whole / n, inner / n]))
"""


def bench_before(before: str, rounds: int) -> None:
    """The default plan (K = 100, 1000) and a re-planning tick (K = 50), CPU time per
    call, of the formqp under ``before`` (a checkout of an earlier commit) and of this
    one, in alternating child processes so that load hits both alike."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    here = Path(__file__).resolve()
    roots = {"before": str(Path(before).resolve()), "after": str(here.parent.parent)}
    print(f"\n## before ({roots['before']}) and after, alternating processes, {rounds} "
          "rounds\n")
    print("CPU time per call, medians over the rounds; a tick's backend share as its "
          "Solution reports it.\n")
    print("| workload | before [ms] | after [ms] | before / after | formqp's share "
          "before → after |")
    print("|---|---|---|---|---|")
    for kind, n, label in (("first", 1, "import formqp and a first plan, new process"),
                           ("plan100", 200, "default plan, K = 100"),
                           ("plan1000", 30, "default plan, K = 1000"),
                           ("piqp", 1000, "tick, PIQP, linear rows, K = 50"),
                           ("clarabel", 400, "tick, Clarabel, speed cone, K = 50")):
        out: dict[str, list[tuple[float, float]]] = {k: [] for k in roots}
        for _ in range(rounds):
            for key, root in roots.items():
                env = {**os.environ, "PYTHONPATH": root}
                # -P: no current directory on sys.path, which would shadow ``root``
                # when run from a source tree.
                done = subprocess.run([sys.executable, "-P", "-c", _WORKLOAD, kind, str(n),
                                       str(here.parent), root], env=env, capture_output=True,
                                      text=True, check=True)
                whole, inner = (float(v) for v in
                                done.stdout.strip().splitlines()[-1][1:-1].split(","))
                out[key].append((whole, inner))
        med = {k: (statistics.median(w for w, _ in v), statistics.median(i for _, i in v))
               for k, v in out.items()}
        (wb, ib), (wa, ia) = med["before"], med["after"]
        share = "" if kind in ("first", "plan100", "plan1000") else \
            f"{(wb - ib) / wb:.0%} → {(wa - ia) / wa:.0%}"
        print(f"| {label} | {1e3 * wb:.3f} | {1e3 * wa:.3f} | {wb / wa:.2f}x | {share} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--quick", action="store_true", help="small sizes, for a smoke run")
    parser.add_argument("--targets-only", action="store_true",
                        help="only the cvxpy comparison and formqp's share")
    parser.add_argument("--replanner-only", action="store_true",
                        help="only the Replanner against cold plans (section 4)")
    parser.add_argument("--checks-only", action="store_true",
                        help="only the checks at scale (section 6)")
    parser.add_argument("--ticks-only", action="store_true",
                        help="only formqp's share of a re-planning tick (section 7)")
    parser.add_argument("--old-checks-at-scale", action="store_true",
                        help="also time the former violations at N = 100 000 (a minute)")
    parser.add_argument("--before", metavar="DIR",
                        help="also run section 8: this formqp against the one under DIR (a "
                             "checkout of an earlier commit, e.g. made by git archive)")
    parser.add_argument("--before-only", action="store_true",
                        help="only section 8 (needs --before)")
    args = parser.parse_args()
    if args.before_only:
        bench_before(args.before, 3 if args.quick else 7)
        return
    print(f"formqp {formqp.__version__}; median of {args.repeats} interleaved runs")
    if args.replanner_only:
        bench_replanner(40 if args.quick else 300)
        return
    checks = ((2_000, 10_000) if args.quick else (10_000, 100_000),
              100_000 if args.old_checks_at_scale else 10_000)
    if args.checks_only:
        bench_checks(*checks)
        return
    if args.ticks_only:
        bench_ticks(100 if args.quick else 500)
        return
    bench_default(args.repeats)
    bench_overhead(args.repeats)
    if args.targets_only:
        return
    bench_agents(args.repeats, 1000 if args.quick else 10_000)
    bench_full(args.repeats, (2, 4, 10) if args.quick else (2, 4, 10, 30, 100))
    bench_replanner(40 if args.quick else 300)
    bench_scale(10_000 if args.quick else 100_000, 1000, 1 if args.quick else 3)
    bench_checks(*checks)
    bench_ticks(100 if args.quick else 500)
    if args.before:
        bench_before(args.before, 3 if args.quick else 7)


if __name__ == "__main__":
    main()
