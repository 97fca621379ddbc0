"""Every example runs headless as a subprocess with --steps 20 --no-viz."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
SCRIPTS = sorted(p.name for p in EXAMPLES.glob("*.py"))


def test_examples_are_listed_in_the_readme() -> None:
    readme = (EXAMPLES / "README.md").read_text()
    for name in SCRIPTS:
        assert name in readme, f"{name} missing from examples/README.md"


@pytest.mark.parametrize("script", SCRIPTS)
def test_example_runs_headless(script: str, tmp_path: Path) -> None:
    env = dict(os.environ, SDL_VIDEODRIVER="dummy", MPLBACKEND="Agg")
    args = [sys.executable, str(EXAMPLES / script), "--steps", "20", "--no-viz"]
    if script in ("cooperative_carry.py", "redundancy_sweep.py"):
        args += ["--out", str(tmp_path)]
    proc = subprocess.run(args, capture_output=True, text=True, timeout=240, env=env,
                          stdin=subprocess.DEVNULL, cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr
