"""Global-mode benchmark: generated obstacle cases, formqp's modes next to IPOPT.

Cases come from seeds: pipes through doors (gaps 0.5–1.0 m for pipes 1.2–2.0 m,
walls of several thicknesses, approach angles), tables through doors, L, U and Z
passages between walls, random clutter, boxes right on the straight line, and
infeasible doors (narrower than the shape's smallest width). Per case and method
(global, exact, conservative, IPOPT from the straight line, IPOPT best of
``--starts`` random starts) it records success, cost and wall time, then prints the
targets: a plan on every feasible case; "no route" on every infeasible one; cost
within 0.1 % of IPOPT's best start on >= 95 % of cases; and the median ratio of
the global mode's wall time to IPOPT's single start (measured side by side).

    python scripts/bench_global.py                 # 64 cases, K = 50
    python scripts/bench_global.py --cases 20 --steps 40 --starts 5 --csv out.csv
    python scripts/bench_global.py --levers        # held-out cases, polish levers on/off
    python scripts/bench_global.py --levers --skip-slow --repeats 3   # median of 3 rounds

``--levers`` runs the held-out cases (:func:`formqp.bench.global_cases.held_out`: a
pipe through a narrow door, a table, a sofa with its body, an 8-box warehouse at
K = 120 and 400, a box off the line, a drone grid through a window) with the polish's
speed levers all off ("before"), all on ("after"), and all on but one, one case at a
time so that every configuration meets the same load; next to IPOPT from the straight
line and IPOPT started from the "after" plan (the best known cost).
"""

from __future__ import annotations

import argparse
import csv
import importlib
import math
import statistics
import time
import warnings

import numpy as np

import formqp
from formqp.bench.global_cases import (
    METHODS,
    Case,
    cases,
    held_out,
    run,
    run_formqp,
    run_ipopt,
)
from formqp.obstacles import cells
from formqp.obstacles.exact import SAME_POSE

#: The polish's speed levers: name -> (module, switch).
LEVERS = {
    "hopeless": ("formqp.obstacles.searches", "HOPELESS"),
    "per_step": ("formqp.planner", "PER_STEP"),
    "screen_lines": ("formqp.obstacles.exact", "SCREEN_LINES"),
    "search_within": ("formqp.obstacles.global_mode", "SEARCH_WITHIN"),
    "active_within": ("formqp.obstacles.searches", "ACTIVE_WITHIN"),
    "plan_line_trust": ("formqp.obstacles.exact", "PLAN_LINE_TRUST"),
    "reach": ("formqp.obstacles.modes", "REACH"),
    "resplit_within": ("formqp.obstacles.global_mode", "RESPLIT_WITHIN"),
    "shift_reach": ("formqp.obstacles.searches", "SHIFT_REACH"),
    "search_once": ("formqp.obstacles.modes", "SEARCH_ONCE"),
    "shift_finish": ("formqp.obstacles.searches", "SHIFT_FINISH"),
    "return_within": ("formqp.obstacles.searches", "RETURN_WITHIN"),
    "trust_first": ("formqp.obstacles.exact", "TRUST_FIRST"),
    "curvature": ("formqp.obstacles.exact", "CURVATURE"),
}
#: A lever's setting when on (off: False, or None for a threshold, or OFF's value).
ON = {"search_within": 5e-3, "active_within": 1e-3, "plan_line_trust": 0.06,
      "reach": 3.0, "resplit_within": 1.5, "shift_reach": 3.0, "return_within": SAME_POSE}
OFF: dict[str, object] = {}


def _set_levers(on: set[str]) -> None:
    for name, (module, switch) in LEVERS.items():
        value = ON.get(name, True) if name in on else OFF.get(
            name, None if name in ON else False)
        setattr(importlib.import_module(module), switch, value)


def _timed_plan(case: Case, steps: int) -> dict:
    # Cold, as the first configuration's plan was: the free sets of the cells are kept
    # between plans of the same scene.
    cells.clear_cache()
    t, cpu = time.perf_counter(), time.process_time()
    try:
        p = formqp.plan(case.start, case.goal, case.duration, steps,
                        constraints=case.constraints, body=case.body)
    except formqp.FormqpError as exc:
        return {"status": type(exc).__name__, "time": time.perf_counter() - t,
                "cpu": time.process_time() - cpu, "cost": math.nan}
    wall, cpu = time.perf_counter() - t, time.process_time() - cpu
    r = p.route
    return {"status": "ok" if p.max_violation <= 1e-6 else "violates", "time": wall,
            "cpu": cpu,
            "cost": p.cost, "plan": p,
            "route_cost": r.route_cost if r else math.nan,
            "qps": (r.route_qps + r.polish_qps) if r else math.nan,
            "polish_qps": r.polish_qps if r else math.nan,
            "stages": "" if r is None else
            f"cells {r.cells_time:.2f} graph {r.graph_time:.2f} routes {r.route_time:.2f} "
            f"polish {r.polish_time:.2f}"}


