"""Every shipped robot spec: the compiled tick against the closed form, the exact gradient of w
against central differences, the general singularity report, the nominal grasp; and the same for
the 8-joint ``dual_panda_rail`` (the general path: the QP back-end, a wider null space).

The Panda and Baxter models come from the ``robots`` extra (example-robot-data); without it their
cases are skipped, the PA10 pair always runs.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from conftest import worst_gradient_error

import qpctrl
from qpctrl.closed_form import fast_dual_arm_law
from qpctrl.cooperative import cooperative_kinematics
from qpctrl.spec import package_roots

H = 1e-6  # central-difference step [rad]
HAVE_ERD = any((root / "example-robot-data").is_dir() for root in package_roots())
needs_erd = pytest.mark.skipif(not HAVE_ERD, reason="needs the robots extra (example-robot-data)")
ROBOTS = ["dual_pa10", pytest.param("dual_panda", marks=needs_erd),
          pytest.param("baxter", marks=needs_erd), pytest.param("dual_panda_rail", marks=needs_erd),
          pytest.param("tiago_dual", marks=needs_erd)]


@pytest.fixture(scope="module", params=ROBOTS)
def any_robot(request) -> qpctrl.DualArm:
    return qpctrl.load_robot(request.param)


def _near_grasp(robot: qpctrl.DualArm, n: int, seed: int, spread: float = 0.35) -> list[np.ndarray]:
    """n configurations within +-spread [rad] of the nominal grasp, inside the limits (0.05 rad
    margin), both arms with w >= 60 % of the robot's threshold (not near-singular)."""
    rng = np.random.default_rng(seed)
    out: list[np.ndarray] = []
    while len(out) < n:
        q = robot.nominal_q + rng.uniform(-spread, spread, robot.nq)
        if robot.within_limits(q, 0.05) and np.all(robot.manipulability(q)
                                                   >= 0.6 * robot.manipulability_threshold):
            out.append(q)
    return out


def test_redundancy_tick_matches_closed_form_on_1000_configurations(any_robot) -> None:
    """Both modes alternately; each case asserts first that no bound is active."""
    robot = any_robot
    ctrl = qpctrl.Controller(robot)
    j = ctrl.joint_index
    assert j[0] == j[1]  # fast_dual_arm_law takes one index for both arms
    rng = np.random.default_rng(1)
    worst = {qpctrl.Mode.COOPERATIVE: 0.0, qpctrl.Mode.REDUNDANCY: 0.0}
    checked = 0
    for k, q in enumerate(_near_grasp(robot, 1200, 0)):
        if checked == 1000:
            break
        mode = qpctrl.Mode.REDUNDANCY if k % 2 else qpctrl.Mode.COOPERATIVE
        red = mode is qpctrl.Mode.REDUNDANCY
        v = rng.normal(0.0, 0.03, 6)
        rates = rng.uniform(-0.15, 0.15, 2)
        J_tip = cooperative_kinematics(robot.kinematics(q), ctrl.grasp).J_tip
        ref = fast_dual_arm_law(J_tip, np.zeros(6) if red else v, np.zeros(6), rates, j[0], red)
        lb = np.maximum(-robot.velocity_limit, (robot.lower - q) * 0.5 / ctrl.dt)
        ub = np.minimum(robot.velocity_limit, (robot.upper - q) * 0.5 / ctrl.dt)
        if not (np.all(ref > lb + 1e-3) and np.all(ref < ub - 1e-3)):
            continue  # a bound would be active: the closed form is not the reference there
        ctrl.reset(keep_warm_start=True)
        tick = ctrl.step(q, qpctrl.Command(mode, v, rates))
        assert tick.status is qpctrl.Status.OK, tick.message
        # the compiled direct solve, for 7 joints and (solve_direct_wide) for more
        assert tick.solver.path == "direct"
        if red:
            assert tick.qdot[j[0]] == pytest.approx(rates[0], abs=1e-9)
            assert tick.qdot[robot.arm_dof + j[1]] == pytest.approx(rates[1], abs=1e-9)
        worst[mode] = max(worst[mode], float(np.max(np.abs(tick.qdot - ref))))
        checked += 1
    assert checked == 1000
    assert max(worst.values()) <= 1e-9, worst


def test_manipulability_gradient_matches_central_differences(any_robot) -> None:
    robot = any_robot
    worst, worst_col = worst_gradient_error(robot, _near_grasp(robot, 60, 2, spread=0.8), H)
    assert worst < 1e-7, f"worst column {worst_col}: {worst:.2e}"


