"""The generated models: up to date, exactly the DH table, Pinocchio and MuJoCo agree."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

import qpctrl
from qpctrl import description
from qpctrl._paths import models_dir
from qpctrl.description import DUAL_SCENE, OBJECT, PA10_MHI, arm_parameters, dh_flange_pose, dh_transform

# docs/theory.md ("The PA10-7C"), typed in from the public sources (not from the code under test).
LIMITS_DEG = (177, 94, 174, 137, 255, 165, 255)
VEL_LIMITS = (1.0, 1.0, 2.0, 2.0, 2.0, 2 * math.pi, 2 * math.pi)
ALPHA = (-math.pi / 2, math.pi / 2, -math.pi / 2, math.pi / 2, -math.pi / 2, math.pi / 2, 0.0)
# The older MHI-data geometry: d_1..d_7 [m] of its DH table.
MHI_D = (0.315, 0.0, 0.450, 0.0, 0.500, 0.0, 0.080)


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
    """The DH helper itself against the table typed from docs/theory.md: q = 0 points straight up."""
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


def _table_flange(q: np.ndarray, d: tuple[float, ...]) -> np.ndarray:
    """base_T_flange straight from a DH table (d, ALPHA) typed in this test."""
    T = np.eye(4)
    for qi, di, ai in zip(q, d, ALPHA, strict=True):
        T = T @ dh_transform(float(qi), di, ai)
    return T


def test_variants_are_named() -> None:
    assert arm_parameters("pa10-7c") is description.PA10
    assert arm_parameters("pa10-mhi") is PA10_MHI
    assert PA10_MHI.d == MHI_D
    with pytest.raises(qpctrl.InvalidInput, match="pa10-7c, pa10-mhi"):
        arm_parameters("pa10-6c")
    with pytest.raises(ValueError, match="arm variant"):
        arm_parameters("PA10")


def test_default_geometry_unchanged() -> None:
    assert description.PA10.d == (0.317, 0.0, 0.450, 0.0, 0.480, 0.0, 0.070)
    assert "pa10-7c" in description.ARM_VARIANTS


def test_mhi_variant_generates_and_matches_its_dh_table(tmp_path, configs) -> None:
    """The other geometry, written by the generator, reproduces its own DH table in both formats."""
    T0 = _table_flange(np.zeros(7), MHI_D)
    np.testing.assert_allclose(T0[:3, 3], [0, 0, 1.345], atol=1e-15)  # 0.315 + 0.45 + 0.50 + 0.08
    urdf = tmp_path / "dual_pa10_mhi.urdf"
    urdf.write_text(description.urdf_dual(arm=PA10_MHI))
    mhi = qpctrl.load_robot(urdf)
    base_T = np.linalg.inv(mhi.base_poses)
    mj = mujoco.MjModel.from_xml_string(description.mjcf_dual(arm=PA10_MHI))
    data = mujoco.MjData(mj)
    qadr = [mj.jnt_qposadr[mj.joint(n).id] for n in mhi.joint_names]
    worst_pin = worst_mj = 0.0
    for q in configs[:100]:
        T = mhi.flange_poses(q)
        data.qpos[qadr] = q
        mujoco.mj_kinematics(mj, data)
        for a, p in enumerate(("r_", "l_")):
            expected = _table_flange(q[7 * a: 7 * a + 7], MHI_D)
            worst_pin = max(worst_pin, np.abs(base_T[a] @ T[a] - expected).max())
            site = data.site(p + "flange")
            got = np.eye(4)
            got[:3, :3] = site.xmat.reshape(3, 3)
            got[:3, 3] = site.xpos
            worst_mj = max(worst_mj, np.abs(base_T[a] @ got - expected).max())
    assert worst_pin < 1e-12, f"Pinocchio vs the MHI DH table: {worst_pin:.3e}"
    assert worst_mj < 1e-10, f"MuJoCo vs the MHI DH table: {worst_mj:.3e}"
    # It really is another geometry: the default model differs by centimetres, not rounding.
    assert np.abs(mhi.flange_poses(configs[0]) - qpctrl.load_robot("dual_pa10").flange_poses(configs[0])
                  ).max() > 0.01
