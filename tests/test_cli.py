"""`qpctrl run` end to end: a short Sec. V run (a few simulated seconds) and its outputs."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys

import numpy as np
import pytest

from qpctrl.cli import main

SHORT_SEC5 = """
[task]
name = "short_sec5"
[control]
dt = 0.01
relative_mode = ["force", "position", "position", "position", "position", "position"]
internal_force = [50.0, 0, 0, 0, 0, 0]
[grasp]
squeeze_time = 0.8
settle_time = 0.3
after_release = 0.4
[thresholds]
moment = 5.0    # the moments are held by relative position here: the release leaves ~1.8 N m
[[timeline]]
phase = "redundancy"
duration = 1.2
profile = "sine"
redundant_rate = [0.3, 0.3]
[[timeline]]
phase = "redundancy"
duration = 2.4
profile = "sine"
redundant_rate = [-0.3, -0.3]
[[timeline]]
phase = "hold"
duration = 0.2
"""

LOG_KEYS = ("t", "phase", "q_virtual", "q_slave", "qdot_slave", "w_slave", "h_r", "s3_rate_cmd",
            "joint_names")


def test_short_sec5_run(tmp_path, capsys):
    task = tmp_path / "short.toml"
    task.write_text(SHORT_SEC5)
    out = tmp_path / "out"
    code = main(["run", str(task), "--out", str(out), "--no-progress", "--no-viz"])
    printed = capsys.readouterr().out
    assert re.search(r"^result +PASSED \((\d+) of \1 checks passed\)$", printed, flags=re.M), printed
    assert str(out) in printed
    assert code == 0
    log = np.load(out / "log.npz")
    n = log["t"].size
    for key in LOG_KEYS:
        assert key in log.files, key
    assert log["q_slave"].shape == (n, 14) and log["w_slave"].shape == (n, 2)
    assert log["h_r"].shape == (n, 6) and log["s3_rate_cmd"].shape == (n, 2)
    s = json.loads((out / "summary.json").read_text())
    assert s["passed"]
    f = s["internal_force_during_motion"]
    assert 49.0 < f["min"] and f["max"] < 51.0
    assert max(s["flange_drift_during_motion"]["position"]) < 1e-3
    assert max(s["flange_drift_during_motion"]["orientation"]) < 1e-3
    assert min(s["redundant_travel"]["plus"]) > 0.2 and max(s["redundant_travel"]["minus"]) < -0.2
    assert s["joint_limit_margin"]["min"] > 0
    for fig in ("fig8_redundant_rate.png", "fig9_internal_force.png", "fig10_hand_pose.png",
                "phase_timeline.png"):
        assert (out / fig).stat().st_size > 10_000
    assert re.search(r"^link +in process, simulated delay 500 ms each way", printed, flags=re.M), printed
    assert "round trip" not in printed  # nothing was measured in one process
    # session.mcap beside log.npz, read back with the mcap reader: the same slave angles and
    # internal force, and the wrist sensors from the station's own log
    reader = pytest.importorskip("mcap_ros2.reader")
    got: dict[str, list] = {}
    for m in reader.read_ros2_messages(str(out / "session.mcap")):
        got.setdefault(m.channel.topic, []).append(m.ros_msg)
    np.testing.assert_array_equal([m.position for m in got["/slave/joint_states"]], log["q_slave"])
    np.testing.assert_array_equal([m.wrench.force.x for m in got["/slave/internal_force"]],
                                  log["h_r"][:, 0][np.isfinite(log["h_r"]).all(axis=1)])
    assert [m.data for m in got["/phase"]] == [str(p) for p in log["phase"]]
    assert len(got["/slave/wrist/arm1"]) > 0.9 * n and len(got["/tf"]) == n


def test_module_entry_point_reports_bad_task_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[task]\nname = "x"\n[control]\ndt = "fast"\n[[timeline]]\nphase = "hold"\n'
                   "duration = 1.0\n")
    proc = subprocess.run([sys.executable, "-m", "qpctrl", "run", str(bad), "--no-progress"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert f"{bad}:4" in proc.stderr and "control.dt" in proc.stderr


def test_unknown_solver_flag(tmp_path, capsys):
    assert main(["run", "redundancy_experiment", "--solver", "gurobi", "--no-progress",
                 "--out", str(tmp_path)]) == 2
    assert "accepted: daqp" in capsys.readouterr().err


def test_out_that_is_a_file_fails_before_running(tmp_path, capsys):
    existing = tmp_path / "README.md"
    existing.write_text("keep me")
    for argv in (["run", "singularity_avoidance", "--out", str(existing), "--no-progress"],
                 ["slave", "singularity_avoidance", "--out", str(existing), "--no-progress"],
                 ["master", "singularity_avoidance", "--out", str(existing), "--no-progress"],
                 ["run", "singularity_avoidance", "--out", str(existing / "sub"), "--no-progress"]):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert "is a file, not a folder" in err and str(existing) in err
    assert existing.read_text() == "keep me"


def test_version_and_no_progress_everywhere(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0 and capsys.readouterr().out.startswith("qpctrl ")
    assert main(["tasks", "--no-progress"]) == 0
    assert "singularity_avoidance.toml" in capsys.readouterr().out
    from qpctrl.cli import _parser

    for cmd in (["run", "x"], ["slave", "x"], ["master", "x"], ["demo"], ["tasks"], ["teleop", "x"]):
        assert _parser().parse_args([*cmd, "--no-progress"]).no_progress


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_ctrl_c_leaves_a_log_and_no_traceback(tmp_path, sig):
    import os
    import time
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    out = tmp_path / "out"
    p = subprocess.Popen([sys.executable, "-m", "qpctrl.cli", "run", "singularity_avoidance", "--out",
                          str(out), "--no-progress"], env=dict(os.environ, PYTHONPATH=str(root)),
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.time() + 120
        while time.time() < deadline and not out.exists():  # the run has started once out/ exists
            time.sleep(0.2)
        time.sleep(2.0)
        p.send_signal(getattr(signal, sig))
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    assert "Traceback" not in err and "interrupted" in err
    assert p.returncode == 128 + getattr(signal, sig)  # 130 on SIGINT, 143 on SIGTERM
    log = np.load(out / "log.npz")
    assert log["t"].size > 10


def test_a_missing_extra_is_one_line_naming_it(tmp_path):
    """`qpctrl demo` with MuJoCo unimportable (the core alone): one line naming the sim extra."""
    code = ("import sys, importlib.abc\n"
            "class Block(importlib.abc.MetaPathFinder):\n"
            "    def find_spec(self, name, path=None, target=None):\n"
            "        if name.split('.')[0] == 'mujoco':\n"
            "            raise ModuleNotFoundError(\"No module named 'mujoco'\", name='mujoco')\n"
            "sys.meta_path.insert(0, Block())\n"
            "from qpctrl.cli import main\n"
            f"sys.exit(main(['demo', '--no-progress', '--out', {str(tmp_path / 'o')!r}]))\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    err = [x for x in proc.stderr.splitlines() if x.strip()]
    assert err == ["qpctrl demo: needs the sim extra (No module named 'mujoco'): "
                   "pip install 'qpctrl[sim]'"], err


def test_missing_extra_names_the_extra_of_each_optional_module():
    import tomllib
    from pathlib import Path

    from qpctrl.cli import EXTRA_OF_MODULE, missing_extra

    extras = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())[
        "project"]["optional-dependencies"]
    assert set(EXTRA_OF_MODULE.values()) <= set(extras)
    assert missing_extra("mujoco") == "sim" and missing_extra("zenoh.ext") == "net"
    assert missing_extra("example_robot_data") == "robots" and missing_extra("numpy") is None
    # `all` has every extra but the GPL back-end and the test tools
    in_all = set(extras["all"][0].split("[")[1].rstrip("]").split(","))
    assert in_all == set(extras) - {"all", "dev", "quadprog"}


def test_tasks_lists_every_shipped_file_with_its_description(capsys):
    from qpctrl._paths import tasks_dir

    assert main(["tasks"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    files = sorted(p.relative_to(tasks_dir()).as_posix() for p in tasks_dir().rglob("*.toml"))
    assert len(files) >= 21 and out[0].startswith(f"{len(files)} task files under")
    assert [row.split()[0] for row in out[1:]] == files
    row = next(r for r in out if r.startswith("faults/link_loss.toml"))
    assert "Sec. VI with a link_loss fault" in row


def test_viz_flags_parse():
    from qpctrl.cli import _parser

    a = _parser().parse_args(["run", "x.toml", "--viz", "--fast", "--viz-close", "--foxglove"])
    assert a.viz and a.fast and a.viz_close and a.foxglove
    b = _parser().parse_args(["run", "x.toml", "--viz"])
    assert not b.fast and not b.viz_close  # real time, page kept open: the defaults
    assert _parser().parse_args(["teleop", "x.toml", "--viz-close"]).viz_close


