"""Installed versions of packages, for reports, run records and ``formqp solvers``."""

from __future__ import annotations

import functools
from importlib import metadata

__all__ = ["package_version"]


@functools.cache
def package_version(name: str) -> str | None:
    """The installed version of the distribution ``name``, or None when it is not
    installed. Reading package metadata takes about a millisecond: once per process."""
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None
