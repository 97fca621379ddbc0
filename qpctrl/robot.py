"""The dual-arm robot: model loading, forward kinematics, Jacobians, manipulability, null vectors.

Conventions:
    * Each arm has ``n = DualArm.arm_dof`` joints (7 for the paper's arms, the PA10's ``S1``..``W2``;
      more is allowed). ``q`` is (2n,) [rad] (14 for the PA10 pair), arm 1 (right, ``r_S1``..``r_W2``)
      first, then arm 2 (``l_S1``..``l_W2``).
    * Twists are ``[v; omega]`` [m/s, rad/s]; Jacobians are 6 x n per arm, rows in that order.
    * "World axes" Jacobians (Pinocchio's LOCAL_WORLD_ALIGNED) give the velocity of a point fixed
      in a frame, expressed in world axes. The *spatial* Jacobian ``J_s`` has the joint twists at
      the world origin as columns.
    * Manipulability ``w = sqrt(det(J J^T))`` of the 6 x n flange Jacobian [m, rad]. It is the
      same for every reference point and every frame rotation, so any of these Jacobians gives it.

Pinocchio's own joint order (sorted by link name) is hidden behind index maps: callers only ever
see the arm-1-first order above.
"""

from __future__ import annotations

import copy as _copy
import enum
import math
from dataclasses import dataclass
from pathlib import Path
from typing import cast

import numpy as np
import pinocchio as pin

from ._kinematics import compiled_pass, hand_pass
from ._paths import models_dir
from ._validate import as_finite_array, check_choice
from .errors import InvalidInput, ModelError
from .spec import BuiltModel, RobotSpec, build_model, load_spec, locked_values, tool_inertia

__all__ = ["ArmSingularity", "Capabilities", "DualArm", "KinematicState", "SingularFamily",
           "SingularityReport", "load_robot",
           "known_models", "skew", "point_transform"]

JOINTS = ("S1", "S2", "S3", "E1", "E2", "W1", "W2")
PREFIXES = ("r_", "l_")
FRAMES = ("flange", "ft_frame", "hand")
# [s] a joint without a spec deceleration (arms[k].limits.deceleration) brakes with
# velocity_limit / DEFAULT_STOP_TIME: from full speed to rest in 0.2 s, over 0.1 s x its velocity
# limit [rad] (the Panda's datasheet ratios of velocity to acceleration limit lie in 0.13-0.29 s;
# the servos of a simulated slave follow a velocity command with a lag of a few ticks, so a
# stop at a limit spread over 0.2 s = 20 ticks of 10 ms does not overshoot it)
DEFAULT_STOP_TIME = 0.2


def known_models() -> list[str]:
    """Names of the dual-arm robots shipped under models/: folders holding a spec ``<name>.toml``
    (or, as before specs, a dual-arm ``<name>.urdf``); the generated PA10 pair first."""
    root = models_dir()
    names = sorted(p.name for p in root.iterdir() if (p / f"{p.name}.toml").is_file()
                   or ((p / f"{p.name}.urdf").is_file() and _is_dual(p / f"{p.name}.urdf")))
    return sorted(names, key=lambda n: n != "dual_pa10")


def _is_dual(path: Path) -> bool:
    text = path.read_text(errors="replace")
    return all(f'name="{p}{j}"' in text for p in PREFIXES for j in JOINTS)


def load_robot(name_or_path: str | Path) -> DualArm:
    """Load a dual arm by spec name (``models/<name>/<name>.toml``), spec path or URDF path.

    A URDF path must hold the PA10 naming (joints ``r_S1``..``l_W2``, frames ``<p>flange``,
    ``<p>ft_frame``, ``<p>hand``, ``<p>base``); any other robot is described by a spec
    (:mod:`qpctrl.spec`).

    Raises:
        ModelError: unknown name (the message lists the known ones), unreadable or malformed file,
            a spec naming a missing joint or frame, or a model that is not two redundant arms.
    """
    if not isinstance(name_or_path, str | Path) or not str(name_or_path):
        raise ModelError(f"load_robot takes a model name ({', '.join(known_models())}) or a path "
                         f"to a spec .toml or a .urdf file, got {name_or_path!r}")
    candidate = Path(name_or_path)
    if candidate.suffix.lower() == ".toml":
        return DualArm(spec=load_spec(candidate))
    if candidate.suffix.lower() == ".urdf" or candidate.exists():
        return DualArm(candidate)
    name = str(name_or_path)
    spec_path = models_dir() / name / f"{name}.toml"
    if spec_path.is_file():
        return DualArm(spec=load_spec(spec_path))
    path = models_dir() / name / f"{name}.urdf"
    if not path.is_file() or not _is_dual(path):
        raise ModelError(f"unknown robot model {name!r}; known models: {', '.join(known_models())} "
                         "(or pass a path to a spec .toml or a .urdf file)")
    return DualArm(path)


def _name_prefix(names: tuple[str, ...]) -> str:
    """The common prefix of an arm's joint names up to its last ``_`` (``r_``, ``right_``), or ''."""
    common = names[0]
    for n in names[1:]:
        while not n.startswith(common):
            common = common[:-1]
    cut = common.rfind("_")
    return common[:cut + 1] if cut >= 0 else ""


def skew(r: np.ndarray) -> np.ndarray:
    """Cross-product matrix ``[r]x`` of a 3-vector, so that ``skew(a) @ b == cross(a, b)``."""
    return np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])


def point_transform(r: np.ndarray) -> np.ndarray:
    """``W(r) = [[I, -[r]x], [0, I]]`` (6, 6): moves a twist's reference point by ``r`` [m]."""
    W = np.eye(6)
    W[:3, 3:] = -skew(r)
    return W


class SingularFamily(enum.Enum):
    """The PA10's singular families within its joint limits (docs/theory.md section 4)."""

    A = "E1 = 0 (elbow stretched)"
    B_PLUS = "S2 = 0 and S3 = +90 deg (shoulder)"
    B_MINUS = "S2 = 0 and S3 = -90 deg (shoulder)"
    C_PLUS = "W1 = 0 and E2 = +90 deg (wrist)"
    C_MINUS = "W1 = 0 and E2 = -90 deg (wrist)"
    D = "S2 = 0 and W1 = 0"

    @property
    def s3_escape(self) -> str:
        """Whether the S3 self-motion (the hand held still) leads away from this family."""
        return _S3_ESCAPE[self.name]


