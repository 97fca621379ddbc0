"""The compiled kinematics pass (Numba): joint placements, chosen frames and the world Jacobian.

What one ``pinocchio.computeJointJacobians`` + ``updateFramePlacements`` gives the tick, for a
model of 1-DOF revolute and prismatic joints (any axis; a tree such as two arms on one base; the
joints the robot spec locks are already folded into the fixed placements by the reduced model):

    oMi[i] = oMi[parent(i)] * jointPlacement[i] * joint_i(q_i)
    oMf[f] = oMi[parent(f)] * placement[f]
    J[:, v_i] = the joint's twist [v; w] at the world origin, world axes (Pinocchio's data.J):
                revolute w = R_i a, v = p_i x w; prismatic v = R_i a, w = 0.

The model's placements and axes are read once, when :class:`KinematicsPass` is built; each pass
is then one compiled call with no allocation. The results sit where Pinocchio keeps its own, in
the same memory layout (each placement a column-major 3 x 4 ``[R | p]``, J a Fortran-ordered
6 x nv matrix), so the live views of :mod:`qpctrl.robot` and :mod:`qpctrl.qp.state` read either.
Pinocchio stays the reference (``tests/test_kinematics_kernel.py`` checks every shipped robot
against it to 1e-12) and the fall-back: a model with another joint type raises
:class:`UnsupportedModel`, and the caller keeps Pinocchio's pass.

Lengths in metres, angles in radians.
"""

from __future__ import annotations

import logging
import math

import numpy as np
import pinocchio as pin
from numba import njit

from .errors import ModelError

__all__ = ["KinematicsPass", "UnsupportedModel", "compiled_pass", "forward_pass", "hand_pass"]

_jit = njit(cache=True, error_model="numpy", nogil=True)
log = logging.getLogger("qpctrl")

REVOLUTE, PRISMATIC = 0, 1
# ints row per joint (then per frame): (type, parent joint, index in q, index in v)
# floats row per joint: R (9, row-major), p (3), axis (3); per frame: R (9), p (3), unused (3)


class UnsupportedModel(ModelError):
    """The model has a joint the compiled pass does not handle (not a 1-DOF revolute or
    prismatic joint): use Pinocchio's pass."""


@_jit
def forward_pass(q, ints, floats, nj, out, J):
    """One pass at ``q`` (Pinocchio's order, (nq,)) [rad, m].

    Args:
        ints: (nj + nf, 4) int64, floats: (nj + nf, 15) float64: the model (see
            :class:`KinematicsPass`); row 0 is the universe joint (unused).
        nj: the number of joints (universe included).
        out: (nj + nf, 4, 3) placements written: rows 0..nj-1 the joints (oMi), then the frames
            (oMf); each ``out[k]`` is the column-major ``[R | p]`` (``out[k, c, r] = M[r, c]``).
        J: (6, nv) Fortran-ordered, the world Jacobian's columns written (Pinocchio's data.J).
    """
    out[0, :, :] = 0.0
    out[0, 0, 0] = out[0, 1, 1] = out[0, 2, 2] = 1.0
    for i in range(1, nj):
        par = ints[i, 1]
        x = q[ints[i, 2]]
        f = floats[i]
        a0, a1, a2 = f[12], f[13], f[14]
        # the joint's own motion: a rotation about a (Rodrigues) or a translation along it
        if ints[i, 0] == REVOLUTE:
            c, s = math.cos(x), math.sin(x)
            t = 1.0 - c
            m00, m01, m02 = c + t * a0 * a0, t * a0 * a1 - s * a2, t * a0 * a2 + s * a1
            m10, m11, m12 = t * a0 * a1 + s * a2, c + t * a1 * a1, t * a1 * a2 - s * a0
            m20, m21, m22 = t * a0 * a2 - s * a1, t * a1 * a2 + s * a0, c + t * a2 * a2
            # exact for a coordinate axis (the common case), as Pinocchio's RX / RY / RZ
            if a0 == 1.0 or a0 == -1.0 or a1 == 1.0 or a1 == -1.0 or a2 == 1.0 or a2 == -1.0:
                if a0 != 0.0:
                    m00 = 1.0
                if a1 != 0.0:
                    m11 = 1.0
                if a2 != 0.0:
                    m22 = 1.0
            u0 = u1 = u2 = 0.0
        else:
            m00, m01, m02, m10, m11, m12, m20, m21, m22 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
            u0, u1, u2 = a0 * x, a1 * x, a2 * x
        # liMi = placement * joint: R = Rp M, p = Rp u + pp
        l00 = f[0] * m00 + f[1] * m10 + f[2] * m20
        l01 = f[0] * m01 + f[1] * m11 + f[2] * m21
        l02 = f[0] * m02 + f[1] * m12 + f[2] * m22
        l10 = f[3] * m00 + f[4] * m10 + f[5] * m20
        l11 = f[3] * m01 + f[4] * m11 + f[5] * m21
        l12 = f[3] * m02 + f[4] * m12 + f[5] * m22
        l20 = f[6] * m00 + f[7] * m10 + f[8] * m20
        l21 = f[6] * m01 + f[7] * m11 + f[8] * m21
        l22 = f[6] * m02 + f[7] * m12 + f[8] * m22
        lp0 = f[0] * u0 + f[1] * u1 + f[2] * u2 + f[9]
        lp1 = f[3] * u0 + f[4] * u1 + f[5] * u2 + f[10]
        lp2 = f[6] * u0 + f[7] * u1 + f[8] * u2 + f[11]
        P, O = out[par], out[i]
        # oMi = oMparent * liMi (P[c, r] = parent's M[r, c])
        for r in range(3):
            pr0, pr1, pr2 = P[0, r], P[1, r], P[2, r]
            O[0, r] = pr0 * l00 + pr1 * l10 + pr2 * l20
            O[1, r] = pr0 * l01 + pr1 * l11 + pr2 * l21
            O[2, r] = pr0 * l02 + pr1 * l12 + pr2 * l22
            O[3, r] = pr0 * lp0 + pr1 * lp1 + pr2 * lp2 + P[3, r]
        # the joint's column of J: its axis in world axes, at the world origin
        w0 = O[0, 0] * a0 + O[1, 0] * a1 + O[2, 0] * a2
        w1 = O[0, 1] * a0 + O[1, 1] * a1 + O[2, 1] * a2
        w2 = O[0, 2] * a0 + O[1, 2] * a1 + O[2, 2] * a2
        v = ints[i, 3]
        if ints[i, 0] == REVOLUTE:
            p0, p1, p2 = O[3, 0], O[3, 1], O[3, 2]
            J[0, v], J[1, v], J[2, v] = p1 * w2 - p2 * w1, p2 * w0 - p0 * w2, p0 * w1 - p1 * w0
            J[3, v], J[4, v], J[5, v] = w0, w1, w2
        else:
            J[0, v], J[1, v], J[2, v] = w0, w1, w2
            J[3, v] = J[4, v] = J[5, v] = 0.0
    for k in range(nj, ints.shape[0]):
        P, O, f = out[ints[k, 1]], out[k], floats[k]
        for r in range(3):
            pr0, pr1, pr2 = P[0, r], P[1, r], P[2, r]
            O[0, r] = pr0 * f[0] + pr1 * f[3] + pr2 * f[6]
            O[1, r] = pr0 * f[1] + pr1 * f[4] + pr2 * f[7]
            O[2, r] = pr0 * f[2] + pr1 * f[5] + pr2 * f[8]
            O[3, r] = pr0 * f[9] + pr1 * f[10] + pr2 * f[11] + P[3, r]


