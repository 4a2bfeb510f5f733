"""Scenario files: TOML cases that name a rigid motion, its constraints and the expected result.

A scenario is validated completely when it is loaded, before any solve; every
problem is a :class:`ScenarioError` naming the file, the field and, where it
applies, the agent (numbered from 0, as in the arrays). :func:`run_scenario`
plans it, checks the ``[expect]`` table and returns a :class:`ScenarioResult`,
which renders the run's output files (``trajectory.csv``, ``plan.json``, the
figure and optionally a GIF).

File format (every field but ``duration`` and the geometry is optional)::

    name = "pipe"                     # the output folder's name (default: the file's stem)
    description = "free text"
    duration = 1.0                    # seconds
    steps = 100                       # time intervals K
    solver = "auto"                   # or a backend: "piqp", "clarabel", "osqp", ...
    start = [[0, 0], [0, 1]]          # either start and goal (N x 2) ...
    goal = [[0.5, 0], [1, 0.8660254037844386]]
    # shape = [[0, 0], [0, 1]]        # ... or a body-frame shape and two poses
    # start_pose = { x = 0, y = 0, heading_deg = 0 }   # angles in degrees, unit in the key
    # goal_pose = { x = 5, y = 0, heading_deg = 90 }
    weights = [1, 1]
    winding = 0
    settings = { max_iter = 200 }     # the backend's own settings
    # body = [[-1, -0.3], [1, -0.3], [1, 0.3], [-1, 0.3]]  # carried polygon: world
    #                                 # coordinates at the start with start and goal, the
    #                                 # shape's own frame with shape and poses
    # map = "maps/warehouse.yaml"     # a ROS map_server occupancy grid (relative to this
    #                                 # file): its bounds a Region, its occupied cells
    #                                 # Obstacles (formqp.load_map); or a table
    #                                 # { file = "...", clearance = 0.1, unknown = "free" }
    # mode = "global"                 # or "exact", "conservative" (Region/Corridor/Obstacle)
    # dynamics = "acceleration"       # smooth plans: min ½ ∫ Σ m_i |r̈_i|² (default "velocity")
    # start_velocity = [0, 0, 0]      # (v_x, v_y, turn rate) at the ends; default at rest
    # goal_velocity = [0, 0, 0]
    # transform = "similarity"        # or "affine": the shape may scale (and shear); the
    #                                 # default "rigid" keeps it; a pose may then give
    #                                 # scale = 0.5 (the shape's size at that pose)
    # scale = [0.4, 1.0]              # bounds on the scale (affine: on both singular
    #                                 # values) relative to the start; default unbounded

    [[constraints]]
    type = "CentroidSpeed"            # a key of CONSTRAINT_TYPES
    max = 2.0                         # the constraint class's own fields
    end = 0.5

    [expect]
    cost = 0.635526                   # and tolerance = 1e-4 (absolute, the default)
    # status = "infeasible"           # for a scenario meant to fail

Every angle in a file is in degrees and says so in its key: ``heading_deg`` of a pose
and of a Waypoint, ``lower_deg``/``upper_deg`` of a HeadingRange, ``max_deg_per_s`` of
a TurnRate (the Python API takes radians everywhere).
"""

from __future__ import annotations

import dataclasses
import difflib
import hashlib
import io
import json
import math
import numbers
import os
import platform
import re
import sys
import time
import tomllib
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from ..errors import (
    FormationError,
    FormqpError,
    InaccurateSolutionWarning,
    InfeasibleError,
    LargeOutputWarning,
    ScenarioError,
    SolverError,
    UnitsWarning,
)
from ..geometry import rotation_matrix
from ..model import constraints as _constraints
from ..model import regions as _regions
from ..model.constraints import Constraint
from ..model.dynamics import DYNAMICS
from ..model.spatial import any_formation
from ..model.terrain import Terrain, validate_terrain
from ..model.transform import (
    TRANSFORMS,
    make_deformable_formation,
    parse_scale,
    unconstrained_cost,
)
from ..obstacles import MODES
from ..obstacles.deformable import geometric_refusal
from ..planner import closed_form, plan
from ..qp.affine import REFUSED
from ..qp.canon import CANON_METHODS
from ..recovery.affine import DeformablePlan
from ..recovery.plan import Plan
from ..solvers import NAMES, get_solver, split_name, unknown_message
from ..versions import package_version

__all__ = [
    "CONSTRAINT_TYPES",
    "DEFAULT_TOLERANCE",
    "Expect",
    "Scenario",
    "ScenarioResult",
    "load_scenario",
    "parse_scenario",
    "replace_outputs",
    "run_scenario",
    "trajectory_csv_size",
    "write_files",
    "write_trajectory_csv",
]

#: ``type`` value of a ``[[constraints]]`` table -> constraint class. The table's
#: other keys are the class's dataclass fields, so a new constraint class needs
#: only its line here.
CONSTRAINT_TYPES: dict[str, type[Constraint]] = {
    "CentroidBox": _constraints.CentroidBox,
    "CentroidSpeed": _constraints.CentroidSpeed,
    "TurnRate": _constraints.TurnRate,
    "HeadingRange": _constraints.HeadingRange,
    "Waypoint": _constraints.Waypoint,
    "AgentSpeed": _constraints.AgentSpeed,
    "CentroidAcceleration": _constraints.CentroidAcceleration,
    "AngularAcceleration": _constraints.AngularAcceleration,
    "AgentAcceleration": _constraints.AgentAcceleration,
    "Region": _regions.Region,
    "Corridor": _regions.Corridor,
    "Obstacle": _regions.Obstacle,
}

#: Absolute cost tolerance of ``[expect]`` when the file gives none.
DEFAULT_TOLERANCE = 1e-4

#: Statuses an ``[expect]`` table may ask for.
EXPECTABLE_STATUSES = ("optimal", "infeasible")

# Constraints bind when they raise the cost by more than this, relative.
_BIND_RTOL = 1e-6

_REQUIRED = ("name", "duration")
_KNOWN = frozenset({"name", "description", "duration", "steps", "solver", "start", "goal",
                    "shape", "start_pose", "goal_pose", "weights", "winding", "settings",
                    "constraints", "expect", "body", "mode", "dynamics", "start_velocity",
                    "goal_velocity", "map", "terrain", "transform", "scale"})
_POSE_KEYS = ("x", "y", "heading_deg")
_EXPECT_KEYS = ("cost", "tolerance", "status")
# Names become folder names: keep them portable, and short enough for any file system.
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")
NAME_MAX = 100
#: Angle fields of constraints as scenario files give them: file key (degrees) ->
#: the constraint's field (radians).
ANGLE_KEYS: dict[str, dict[str, str]] = {
    "HeadingRange": {"lower_deg": "lower", "upper_deg": "upper"},
    "Waypoint": {"heading_deg": "heading"},
    "TurnRate": {"max_deg_per_s": "max"},
    "AngularAcceleration": {"max_deg_per_s2": "max"},
}