# docs/theory.md section 4: A keeps the shoulder-wrist distance, which the hand pose fixes; B is
# left after ~21 deg of S3 one way (74 the other), C after ~58-64 deg, D after ~98-136 deg.
_S3_ESCAPE = {"A": "no (the hand pose fixes the elbow angle)", "B_PLUS": "yes, fastest",
              "B_MINUS": "yes, fastest", "C_PLUS": "yes, slowly", "C_MINUS": "yes, slowly",
              "D": "only very slowly"}


@dataclass(frozen=True)
class Capabilities:
    """What a robot's model answers beyond the general n-joint kinematics.

    The callers ask the robot (``robot.capabilities.singular_families``), never which robot it
    is. Today the PA10 pair (the 14 joints ``r_S1``..``l_W2`` of :mod:`qpctrl.description`) has
    all four; every other robot none.

    Attributes:
        singular_families: its singular configurations fall into the named families of
            :class:`SingularFamily` (:meth:`DualArm.singularity`).
        closed_form_self_motion: an offset-free S-R-S arm, whose self-motion at a fixed hand
            pose has a closed form (the self-motion map's fast path, :mod:`qpctrl.selfmotion`).
        generated_model: its model, simulator scene, gripper and drawing are generated from one
            parameter set by :mod:`qpctrl.description` (tool mass ``TOOL``, the default grasp
            ``DUAL_SCENE``, primitive shapes in the viewer) rather than read from a URDF.
        body: collision bodies beyond the two arms (a torso, a base) that the rehearsal checks.
    """

    singular_families: bool = False
    closed_form_self_motion: bool = False
    generated_model: bool = False
    body: bool = True


PA10_CAPABILITIES = Capabilities(singular_families=True, closed_form_self_motion=True,
                                 generated_model=True, body=False)


@dataclass(frozen=True)
class SingularityReport:
    """Which singular family one arm is nearest, and how near.

    Attributes:
        arm: 0 for arm 1 (right), 1 for arm 2 (left): the API's arm index, the same as
            ``RedundantAuthority.arm`` and :meth:`DualArm.arm_slice` (docs/theory.md section 1).
        family: the nearest family.
        distance: joint-space distance to that family's singular set [rad].
        distances: the distance to every family [rad].
        manipulability: w of the arm [m, rad].
    """

    arm: int
    family: SingularFamily
    distance: float
    distances: dict[SingularFamily, float]
    manipulability: float


@dataclass(frozen=True)
class ArmSingularity:
    """How near one arm is to a singularity, for any arm of n >= 7 joints (no named families needed).

    Attributes:
        arm: 0 for arm 1 (right), 1 for arm 2 (left).
        manipulability: w = sqrt(det(J J^T)) [m, rad] (point- and axes-invariant).
        gradient: (n,) exact dw/dq [m per rad] (the motion-cross-product formula).
        null_vector: (n,) unit self-motion direction, signed so that the redundant joint's
            component is >= 0 (moving along it turns the redundant joint forwards). With 7
            joints the one self-motion; with more, the redundant joint's own: ``N e_j / |N e_j|``
            for the null-space projector ``N = I - J^+ J`` (the self-motion that turns the joint
            with the least motion of the others, what the tick's least-norm level does).
        sigma_min: smallest singular value of the flange Jacobian (world axes) [m/s or rad/s
            per rad/s]; it depends on the reference point, unlike w.
        weakest_direction: (6,) unit task-space twist direction ``[v; omega]`` (world axes, at
            the flange) the arm can least produce: the left singular vector of sigma_min.
        redundant_joint: index (0..n-1) of the redundant joint within the arm.
        redundant_share: ``|n_j|`` of the unit null vector, ``sqrt(N_jj)`` (0: the joint has no
            authority).
        dw_dredundant: ``(n . grad w) / n_j`` [m per rad]: the change of w per radian of the
            redundant joint when it drives the self-motion (0 when ``n_j`` is 0).
        raises_w: whether turning the redundant joint forwards along the self-motion raises w
            (the sign of ``n . grad w`` with n signed as above).
    """

    arm: int
    manipulability: float
    gradient: np.ndarray
    null_vector: np.ndarray
    sigma_min: float
    weakest_direction: np.ndarray
    redundant_joint: int
    redundant_share: float
    dw_dredundant: float
    raises_w: bool


def _wrap(angle: float) -> float:
    """Wrap to (-pi, pi]."""
    return math.remainder(angle, 2 * math.pi)


def _family_distances(qa: np.ndarray) -> dict[SingularFamily, float]:
    s2, s3, e1, e2, w1 = qa[1], qa[2], qa[3], qa[4], qa[5]
    half = math.pi / 2
    return {
        SingularFamily.A: abs(e1),
        SingularFamily.B_PLUS: math.hypot(s2, _wrap(s3 - half)),
        SingularFamily.B_MINUS: math.hypot(s2, _wrap(s3 + half)),
        SingularFamily.C_PLUS: math.hypot(w1, _wrap(e2 - half)),
        SingularFamily.C_MINUS: math.hypot(w1, _wrap(e2 + half)),
        SingularFamily.D: math.hypot(s2, w1),
    }


class KinematicState:
    """Everything one tick needs from the kinematics, computed in one pass.

    Filled by :meth:`DualArm.kinematics`. The hand poses and hand Jacobians are computed eagerly
    (the controller needs them every tick); the rest is derived from them on first access and
    cached, so a tick pays only for what it reads.

    Attributes (arm index first, arm 1 = 0):
        q: (2n,) configuration [rad].
        world_T_hand: (2, 4, 4) hand (grip-face) frame poses [m].
        J_hand: (2, 6, n) Jacobians of the hand origin, world axes [m/s, rad/s per rad/s].
        world_T_flange, world_T_ft: (2, 4, 4) flange and F/T-sensor frame poses [m] (derived).
        J_spatial: (2, 6, n) spatial Jacobians, joint twists at the world origin (derived).
        manipulability: (2,) w of each arm [m, rad] (derived; w is point- and axes-invariant).
    """

    __slots__ = ("q", "world_T_hand", "J_hand", "_hand_T", "_cache", "_T_rows", "_T_flat")

    def __init__(self, hand_T_flange: np.ndarray, hand_T_ft: np.ndarray, arm_dof: int = 7) -> None:
        self.q = np.zeros(2 * arm_dof)
        self.world_T_hand = np.tile(np.eye(4), (2, 1, 1))
        self._T_rows = self.world_T_hand[:, :3]  # the [R | p] rows, filled by DualArm.kinematics
        self._T_flat = self.world_T_hand.reshape(32)
        self.J_hand = np.zeros((2, 6, arm_dof))
        self._hand_T = {"flange": hand_T_flange, "ft": hand_T_ft}
        self._cache: dict[str, np.ndarray] = {}

    def _invalidate(self) -> None:
        self._cache.clear()

    def _derived(self, key: str) -> np.ndarray:
        if key not in self._cache:
            if key in self._hand_T:
                value = self.world_T_hand @ self._hand_T[key]
            elif key == "J_spatial":
                p = self.world_T_hand[:, :3, 3]
                value = np.stack([point_transform(-p[a]) @ self.J_hand[a] for a in range(2)])
            else:  # manipulability
                value = _manipulability_batch(self.J_hand)
            self._cache[key] = value
        return self._cache[key]

    @property
    def world_T_flange(self) -> np.ndarray:
        return self._derived("flange")

    @property
    def world_T_ft(self) -> np.ndarray:
        return self._derived("ft")

    @property
    def J_spatial(self) -> np.ndarray:
        return self._derived("J_spatial")

    @property
    def manipulability(self) -> np.ndarray:
        return self._derived("manipulability")


