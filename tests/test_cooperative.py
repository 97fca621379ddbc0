"""Cooperative kinematics and statics: virtual work, J_c's decoupled pseudo-inverse, the rigid
grasp, stick-tip Jacobians, and the sensor-to-tip wrench transform with tool-weight compensation."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from qpctrl import cooperative as co
from qpctrl.description import DUAL_SCENE, TOOL
from qpctrl.robot import skew


@pytest.fixture(scope="module")
def grasp(robot):
    return co.nominal_grasp(robot)


def test_virtual_work_identity() -> None:
    rng = np.random.default_rng(0)
    for _ in range(100):
        v1, v2, h1, h2 = rng.normal(size=(4, 6))
        v_a, v_r = co.absolute_relative(v1, v2)
        h_a, h_r = co.split_wrench(h1, h2)
        assert h_a @ v_a + h_r @ v_r == pytest.approx(h1 @ v1 + h2 @ v2, abs=1e-12)
        np.testing.assert_allclose(co.arm_twists(v_a, v_r), (v1, v2), atol=1e-15)
        np.testing.assert_allclose(co.combine_wrenches(h_a, h_r), (h1, h2), atol=1e-15)


def test_statics_are_the_transpose(robot, configs, grasp) -> None:
    """tau = J_c^T [h_a; h_r] equals the sum of each arm's J_ti^T h_i."""
    rng = np.random.default_rng(1)
    for q in configs[:20]:
        ck = co.cooperative_kinematics(robot.kinematics(q), grasp)
        h1, h2 = rng.normal(size=(2, 6))
        h_a, h_r = co.split_wrench(h1, h2)
        tau = ck.J_c.T @ np.r_[h_a, h_r]
        np.testing.assert_allclose(tau, np.r_[ck.J_tip[0].T @ h1, ck.J_tip[1].T @ h2], atol=1e-12)


def test_pseudo_inverse_decouples_per_arm(robot, configs, grasp) -> None:
    rng = np.random.default_rng(2)
    for q in configs[:50]:
        ck = co.cooperative_kinematics(robot.kinematics(q), grasp)
        v_a, v_r = rng.normal(size=(2, 6))
        qdot = np.linalg.pinv(ck.J_c) @ np.r_[v_a, v_r]
        v1, v2 = co.arm_twists(v_a, v_r)
        np.testing.assert_allclose(qdot[:7], np.linalg.pinv(ck.J_tip[0]) @ v1, atol=1e-10)
        np.testing.assert_allclose(qdot[7:], np.linalg.pinv(ck.J_tip[1]) @ v2, atol=1e-10)
        # Two self-motions: a 2-D null space.
        assert np.linalg.matrix_rank(ck.J_c, tol=1e-9) == 12


def test_stick_tip_jacobian_matches_finite_differences(robot, configs, grasp) -> None:
    h = 1e-6
    for q in configs[:20]:
        ck = co.cooperative_kinematics(robot.kinematics(q), grasp)
        for k in range(14):
            e = np.zeros(14)
            e[k] = h
            tp = co.cooperative_kinematics(robot.kinematics(q + e), grasp).world_T_tip
            tm = co.cooperative_kinematics(robot.kinematics(q - e), grasp).world_T_tip
            a = k // 7
            fd = np.r_[tp[a, :3, 3] - tm[a, :3, 3], pin.log3(tp[a, :3, :3] @ tm[a, :3, :3].T)]
            np.testing.assert_allclose(fd / (2 * h), ck.J_tip[a][:, k % 7], atol=1e-7)


