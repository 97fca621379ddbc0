"""QP tasks: blocks of equality rows ``A qdot = b`` at one priority level, filled in place.

Level 1, :class:`CooperativeTask` (12 rows), with stick-tip Jacobians ``J_ti = W(r_i) J_i``:

    [ J_t1/2   J_t2/2 ] qdot = S1 v_master + K_p e_a                 (absolute, world axes)
    [ J_t1    -J_t2   ] qdot = blockdiag(R_a, R_a) u                  (relative)

    e_a = [p_a,ref - p_a ; log(R_a,ref R_a^T)]                        pose error of the object
    u_k = K_f,k (h_r,d - h_r)_k        on force axes (in Sigma_a), with wrenches measured
    u_k = K_p (e_r)_k                  on position axes, or on every axis without wrenches
    e_r = [d_ref - R_a^T (p_1 - p_2) ; R_a^T R_2 log(R_21,ref R_21^T)],   R_21 = R_2^T R_1

Implementation: ``J_c = G diag(J_s1, J_s2)`` with the *spatial* Jacobians J_si (joint twists at
the world origin) and ``W_i = W(p_i)`` at the tip's world position p_i (the same product as
``W(r_i) J_i`` with the hand Jacobian), written into A by one batched matmul.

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


def _g_map() -> np.ndarray:
    """(144, 25) map from ``z = [tips (2, 3, 4) [R | p] flattened; 1]`` to G (12 x 12) flattened.

    ``G = [[W_1/2, W_2/2], [W_1, -W_2]]`` with ``W_i = [[I, -[p_i]x], [0, I]]`` and p_i the world
    position of stick tip i, so that ``J_c = G diag(J_s1, J_s2)`` with the spatial Jacobians.
    Every entry of G is one entry of z times 0.5 or +-1: the product is exact.
    """
    E = np.zeros((12, 12, 25))
    # -[p]x = [[0, p2, -p1], [-p2, 0, p0], [p1, -p0, 0]]
    pattern = ((0, 1, 2, 1.0), (0, 2, 1, -1.0), (1, 0, 2, -1.0), (1, 2, 0, 1.0),
               (2, 0, 1, 1.0), (2, 1, 0, -1.0))
    for blk, coefs in enumerate(((0.5, 0.5), (1.0, -1.0))):
        for arm, c in enumerate(coefs):
            rows, cols = 6 * blk, 6 * arm
            for i in range(6):
                E[rows + i, cols + i, 24] = c
            for i, k, comp, sign in pattern:
                E[rows + i, cols + 3 + k, 12 * arm + 4 * comp + 3] = c * sign
    return E.reshape(144, 25)


def _norm3(a: float, b: float, c: float) -> float:
    return math.sqrt(a * a + b * b + c * c)


class CooperativeTask:
    """The 12 cooperative rows with pose feedback; geometry from one kinematics pass.

    Per tick: :meth:`update` (tips and spatial Jacobians), :meth:`capture_reference` once,
    :meth:`compute_errors`, :meth:`fill_jacobian` and :meth:`targets`. Small 3-vector algebra
    runs on Python floats (cheaper here than a numpy call each); rotations go through
    Pinocchio's ``log3`` / ``exp3``.

    Args:
        grasp: the sticks and the object orientation in each hand.
        kp: pose-feedback gain [1/s].
        max_error: (position [m], rotation [rad]) cap on the pose errors fed back; the absolute
            reference is dragged along so that it never runs further than this from the object.

    Attributes (after :meth:`update`):
        hand_T_tip: (2, 4, 4) each stick tip's pose in its hand frame (constant).
        tips: (2, 3, 4) [R | p] of both stick tips, world; ``R_tip``, ``p_tip`` are views of it.
        p_a: (3,) object point (tip midpoint) [m]; R_a: (3, 3) object orientation (midway).
        G: (12, 12) ``J_c = G diag(J_s1, J_s2)``.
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
        self._z = np.zeros(25)
        self._z[24] = 1.0
        self.tips = self._z[:24].reshape(2, 3, 4)
        self.R_tip = self.tips[:, :, :3]
        self.p_tip = self.tips[:, :, 3]
        self._R1, self._R1T, self._R2 = self.R_tip[0], self.R_tip[0].T, self.R_tip[1]
        self.G = np.zeros((12, 12))
        self._G_flat = self.G.reshape(144)
        self._G_of_z = _g_map()
        self._G_arms = self.G.reshape(12, 2, 6).transpose(1, 0, 2)  # (2, 12, 6): columns of arm a
        self._J = np.zeros((2, 6, 7))
        self._A_views: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._M = np.empty((3, 3))  # R_1^T R_2
        self._h = np.empty(3)
        self._E = np.eye(3)  # exp3(log3(M) / 2) = R_a^T R_2
        self._tmp = np.empty((3, 3))
        self.R_a = np.eye(3)
        self._p = [[0.0] * 3, [0.0] * 3]  # tip positions as floats
        self._p_a = [0.0] * 3
        self._Ra = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]  # R_a as floats
        self.has_reference = False
        self._p_ref = [0.0] * 3
        self.R_ref = np.eye(3)
        self._d_ref = [0.0] * 3
        self.R21_ref = np.eye(3)
        self._e = [0.0] * 12  # e_abs (world axes), e_rel (Sigma_a axes), capped

    # -- views as arrays (copies) ----------------------------------------------------------------

    @property
    def p_a(self) -> np.ndarray:
        return np.array(self._p_a)

    @property
    def p_ref(self) -> np.ndarray:
        return np.array(self._p_ref)

    @property
    def d_ref(self) -> np.ndarray:
        return np.array(self._d_ref)

    @property
    def e_abs(self) -> np.ndarray:
        """(6,) absolute pose error [m, rad], world axes, capped."""
        return np.array(self._e[:6])

    @property
    def e_rel(self) -> np.ndarray:
        """(6,) relative pose error [m, rad], Sigma_a axes, capped."""
        return np.array(self._e[6:])

    @property
    def world_T_tip(self) -> np.ndarray:
        """(2, 4, 4) stick-tip frames (a copy)."""
        T = np.tile(np.eye(4), (2, 1, 1))
        T[:, :3] = self.tips
        return T

    @property
    def J_tip(self) -> np.ndarray:
        """Stick-tip Jacobians (2, 6, 7) ``W_i J_si`` (a copy, from G's relative rows)."""
        out = np.matmul(self.G[6:12].reshape(6, 2, 6).transpose(1, 0, 2), self._J)
        out[1] *= -1.0  # the relative rows hold -W_2
        return out

    # -- geometry ------------------------------------------------------------------------------

    def update(self, tips: np.ndarray, J: np.ndarray) -> None:
        """Stick tips (2, 3, 4) [R | p] and spatial Jacobians (2, 6, 7) of one kinematics pass.

        ``J`` is kept by reference (a live view is fine) until :meth:`fill_jacobian`.
        """
        np.copyto(self.tips, tips)
        self._G_of_z.dot(self._z, self._G_flat)
        self._J = J
        # Sigma_a: midpoint of the tips, orientation midway: R_a = R_1 exp3(log3(R_1^T R_2) / 2)
        M = np.dot(self._R1T, self._R2, self._M)
        np.multiply(_log3(M), 0.5, out=self._h)
        self._E = _exp3(self._h)
        self._Ra = np.dot(self._R1, self._E, self.R_a).tolist()
        (a0, a1, a2), (b0, b1, b2) = p = self.p_tip.tolist()
        self._p = p
        self._p_a = [0.5 * (a0 + b0), 0.5 * (a1 + b1), 0.5 * (a2 + b2)]

    def update_from_state(self, kin: KinematicState) -> None:
        """:meth:`update` from a :class:`qpctrl.robot.KinematicState` (hand poses, Jacobians)."""
        self.update(np.matmul(kin.world_T_hand, self.hand_T_tip)[:, :3], kin.J_spatial)

    def capture_reference(self) -> None:
        """Take the current object pose and grasp relative pose as the references."""
        self._p_ref = list(self._p_a)
        self.R_ref = self.R_a.copy()
        (a0, a1, a2), (b0, b1, b2) = self._p
        d0, d1, d2 = a0 - b0, a1 - b1, a2 - b2
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = self._Ra
        self._d_ref = [r00 * d0 + r10 * d1 + r20 * d2, r01 * d0 + r11 * d1 + r21 * d2,
                       r02 * d0 + r12 * d1 + r22 * d2]
        self.R21_ref = self.R_tip[1].T @ self.R_tip[0]
        self.has_reference = True

    def advance_reference(self, twist: np.ndarray, dt: float) -> None:
        """Integrate the commanded object twist (6,) [m/s, rad/s] into the absolute reference."""
        v0, v1, v2 = twist[:3].tolist()
        p = self._p_ref
        self._p_ref = [p[0] + dt * v0, p[1] + dt * v1, p[2] + dt * v2]
        self.R_ref = _exp3(dt * twist[3:]) @ self.R_ref

    def compute_errors(self) -> None:
        """``e_abs`` (world axes) and ``e_rel`` (Sigma_a axes), capped; drags the reference.

        e_abs = [p_ref - p_a; log3(R_ref R_a^T)]
        e_rel = [d_ref - R_a^T (p_1 - p_2); (R_a^T R_2) log3(R21_ref R_1^T R_2)]
        """
        tmp = self._tmp
        pa, pr = self._p_a, self._p_ref
        a0, a1, a2 = pr[0] - pa[0], pr[1] - pa[1], pr[2] - pa[2]
        a3, a4, a5 = _log3(np.dot(self.R_ref, self.R_a.T, tmp)).tolist()
        (p0, p1, p2), (q0, q1, q2) = self._p
        d0, d1, d2 = p0 - q0, p1 - q1, p2 - q2
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = self._Ra
        dr = self._d_ref
        e0 = dr[0] - (r00 * d0 + r10 * d1 + r20 * d2)
        e1 = dr[1] - (r01 * d0 + r11 * d1 + r21 * d2)
        e2 = dr[2] - (r02 * d0 + r12 * d1 + r22 * d2)
        w0, w1, w2 = _log3(np.dot(self.R21_ref, self._M, tmp)).tolist()
        (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = self._E.tolist()
        e3 = m00 * w0 + m01 * w1 + m02 * w2
        e4 = m10 * w0 + m11 * w1 + m12 * w2
        e5 = m20 * w0 + m21 * w1 + m22 * w2
        mp, mr = self.max_p, self.max_r
        n = _norm3(a0, a1, a2)
        if n > mp:
            s = mp / n
            a0, a1, a2 = a0 * s, a1 * s, a2 * s
            self._p_ref = [pa[0] + a0, pa[1] + a1, pa[2] + a2]
        n = _norm3(a3, a4, a5)
        if n > mr:
            s = mr / n
            a3, a4, a5 = a3 * s, a4 * s, a5 * s
            self.R_ref = _exp3(np.array([a3, a4, a5])) @ self.R_a
        n = _norm3(e0, e1, e2)
        if n > mp:
            s = mp / n
            e0, e1, e2 = e0 * s, e1 * s, e2 * s
        n = _norm3(e3, e4, e5)
        if n > mr:
            s = mr / n
            e3, e4, e5 = e3 * s, e4 * s, e5 * s
        self._e = [a0, a1, a2, a3, a4, a5, e0, e1, e2, e3, e4, e5]

    # -- rows ----------------------------------------------------------------------------------

    def fill_jacobian(self, A: np.ndarray) -> None:
        """Write ``J_c = G diag(J_s1, J_s2)`` (12, 14) into ``A[:12]`` (one batched product)."""
        entry = self._A_views.get(id(A))
        if entry is None or entry[0] is not A:
            entry = (A, A[:12].reshape(12, 2, 7).transpose(1, 0, 2))  # (2, 12, 7) per arm
            self._A_views[id(A)] = entry
        np.matmul(self._G_arms, self._J, out=entry[1])

    def targets(self, v_abs: list[float] | None, u_rel: list[float]) -> list[float]:
        """The 12 right-hand sides as floats.

        ``b[:6] = v_abs + K_p e_abs`` (``v_abs`` None: zero); ``b[6:12] = blockdiag(R_a, R_a)
        u_rel`` with ``u_rel`` (6,) in Sigma_a axes.
        """
        kp, e = self.kp, self._e
        b = [kp * x for x in e[:6]]
        if v_abs is not None:
            b = [x + v for x, v in zip(b, v_abs, strict=True)]
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = self._Ra
        for k in (0, 3):
            u0, u1, u2 = u_rel[k], u_rel[k + 1], u_rel[k + 2]
            b += (r00 * u0 + r01 * u1 + r02 * u2, r10 * u0 + r11 * u1 + r12 * u2,
                  r20 * u0 + r21 * u1 + r22 * u2)
        return b

    def position_feedback(self) -> list[float]:
        """``K_p e_rel`` (6,) as floats: the relative twist of the position axes, Sigma_a axes."""
        kp = self.kp
        return [kp * x for x in self._e[6:]]

    def fill_targets(self, b: np.ndarray, v_abs: np.ndarray, u_rel: np.ndarray) -> None:
        """``b[:6] = v_abs + K_p e_abs``; ``b[6:12] = blockdiag(R_a, R_a) u_rel`` (arrays)."""
        b[:12] = self.targets(np.asarray(v_abs, dtype=float).tolist(),
                              np.asarray(u_rel, dtype=float).tolist())

    def compute_rows(self, kin: KinematicState, v_abs: np.ndarray,
                     u_rel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Convenience (allocating) form: ``(A (12, 14), b (12,))`` for ``kin``."""
        self.update_from_state(kin)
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
