"""The compiled kinematics pass (qpctrl._kinematics) against Pinocchio, on every shipped robot."""

from __future__ import annotations

import logging
import math

import numpy as np
import pinocchio as pin
import pytest

import qpctrl
from qpctrl._kinematics import KinematicsPass, UnsupportedModel, compiled_pass
from qpctrl.qp import CollisionAvoidance, TickState
from qpctrl.robot import manipulability_gradient

ROBOTS = ("dual_pa10", "dual_panda", "baxter", "dual_panda_rail")
TOL = 1e-12


@pytest.fixture(scope="module", params=ROBOTS)
def robot(request):
    try:
        return qpctrl.load_robot(request.param)
    except qpctrl.ModelError as err:  # the robots extra (example-robot-data) is not installed
        pytest.skip(str(err))


def _configurations(robot, k: int, seed: int = 3) -> np.ndarray:
    return np.random.default_rng(seed).uniform(robot.lower, robot.upper, (k, robot.nq))


def _pinocchio(robot, q: np.ndarray):
    """Pinocchio's own pass on the robot's model: hand poses (2, 4, 4), hand Jacobians in world
    axes (2, 6, n), spatial Jacobians (2, 6, n) and w (2,), arm 1 first."""
    model = robot._model
    data = model.createData()
    qp = np.empty(model.nq)
    qp[robot._to_pin] = q
    pin.computeJointJacobians(model, data, qp)
    pin.updateFramePlacements(model, data)
    T, J_hand, J_s = [], [], []
    for a, fid in enumerate(robot._hand_ids):
        cols = robot._to_pin[robot.arm_slice(a)]
        T.append(data.oMf[fid].homogeneous)
        J_hand.append(pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)[:, cols])
        J_s.append(data.J[:, cols])
    J_s = np.array(J_s)
    w = np.sqrt(np.linalg.det(J_s @ J_s.transpose(0, 2, 1)))
    return np.array(T), np.array(J_hand), J_s, w, data


def test_every_shipped_robot_runs_the_compiled_pass(robot):
    assert robot._kin is not None
    ctrl = qpctrl.Controller(robot)
    assert ctrl.state._kin is not None


def test_dual_arm_kinematics_match_pinocchio(robot):
    """Hand poses, hand and spatial Jacobians, w, its exact gradient and the skeleton points at
    random configurations inside the limits, to 1e-12."""
    worst = 0.0
    for q in _configurations(robot, 40):
        T, J_hand, J_s, w, data = _pinocchio(robot, q)
        k = robot.kinematics(q)
        for got, want in ((k.world_T_hand, T), (k.J_hand, J_hand), (k.J_spatial, J_s)):
            worst = max(worst, float(np.abs(got - want).max()))
        np.testing.assert_allclose(robot.manipulability(q), w, rtol=0, atol=TOL)
        grad_want = np.stack([manipulability_gradient(J_s[a]) for a in range(2)])
        np.testing.assert_allclose(robot.manipulability_gradient(q), grad_want, rtol=0, atol=1e-11)
        pts = robot.skeleton_points(q)
        extra = robot.arm_dof - 7
        for a in range(2):
            jid = robot._model.getJointId(robot.arm_joints[a][extra + 3])  # the elbow's joint
            np.testing.assert_allclose(pts[a, 2], data.oMi[jid].translation, rtol=0, atol=TOL)
    assert worst < TOL, worst


def test_manipulability_gradient_against_finite_differences_of_pinocchio(robot):
    """The gradient from the compiled pass against central differences of Pinocchio's w."""
    q = _configurations(robot, 1, seed=11)[0]
    g = robot.manipulability_gradient(q)
    h = 1e-6
    for a in range(2):
        for j in range(robot.arm_dof):
            k = robot.arm_dof * a + j
            dq = np.zeros(robot.nq)
            dq[k] = h
            fd = (_pinocchio(robot, q + dq)[3][a] - _pinocchio(robot, q - dq)[3][a]) / (2 * h)
            assert g[a, j] == pytest.approx(fd, abs=1e-7)


