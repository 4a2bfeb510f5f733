"""Formations that scale and shear (``transform="similarity"`` / ``"affine"``).

References are independent of formqp's assembly: the closed form
``J* = (M |Δc|² + tr(ΔA D ΔAᵀ)) / (2T)`` computed here from the geometry, the rigid
closed form, an independent cvxpy model written on the agents' own positions (its cost
is the agents' chord energy, not the reduced one), and dense checks written here on
the plan's agent positions.
"""

from __future__ import annotations

import json
import math

import cvxpy as cp
import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from solved_problems import BACKENDS, rotate

import formqp
import formqp.recovery.affine
from formqp import (
    AgentSpeed,
    CentroidBox,
    CentroidSpeed,
    FormationError,
    FormqpError,
    HeadingRange,
    InfeasibleError,
    ScenarioError,
    TurnRate,
    Waypoint,
)
from formqp.io.scenario import parse_scenario, run_scenario

SHAPE = np.array([[0.0, 0.0], [1.0, 0.0], [0.5, 0.8], [0.2, 1.5]])
MASSES = np.array([1.0, 2.0, 0.5, 1.5])
#: A goal map of each family (a turn of 0.9 rad at 1.4×; a stretch with a shear).
SIM = 1.4 * np.array([[math.cos(0.9), -math.sin(0.9)], [math.sin(0.9), math.cos(0.9)]])
AFF = np.array([[1.3, 0.4], [-0.1, 0.8]])
MOVE = np.array([3.0, 1.0])
NATIVE = [key for key, (solver, _, _) in BACKENDS.items()
          if solver in formqp.available_solvers() and solver != "cvxpy"]


