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
"""

from __future__ import annotations

import argparse
import csv
import math

import numpy as np

from formqp.bench.global_cases import METHODS, Case, cases, run, run_formqp, run_ipopt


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
                        help="run only the cases whose names start so")
    args = parser.parse_args()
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
