"""qpctrl.authoring: arms found in URDFs, robot new / check, task new on the twin, the preflight."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

from qpctrl.errors import InvalidInput, ModelError
from qpctrl.spec import package_roots

ERD = "package://example-robot-data/robots/"


def _urdf(rel: str) -> Path:
    for root in package_roots():
        p = root / "example-robot-data" / "robots" / rel
        if p.is_file():
            return p
    pytest.skip(f"example-robot-data ({rel}) is not installed (the robots extra)")
    raise AssertionError  # unreachable


def test_find_arms_dual_urdfs() -> None:
    from qpctrl.authoring.urdf_chains import find_arms

    arms, shared, _ = find_arms(_urdf("baxter_description/urdf/baxter.urdf"))
    assert shared == []
    by_side = {a.joints[0].split("_")[0]: a for a in arms}
    assert by_side["right"].joints == ["right_s0", "right_s1", "right_e0", "right_e1", "right_w0",
                                       "right_w1", "right_w2"]
    assert by_side["right"].base == "right_arm_mount"
    assert by_side["right"].hand == "right_gripper"  # the gripper's tool point, not a finger
    arms, shared, _ = find_arms(_urdf("tiago_description/robots/tiago_dual.urdf"))
    assert shared == ["torso_lift_joint"]  # both chains run through the torso: locked
    assert {a.base for a in arms} == {"torso_lift_link"}
    for a in arms:
        assert len(a.joints) == 7 and not any("hand" in j for j in a.joints)  # fingers not counted
        assert "grasping_frame" in (a.hand or "") and "ft" in (a.ft or "")


def test_find_arms_single_arm_and_errors() -> None:
    from qpctrl.authoring.urdf_chains import find_arms

    arms, shared, how = find_arms(_urdf("panda_description/urdf/panda.urdf"))
    assert len(arms) == 1 and "two copies" in how and arms[0].hand == "panda_hand_tcp"
    with pytest.raises(ModelError, match=r"6 moving joints.*--arms TIP1,TIP2"):
        find_arms(_urdf("centauro_description/urdf/centauro.urdf"))  # 6-joint arms
    with pytest.raises(ModelError, match="'nope' is not a link"):
        find_arms(_urdf("baxter_description/urdf/baxter.urdf"), ("nope", "left_gripper"))


def test_robot_new_refuses_continuous_arm_joints(tmp_path: Path) -> None:
    from qpctrl.authoring.spec_writer import new_robot

    _urdf("pr2_description/urdf/pr2.urdf")
    with pytest.raises(ModelError, match="forearm_roll_joint' is continuous"):
        new_robot("pr2", ERD + "pr2_description/urdf/pr2.urdf", tmp_path)


def test_preflight_warns_before_the_run(tmp_path: Path) -> None:
    from qpctrl._paths import tasks_dir
    from qpctrl.authoring.preflight import preflight

    _urdf("panda_description/urdf/panda.urdf")
    src = tasks_dir() / "dual_panda"
    assert preflight(src / "singularity_avoidance.toml") == []  # arm 2 stops, arm 2 is pushed
    text = (src / "singularity_avoidance.toml").read_text().replace("force_z = [0.0, -15.0]",
                                                                    "force_z = [-15.0, 0.0]")
    (tmp_path / "wrong_arm.toml").write_text(text)
    warnings = preflight(tmp_path / "wrong_arm.toml")
    assert any(re.search(r"arm 2 reaches the threshold first.*moves arm 1", w) for w in warnings)
    # a Sec. V file whose joint-3 travel (10 x 0.29 rad) runs joint 3 into its +/- 2.9 rad limit
    text = (src / "redundancy_experiment.toml").read_text().replace("0.15", "1.5")
    (tmp_path / "far.toml").write_text(text)
    warnings = preflight(tmp_path / "far.toml")
    assert any("from its limit" in w for w in warnings), warnings


def test_find_arms_torso_shared_and_hand_from_fingers() -> None:
    from qpctrl.authoring.urdf_chains import find_arms

    arms, shared, _ = find_arms(_urdf("talos_data/robots/talos_reduced.urdf"))
    assert shared == ["torso_1_joint", "torso_2_joint"]  # legs (6 joints) and head left out
    for a in arms:
        assert a.hand is None and a.hand_offset is not None  # no TCP frame: from the fingers
        assert a.hand_parent is not None and "ft" in a.hand_parent  # beyond the wrist sensor
        assert a.hand_rpy is not None and abs(abs(a.hand_rpy[0]) - np.pi) < 1e-6  # z = approach


XARM = "xarm_description/urdf/xarm7.urdf"


@pytest.fixture(scope="module")
def xarm(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A spec written by robot new from example-robot-data's single-arm xArm7 URDF (two copies;
    a robot the project does not ship: its own box, grasp, tool and threshold)."""
    from qpctrl.authoring.spec_writer import new_robot

    _urdf(XARM)
    root = tmp_path_factory.mktemp("models")
    made = new_robot("my_xarms", ERD + XARM, root, starts=8)
    return made.spec_path


