"""The README and docs/ say what the code does.

Every ```python block of README.md and of docs/*.md runs on its own, as a reader
would paste it: each block is written to a file and run by a fresh interpreter
(``sys.executable``) in an empty folder, with this checkout first on ``PYTHONPATH``
and nothing from the other blocks, so a block that leans on names defined in
another one fails here.

The README's API table is checked against the real signatures: every call written
in it (``plan(start, goal, duration=1.0, ...)``) must list the function's parameters
in order, of the same kind, with the same defaults; every attribute it names must
exist; every public function has a row. The constraint table names every public
constraint class with its leading parameters.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import math
import os
import re
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

import formqp

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = sorted((ROOT / "docs").glob("*.md"))
# A fence opens at the start of a line with ```python (optionally more words) and
# closes at the next line that is only ```.
_BLOCK = re.compile(r"^```python[^\n]*\n(.*?)^```[ \t]*$", re.MULTILINE | re.DOTALL)
TIMEOUT = 300.0


def python_blocks(text: str) -> list[tuple[int, str]]:
    """``(line number, code)`` of each python block of ``text``."""
    return [(text.count("\n", 0, m.start()) + 1, m.group(1)) for m in _BLOCK.finditer(text)]


BLOCKS = [(path.relative_to(ROOT).as_posix(), line, code)
          for path in (README, *DOCS)
          for line, code in python_blocks(path.read_text("utf-8"))]


def test_extractor_finds_blocks() -> None:
    # Without this the parametrised test below could pass on an empty list.
    assert sum(name == "README.md" for name, _, _ in BLOCKS) >= 2
    assert any(name.startswith("docs/") for name, _, _ in BLOCKS)
    sample = "text\n```python\nx = 1\n```\n```bash\nls\n```\n```python\ny = 2\n```\n"
    assert python_blocks(sample) == [(2, "x = 1\n"), (8, "y = 2\n")]


def _slug(heading: str) -> str:
    """The anchor GitHub gives a heading."""
    kept = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return kept.replace(" ", "-")


def test_readme_links_to_docs_that_exist() -> None:
    text = README.read_text("utf-8")
    links = set(re.findall(r"\]\((docs/[^)#]+)", text))
    assert links, "the README links to no page of docs/"
    for page in DOCS:
        assert f"docs/{page.name}" in links, f"README.md does not link to docs/{page.name}"


@pytest.mark.parametrize("page", [README, *DOCS], ids=lambda p: p.name)
def test_relative_links_resolve(page: Path) -> None:
    text = page.read_text("utf-8")
    for target in re.findall(r"\]\(([^)\s]+)\)", text):
        if re.match(r"[a-z]+:", target):
            continue
        file, _, anchor = target.partition("#")
        path = (page.parent / file) if file else page
        assert path.is_file(), f"{page.name} links to {target}: no such file"
        if anchor:
            headings = re.findall(r"^#+ (.*)$", path.read_text("utf-8"), re.MULTILINE)
            assert anchor in {_slug(h) for h in headings}, (
                f"{page.name} links to {target}: no such heading in {path.name}")


@pytest.mark.parametrize(("name", "line", "code"), BLOCKS,
                         ids=[f"{name}:{line}" for name, line, _ in BLOCKS])
def test_block_runs(name: str, line: int, code: str, tmp_path: Path) -> None:
    script = tmp_path / f"block_{line}.py"
    script.write_text(code, "utf-8")
    env = {**os.environ, "MPLBACKEND": "Agg",
           "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    try:
        done = subprocess.run([sys.executable, str(script)], cwd=tmp_path, env=env,
                              capture_output=True, text=True, timeout=TIMEOUT, check=False)
    except subprocess.TimeoutExpired:
        pytest.fail(f"{name} block at line {line} ran over {TIMEOUT:g} s")
    assert done.returncode == 0, (
        f"{name} block at line {line} failed (exit {done.returncode}):\n{done.stderr}")
    # A block prints what it shows; a bare expression would show nothing when run.
    assert done.stdout.strip(), f"{name} block at line {line} prints nothing"
    bare = [node.lineno for node in ast.parse(code).body
            if isinstance(node, ast.Expr) and not isinstance(node.value, ast.Call | ast.Constant)]
    assert not bare, f"{name} block at line {line}: bare expressions (REPL style) on {bare}"


# The API table --------------------------------------------------------------------

_CALL = re.compile(r"^([A-Za-z_][\w.]*)\((.*)\)$", re.DOTALL)
_MISSING = object()


def section(text: str, title: str) -> str:
    """The text of the ``## title`` section of ``text``."""
    match = re.search(rf"^## {re.escape(title)}\n(.*?)(?=^## |\Z)", text, re.MULTILINE | re.DOTALL)
    assert match, f"README.md has no '## {title}' section"
    return match.group(1)


