"""The seed paper's closed-form law (eq. 1-11), literally, and its robust form. Reference only.

The controller never calls this module; tests and benchmarks use it as the ground truth that the
per-tick QP must reproduce where the law is defined.

Per arm i with Jacobian J (6 x 7, rank 6), cooperative rates ``qdot_coop`` and an operator rate
``cmd`` for the redundant joint j:

    (2)  xi_l = 1/2 V sum_mn [(J J^T)^-1]_mn (dJ_m/dq_l . J_n + dJ_n/dq_l . J_m)   (= dV/dq_l)
    (7)  k = (cmd - [qdot_coop]_j) / [(I - J^+ J) xi]_j
    (8)  qdot = qdot_coop + (I - J^+ J) xi k

Since ``I - J^+ J = n n^T`` for the unit null vector n, (8) equals
``qdot_coop + (n / n_j)(cmd - [qdot_coop]_j)``: xi cancels as long as ``n . xi != 0``. Where
``n . xi = 0`` (w stationary along the self-motion) eq. 7 is 0/0 and the literal law returns
garbage; the robust form solves the square system ``[J; e_j^T] qdot = [J qdot_coop; cmd]``, exact
there. Both blow up as 1/n_j when the redundant joint takes no part in the self-motion.

Dual arm (eq. 10-11): ``qdot = J_c^+ [S1 v_a; v_r] + S2 [qdot_r1; qdot_r2]``.

Arms of n > 7 joints have an (n - 6)-dimensional null space, and the law needs a choice inside
it: the robust form's system ``[J; e_j^T]`` (7 x n) is then solved for its least-norm answer,
which is the tick's (its last level is ``min ||qdot||^2``); the literal eq. 8 with xi = grad w
is one other answer of the same rows (it moves along ``(I - J^+ J) grad w`` only).
"""

from __future__ import annotations

import numpy as np

from .cooperative import cooperative_jacobian
from .robot import jacobian_derivatives

__all__ = ["xi_eq2", "k_eq7", "redundancy_rates_literal", "redundancy_rates_robust",
           "null_projector", "dual_arm_law", "fast_dual_arm_law"]


def null_projector(J: np.ndarray) -> np.ndarray:
    """``I - J^+ J`` (n, n) with ``np.linalg.pinv``."""
    return np.eye(J.shape[1]) - np.linalg.pinv(J) @ J


def xi_eq2(J: np.ndarray, dJ: np.ndarray) -> np.ndarray:
    """Eq. 2 term by term: the manipulability gradient, (7,) [m per rad].

    Args:
        J: (6, 7) arm Jacobian.
        dJ: (7, 6, 7) its partial derivatives, ``dJ[l] = dJ/dq_l``.
    """
    JJt = J @ J.T
    V = np.sqrt(max(np.linalg.det(JJt), 0.0))
    M = np.linalg.inv(JJt)
    n = J.shape[1]
    xi = np.zeros(n)
    for l in range(n):
        total = 0.0
        for m in range(6):
            for k in range(6):
                total += M[m, k] * (dJ[l, m] @ J[k] + dJ[l, k] @ J[m])
        xi[l] = 0.5 * V * total
    return xi


def k_eq7(J: np.ndarray, xi: np.ndarray, qdot_coop: np.ndarray, cmd: float, j: int) -> float:
    """Eq. 7: the scalar k that puts ``cmd`` [rad/s] on joint j (divides by ``[(I-J^+J) xi]_j``)."""
    return float((cmd - qdot_coop[j]) / (null_projector(J) @ xi)[j])


def redundancy_rates_literal(J: np.ndarray, qdot_coop: np.ndarray, cmd: float, j: int,
                             xi: np.ndarray | None = None) -> np.ndarray:
    """Eq. 4-8 for one arm, literally; ``xi`` defaults to eq. 2 with J taken as a spatial Jacobian.

    With ``xi`` None, eq. 2 uses the derivatives of the Jacobian of twists about the *fixed*
    world point where J is taken: its columns equal J's here and move as motion cross products
    (:func:`qpctrl.robot.jacobian_derivatives`), and its V equals J's everywhere (V does not depend
    on the reference point), so eq. 2 gives exactly dV/dq for any J of the arm (flange, hand, tip).

    Args:
        J: (6, 7) arm Jacobian, world axes, at any point of the end effector.
        qdot_coop: (7,) cooperative joint rates of this arm [rad/s].
        cmd: commanded rate of joint j [rad/s] (eq. 6).
        j: index of the redundant joint in the arm (S3 = 2).
    """
    if xi is None:
        xi = xi_eq2(J, jacobian_derivatives(J))
    P = null_projector(J)
    return qdot_coop + P @ xi * k_eq7(J, xi, qdot_coop, cmd, j)


