"""Issue 19: the grasp comes first (level 1a above 1b), limits are approached braking, and every
degraded tick says which level, why and which joint.

References are independent of the kernels: SciPy's BVLS for level 1a, a qpsolvers QP (quadprog or
DAQP) with 1a's optimum as equality rows for level 1b, and a brute-force discrete braking sequence.
"""

from __future__ import annotations

import numpy as np
import pytest
import qpsolvers
from scipy.optimize import lsq_linear

import qpctrl
from qpctrl.description import DUAL_SCENE
from qpctrl.qp import kernel
from qpctrl.qp.problem import level_residuals
from qpctrl.qp.solving import solve

Q0 = np.array(DUAL_SCENE.nominal_q)
COOP, RED = qpctrl.Mode.COOPERATIVE, qpctrl.Mode.REDUNDANCY
_REF = "quadprog" if "quadprog" in qpsolvers.available_solvers else "daqp"
E2 = 4  # r_E2


def _tips_relative(robot, ctrl, q):
    """The grasp's relative pose: tip 2's pose in tip 1's frame (4, 4)."""
    from qpctrl.cooperative import cooperative_kinematics

    T = cooperative_kinematics(robot.kinematics(q), ctrl.grasp).world_T_tip
    return np.linalg.inv(T[0]) @ T[1]


def _reference_1b(prob, damping=0.0, x_out=None):
    """Level 1b's optimal residual inside level 1a's optimum (1a by BVLS, then a QP); with
    ``damping`` the damped least squares ``||A_1b x - b||^2 + lam^2 ||x||^2``, ``lam = damping
    * rms column norm of A_1b`` (ControllerParams.degraded_damping's definition)."""
    A1a, b1a, A1b, b1b = prob.A[:6], prob.b[:6], prob.A[6:12], prob.b[6:12]
    x1a = lsq_linear(A1a, b1a, bounds=(prob.lb, prob.ub), method="bvls", tol=1e-15).x
    lam2 = damping ** 2 * float(np.sum(A1b ** 2)) / A1b.shape[1]
    x = qpsolvers.solve_qp(A1b.T @ A1b + (lam2 + 1e-13) * np.eye(14), -(A1b.T @ b1b), A=A1a,
                           b=A1a @ x1a, lb=prob.lb, ub=prob.ub, solver=_REF)
    if x_out is not None:
        x_out[:] = x
    return float(np.linalg.norm(A1a @ x1a - b1a)), float(np.linalg.norm(A1b @ x - b1b))


@pytest.fixture(scope="module")
def carry(robot):
    """A carry the arms cannot follow, r_E2 at its upper limit and pushed against it, the object
    twist 1.5 times the speed at which the tick first degrades: 150 ticks of 10 ms.

    (With one joint at its limit a 7-joint arm can still follow any twist: its six other joints
    take over; the speed is what makes the carry infeasible.)
    """
    q = Q0.copy()
    q[E2] = robot.upper[E2] - 1e-4
    best = None
    for axis in range(3):  # the carry direction that drives E2 up hardest
        for sign in (1.0, -1.0):
            v = np.zeros(6)
            v[axis] = 0.05 * sign
            free = qpctrl.Controller(robot, dt=0.01, position_gamma=1.0).step(q, qpctrl.Command(COOP, v))
            if best is None or free.qdot[E2] > best[0]:
                best = (free.qdot[E2], v)
    v = best[1]
    for _ in range(8):
        probe = qpctrl.Controller(robot, dt=0.01).step(q, qpctrl.Command(COOP, v))
        if probe.status is qpctrl.Status.DEGRADED:
            break
        v = 2.0 * v
    v = 1.5 * v
    ctrl = qpctrl.Controller(robot, dt=0.01, degraded_damping=0.0)  # the exact least squares
    rel0 = _tips_relative(robot, ctrl, q)
    ticks, probs = [], []
    q_old = q.copy()  # the old tick: one least-squares level of all 12 rows (A_1 x unique)
    old = qpctrl.Controller(robot, dt=0.01)
    for k in range(150):
        tick = ctrl.step(q, qpctrl.Command(COOP, v))
        ticks.append(tick)
        if k % 15 == 5:
            probs.append((tick, ctrl.problem(COOP).copy()))
        q = q + ctrl.dt * tick.qdot
        old.step(q_old, qpctrl.Command(COOP, v))
        p = old.problem(COOP)
        x = lsq_linear(p.A[:12], p.b[:12], bounds=(p.lb, p.ub), method="bvls", tol=1e-15).x
        q_old = q_old + old.dt * np.clip(x, p.lb, p.ub)
    return dict(ticks=ticks, probs=probs, q=q, rel0=rel0, rel1=_tips_relative(robot, ctrl, q),
                rel_old=_tips_relative(robot, old, q_old), v=v, ctrl=ctrl)


