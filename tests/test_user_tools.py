"""Smaller things users hit: bodies in the shape's frame, the shortest duration that
meets the limits, the least duration an infeasible speed limit needs, short reprs of how
a plan was found, and what the report says was kept."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from solved_problems import rotate

import formqp
from formqp.errors import InfeasibleError
from formqp.io.scenario import load_scenario, parse_scenario, run_scenario

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"

POSED = """
name = "posed"
duration = 5.0
steps = 20
shape = [[-0.5, 0.0], [0.5, 0.0]]
start_pose = {{ x = 5.0, y = 5.0, heading_deg = 90.0 }}
goal_pose = {{ x = 6.0, y = 5.0, heading_deg = 90.0 }}
body = [[-0.6, -0.2], [0.6, -0.2], [0.6, 0.2], [-0.6, 0.2]]
[[constraints]]
type = "Region"
vertices = {region}
"""
ROOM = "[[4.0, 3.0], [8.0, 3.0], [8.0, 7.0], [4.0, 7.0]]"


def test_body_is_read_in_the_shapes_frame():
    s = parse_scenario(POSED.format(region=ROOM))
    body = np.array([[-0.6, -0.2], [0.6, -0.2], [0.6, 0.2], [-0.6, 0.2]])
    # Turned by the start heading (90°) and moved to the start pose, like the shape.
    expected = rotate(body, math.pi / 2) + [5.0, 5.0]
    got = s.body[np.lexsort(s.body.T)]
    np.testing.assert_allclose(got, expected[np.lexsort(expected.T)], atol=1e-12)
    # The agents sit on the body's long axis, as in the shape's frame.
    np.testing.assert_allclose(s.start, [[5.0, 4.5], [5.0, 5.5]], atol=1e-12)
    r = run_scenario(s)
    assert r.status == "optimal", r.error


def test_a_body_that_leaves_the_region_is_named():
    # A room too narrow for the body (1.2 m long across x at the start) but not for the
    # agents (on the line x = 5).
    narrow = "[[4.9, 3.0], [5.1, 3.0], [5.1, 7.0], [4.9, 7.0]]"
    s = parse_scenario(POSED.format(region=narrow).replace("x = 6.0", "x = 5.0")
                       .replace("y = 5.0, heading_deg = 90.0 }\nbody", "y = 6.0, heading_deg "
                                "= 90.0 }\nbody"))
    for mode in ("global", "exact"):
        with pytest.raises(InfeasibleError, match="the carried body is not inside the region "
                                                  "at the start pose") as err:
            formqp.plan(s.start, s.goal, s.duration, s.steps, constraints=s.constraints,
                        body=s.body, mode=mode)
        assert "body [[" in str(err.value) and "start-frame" in str(err.value)
    # Without the body the agents fit: the same region is no error.
    formqp.plan(s.start, s.goal, s.duration, s.steps, constraints=s.constraints, mode="exact")


def test_agents_outside_the_region_are_not_blamed_on_the_body():
    s = parse_scenario(POSED.format(region="[[5.2, 3.0], [8.0, 3.0], [8.0, 7.0], [5.2, 7.0]]"))
    with pytest.raises(InfeasibleError, match="the start pose is not inside the region"):
        formqp.plan(s.start, s.goal, s.duration, s.steps, constraints=s.constraints,
                    body=s.body)


START = np.array([[0.0, 0.0], [1.0, 0.0]])
GOAL = START + [10.0, 0.0]


def test_infeasible_speed_limit_says_the_least_duration():
    with pytest.raises(InfeasibleError, match=r"needs at least 10 s") as err:
        formqp.plan(START, GOAL, duration=5.0, steps=20,
                    constraints=[formqp.CentroidSpeed(1.0)])
    assert "shortest_duration" in str(err.value)
    turn = rotate(START, 2.0)  # the same place, turned by 2 rad
    with pytest.raises(InfeasibleError, match=r"needs at least 4 s"):
        formqp.plan(START, turn, duration=1.0, steps=20, constraints=[formqp.TurnRate(0.5)])


@pytest.mark.parametrize(("constraints", "options", "expected"), [
    # Straight at the limit: |Δc| / v.
    ([formqp.CentroidSpeed(2.0)], {}, 5.0),
    # A pure turn of 2 rad at 0.5 rad/s.
    ([formqp.TurnRate(0.5)], {"goal": rotate(START, 2.0) + [0.5, 0.0]}, 4.0),
    # Bang-bang from rest to rest: 2 sqrt(d / a) (K even: the switch is a node).
    ([formqp.CentroidAcceleration(max=2.0)], {"dynamics": "acceleration"},
     2.0 * math.sqrt(10.0 / 2.0)),
])
def test_shortest_duration_matches_the_closed_form(constraints, options, expected):
    goal = options.pop("goal", GOAL)
    r = formqp.shortest_duration(START, goal, constraints=constraints, steps=40, rtol=1e-4,
                                 **options)
    assert expected <= r.duration <= expected * (1 + 2e-4)
    assert r.infeasible_below <= expected * (1 + 1e-9)
    assert r.plan.duration == r.duration and r.plan.max_violation <= 1e-6
    # Checked independently: just below the answer's bracket no plan exists.
    if r.infeasible_below > r.lower_bound:
        with pytest.raises(InfeasibleError):
            formqp.plan(START, goal, duration=r.infeasible_below, steps=40,
                        constraints=constraints, **options)


def test_shortest_duration_around_an_obstacle_is_above_the_bound():
    wall = formqp.Obstacle([[4.0, -2.0], [6.0, -2.0], [6.0, 2.0], [4.0, 2.0]])
    r = formqp.shortest_duration(START, GOAL, constraints=[formqp.CentroidSpeed(1.0), wall],
                                 steps=20, rtol=1e-2, mode="exact")
    assert r.lower_bound == pytest.approx(10.0)
    # The path must leave the straight line by more than 2 m: longer than 10 m.
    assert r.duration > 10.5
    speeds = np.linalg.norm(r.plan.centroid_velocity, axis=1)
    assert speeds.max() <= 1.0 + 1e-6


def test_shortest_duration_without_a_limit_is_an_error():
    with pytest.raises(formqp.FormqpError, match="no constraint limits the duration"):
        formqp.shortest_duration(START, GOAL, steps=4)


@pytest.fixture(scope="module")
def global_run():
    s = load_scenario(SCENARIOS / "between_obstacles.toml")
    r = run_scenario(dataclasses.replace(s, mode="global"))
    assert r.plan is not None and r.plan.route is not None and r.plan.scp is not None
    return r


def test_how_a_plan_was_found_has_short_reprs(global_run):
    p = global_run.plan
    for info, head in ((p.scp, "SCPInfo(mode="), (p.route, "RouteInfo(cells=")):
        text = repr(info)
        assert text.startswith(head) and len(text) < 200, text
    # Short reprs; the attributes keep everything.
    assert len(p.route.route_cells) == len(p.route.route) >= 1 and p.scp.history


def test_the_report_says_which_plan_was_kept(global_run):
    route = global_run.plan.route
    line = next(ln for ln in global_run.report().splitlines() if "global route" in ln)
    assert ("(the polished plan kept)" in line) == route.polished
    for polished, error, says in (
            (False, "", "(the route plan kept: the polish was not cheaper)"),
            (False, "ConvergenceError: stopped", "the polish failed (ConvergenceError: "
                                                 "stopped)"),
            (True, "", "(the polished plan kept)")):
        other = dataclasses.replace(global_run.plan, route=dataclasses.replace(
            route, polished=polished, polish_error=error))
        text = dataclasses.replace(global_run, plan=other).report()
        assert says in text


def test_compare_lists_every_file_it_wrote(tmp_path, capsys):
    from formqp.bench import cli

    out = tmp_path / "out"
    out.mkdir()
    (out / "old.txt").write_text("from an earlier run")
    code = cli.main([str(SCENARIOS / "paper_example1_pipe.toml"), "--quick", "--solvers",
                     "clarabel", "--out", str(out)])
    assert code == 0
    printed = capsys.readouterr().out.splitlines()
    head = next(i for i, ln in enumerate(printed) if ln.startswith("wrote "))
    listed = {Path(ln.strip()) for ln in printed[head + 1:] if ln.startswith("  ")}
    on_disk = {p for p in out.rglob("*") if p.is_file()} - {out / "old.txt"}
    assert listed == on_disk
    assert {out / n for n in ("results.csv", "report.md", "report.html")} <= listed
    assert any(p.parent.name == "figures" for p in listed)
    assert f"wrote {len(on_disk)} files to {out}" in printed[head]
