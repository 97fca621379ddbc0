"""Uchiyama-Dauchez symmetric formulation of two arms holding one object (docs/theory.md section 5).

Virtual sticks: each arm i carries a stick r_i, fixed in its hand frame Sigma_hi, from the hand
origin to the object's representative point (the origin of Sigma_a). The stick tip's twist is
``v_i = W(r_i) J_i qdot_i`` with ``W(r) = [[I, -[r]x], [0, I]]`` (r in world axes), so the
stick-tip Jacobian is ``J_ti = W(r_i) J_i`` (6 x 7, world axes).

Sign convention (Uchiyama's, the seed paper's ref. [11]; Chiacchio et al. use the opposite sign
for the relative part):

    absolute   v_a = (v_1 + v_2) / 2          h_a = h_1 + h_2
    relative   v_r = v_1 - v_2                h_r = (h_1 - h_2) / 2

where h_i is the wrench arm i applies to the object at its stick tip. These are dual by virtual
work: ``h_a . v_a + h_r . v_r = h_1 . v_1 + h_2 . v_2``. With x_a pointing from arm 1 towards
arm 2, squeezing the object makes ``[h_r]_x`` (in Sigma_a) positive. The cooperative Jacobian

    J_c = [[J_t1 / 2, J_t2 / 2], [J_t1, -J_t2]]      (12 x 14),   tau = J_c^T [h_a; h_r]

maps qdot to ``[v_a; v_r]``. Its pseudo-inverse decouples per arm
(``v_1 = v_a + v_r/2``, ``v_2 = v_a - v_r/2``, ``qdot_i = J_ti^+ v_i``) and it has a 2-D null
space, one self-motion per arm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from ._validate import as_finite_array, positive_float
from .description import DUAL_SCENE, OBJECT, TOOL
from .qp.kernel import tip_wrenches
from .robot import DualArm, KinematicState

__all__ = ["Grasp", "CooperativeKinematics", "cooperative_kinematics", "cooperative_jacobian",
           "stick_tip_jacobians", "absolute_relative", "arm_twists", "split_wrench",
           "combine_wrenches", "tip_wrenches_from_sensors", "internal_wrench_in_object",
           "GRAVITY", "nominal_object_pose", "nominal_grasp"]

GRAVITY = np.array([0.0, 0.0, -9.81])  # [m/s^2], world frame


def nominal_object_pose() -> np.ndarray:
    """world_T_object of the nominal grasp (4, 4): x_a = world +y (arm 1 -> arm 2), z_a up."""
    T = np.eye(4)
    T[:3, :3] = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    T[:3, 3] = DUAL_SCENE.object_centre
    return T


@dataclass(frozen=True)
class Grasp:
    """A rigid two-handed grasp: each arm's virtual stick and object orientation in its hand.

    Attributes:
        sticks: (2, 3) stick r_i in hand frame Sigma_hi, hand origin -> object point [m].
        hand_R_object: (2, 3, 3) orientation of Sigma_a seen from each hand frame.
        object_mass: mass of the held object [kg] (for the expected h_a = -m g check).
    """

    sticks: np.ndarray
    hand_R_object: np.ndarray
    object_mass: float = OBJECT.mass

    def __post_init__(self) -> None:
        as_finite_array(self.sticks, (2, 3), "sticks")
        positive_float(self.object_mass, "object_mass")
        R = as_finite_array(self.hand_R_object, (2, 3, 3), "hand_R_object")
        for a in range(2):
            if not np.allclose(R[a] @ R[a].T, np.eye(3), atol=1e-9) or np.linalg.det(R[a]) < 0:
                from .errors import InvalidInput

                raise InvalidInput(f"hand_R_object[{a}] must be a rotation matrix")

    @classmethod
    def from_object_pose(cls, world_T_hand: np.ndarray, world_T_object: np.ndarray,
                         object_mass: float = OBJECT.mass) -> Grasp:
        """The grasp that holds ``world_T_object`` with hands at ``world_T_hand`` (2, 4, 4)."""
        Th = as_finite_array(world_T_hand, (2, 4, 4), "world_T_hand")
        To = as_finite_array(world_T_object, (4, 4), "world_T_object")
        sticks = np.stack([Th[a, :3, :3].T @ (To[:3, 3] - Th[a, :3, 3]) for a in range(2)])
        R = np.stack([Th[a, :3, :3].T @ To[:3, :3] for a in range(2)])
        return cls(sticks, R, object_mass)


@dataclass
class CooperativeKinematics:
    """Stick tips and the cooperative Jacobian for one configuration.

    Attributes:
        world_T_tip: (2, 4, 4) each stick tip's frame (the object frame as carried by arm i).
        J_tip: (2, 6, n) stick-tip Jacobians J_ti, world axes (n joints per arm).
        J_c: (12, 2n) cooperative Jacobian, rows [v_a; v_r].
        world_T_object: (4, 4) the object frame: tip midpoint, orientation midway between tips.
    """

    world_T_tip: np.ndarray
    J_tip: np.ndarray
    J_c: np.ndarray
    world_T_object: np.ndarray


# -[r]x flattened (row-major) = r @ _NEG_SKEW: [[0, r2, -r1], [-r2, 0, r0], [r1, -r0, 0]]
_NEG_SKEW = np.zeros((3, 9))
for _i, _k, _comp, _sign in ((0, 1, 2, 1.0), (0, 2, 1, -1.0), (1, 0, 2, -1.0), (1, 2, 0, 1.0),
                             (2, 0, 1, 1.0), (2, 1, 0, -1.0)):
    _NEG_SKEW[_comp, 3 * _i + _k] = _sign
# J_c blocks: [[1/2, 1/2], [1, -1]] per (row block, arm), broadcast over (2, 6, 2, n)
_JC_COEF = np.array([[0.5, 0.5], [1.0, -1.0]]).reshape(2, 1, 2, 1)


def stick_tip_jacobians(world_T_hand: np.ndarray, J_hand: np.ndarray,
                        sticks: np.ndarray) -> np.ndarray:
    """``J_ti = W(R_hi r_i) J_i`` for both arms, (2, 6, n) [m/s, rad/s per rad/s]."""
    r_world = np.matmul(world_T_hand[:, :3, :3], np.asarray(sticks)[:, :, None])  # (2, 3, 1)
    W = np.empty((2, 6, 6))
    W[:] = _EYE6
    W[:, :3, 3:] = (r_world[:, :, 0] @ _NEG_SKEW).reshape(2, 3, 3)
    return np.matmul(W, J_hand)


_EYE6 = np.eye(6)


def cooperative_jacobian(J_tip: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """``J_c = [[J_t1/2, J_t2/2], [J_t1, -J_t2]]`` (12, 2n) from stick-tip Jacobians (2, 6, n)."""
    n = np.shape(J_tip)[2]
    Jc = np.empty((12, 2 * n)) if out is None else out
    np.multiply(_JC_COEF, np.asarray(J_tip).transpose(1, 0, 2), out=Jc.reshape(2, 6, 2, n))
    return Jc


def cooperative_kinematics(kin: KinematicState, grasp: Grasp) -> CooperativeKinematics:
    """Stick tips, their Jacobians, J_c and the object frame from one kinematics pass."""
    tips = np.empty((2, 4, 4))
    tips[:] = np.eye(4)
    for a in range(2):
        R, p = kin.world_T_hand[a, :3, :3], kin.world_T_hand[a, :3, 3]
        tips[a, :3, :3] = R @ grasp.hand_R_object[a]
        tips[a, :3, 3] = p + R @ grasp.sticks[a]
    J_tip = stick_tip_jacobians(kin.world_T_hand, kin.J_hand, grasp.sticks)
    return CooperativeKinematics(tips, J_tip, cooperative_jacobian(J_tip), object_frame(tips))


def object_frame(world_T_tip: np.ndarray) -> np.ndarray:
    """The object frame Sigma_a (4, 4) from the two stick tips' poses (2, 3 or 4, 4), world: the
    tips' midpoint, with the orientation midway between the tips' (half the relative rotation)."""
    obj = np.eye(4)
    obj[:3, 3] = 0.5 * (world_T_tip[0, :3, 3] + world_T_tip[1, :3, 3])
    R0 = world_T_tip[0, :3, :3]
    half = 0.5 * pin.log3(R0.T @ world_T_tip[1, :3, :3])
    obj[:3, :3] = R0 @ pin.exp3(half)
    return obj


def absolute_relative(v1: np.ndarray, v2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Stick-tip twists (6,) x 2 -> (v_a, v_r) = ((v1 + v2)/2, v1 - v2)."""
    return 0.5 * (v1 + v2), v1 - v2