def redundancy_rates_robust(J: np.ndarray, qdot_coop: np.ndarray, cmd: float,
                            j: int) -> np.ndarray:
    """Robust form: solve ``[J; e_j^T] qdot = [J qdot_coop; cmd]`` (exact where n . xi = 0);
    for more than 7 joints its least-norm solution."""
    n = J.shape[1]
    A = np.vstack([J, np.eye(n)[j]])
    b = np.concatenate([J @ qdot_coop, [cmd]])
    if n == 7:
        return np.linalg.solve(A, b)
    return A.T @ np.linalg.solve(A @ A.T, b)


def dual_arm_law(J_tip: np.ndarray, v_a: np.ndarray, v_r: np.ndarray, S1: np.ndarray,
                 S2: np.ndarray, rates: np.ndarray, j: int = 2, robust: bool = False,
                 xi: np.ndarray | None = None) -> np.ndarray:
    """Eq. 10-11 with ``qdot_coop = J_c^+ [S1 v_a; v_r]`` (pinv), (2n,) [rad/s].

    Args:
        J_tip: (2, 6, n) stick-tip Jacobians.
        v_a, v_r: (6,) commanded absolute twist and relative twist.
        S1: (6, 6) master selection; S2: (2n, 2n) null-space switch.
        rates: (2,) redundant-joint rates of arms 1 and 2 [rad/s].
        j: redundant joint index within each arm (S3 = 2).
        robust: use :func:`redundancy_rates_robust` instead of the literal eq. 8.
        xi: optional (2, n) arbitrary vectors for eq. 1 (default eq. 2).
    """
    Jc = cooperative_jacobian(J_tip)
    coop = np.linalg.pinv(Jc) @ np.concatenate([S1 @ v_a, v_r])
    na = J_tip.shape[2]
    null_terms = np.zeros(2 * na)
    for a in range(2):
        sl = slice(na * a, na * a + na)
        if robust:
            full = redundancy_rates_robust(J_tip[a], coop[sl], float(rates[a]), j)
        else:
            xa = None if xi is None else xi[a]
            full = redundancy_rates_literal(J_tip[a], coop[sl], float(rates[a]), j, xa)
        null_terms[sl] = full - coop[sl]
    return coop + S2 @ null_terms


def fast_dual_arm_law(J_tip: np.ndarray, v_a: np.ndarray, v_r: np.ndarray, rates: np.ndarray,
                      j: int = 2, redundancy: bool = True) -> np.ndarray:
    """The same law in lean numpy (one batched solve), (2n,) [rad/s].

    Cooperative mode (S1 = I, S2 = 0): ``qdot_i = J_ti^T (J_ti J_ti^T)^-1 v_i``. Redundancy mode
    (S1 = 0, S2 = I): the square systems ``[J_ti; e_j^T] qdot_i = [v_i; rate_i]``, with
    ``v_1 = v_r/2``, ``v_2 = -v_r/2`` (for n > 7 joints their least-norm solutions).
    """
    na = J_tip.shape[2]
    if redundancy and na != 7:
        v1, v2 = 0.5 * v_r, -0.5 * v_r
        A = np.zeros((2, 7, na))
        A[:, :6] = J_tip
        A[:, 6, j] = 1.0
        b = np.empty((2, 7))
        b[0, :6], b[1, :6] = v1, v2
        b[:, 6] = rates
        y = np.linalg.solve(A @ A.transpose(0, 2, 1), b[..., None])
        return (A.transpose(0, 2, 1) @ y)[..., 0].reshape(2 * na)
    if redundancy:
        v1, v2 = 0.5 * v_r, -0.5 * v_r
        A = np.empty((2, 7, 7))
        A[:, :6] = J_tip
        A[:, 6] = 0.0
        A[:, 6, j] = 1.0
        b = np.empty((2, 7))
        b[0, :6], b[1, :6] = v1, v2
        b[:, 6] = rates
        return np.linalg.solve(A, b[..., None])[..., 0].reshape(14)
    v = np.stack([v_a + 0.5 * v_r, v_a - 0.5 * v_r])
    JJt = J_tip @ J_tip.transpose(0, 2, 1)
    y = np.linalg.solve(JJt, v[..., None])
    return (J_tip.transpose(0, 2, 1) @ y)[..., 0].reshape(2 * na)
