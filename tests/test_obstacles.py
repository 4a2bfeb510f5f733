"""Obstacles, regions and corridors: the shipped scenarios checked by plain geometry,
against the CasADi/IPOPT solve of the same non-convex problem, the two modes, and the
infeasible cases.

The clearance checks here do not use formqp's geometry: the body is placed by a
least-squares (SVD) fit of the agent positions from ``Plan.at``, its boundary is
sampled densely, and each sample is tested against each polygon edge by cross
products.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp

import formqp
from formqp.io.scenario import load_scenario
from formqp.obstacles import modes, searches
from formqp.obstacles.rows import build_rows
from formqp.obstacles.setup import make_setup, straight_route
from formqp.obstacles.step import BACKOFF, StepColumns, step_qp

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"
CASES = ("door_pipe", "table_corridor_bend", "between_obstacles")
# Samples per interval for the dense check, and points per body edge.
DENSE = 24
EDGE_POINTS = 40
TOL = 1e-6


def _ccw(poly: np.ndarray) -> np.ndarray:
    area = np.sum(poly[:, 0] * np.roll(poly[:, 1], -1) - np.roll(poly[:, 0], -1) * poly[:, 1])
    return poly if area > 0 else poly[::-1]


def _signed_edge_distances(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """For each point, its signed distance to each edge line of a convex polygon
    (positive outside the edge): shape (P, E)."""
    poly = _ccw(poly)
    a, b = poly, np.roll(poly, -1, axis=0)
    edge = b - a
    length = np.hypot(edge[:, 0], edge[:, 1])
    cross = edge[None, :, 0] * (points[:, None, 1] - a[None, :, 1]) \
        - edge[None, :, 1] * (points[:, None, 0] - a[None, :, 0])
    return -cross / length


def _distance_to_polygon(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Signed distance of points to a convex polygon (negative inside: minus the depth)."""
    poly = _ccw(poly)
    a, b = poly, np.roll(poly, -1, axis=0)
    ab = b - a
    t = np.clip(np.einsum("pea,ea->pe", points[:, None] - a[None], ab) / np.sum(ab * ab, 1),
                0, 1)
    near = a[None] + t[..., None] * ab[None]
    d = np.hypot(*(points[:, None] - near).transpose(2, 0, 1)).min(axis=1)
    edges = _signed_edge_distances(points, poly)
    inside = (edges <= 0).all(axis=1)
    return np.where(inside, edges.max(axis=1), d)


def _boundary(poly: np.ndarray) -> np.ndarray:
    s = np.linspace(0, 1, EDGE_POINTS, endpoint=False)[:, None]
    if len(poly) == 2:
        return poly[0] + np.linspace(0, 1, EDGE_POINTS)[:, None] * (poly[1] - poly[0])
    nxt = np.roll(poly, -1, axis=0)
    return np.concatenate([p + s * (q - p) for p, q in zip(poly, nxt, strict=True)])


def _bodies(plan: formqp.Plan, body: np.ndarray | None, times: np.ndarray) -> list[np.ndarray]:
    """World polygon (hull of agents and body) at each time, placed by an SVD fit of
    the agent positions to the start."""
    start = plan.formation.start
    local = start if body is None else np.concatenate([start, body])
    mean0 = start.mean(axis=0)
    out = []
    for pts in plan.at(times):
        mean = pts.mean(axis=0)
        u, _, vt = np.linalg.svd((start - mean0).T @ (pts - mean))
        rot = (u @ vt).T
        if np.linalg.det(rot) < 0:
            raise AssertionError("the agents were mirrored")
        world = (local - mean0) @ rot.T + mean
        # Hull by angle about the mean: enough for the convex shapes used here.
        centre = world.mean(axis=0)
        order = np.argsort(np.arctan2(*(world - centre).T[::-1]))
        out.append(world[order])
    return out


def _violations(plan: formqp.Plan, body: np.ndarray | None, times: np.ndarray,
                constraints: tuple | None = None) -> float:
    """Worst violation over ``times`` of every region, corridor and obstacle (of the
    plan's own constraints unless others are given)."""
    worst = 0.0
    for shape in _bodies(plan, body, times):
        pts = _boundary(shape)
        for con in plan.constraints if constraints is None else constraints:
            if isinstance(con, formqp.Region):
                worst = max(worst, float(_signed_edge_distances(pts, con.array).max()))
            elif isinstance(con, formqp.Corridor):
                outside = [float(_signed_edge_distances(pts, r.array).max())
                           for r in con.regions]
                # Inside the union: every sample in some region.
                per_point = np.min([_signed_edge_distances(pts, r.array).max(axis=1)
                                    for r in con.regions], axis=0)
                worst = max(worst, min(min(outside), float(per_point.max())))
            elif isinstance(con, formqp.Obstacle):
                gap = _distance_to_polygon(pts, con.array).min()
                worst = max(worst, con.clearance - float(gap))
                if len(shape) >= 3:  # an obstacle corner inside the body
                    deep = _signed_edge_distances(con.array, shape).max(axis=1)
                    worst = max(worst, float(-deep.min()))
    return worst


