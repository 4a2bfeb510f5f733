"""Shared fixtures (the installed backends) and the markers of the slow tests.

Solved problems and tolerances live in :mod:`solved_problems`; test modules import
them from there.
"""

from __future__ import annotations

import os

import pytest
from hypothesis import settings
from solved_problems import BACKENDS, installed_backends

# The property tests draw the same examples on every run (seeded by each test), so that
# a clean clone's run is repeatable; HYPOTHESIS_PROFILE=explore draws new ones.
settings.register_profile("repeatable", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "repeatable"))

#: Markers of tests that leave the process or the interpreter; each makes a test slow,
#: so that ``python -m pytest -m "not slow"`` runs the fast suite alone.
SLOW_KINDS = ("subprocess", "venv", "dask", "readme")
#: Whole modules of one kind.
MODULE_KINDS = {"test_install.py": "venv", "test_readme.py": "readme"}


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        kind = MODULE_KINDS.get(item.path.name)
        if kind is not None:
            item.add_marker(kind)
        if any(item.get_closest_marker(k) for k in SLOW_KINDS):
            item.add_marker("slow")


@pytest.fixture(params=installed_backends())
def backend(request: pytest.FixtureRequest) -> tuple[str, dict | None, float]:
    """Each installed backend: ``(solver, settings, rtol)``."""
    return BACKENDS[request.param]
