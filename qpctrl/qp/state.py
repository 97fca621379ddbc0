"""The tick's one owner of the kinematics: ``TickState.update(q)`` once, everyone reads it.

Like mink's ``Configuration``: the controller keeps its own copy of the robot's Pinocchio model,
with one extra frame per arm, the stick tip (the grasp's object frame as carried by that hand),
and its data. One ``computeJointJacobians`` + ``updateFramePlacements`` per tick gives everything
the tick's tasks and limits read, with no per-tick wrappers or copies (the pass itself is
the compiled one of :mod:`qpctrl._kinematics`, Pinocchio's for a joint it does not handle):

    q      (14,)      the configuration of the pass [rad], arm 1 first
    J      (2, 6, 7)  spatial Jacobian of each arm (joint twists at the world origin), arm 1 first
    J_full (6, 14)    the same, as Pinocchio stores it: arm a's columns start at cols[a]
    tips   (2, 3, 4)  [R | p] of both stick tips, world
    ft     (2, 3, 4)  [R | p] of both wrist F/T sensor frames, world
    flanges (2, 3, 4) [R | p] of both flanges, world

The arrays are views that change at the next :meth:`TickState.update`; copy what you keep.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from .._kinematics import compiled_pass
from ..errors import ModelError
from ..robot import JOINTS, PREFIXES, DualArm, arm_jacobian_view, frame_pose_view, pin_q_writer

__all__ = ["TickState"]


class TickState:
    """Per-controller Pinocchio model (with stick-tip frames), its data and their live views.

    Args:
        robot: the dual arm (its model is copied, never modified).
        hand_T_tip: (2, 4, 4) each stick tip's pose in its hand frame.
    """

    def __init__(self, robot: DualArm, hand_T_tip: np.ndarray,
                 points: tuple[str, ...] = ()) -> None:
        model = pin.Model(robot._model)
        tip_ids = []
        for a, p in enumerate(PREFIXES):
            hand_id = robot._hand_ids[a]
            hand = model.frames[hand_id]
            placement = hand.placement * pin.SE3(np.asarray(hand_T_tip[a], dtype=float))
            tip_ids.append(model.addFrame(pin.Frame(f"{p}qpctrl_stick_tip", hand.parentJoint,
                                                    hand_id, placement, pin.FrameType.OP_FRAME)))
        # one frame per (point, arm), in that order, so that all sit evenly in data.oMf
        # A point named by a PA10 joint (S2, E1, W1) on another robot is the origin of the joint
        # of the same index in that arm (as DualArm.skeleton_points does); joint8, joint9, ...
        # name the joints beyond the seventh.
        point_ids = []
        for name in points:
            for a, p in enumerate(PREFIXES):
                full = p + name
                if not model.existJointName(full) and not model.existFrame(full):
                    k = JOINTS.index(name) if name in JOINTS else \
                        int(name[5:]) - 1 if name.startswith("joint") and name[5:].isdigit() else -1
                    if 0 <= k < robot.arm_dof:
                        full = robot.arm_joints[a][k]
                point_ids.append(model.addFrame(_point_frame(model, full, p + name)))
        ft_ids = [model.getFrameId(p + "ft_frame") for p in PREFIXES]
        flange_ids = [model.getFrameId(p + "flange") for p in PREFIXES]
        # The pass updates every frame of its model: keep only the frames read here (a URDF
        # brings one per link and joint, 52 for the PA10 pair), which saves most of that step.
        model, new_id = _kinematic_copy(model, tip_ids + ft_ids + flange_ids + point_ids)
        self._model = model
        self._data = model.createData()
        self.point_names = tuple(points)
        self._pin_q = pin_q_writer(robot._arm_cols)
        self.q = np.zeros(robot.nq)
        self._passed = False
        self.passes = 0  # kinematics passes run (here, or in Controller.step's one compiled call)
        self.cols = np.array([c.start for c in robot._arm_cols], dtype=np.int64)
        # the compiled pass (qpctrl._kinematics), its frames in the order tips, F/T sensors,
        # flanges, points; Pinocchio's where the model has a joint it does not handle
        self._kin = compiled_pass(model, [new_id[f] for f in tip_ids + ft_ids + flange_ids + point_ids],
                                  robot.name, robot._to_pin)
        if self._kin is not None:
            kin = self._kin
            self.J_full = kin.J
            self.tips, self.ft, self.flanges = kin.frames(0, 2), kin.frames(2, 2), kin.frames(4, 2)
            self.points_view = kin.frames(6, 2 * len(points), group=2) if points \
                else np.zeros((0, 2, 3, 4))
        else:
            self.J_full = self._data.J
            self.tips = frame_pose_view(self._data, [new_id[f] for f in tip_ids])
            self.ft = frame_pose_view(self._data, [new_id[f] for f in ft_ids])
            self.flanges = frame_pose_view(self._data, [new_id[f] for f in flange_ids])
            self.points_view = _even_frames_view(self._data, [new_id[f] for f in point_ids],
                                                 len(points))
        self.J = arm_jacobian_view(self.J_full, robot._arm_cols)
        if self._kin is not None:
            self._kin.update(self.q)  # compiled (or loaded from Numba's cache) now, not in a tick

    def update(self, q: np.ndarray) -> None:
        """One pass at ``q`` (14,) [rad], arm 1 first (validated by the caller)."""
        self._passed = True
        self.passes += 1
        self.q[:] = q
        if self._kin is not None:
            self._kin.update(self.q)  # (reads q in our order)
            return
        model, data = self._model, self._data
        pin.computeJointJacobians(model, data, self._pin_q(q))
        pin.updateFramePlacements(model, data)

    def is_at(self, q: np.ndarray) -> bool:
        """Whether the last pass was at exactly ``q`` (14,) [rad] (False before the first)."""
        return self._passed and self.q.tolist() == q.tolist()

    def manipulability(self) -> np.ndarray:
        """(2,) w = sqrt(det(J J^T)) of each arm at the last pass (any reference point) [m, rad]."""
        JJt = np.einsum("aik,ajk->aij", self.J, self.J)
        return np.sqrt(np.maximum(np.linalg.det(JJt), 0.0))

    def world_T(self, frames: np.ndarray) -> np.ndarray:
        """(2, 4, 4) homogeneous copies of a (2, 3, 4) view such as :attr:`flanges`."""
        out = np.tile(np.eye(4), (2, 1, 1))
        out[:, :3, :] = frames
        return out


def _kinematic_copy(model: pin.Model, frame_ids: list[int]) -> tuple[pin.Model, dict[int, int]]:
    """The joints of ``model`` (same ids, order and placements) with only the frames
    ``frame_ids`` (each re-attached to its joint, placement unchanged); returns the new model and
    a map old frame id -> new frame id. Kinematics only: no inertias, limits or other frames."""
    out = pin.Model()
    for jid in range(1, model.njoints):
        got = out.addJoint(model.parents[jid], model.joints[jid], model.jointPlacements[jid],
                           model.names[jid])
        if got != jid:  # pragma: no cover (Pinocchio keeps the order joints are added in)
            raise ModelError("could not copy the robot's joint tree in order")
    new_id = {}
    for fid in frame_ids:
        f = model.frames[fid]
        new_id[fid] = out.addFrame(pin.Frame(f.name, f.parentJoint, 0, f.placement,
                                             pin.FrameType.OP_FRAME))
    if out.nq != model.nq or out.nv != model.nv:  # pragma: no cover (layout guard)
        raise ModelError("the kinematic copy of the robot model changed its configuration size")
    return out, new_id


def _point_frame(model: pin.Model, name: str, label: str | None = None) -> pin.Frame:
    """A frame at joint ``name``'s origin, or a copy of the frame ``name`` (named after ``label``)."""
    label = name if label is None else label
    if model.existJointName(name):
        jid = model.getJointId(name)
        return pin.Frame(f"{label}_qpctrl_point", jid, 0, pin.SE3.Identity(), pin.FrameType.OP_FRAME)
    if not model.existFrame(name):
        raise ModelError(f"no joint or frame {name!r} in the robot model")
    f = model.frames[model.getFrameId(name)]
    return pin.Frame(f"{label}_qpctrl_point", f.parentJoint, f.parentFrame, f.placement,
                     pin.FrameType.OP_FRAME)


def _even_frames_view(data: pin.Data, ids: list[int], k: int) -> np.ndarray:
    """(k, 2, 3, 4) live view [R | p] of frames added in (point, arm) order (see
    :func:`qpctrl.robot.frame_pose_view` for the layout); a copy if the layout differs."""
    if k == 0:
        return np.zeros((0, 2, 3, 4))
    R = [data.oMf[f].rotation for f in ids]
    addr = [r.ctypes.data for r in R]
    step = addr[1] - addr[0]
    even = all(addr[i] - addr[0] == i * step for i in range(len(addr))) and step % 8 == 0
    if even and all(r.strides == (8, 24) for r in R):
        view = np.lib.stride_tricks.as_strided(R[0], shape=(k, 2, 3, 4),
                                               strides=(2 * step, step, 8, 24))
        view.flags.writeable = False
        if all(np.array_equal(view[i // 2, i % 2], data.oMf[f].homogeneous[:3])
               for i, f in enumerate(ids)):
            return view
    raise ModelError("Pinocchio's frame layout is not the one qpctrl reads")  # pragma: no cover
