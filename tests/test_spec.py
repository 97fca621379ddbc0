"""Robot specs (qpctrl.spec): loading by name and path, the two-copies build against the generated
pair, and every error as a table (the message names the file, the field and what was found)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

import qpctrl
from qpctrl.spec import load_spec

MODELS = Path(__file__).resolve().parents[1] / "models"
SINGLE = (MODELS / "pa10" / "pa10.urdf").as_posix()
DUAL = (MODELS / "dual_pa10" / "dual_pa10.urdf").as_posix()
JOINTS = ["S1", "S2", "S3", "E1", "E2", "W1", "W2"]


def _arm(arm_prefix: str, y: float, **over: str) -> str:
    fields = {
        "model": f'"{SINGLE}"', "prefix": f'"{arm_prefix}"', "joints": str(JOINTS).replace("'", '"'),
        "base_pose": f"{{ xyz = [0.0, {y}, 0.0] }}", "flange": '"flange"', "hand": '"hand"',
        "ft_sensor": '"ft_frame"', "redundant_joint": '"S3"',
    }
    fields.update(over)
    return "[[arms]]\n" + "".join(f"{k} = {v}\n" for k, v in fields.items() if v is not None)


def _copies_spec(arm1: dict | None = None, arm2: dict | None = None, extra: str = "",
                 threshold: str = "0.1") -> str:
    """Two prefixed copies of the single-arm PA10 URDF at the generated pair's base poses."""
    return (f'name = "pa10_copies"\nmanipulability_threshold = {threshold}\n\n' + extra + "\n"
            + _arm("r_", -0.3, **(arm1 or {})) + "\n" + _arm("l_", 0.3, **(arm2 or {})))