def test_an_infeasible_carry_keeps_the_grasp_exact(robot, carry):
    ticks = carry["ticks"]
    degraded = [t for t in ticks if t.status is qpctrl.Status.DEGRADED]
    assert len(degraded) >= 100, [t.status for t in ticks]  # the carry really is out of reach
    assert {t.degraded_level_name for t in degraded} == {"1b"}
    r1a = max(t.level_residual("1a") for t in ticks)
    assert r1a < 1e-11, r1a  # the relative rows at rounding size [m/s, rad/s]
    assert min(t.level_residual("1b") for t in degraded) > 1e-3  # the object's motion gave way
    assert all(t.binding_joints for t in degraded)  # each one names the joints that bind
    # the grasp's relative pose after 1.5 s of a carry that cannot be followed: only the Euler
    # integration's second-order drift (10 ms ticks at up to the velocity limits), which the
    # relative pose feedback holds; one least-squares level let the grasp give way by far more
    drift = [np.linalg.norm((carry[k] @ np.linalg.inv(carry["rel0"]))[:3, 3])
             for k in ("rel1", "rel_old")]
    print(f"relative drift: 1a above 1b {drift[0] * 1e3:.3f} mm, one level {drift[1] * 1e3:.3f} mm; "
          f"1a residual {r1a:.2e} m/s")
    assert drift[0] < 0.1 * drift[1], drift
    assert carry["q"][E2] <= robot.upper[E2]


def test_the_degraded_object_rows_are_their_bounded_least_squares_optimum(carry):
    checked = 0
    for tick, prob in carry["probs"]:
        if tick.status is not qpctrl.Status.DEGRADED:
            continue
        r1a, r1b = _reference_1b(prob)
        assert r1a < 1e-9
        assert tick.level_residual("1b") == pytest.approx(r1b, rel=1e-7), (tick.explain(), r1b)
        # one least-squares level of all 12 rows (the old tick) lets the grasp give way here
        joint = lsq_linear(prob.A[:12], prob.b[:12], bounds=(prob.lb, prob.ub), method="bvls",
                           tol=1e-15).x
        assert np.linalg.norm(prob.A[:6] @ joint - prob.b[:6]) > 1e-4
        checked += 1
    assert checked >= 5


def test_every_back_end_meets_the_grasp_first(robot, carry):
    """The back-ends see 1a and 1b as two levels of their hierarchy (direct solve off)."""
    q = carry["q"]
    prob_ref = None
    for solver in [s for s in qpctrl.available_solvers() if s in ("daqp", "proxqp", "osqp",
                                                                   "quadprog", "piqp")]:
        ctrl = qpctrl.Controller(robot, solver=solver, dt=0.01, direct_solve=False)
        tick = ctrl.step(q, qpctrl.Command(COOP, carry["v"]))
        assert tick.degraded_level_name == "1b", (solver, tick.explain())
        assert tick.level_residual("1a") < 1e-9, (solver, tick.level_residuals)
        if prob_ref is None:  # (the default damping: the back-end's second stage inside it)
            prob_ref = _reference_1b(ctrl.problem(COOP), ctrl.params.degraded_damping)
        assert tick.level_residual("1b") == pytest.approx(prob_ref[1], rel=1e-5), solver


def test_a_damped_degraded_tick_is_the_damped_least_squares_optimum(carry):
    """With the default damping (ControllerParams.degraded_damping) a degraded tick's answer is
    the damped least squares of 1b inside 1a's optimum, against an independent QP; where the
    exact one runs joints at their velocity limits the damped one stays well inside them."""
    damping = qpctrl.ControllerParams().degraded_damping
    assert damping > 0.0
    checked = 0
    for tick, prob in carry["probs"]:
        if tick.status is not qpctrl.Status.DEGRADED:
            continue
        sol = solve(prob.copy(), "daqp", degraded_damping=damping)
        x_ref = np.empty(14)
        r1a, r1b = _reference_1b(prob, damping, x_ref)
        res = level_residuals(prob, sol.qdot)
        assert res[0] < 1e-11, res  # the grasp first, exactly
        assert res[1] == pytest.approx(r1b, rel=1e-6), (res, r1b)
        np.testing.assert_allclose(sol.qdot, x_ref, rtol=0, atol=1e-6)
        # more residual than the exact optimum, far less speed
        assert res[1] >= tick.level_residual("1b") - 1e-12
        assert np.abs(sol.qdot).max() < np.abs(tick.qdot).max()
        checked += 1
    assert checked >= 5


def test_a_degraded_tick_explains_itself(carry):
    tick = next(t for t in carry["ticks"] if t.status is qpctrl.Status.DEGRADED)
    assert tick.degraded_level == 1 and tick.degraded_level_name == "1b"
    assert tick.level_names == ("1a", "1b")
    vmax = carry["ctrl"].robot.velocity_limit
    names = carry["ctrl"].robot.joint_names
    for b in tick.binding_joints:  # at a bound: here the velocity limits
        assert b.name == names[b.index] and b.qdot == tick.qdot[b.index]
        assert (b.limit, b.side) == ("velocity", "upper" if b.qdot > 0 else "lower")
        assert abs(b.qdot) == pytest.approx(vmax[b.index], rel=1e-12)
    free = [i for i in range(14) if abs(tick.qdot[i]) < 0.999 * vmax[i]]
    assert not set(free) & {b.index for b in tick.binding_joints}
    b = tick.binding_joints[0]
    line = tick.explain()
    assert "level 1b" in line and f"{b.name} ({b.side} velocity bound" in line and "1a met" in line
    assert "\n" not in line and tick.residual == tick.level_residual("1b")
    ok = carry["ctrl"].step(Q0, qpctrl.Command(COOP))
    assert ok.explain() == "" and ok.binding_joints == () and ok.level_residual("2") == 0.0
    with pytest.raises(qpctrl.QpctrlError, match="unknown level '3'"):
        ok.level_residual("3")