def _dense(plan: formqp.Plan) -> np.ndarray:
    frac = np.linspace(0, 1, DENSE + 1)[:-1]
    t = plan.times
    return np.concatenate([(t[:-1, None] + frac * np.diff(t)[:, None]).ravel(), t[-1:]])


@pytest.fixture(scope="module")
def solved() -> dict[str, tuple[object, formqp.Plan]]:
    out = {}
    for name in CASES:
        s = load_scenario(SCENARIOS / f"{name}.toml")
        out[name] = (s, formqp.plan(s.start, s.goal, duration=s.duration, steps=s.steps,
                                    constraints=s.constraints, body=s.body, mode="exact"))
    return out


@pytest.mark.parametrize("name", CASES)
def test_exact_plan_is_clear_at_nodes_and_between(solved, name):
    s, p = solved[name]
    assert p.mode == "exact" and p.scp is not None and p.scp.converged
    assert _violations(p, s.body, p.times) <= TOL
    assert _violations(p, s.body, _dense(p)) <= TOL
    assert p.max_violation <= TOL
    assert p.distance_error < 1e-9
    free = formqp.closed_form(s.start, s.goal, duration=s.duration, steps=s.steps)
    # Each scenario's constraints bind: the unconstrained optimum is not clear.
    assert _violations(free, s.body, _dense(free), s.constraints) > 0.05
    assert p.cost >= free.cost


def test_the_dense_check_catches_a_path_through_the_wall(solved):
    s, p = solved["door_pipe"]
    moved = formqp.Plan(formation=p.formation, times=p.times, centroid=p.centroid,
                        heading=np.zeros_like(p.heading), solution=p.solution,
                        constraints=p.constraints)
    assert _violations(moved, s.body, _dense(moved)) > 0.1
    assert moved.max_violation > 0.1


def test_pipe_turns_to_pass_the_door(solved):
    _, p = solved["door_pipe"]
    # The pipe turns past its goal heading (30 degrees) to slide through the door.
    assert p.heading.max() > np.radians(35)
    assert p.heading[-1] == pytest.approx(np.radians(30))


def test_corridor_reports_the_nodes_of_each_region(solved):
    s, p = solved["table_corridor_bend"]
    regions = np.array(p.scp.corridors[0])
    (switch,) = p.scp.switch_nodes[0]
    assert regions[0] == 0 and regions[-1] == 1
    assert np.all(np.diff(regions) >= 0)
    assert np.flatnonzero(np.diff(regions))[0] + 1 == switch
    corridor = s.constraints[0]
    # The switch node lies in both regions: the table is in the corner square.
    shape = _bodies(p, s.body, p.times[switch:switch + 1])[0]
    for region in corridor.regions:
        assert _signed_edge_distances(shape, region.array).max() <= TOL


# IPOPT on the same non-convex problem. Both are local methods; formqp's cost must be
# the same or lower. "The same" is to 1e-5 relative: formqp keeps every row 1e-7 m
# (relative to the length scale) inside its line, and stops when a step predicts a
# decrease below 1e-6 of the cost scale.
IPOPT_RTOL = 1e-5


@pytest.mark.parametrize("name", CASES)
def test_cost_against_ipopt(solved, name):
    pytest.importorskip("casadi")
    from formqp.bench.baselines.nonconvex import solve_nonconvex

    s, p = solved[name]
    r = solve_nonconvex(s.start, s.goal, duration=s.duration, steps=s.steps,
                        constraints=s.constraints, body=s.body,
                        switch_nodes=p.scp.switch_nodes or None)
    assert r.success, r.status
    assert p.cost <= r.cost * (1.0 + IPOPT_RTOL)
    # IPOPT's answer is itself clear of everything (it is the same problem).
    check = formqp.Plan(formation=p.formation, times=r.times, centroid=r.centroid,
                        heading=r.heading, solution=p.solution, constraints=p.constraints)
    assert _violations(check, s.body, _dense(check)) <= 1e-5


