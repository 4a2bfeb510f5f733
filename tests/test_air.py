"""3-D formations among obstacles and regions with altitude ranges (formqp.obstacles.air).

Known answers: a bridge the formation fits under changes nothing (the closed form),
nor does a window the straight line passes; over a low wall or under an overhang the
cost lies just above the continuous shortest path's energy (a closed-form lower
bound); elsewhere the plan agrees with an independent IPOPT solve of the full
3N-state problem (formqp.bench.baselines.full_spatial).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

import formqp
from formqp.model.regions import Obstacle, Region
from formqp.recovery.checks import geometric_violations

T, K = 5.0, 40
#: A flat 1 m square at 2 m: its hull is its footprint, whatever the baseline's model.
SQUARE = np.array([[-0.5, -0.5, 0.0], [0.5, -0.5, 0.0], [0.5, 0.5, 0.0],
                   [-0.5, 0.5, 0.0]]) + [0.0, 0.0, 2.0]
#: The same square with its corners 0.25 m above and below the centroid.
TALL = SQUARE + np.array([[0, 0, -0.25], [0, 0, 0.25], [0, 0, -0.25], [0, 0, 0.25]])
ACROSS = [(4.0, -10.0), (6.0, -10.0), (6.0, 10.0), (4.0, 10.0)]


def _plan(start, move, constraints, **kw):
    return formqp.plan(start, start + move, duration=T, steps=K, constraints=constraints, **kw)


def _held(plan) -> None:
    assert plan.solution.status is formqp.Status.OPTIMAL, plan.solution.native_status
    assert "dense check passed" in plan.solution.native_status
    assert max(geometric_violations(plan).values()) <= 1e-9


def _over_bound(rise: float, half: float = 0.5) -> float:
    """Energy of the shortest centroid path that rises by ``rise`` before the footprint
    (half-width ``half``) reaches x = 4 and stays up until it has left x = 6: a lower
    bound for any plan over (or under) the wall, M L² / (2 T)."""
    run = 4.0 - half
    length = 2.0 * math.hypot(run, rise) + (2.0 + 2 * half)
    return 4.0 * length**2 / (2.0 * T)


@pytest.mark.parametrize("start, lo, fits", [
    (SQUARE, 5.0, True), (TALL, 2.3, True), (TALL, 2.2, False)])
def test_under_a_bridge_where_it_fits_the_cost_is_the_closed_form(start, lo, fits):
    bridge = Obstacle(ACROSS, z=(lo, 8.0), clearance=0.05)
    plan = _plan(start, [10.0, 0.0, 0.0], [bridge])
    free = formqp.closed_form(start, start + [10.0, 0.0, 0.0], T, K)
    _held(plan)
    if fits:  # the top corners pass 2.25 + 0.05 m under a deck at 2.3 m
        assert plan.cost == pytest.approx(free.cost, rel=1e-6)
        assert np.allclose(plan.centroid[:, 2], 2.0, atol=1e-4)
    else:  # 5 cm too low: the formation ducks under it (cheaper than over 8 m)
        assert plan.cost > free.cost * (1 + 1e-4)
        ducks = plan.centroid[np.abs(plan.centroid[:, 0] - 5.0) < 1.0, 2]
        assert ducks.max() <= 2.2 - 0.05 - 0.25 + 1e-6


def test_over_a_low_wall_within_a_fifth_of_a_percent_of_the_shortest_path_bound():
    wall = Obstacle(ACROSS, z=(None, 3.0))
    plan = _plan(SQUARE, [10.0, 0.0, 0.0], [wall])
    _held(plan)
    bound = _over_bound(1.0)
    assert bound * (1 - 1e-9) <= plan.cost <= bound * 1.002
    assert plan.route.polished and plan.cost < plan.route.route_cost
    over = plan.centroid[np.abs(plan.centroid[:, 0] - 5.0) < 1.5, 2]
    assert over.min() >= 3.0 - 1e-9


def test_under_an_overhang_the_mirror_image_of_the_wall():
    start = SQUARE + [0.0, 0.0, 2.0]   # at 4 m, under a slab from 3 m up
    slab = Obstacle(ACROSS, z=(3.0, None))
    plan = _plan(start, [10.0, 0.0, 0.0], [slab])
    _held(plan)
    wall = _plan(SQUARE, [10.0, 0.0, 0.0], [Obstacle(ACROSS, z=(None, 3.0))])
    assert plan.cost == pytest.approx(wall.cost, rel=1e-6)
    assert plan.centroid[:, 2].min() <= 3.0 + 1e-9


def _window() -> list[Obstacle]:
    """A wall across x in [4, 6] with a 2 m x 2 m window at y in [-1, 1], z in [1.5, 3.5]:
    two prisms beside it, ground to sky, one below and one above."""
    def block(y0, y1, z=None):
        return Obstacle([(4.0, y0), (6.0, y0), (6.0, y1), (4.0, y1)], z=z)
    return [block(-10.0, -1.0), block(1.0, 10.0), block(-1.0, 1.0, (None, 1.5)),
            block(-1.0, 1.0, (3.5, None))]


def test_through_a_window_in_a_wall():
    start = SQUARE + [0.0, 3.0, 2.5]
    plan = _plan(start, [10.0, -6.0, -3.0], _window())
    _held(plan)
    agents = plan.at(np.linspace(0.0, T, 20 * K + 1)).reshape(-1, 3)
    inside = agents[(agents[:, 0] >= 4.0) & (agents[:, 0] <= 6.0)]
    assert len(inside)                              # agents pass the wall's thickness,
    assert np.all(np.abs(inside[:, 1]) <= 1.0)      # in the window only
    assert np.all((inside[:, 2] >= 1.5) & (inside[:, 2] <= 3.5))


def test_through_a_window_on_the_straight_line_the_cost_is_the_closed_form():
    start = SQUARE + [0.0, 0.0, 2.5]   # the line passes the window 5 cm under its top
    plan = _plan(start, [10.0, 0.0, -3.0], _window())
    _held(plan)
    free = formqp.closed_form(start, start + [10.0, 0.0, -3.0], T, K)
    assert plan.route.route_cost > free.cost * (1 + 1e-3)   # the cells cost more
    assert plan.cost == pytest.approx(free.cost, rel=1e-6)    # the polish does not


@pytest.mark.slow
def test_window_agrees_with_the_ipopt_baseline():
    pytest.importorskip("casadi")
    from formqp.bench.baselines.full_spatial import solve_full_spatial
    start = SQUARE + [0.0, 3.0, 2.5]
    goal = start + [10.0, -6.0, -3.0]
    plan = _plan(start, [10.0, -6.0, -3.0], _window())
    ref = solve_full_spatial(start, goal, T, K, obstacles=tuple(_window()),
                             initial=plan.positions, level=True)
    assert ref.success, ref.status
    assert ref.distance_error <= 1e-8
    # IPOPT starts on formqp's side of each prism, with any separating plane (formqp's
    # polish tilts its planes in 15° steps): never dearer, and formqp's plan is within
    # 0.5 % of it (0.01 % measured).
    assert ref.cost <= plan.cost * (1 + 1e-7)
    assert plan.cost <= ref.cost * 1.005


@pytest.mark.parametrize("clearance, rtol", [(0.0, 1e-6), (0.5, 1e-3)])
def test_over_the_wall_agrees_with_the_ipopt_baseline(clearance, rtol):
    pytest.importorskip("casadi")
    from formqp.bench.baselines.full_spatial import solve_full_spatial
    wall = Obstacle(ACROSS, z=(None, 3.0), clearance=clearance)
    plan = _plan(SQUARE, [10.0, 0.0, 0.0], [wall])
    _held(plan)
    ref = solve_full_spatial(SQUARE, SQUARE + [10.0, 0.0, 0.0], T, K, obstacles=(wall,),
                             initial=plan.positions, level=True)
    assert ref.success, ref.status
    # Without clearance the right planes are horizontal and vertical, which the polish
    # has; with it the edge is rounded and the 15° tilts come within 0.1 % (0.06 %
    # measured).
    assert ref.cost <= plan.cost * (1 + 1e-7)
    assert plan.cost <= ref.cost * (1 + rtol)
    # The baseline's own optimum respects the closed-form bound (no clearance).
    assert ref.cost >= _over_bound(1.0) * (1 - 1e-6)


def test_a_ceiling_below_the_wall_leaves_no_route():
    room = [(-2.0, -3.0), (12.0, -3.0), (12.0, 3.0), (-2.0, 3.0)]
    wall = Obstacle([(4.0, -5.0), (6.0, -5.0), (6.0, 5.0), (4.0, 5.0)], z=(None, 3.0))
    with pytest.raises(formqp.InfeasibleError, match="no route") as err:
        _plan(SQUARE, [10.0, 0.0, 0.0], [Region(room, z=(0.0, 2.8)), wall])
    assert wall.label() in err.value.constraints
    # A higher ceiling lets it over.
    _held(_plan(SQUARE, [10.0, 0.0, 0.0], [Region(room, z=(0.0, 4.0)), wall]))


@pytest.mark.slow
def test_a_window_too_small_leaves_no_route():
    def block(y0, y1, z=None):
        return Obstacle([(4.0, y0), (6.0, y0), (6.0, y1), (4.0, y1)], z=z)
    room = Region([(-2.0, -8.0), (12.0, -8.0), (12.0, 8.0), (-2.0, 8.0)])
    tight = [block(-10.0, -0.45), block(0.45, 10.0), block(-0.45, 0.45, (None, 1.5)),
             block(-0.45, 0.45, (3.5, None))]
    with pytest.raises(formqp.InfeasibleError, match="no route"):
        _plan(SQUARE + [0.0, 3.0, 2.5], [10.0, -6.0, -3.0], [room, *tight])


def test_a_start_inside_an_obstacle_is_infeasible():
    box = Obstacle([(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)], z=(1.5, 2.5))
    with pytest.raises(formqp.InfeasibleError, match="start pose is not clear"):
        _plan(SQUARE, [10.0, 0.0, 0.0], [box])


def test_the_dense_check_measures_the_vertical_gap():
    free = formqp.closed_form(SQUARE, SQUARE + [10.0, 0.0, 0.0], T, K)
    below = Obstacle(ACROSS, z=(None, 1.5), clearance=1.0)        # 0.5 m under the path
    aside = Obstacle([(4.0, 0.8), (6.0, 0.8), (6.0, 5.0), (4.0, 5.0)], z=(None, 1.6),
                     clearance=0.6)                                   # 0.3 m aside, 0.4 below
    wall = Obstacle(ACROSS, z=(None, 3.0))                            # 1 m into the path
    plain = Obstacle(ACROSS)                                          # ground to sky
    import dataclasses
    viol = geometric_violations(dataclasses.replace(
        free, constraints=(below, aside, wall, plain)))
    assert viol[below.label()] == pytest.approx(0.5, abs=1e-9)
    assert viol[aside.label()] == pytest.approx(0.1, abs=1e-9)
    assert viol[wall.label()] == pytest.approx(1.0, abs=1e-9)       # the vertical overlap
    assert viol[plain.label()] > 1.0
    ok = Region([(-2.0, -3.0), (12.0, -3.0), (12.0, 3.0), (-2.0, 3.0)], z=(0.0, 1.8))
    viol = geometric_violations(dataclasses.replace(free, constraints=(ok,)))
    assert viol[ok.label()] == pytest.approx(0.2, abs=1e-9)         # 0.2 m over the ceiling


@pytest.mark.parametrize("z, message", [
    ((3.0, 1.0), "Obstacle.z: lo must be below hi"),
    ((1.0, 1.0), "Obstacle.z: lo must be below hi"),
    ((0.0, math.inf), "Obstacle.z: hi must be finite"),
    ((math.nan, 1.0), "Obstacle.z: lo must be finite"),
    ((1.0,), r"Obstacle.z: expected \(lo, hi\)"),
    ("ab", r"Obstacle.z: expected \(lo, hi\)"),
    (3.0, r"Obstacle.z: expected \(lo, hi\)"),
    ((True, 2.0), "Obstacle.z: lo must be a number or None"),
])
def test_bad_altitude_ranges_are_one_clear_error(z, message):
    with pytest.raises(formqp.FormqpError, match=message):
        Obstacle(ACROSS, z=z)


def test_region_ranges_are_validated_and_none_means_no_bound():
    with pytest.raises(formqp.FormqpError, match=r"Region\.z: lo must be below hi"):
        Region(ACROSS, z=(2.0, -2.0))
    assert Region(ACROSS, z=(None, None)).z is None
    assert Obstacle(ACROSS, z=(None, 3)).levels == (-math.inf, 3.0)


def test_a_planar_plan_refuses_a_finite_altitude_range():
    flat = SQUARE[:, :2]
    with pytest.raises(formqp.FormqpError, match=r"constraints.0.: .*altitude range z, but "
                                                 r"the formation is planar"):
        formqp.plan(flat, flat + [10.0, 0.0], constraints=[Obstacle(ACROSS, z=(None, 3.0))])
    with pytest.raises(formqp.FormqpError, match="planar"):
        formqp.plan(flat, flat + [10.0, 0.0], transform="similarity",
                    constraints=[Region(ACROSS, z=(0.0, 3.0))])


@pytest.mark.parametrize("kw, message", [
    ({"mode": "exact"}, "mode: 3-D formations among obstacles"),
    ({"constraints": [Obstacle(ACROSS, velocity=(1.0, 0.0))]}, "moving obstacles"),
    ({"constraints": [Obstacle(ACROSS, start=1.0)]}, "time windows"),
    ({"constraints": [formqp.Corridor([ACROSS])]}, "corridors are planar"),
    ({"body": [(0, 0), (1, 0), (0, 1)]}, "body: a carried body is planar"),
])
def test_what_3d_plans_among_obstacles_refuse(kw, message):
    kw = {"constraints": [Obstacle(ACROSS, z=(None, 3.0))], **kw}
    with pytest.raises(formqp.FormqpError, match=message):
        formqp.plan(SQUARE, SQUARE + [10.0, 0.0, 0.0], **kw)


def test_scenario_files_take_a_z_key(tmp_path):
    from formqp.io.scenario import ScenarioError, parse_scenario, run_scenario
    agents = ", ".join(f"[{x}, {y}, {z}]" for x, y, z in SQUARE)
    moved = ", ".join(f"[{x + 10}, {y}, {z}]" for x, y, z in SQUARE)
    text = f"""
