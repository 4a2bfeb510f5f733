"""``formqp compare``: the solver comparison report, from the command line.

Every case (a shipped scenario that is one QP, or a member of a generated family)
is posed once and solved by every method of :mod:`formqp.bench.methods` in two
tolerance tiers, a number of repeats each (:mod:`formqp.bench.runner`, rows in
``results.csv``); the scenarios with regions, corridors or obstacles are planned
by :mod:`formqp.bench.obstacle_compare` (``obstacles.csv``), next to the global
benchmark's generated cases (``global.csv``); :mod:`formqp.bench.report`
writes ``report.md`` and ``report.html``. ``formqp.cli`` registers the subcommand
with :func:`add_parser`.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from ..errors import FormqpError
from ..io.discovery import SHIPPED_FOLDER, shipped_scenarios
from .cases import generated_cases, library_cases
from .config import DEFAULT_REPEATS, DEFAULT_TIME_LIMIT, QUICK_TIME_LIMIT
from .methods import FULL_PROBLEM, select_methods, skipped_parts
from .obstacle_compare import (
    EXACT_BACKENDS,
    GLOBAL_COLUMNS,
    OBSTACLE_COLUMNS,
    obstacle_scenarios,
    run_global,
    run_obstacles,
)
from .report import RunInfo, write_report
from .runner import run_comparison, write_csv

__all__ = ["add_parser", "main", "run"]

#: Printed (and written into the report) when the shipped scenarios are not found.
NO_LIBRARY = ("the shipped scenarios were not found (neither a source tree's scenarios/ nor "
              f"<prefix>/{SHIPPED_FOLDER.as_posix()}): this run has the generated cases only, "
              "no scenario file and no obstacle section; give the scenario folder as PATH "
              "(e.g. `formqp compare scenarios/`)")


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def _positive_float(text: str) -> float:
    value = float(text)
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a positive number of seconds, got {text}")
    return value


def _configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("paths", metavar="PATH", nargs="*", type=Path,
                        help="scenario files or folders, searched for *.toml (default: the "
                             "scenarios shipped with formqp)")
    parser.add_argument("--solvers", metavar="LIST",
                        help="comma-separated solvers (default: all installed; 'cvxpy' means "
                             "every cvxpy solver)")
    parser.add_argument("--out", metavar="DIR", type=Path, default=Path("out/compare"),
                        help="output folder (default: out/compare)")
    parser.add_argument("--repeats", metavar="R", type=_positive_int, default=None,
                        help=f"solves per case, solver and tier (default {DEFAULT_REPEATS}; "
                             f"1 with --quick)")
    parser.add_argument("--time-limit", metavar="SECONDS", type=_positive_float, default=None,
                        help=f"per solve (default {DEFAULT_TIME_LIMIT:g}; "
                             f"{QUICK_TIME_LIMIT:g} with --quick)")
    parser.add_argument("--quick", action="store_true",
                        help="small families and one repeat: a run of under a minute")
    parser.set_defaults(func=run)


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register the ``compare`` subcommand."""
    parser = subparsers.add_parser(
        "compare", help="write the solver comparison report",
        description="Solve every case with every backend in two tolerance tiers and write "
                    "results.csv, obstacles.csv, global.csv, report.md and report.html to DIR.")
    _configure(parser)


def _scenario_paths(given: Sequence[Path]) -> tuple[list[Path], list[str]]:
    """The paths to read scenarios from, and the warnings to print and report."""
    if given:
        return list(given), []
    shipped = shipped_scenarios()
    return ([shipped], []) if shipped is not None else ([], [NO_LIBRARY])


def _warn(messages: Sequence[str]) -> None:
    for message in messages:
        print(f"formqp compare: warning: {message}", file=sys.stderr, flush=True)


