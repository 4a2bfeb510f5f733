"""The backend registry, solver="auto", and formqp's own residual judgement."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from solved_problems import EXAMPLE_COST, EXAMPLE_GOAL, EXAMPLE_START

import formqp
from formqp import solvers
from formqp.model.problem import reduced_problem
from formqp.qp import residuals
from formqp.qp.assembly import assemble
from formqp.solvers import Status, get_solver, pick

LINEAR = (formqp.TurnRate(0.8), formqp.CentroidBox(upper=(10.0, 0.45), start=0.3, end=0.7))
CONES = (formqp.CentroidSpeed(0.5, end=0.5),)


def _qp(constraints, steps=40):
    formation = formqp.make_formation(EXAMPLE_START, EXAMPLE_GOAL)
    return assemble(reduced_problem(formation, 1.0, steps, 0, constraints))


def test_auto_is_the_default_and_says_which_backend_ran():
    free = formqp.plan(EXAMPLE_START, EXAMPLE_GOAL)
    assert free.cost == pytest.approx(EXAMPLE_COST, rel=1e-6)
    assert free.solution.solver == pick(_qp(()))
    linear = formqp.plan(EXAMPLE_START, EXAMPLE_GOAL, constraints=LINEAR)
    cones = formqp.plan(EXAMPLE_START, EXAMPLE_GOAL, constraints=CONES)
    assert linear.solution.solver == pick(_qp(LINEAR))
    assert cones.solution.solver == pick(_qp(CONES))
    # No cone was turned into a polygon: auto solves the constraint set exactly.
    assert linear.solution.approximation is None and cones.solution.approximation is None
    # The same answers as the backends named directly (the constraints bind).
    for p in (linear, cones):
        assert p.cost > EXAMPLE_COST * 1.001
        named = formqp.plan(EXAMPLE_START, EXAMPLE_GOAL, solver="clarabel",
                            constraints=p.constraints)
        assert p.cost == pytest.approx(named.cost, rel=1e-7)


@pytest.mark.skipif("piqp" not in formqp.available_solvers(), reason="piqp not installed")
def test_auto_picks_piqp_for_linear_rows_and_clarabel_for_cones():
    assert pick(_qp(LINEAR)) == "piqp"
    assert pick(_qp(CONES)) == "clarabel"


def test_auto_decides_from_what_backends_declare(monkeypatch):
    """Declaring cones makes the first backend in speed order the pick for cone QPs."""
    first = solvers.available_solvers()[0]
    module = solvers._load(first)
    assert module is not None
    monkeypatch.setattr(module, "ACCEPTS", frozenset({"matrices", "cones"}))
    assert pick(_qp(CONES)) == first
    # A backend that takes no matrices is never picked.
    monkeypatch.setattr(module, "ACCEPTS", frozenset({"cones"}))
    assert pick(_qp(LINEAR)) != first
    assert solvers.accepts("auto") == frozenset({"matrices", "cones"})


def test_piqp_refuses_nothing_but_says_it_solved_polygons():
    if "piqp" not in formqp.available_solvers():
        pytest.skip("piqp not installed")
    sol = get_solver("piqp")(_qp(CONES))
    assert sol.status is Status.OPTIMAL and sol.approximation is not None
    ref = get_solver("clarabel")(_qp(CONES))
    # The inscribed polygon is an inner approximation: never cheaper than the cones.
    assert ref.objective <= sol.objective <= ref.objective * (1 + 2e-3)


def test_a_speed_limit_is_judged_in_speed_units():
    """A point over a speed limit of 0.5 m/s by 2e-6 m/s fails the 1e-6 check (relative
    to max(1, limit)), though in displacement units (what the cone's row holds:
    speed × h) it is 1/h = 100 times smaller and passed before."""
    qp = _qp(CONES, steps=100)
    sol = get_solver("clarabel")(qp)
    assert sol.status is Status.OPTIMAL
    z = sol.x.copy()
    c = z[qp.index.centroid]
    speed = np.linalg.norm(np.diff(c, axis=0), axis=1) / qp.problem.step
    inside = np.flatnonzero(CONES[0].interval_mask(qp.problem.times))
    k = int(inside[np.argmax(speed[inside])])
    # Stretch interval k's displacement so its speed is 0.5 + 2e-6.
    c[k + 1] += (c[k + 1] - c[k]) * ((0.5 + 2e-6) / speed[k] - 1.0)
    z[qp.index.centroid] = c
    _, cones = residuals.violations(qp, z)
    assert cones.max() / qp.scale < 1e-6  # the old, displacement-unit verdict: passes
    assert residuals.primal_residual(qp, z) == pytest.approx(2e-6, rel=0.01)
    assert residuals.primal_residual(qp, sol.x) < 1e-9


def test_a_default_plan_imports_no_backend_it_does_not_use():
    """auto stops at the first backend that takes the QP: plans whose first pick answers
    never import the cvxpy backend (its import takes longer than many plans)."""
    code = ("import sys, formqp\n"
            "for extra in ([], [formqp.CentroidSpeed(2.0)]):\n"
            "    p = formqp.plan([(0, 0), (0, 1)], [(0.5, 0), (1, 3 ** 0.5 / 2)], 1.0, 50,"
            " constraints=[formqp.TurnRate(2.0), *extra])\n"
            "    assert p.solution.fallback is None and p.solution.ok\n"
            "print(sorted(m for m in ('cvxpy', 'formqp.solvers.cvxpy_backend')"
            " if m in sys.modules))\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True, cwd=Path(__file__).parent.parent)
    assert done.stdout.strip().splitlines()[-1] == "[]", done.stdout
    assert solvers.is_installed("clarabel") and not solvers.is_installed("gurobi")


@pytest.mark.parametrize("solver", [s for s in ("clarabel", "piqp")
                                    if s in formqp.available_solvers()])
def test_interior_point_plans_start_and_end_exactly_where_told(solver):
    """The end poses are data: pinned to the bits after the solve, though an interior
    point meets its equality rows only to its tolerance (Clarabel without iterative
    refinement to about 1e-13), far from the origin too."""
    far = np.array([1234.5, -678.25])
    start, goal = np.asarray(EXAMPLE_START) + far, np.asarray(EXAMPLE_GOAL) + far
    p = formqp.plan(start, goal, 1.0, 40, solver=solver,
                    constraints=(formqp.TurnRate(0.8), *CONES))
    f = formqp.make_formation(start, goal)
    assert p.solution.ok and p.cost > EXAMPLE_COST * 1.001
    assert np.array_equal(p.centroid[0], f.start_centroid) and p.heading[0] == 0.0
    assert np.array_equal(p.centroid[-1], f.goal_centroid)
    assert p.heading[-1] == f.heading_change()


def test_the_primal_residual_is_per_unit_as_defined():
    """Rows of three units: the verdict is the largest violation over its unit, over
    max(1, the largest finite bound of its unit over that unit), written out row by
    row here."""
    qp = _qp((*LINEAR, formqp.CentroidSpeed(0.8), formqp.HeadingRange(-1.0, 2.0)), steps=25)
    rng = np.random.default_rng(3)
    z = get_solver("clarabel")(qp).x + rng.normal(scale=1e-3, size=qp.n)
    rows, cones = residuals.violations(qp, z)
    unit = qp.row_unit if qp.row_unit is not None else np.ones(qp.A.shape[0])
    assert np.unique(unit).size >= 2 and rows.max() > 0.0
    worst = 0.0
    for viol, bound, units in (
            (rows, [max([abs(b) for b in (lo, up) if np.isfinite(b)], default=0.0)
                            for lo, up in zip(qp.l, qp.u, strict=True)], unit),
            (cones, np.maximum(np.abs(qp.eta),
                                        np.abs(qp.g).reshape(-1, 2).max(axis=1)),
             qp.cone_unit if qp.cone_unit is not None else np.ones(qp.n_cones))):
        for u in set(units.tolist()):
            same = [i for i in range(len(units)) if units[i] == u]
            size = max(1.0, max(abs(bound[i]) / u for i in same))
            worst = max(worst, max(viol[i] / u for i in same) / size)
    assert residuals.primal_residual(qp, z) == pytest.approx(worst, rel=1e-12)


@pytest.mark.skipif("SCS" not in __import__("cvxpy").installed_solvers(),
                    reason="SCS not installed")
def test_scs_over_a_speed_limit_is_not_called_optimal():
    with pytest.warns(formqp.InaccurateSolutionWarning):
        p = formqp.plan(EXAMPLE_START, EXAMPLE_GOAL, steps=100, solver="cvxpy",
                        settings={"solver": "SCS"},
                        constraints=[formqp.CentroidSpeed(0.5, end=0.5), formqp.TurnRate(0.8)])
    over = max(p.violations.values())
    assert over > 1e-6 * 0.5  # over the limit by more than the tolerance, in m/s
    assert p.solution.status is Status.INACCURATE


@pytest.mark.parametrize("constraints", [(), LINEAR, CONES])
def test_solution_judges_itself(backend, constraints):
    solver, settings, _ = backend
    sol = get_solver(solver)(_qp(constraints), **(settings or {}))
    assert sol.ok == sol.is_optimal() and sol.ok
    primal = sol.primal_residual()
    assert primal is not None and primal <= solvers.RESIDUAL_TOL
    for value in (sol.dual_residual(), sol.duality_gap()):
        assert value is None or value <= solvers.RESIDUAL_TOL
    # A looser tolerance cannot turn an optimal answer down; a far tighter one can.
    assert sol.is_optimal(1e-3)
    assert not sol.is_optimal(-1.0)


def test_row_multipliers_are_in_the_problems_own_units(backend):
    """The rows' multipliers, turned back from the scaled form a backend solved, make
    the original QP stationary, ``Pz + q + Aᵀy = 0`` (no cones here), and are the
    size of its cost's gradient (the end poses and the turn-rate rows bind): a wrong
    scale would leave a residual of that size."""
    solver, settings, _ = backend
    qp = _qp(LINEAR)
    sol = get_solver(solver)(qp, **(settings or {}))
    y = sol.row_multipliers()
    if y is None:
        # Only a backend without multipliers, or one that solved other unknowns.
        assert sol.multipliers is None or sol.solved is None or sol.solved.n != qp.n
        return
    assert sol.x is not None
    pz = qp.P @ sol.x
    scale = max(1.0, float(np.abs(pz).max()))
    assert np.abs(pz + qp.q + qp.A.T @ y).max() <= 1e-5 * scale
    assert np.abs(y).max() >= 0.1 * scale


def test_multipliers_of_a_perturbed_point_fail():
    """The dual residual is from the solver's multipliers: moving the point off the
    optimum (keeping them) shows up, so the check can fail."""
    qp = _qp(LINEAR)
    sol = get_solver("clarabel")(qp)
    assert sol.solved is not None and sol.multipliers is not None
    z = sol.solved_x.copy()
    z[qp.index.heading[5]] += 1e-2
    assert residuals.dual_residual(sol.solved, z, sol.multipliers) > 1e-4