def table_rows(text: str) -> list[tuple[str, str]]:
    """``(first cell, rest)`` of each body row of the markdown tables in ``text``
    (not the header rows, which a separator row follows)."""
    lines = text.splitlines()
    rows = []
    for i, line in enumerate(lines):
        following = lines[i + 1] if i + 1 < len(lines) else ""
        if (not line.startswith("|") or _is_separator(line)
                or (following.startswith("|") and _is_separator(following))):
            continue
        first, _, rest = line.strip("|").partition(" | ")
        rows.append((first.strip(), rest))
    return rows


def _is_separator(line: str) -> bool:
    return set(line.strip()) <= set("|-: ")


def written_parameters(args: str) -> list[tuple[str, str, Any]]:
    """``(name, kind, default)`` of an argument list as written, e.g. ``a, b=1, *, c=()``;
    ``kind`` is ``"positional"`` or ``"keyword"``, a missing default is ``_MISSING``."""
    tree = ast.parse(f"def f({args}): pass").body[0]
    assert isinstance(tree, ast.FunctionDef)
    a = tree.args
    plain = a.posonlyargs + a.args
    defaults: list[Any] = [_MISSING] * (len(plain) - len(a.defaults)) + [
        ast.literal_eval(d) for d in a.defaults]
    out = [(p.arg, "positional", d) for p, d in zip(plain, defaults, strict=True)]
    out += [(p.arg, "keyword", _MISSING if d is None else ast.literal_eval(d))
            for p, d in zip(a.kwonlyargs, a.kw_defaults, strict=True)]
    out += [(p.arg, kind, _MISSING) for p, kind in ((a.vararg, "*"), (a.kwarg, "**")) if p]
    return out


def real_parameters(func: Callable[..., Any]) -> list[tuple[str, str, Any]]:
    out = []
    for p in inspect.signature(func).parameters.values():
        if p.name == "self":
            continue
        kind = {p.KEYWORD_ONLY: "keyword", p.VAR_POSITIONAL: "*",
                p.VAR_KEYWORD: "**"}.get(p.kind, "positional")
        out.append((p.name, kind, _MISSING if p.default is p.empty else p.default))
    return out


def _same(written: Any, real: Any) -> bool:
    if isinstance(real, float) and math.isnan(real):
        return isinstance(written, float) and math.isnan(written)
    return type(written) is type(real) and bool(written == real)


def signature_errors(call: str, func: Callable[..., Any], *, prefix: bool = False) -> list[str]:
    """What ``call`` (``name(args)`` as written) gets wrong about ``func``'s signature;
    with ``prefix``, the written parameters need only be its leading ones."""
    match = _CALL.match(call)
    assert match, f"not a call: {call!r}"
    written, real = written_parameters(match.group(2)), real_parameters(func)
    if prefix:
        real = real[:len(written)]
    errors = []
    if [w[:2] for w in written] != [r[:2] for r in real]:
        errors.append(f"{call}: parameters {[w[:2] for w in written]} but the code has "
                      f"{[r[:2] for r in real]}")
        return errors
    for (name, _, w), (_, _, r) in zip(written, real, strict=True):
        if w is _MISSING and r is not _MISSING and not prefix:
            errors.append(f"{call}: {name} has the default {r!r}, not written")
        elif w is not _MISSING and not _same(w, r):
            errors.append(f"{call}: {name}={w!r} but the default is {r!r}")
    return errors


def _resolve(dotted: str) -> Any:
    obj: Any = formqp
    for part in dotted.split("."):
        obj = getattr(obj, part, _MISSING)
        if obj is _MISSING:
            return _MISSING
    return obj


def _has_attribute(cls: type, name: str) -> bool:
    if dataclasses.is_dataclass(cls) and name in {f.name for f in dataclasses.fields(cls)}:
        return True
    return hasattr(cls, name)


