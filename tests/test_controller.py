"""Controller: binding limits, degradation, failure handling, force control, settings, bad input."""

from __future__ import annotations

import numpy as np
import pytest

import qpctrl
from qpctrl.closed_form import fast_dual_arm_law
from qpctrl.cooperative import cooperative_kinematics, internal_wrench_in_object, tip_wrenches_from_sensors
from qpctrl.description import DUAL_SCENE
from qpctrl.qp import load_problem, make_backend
from qpctrl.qp.problem import SolveResult

Q0 = np.array(DUAL_SCENE.nominal_q)
COOP, RED = qpctrl.Mode.COOPERATIVE, qpctrl.Mode.REDUNDANCY


def _bounds(robot, q, dt=0.001, gamma=0.5):
    lb = np.maximum(-robot.velocity_limit, (robot.lower - q) * gamma / dt)
    ub = np.minimum(robot.velocity_limit, (robot.upper - q) * gamma / dt)
    return lb, ub


def test_public_names():
    for name in ("Controller", "Command", "Mode", "Tick", "Status", "available_solvers"):
        assert name in qpctrl.__all__ and hasattr(qpctrl, name)
    assert qpctrl.available_solvers()[0] == "daqp"


@pytest.mark.parametrize(("direct", "path"), [(True, "direct"), (False, "native-hierarchy")])
def test_first_tick_has_zero_pose_error_and_holds(robot, direct, path):
    ctrl = qpctrl.Controller(robot, direct_solve=direct)
    t = ctrl.step(Q0, qpctrl.Command(COOP))
    assert t.status is qpctrl.Status.OK
    np.testing.assert_allclose(t.qdot, 0.0, atol=1e-12)
    assert t.timings.total > 0 and t.solver.name == "daqp" and t.solver.path.removesuffix("+polish") == path


@pytest.mark.parametrize(("direct", "path", "tol"), [(True, "direct", 1e-12),
                                                     (False, "native-hierarchy", 1e-7)])
def test_redundancy_binding_rate_saturates_like_the_hierarchy(robot, direct, path, tol):
    """S3 asked for 5 rad/s (limit 2): level 1 stays exact, level 2 degrades, and the result is
    the closed form at the rate actually reached (only the S3 bound binds). The direct solve is
    exact; DAQP's degraded model (rho_soft 1e-6) meets level 1 to ~1e-9."""
    ctrl = qpctrl.Controller(robot, direct_solve=direct)
    q = Q0.copy()
    q[4] += 0.3  # move off the stationary point of w
    rates = np.array([5.0, -5.0])
    t = ctrl.step(q, qpctrl.Command(RED, None, rates))
    assert t.solver.path.removesuffix("+polish") == path  # (+polish: level 1 made exact)
    lb, ub = _bounds(robot, q)
    assert np.all(t.qdot >= lb) and np.all(t.qdot <= ub)
    assert t.status is qpctrl.Status.DEGRADED and t.degraded_level == 2
    assert t.level_residuals[0] < 1e-8 and t.residual > 1.0
    reached = t.qdot[[2, 9]]
    assert np.all(np.sign(reached) == np.sign(rates)) and np.all(np.abs(reached) <= 2.0 + 1e-12)
    J_tip = cooperative_kinematics(robot.kinematics(q), ctrl.grasp).J_tip
    ref = fast_dual_arm_law(J_tip, np.zeros(6), np.zeros(6), reached, 2, True)
    np.testing.assert_allclose(t.qdot, ref, atol=tol)
    assert "level 2" in t.message


def test_cooperative_oversized_twist_degrades_level1_within_bounds(robot):
    ctrl = qpctrl.Controller(robot)
    v = np.array([3.0, 0.0, 0.0, 0.0, 0.0, 2.0])
    t = ctrl.step(Q0, qpctrl.Command(COOP, v))
    lb, ub = _bounds(robot, Q0)
    assert t.status is qpctrl.Status.DEGRADED and t.degraded_level == 1 and t.residual > 0.1
    assert np.all(t.qdot >= lb) and np.all(t.qdot <= ub)
    assert np.isclose(np.max(np.abs(t.qdot) / robot.velocity_limit), 1.0)  # some joint saturated