def _about(points: np.ndarray, m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    c = m @ points / m.sum()
    return c, points - c


def closed_form(start: np.ndarray, goal: np.ndarray, T: float, m: np.ndarray,
                family: str) -> float:
    """J* from the formula: A the weighted least-squares map of the family."""
    c0, d0 = _about(start, m)
    c1, d1 = _about(goal, m)
    D = np.einsum("n,na,nb->ab", m, d0, d0)
    if family == "similarity":
        z0 = d0[:, 0] + 1j * d0[:, 1]
        z1 = d1[:, 0] + 1j * d1[:, 1]
        z = np.sum(m * np.conj(z0) * z1) / np.sum(m * np.abs(z0) ** 2)
        inertia = float(np.trace(D))
        return (m.sum() * float(np.sum((c1 - c0) ** 2)) + inertia * abs(z - 1.0) ** 2) / (2 * T)
    A = np.einsum("n,na,nb->ab", m, d1, d0) @ np.linalg.inv(D)
    dA = A - np.eye(2)
    return (m.sum() * float(np.sum((c1 - c0) ** 2)) + float(np.trace(dA @ D @ dA.T))) / (2 * T)


def _solve(key: str, *args, **kw):
    solver, opts, _ = BACKENDS[key]
    return formqp.plan(*args, solver=solver, settings=opts, **kw)


# -- unconstrained closed forms -------------------------------------------------------


@pytest.mark.parametrize("key", NATIVE)
@pytest.mark.parametrize("family, A", [("similarity", SIM), ("affine", AFF)])
def test_unconstrained_closed_form(key: str, family: str, A: np.ndarray) -> None:
    goal = SHAPE @ A.T + MOVE
    exact = closed_form(SHAPE, goal, 2.0, MASSES, family)
    plan = _solve(key, SHAPE, goal, duration=2.0, steps=12, weights=MASSES, transform=family)
    assert plan.cost == pytest.approx(exact, rel=1e-9)
    assert plan.agent_cost == pytest.approx(exact, rel=1e-9)
    # The optimum moves c and A linearly in time: positions are the straight-line blend.
    s = np.linspace(0, 1, 13)[:, None, None]
    assert np.abs(plan.positions - ((1 - s) * SHAPE + s * goal)).max() < 1e-6
    assert plan.goal_error < 1e-9 and plan.start_error < 1e-9


def test_similarity_unit_scale_is_rigid() -> None:
    goal = SHAPE + MOVE
    rigid = formqp.closed_form(SHAPE, goal, duration=2.0, steps=10, weights=MASSES)
    plan = formqp.plan(SHAPE, goal, duration=2.0, steps=10, weights=MASSES,
                       transform="similarity", scale=(1, 1))
    assert plan.cost == pytest.approx(rigid.cost, rel=1e-9)
    assert np.abs(plan.scale - 1.0).max() < 1e-9


def test_unit_scale_cannot_turn_on_chords() -> None:
    # A fixed scale and a turn: between nodes the map moves on a chord of the unit circle.
    with pytest.raises(InfeasibleError, match="leaves no room to turn"):
        formqp.plan(SHAPE, rotate(SHAPE, 1.0), steps=10, transform="similarity",
                    scale=(1, 1))


def test_transform_names_take_any_case() -> None:
    goal = SHAPE @ SIM.T
    a = formqp.plan(SHAPE, goal, steps=5, transform="Similarity")
    assert a.transform == "similarity"


# -- bad goals, refusals --------------------------------------------------------------


def test_goal_scale_outside_bounds_says_which() -> None:
    with pytest.raises(FormationError, match=r"2\.1× the start, above scale's upper bound 1\.5"):
        formqp.plan(SHAPE, 2.1 * SHAPE, transform="similarity", scale=(0.5, 1.5))
    with pytest.raises(FormationError, match=r"0\.3× the start, below scale's lower bound 0\.5"):
        formqp.plan(SHAPE, 0.3 * SHAPE, transform="similarity", scale=(0.5, 1.5))
    stretch = SHAPE @ np.diag([2.0, 1.0]).T
    with pytest.raises(FormationError, match=r"stretches .* by up to 2×.*upper bound 1\.5"):
        formqp.plan(SHAPE, stretch, transform="affine", scale=(0.5, 1.5))


def test_goal_not_under_family() -> None:
    stretch = SHAPE @ np.diag([2.0, 1.0]).T
    with pytest.raises(FormationError, match=r"not the start under a similarity.*"
                                             r"transform='affine'"):
        formqp.plan(SHAPE, stretch, transform="similarity")
    moved = SHAPE.copy()
    moved[2] += [0.3, 0.0]
    with pytest.raises(FormationError, match="agent 2"):
        formqp.plan(SHAPE, moved, transform="affine")


def test_mirror_goal_refused() -> None:
    mirror = SHAPE * [-1.0, 1.0]
    with pytest.raises(FormationError, match="mirror image"):
        formqp.plan(SHAPE, mirror, transform="affine")
    with pytest.raises(FormationError, match="not the start under a similarity"):
        formqp.plan(SHAPE, mirror, transform="similarity")


def test_body_and_smooth_dynamics_refused() -> None:
    with pytest.raises(FormqpError, match="body: a carried body cannot follow"):
        formqp.plan(SHAPE, SHAPE @ SIM.T, transform="similarity",
                    body=[[0, 0], [1, 0], [0, 1]])
    with pytest.raises(FormqpError, match="dynamics"):
        formqp.plan(SHAPE, SHAPE @ SIM.T, transform="similarity", dynamics="acceleration")


def test_bad_scale_and_transform() -> None:
    with pytest.raises(FormqpError, match="scale: the lower bound must be in"):
        formqp.plan(SHAPE, SHAPE, transform="similarity", scale=(1.2, 2))
    with pytest.raises(FormqpError, match="scale: expected two numbers"):
        formqp.plan(SHAPE, SHAPE, transform="similarity", scale=0.5)
    with pytest.raises(FormqpError, match="transform: expected one of"):
        formqp.plan(SHAPE, SHAPE, transform="conformal")
    with pytest.raises(FormqpError, match="scale: only applies"):
        formqp.plan(SHAPE, SHAPE, scale=(0.5, 1))


def test_acceleration_limits_refused() -> None:
    with pytest.raises(FormqpError, match="acceleration"):
        formqp.plan(SHAPE, SHAPE @ AFF.T, transform="affine",
                    constraints=[formqp.CentroidAcceleration(max=1.0)])


def test_wide_heading_range_refused() -> None:
    with pytest.raises(FormqpError, match="at most π wide"):
        formqp.plan(SHAPE, SHAPE @ SIM.T, transform="similarity",
                    constraints=[HeadingRange(lower=-2.0, upper=2.0)])


def test_turn_rate_refused_with_reason() -> None:
    with pytest.raises(FormqpError, match=r"TurnRate.*not convex"):
        formqp.plan(SHAPE, SHAPE @ SIM.T, transform="similarity",
                    constraints=[TurnRate(max=0.5)])


# -- an independent cvxpy model -------------------------------------------------------


def _maps(family: str, X: cp.Variable, k: int) -> list[list]:
    """The 2 × 2 map at node k as cvxpy expressions (rows)."""
    if family == "similarity":
        a, b = X[k, 0], X[k, 1]
        return [[a, -b], [b, a]]
    return [[X[k, 0], X[k, 1]], [X[k, 2], X[k, 3]]]


def _ab(family: str, X: cp.Variable, k: int) -> tuple:
    """``(a, b)`` of Lipman's split: the similarity part of the map at node k."""
    if family == "similarity":
        return X[k, 0], X[k, 1]
    return 0.5 * (X[k, 0] + X[k, 3]), 0.5 * (X[k, 2] - X[k, 1])


def _pq(X: cp.Variable, k: int) -> cp.Expression:
    return cp.hstack([0.5 * (X[k, 0] - X[k, 3]), 0.5 * (X[k, 1] + X[k, 2])])


def cvxpy_reference(start: np.ndarray, goal: np.ndarray, T: float, K: int, m: np.ndarray,
                    family: str, constraints=(), scale=(0.0, math.inf), winding=0) -> float:
    """The convex problem on agents' positions: r_i,k = c_k + A_k d_i, cost the agents'
    chord energy; windows read through model/constraints.py; a lower scale bound in
    slices ψ_k = Θ k / (K − 1) (both ends of interval k with Re(z e^{−iψ_k}) ≥ lo)."""
    c0, d = _about(start, m)
    c1, d1 = _about(goal, m)
    n = 2 if family == "similarity" else 4
    times = np.linspace(0.0, T, K + 1)
    h = T / K
    C = cp.Variable((K + 1, 2))
    X = cp.Variable((K + 1, n))
    if family == "similarity":
        z = (np.sum(m * (d[:, 0] - 1j * d[:, 1]) * (d1[:, 0] + 1j * d1[:, 1]))
             / np.sum(m * (d**2).sum(1)))
        x0, x1 = np.array([1.0, 0.0]), np.array([z.real, z.imag])
        theta = math.atan2(z.imag, z.real)
    else:
        A1 = np.einsum("n,na,nb->ab", m, d1, d) @ np.linalg.inv(np.einsum("n,na,nb->ab", m, d, d))
        x0, x1 = np.eye(2).ravel(), A1.ravel()
        theta = math.atan2(A1[1, 0] - A1[0, 1], A1[0, 0] + A1[1, 1])
    theta += 2 * math.pi * winding
    R = [[C[k] + cp.hstack([sum(Ak[r][s] * d[i, s] for s in range(2)) for r in range(2)])
          for i in range(len(d))] for k in range(K + 1) for Ak in [_maps(family, X, k)]]
    cons = [C[0] == c0, C[K] == c1, X[0] == x0, X[K] == x1]
    lo, hi = scale
    for k in range(1, K):
        if math.isfinite(hi):
            a, b = _ab(family, X, k)
            ab = cp.norm(cp.hstack([a, b]))
            cons.append(ab + (cp.norm(_pq(X, k)) if family == "affine" else 0) <= hi)
    if lo > 0:
        for k in range(K):
            psi = theta * k / (K - 1) if K > 1 else 0.5 * theta
            for node in (k, k + 1):
                a, b = _ab(family, X, node)
                re = a * math.cos(psi) + b * math.sin(psi)
                cons.append(re - (cp.norm(_pq(X, node)) if family == "affine" else 0) >= lo)
    for con in constraints:
        steps = np.flatnonzero(con.interval_mask(times))
        if isinstance(con, CentroidBox):
            for k in np.flatnonzero(con.bound_nodes(times)):
                for ax in range(2):
                    if math.isfinite(con.lower[ax]):
                        cons.append(C[k, ax] >= con.lower[ax])
                    if math.isfinite(con.upper[ax]):
                        cons.append(C[k, ax] <= con.upper[ax])
        elif isinstance(con, CentroidSpeed):
            cons += [cp.norm(C[k + 1] - C[k]) <= con.max * h for k in steps]
        elif isinstance(con, AgentSpeed):
            cons += [cp.norm(R[k + 1][i] - R[k][i]) <= con.max * h
                     for k in steps for i in range(len(d))]
        elif isinstance(con, HeadingRange):
            for k in np.flatnonzero(con.bound_nodes(times)):
                a, b = _ab(family, X, k)
                # Im(z e^{-i lower}) >= 0 and Im(z e^{-i upper}) <= 0.
                cons.append(b * math.cos(con.lower) - a * math.sin(con.lower) >= 0)
                cons.append(b * math.cos(con.upper) - a * math.sin(con.upper) <= 0)
        elif isinstance(con, Waypoint):
            k = min(int(con.time // h), K - 1)
            al = con.time / h - k
            if con.centroid is not None:
                cons.append((1 - al) * C[k] + al * C[k + 1] == np.asarray(con.centroid))
            if con.heading is not None:
                a0, b0 = _ab(family, X, k)
                a1, b1 = _ab(family, X, k + 1)
                a, b = (1 - al) * a0 + al * a1, (1 - al) * b0 + al * b1
                ch, sh = math.cos(con.heading), math.sin(con.heading)
                cons += [b * ch - a * sh == 0, a * ch + b * sh >= 0]
        else:
            raise AssertionError(type(con))
    energy = sum(m[i] * cp.sum_squares(R[k + 1][i] - R[k][i])
                 for k in range(K) for i in range(len(d))) / (2 * h)
    problem = cp.Problem(cp.Minimize(energy), cons)
    problem.solve(solver="CLARABEL")
    assert problem.status == "optimal", problem.status
    return float(problem.value)


CASES = {
    # A box that the straight line leaves, window ending between nodes.
    "box": [CentroidBox(lower=(-1.0, -0.2), upper=(10.0, 0.45), start=0.3, end=1.53)],
    "centroid speed": [CentroidSpeed(max=1.2, end=1.25)],
    "agent speed": [AgentSpeed(max=1.7, start=0.4)],
    "heading range": [HeadingRange(lower=-0.05, upper=0.2, end=1.2)],
    "waypoint": [Waypoint(time=0.75, centroid=(0.5, 1.5), heading=-0.4)],
}


@pytest.mark.parametrize("family, A", [("similarity", SIM), ("affine", AFF)])
@pytest.mark.parametrize("name", list(CASES))
def test_constraints_against_cvxpy(family: str, A: np.ndarray, name: str) -> None:
    goal = SHAPE @ A.T + MOVE
    cons = CASES[name]
    K, T = 8, 2.0
    plan = formqp.plan(SHAPE, goal, duration=T, steps=K, weights=MASSES, transform=family,
                       constraints=cons, solver="clarabel")
    ref = cvxpy_reference(SHAPE, goal, T, K, MASSES, family, cons)
    free = closed_form(SHAPE, goal, T, MASSES, family)
    assert ref > free * (1 + 1e-3), "the constraint must bind for the test to mean anything"
    assert plan.cost == pytest.approx(ref, rel=1e-6)
    assert plan.max_violation < 1e-6, plan.violations
    _dense_checks(plan, cons)


def _dense_checks(plan, cons) -> None:
    """The constraints checked here on positions sampled densely from ``plan.at``."""
    t = np.linspace(0.0, plan.duration, 40 * plan.steps + 1)
    pts = plan.at(t)
    m = plan.formation.weights
    c = np.einsum("n,tna->ta", m, pts) / m.sum()
    for con in cons:
        lo_t, hi_t = con.window(plan.duration)
        inside = (t >= lo_t - 1e-12) & (t <= hi_t + 1e-12)
        if isinstance(con, CentroidBox):
            assert np.all(c[inside] >= np.asarray(con.lower) - 1e-7)
            assert np.all(c[inside] <= np.asarray(con.upper) + 1e-7)
        elif isinstance(con, AgentSpeed | CentroidSpeed):
            dt = t[1] - t[0]
            mid = 0.5 * (t[1:] + t[:-1])
            keep = (mid >= lo_t) & (mid <= hi_t)
            if isinstance(con, AgentSpeed):
                v = np.linalg.norm(np.diff(pts, axis=0), axis=-1) / dt
            else:
                v = np.linalg.norm(np.diff(c, axis=0), axis=-1) / dt
            assert v[keep].max() <= con.max * (1 + 1e-6)
        elif isinstance(con, HeadingRange):
            # The heading of the map's similarity part, from the positions at each time.
            d0 = plan.formation.offsets
            u = pts[inside] - c[inside][:, None]
            D = np.einsum("n,na,nb->ab", m, d0, d0)
            A = np.einsum("n,tna,nb->tab", m, u, d0) @ np.linalg.inv(D)
            th = np.arctan2(A[:, 1, 0] - A[:, 0, 1], A[:, 0, 0] + A[:, 1, 1])
            assert th.min() >= con.lower - 1e-6 and th.max() <= con.upper + 1e-6
        elif isinstance(con, Waypoint):
            at = plan.at(np.array([con.time]))[0]
            cw = m @ at / m.sum()
            assert np.linalg.norm(cw - con.centroid) < 1e-6


# -- the lower scale bound keeps agents apart -----------------------------------------


def _pair_ratio(plan, samples: int = 60) -> float:
    t = np.linspace(0.0, plan.duration, samples * plan.steps + 1)
    pts = plan.at(t)
    i, j = np.triu_indices(pts.shape[1], 1)
    d0 = np.linalg.norm(plan.formation.start[j] - plan.formation.start[i], axis=-1)
    return float((np.linalg.norm(pts[:, j] - pts[:, i], axis=-1) / d0).min())


@pytest.mark.parametrize("family, A", [("similarity", np.array([[-1.0, -0.1], [0.1, -1.0]])),
                                       ("affine", np.array([[-1.2, 0.1], [0.3, -0.9]]))])
def test_lower_scale_bound_keeps_distances(family: str, A: np.ndarray) -> None:
    # A turn of about π: the straight line of maps passes near 0 (the formation collapses).
    goal = SHAPE @ A.T + MOVE
    free = formqp.plan(SHAPE, goal, duration=2.0, steps=16, transform=family)
    assert _pair_ratio(free) < 0.3
    lo = 0.7
    plan = formqp.plan(SHAPE, goal, duration=2.0, steps=16, transform=family,
                       scale=(lo, 1.5), solver="clarabel")
    ratio = _pair_ratio(plan)
    assert ratio >= lo - 1e-7
    assert plan.min_distance_ratio == pytest.approx(ratio, abs=1e-3)
    assert plan.min_distance_ratio >= lo - 1e-7
    assert plan.max_violation < 1e-7
    ref = cvxpy_reference(SHAPE, goal, 2.0, 16, np.ones(4), family, scale=(lo, 1.5))
    assert plan.cost == pytest.approx(ref, rel=1e-6)


def test_scale_annulus_against_cvxpy_and_dense_samples() -> None:
    # A half turn at a scale held in [0.9, 1]: the map goes round the origin in a thin
    # annulus (the straight line of maps would pass through 0).
    goal = rotate(SHAPE, 3.0) + MOVE
    plan = formqp.plan(SHAPE, goal, duration=2.0, steps=24, transform="similarity",
                       scale=(0.9, 1.0), solver="clarabel")
    t = np.linspace(0.0, 2.0, 2401)
    z = plan.map_at(t)
    size = np.hypot(0.5 * (z[:, 0, 0] + z[:, 1, 1]), 0.5 * (z[:, 1, 0] - z[:, 0, 1]))
    assert size.max() <= 1.0 + 1e-7 and size.min() >= 0.9 - 1e-7
    assert _pair_ratio(plan) >= 0.9 - 1e-7
    ref = cvxpy_reference(SHAPE, goal, 2.0, 24, np.ones(4), "similarity", scale=(0.9, 1.0))
    assert plan.cost == pytest.approx(ref, rel=1e-6)
    # Bounds from the rigid closed form: z turns 3 rad at radius >= 0.9, so its path is
    # at least 0.9 × 3 long (cost >= 0.81 × rigid); the polygon inscribed in the unit
    # circle is feasible and shorter than the arc (cost <= rigid).
    rigid = formqp.closed_form(SHAPE, goal, duration=2.0, steps=24).cost
    assert 0.81 * rigid <= plan.cost <= rigid * (1 + 1e-9)


@settings(max_examples=15, deadline=None)
@given(st.floats(0.2, 2.0), st.floats(-3.0, 3.0), st.floats(-3.0, 3.0), st.floats(-3.0, 3.0),
       st.floats(0.3, 3.0))
def test_similarity_closed_form_property(s: float, angle: float, dx: float, dy: float,
                                         T: float) -> None:
    goal = s * rotate(SHAPE, angle) + [dx, dy]
    plan = formqp.plan(SHAPE, goal, duration=T, steps=6, weights=MASSES,
                       transform="similarity", solver="clarabel")
    assert plan.cost == pytest.approx(closed_form(SHAPE, goal, T, MASSES, "similarity"),
                                      rel=1e-8)


# -- scenario files -------------------------------------------------------------------

GRID = """
name = "grid"
duration = 4.0
steps = 8
shape = [[-1, -1], [1, -1], [1, 1], [-1, 1]]
start_pose = { x = 0.0, y = 0.0, heading_deg = 0.0 }
"""


def _scenario_error(text: str) -> ScenarioError:
    with pytest.raises(ScenarioError) as info:
        parse_scenario(text, source="case.toml")
    return info.value


def test_scenario_transform_and_scale_keys() -> None:
    s = parse_scenario(GRID + 'goal_pose = { x = 5.0, y = 1.0, heading_deg = 120.0, '
                              'scale = 0.6 }\ntransform = "Similarity"\nscale = [0.5, 1]\n')
    assert s.transform == "similarity" and s.scale == (0.5, 1.0)
    corner = 0.6 * rotate(np.array([[1.0, 1.0]]), math.radians(120))[0] + [5.0, 1.0]
    np.testing.assert_allclose(s.goal[2], corner, atol=1e-12)
    r = run_scenario(s)
    assert r.ok and isinstance(r.plan, formqp.recovery.affine.DeformablePlan)
    # Turning 120° while shrinking to 0.6 the straight line of maps dips below 0.5 in
    # |z|, so the lower bound binds and the cost is above the closed form.
    assert r.constraints_bind and r.cost > r.unconstrained_cost
    assert r.plan.min_distance_ratio >= 0.5 - 1e-7
    files = r.files(plot=True)
    assert sorted(files) == ["plan.json", "plan.png", "trajectory.csv"]
    assert files["plan.png"].startswith(b"\x89PNG")
    head, first = files["trajectory.csv"].decode().splitlines()[:2]
    assert head.endswith(",a11,a12,a21,a22")
    assert [float(v) for v in first.split(",")[3:5]] == s.start[0].tolist()
    meta = json.loads(files["plan.json"])
    assert meta["scenario"]["transform"] == "similarity" and meta["scenario"]["scale"] == [0.5, 1]
    assert "min distance" in r.report()


@pytest.mark.parametrize("extra, field, text", [
    ('goal_pose = { x = 1, y = 0, heading_deg = 0 }\ntransform = "conformal"\n', "transform",
     "expected one of 'rigid', 'similarity', 'affine', got 'conformal'"),
    ('goal_pose = { x = 1, y = 0, heading_deg = 0 }\nscale = [0.5, 1]\n', "scale",
     "only applies with transform"),
    ('goal_pose = { x = 1, y = 0, heading_deg = 0, scale = 2 }\n', "goal_pose.scale",
     "only applies with transform"),
    ('goal_pose = { x = 1, y = 0, heading_deg = 0 }\ntransform = "affine"\nscale = 0.5\n',
     "scale", "expected [lo, hi], got float 0.5"),
    ('goal_pose = { x = 1, y = 0, heading_deg = 0 }\ntransform = "affine"\nscale = [2, 3]\n',
     "scale", "the lower bound must be in [0, 1]"),
    ('goal_pose = { x = 1, y = 0, heading_deg = 0, scale = 2 }\ntransform = "similarity"\n'
     'scale = [0.5, 1.5]\n', "goal", "2× the start, above scale's upper bound 1.5"),
    ('goal_pose = { x = 1, y = 0, heading_deg = 0 }\ntransform = "similarity"\n'
     'body = [[-2, -2], [2, -2], [2, 2]]\n', "body", "a carried body cannot follow"),
    ('goal_pose = { x = 1, y = 0, heading_deg = 0 }\ntransform = "similarity"\n'
     'dynamics = "acceleration"\n', "dynamics", "minimum-velocity motions only"),
    ('goal_pose = { x = 1, y = 0, heading_deg = 0 }\ntransform = "similarity"\n'
     '[[constraints]]\ntype = "TurnRate"\nmax_deg_per_s = 10\n', "constraints[0] (TurnRate)",
     "not convex"),
    ('goal_pose = { x = 1, y = 0, heading_deg = 0 }\ntransform = "similarity"\n'
     '[[constraints]]\ntype = "Region"\nvertices = [[-9, -9], [9, -9], [9, 0], [0, 0], '
     '[0, 9], [-9, 9]]\n', "constraints[0] (Region)", "take obstacles and convex regions"),
])
def test_scenario_errors_name_the_field(extra: str, field: str, text: str) -> None:
    err = _scenario_error(GRID + extra)
    assert err.field == field
    assert text in err.reason


# -- obstacles --------------------------------------------------------------------------

SQUARE = np.array([[-0.75, -0.75], [0.75, -0.75], [0.75, 0.75], [-0.75, 0.75]])
GAP = [formqp.Region([[-6, -5], [6, -5], [6, 5], [-6, 5]]),
       formqp.Obstacle([[-6, -0.1], [-0.5, -0.1], [-0.5, 0.1], [-6, 0.1]], clearance=0.05),
       formqp.Obstacle([[0.5, -0.1], [6, -0.1], [6, 0.1], [0.5, 0.1]], clearance=0.05)]


def _gap_plan(**kw):
    return formqp.plan(SQUARE + [0.3, -3], SQUARE + [-0.2, 3], duration=4.0, steps=24,
                       constraints=GAP, transform="similarity", scale=(0.5, 1.0),
                       solver="clarabel", **kw)


def test_square_shrinks_through_a_gap_it_cannot_pass_rigidly() -> None:
    with pytest.raises(InfeasibleError, match="no route"):
        formqp.plan(SQUARE + [0.3, -3], SQUARE + [-0.2, 3], duration=4.0, steps=24,
                    constraints=GAP)
    plan = _gap_plan()
    assert plan.scp is not None and plan.scp.converged
    # Independent dense check: every sampled agent position keeps the clearance.
    t = np.linspace(0.0, plan.duration, 50 * plan.steps + 1)
    pts = shapely.points(plan.at(t).reshape(-1, 2))
    for wall in GAP[1:]:
        gap = shapely.distance(shapely.Polygon(wall.array), pts)
        assert gap.min() >= wall.clearance - 1e-7
    assert _pair_ratio(plan) >= 0.5 - 1e-7
    assert plan.max_violation < 1e-7, plan.violations
    # The gap is 1 m less twice the clearance: the square (1.5 m) must shrink below 0.6.
    assert plan.scale.min() <= 0.9 / 1.5 + 1e-6
    free = closed_form(SQUARE + [0.3, -3], SQUARE + [-0.2, 3], 4.0, np.ones(4), "similarity")
    assert plan.cost > free


@pytest.mark.slow
def test_gap_plan_against_ipopt() -> None:
    from formqp.bench.baselines.deformable_ipopt import solve_deformable_ipopt

    plan = _gap_plan()
    ref = solve_deformable_ipopt(SQUARE + [0.3, -3], SQUARE + [-0.2, 3], duration=4.0,
                                 steps=24, transform="similarity", scale=(0.5, 1.0),
                                 obstacles=GAP[1:], initial=plan.positions)
    assert ref.success
    # IPOPT's slices are free (its problem is larger): at most formqp's cost, and close.
    assert ref.cost <= plan.cost * (1 + 1e-7)
    assert plan.cost <= ref.cost * (1 + 1e-3)


def test_corridor_and_non_convex_region_refused() -> None:
    L = formqp.Region([[-9, -9], [9, -9], [9, 0], [0, 0], [0, 9], [-9, 9]])
    with pytest.raises(FormqpError, match="convex regions"):
        formqp.plan(SQUARE, SQUARE * 0.8 + [-2, 2], transform="similarity", constraints=[L])


def test_affine_rectangle_squeezes_through_a_gap() -> None:
    # A 2 m × 1 m rectangle through a 1.2 m gap, as an affine formation.
    rect = np.array([[-1.0, -0.5], [1.0, -0.5], [1.0, 0.5], [-1.0, 0.5]])
    walls = [formqp.Region([[-6, -5], [6, -5], [6, 5], [-6, 5]]),
             formqp.Obstacle([[-6, -0.1], [-0.6, -0.1], [-0.6, 0.1], [-6, 0.1]]),
             formqp.Obstacle([[0.6, -0.1], [6, -0.1], [6, 0.1], [0.6, 0.1]])]
    goal = rect @ np.diag([1.2, 0.8]).T + [0, 3]
    plan = formqp.plan(rect + [0, -3], goal, duration=4.0, steps=24, constraints=walls,
                       transform="affine", scale=(0.4, 1.5), solver="clarabel")
    t = np.linspace(0.0, plan.duration, 50 * plan.steps + 1)
    pts = shapely.points(plan.at(t).reshape(-1, 2))
    for wall in walls[1:]:
        assert shapely.distance(shapely.Polygon(wall.array), pts).min() >= -1e-9
    # The plan narrows it to the gap's 1.2 m (σ_min 0.6) rather than turning it a
    # quarter turn and back.
    assert plan.singular_values[:, 1].min() <= 0.6 + 1e-6
    assert _pair_ratio(plan) >= 0.4 - 1e-7 and plan.max_violation < 1e-7
    ref = closed_form(rect + [0, -3], goal, 4.0, np.ones(4), "affine")
    assert plan.cost > ref