class DualArm:
    """Two redundant arms in one Pinocchio model, seen through the arm-1-first joint order.

    Each arm has :attr:`arm_dof` joints, the same for both: 7 is the paper's case (the PA10 pair,
    the Panda, the Baxter), and every part of qpctrl runs on it; arms of more joints (a Panda on
    a linear axis: 8) run through all of it the same way: the null space is wider, and the tick,
    the self-motion map and the reports follow each redundant joint's own self-motion (the
    least-norm motion that turns it with the hands still).

    Args:
        urdf_path: a URDF with joints ``r_S1``..``r_W2`` and ``l_S1``..``l_W2`` and frames
            ``<p>base``, ``<p>flange``, ``<p>ft_frame``, ``<p>hand`` (as generated by
            qpctrl.description); or None with ``spec``.
        spec: a robot spec (:func:`qpctrl.spec.load_spec`): any pair of arms of n >= 7 joints, from
            one URDF holding both or two copies of a single-arm URDF.

    Attributes (besides the kinematics): ``spec`` (or None), ``arm_dof`` (n), ``nq`` (2n),
    ``joint_names`` (2n,), ``arm_joints`` (the n names of each arm), ``default_redundant_joint``
    (one per arm: a name, an index or ``"auto"``), ``manipulability_threshold`` [m, rad],
    ``nominal_q`` (2n,) [rad] or None, ``world_T_object`` (4, 4) [m] or None, ``object_size``
    (3,) [m] or None, ``urdf_text`` and ``package_dirs`` (for collision and visual geometry),
    ``path`` (the model file for one-file robots, else the spec), ``tool_mass`` [kg] /
    ``tool_com`` [m] (beyond each wrist sensor, see :meth:`_set_tool`), ``lower``, ``upper``
    (2n,) [rad], ``velocity_limit`` (2n,) [rad/s], ``deceleration_limit`` (2n,) [rad/s^2] (how
    hard a joint brakes before a position limit: the spec's ``limits.deceleration``, else
    ``velocity_limit / DEFAULT_STOP_TIME``, 0.2 s).
    """

    arm_dof = 7  # joints per arm (set per instance)
    nq = 14  # 2 * arm_dof

    def __init__(self, urdf_path: str | Path | None = None, *, spec: RobotSpec | None = None) -> None:
        self.spec = spec
        self._built: BuiltModel | None = None
        if spec is not None:
            built = build_model(spec)
            model = built.model
            self.path = built.files[0] if len(built.files) == 1 else spec.path
            self.name = spec.name
            self.joint_names = built.joint_names
            self.urdf_text, self.package_dirs = built.urdf_text, built.package_dirs
            self._built = built
            where = f"robot spec {str(spec.path)!r}"
            counts = [len(a.joints) for a in spec.arms]
            if counts[0] != counts[1]:
                raise ModelError(f"{where}, field 'arms[1].joints': found {counts[1]} joints, arm 1 "
                                 f"has {counts[0]}; both arms need the same number of joints")
            self.arm_dof, self.nq = counts[0], 2 * counts[0]
        else:
            if urdf_path is None:
                raise ModelError("DualArm needs a URDF path or a spec (qpctrl.load_robot(name) loads "
                                 "either)")
            path = Path(urdf_path)
            if not path.is_file():
                raise ModelError(f"cannot read robot model file {str(path)!r}: no such file")
            try:
                model = pin.buildModelFromUrdf(str(path))
            except (RuntimeError, ValueError) as err:
                raise ModelError(f"malformed robot model file {str(path)!r}: {err}") from err
            self.path = path
            self.name = path.stem
            self.urdf_text, self.package_dirs = path.read_text(), [str(path.parent)]
            where = f"robot model {str(path)!r}"
            self.joint_names = tuple(p + j for p in PREFIXES for j in JOINTS)
            missing = [n for n in self.joint_names if not model.existJointName(n)]
            if missing or model.nq != 14 or model.nv != 14:
                raise ModelError(f"{where} is not a dual 7-DOF arm: expected the 14 revolute joints "
                                 f"{', '.join(self.joint_names)}; missing {missing} (describe any "
                                 "other robot with a spec: models/<name>/<name>.toml)")
        self._setup(model, where)
        n = self.arm_dof
        self.arm_joints = (self.joint_names[:n], self.joint_names[n:])
        # the part of each arm's joint names that tells the arms apart (r_, right_)
        self.arm_prefixes = tuple(spec.arms[a].prefix if spec is not None and spec.two_copies
                                  else _name_prefix(self.arm_joints[a]) for a in range(2))
        self._shares: np.ndarray | None = None
        # the PA10's closed forms (named singular families, S-R-S self-motion, generated
        # models) apply to the PA10 pair's 14 joints only
        pa10 = self.joint_names == tuple(p + j for p in PREFIXES for j in JOINTS)
        self.capabilities = PA10_CAPABILITIES if pa10 else Capabilities()
        if spec is not None:
            self.default_redundant_joint = tuple(a.redundant_joint for a in spec.arms)
            self.manipulability_threshold = spec.manipulability_threshold
            sc = spec.scene
            self.nominal_q = None if sc.nominal_q is None else sc.nominal_q.copy()
            self.world_T_object = None if sc.world_T_object is None else sc.world_T_object.copy()
            self.object_size = None if sc.object_size is None else np.array(sc.object_size)
            self.object_mass = sc.object_mass
            self._set_tool(spec, built)
            if self.nominal_q is not None and not self.within_limits(self.nominal_q):
                k = int(np.argmax((self.nominal_q < self.lower) | (self.nominal_q > self.upper)))
                raise ModelError(f"{where}, field 'scene.nominal_q': joint {self.joint_names[k]} = "
                                 f"{self.nominal_q[k]:.4f} rad is outside its limits "
                                 f"[{self.lower[k]:.4f}, {self.upper[k]:.4f}]")
        else:
            from .description import DUAL_SCENE, OBJECT  # the generated PA10 pair's scene

            self.default_redundant_joint = ("r_S3", "l_S3")
            self.manipulability_threshold = 0.1
            self.nominal_q = np.array(DUAL_SCENE.nominal_q)
            T = np.eye(4)
            T[:3, :3] = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
            T[:3, 3] = DUAL_SCENE.object_centre
            self.world_T_object = T
            self.object_size = np.array([OBJECT.length, OBJECT.width, OBJECT.height])
            self.object_mass = OBJECT.mass
            self._set_tool(None, None)

    def _set_tool(self, spec: RobotSpec | None, built: BuiltModel | None) -> None:
        """``tool_mass`` [kg] and ``tool_com`` [m]: what hangs beyond each wrist sensor.

        The PA10 pair's tool is :data:`qpctrl.description.TOOL` (its generated scene's palm and
        pad); any other robot's is read from its URDF (:func:`qpctrl.spec.tool_inertia`: every
        link beyond the sensor frame's link, the locked joints at their values). The controller
        compensates one mass at ``tool_com`` on each sensor's z axis: the two arms' mean (equal
        for the shipped robots), ``tool_com_offaxis`` [m] is how far off that axis the centre
        of mass really lies (its weight's moment about it is not compensated).
        """
        from .description import TOOL

        if spec is None or built is None or self.capabilities.generated_model:
            self.tool_mass, self.tool_com, self.tool_com_offaxis = TOOL.mass, TOOL.com, 0.0
            return
        locked = locked_values(built.full_model, built.q_locked, built.joint_names, spec.name)
        masses, coms = tool_inertia(spec, built.urdf_text, locked)
        self.tool_mass = float(masses.mean())
        self.tool_com = float(coms[:, 2].mean())
        self.tool_com_offaxis = float(np.linalg.norm(coms[:, :2], axis=1).max())

    def full_model(self) -> tuple[pin.Model, np.ndarray]:
        """The model before the joints outside the arms were locked, and its locked configuration.

        Returns a copy of that Pinocchio model (the one the URDF's collision and visual geometry
        attach to) and its configuration (nq_full,) with every locked joint at its spec value;
        :meth:`full_configuration` puts the arms' joints in. For a robot with no locked joints
        this is the robot's own model.
        """
        if self._built is not None:
            return pin.Model(self._built.full_model), self._built.q_locked.copy()
        return pin.Model(self._model), pin.neutral(self._model)

    def full_configuration(self, q: object, model: pin.Model | None = None) -> np.ndarray:
        """``q`` (2n,) [rad] written into the full model's configuration (see :meth:`full_model`)."""
        qv = self.check_q(q)
        full, q_full = self.full_model() if model is None else (model, self.full_model()[1])
        idx = [full.idx_qs[full.getJointId(n)] for n in self.joint_names]
        q_full[idx] = qv
        return q_full

    def self_motion_shares(self, samples: int = 200, seed: int = 0) -> np.ndarray:
        """Median share ``|n_j| / |n|`` of each joint in each arm's self-motion, (2, n).

        With more than 7 joints per arm the share of joint j is ``sqrt(N_jj)`` for the null-space
        projector ``N = I - J^+ J`` (how far a unit of self-motion can turn it; for 7 joints the
        same as ``|n_j|`` of the unit null vector).

        Over ``samples`` configurations drawn uniformly inside the limits (seeded, so the answer
        is the same every time; computed once and cached for the defaults). A joint whose median
        share is ~0 never takes part in the self-motion (the PA10's E1) and cannot be the
        redundant joint; ``redundant_joint="auto"`` picks the largest.
        """
        if self._shares is not None and (samples, seed) == (200, 0):
            return self._shares
        rng = np.random.default_rng(seed)
        out = np.empty((samples, 2, self.arm_dof))
        for i in range(samples):
            out[i] = [joint_shares(J) for J in self.kinematics(rng.uniform(self.lower,
                                                                         self.upper)).J_spatial]
        shares = np.median(out, axis=0)
        shares.flags.writeable = False
        if (samples, seed) == (200, 0):
            self._shares = shares
        return shares

    def _setup(self, model: pin.Model, where: str) -> None:
        self._model = model
        self._data = model.createData()
        # Ours -> Pinocchio's index in q / v (identical for revolute joints). Each arm is one
        # contiguous, increasing block in Pinocchio's order, so slices (views) do the mapping.
        if model.nq != self.nq or model.nv != self.nq:
            raise ModelError(f"{where}: the reduced model has {model.nq} coordinates, expected "
                             f"{self.nq} (two arms of {self.arm_dof} 1-DOF joints)")
        self._to_pin = np.array([model.idx_qs[model.getJointId(n)] for n in self.joint_names])
        blocks = self._to_pin.reshape(2, self.arm_dof)
        if np.any(np.diff(blocks, axis=1) != 1):
            raise ModelError(f"{where}: each arm's joints must form one chain from the base")
        self._arm_cols = [slice(int(b[0]), int(b[0]) + self.arm_dof) for b in blocks]
        self._frame_ids = {}
        for f in FRAMES + ("base",):
            for p in PREFIXES:
                if not model.existFrame(p + f):
                    raise ModelError(f"{where} has no frame {p + f!r}; required frames: "
                                     f"{', '.join(FRAMES + ('base',))} for each arm (prefixes r_, l_)")
                self._frame_ids[p + f] = model.getFrameId(p + f)
        self._hand_ids = [self._frame_ids[p + "hand"] for p in PREFIXES]
        self.lower = model.lowerPositionLimit[self._to_pin].copy()
        self.upper = model.upperPositionLimit[self._to_pin].copy()
        self.velocity_limit = model.velocityLimit[self._to_pin].copy()
        if self.spec is not None:
            for k, arm in enumerate(self.spec.arms):
                for key, target in (("lower", self.lower), ("upper", self.upper),
                                    ("velocity", self.velocity_limit)):
                    if key in arm.limits:
                        target[self.arm_slice(k)] = arm.limits[key]
        bad = [(n, lo, hi, v) for n, lo, hi, v in zip(self.joint_names, self.lower, self.upper,
                                                         self.velocity_limit, strict=True)
               if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi and np.isfinite(v) and v > 0)]
        if bad:
            n, lo, hi, v = bad[0]
            k = self.joint_names.index(n)
            fieldname = f"arms[{k // self.arm_dof}].limits" if self.spec is not None else "limits"
            raise ModelError(f"{where}, field {fieldname!r}: joint {n} has limits lower={lo}, "
                             f"upper={hi} [rad], velocity={v} [rad/s]; each joint needs finite "
                             "lower < upper and a positive velocity limit")
        # the deceleration each joint brakes with near a position limit (qpctrl.qp.limits):
        # the spec's arms[k].limits.deceleration, else one that stops from the velocity limit
        # within DEFAULT_STOP_TIME
        self.deceleration_limit = self.velocity_limit / DEFAULT_STOP_TIME
        if self.spec is not None:
            for k, arm in enumerate(self.spec.arms):
                if "deceleration" in arm.limits:
                    self.deceleration_limit[self.arm_slice(k)] = arm.limits["deceleration"]
        for arr in (self.lower, self.upper, self.velocity_limit, self.deceleration_limit):
            arr.flags.writeable = False
        # Arm base poses (the fixed base frames) and the constant hand -> flange / sensor offsets.
        pin.framesForwardKinematics(model, self._data, pin.neutral(model))
        oMf = self._data.oMf
        self.base_poses = np.stack([oMf[self._frame_ids[p + "base"]].homogeneous for p in PREFIXES])
        self.base_poses.flags.writeable = False
        hand_T = [{f: oMf[self._frame_ids[p + "hand"]].actInv(oMf[self._frame_ids[p + f]]).homogeneous
                   for f in ("flange", "ft_frame")} for p in PREFIXES]
        # (2, 4, 4) each arm's own constant offsets (the tools may differ)
        self._hand_T_flange = np.stack([h["flange"] for h in hand_T])
        self._hand_T_ft = np.stack([h["ft_frame"] for h in hand_T])
        # the compiled pass (qpctrl._kinematics): both hands' frames; Pinocchio's for a joint it
        # does not handle
        self._kin = compiled_pass(model, self._hand_ids, self.name, self._to_pin)
        self._hands = np.array([[a, self._arm_cols[a].start] for a in range(2)], dtype=np.int64)
        self._bind_scratch()
        if self._kin is not None:  # compiled (or loaded from Numba's cache) now
            self.kinematics(np.zeros(self.nq), validate=False)
        # W(p_hand) of both arms, flattened, is linear in world_T_hand (its [3, 3] entries give
        # the identity part): W.ravel() = _W_of_T @ world_T_hand.ravel().
        self._W_of_T = _point_transform_map()

    def _bind_scratch(self) -> None:
        """The per-instance scratch around ``self._data``: the state, the q writer, the live
        views into Pinocchio's data (no per-call wrappers or copies: the spatial Jacobian of each
        arm in our order (2, 6, n) and both hands' [R | p] (2, 3, 4)) and W's buffer."""
        self._state = self.new_state()
        self._pin_q = pin_q_writer(self._arm_cols)
        self._J_arms = arm_jacobian_view(self._data.J, self._arm_cols)
        self._hand_Rp = frame_pose_view(self._data, self._hand_ids)
        self._W = np.empty((2, 6, 6))
        self._W_flat = self._W.reshape(72)
        if self._kin is not None:  # its own output buffers (the model's arrays are shared)
            self._kin = self._kin.copy_buffers()

    def copy(self) -> DualArm:
        """An independent copy for another thread: the same (immutable) model and limits, its own
        Pinocchio data, scratch state and live views.

        The kinematics methods reuse one Pinocchio data per instance, so two threads must never
        call one instance at once (e.g. a background path check beside a station's tick).
        """
        new = _copy.copy(self)
        new._data = self._model.createData()
        new._bind_scratch()
        return new

    def new_state(self) -> KinematicState:
        """A fresh :class:`KinematicState` to pass as ``out=`` (one per independent user)."""
        return KinematicState(self._hand_T_flange, self._hand_T_ft, self.arm_dof)

    # ------------------------------------------------------------------------------------------
    # validation

    def check_q(self, q: object, name: str = "q") -> np.ndarray:
        """Return q as a finite (2n,) float array, or raise :class:`InvalidInput`."""
        return as_finite_array(q, (self.nq,), name)

    def check_frame(self, frame: str) -> str:
        """Return ``frame`` if it is one of ``flange``, ``ft_frame``, ``hand``; else raise."""
        return check_choice(frame, FRAMES, "frame")

    def within_limits(self, q: np.ndarray, margin: float = 0.0) -> bool:
        """True if every joint is within its position limits shrunk by ``margin`` [rad]."""
        return bool(np.all(q >= self.lower + margin) and np.all(q <= self.upper - margin))

    # ------------------------------------------------------------------------------------------
    # kinematics

    def kinematics(self, q: object, out: KinematicState | None = None,
                   validate: bool = True) -> KinematicState:
        """One kinematics pass: frame poses, hand and spatial Jacobians, manipulability.

        Args:
            q: (2n,) [rad].
            out: a state to fill in place; by default the robot's own (overwritten next call).
            validate: check shape and finiteness (the controller validates once itself).
        """
        qv = self.check_q(q) if validate else cast(np.ndarray, q)
        s = self._state if out is None else out
        model, data = self._model, self._data
        s.q[:] = qv
        s._cache.clear()
        if self._kin is not None:  # one compiled call: the pass, the hands' poses and Jacobians
            k = self._kin
            hand_pass(s.q, k._ints, k._floats, k.nj, k.placements, k.J, self._hands, s._T_rows,
                      s.J_hand)
            return s
        pin.computeJointJacobians(model, data, self._pin_q(qv))
        pin.updateFramePlacements(model, data)
        s._T_rows[:] = self._hand_Rp
        # J_hand = W(p_hand) J_spatial (the LOCAL_WORLD_ALIGNED frame Jacobian), both arms at once
        self._W_of_T.dot(s._T_flat, self._W_flat)
        np.matmul(self._W, self._J_arms, out=s.J_hand)
        return s

    def flange_poses(self, q: object) -> np.ndarray:
        """world_T_flange of both arms, (2, 4, 4) [m]."""
        return self.kinematics(q).world_T_flange.copy()

    def frame_poses(self, q: object, frame: str = "flange") -> np.ndarray:
        """world_T_<frame> of both arms, (2, 4, 4) [m]; frame in flange, ft_frame, hand."""
        self.check_frame(frame)
        s = self.kinematics(q)
        return {"flange": s.world_T_flange, "ft_frame": s.world_T_ft,
                "hand": s.world_T_hand}[frame].copy()

    def jacobians(self, q: object, frame: str = "flange",
                  offset: object | None = None) -> np.ndarray:
        """Per-arm Jacobians of a point fixed in ``frame``, in world axes, (2, 6, n).

        Args:
            q: (2n,) [rad].
            frame: ``flange``, ``ft_frame`` or ``hand``.
            offset: (2, 3) the point in each arm's ``frame`` coordinates [m]; default its origin.
        """
        self.check_frame(frame)
        s = self.kinematics(q)
        poses = {"flange": s.world_T_flange, "ft_frame": s.world_T_ft, "hand": s.world_T_hand}[frame]
        off = np.zeros((2, 3)) if offset is None else as_finite_array(offset, (2, 3), "offset")
        points = poses[:, :3, 3] + np.einsum("aij,aj->ai", poses[:, :3, :3], off)
        return np.stack([point_transform(points[a]) @ s.J_spatial[a] for a in range(2)])

    def spatial_jacobians(self, q: object) -> np.ndarray:
        """Spatial Jacobians (2, 6, n): columns are joint twists at the world origin."""
        return self.kinematics(q).J_spatial.copy()

    def skeleton_points(self, q: object) -> np.ndarray:
        """Points along each arm for capsule models, (2, 6, 3) [m], world.

        The origins of joints 1, 2, 4 and 6 (the PA10's base, shoulder centre S1/S2/S3, elbow E1,
        wrist centre E2/W1/W2), then the flange and the hand. For another arm these are its
        joints of the same index, which may not be where its links bend; an arm of more than 7
        joints is taken as extra joints at its base (a rail, a torso), so its last seven count.
        """
        s = self.kinematics(q)
        out = np.empty((2, 6, 3))
        extra = self.arm_dof - 7
        for a in range(2):
            for k, jj in enumerate((extra, extra + 1, extra + 3, extra + 5)):
                jid = self._model.getJointId(self.arm_joints[a][jj])
                out[a, k] = self._data.oMi[jid].translation if self._kin is None \
                    else self._kin.joint_translation(jid)
            out[a, 4] = s.world_T_flange[a, :3, 3]
            out[a, 5] = s.world_T_hand[a, :3, 3]
        return out

    def manipulability(self, q: object) -> np.ndarray:
        """w = sqrt(det(J J^T)) of each arm, (2,) [m, rad] (Yoshikawa; the paper's eq. 3)."""
        return self.kinematics(q).manipulability.copy()

    def manipulability_gradient(self, q: object) -> np.ndarray:
        """Exact dw/dq of each arm, (2, n) [m per rad] (the paper's eq. 2, no finite differences).

        ``dw/dq_l = w tr((J J^T)^-1 (dJ/dq_l) J^T)`` with the spatial Jacobian, whose column k
        moves as ``d xi_k / d q_l = xi_l x xi_k`` (motion cross product) for ``k > l``, else 0.
        """
        s = self.kinematics(q)
        return np.stack([manipulability_gradient(s.J_spatial[a]) for a in range(2)])

    def null_vectors(self, q: object) -> np.ndarray:
        """Unit self-motion direction of each 7-joint arm, (2, 7), signed like the cofactor vector.

        Arms of more joints have a wider null space: see :meth:`null_space` and
        :meth:`singularity_report` (each redundant joint's own self-motion).
        """
        c = self.null_vectors_cofactor(q)
        norms = np.linalg.norm(c, axis=1, keepdims=True)
        return c / np.where(norms > 0.0, norms, 1.0)

    def null_vectors_cofactor(self, q: object) -> np.ndarray:
        """Cofactor null vector of each arm, (2, 7): ``c_k = (-1)^k det(J without column k)``.

        ``J c = 0`` and, by Cauchy-Binet, ``|c| = w``. Independent of reference point and axes.
        7-joint arms only (:class:`InvalidInput` otherwise: use :meth:`null_space`).
        """
        self._require_seven("null_vectors_cofactor", "null_space")
        s = self.kinematics(q)
        return np.stack([cofactor_null_vector(s.J_spatial[a]) for a in range(2)])

    def null_space(self, q: object) -> np.ndarray:
        """Orthonormal basis of each arm's self-motion space, (2, n, n - 6) [per rad]: the
        columns span ``{x : J x = 0}`` (right singular vectors), for an arm of rank 6."""
        s = self.kinematics(q)
        return np.stack([np.linalg.svd(J)[2][6:].T for J in s.J_spatial])

    def _require_seven(self, what: str, instead: str) -> None:
        if self.arm_dof != 7:
            raise InvalidInput(f"{what}() is defined for arms of 7 joints (one self-motion); "
                               f"{self.name!r} has {self.arm_dof} per arm: use {instead}()")

    def singularity(self, q: object) -> tuple[SingularityReport, SingularityReport]:
        """Classify each arm against the PA10's singular families A, B+-, C+-, D (theory.md 4).

        A PA10 extra: other robots raise :class:`InvalidInput`; use :meth:`singularity_report`,
        which works for any arm.
        """
        if not self.capabilities.singular_families:
            raise InvalidInput(f"singularity() classifies the PA10's named singular families; "
                               f"{self.name!r} is not a PA10 pair: use singularity_report(q)")
        qv = self.check_q(q)
        w = self.manipulability(qv)
        reports = []
        for a in range(2):
            dist = _family_distances(qv[self.arm_slice(a)])
            fam = min(dist, key=dist.__getitem__)
            reports.append(SingularityReport(a, fam, dist[fam], dist, float(w[a])))
        return reports[0], reports[1]

    def singularity_report(self, q: object, redundant_joint: object = (2, 2)
                           ) -> tuple[ArmSingularity, ArmSingularity]:
        """w, its exact gradient, the null vector, sigma_min and its direction, per arm.

        Args:
            q: (2n,) [rad].
            redundant_joint: the redundant joint's index within each arm, one int or a pair
                (default 2, the third joint: the PA10's S3, the Panda's joint 3, the Baxter's e0).
        """
        qv = self.check_q(q)
        last = self.arm_dof - 1
        pair = (redundant_joint, redundant_joint) if isinstance(redundant_joint, int) \
            else tuple(redundant_joint) if isinstance(redundant_joint, tuple | list) else ()
        if len(pair) != 2 or not all(isinstance(j, int) and not isinstance(j, bool) and 0 <= j <= last
                                     for j in pair):
            raise InvalidInput(f"redundant_joint must be an index 0..{last} or a pair of them, got "
                               f"{redundant_joint!r}")
        s = self.kinematics(qv)
        w = s.manipulability.copy()
        J_flange = np.stack([point_transform(s.world_T_flange[a, :3, 3] - s.world_T_hand[a, :3, 3])
                             @ s.J_hand[a] for a in range(2)])
        Js = s.J_spatial.copy()
        out = []
        for a in range(2):
            grad = manipulability_gradient(Js[a])
            j = int(pair[a])
            n = joint_self_motion(Js[a], j)
            U, sig, _ = np.linalg.svd(J_flange[a])
            nj = float(n[j])
            slope = float(n @ grad)
            out.append(ArmSingularity(arm=a, manipulability=float(w[a]), gradient=grad,
                                      null_vector=n, sigma_min=float(sig[-1]),
                                      weakest_direction=U[:, -1].copy(), redundant_joint=j,
                                      redundant_share=abs(nj),
                                      dw_dredundant=slope / nj if nj > 1e-12 else 0.0,
                                      raises_w=slope > 0.0))
        return out[0], out[1]

    def short_joint_names(self, arm: int) -> tuple[str, ...]:
        """Arm ``arm``'s n joint names without the arm's prefix (the PA10's ``S1`` .. ``W2``, a
        Panda's ``panda_joint1`` .., the Baxter's ``s0`` ..)."""
        prefix = self.arm_prefixes[arm]
        return tuple(n[len(prefix):] for n in self.arm_joints[arm])

    def redundant_joint_index(self, name: object, arm: int) -> int:
        """The index (0..n-1) within arm ``arm`` of a redundant joint given by name, index or ``"auto"``.

        A name is the robot's own joint name (``r_S3``, ``right_e0``, ``l_panda_joint3``) or the
        same without the arm's prefix (``S3``, ``e0``, ``panda_joint3``). ``"auto"`` is the joint with
        the largest median share ``|n_j| / |n|`` of the self-motion over random configurations
        (:meth:`self_motion_shares`). ``"default"`` is the robot spec's default. A joint that
        never takes part in the self-motion (median share below 1e-6, like the PA10's E1) is refused.
        """
        if name == "default":
            name = self.default_redundant_joint[arm]
        prefix = self.arm_prefixes[arm]
        names = self.arm_joints[arm]
        shares = self.self_motion_shares()[arm]
        short_names = self.short_joint_names(arm)
        usable = tuple(s for s, sh in zip(short_names, shares, strict=True) if sh >= 1e-6)
        accepted = (f"accepted values: {', '.join(usable)} (optionally with the arm prefix "
                    f"{prefix!r}), a joint index 0..{len(names) - 1} of one with a part in the "
                    "self-motion, or \"auto\"")
        if isinstance(name, int | np.integer) and not isinstance(name, bool | np.bool_):
            if not 0 <= int(name) < len(names):
                raise InvalidInput(f"redundant_joint of arm {arm + 1}: index {name} is out of range; "
                                   f"{accepted}")
            j = int(name)
        elif not isinstance(name, str):
            raise InvalidInput(f"redundant_joint of arm {arm + 1} must be a joint name or index, got "
                               f"{name!r}; {accepted}")
        elif name == "auto":
            return int(np.argmax(shares))
        else:
            short = name[len(prefix):] if name.startswith(prefix) and name in names else name
            if short not in short_names:
                check_choice(short, usable + ("auto",), f"redundant_joint of arm {arm + 1}")
            j = short_names.index(short)
        if shares[j] < 1e-6:
            who = "the PA10's" if self.capabilities.generated_model else f"{self.name}'s"
            raise InvalidInput(
                f"redundant_joint {names[j]} is not allowed: {short_names[j]} never takes part in {who} "
                f"self-motion (its null-vector component is 0 in every sampled configuration), so it "
                f"cannot move through the null space; {accepted}")
        return j

    def arm_slice(self, arm: int) -> slice:
        """Slice of ``q`` holding arm ``arm`` (0 or 1)."""
        if arm not in (0, 1):
            raise InvalidInput(f"arm must be 0 (arm 1, right) or 1 (arm 2, left), got {arm!r}")
        n = self.arm_dof
        return slice(n * arm, n * arm + n)

    def __repr__(self) -> str:
        return f"DualArm({self.name!r}, nq={self.nq}, path={str(self.path)!r})"