def test_position_limit_binds(robot):
    """A joint a hair from its upper limit cannot cross it in one step."""
    ctrl = qpctrl.Controller(robot)
    q = Q0.copy()
    q[5] = robot.upper[5] - 1e-5  # r_W1
    t = ctrl.step(q, qpctrl.Command(RED, None, (1.0, 0.0)))
    assert q[5] + ctrl.dt * t.qdot[5] <= robot.upper[5]
    lb, ub = _bounds(robot, q)
    assert np.all(t.qdot >= lb) and np.all(t.qdot <= ub)


def test_binding_limits_all_backends(robot):
    q = Q0.copy()
    q[4] += 0.3
    for solver in qpctrl.available_solvers():
        ctrl = qpctrl.Controller(robot, solver=solver)
        t = ctrl.step(q, qpctrl.Command(RED, None, (5.0, -5.0)))
        lb, ub = _bounds(robot, q)
        assert np.all(t.qdot >= lb) and np.all(t.qdot <= ub), solver
        assert t.status is qpctrl.Status.DEGRADED and t.degraded_level == 2, (solver, t.message)
        assert t.level_residuals[0] < 1e-5, solver


def test_pose_feedback_keeps_object_still_over_many_ticks(robot):
    """400 ticks of S3 motion at 1 kHz: the object frame stays put (feedback on 2nd-order drift)."""
    ctrl = qpctrl.Controller(robot)
    q = Q0.copy()
    T0 = cooperative_kinematics(robot.kinematics(q), ctrl.grasp).world_T_object
    for _ in range(400):
        t = ctrl.step(q, qpctrl.Command(RED, None, (0.3, -0.3)))
        q = q + ctrl.dt * t.qdot
    T1 = cooperative_kinematics(robot.kinematics(q), ctrl.grasp).world_T_object
    assert abs(q[2] - Q0[2]) > 0.1
    assert np.linalg.norm(T1[:3, 3] - T0[:3, 3]) < 1e-5


def test_cooperative_twist_is_tracked(robot):
    ctrl = qpctrl.Controller(robot)
    q = Q0.copy()
    v = np.array([0.0, 0.0, 0.05, 0.0, 0.0, 0.0])
    p0 = cooperative_kinematics(robot.kinematics(q), ctrl.grasp).world_T_object[:3, 3]
    for _ in range(200):
        q = q + ctrl.dt * ctrl.step(q, qpctrl.Command(COOP, v)).qdot
    p1 = cooperative_kinematics(robot.kinematics(q), ctrl.grasp).world_T_object[:3, 3]
    np.testing.assert_allclose(p1 - p0, [0.0, 0.0, 0.01], atol=2e-5)


def test_configurable_redundant_joint_per_arm(robot):
    ctrl = qpctrl.Controller(robot, redundant_joint=("r_S3", "S1"))
    assert ctrl.redundant_joints == ("r_S3", "l_S1")
    q = Q0.copy()
    q[4] += 0.3
    q[11] -= 0.3
    t = ctrl.step(q, qpctrl.Command(RED, None, (0.1, 0.05)))
    assert t.qdot[2] == pytest.approx(0.1, abs=1e-10) and t.qdot[7] == pytest.approx(0.05, abs=1e-10)


@pytest.mark.parametrize("joint", ["E1", "r_E1", ("S3", "E1")])
def test_e1_rejected_with_reason(robot, joint):
    with pytest.raises(qpctrl.InvalidInput, match="never takes part in the PA10's self-motion"):
        qpctrl.Controller(robot, redundant_joint=joint)


def test_weak_authority_reported(robot):
    """W1 = 0 (wrist straight): S3 takes no part in the self-motion; the tick names who does."""
    q = Q0.copy()
    q[5] = 0.0
    ctrl = qpctrl.Controller(robot)
    t = ctrl.step(q, qpctrl.Command(RED, None, (0.1, 0.0)))
    assert np.all(np.isfinite(t.qdot))
    weak = t.weak_authority
    assert [w.arm for w in weak] == [0]
    assert weak[0].joint == "r_S3" and weak[0].share < 1e-6
    assert "r_E1" not in weak[0].joints_with_authority and len(weak[0].joints_with_authority) >= 2
    assert "r_S3 has almost no part" in t.describe()
    assert ctrl.step(Q0, qpctrl.Command(RED)).weak_authority == ()
    assert ctrl.step(q, qpctrl.Command(COOP)).weak_authority == ()


