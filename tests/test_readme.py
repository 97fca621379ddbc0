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


# ----------------------------------------------------------------------------------------------
# The README's command blocks (```sh / ``` fences and indented blocks whose lines are commands)

COMMAND = re.compile(r"^(qpctrl|make|python) ")


def _command_lines() -> list[str]:
    text = (ROOT / "README.md").read_text()
    lines: list[str] = []
    blocks, fence, body = [], None, []  # fenced blocks, opening and closing fences paired
    for row in text.splitlines():
        if row.startswith("```"):
            if fence is None:
                fence, body = row[3:].strip(), []
            else:
                if fence in ("", "sh"):
                    blocks.append("\n".join(body))
                fence = None
        elif fence is not None:
            body.append(row)
    blocks += [re.sub(r"^    ", "", b, flags=re.M) for b in re.findall(r"\n\n((?:    \S.*\n)+)", text)]
    for block in blocks:  # a command block: every line of it is a command
        rows = [x for x in block.splitlines() if x.strip()]
        if rows and all(COMMAND.match(x) for x in rows):
            lines += rows
    return [x.split("  #")[0].strip() for x in lines]


# Long runs: each is checked to parse and to name a task file that loads, not run here.
LONG = {"run": "a full run (20 s to several minutes); its task file is run by the task tests",
        "slave": "a real-time station over Zenoh (tests/test_two_stations.py runs the pair)",
        "master": "a real-time station over Zenoh (tests/test_two_stations.py runs the pair)",
        "demo": "the full Sec. VI run (make demo)"}


def test_readme_has_command_blocks() -> None:
    cmds = _command_lines()
    assert any(c.startswith("qpctrl tasks") for c in cmds)
    assert sum(c.startswith("qpctrl run ") for c in cmds) >= 8
    assert "make test" in cmds and any("--listen" in c for c in cmds)


@pytest.mark.parametrize("line", _command_lines())
def test_readme_command(line: str, capsys) -> None:
    """Every command of the README's command blocks: ``qpctrl tasks`` and the like run; a long
    run parses with the real argument parser and its task file loads (its run is skipped, with
    the reason); ``make`` names a Makefile target."""
    import shlex

    argv = shlex.split(line)
    if argv[0] == "make":
        targets = re.findall(r"^([a-z][a-z-]*):", (ROOT / "Makefile").read_text(), flags=re.M)
        assert argv[1] in targets, (argv, targets)
        pytest.skip(f"`{line}` builds a second virtual environment (the Makefile's); not run in tests")
    if argv[0] == "python":
        assert (ROOT / argv[1]).is_file(), argv[1]
        pytest.skip(f"`{line}`: a documentation script (its file exists)")
    from qpctrl.cli import _parser, main

    args = _parser().parse_args(argv[1:])
    if args.command in LONG:
        if getattr(args, "taskfile", None):
            from qpctrl.io.taskfile import load_task
            from qpctrl.teleop.scenario import is_teleop_task, load_teleop_task

            path = str(ROOT / args.taskfile)
            task = load_teleop_task(path) if is_teleop_task(path) else load_task(path)
            assert task.name
        pytest.skip(f"`{line}`: {LONG[args.command]}")
    assert main(argv[1:]) == 0
    out = capsys.readouterr().out
    if args.command == "tasks":  # every shipped file, with its description
        shipped = sorted(p.relative_to(ROOT / "tasks").as_posix() for p in (ROOT / "tasks").rglob("*.toml"))
        rows = out.strip().splitlines()[1:]
        assert [r.split()[0] for r in rows] == shipped
        assert all(len(r.split(None, 1)) == 2 and r.split(None, 1)[1].strip() for r in rows), rows
