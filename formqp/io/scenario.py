"""Scenario files, one import away: the names of :mod:`formqp.io.schema` (the file
format, reading and validation into a :class:`Scenario`), :mod:`formqp.io.run`
(running one: :func:`run_scenario` and its :class:`ScenarioResult`) and
:mod:`formqp.io.outputs` (the files a run writes), where callers have long found them.
"""

from __future__ import annotations

# ScenarioError belongs to formqp.errors; it is kept here because callers have long
# imported it with the scenario functions.
from ..errors import ScenarioError
from .outputs import (
    atomic_write,
    replace_outputs,
    trajectory_csv,
    trajectory_csv_size,
    write_files,
    write_trajectory_csv,
)
from .run import ScenarioResult, run_scenario
from .schema import (
    CONSTRAINT_TYPES,
    DEFAULT_TOLERANCE,
    Expect,
    Scenario,
    load_scenario,
    parse_scenario,
)

__all__ = [
    "CONSTRAINT_TYPES",
    "DEFAULT_TOLERANCE",
    "Expect",
    "Scenario",
    "ScenarioError",
    "ScenarioResult",
    "atomic_write",
    "load_scenario",
    "parse_scenario",
    "replace_outputs",
    "run_scenario",
    "trajectory_csv",
    "trajectory_csv_size",
    "write_files",
    "write_trajectory_csv",
]
