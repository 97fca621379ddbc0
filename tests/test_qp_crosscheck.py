"""The QP tick against the closed form (qpctrl.closed_form) for every installed back-end.

Tolerances reached here (max abs joint-rate error [rad/s] over 1000 configurations, both modes):

    direct solve (the default first try)      1e-9 asserted   (measured ~1e-15)
    daqp (native hierarchy, rho_soft 1e-14)   1e-9 asserted   (measured ~1e-13)
    quadprog, clarabel (generic)              1e-9 asserted   (measured ~1e-14)
    piqp (generic, eps 1e-11)                 1e-9 asserted   (measured ~1e-10)
    osqp (warm object, eps 1e-9, polished)    1e-9 asserted   (measured ~1e-14 once polished)
    proxqp (warm dense QP, eps_abs 1e-9)      1e-8 asserted   (measured ~4e-9)

Every case asserts first that no bound is active, so the closed form is the right reference.
The back-ends run with ``direct_solve=False`` (else the direct solve would answer these ticks);
the ``direct`` case is the default controller, and asserts that it never called a back-end.
"""

from __future__ import annotations

import numpy as np
import pytest

import qpctrl
from qpctrl.closed_form import dual_arm_law, fast_dual_arm_law
from qpctrl.cooperative import cooperative_kinematics
from qpctrl.description import DUAL_SCENE

TOLERANCE = {"daqp": 1e-9, "quadprog": 1e-9, "clarabel": 1e-9, "piqp": 1e-9, "osqp": 1e-9,
             "proxqp": 1e-8}
CASES = [("daqp", "direct")] + [(s, "fast") for s in qpctrl.available_solvers()]
CASES += [(s, "generic") for s in ("daqp", "proxqp", "osqp") if s in qpctrl.available_solvers()]
N_CONFIGS = {"direct": 1000, "fast": 1000, "generic": 200}


def _configs(robot, n, seed):
    """Random non-singular configurations near the grasp (w >= 0.06 for both arms)."""
    rng = np.random.default_rng(seed)
    q0 = np.array(DUAL_SCENE.nominal_q)
    out = []
    while len(out) < n:
        q = q0 + rng.uniform(-0.35, 0.35, 14)
        if robot.within_limits(q, 0.05) and np.all(robot.manipulability(q) >= 0.06):
            out.append(q)
    return out


@pytest.mark.parametrize(("solver", "path"), CASES, ids=[f"{s}-{p}" for s, p in CASES])
def test_matches_closed_form(robot, solver, path):
    direct = path == "direct"
    ctrl = qpctrl.Controller(robot, solver=solver, qp_path="fast" if direct else path,
                             direct_solve=direct)
    rng = np.random.default_rng(1)
    tol = TOLERANCE.get(solver, 1e-9)
    worst = {qpctrl.Mode.COOPERATIVE: 0.0, qpctrl.Mode.REDUNDANCY: 0.0}
    for k, q in enumerate(_configs(robot, N_CONFIGS[path], 0)):
        mode = qpctrl.Mode.REDUNDANCY if k % 2 else qpctrl.Mode.COOPERATIVE
        v = rng.normal(0.0, 0.03, 6)
        rates = rng.uniform(-0.15, 0.15, 2)
        ctrl.reset(keep_warm_start=True)  # zero pose error: b = [S1 v; 0]
        tick = ctrl.step(q, qpctrl.Command(mode, v, rates))
        J_tip = cooperative_kinematics(robot.kinematics(q), ctrl.grasp).J_tip
        if mode is qpctrl.Mode.REDUNDANCY:
            ref = fast_dual_arm_law(J_tip, np.zeros(6), np.zeros(6), rates, 2, True)
        else:
            ref = fast_dual_arm_law(J_tip, v, np.zeros(6), rates, 2, False)
        lb = np.maximum(-robot.velocity_limit, (robot.lower - q) * 0.5 / ctrl.dt)
        ub = np.minimum(robot.velocity_limit, (robot.upper - q) * 0.5 / ctrl.dt)
        assert np.all(ref > lb + 1e-3) and np.all(ref < ub - 1e-3), "a bound is active"
        assert tick.status is qpctrl.Status.OK, tick.message
        assert (tick.solver.path == "direct") is direct, tick.solver
        worst[mode] = max(worst[mode], float(np.max(np.abs(tick.qdot - ref))))
    assert max(worst.values()) <= tol, worst


def test_cooperative_equals_pinv_and_redundancy_equals_literal_eq8(robot):
    """On a subset: J_c^+ v (np.linalg.pinv) and the literal eq. 8 with eq. 2's xi."""
    ctrl = qpctrl.Controller(robot)
    rng = np.random.default_rng(2)
    for q in _configs(robot, 60, 3):
        v = rng.normal(0.0, 0.03, 6)
        rates = rng.uniform(-0.15, 0.15, 2)
        J_tip = cooperative_kinematics(robot.kinematics(q), ctrl.grasp).J_tip
        ctrl.reset(keep_warm_start=True)
        t = ctrl.step(q, qpctrl.Command(qpctrl.Mode.COOPERATIVE, v))
        ref = dual_arm_law(J_tip, v, np.zeros(6), np.eye(6), np.zeros((14, 14)), rates)
        np.testing.assert_allclose(t.qdot, ref, atol=1e-10)
        ctrl.reset(keep_warm_start=True)
        t = ctrl.step(q, qpctrl.Command(qpctrl.Mode.REDUNDANCY, None, rates))
        # eq. 7 divides by n.xi; keep configurations where it is well away from zero
        n = robot.null_vectors(q)
        xi = np.stack([robot.manipulability_gradient(q)[a] for a in range(2)])
        if np.min(np.abs(np.einsum("ak,ak->a", n, xi)) / np.linalg.norm(xi, axis=1)) < 0.2:
            continue
        lit = dual_arm_law(J_tip, np.zeros(6), np.zeros(6), np.zeros((6, 6)), np.eye(14), rates)
        np.testing.assert_allclose(t.qdot, lit, atol=1e-8)


@pytest.mark.parametrize("direct", [True, False], ids=["direct", "daqp"])
def test_exact_where_eq7_divides_by_zero(robot, direct):
    """At the nominal grasp w is at its maximum along the self-motion: n.xi ~ 0."""
    q = np.array(DUAL_SCENE.nominal_q)
    n = robot.null_vectors(q)
    xi = robot.manipulability_gradient(q)
    ratio = np.abs(np.einsum("ak,ak->a", n, xi)) / np.linalg.norm(xi, axis=1)
    assert np.all(ratio < 1e-6), ratio
    rates = np.array([0.1, -0.1])
    ctrl = qpctrl.Controller(robot, direct_solve=direct)
    t = ctrl.step(q, qpctrl.Command(qpctrl.Mode.REDUNDANCY, None, rates))
    assert (t.solver.path == "direct") is direct
    J_tip = cooperative_kinematics(robot.kinematics(q), ctrl.grasp).J_tip
    robust = dual_arm_law(J_tip, np.zeros(6), np.zeros(6), np.zeros((6, 6)), np.eye(14), rates,
                          robust=True)
    assert t.status is qpctrl.Status.OK
    np.testing.assert_allclose(t.qdot, robust, atol=1e-12)
    assert t.qdot[2] == pytest.approx(0.1, abs=1e-12) and t.qdot[9] == pytest.approx(-0.1, abs=1e-12)
    assert max(t.level_residuals) < 1e-12