# ----------------------------------------------------------------------------------------------
# Zero-copy access to Pinocchio's data, shared with the controller's own kinematics pass.


def pin_q_writer(arm_cols: list[slice]):
    """A function ``q (ours, 2n) -> q in Pinocchio's order`` for arm column slices ``arm_cols``.

    Identity order passes ``q`` through; the swapped order (arm 2 first, as Pinocchio sorts the
    link names) writes ``q`` twice into a 4n-vector in one call and returns its middle 2n.
    """
    if arm_cols[0].start == 0:
        return lambda q: q
    n = arm_cols[0].stop - arm_cols[0].start
    buf = np.zeros(4 * n)
    rows, middle = buf.reshape(2, 2 * n), buf[n:3 * n]

    def write(q: np.ndarray) -> np.ndarray:
        rows[:] = q
        return middle
    return write


def arm_jacobian_view(J: np.ndarray, arm_cols: list[slice]) -> np.ndarray:
    """(2, 6, n) view of Pinocchio's (6, 2n) ``data.J``: each arm's columns, arm 1 first."""
    n = arm_cols[0].stop - arm_cols[0].start
    per_block = J.T.reshape(2, n, 6).transpose(0, 2, 1)  # per_block[k] = J[:, nk:nk+n]
    view = per_block if arm_cols[0].start == 0 else per_block[::-1]
    if not all(np.shares_memory(view, J) and np.array_equal(view[a], J[:, arm_cols[a]])
               for a in range(2)):  # pragma: no cover (layout guard)
        raise ModelError("unexpected memory layout of Pinocchio's data.J")
    return view


