"""Batch throughput: scenarios per second, serial vs local workers vs a Dask cluster.

Generates small random scenarios (2 to 10 agents, K = 100, a speed limit on every
agent and a slow zone in time for the centroid, so each one is a real constrained
solve), runs the same batch three ways without figures, and prints a table:

- serial: ``--workers 1``, in this process;
- workers: ``--workers W`` local processes;
- dask: a ``LocalCluster`` of W single-threaded worker processes on loopback,
  reached through ``--scheduler`` like a remote one.

Per scenario it reports the solver's own time (setup + solve), the planner call
(assembly, solve, recovery) and the overhead: worker-seconds spent per scenario
(elapsed x workers / count) minus the worker's time on the scenario: reading and
validating the files, dispatch, transport, writing the files, idle workers.

    python scripts/bench_throughput.py --count 2000 --workers 2
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from formqp.io.batch import BatchReport, RunOptions, run_batch


def generate(folder: Path, count: int, seed: int) -> None:
    """Write ``count`` feasible constrained scenarios into ``folder``."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(count):
        n = int(rng.integers(2, 11))
        # Centred, so that the poses' heading turns the formation about its centroid.
        raw = rng.uniform(-2.0, 2.0, size=(n, 2))
        shape = np.round(raw - raw.mean(axis=0), 3)
        dx, dy = (float(v) for v in np.round(rng.uniform(-10.0, 10.0, size=2), 3))
        turn = float(np.round(rng.uniform(-150.0, 150.0), 1))
        duration = float(np.round(rng.uniform(2.0, 10.0), 2))
        radius = float(np.linalg.norm(shape - shape.mean(axis=0), axis=1).max())
        # The constant-rate plan needs |v| + rho |w| = `need`; 1.6x leaves room to make
        # up the time lost in the slow zone, at half the average centroid speed.
        need = (math.hypot(dx, dy) + radius * math.radians(abs(turn))) / duration
        speed = max(math.hypot(dx, dy) / duration, 1e-3)
        rows = ", ".join(f"[{x!r}, {y!r}]" for x, y in shape.tolist())
        (folder / f"g{i:05d}.toml").write_text(
            f'name = "g{i:05d}"\nduration = {duration!r}\nsteps = 100\n'
            f"shape = [{rows}]\n"
            "start_pose = { x = 0.0, y = 0.0, heading_deg = 0.0 }\n"
            f"goal_pose = {{ x = {dx!r}, y = {dy!r}, heading_deg = {turn!r} }}\n\n"
            f'[[constraints]]\ntype = "AgentSpeed"\nmax = {1.6 * need + 1e-3!r}\n\n'
            f'[[constraints]]\ntype = "CentroidSpeed"\nmax = {0.5 * speed!r}\n'
            f"start = {0.3 * duration!r}\nend = {0.5 * duration!r}\n")


def measure(label: str, paths: Path, out: Path, workers: int, scheduler: str | None,
            ) -> tuple[str, BatchReport, int, float]:
    cpu = time.process_time()
    report = run_batch([paths], out, workers=workers, scheduler=scheduler, force=True,
                       options=RunOptions(plot=False), progress=False)
    if report.failed:
        first = report.failed[0]
        raise SystemExit(f"{label}: {len(report.failed)} scenarios failed, e.g. "
                         f"{first['name']}: {first['error'] or first['check']}")
    return label, report, workers, time.process_time() - cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--count", type=int, default=2000, help="scenarios (default 2000)")
    parser.add_argument("--workers", type=int, default=2, help="parallel workers (default 2)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--no-dask", action="store_true", help="skip the Dask run")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory(prefix="formqp-bench-") as tmp:
        root = Path(tmp)
        began = time.perf_counter()
        generate(root / "scenarios", args.count, args.seed)
        print(f"generated {args.count} scenarios in {time.perf_counter() - began:.1f} s")
        runs = [measure("serial", root / "scenarios", root / "serial", 1, None),
                measure(f"workers={args.workers}", root / "scenarios", root / "local",
                        args.workers, None)]
        if not args.no_dask:
            from distributed import LocalCluster

            with LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True,
                              host="127.0.0.1", dashboard_address=None) as cluster:
                runs.append(measure(f"dask x{args.workers}", root / "scenarios", root / "dask",
                                    args.workers, cluster.scheduler_address))

    load = os.getloadavg()
    serial = runs[0][1].elapsed
    print(f"\n{args.count} scenarios, N <= 10, K = 100, no figures "
          f"(times per scenario in ms)\n")
    head = (f"{'run':<12}{'elapsed s':>10}{'scen/s':>9}{'vs serial':>10}{'solve':>8}"
            f"{'plan()':>8}{'job':>8}{'per scen':>10}{'overhead':>10}{'main CPU':>10}")
    print(head)
    print("-" * len(head))
    for label, report, workers, cpu in runs:
        rows = report.rows
        solve = statistics.fmean(r["solve_time"] + r["setup_time"] for r in rows) * 1e3
        planner = statistics.fmean(r["wall_time"] for r in rows) * 1e3
        job = report.work / len(rows) * 1e3
        per = report.elapsed * workers / len(rows) * 1e3
        print(f"{label:<12}{report.elapsed:>10.2f}{len(rows) / report.elapsed:>9.0f}"
              f"{serial / report.elapsed:>9.2f}x{solve:>8.2f}{planner:>8.2f}{job:>8.2f}"
              f"{per:>10.2f}{per - job:>10.2f}{cpu / len(rows) * 1e3:>10.2f}")
    print("\nsolve: solver setup + solve; plan(): the planner call (assembly, solve, recovery);"
          "\njob: a worker's whole scenario (plan(), checks, CSV and JSON rendering);"
          "\nper scen: elapsed x workers / count; overhead: per scen - job (validation, dispatch,"
          "\ntransport, writing files, idle workers); main CPU: this process's CPU time"
          "\n(for serial, all the work)."
          f"\nload average at the end (1, 5, 15 min): {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}"
          f" on {os.cpu_count()} CPUs")


if __name__ == "__main__":
    main()
