"""Batch runs: every scenario under some paths, in local worker processes or on a
``dask.distributed`` cluster, with one output folder per scenario and a summary.

Workers only compute: each returns the scenario's summary row and its output
files as bytes, and this process writes them (atomically, ``plan.json`` last).
So a cluster needs no shared file system, and an interrupt or a dying worker
never leaves a half-written output. A scenario whose outputs are complete (its
``plan.json`` records the same file contents and options, and a passing run) is
not run again unless ``force`` is given.

A scenario that fails, whatever the reason (bad file, infeasible, solver error,
a bug, a worker process that dies while running it), gets a failed row with the
message; all other scenarios are unaffected.
"""

from __future__ import annotations

import concurrent.futures as cf
import csv
import io
import json
import os
import signal
import sys
import time
import tomllib
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tqdm import tqdm

from ..errors import BatchUsageError, FormqpError, ScenarioError, ScenarioPathError
from ..solvers import get_solver
from .discovery import scenario_files
from .outputs import atomic_write, replace_outputs
from .run import run_scenario
from .schema import Scenario, load_scenario

__all__ = [
    "SUMMARY_COLUMNS",
    "BatchReport",
    "Outcome",
    "RunOptions",
    "discover",
    "run_batch",
    "run_job",
]

#: Columns of ``summary.csv``, in order.
SUMMARY_COLUMNS = ("name", "file", "status", "ok", "check", "cost", "expected_cost",
                   "closed_form_cost", "distance_error", "goal_error", "solve_time",
                   "setup_time", "wall_time", "solver", "approximation", "agents", "steps",
                   "run", "error")

# Local runs keep this many scenarios per worker submitted at a time; so when a
# worker dies only these few can be the cause, and each is retried alone.
_IN_FLIGHT_PER_WORKER = 2
# Dask tasks carry several scenarios each, so the scheduler's per-task cost is
# shared; a chunk that fails is split and its scenarios retried one by one.
_DASK_CHUNK_MAX = 32
_DASK_CHUNKS_PER_WORKER = 8
#: Status of a scenario an interrupt kept from running (neither ok nor failed).
NOT_RUN = "not_run"
#: Seconds to wait for a dask scheduler to answer, when not told otherwise.
CONNECT_TIMEOUT = 20.0


@dataclass(frozen=True)
class RunOptions:
    """How each scenario of a batch is run (recorded in its ``plan.json``)."""

    solver: str | None = None
    steps: int | None = None
    plot: bool = True
    animate: bool = False

    def as_dict(self) -> dict[str, Any]:
        return {"solver": self.solver, "steps": self.steps, "plot": self.plot,
                "animate": self.animate}


@dataclass(frozen=True)
class Outcome:
    """What a worker sends back: the summary row and the files to write."""

    row: dict[str, Any]
    files: dict[str, bytes]
    seconds: float = 0.0  # spent in run_job, on the worker


@dataclass
class BatchReport:
    """Rows of a finished (or interrupted) batch, in the order of the files."""

    rows: list[dict[str, Any]]
    out: Path
    elapsed: float
    interrupted: bool = False
    counts: dict[str, int] = field(default_factory=dict)
    #: Seconds the workers spent in :func:`run_job`, over the scenarios that ran.
    work: float = 0.0

    @property
    def failed(self) -> list[dict[str, Any]]:
        """Rows of scenarios that ran (or could not start) and failed; not those an
        interrupt kept from running."""
        return [r for r in self.rows if not r["ok"] and r["status"] != NOT_RUN]

    @property
    def not_run(self) -> list[dict[str, Any]]:
        """Rows of scenarios an interrupt kept from running."""
        return [r for r in self.rows if r["status"] == NOT_RUN]

    @property
    def exit_code(self) -> int:
        """0 when every scenario did what it expects, else 1."""
        return 1 if self.failed or self.interrupted else 0


def run_job(scenario: Scenario, options: RunOptions) -> Outcome:
    """Run one scenario and render its outputs (what a worker does)."""
    began = time.perf_counter()
    result = run_scenario(scenario, solver=options.solver, steps=options.steps)
    files = result.files(plot=options.plot, animate=options.animate, options=options.as_dict())
    return Outcome(row=result.row(), files=files, seconds=time.perf_counter() - began)


