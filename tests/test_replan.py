"""The re-planner against cold plans, the closed form and its own errors."""

from __future__ import annotations

import numpy as np
import pytest
from solved_problems import BACKENDS, rotate

import formqp
from formqp.model.problem import reduced_problem
from formqp.qp.assembly import assemble

SHAPE = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [0.0, 1.0], [1.0, 1.6]])
#: Backends with a data-update session, with the tolerance table's relative cost tolerance.
SESSIONS = [key for key in ("clarabel", "osqp", "piqp") if key in formqp.available_solvers()]


def pose(x: float, y: float, heading: float, shape: np.ndarray = SHAPE) -> np.ndarray:
    return rotate(shape - shape.mean(axis=0), heading) + [x, y]


#: Successive (start, goal) poses: ordinary moves, a 1000x larger and a 1000x smaller one,
#: a half turn and near half turns either way, a pure turn and a pure translation.
MOVES = [
    ((0.0, 0.0, 0.0), (3.0, 1.0, 0.6)),
    ((3.0, 1.0, 0.6), (2.5, 3.0, -0.4)),
    ((2.5, 3.0, -0.4), (2500.0, -1800.0, 1.0)),
    ((1.0, 1.0, 0.3), (1.001, 1.0005, 0.3002)),
    ((1.0, 1.0, 0.3), (1.0, 1.0, 0.3 + np.pi - 1e-3)),
    ((0.0, 2.0, 2.0), (-1.5, 0.5, 2.0 - np.pi + 1e-3)),
    ((-1.5, 0.5, 2.0), (-1.5, 0.5, -2.5)),
    ((-1.5, 0.5, -2.5), (4.0, 0.5, -2.5)),
    ((1e4, -1e4, 1.0), (1e4 + 2.0, -1e4 + 1.0, 1.4)),
]

CONSTRAINTS = (
    formqp.CentroidBox(lower=(-3.0, -2.0), upper=(4.0, 2.8), start=0.6, end=1.4),
    formqp.TurnRate(1.2, end=1.0),
    formqp.CentroidSpeed(6.0, start=1.0),
    formqp.HeadingRange(-4.0, 4.0),
)


def cold(start, goal, solver, settings, constraints, steps=40, **kw):
    return formqp.plan(start, goal, 2.0, steps, solver=solver, settings=settings,
                       constraints=constraints, **kw)


def assert_same_plan(plan, reference, rtol):
    assert plan.solution.status is formqp.Status.OPTIMAL
    assert plan.cost == pytest.approx(reference.cost, rel=rtol)
    # A cost off by δJ lets the nodes move by about sqrt(δJ h / M) and sqrt(δJ h / I): a
    # long move resolves the heading no better than that, in a cold plan either.
    f, h = reference.formation, reference.times[1]
    slack = 2.0 * rtol * reference.cost * h + 1e-20
    size = max(1.0, float(np.abs(reference.centroid).max()))
    assert np.abs(plan.centroid - reference.centroid).max() <= (
        4.0 * np.sqrt(slack / f.mass) + 1e-12 * size)
    assert np.abs(plan.heading - reference.heading).max() <= 4.0 * np.sqrt(slack / f.inertia)
    assert plan.goal_error <= 1e3 * rtol * size
    assert plan.formation.rotation == pytest.approx(reference.formation.rotation, abs=1e-12)


@pytest.mark.parametrize("key", SESSIONS)
def test_successive_plans_equal_cold_plans(key):
    solver, settings, rtol = BACKENDS[key]
    rp = formqp.Replanner(pose(7.0, -3.0, 2.2), duration=2.0, steps=40,
                          constraints=CONSTRAINTS, solver=solver, settings=settings)
    binding = 0
    for a, b in MOVES:
        start, goal = pose(*a), pose(*b)
        try:
            reference = cold(start, goal, solver, settings, CONSTRAINTS)
        except formqp.InfeasibleError as err:
            with pytest.raises(formqp.InfeasibleError) as got:
                rp.plan(start, goal)
            assert got.value.constraints == err.constraints
            continue
        plan = rp.plan(start, goal)
        assert_same_plan(plan, reference, rtol)
        free = formqp.closed_form(start, goal, 2.0, 40).cost
        binding += plan.cost > free * (1.0 + 1e-6)
    # The set is meant to bind on some moves and not on others.
    assert 0 < binding < len(MOVES)


