"""Scenario files: reading a TOML case and validating it into a :class:`Scenario`.

A scenario is validated completely when it is loaded, before any solve; every
problem is a :class:`ScenarioError` naming the file, the field and, where it
applies, the agent (numbered from 0, as in the arrays).
:func:`formqp.io.run.run_scenario` plans it.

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
import math
import numbers
import re
import tomllib
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import FormationError, FormqpError, ScenarioError, UnitsWarning
from ..geometry import rotation_matrix
from ..model import constraints as _constraints
from ..model import regions as _regions
from ..model.constraints import Constraint
from ..model.dynamics import DYNAMICS
from ..model.spatial import any_formation
from ..model.terrain import Terrain, validate_terrain
from ..model.transform import TRANSFORMS, make_deformable_formation, parse_scale
from ..obstacles import MODES
from ..obstacles.deformable import geometric_refusal
from ..qp.affine import REFUSED
from ..qp.canon import CANON_METHODS
from ..solvers import NAMES, split_name, unknown_message

__all__ = [
    "ANGLE_KEYS",
    "CONSTRAINT_TYPES",
    "DEFAULT_TOLERANCE",
    "EXPECTABLE_STATUSES",
    "NAME_MAX",
    "Expect",
    "Scenario",
    "Validator",
    "load_scenario",
    "parse_scenario",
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
    return Validator(source).scenario(table, hashlib.sha256(raw).hexdigest())


class Validator:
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
