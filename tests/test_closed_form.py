"""The paper's closed-form law: its independence of xi, where it breaks, and the robust form."""

from __future__ import annotations

import numpy as np
import pytest

from qpctrl import closed_form as cf
from qpctrl.cooperative import cooperative_kinematics, nominal_grasp
from qpctrl.description import DUAL_SCENE
from qpctrl.robot import jacobian_derivatives

S3 = 2


def test_eq2_is_the_exact_manipulability_gradient(robot, configs) -> None:
    """Eq. 2 term by term, with any of the arm's Jacobians, equals the exact dw/dq."""
    for q in configs[:30]:
        grad = robot.manipulability_gradient(q)
        for frame in ("flange", "hand"):
            J = robot.jacobians(q, frame)
            for a in range(2):
                xi = cf.xi_eq2(J[a], jacobian_derivatives(J[a]))
                np.testing.assert_allclose(xi, grad[a], atol=1e-12)


def test_law_does_not_depend_on_xi(robot, configs) -> None:
    rng = np.random.default_rng(3)
    for q in configs[:100]:
        J = robot.jacobians(q, "hand")[0]
        n = robot.null_vectors(q)[0]
        if abs(n[S3]) < 0.05:
            continue
        coop = np.linalg.pinv(J) @ rng.normal(size=6) * 0.05
        ref = cf.redundancy_rates_robust(J, coop, 0.1, S3)
        for _ in range(5):
            xi = rng.normal(size=7)
            if abs(n @ xi) < 0.1 * np.linalg.norm(xi):
                continue
            np.testing.assert_allclose(cf.redundancy_rates_literal(J, coop, 0.1, S3, xi), ref,
                                       atol=1e-9)
            np.testing.assert_allclose(cf.redundancy_rates_literal(J, coop, 0.1, S3, -3.0 * xi),
                                       ref, atol=1e-9)
        # The default xi (eq. 2) gives the same answer.
        np.testing.assert_allclose(cf.redundancy_rates_literal(J, coop, 0.1, S3), ref, atol=1e-8)


def stationary_configuration(robot, arm: int = 1) -> np.ndarray:
    """A grasp where w is stationary along arm's self-motion (n . grad w = 0 to rounding).

    Newton's method on f(s) = n . grad w along the self-motion, from the nominal grasp (which the
    grasp search left near the maximum of w along the self-motion).
    """
    q = np.array(DUAL_SCENE.nominal_q)
    sl = slice(7 * arm, 7 * arm + 7)

    def f(qq: np.ndarray) -> float:
        return float(robot.null_vectors(qq)[arm] @ robot.manipulability_gradient(qq)[arm])

    for _ in range(4):
        n = robot.null_vectors(q)[arm]
        e = np.zeros(14)
        e[sl] = 1e-5 * n
        slope = (f(q + e) - f(q - e)) / 2e-5
        q = q.copy()
        q[sl] += n * (-f(q) / slope)
    assert abs(f(q)) < 1e-14
    return q


def test_literal_law_is_wrong_where_n_xi_vanishes_and_robust_form_is_exact(robot) -> None:
    q = stationary_configuration(robot)
    J = robot.jacobians(q, "hand")[1]
    coop = np.linalg.pinv(J) @ np.array([0.01, 0.0, 0.0, 0.0, 0.0, 0.0])
    literal = cf.redundancy_rates_literal(J, coop, 0.1, S3)
    robust = cf.redundancy_rates_robust(J, coop, 0.1, S3)
    # Robust: exact hand twist, exact S3 rate, and it is coop + a null-space multiple.
    assert np.abs(J @ robust - J @ coop).max() < 1e-14
    assert robust[S3] == pytest.approx(0.1, abs=1e-15)
    # Literal: 0/0 in eq. 7 -> rates wrong by far more than any tolerance.
    assert np.abs(literal - robust).max() > 1e-3


def test_blow_up_as_redundant_joint_leaves_the_self_motion(robot) -> None:
    """With the wrist nearly straight (W1 -> 0) S3 barely moves the self-motion: rates ~ 1/n_S3."""
    q = np.array(DUAL_SCENE.nominal_q)
    peaks, n_j = [], []
    for w1 in (1e-3, 1e-4, 1e-5):
        q[5] = w1
        J = robot.jacobians(q, "hand")[0]
        n = robot.null_vectors(q)[0]
        rates = cf.redundancy_rates_robust(J, np.zeros(7), 0.1, S3)
        assert np.abs(J @ rates).max() < 1e-9  # still a pure self-motion
        peaks.append(np.abs(rates).max())
        n_j.append(abs(n[S3]))
    # n_S3 -> 0 linearly with W1, and the peak joint rate grows as 0.1 |n|_inf / |n_S3|.
    np.testing.assert_allclose(np.array(n_j[:-1]) / n_j[1:], 10.0, rtol=0.05)
    np.testing.assert_allclose(np.array(peaks[1:]) / peaks[:-1], 10.0, rtol=0.05)
    assert peaks[-1] > 100.0  # rad/s for a 0.1 rad/s command


def test_dual_arm_forms_agree(robot, configs) -> None:
    grasp = nominal_grasp(robot)
    rng = np.random.default_rng(5)
    S1_coop, S2_coop = np.eye(6), np.zeros((14, 14))
    S1_red, S2_red = np.zeros((6, 6)), np.eye(14)
    for q in configs[:100]:
        ck = cooperative_kinematics(robot.kinematics(q), grasp)
        v_a, v_r = rng.normal(size=6) * 0.05, rng.normal(size=6) * 0.01
        rates = rng.uniform(-0.2, 0.2, size=2)
        coop = cf.dual_arm_law(ck.J_tip, v_a, v_r, S1_coop, S2_coop, rates)
        np.testing.assert_allclose(coop, np.linalg.pinv(ck.J_c) @ np.r_[v_a, v_r], atol=1e-12)
        np.testing.assert_allclose(cf.fast_dual_arm_law(ck.J_tip, v_a, v_r, rates, S3, False),
                                   coop, atol=1e-9)
        red = cf.dual_arm_law(ck.J_tip, v_a, v_r, S1_red, S2_red, rates, robust=True)
        np.testing.assert_allclose(ck.J_c @ red, np.r_[np.zeros(6), v_r], atol=1e-12)
        np.testing.assert_allclose(red[[S3, 7 + S3]], rates, atol=1e-12)
        np.testing.assert_allclose(cf.fast_dual_arm_law(ck.J_tip, v_a, v_r, rates, S3, True),
                                   red, atol=1e-9)