def frame_pose_view(data: pin.Data, frame_ids: list[int]) -> np.ndarray:
    """(2, 3, 4) live view ``[R | p]`` of two frames' placements in ``data.oMf``.

    Pinocchio stores an SE3 as its column-major rotation followed by its translation (12
    doubles), which is exactly the column-major 3 x 4 matrix ``[R | p]``; the two frames sit in
    one std::vector. The layout is checked from the actual addresses; if it ever differs, a
    copying fallback is used instead.
    """
    placements = [data.oMf[f] for f in frame_ids]
    R = [m.rotation for m in placements]
    p = [m.translation for m in placements]
    addr = [r.ctypes.data for r in R]
    ok = all(r.strides == (8, 24) and t.strides == (8,) and t.ctypes.data == a + 72
             for r, t, a in zip(R, p, addr, strict=True)) and (addr[1] - addr[0]) % 8 == 0
    if ok:
        view = np.lib.stride_tricks.as_strided(R[0], shape=(2, 3, 4),
                                               strides=(addr[1] - addr[0], 8, 24))
        view.flags.writeable = False
        if all(np.array_equal(view[a], placements[a].homogeneous[:3]) for a in range(2)):
            return view
    return cast(np.ndarray, _CopiedPoses(placements))  # pragma: no cover (layout guard)


