"""The core's shortcuts give what the plain computations give (issue 22, the core's speed)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.sparse as sp

import formqp
from formqp.qp.rows import copy_replace, matvec, rmatvec, with_data


def _random_csc(rng: np.random.Generator, m: int, n: int) -> sp.csc_matrix:
    return sp.random(m, n, density=0.2, random_state=np.random.RandomState(int(rng.integers(1e6))),
                     format="csc")


@pytest.mark.parametrize("shape", [(7, 5), (1, 9), (30, 12), (0, 4), (4, 0)])
def test_products_through_the_pattern_are_scipys(shape):
    rng = np.random.default_rng(1)
    M = _random_csc(rng, *shape)
    z, y = rng.normal(size=shape[1]), rng.normal(size=shape[0])
    np.testing.assert_allclose(matvec(M, z), M.toarray() @ z, atol=1e-13)
    np.testing.assert_allclose(rmatvec(M, y), M.toarray().T @ y, atol=1e-13)
    # A copy with new values shares the pattern (and what is kept of it) but not the values.
    N = with_data(M, rng.normal(size=M.nnz))
    np.testing.assert_allclose(rmatvec(N, y), N.toarray().T @ y, atol=1e-13)
    np.testing.assert_allclose(matvec(N, z), N.toarray() @ z, atol=1e-13)
    np.testing.assert_allclose(matvec(M, z), M.toarray() @ z, atol=1e-13)


def test_a_copy_with_new_values_is_a_whole_scipy_matrix():
    rng = np.random.default_rng(2)
    M = _random_csc(rng, 9, 6)
    N = with_data(M, 2.0 * M.data)
    assert isinstance(N, sp.csc_matrix) and N.has_sorted_indices
    np.testing.assert_array_equal((N - 2.0 * M).toarray(), 0.0)
    np.testing.assert_array_equal(N.T.toarray(), 2.0 * M.toarray().T)
    with pytest.raises(ValueError, match="values for"):
        with_data(M, np.zeros(M.nnz + 1))


def test_copy_replace_is_dataclasses_replace_without_the_caches():
    p = formqp.plan(np.array([[0.0, 0.0], [1.0, 0.0], [0.5, 0.8]]),
                    np.array([[2.0, 0.0], [3.0, 0.0], [2.5, 0.8]]), steps=10)
    sol = p.solution
    a = copy_replace(sol, objective=1.5)
    b = dataclasses.replace(sol, objective=1.5)
    for f in dataclasses.fields(sol):
        assert getattr(a, f.name) is getattr(b, f.name) or getattr(a, f.name) == getattr(
            b, f.name), f.name
    qp = sol.qp
    _ = qp.scale  # a cached property
    new = copy_replace(qp, l=qp.l - 1.0)
    assert "scale" not in new.__dict__
    with pytest.raises(TypeError, match="no field"):
        copy_replace(qp, nonsense=1)


def test_a_replanner_tick_builds_no_transpose(monkeypatch):
    """The residual checks read A, G, H through their patterns: no transposed matrix is
    built per tick (the checks themselves still run: a broken answer is refused)."""
    shape = np.array([[0.0, 0.0], [0.8, 0.0], [0.8, 0.5], [0.0, 0.5]])
    rp = formqp.Replanner(shape, duration=2.0, steps=30, solver="clarabel",
                          constraints=[formqp.CentroidSpeed(5.0), formqp.TurnRate(0.8)])
    rp.plan(shape, shape + 1.0)
    built = []
    transpose = sp.csc_matrix.transpose
    monkeypatch.setattr(sp.csc_matrix, "transpose",
                        lambda self, *a, **k: built.append(1) or transpose(self, *a, **k))
    p = rp.plan(shape, shape + [1.5, 0.5])
    assert built == []
    assert p.solution.is_optimal()
    # The same checks refuse a point moved off the answer.
    broken = copy_replace(p.solution, x=p.solution.x + 1e-3)
    assert not broken.is_optimal()


def test_the_kept_pattern_follows_a_matrix_whose_pattern_changes():
    from formqp.qp.rows import row_counts

    M = sp.csc_matrix(np.array([[1.0, 0.0, 2.0], [0.0, 3.0, 4.0]]))
    z = np.array([1.0, 2.0, 3.0])
    assert matvec(M, z).tolist() == [7.0, 18.0]
    assert row_counts(M).tolist() == [2, 2]
    M.data[2] = 0.0  # the 2 of row 0 ... now an explicit zero, then dropped
    M.eliminate_zeros()
    np.testing.assert_allclose(matvec(M, z), M.toarray() @ z)
    np.testing.assert_allclose(rmatvec(M, np.ones(2)), M.toarray().sum(axis=0))
    assert row_counts(M).tolist() == (M.toarray() != 0).sum(axis=1).tolist()


def test_the_upper_triangle_kept_with_a_pattern_is_the_triangle_of_the_values():
    from formqp.qp.assembly import upper_triangle

    rng = np.random.default_rng(5)
    A = _random_csc(rng, 8, 8)
    M = sp.csc_matrix(A + A.T)
    M.sort_indices()
    first = upper_triangle(M)
    np.testing.assert_array_equal(first.toarray(), np.triu(M.toarray()))
    N = with_data(M, rng.normal(size=M.nnz))  # same pattern, new values
    np.testing.assert_array_equal(upper_triangle(N).toarray(), np.triu(N.toarray()))
    np.testing.assert_array_equal(first.toarray(), np.triu(M.toarray()))  # unchanged
