"""QP tasks: blocks of equality rows ``A qdot = b`` at one priority level.

Level 1, :class:`CooperativeTask` (12 rows), with stick-tip Jacobians ``J_ti = W(r_i) J_i``, in
two strict levels, the grasp first:

    1a  [ J_t1    -J_t2   ] qdot = blockdiag(R_a, R_a) u                  (relative, rows 0..5)
    1b  [ J_t1/2   J_t2/2 ] qdot = S1 v_master + K_p e_a                 (absolute, world axes,
                                                                          rows 6..11)

Where both can be met (every OK tick) their order changes nothing; where the object command is
out of reach within the bounds, the grasp (internal force and relative pose) is still met exactly
and the object's motion degrades to its least-squares optimum inside the grasp's.

    e_a = [p_a,ref - p_a ; log(R_a,ref R_a^T)]                        pose error of the object
    u_k = K_f,k (h_r,d - h_r)_k        on force axes (in Sigma_a), with wrenches measured
    u_k = K_p (e_r)_k                  on position axes, or on every axis without wrenches
    e_r = [d_ref - R_a^T (p_1 - p_2) ; R_a^T R_2 log(R_21,ref R_21^T)],   R_21 = R_2^T R_1

Implementation: the rows are written by the compiled :func:`qpctrl.qp.kernel.cooperative_rows`
from the *spatial* Jacobians J_si of the tick's :class:`~qpctrl.qp.state.TickState` (joint twists
at the world origin): ``W(p_i) J_si`` at the tip's world position p_i is the same product as
``W(r_i) J_i`` with the hand Jacobian.

Level 2, :class:`RedundantRateTask` (2 rows): ``[qdot_i]_j = omega_i`` for each arm i.

Every task has a ``level``, a ``size`` (rows), per-tick inputs set with ``set_*`` methods (as
mink's ``set_target``), and ``write(state, problem, row)``, which writes its rows and targets
into ``problem`` from ``row`` on (:func:`qpctrl.qp.build.build_problem` calls it); a task with
constant rows writes them once in ``init_rows(problem, row)``.

The object frame Sigma_a is the tips' midpoint with the orientation midway between the tips
(as in :func:`qpctrl.cooperative.cooperative_kinematics`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from . import kernel as K
from .problem import HierarchyProblem

if TYPE_CHECKING:  # (qpctrl.cooperative imports the kernels of this package)
    from ..cooperative import Grasp
    from .state import TickState

__all__ = ["CooperativeTask", "RedundantRateTask"]

_NO_WRENCH = np.zeros((2, 6))


class CooperativeTask:
    """The 12 cooperative rows: gains, references, the command and the last tick's geometry.

    The references and the last tick's geometry live in one float64 buffer, :attr:`state`, that
    :func:`qpctrl.qp.kernel.cooperative_rows` updates in place each tick; the attributes below
    are views of it (or copies, where noted). The gains are set with :meth:`set_gains` (the
    controller does, from its :class:`~qpctrl.params.ControllerParams`).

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
    sublevels = (("1a", 6), ("1b", 6))  # relative rows strictly above absolute rows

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
        self.params = np.zeros(len(K.PARAMS))  # what the kernel reads (qpctrl.qp.kernel.PARAMS)
        from ..cooperative import GRAVITY

        self.params[K.GX:K.GZ + 1] = GRAVITY
        self.axes = np.zeros((3, 6))  # rows: kf, h_r,d, force-axis mask
        self._S1 = np.eye(6)
        self._twist = np.zeros(6)
        self._wrench = _NO_WRENCH
        self._has_wrench = False
        self._views_of: TickState | None = None
        self._views: tuple = ()

    def set_gains(self, *, kp: float, dt: float, max_pose_error: tuple[float, float], kf: np.ndarray,
                  internal_force: np.ndarray, force_axes: np.ndarray, tool_mass: float,
                  tool_com: float, sensor_sign: float) -> None:
        """The task's constants (validated by the caller); see :class:`~qpctrl.params.ControllerParams`."""
        P = self.params
        P[K.KP], P[K.DT] = kp, dt
        P[K.MAX_P], P[K.MAX_R] = max_pose_error
        P[K.TOOL_MASS], P[K.TOOL_COM], P[K.SENSOR_SIGN] = tool_mass, tool_com, sensor_sign
        self.axes[0], self.axes[1], self.axes[2] = kf, internal_force, force_axes

    def set_command(self, S1: np.ndarray, twist: np.ndarray, wrench: np.ndarray | None) -> None:
        """This tick's inputs: S1 (6, 6), the master twist (6,) [m/s, rad/s], and the raw wrist
        F/T readings (2, 6) [N, N m] or None (no force feedback)."""
        self._S1, self._twist = S1, twist
        self._has_wrench = wrench is not None
        self._wrench = _NO_WRENCH if wrench is None else wrench

    def write(self, state: TickState, problem: HierarchyProblem, row: int = 0) -> None:
        """Rows 0..11 of ``problem`` (this task is level 1, always first) and their targets:
        rows 0..5 relative (level 1a), rows 6..11 absolute (level 1b)."""
        if state is not self._views_of:  # the state's views, looked up once per state
            self._views = (state.J_full, state.cols, state.tips, state.ft)
            self._views_of = state
        J, cols, tips, ft = self._views
        K.cooperative_rows(J, cols, tips, ft, self._S1, self._twist, self._wrench,
                           self._has_wrench, self.params, self.axes, self.state, problem.A,
                           problem.packed)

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
        joint_index: (2,) index of the redundant joint within each arm (0..n-1; not the PA10's
            E1 = 3).
    """

    level = 2
    size = 2

    def __init__(self, joint_index: tuple[int, int]) -> None:
        self.joint_index = tuple(int(j) for j in joint_index)
        self._rates: tuple[float, float] | list[float] = (0.0, 0.0)

    def fill_jacobian(self, A: np.ndarray) -> None:
        """Write the two selector rows into ``A`` (2, 2n)."""
        A[:] = 0.0
        A[0, self.joint_index[0]] = 1.0
        A[1, A.shape[1] // 2 + self.joint_index[1]] = 1.0

    def set_rates(self, rates: tuple[float, float] | list[float]) -> None:
        """This tick's redundant-joint rates of arm 1 and arm 2 [rad/s] (validated by the caller)."""
        self._rates = rates

    def init_rows(self, problem: HierarchyProblem, row: int) -> None:
        """The constant selector rows, once per problem (:func:`~qpctrl.qp.build.problem_for`)."""
        self.fill_jacobian(problem.A[row:row + 2])

    def write(self, state: TickState, problem: HierarchyProblem, row: int) -> None:
        """The targets of rows ``row``, ``row + 1`` (the rows themselves are constant)."""
        col = problem.n + row
        r0, r1 = self._rates
        packed = problem.packed
        packed[0, col] = packed[1, col] = r0
        packed[0, col + 1] = packed[1, col + 1] = r1