def test_singularity_report(any_robot) -> None:
    """The null vector is a unit self-motion, sigma_min bounds every direction, and the sign of
    n . grad w says which way w goes when the redundant joint drives the self-motion (checked by
    stepping q along n and measuring w)."""
    robot = any_robot
    rng = np.random.default_rng(3)
    for q in _near_grasp(robot, 30, 4, spread=0.8):
        reports = robot.singularity_report(q, redundant_joint=2)
        J = robot.jacobians(q, "flange")
        for a, rep in enumerate(reports):
            assert rep.arm == a
            assert rep.manipulability == pytest.approx(robot.manipulability(q)[a], rel=1e-12)
            assert np.linalg.norm(rep.null_vector) == pytest.approx(1.0, abs=1e-12)
            assert np.abs(J[a] @ rep.null_vector).max() < 1e-10
            assert rep.null_vector[2] >= 0.0
            # sigma_min: ||J^T u|| = sigma_min along u, and no unit direction does worse
            u = rep.weakest_direction
            assert np.linalg.norm(J[a].T @ u) == pytest.approx(rep.sigma_min, abs=1e-10)
            d = rng.normal(size=(200, 6))
            d /= np.linalg.norm(d, axis=1, keepdims=True)
            assert np.min(np.linalg.norm(d @ J[a], axis=1)) >= rep.sigma_min - 1e-12
            # the redundant joint's self-motion: a small step along +n (joint 3 forwards)
            step = 1e-5
            dq = np.zeros(robot.nq)
            dq[robot.arm_slice(a)] = step * rep.null_vector
            dw = (robot.manipulability(q + dq) - robot.manipulability(q - dq))[a] / (2 * step)
            if abs(dw) > 1e-6:
                assert rep.raises_w is bool(dw > 0.0)
                assert rep.dw_dredundant * rep.null_vector[2] == pytest.approx(dw, rel=1e-4)


def test_nominal_grasp_is_comfortable_and_holds_the_object(any_robot) -> None:
    """The spec's grasp: within the limits, w above the threshold, the hands at the object's end
    faces (object_size x apart, along x_a), the sticks meeting at the object centre."""
    robot = any_robot
    q = robot.nominal_q
    assert robot.within_limits(q)
    assert np.all(robot.manipulability(q) > robot.manipulability_threshold)
    hands = robot.frame_poses(q, "hand")[:, :3, 3]
    T = robot.world_T_object
    gap = T[:3, :3].T @ (hands[1] - hands[0])  # in the object frame
    np.testing.assert_allclose(gap, [robot.object_size[0], 0.0, 0.0], atol=1e-5)
    np.testing.assert_allclose((hands[0] + hands[1]) / 2, T[:3, 3], atol=1e-5)


def test_pa10_families_are_a_pa10_extra() -> None:
    if not HAVE_ERD:
        pytest.skip("needs the robots extra (example-robot-data)")
    panda = qpctrl.load_robot("dual_panda")
    with pytest.raises(qpctrl.InvalidInput, match="singularity_report"):
        panda.singularity(panda.nominal_q)


@needs_erd
def test_redundant_joint_by_own_name_index_and_auto() -> None:
    baxter = qpctrl.load_robot("baxter")
    by_name = qpctrl.Controller(baxter, redundant_joint=("right_e0", "left_e0"))
    by_short = qpctrl.Controller(baxter, redundant_joint="e0")
    by_index = qpctrl.Controller(baxter, redundant_joint=2)
    assert by_name.redundant_joints == by_short.redundant_joints == by_index.redundant_joints \
        == ("right_e0", "left_e0")
    auto = qpctrl.Controller(baxter, redundant_joint="auto")
    shares = baxter.self_motion_shares()
    assert auto.joint_index == tuple(int(np.argmax(shares[a])) for a in range(2))
    with pytest.raises(qpctrl.InvalidInput, match="accepted values: s0, s1, e0"):
        qpctrl.Controller(baxter, redundant_joint="S3")


def test_pa10_elbow_never_in_the_self_motion(robot) -> None:
    """The shares table finds the PA10's E1 structurally out of the self-motion (theory.md 6)."""
    shares = robot.self_motion_shares()
    assert np.all(shares[:, 3] < 1e-9) and np.all(np.delete(shares, 3, axis=1) > 0.05)


def _mdh(alpha: float, a: float, d: float, theta: float) -> np.ndarray:
    """Craig's modified DH step: RotX(alpha) TransX(a) RotZ(theta) TransZ(d)."""
    ca, sa, ct, st = np.cos(alpha), np.sin(alpha), np.cos(theta), np.sin(theta)
    return np.array([[ct, -st, 0.0, a], [st * ca, ct * ca, -sa, -d * sa],
                     [st * sa, ct * sa, ca, d * ca], [0.0, 0.0, 0.0, 1.0]])


