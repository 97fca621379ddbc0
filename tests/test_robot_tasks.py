"""The shipped robots' task files end to end: tasks/<robot>/redundancy_experiment.toml (Sec. V) and
tasks/<robot>/singularity_avoidance.toml (Sec. VI) for the Panda pair, the Baxter, the Pandas on
linear axes (8 joints per arm) and TIAGo++.

Each runs in full, on the slave simulated from the robot's own model (qpctrl.sim.from_spec); its
summary's result must be PASSED, and a few figures behind the checks are asserted directly (the
Panda's Sec. V file through the ``qpctrl run`` command, with its replay). The eight runs take about
four and a half minutes of wall time on an idle machine. The
robots come from the ``robots`` extra (example-robot-data); without it the tests skip.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from qpctrl._paths import tasks_dir
from qpctrl.cli import main
from qpctrl.io import load_task
from qpctrl.io.telemetry import summarize
from qpctrl.spec import load_spec, package_roots
from qpctrl.teleop.redundancy_experiment import run_task
from qpctrl.teleop.scenario import load_teleop_task, run_teleop_task

HAVE_ERD = any((root / "example-robot-data").is_dir() for root in package_roots())
pytestmark = pytest.mark.skipif(not HAVE_ERD, reason="needs the robots extra (example-robot-data)")
ROBOTS = ("dual_panda", "baxter", "dual_panda_rail", "tiago_dual")


def _threshold(robot: str) -> float:
    from qpctrl._paths import models_dir

    return load_spec(models_dir() / robot / f"{robot}.toml").manipulability_threshold


def _check_sec5(s: dict, task) -> None:  # noqa: ANN001
    assert s["result"] == "PASSED", [c for c in s["checks"] if not c["passed"]]
    # the redundant joints really moved, both ways, while the hands stayed put at the setpoint
    travel = s["redundant_travel"]
    assert min(travel["plus"]) > 0.1 and max(travel["minus"]) < -0.1
    f = s["internal_force_during_motion"]
    assert abs(f["min"] - 20.0) < 1.0 and abs(f["max"] - 20.0) < 1.0
    assert max(s["flange_drift_during_motion"]["position"]) < 2e-4  # [m]
    assert s["object_weight"]["relative_error"] < 0.02
    assert min(s["min_manipulability"]) > task.thresholds.manipulability


@pytest.mark.parametrize("robot", ["baxter", "dual_panda_rail", "tiago_dual"])
def test_redundancy_experiment_passes(robot: str) -> None:
    """(The Panda's Sec. V file runs through the CLI below.)"""
    task = load_task(tasks_dir() / robot / "redundancy_experiment.toml")
    assert task.model == robot
    assert task.thresholds.manipulability == _threshold(robot)  # the spec's threshold, documented
    result = run_task(task)
    _check_sec5(summarize(result.log, task, result.wall_time), task)


@pytest.mark.parametrize("robot", ROBOTS)
def test_singularity_avoidance_passes(robot: str, tmp_path) -> None:
    task = load_teleop_task(tasks_dir() / robot / "singularity_avoidance.toml")
    assert task.config.threshold == _threshold(robot)
    s = run_teleop_task(task, tmp_path, progress=False)
    assert s["result"] == "PASSED", [c for c in s["checks"] if not c["passed"]]
    # the whole Sec. VI sequence, with the cooperation resumed at the end
    phases = [p["phase"] for p in s["phases"]]
    for name in ("COOPERATIVE", "HOLD", "PREVIEW", "REHEARSAL", "EXECUTION"):
        assert name in phases
    assert phases[-1] == "COOPERATIVE"
    assert min(s["hold"]["w_virtual"]) < task.config.threshold
    arm = int(np.argmin(s["hold"]["w_virtual"]))
    assert min(s["execution"]["w_slave_end"]) >= task.config.threshold + task.config.hysteresis
    assert s["hold"]["singularity"]["arm"] == arm + 1
    assert s["slip_mm"] < 2.0
    assert (tmp_path / "summary.json").is_file() and (tmp_path / "log.npz").is_file()
    assert (tmp_path / "selfmotion.png").is_file()  # the stopped arm's map, by the robot's joint


@pytest.mark.parametrize("robot", ROBOTS)
def test_self_motion_map_and_auto_joint_by_the_robots_own_joint_names(robot: str) -> None:
    """The map of a non-PA10 arm (continuation) holds the hand pose, is named by the robot's own
    joint, has no PA10 family; the auto choice considers every joint with a part in the
    self-motion and reaches the goal at the nominal grasp (w is at its maximum there)."""
    import qpctrl
    from qpctrl.selfmotion import auto_redundant_joint, candidate_joints, self_motion_map

    r = qpctrl.load_robot(robot)
    names = r.short_joint_names(1)
    j = r.redundant_joint_index("default", 1)  # the shipped files' joint (panda_joint3, e0)
    m = self_motion_map(r, r.nominal_q, 1, joint=names[j])
    assert m.method == "continuation" and m.family is None and m.joint == names[j]
    hand = r.frame_poses(r.nominal_q, "hand")[1]
    for i in range(0, len(m.angle), max(1, len(m.angle) // 40)):
        np.testing.assert_allclose(r.frame_poses(m.configuration(i), "hand")[1], hand, atol=1e-9)
    np.testing.assert_allclose(m.angle, m.q[:, j])
    assert m.reachable[m.index] and m.reachable.sum() > 10
    assert set(candidate_joints(r, 1)) <= set(names) and len(candidate_joints(r, 1)) >= 5
    goal = _threshold(robot) + 0.02
    choice = auto_redundant_joint(r, r.nominal_q, 1, goal)
    assert choice.joint in candidate_joints(r, 1) and set(choice.best_w) == set(candidate_joints(r, 1))
    assert choice.reaches_goal[choice.joint]
    with pytest.raises(qpctrl.InvalidInput, match="accepted values"):
        self_motion_map(r, r.nominal_q, 1, joint="S3" if robot == "baxter" else "e0")


def test_the_cli_runs_the_panda_redundancy_experiment_with_its_replay(tmp_path, capsys) -> None:
    """``qpctrl run tasks/dual_panda/redundancy_experiment.toml``: exit 0, every check passed, the
    replay written (the viewer draws the Panda's own collision meshes)."""
    import json

    path = tasks_dir() / "dual_panda" / "redundancy_experiment.toml"
    task = load_task(path)
    assert task.thresholds.manipulability == _threshold("dual_panda")
    out = tmp_path / "p5"
    code = main(["run", str(path), "--out", str(out), "--no-viz", "--no-progress"])
    assert code == 0, capsys.readouterr()
    assert re.search(r"^result +PASSED", capsys.readouterr().out, flags=re.M)
    _check_sec5(json.loads((out / "summary.json").read_text()), task)
    html = (out / "replay.html").read_text()
    assert len(html) > 100_000  # the meshes are embedded