class _Broken:
    name, path = "broken", "test"

    def solve(self, problem):
        return SolveResult(None, "exitflag -1", 3, self.path)

    def reset(self):
        pass


class _NaN(_Broken):
    def solve(self, problem):
        return SolveResult(np.full(14, np.nan), "solved", 1, self.path)


class _Raises(_Broken):
    def solve(self, problem):
        raise RuntimeError("solver crashed")


@pytest.mark.parametrize("backend", [_Broken(), _NaN(), _Raises()])
def test_a_failing_backend_falls_back_to_daqp(robot, backend):
    ctrl = qpctrl.Controller(robot, solver=backend, direct_solve=False)
    t = ctrl.step(Q0, qpctrl.Command(RED, None, (0.1, -0.1)))
    assert t.status is qpctrl.Status.OK, t.message
    assert t.solver.path.removesuffix("+polish") == "fallback-native-hierarchy" and t.solver.name == "broken"
    assert t.qdot[2] == pytest.approx(0.1, abs=1e-12) and t.qdot[9] == pytest.approx(-0.1, abs=1e-12)


@pytest.mark.parametrize("backend", [_Broken(), _NaN(), _Raises()])
def test_failure_holds_and_saves_problem(robot, tmp_path, backend, monkeypatch):
    """Only when nothing can answer (the back-end and the DAQP fall-back) is a tick FAILED."""
    from qpctrl.qp import kernel

    monkeypatch.setattr(qpctrl.qp.solving, "make_backend", lambda *a, **k: _Broken())
    ctrl = qpctrl.Controller(robot, solver=backend, failure_dir=tmp_path, direct_solve=False)
    monkeypatch.setattr(kernel, "solve_direct", lambda *a: False)  # and the compiled paths fail
    monkeypatch.setattr(kernel, "bounded_lsq", lambda *a: -1)
    monkeypatch.setattr(kernel, "solve_degraded", lambda *a: 0)
    before = ctrl.step(Q0, qpctrl.Command(COOP))  # captures the references... then fails
    assert before.status is qpctrl.Status.FAILED and ctrl.object_reference is None
    t = ctrl.step(Q0, qpctrl.Command(RED, None, (0.1, -0.1)))
    assert t.status is qpctrl.Status.FAILED
    np.testing.assert_array_equal(t.qdot, np.zeros(14))
    assert t.failure_path is not None and t.failure_path.exists()
    data = np.load(t.failure_path)
    assert str(data["mode"]) == "redundancy" and data["q"].shape == (14,)
    replay = make_backend("daqp").solve(load_problem(t.failure_path))  # replay with a real solver
    assert replay.x is not None and abs(replay.x[2] - 0.1) < 1e-10


# -- internal force -------------------------------------------------------------------------------


def _sensor_readings(robot, ctrl, q, squeeze):
    """Sensor-frame readings (MuJoCo convention: arm on tool) for an internal squeeze [N] along x_a."""
    kin = robot.kinematics(q)
    ck = cooperative_kinematics(kin, ctrl.grasp)
    xa = ck.world_T_object[:3, 0]
    tips = np.zeros((2, 6))
    tips[0, :3], tips[1, :3] = squeeze * xa, -squeeze * xa  # h_1 - h_2 = 2 squeeze x_a
    readings = np.zeros((2, 6))
    for a in range(2):
        R = kin.world_T_ft[a, :3, :3]
        unit = np.zeros((2, 6))
        # invert the (linear) conversion numerically, column by column
        M = np.zeros((6, 6))
        base = tip_wrenches_from_sensors(unit, kin.world_T_ft, ck.world_T_tip[:, :3, 3])[a]
        for k in range(6):
            e = np.zeros((2, 6))
            e[a, k] = 1.0
            M[:, k] = tip_wrenches_from_sensors(e, kin.world_T_ft, ck.world_T_tip[:, :3, 3])[a] - base
        readings[a] = np.linalg.solve(M, tips[a] - base)
        assert R.shape == (3, 3)
    h_r = internal_wrench_in_object(
        tip_wrenches_from_sensors(readings, kin.world_T_ft, ck.world_T_tip[:, :3, 3]),
        ck.world_T_object[:3, :3])
    return readings, h_r