def _median_of(runs: list[dict]) -> dict:
    """The first run's outcome with the median wall and CPU time of all of them."""
    out = dict(runs[0])
    out["time"] = statistics.median(r["time"] for r in runs)
    out["cpu"] = statistics.median(r["cpu"] for r in runs)
    return out


def levers(todo: list[tuple[Case, int]], each: bool = True, repeats: int = 1) -> None:
    """The cases under each lever configuration (with ``each``, all on but one too;
    else only before and after), side by side; with ``repeats``, each plan and IPOPT's
    run that many times in interleaved rounds, their median times kept."""
    warnings.simplefilter("ignore")
    configs = {"before": set(), "after": set(LEVERS)}
    if each:
        configs.update({f"no {n}": set(LEVERS) - {n} for n in LEVERS})
    rows = []
    for case, K in todo:
        # Only the final configuration on the K = 400 warehouse.
        todo_configs = {n: on for n, on in configs.items() if K < 300 or n == "after"}
        ipopts: list[dict] = []
        runs: dict[str, list[dict]] = {name: [] for name in todo_configs}
        for _ in range(repeats):
            ipopts.append(run_ipopt(case, K, limit=300.0))
            for name, on in todo_configs.items():
                _set_levers(on)
                runs[name].append(_timed_plan(case, K))
        _set_levers(set(LEVERS))
        ipopt = _median_of(ipopts)
        res = {name: _median_of(r) for name, r in runs.items()}
        after = res["after"]
        best = [ipopt["cost"]] + [r["cost"] for r in res.values()]
        if after["status"] == "ok":
            p = after["plan"]
            warm = run_ipopt(case, K, initial=(p.centroid, p.heading), limit=300.0)
            best.append(warm["cost"])
        known = min((b for b in best if b == b), default=math.nan)
        rows.append((case.name, K, ipopt, res, known))
        print(f"\n{case.name} (K = {K}): IPOPT {ipopt['status']} {ipopt['cost']:.6f} "
              f"{ipopt['time']:.2f}s, best known {known:.6f}", flush=True)
        for name, r in res.items():
            print(f"  {name:<16} {r['status']:<10} {r['time']:7.2f}s "
                  f"{r['time'] / ipopt['time']:6.2f}x IPOPT (CPU "
                  f"{r['cpu'] / ipopt['cpu']:.2f}x)  cost {r['cost']:.6f} "
                  f"({100 * (r['cost'] / known - 1):+.3f} % of best, route "
                  f"{100 * (r.get('route_cost', math.nan) / r['cost'] - 1):+.1f} %)  "
                  f"QPs {r.get('qps', math.nan)} (polish {r.get('polish_qps', math.nan)})  "
                  f"{r.get('stages', '')}", flush=True)
    print(f"\n{'configuration':<16}{'median t/IPOPT':>16}{'max t/IPOPT':>13}"
          f"{'CPU median':>12}{'CPU max':>9}"
          f"{'median s':>10}{'worst % of best':>17}{'QPs':>8}{'no plan':>9}")
    for name in configs:
        got = [(r[name], ip, known) for _, _, ip, r, known in rows if name in r]
        ratio = [g["time"] / ip["time"] for g, ip, _ in got]
        cpu = [g["cpu"] / ip["cpu"] for g, ip, _ in got]
        worst = max((100 * (g["cost"] / k - 1) for g, _, k in got
                     if k == k and g["status"] == "ok"), default=0.0)
        failed = sum(g["status"] != "ok" for g, _, k in got if k == k)
        qps = sum(g.get("qps", 0) for g, _, _ in got)
        print(f"{name:<16}{np.median(ratio):>16.2f}{max(ratio):>13.2f}"
              f"{np.median(cpu):>12.2f}{max(cpu):>9.2f}"
              f"{np.median([g['time'] for g, _, _ in got]):>10.2f}{worst:>17.3f}{qps:>8}"
              f"{failed:>9}")


