"""The ``formqp`` command: ``plan``, ``batch``, ``solvers`` and ``compare``.

Exit codes: 0 when everything did what it should, 1 when a scenario failed (bad
file, infeasible, solver failure, unmet ``[expect]``), 2 for a usage error (bad
arguments, no such file, no scheduler), 130 after Ctrl-C. User errors print one
line without a traceback; ``--debug`` shows it.
"""

from __future__ import annotations

import argparse
import os
import sys
import traceback
from collections.abc import Sequence
from importlib import metadata
from pathlib import Path

from . import __version__
from .bench import cli as compare_cli
from .errors import BatchUsageError, FormqpError
from .io.batch import RunOptions, check_output_folder, run_batch
from .io.scenario import load_scenario, replace_outputs, run_scenario
from .solvers import REGISTRY, available_solvers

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
    if text.lower() not in REGISTRY:
        raise argparse.ArgumentTypeError(
            f"unknown solver {text!r} (known: {', '.join(REGISTRY)})")
    return text.lower()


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
    p.add_argument("--solver", type=_solver_name, help="override the scenario's backend")
    p.add_argument("--steps", type=_positive_int, metavar="K",
                   help="override the number of time intervals")
    p.add_argument("--out", metavar="DIR", type=Path,
                   help="output folder (default: out/NAME)")
    p.add_argument("--no-plot", action="store_true", help="do not draw the figure")
    p.add_argument("--animate", action="store_true", help="also write plan.gif")
    _add_debug(p)
    p.set_defaults(func=cmd_plan)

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
    b.add_argument("--force", action="store_true",
                   help="rerun scenarios whose outputs are already complete")
    b.add_argument("--solver", type=_solver_name, help="override every scenario's backend")
    b.add_argument("--steps", type=_positive_int, metavar="K",
                   help="override every scenario's number of time intervals")
    b.add_argument("--no-plot", action="store_true", help="do not draw figures")
    b.add_argument("--animate", action="store_true", help="also write plan.gif per scenario")
    b.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    _add_debug(b)
    b.set_defaults(func=cmd_batch)

    s = sub.add_parser("solvers", help="list the solver backends and how to install them")
    _add_debug(s)
    s.set_defaults(func=cmd_solvers)

    compare_cli.add_parser(sub)
    try:
        _add_debug(sub.choices["compare"])
    except argparse.ArgumentError:
        pass  # compare defines --debug itself
    return parser


def cmd_plan(args: argparse.Namespace) -> int:
    """``formqp plan``: one scenario, summary on stdout, files in DIR."""
    if not Path(args.file).is_file():
        print(f"formqp plan: error: {args.file}: no such file", file=sys.stderr)
        return EXIT_USAGE
    scenario = load_scenario(args.file)
    out = args.out if args.out is not None else Path("out") / scenario.name
    # Before the solve: a folder that cannot take the outputs is a usage error.
    check_output_folder(out)
    result = run_scenario(scenario, solver=args.solver, steps=args.steps)
    options = RunOptions(solver=args.solver, steps=args.steps, plot=not args.no_plot,
                         animate=args.animate)
    files = result.files(plot=options.plot, animate=options.animate, options=options.as_dict())
    try:
        replace_outputs(out, files)
    except OSError as exc:
        raise BatchUsageError(f"--out: cannot write to {out}: {exc.strerror or exc}") from None
    print(result.report())
    print(f"  wrote           {', '.join(str(out / name) for name in files)}")
    if not result.ok:
        reason = result.error or f"[expect] not met (status {result.status}, cost {result.cost})"
        print(f"formqp plan: {scenario.name} failed: {reason}", file=sys.stderr)
        return EXIT_FAILED
    return EXIT_OK


def cmd_batch(args: argparse.Namespace) -> int:
    """``formqp batch``: every scenario under the paths; exit 1 if any failed."""
    options = RunOptions(solver=args.solver, steps=args.steps, plot=not args.no_plot,
                         animate=args.animate)
    report = run_batch(args.paths, args.out, workers=args.workers, scheduler=args.scheduler,
                       force=args.force, options=options, progress=not args.no_progress)
    c = report.counts
    print(f"{c['total']} scenarios: {c['ok']} ok, {c['failed']} failed, {c['reused']} reused "
          f"from an earlier run; {report.elapsed:.1f} s")
    for row in report.failed:
        reason = row["error"] or f"[expect] check {row['check'] or 'failed'}"
        print(f"  FAILED {row['name']} ({row['file']}): {row['status']}: {reason}")
    print(f"summary: {report.out / 'summary.csv'}, {report.out / 'summary.md'}")
    if report.interrupted:
        print("interrupted: finished scenarios were kept", file=sys.stderr)
        return EXIT_INTERRUPTED
    return report.exit_code


def cmd_solvers(args: argparse.Namespace) -> int:
    """``formqp solvers``: every known backend, installed or not."""
    installed = available_solvers()
    default = installed[0] if installed else None
    for name, (_, extra) in REGISTRY.items():
        if name in installed:
            try:
                version = metadata.version(name)
            except metadata.PackageNotFoundError:
                version = "?"
            mark = " (default)" if name == default else ""
            print(f"{name:10s} installed, version {version}{mark}")
        else:
            print(f"{name:10s} not installed: pip install \"{extra}\"")
    return EXIT_OK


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