def _run_chunk(jobs: list[tuple[int, Scenario]], options: RunOptions) -> list[tuple[int, Outcome]]:
    return [(i, run_job(s, options)) for i, s in jobs]


def discover(paths: Iterable[str | Path]) -> list[Path]:
    """Scenario files under ``paths`` (:func:`formqp.io.discovery.scenario_files`).

    Raises
    ------
    BatchUsageError
        A path does not exist, or no scenario file was found.
    """
    try:
        return scenario_files(paths)
    except ScenarioPathError as exc:
        raise BatchUsageError(str(exc)) from None


def _failed_row(name: str, file: str, status: str, error: str, **extra: Any) -> dict[str, Any]:
    row: dict[str, Any] = {c: None for c in SUMMARY_COLUMNS}
    row.update(name=name, file=file, status=status, ok=False, check="", run="ran", error=error)
    row.update(extra)
    return row


def _guess_name(path: Path) -> str:
    """The scenario's name if the file gives one, for the row of a file that is invalid."""
    try:
        name = tomllib.loads(path.read_text("utf-8")).get("name")
    except (OSError, UnicodeDecodeError, ValueError):
        name = None
    return name if isinstance(name, str) and name else path.stem


def _reusable(folder: Path, scenario: Scenario, options: RunOptions) -> dict[str, Any] | None:
    """The stored row when ``folder`` holds a complete, passing run of this very
    scenario file with the same options; else None."""
    try:
        meta = json.loads((folder / "plan.json").read_text("utf-8"))
        same = (meta["scenario"]["sha256"] == scenario.source_hash
                and meta["options"] == options.as_dict() and meta["result"]["ok"] is True)
        files = meta["files"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    if not same or not all((folder / f).is_file() for f in files):
        return None
    row = {c: meta["result"].get(c) for c in SUMMARY_COLUMNS}
    row["run"] = "reused"
    return row


def _warm(solvers: Sequence[str]) -> None:
    """Import the solver backends the jobs will use (once per process, not per job)."""
    for name in solvers:
        try:
            get_solver(name)
        except FormqpError:
            pass  # the scenarios that ask for it will report it


def _solvers(jobs: Sequence[Job], options: RunOptions) -> list[str]:
    return sorted({options.solver or s.solver or "auto" for _, s in jobs})


def _ignore_sigint() -> None:
    # Ctrl-C is handled by the parent, which lets running scenarios finish and
    # cancels the rest; a worker must not die half-way through a result.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


Job = tuple[int, Scenario]
Done = Callable[[int, "Outcome | None", "str | None", str], None]


def _serial(jobs: Sequence[Job], options: RunOptions, done: Done) -> None:
    """In this process, one after another. Ctrl-C lets the running scenario finish
    (as the workers of a pool do), then stops before the next one."""
    stop: list[int] = []

    def later(signum: int, frame: Any) -> None:
        stop.append(signum)

    try:
        previous = signal.signal(signal.SIGINT, later)
    except ValueError:  # not the main thread: signals cannot be caught here
        previous = None
    try:
        for i, s in jobs:
            if stop:
                raise KeyboardInterrupt
            try:
                done(i, run_job(s, options), None, "")
            except Exception as exc:  # one scenario's bug must not stop the batch
                done(i, None, f"{type(exc).__name__}: {exc}", "error")
        if stop:
            raise KeyboardInterrupt
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)


