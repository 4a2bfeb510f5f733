"""Obstacles that come and go: time windows in the global mode's route search.

The answers are known in closed form (a square that cannot turn to any advantage
moves along a straight aisle, so its plan is a one-dimensional minimum-energy motion
through a fixed point), or compared with IPOPT on the unreduced problem with the
same windows (:mod:`formqp.bench.baselines.nonconvex`). Every plan is checked by the
independent dense check (windows at their own times) and by plain geometry at many
instants.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import formqp
from formqp import InfeasibleError, Obstacle, Region
from formqp.model.formation import make_formation
from formqp.model.problem import reduced_problem
from formqp.obstacles.global_mode import phases
from formqp.recovery.checks import geometric_violations, shape_at

#: A square of side 0.6 (half-width 0.3): turning it only widens it.
SQUARE = np.array([[-0.3, -0.3], [0.3, -0.3], [0.3, 0.3], [-0.3, 0.3]])
HALF = 0.3
#: Four agents of unit weight.
MASS = 4.0


def _aisle(length: float) -> Region:
    return Region([[-1.0, -1.0], [length + 1.0, -1.0], [length + 1.0, 1.0], [-1.0, 1.0]])


def _box(x0: float, x1: float, **window: float) -> Obstacle:
    """A box across the whole aisle (it reaches past both walls)."""
    return Obstacle([[x0, -1.5], [x1, -1.5], [x1, 1.5], [x0, 1.5]], **window)


def _through(a: float, ta: float, b: float, duration: float) -> float:
    """Least energy of a mass ``MASS`` from 0 to ``b`` in ``duration`` that is at ``a``
    at ``ta``: two straight moves at constant speed."""
    return MASS / 2 * (a * a / ta + (b - a) ** 2 / (duration - ta))


def _xs(plan: formqp.Plan, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least and largest x of the square at times ``t``, from the agent paths."""
    shapes = shape_at(plan, t)
    return shapes[..., 0].min(axis=1), shapes[..., 0].max(axis=1)


def _clear(plan: formqp.Plan) -> None:
    assert plan.max_violation <= 1e-9
    assert max(geometric_violations(plan, samples=64).values()) <= 1e-9


def _door(opens: float) -> list[Obstacle | Region]:
    """A room with a wall at x = 5 and a gap of 1.6 m, closed by a door until
    ``opens``."""
    room = Region([[-1.5, -3.0], [11.5, -3.0], [11.5, 3.0], [-1.5, 3.0]])
    walls = [Obstacle([[4.9, 0.8], [5.1, 0.8], [5.1, 3.5], [4.9, 3.5]]),
             Obstacle([[4.9, -3.5], [5.1, -3.5], [5.1, -0.8], [4.9, -0.8]])]
    door = Obstacle([[4.9, -0.9], [5.1, -0.9], [5.1, 0.9], [4.9, 0.9]], end=opens)
    return [room, *walls, door]


def test_phases_are_the_runs_of_intervals_with_the_same_obstacles():
    f = make_formation(SQUARE, SQUARE + [12.0, 0.0])
    # Intervals overlapping [2, 5] (not those that only touch it) are bound by the box.
    problem = reduced_problem(f, 8.0, 40, 0, [_aisle(12.0), _box(5.0, 7.0, start=2.0,
                                                                 end=5.0)])
    nodes, active = phases(problem)
    assert nodes == (0, 10, 25, 40)
    assert [len(a) for a in active] == [1, 2, 1]
    # Ends between nodes: the interval holding each end is bound all through.
    problem = reduced_problem(f, 8.0, 40, 0, [_box(5.0, 7.0, start=2.1, end=4.9)])
    assert phases(problem)[0] == (0, 10, 25, 40)