def compiled_pass(model: pin.Model, frame_ids: list[int], name: str = "",
                  q_order: np.ndarray | None = None) -> KinematicsPass | None:
    """The :class:`KinematicsPass` of ``model``, or None (logged) if it has a joint the compiled
    pass does not handle: the caller then runs Pinocchio's."""
    try:
        return KinematicsPass(model, frame_ids, q_order)
    except UnsupportedModel as err:
        log.info("qpctrl: %s: the kinematics run on Pinocchio's pass (%s)", name or "robot", err)
        return None


@_jit
def hand_pass(q, ints, floats, nj, out, J, hands, T, J_hand):
    """:func:`forward_pass`, then each arm's hand pose and the Jacobian of its origin.

    Args:
        hands: (2, 2) int64 rows (the hand's frame index among the pass's frames, the arm's
            first column in J); the arm's n = J_hand.shape[2] columns follow it.
        T: (2, 3, 4) the hands' ``[R | p]`` written; J_hand: (2, 6, n) their Jacobians in world
            axes written, ``W(p_hand) J_arm`` (rows [v; w], v = v_0 + w x p).
    """
    forward_pass(q, ints, floats, nj, out, J)
    n = J_hand.shape[2]
    for a in range(2):
        H = out[nj + hands[a, 0]]
        for r in range(3):
            for c in range(4):
                T[a, r, c] = H[c, r]
        p0, p1, p2 = H[3, 0], H[3, 1], H[3, 2]
        c0 = hands[a, 1]
        for k in range(n):
            w0, w1, w2 = J[3, c0 + k], J[4, c0 + k], J[5, c0 + k]
            J_hand[a, 0, k] = J[0, c0 + k] + w1 * p2 - w2 * p1
            J_hand[a, 1, k] = J[1, c0 + k] + w2 * p0 - w0 * p2
            J_hand[a, 2, k] = J[2, c0 + k] + w0 * p1 - w1 * p0
            J_hand[a, 3, k], J_hand[a, 4, k], J_hand[a, 5, k] = w0, w1, w2


