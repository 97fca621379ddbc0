"""Arms of more than 7 joints: ``dual_panda_rail`` (each Panda on a linear axis, 8 joints per arm).

The tick's general path (a null space of two dimensions per arm): the compiled direct solve for
the least-norm answer where no bound binds, the QP back-end where one does; the closed form's
least-norm law as the reference; the self-motion map along the redundant joint's own self-motion
and the collision rows (the task files run end to end in tests/test_robot_tasks.py).
"""

from __future__ import annotations

import numpy as np
import pytest

import qpctrl
from qpctrl.closed_form import redundancy_rates_literal, redundancy_rates_robust
from qpctrl.cooperative import cooperative_kinematics
from qpctrl.spec import package_roots

pytestmark = pytest.mark.skipif(
    not any((root / "example-robot-data").is_dir() for root in package_roots()),
    reason="needs the robots extra (example-robot-data)")


@pytest.fixture(scope="module")
def rail() -> qpctrl.DualArm:
    return qpctrl.load_robot("dual_panda_rail")


def _random_near_grasp(robot: qpctrl.DualArm, n: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        q = robot.nominal_q + rng.uniform(-0.3, 0.3, robot.nq)
        if robot.within_limits(q, 0.05) and np.all(robot.manipulability(q) > robot.manipulability_threshold):
            out.append(q)
    return out


def test_the_rail_robot_is_the_panda_pair_on_two_prismatic_joints(rail) -> None:
    panda = qpctrl.load_robot("dual_panda")
    assert (rail.arm_dof, rail.nq) == (8, 16)
    assert rail.arm_joints[0][0] == "r_rail_joint" and rail.arm_joints[1][1:] == panda.arm_joints[1]
    np.testing.assert_allclose(rail.velocity_limit[[0, 8]], 0.5)
    # the rail at 0 is the Panda pair; moving it carries the flange along the base's x axis
    q7 = panda.nominal_q
    q8 = np.concatenate([[0.0], q7[:7], [0.0], q7[7:]])
    np.testing.assert_allclose(rail.flange_poses(q8), panda.flange_poses(q7), atol=1e-12)
    # the map's skeleton of an 8-joint arm is its last seven joints' (the extra one at the base)
    np.testing.assert_allclose(rail.skeleton_points(q8), panda.skeleton_points(q7), atol=1e-12)
    q8[0] = 0.1
    np.testing.assert_allclose(rail.flange_poses(q8)[0, :3, 3] - panda.flange_poses(q7)[0, :3, 3],
                               [0.1, 0.0, 0.0], atol=1e-12)


def test_null_space_and_the_redundant_joints_own_self_motion(rail) -> None:
    """null_space: an orthonormal basis of J's kernel, of dimension 2; the report's null vector
    is N e_j normalised (in that kernel, the joint's share sqrt(N_jj))."""
    for q in _random_near_grasp(rail, 20, 1):
        J = rail.jacobians(q)
        basis = rail.null_space(q)
        assert basis.shape == (2, 8, 2)
        for a in range(2):
            np.testing.assert_allclose(J[a] @ basis[a], 0.0, atol=1e-12)
            np.testing.assert_allclose(basis[a].T @ basis[a], np.eye(2), atol=1e-12)
        for a, rep in enumerate(rail.singularity_report(q, (3, 3))):
            N = basis[a] @ basis[a].T
            np.testing.assert_allclose(rep.null_vector, N[:, 3] / np.linalg.norm(N[:, 3]), atol=1e-12)
            assert rep.redundant_share == pytest.approx(np.sqrt(N[3, 3]), rel=1e-12)


def test_direct_solve_and_back_end_agree(rail) -> None:
    """Both modes on random configurations: the compiled least-norm answer and DAQP's hierarchy
    (direct_solve=False) agree to the back-end's tolerance, and the redundant rates are exact."""
    fast, backend = qpctrl.Controller(rail), qpctrl.Controller(rail, direct_solve=False)
    rng = np.random.default_rng(2)
    worst = 0.0
    for k, q in enumerate(_random_near_grasp(rail, 60, 3)):
        mode = qpctrl.Mode.REDUNDANCY if k % 2 else qpctrl.Mode.COOPERATIVE
        cmd = qpctrl.Command(mode, rng.normal(0.0, 0.02, 6), tuple(rng.uniform(-0.1, 0.1, 2)))
        a, b = fast.step(q, cmd), backend.step(q, cmd)
        assert a.status is b.status is qpctrl.Status.OK
        assert b.solver.path.startswith("native-hierarchy")  # (+polish: level 1 made exact)
        if a.solver.path == "direct" and mode is qpctrl.Mode.REDUNDANCY:
            assert a.qdot[fast.joint_index[0]] == pytest.approx(cmd.redundant_rates[0], abs=1e-12)
            assert a.qdot[8 + fast.joint_index[1]] == pytest.approx(cmd.redundant_rates[1], abs=1e-12)
        worst = max(worst, float(np.abs(a.qdot - b.qdot).max()))
    assert worst < 1e-8, worst


def test_a_binding_bound_goes_to_the_back_end_and_holds(rail) -> None:
    """The rail at its end stop with a carry that asks it to go on: the least-norm answer leaves
    the bounds, so the back-end answers; the answer keeps the bound and the cooperative rows."""
    ctrl = qpctrl.Controller(rail)
    q = rail.nominal_q.copy()
    q[0] = rail.upper[0] - 1e-6  # arm 1's rail, 1 um from its end stop
    twist = np.array([0.05, 0.0, 0.0, 0.0, 0.0, 0.0])  # carry the object forwards (+x)
    tick = ctrl.step(q, qpctrl.Command(qpctrl.Mode.COOPERATIVE, twist))
    assert tick.solver.path != "direct"
    assert tick.status is qpctrl.Status.OK, tick.describe()
    assert np.all(np.isfinite(tick.qdot))
    prob = ctrl.problem(qpctrl.Mode.COOPERATIVE)
    assert np.all(tick.qdot >= prob.lb - 1e-12) and np.all(tick.qdot <= prob.ub + 1e-12)
    assert q[0] + ctrl.dt * tick.qdot[0] <= rail.upper[0]
    assert tick.level_residuals[0] < 1e-6  # level 1 still met: the Panda joints take over


def test_least_norm_law_is_the_ticks_and_the_literal_law_is_another_answer(rail) -> None:
    """With a 2-D null space the robust law's least-norm answer is the tick's; eq. 8 with
    xi = grad w meets the same rows (J x = J x_coop, x_j = cmd) with a larger norm."""
    ctrl = qpctrl.Controller(rail)
    for q in _random_near_grasp(rail, 10, 4):
        ctrl.reset()
        tick = ctrl.step(q, qpctrl.Command(qpctrl.Mode.REDUNDANCY, redundant_rates=(0.1, -0.05)))
        assert tick.solver.path == "direct"
        J_tip = cooperative_kinematics(rail.kinematics(q), ctrl.grasp).J_tip
        for a, cmd in enumerate((0.1, -0.05)):
            sl, j = rail.arm_slice(a), ctrl.joint_index[a]
            robust = redundancy_rates_robust(J_tip[a], np.zeros(8), cmd, j)
            literal = redundancy_rates_literal(J_tip[a], np.zeros(8), cmd, j)
            np.testing.assert_allclose(tick.qdot[sl], robust, atol=1e-12)
            for x in (robust, literal):
                np.testing.assert_allclose(J_tip[a] @ x, 0.0, atol=1e-12)
                assert x[j] == pytest.approx(cmd, abs=1e-12)
            assert np.linalg.norm(robust) <= np.linalg.norm(literal) + 1e-15


def test_redundant_joint_by_name_index_and_auto_on_eight_joints(rail) -> None:
    assert qpctrl.Controller(rail).redundant_joints == ("r_panda_joint3", "l_panda_joint3")
    assert qpctrl.Controller(rail, redundant_joint="rail_joint").joint_index == (0, 0)
    assert qpctrl.Controller(rail, redundant_joint=7).redundant_joints == ("r_panda_joint7",
                                                                           "l_panda_joint7")
    shares = rail.self_motion_shares()
    assert shares.shape == (2, 8) and np.all((shares >= 0.0) & (shares <= 1.0))
    auto = qpctrl.Controller(rail, redundant_joint="auto").joint_index
    assert auto == tuple(int(np.argmax(shares[a])) for a in range(2))
    with pytest.raises(qpctrl.InvalidInput, match="index 8 is out of range.*0..7"):
        qpctrl.Controller(rail, redundant_joint=8)


def test_bad_input_names_the_sizes(rail) -> None:
    ctrl = qpctrl.Controller(rail)
    with pytest.raises(qpctrl.InvalidInput, match="16"):
        ctrl.step(np.zeros(14), qpctrl.Command())
    with pytest.raises(qpctrl.InvalidInput, match="16"):
        rail.flange_poses(np.zeros(14))


def test_the_self_motion_map_traces_the_redundant_joints_own_self_motion(rail) -> None:
    """With two self-motion dimensions the map follows N e_j: the hand stays put, and between
    samples the arm moves along the joint's own self-motion (the tick's least-norm motion)."""
    from qpctrl.selfmotion import self_motion_map

    m = self_motion_map(rail, rail.nominal_q, 1, "panda_joint3", step=np.radians(2.0))
    assert m.method == "continuation" and m.q.shape[1] == 8 and len(m) > 50
    hand = rail.frame_poses(rail.nominal_q, "hand")[1]
    for i in range(0, len(m), 10):
        q = m.configuration(i)
        np.testing.assert_allclose(rail.frame_poses(q, "hand")[1], hand, atol=1e-9)
        if i + 1 < len(m):
            step = m.q[i + 1] - m.q[i]
            own = rail.singularity_report(q, (3, 3))[1].null_vector
            cos = abs(step @ own) / np.linalg.norm(step)
            assert cos > 0.999, (i, cos)  # a chord of the curve N e_j is tangent to


def test_collision_rows_on_eight_joints(rail) -> None:
    """Capsules on every joint (the Panda's seventh is the arm's eighth: point joint8) and a
    redundancy tick that stays exact beside them."""
    ctrl = qpctrl.Controller(rail, collision=True)
    assert ctrl.collision.point_names[-1] == "joint8"
    tick = ctrl.step(rail.nominal_q, qpctrl.Command(qpctrl.Mode.REDUNDANCY, redundant_rates=(0.1, -0.1)))
    assert tick.status is qpctrl.Status.OK
    assert tick.qdot[3] == pytest.approx(0.1, abs=1e-9) and tick.qdot[11] == pytest.approx(-0.1, abs=1e-9)
    G, h = ctrl.collision.inequalities(ctrl.state)
    assert G.shape[1] == 16 and np.all(G @ tick.qdot <= h + 1e-9)