def test_the_plan_waits_for_a_door_that_opens_at_3_s():
    """Straight on, the square would reach the door at 2.76 s; the best plan is at
    the door's face (x = 4.9 − 0.3) at 3 s, then goes through the gap."""
    doors = _door(3.0)
    p = formqp.plan(SQUARE, SQUARE + [10.0, 0.0], 5.0, 25, constraints=doors)
    assert p.mode == "global" and p.route is not None
    _clear(p)
    assert p.cost == pytest.approx(_through(4.9 - HALF, 3.0, 10.0, 5.0), rel=1e-5)
    # Plain geometry: in front of the door until it opens, through the gap after.
    t = np.linspace(0.0, 3.0, 601)
    assert _xs(p, t)[1].max() <= 4.9 + 1e-7
    assert p.at(np.array([5.0])).mean(axis=1)[0, 0] == pytest.approx(10.0)
    # Always shut, the wall is closed: no plan.
    with pytest.raises(InfeasibleError):
        formqp.plan(SQUARE, SQUARE + [10.0, 0.0], 5.0, 25,
                    constraints=[*doors[:3], Obstacle(doors[3].vertices)])


def test_the_local_mode_misses_the_door_the_global_mode_finds():
    """From the straight line, the exact mode's steps push the square back and forth
    against the shut door and find nothing (or something dearer); the global mode's
    route through the phases waits in front of it."""
    doors = _door(3.0)
    g = formqp.plan(SQUARE, SQUARE + [10.0, 0.0], 5.0, 25, constraints=doors)
    try:
        local = formqp.plan(SQUARE, SQUARE + [10.0, 0.0], 5.0, 25, constraints=doors,
                            mode="exact")
    except (InfeasibleError, formqp.ConvergenceError):
        return
    assert local.cost > g.cost * (1 + 1e-4)


def test_a_forklift_across_the_aisle_from_2_to_5_s_is_waited_for():
    """The box blocks the aisle during [2, 5] s. Waiting in front of it (x + 0.3 <= 5
    at 5 s) costs less than rushing past before it comes (x − 0.3 >= 7 at 2 s); the
    plan is the cheaper of the two closed forms."""
    cons = [_aisle(12.0), _box(5.0, 7.0, start=2.0, end=5.0)]
    p = formqp.plan(SQUARE, SQUARE + [12.0, 0.0], 8.0, 40, constraints=cons)
    assert p.mode == "global"
    _clear(p)
    wait = _through(5.0 - HALF, 5.0, 12.0, 8.0)
    rush = _through(7.0 + HALF, 2.0, 12.0, 8.0)
    assert wait < rush
    assert p.cost == pytest.approx(wait, rel=1e-5)
    t = np.linspace(2.0, 5.0, 601)
    assert _xs(p, t)[1].max() <= 5.0 + 1e-7


def test_a_rush_is_planned_when_waiting_costs_more():
    """The same box, from 3 to 7.5 s: waiting for it leaves 0.5 s for the rest of the
    aisle, so the plan passes before it comes."""
    cons = [_aisle(12.0), _box(5.0, 7.0, start=3.0, end=7.5)]
    p = formqp.plan(SQUARE, SQUARE + [12.0, 0.0], 8.0, 40, constraints=cons)
    _clear(p)
    wait = _through(5.0 - HALF, 7.5, 12.0, 8.0)
    rush = _through(7.0 + HALF, 3.0, 12.0, 8.0)
    assert rush < wait
    assert p.cost == pytest.approx(rush, rel=1e-5)


@pytest.mark.parametrize("window", [{"start": 6.0}, {"end": 0.5}])
def test_an_obstacle_away_while_the_formation_passes_costs_nothing(window):
    """A box across the aisle behind the formation (from 6 s, when it is at x ≈ 9) or
    ahead of it only before it gets there (until 0.5 s): the plan is the plan without
    it, and with the box there all the time there is none."""
    free = formqp.plan(SQUARE, SQUARE + [12.0, 0.0], 8.0, 40, constraints=[_aisle(12.0)])
    assert free.cost == pytest.approx(MASS / 2 * 144.0 / 8.0, rel=1e-9)
    where = (2.0, 3.0) if "start" in window else (4.0, 5.0)
    cons = [_aisle(12.0), _box(*where, **window)]
    p = formqp.plan(SQUARE, SQUARE + [12.0, 0.0], 8.0, 40, constraints=cons)
    assert p.mode == "global"
    _clear(p)
    assert p.cost == pytest.approx(free.cost, rel=1e-6)
    with pytest.raises(InfeasibleError):
        formqp.plan(SQUARE, SQUARE + [12.0, 0.0], 8.0, 40,
                    constraints=[_aisle(12.0), _box(*where)])


