"""``redundant_joint = "auto"`` in a Sec. VI session: the stopped arm's joint chosen at the stop
from its self-motion map, and the same joint used by the ghost, the virtual arm and the slave."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import qpctrl
from qpctrl.teleop import messages as m
from qpctrl.teleop.devices import ScriptedMaster
from qpctrl.teleop.scenario import load_teleop_task, write_teleop_outputs
from qpctrl.teleop.session import TeleopSession

TASKS = Path(__file__).resolve().parents[1] / "tasks"


def _run(task, out: Path) -> tuple[TeleopSession, dict]:
    """The task in-process (both stations), keeping the session to look inside."""
    robot = qpctrl.load_robot(task.model)
    session = TeleopSession(robot, ScriptedMaster(list(task.master)), task.config, task.initial_q,
                            faults=task.faults)
    L = session.run(task.duration)
    return session, write_teleop_outputs(session, L, task, out, 0.0)


def _executed_joint(session: TeleopSession) -> np.ndarray:
    """How far each of arm 2's joints moved on the slave during EXECUTION [rad]."""
    S = session.slave_station.arrays()
    ex = S["command_slave"] == "FOLLOW"
    q = S["q_slave"][ex][:, 7:]
    return np.abs(q[-1] - q[0])


def test_auto_picks_s3_at_the_shoulder_stop_and_the_run_passes(tmp_path):
    task = load_teleop_task(TASKS / "singularity_avoidance_auto.toml")
    assert task.config.redundant_joint == "auto"
    session, s = _run(task, tmp_path / "out")
    assert s["result"] == "PASSED", [c for c in s["checks"] if not c["passed"]]
    (choice,) = s["auto_redundant_joint"]["choices"]
    assert choice["arm"] == 2 and choice["joint"] == "S3", choice
    assert choice["w"] < 0.1 and choice["w_goal"] == pytest.approx(0.12)
    # why: every candidate's best w on its driven run; S3 among the best and reaching the goal
    best = choice["best_w"]
    assert set(best) == {"S1", "S2", "S3", "E2", "W1", "W2"}
    assert best["S3"] == pytest.approx(max(best.values()), abs=1e-4) and choice["reaches_goal"]["S3"]
    assert "S3 reaches w >= 0.120" in choice["reason"] and "others: S1" in choice["reason"]
    assert session.master_station.ctrl_virtual.redundant_joints == ("r_S3", "l_S3")
    assert session.slave_station.ctrl.redundant_joints == ("r_S3", "l_S3")
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["auto_redundant_joint"]["choices"][0]["joint"] == "S3"
    assert min(s["execution"]["w_slave_end"]) >= 0.12 - 2e-3


def test_the_chosen_joint_drives_ghost_virtual_arm_and_slave(tmp_path, monkeypatch):
    """Without S3 among the candidates the map picks another joint of arm 2: of those that reach
    the goal soonest, the one that turns the most on the way (S2 or E2, not S1). The master's
    twin and ghost and the slave's controller switch to it; the suggested path is walked,
    rehearsed and executed with it, and the run still passes."""
    import qpctrl.teleop.master_station as stations

    monkeypatch.setattr(stations, "AUTO_CANDIDATES", ("S1", "S2", "E2", "W1", "W2"))
    task = load_teleop_task(TASKS / "singularity_avoidance_auto.toml")
    session, s = _run(task, tmp_path / "out")
    (choice,) = s["auto_redundant_joint"]["choices"]
    joint = choice["joint"]
    assert joint in ("S2", "E2") and choice["reaches_goal"][joint], choice
    k = qpctrl.robot.JOINTS.index(joint)
    master, slave = session.master_station, session.slave_station
    assert master.ctrl_virtual.joint_index[1] == master.ctrl_ghost.joint_index[1] == k
    assert slave.ctrl.joint_index == master.ctrl_virtual.joint_index
    assert any(f"redundant joints r_S3, l_{joint}" in e for _, e in slave.events)
    assert s["result"] == "PASSED", [c for c in s["checks"] if not c["passed"]]
    assert min(s["execution"]["w_slave_end"]) >= 0.12 - 2e-3
    # the slave followed the path on that joint: it ends where the virtual arm ended
    assert s["execution"]["slave_end_redundant_error_rad"] < 2e-3
    assert _executed_joint(session)[k] > 0.05
    log = np.load(tmp_path / "out" / "log.npz")
    assert (log["redundant_joints"][-1] == [2, 7 + k]).all()


def test_the_phase_change_carries_the_joints_to_the_slave():
    data = m.encode(m.PhaseChange(msg_id=3, phase="PREVIEW", redundant_joints=(2, 4)))
    back, why = m.decode(data)
    assert why == "" and back.redundant_joints == (2, 4)
    assert m.decode(m.encode(m.PhaseChange(phase="HOLD")))[0].redundant_joints == (-1, -1)


def test_auto_is_accepted_in_sec_vi_files_and_nothing_else_new(tmp_path):
    text = (TASKS / "singularity_avoidance_shoulder.toml").read_text()
    f = tmp_path / "bad.toml"
    f.write_text(text.replace('redundant_joint = "S3"', 'redundant_joint = "E1"', 1))
    with pytest.raises(ValueError, match="control.redundant_joint") as err:
        load_teleop_task(f)
    assert "auto" in str(err.value)


def test_the_slave_refuses_a_joint_its_controller_cannot_drive(robot):
    """A phase change naming the PA10's E1 (index 3, never in the self-motion) leaves the slave's
    joints as they were and says so, instead of raising in its tick."""
    from qpctrl.teleop.session import TeleopConfig
    from qpctrl.teleop.slave_station import SlaveStation

    slave = SlaveStation(robot, None, TeleopConfig(), link=None)  # only its controller is used
    slave._use_joints(1.0, (2, 3))
    assert slave.ctrl.redundant_joints == ("r_S3", "l_S3")
    assert "refused" in slave.events[-1][1] and "E1" in slave.events[-1][1]
    slave._use_joints(2.0, (-1, 4))
    assert slave.ctrl.redundant_joints == ("r_S3", "l_E2") and list(slave._jidx) == [2, 11]