def _pool(jobs: Sequence[Job], options: RunOptions, workers: int, done: Done) -> None:
    """Local worker processes, at most ``_IN_FLIGHT_PER_WORKER * workers`` scenarios
    submitted at a time. When a worker dies the pool breaks and every submitted
    scenario fails with it; each of those is then run alone in a fresh pool, so
    only the scenario that kills its worker is reported as such."""
    queue = deque(jobs)
    limit = _IN_FLIGHT_PER_WORKER * workers
    # Forked workers inherit what this process has imported.
    _warm(_solvers(jobs, options))
    while queue:
        suspects: list[Job] = []
        with cf.ProcessPoolExecutor(workers, initializer=_ignore_sigint) as pool:
            running: dict[cf.Future[Outcome], Job] = {}
            try:
                while (queue or running) and not suspects:
                    while queue and len(running) < limit:
                        job = queue.popleft()
                        running[pool.submit(run_job, job[1], options)] = job
                    finished, _ = cf.wait(running, return_when=cf.FIRST_COMPLETED)
                    for fut in finished:
                        job = running.pop(fut)
                        exc = fut.exception()
                        if isinstance(exc, BrokenProcessPool):
                            suspects.append(job)
                        elif exc is not None:
                            done(job[0], None, f"{type(exc).__name__}: {exc}", "error")
                        else:
                            done(job[0], fut.result(), None, "")
                suspects.extend(running.values())
            except BaseException:
                pool.shutdown(wait=True, cancel_futures=True)
                raise
        for job in suspects:
            _alone(job, options, done)


def _alone(job: Job, options: RunOptions, done: Done) -> None:
    """Run one scenario in a pool of its own: a crash now is this scenario's."""
    with cf.ProcessPoolExecutor(1, initializer=_ignore_sigint) as pool:
        fut = pool.submit(run_job, job[1], options)
        try:
            done(job[0], fut.result(), None, "")
        except BrokenProcessPool:
            done(job[0], None, "the worker process died while running this scenario "
                               "(also when run alone)", "worker_died")
        except Exception as exc:
            done(job[0], None, f"{type(exc).__name__}: {exc}", "error")


def _chunks(jobs: Sequence[Job], size: int) -> Iterator[list[Job]]:
    for lo in range(0, len(jobs), size):
        yield list(jobs[lo:lo + size])


