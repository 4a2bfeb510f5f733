"""Plans made in threads at once (as Dask's threaded workers make them) are the plans
made one after the other: the assembly and stacking pattern caches are shared."""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

import formqp
from formqp.qp.assembly import STACK_PLANS
from formqp.qp.rows import PATTERNS, PatternCache

TRIANGLE = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.5, 0.8, 0.3]])


def _jobs() -> list[dict]:
    """More layouts than the caches hold (64 each), so that threads evict each other's
    patterns while they use them: several K, windows, kinds of plan and backends."""
    jobs = []
    for k, steps in enumerate(range(6, 46)):
        dim = 3 if k % 3 == 2 else 2
        start = TRIANGLE[:, :dim]
        goal = start + np.array([4.0, 1.0, 0.5])[:dim]
        end = 0.3 + 0.2 * (k % 2) + 0.5 / steps
        box = formqp.CentroidBox(lower=(-10.0,) * dim, upper=(1.5, *(10.0,) * (dim - 1)),
                                 end=end)
        cons = [box, formqp.TurnRate(max=2.0, start=0.1)]
        if k % 4 == 1:
            cons.append(formqp.AgentSpeed(max=6.0, end=end))
        jobs.append(dict(start=start, goal=goal, duration=1.0, steps=steps, constraints=cons,
                         solver=("piqp", "clarabel", "osqp")[k % 3],
                         dynamics="acceleration" if k % 5 == 3 else "velocity"))
    return jobs


def _plan(job: dict) -> np.ndarray:
    plan = formqp.plan(**job)
    assert plan.solution.status is formqp.Status.OPTIMAL
    return np.concatenate([plan.centroid.ravel(), plan.heading, [plan.cost]])


def test_concurrent_plans_equal_serial_ones() -> None:
    jobs = [j for j in _jobs() if j["solver"] in formqp.available_solvers()]
    PATTERNS.clear()
    STACK_PLANS.clear()
    serial = [_plan(j) for j in jobs]
    for _ in range(2):
        PATTERNS.clear()
        STACK_PLANS.clear()
        with ThreadPoolExecutor(max_workers=6) as pool:
            threaded = list(pool.map(_plan, jobs * 2))
        for got, want in zip(threaded, serial * 2, strict=True):
            np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)
    assert len(PATTERNS) <= PATTERNS.size and len(STACK_PLANS) <= STACK_PLANS.size


def test_the_cache_builds_once_per_key_and_evicts_the_oldest() -> None:
    cache: PatternCache[int] = PatternCache(3)
    calls: list[int] = []
    barrier = threading.Barrier(8)

    def get(key: int) -> int:
        barrier.wait()
        return cache.get(key, lambda: calls.append(key) or key * 10)

    with ThreadPoolExecutor(max_workers=8) as pool:
        assert list(pool.map(get, [1] * 8)) == [10] * 8
    assert 1 <= len(calls) <= 8  # built outside the lock: at most once per thread
    for key in (2, 3, 4):
        cache.get(key, lambda k=key: k * 10)
    assert len(cache) == 3
    assert cache.get(1, lambda: -1) == -1  # 1 was the oldest: evicted
    with pytest.raises(ZeroDivisionError):
        cache.get(5, lambda: 1 // 0)  # a failed build stores nothing
    assert len(cache) == 3
