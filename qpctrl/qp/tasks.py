"""QP tasks: blocks of equality rows ``A qdot = b`` at one priority level, filled in place.

Level 1, :class:`CooperativeTask` (12 rows), with stick-tip Jacobians ``J_ti = W(r_i) J_i``:

    [ J_t1/2   J_t2/2 ] qdot = S1 v_master + K_p e_a                 (absolute, world axes)
    [ J_t1    -J_t2   ] qdot = blockdiag(R_a, R_a) u                  (relative)

    e_a = [p_a,ref - p_a ; log(R_a,ref R_a^T)]                        pose error of the object
    u_k = K_f,k (h_r,d - h_r)_k        on force axes (in Sigma_a), with wrenches measured
    u_k = K_p (e_r)_k                  on position axes, or on every axis without wrenches
    e_r = [d_ref - R_a^T (p_1 - p_2) ; R_a^T R_2 log(R_21,ref R_21^T)],   R_21 = R_2^T R_1

Level 2, :class:`RedundantRateTask` (2 rows): ``[qdot_i]_j = omega_i`` for each arm i.

The object frame Sigma_a is the tips' midpoint with the orientation midway between the tips
(as in :func:`qpctrl.cooperative.cooperative_kinematics`).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from ..cooperative import Grasp
from ..robot import KinematicState

__all__ = ["CooperativeTask", "RedundantRateTask"]

_log3 = pin.log3
_exp3 = pin.exp3


class CooperativeTask:
    """The 12 cooperative rows with pose feedback; geometry from one kinematics pass.

    Args:
        grasp: the sticks and the object orientation in each hand.
        kp: pose-feedback gain [1/s].
        max_error: (position [m], rotation [rad]) cap on the pose errors fed back; the absolute
            reference is dragged along so that it never runs further than this from the object.
    """

    level = 1
    size = 12

    def __init__(self, grasp: Grasp, kp: float, max_error: tuple[float, float]) -> None:
        self.sticks = np.ascontiguousarray(grasp.sticks, dtype=float)[..., None]  # (2, 3, 1)
        self.hand_R_object = np.ascontiguousarray(grasp.hand_R_object, dtype=float)
        self.kp = kp
        self.max_p, self.max_r = max_error
        self.W = np.tile(np.eye(6), (2, 1, 1))
        self.J_tip = np.zeros((2, 6, 7))
        self.r = np.zeros((2, 3, 1))
        self.p_tip = np.zeros((2, 3))
        self.R_tip = np.zeros((2, 3, 3))
        self.p_a = np.zeros(3)
        self.R_a = np.eye(3)
        self.has_reference = False
        self.p_ref = np.zeros(3)
        self.R_ref = np.eye(3)
        self.d_ref = np.zeros(3)
        self.R21_ref = np.eye(3)
        self.e_abs = np.zeros(6)
        self.e_rel = np.zeros(6)

    # -- geometry ------------------------------------------------------------------------------

    def update(self, kin: KinematicState) -> None:
        """Stick tips, their Jacobians and the object frame from ``kin``."""
        T = kin.world_T_hand
        R_h = T[:, :3, :3]
        np.matmul(R_h, self.sticks, out=self.r)
        r = self.r[:, :, 0]
        np.add(T[:, :3, 3], r, out=self.p_tip)
        np.matmul(R_h, self.hand_R_object, out=self.R_tip)
        W = self.W  # W(r) = [[I, -[r]x], [0, I]]
        W[:, 0, 4] = r[:, 2]
        W[:, 0, 5] = -r[:, 1]
        W[:, 1, 3] = -r[:, 2]
        W[:, 1, 5] = r[:, 0]
        W[:, 2, 3] = r[:, 1]
        W[:, 2, 4] = -r[:, 0]
        np.matmul(W, kin.J_hand, out=self.J_tip)
        p = self.p_tip
        self.p_a = 0.5 * (p[0] + p[1])
        R1, R2 = self.R_tip[0], self.R_tip[1]
        self.R_a = R1 @ _exp3(0.5 * _log3(R1.T @ R2))

    def capture_reference(self) -> None:
        """Take the current object pose and grasp relative pose as the references."""
        self.p_ref = self.p_a.copy()
        self.R_ref = self.R_a.copy()
        self.d_ref = self.R_a.T @ (self.p_tip[0] - self.p_tip[1])
        self.R21_ref = self.R_tip[1].T @ self.R_tip[0]
        self.has_reference = True

    def advance_reference(self, twist: np.ndarray, dt: float) -> None:
        """Integrate the commanded object twist (6,) [m/s, rad/s] into the absolute reference."""
        self.p_ref = self.p_ref + dt * twist[:3]
        self.R_ref = _exp3(dt * twist[3:]) @ self.R_ref

    def compute_errors(self) -> None:
        """``e_abs`` (world axes) and ``e_rel`` (Sigma_a axes), capped; drags the reference."""
        e = self.e_abs
        e[:3] = self.p_ref - self.p_a
        e[3:] = _log3(self.R_ref @ self.R_a.T)
        n = float(np.sqrt(e[:3] @ e[:3]))
        if n > self.max_p:
            e[:3] *= self.max_p / n
            self.p_ref = self.p_a + e[:3]
        n = float(np.sqrt(e[3:] @ e[3:]))
        if n > self.max_r:
            e[3:] *= self.max_r / n
            self.R_ref = _exp3(e[3:]) @ self.R_a
        er = self.e_rel
        RaT = self.R_a.T
        R1, R2 = self.R_tip[0], self.R_tip[1]
        er[:3] = self.d_ref - RaT @ (self.p_tip[0] - self.p_tip[1])
        er[3:] = RaT @ (R2 @ _log3(self.R21_ref @ (R1.T @ R2)))
        n = float(np.sqrt(er[:3] @ er[:3]))
        if n > self.max_p:
            er[:3] *= self.max_p / n
        n = float(np.sqrt(er[3:] @ er[3:]))
        if n > self.max_r:
            er[3:] *= self.max_r / n

    # -- rows ----------------------------------------------------------------------------------

    def fill_jacobian(self, A: np.ndarray) -> None:
        """Write ``J_c`` (12, 14) into ``A[:12]``."""
        J = self.J_tip
        np.multiply(J[0], 0.5, out=A[:6, :7])
        np.multiply(J[1], 0.5, out=A[:6, 7:])
        A[6:12, :7] = J[0]
        np.negative(J[1], out=A[6:12, 7:])

    def fill_targets(self, b: np.ndarray, v_abs: np.ndarray, u_rel: np.ndarray) -> None:
        """``b[:6] = v_abs + K_p e_abs``; ``b[6:12] = blockdiag(R_a, R_a) u_rel``."""
        np.multiply(self.e_abs, self.kp, out=b[:6])
        b[:6] += v_abs
        Ra = self.R_a
        b[6:9] = Ra @ u_rel[:3]
        b[9:12] = Ra @ u_rel[3:]

    def compute_rows(self, kin: KinematicState, v_abs: np.ndarray,
                     u_rel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Convenience (allocating) form: ``(A (12, 14), b (12,))`` for ``kin``."""
        self.update(kin)
        if not self.has_reference:
            self.capture_reference()
        self.compute_errors()
        A, b = np.zeros((12, 14)), np.zeros(12)
        self.fill_jacobian(A)
        self.fill_targets(b, v_abs, u_rel)
        return A, b


class RedundantRateTask:
    """Level 2: ``[qdot_i]_{j_i} = omega_i`` for both arms (2 rows, constant A).

    Args:
        joint_index: (2,) index of the redundant joint within each arm (0..6, not E1 = 3).
    """

    level = 2
    size = 2

    def __init__(self, joint_index: tuple[int, int]) -> None:
        self.joint_index = tuple(int(j) for j in joint_index)

    def fill_jacobian(self, A: np.ndarray) -> None:
        """Write the two selector rows into ``A`` (2, 14)."""
        A[:] = 0.0
        A[0, self.joint_index[0]] = 1.0
        A[1, 7 + self.joint_index[1]] = 1.0

    def compute_rows(self, rates: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(A (2, 14), b (2,))`` for redundant-joint rates (2,) [rad/s]."""
        A = np.zeros((2, 14))
        self.fill_jacobian(A)
        return A, np.asarray(rates, dtype=float).copy()