def test_conservative_mode_costs_at_least_the_exact_one(solved):
    s, p = solved["table_corridor_bend"]
    q = formqp.plan(s.start, s.goal, duration=s.duration, steps=s.steps,
                    constraints=s.constraints, body=s.body, mode="conservative")
    assert q.mode == "conservative"
    assert q.cost >= p.cost
    assert q.cost > 1.05 * p.cost  # the disc round a long table is cautious
    assert _violations(q, s.body, _dense(q)) <= TOL
    # On the door and between the buildings the disc does not fit at all.
    for name in ("door_pipe", "between_obstacles"):
        s, _ = solved[name]
        with pytest.raises(formqp.InfeasibleError, match="conservative mode"):
            formqp.plan(s.start, s.goal, duration=s.duration, steps=s.steps,
                        constraints=s.constraints, body=s.body, mode="conservative")


def test_conservative_mode_is_one_qp_and_exact_for_a_round_formation():
    ring = np.array([[np.cos(a), np.sin(a)] for a in np.linspace(0, 2 * np.pi, 8,
                                                                  endpoint=False)]) * 0.5
    cons = [formqp.Obstacle([[1.8, 0.3], [2.2, 0.3], [2.2, 1.2], [1.8, 1.2]])]
    q = formqp.plan(ring, ring + [4.0, 0.0], duration=4.0, steps=30, constraints=cons,
                    mode="conservative")
    assert q.scp.iterations == 1
    e = formqp.plan(ring, ring + [4.0, 0.0], duration=4.0, steps=30, constraints=cons)
    assert e.cost <= q.cost + 1e-6
    assert _violations(q, None, _dense(q)) <= TOL


def test_door_narrower_than_the_body_is_infeasible():
    s = load_scenario(SCENARIOS / "door_pipe.toml")
    room = s.constraints[0]
    walls = [formqp.Obstacle([[-3.5, -0.15], [-0.1, -0.15], [-0.1, 0.15], [-3.5, 0.15]]),
             formqp.Obstacle([[0.1, -0.15], [3.5, -0.15], [3.5, 0.15], [0.1, 0.15]])]
    thick = s.start.mean(axis=0) + np.array([[-1, -0.15], [1, -0.15], [1, 0.15], [-1, 0.15]])
    kw = dict(duration=s.duration, steps=30, constraints=[room, *walls], body=thick)
    # The exact mode is local: it stops, says why, and proves nothing.
    with pytest.raises(formqp.ConvergenceError) as info:
        formqp.plan(s.start, s.goal, mode="exact", **kw)
    text = str(info.value)
    assert "convex steps" in text and "trust region" in text
    assert "narrower than the body's thinnest width 0.3" in text
    assert "does not show that no plan exists" in text
    # The global mode (the default) searches every route and says there is none.
    with pytest.raises(formqp.InfeasibleError, match="no route"):
        formqp.plan(s.start, s.goal, **kw)


def test_disjoint_corridor_regions_are_infeasible():
    s = load_scenario(SCENARIOS / "door_pipe.toml")
    corridor = formqp.Corridor([[[-3, -3], [1, -3], [1, -0.5], [-3, -0.5]],
                                [[-1, 0.5], [3, 0.5], [3, 3], [-1, 3]]])
    with pytest.raises(formqp.InfeasibleError, match="regions 0 and 1 do not overlap"):
        formqp.plan(s.start, s.goal, duration=s.duration, steps=20, constraints=[corridor])


def test_start_inside_an_obstacle_is_infeasible():
    start = np.array([[0.0, 0.0], [1.0, 0.0]])
    wall = formqp.Obstacle([[0.4, -0.2], [0.6, -0.2], [0.6, 0.2], [0.4, 0.2]])
    with pytest.raises(formqp.InfeasibleError, match="start pose is not clear") as info:
        formqp.plan(start, start + [0, 3], duration=2.0, steps=10, constraints=[wall])
    assert len(info.value.constraints) == 1 and info.value.constraints[0] is wall
    assert info.value.labels == (wall.label(),)


def test_no_convergence_is_an_error_with_the_numbers(monkeypatch, solved):
    s, _ = solved["door_pipe"]
    monkeypatch.setattr(modes, "MAX_STEPS", 3)
    with pytest.raises(formqp.ConvergenceError) as info:
        formqp.plan(s.start, s.goal, duration=s.duration, steps=s.steps,
                    constraints=s.constraints, mode="exact")
    assert info.value.info.iterations == 3 and not info.value.info.converged
    assert info.value.info.qp_time > 0
    assert "did not converge" in str(info.value)