@pytest.mark.parametrize("key", SESSIONS)
def test_moves_far_larger_and_smaller_than_the_fixed_scale(key):
    # The fixed length is the formation radius (about 1.2 here): moves of 3000 and 1e-3.
    solver, settings, rtol = BACKENDS[key]
    cons = (formqp.TurnRate(0.4, end=1.0), formqp.HeadingRange(-1.0, 3.0))
    rp = formqp.Replanner(SHAPE, duration=2.0, steps=40, constraints=cons, solver=solver,
                          settings=settings)
    moves = [((0.0, 0.0, 0.0), (2500.0, -1800.0, 1.0)), ((1.0, 1.0, 0.3), (1.001, 1.0, 0.3002)),
             ((1e4, -1e4, 1.0), (1e4 + 2.0, -1e4 + 1.0, 1.4)), ((0.0, 0.0, 0.0), (1e-3, 0.0, 1.2)),
             ((5.0, 5.0, 0.0), (5.0 + 1e-4, 5.0, 1e-4)), ((0.0, 0.0, 0.0), (3.0, 1.0, 2.9))]
    binding = 0
    for a, b in moves:
        start, goal = pose(*a), pose(*b)
        plan = rp.plan(start, goal)
        assert_same_plan(plan, cold(start, goal, solver, settings, cons), rtol)
        binding += plan.cost > formqp.closed_form(start, goal, 2.0, 40).cost * (1.0 + 1e-6)
    assert rp.length == pytest.approx(np.linalg.norm(SHAPE - SHAPE.mean(0), axis=1).max())
    assert 0 < binding < len(moves)


@pytest.mark.parametrize("key", SESSIONS)
def test_closed_form_where_nothing_binds(key):
    solver, settings, rtol = BACKENDS[key]
    loose = (formqp.TurnRate(50.0), formqp.CentroidBox(lower=(-1e6, -1e6), upper=(1e6, 1e6)))
    rp = formqp.Replanner(SHAPE, duration=2.0, steps=30, constraints=loose, solver=solver,
                          settings=settings, weights=[1.0, 2.0, 1.0, 0.5, 3.0])
    for a, b in MOVES[:6]:
        start, goal = pose(*a), pose(*b)
        exact = formqp.closed_form(start, goal, 2.0, 30, weights=[1.0, 2.0, 1.0, 0.5, 3.0])
        plan = rp.plan(start, goal)
        assert plan.cost == pytest.approx(exact.cost, rel=rtol)
        assert np.abs(plan.heading - exact.heading).max() <= 1e-5
        assert plan.distance_error <= 1e-9 * max(1.0, float(np.abs(goal).max()))


@pytest.mark.parametrize("key", SESSIONS)
def test_winding_and_agent_speed(key):
    solver, settings, rtol = BACKENDS[key]
    cons = (formqp.AgentSpeed(9.0), formqp.Waypoint(1.0, heading=1.0))
    rp = formqp.Replanner(SHAPE, duration=2.0, steps=40, constraints=cons, solver=solver,
                          settings=settings)
    for winding in (0, 1, -1):
        start, goal = pose(0.0, 0.0, 0.0), pose(2.0, 1.0, 0.5)
        reference = cold(start, goal, solver, settings, cons, winding=winding)
        assert_same_plan(rp.plan(start, goal, winding=winding), reference, rtol)


def test_updated_vectors_are_those_of_a_fresh_assembly():
    rp = formqp.Replanner(SHAPE, duration=2.0, steps=20, constraints=CONSTRAINTS,
                          solver=SESSIONS[0])
    for a, b in MOVES[:4]:
        formation = formqp.make_formation(pose(*a), pose(*b))
        qp, sqp, _ = rp._vectors(formation, formation.rotation)
        fresh = assemble(reduced_problem(formation, 2.0, 20, 0, CONSTRAINTS))
        assert np.array_equal(qp.l, fresh.l) and np.array_equal(qp.u, fresh.u)
        assert qp.scale == fresh.scale
        assert (qp.A != fresh.A).nnz == 0
        assert np.allclose(qp.P.toarray(), fresh.P.toarray(), rtol=1e-14, atol=0.0)
        # The polygon rows (what OSQP and PIQP solve, and their residuals judge) of the
        # updated QP and of its scaled form, against those built from scratch.
        assert qp.n_cones and (qp.polygon_rows[0] != fresh.polyhedral()[0]).nnz == 0
        for mine, theirs in zip(qp.polygon_rows[1:3], fresh.polyhedral()[1:3], strict=True):
            assert np.array_equal(mine, theirs)
        scaled = fresh.scaled(lifted=rp._session.lifted, length=rp.length)[0]
        for mine, theirs in zip(sqp.polygon_rows[1:3], scaled.polyhedral()[1:3], strict=True):
            assert np.array_equal(np.isfinite(mine), np.isfinite(theirs))
            finite = np.isfinite(theirs)
            assert np.allclose(mine[finite], theirs[finite], rtol=0.0,
                               atol=1e-13 * max(1.0, float(np.abs(theirs[finite]).max())))