def _dask(jobs: Sequence[Job], options: RunOptions, address: str, done: Done,
          connect_timeout: float = CONNECT_TIMEOUT, say: Callable[[str], None] = print) -> None:
    """The jobs as tasks on the ``dask.distributed`` scheduler at ``address``."""
    try:
        from distributed import Client, as_completed
        from distributed.scheduler import KilledWorker
    except ImportError:
        raise BatchUsageError('--scheduler needs dask.distributed: pip install '
                              '"formqp[distributed]"') from None
    check_scheduler(address)
    say(f"connecting to the dask scheduler at {address} (waiting up to "
        f"{connect_timeout:g} s; --connect-timeout changes it)")
    try:
        client = Client(address, timeout=connect_timeout)
    except (OSError, TimeoutError, ValueError, TypeError) as exc:
        raise BatchUsageError(f"cannot reach the dask scheduler at {address} within "
                              f"{connect_timeout:g} s: {exc}") from None
    try:
        workers = max(1, len(client.scheduler_info()["workers"]))
        client.run(_warm, _solvers(jobs, options))
        size = max(1, min(_DASK_CHUNK_MAX, len(jobs) // (_DASK_CHUNKS_PER_WORKER * workers)))
        tasks = {client.submit(_run_chunk, chunk, options, pure=False): chunk
                 for chunk in _chunks(jobs, size)}
        pending = as_completed(list(tasks))
        # A dying worker also counts against the tasks queued beside it, so the
        # scheduler may give up on innocent ones; each is run again with nothing
        # else on the cluster, where a death can only be its own.
        suspects: list[Job] = []
        try:
            for fut in pending:
                chunk = tasks.pop(fut)
                try:
                    for i, outcome in fut.result():
                        done(i, outcome, None, "")
                except Exception as exc:
                    if len(chunk) > 1:
                        # One of them failed the chunk: retry each on its own.
                        for single in _chunks(chunk, 1):
                            new = client.submit(_run_chunk, single, options, pure=False)
                            tasks[new] = single
                            pending.add(new)
                    elif isinstance(exc, KilledWorker):
                        suspects.append(chunk[0])
                    else:
                        done(chunk[0][0], None, f"{type(exc).__name__}: {exc}", "error")
            for job in sorted(suspects, key=lambda j: j[0]):
                fut = client.submit(_run_chunk, [job], options, pure=False)
                tasks[fut] = [job]
                try:
                    for i, outcome in fut.result():
                        done(i, outcome, None, "")
                except KilledWorker:
                    done(job[0], None, "the worker process died while running this scenario "
                                       "(also when run alone; dask gave up on it)", "worker_died")
                except Exception as exc:
                    done(job[0], None, f"{type(exc).__name__}: {exc}", "error")
                del tasks[fut]
        except BaseException:
            client.cancel(list(tasks))
            raise
    finally:
        client.close()


def check_scheduler(address: str) -> None:
    """A scheduler address that dask can parse (``tcp://host:port``), else
    :class:`BatchUsageError`; whether it answers is found when connecting."""
    try:
        from distributed.comm import parse_address, parse_host_port
    except ImportError:
        raise BatchUsageError('--scheduler needs dask.distributed: pip install '
                              '"formqp[distributed]"') from None
    from distributed.comm.registry import backends
    try:
        scheme, location = parse_address(address)
        if scheme not in backends:
            raise ValueError(f"unknown scheme {scheme!r} (known: {', '.join(sorted(backends))})")
        if scheme != "inproc":
            parse_host_port(location)
    except (ValueError, TypeError) as exc:
        raise BatchUsageError(f"--scheduler: {address!r} is not a scheduler address "
                              f"(tcp://host:port): {exc}") from None


def check_output_folder(folder: Path) -> None:
    """Create ``folder`` and try writing in it; a folder that cannot hold the outputs
    (a file, read-only, a system folder) is a :class:`BatchUsageError` up front."""
    probe = folder / f".formqp-write-test.{os.getpid()}"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise BatchUsageError(f"--out: cannot write to {folder}: "
                              f"{exc.strerror or exc}") from None


def run_batch(paths: Iterable[str | Path], out: str | Path = "out", *,
              workers: int | None = None, scheduler: str | None = None, force: bool = False,
              options: RunOptions | None = None, progress: bool = True,
              connect_timeout: float = CONNECT_TIMEOUT) -> BatchReport:
    """Run every scenario under ``paths`` and write ``out/NAME/`` per scenario and
    ``out/summary.csv`` and ``out/summary.md``.

    Parameters
    ----------
    paths : iterable of str or Path
        Scenario files and folders (searched for ``*.toml``).
    out : str or Path
        Output folder.
    workers : int, optional
        Local worker processes (default: one per CPU); 1 runs in this process.
    scheduler : str, optional
        Address of a running ``dask.distributed`` scheduler (``tcp://host:port``);
        the work goes there instead of to local processes.
    force : bool
        Run scenarios whose outputs are already complete.
    options : RunOptions, optional
        Solver and steps overrides, figures.
    progress : bool
        Show a progress bar (on a terminal).
    connect_timeout : float
        Seconds to wait for the scheduler to answer (with ``scheduler``).

    Returns
    -------
    BatchReport
        Also returned after Ctrl-C, with ``interrupted`` set: the summary then
        lists the scenarios that finished and those that were not run.

    Raises
    ------
    BatchUsageError
        Nothing to run, or the scheduler cannot be reached.
    """
    began = time.perf_counter()
    opts = options or RunOptions()
    target = Path(out)
    files = discover(paths)
    if scheduler:
        check_scheduler(scheduler)
    check_output_folder(target)
    rows: list[dict[str, Any] | None] = [None] * len(files)
    jobs: list[Job] = []
    owners: dict[str, Path] = {}
    bar = tqdm(total=len(files), unit="scenario", disable=None if progress else True,
               dynamic_ncols=True)

    for i, path in enumerate(files):
        try:
            scenario = load_scenario(path)
        except ScenarioError as exc:
            rows[i] = _failed_row(_guess_name(path), str(path), "invalid", str(exc))
            continue
        if scenario.name in owners:
            rows[i] = _failed_row(scenario.name, str(path), "invalid",
                                  f"{path}: name: {scenario.name!r} is already the name of "
                                  f"{owners[scenario.name]} (each names an output folder)")
            continue
        owners[scenario.name] = path
        stored = None if force else _reusable(target / scenario.name, scenario, opts)
        if stored is not None:
            rows[i] = stored
        else:
            jobs.append((i, scenario))
    bar.update(len(files) - len(jobs))
    pending = dict(jobs)
    work = 0.0

    def done(i: int, outcome: Outcome | None, error: str | None, status: str) -> None:
        nonlocal work
        scenario = files[i]
        if outcome is not None:
            work += outcome.seconds
            try:
                replace_outputs(target / outcome.row["name"], outcome.files)
                rows[i] = {**{c: outcome.row.get(c) for c in SUMMARY_COLUMNS}, "run": "ran"}
            except OSError as exc:  # this scenario's outputs cannot be written
                rows[i] = _failed_row(pending[i].name, str(scenario), "write_error",
                                      f"cannot write the outputs: {exc}")
        else:
            # Outputs of an earlier run must not stand in for this failed one.
            try:
                replace_outputs(target / pending[i].name, {})
            except OSError:
                pass  # nothing was there to remove, or it cannot be: the row says why
            rows[i] = _failed_row(pending[i].name, str(scenario), status, error or "")
        bar.update(1)
        row = rows[i]
        if row is not None and not row["ok"]:
            bar.write(f"FAILED {row['name']}: {row['status']}: {row['error'] or row['check']}")

    interrupted = False
    try:
        if scheduler:
            _dask(jobs, opts, scheduler, done, connect_timeout,
                  say=lambda text: tqdm.write(text, file=sys.stderr))
        else:
            n = workers or os.cpu_count() or 1
            if n <= 1 or len(jobs) <= 1:
                _serial(jobs, opts, done)
            else:
                _pool(jobs, opts, min(n, len(jobs)), done)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        bar.close()
    final = [r if r is not None else _failed_row(pending[i].name, str(files[i]), NOT_RUN,
                                                 "interrupted before it ran", run="not_run")
             for i, r in enumerate(rows)]
    report = BatchReport(rows=final, out=target, elapsed=time.perf_counter() - began,
                         interrupted=interrupted, work=work)
    report.counts = _counts(final)
    write_summary(report)
    return report


def _counts(rows: Sequence[dict[str, Any]]) -> dict[str, int]:
    out: dict[str, int] = {"total": len(rows), "ok": sum(bool(r["ok"]) for r in rows)}
    out["not_run"] = sum(r["status"] == NOT_RUN for r in rows)
    out["failed"] = out["total"] - out["ok"] - out["not_run"]
    out["reused"] = sum(r["run"] == "reused" for r in rows)
    return out


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def write_summary(report: BatchReport) -> None:
    """Write ``summary.csv`` (every column, full precision) and ``summary.md`` (a
    readable table) into the batch's output folder, atomically."""
    report.out.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(SUMMARY_COLUMNS)
    for row in report.rows:
        writer.writerow([_cell(row.get(c)) for c in SUMMARY_COLUMNS])
    atomic_write(report.out / "summary.csv", buf.getvalue().encode())
    atomic_write(report.out / "summary.md", summary_markdown(report).encode())


def summary_markdown(report: BatchReport) -> str:
    """The summary as a Markdown table."""
    c = _counts(report.rows)
    not_run = f", {c['not_run']} not run" if c["not_run"] else ""
    head = (f"# formqp batch summary\n\n{c['total']} scenarios: {c['ok']} ok, {c['failed']} "
            f"failed{not_run} ({c['reused']} reused from an earlier run)"
            + (", interrupted" if report.interrupted else "") + "\n\n"
            "Solve time: the solver's solve call; for a plan with regions, corridors or "
            "obstacles, the total over its convex steps (setup and solve of every QP).\n\n")
    cols = ("name", "status", "cost", "expected", "check", "distance error", "solve time (ms)",
            "error")
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]

    def num(v: Any, fmt: str) -> str:
        return "" if v is None else format(v, fmt)

    for r in report.rows:
        error = str(r.get("error") or "").replace("|", "\\|").replace("\n", " ")
        solve = r.get("solve_time")
        lines.append("| " + " | ".join([
            str(r["name"]), str(r["status"]) + ("" if r["ok"] or r["status"] == NOT_RUN
                                                else " ✗")
            + (f" ({r['approximation']})" if r.get("approximation") else ""),
            num(r.get("cost"), ".6f"), num(r.get("expected_cost"), ".6f"),
            str(r.get("check") or ""),
            num(r.get("distance_error"), ".2e"), "" if solve is None else f"{solve * 1e3:.2f}",
            error]) + " |")
    return head + "\n".join(lines) + "\n"
