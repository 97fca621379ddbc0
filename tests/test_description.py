"""The generated models: up to date, exactly the DH table, Pinocchio and MuJoCo agree."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from qpctrl import description
from qpctrl._paths import models_dir
from qpctrl.description import DUAL_SCENE, OBJECT, dh_flange_pose

# REFERENCE.md section 1, typed in from the reference (not from the code under test).
LIMITS_DEG = (177, 94, 174, 137, 255, 165, 255)
VEL_LIMITS = (1.0, 1.0, 2.0, 2.0, 2 * math.pi, 2 * math.pi, 2 * math.pi)


@pytest.mark.parametrize("rel", sorted(description.generated_files()))
def test_generated_files_are_up_to_date(rel: str) -> None:
    committed = (models_dir() / rel).read_text()
    assert committed == description.generated_files()[rel], (
        f"models/{rel} is out of date with qpctrl/description.py: run `make models`")


def test_limits_match_reference(robot) -> None:
    expected = np.radians(np.tile(LIMITS_DEG, 2))
    np.testing.assert_allclose(robot.upper, expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(robot.lower, -expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(robot.velocity_limit, np.tile(VEL_LIMITS, 2), rtol=0, atol=1e-12)
    mj = mujoco.MjModel.from_xml_path(str(models_dir() / "dual_pa10/dual_pa10.xml"))
    for i, name in enumerate(robot.joint_names):
        j = mj.joint(name)
        np.testing.assert_allclose(j.range, [-expected[i], expected[i]], atol=1e-12)


def test_dh_table_literal() -> None:
    """The DH helper itself against the table typed from REFERENCE.md: q = 0 points straight up."""
    T = dh_flange_pose(np.zeros(7))
    np.testing.assert_allclose(T[:3, 3], [0, 0, 1.317], atol=1e-15)
    np.testing.assert_allclose(T[:3, :3], np.eye(3), atol=1e-15)


def test_flange_matches_dh_table(robot, configs) -> None:
    base_T = np.linalg.inv(robot.base_poses)
    worst = 0.0
    for q in configs:
        T = robot.flange_poses(q)
        for a in range(2):
            err = np.abs(base_T[a] @ T[a] - dh_flange_pose(q[7 * a: 7 * a + 7])).max()
            worst = max(worst, err)
    assert worst < 1e-12, f"worst flange error against the DH table: {worst:.3e}"


def test_pinocchio_and_mujoco_agree(robot) -> None:
    """1000 random configurations: flange, sensor and hand frames agree to 1e-10."""
    from conftest import random_configurations

    mj = mujoco.MjModel.from_xml_path(str(models_dir() / "dual_pa10/dual_pa10.xml"))
    data = mujoco.MjData(mj)
    qadr = [mj.jnt_qposadr[mj.joint(n).id] for n in robot.joint_names]
    worst = 0.0
    for q in random_configurations(robot, 1000, seed=1, min_w=0.0):
        data.qpos[qadr] = q
        mujoco.mj_kinematics(mj, data)
        kin = robot.kinematics(q)
        for a, p in enumerate(("r_", "l_")):
            for site, T in (("flange", kin.world_T_flange[a]), ("ft_frame", kin.world_T_ft[a]),
                            ("hand", kin.world_T_hand[a])):
                s = data.site(p + site)
                worst = max(worst, np.abs(s.xpos - T[:3, 3]).max(),
                            np.abs(s.xmat.reshape(3, 3) - T[:3, :3]).max())
    assert worst < 1e-10, f"worst Pinocchio/MuJoCo frame difference: {worst:.3e}"


def test_nominal_grasp_holds_the_object(robot) -> None:
    q = np.array(DUAL_SCENE.nominal_q)
    assert robot.within_limits(q, margin=0.1)
    kin = robot.kinematics(q)
    w = kin.manipulability
    assert np.all(w >= 0.12), f"nominal grasp manipulability {w}"
    p1, p2 = kin.world_T_hand[:, :3, 3]
    assert np.linalg.norm(p2 - p1) == pytest.approx(OBJECT.length, abs=1e-9)
    np.testing.assert_allclose(0.5 * (p1 + p2), DUAL_SCENE.object_centre, atol=1e-9)
    # The grip faces face each other along x_a = world +y: hand z axes point at the object.
    x_a = (p2 - p1) / np.linalg.norm(p2 - p1)
    np.testing.assert_allclose(kin.world_T_hand[0, :3, 2], x_a, atol=1e-9)
    np.testing.assert_allclose(kin.world_T_hand[1, :3, 2], -x_a, atol=1e-9)


def test_single_arm_model_compiles_and_steps() -> None:
    for name in ("pa10/pa10.xml", "dual_pa10/dual_pa10.xml"):
        mj = mujoco.MjModel.from_xml_path(str(models_dir() / name))
        data = mujoco.MjData(mj)
        for _ in range(10):
            mujoco.mj_step(mj, data)
        assert np.all(np.isfinite(data.qpos))