def test_rigid_grasp_has_zero_relative_twist(robot, grasp) -> None:
    """Carrying the object with J_c^+ [v_a; 0]: tips coincide, relative twist stays zero."""
    q = np.array(DUAL_SCENE.nominal_q)
    v_a = np.array([0.05, -0.02, 0.03, 0.1, -0.05, 0.08])
    dt = 1e-3
    for _ in range(200):
        ck = co.cooperative_kinematics(robot.kinematics(q), grasp)
        qdot = np.linalg.pinv(ck.J_c) @ np.r_[v_a, np.zeros(6)]
        v1, v2 = ck.J_tip[0] @ qdot[:7], ck.J_tip[1] @ qdot[7:]
        assert np.abs(co.absolute_relative(v1, v2)[1]).max() < 1e-12
        q = q + dt * qdot
    ck = co.cooperative_kinematics(robot.kinematics(q), grasp)
    tips = ck.world_T_tip
    # First-order integration: the tips separate only at second order in dt.
    assert np.linalg.norm(tips[0, :3, 3] - tips[1, :3, 3]) < 1e-5
    assert np.linalg.norm(pin.log3(tips[0, :3, :3].T @ tips[1, :3, :3])) < 1e-5
    # The object moved as commanded (to first order).
    np.testing.assert_allclose(ck.world_T_object[:3, 3] - DUAL_SCENE.object_centre,
                               0.2 * v_a[:3], atol=2e-3)


def test_sensor_to_tip_transform_and_tool_weight(robot, grasp) -> None:
    """Build sensor readings from known tip wrenches by hand statics; recover them exactly."""
    rng = np.random.default_rng(4)
    kin = robot.kinematics(np.array(DUAL_SCENE.nominal_q))
    ck = co.cooperative_kinematics(kin, grasp)
    tips = ck.world_T_tip[:, :3, 3]
    h_true = rng.normal(size=(2, 6)) * 10
    readings = np.empty((2, 6))
    for a in range(2):
        R, ps = kin.world_T_ft[a, :3, :3], kin.world_T_ft[a, :3, 3]
        pc = ps + R[:, 2] * TOOL.com
        weight = TOOL.mass * co.GRAVITY
        # Tool equilibrium: sensor wrench on the tool + weight + object's reaction = 0, about s.
        f_s = h_true[a, :3] - weight
        n_s = h_true[a, 3:] + skew(tips[a] - ps) @ h_true[a, :3] - skew(pc - ps) @ weight
        readings[a] = np.r_[R.T @ f_s, R.T @ n_s]
    out = co.tip_wrenches_from_sensors(readings, kin.world_T_ft, tips)
    np.testing.assert_allclose(out, h_true, atol=1e-12)
    flipped = co.tip_wrenches_from_sensors(-readings, kin.world_T_ft, tips, sensor_sign=-1.0)
    np.testing.assert_allclose(flipped, h_true, atol=1e-12)


def test_squeezing_reads_positive(robot, grasp) -> None:
    """Each hand pushes towards the other with 50 N: [h_r]_x = +50 N in Sigma_a, h_a = 0."""
    ck = co.cooperative_kinematics(robot.kinematics(np.array(DUAL_SCENE.nominal_q)), grasp)
    x_a = ck.world_T_object[:3, 0]
    np.testing.assert_allclose(x_a, [0, 1, 0], atol=1e-12)  # from arm 1 towards arm 2
    h1, h2 = np.r_[50 * x_a, np.zeros(3)], np.r_[-50 * x_a, np.zeros(3)]
    h_r = co.internal_wrench_in_object(np.stack([h1, h2]), ck.world_T_object[:3, :3])
    np.testing.assert_allclose(h_r, [50, 0, 0, 0, 0, 0], atol=1e-12)
    h_a, _ = co.split_wrench(h1, h2)
    np.testing.assert_allclose(h_a, 0, atol=1e-12)


def test_grasp_rejects_bad_input() -> None:
    from qpctrl import InvalidInput

    with pytest.raises(InvalidInput, match="sticks"):
        co.Grasp(np.zeros(3), np.tile(np.eye(3), (2, 1, 1)))
    with pytest.raises(InvalidInput, match="rotation"):
        co.Grasp(np.zeros((2, 3)), np.tile(2 * np.eye(3), (2, 1, 1)))