@dataclass(frozen=True)
class Expect:
    """The ``[expect]`` table: the status a run must end with and, for an optimal
    one, the cost it must reach within ``tolerance`` (absolute).

    ``polygon`` is the ``[expect.polygon]`` table: the cost and tolerance for a solver
    class, the backends without second-order cones (OSQP, cvxpy/OSQP), whose plans
    replace each norm cone by its inscribed 64-gon and so cost a little more. It
    applies when the plan's ``Solution.approximation`` says so.
    """

    status: str = "optimal"
    cost: float | None = None
    tolerance: float = DEFAULT_TOLERANCE
    polygon: Expect | None = None

    def applying(self, approximation: str | None) -> Expect:
        """The expectation for a plan solved with this ``approximation`` (or none)."""
        return self.polygon if approximation and self.polygon is not None else self

    def check(self, status: str, cost: float | None, approximation: str | None = None) -> bool:
        """Whether a run that ended with ``status`` and ``cost`` meets the expectation."""
        exp = self.applying(approximation)
        if status != exp.status:
            return False
        if exp.cost is None:
            return True
        return cost is not None and abs(cost - exp.cost) <= exp.tolerance


@dataclass(frozen=True, eq=False)
class Scenario:
    """A validated scenario; see the module docstring for the file format.

    ``start`` and ``goal`` are always explicit agent positions, also when the file
    gave a shape and poses. ``source_hash`` is the SHA-256 of the file's bytes.
    """

    name: str
    duration: float
    start: NDArray[np.float64]
    goal: NDArray[np.float64]
    description: str = ""
    steps: int = 100
    solver: str | None = None
    weights: NDArray[np.float64] | None = None
    winding: int = 0
    constraints: tuple[Constraint, ...] = ()
    settings: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    expect: Expect | None = None
    body: NDArray[np.float64] | None = None
    mode: str = "global"
    dynamics: str = "velocity"
    start_velocity: tuple[float, ...] | None = None
    goal_velocity: tuple[float, ...] | None = None
    terrain: tuple[Terrain, ...] = ()
    transform: str = "rigid"
    scale: tuple[float, float] | None = None
    source: str = "<string>"
    source_hash: str = ""

    @property
    def n_agents(self) -> int:
        return int(self.start.shape[0])