def test_osqp_backend_agrees_on_a_small_case():
    s = load_scenario(SCENARIOS / "between_obstacles.toml")
    kw = dict(duration=s.duration, steps=12, constraints=s.constraints, mode="exact")
    a = formqp.plan(s.start, s.goal, **kw)
    b = formqp.plan(s.start, s.goal, solver="osqp", **kw)
    assert b.scp.converged
    # OSQP solves the speed cones as inscribed polygons, a slightly smaller set, so
    # its cost is not lower than Clarabel's beyond the steps' tolerance (both are
    # local, and here reach the same optimum).
    assert b.cost == pytest.approx(a.cost, rel=1e-3)
    assert b.cost >= a.cost * (1 - 1e-6)


def test_cvxpy_backend_is_refused():
    s = load_scenario(SCENARIOS / "between_obstacles.toml")
    with pytest.raises(formqp.SolverError, match="use 'clarabel' or 'osqp'"):
        formqp.plan(s.start, s.goal, duration=s.duration, steps=10,
                    constraints=s.constraints, solver="cvxpy")


def test_bad_mode_is_an_error():
    with pytest.raises(formqp.FormqpError, match="mode"):
        formqp.plan([[0, 0], [1, 0]], [[0, 1], [1, 1]], mode="fast")


@pytest.mark.parametrize("vertices, message", [
    ([[0, 0], [1, 0]], "at least 3"),
    ([[0, 0], [1, 1], [1, 0], [0, 1]], r"crosses itself \(Self-intersection\[0.5 0.5\]\)"),
    ([[0, 0], [2, 0], [2, 2], [1, -1], [0, 2]], "crosses itself"),
    ([[0, 0], [1, 0], [2, 0], [0, 1]], "vertex 1 .* straight line"),
    ([[0, 0], [0, 0], [1, 1]], "vertices 0 and 1 coincide"),
    ([[0, 0], [1, 0], [np.nan, 1]], "vertex 2 is not finite"),
])
def test_polygon_validation_names_the_field_and_vertex(vertices, message):
    with pytest.raises(formqp.FormqpError, match=f"Obstacle.vertices: .*{message}"):
        formqp.Obstacle(vertices)


def test_polygons_are_stored_counter_clockwise():
    clockwise = [[0, 0], [0, 1], [1, 1], [1, 0]]
    r = formqp.Region(clockwise)
    v = r.array
    area = np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1])
    assert area > 0 and {tuple(p) for p in v} == {tuple(p) for p in clockwise}


def test_other_field_errors():
    with pytest.raises(formqp.FormqpError, match=r"Obstacle\.clearance"):
        formqp.Obstacle([[0, 0], [1, 0], [0, 1]], clearance=-0.1)
    with pytest.raises(formqp.FormqpError, match=r"Corridor.regions\[0\]: .*time window"):
        formqp.Corridor([formqp.Region([[0, 0], [1, 0], [0, 1]], start=1.0)])
    with pytest.raises(formqp.FormqpError, match=r"body\.vertices"):
        formqp.plan([[0, 0], [1, 0]], [[0, 1], [1, 1]], body=[[0, 0], [1, 1]],
                    constraints=[formqp.Region([[-5, -5], [5, -5], [5, 5], [-5, 5]])])


def test_a_given_route_is_the_starting_point(solved):
    s, p = solved["between_obstacles"]
    again = formqp.plan(s.start, s.goal, duration=s.duration, steps=s.steps,
                        constraints=s.constraints, initial=p)
    # The run from the route converges at once; the line patterns tried after it
    # find nothing cheaper.
    assert again.scp.accepted <= 3
    assert again.cost == pytest.approx(p.cost, rel=1e-5)
    with pytest.raises(formqp.FormqpError, match="initial"):
        formqp.plan(s.start, s.goal, duration=s.duration, steps=s.steps,
                    constraints=s.constraints, initial=(p.centroid[:-1], p.heading))


def _door_rows(K: int = 20, turn: float = 0.3):
    """A door's set-up at K intervals, its rows at the straight route with the heading
    bent by up to ``turn`` (so the sagittas are not flat)."""
    from formqp.model.problem import reduced_problem
    s = load_scenario(SCENARIOS / "door_pipe.toml")
    f = formqp.make_formation(s.start, s.goal)
    setup = make_setup(reduced_problem(f, s.duration, K, 0, s.constraints), "piqp",
                       None, None)
    c, th = straight_route(setup)
    th = th + turn * np.sin(np.linspace(0.0, np.pi, th.size))
    rows, _ = build_rows(setup, c, th, [], conservative=False)
    return setup, rows, c, th