@pytest.mark.slow
def test_a_pipe_through_a_late_door_matches_ipopt():
    """A pipe longer than the gap is wide must turn to pass it, and the door opens at
    2 s: IPOPT on the unreduced problem with the same window, started from the plan
    and from a hand-made route that waits, finds nothing cheaper."""
    nonconvex = pytest.importorskip("formqp.bench.baselines.nonconvex")
    pytest.importorskip("casadi")
    start, goal = [[-2.0, -0.8], [-2.0, 0.8]], [[2.0, -0.8], [2.0, 0.8]]
    walls = [Obstacle([[-0.1, 0.35], [0.1, 0.35], [0.1, 5.0], [-0.1, 5.0]]),
             Obstacle([[-0.1, -5.0], [0.1, -5.0], [0.1, -0.35], [-0.1, -0.35]])]
    door = Obstacle([[-0.1, -0.4], [0.1, -0.4], [0.1, 0.4], [-0.1, 0.4]], end=2.0)
    room = Region([[-3.5, -3.0], [3.5, -3.0], [3.5, 3.0], [-3.5, 3.0]])
    cons = [room, *walls, door]
    p = formqp.plan(start, goal, 4.0, 40, constraints=cons)
    assert p.mode == "global"
    _clear(p)
    # Before 2 s every agent is left of the door.
    assert _xs(p, np.linspace(0.0, 2.0, 401))[1].max() <= -0.1 + 1e-7
    kw = dict(start=start, goal=goal, duration=4.0, steps=40, constraints=cons)
    ipopt = nonconvex.solve_nonconvex(initial=(p.centroid, p.heading), **kw)
    assert ipopt.success
    assert ipopt.cost >= p.cost * (1 - 1e-5)
    assert ipopt.cost == pytest.approx(p.cost, rel=1e-4)


def _follow() -> Obstacle:
    """A box across the aisle that moves on at 1 m/s for 6 s, then goes."""
    return Obstacle([[2.0, -1.5], [3.0, -1.5], [3.0, 1.5], [2.0, 1.5]], end=6.0,
                    velocity=(1.0, 0.0))


def test_a_box_moving_on_ahead_is_followed():
    """The square (1.5 m/s straight on) catches up with a box moving at 1 m/s until 6 s.
    Held to the box's swept hull over each 0.2 s interval, its front may be at
    2 + t_k at the end t_k + 0.2 of each interval: at most 7.5 at 6 s, a closed form
    39; on the box's true motion (IPOPT on the unreduced problem, which holds the
    box still and moves the square back instead) at most 7.7, a closed form 38.25."""
    cons = [_aisle(12.0), _follow()]
    p = formqp.plan(SQUARE, SQUARE + [12.0, 0.0], 8.0, 40, constraints=cons)
    assert p.mode == "global"
    _clear(p)
    swept, true = _through(7.5, 6.0, 12.0, 8.0), _through(7.7, 6.0, 12.0, 8.0)
    assert p.cost == pytest.approx(swept, rel=1e-5)
    # Plain geometry: behind the box at every instant it is there.
    t = np.linspace(0.0, 6.0, 1201)
    assert np.all(_xs(p, t)[1] <= 2.0 + t + 1e-7)
    # The plan without the box runs into it; the dense check sees it where it is.
    free = formqp.plan(SQUARE, SQUARE + [12.0, 0.0], 8.0, 40, constraints=cons[:1])
    assert formqp.plan(SQUARE, SQUARE + [12.0, 0.0], 8.0, 40, constraints=cons,
                       mode="exact").cost == pytest.approx(swept, rel=1e-5)
    seen = geometric_violations(replace(free, constraints=tuple(cons)))
    assert seen[cons[1].label()] > 0.5
    nonconvex = pytest.importorskip("formqp.bench.baselines.nonconvex")
    pytest.importorskip("casadi")
    ipopt = nonconvex.solve_nonconvex(SQUARE, SQUARE + [12.0, 0.0], 8.0, 40, cons,
                                      initial=(p.centroid, p.heading))
    assert ipopt.success and ipopt.cost == pytest.approx(true, rel=1e-6)
    assert true < p.cost < true * 1.02


