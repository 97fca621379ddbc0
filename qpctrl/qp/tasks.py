"""QP tasks: blocks of equality rows ``A qdot = b`` at one priority level.

Level 1, :class:`CooperativeTask` (12 rows), with stick-tip Jacobians ``J_ti = W(r_i) J_i``:

    [ J_t1/2   J_t2/2 ] qdot = S1 v_master + K_p e_a                 (absolute, world axes)
    [ J_t1    -J_t2   ] qdot = blockdiag(R_a, R_a) u                  (relative)

    e_a = [p_a,ref - p_a ; log(R_a,ref R_a^T)]                        pose error of the object
    u_k = K_f,k (h_r,d - h_r)_k        on force axes (in Sigma_a), with wrenches measured
    u_k = K_p (e_r)_k                  on position axes, or on every axis without wrenches
    e_r = [d_ref - R_a^T (p_1 - p_2) ; R_a^T R_2 log(R_21,ref R_21^T)],   R_21 = R_2^T R_1

Implementation: the rows are written by the compiled :func:`qpctrl.qp.kernel.assemble` from the
*spatial* Jacobians J_si (joint twists at the world origin): ``W(p_i) J_si`` at the tip's world
position p_i is the same product as ``W(r_i) J_i`` with the hand Jacobian.

Level 2, :class:`RedundantRateTask` (2 rows): ``[qdot_i]_j = omega_i`` for each arm i.

The object frame Sigma_a is the tips' midpoint with the orientation midway between the tips
(as in :func:`qpctrl.cooperative.cooperative_kinematics`).
"""

from __future__ import annotations

import numpy as np

from ..cooperative import Grasp
from . import kernel as K

__all__ = ["CooperativeTask", "RedundantRateTask"]


class CooperativeTask:
    """The 12 cooperative rows: constants, references and the last tick's geometry.

    Everything lives in one float64 buffer, :attr:`state`, that :func:`qpctrl.qp.kernel.assemble`
    updates in place each tick; the attributes below are views of it (or copies, where noted).

    The gains and the pose-error caps are the controller's (see :data:`qpctrl.qp.kernel.PARAMS`).

    Args:
        grasp: the sticks and the object orientation in each hand.

    Attributes:
        hand_T_tip: (2, 4, 4) each stick tip's pose in its hand frame (constant).
        p_ref, R_ref: the commanded object pose (3,) [m] and (3, 3), world.
        d_ref, R21_ref: the grasp's relative pose references (``R_a^T (p_1 - p_2)``, ``R_2^T R_1``).
        p_a, R_a: the object point (tip midpoint) [m] and orientation (midway) of the last tick.
        p_tip: (2, 3) the stick tips' positions [m] of the last tick.
        h_r: (6,) the internal wrench in Sigma_a [N, N m] of the last tick with wrenches.
    """

    level = 1
    size = 12

    def __init__(self, grasp: Grasp) -> None:
        self.hand_T_tip = np.tile(np.eye(4), (2, 1, 1))
        self.hand_T_tip[:, :3, :3] = grasp.hand_R_object
        self.hand_T_tip[:, :3, 3] = np.asarray(grasp.sticks, dtype=float)
        st = self.state = np.zeros(K.STATE_SIZE)
        self.p_ref, self.d_ref = st[K.P_REF:K.P_REF + 3], st[K.D_REF:K.D_REF + 3]
        self.R_ref = st[K.R_REF:K.R_REF + 9].reshape(3, 3)
        self.R21_ref = st[K.R21_REF:K.R21_REF + 9].reshape(3, 3)
        self.p_a, self.R_a = st[K.P_A:K.P_A + 3], st[K.R_A:K.R_A + 9].reshape(3, 3)
        self.p_tip = st[K.P_TIP:K.P_TIP + 6].reshape(2, 3)
        self.h_r = st[K.H_R:K.H_R + 6]
        self._e = st[K.E_ERR:K.E_ERR + 12]
        self.R_ref[:] = self.R21_ref[:] = self.R_a[:] = np.eye(3)

    @property
    def has_reference(self) -> bool:
        """Whether the references are set (the next tick captures them if not)."""
        return bool(self.state[K.HAS_REF])

    @has_reference.setter
    def has_reference(self, value: bool) -> None:
        self.state[K.HAS_REF] = 1.0 if value else 0.0

    @property
    def e_abs(self) -> np.ndarray:
        """(6,) absolute pose error of the last tick [m, rad], world axes, capped (a copy)."""
        return self._e[:6].copy()

    @property
    def e_rel(self) -> np.ndarray:
        """(6,) relative pose error of the last tick [m, rad], Sigma_a axes, capped (a copy)."""
        return self._e[6:].copy()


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