def arm_twists(v_a: np.ndarray, v_r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`absolute_relative`: (v_a + v_r/2, v_a - v_r/2)."""
    return v_a + 0.5 * v_r, v_a - 0.5 * v_r


def split_wrench(h1: np.ndarray, h2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Tip wrenches applied to the object (6,) x 2 -> (h_a, h_r) = (h1 + h2, (h1 - h2)/2)."""
    return h1 + h2, 0.5 * (h1 - h2)


def combine_wrenches(h_a: np.ndarray, h_r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`split_wrench`: (h_a/2 + h_r, h_a/2 - h_r)."""
    return 0.5 * h_a + h_r, 0.5 * h_a - h_r


def tip_wrenches_from_sensors(
    sensor_wrenches: np.ndarray,
    world_T_ft: np.ndarray,
    tip_points: np.ndarray,
    tool_mass: float = TOOL.mass,
    tool_com: float = TOOL.com,
    sensor_sign: float = 1.0,
    gravity: np.ndarray = GRAVITY,
) -> np.ndarray:
    """Wrench each arm applies to the object at its stick tip, world axes, (2, 6) [N, N m].

    The sensor measures (f_s, n_s) in its own frame at its origin s. With ``sensor_sign = +1``
    that is the wrench the arm side exerts on the tool (MuJoCo's convention for a sensor site on
    the tool body); use -1 for a sensor that reports the tool's action on the arm. Quasi-statics
    of the tool (mass m, centre c on the sensor's z axis at ``tool_com``):

        f_t = R f_s + m g
        n_t = R n_s - (p_t - p_s) x R f_s + (p_c - p_t) x m g

    Args:
        sensor_wrenches: (2, 6) [f_s; n_s] of each sensor, sensor axes [N, N m].
        world_T_ft: (2, 4, 4) sensor frame poses.
        tip_points: (2, 3) stick-tip positions (the object point), world [m].
        tool_mass: mass between sensor and object [kg]; tool_com: its offset along sensor z [m].
    """
    h = as_finite_array(sensor_wrenches, (2, 6), "wrenches")
    out = np.empty((2, 6))
    # the same compiled function as the controller's tick; copies keep one array layout (C,
    # writeable), so that no new specialisation is compiled for a strided or read-only input
    tip_wrenches(np.array(h), np.array(world_T_ft, dtype=float), np.array(tip_points, dtype=float),
                 float(tool_mass), float(tool_com), float(sensor_sign),
                 np.array(gravity, dtype=float), out)
    return out


def internal_wrench_in_object(tip_wrenches: np.ndarray, world_R_object: np.ndarray) -> np.ndarray:
    """h_r = (h_1 - h_2)/2 expressed in Sigma_a axes, (6,) [N, N m]; squeezing reads [h_r]_x > 0."""
    _, h_r = split_wrench(tip_wrenches[0], tip_wrenches[1])
    # rows [f; n] times R is R^T applied to each
    return np.matmul(h_r.reshape(2, 3), world_R_object).reshape(6)


def nominal_grasp(robot: DualArm) -> Grasp:
    """The grasp of the robot's nominal configuration: sticks to the object centre.

    The configuration and object pose come from the robot's spec (``[scene]``); the PA10 pair's
    are :data:`qpctrl.description.DUAL_SCENE` (x_a = world +y).
    """
    if robot.nominal_q is None or robot.world_T_object is None:
        if not robot.capabilities.generated_model:
            from .errors import InvalidInput

            raise InvalidInput(f"robot {robot.name!r} has no nominal grasp: its spec's [scene] needs "
                               "object_pose and nominal_q (models/find_spec_grasp.py finds one), or "
                               "pass grasp=Grasp.from_object_pose(...)")
    q = robot.nominal_q if robot.nominal_q is not None else np.array(DUAL_SCENE.nominal_q)
    T = robot.world_T_object if robot.world_T_object is not None else nominal_object_pose()
    kin = robot.kinematics(np.array(q))
    mass = robot.object_mass if robot.object_mass is not None else OBJECT.mass
    return Grasp.from_object_pose(kin.world_T_hand, T, mass)
