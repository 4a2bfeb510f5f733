"""The ``formqp`` command: ``plan``, ``view``, ``batch``, ``solvers``, ``export`` and
``compare``.

Exit codes: 0 when everything did what it should, 1 when a scenario failed (bad
file, infeasible, solver failure, unmet ``[expect]``), 2 for a usage error (bad
arguments, no such file, no scheduler), 130 after Ctrl-C. User errors print one
line without a traceback; ``--debug`` shows it.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import sys
import time
import traceback
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path

from . import __version__
from .bench import cli as compare_cli
from .errors import BatchUsageError, FormqpError, LargeOutputWarning
from .io import progress
from .io.batch import CONNECT_TIMEOUT, RunOptions, check_output_folder, discover, run_batch
from .io.outputs import replace_outputs
from .io.run import run_scenario
from .io.schema import load_scenario
from .solvers import (
    NAMES,
    REGISTRY,
    accepts,
    auto_choices,
    available_solvers,
    split_name,
    unknown_message,
)
from .versions import package_version

__all__ = ["build_parser", "main"]

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def _solver_name(text: str) -> str:
    if split_name(text)[0] not in NAMES:
        raise argparse.ArgumentTypeError(unknown_message(text))
    return text


def _seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds, got {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be > 0 and finite, got {text}")
    return value


def _hertz(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected samples per second, got {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be > 0 and finite, got {text}")
    return value


#: The --solver help, with the names it takes.
_SOLVER_HELP = (f"backend, overriding the scenario's: {', '.join(NAMES)}, or cvxpy/NAME "
                f"for one of cvxpy's solvers (e.g. cvxpy/OSQP); see `formqp solvers`")


def _add_debug(parser: argparse.ArgumentParser) -> None:
    # SUPPRESS: a subcommand that does not see --debug keeps the value given
    # before the subcommand name.
    parser.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                        help="show tracebacks for errors")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``formqp`` with all its subcommands."""
    parser = argparse.ArgumentParser(
        prog="formqp", description="Minimum-energy trajectories for rigid formations.")
    parser.add_argument("--version", action="version", version=f"formqp {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks for errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser("plan", help="plan one scenario file and write its outputs",
                       description="Plan one scenario, print a summary and write "
                                   "trajectory.csv, plan.json and the figure to DIR.")
    p.add_argument("file", metavar="FILE", help="scenario file (TOML)")
    p.add_argument("--solver", type=_solver_name, help=_SOLVER_HELP)
    p.add_argument("--steps", type=_positive_int, metavar="K",
                   help="override the number of time intervals")
    p.add_argument("--out", metavar="DIR", type=Path,
                   help="output folder (default: out/NAME)")
    p.add_argument("--no-plot", action="store_true", help="do not draw the figure")
    p.add_argument("--animate", action="store_true", help="also write plan.gif")
    p.add_argument("--html", action="store_true",
                   help="also write plan.html, an interactive view (open it in a browser)")
    p.add_argument("--verbose", action="store_true",
                   help="print a line per convex step (plans with regions, corridors or "
                        "obstacles) instead of the progress bar")
    p.add_argument("--quiet", action="store_true",
                   help="no progress bar (shown on stderr when a plan takes more than "
                        f"{progress.DELAY:g} s) and no convex step lines")
    _add_debug(p)
    p.set_defaults(func=cmd_plan)

    v = sub.add_parser("view", help="write an interactive HTML view of a plan",
                       description="Write one self-contained HTML page (no network) showing "
                                   "a plan: the scene, the agents moving, play/pause, a time "
                                   "slider, centroid and heading against time. FILE is a "
                                   "plan.json written by `formqp plan` (the plan is made again "
                                   "from the scenario it records, with the same options) or a "
                                   "scenario file.")
    v.add_argument("file", metavar="FILE", help="plan.json, or a scenario file (TOML)")
    v.add_argument("--out", metavar="HTML", type=Path,
                   help="the page to write (default: plan.html beside plan.json, or "
                        "out/NAME/plan.html for a scenario file)")
    _add_debug(v)
    v.set_defaults(func=cmd_view)

    b = sub.add_parser("batch", help="run every scenario under some paths",
                       description="Run every scenario under PATH (files, or folders searched "
                                   "for *.toml), writing DIR/NAME/ per scenario and "
                                   "DIR/summary.csv and DIR/summary.md.")
    b.add_argument("paths", metavar="PATH", nargs="+", help="scenario files or folders")
    b.add_argument("--out", metavar="DIR", type=Path, default=Path("out"),
                   help="output folder (default: out)")
    b.add_argument("--workers", type=_positive_int, metavar="N",
                   help="local worker processes (default: one per CPU; 1 runs serially)")
    b.add_argument("--scheduler", metavar="ADDRESS",
                   help="send the work to this dask.distributed scheduler (tcp://host:port)")
    b.add_argument("--connect-timeout", type=_seconds, metavar="S", default=CONNECT_TIMEOUT,
                   help=f"seconds to wait for the scheduler to answer "
                        f"(default: {CONNECT_TIMEOUT:g})")
    b.add_argument("--force", action="store_true",
                   help="rerun scenarios whose outputs are already complete")
    b.add_argument("--solver", type=_solver_name, help=_SOLVER_HELP)
    b.add_argument("--steps", type=_positive_int, metavar="K",
                   help="override every scenario's number of time intervals")
    b.add_argument("--no-plot", action="store_true", help="do not draw figures")
    b.add_argument("--animate", action="store_true",
                   help="also write plan.gif per scenario (a few seconds each, in the workers)")
    b.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    _add_debug(b)
    b.set_defaults(func=cmd_batch)

    s = sub.add_parser("solvers", help="list the solver backends and how to install them",
                       description="List every solver backend, installed or not, with its "
                                   "version or the pip line that installs it; and the optional "
                                   "parts: cvxpy's own solvers, CasADi/IPOPT (the baselines of "
                                   "`formqp compare`) and dask.distributed (`batch "
                                   "--scheduler`).")
    _add_debug(s)
    s.set_defaults(func=cmd_solvers)

    e = sub.add_parser("export", help="resample a run's plan for a robot (CSV or ROS 2 bag)",
                       description="Read a run's plan.json (and the trajectory.csv beside it), "
                                   "resample the plan at RATE with its exact motion (arcs "
                                   "between nodes) and write one CSV per agent, or a ROS 2 bag "
                                   "(nav_msgs/Path per agent, a MultiDOFJointTrajectory of "
                                   "all).")
    e.add_argument("plan", metavar="PLAN", help="a run's plan.json, or its folder")
    e.add_argument("--rate", type=_hertz, default=50.0, metavar="HZ",
                   help="samples per second (default: 50)")
    e.add_argument("--format", choices=("csv", "ros2"), default="csv",
                   help="csv: DIR/agent_<i>.csv; ros2: a rosbag2 folder DIR (default: csv)")
    e.add_argument("--out", metavar="DIR", type=Path, required=True,
                   help="output folder (for ros2, the bag's folder, which must not exist)")
    e.add_argument("--frame-id", default="map", help="ros2: the poses' frame (default: map)")
    _add_debug(e)
    e.set_defaults(func=cmd_export)

    compare_cli.add_parser(sub)
    try:
        _add_debug(sub.choices["compare"])
    except argparse.ArgumentError:
        pass  # compare defines --debug itself
    return parser