# ---------------------------------------------------------------------------
# Loading and validation


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file.

    Parameters
    ----------
    path : str or Path
        A TOML file.

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        The file cannot be read, is not valid TOML, or does not describe a valid
        problem; the message names the file, the field and the agent.
    """
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise ScenarioError(str(p), None, f"cannot read the file ({exc.strerror})") from None
    return parse_scenario(data, source=str(p))


def parse_scenario(data: bytes | str, source: str = "<string>") -> Scenario:
    """Validate scenario text (what :func:`load_scenario` does after reading the file).

    Raises
    ------
    ScenarioError
        As :func:`load_scenario`; ``source`` is the name used in messages.
    """
    raw = data.encode() if isinstance(data, str) else data
    try:
        table = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ScenarioError(source, None, f"not UTF-8 text ({exc.reason})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(source, None, f"invalid TOML: {exc}") from None
    return _Validator(source).scenario(table, hashlib.sha256(raw).hexdigest())


class _Validator:
    """Field-by-field checks; every failure names ``source`` and the field."""

    def __init__(self, source: str) -> None:
        self.scaling = False  # transform is "similarity" or "affine"
        self.sizes: dict[str, float] = {}
        self.source = source

    def fail(self, field: str | None, message: str) -> ScenarioError:
        return ScenarioError(self.source, field, message)

    def unknown_keys(self, where: str, keys: Any, known: Any) -> None:
        for key in keys:
            if key not in known:
                close = ([k for k in known if k.startswith(key)]
                         or difflib.get_close_matches(key, list(known), n=1))
                hint = f"; did you mean {close[0]!r}?" if close else ""
                field = f"{where}.{key}" if where else key
                raise self.fail(field, f"unknown key{hint} (known: {', '.join(sorted(known))})")

    def number(self, field: str, value: Any, *, positive: bool = False) -> float:
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise self.fail(field, f"expected a number, got {_show(value)}")
        x = float(value)
        if not math.isfinite(x):
            raise self.fail(field, f"expected a finite number, got {x}")
        if positive and x <= 0:
            raise self.fail(field, f"must be > 0, got {value!r}")
        return x

    def degrees(self, field: str, value: float) -> float:
        """``value`` of a degree key; radians written there (a multiple of π/12 to four
        digits that is no whole number of degrees: 1.5708, 0.7854) warn."""
        if not math.isfinite(value):
            return value
        k = round(value / (math.pi / 12.0))
        if k and value != round(value) and round(value, 4) == round(k * math.pi / 12.0, 4):
            warnings.warn(f"{self.source}: {field} = {value:g}° looks like radians "
                          f"({math.degrees(value):.4g}° in degrees); the key is in degrees",
                          UnitsWarning, stacklevel=2)
        return value

    def integer(self, field: str, value: Any, minimum: int | None = None) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(field, f"expected an integer, got {_show(value)}")
        if minimum is not None and value < minimum:
            raise self.fail(field, f"must be >= {minimum}, got {value}")
        return value

    def string(self, field: str, value: Any) -> str:
        if not isinstance(value, str):
            raise self.fail(field, f"expected a string, got {_show(value)}")
        return value

    def table(self, field: str, value: Any) -> dict[str, Any]:
        if not isinstance(value, dict):
            raise self.fail(field, f"expected a table, got {_show(value)}")
        return value

    def points(self, field: str, value: Any) -> NDArray[np.float64]:
        if not isinstance(value, list) or not value:
            raise self.fail(field, f"expected a non-empty list of [x, y] pairs, got {_show(value)}")
        rows = []
        # [x, y] pairs, or [x, y, z] triples for a 3-D formation: as the first agent's.
        width = len(value[0]) if isinstance(value[0], list) and len(value[0]) == 3 else 2
        what = "a pair [x, y]" if width == 2 else "a triple [x, y, z] (as agent 0)"
        for i, row in enumerate(value):
            if not isinstance(row, list) or len(row) != width:
                raise self.fail(f"{field}[{i}]", f"agent {i}: expected {what}, got {_show(row)}")
            rows.append([self.number(f"{field}[{i}][{j}]", v) for j, v in enumerate(row)])
        return np.array(rows, dtype=float)

    def pose(self, field: str, value: Any) -> tuple[float, ...]:
        """``(x, y, heading)``, or ``(x, y, heading, z)`` when the pose gives an altitude."""
        pose = self.table(field, value)
        if "heading" in pose:
            raise self.fail(f"{field}.heading", "say the unit in the key: heading_deg "
                                                "(angles in scenario files are in degrees)")
        self.unknown_keys(field, pose, (*_POSE_KEYS, "z", "scale"))
        missing = [k for k in _POSE_KEYS if k not in pose]
        if missing:
            raise self.fail(field, f"missing {', '.join(missing)} (a pose is x, y and "
                                   f"heading_deg, in degrees, and z for a 3-D shape)")
        keys = (*_POSE_KEYS, "z") if "z" in pose else _POSE_KEYS
        out = tuple(self.number(f"{field}.{k}", pose[k]) for k in keys)
        self.degrees(f"{field}.heading_deg", out[2])
        if "scale" in pose:
            size = self.number(f"{field}.scale", pose["scale"], positive=True)
            if not self.scaling:
                raise self.fail(f"{field}.scale", "only applies with transform = "
                                                  "\"similarity\" or \"affine\" (a rigid "
                                                  "formation keeps its size)")
            self.sizes[field] = size
        return out

    def geometry(self, table: dict[str, Any]) -> tuple[NDArray, NDArray]:
        explicit: list[str] = [k for k in ("start", "goal") if k in table]
        posed: list[str] = [k for k in ("shape", "start_pose", "goal_pose") if k in table]
        if explicit and posed:
            raise self.fail(posed[0], f"give either start and goal, or shape, start_pose and "
                                      f"goal_pose, not both ({', '.join(explicit + posed)} given)")
        if posed:
            missing = [k for k in ("shape", "start_pose", "goal_pose") if k not in table]
            if missing:
                raise self.fail(missing[0], "missing field (shape, start_pose and goal_pose "
                                            "go together)")
            shape = self.points("shape", table["shape"])
            start_pose = self.pose("start_pose", table["start_pose"])
            goal_pose = self.pose("goal_pose", table["goal_pose"])
            return (_place(shape * self.sizes.get("start_pose", 1.0), start_pose),
                    _place(shape * self.sizes.get("goal_pose", 1.0), goal_pose))
        missing = [k for k in ("start", "goal") if k not in table]
        if missing:
            raise self.fail(missing[0], "missing field (give start and goal, or shape, "
                                        "start_pose and goal_pose)")
        start = self.points("start", table["start"])
        goal = self.points("goal", table["goal"])
        if goal.shape != start.shape:
            raise self.fail("goal", f"has {goal.shape[0]} agents but start has {start.shape[0]}")
        return start, goal

    def weights(self, value: Any, n: int) -> NDArray[np.float64]:
        if not isinstance(value, list):
            raise self.fail("weights", f"expected a list of {n} numbers, got {_show(value)}")
        if len(value) != n:
            raise self.fail("weights", f"expected {n} numbers, one per agent, got {len(value)}")
        return np.array([self.number(f"weights[{i}]", w, positive=True)
                         for i, w in enumerate(value)])

    def constraint(self, index: int, value: Any) -> Constraint:
        field = f"constraints[{index}]"
        spec = dict(self.table(field, value))
        if "type" not in spec:
            raise self.fail(f"{field}.type",
                            f"missing field (one of {', '.join(CONSTRAINT_TYPES)})")
        kind = self.string(f"{field}.type", spec.pop("type"))
        cls = CONSTRAINT_TYPES.get(kind)
        if cls is None:
            close = difflib.get_close_matches(kind, list(CONSTRAINT_TYPES), n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise self.fail(f"{field}.type", f"unknown constraint type {kind!r}{hint} "
                                             f"(known: {', '.join(CONSTRAINT_TYPES)})")
        angles = ANGLE_KEYS.get(kind, {})
        for deg, rad in angles.items():
            if rad in spec:
                raise self.fail(f"{field}.{rad}", f"say the unit in the key: {deg} (angles in "
                                                  f"scenario files are in degrees)")
        allowed = [f.name for f in dataclasses.fields(cls) if f.init and f.name not in
                   angles.values()] + list(angles)
        self.unknown_keys(field, spec, allowed)
        for deg, rad in angles.items():
            if deg in spec:
                value = spec.pop(deg)
                if isinstance(value, bool) or not isinstance(value, numbers.Real):
                    raise self.fail(f"{field}.{deg}", f"expected a number, got {_show(value)}")
                spec[rad] = math.radians(self.degrees(f"{field}.{deg}", float(value)))
        if isinstance(spec.get("z"), list) and len(spec["z"]) == 2:
            # TOML has no null: an altitude range's open end is written -inf or inf.
            lo, hi = spec["z"]
            spec["z"] = [None if isinstance(lo, float) and lo == -math.inf else lo,
                         None if isinstance(hi, float) and hi == math.inf else hi]
        try:
            with warnings.catch_warnings():
                # The file's angles are degrees converted here: the API's warnings about
                # degrees passed as radians do not apply to them.
                if angles:
                    warnings.simplefilter("ignore", UnitsWarning)
                return cls(**spec)
        except FormqpError as exc:
            raise self.fail(f"{field} ({kind})", str(exc)) from None
        except TypeError as exc:
            raise self.fail(f"{field} ({kind})", f"bad value ({exc})") from None

    def expect(self, value: Any, where: str = "expect") -> Expect:
        table = self.table(where, value)
        keys = _EXPECT_KEYS + (("polygon",) if where == "expect" else ())
        self.unknown_keys(where, table, keys)
        polygon = None
        if "polygon" in table:
            polygon = self.expect(table["polygon"], "expect.polygon")
            if polygon.status != "optimal" or polygon.cost is None:
                raise self.fail("expect.polygon.cost", "missing field (the cost with the "
                                                       "inscribed polygon)")
        status = self.string(f"{where}.status", table.get("status", "optimal"))
        if status not in EXPECTABLE_STATUSES:
            raise self.fail(f"{where}.status", f"must be one of "
                                               f"{', '.join(EXPECTABLE_STATUSES)}, got {status!r}")
        cost = table.get("cost")
        if cost is not None:
            if status != "optimal":
                raise self.fail(f"{where}.cost", f"a {status} scenario has no cost to expect")
            cost = self.number(f"{where}.cost", cost)
        tol = self.number(f"{where}.tolerance", table.get("tolerance", DEFAULT_TOLERANCE),
                          positive=True)
        return Expect(status=status, cost=cost, tolerance=tol, polygon=polygon)

    def scenario(self, table: dict[str, Any], digest: str) -> Scenario:
        self.unknown_keys("", table, _KNOWN)
        stem = None if self.source.startswith("<") else Path(self.source).stem
        for key in _REQUIRED:
            if key not in table and not (key == "name" and stem):
                raise self.fail(key, "missing field")
        # Without a name, a file is called after itself (its stem).
        name = self.string("name", table["name"]) if "name" in table else str(stem)
        if not _NAME.fullmatch(name):
            given = "" if "name" in table else " (the file's stem: the file gives no name)"
            raise self.fail("name", f"{name!r}{given} must start with a letter or digit and "
                                    f"use only letters, digits, '_', '-' and '.' (it names a "
                                    f"folder)")
        if len(name) > NAME_MAX:
            raise self.fail("name", f"{len(name)} characters, at most {NAME_MAX} (it names a "
                                    f"folder)")
        duration = self.number("duration", table["duration"], positive=True)
        steps = self.integer("steps", table.get("steps", 100), minimum=1)
        winding = self.integer("winding", table.get("winding", 0))
        description = self.string("description", table.get("description", ""))
        solver = None
        if "solver" in table:
            solver = self.string("solver", table["solver"])
            if split_name(solver)[0] not in NAMES:
                raise self.fail("solver", unknown_message(solver))
        settings = self.table("settings", table.get("settings", {}))
        transform, scale = self.family(table)
        start, goal = self.geometry(table)
        weights = None
        if "weights" in table:
            weights = self.weights(table["weights"], start.shape[0])
        try:
            if transform == "rigid":
                any_formation(start, goal, weights)
            else:
                make_deformable_formation(start, goal, weights, transform, scale)
        except FormationError as exc:
            # The checks above leave only the congruence test to fail here; its
            # message starts with the field ("goal: ...") and names the agents.
            field, _, message = str(exc).partition(": ")
            raise self.fail(field, message) from None
        raw_cons = table.get("constraints", [])
        if not isinstance(raw_cons, list):
            raise self.fail("constraints", f"expected a list of tables ([[constraints]]), got "
                                           f"{_show(raw_cons)}")
        cons = tuple(self.constraint(i, c) for i, c in enumerate(raw_cons))
        for i, con in enumerate(cons):
            try:
                con.check_window(duration)
            except FormqpError as exc:
                raise self.fail(f"constraints[{i}]", str(exc)) from None
        expect = self.expect(table["expect"]) if "expect" in table else None
        body = self.body(table)
        # After the file's own constraints, whose numbers the messages use.
        cons = cons + self.map_constraints(table)
        # Names are case-insensitive, as in the Python API.
        mode = self.string("mode", table.get("mode", "global")).lower()
        if mode not in MODES:
            raise self.fail("mode", f"expected one of {', '.join(map(repr, MODES))}, "
                                    f"got {mode!r}")
        dynamics, rates = self.dynamics(table, cons, int(start.shape[1]))
        if transform != "rigid":
            self.deformable(transform, cons, body, dynamics)
        return Scenario(name=name, duration=duration, start=start, goal=goal,
                        description=description, steps=steps, solver=solver, weights=weights,
                        winding=winding, constraints=cons, settings=settings, expect=expect,
                        body=body, mode=mode, dynamics=dynamics, start_velocity=rates[0],
                        goal_velocity=rates[1], transform=transform, scale=scale,
                        terrain=self.terrain(table), source=self.source, source_hash=digest)

    def terrain(self, table: dict[str, Any]) -> tuple[Terrain, ...]:
        """The ``[[terrain]]`` tables: ``vertices`` and ``factor`` each."""
        raw = table.get("terrain", [])
        if not isinstance(raw, list):
            raise self.fail("terrain", f"expected a list of tables ([[terrain]]), got "
                                       f"{_show(raw)}")
        out = []
        for i, value in enumerate(raw):
            field = f"terrain[{i}]"
            spec = dict(self.table(field, value))
            self.unknown_keys(field, spec, ["vertices", "factor"])
            for key in ("vertices", "factor"):
                if key not in spec:
                    raise self.fail(f"{field}.{key}", "missing field")
            try:
                out.append(Terrain(spec["vertices"], spec["factor"]))
            except FormqpError as exc:
                raise self.fail(field, str(exc)) from None
        try:
            return validate_terrain(out)
        except FormqpError as exc:
            raise self.fail("terrain", str(exc)) from None

    def family(self, table: dict[str, Any]) -> tuple[str, tuple[float, float] | None]:
        """``transform`` (any case) and ``scale = [lo, hi]`` (only with a transform that
        scales; ``hi`` may be ``inf``)."""
        transform = self.string("transform", table.get("transform", "rigid")).lower()
        if transform not in TRANSFORMS:
            raise self.fail("transform", f"expected one of {', '.join(map(repr, TRANSFORMS))},"
                                         f" got {transform!r}")
        self.scaling = transform != "rigid"
        if "scale" not in table:
            return transform, None
        if not self.scaling:
            raise self.fail("scale", "only applies with transform = \"similarity\" or "
                                     "\"affine\" (a rigid formation keeps its size)")
        value = table["scale"]
        if not isinstance(value, list) or len(value) != 2:
            raise self.fail("scale", f"expected [lo, hi], got {_show(value)}")
        bounds = [self.number(f"scale[{i}]", v) for i, v in enumerate(value)]
        try:
            return transform, parse_scale(bounds)
        except FormqpError as exc:
            raise self.fail("scale", str(exc).partition(": ")[2]) from None

    def deformable(self, transform: str, cons: tuple[Constraint, ...],
                   body: NDArray | None, dynamics: str) -> None:
        """What a plan that scales and shears refuses, named by field."""
        if body is not None:
            raise self.fail("body", f"a carried body cannot follow a formation that changes "
                                    f"shape (transform = \"{transform}\")")
        if dynamics != "velocity":
            raise self.fail("dynamics", f"transform = \"{transform}\" plans minimum-velocity "
                                        f"motions only")
        for i, con in enumerate(cons):
            why = REFUSED.get(type(con)) or geometric_refusal(con)
            if why is None and type(con) not in CANON_METHODS and not isinstance(
                    con, _regions.Obstacle | _regions.Region):
                why = f"not supported with transform = \"{transform}\""
            if why is not None:
                raise self.fail(f"constraints[{i}] ({type(con).__name__})", why)

    def body(self, table: dict[str, Any]) -> NDArray[np.float64] | None:
        """The carried polygon in start-frame (world) coordinates: as given with start
        and goal; in the shape's own frame with ``shape`` and poses, placed at the start
        pose like the shape."""
        if "body" not in table:
            return None
        try:
            body = _regions.validate_body(table["body"])
        except FormqpError as exc:
            raise self.fail("body", str(exc).partition(": ")[2]) from None
        if "shape" in table:
            body = _place(body, self.pose("start_pose", table["start_pose"]))
        return body

    def map_constraints(self, table: dict[str, Any]) -> tuple[Constraint, ...]:
        """The region and obstacles of ``map``: a map_server YAML file (relative to the
        scenario file), or a table ``{ file = ..., clearance = ..., unknown = ... }``."""
        if "map" not in table:
            return ()
        from .maps import UNKNOWN_AS, load_map

        value = table["map"]
        spec = {"file": value} if isinstance(value, str) else self.table("map", value)
        self.unknown_keys("map", spec, ("file", "clearance", "unknown"))
        if "file" not in spec:
            raise self.fail("map.file", "missing field (the map's YAML file)")
        name = self.string("map.file" if isinstance(value, dict) else "map", spec["file"])
        clearance = self.number("map.clearance", spec.get("clearance", 0.0))
        if clearance < 0:
            raise self.fail("map.clearance", f"must be >= 0, got {clearance!r}")
        unknown = self.string("map.unknown", spec.get("unknown", "occupied"))
        if unknown not in UNKNOWN_AS:
            raise self.fail("map.unknown", f"expected one of {', '.join(UNKNOWN_AS)}, got "
                                           f"{unknown!r}")
        base = Path(self.source).parent if self.source != "<string>" else Path.cwd()
        try:
            grid = load_map(base / name, clearance, unknown=unknown)
        except FormqpError as exc:
            raise self.fail("map", str(exc)) from None
        return grid.constraints

    def dynamics(self, table: dict[str, Any], cons: tuple[Constraint, ...], dim: int) -> tuple[
            str, tuple[tuple[float, ...] | None, ...]]:
        """``dynamics`` and the end rates that go with it (``dim`` + 1 numbers each)."""
        dynamics = self.string("dynamics", table.get("dynamics", "velocity")).lower()
        if dynamics not in DYNAMICS:
            raise self.fail("dynamics", f"expected one of {', '.join(DYNAMICS)}, got "
                                        f"{dynamics!r}")
        rates: list[tuple[float, ...] | None] = []
        for key in ("start_velocity", "goal_velocity"):
            if key not in table:
                rates.append(None)
                continue
            if dynamics != "acceleration":
                raise self.fail(key, "only applies with dynamics = \"acceleration\"")
            value = table[key]
            what = "[v_x, v_y, turn rate]" if dim == 2 else "[v_x, v_y, v_z, yaw rate]"
            if not isinstance(value, list) or len(value) != dim + 1:
                raise self.fail(key, f"expected {what}, got {_show(value)}")
            rates.append(tuple(self.number(f"{key}[{i}]", v) for i, v in enumerate(value)))
        if dynamics != "acceleration":
            for i, con in enumerate(cons):
                if isinstance(con, _constraints.ACCELERATION_ONLY):
                    raise self.fail(f"constraints[{i}] ({type(con).__name__})",
                                    "only applies with dynamics = \"acceleration\"")
        return dynamics, tuple(rates)


def _show(value: Any) -> str:
    """A value for an error message: its TOML-ish type and a short repr."""
    kind = {bool: "boolean", int: "integer", float: "float", str: "string", list: "array",
            dict: "table"}.get(type(value), type(value).__name__)
    text = repr(value)
    return f"{kind} {text if len(text) <= 60 else text[:57] + '...'}"


def _place(shape: NDArray, pose: tuple[float, ...]) -> NDArray[np.float64]:
    """Positions of the body-frame ``shape`` at ``pose`` (x, y, heading in degrees, and
    the altitude z of a 3-D shape, 0 by default): a 3-D shape yaws about the vertical."""
    x, y, heading = pose[:3]
    turned = shape[:, :2] @ rotation_matrix(math.radians(heading)).T + np.array([x, y])
    if shape.shape[1] == 2:
        return turned
    z = pose[3] if len(pose) > 3 else 0.0
    return np.column_stack([turned, shape[:, 2] + z])


# ---------------------------------------------------------------------------
# Running


@dataclass(frozen=True, eq=False)
class ScenarioResult:
    """The outcome of :func:`run_scenario`.

    Attributes
    ----------
    scenario : Scenario
    plan : Plan, DeformablePlan or None
        None when the run failed; a DeformablePlan for ``transform`` "similarity" or
        "affine".
    status : str
        ``"optimal"``, ``"inaccurate"``, ``"infeasible"`` or ``"solver_error"``.
    error : str or None
        The failure's message.
    solver : str
        The backend asked for.
    steps : int
        K actually used.
    unconstrained_cost : float
        The closed-form optimum without constraints: a lower bound, and the cost
        itself when no constraint binds (for ``dynamics = "acceleration"``, the solved
        optimum without constraints).
    constraints_bind : bool or None
        Whether the constraints raise the cost above the closed form (None without
        a plan).
    wall_time : float
        Seconds spent in the planner.
    """

    scenario: Scenario
    plan: Plan | DeformablePlan | None
    status: str
    error: str | None
    solver: str
    steps: int
    unconstrained_cost: float
    constraints_bind: bool | None
    wall_time: float

    @property
    def cost(self) -> float | None:
        return None if self.plan is None else self.plan.cost

    @property
    def closed_form_cost(self) -> float | None:
        """The analytic cost, when the plan shows no constraint binds (else None)."""
        return self.unconstrained_cost if self.constraints_bind is False else None

    @property
    def check(self) -> str:
        """``"pass"`` or ``"fail"`` against ``[expect]``, ``""`` without one."""
        exp = self.scenario.expect
        if exp is None:
            return ""
        return "pass" if exp.check(self.status, self.cost, self.approximation) else "fail"

    @property
    def approximation(self) -> str | None:
        """How the solver replaced cones it does not have (None: solved as stated)."""
        return None if self.plan is None else self.plan.solution.approximation

    @property
    def ok(self) -> bool:
        """The run did what the scenario expects (an optimal plan when it has no ``[expect]``)."""
        exp = self.scenario.expect or Expect()
        return exp.check(self.status, self.cost, self.approximation)

    def row(self) -> dict[str, Any]:
        """One line of a batch summary, as plain values."""
        p = self.plan
        exp = self.scenario.expect
        rigid = p if isinstance(p, Plan) else None
        return {
            "name": self.scenario.name, "file": self.scenario.source, "status": self.status,
            "ok": self.ok, "agents": self.scenario.n_agents, "steps": self.steps,
            "solver": p.solution.solver if p is not None else self.solver,
            "approximation": self.approximation or "",
            "cost": self.cost,
            "expected_cost": None if exp is None else exp.applying(self.approximation).cost,
            "check": self.check, "closed_form_cost": self.closed_form_cost,
            "distance_error": None if rigid is None else rigid.distance_error,
            "goal_error": None if p is None else p.goal_error,
            # With obstacles a plan is many QPs: their total (setup and solve), not the last.
            "solve_time": None if p is None else (
                rigid.scp.qp_time if rigid is not None and rigid.scp is not None
                else p.solution.solve_time),
            "setup_time": (None if p is None or (rigid is not None and rigid.scp is not None)
                           else p.solution.setup_time),
            "wall_time": self.wall_time, "error": self.error or "",
        }

    def report(self) -> str:
        """A short human-readable summary, as ``formqp plan`` prints it."""
        s = self.scenario
        lines = [f"{s.name}: {s.n_agents} agents, {self.steps} steps, t_f = {s.duration:g} s, "
                 f"{len(s.constraints)} constraint(s)"]
        p = self.plan
        if isinstance(p, DeformablePlan):
            lines.extend(self._deformable_lines(p))
        elif p is not None:
            sol = p.solution
            lines.append(f"  cost            {p.cost:.6f}")
            label = "closed form" if s.dynamics == "velocity" else "unconstrained"
            if s.terrain:
                lines.append(f"  {label:<16}n/a, across terrain (on uniform ground "
                             f"{self.unconstrained_cost:.6f})")
            elif self.constraints_bind:
                lines.append(f"  {label:<16}n/a, constraints bind (unconstrained optimum "
                             f"{self.unconstrained_cost:.6f})")
            else:
                lines.append(f"  {label:<16}{self.unconstrained_cost:.6f}")
            bound = " (upper bound)" if p.distance_error_is_bound else ""
            lines.append(f"  distance error  {p.distance_error:.3g}{bound}")
            lines.append(f"  goal error      {p.goal_error:.3g}")
            # An interior-point solver on a QP with no inequality (no constraint, or only
            # equalities) stops at its first linear solve: that is no failure.
            its = ("0 iterations (no inequality rows: solved by one linear system)"
                   if sol.iterations == 0 and sol.ok else f"{sol.iterations} iterations")
            last = " (the last convex step)" if p.scp is not None else ""
            lines.append(f"  solver          {sol.solver}, status {sol.status.value}, {its}"
                         f"{last}")
            if sol.status.value == "inaccurate":
                what = ("the last convex step's QP" if p.scp is not None else "the QP")
                held = ("; the plan itself meets the constraints on the dense check between "
                        "nodes" if p.scp is not None and p.scp.converged else "")
                other = "" if sol.solver.lower().endswith("clarabel") else ", or clarabel"
                lines.append(f"  inaccurate      the solver stopped, but formqp's check of "
                             f"its answer to {what} (residuals, relative 1e-6) failed{held}; "
                             f"try tighter tolerances in settings{other}")
            if sol.approximation:
                lines.append(f"  approximation   {sol.approximation}: the cost is that of an "
                             f"inner approximation (up to 0.12 % above the cone's)")
            if p.scp is not None:
                lines.append(f"  {p.scp.mode:<15} {p.scp.iterations} convex steps, "
                             f"converged {p.scp.converged}, QP time "
                             f"{p.scp.qp_time * 1e3:.1f} ms in all")
                if p.route is not None:
                    r = p.route
                    lines.append(f"  global route    {len(r.route)} of {r.cells} cells, "
                                 f"{r.routes_tried} routes, cost {r.route_cost:.6f} before "
                                 f"the polish ({_kept(r)}); "
                                 f"cells {r.cells_time * 1e3:.0f} ms, graph "
                                 f"{r.graph_time * 1e3:.0f} ms, route QPs "
                                 f"{r.route_time * 1e3:.0f} ms, polish "
                                 f"{r.polish_time * 1e3:.0f} ms")
                lines.append(f"  times           total {self.wall_time * 1e3:.1f} ms")
            else:
                lines.append(f"  times           setup {sol.setup_time * 1e3:.2f} ms, solve "
                             f"{sol.solve_time * 1e3:.2f} ms, total "
                             f"{self.wall_time * 1e3:.1f} ms")
        else:
            lines.append(f"  status          {self.status}")
            lines.append(f"  error           {self.error}")
        if s.expect is not None:
            exp = s.expect.applying(self.approximation)
            which = " ([expect.polygon], for the inscribed polygon)" if exp is not s.expect else ""
            want = (f"cost {exp.cost!r} ± {exp.tolerance:g}{which}" if exp.cost is not None
                    else f"status {exp.status}")
            lines.append(f"  expect          {want}: {self.check}")
        return "\n".join(lines)

    def _deformable_lines(self, p: DeformablePlan) -> list[str]:
        """The report's lines for a plan that scales and shears."""
        sol = p.solution
        lo, hi = p.formation.scale
        sv = p.singular_values
        label = "closed form" if not self.constraints_bind else "unconstrained"
        bind = ", constraints or scale bind" if self.constraints_bind else ""
        what = "scale" if p.transform == "similarity" else "singular values"
        steps = [] if p.scp is None else [
            f"  obstacles       {p.scp.iterations} convex steps from the {p.scp.initial}, "
            f"converged {p.scp.converged}, QP time {p.scp.qp_time * 1e3:.1f} ms in all"]
        return [*steps,
            f"  cost            {p.cost:.6f}",
            f"  {label:<16}{self.unconstrained_cost:.6f}{bind}",
            f"  transform       {p.transform}, scale bounds [{lo:g}, {hi:g}], {what} "
            f"{sv[:, 1].min():.4g} to {sv[:, 0].max():.4g}",
            f"  min distance    {p.min_distance:.4g} ({p.min_distance_ratio:.4g} × the "
            f"pair's start distance)",
            f"  goal error      {p.goal_error:.3g}",
            f"  solver          {sol.solver}, status {sol.status.value}, "
            f"{sol.iterations} iterations",
            f"  times           setup {sol.setup_time * 1e3:.2f} ms, solve "
            f"{sol.solve_time * 1e3:.2f} ms, total {self.wall_time * 1e3:.1f} ms",
        ]

    def files(self, *, plot: bool = True, animate: bool = False,
              options: Mapping[str, Any] | None = None, progress: bool = False,
              html: bool = False, stage: Callable[[str], None] | None = None
              ) -> dict[str, bytes]:
        """The run's output files, name -> content: ``trajectory.csv`` and the figure
        ``plan.png`` (and ``plan.gif`` with ``animate``, the interactive ``plan.html``
        with ``html``) when there is a plan, and always ``plan.json`` (last, so its
        presence marks a complete set).

        ``options`` are recorded in ``plan.json`` (how the run was asked for). A
        trajectory above :data:`TRAJECTORY_WARN_BYTES` warns
        (:class:`~formqp.LargeOutputWarning`), and ``progress`` shows its writing;
        ``stage`` is called with ``"writing NAME"`` before each file is made.
        """
        def making(name: str) -> None:
            if stage is not None:
                stage(f"writing {name}")

        out: dict[str, bytes] = {}
        if isinstance(self.plan, DeformablePlan):
            # The trajectory and the figure (no GIF or HTML view yet for a shape that
            # changes).
            making("trajectory.csv")
            out["trajectory.csv"] = deformable_trajectory_csv(self.plan)
            if plot:
                from . import figures

                making("plan.png")
                out["plan.png"] = figures.to_png(figures.deformable_figure(
                    self.plan, title=self.scenario.name))
        elif self.plan is not None:
            size = trajectory_csv_size(self.plan)
            big = size > TRAJECTORY_WARN_BYTES
            if big:
                p = self.plan
                warnings.warn(
                    f"trajectory.csv: about {size / 2**30:.3g} GiB ({p.steps + 1} nodes × "
                    f"{p.formation.n_agents} agents); writing it takes a while, fewer steps "
                    f"give a smaller file", LargeOutputWarning, stacklevel=2)
            making("trajectory.csv")
            out["trajectory.csv"] = trajectory_csv(self.plan, progress=progress and big)
            title = self.scenario.name
            if plot or animate:
                from . import figures  # matplotlib is only loaded for figures

                flat = self.plan.formation.offsets.shape[1] == 2
                if plot:
                    making("plan.png")
                    draw = figures.render_figure if flat else figures.render_figure_3d
                    out["plan.png"] = draw(self.plan, title=title)
                if animate:
                    making("plan.gif")
                    out["plan.gif"] = figures.render_animation(self.plan, title=title)
            if html:
                from .view import render_html

                making("plan.html")
                out["plan.html"] = render_html(self.plan, title=title).encode()
        making("plan.json")
        meta = self.metadata(options)
        meta["files"] = sorted(out)
        out["plan.json"] = (json.dumps(meta, indent=2, allow_nan=False, default=_jsonable)
                            + "\n").encode()
        return out

    def metadata(self, options: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """What ``plan.json`` holds: the summary row, the plan's summary, the scenario
        and the versions of the software that computed it."""
        s = self.scenario
        p = self.plan
        meta: dict[str, Any] = {
            "format": 1,
            "result": _finite(self.row()),
            "scenario": {
                "name": s.name, "description": s.description, "file": s.source,
                "sha256": s.source_hash, "duration": s.duration, "steps": self.steps,
                "agents": s.n_agents, "winding": s.winding, "dynamics": s.dynamics,
                "weights": None if s.weights is None else s.weights.tolist(),
                "constraints": [c.label() for c in s.constraints],
                "terrain": [t.label() for t in s.terrain],
                "expect": None if s.expect is None else dataclasses.asdict(s.expect),
                "start": s.start.tolist(), "goal": s.goal.tolist(),
                "body": None if s.body is None else s.body.tolist(),
                "transform": s.transform,
                "scale": None if s.scale is None else list(s.scale),
            },
            "options": dict(options or {}),
            "unconstrained_cost": (self.unconstrained_cost
                                   if math.isfinite(self.unconstrained_cost) else None),
            "constraints_bind": self.constraints_bind,
            "plan": None,
            # The backend that ran ("auto" names none; cvxpy's is "cvxpy/SOLVER").
            "versions": versions(self.solver if p is None
                                 else p.solution.solver.split("/")[0]),
            "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        }
        if p is not None:
            meta["plan"] = _finite({
                **p.summary(),
                "heading_units": "radians, relative to the start heading",
                "settings": dict(p.solution.settings),
                "violations": p.violations,
            })
            if (isinstance(p, Plan) and p.centroid_rate is not None
                    and p.heading_rate is not None):
                # What the nodes of trajectory.csv do not say: a smooth plan's node rates
                # (formqp.io.export.load_plan reads them back), in full precision.
                meta["plan"]["node_rates"] = {"centroid": p.centroid_rate.tolist(),
                                              "heading": p.heading_rate.tolist()}
        return meta


def _kept(route: Any) -> str:
    """Which of the global mode's two plans the result is, for the report."""
    if route.polished:
        return "the polished plan kept"
    if route.polish_error:
        return f"the route plan kept: the polish failed ({route.polish_error})"
    return "the route plan kept: the polish was not cheaper"


def _unconstrained(scenario: Scenario, k: int, smooth: dict[str, Any]) -> float:
    """The optimum without constraints: the closed form, or for a turning
    minimum-acceleration plan or one with end rates (no closed form) a Clarabel solve."""
    if scenario.transform != "rigid":
        f = make_deformable_formation(scenario.start, scenario.goal, scenario.weights,
                                      scenario.transform, scenario.scale)
        return unconstrained_cost(f, scenario.duration)
    try:
        if scenario.start_velocity is not None or scenario.goal_velocity is not None:
            raise FormqpError("end rates: no closed form")
        return closed_form(scenario.start, scenario.goal, duration=scenario.duration, steps=k,
                           weights=scenario.weights, winding=scenario.winding,
                           dynamics=scenario.dynamics).cost
    except FormqpError:
        return plan(scenario.start, scenario.goal, duration=scenario.duration, steps=k,
                    weights=scenario.weights, winding=scenario.winding, **smooth).cost


def run_scenario(scenario: Scenario | str | Path, *, solver: str | None = None,
                 steps: int | None = None) -> ScenarioResult:
    """Plan a scenario and check it against its ``[expect]`` table.

    Failures the scenario may meet on purpose (infeasible constraints, a solver
    that fails or is missing) are reported in the result, not raised.

    Parameters
    ----------
    scenario : Scenario, or str or Path
        A loaded scenario, or a file to load with :func:`load_scenario` (whose
        :class:`ScenarioError` is raised).
    solver : str, optional
        Override the scenario's backend (default: its own, else ``"auto"``).
    steps : int, optional
        Override the scenario's number of intervals K.

    Returns
    -------
    ScenarioResult
    """
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    backend = solver or scenario.solver or "auto"
    k = scenario.steps if steps is None else steps
    smooth: dict[str, Any] = {"dynamics": scenario.dynamics,
                              "start_velocity": scenario.start_velocity,
                              "goal_velocity": scenario.goal_velocity}
    unconstrained = math.nan
    result: Plan | DeformablePlan | None = None
    error: str | None = None
    began = time.perf_counter()
    try:
        unconstrained = _unconstrained(scenario, k, smooth)
        # The first use imports the backend: keep that out of the planning time.
        get_solver(backend)
        began = time.perf_counter()
        with warnings.catch_warnings():
            # An inaccurate answer is reported through the status, not as a warning.
            warnings.simplefilter("ignore", InaccurateSolutionWarning)
            result = plan(scenario.start, scenario.goal, duration=scenario.duration, steps=k,
                          solver=backend, constraints=scenario.constraints,
                          weights=scenario.weights, winding=scenario.winding,
                          settings=scenario.settings, body=scenario.body, mode=scenario.mode,
                          terrain=scenario.terrain, transform=scenario.transform,
                          scale=scenario.scale, **smooth)
        status = result.solution.status.value
        f = result.formation
        if result.goal_error > f.tolerance + f.fit_error:
            # A plan that does not reach the goal is no answer, whatever the solver said.
            status = "goal_missed"
            error = (f"the plan misses the goal by {result.goal_error:.3g}, more than the "
                     f"tolerance {f.tolerance + f.fit_error:.3g}")
    except InfeasibleError as exc:
        status, error = "infeasible", str(exc)
    except SolverError as exc:
        status, error = "solver_error", str(exc)
    except FormqpError as exc:
        # Found only when planning (a plan too large for the memory, say).
        status, error = "invalid", str(exc)
    wall = time.perf_counter() - began
    # The optimum is unique (the energy is strictly convex in the free nodes), so the
    # constraints bind exactly when they keep the plan from the closed-form cost; across
    # terrain the closed form is not the optimum, and that question has no answer.
    bind = None if result is None or scenario.terrain else (
        (bool(scenario.constraints) or scenario.scale is not None)
        and result.cost > unconstrained + _BIND_RTOL * max(1.0, unconstrained))
    return ScenarioResult(scenario=scenario, plan=result, status=status, error=error,
                          solver=backend, steps=k, unconstrained_cost=unconstrained,
                          constraints_bind=bind, wall_time=wall)


# ---------------------------------------------------------------------------
# Output files

#: Columns of ``trajectory.csv``.
TRAJECTORY_COLUMNS = ("node", "time", "agent", "x", "y", "centroid_x", "centroid_y",
                      "heading_rad")


#: Above this estimated size, writing ``trajectory.csv`` warns
#: (:class:`~formqp.LargeOutputWarning`) and ``formqp plan`` shows its progress.
TRAJECTORY_WARN_BYTES = 100 * 2**20


def trajectory_csv_size(p: Plan, samples: int = 64) -> int:
    """About how many bytes :func:`trajectory_csv` writes: the mean length of the rows
    of ``samples`` nodes spread over the plan, formatted as the file formats them,
    times the number of rows."""
    nodes = np.unique(np.linspace(0, p.steps, min(samples, p.steps + 1)).astype(int))
    chars, times = 0, p.times.tolist()
    for k in nodes.tolist():
        pos = p.formation.place(p.centroid[k], p.heading[k])
        tail = len(",".join(repr(float(v)) for v in (*p.centroid[k], p.heading[k])))
        chars += sum(len(f"{k},{times[k]!r},{i},") + len(",".join(map(repr, row.tolist())))
                     + tail + 2 for i, row in enumerate(pos))
    header = len(",".join(TRAJECTORY_COLUMNS_3D)) + 1
    return header + round(chars / nodes.size * (p.steps + 1))


def trajectory_csv(p: Plan, progress: bool = False) -> bytes:
    """One row per node and agent; floats in full precision (``repr``), so reading the
    file back gives the plan's positions exactly. ``heading_rad`` is in radians,
    relative to the start heading (the yaw of a 3-D formation, whose rows also have
    ``z`` and ``centroid_z``, see :data:`TRAJECTORY_COLUMNS_3D`).
    :func:`write_trajectory_csv` streams the same bytes to a file; ``progress`` shows
    a bar on standard error."""
    buffer = io.BytesIO()
    write_trajectory_csv(p, buffer, progress=progress)
    return buffer.getvalue()


def write_trajectory_csv(p: Plan, out: BinaryIO, points: int = 1 << 16,
                         progress: bool = False) -> int:
    """Write :func:`trajectory_csv`'s bytes to the binary file ``out`` block by block of
    nodes (about ``points`` rows at a time, from :meth:`Plan.node_blocks`), so that
    neither the positions nor the text of a large planar plan is ever held whole (a 3-D
    plan's are written at once). Returns the number of bytes written; ``progress``
    shows a bar of the nodes written on standard error."""
    if p.formation.start.shape[1] == 3:
        return out.write(_trajectory_csv_3d(p))
    written = out.write((",".join(TRAJECTORY_COLUMNS) + "\n").encode())
    n = p.formation.n_agents
    times = p.times.tolist()
    tails = [f",{cx!r},{cy!r},{h!r}" for (cx, cy), h in zip(p.centroid.tolist(),
                                                            p.heading.tolist(), strict=True)]
    bar = tqdm(total=p.steps + 1, unit="node", desc="trajectory.csv", file=sys.stderr,
               disable=not progress, leave=False, unit_scale=True)
    for nodes, x, y in p.node_blocks(points):
        bar.update(nodes.stop - nodes.start)
        # Formatting each float once and joining strings is several times faster than
        # csv.writer here, which matters for batches of many small plans.
        xs = list(map(repr, x.ravel().tolist()))
        ys = list(map(repr, y.ravel().tolist()))
        lines: list[str] = []
        for row, k in enumerate(range(nodes.start, nodes.stop)):
            head, tail = f"{k},{times[k]!r},", tails[k]
            base = row * n
            lines.extend(f"{head}{i},{xs[base + i]},{ys[base + i]}{tail}" for i in range(n))
        lines.append("")
        written += out.write("\n".join(lines).encode())
    bar.close()
    return written


#: Columns of ``trajectory.csv`` for a formation that scales and shears: the rigid
#: columns, then the linear map ``A = [[a11, a12], [a21, a22]]`` at the node
#: (``heading_rad`` is its heading, the angle of its similarity part).
TRAJECTORY_COLUMNS_DEFORMABLE = (*TRAJECTORY_COLUMNS, "a11", "a12", "a21", "a22")


def deformable_trajectory_csv(p: DeformablePlan) -> bytes:
    """``trajectory.csv`` of a :class:`~formqp.recovery.affine.DeformablePlan`: one row
    per node and agent, floats in full precision (``repr``); agents move on straight
    segments between nodes."""
    n = p.formation.n_agents
    lines = [",".join(TRAJECTORY_COLUMNS_DEFORMABLE)]
    for k, t in enumerate(p.times.tolist()):
        tail = ",".join(map(repr, [*p.centroid[k].tolist(), float(p.heading[k]),
                                   *p.maps[k].ravel().tolist()]))
        lines.extend(f"{k},{t!r},{i},{x!r},{y!r},{tail}"
                     for i, (x, y) in zip(range(n), p.positions[k].tolist(), strict=True))
    lines.append("")
    return "\n".join(lines).encode()


#: Columns of ``trajectory.csv`` for a 3-D formation.
TRAJECTORY_COLUMNS_3D = ("node", "time", "agent", "x", "y", "z", "centroid_x", "centroid_y",
                         "centroid_z", "heading_rad")


def _trajectory_csv_3d(p: Plan) -> bytes:
    k1, n = p.positions.shape[:2]
    pos = [list(map(repr, p.positions[..., a].ravel().tolist())) for a in range(3)]
    heads = [f"{k},{t!r}," for k, t in enumerate(p.times.tolist())]
    tails = [f",{c[0]!r},{c[1]!r},{c[2]!r},{h!r}"
             for c, h in zip(p.centroid.tolist(), p.heading.tolist(), strict=True)]
    lines = [",".join(TRAJECTORY_COLUMNS_3D)]
    lines.extend(f"{heads[k]}{i},{pos[0][k * n + i]},{pos[1][k * n + i]},{pos[2][k * n + i]}"
                 f"{tails[k]}" for k in range(k1) for i in range(n))
    lines.append("")
    return "\n".join(lines).encode()


#: Every file a run may write into its folder.
OUTPUT_FILES = ("trajectory.csv", "plan.png", "plan.gif", "plan.html", "plan.json")


def replace_outputs(directory: str | Path, files: Mapping[str, bytes]) -> None:
    """Replace a run's outputs in ``directory`` by ``files``: the old ``plan.json`` goes
    first (it must not vouch for files being replaced), then any output of an earlier
    run that this one does not write (a stale trajectory beside a failed run's
    plan.json), then the new files, ``plan.json`` last."""
    d = Path(directory)
    (d / "plan.json").unlink(missing_ok=True)
    for name in OUTPUT_FILES:
        if name not in files:
            (d / name).unlink(missing_ok=True)
    write_files(d, files)


def write_files(directory: str | Path, files: Mapping[str, bytes]) -> None:
    """Write ``files`` into ``directory`` atomically, in the given order.

    Each file goes to a temporary name in the same folder and is then renamed
    over the target, so an interrupt never leaves a half-written file.
    """
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    for name, content in files.items():
        atomic_write(d / name, content)


def atomic_write(path: Path, content: bytes) -> None:
    """Replace ``path`` by ``content`` in one rename (temporary file in the same folder)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_bytes(content)
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)


def versions(solver: str) -> dict[str, str | None]:
    """Versions of Python, formqp and the numerical packages a run depends on."""
    names = ["formqp", "numpy", "scipy", split_name(solver)[0]]
    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in dict.fromkeys(names):
        out[name] = package_version(name)
    return out


def _finite(values: dict[str, Any]) -> dict[str, Any]:
    """JSON has no inf or nan: write them as strings."""
    def fix(v: Any) -> Any:
        if isinstance(v, float) and not math.isfinite(v):
            return str(v)
        if isinstance(v, dict):
            return {k: fix(x) for k, x in v.items()}
        return v
    return {k: fix(v) for k, v in values.items()}


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"cannot write {type(value).__name__} to JSON")
