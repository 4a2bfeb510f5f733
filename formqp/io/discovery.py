"""Where scenario files are: the files under some paths, and the shipped library.

One discovery for every caller (``formqp batch``, ``formqp compare`` and the
obstacle comparison), so that the same paths always mean the same files.
"""

from __future__ import annotations

import os
import sysconfig
from collections.abc import Iterable
from pathlib import Path

from ..errors import ScenarioPathError

__all__ = ["SHIPPED_FOLDER", "scenario_files", "shipped_scenarios"]

#: Where a non-editable install puts the shipped scenarios, under the install's data
#: folder (``[tool.setuptools.data-files]`` in pyproject.toml).
SHIPPED_FOLDER = Path("share", "formqp", "scenarios")

# The source tree: formqp/io/discovery.py -> the folder that holds pyproject.toml.
_SOURCE_ROOT = Path(__file__).resolve().parents[2]


def scenario_files(paths: Iterable[str | Path]) -> list[Path]:
    """Scenario files under ``paths``: files as given, folders searched for ``*.toml``
    (recursively, in sorted order); each file once, in the order found.

    Raises
    ------
    ScenarioPathError
        A path does not exist, or no scenario file was found under any of them.
    """
    given = [Path(p) for p in paths]
    found: dict[Path, Path] = {}
    for p in given:
        if p.is_dir():
            items = sorted(q for q in p.rglob("*.toml") if q.is_file())
        elif p.is_file():
            items = [p]
        else:
            raise ScenarioPathError(f"{p}: no such file or folder")
        for q in items:
            found.setdefault(q.resolve(), q)
    if not found:
        raise ScenarioPathError(
            f"no scenario files (*.toml) under {', '.join(map(str, given)) or 'no path'}")
    return list(found.values())


def shipped_scenarios() -> Path | None:
    """The folder of the scenarios shipped with formqp, or None if it is not found.

    Run from a source tree (an editable install, or ``PYTHONPATH``), that is the
    tree's own ``scenarios/``; after ``pip install .`` it is the copy the install
    put under its data folder (``<prefix>/share/formqp/scenarios``, a user install's
    too). A ``scenarios`` folder that merely sits next to the installed package is
    not taken: it may belong to anything else installed there.
    """
    candidates = []
    if (_SOURCE_ROOT / "pyproject.toml").is_file():
        candidates.append(_SOURCE_ROOT / "scenarios")
    schemes = [sysconfig.get_default_scheme(), f"{os.name}_user"]
    for scheme in schemes:
        try:
            data = sysconfig.get_path("data", scheme)
        except KeyError:
            continue
        candidates.append(Path(data) / SHIPPED_FOLDER)
    for folder in candidates:
        if folder.is_dir() and any(folder.glob("*.toml")):
            return folder
    return None