class _CopiedPoses:  # pragma: no cover (only if Pinocchio's memory layout ever changes)
    """Fallback for :func:`frame_pose_view`: assigning it copies the current placements."""

    def __init__(self, placements: list) -> None:
        self._placements = placements

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        return np.stack([m.homogeneous[:3] for m in self._placements])

    def __getitem__(self, key):
        return np.asarray(self)[key]


def _point_transform_map() -> np.ndarray:
    """(72, 32) map from two stacked 4 x 4 poses (flattened) to W(p) of both (flattened)."""
    E = np.zeros((2, 6, 6, 2, 4, 4))
    for a in range(2):
        for i in range(6):
            E[a, i, i, a, 3, 3] = 1.0  # identity part, from the constant T[a, 3, 3] = 1
        # -[p]x = [[0, p2, -p1], [-p2, 0, p0], [p1, -p0, 0]] in rows 0..2, columns 3..5
        for i, k, comp, sign in ((0, 1, 2, 1.0), (0, 2, 1, -1.0), (1, 0, 2, -1.0),
                                 (1, 2, 0, 1.0), (2, 0, 1, 1.0), (2, 1, 0, -1.0)):
            E[a, i, 3 + k, a, comp, 3] = sign
    return E.reshape(72, 32)


# ----------------------------------------------------------------------------------------------
# Arm-level formulas, shared with the closed form and the controller.