def cmd_plan(args: argparse.Namespace) -> int:
    """``formqp plan``: one scenario, summary on stdout, files in DIR."""
    if Path(args.file).is_dir():
        print(f"formqp plan: error: {args.file} is a folder; `formqp plan` takes one scenario "
              f"file, `formqp batch {args.file}` runs every scenario in it", file=sys.stderr)
        return EXIT_USAGE
    if not Path(args.file).is_file():
        print(f"formqp plan: error: {args.file}: no such file", file=sys.stderr)
        return EXIT_USAGE
    scenario = load_scenario(args.file)
    out = args.out if args.out is not None else Path("out") / scenario.name
    # Before the solve: a folder that cannot take the outputs is a usage error.
    check_output_folder(out)
    verbose = args.verbose and not args.quiet
    with _step_log(verbose), progress.Progress(
            f"formqp plan {scenario.name}", show=not (args.quiet or verbose)) as bar:
        result = run_scenario(scenario, solver=args.solver, steps=args.steps)
        options = RunOptions(solver=args.solver, steps=args.steps, plot=not args.no_plot,
                             animate=args.animate)
        began = time.perf_counter()
        with warnings.catch_warnings():
            # A large trajectory says so before it is written, as one line of ours.
            warnings.simplefilter("always", LargeOutputWarning)
            warnings.showwarning = _say_warning
            files = result.files(plot=options.plot, animate=options.animate,
                                 options=options.as_dict(), progress=not args.quiet,
                                 html=args.html, stage=bar.stage)
    try:
        replace_outputs(out, files)
    except OSError as exc:
        raise BatchUsageError(f"--out: cannot write to {out}: {exc.strerror or exc}") from None
    written = time.perf_counter() - began
    print(result.report())
    print(f"  wrote           {', '.join(str(out / name) for name in files)}")
    size = sum(len(content) for content in files.values())
    print(f"  files           {_size(size)} in {written:.2f} s; total with the files "
          f"{result.wall_time + written:.2f} s")
    if not result.ok:
        reason = result.error or (
            f"[expect] not met (status {result.status}, cost {result.cost})"
            if scenario.expect is not None else
            f"the plan's status is {result.status}, not optimal (the file has no [expect])")
        print(f"formqp plan: {scenario.name} failed: {reason}", file=sys.stderr)
        return EXIT_FAILED
    return EXIT_OK