def test_a_moving_obstacle_is_checked_where_it_is():
    box = _follow()
    assert box.moving and box.label().count("velocity=(1.0, 0.0)") == 1
    np.testing.assert_allclose(box.displacement(np.array([0.0, 2.5, 7.0]), 8.0),
                               [[0.0, 0.0], [2.5, 0.0], [6.0, 0.0]])
    hull = box.swept(1.0, 1.5, 8.0)
    assert len(hull) == 1 and np.ptp(hull[0][:, 0]) == pytest.approx(1.5)
    for bad in ("fast", (1.0,), (1.0, float("nan")), (True, 0.0)):
        with pytest.raises(formqp.FormqpError, match=r"Obstacle\.velocity"):
            Obstacle(box.vertices, velocity=bad)


@pytest.mark.slow
def test_a_forklift_driving_across_the_aisle_matches_ipopt():
    """A box drives across the aisle at 2 m/s from 2 to 5 s; the square slips behind
    it. IPOPT on the unreduced problem (the box's true motion) from the straight line
    is the reference: the plan is clear, and dearer only by the swept hulls' margin."""
    nonconvex = pytest.importorskip("formqp.bench.baselines.nonconvex")
    pytest.importorskip("casadi")
    fork = Obstacle([[5.0, -3.5], [7.0, -3.5], [7.0, -1.5], [5.0, -1.5]], start=2.0,
                    end=5.0, velocity=(0.0, 2.0))
    cons = [_aisle(12.0), fork]
    p = formqp.plan(SQUARE, SQUARE + [12.0, 0.0], 8.0, 40, constraints=cons)
    assert p.mode == "global"
    _clear(p)
    ipopt = nonconvex.solve_nonconvex(SQUARE, SQUARE + [12.0, 0.0], 8.0, 40, cons)
    assert ipopt.success
    assert ipopt.cost <= p.cost <= ipopt.cost * 1.015


def test_scenario_files_take_windows_and_velocities():
    from formqp.io.scenario import ScenarioError, parse_scenario

    text = """
name = "fork"
duration = 8.0
steps = 40
shape = [[-0.3, -0.3], [0.3, -0.3], [0.3, 0.3], [-0.3, 0.3]]
start_pose = { x = 0.0, y = 0.0, heading_deg = 0.0 }
goal_pose = { x = 12.0, y = 0.0, heading_deg = 0.0 }

[[constraints]]
type = "Obstacle"
vertices = [[5.0, -3.5], [7.0, -3.5], [7.0, -1.5], [5.0, -1.5]]
start = 2.0
end = 5.0
velocity = VELOCITY
"""
    s = parse_scenario(text.replace("VELOCITY", "[0.0, 2.0]"), source="fork.toml")
    (fork,) = s.constraints
    assert isinstance(fork, Obstacle) and fork.velocity == (0.0, 2.0) and fork.moving
    assert (fork.start, fork.end) == (2.0, 5.0)
    with pytest.raises(ScenarioError, match=r"constraints\[0\].*Obstacle\.velocity"):
        parse_scenario(text.replace("VELOCITY", '"fast"'), source="fork.toml")


def test_figures_show_windows_and_where_a_moving_obstacle_ends():
    matplotlib = pytest.importorskip("matplotlib")
    matplotlib.use("Agg")
    cons = [_aisle(12.0), _follow()]
    p = formqp.plan(SQUARE, SQUARE + [12.0, 0.0], 8.0, 40, constraints=cons)
    ax = p.plot()
    assert "0–6 s" in [t.get_text() for t in ax.texts]
    labels = ax.get_legend_handles_labels()[1] + [t.get_text() for t in ax.get_legend().texts]
    assert "obstacle at its window's end" in labels
    # The last place: the box moved on by 6 m.
    ends = [patch.get_xy() for patch in ax.patches if patch.get_linestyle() == ":"]
    assert any(np.allclose(np.sort(v[:, 0])[[0, -1]], [8.0, 9.0]) for v in ends)