def api_table_errors(text: str) -> list[str]:
    """Every disagreement between the API table in ``text`` and the code."""
    errors = []
    rows = table_rows(section(text, "API"))
    if not rows:
        return ["the API section has no table"]
    named = set()
    for first, rest in rows:
        head = first.strip("`")
        match = _CALL.match(head)
        name = match.group(1) if match else head
        obj = _resolve(name)
        if obj is _MISSING:
            errors.append(f"{name}: not in formqp")
            continue
        named.add(name)
        if match:
            errors += signature_errors(head, obj)
        # Calls of the form Owner.method(...) in the description: the real method.
        for call in re.findall(r"`([A-Z]\w*\.\w+\([^`]*\))`", rest):
            method = _resolve(call.partition("(")[0])
            errors += ([f"{call}: not in formqp"] if method is _MISSING
                       else signature_errors(call, method))
        if inspect.isclass(obj) and not match:
            # A class row lists attributes: `name`, `name (shape)` or `name(args)`.
            for token in re.findall(r"`([a-z_]\w*)([^`]*)`", rest):
                attr, tail = token
                if not _has_attribute(obj, attr):
                    errors.append(f"{name}.{attr}: no such attribute")
                elif tail.startswith("("):
                    errors += signature_errors(attr + tail, getattr(obj, attr), prefix=True)
    functions = {n for n in formqp.__all__ if inspect.isfunction(getattr(formqp, n))}
    errors += [f"{n}: a public function without a row" for n in sorted(functions - named)]
    return errors


def test_api_table_matches_the_signatures() -> None:
    errors = api_table_errors(README.read_text("utf-8"))
    assert not errors, "README.md's API table:\n" + "\n".join(errors)


def test_api_check_catches_wrong_tables() -> None:
    # The check has to be able to fail: a wrong default, a missing parameter, a
    # missing attribute and a missing function are each caught.
    good = section(README.read_text("utf-8"), "API")
    assert 'mode="global"' in good
    cases = [good.replace('mode="global"', 'mode="exact"', 1),
             good.replace(', dynamics="velocity", start_velocity=None, goal_velocity=None', "", 1),
             good.replace("`velocity_at(t)`", "`velocity_of(t)`", 1),
             good.replace("`available_solvers()`", "`availabl_solvers()`", 1)]
    for bad in cases:
        assert bad != good
        assert api_table_errors(f"## API\n{bad}"), bad[:200]
    assert signature_errors("f(a, b=2)", lambda a, b=3: None)
    assert not signature_errors("f(a, b=3)", lambda a, b=3: None)
    assert signature_errors("f(a, *, b=3)", lambda a, b=3: None)


def test_constraint_table_names_every_constraint() -> None:
    rows = table_rows(section(README.read_text("utf-8"), "Constraints"))
    calls = [c for first, _ in rows for c in re.findall(r"`([^`]+)`", first)]
    documented = set()
    errors = []
    for call in calls:
        match = _CALL.match(call)
        name = match.group(1) if match else call
        cls = _resolve(name)
        if cls is _MISSING:
            errors.append(f"{name}: not in formqp")
            continue
        documented.add(name)
        if match:
            errors += signature_errors(call, cls, prefix=True)
    public = {n for n in formqp.__all__ if inspect.isclass(getattr(formqp, n))
              and issubclass(getattr(formqp, n), formqp.Constraint)
              and getattr(formqp, n) is not formqp.Constraint}
    errors += [f"{n}: a constraint class without a row" for n in sorted(public - documented)]
    assert not errors, "README.md's constraint table:\n" + "\n".join(errors)


# Scenario files as the docs write them -----------------------------------------

_TOML = re.compile(r"^```toml[^\n]*\n(.*?)^```[ \t]*$", re.MULTILINE | re.DOTALL)
TOML_BLOCKS = [(path.relative_to(ROOT).as_posix(), text.count("\n", 0, m.start()) + 1,
                m.group(1))
               for path in (README, *DOCS)
               for text in [path.read_text("utf-8")]
               for m in _TOML.finditer(text)]


def test_toml_blocks_found() -> None:
    assert any(name == "README.md" for name, _, _ in TOML_BLOCKS)


@pytest.mark.parametrize(("name", "line", "text"), TOML_BLOCKS,
                         ids=[f"{name}:{line}" for name, line, _ in TOML_BLOCKS])
def test_toml_block_is_a_scenario_that_meets_its_expect(name: str, line: int, text: str,
                                                        tmp_path: Path) -> None:
    path = tmp_path / "scenario.toml"
    path.write_text(text, "utf-8")
    result = formqp.run_scenario(formqp.load_scenario(path))
    assert result.ok, f"{name} block at line {line}:\n{result.report()}"