def _say_warning(message: Warning | str, category: type[Warning], *_: object,
                 **__: object) -> None:
    print(f"formqp plan: warning: {message}", file=sys.stderr)


def _size(count: int) -> str:
    """Bytes as a person reads them."""
    for unit, factor in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if count >= factor:
            return f"{count / factor:.3g} {unit}"
    return f"{count} bytes"


def cmd_export(args: argparse.Namespace) -> int:
    """``formqp export``: a run's plan resampled at a rate, as CSV files or a ROS 2 bag."""
    from .io.export import export, load_plan

    if not Path(args.plan).exists():
        print(f"formqp export: error: {args.plan}: no such file", file=sys.stderr)
        return EXIT_USAGE
    p = load_plan(args.plan)
    written = export(p, args.out, format=args.format, rate=args.rate, frame_id=args.frame_id)
    what = "files" if args.format == "csv" else "bag"
    print(f"{p.formation.n_agents} agents, {p.duration:g} s at {args.rate:g} Hz "
          f"({p.dynamics} plan)")
    print(f"  wrote {what:<6}{', '.join(map(str, written))}")
    return EXIT_OK


@contextlib.contextmanager
def _step_log(show: bool) -> Iterator[None]:
    """Print the obstacle modes' line per convex step to stderr while planning."""
    if not show:
        yield
        return
    log = logging.getLogger("formqp.obstacles")
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("  %(message)s"))
    level = log.level
    log.addHandler(handler)
    log.setLevel(logging.INFO)
    try:
        yield
    finally:
        log.removeHandler(handler)
        log.setLevel(level)


def cmd_view(args: argparse.Namespace) -> int:
    """``formqp view``: the HTML page of a plan.json's plan (or of a scenario's)."""
    from .io.saved import plan_again
    from .io.view import write_html

    source = Path(args.file)
    if not source.is_file():
        print(f"formqp view: error: {args.file}: no such file", file=sys.stderr)
        return EXIT_USAGE
    with progress.Progress(f"formqp view {source}", show=True) as bar:
        bar.stage("planning again")
        plan, name = plan_again(source)
        out = args.out
        if out is None:
            out = (source.with_name("plan.html") if source.suffix != ".toml"
                   else Path("out") / name / "plan.html")
        bar.stage(f"writing {out.name}")
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
            write_html(plan, out, title=name)
        except OSError as exc:
            raise BatchUsageError(f"--out: cannot write {out}: {exc.strerror or exc}") from None
    print(f"wrote {out} ({plan.formation.n_agents} agents, {plan.steps} steps, cost "
          f"{plan.cost:.6g}); open it in a browser")
    return EXIT_OK


# Above this many GIFs a batch says how long they take.
_MANY_GIFS = 10