def test_a_region_with_a_window_holds_the_formation_only_then():
    """The square must be in a lane (|y| <= 0.5) during [3, 5] s on its way to
    (8, 4): in y a taut string through (5, 0.2), in x the straight line (inside the
    lane's ends), so the cost separates."""
    lane = Region([[2.0, -0.5], [6.0, -0.5], [6.0, 0.5], [2.0, 0.5]], start=3.0, end=5.0)
    p = formqp.plan(SQUARE, SQUARE + [8.0, 4.0], 8.0, 40, constraints=[lane])
    assert p.mode == "global"
    _clear(p)
    known = MASS / 2 * (64.0 / 8.0 + 0.2**2 / 5.0 + 3.8**2 / 3.0)
    assert p.cost == pytest.approx(known, rel=1e-5)
    t = np.linspace(3.0, 5.0, 401)
    assert np.abs(shape_at(p, t)[..., 1]).max() <= 0.5 + 1e-7
    assert shape_at(p, np.array([8.0]))[..., 1].min() > 3.0


def test_a_corridor_with_a_windowed_obstacle_is_planned_in_its_union():
    """Two overlapping rectangles make the aisle; with the forklift's window the
    global mode still plans in their union (it used to fall back to the exact mode,
    region by region), and the plan is the aisle's."""
    legs = formqp.Corridor([Region([[-1.0, -1.0], [7.0, -1.0], [7.0, 1.0], [-1.0, 1.0]]),
                            Region([[5.0, -1.0], [13.0, -1.0], [13.0, 1.0], [5.0, 1.0]])])
    p = formqp.plan(SQUARE, SQUARE + [12.0, 0.0], 8.0, 40,
                    constraints=[legs, _box(5.0, 7.0, start=2.0, end=5.0)])
    assert p.mode == "global" and p.route is not None
    _clear(p)
    assert p.cost == pytest.approx(_through(5.0 - HALF, 5.0, 12.0, 8.0), rel=1e-5)


@pytest.mark.slow
def test_a_box_that_stays_ahead_all_the_way_is_named_once():
    """No route at any slice width: one phase per interval, each refined down to the
    finest slices, before the error (which names the user's obstacle, not its pieces)."""
    box = Obstacle([[2.0, -1.5], [3.0, -1.5], [3.0, 1.5], [2.0, 1.5]], velocity=(0.1, 0.0))
    with pytest.raises(InfeasibleError, match="no route exists") as info:
        formqp.plan(SQUARE, SQUARE + [12.0, 0.0], 8.0, 10, constraints=[_aisle(12.0), box])
    assert [c for c in info.value.constraints if isinstance(c, Obstacle)] == [box]


def test_an_obstacle_there_for_one_instant_binds_that_node():
    """A box across the aisle at 4 s only (a node): the square must be wholly before
    or past it then, at x <= 4.7 or >= 7.3 where straight on it is at 6; the two cost
    the same (the motion's mirror image)."""
    box = _box(5.0, 7.0, start=4.0, end=4.0)
    f = make_formation(SQUARE, SQUARE + [12.0, 0.0])
    nodes, active = phases(reduced_problem(f, 8.0, 40, 0, [_aisle(12.0), box]))
    assert nodes == (0, 20, 20, 40) and [len(a) for a in active] == [1, 2, 1]
    p = formqp.plan(SQUARE, SQUARE + [12.0, 0.0], 8.0, 40, constraints=[_aisle(12.0), box])
    assert p.mode == "global"
    _clear(p)
    assert p.cost == pytest.approx(_through(4.7, 4.0, 12.0, 8.0), rel=1e-5)
    lo, hi = _xs(p, np.array([4.0]))
    assert hi[0] <= 5.0 + 1e-7 or lo[0] >= 7.0 - 1e-7