def test_bad_poses_name_the_pose_and_the_agents():
    rp = formqp.Replanner(SHAPE, steps=10, solver=SESSIONS[0])
    start = pose(1.0, 2.0, 0.3)
    bent = pose(4.0, 0.0, 1.0)
    bent[3] += [0.0, 0.4]
    with pytest.raises(formqp.FormationError, match=r"goal: not congruent to shape.*agents 3"):
        rp.plan(start, bent)
    mirrored = pose(4.0, 0.0, 1.0) * [1.0, -1.0]
    with pytest.raises(formqp.FormationError, match=r"goal: .*mirror image of the shape"):
        rp.plan(start, mirrored)
    with pytest.raises(formqp.FormationError, match=r"start: .*mirror image of the shape"):
        rp.plan(mirrored, mirrored)
    with pytest.raises(formqp.FormationError, match="start: has 4 agents but shape has 5"):
        rp.plan(start[:4], start)
    with pytest.raises(formqp.FormationError, match="goal: agent 2 has a non-finite"):
        rp.plan(start, np.where(np.arange(5)[:, None] == 2, np.nan, start))
    with pytest.raises(formqp.FormationError, match="goal: expected an"):
        rp.plan(start, "far away")
    # A goal congruent to the start is not enough: both must be poses of the shape.
    other = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [0.5, 1.3]])
    with pytest.raises(formqp.FormationError, match="start: not congruent to shape"):
        rp.plan(other, other + 1.0)
    with pytest.raises(formqp.FormqpError, match="winding"):
        rp.plan(start, start, winding=0.5)


def test_a_tick_reads_the_same_formation_as_make_formation():
    """The tick's read of float poses (congruence and digits only) gives what
    make_formation gives, field by field; a list or a far-off pose is read in full."""
    rp = formqp.Replanner(SHAPE, steps=10, solver=SESSIONS[0])
    rng = np.random.default_rng(3)
    for _ in range(20):
        start = pose(*rng.normal(size=2) * 5.0, rng.uniform(-3.0, 3.0))
        goal = pose(*rng.normal(size=2) * 5.0, rng.uniform(-3.0, 3.0))
        mine, theirs = rp._read(start, goal), formqp.make_formation(start, goal)
        for name in ("offsets", "weights", "start_centroid", "goal_centroid"):
            assert np.array_equal(getattr(mine, name), getattr(theirs, name)), name
        for name in ("mass", "inertia", "radius", "rotation", "fit_error", "tolerance"):
            assert getattr(mine, name) == pytest.approx(getattr(theirs, name), rel=1e-15,
                                                        abs=1e-15), name
    with pytest.raises(formqp.FormationError, match="goal: expected"):
        rp._read(start, [[True, False]] * 5)
    with pytest.raises(formqp.FormationError, match="magnitude 1e\\+15"):
        rp.plan(start + 1e15, goal + 1e15)


def test_bad_replanners():
    with pytest.raises(formqp.FormqpError, match=r"body\.vertices"):
        formqp.Replanner(SHAPE, constraints=[formqp.Obstacle([(5, 5), (6, 5), (6, 6)])],
                         body=[(0, 0), (1, 1)])
    with pytest.raises(formqp.FormationError, match="shape: expected shape"):
        formqp.Replanner([1.0, 2.0])
    with pytest.raises(formqp.SolverError, match="unknown setting"):
        formqp.Replanner(SHAPE, solver="osqp", settings={"eps_absolute": 1e-3})
    with pytest.raises(formqp.FormqpError, match="length"):
        formqp.Replanner(SHAPE, length=-1.0)
    if "cvxpy" in formqp.available_solvers():
        with pytest.raises(formqp.SolverError, match=r"cannot re-plan.*clarabel"):
            formqp.Replanner(SHAPE, solver="cvxpy")


def test_single_agent_and_a_plan_after_an_infeasible_one():
    rp = formqp.Replanner([(0.0, 0.0)], duration=1.0, steps=20,
                          constraints=[formqp.CentroidSpeed(2.0)], solver=SESSIONS[0])
    far = rp.plan([(0.0, 0.0)], [(1.5, 0.5)])
    assert far.cost == pytest.approx(formqp.closed_form([(0, 0)], [(1.5, 0.5)], 1.0, 20).cost,
                                     rel=1e-6)
    with pytest.raises(formqp.InfeasibleError, match="CentroidSpeed"):
        rp.plan([(0.0, 0.0)], [(30.0, 0.0)])
    again = rp.plan([(1.0, 0.0)], [(1.0, 1.0)])
    assert again.cost == pytest.approx(0.5, rel=1e-6)