def test_the_rows_curvature_is_their_second_derivative():
    """:func:`row_curvature` is the Hessian in the headings of ``Σ λ_r g_r``, checked
    against central second differences of the true rows (:meth:`Rows.value`)."""
    from formqp.obstacles.step import row_curvature
    _, rows, c, th = _door_rows()
    lam = np.random.default_rng(5).uniform(0.0, 2.0, rows.size)
    lam[::3] = 0.0
    rotation, sag = row_curvature(rows, lam, th)
    # Both signs of the rotation's curvature, and the sagittas', are exercised.
    assert rotation.min() < 0.0 < rotation.max() and sag.min() > 0.0
    W = np.diag(rotation)
    for i, v in enumerate(sag):
        W[i:i + 2, i:i + 2] += v * np.array([[1.0, -1.0], [-1.0, 1.0]])

    def total(t):
        return float(lam @ rows.value(c, t))

    h, n = 1e-4, th.size
    fd = np.zeros((n, n))
    for i in range(n):
        for j in range(n):
            e, f = np.eye(n)[i] * h, np.eye(n)[j] * h
            fd[i, j] = (total(th + e + f) - total(th + e - f) - total(th - e + f)
                        + total(th - e - f)) / (4 * h * h)
    assert np.abs(fd - W).max() <= 1e-5 * np.abs(W).max()


def test_the_damped_curvature_keeps_the_step_convex():
    """Multipliers large enough that the rows' negative curvature would make the step
    QP non-convex: the cost's heading block plus the curvature stays positive
    definite on the inner poses, and the weight of the negative part is the largest
    that does, to the bisection's width (times the margin)."""
    from formqp.obstacles import step as step_mod
    setup, rows, c, th = _door_rows()
    lam = 1e3 * setup.cost_scale * np.random.default_rng(6).uniform(0.0, 1.0, rows.size)
    rotation, sag = step_mod.row_curvature(rows, lam, th)
    assert rotation.min() < 0.0
    curv = step_mod.heading_curvature(setup, rows, lam, th)
    assert curv is not None
    idx = setup.base.index.heading
    block = setup.base.P.toarray()[np.ix_(idx, idx)]

    def inner(diag):
        W = np.diag(diag) + np.diag(-sag, 1) + np.diag(-sag, -1)
        return np.linalg.eigvalsh((block + W)[1:-1, 1:-1]).min()

    assert np.allclose(curv.off, -sag)
    firm = np.maximum(rotation, 0.0) + np.r_[sag, 0.0] + np.r_[0.0, sag]
    soft = np.minimum(rotation, 0.0)
    weight = float(np.median((curv.diag - firm)[soft < 0] / soft[soft < 0]))
    assert np.allclose(curv.diag, firm + weight * soft)
    assert 0.0 < weight < 1.0 and inner(curv.diag) > 0.0
    over = weight / step_mod.CURVATURE_MARGIN + 2.0 ** -step_mod.CURVATURE_BISECTIONS
    assert inner(firm + over * soft) <= 1e-9 * np.abs(block).max()
    # The step QP's cost is the base cost plus ½ (θ − θ̄)ᵀ W (θ − θ̄), less its
    # constant: P gains W on the headings, and the objectives agree at any point.
    qp, cols = step_mod.step_qp(setup, rows, c, th, 0.5, 1.0, 0.0, curvature=curv)
    W = np.diag(curv.diag) + np.diag(curv.off, 1) + np.diag(curv.off, -1)
    assert np.allclose(qp.P.toarray()[np.ix_(idx, idx)], block + W, rtol=0, atol=1e-12)
    z = np.zeros(qp.n)
    z[cols.z] = np.random.default_rng(8).standard_normal(setup.base.n)
    d = z[idx] - th
    assert qp.objective(z) + curv.quadratic(th) == pytest.approx(
        setup.base.objective(z[cols.z]) + 0.5 * d @ W @ d, rel=1e-10)


def test_the_rows_curvature_reaches_the_same_plan_in_fewer_steps(monkeypatch):
    """The box off the line, whose shifted patterns' runs slide along the box: with the
    rows' curvature in the step QPs the polish ends at the plan of the plain steps
    (to 1e-6) in fewer steps, both plans clear by an independent dense check."""
    from formqp.bench.global_cases import held_out
    from formqp.obstacles import exact
    from formqp.recovery.checks import geometric_violations
    from formqp.recovery.trajectory import Trajectory
    c = next(c for c, _ in held_out(with_slow=False) if c.name == "box_off_the_line")
    plans = {}
    for on in (True, False):
        monkeypatch.setattr(exact, "CURVATURE", on)
        p = formqp.plan(c.start, c.goal, c.duration, 80, constraints=c.constraints)
        path = Trajectory(formqp.make_formation(c.start, c.goal), p.times, p.centroid,
                          p.heading, p.constraints, c.body)
        assert max(geometric_violations(path, samples=64).values(), default=0.0) <= 1e-9
        plans[on] = p
    assert plans[True].cost == pytest.approx(plans[False].cost, rel=1e-6)
    assert plans[True].route.polish_steps < plans[False].route.polish_steps