def _joint_kind(model: pin.Model, i: int) -> tuple[int, np.ndarray]:
    """(type, unit axis in the joint frame) of joint i, or raise :class:`UnsupportedModel`."""
    jm = model.joints[i]
    name = model.names[i]
    if jm.nq != 1 or jm.nv != 1:
        raise UnsupportedModel(f"joint {name!r} ({jm.shortname()}) has nq={jm.nq}, nv={jm.nv}")
    jd = jm.createData()
    x = 0.7
    q = np.zeros(model.nq)  # calc reads the joint's own entry of a whole configuration
    q[jm.idx_q] = x
    jm.calc(jd, q)
    S = np.asarray(jd.S).reshape(6)
    lin, ang = S[:3], S[3:]
    M = jd.M
    if np.linalg.norm(lin) < 1e-15 and abs(np.linalg.norm(ang) - 1.0) < 1e-12:
        kind, axis = REVOLUTE, ang / np.linalg.norm(ang)
        want = pin.SE3(pin.AngleAxis(x, axis).matrix(), np.zeros(3))
    elif np.linalg.norm(ang) < 1e-15 and abs(np.linalg.norm(lin) - 1.0) < 1e-12:
        kind, axis = PRISMATIC, lin / np.linalg.norm(lin)
        want = pin.SE3(np.eye(3), x * axis)
    else:
        raise UnsupportedModel(f"joint {name!r} ({jm.shortname()}) is not a revolute or "
                               "prismatic joint")
    if not np.allclose(M.homogeneous, want.homogeneous, atol=1e-12):
        raise UnsupportedModel(f"joint {name!r} ({jm.shortname()}) does not move as a revolute "
                               "or prismatic joint about its motion axis")
    return kind, axis


def _row(M: pin.SE3) -> np.ndarray:
    return np.concatenate([M.rotation.reshape(9), M.translation, np.zeros(3)])


class KinematicsPass:
    """The compiled pass of ``model`` for the frames ``frame_ids`` (in that order).

    Attributes (rewritten by every :meth:`update`):
        J: (6, nv) world Jacobian, Fortran-ordered, as Pinocchio's ``data.J``.
        placements: (nj + nf, 4, 3) every joint's placement (oMi, joint ids) then the frames'
            (oMf, in the order of ``frame_ids``), each column-major.

    Raises:
        UnsupportedModel: a joint the compiled pass does not handle.
    """

    def __init__(self, model: pin.Model, frame_ids: list[int],
                 q_order: np.ndarray | None = None) -> None:
        nj, nf = model.njoints, len(frame_ids)
        # q_order[k]: Pinocchio's index of the caller's coordinate k (the pass reads the
        # caller's q directly); default Pinocchio's own order
        order = np.arange(model.nq) if q_order is None else np.asarray(q_order)
        where = np.empty(model.nq, dtype=np.int64)
        where[order] = np.arange(model.nq)
        ints = np.zeros((nj + nf, 4), dtype=np.int64)
        floats = np.zeros((nj + nf, 15))
        for i in range(1, nj):
            kind, axis = _joint_kind(model, i)
            if not 0 <= model.parents[i] < i:  # pragma: no cover (Pinocchio orders its tree)
                raise UnsupportedModel(f"joint {model.names[i]!r} comes before its parent")
            ints[i] = kind, model.parents[i], where[model.idx_qs[i]], model.idx_vs[i]
            floats[i] = _row(model.jointPlacements[i])
            floats[i, 12:] = axis
        for k, fid in enumerate(frame_ids):
            f = model.frames[fid]
            ints[nj + k, 1] = f.parentJoint
            floats[nj + k] = _row(f.placement)
        self.nj, self.nf = nj, nf
        self._ints, self._floats = ints, floats
        self.placements = np.zeros((nj + nf, 4, 3))
        self.J = np.zeros((6, model.nv), order="F")
        self.nq = model.nq

    def copy_buffers(self) -> KinematicsPass:
        """The same model with its own output buffers (for another thread's copy)."""
        new = object.__new__(KinematicsPass)
        new.__dict__.update(self.__dict__)
        new.placements = np.zeros_like(self.placements)
        new.J = np.zeros_like(self.J, order="F")
        return new

    def update(self, q: np.ndarray) -> None:
        """One pass at ``q`` (nq,) [rad, m] in the order given as ``q_order`` (finite,
        validated by the caller)."""
        forward_pass(q, self._ints, self._floats, self.nj, self.placements, self.J)

    def frames(self, start: int, count: int, group: int = 0) -> np.ndarray:
        """Read-only live view ``[R | p]`` of frames start..start+count-1 (their index in
        ``frame_ids``): (count, 3, 4), or with ``group`` g (count / g, g, 3, 4)."""
        block = self.placements[self.nj + start: self.nj + start + count]
        view = (block.reshape(count // group, group, 4, 3).transpose(0, 1, 3, 2) if group
                else block.transpose(0, 2, 1))
        view.flags.writeable = False
        return view

    def joint_translation(self, joint_id: int) -> np.ndarray:
        """(3,) live view of joint ``joint_id``'s origin, world [m]."""
        return self.placements[joint_id, 3]
