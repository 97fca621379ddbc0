"""Every ```python block of README.md runs on its own, as written, in a fresh interpreter."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BLOCK = re.compile(r"^```python\n(.*?)^```", flags=re.MULTILINE | re.DOTALL)


def _blocks() -> list[str]:
    return BLOCK.findall((ROOT / "README.md").read_text())


def test_readme_has_python_blocks() -> None:
    """The extraction finds the library and controller examples (so the test below tests them)."""
    blocks = _blocks()
    assert len(blocks) >= 3
    assert any("load_robot" in b for b in blocks)
    assert any("Mode.REDUNDANCY" in b for b in blocks)


@pytest.mark.parametrize("index", range(len(_blocks())))
def test_readme_block_runs(index: int, tmp_path: Path) -> None:
    code = _blocks()[index]
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True,
                          timeout=300, env={**os.environ, "PYTHONPATH": str(ROOT)})
    first = code.strip().splitlines()[0]
    assert proc.returncode == 0, f"README block {index} ({first!r}) failed:\n{proc.stderr[-3000:]}"