def test_robot_new_writes_a_spec_that_explains_itself(xarm: Path) -> None:
    import qpctrl
    from qpctrl.authoring.spec_writer import THRESHOLD_RATIO

    text = xarm.read_text()
    raw = tomllib.loads(text)
    right, left = raw["arms"]
    assert (right["prefix"], left["prefix"]) == ("r_", "l_")
    assert right["base_pose"]["xyz"][1] < 0 < left["base_pose"]["xyz"][1]  # arm 1 on the right
    for key in ("redundant_joint:", "hand:", "ft_sensor:", "60 % of the smaller w", "nominal_q: the grasp"):
        assert key in text  # every choice has its comment
    robot = qpctrl.load_robot(xarm)
    w = robot.manipulability(robot.nominal_q)
    assert robot.manipulability_threshold == pytest.approx(THRESHOLD_RATIO * w.min(), rel=2e-3)
    hands = robot.frame_poses(robot.nominal_q, "hand")
    assert hands[0, 1, 3] < hands[1, 1, 3]
    gap = np.linalg.norm(hands[0, :3, 3] - hands[1, :3, 3])
    assert gap == pytest.approx(robot.object_size[0], abs=1e-5)  # hands on the box's end faces
    # each hand's z points into the box (the grasp finder's target)
    into = robot.world_T_object[:3, 3] - hands[:, :3, 3]
    assert all(hands[a, :3, 2] @ into[a] / np.linalg.norm(into[a]) > 0.999 for a in range(2))


def test_robot_new_bad_input(tmp_path: Path) -> None:
    from qpctrl.authoring.spec_writer import new_robot

    with pytest.raises(InvalidInput, match="--urdf"):
        new_robot("x", str(tmp_path / "missing.urdf"), tmp_path)
    with pytest.raises(InvalidInput, match="robot name"):
        new_robot("a b", ERD + "panda_description/urdf/panda.urdf", tmp_path)


def test_bare_flange_gets_a_tool_the_collision_rows_accept(xarm: Path, tmp_path: Path) -> None:
    """The xArm7 has no gripper: on its flange the box sat 9.7 mm from the wrist's capsules
    (the collision rows keep 20 mm), so every tick failed; robot new holds it on a tool."""
    import qpctrl
    from qpctrl.authoring.grasp import ROWS_MARGIN, rows_clearance

    raw = tomllib.loads(xarm.read_text())
    for arm in raw["arms"]:
        assert arm["hand"]["parent"] == "link_eef" and arm["hand"]["xyz"][2] > 0.0
    assert "tool: the hand 'link_eef' has no gripper" in xarm.read_text()
    robot = qpctrl.load_robot(xarm)
    gap, pair, minimum = rows_clearance(robot, robot.nominal_q, robot.world_T_object)
    assert gap >= minimum + ROWS_MARGIN, (gap, pair)
    # the same grasp without the tool: the box as long as the flanges are apart, so its end faces
    # sit on them; robot check says why the ticks would fail
    from qpctrl.authoring.check import check_robot

    tool = raw["arms"][0]["hand"]["xyz"][2]
    text = re.sub(r'hand = \{ parent = "link_eef", xyz = \[0.0, 0.0, [0-9.]+\]',
                  'hand = { parent = "link_eef", xyz = [0.0, 0.0, 0.0]', xarm.read_text())
    assert text.count('hand = { parent = "link_eef", xyz = [0.0, 0.0, 0.0]') == 2
    size = raw["scene"]["object_size"]
    text = text.replace(f"object_size = {size}",
                        f"object_size = {[round(size[0] + 2 * tool, 6), size[1], size[2]]}")
    (tmp_path / "bare.toml").write_text(text)
    bare = qpctrl.load_robot(tmp_path / "bare.toml")
    report = check_robot(bare, simulate=False)
    assert any("collision rows' capsules" in p and "under their 20 mm" in p for p in report.problems), \
        report.problems


@pytest.mark.slow
def test_xarms_from_urdf_to_passed(xarm: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """robot check, then both task files written on the twin and run in MuJoCo to PASSED (the
    xArm7 pair: not a shipped robot)."""
    from qpctrl.cli import main

    assert main(["robot", "check", str(xarm)]) == 0
    report = capsys.readouterr().out
    assert "simulated slave           builds" in report and "reachable" in report
    for kind, stem in (("redundancy", "sec5"), ("singularity", "sec6")):
        task = tmp_path / f"{stem}.toml"
        assert main(["task", "new", str(xarm), "--kind", kind, "--out", str(task)]) == 0
        assert main(["run", str(task), "--out", str(tmp_path / stem), "--no-progress"]) == 0, \
            capsys.readouterr().out[-3000:]
        out = capsys.readouterr()
        assert "warning" not in out.err  # the preflight agrees with the writer
