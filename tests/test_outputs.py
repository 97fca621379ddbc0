"""The one output writer (qpctrl.io.outputs): atomic files, log.npz and summary.json first, and a
failed output named in the result, never raised and never costing the others."""

from __future__ import annotations

import errno
import json
import logging
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from qpctrl.io.outputs import Output, json_output, npz_output, write_outputs, write_run_outputs

ROOT = Path(__file__).resolve().parents[1]


def _text(name: str, text: str) -> Output:
    def write(folder: Path) -> Path:
        (folder / name).write_text(text)
        return folder / name

    return Output(name, write)


def _disk_full(name: str) -> Output:
    """Writes half its file, then the disk is full (ENOSPC), as a real write would fail."""
    def write(folder: Path) -> Path:
        with open(folder / name, "w") as f:
            f.write("half a ")
            f.flush()
            raise OSError(errno.ENOSPC, "No space left on device", str(folder / name))

    return Output(name, write)


def test_a_failed_output_is_named_and_the_others_are_written(tmp_path, caplog):
    (tmp_path / "b.txt").write_text("the previous run's b")

    def no_extra(folder: Path) -> Path:
        raise ImportError("needs the viz extra: pip install 'qpctrl[viz]'")

    with caplog.at_level(logging.INFO, logger="qpctrl"):
        result = write_outputs(tmp_path, [_text("a.txt", "a"), _disk_full("b.txt"),
                                          Output("c.html", no_extra), _text("d.txt", "d")])
    assert [p.name for p in result.written] == ["a.txt", "d.txt"]
    assert set(result.failed) == {"b.txt", "c.html"}
    assert "No space left on device" in result.failed["b.txt"] and "OSError" in result.failed["b.txt"]
    assert "viz extra" in result.failed["c.html"]
    # atomic: the failed rewrite left the previous file whole, and no half file or staging folder
    assert (tmp_path / "b.txt").read_text() == "the previous run's b"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt", "b.txt", "d.txt"]
    assert "b.txt not written" in caplog.text and "c.html not written" in caplog.text


def test_an_output_cannot_write_outside_its_staging_folder(tmp_path):
    def stray(folder: Path) -> Path:
        (tmp_path / "x.txt").write_text("x")
        return tmp_path / "x.txt"

    result = write_outputs(tmp_path / "out", [Output("x.txt", stray)])
    assert "outside its staging folder" in result.failed["x.txt"]


def test_log_and_summary_first_and_the_summary_names_the_outputs(tmp_path):
    log = {"t": np.arange(5) * 0.01, "phase": np.array(["HOLD"] * 5)}
    summary = {"task": "t", "passed": True, "w": np.float64(0.25), "_log": log}

    def figure(folder: Path) -> list[Path]:
        assert (tmp_path / "log.npz").is_file() and (tmp_path / "summary.json").is_file()  # already there
        raise ImportError("matplotlib is missing")

    result = write_run_outputs(tmp_path, log, summary, mcap=False, figures=[Output("figures", figure)],
                               extra=[_text("recorded.toml", "[task]\n")])
    assert [p.name for p in result.written] == ["log.npz", "summary.json", "recorded.toml"]
    written = json.loads((tmp_path / "summary.json").read_text())
    assert written["outputs"] == {"written": ["log.npz", "summary.json", "recorded.toml"],
                                  "failed": {"figures": "ImportError: matplotlib is missing"}}
    assert written["figures"] == [] and written["w"] == 0.25 and "_log" not in written
    with np.load(tmp_path / "log.npz") as z:
        np.testing.assert_array_equal(z["t"], log["t"])


def test_npz_and_json_outputs_keep_their_names(tmp_path):
    result = write_outputs(tmp_path, [npz_output({"t": np.zeros(2)}, "crash.npz"),
                                      json_output({"a": 1}, "s.json")])
    assert [p.name for p in result.written] == ["crash.npz", "s.json"] and not result.failed


SHORT_SEC5 = """\
[task]
name = "short5"
[control]
[grasp]
squeeze_time = 0.3
settle_time = 0.1
after_release = 0.1
[link]
delay = 0.0
[[timeline]]
phase = "redundancy"
duration = 0.5
profile = "sine"
redundant_rate = [0.1, 0.1]
"""


def test_a_run_under_a_file_size_limit_and_without_matplotlib_keeps_its_log_and_summary(tmp_path):
    """A real ``qpctrl run`` in a subprocess whose files may not grow past 400 kB (RLIMIT_FSIZE:
    the full disk's error, EFBIG, for replay.html's ~1.4 MB) and that cannot import matplotlib
    (a broken install, for the figures): log.npz, summary.json and session.mcap are written, the two
    failures are named in summary.json and on stderr, no traceback, and the previous replay.html
    is left whole."""
    task = tmp_path / "short5.toml"
    task.write_text(SHORT_SEC5)
    out = tmp_path / "out"
    out.mkdir()
    (out / "replay.html").write_text("the previous run's replay")
    script = textwrap.dedent(f"""
        import resource, signal, sys
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG
        resource.setrlimit(resource.RLIMIT_FSIZE, (400_000, 400_000))
        sys.modules["matplotlib"] = None  # the figures cannot be drawn
        from qpctrl.cli import main
        sys.exit(main(["run", {str(task)!r}, "--out", {str(out)!r}, "--no-progress"]))
    """)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}  # the suite's own compile cache, if it has one
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=ROOT,
                          env=env, timeout=300)
    assert proc.returncode in (0, 1), proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    failed = summary["outputs"]["failed"]
    assert set(failed) == {"figures", "replay.html"}, failed
    assert "File too large" in failed["replay.html"] and "matplotlib" in failed["figures"]
    assert summary["outputs"]["written"] == ["log.npz", "summary.json", "session.mcap"]
    assert "replay.html not written" in proc.stderr and "figures not written" in proc.stderr
    with np.load(out / "log.npz") as z:
        assert len(z["t"]) == 100  # 0.5 s grasp + 0.5 s timeline at 10 ms
    assert (out / "replay.html").read_text() == "the previous run's replay"
    assert not [p.name for p in out.iterdir() if p.name.startswith(".")]  # no staging left


@pytest.mark.parametrize("name", ["log.npz", "summary.json"])
def test_the_crash_log_writer_never_raises(tmp_path, name):
    """write_log (the log of a run stopped by an exception) logs a failure instead of raising
    over the exception that stopped the run."""
    from qpctrl.io.telemetry import write_log

    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    assert write_log({"t": np.zeros(3)}, blocker / name, mcap=False) == blocker / name
    assert not (blocker / name).exists()