def cmd_batch(args: argparse.Namespace) -> int:
    """``formqp batch``: every scenario under the paths; exit 1 if any failed."""
    options = RunOptions(solver=args.solver, steps=args.steps, plot=not args.no_plot,
                         animate=args.animate)
    if args.animate:
        count = len(discover(args.paths))
        if count > _MANY_GIFS:
            print(f"--animate: {count} GIFs to render, a few seconds each (in the workers, "
                  f"beside the plans); leave it out to batch faster", file=sys.stderr)
    report = run_batch(args.paths, args.out, workers=args.workers, scheduler=args.scheduler,
                       force=args.force, options=options, progress=not args.no_progress,
                       connect_timeout=args.connect_timeout)
    c = report.counts
    not_run = f", {c['not_run']} not run" if c["not_run"] else ""
    print(f"{c['total']} scenarios: {c['ok']} ok, {c['failed']} failed{not_run}, "
          f"{c['reused']} reused from an earlier run; {report.elapsed:.1f} s")
    for row in report.failed:
        reason = row["error"] or f"[expect] check {row['check'] or 'failed'}"
        print(f"  FAILED {row['name']} ({row['file']}): {row['status']}: {reason}")
    print(f"summary: {report.out / 'summary.csv'}, {report.out / 'summary.md'}")
    if report.interrupted:
        print(f"interrupted: finished scenarios were kept; {c['not_run']} not run (a rerun "
              f"runs them and reuses the rest)", file=sys.stderr)
        return EXIT_INTERRUPTED
    return report.exit_code


def cmd_solvers(args: argparse.Namespace) -> int:
    """``formqp solvers``: every known backend, installed or not, what each accepts, and
    what ``auto`` (the default) picks and why."""
    installed = available_solvers()
    for name, (_, extra) in REGISTRY.items():
        if name in installed:
            version = package_version(name) or "?"
            cones = ("native cones" if "cones" in accepts(name)
                     else "cones as inscribed polygons")
            rows = "" if "matrices" in accepts(name) else ", no obstacle modes"
            print(f"{name:10s} installed, version {version} ({cones}{rows})")
        else:
            print(f"{name:10s} not installed: pip install \"{extra}\"")
    if "cvxpy" in installed:
        from .solvers.cvxpy_backend import qp_solvers

        print(f"{'':10s} cvxpy's solvers here (as cvxpy/NAME): {', '.join(qp_solvers())}")
    for what, package, extra, use in _OPTIONAL:
        found = package_version(package)
        state = (f"installed, version {found}" if found else
                 f"not installed: pip install \"{extra}\"")
        print(f"{what:10s} {state} ({use})")
    print("auto (default): per QP, the first installed backend of the list (fastest first) that "
          "solves it exactly:")
    for kind, chosen in auto_choices().items():
        print(f"  {kind:17s} -> {chosen or 'none installed'}")
    return EXIT_OK


#: Optional parts that are not solver backends: (name, package, extra, what for).
_OPTIONAL = (
    ("casadi", "casadi", "formqp[baseline]",
     "IPOPT, the full-problem and non-convex baselines of `formqp compare`"),
    ("dask", "distributed", "formqp[distributed]", "`formqp batch --scheduler`"),
    ("rosbags", "rosbags", "formqp[ros]", "`formqp export --format ros2`"),
)


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``formqp`` with ``argv`` (default: the process's arguments); return the exit code."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse has printed the usage message
        return exc.code if isinstance(exc.code, int) else EXIT_USAGE
    debug = bool(getattr(args, "debug", False))
    try:
        code: int = args.func(args)
        # Flush here, so that a closed pipe is seen now and not at interpreter exit.
        sys.stdout.flush()
        return code
    except BrokenPipeError:
        # The reader went away (``formqp plan ... | head``): stop quietly, and point
        # stdout at nothing so that the final flush cannot fail again.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
        return EXIT_FAILED
    except KeyboardInterrupt:
        print("formqp: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BatchUsageError as exc:
        _report(exc, debug)
        return EXIT_USAGE
    except FormqpError as exc:
        _report(exc, debug)
        return EXIT_FAILED
    except Exception as exc:  # a bug: one line, the traceback only with --debug
        _report(exc, debug, prefix="internal error: ")
        return EXIT_FAILED


def _report(exc: BaseException, debug: bool, prefix: str = "") -> None:
    if debug:
        traceback.print_exception(exc)
    text = str(exc) if not prefix else f"{type(exc).__name__}: {exc}"
    print(f"formqp: error: {prefix}{text}", file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