# -- braking ----------------------------------------------------------------------------------

def test_braking_speed_is_the_fastest_stoppable_approach():
    """Brute force: from the bound's speed, slowing by a dt a tick stops within d; from a bit
    more it does not."""
    rng = np.random.default_rng(3)

    def stopping_distance(v, a, dt):
        s = 0.0
        while v > 0.0:
            s += dt * v
            v -= a * dt
        return s

    for _ in range(300):
        a, dt = rng.uniform(0.5, 50.0), rng.choice([0.001, 0.01])
        d = rng.uniform(0.0, 1.0) ** 3
        v = kernel.braking_speed(d, a, dt)
        assert v <= np.sqrt(2 * a * d) + 1e-15
        assert stopping_distance(v, a, dt) <= d * (1 + 1e-9) + 1e-15
        assert stopping_distance(v * (1 + 1e-6) + 1e-12, a, dt) > d
    assert kernel.braking_speed(0.0, 5.0, 0.01) == 0.0 and kernel.braking_speed(-1.0, 5.0, 0.01) == 0.0
    assert kernel.braking_speed(0.1, np.inf, 0.01) == np.inf


def _self_motion_into_a_limit(robot, ticks=6000):
    """Arm 1's S3 at -2 rad/s for 6 s at 1 kHz: the self-motion runs r_E2 into its upper limit."""
    ctrl = qpctrl.Controller(robot, dt=0.001)
    q = Q0.copy()
    T0 = robot.flange_poses(q)
    qs, vs, res = [], [], []
    for _ in range(ticks):
        tick = ctrl.step(q, qpctrl.Command(RED, None, (-2.0, 0.0)))
        q = q + ctrl.dt * tick.qdot
        qs.append(q), vs.append(tick.qdot), res.append(tick.level_residuals[:2])
    drift = np.abs(robot.flange_poses(q) - T0).max()
    return np.array(qs), np.array(vs), np.array(res), drift, tick


def test_a_blocked_self_motion_brakes_smoothly_to_rest_on_the_limit(robot):
    qs, vs, res, drift, last = _self_motion_into_a_limit(robot)
    assert np.all(qs <= robot.upper) and np.all(qs >= robot.lower)  # never past a limit
    assert robot.upper[E2] - qs[-1, E2] < 1e-6  # r_E2 ended on its limit ...
    assert abs(vs[-1, E2]) < 1e-6 and np.abs(vs[-1]).max() < 1e-5  # ... and the motion at rest
    a_dt = robot.deceleration_limit[E2] * 1e-3
    steps = np.abs(np.diff(vs[1:, E2]))  # (the first tick starts from rest)
    assert steps.max() <= a_dt + 1e-9, (steps.max(), a_dt)
    assert res.max() < 1e-12 and drift < 1e-9  # the hands stayed still
    assert last.degraded_level_name == "2" and "r_E2" in last.binding_joint_names
    # without the braking bound the same motion stops in a few ticks, steps far above a dt
    fast = robot.copy()
    fast.deceleration_limit = np.full(14, np.inf)
    _, vs_free, _, _, _ = _self_motion_into_a_limit(fast)
    assert np.abs(np.diff(vs_free[1:, E2])).max() > 5 * a_dt


def test_the_spec_sets_the_deceleration(robot, tmp_path):
    np.testing.assert_allclose(robot.deceleration_limit, robot.velocity_limit / 0.2)
    from qpctrl.spec import load_spec

    src = (qpctrl._paths.models_dir() / "dual_pa10" / "dual_pa10.toml").read_text()
    model_dir = qpctrl._paths.models_dir() / "dual_pa10"
    src = src.replace('model = "dual_pa10.urdf"', f'model = "{model_dir / "dual_pa10.urdf"}"')
    grip = "finger_length = 0.1 }\n"
    assert src.count(grip) == 2

    def with_limits(first: str, second: str) -> str:
        a, b, c = src.split(grip)
        return a + grip + f"limits = {{ deceleration = {first} }}\n" + b + grip + \
            (f"limits = {{ deceleration = {second} }}\n" if second else "") + c

    spec = tmp_path / "decel.toml"
    spec.write_text(with_limits("3.0", "[1, 2, 3, 4, 5, 6, 7]"))
    r = qpctrl.load_robot(spec)
    np.testing.assert_allclose(r.deceleration_limit, [3.0] * 7 + [1, 2, 3, 4, 5, 6, 7])
    spec.write_text(with_limits("0", ""))
    with pytest.raises(qpctrl.ModelError, match=r"arms\[0\].limits.deceleration.*> 0"):
        load_spec(spec)
