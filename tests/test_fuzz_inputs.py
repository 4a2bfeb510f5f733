"""Fuzzing malformed inputs: every failure is a FormqpError whose message names the field."""

from __future__ import annotations

import copy
import math
import warnings

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import formqp
from formqp.io.schema import Validator

S = [[0.0, 0.0], [0.0, 1.0]]
G = [[0.5, 0.0], [1.0, 3**0.5 / 2]]

# Values of every kind a TOML file or a Python caller might put in the wrong place.
junk = st.recursive(
    st.none() | st.booleans() | st.integers(-10**20, 10**20)
    | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=8)
    | st.complex_numbers(max_magnitude=10, allow_nan=False),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=5), inner,
                                                                max_size=3),
    max_leaves=8)

BASE = {
    "name": "fuzz", "duration": 1.0, "steps": 4, "start": S, "goal": G,
    "weights": [1.0, 2.0], "winding": 0, "solver": "clarabel", "settings": {},
    "constraints": [{"type": "CentroidSpeed", "max": 2.0, "end": 0.5},
                    {"type": "HeadingRange", "lower_deg": -10.0, "upper_deg": 90.0},
                    {"type": "Obstacle", "vertices": [[5, 5], [6, 5], [5, 6]],
                     "clearance": 0.1}],
    "expect": {"cost": 1.0, "tolerance": 1e-3},
}
# Paths into BASE that the fuzzer replaces, and the field name the error must carry.
TARGETS = [
    (("name",), "name"), (("duration",), "duration"), (("steps",), "steps"),
    (("start",), "start"), (("goal",), "goal"), (("weights",), "weights"),
    (("winding",), "winding"), (("solver",), "solver"), (("settings",), "settings"),
    (("start", 1), "start"), (("goal", 0, 1), "goal"), (("weights", 0), "weights"),
    (("constraints",), "constraints"), (("constraints", 0), "constraints[0]"),
    (("constraints", 0, "max"), "constraints[0]"), (("constraints", 0, "end"), "constraints[0]"),
    (("constraints", 1, "lower_deg"), "constraints[1]"),
    (("constraints", 2, "vertices"), "constraints[2]"),
    (("constraints", 2, "vertices", 1), "constraints[2]"),
    (("constraints", 2, "clearance"), "constraints[2]"),
    (("expect",), "expect"), (("expect", "cost"), "expect"),
    (("expect", "tolerance"), "expect"),
]


def _tomlish(value):
    """What TOML can hold: no None, no complex numbers (tomllib never returns them)."""
    if value is None or isinstance(value, complex):
        return "x"
    if isinstance(value, list):
        return [_tomlish(v) for v in value]
    if isinstance(value, dict):
        return {k: _tomlish(v) for k, v in value.items()}
    return value


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(target=st.sampled_from(TARGETS), value=junk)
def test_malformed_scenarios_name_their_field(target, value):
    path, field = target
    table = copy.deepcopy(BASE)
    where = table
    for key in path[:-1]:
        where = where[key]
    where[path[-1]] = _tomlish(value)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", formqp.UnitsWarning)
        try:
            Validator("fuzz.toml").scenario(table, "")
        except formqp.ScenarioError as exc:
            # A start that is valid on its own may still not match the goal.
            accepted = ("start", "goal") if field == "start" else (field,)
            assert exc.field is not None and exc.field.startswith(accepted), exc
            assert str(exc).startswith(f"fuzz.toml: {exc.field}: "), exc


API_ARGS = ["start", "goal", "duration", "steps", "winding", "weights", "constraints",
            "settings", "solver", "mode", "body"]


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(name=st.sampled_from(API_ARGS), value=junk)
def test_malformed_api_arguments_name_their_field(name, value):
    kwargs = {"start": S, "goal": G, "steps": 4, name: value}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", formqp.UnitsWarning)
        try:
            formqp.plan(**kwargs)
        except formqp.InfeasibleError:
            pass  # a valid but impossible request (a body that hits nothing cannot)
        except formqp.FormqpError as exc:
            text = str(exc)
            expected = {"body": "body", "settings": "setting", "solver": "solver"}.get(name, name)
            assert expected in text.split(":")[0] + text, exc
            if name not in ("settings", "solver"):
                # A start that is valid on its own may still not match the goal.
                accepted = ("start", "goal") if name == "start" else (expected,)
                assert text.startswith(accepted), exc


CONSTRAINTS = {
    formqp.CentroidBox: ("lower", "upper", "start", "end"),
    formqp.CentroidSpeed: ("max", "start", "end"),
    formqp.TurnRate: ("max", "start", "end"),
    formqp.HeadingRange: ("lower", "upper", "start", "end"),
    formqp.Waypoint: ("time", "centroid", "heading"),
    formqp.AgentSpeed: ("max", "start", "end"),
    formqp.Obstacle: ("vertices", "clearance", "start", "end"),
    formqp.Region: ("vertices", "start", "end"),
}
VALID = {
    formqp.CentroidBox: {}, formqp.CentroidSpeed: {"max": 1.0}, formqp.TurnRate: {"max": 1.0},
    formqp.HeadingRange: {}, formqp.Waypoint: {"time": 0.5, "heading": 0.1},
    formqp.AgentSpeed: {"max": 1.0},
    formqp.Obstacle: {"vertices": [(0, 0), (1, 0), (0, 1)]},
    formqp.Region: {"vertices": [(0, 0), (1, 0), (0, 1)]},
}


@settings(max_examples=300, deadline=None)
@given(cls=st.sampled_from(sorted(CONSTRAINTS, key=lambda c: c.__name__)), data=st.data())
def test_malformed_constraint_fields_name_their_class(cls, data):
    field = data.draw(st.sampled_from(CONSTRAINTS[cls]))
    value = data.draw(junk)
    kwargs = {**VALID[cls], field: value}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", formqp.UnitsWarning)
        try:
            cls(**kwargs)
        except formqp.FormqpError as exc:
            assert str(exc).startswith(cls.__name__), exc


@pytest.mark.parametrize("value", [math.nan, -math.inf, "1", b"1", 1j, [1.0]])
def test_duration_is_a_number(value):
    with pytest.raises(formqp.FormqpError, match=r"^duration: "):
        formqp.plan(S, G, duration=value)