def test_lazy_positions_equal_the_eager_ones(tmp_path):
    from formqp.io.scenario import trajectory_csv, write_trajectory_csv
    from formqp.recovery.checks import distance_error

    rng = np.random.default_rng(3)
    start = rng.normal(size=(120, 2)) * 3.0 + [500.0, -200.0]
    goal = rotate(start - start.mean(0), 2.0) + start.mean(0) + [4.0, 1.0]
    lazy = formqp.plan(start, goal, 1.0, 37, constraints=[formqp.TurnRate(2.5)])
    eager = formqp.plan(start, goal, 1.0, 37, constraints=[formqp.TurnRate(2.5)])
    # The lazy checks do not build the positions array.
    checks = (lazy.distance_error, lazy.goal_error, lazy.start_error)
    assert "positions" not in lazy.__dict__
    whole = eager.positions
    assert checks == (eager.distance_error, eager.goal_error, eager.start_error)
    assert checks[0] == distance_error(start, whole, chunk=5)
    assert 0.0 < checks[0] <= 1e-12
    for i in (0, 57, 119, -1):
        assert np.array_equal(lazy.agent(i), whole[:, i])
    seen = 0
    for nodes, x, y in lazy.node_blocks(points=1000):
        assert np.array_equal(x, whole[nodes, :, 0]) and np.array_equal(y, whole[nodes, :, 1])
        seen += x.shape[0]
    assert seen == 38 and "positions" not in lazy.__dict__
    with open(tmp_path / "t.csv", "wb") as out:
        size = write_trajectory_csv(lazy, out, points=500)
    data = (tmp_path / "t.csv").read_bytes()
    assert size == len(data) and data == trajectory_csv(eager)
    with pytest.raises(IndexError, match="agent"):
        lazy.agent(120)


def test_lazy_positions_of_a_3d_formation(tmp_path):
    from formqp.io.scenario import trajectory_csv, write_trajectory_csv

    rng = np.random.default_rng(5)
    start = rng.normal(size=(30, 3)) + [10.0, -5.0, 30.0]
    c = start.mean(0)
    yaw = np.array([[np.cos(0.9), -np.sin(0.9), 0.0], [np.sin(0.9), np.cos(0.9), 0.0],
                    [0.0, 0.0, 1.0]])
    goal = (start - c) @ yaw.T + c + [3.0, 1.0, 2.0]
    lazy = formqp.plan(start, goal, 2.0, 21)
    eager = formqp.plan(start, goal, 2.0, 21)
    whole = eager.positions
    assert whole.shape == (22, 30, 3)
    for i in (0, 13, -1):
        assert np.array_equal(lazy.agent(i), whole[:, i])
    assert (lazy.goal_error, lazy.start_error) == (eager.goal_error, eager.start_error)
    with open(tmp_path / "t.csv", "wb") as out:
        size = write_trajectory_csv(lazy, out)
    assert (tmp_path / "t.csv").read_bytes() == trajectory_csv(eager) and size > 0
    with pytest.raises(formqp.FormqpError, match="node_blocks: planar"):
        next(lazy.node_blocks())


@pytest.mark.parametrize("constraints", [CONSTRAINTS[:2], CONSTRAINTS], ids=["linear", "cones"])
def test_auto_picks_as_a_cold_plan_and_matches_it(constraints):
    # Linear rows only: auto is PIQP; a speed cone: Clarabel (each where installed).
    rp = formqp.Replanner(SHAPE, duration=2.0, steps=40, constraints=constraints)
    qp = assemble(reduced_problem(formqp.make_formation(SHAPE, SHAPE), 2.0, 40, 0, constraints))
    assert rp.solver == formqp.solvers.pick(qp)
    assert (qp.n_cones > 0) == ("cones" in formqp.solvers.accepts(rp.solver))
    rtol = BACKENDS[rp.solver][2]
    for a, b in (MOVES[0], MOVES[1], MOVES[3], MOVES[4]):
        start, goal = pose(*a), pose(*b)
        reference = formqp.plan(start, goal, 2.0, 40, constraints=constraints)
        plan = rp.plan(start, goal)
        assert plan.solution.solver == reference.solution.solver == rp.solver
        assert_same_plan(plan, reference, rtol)
