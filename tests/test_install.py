"""formqp as a user gets it from ``pip install .``: not editable, run from another folder."""

from __future__ import annotations

import csv
import importlib.util
import os
import shutil
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import pytest

from formqp.bench.cases import generated_cases, library_cases
from formqp.bench.obstacle_compare import obstacle_scenarios
from formqp.io.discovery import SHIPPED_FOLDER

ROOT = Path(__file__).resolve().parents[1]


def _run(args: list[str], cwd: Path, env: dict[str, str], timeout: float
         ) -> subprocess.CompletedProcess[str]:
    res = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True,
                         timeout=timeout)
    assert res.returncode == 0, f"{' '.join(args)}:\n{res.stdout}\n{res.stderr}"
    return res


def _builds_offline() -> bool:
    """Whether the setuptools here can build a wheel without fetching anything: it has
    bdist_wheel itself (70.1 on) or the wheel package is installed."""
    version = tuple(int(p) for p in metadata.version("setuptools").split(".")[:2] if p.isdigit())
    return version >= (70, 1) or importlib.util.find_spec("wheel") is not None


def _site_dirs() -> list[str]:
    """This interpreter's package folders: its own site-packages in a venv, the system ones
    otherwise (and the user's, when enabled). Not the source tree, which would hide the
    installed copy."""
    return [p for p in sys.path if p and Path(p).name in ("site-packages", "dist-packages")]


def _see_these_packages(python: Path, cwd: Path, env: dict[str, str]) -> None:
    """Give the new venv this interpreter's dependencies. ``--system-site-packages`` would
    not: run from a venv, it means the *base* interpreter's packages, which need not hold
    any of them. A ``.pth`` of bare paths adds the folders without running their own
    ``.pth`` files, so an editable install of this tree stays out of the venv."""
    purelib = _run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                   cwd, env, 60).stdout.strip()
    Path(purelib, "_parent_site.pth").write_text("\n".join(_site_dirs()) + "\n")


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, str]]:
    """A venv with formqp installed from a copy of this tree, not editable; its
    dependencies come from this interpreter's site-packages, whether that interpreter is a
    venv's or the system's."""
    tmp = tmp_path_factory.mktemp("install")
    # A copy, so that the build leaves no build/ or egg-info in the source tree.
    src = tmp / "src"
    src.mkdir()
    for name in ("formqp", "scenarios"):
        shutil.copytree(ROOT / name, src / name,
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, src / name)
    venv = tmp / "venv"
    # The tree on PYTHONPATH would hide the installed copy.
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    env.update(PIP_DISABLE_PIP_VERSION_CHECK="1", PIP_NO_INPUT="1")
    # Without its own pip: this interpreter's pip and setuptools install into the venv.
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], tmp, env, 120)
    python = venv / ("Scripts" if os.name == "nt" else "bin") / "python"
    _see_these_packages(python, tmp, env)
    pip = [str(python), "-m", "pip", "install", "--no-deps", "--force-reinstall"]
    if _builds_offline():
        pip.append("--no-build-isolation")
    _run([*pip, str(src)], tmp, env, 600)
    return venv, env


@pytest.mark.slow
def test_compare_after_a_plain_install_runs_the_shipped_scenarios(installed, tmp_path):
    venv, env = installed
    bindir = venv / ("Scripts" if os.name == "nt" else "bin")
    where = _run([str(bindir / "python"), "-c", "import formqp; print(formqp.__file__)"],
                 tmp_path, env, 60).stdout.strip()
    assert Path(where).is_relative_to(venv), where  # the installed copy, not this tree
    shipped = venv / SHIPPED_FOLDER
    assert sorted(p.name for p in shipped.glob("*.toml")) == sorted(
        p.name for p in (ROOT / "scenarios").glob("*.toml"))

    out = tmp_path / "out"
    res = _run([str(bindir / "formqp"), "compare", "--quick", "--solvers", "clarabel",
                "--out", str(out)], tmp_path, env, 600)
    assert "warning" not in res.stderr.lower(), res.stderr
    with (out / "results.csv").open() as fh:
        ran = {r["scenario"] for r in csv.DictReader(fh)}
    library, _, broken = library_cases([ROOT / "scenarios"])
    assert not broken
    expected = {c.name for c in library} | {c.name for c in generated_cases(quick=True)}
    assert ran == expected
    assert len(library) >= 8  # the shipped QP scenarios, not the generated cases alone
    with (out / "obstacles.csv").open() as fh:
        planned = {r["scenario"] for r in csv.DictReader(fh)}
    assert planned == {s.name for s in obstacle_scenarios([ROOT / "scenarios"])}
    assert planned
    md = (out / "report.md").read_text()
    assert f"| Scenario files | {shipped} |" in md
    assert "**Warning:**" not in md