def test_bounded_rows_are_majorants_of_the_true_rows():
    """With the remainder bounds on, a linearised obstacle row is at least the true
    row for any step of the poses and the lines, large ones included: the premise
    of the bounded retry. Checked against the rows evaluated directly."""
    s = load_scenario(SCENARIOS / "door_pipe.toml")
    K = 20
    f = formqp.make_formation(s.start, s.goal)
    from formqp.model.problem import reduced_problem
    setup = make_setup(reduced_problem(f, s.duration, K, 0, s.constraints), "clarabel",
                   None, None)
    c, th = straight_route(setup)
    rows, lines = build_rows(setup, c, th, [], conservative=False)
    qp, cols = step_qp(setup, rows, c, th, 0.5, 1.0, 1.0, lines, 0.5)
    L, nl, R = setup.length_scale, lines.size, rows.size
    m0 = setup.base.A.shape[0]
    rng = np.random.default_rng(7)
    on = rows.line >= 0
    worst = -np.inf
    for size in (1e-3, 1e-2, 0.1, 0.5):
        for _ in range(20):
            dc = size * rng.standard_normal(c.shape)
            dth = size * rng.standard_normal(th.shape)
            dpsi = size * rng.standard_normal(nl)
            z = np.zeros(qp.n)
            z[qp.index.centroid], z[qp.index.heading] = c + dc, th + dth
            z[cols.q] = dth**2
            z[cols.w] = np.diff(dth)**2
            z[cols.e] = dpsi**2
            z[cols.f] = dc.ravel()**2
            turned = lines.turned(lines.angle + dpsi)
            z[cols.xi] = L * turned.angle
            # β: the least offset the obstacle's bounded rows allow (at least the
            # true support of the turned line).
            tilt = qp.row_owner == qp.labels.index("obstacle lines (linearised)")
            beta = ((qp.A @ z) - qp.u)[tilt].reshape(nl, -1).max(axis=1)
            assert np.all(beta >= turned.support() - 1e-12)
            z[cols.beta] = beta
            model = (qp.A @ z)[m0:m0 + R] - qp.u[m0:m0 + R]
            true = turned.apply(rows).value(c + dc, th + dth) + BACKOFF * L
            worst = max(worst, float((true - model)[on].max()))
    assert worst <= 1e-12


def test_better_lines_keeps_per_line_the_less_violated_of_kept_and_fresh():
    """After a step, each line is the kept one or the one picked afresh at the iterate
    (build_rows), whichever the iterate violates less, kept on a tie; the fresh one is
    only picked for lines the iterate violates, so check every line against it."""
    s = load_scenario(SCENARIOS / "door_pipe.toml")
    from formqp.model.problem import reduced_problem
    from formqp.obstacles.rows import better_lines
    setup = make_setup(reduced_problem(formqp.make_formation(s.start, s.goal), s.duration,
                                       20, 0, s.constraints), "clarabel", None, None)
    c, th = straight_route(setup)
    _, kept = build_rows(setup, c, th, [], conservative=False)
    rng = np.random.default_rng(3)
    picked_fresh = kept_violated = 0
    for size in (0.0, 0.05, 0.3):
        step_c = c + size * rng.standard_normal(c.shape)
        step_th = th + size * rng.standard_normal(th.shape)
        turned = kept.turned(kept.angle + size * rng.standard_normal(kept.size))
        rows_f, fresh = build_rows(setup, step_c, step_th, [], conservative=False)
        rows, lines = better_lines(setup, step_c, step_th, [], turned)
        v_kept = turned.violation(rows_f, step_c, step_th)
        v_fresh = fresh.violation(rows_f, step_c, step_th)
        expect = np.where(v_kept <= v_fresh, turned.angle, fresh.angle)
        assert np.array_equal(lines.angle, expect)
        # The rows are the chosen lines' own, the region rows as build_rows has them.
        np.testing.assert_array_equal(rows.bound, lines.apply(rows_f).bound)
        np.testing.assert_array_equal(rows.normal, lines.apply(rows_f).normal)
        picked_fresh += int(np.sum(v_fresh < v_kept))
        kept_violated += int(np.sum(v_kept > 0))
    assert picked_fresh > 0 and kept_violated > picked_fresh  # both branches were taken