def run(args: argparse.Namespace) -> int:
    """Run the comparison for parsed arguments; 0 on success (failed solves are
    results), 1 if a scenario file could not be read, 2 for a usage error."""
    try:
        methods = select_methods(args.solvers)
        paths, warnings = _scenario_paths(args.paths)
        library, left_out, broken = library_cases(paths) if paths else ([], [], [])
    except FormqpError as exc:
        print(f"formqp compare: error: {exc}", file=sys.stderr)
        return 2
    warnings = warnings + skipped_parts()
    _warn(warnings)
    repeats = args.repeats or (1 if args.quick else DEFAULT_REPEATS)
    limit = args.time_limit or (QUICK_TIME_LIMIT if args.quick else DEFAULT_TIME_LIMIT)
    cases = library + generated_cases(args.quick)
    started = time.time()
    began = time.time_ns()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    def progress(message: str) -> None:
        print(message, file=sys.stderr, flush=True)

    rows = write_csv(out / "results.csv", run_comparison(cases, methods, repeats, limit,
                                                         progress=progress))
    # In EXACT_BACKENDS' order: --quick and the conservative mode take the first.
    backends = [b for b in EXACT_BACKENDS if any(m.name == b for m in methods)]
    ipopt = any(m.name == FULL_PROBLEM for m in methods)
    geometric = obstacle_scenarios(paths) if backends and paths else []
    obstacles = write_csv(out / "obstacles.csv", run_obstacles(
        geometric, backends, ipopt, args.quick, progress=progress), columns=OBSTACLE_COLUMNS)
    # The global benchmark (the global mode plans with Clarabel) joins the obstacle section.
    run_bench = bool(geometric) and "clarabel" in backends
    global_rows = write_csv(out / "global.csv", run_global(args.quick, ipopt, progress)
                            if run_bench else iter(()), columns=GLOBAL_COLUMNS)
    from .acceleration_compare import ACCELERATION_COLUMNS, run_acceleration, run_spatial

    reduced = tuple(m.name for m in methods if m.name in ("piqp", "clarabel", "osqp", "cvxpy"))
    smooth = write_csv(out / "acceleration.csv", [
        *run_acceleration(args.quick, reduced, ipopt, progress),
        *run_spatial(args.quick, reduced, ipopt, progress)], columns=ACCELERATION_COLUMNS)
    from .nonrigid_compare import NONRIGID_COLUMNS, run_nonrigid

    native = tuple(m for m in reduced if m != "cvxpy")
    nonrigid = write_csv(out / "nonrigid.csv", run_nonrigid(args.quick, native, ipopt, progress)
                         if "clarabel" in native else iter(()), columns=NONRIGID_COLUMNS)
    from .terrain_compare import TERRAIN_COLUMNS, run_terrain

    terrain = write_csv(out / "terrain.csv", run_terrain(args.quick, ipopt, progress)
                        if "clarabel" in native else iter(()), columns=TERRAIN_COLUMNS)
    # The scenarios of the obstacles section are no longer left out of the report.
    covered = {s.name for s in geometric}
    left_out = [(name, why) for name, why in left_out if name not in covered]
    command = getattr(args, "command_line", None) or _command_line(sys.argv)
    info = RunInfo(methods=methods, repeats=repeats, time_limit=limit, quick=args.quick,
                   elapsed=time.time() - started, command=command,
                   scenarios=", ".join(map(str, paths)) or "none", warnings=warnings)
    write_report(out, rows, info, left_out=left_out + broken, obstacles=obstacles,
                 global_rows=global_rows, acceleration=smooth, nonrigid=nonrigid,
                 terrain=terrain)
    written = _written_since(out, began)
    print(f"wrote {len(written)} files to {out} ({len(rows)} + {len(obstacles)} rows, "
          f"{time.time() - started:.0f} s):")
    for path in written:
        print(f"  {path}")
    _warn(warnings)  # again at the end, where it is not lost among the progress lines
    for _, reason in broken:
        print(f"formqp compare: error: {reason}", file=sys.stderr)
    return 1 if broken else 0


def _written_since(out: Path, began: int) -> list[Path]:
    """Every file under ``out`` written since ``began`` (nanoseconds): this run's
    outputs, the report's figures too, and not an earlier run's leftovers."""
    return sorted(p for p in out.rglob("*") if p.is_file() and p.stat().st_mtime_ns >= began)


def _command_line(argv: Sequence[str]) -> str:
    """``formqp compare ...`` as this process was started."""
    words = list(argv)
    rest = words[words.index("compare") + 1:] if "compare" in words else words[1:]
    return " ".join(["formqp compare", *rest])


def main(argv: Sequence[str] | None = None) -> int:
    """``formqp compare`` as a standalone program; returns the exit code."""
    parser = argparse.ArgumentParser(prog="formqp compare",
                                     description="Write the solver comparison report.")
    _configure(parser)
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:
        return exc.code if isinstance(exc.code, int) else 2
    args.command_line = _command_line(["compare", *(sys.argv[1:] if argv is None else argv)])
    code: int = args.func(args)
    return code