def test_force_control_squeezes_when_force_is_low(robot):
    ctrl = qpctrl.Controller(robot, kf=0.001)
    readings, h_r = _sensor_readings(robot, ctrl, Q0, 30.0)
    assert h_r[0] == pytest.approx(30.0, abs=1e-9)
    t = ctrl.step(Q0, qpctrl.Command(COOP), wrenches=readings)
    np.testing.assert_allclose(t.h_r, h_r, atol=1e-9)
    ck = cooperative_kinematics(robot.kinematics(Q0), ctrl.grasp)
    v_r = ck.J_c[6:] @ t.qdot
    R_a = ck.world_T_object[:3, :3]
    np.testing.assert_allclose(R_a.T @ v_r[:3], [0.001 * (50 - 30), 0, 0], atol=1e-9)
    np.testing.assert_allclose(ck.J_c[:6] @ t.qdot, 0.0, atol=1e-9)  # the object does not move
    # too much force: open up
    readings, _ = _sensor_readings(robot, ctrl, Q0, 70.0)
    t = ctrl.step(Q0, qpctrl.Command(COOP), wrenches=readings)
    assert (R_a.T @ (ck.J_c[6:9] @ t.qdot))[0] == pytest.approx(-0.02, abs=1e-9)


def test_relative_mode_switch_and_setpoint(robot):
    ctrl = qpctrl.Controller(robot)
    assert ctrl.relative_mode == ("force",) * 6
    readings, _ = _sensor_readings(robot, ctrl, Q0, 30.0)
    ctrl.set_relative_mode("position")
    t = ctrl.step(Q0, qpctrl.Command(COOP), wrenches=readings)
    np.testing.assert_allclose(t.qdot, 0.0, atol=1e-12)  # position-held: forces ignored
    ctrl.set_relative_mode(("force", "position", "position", "position", "position", "position"))
    ctrl.set_internal_force([30.0, 0, 0, 0, 0, 0])
    t = ctrl.step(Q0, qpctrl.Command(COOP), wrenches=readings)
    np.testing.assert_allclose(t.qdot, 0.0, atol=1e-10)  # at the setpoint
    np.testing.assert_allclose(ctrl.internal_force, [30.0, 0, 0, 0, 0, 0])


def test_reset_recaptures_references(robot):
    ctrl = qpctrl.Controller(robot)
    ctrl.step(Q0, qpctrl.Command(COOP))
    q = Q0 + 0.01
    assert np.max(np.abs(ctrl.step(q, qpctrl.Command(COOP)).qdot)) > 1e-3  # pulls back
    ctrl.reset()
    np.testing.assert_allclose(ctrl.step(q, qpctrl.Command(COOP)).qdot, 0.0, atol=1e-10)


# -- bad input --------------------------------------------------------------------------------------


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"solver": "nope"}, "accepted values: daqp"),
    ({"qp_path": "slow"}, "accepted values: fast, generic"),
    ({"redundant_joint": "S9"}, "accepted values: S1, S2, S3, E2, W1, W2"),
    ({"redundant_joint": ("S3",)}, "one per arm"),
    ({"dt": 0.0}, "dt"),
    ({"dt": -1.0}, "dt"),
    ({"dt": float("nan")}, "dt"),
    ({"kp": 2000.0}, "kp \\* dt"),
    ({"relative_mode": "forse"}, "accepted values: force, position"),
    ({"relative_mode": ("force",) * 5}, "sequence of 6"),
    ({"internal_force": [50.0, 0.0]}, "internal_force"),
    ({"kf": -1.0}, "kf"),
    ({"position_gamma": 1.5}, "position_gamma"),
    ({"sensor_sign": 2.0}, "sensor_sign"),
])
def test_bad_constructor_arguments(robot, kwargs, match):
    with pytest.raises(qpctrl.QpctrlError, match=match) as err:
        qpctrl.Controller(robot, **kwargs)
    assert isinstance(err.value, ValueError)


def test_bad_robot():
    with pytest.raises(qpctrl.InvalidInput, match="DualArm"):
        qpctrl.Controller("dual_pa10")