def test_summed_csc_is_scipys_conversion():
    """Step matrices come from COO triplets with repeated entries (a row's heading
    column from the rotation and the sagitta): the same pattern, values and explicit
    zeros as scipy's conversion."""
    from formqp.qp.rows import summed_csc
    rng = np.random.default_rng(0)
    for _ in range(100):
        m, n = int(rng.integers(1, 30)), int(rng.integers(1, 30))
        cells = rng.choice(m * n, size=min(m * n, int(rng.integers(0, 100))), replace=False)
        where = np.concatenate([cells, cells[rng.random(cells.size) < 0.4]])
        rng.shuffle(where)
        v = rng.normal(size=where.size)
        v[rng.random(where.size) < 0.2] = 0.0
        ours = summed_csc(where // n, where % n, v, (m, n))
        ref = sp.csc_matrix((v, (where // n, where % n)), shape=(m, n))
        ref.sort_indices()
        assert ours.shape == ref.shape
        np.testing.assert_array_equal(ours.indptr, ref.indptr)
        np.testing.assert_array_equal(ours.indices, ref.indices)
        np.testing.assert_array_equal(ours.data, ref.data)


def test_the_line_pattern_search_finds_the_cheaper_wrap(solved, monkeypatch):
    """On the door, which interval's chord wraps round each jamb is a discrete choice;
    the first converged plan is a local optimum for its choice, and shifting the
    lines finds a cheaper one. (Which wrap the first run lands on depends on the
    steps' backend: with Clarabel's steps it is the costlier one.)"""
    s, auto = solved["door_pipe"]
    p = formqp.plan(s.start, s.goal, duration=s.duration, steps=s.steps,
                    constraints=s.constraints, mode="exact", solver="clarabel")
    assert p.scp.line_shifts_tried >= 2
    assert 1 < p.scp.first_plan_steps < p.scp.iterations
    assert auto.cost <= p.cost * (1 + 1e-6)  # the default backends' steps: no worse
    monkeypatch.setattr(searches, "SHIFT_GAIN", 1.0)  # no shifted pattern is ever taken
    first = formqp.plan(s.start, s.goal, duration=s.duration, steps=s.steps,
                        constraints=s.constraints, mode="exact", solver="clarabel")
    assert first.scp.converged
    assert p.cost < first.cost * (1 - 5e-4)


@pytest.mark.parametrize("trust, remainder, line_trust", [
    (0.5, 1.0, 0.5),     # exact mode, bounded retry, turning lines: every block
    (0.5, 0.0, 0.0),     # exact mode, fixed lines, no remainder bounds
    (None, 0.0, 0.0),    # conservative mode
])
def test_the_step_qp_keeps_the_lifted_cost_and_its_column_map(trust, remainder, line_trust):
    """Asked to, the step QP carries the base QP's cost factor, widened to its extra
    unknowns, so Fᵀ diag(w) F is still its P (and without it, none); the column map
    tiles the vector, each block read back as written."""
    from formqp.model.problem import reduced_problem
    s = load_scenario(SCENARIOS / "door_pipe.toml")
    K = 12
    f = formqp.make_formation(s.start, s.goal)
    setup = make_setup(reduced_problem(f, s.duration, K, 0, s.constraints), "clarabel",
                   None, None)
    assert setup.base.cost_factor is not None and setup.base.cost_weights is not None
    c, th = straight_route(setup)
    rows, lines = build_rows(setup, c, th, [], conservative=trust is None)
    qp, cols = step_qp(setup, rows, c, th, trust, 1.0, remainder, lines, line_trust,
                        lifted=True)
    plain, plain_cols = step_qp(setup, rows, c, th, trust, 1.0, remainder, lines,
                                 line_trust, lifted=False)
    assert plain.cost_factor is None and plain.cost_weights is None and plain_cols == cols
    assert (plain.P != qp.P).nnz == 0
    F, w = qp.cost_factor, qp.cost_weights
    assert F is not None and w is not None and F.shape == (3 * K, qp.n)
    assert abs(F.T @ sp.diags(w) @ F - qp.P).max() <= 1e-12 * abs(qp.P).max()
    # The blocks tile [0, n) in the documented order, with the sizes of their
    # unknowns.
    blocks = [getattr(cols, b) for b in ("z", "q", "w", "e", "f", "xi", "beta", "s")]
    assert blocks[0].start == 0 and blocks[-1].stop == cols.n == qp.n
    assert all(a.stop == b.start for a, b in itertools.pairwise(blocks))
    exact, bounded = trust is not None, trust is not None and remainder > 0
    turning = exact and line_trust > 0
    sizes = {"z": setup.base.n, "q": (K + 1) * bounded, "w": K * bounded,
             "e": lines.size * (bounded and turning), "f": 2 * (K + 1) * (bounded and turning),
             "xi": lines.size * turning, "beta": lines.size * turning,
             "s": rows.groups * exact}
    rng = np.random.default_rng(3)
    x = np.full(qp.n, np.nan)
    written = {}
    for name, size in sizes.items():
        assert getattr(cols, name).stop - getattr(cols, name).start == size, name
        written[name] = rng.standard_normal(size)
        x[getattr(cols, name)] = written[name]
    assert not np.isnan(x).any()
    for name, value in written.items():
        np.testing.assert_array_equal(cols.read(x, name), value)
    # The step's poses are the base QP's, read from the z block alone.
    for mine, theirs in zip(qp.unpack(x), setup.base.unpack(cols.read(x, "z")), strict=True):
        np.testing.assert_array_equal(mine, theirs)
    assert cols == StepColumns.layout(**sizes)


def test_a_symmetric_door_is_passed_from_another_start(monkeypatch):
    """An upright pipe straight at a door in a thin wall: on the straight route the
    heading has no first-order gradient, so the steps settle with the pipe across
    the wall. The runs from the alternative starts find a plan, clear between
    nodes, as cheap as IPOPT's from the route with the heading turned."""
    start, goal = [[-2, -0.6], [-2, 0.6]], [[2, -0.6], [2, 0.6]]
    walls = [formqp.Obstacle([[-0.05, 0.5], [0.05, 0.5], [0.05, 3], [-0.05, 3]]),
             formqp.Obstacle([[-0.05, -3], [0.05, -3], [0.05, -0.5], [-0.05, -0.5]])]
    kw = dict(duration=4.0, steps=40, constraints=walls)
    with monkeypatch.context() as m:
        m.setattr(modes, "_alternatives", lambda *a: iter(()))  # the straight route only
        # Local steps that settle are not a proof of infeasibility.
        with pytest.raises(formqp.ConvergenceError, match="settled") as caught:
            formqp.plan(start, goal, mode="exact", **kw)
    # The steps it took are kept, as a plan's scp would keep them.
    info = caught.value.info
    assert info is not None and not info.converged
    assert info.iterations == sum(n for _, n in info.qp_statuses) > 0
    p = formqp.plan(start, goal, mode="exact", **kw)
    assert p.scp.converged
    assert _violations(p, None, _dense(p)) <= TOL
    pytest.importorskip("casadi")
    from formqp.bench.baselines.nonconvex import solve_nonconvex

    s = p.times / p.duration
    route = (p.centroid[[0]] * (1 - s[:, None]) + p.centroid[[-1]] * s[:, None],
             p.heading[-1] * s + modes.TURN_BUMP * np.sin(np.pi * s))
    r = solve_nonconvex(start, goal, initial=route, **kw)
    assert r.success, r.status
    assert p.cost <= r.cost * (1.0 + IPOPT_RTOL)


def test_leaving_far_region_rows_out_keeps_the_plan(monkeypatch):
    """The steps leave out region rows far inside their edges; the plan is the one
    found with every row, to the steps' tolerance, and clear between nodes."""
    from formqp.obstacles import exact

    s = load_scenario(SCENARIOS / "door_pipe.toml")
    kw = dict(duration=s.duration, steps=24, constraints=s.constraints)
    screened = formqp.plan(s.start, s.goal, **kw)
    monkeypatch.setattr(exact, "SCREEN", np.inf)  # no row is ever far enough
    full = formqp.plan(s.start, s.goal, **kw)
    assert screened.cost == pytest.approx(full.cost, rel=IPOPT_RTOL)
    assert _violations(screened, s.body, _dense(screened)) <= TOL


def test_a_route_through_a_box_centre_is_unwedged():
    """A pipe whose straight route crosses the centre of a box: the lines before and
    after the centre push against each other; started with them pushing to one side,
    the exact mode goes round, clear between nodes and as cheap as IPOPT from a
    detour."""
    start, goal = [[-3, -0.5], [-3, 0.5]], [[3, -0.5], [3, 0.5]]
    box = [formqp.Obstacle([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]])]
    kw = dict(duration=4.0, steps=30, constraints=box)
    p = formqp.plan(start, goal, **kw)
    assert p.scp.converged
    assert _violations(p, None, _dense(p)) <= TOL
    pytest.importorskip("casadi")
    from formqp.bench.baselines.nonconvex import solve_nonconvex

    s = p.times / p.duration
    detour = (np.stack([-3 + 6 * s, 1.5 * np.sin(np.pi * s)], axis=1), 0 * s)
    r = solve_nonconvex(start, goal, initial=detour, **kw)
    assert r.success, r.status
    assert p.cost <= r.cost * (1.0 + IPOPT_RTOL)