def _write(tmp_path: Path, text: str, name: str = "robot.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_load_by_name_spec_path_and_urdf_path_agree(robot) -> None:
    by_spec = qpctrl.load_robot(MODELS / "dual_pa10" / "dual_pa10.toml")
    by_urdf = qpctrl.load_robot(DUAL)
    q = robot.nominal_q
    for other in (by_spec, by_urdf):
        assert other.joint_names == robot.joint_names
        np.testing.assert_array_equal(other.lower, robot.lower)
        np.testing.assert_allclose(other.frame_poses(q, "hand"), robot.frame_poses(q, "hand"), atol=1e-15)
    assert robot.spec is not None and robot.spec.name == "dual_pa10"
    assert robot.default_redundant_joint == ("r_S3", "l_S3")
    assert "dual_pa10" in qpctrl.known_models()


def test_two_copies_of_the_single_arm_equal_the_generated_pair(tmp_path, robot) -> None:
    """The single-arm URDF loaded twice (prefixes, base poses) gives the generated pair's
    kinematics: frames, Jacobians and w at random configurations."""
    copies = qpctrl.load_robot(_write(tmp_path, _copies_spec()))
    assert copies.joint_names == robot.joint_names
    np.testing.assert_allclose(copies.base_poses, robot.base_poses, atol=1e-15)
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.uniform(robot.lower, robot.upper)
        for frame in ("flange", "ft_frame", "hand"):
            np.testing.assert_allclose(copies.frame_poses(q, frame), robot.frame_poses(q, frame),
                                       atol=1e-12)
        np.testing.assert_allclose(copies.jacobians(q, "hand"), robot.jacobians(q, "hand"), atol=1e-12)


def test_a_new_frame_as_an_offset_from_a_link(tmp_path, robot) -> None:
    """ft_sensor given as {parent, xyz, rpy}: the new frame sits at that offset from its parent
    (on an arm URDF whose sensor link is renamed, so that qpctrl's ft_frame is a new frame)."""
    urdf = tmp_path / "arm.urdf"
    urdf.write_text(Path(SINGLE).read_text().replace('"ft_frame"', '"sensor_link"'))
    offset = "{ parent = \"flange\", xyz = [0.0, 0.01, 0.02], rpy = [0.0, 0.0, 0.5] }"
    over = {"ft_sensor": offset, "model": f'"{urdf.as_posix()}"'}
    r = qpctrl.load_robot(_write(tmp_path, _copies_spec(over, over)))
    q = robot.nominal_q
    flange, ft = r.frame_poses(q, "flange"), r.frame_poses(q, "ft_frame")
    rel = np.linalg.inv(flange[0]) @ ft[0]
    np.testing.assert_allclose(rel[:3, 3], [0.0, 0.01, 0.02], atol=1e-12)
    np.testing.assert_allclose(rel[:2, :2], [[np.cos(0.5), -np.sin(0.5)], [np.sin(0.5), np.cos(0.5)]],
                               atol=1e-12)


def test_limits_from_the_spec_override_the_model(tmp_path) -> None:
    lower = "[-1.0, -1.0, -1.0, -1.0, -1.0, -1.0, -1.0]"
    r = qpctrl.load_robot(_write(tmp_path, _copies_spec({"limits": f"{{ lower = {lower} }}"})))
    np.testing.assert_array_equal(r.lower[:7], -1.0)
    assert r.lower[7] < -1.5


ERRORS = [
    # (what, spec text or a path, the message must contain: file, field, what was found)
    ("missing joint", _copies_spec({"joints": '["S1", "S2", "S3", "E1", "E2", "W1", "W9"]'}),
     r"field 'arms\[0\]\.joints\[6\]': model .* has no joint 'W9'; its movable joints: S1, S2"),
    ("missing frame", _copies_spec(None, {"hand": '"palm"'}),
     r"field 'arms\[1\]\.hand': the model has no frame 'palm'; its links and frames"),
    ("frame not on the last joint", _copies_spec({"flange": '"link3"'}),
     r"field 'arms\[0\]\.flange': frame 'link3' does not move with the arm's last joint 'r_W2'"),
    ("fewer than 7 joints", _copies_spec({"joints": '["S1", "S2", "S3", "E1", "E2", "W1"]'}),
     r"field 'arms\[0\]\.joints': found 6 joints; a redundant arm needs at least 7"),
    ("joints out of chain order", _copies_spec({"joints": '["S1", "S3", "S2", "E1", "E2", "W1", "W2"]'}),
     r"field 'arms\[0\]\.joints\[1\]': joint 'S3' does not follow 'S1'"),
    ("limits of the wrong length", _copies_spec({"limits": "{ upper = [1.0, 1.0] }"}),
     r"field 'arms\[0\]\.limits\.upper': expected 7 numbers, found 2"),
    ("lower above upper", _copies_spec(None, {"limits": "{ lower = [0.0, 0.0, 3.1, 0.0, 0.0, 0.0, 0.0] }"}),
     r"field 'arms\[1\]\.limits': joint l_S3 has limits lower=3\.1, upper=3\.03"),
    ("nominal_q outside the limits",
     _copies_spec(extra="[scene]\nnominal_q = [" + ", ".join(["0.0"] * 3 + ["3.0"] + ["0.0"] * 10) + "]\n"),
     r"field 'scene\.nominal_q': joint r_E1 = 3\.0000 rad is outside its limits"),
    ("nominal_q of the wrong length", _copies_spec(extra="[scene]\nnominal_q = [0.0, 0.0]\n"),
     r"field 'scene\.nominal_q': expected 14 numbers, found 2"),
    ("redundant joint not in the arm", _copies_spec({"redundant_joint": '"S9"'}),
     r"field 'arms\[0\]\.redundant_joint': 'S9' is not one of the arm's joints"),
    ("redundant joint index out of range", _copies_spec({"redundant_joint": "7"}),
     r"field 'arms\[0\]\.redundant_joint': index 7 is out of range 0\.\.6"),
    ("missing model file", _copies_spec({"model": '"no_such.urdf"'}),
     r"field 'arms\[0\]\.model': model file .*no_such\.urdf' does not exist"),
    ("package not installed", _copies_spec({"model": '"package://no-such-package/arm.urdf"'}),
     r"field 'arms\[0\]\.model': 'package://no-such-package/arm\.urdf' not found in any installed package"),
    ("one arm", 'name = "x"\n' + _arm("r_", 0.0),
     r"field 'arms': expected two \[\[arms\]\] tables .*, found 1 tables"),
    ("unknown key", _copies_spec({"flang": '"flange"'}),
     r"field 'arms\[0\]\.flang': unknown key; accepted keys: base, base_pose"),
    ("missing field", _copies_spec({"hand": None}),
     r"field 'arms\[0\]\.hand': missing"),
    ("same prefix twice", _copies_spec(None, {"prefix": '"r_"'}),
     r"field 'arms\[1\]\.prefix': both arms have prefix 'r_'"),
    ("only one arm prefixed", _copies_spec(None, {"prefix": None}),
     r"field 'arms\[1\]\.prefix': either both arms are prefixed copies"),
    ("a single-arm URDF as a two-arm model",
     _copies_spec({"prefix": None, "base": '"base"', "redundant_joint": "2",
                   "joints": str(["r_" + j for j in JOINTS]).replace("'", '"')},
                  {"prefix": None, "base": '"base"', "redundant_joint": "2",
                   "joints": str(["l_" + j for j in JOINTS]).replace("'", '"')}),
     r"field 'arms\[0\]\.joints\[0\]': model '.*pa10\.urdf' has no joint 'r_S1'; its movable joints: S1"),
    ("two arms sharing joints",
     _copies_spec({"prefix": None, "base": '"base"'}, {"prefix": None, "base": '"base"'}),
     r"field 'arms\[1\]\.joints': the two arms share joints"),
    ("8 joints per arm (not yet)",
     _copies_spec({"joints": '["S1", "S2", "S3", "E1", "E2", "W1", "W2", "W3"]'}),
     r"field 'arms\[0\]\.joints\[7\]': model .* has no joint 'W3'"),
    ("not TOML", "name = [", r"is not valid TOML"),
    ("bad threshold", _copies_spec(threshold="-1"),
     r"field 'manipulability_threshold': expected a positive number, found -1"),
    ("bad lock", _copies_spec(extra="[lock]\nfinger = 0.0\n"),
     r"field 'lock\.finger': not a joint of the model outside the arms"),
]


@pytest.mark.parametrize(("text", "match"), [e[1:] for e in ERRORS], ids=[e[0] for e in ERRORS])
def test_spec_errors_name_the_file_and_field(tmp_path, text, match) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(qpctrl.ModelError, match=match) as err:
        qpctrl.load_robot(path)
    assert isinstance(err.value, ValueError)
    assert str(path) in str(err.value) or "TOML" in str(err.value)


@pytest.mark.parametrize(("source", "match"), [
    (SINGLE, r"robot model '.*pa10\.urdf' is not a dual 7-DOF arm: expected the 14 revolute joints r_S1"),
    ("no_such_robot", r"unknown robot model 'no_such_robot'; known models: dual_pa10"),
    (MODELS / "nope.toml", r"cannot read robot spec '.*nope\.toml'"),
])
def test_load_robot_errors(source, match) -> None:
    with pytest.raises(qpctrl.ModelError, match=match):
        qpctrl.load_robot(source)


def test_spec_fields_are_read(tmp_path) -> None:
    spec = load_spec(_write(tmp_path, _copies_spec(
        {"gripper": "{ finger_length = 0.05, pad_size = [0.1, 0.1, 0.02] }"},
        extra="[scene]\nobject_size = [0.5, 0.2, 0.2]\nobject_mass = 1.5\n"
              "object_pose = { xyz = [0.6, 0.0, 0.7], rpy = [0.0, 0.0, 1.5707963267948966] }\n")))
    assert spec.two_copies and spec.arms[0].prefix == "r_"
    assert spec.arms[0].gripper == {"finger_length": 0.05, "pad_size": (0.1, 0.1, 0.02)}
    assert spec.scene.object_size == (0.5, 0.2, 0.2) and spec.scene.object_mass == 1.5
    np.testing.assert_allclose(spec.scene.world_T_object[:3, 0], [0.0, 1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(spec.arms[1].base_pose[:3, 3], [0.0, 0.3, 0.0])
    assert re.fullmatch(r"pa10_copies", spec.name)


def test_eight_joint_arms_load_and_unequal_arms_are_refused(tmp_path) -> None:
    """An 8-joint arm (a wrist joint more) loads as a DualArm of 8 joints per arm; arms of
    different joint counts are refused, naming the field and both counts."""
    text = Path(SINGLE).read_text().replace(
        '<joint name="flange_joint" type="fixed"><parent link="link7"/>',
        '<joint name="W3" type="revolute"><parent link="link7"/><child link="link8"/>'
        '<origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/>'
        '<limit lower="-1" upper="1" velocity="1" effort="10"/></joint><link name="link8"/>'
        '<joint name="flange_joint" type="fixed"><parent link="link8"/>')
    urdf = tmp_path / "arm8.urdf"
    urdf.write_text(text)
    over = {"model": f'"{urdf.as_posix()}"', "joints": str(JOINTS + ["W3"]).replace("'", '"')}
    path = _write(tmp_path, _copies_spec(over, over))
    assert len(load_spec(path).arms[0].joints) == 8
    robot = qpctrl.load_robot(path)
    assert (robot.arm_dof, robot.nq) == (8, 16)
    assert robot.arm_joints[0][-1] == "r_W3" and robot.arm_joints[1][0] == "l_S1"
    with pytest.raises(qpctrl.InvalidInput, match="null_space"):
        robot.null_vectors(np.zeros(16))  # one self-motion only for 7 joints
    seven = {"model": f'"{urdf.as_posix()}"', "joints": str(JOINTS).replace("'", '"')}
    path = _write(tmp_path, _copies_spec(over, seven))
    with pytest.raises(qpctrl.ModelError, match=r"field 'arms\[1\]\.joints': found 7 joints, arm 1 "
                                                r"has 8; both arms need the same number"):
        qpctrl.load_robot(path)
