"""Strict priorities when level 1 is out of reach, bounded back-ends, and ticks that never poison.

Level 1 is two strict levels, 1a (the relative rows, rows 0..5) above 1b (the absolute rows,
rows 6..11). The reference for level 1a is an independent bounded least-squares solve (SciPy's
BVLS), for level 1b an independent QP (quadprog or DAQP through qpsolvers) with 1a's optimum as
equality rows, and for the levels below an independent QP restricted to level 1's optimal set.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
import qpsolvers
from scipy.optimize import lsq_linear

import qpctrl
from qpctrl.description import DUAL_SCENE

DATA = Path(__file__).parent / "data"
Q0 = np.array(DUAL_SCENE.nominal_q)
COOP, RED = qpctrl.Mode.COOPERATIVE, qpctrl.Mode.REDUNDANCY
# (solver, direct_solve, level-1 relative tolerance): the default path to 1e-9 (issue), the
# back-ends to their own accuracy on the reachable second stage
BACKENDS = [("daqp", True, 1e-9), ("daqp", False, 1e-9)] + [
    (s, False, tol) for s, tol in (("proxqp", 1e-6), ("osqp", 1e-5), ("quadprog", 1e-9),
                                  ("clarabel", 1e-6), ("piqp", 1e-6))
    if s in qpctrl.available_solvers()]
N_TICKS = {True: 1000, False: 1000}


def _oversized_ticks(robot, seed):
    """Random configurations with object twists the velocity bounds may not allow."""
    rng = np.random.default_rng(seed)
    while True:
        q = Q0 + rng.uniform(-0.4, 0.4, 14)
        if robot.within_limits(q, 0.02) and np.all(robot.manipulability(q) >= 0.05):
            yield q, qpctrl.Command(COOP, rng.normal(0.0, 1.0, 6) * rng.choice([0.5, 2.0, 8.0]))


_REF_SOLVER = "quadprog" if "quadprog" in qpsolvers.available_solvers else "daqp"


def _level1_optima(prob, damping=0.0):
    """(1a's optimal residual, 1b's optimal residual inside 1a's optimum, A_1 x* (12,)); with
    ``damping`` 1b's damped least squares (``lam = damping`` times the rms column norm of its
    rows, as ControllerParams.degraded_damping defines it)."""
    A1a, b1a, A1b, b1b = prob.A[:6], prob.b[:6], prob.A[6:12], prob.b[6:12]
    ref = lsq_linear(A1a, b1a, bounds=(prob.lb, prob.ub), method="bvls", tol=1e-15)
    t1a = A1a @ ref.x
    lam2 = damping ** 2 * float(np.sum(A1b ** 2)) / A1b.shape[1]
    x = qpsolvers.solve_qp(A1b.T @ A1b + (lam2 + 1e-13) * np.eye(14), -(A1b.T @ b1b), A=A1a,
                           b=t1a, lb=prob.lb, ub=prob.ub, solver=_REF_SOLVER)
    assert x is not None
    x = np.clip(x, prob.lb, prob.ub)  # (so that A_1 x is exactly reachable)
    return (float(np.linalg.norm(t1a - b1a)), float(np.linalg.norm(A1b @ x - b1b)), prob.A[:12] @ x)


def _level1_optimum(prob, damping=0.0):
    """The optimal residual of the first level of level 1 that cannot be met, and A_1 x*
    (the damping acts on 1b alone, where 1a is met)."""
    r1a, r1b, targets = _level1_optima(prob)
    if r1a <= 1e-9 and damping > 0.0:
        r1a, r1b, targets = _level1_optima(prob, damping)
    return (r1a if r1a > 1e-9 else r1b), targets


def _min_norm_inside(prob, targets):
    """min ||x|| s.t. A_1 x = targets, lb <= x <= ub, by an independent QP solver."""
    solver = "quadprog" if "quadprog" in qpsolvers.available_solvers else "daqp"
    x = qpsolvers.solve_qp(np.eye(14), np.zeros(14), A=prob.A[:12], b=targets, lb=prob.lb,
                           ub=prob.ub, solver=solver)
    return None if x is None else float(np.linalg.norm(x))


@pytest.mark.parametrize(("solver", "direct", "tol"), BACKENDS,
                         ids=[f"{s}-{'direct' if d else 'backend'}" for s, d, _ in BACKENDS])
def test_degraded_level1_is_the_bounded_least_squares_optimum(robot, solver, direct, tol):
    """(Undamped, ``degraded_damping=0``: the exact bounded least squares; the default damped
    one is checked against its own reference in tests/test_grasp_first.py.)"""
    ctrl = qpctrl.Controller(robot, solver=solver, direct_solve=direct, degraded_damping=0.0)
    n = N_TICKS[direct] if solver == "daqp" else 200
    worst, degraded, checked_norm = 0.0, 0, 0
    for q, cmd in _oversized_ticks(robot, 11):
        ctrl.reset(keep_warm_start=True)
        tick = ctrl.step(q, cmd)
        prob = ctrl.problem(cmd.mode)
        assert np.all(tick.qdot >= prob.lb) and np.all(tick.qdot <= prob.ub)  # bounds exact
        if tick.status is qpctrl.Status.OK:
            continue
        assert tick.status is qpctrl.Status.DEGRADED and tick.degraded_level == 1, tick.describe()
        r1a, r1b, targets = _level1_optima(prob)
        # the grasp first: 1a at its own optimum (0 here: the relative rows alone are reachable),
        # then the object's rows at their optimum inside it
        assert r1a < 1e-9 and tick.level_residuals[0] < 1e-9, (r1a, tick.level_residuals)
        assert tick.degraded_level_name == "1b"
        worst = max(worst, abs(tick.level_residuals[1] - r1b) / r1b)
        if degraded % 10 == 0:  # level 3 optimised only inside level 1's optimum
            ref = _min_norm_inside(prob, targets)
            if ref is not None:
                assert np.linalg.norm(tick.qdot) <= ref * (1 + 1e-6) + 1e-9
                checked_norm += 1
        degraded += 1
        if degraded == n:
            break
    assert worst <= tol, worst
    assert checked_norm >= n // 40


def test_the_issue_example_reaches_the_optimum_on_the_default_path(robot):
    ctrl = qpctrl.Controller(robot, degraded_damping=0.0)
    tick = ctrl.step(Q0, qpctrl.Command(COOP, [0.5, 0.5, 0.5, 1, 1, 1]))
    r_opt, _ = _level1_optimum(ctrl.problem(COOP))
    assert tick.solver.path == "direct+bounded-lsq"
    # (0.2919 when level 1 was one least-squares level: the grasp then gave way too)
    assert tick.residual == pytest.approx(r_opt, rel=1e-9) and r_opt == pytest.approx(0.3262, abs=1e-4)
    assert tick.degraded_level_name == "1b" and tick.level_residuals[0] < 1e-12
    # the default, damped: its own optimum, a little more residual for less speed
    damped = qpctrl.Controller(robot)
    tick_d = damped.step(Q0, qpctrl.Command(COOP, [0.5, 0.5, 0.5, 1, 1, 1]))
    r_d, _ = _level1_optimum(damped.problem(COOP), damped.params.degraded_damping)
    assert tick_d.solver.path == "direct+bounded-lsq" and tick_d.level_residuals[0] < 1e-12
    assert tick_d.residual == pytest.approx(r_d, rel=1e-7) and r_opt <= r_d < 1.2 * r_opt
    assert np.linalg.norm(tick_d.qdot) < np.linalg.norm(tick.qdot)


@pytest.mark.parametrize(("case", "solver"), [("proxqp_slow_tick", "proxqp"),
                                              ("clarabel_stall_tick", "clarabel")])
@pytest.mark.parametrize("direct", [True, False])
@pytest.mark.parametrize("qp_path", ["fast", "generic"])
def test_fuzzed_ticks_are_answered_in_bounded_time(robot, case, solver, direct, qp_path):
    """Found by fuzzing: proxqp took 41-80 s on the first, clarabel answered FAILED on the
    second (and froze the arms for 1389 ticks along a trajectory)."""
    if solver not in qpctrl.available_solvers():
        pytest.skip(f"{solver} is not installed")
    d = np.load(DATA / f"{case}.npz")
    ctrl = qpctrl.Controller(robot, solver=solver, direct_solve=direct, qp_path=qp_path)
    cmd = qpctrl.Command(qpctrl.Mode(str(d["mode"])), d["twist"], tuple(d["rates"]))
    t0 = time.perf_counter()
    tick = ctrl.step(d["q"], cmd, d["w"] if bool(d["has_w"]) else None)
    elapsed = time.perf_counter() - t0
    assert elapsed < 2.0, f"{elapsed:.1f} s"  # a hang guard, not a benchmark (budget 10 ms)
    assert tick.status is qpctrl.Status.DEGRADED, tick.describe()
    r_opt, _ = _level1_optimum(ctrl.problem(cmd.mode), ctrl.params.degraded_damping)
    assert tick.residual == pytest.approx(r_opt, rel=1e-6)


def test_huge_entries_never_reach_an_external_solver(robot):
    """Wrenches of 1e40 N made OSQP raise its own exception; now the compiled path answers."""
    calls = []

    class Spy:
        name, path = "spy", "test"

        def solve(self, problem):
            calls.append(float(np.max(np.abs(problem.packed))))
            raise RuntimeError("a solver that cannot take this problem")

        def reset(self):
            pass

    ctrl = qpctrl.Controller(robot, solver=Spy(), direct_solve=False)
    tick = ctrl.step(Q0, qpctrl.Command(COOP), np.full((2, 6), 1e15))
    assert max(calls, default=0.0) <= 1e12  # only the reachable second stage reached it
    assert tick.status is qpctrl.Status.DEGRADED and np.all(np.isfinite(tick.qdot))
    assert tick.solver.path.endswith("bounded-lsq"), tick.solver  # level 1's optimum, staged


def test_an_absurd_command_is_rejected_and_poisons_nothing(robot):
    ctrl = qpctrl.Controller(robot)
    ok = ctrl.step(Q0, qpctrl.Command(COOP, [0.01, 0, 0, 0, 0, 0]))
    ref = ctrl.object_reference.copy()
    for twist in ([1e200, 0, 0, 0, 0, 0], [0, 0, 0, 0, 0, -1e5]):
        with pytest.raises(qpctrl.QpctrlError, match="object_twist .* beyond physical sense"):
            ctrl.step(Q0, qpctrl.Command(COOP, twist))
    with pytest.raises(ValueError, match="redundant_rates .* at most 200"):
        ctrl.step(Q0, qpctrl.Command(RED, None, (1e6, 0.0)))
    np.testing.assert_array_equal(ctrl.object_reference, ref)
    again = ctrl.step(Q0, qpctrl.Command(COOP, [0.01, 0, 0, 0, 0, 0]))
    assert ok.status is again.status is qpctrl.Status.OK


def _break_everything(monkeypatch, ctrl):
    """Every path fails: the back-end, the DAQP fall-back and the compiled solves."""
    class Broken:
        name, path = "broken", "test"

        def solve(self, problem):
            raise RuntimeError("boom")

        def reset(self):
            pass

    from qpctrl.qp import kernel

    monkeypatch.setattr(ctrl.solver, "backend", Broken())
    monkeypatch.setattr(qpctrl.qp.solving, "make_backend", lambda *a, **k: Broken())
    monkeypatch.setattr(kernel, "solve_direct", lambda *a: False)
    # the tick from its parts (whose direct solve is the patched one), not the common tick's
    # one compiled call (qpctrl.qp.tick_kernel, which runs the real direct solve inside it)
    monkeypatch.setattr(ctrl, "_plans", dict.fromkeys(qpctrl.Mode))
    monkeypatch.setattr(kernel, "bounded_lsq", lambda *a: -1)
    monkeypatch.setattr(kernel, "level1_optimum", lambda *a: -1)
    monkeypatch.setattr(kernel, "solve_degraded", lambda *a: 0)


def test_a_failed_tick_leaves_the_references_as_they_were(robot, monkeypatch):
    fresh = qpctrl.Controller(robot)
    with monkeypatch.context() as m:
        _break_everything(m, fresh)
        assert fresh.step(Q0, qpctrl.Command(COOP)).status is qpctrl.Status.FAILED
        assert fresh.object_reference is None  # the failed first tick captured nothing
    ctrl = qpctrl.Controller(robot)
    ctrl.step(Q0, qpctrl.Command(COOP, [0.02, 0, 0, 0, 0, 0]))
    before = ctrl.object_reference.copy()
    with monkeypatch.context() as m:
        _break_everything(m, ctrl)
        t = ctrl.step(Q0, qpctrl.Command(COOP, [0.02, 0, 0, 0, 0, 0]))
        assert t.status is qpctrl.Status.FAILED and np.all(t.qdot == 0.0)
    np.testing.assert_array_equal(ctrl.object_reference, before)  # not advanced by 0.02 dt
    after = ctrl.step(Q0, qpctrl.Command(COOP, [0.02, 0, 0, 0, 0, 0]))
    assert after.status is qpctrl.Status.OK
    assert ctrl.object_reference[0, 3] == pytest.approx(before[0, 3] + 0.02 * ctrl.dt, abs=1e-15)


@pytest.mark.parametrize("gamma", [0.3, 0.5, 1.0])
def test_one_euler_step_never_crosses_a_limit(robot, gamma):
    rng = np.random.default_rng(int(gamma * 10))
    ctrl = qpctrl.Controller(robot, position_gamma=gamma)
    span = robot.upper - robot.lower
    crossed = 0
    for _ in range(2000):
        q = np.where(rng.uniform(size=14) < 0.5, robot.upper, robot.lower)
        q = q - np.sign(q - 0.5 * (robot.upper + robot.lower)) * rng.uniform(0, 1e-3, 14) * span
        q = np.clip(q, robot.lower, robot.upper)
        ctrl.reset()
        tick = ctrl.step(q, qpctrl.Command(RED, None, tuple(rng.uniform(-5, 5, 2))))
        nxt = q + ctrl.dt * tick.qdot
        crossed += int(np.sum(nxt > robot.upper) + np.sum(nxt < robot.lower))
    assert crossed == 0
