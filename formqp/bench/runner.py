"""The comparison's runs: every case × method × tier × repeat, one row each.

A failure, an error or a timeout is a row like any other, charged the time limit;
:func:`write_csv` writes the rows as they come, so that an interrupted run keeps
what it measured.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..model.constraints import CentroidSpeed
from ..solvers.base import Status
from .cases import Case
from .config import CSV_COLUMNS, DEFAULT_TIME_LIMIT, TIERS
from .methods import Method
from .rows import Prepared, new_row, prepare

__all__ = ["run_comparison", "write_csv"]


def _skipped(prep: Prepared, method: Method, tier: str, repeat: int, time_limit: float,
             why: str) -> dict[str, Any]:
    row = new_row(prep, method.name, tier, repeat, time_limit)
    row.update(status="not run", native_status=why, failure=f"time limit ({why})")
    return row


def _warm_up(methods: Sequence[Method]) -> None:
    """One untimed solve per method, so that imports and first-call set-up are not
    charged to the first case."""
    case = Case(name="warm-up", family="warm-up", start=np.array([[0.0, 0.0], [0.0, 1.0]]),
                goal=np.array([[0.5, 0.0], [1.0, math.sqrt(3.0) / 2.0]]), duration=1.0,
                steps=10, constraints=(CentroidSpeed(0.8),))
    free = Case(name="warm-up", family="warm-up", start=case.start, goal=case.goal,
                duration=1.0, steps=10)
    prep, prep_free = prepare(case), prepare(free)
    for method in methods:
        target = prep if method.takes(prep) else prep_free
        method.run(target, "default", 0, DEFAULT_TIME_LIMIT)


def run_comparison(cases: Sequence[Case], methods: Sequence[Method], repeats: int,
                   time_limit: float, tiers: Sequence[str] = TIERS,
                   progress: Callable[[str], None] | None = None) -> Iterator[dict[str, Any]]:
    """Yield one result row per case × method × tier × repeat (see :data:`CSV_COLUMNS`).

    Generated families are run in increasing size; once a method hits the time
    limit in a family (or in an earlier repeat), its later runs there are recorded
    as ``not run``, charged the time limit.
    """
    _warm_up(methods)
    timed_out: set[tuple[str, str, str]] = set()
    for i, case in enumerate(cases):
        if progress:
            progress(f"[{i + 1}/{len(cases)}] {case.name} (N={case.n_agents}, K={case.steps})")
        prep = prepare(case)
        for method in methods:
            if not method.takes(prep):
                continue
            for tier in tiers:
                key = (case.family, method.name, tier)
                for repeat in range(repeats):
                    if key in timed_out and case.family != "library":
                        why = "timed out on a smaller case of this family"
                        yield _skipped(prep, method, tier, repeat, time_limit, why)
                        continue
                    row = method.run(prep, tier, repeat, time_limit)
                    yield row
                    if (row["failure"].startswith("time limit")
                            or row["status"] == Status.TIME_LIMIT.value):
                        if case.family != "library":
                            timed_out.add(key)
                        for later in range(repeat + 1, repeats):
                            yield _skipped(prep, method, tier, later, time_limit,
                                           "timed out in an earlier repeat")
                        break


def write_csv(path: Path, rows: Iterable[dict[str, Any]],
              columns: Sequence[str] = CSV_COLUMNS) -> list[dict[str, Any]]:
    """Write ``results.csv`` (or another table of ``columns``) row by row as ``rows``
    come (floats in full precision, NaN as empty), so that an interrupted run keeps
    what it measured; return the rows."""
    done = []
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=columns)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: ("" if isinstance(v, float) and math.isnan(v)
                                 # float() first: numpy 2 writes np.float64(...)
                                 else repr(float(v)) if isinstance(v, float) else v)
                             for k, v in row.items()})
            fh.flush()
            done.append(row)
    return done

