"""Plans across heterogeneous terrain, against the formula J = M (Σ √w_r L_r)² / (2T),
Snell's law found by an independent search of the crossing point, and a check of the
ground under every interval made from the path alone."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import minimize, minimize_scalar

import formqp
from formqp.model.terrain import Terrain, ground_factor

PIPE = np.array([[0.0, -0.1], [0.0, 0.1]])  # two unit-weight agents: M = 2
M = 2.0
EAST = Terrain([(0, -5), (5, -5), (5, 5), (0, 5)], 4.0)   # x > 0 costs four times as much
MUD = [(-0.5, -0.5), (0.5, -0.5), (0.5, 0.5), (-0.5, 0.5)]


def _ground_of_path(p: formqp.Plan, terrain: list[Terrain]) -> np.ndarray:
    """The factor under each interval, from its midpoint (the path alone)."""
    mid = 0.5 * (p.centroid[1:] + p.centroid[:-1])
    return ground_factor(terrain, mid, tol=1e-6)


def _energy(p: formqp.Plan, ground: np.ndarray) -> float:
    f, dt = p.formation, np.diff(p.times)
    dc, dth = np.diff(p.centroid, axis=0), np.diff(p.heading)
    return float(np.sum(ground * (f.mass * np.sum(dc * dc, axis=1) + f.inertia * dth**2)
                        / (2.0 * dt)))


def _checked(p: formqp.Plan, terrain: list[Terrain]) -> formqp.Plan:
    """The plan charges every interval by the ground its path crosses."""
    ground = _ground_of_path(p, terrain)
    assert p.ground is not None
    np.testing.assert_allclose(p.ground, ground)
    assert p.cost == pytest.approx(_energy(p, ground), rel=1e-12)
    assert p.distance_error < 1e-9
    return p


def test_a_perpendicular_crossing_costs_the_formula_and_splits_the_time():
    p = _checked(formqp.plan(PIPE + (-1, 0), PIPE + (1, 0), 1.0, 200, terrain=[EAST]),
                 [EAST])
    formula = M * (1.0 * 1.0 + 2.0 * 1.0) ** 2 / 2.0    # √1·1 m, then √4·1 m, T = 1
    assert p.cost == pytest.approx(formula, rel=1e-3)
    assert p.cost >= formula * (1 - 1e-9)
    # Time on each ground in proportion to √w L: one third on the cheap side.
    crossing = p.times[np.argmax(p.ground > 1.0)]
    assert crossing == pytest.approx(1.0 / 3.0, abs=1.0 / 200)


def test_the_discrete_cost_converges_to_the_formula():
    formula = M * 3.0**2 / 2.0
    gaps = [formqp.plan(PIPE + (-1, 0), PIPE + (1, 0), 1.0, k, terrain=[EAST]).cost / formula
            - 1.0 for k in (10, 40, 160)]
    assert all(g >= -1e-9 for g in gaps)
    assert gaps[0] > gaps[1] > gaps[2] and gaps[2] < 2e-4


def test_an_oblique_crossing_refracts_by_snells_law():
    goal = PIPE + (1, 1.5)
    p = _checked(formqp.plan(PIPE + (-1, 0), goal, 1.0, 200, terrain=[EAST]), [EAST])
    # Independent: the crossing point y on x = 0 that minimises the weighted length.
    best = minimize_scalar(lambda y: math.hypot(1, y) + 2 * math.hypot(1, 1.5 - y),
                           bounds=(0, 1.5), method="bounded", options={"xatol": 1e-10})
    k = int(np.argmax(p.ground > 1.0))
    assert p.centroid[k, 0] == pytest.approx(0.0, abs=1e-6)
    assert p.centroid[k, 1] == pytest.approx(best.x, abs=1e-2)
    y = p.centroid[k, 1]
    sin_in, sin_out = y / math.hypot(1, y), (1.5 - y) / math.hypot(1, 1.5 - y)
    assert sin_in == pytest.approx(2.0 * sin_out, abs=1e-2)
    assert p.cost == pytest.approx(M * best.fun**2 / 2.0, rel=1e-3)


@pytest.mark.parametrize("factor", [1.2, 2.0])
def test_through_the_mud_or_round_it_whichever_the_formula_says(factor):
    straight = 3.0 + math.sqrt(factor)              # 1.5 m, 1 m of mud, 1.5 m
    around = 2.0 * math.hypot(1.5, 0.5) + 1.0       # round two corners
    crossover = (around - 3.0) ** 2                 # 1.351
    mud = [Terrain(MUD, factor)]
    p = _checked(formqp.plan(PIPE + (-2, 0), PIPE + (2, 0), 1.0, 200, terrain=mud), mud)
    assert p.ground is not None
    if factor < crossover:
        assert (p.ground == factor).any() and np.abs(p.centroid[:, 1]).max() < 1e-6
    else:
        assert not (p.ground > 1.0).any() and np.abs(p.centroid[:, 1]).max() > 0.49
    assert p.cost == pytest.approx(M * min(straight, around) ** 2 / 2.0, rel=1e-3)


def test_terrain_combines_with_the_standard_constraints():
    box = formqp.CentroidBox(lower=(-5.0, -0.2), upper=(5.0, 0.2))   # no room to go round
    mud = [Terrain(MUD, 2.0)]
    p = _checked(formqp.plan(PIPE + (-2, 0), PIPE + (2, 0), 1.0, 200, terrain=mud,
                             constraints=[box]), mud)
    assert p.max_violation <= 1e-7
    assert (p.ground == 2.0).any()
    assert p.cost == pytest.approx(M * (3.0 + math.sqrt(2.0)) ** 2 / 2.0, rel=1e-3)


def test_cheap_ground_draws_the_path():
    road = [Terrain([(-3, 0.8), (3, 0.8), (3, 1.2), (-3, 1.2)], 0.1)]
    free = formqp.plan(PIPE + (-2, 0), PIPE + (2, 0), 1.0, 100)
    p = _checked(formqp.plan(PIPE + (-2, 0), PIPE + (2, 0), 1.0, 100, terrain=road), road)
    assert p.cost < free.cost and np.abs(p.centroid[:, 1]).max() > 0.79


@pytest.mark.parametrize("kwargs, match", [
    ({"terrain": [Terrain(MUD, 2.0), Terrain([(0, 0), (1, 0), (1, 1)], 3.0)]}, "overlap"),
    ({"terrain": [Terrain(MUD, 2.0)], "dynamics": "acceleration"}, "dynamics"),
    ({"terrain": [Terrain(MUD, 2.0)], "body": [(0, 0), (1, 0), (0, 1)]}, "body"),
    ({"terrain": [Terrain(MUD, 2.0)], "solver": "cvxpy"}, "no model of terrain"),
    ({"terrain": [Terrain(MUD, 2.0)], "mode": "exact"}, "mode"),
    ({"terrain": ["mud"]}, r"terrain\[0\]"),
])
def test_what_terrain_cannot_do_is_refused(kwargs, match):
    if kwargs.get("solver") == "cvxpy":
        pytest.importorskip("cvxpy")
    with pytest.raises(formqp.FormqpError, match=match):
        formqp.plan(PIPE + (-2, 0), PIPE + (2, 0), 1.0, 20, **kwargs)


@pytest.mark.parametrize("factor", [0.0, -1.0, math.inf, "2"])
def test_a_bad_factor_is_named(factor):
    with pytest.raises(formqp.FormqpError, match=r"Terrain\.factor"):
        Terrain(MUD, factor)


def test_scenario_files_take_terrain_tables(tmp_path):
    scene = tmp_path / "mud.toml"
    scene.write_text('name = "mud"\nduration = 1.0\nsteps = 50\n'
                     'start = [[-2.0, -0.1], [-2.0, 0.1]]\ngoal = [[2.0, -0.1], [2.0, 0.1]]\n'
                     '[[terrain]]\nvertices = [[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5]]\n'
                     'factor = -2\n')
    with pytest.raises(formqp.ScenarioError, match=r"terrain\[0\].*factor"):
        formqp.load_scenario(scene)
    scene.write_text(scene.read_text().replace("factor = -2", "factor = 2"))
    result = formqp.run_scenario(scene)
    assert result.plan is not None and result.plan.ground is not None
    assert result.cost == pytest.approx(result.plan.cost)


def test_the_figure_shades_the_terrain():
    import matplotlib

    matplotlib.use("Agg")
    from formqp.io import figures

    mud = [Terrain(MUD, 2.0)]
    p = formqp.plan(PIPE + (-2, 0), PIPE + (2, 0), 1.0, 40, terrain=mud)
    assert p.terrain == tuple(mud)
    fig = figures.plan_figure(p)
    texts = [t.get_text() for ax in fig.axes for t in ax.texts]
    labels = [t.get_text() for ax in fig.axes if ax.get_legend() for t in
              ax.get_legend().get_texts()]
    assert "×2" in texts and any(label.startswith("terrain") for label in labels)


def test_a_speed_limit_the_detour_breaks_sends_the_plan_through_the_mud():
    from scipy.optimize import minimize

    mud = [Terrain(MUD, 2.0)]
    limit = formqp.CentroidSpeed(4.05)     # round the mud is 4.16 m in 1 s: too fast
    p = _checked(formqp.plan(PIPE + (-2, 0), PIPE + (2, 0), 1.0, 200, terrain=mud,
                             constraints=[limit]), mud)
    assert p.max_violation <= 1e-7 and (p.ground == 2.0).any()
    # Independent: the best times on 1.5 m, 1 m of mud, 1.5 m under the limit.
    legs, w = np.array([1.5, 1.0, 1.5]), np.array([1.0, 2.0, 1.0])
    best = minimize(lambda t: M / 2 * np.sum(w * legs**2 / t), [0.37, 0.26, 0.37],
                    constraints=[{"type": "eq", "fun": lambda t: t.sum() - 1.0},
                                 {"type": "ineq", "fun": lambda t: t - legs / 4.05}])
    # Crossings at nodes: the times are multiples of h = 1/200, a little dearer.
    assert best.fun * (1 - 1e-9) <= p.cost <= best.fun * 1.01


@pytest.mark.parametrize("case", ["oblique", "mud", "mud off the axis"])
def test_ipopt_with_the_ground_free_finds_nothing_cheaper(case):
    """IPOPT on the same weighted problem, each interval charged by a smoothed indicator
    of the ground (no cells, routes or switch nodes), its answer charged exactly by the
    length on each ground: from the straight line and from formqp's plan, at the same K,
    it never beats formqp by more than the smoothing can explain."""
    pytest.importorskip("casadi")
    from formqp.bench.baselines.terrain_ipopt import solve_terrain_ipopt

    start, goal, terrain = {
        "oblique": (PIPE + (-1, 0), PIPE + (1, 1.5), [EAST]),
        "mud": (PIPE + (-2, 0), PIPE + (2, 0), [Terrain(MUD, 2.0)]),
        "mud off the axis": (PIPE + (-2, 0.1), PIPE + (2, 0.3), [Terrain(MUD, 2.0)]),
    }[case]
    p = formqp.plan(start, goal, 1.0, 200, terrain=terrain)
    for initial in (None, (p.centroid, p.heading)):
        r = solve_terrain_ipopt(start, goal, 1.0, 200, terrain, initial=initial)
        assert r.success
        assert p.cost <= r.cost * (1 + 1e-4)


# Terrain with obstacles: the global mode's cells cut by the ground, its route plan.
WALL = [formqp.Obstacle([(-0.1, 1.5), (0.1, 1.5), (0.1, 20), (-0.1, 20)]),
        formqp.Obstacle([(-0.1, -20), (0.1, -20), (0.1, 0.5), (-0.1, 0.5)])]  # door 0.5..1.5
EAST_MUD = Terrain([(0.1, -20), (5, -20), (5, 20), (0.1, 20)], 4.0)
SQUARE = np.array([[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]])   # M = 4
BLOCK = formqp.Obstacle([(-0.4, -0.2), (0.4, -0.2), (0.4, 0.6), (-0.4, 0.6)])
UNDER = [(-0.5, -3), (0.5, -3), (0.5, -0.2), (-0.5, -0.2)]   # the ground under the block


def test_a_door_between_grass_and_mud():
    turn = formqp.TurnRate(3.0)
    p = _checked(formqp.plan(PIPE + (-2, 0), PIPE + (2, 0), 1.0, 100, terrain=[EAST_MUD],
                             constraints=[*WALL, turn]), [EAST_MUD])
    assert p.mode == "global" and p.route is not None and p.route.polished
    # The independent dense check between nodes, and the turn rate.
    assert max(p.violations.values()) <= 1e-9 and p.max_violation <= 1e-7
    k = int(np.argmin(np.abs(p.centroid[:, 0])))
    assert 0.5 <= p.centroid[k, 1] <= 1.5                       # through the door
    assert (p.ground == 4.0).any() and (p.ground == 1.0).any()

    # A lower bound by the formula: the centroid crosses x = 0 in the door (y0) and the
    # edge of the mud anywhere (y1), straight in between, the time split at its best.
    def weighted(v: np.ndarray) -> float:
        y0, y1 = v
        return math.hypot(2, y0) + math.hypot(0.1, y0 - y1) + 2 * math.hypot(1.9, y1)

    best = min((minimize(weighted, [y0, 0.5], bounds=[(0.5, 1.5), (-5, 5)])
                for y0 in (0.5, 1.0, 1.5)), key=lambda r: r.fun)
    bound = M * best.fun**2 / 2.0
    # The bound lets the pipe's centroid pass the door's corner: 2 % above it here.
    assert bound * (1 - 1e-9) <= p.cost <= 1.03 * bound
    assert p.cost < p.route.route_cost       # the polish gained on the route plan


def test_uniform_ground_plans_as_the_global_mode():
    level = Terrain([(0.1, -20), (5, -20), (5, 20), (0.1, 20)], 1.0)
    p = formqp.plan(PIPE + (-2, 0), PIPE + (2, 0), 1.0, 40, terrain=[level], constraints=WALL)
    plain = formqp.plan(PIPE + (-2, 0), PIPE + (2, 0), 1.0, 40, constraints=WALL,
                        mode="global")
    # Ground of factor 1 leaves the cells, the routes, their QPs and the polish as they
    # were: the route plan and the plan cost what the plain global mode's do.
    assert plain.route is not None and p.route is not None
    assert p.route.route_cost == pytest.approx(plain.route.route_cost, rel=1e-7)
    assert p.cost == pytest.approx(plain.cost, rel=1e-7)
    np.testing.assert_array_equal(p.ground, np.ones(40))


@pytest.mark.parametrize("factor", [1.2, 3.0])
def test_under_the_block_through_the_mud_or_over_it(factor):
    # The square's centroid keeps 0.1 m from the block: round its corners (±0.5, -0.3)
    # below, on 1 m of mud, or (±0.5, 0.7) above, on grass (J = M L² / 2T).
    below = 2 * math.hypot(1.5, 0.3) + math.sqrt(factor) * 1.0
    above = 2 * math.hypot(1.5, 0.7) + 1.0
    mud = [Terrain(UNDER, factor)]
    p = _checked(formqp.plan(SQUARE + (-2, 0), SQUARE + (2, 0), 1.0, 60, terrain=mud,
                             constraints=[BLOCK]), mud)
    assert max(p.violations.values()) <= 1e-9
    formula = 4.0 * min(below, above) ** 2 / 2.0
    if below < above:
        assert (p.ground == factor).any() and p.centroid[:, 1].min() < -0.29
    else:
        assert not (p.ground > 1.0).any() and p.centroid[:, 1].max() > 0.69
    # Turning the square at the corners gains a little (0.3 % at most here), the
    # crossings at nodes cost a little.
    assert 0.99 * formula <= p.cost <= 1.01 * formula


def test_a_region_with_a_door_and_without_one():
    yard = formqp.Region([(-3, -3), (3, -3), (3, 3), (-3, 3)])
    p = _checked(formqp.plan(PIPE + (-2, 0), PIPE + (2, 0), 1.0, 40, terrain=[EAST_MUD],
                             constraints=[yard, *WALL]), [EAST_MUD])
    assert max(p.violations.values()) <= 1e-9
    shut = formqp.Obstacle([(-0.1, -20), (0.1, -20), (0.1, 20), (-0.1, 20)])
    with pytest.raises(formqp.InfeasibleError, match="no route"):
        formqp.plan(PIPE + (-2, 0), PIPE + (2, 0), 1.0, 40, terrain=[EAST_MUD],
                    constraints=[yard, shut])


def test_a_speed_limit_with_the_door_and_the_mud():
    # At the √w split the grass is crossed at about 6 m/s: the limit moves the switches.
    free = formqp.plan(PIPE + (-2, 0), PIPE + (2, 0), 1.0, 40, terrain=[EAST_MUD],
                       constraints=WALL)
    limit = formqp.CentroidSpeed(5.0)
    p = _checked(formqp.plan(PIPE + (-2, 0), PIPE + (2, 0), 1.0, 40, terrain=[EAST_MUD],
                             constraints=[*WALL, limit]), [EAST_MUD])
    fast = np.linalg.norm(np.diff(free.centroid, axis=0), axis=1) / np.diff(free.times)
    assert fast.max() > 5.5                                   # the limit binds
    assert p.max_violation <= 1e-7 and max(p.violations.values()) <= 1e-9
    speed = np.linalg.norm(np.diff(p.centroid, axis=0), axis=1) / np.diff(p.times)
    assert speed.max() <= 5.0 * (1 + 1e-6)
    assert p.cost >= free.cost * (1 - 1e-9)