def report(all_cases: list[Case], starts: int) -> None:
    print(f"\n{'case':<28}" + "".join(f"{m:>22}" for m in METHODS))
    for c in all_cases:
        cells = []
        for m in METHODS:
            r = c.results[m]
            what = f"{r['cost']:.4f}" if r["status"] == "ok" else r["status"][:10]
            cells.append(f"{what:>13} {r['time']:>7.2f}s")
        print(f"{c.name:<28}" + "".join(cells))
    feas = [c for c in all_cases if c.feasible]
    infeas = [c for c in all_cases if not c.feasible]
    print(f"\n{len(all_cases)} cases: {len(feas)} feasible, {len(infeas)} infeasible")
    print(f"{'method':<14}{'plans (feasible)':>18}{'right infeasible':>18}"
          f"{'<= best+0.1%':>14}{'median s':>10}{'median t/IPOPT':>16}")
    for m in METHODS:
        ok = sum(c.results[m]["status"] == "ok" for c in feas)
        right = sum(c.results[m]["status"] == "infeasible"
                    or (m.startswith("ipopt") and c.results[m]["status"] != "ok")
                    for c in infeas)
        best = [min((c.results[k]["cost"] for k in METHODS
                     if c.results[k]["status"] == "ok"), default=math.nan) for c in feas]
        near = sum(c.results[m]["status"] == "ok" and c.results[m]["cost"] <= b * 1.001
                   for c, b in zip(feas, best, strict=True))
        times = [c.results[m]["time"] for c in all_cases]
        ratio = [c.results[m]["time"] / c.results["ipopt"]["time"] for c in all_cases]
        print(f"{m:<14}{ok:>12}/{len(feas):<5}{right:>12}/{len(infeas):<5}{near:>9}/{len(feas):<4}"
              f"{np.median(times):>10.3f}{np.median(ratio):>16.2f}")
    g = [c.results["global"] for c in all_cases]
    within = sum(c.results["global"]["status"] == "ok" and (
        c.results["ipopt_best"]["status"] != "ok"
        or c.results["global"]["cost"] <= c.results["ipopt_best"]["cost"] * 1.001)
        for c in feas)
    no_route = sum(bool(c.results["global"].get("no_route")) for c in infeas)
    ratio = np.median([r["time"] / c.results["ipopt"]["time"] for r, c in
                       zip(g, all_cases, strict=True)])
    print("\nTargets (global mode):")
    planned = sum(c.results["global"]["status"] == "ok" for c in feas)
    print(f"  plan on feasible cases:          {planned} of {len(feas)} "
          f"({100 * planned / max(len(feas), 1):.0f} %, target 100 %)")
    print(f"  'no route' on infeasible cases:  {no_route} of {len(infeas)} "
          f"({100 * no_route / max(len(infeas), 1):.0f} %, target 100 %)")
    print(f"  cost within 0.1 % of IPOPT best of {starts}: {within} of {len(feas)} "
          f"({100 * within / max(len(feas), 1):.1f} %, target >= 95 %)")
    print(f"  median wall time / IPOPT single start: {ratio:.2f} (target <= 1)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=64)
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--starts", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--csv", default=None, help="write every result to this file")
    parser.add_argument("--methods", nargs="*", default=list(METHODS), choices=METHODS,
                        help="methods to run (the table needs all of them)")
    parser.add_argument("--only", nargs="*", default=None, metavar="PREFIX",
                        help="run only the cases whose names start so (--levers too)")
    parser.add_argument("--levers", action="store_true",
                        help="the held-out cases with the polish's levers on and off")
    parser.add_argument("--skip-slow", action="store_true",
                        help="with --levers: leave out the K = 400 warehouse")
    parser.add_argument("--repeats", type=int, default=1,
                        help="with --levers: run each plan and IPOPT this many times, "
                        "interleaved, and keep the median times")
    parser.add_argument("--generated", action="store_true",
                        help="with --levers: the generated cases at --steps instead, "
                        "before and after only")
    args = parser.parse_args()
    if args.levers:
        if args.generated:
            levers([(c, args.steps) for c in cases(args.cases, args.seed)
                    if c.feasible and (not args.only or c.name.startswith(tuple(args.only)))],
                   each=False, repeats=args.repeats)
        else:
            levers([(c, K) for c, K in held_out(with_slow=not args.skip_slow)
                    if not args.only or c.name.startswith(tuple(args.only))],
                   repeats=args.repeats)
        return
    all_cases = [c for c in cases(args.cases, args.seed)
                 if not args.only or c.name.startswith(tuple(args.only))]
    # The first call imports the backends and casadi: keep it out of the timing.
    run_formqp(all_cases[0], 4, "global")
    run_ipopt(all_cases[0], 4)
    for n, case in enumerate(all_cases):
        run(case, args.steps, args.starts, args.seed + n, tuple(args.methods))
        r = case.results
        print(f"{case.name:<28}" + "  ".join(
            f"{m} {r[m]['status'][:10]} {r[m]['cost']:.4f} {r[m]['time']:.2f}s"
            for m in METHODS if m in r), flush=True)
    if len(args.methods) < len(METHODS):
        return
    report(all_cases, args.starts)
    if args.csv:
        with open(args.csv, "w", newline="") as fh:
            out = csv.writer(fh)
            out.writerow(["case", "feasible", "method", "status", "cost", "time"])
            for c in all_cases:
                for m in METHODS:
                    r = c.results[m]
                    out.writerow([c.name, c.feasible, m, r["status"], r["cost"], r["time"]])


if __name__ == "__main__":
    main()