@pytest.mark.parametrize(("q", "cmd", "wrenches", "match"), [
    (np.full(14, np.nan), qpctrl.Command(COOP), None, "q must be finite"),
    (np.zeros(13), qpctrl.Command(COOP), None, "q must have shape"),
    ([0.0] * 13 + [np.inf], qpctrl.Command(COOP), None, "q must be finite"),
    ("abc", qpctrl.Command(COOP), None, "q must be"),
    (Q0, qpctrl.Command(COOP, [0.0] * 5), None, "object_twist must have shape"),
    (Q0, qpctrl.Command(COOP, [np.nan] * 6), None, "object_twist must be finite"),
    (Q0, qpctrl.Command(RED, None, (0.1,)), None, "redundant_rates must have shape"),
    (Q0, qpctrl.Command(RED, None, (0.1, np.inf)), None, "redundant_rates must be finite"),
    (Q0, qpctrl.Command(COOP), np.zeros((2, 5)), "wrenches must have shape"),
    (Q0, qpctrl.Command(COOP), np.full((2, 6), np.nan), "wrenches must be finite"),
    (Q0, qpctrl.Command("cooperative"), None, "command.mode must be a qpctrl.Mode"),
    (Q0, "go", None, "command must be a qpctrl.Command"),
])
def test_bad_step_input(robot, q, cmd, wrenches, match):
    ctrl = qpctrl.Controller(robot)
    with pytest.raises(qpctrl.InvalidInput, match=match) as err:
        ctrl.step(q, cmd, wrenches)
    assert isinstance(err.value, ValueError) and isinstance(err.value, qpctrl.QpctrlError)


def test_state_at_then_reuse_runs_one_pass_and_the_same_tick(robot):
    q = np.array(DUAL_SCENE.nominal_q)
    cmd = qpctrl.Command(qpctrl.Mode.REDUNDANCY, redundant_rates=(0.1, -0.1))
    plain = qpctrl.Controller(robot)  # the same ticks without reuse
    reference = plain.step(q, cmd)
    ctrl = qpctrl.Controller(robot)
    # the passes the state counts (TickState.update's, and those of the common tick's one
    # compiled call, qpctrl.qp.tick_kernel)
    start = ctrl.state.passes
    state = ctrl.state_at(q)
    assert state is ctrl.state and np.array_equal(state.q, q)
    tick = ctrl.step(q, cmd, reuse_state=True)
    assert ctrl.state.passes - start == 1  # read before the tick, reused by it
    np.testing.assert_array_equal(tick.qdot, reference.qdot)
    # a state elsewhere is not reused: the tick still runs its pass at its own q
    q2 = q + 1e-3
    tick2 = ctrl.step(q2, cmd, reuse_state=True)
    assert ctrl.state.passes - start == 2 and np.array_equal(ctrl.state.q, q2)
    np.testing.assert_array_equal(tick2.qdot, plain.step(q2, cmd).qdot)
    ctrl.state_at(q2)  # already there: no pass
    assert ctrl.state.passes - start == 2
    with pytest.raises(qpctrl.InvalidInput, match="q must be finite"):
        ctrl.state_at(np.full(14, np.nan))


def test_set_redundant_joint_moves_the_rows_the_limits_and_the_report(robot):
    q = np.array(DUAL_SCENE.nominal_q)
    ctrl = qpctrl.Controller(robot, authority_threshold=1.0)  # every arm reported as "weak"
    cmd = qpctrl.Command(qpctrl.Mode.REDUNDANCY, redundant_rates=(0.002, -0.002))
    assert [w.joint for w in ctrl.step(q, cmd).weak_authority] == ["r_S3", "l_S3"]
    assert ctrl.set_redundant_joint(("S2", "W1")) == ("r_S2", "l_W1")
    assert ctrl.joint_index == (1, 5)
    tick = ctrl.step(q, cmd)
    assert tick.status is qpctrl.Status.OK
    assert tick.qdot[1] == pytest.approx(0.002, abs=1e-12)
    assert tick.qdot[7 + 5] == pytest.approx(-0.002, abs=1e-12)
    assert [w.joint for w in tick.weak_authority] == ["r_S2", "l_W1"]
    with pytest.raises(qpctrl.InvalidInput, match="E1"):
        ctrl.set_redundant_joint("E1")
    assert ctrl.joint_index == (1, 5)  # a refused joint changes nothing
