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

import math

import numpy as np
import pinocchio as pin

from ..cooperative import Grasp
from ..robot import KinematicState

__all__ = ["CooperativeTask", "RedundantRateTask"]

_log3 = pin.log3
_exp3 = pin.exp3


def _skew_scatter() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Flat indices into G (12 x 12), source indices into r (2, 3) and coefficients such that
    ``G.flat[at] = r.ravel()[src] * coef`` writes ``coef_block * (-[r_i]x)`` into each W_i block."""
    # -[r]x = [[0, r2, -r1], [-r2, 0, r0], [r1, -r0, 0]]
    pattern = ((0, 1, 2, 1.0), (0, 2, 1, -1.0), (1, 0, 2, -1.0), (1, 2, 0, 1.0),
               (2, 0, 1, 1.0), (2, 1, 0, -1.0))
    at, src, coef = [], [], []
    for blk, (ca, cb) in enumerate(((0.5, 0.5), (1.0, -1.0))):
        for arm, c in enumerate((ca, cb)):
            for i, k, comp, sign in pattern:
                at.append((6 * blk + i) * 12 + 6 * arm + 3 + k)
                src.append(3 * arm + comp)
                coef.append(c * sign)
    return np.array(at), np.array(src), np.array(coef)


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
        sticks = np.asarray(grasp.sticks, dtype=float)
        self.hand_T_tip = np.tile(np.eye(4), (2, 1, 1))
        self.hand_T_tip[:, :3, :3] = grasp.hand_R_object
        self.hand_T_tip[:, :3, 3] = sticks
        self.kp = kp
        self.max_p, self.max_r = max_error
        self.world_T_tip = np.tile(np.eye(4), (2, 1, 1))
        self.p_tip = self.world_T_tip[:, :3, 3]
        self.R_tip = self.world_T_tip[:, :3, :3]
        self.r = np.zeros((2, 3))
        # J_c = G diag(J_1, J_2) with G = [[W_1/2, W_2/2], [W_1, -W_2]] (12 x 12)
        self.G = np.zeros((12, 12))
        I3 = np.eye(3)
        for blk, (ca, cb) in enumerate(((0.5, 0.5), (1.0, -1.0))):
            for arm, coef in enumerate((ca, cb)):
                rows, cols = 6 * blk, 6 * arm
                self.G[rows:rows + 3, cols:cols + 3] = coef * I3
                self.G[rows + 3:rows + 6, cols + 3:cols + 6] = coef * I3
        self._G_at, self._G_from, self._G_coef = _skew_scatter()
        self.J_diag = np.zeros((12, 14))
        self.p_a = np.zeros(3)
        self.R_a = np.eye(3)
        self.has_reference = False
        self.p_ref = np.zeros(3)
        self.R_ref = np.eye(3)
        self.d_ref = np.zeros(3)
        self.R21_ref = np.eye(3)
        self._e_both = np.zeros(12)
        self.e_abs = self._e_both[:6]
        self.e_rel = self._e_both[6:]

    # -- geometry ------------------------------------------------------------------------------

    @property
    def J_tip(self) -> np.ndarray:
        """Stick-tip Jacobians (2, 6, 7) (a copy, derived from the filled ``J_c`` rows)."""
        out = np.empty((2, 6, 7))
        np.matmul(self.G[6:12, 0:6], self.J_diag[0:6, 0:7], out=out[0])
        np.matmul(self.G[6:12, 0:6], self.J_diag[6:12, 7:14], out=out[1])
        return out

    def update(self, kin: KinematicState) -> None:
        """Stick tips and the object frame from ``kin`` (the Jacobian comes in fill_jacobian)."""
        T = kin.world_T_hand
        np.matmul(T, self.hand_T_tip, out=self.world_T_tip)
        np.subtract(self.p_tip, T[:, :3, 3], out=self.r)
        self.G.flat[self._G_at] = self.r.ravel()[self._G_from] * self._G_coef
        self.J_diag[0:6, 0:7] = kin.J_hand[0]
        self.J_diag[6:12, 7:14] = kin.J_hand[1]
        p = self.p_tip
        self.p_a = 0.5 * (p[0] + p[1])
        R1 = self.R_tip[0]
        self.R_a = R1 @ _exp3(0.5 * _log3(R1.T @ self.R_tip[1]))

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
        np.subtract(self.p_ref, self.p_a, out=e[:3])
        RaT = self.R_a.T
        e[3:] = _log3(self.R_ref @ RaT)
        er = self.e_rel
        R1, R2 = self.R_tip[0], self.R_tip[1]
        er[:3] = self.d_ref - RaT @ (self.p_tip[0] - self.p_tip[1])
        er[3:] = (RaT @ R2) @ _log3(self.R21_ref @ (R1.T @ R2))
        a0, a1, a2, a3, a4, a5, r0, r1, r2, r3, r4, r5 = self._e_both.tolist()
        mp, mr = self.max_p, self.max_r
        n = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
        if n > mp:
            e[:3] *= mp / n
            self.p_ref = self.p_a + e[:3]
        n = math.sqrt(a3 * a3 + a4 * a4 + a5 * a5)
        if n > mr:
            e[3:] *= mr / n
            self.R_ref = _exp3(e[3:]) @ self.R_a
        n = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
        if n > mp:
            er[:3] *= mp / n
        n = math.sqrt(r3 * r3 + r4 * r4 + r5 * r5)
        if n > mr:
            er[3:] *= mr / n

    # -- rows ----------------------------------------------------------------------------------

    def fill_jacobian(self, A: np.ndarray) -> None:
        """Write ``J_c = G diag(J_1, J_2)`` (12, 14) into ``A[:12]``."""
        np.matmul(self.G, self.J_diag, out=A[:12])

    def fill_targets(self, b: np.ndarray, v_abs: np.ndarray, u_rel: np.ndarray) -> None:
        """``b[:6] = v_abs + K_p e_abs``; ``b[6:12] = blockdiag(R_a, R_a) u_rel``."""
        np.multiply(self.e_abs, self.kp, out=b[:6])
        b[:6] += v_abs
        np.matmul(u_rel.reshape(2, 3), self.R_a.T, out=b[6:12].reshape(2, 3))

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