@needs_erd
def test_panda_flanges_match_frankas_published_dh_table() -> None:
    """Both prefixed copies against Franka's modified-DH parameters (a, d, alpha per joint, the
    flange 0.107 m beyond joint 7), each composed with its spec base pose: an independent check
    of the URDF copy, the prefixes and the base poses."""
    robot = qpctrl.load_robot("dual_panda")
    a = (0.0, 0.0, 0.0, 0.0825, -0.0825, 0.0, 0.088)
    d = (0.333, 0.0, 0.316, 0.0, 0.384, 0.0, 0.0)
    alpha = (0.0, -np.pi / 2, np.pi / 2, np.pi / 2, -np.pi / 2, np.pi / 2, np.pi / 2)
    rng = np.random.default_rng(5)
    for _ in range(50):
        q = rng.uniform(robot.lower, robot.upper)
        flanges = robot.flange_poses(q)
        for arm in range(2):
            T = robot.base_poses[arm].copy()
            for k in range(7):
                T = T @ _mdh(alpha[k], a[k], d[k], q[7 * arm + k])
            T = T @ _mdh(0.0, 0.0, 0.107, 0.0)
            np.testing.assert_allclose(flanges[arm], T, atol=1e-12)
    np.testing.assert_allclose(robot.base_poses[:, :3, 3], [[0.0, -0.35, 0.0], [0.0, 0.35, 0.0]])


def test_collision_rows_run_on_any_robot(any_robot) -> None:
    """``collision=True``: capsules fitted to the robot's own collision bodies, carried by the
    frames of its arms' joints (TickState points S1..W2 = the origins of joints 1..7 of any
    arm), and a redundancy tick at the nominal grasp is still exact."""
    robot = any_robot
    ctrl = qpctrl.Controller(robot, collision=True)
    q = robot.nominal_q
    tick = ctrl.step(q, qpctrl.Command(qpctrl.Mode.REDUNDANCY, redundant_rates=(0.1, -0.1)))
    assert tick.status is qpctrl.Status.OK
    j = ctrl.joint_index
    assert tick.qdot[j[0]] == pytest.approx(0.1, abs=1e-9)
    assert tick.qdot[robot.arm_dof + j[1]] == pytest.approx(-0.1, abs=1e-9)
    model, _ = robot.full_model()
    data = model.createData()
    pin.forwardKinematics(model, data, robot.full_configuration(q))
    points = ctrl._state.points_view[..., 3]  # (points, arm, 3) after the tick's pass
    short = ("S1", "S2", "S3", "E1", "E2", "W1", "W2") + tuple(f"joint{k}" for k in range(8, 33))
    for k, name in enumerate(ctrl._state.point_names):
        for a in range(2):
            jid = model.getJointId(robot.arm_joints[a][short.index(name)])
            np.testing.assert_allclose(points[k, a], data.oMi[jid].translation, atol=1e-12)



def test_tick_state_kinematic_copy_matches_the_robot(any_robot):
    """The controller's own pass (a copy of the model with only the frames it reads) gives the
    robot's full-model flanges, F/T frames, stick tips and Jacobians, on random configurations."""
    robot = any_robot
    ctrl = qpctrl.Controller(robot)
    state = ctrl.state
    assert state._model.nframes < robot._model.nframes  # the copy carries fewer frames
    grasp = ctrl.grasp
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = rng.uniform(robot.lower, robot.upper)
        state.update(q)
        kin = robot.kinematics(q)
        ck = cooperative_kinematics(kin, grasp)
        np.testing.assert_allclose(state.world_T(state.flanges), kin.world_T_flange, atol=1e-12)
        np.testing.assert_allclose(state.world_T(state.ft), kin.world_T_ft, atol=1e-12)
        np.testing.assert_allclose(state.tips, ck.world_T_tip[:, :3], atol=1e-12)
        # atol: a near-singular draw (TIAGo++: w 6.5e-5) loses digits in det(J J^T) either way
        np.testing.assert_allclose(state.manipulability(), kin.manipulability, rtol=1e-10, atol=5e-12)
        for a in range(2):  # spatial Jacobian (world origin) -> hand-origin Jacobian
            p = kin.world_T_hand[a, :3, 3]
            J = state.J[a].copy()
            J[:3] -= np.cross(p, J[3:], axis=0)
            np.testing.assert_allclose(J, kin.J_hand[a], atol=1e-12)


def test_capsules_fitted_for_every_robot(any_robot) -> None:
    """The rows' distances at the nominal grasp are coal's between the fitted capsules (and the
    object box), on every robot."""
    from test_collision_limit import Reference

    from qpctrl.qp import CollisionAvoidance, TickState

    limit = CollisionAvoidance(0.001, any_robot, minimum=0.0, detection=50.0)
    arms = [sum(c.arm == a for c in limit.capsules) for a in range(2)]
    assert min(arms) >= 3 and all(c.radius > 0.0 for c in limit.capsules)
    assert limit.n_pairs[0] > 0 and limit.n_pairs[1] > 0
    ctrl = qpctrl.Controller(any_robot)
    state = TickState(any_robot, ctrl.cooperative_task.hand_T_tip, limit.point_names)
    q = any_robot.nominal_q
    state.update(q)
    _, h = limit.inequalities(state)
    # coal (GJK for a capsule against a box) and the golden-section search agree to ~0.1 um
    np.testing.assert_allclose(h * 0.001 / 0.5, Reference(any_robot, limit).distances(q), atol=1e-6)
