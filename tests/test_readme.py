"""Every ```python block of README.md runs on its own, as a reader would paste it.

Each block is written to a file and run by a fresh interpreter (``sys.executable``)
in an empty folder, with this checkout first on ``PYTHONPATH`` and nothing from
the other blocks: a block that leans on names defined in another one fails here.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
# A fence opens at the start of a line with ```python (optionally more words) and
# closes at the next line that is only ```.
_BLOCK = re.compile(r"^```python[^\n]*\n(.*?)^```[ \t]*$", re.MULTILINE | re.DOTALL)
TIMEOUT = 300.0


def python_blocks(text: str) -> list[tuple[int, str]]:
    """``(line number, code)`` of each python block of ``text``."""
    return [(text.count("\n", 0, m.start()) + 1, m.group(1)) for m in _BLOCK.finditer(text)]


BLOCKS = python_blocks(README.read_text("utf-8"))


def test_extractor_finds_blocks() -> None:
    # Without this the parametrised test below could pass on an empty list.
    assert len(BLOCKS) >= 2
    sample = "text\n```python\nx = 1\n```\n```bash\nls\n```\n```python\ny = 2\n```\n"
    assert python_blocks(sample) == [(2, "x = 1\n"), (8, "y = 2\n")]


@pytest.mark.parametrize(("line", "code"), BLOCKS, ids=[f"README.md:{n}" for n, _ in BLOCKS])
def test_readme_block_runs(line: int, code: str, tmp_path: Path) -> None:
    script = tmp_path / f"readme_{line}.py"
    script.write_text(code, "utf-8")
    env = {**os.environ, "MPLBACKEND": "Agg",
           "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    try:
        done = subprocess.run([sys.executable, str(script)], cwd=tmp_path, env=env,
                              capture_output=True, text=True, timeout=TIMEOUT, check=False)
    except subprocess.TimeoutExpired:
        pytest.fail(f"README.md block at line {line} ran over {TIMEOUT:g} s")
    assert done.returncode == 0, (
        f"README.md block at line {line} failed (exit {done.returncode}):\n{done.stderr}")