def test_tick_state_matches_pinocchio(robot):
    """The tick's state (stick tips, F/T frames, flanges, the collision rows' joint frames, the
    Jacobian) from the compiled pass equals Pinocchio's pass on the state's own model."""
    ctrl = qpctrl.Controller(robot)
    limit = CollisionAvoidance(0.001, robot)
    state = TickState(robot, ctrl.cooperative_task.hand_T_tip, limit.point_names)
    assert state._kin is not None
    model, data = state._model, state._data
    n_pts = len(limit.point_names)
    for q in _configurations(robot, 25, seed=4):
        state.update(q)
        qp = np.empty(model.nq)
        qp[robot._to_pin] = q
        pin.computeJointJacobians(model, data, qp)
        pin.updateFramePlacements(model, data)
        np.testing.assert_allclose(state.J_full, data.J, rtol=0, atol=TOL)
        # the state's frames were added in the order tips, ft, flanges, points (ids 1, 2, ...)
        for k, view in enumerate((state.tips, state.ft, state.flanges)):
            for a in range(2):
                np.testing.assert_allclose(view[a], data.oMf[1 + 2 * k + a].homogeneous[:3],
                                           rtol=0, atol=TOL)
        for i in range(n_pts):
            for a in range(2):
                np.testing.assert_allclose(state.points_view[i, a],
                                           data.oMf[7 + 2 * i + a].homogeneous[:3], rtol=0, atol=TOL)
        np.testing.assert_allclose(state.manipulability(), _pinocchio(robot, q)[3], rtol=0,
                                   atol=TOL)


def test_pinocchio_fallback_gives_the_same_kinematics(robot):
    """A copy whose compiled pass is switched off runs Pinocchio's (the fall-back) and agrees."""
    ref = robot.copy()
    ref._kin = None
    for q in _configurations(robot, 5, seed=9):
        a, b = robot.kinematics(q), ref.kinematics(q)
        np.testing.assert_allclose(a.world_T_hand, b.world_T_hand, rtol=0, atol=TOL)
        np.testing.assert_allclose(a.J_hand, b.J_hand, rtol=0, atol=TOL)
        np.testing.assert_allclose(robot.skeleton_points(q), ref.skeleton_points(q), rtol=0,
                                   atol=TOL)


def test_an_unsupported_joint_falls_back_with_a_note(caplog):
    """A spherical joint is not handled: KinematicsPass refuses it, compiled_pass logs and
    returns None (the caller keeps Pinocchio's pass)."""
    model = pin.Model()
    jid = model.addJoint(0, pin.JointModelRZ(), pin.SE3.Identity(), "turn")
    model.addJoint(jid, pin.JointModelSpherical(), pin.SE3.Identity(), "ball")
    with pytest.raises(UnsupportedModel, match="ball"):
        KinematicsPass(model, [])
    with caplog.at_level(logging.INFO, logger="qpctrl"):
        assert compiled_pass(model, [], "test robot") is None
    assert "Pinocchio's pass" in caplog.text and "ball" in caplog.text


def test_unaligned_and_prismatic_axes_match_pinocchio():
    """Joints about and along arbitrary axes, with rotated placements (a chain Pinocchio builds
    from RevoluteUnaligned / PrismaticUnaligned joints) against Pinocchio's pass."""
    rng = np.random.default_rng(1)
    model = pin.Model()
    parent = 0
    for i in range(6):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        joint = pin.JointModelPrismaticUnaligned(axis) if i == 2 else \
            pin.JointModelRevoluteUnaligned(axis)
        placement = pin.SE3(pin.exp3(rng.normal(size=3)), rng.normal(size=3))
        parent = model.addJoint(parent, joint, placement, f"j{i}")
    fid = model.addFrame(pin.Frame("tool", parent, 0, pin.SE3(pin.exp3(rng.normal(size=3)),
                                                               rng.normal(size=3)),
                                   pin.FrameType.OP_FRAME))
    kin = KinematicsPass(model, [fid])
    data = model.createData()
    for _ in range(20):
        q = rng.uniform(-math.pi, math.pi, model.nq)
        kin.update(q)
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        np.testing.assert_allclose(kin.J, data.J, rtol=0, atol=TOL)
        np.testing.assert_allclose(kin.frames(0, 1)[0], data.oMf[fid].homogeneous[:3], rtol=0,
                                   atol=TOL)
        for j in range(1, model.njoints):
            np.testing.assert_allclose(kin.joint_translation(j), data.oMi[j].translation,
                                       rtol=0, atol=TOL)