name = "over-the-wall"
duration = {T}
steps = {K}
start = [{agents}]
goal = [{moved}]
[[constraints]]
type = "Obstacle"
vertices = [[4, -10], [6, -10], [6, 10], [4, 10]]
z = [-1, 3]
"""
    result = run_scenario(parse_scenario(text))
    direct = _plan(SQUARE, [10.0, 0.0, 0.0], [Obstacle(ACROSS, z=(-1.0, 3.0))])
    assert result.plan is not None
    assert result.plan.cost == pytest.approx(direct.cost, rel=1e-9)
    with pytest.raises(ScenarioError, match=r"constraints\[0\].*Obstacle.z: lo must be below"):
        parse_scenario(text.replace("z = [-1, 3]", "z = [3, -1]"))
    # TOML has no null: -inf and inf are the open ends.
    open_end = parse_scenario(text.replace("z = [-1, 3]", "z = [-inf, 3]"))
    assert open_end.constraints[0].z == (None, 3.0)


def test_the_figure_draws_the_obstacles_as_prisms():
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    from formqp.io.figures import plan_figure_3d, render_figure_3d
    cons = [Obstacle(ACROSS, z=(None, 3.0)), Obstacle([(8, 3), (9, 3), (9, 4)], z=(1, 2))]
    plan = _plan(SQUARE, [10.0, 0.0, 0.0], cons)
    fig = plan_figure_3d(plan)
    prisms = [c for c in fig.axes[0].collections if isinstance(c, Poly3DCollection)]
    assert len(prisms) == 2
    notes = {t.get_text() for t in fig.axes[1].texts}
    assert {"z ≤ 3 m", "z 1–2 m"} <= notes
    # Prisms on one polygon (a window's, above and below) share one note.
    window = plan_figure_3d(_plan(SQUARE + [0.0, 3.0, 2.5], [10.0, -6.0, -3.0], _window()))
    assert "z ≤ 1.5 m\nz ≥ 3.5 m" in {t.get_text() for t in window.axes[1].texts}
    assert render_figure_3d(plan).startswith(b"\x89PNG")


def test_standard_constraints_with_obstacles():
    start = SQUARE + [0.0, 3.0, 2.5]
    # The route plans need about 2.47 m/s; the polish meets 2.45 (at its constant speed
    # the polished path needs 2.43).
    fast = _plan(start, [10.0, -6.0, -3.0], [*_window(), formqp.CentroidSpeed(2.45)])
    _held(fast)
    assert fast.max_violation <= 1e-6
    speed = np.linalg.norm(np.diff(fast.centroid, axis=0), axis=1) / (T / K)
    assert speed.max() <= 2.45 * (1 + 1e-6)
    assert fast.cost > formqp.closed_form(start, start + [10.0, -6.0, -3.0], T, K).cost
    # Slower than the straight line allows: the error of a plan without obstacles.
    with pytest.raises(formqp.InfeasibleError, match=r"CentroidSpeed\(max=2\.0\) cannot hold"):
        _plan(start, [10.0, -6.0, -3.0], [*_window(), formqp.CentroidSpeed(2.0)])


@pytest.mark.slow
@settings(max_examples=6, deadline=None)
@example(lo=2.3, clearance=0.04, wall=4.0)
@given(lo=st.floats(2.3, 6.0), clearance=st.floats(0.0, 0.04), wall=st.floats(2.5, 4.0))
def test_random_bridges_and_walls_have_their_known_answers(lo, clearance, wall):
    # A deck anywhere above the tall square's top (2.25 m) plus its clearance: nothing
    # changes. A wall of any height below 4 m: just above the shortest path's energy.
    free = formqp.closed_form(TALL, TALL + [10.0, 0.0, 0.0], T, K)
    bridge = _plan(TALL, [10.0, 0.0, 0.0], [Obstacle(ACROSS, z=(lo, lo + 2.0),
                                                     clearance=clearance)])
    _held(bridge)
    assert bridge.cost == pytest.approx(free.cost, rel=1e-6)
    over = _plan(SQUARE, [10.0, 0.0, 0.0], [Obstacle(ACROSS, z=(None, wall))])
    _held(over)
    # With K = 40 the discrete optimum (IPOPT's) lies up to 0.24 % above the continuous
    # bound for a 4 m wall, and formqp's plan up to 0.16 % above IPOPT's (measured).
    bound = _over_bound(wall - 2.0)
    assert bound * (1 - 1e-9) <= over.cost <= bound * 1.006


@pytest.mark.parametrize("gap", [0.0, 0.01])
def test_an_end_against_a_prism_has_a_route(gap):
    """A flat square parked against (or 1 cm from) a tall box's side: no cell of a yaw
    slice holds that start, yet the free plan away from the box is clear. The cells of
    the start's own yaw in its layer hold it: the plan is the closed form."""
    start = np.array([[-0.5, -0.5, 2], [0.5, -0.5, 2], [0.5, 0.5, 2], [-0.5, 0.5, 2]]) + [gap, 0, 0]
    box = Obstacle([[-3, -0.5], [-0.5, -0.5], [-0.5, 0.5], [-3, 0.5]], z=(0, 5))
    plan = formqp.plan(start, start + [6, 0, 0], duration=4, steps=20, constraints=[box])
    free = formqp.closed_form(start, start + [6, 0, 0], 4, 20)
    assert plan.cost == pytest.approx(free.cost, rel=1e-7)
    assert max(geometric_violations(plan).values()) <= 1e-9
