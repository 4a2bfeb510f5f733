"""The plan of a finished run: ``plan.json`` written by ``formqp plan`` records the run
(the scenario file and its SHA-256, the options, the cost), not the nodes; the plan is
made again from the scenario with the same options and checked against the record.
"""

from __future__ import annotations

import hashlib
import json
import math
import warnings
from pathlib import Path
from typing import Any

from ..errors import FormqpError, InaccurateSolutionWarning, ScenarioError
from ..recovery.plan import Plan
from .run import run_scenario
from .schema import load_scenario

__all__ = ["plan_again"]

# Relative difference above which a re-made plan's cost is not the recorded one.
_COST_RTOL = 1e-6


def _scenario_path(record: dict[str, Any], where: Path) -> Path:
    """The scenario file a plan.json names: as recorded, else beside the folder tree of
    the plan.json (the record may hold a path relative to another working folder)."""
    named = Path(record["file"])
    candidates = [named] if named.is_absolute() else [named, where.parent / named,
                                                       where.parent / named.name]
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    raise ScenarioError(str(where), "scenario.file", f"the scenario file it records, {named}, "
                        f"is not there; run `formqp plan` on the scenario again")


def plan_again(path: str | Path) -> tuple[Plan, str]:
    """The plan of a ``plan.json`` written by ``formqp plan`` (or of a scenario file),
    and its name.

    ``plan.json`` records the run, not the nodes: the plan is made again from the
    recorded scenario file with the recorded solver and number of steps. The file must
    be unchanged (its SHA-256 is compared) and the new plan's cost must be the recorded
    one (relative 1e-6), else a :class:`ScenarioError` says which.
    """
    where = Path(path)
    if where.suffix == ".toml":
        record = None
        scenario = load_scenario(where)
        solver, steps = None, None
    else:
        try:
            record = json.loads(where.read_text("utf-8"))
            info = record["scenario"]
            if not isinstance(info, dict) or "file" not in info:
                raise TypeError("no scenario file recorded")
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise ScenarioError(str(where), None, f"not a plan.json written by formqp plan "
                                f"({type(exc).__name__}: {exc})") from None
        source = _scenario_path(info, where)
        digest = hashlib.sha256(source.read_bytes()).hexdigest()
        if info.get("sha256") and digest != info["sha256"]:
            raise ScenarioError(str(where), "scenario.sha256", f"the scenario file {source} "
                                f"changed since the plan was made; run `formqp plan {source}` "
                                f"again")
        scenario = load_scenario(source)
        options = record.get("options") or {}
        solver = options.get("solver") or record.get("result", {}).get("solver") or None
        steps = info.get("steps")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", InaccurateSolutionWarning)
        result = run_scenario(scenario, solver=solver, steps=steps)
    if result.plan is None:
        raise FormqpError(f"{where}: the scenario {scenario.name} has no plan to show "
                          f"({result.status}: {result.error})")
    if not isinstance(result.plan, Plan):
        raise FormqpError(f"{where}: the scenario {scenario.name} plans a formation that "
                          f"changes shape (transform = \"{scenario.transform}\"); views "
                          f"and exports take rigid plans only")
    if record is not None:
        recorded = record.get("result", {}).get("cost")
        cost = result.plan.cost
        if isinstance(recorded, int | float) and not math.isclose(
                cost, recorded, rel_tol=_COST_RTOL, abs_tol=1e-12):
            raise ScenarioError(str(where), "result.cost", f"the plan made again costs "
                                f"{cost:.9g}, the record says {recorded:.9g} (other software "
                                f"versions?); run `formqp plan` again")
    return result.plan, scenario.name