def _manipulability_batch(J: np.ndarray) -> np.ndarray:
    """w of a stack of Jacobians (k, 6, n) -> (k,); 0 where det(J J^T) <= 0 (rounding)."""
    det = np.linalg.det(J @ J.transpose(0, 2, 1))
    return np.sqrt(np.maximum(det, 0.0))


def cross_columns(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Column-wise cross product of (3, k) arrays (np.cross is ~20x slower at this size)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


def motion_cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Motion cross product of twists stored column-wise, ``[v; w]``: (6, k) x (6, k) -> (6, k)."""
    va, wa, vb, wb = a[:3], a[3:], b[:3], b[3:]
    return np.concatenate([cross_columns(wa, vb) + cross_columns(va, wb), cross_columns(wa, wb)])


def jacobian_derivatives(Js: np.ndarray) -> np.ndarray:
    """``dJ_s/dq_l`` for every joint l of a serial arm, (n, 6, n): column k is xi_l x xi_k, k > l."""
    n = Js.shape[1]
    dJ = np.zeros((n, 6, n))
    for l in range(n - 1):
        dJ[l, :, l + 1:] = motion_cross(np.repeat(Js[:, l: l + 1], n - l - 1, axis=1), Js[:, l + 1:])
    return dJ


def manipulability_gradient(Js: np.ndarray) -> np.ndarray:
    """Exact gradient of w for one arm from its spatial Jacobian (6, n) -> (n,) [m per rad]."""
    JJt = Js @ Js.T
    det = float(np.linalg.det(JJt))
    if det <= 0.0:
        return np.zeros(Js.shape[1])
    w = math.sqrt(det)
    G = np.linalg.solve(JJt, Js)  # (J J^T)^-1 J, so tr(M dJ J^T) = sum_k G[:, k] . dJ[:, k]
    dJ = jacobian_derivatives(Js)
    return w * np.einsum("ik,lik->l", G, dJ)


def cofactor_null_vector(J: np.ndarray) -> np.ndarray:
    """``c_k = (-1)^k det(J without column k)`` for a 6 x 7 Jacobian, (7,)."""
    n = J.shape[1]
    c = np.empty(n)
    for k in range(n):
        c[k] = (-1.0) ** k * np.linalg.det(np.delete(J, k, axis=1))
    return c


def null_space_projector(J: np.ndarray) -> np.ndarray:
    """``N = I - J^+ J`` (n, n) of a 6 x n Jacobian of rank 6, from its SVD (``N = V_2 V_2^T``)."""
    V2 = np.linalg.svd(J)[2][6:]
    return V2.T @ V2


def null_space_shares(J: np.ndarray) -> np.ndarray:
    """``sqrt(N_jj)`` of every joint (n,): how far a unit of self-motion can turn joint j (for 7
    joints ``|n_j|`` of the unit null vector)."""
    V2 = np.linalg.svd(J)[2][6:]
    return np.sqrt(np.einsum("kj,kj->j", V2, V2))


def joint_shares(J: np.ndarray) -> np.ndarray:
    """Each joint's share of one arm's self-motion, (n,) in [0, 1]: ``|n_j| / |n|`` of the
    cofactor null vector for a 6 x 7 Jacobian (14 small determinants), ``sqrt(N_jj)`` for more
    joints (:func:`null_space_shares`); zeros where the arm is singular."""
    if J.shape[1] != 7:
        return null_space_shares(J)
    c = cofactor_null_vector(J)
    norm = float(np.linalg.norm(c))
    return np.abs(c) / norm if norm > 0.0 else np.zeros(7)


def joint_self_motion(J: np.ndarray, j: int) -> np.ndarray:
    """The unit self-motion that turns joint ``j`` forwards (component j >= 0), (n,): the
    cofactor null vector of a 6 x 7 Jacobian, else ``N e_j / |N e_j|`` (the motion that turns
    joint j with the least motion of the others); zero where joint j takes no part."""
    c = cofactor_null_vector(J) if J.shape[1] == 7 else null_space_projector(J)[:, j]
    norm = float(np.linalg.norm(c))
    n = c / norm if norm > 0.0 else c
    return -n if n[j] < 0.0 else n
