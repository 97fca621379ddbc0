"""Robot specs: a small TOML file under ``models/<name>/<name>.toml`` that says how to make a dual arm.

A spec names, per arm (arm 1 = right, frame prefix ``r_``; arm 2 = left, ``l_``): the model file
(a URDF path relative to the spec, or ``package://<package>/<path>`` inside an installed registry
package such as ``example-robot-data``; nothing is downloaded), its joint names in order, the base
(a frame of the model, or a pose when the arm is a copy of a single-arm URDF), the flange, hand
(grip) and wrist force/torque sensor frames (a frame of the model, or a new frame given as an offset
from one), the default redundant joint and the gripper / virtual-stick geometry. A ``[scene]``
table gives the shipped tasks' object, its pose and the nominal grasp configuration.

Two ways to build one Pinocchio model of both arms:

* both arms name the **same model file without a prefix**: one URDF holds both arms (the Baxter,
  the PA10 pair). Their two joint chains are kept and every other joint is locked
  (``pinocchio.buildReducedModel``) at the spec's ``[lock]`` value or 0 (clipped to its limits);
* each arm has a **prefix** (``r_``, ``l_``): a single-arm URDF is loaded once per arm, its link and
  joint names prefixed, and both copies are hung from one world link at their base poses (the
  same model ``pinocchio.appendModel`` would give, with the collision geometry built from the
  same text, so the two always agree).

Poses in a spec are ``{xyz = [x, y, z], rpy = [roll, pitch, yaw]}`` [m, rad] (URDF's fixed-axis
roll-pitch-yaw). :func:`load_spec` validates everything it can without building the model;
:func:`build_model` builds it and checks the names against it. Every problem raises
:class:`~qpctrl.errors.ModelError` naming the file, the field and what was found.
"""

from __future__ import annotations

import math
import sys
import tomllib
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from .errors import ModelError

__all__ = ["ArmSpec", "FrameSpec", "RobotSpec", "SceneSpec", "BuiltModel", "load_spec", "build_model",
           "resolve_model_path", "package_roots", "pose_matrix", "ARM_PREFIXES", "FRAME_ROLES",
           "locked_values", "joint_motion", "origin_pose", "tool_inertia"]

ARM_PREFIXES = ("r_", "l_")  # arm 1 (right), arm 2 (left): the frame names qpctrl adds
FRAME_ROLES = ("base", "flange", "hand", "ft_frame")
_ARM_KEYS = {"name", "model", "prefix", "joints", "base", "base_pose", "flange", "hand", "ft_sensor",
             "redundant_joint", "gripper", "limits"}
_TOP_KEYS = {"name", "description", "provenance", "license", "arms", "scene", "lock",
             "manipulability_threshold", "sim"}
_SCENE_KEYS = {"object_size", "object_mass", "object_pose", "nominal_q"}
_GRIPPER_KEYS = {"finger_length", "pad_size", "opening"}
# [sim]: the simulated slave's drive and contact settings (qpctrl.sim.from_spec.SpecSimParameters)
_SIM_POSITIVE = {"omega": "[rad/s]", "zeta": "[-]", "timestep": "[s]", "noslip_tolerance": "[-]",
                 "plate_thickness": "[m]"}
_SIM_NONNEGATIVE = {"armature": "[kg m^2]", "plate_share": "[-]", "integral": "[-]"}
_SIM_URDF_OR_NONNEGATIVE = {"joint_damping": "[N m s/rad]", "joint_friction": "[N m]"}
_SIM_VECTORS = {"friction": (1, 5), "solref": (2, 2), "solimp": (3, 3), "solreffriction": (2, 2)}
_SIM_KEYS = (set(_SIM_POSITIVE) | set(_SIM_NONNEGATIVE) | set(_SIM_URDF_OR_NONNEGATIVE)
             | set(_SIM_VECTORS) | {"condim", "noslip_iterations"})


def pose_matrix(xyz: Any, rpy: Any) -> np.ndarray:
    """4 x 4 pose from a position [m] and URDF roll-pitch-yaw [rad] (R = Rz(yaw) Ry(pitch) Rx(roll))."""
    T = np.eye(4)
    T[:3, :3] = pin.rpy.rpyToMatrix(np.asarray(rpy, dtype=float))
    T[:3, 3] = np.asarray(xyz, dtype=float)
    return T


@dataclass(frozen=True)
class FrameSpec:
    """A frame of the model, or a new one at ``offset`` (4, 4) from the model's frame ``parent``."""

    parent: str
    offset: np.ndarray | None = None  # None: the model's frame itself


@dataclass(frozen=True)
class ArmSpec:
    """One arm of a spec (see the module docstring for the fields)."""

    name: str
    model: str
    prefix: str
    joints: tuple[str, ...]
    base: FrameSpec | None  # a model frame (one URDF for both arms), else base_pose is used
    base_pose: np.ndarray  # (4, 4) world <- arm base when the arm is a prefixed copy
    flange: FrameSpec
    hand: FrameSpec
    ft_sensor: FrameSpec
    redundant_joint: str | int
    gripper: dict[str, Any]
    limits: dict[str, np.ndarray]


@dataclass(frozen=True)
class SceneSpec:
    """The shipped tasks' scene: a box object [m], [kg], its world pose and the grasp configuration."""

    object_size: tuple[float, float, float] | None = None
    object_mass: float | None = None
    world_T_object: np.ndarray | None = None
    nominal_q: np.ndarray | None = None  # (2 n,) [rad], arm 1 first


@dataclass(frozen=True)
class RobotSpec:
    """A validated robot spec. ``path`` is the TOML file; model paths are resolved against it."""

    path: Path
    name: str
    description: str
    provenance: str
    arms: tuple[ArmSpec, ArmSpec]
    scene: SceneSpec
    lock: dict[str, float] = field(default_factory=dict)
    manipulability_threshold: float = 0.1
    license: str = ""
    sim: dict[str, Any] = field(default_factory=dict)  # the validated [sim] table

    @property
    def two_copies(self) -> bool:
        """True when each arm is its own (prefixed) copy of a single-arm model file."""
        return bool(self.arms[0].prefix or self.arms[1].prefix)


def _err(path: Path, fieldname: str, msg: str) -> ModelError:
    return ModelError(f"robot spec {str(path)!r}, field {fieldname!r}: {msg}")


def _floats(path: Path, fieldname: str, value: Any, n: int | None = None) -> np.ndarray:
    if not isinstance(value, list) or not all(isinstance(v, int | float) and not isinstance(v, bool)
                                              for v in value):
        raise _err(path, fieldname, f"expected a list of numbers, found {value!r}")
    arr = np.array(value, dtype=float)
    if n is not None and arr.shape != (n,):
        raise _err(path, fieldname, f"expected {n} numbers, found {len(value)}")
    if not np.all(np.isfinite(arr)):
        raise _err(path, fieldname, f"expected finite numbers, found {value!r}")
    return arr


def _pose(path: Path, fieldname: str, value: Any) -> np.ndarray:
    if not isinstance(value, dict) or set(value) - {"xyz", "rpy"}:
        raise _err(path, fieldname, f"expected a table {{xyz = [x, y, z], rpy = [r, p, y]}}, found "
                                    f"{value!r}")
    return pose_matrix(_floats(path, fieldname + ".xyz", value.get("xyz", [0, 0, 0]), 3),
                       _floats(path, fieldname + ".rpy", value.get("rpy", [0, 0, 0]), 3))


def _frame(path: Path, fieldname: str, value: Any) -> FrameSpec:
    """A frame name, or ``{parent = NAME, xyz = [...], rpy = [...]}`` (a new frame)."""
    if isinstance(value, str) and value:
        return FrameSpec(value)
    if isinstance(value, dict) and isinstance(value.get("parent"), str) and value["parent"]:
        rest = {k: v for k, v in value.items() if k != "parent"}
        return FrameSpec(value["parent"], _pose(path, fieldname, rest))
    raise _err(path, fieldname, "expected a frame name or a table {parent = FRAME, xyz = [...], "
                                f"rpy = [...]}}, found {value!r}")


def _unknown(path: Path, where: str, table: dict, allowed: set[str]) -> None:
    extra = sorted(set(table) - allowed)
    if extra:
        raise _err(path, f"{where}{extra[0]}", f"unknown key; accepted keys: {', '.join(sorted(allowed))}")


def _arm(path: Path, k: int, raw: Any) -> ArmSpec:
    where = f"arms[{k}]."
    if not isinstance(raw, dict):
        raise _err(path, f"arms[{k}]", f"expected a table, found {raw!r}")
    _unknown(path, where, raw, _ARM_KEYS)
    for key in ("model", "joints", "flange", "hand", "ft_sensor"):
        if key not in raw:
            raise _err(path, where + key, "missing (every arm needs model, joints, flange, hand, "
                                          "ft_sensor)")
    if not isinstance(raw["model"], str) or not raw["model"]:
        raise _err(path, where + "model", f"expected a file path or package:// URL, found {raw['model']!r}")
    joints = raw["joints"]
    if not isinstance(joints, list) or not all(isinstance(j, str) and j for j in joints):
        raise _err(path, where + "joints", f"expected a list of joint names, found {joints!r}")
    if len(set(joints)) != len(joints):
        raise _err(path, where + "joints", f"a joint is named twice: {joints!r}")
    if len(joints) < 7:
        raise _err(path, where + "joints", f"found {len(joints)} joints; a redundant arm needs at least "
                                           "7 (6 for the hand pose, one for the self-motion)")
    prefix = raw.get("prefix", "")
    if not isinstance(prefix, str):
        raise _err(path, where + "prefix", f"expected a string, found {prefix!r}")
    base = _frame(path, where + "base", raw["base"]) if "base" in raw else None
    base_pose = _pose(path, where + "base_pose", raw.get("base_pose", {}))
    red = raw.get("redundant_joint", "auto")
    if not (isinstance(red, str) and red) and not (isinstance(red, int) and not isinstance(red, bool)):
        raise _err(path, where + "redundant_joint", f"expected a joint name, an index or \"auto\", found "
                                                    f"{red!r}")
    if isinstance(red, int) and not 0 <= red < len(joints):
        raise _err(path, where + "redundant_joint", f"index {red} is out of range 0..{len(joints) - 1}")
    if isinstance(red, str) and red != "auto" and red not in joints:
        raise _err(path, where + "redundant_joint", f"{red!r} is not one of the arm's joints "
                                                    f"({', '.join(joints)}), an index or \"auto\"")
    gripper = raw.get("gripper", {})
    if not isinstance(gripper, dict):
        raise _err(path, where + "gripper", f"expected a table, found {gripper!r}")
    _unknown(path, where + "gripper.", gripper, _GRIPPER_KEYS)
    grip: dict[str, Any] = {}
    for key, value in gripper.items():
        if key == "pad_size":
            grip[key] = tuple(_floats(path, where + "gripper.pad_size", value, 3))
        elif isinstance(value, int | float) and not isinstance(value, bool) and value >= 0:
            grip[key] = float(value)
        else:
            raise _err(path, where + "gripper." + key, f"expected a length >= 0 [m], found {value!r}")
    limits_raw = raw.get("limits", {})
    if not isinstance(limits_raw, dict):
        raise _err(path, where + "limits", f"expected a table, found {limits_raw!r}")
    _unknown(path, where + "limits.", limits_raw, {"lower", "upper", "velocity", "deceleration"})
    decel = limits_raw.get("deceleration")
    if isinstance(decel, int | float) and not isinstance(decel, bool):  # one value for every joint
        limits_raw = {**limits_raw, "deceleration": [decel] * len(joints)}
    limits = {key: _floats(path, where + "limits." + key, v, len(joints)) for key, v in limits_raw.items()}
    if "deceleration" in limits and not np.all(limits["deceleration"] > 0.0):
        raise _err(path, where + "limits.deceleration", "expected decelerations > 0 [rad/s^2] (one "
                   f"number, or one per joint), found {limits_raw['deceleration']!r}")
    return ArmSpec(name=str(raw.get("name", ("right", "left")[k])), model=raw["model"], prefix=prefix,
                   joints=tuple(joints), base=base, base_pose=base_pose,
                   flange=_frame(path, where + "flange", raw["flange"]),
                   hand=_frame(path, where + "hand", raw["hand"]),
                   ft_sensor=_frame(path, where + "ft_sensor", raw["ft_sensor"]),
                   redundant_joint=red, gripper=grip, limits=limits)


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _sim_table(path: Path, raw: Any) -> dict[str, Any]:
    """The ``[sim]`` table, validated: the simulated slave's settings that differ from the defaults.

    Keys (all optional; :class:`qpctrl.sim.from_spec.SpecSimParameters` has the defaults and
    what each one does): ``omega``, ``zeta``, ``timestep``, ``noslip_tolerance``,
    ``plate_thickness`` (> 0); ``armature``, ``plate_share``, ``integral`` (>= 0); ``joint_damping``,
    ``joint_friction`` (>= 0, or ``"urdf"`` for the URDF's ``<dynamics>`` values); ``friction``
    (1 to 5 numbers >= 0: slide, torsion, roll, MuJoCo's 5-vector, the rest from the default),
    ``solref``, ``solreffriction`` (2 numbers), ``solimp`` (3 numbers in (0, 1)); ``condim`` (1, 3,
    4 or 6); ``noslip_iterations`` (an integer >= 0).
    """
    if not isinstance(raw, dict):
        raise _err(path, "sim", f"expected a table, found {raw!r}")
    _unknown(path, "sim.", raw, _SIM_KEYS)
    out: dict[str, Any] = {}
    for key, value in raw.items():
        where = f"sim.{key}"
        if key in _SIM_POSITIVE:
            if not _is_number(value) or not value > 0:
                raise _err(path, where, f"expected a number > 0 {_SIM_POSITIVE[key]}, found {value!r}")
            out[key] = float(value)
        elif key in _SIM_NONNEGATIVE:
            if not _is_number(value) or value < 0:
                raise _err(path, where, f"expected a number >= 0 {_SIM_NONNEGATIVE[key]}, "
                                        f"found {value!r}")
            out[key] = float(value)
        elif key in _SIM_URDF_OR_NONNEGATIVE:
            if value == "urdf":
                out[key] = None
            elif _is_number(value) and value >= 0:
                out[key] = float(value)
            else:
                raise _err(path, where, f"expected \"urdf\" (the URDF's <dynamics> value) or a number "
                                        f">= 0 {_SIM_URDF_OR_NONNEGATIVE[key]}, found {value!r}")
        elif key in _SIM_VECTORS:
            lo, hi = _SIM_VECTORS[key]
            if not isinstance(value, list) or not lo <= len(value) <= hi:
                count = f"{lo}" if lo == hi else f"{lo} to {hi}"
                raise _err(path, where, f"expected a list of {count} numbers, found {value!r}")
            arr = _floats(path, where, value)
            if key == "solimp" and not np.all((arr > 0) & (arr < 1)):
                raise _err(path, where, f"expected 3 numbers in (0, 1) (dmin, dmax, width), found {value!r}")
            if key == "friction" and np.any(arr < 0):
                raise _err(path, where, f"expected numbers >= 0 (slide, torsion, roll), found {value!r}")
            if key in ("solref", "solreffriction") and not arr[0] > 0:
                raise _err(path, where, f"expected [time constant > 0 [s], damping ratio], found {value!r}")
            out[key] = tuple(float(v) for v in arr)
        elif key == "condim":
            if value not in (1, 3, 4, 6) or isinstance(value, bool):
                raise _err(path, where, f"expected 1, 3, 4 or 6 (MuJoCo's contact dimension), "
                                        f"found {value!r}")
            out[key] = int(value)
        elif key == "noslip_iterations":
            if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                raise _err(path, where, f"expected an integer >= 0, found {value!r}")
            out[key] = value
    if "friction" in out and len(out["friction"]) < 5:  # the rest of MuJoCo's 5-vector: default
        from .description import SIM

        out["friction"] = out["friction"] + tuple(SIM.friction[len(out["friction"]):])
    return out


def load_spec(path: str | Path) -> RobotSpec:
    """Read and validate a robot spec TOML file (the model itself is built by :func:`build_model`).

    Raises:
        ModelError: unreadable file, TOML syntax, or a field with a wrong type, size or value.
    """
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text())
    except OSError as err:
        raise ModelError(f"cannot read robot spec {str(path)!r}: {err}") from err
    except tomllib.TOMLDecodeError as err:
        raise ModelError(f"robot spec {str(path)!r} is not valid TOML: {err}") from err
    _unknown(path, "", raw, _TOP_KEYS)
    arms_raw = raw.get("arms")
    if not isinstance(arms_raw, list) or len(arms_raw) != 2:
        found = "nothing" if arms_raw is None else \
            f"{len(arms_raw)} tables" if isinstance(arms_raw, list) else repr(arms_raw)
        raise _err(path, "arms", f"expected two [[arms]] tables (arm 1 = right, arm 2 = left), found {found}")
    arms = (_arm(path, 0, arms_raw[0]), _arm(path, 1, arms_raw[1]))
    same_file = arms[0].model == arms[1].model
    if bool(arms[0].prefix) != bool(arms[1].prefix):
        raise _err(path, "arms[1].prefix", "either both arms are prefixed copies of a model or neither is")
    if arms[0].prefix and arms[0].prefix == arms[1].prefix:
        raise _err(path, "arms[1].prefix", f"both arms have prefix {arms[0].prefix!r}; they must differ")
    if not arms[0].prefix and not same_file:
        raise _err(path, "arms[1].model", "two different model files need a prefix per arm (prefix = "
                                          "\"r_\" / \"l_\")")
    if not arms[0].prefix:
        for k, a in enumerate(arms):
            if a.base is None:
                raise _err(path, f"arms[{k}].base", "missing: an arm of a two-arm model file names its "
                                                    "base frame (the link its first joint hangs from)")
        if set(arms[0].joints) & set(arms[1].joints):
            raise _err(path, "arms[1].joints", "the two arms share joints "
                       f"{sorted(set(arms[0].joints) & set(arms[1].joints))}")
    lock = raw.get("lock", {})
    if not isinstance(lock, dict) or not all(isinstance(v, int | float) and not isinstance(v, bool)
                                             for v in lock.values()):
        raise _err(path, "lock", f"expected a table joint = value [rad or m], found {lock!r}")
    thr = raw.get("manipulability_threshold", 0.1)
    if not isinstance(thr, int | float) or isinstance(thr, bool) or not thr > 0 or not math.isfinite(thr):
        raise _err(path, "manipulability_threshold", f"expected a positive number, found {thr!r}")
    scene_raw = raw.get("scene", {})
    if not isinstance(scene_raw, dict):
        raise _err(path, "scene", f"expected a table, found {scene_raw!r}")
    _unknown(path, "scene.", scene_raw, _SCENE_KEYS)
    n = len(arms[0].joints) + len(arms[1].joints)
    size = scene_raw.get("object_size")
    mass = scene_raw.get("object_mass")
    if mass is not None and (not isinstance(mass, int | float) or isinstance(mass, bool) or not mass > 0):
        raise _err(path, "scene.object_mass", f"expected a mass > 0 [kg], found {mass!r}")
    scene = SceneSpec(
        object_size=None if size is None else tuple(_floats(path, "scene.object_size", size, 3)),
        object_mass=None if mass is None else float(mass),
        world_T_object=None if "object_pose" not in scene_raw
        else _pose(path, "scene.object_pose", scene_raw["object_pose"]),
        nominal_q=None if "nominal_q" not in scene_raw
        else _floats(path, "scene.nominal_q", scene_raw["nominal_q"], n))
    if scene.object_size is not None and min(scene.object_size) <= 0:
        raise _err(path, "scene.object_size", f"expected three lengths > 0 [m], found {size!r}")
    for key in ("description", "provenance", "license", "name"):
        if key in raw and not isinstance(raw[key], str):
            raise _err(path, key, f"expected a string, found {raw[key]!r}")
    return RobotSpec(path=path, name=str(raw.get("name", path.stem)), description=raw.get("description", ""),
                     provenance=raw.get("provenance", ""), arms=arms, scene=scene,
                     lock={str(k): float(v) for k, v in lock.items()},
                     manipulability_threshold=float(thr), license=raw.get("license", ""),
                     sim=_sim_table(path, raw.get("sim", {})))


# ------------------------------------------------------------------------------------------------
# model files


def package_roots() -> list[Path]:
    """Folders that hold ``<package>/`` trees for ``package://`` URLs: the installed registry data.

    ``example-robot-data`` (the ``robots`` extra) installs its files under
    ``<site-packages>/cmeel.prefix/share/example-robot-data``; every ``sys.path`` entry is searched.
    """
    roots = []
    for entry in sys.path:
        share = Path(entry or ".") / "cmeel.prefix" / "share"
        if share.is_dir() and share not in roots:
            roots.append(share)
    return roots


def resolve_model_path(spec_path: Path, model: str, fieldname: str = "model") -> Path:
    """The file a spec's ``model`` names: relative to the spec, absolute, or ``package://pkg/path``."""
    if model.startswith("package://"):
        rel = model[len("package://"):]
        package = rel.split("/", 1)[0]
        for root in package_roots():
            candidate = root / rel
            if candidate.is_file():
                return candidate
        hint = " (install the robots extra: pip install 'qpctrl[robots]')" \
            if package == "example-robot-data" else ""
        raise _err(spec_path, fieldname, f"{model!r} not found in any installed package{hint}")
    p = Path(model)
    p = p if p.is_absolute() else spec_path.parent / p
    if not p.is_file():
        raise _err(spec_path, fieldname, f"model file {str(p)!r} does not exist")
    return p


def _prefixed_copy(root_xml: ET.Element, prefix: str) -> ET.Element:
    """A deep copy of a URDF's <robot> with every link and joint name (and reference) prefixed."""
    robot = ET.fromstring(ET.tostring(root_xml))
    for el in robot:
        if el.tag in ("link", "joint", "transmission") and "name" in el.attrib:
            el.set("name", prefix + el.get("name", ""))
        if el.tag == "joint":
            for sub in el:
                if sub.tag in ("parent", "child") and "link" in sub.attrib:
                    sub.set("link", prefix + sub.get("link", ""))
                elif sub.tag == "mimic" and "joint" in sub.attrib:
                    sub.set("joint", prefix + sub.get("joint", ""))
    return robot


def _root_link(robot: ET.Element) -> str:
    links = [el.get("name", "") for el in robot if el.tag == "link"]
    children = {sub.get("link") for el in robot if el.tag == "joint" for sub in el if sub.tag == "child"}
    roots = [name for name in links if name not in children]
    if len(roots) != 1:
        raise ModelError(f"URDF has {len(roots)} root links ({roots}); expected one")
    return roots[0]


def _origin(T: np.ndarray) -> str:
    rpy = pin.rpy.matrixToRpy(T[:3, :3])
    xyz = " ".join(repr(float(v)) for v in T[:3, 3])
    return f'<origin xyz="{xyz}" rpy="{" ".join(repr(float(v)) for v in rpy)}"/>'


def dual_urdf_text(spec: RobotSpec) -> tuple[str, list[Path]]:
    """The URDF text of both arms and the model files it came from.

    One model file for both arms: that file's text. Prefixed copies: one ``<robot>`` with a
    ``qpctrl_world`` link and each prefixed copy fixed to it at the arm's ``base_pose``.
    """
    files = [resolve_model_path(spec.path, a.model, f"arms[{k}].model") for k, a in enumerate(spec.arms)]
    if not spec.two_copies:
        return files[0].read_text(), files[:1]
    out = ET.Element("robot", {"name": spec.name})
    ET.SubElement(out, "link", {"name": "qpctrl_world"})
    for k, (arm, file) in enumerate(zip(spec.arms, files, strict=True)):
        try:
            src = ET.fromstring(file.read_text())
        except ET.ParseError as err:
            raise _err(spec.path, f"arms[{k}].model", f"{str(file)!r} is not valid XML: {err}") from err
        copy = _prefixed_copy(src, arm.prefix)
        try:
            root = _root_link(copy)
        except ModelError as err:
            raise _err(spec.path, f"arms[{k}].model", f"{str(file)!r}: {err}") from err
        for el in copy:
            if el.tag in ("link", "joint", "material"):
                known = {m.get("name") for m in out.iter("material")}
                if el.tag == "material" and el.get("name") in known:
                    continue
                out.append(el)
        joint = ET.fromstring(f'<joint name="{arm.prefix}qpctrl_mount" type="fixed">'
                              f'{_origin(arm.base_pose)}<parent link="qpctrl_world"/>'
                              f'<child link="{root}"/></joint>')
        out.append(joint)
    return ET.tostring(out, encoding="unicode"), files


@dataclass
class BuiltModel:
    """A dual-arm Pinocchio model built from a spec, with the frames qpctrl needs added.

    Attributes:
        model: both arms only (other joints locked), with frames ``<p>base``, ``<p>flange``,
            ``<p>hand``, ``<p>ft_frame`` for ``p`` in ``r_``, ``l_``.
        joint_names: (2 n,) the arms' joints, arm 1 first.
        urdf_text: the URDF the model was built from (both arms), for collision / visual geometry.
        package_dirs: where its ``package://`` meshes resolve.
        reduction: (full model, locked configuration, locked joint ids) to rebuild geometry.
        files: the model files read.
    """

    model: pin.Model
    joint_names: tuple[str, ...]
    urdf_text: str
    package_dirs: list[str]
    full_model: pin.Model
    q_locked: np.ndarray
    locked_ids: list[int]
    files: list[Path]


def build_model(spec: RobotSpec) -> BuiltModel:
    """Build the spec's Pinocchio model and check every name in the spec against it.

    Raises:
        ModelError: a missing file, joint or frame, or a joint that is not a 1-DOF revolute or
            prismatic joint of one chain (the message names the spec file and the field).
    """
    text, files = dual_urdf_text(spec)
    try:
        full = pin.buildModelFromXML(text)
    except (RuntimeError, ValueError) as err:
        raise _err(spec.path, "arms[0].model", f"malformed model {str(files[0])!r}: {err}") from err
    names = []
    for k, arm in enumerate(spec.arms):
        for j, name in enumerate(arm.joints):
            full_name = arm.prefix + name
            if not full.existJointName(full_name):
                movable = [full.names[i][len(arm.prefix):] for i in range(1, full.njoints)
                           if full.names[i].startswith(arm.prefix)]
                raise _err(spec.path, f"arms[{k}].joints[{j}]",
                           f"model {str(files[min(k, len(files) - 1)])!r} has no joint {name!r}; its "
                           f"movable joints: {', '.join(movable)}")
            jid = full.getJointId(full_name)
            if full.nqs[jid] != 1 or full.nvs[jid] != 1:
                raise _err(spec.path, f"arms[{k}].joints[{j}]", f"joint {name!r} has {full.nqs[jid]} "
                                                                "coordinates; qpctrl needs 1-DOF joints")
            names.append(full_name)
    # Each arm's joints must be one chain: every joint the parent of the next.
    start = 0
    for k, arm in enumerate(spec.arms):
        ids = [full.getJointId(n) for n in names[start:start + len(arm.joints)]]
        for j in range(1, len(ids)):
            if full.parents[ids[j]] != ids[j - 1]:
                raise _err(spec.path, f"arms[{k}].joints[{j}]",
                           f"joint {arm.joints[j]!r} does not follow {arm.joints[j - 1]!r} in the "
                           "kinematic chain; list the arm's joints from the base outwards")
        start += len(arm.joints)
    keep = set(names)
    q_locked = pin.neutral(full)
    locked = []
    for jid in range(1, full.njoints):
        name = full.names[jid]
        if name in keep:
            continue
        locked.append(jid)
        if full.nqs[jid] == 1:
            i = full.idx_qs[jid]
            value = spec.lock.get(_unprefixed(spec, name), 0.0)
            q_locked[i] = min(max(value, full.lowerPositionLimit[i]), full.upperPositionLimit[i])
    unknown_lock = sorted(set(spec.lock) - {_unprefixed(spec, full.names[j]) for j in locked})
    if unknown_lock:
        raise _err(spec.path, f"lock.{unknown_lock[0]}", "not a joint of the model outside the arms")
    model = pin.buildReducedModel(full, locked, q_locked) if locked else pin.Model(full)
    model.name = spec.name
    # frames qpctrl needs
    for k, (arm, p) in enumerate(zip(spec.arms, ARM_PREFIXES, strict=True)):
        first = model.getJointId(arm.prefix + arm.joints[0])
        last = model.getJointId(arm.prefix + arm.joints[-1])
        if model.parents[first] != 0:
            raise _err(spec.path, f"arms[{k}].joints[0]", f"joint {arm.joints[0]!r} hangs from joint "
                       f"{model.names[model.parents[first]]!r}, which is neither locked nor the arm's: "
                       "the arm's first joint must be fixed to the world once the others are locked")
        if arm.base is not None:
            _add_frame(spec, model, f"arms[{k}].base", p + "base", arm.base, arm.prefix, 0)
        else:  # a prefixed copy: its root link sits at base_pose in the world
            _add_base_from_pose(model, p + "base", arm.base_pose)
        for role, fs in (("flange", arm.flange), ("hand", arm.hand), ("ft_frame", arm.ft_sensor)):
            field_name = f"arms[{k}].{'ft_sensor' if role == 'ft_frame' else role}"
            _add_frame(spec, model, field_name, p + role, fs, arm.prefix, last)
    return BuiltModel(model=model, joint_names=tuple(names), urdf_text=text,
                      package_dirs=[str(r) for r in package_roots()], full_model=full,
                      q_locked=q_locked, locked_ids=locked, files=files)


def _unprefixed(spec: RobotSpec, name: str) -> str:
    """A joint name without its arm's prefix (a ``[lock]`` entry applies to both copies)."""
    for arm in spec.arms:
        if arm.prefix and name.startswith(arm.prefix):
            return name[len(arm.prefix):]
    return name


def _add_base_from_pose(model: pin.Model, name: str, world_T_base: np.ndarray) -> None:
    if not model.existFrame(name):
        model.addFrame(pin.Frame(name, 0, 0, pin.SE3(world_T_base), pin.FrameType.OP_FRAME))


def _add_frame(spec: RobotSpec, model: pin.Model, fieldname: str, name: str, fs: FrameSpec,
               prefix: str, last_joint: int | None) -> int:
    """Add frame ``name`` for ``fs`` (alias or offset); check it moves with ``last_joint``."""
    src = prefix + fs.parent
    if not model.existFrame(src):
        hint = [f.name[len(prefix):] for f in model.frames if f.name.startswith(prefix)
                and f.type in (pin.FrameType.BODY, pin.FrameType.OP_FRAME)]
        raise _err(spec.path, fieldname, f"the model has no frame {fs.parent!r}; its links and frames"
                                         f"{' (after the prefix)' if prefix else ''}: "
                                         f"{', '.join(hint[:40])}{' ...' if len(hint) > 40 else ''}")
    parent_id = model.getFrameId(src)
    parent = model.frames[parent_id]
    if last_joint is not None and parent.parentJoint != last_joint:
        raise _err(spec.path, fieldname, f"frame {fs.parent!r} does not move with the arm's last joint "
                                         f"{model.names[last_joint]!r} (it hangs from "
                                         f"{model.names[parent.parentJoint]!r})")
    if fs.offset is None and src == name:
        return parent_id
    placement = parent.placement if fs.offset is None else parent.placement * pin.SE3(fs.offset)
    if model.existFrame(name):
        raise _err(spec.path, fieldname, f"frame name {name!r} already exists in the model; qpctrl adds "
                                         "it itself: name the model's own frame instead")
    return model.addFrame(pin.Frame(name, parent.parentJoint, parent_id, placement,
                                    pin.FrameType.OP_FRAME))


# ------------------------------------------------------------------------------------------------
# URDF joints, locked values and the tool beyond each wrist sensor


def origin_pose(el: ET.Element | None) -> np.ndarray:
    """An ``<origin xyz rpy>`` element (or None) as a 4 x 4 pose."""
    T = np.eye(4)
    if el is None:
        return T
    xyz = [float(v) for v in el.get("xyz", "0 0 0").split()]
    rpy = [float(v) for v in el.get("rpy", "0 0 0").split()]
    T[:3, :3] = pin.rpy.rpyToMatrix(np.array(rpy))
    T[:3, 3] = xyz
    return T


def locked_values(full: pin.Model, q_locked: np.ndarray, arm_joints: tuple[str, ...],
                  robot_name: str) -> dict[str, float]:
    """Each locked joint's value in the reduced model [rad or m], by URDF name.

    ``full``/``q_locked``: the model before the reduction and its locked configuration
    (:attr:`BuiltModel.full_model`, :attr:`BuiltModel.q_locked`); ``arm_joints``: the kept joints.
    """
    arm = set(arm_joints)
    out = {}
    for jid in range(1, full.njoints):
        name = full.names[jid]
        if name in arm:
            continue
        i, nq = full.idx_qs[jid], full.nqs[jid]
        if nq == 1:
            out[name] = float(q_locked[i])
        elif nq == 2:  # a continuous joint: (cos, sin)
            out[name] = math.atan2(float(q_locked[i + 1]), float(q_locked[i]))
        else:
            raise ModelError(f"robot {robot_name!r}: joint {name!r} outside the arms has {nq} "
                             "coordinates; the simulator can lock 1-DOF joints only")
    return out


def joint_motion(joint: ET.Element, value: float) -> np.ndarray:
    """The motion (4, 4) of a revolute/prismatic URDF joint at ``value`` about/along its axis."""
    axis_el = joint.find("axis")
    axis = np.array([float(v) for v in (axis_el.get("xyz", "1 0 0") if axis_el is not None
                                        else "1 0 0").split()])
    axis = axis / np.linalg.norm(axis)
    M = np.eye(4)
    if joint.get("type") == "prismatic":
        M[:3, 3] = value * axis
    else:
        M[:3, :3] = pin.exp3(value * axis)
    return M


def tool_inertia(spec: RobotSpec, urdf_text: str, locked: dict[str, float]
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Mass and centre of mass of each arm's tool: every link beyond its wrist sensor.

    The tool is the subtree of the sensor frame's parent link without that link (what the spec
    scene's sensors carry), with the locked joints at their values; read from the URDF's
    ``<inertial>`` elements.

    Args:
        spec: the robot spec; urdf_text: its URDF (both arms, :attr:`BuiltModel.urdf_text`);
        locked: the locked joints' values (:func:`locked_values`) [rad or m].

    Returns:
        (2,) masses [kg] and (2, 3) centres of mass in each sensor frame [m].
    """
    root = ET.fromstring(urdf_text)
    links = {lk.get("name"): lk for lk in root.findall("link")}
    children: dict[str, list[ET.Element]] = {}
    for j in root.findall("joint"):
        par, ch = j.find("parent"), j.find("child")
        if par is not None and ch is not None:
            children.setdefault(par.get("link", ""), []).append(j)
    masses, coms = np.zeros(2), np.zeros((2, 3))
    for k, arm in enumerate(spec.arms):
        offset = np.eye(4) if arm.ft_sensor.offset is None else arm.ft_sensor.offset
        total, moment = 0.0, np.zeros(3)
        stack = [(arm.prefix + arm.ft_sensor.parent, np.linalg.inv(offset))]
        while stack:
            name, ft_T_link = stack.pop()
            for j in children.get(name, []):
                T = ft_T_link @ origin_pose(j.find("origin"))
                if j.get("type") != "fixed":
                    T = T @ joint_motion(j, locked.get(j.get("name", ""), 0.0))
                child = j.find("child").get("link", "")  # type: ignore[union-attr]
                inertial = links[child].find("inertial") if child in links else None
                mass_el = None if inertial is None else inertial.find("mass")
                if inertial is not None and mass_el is not None:
                    m = float(mass_el.get("value", "0"))
                    c = T @ origin_pose(inertial.find("origin"))
                    total += m
                    moment += m * c[:3, 3]
                stack.append((child, T))
        masses[k] = total
        coms[k] = moment / total if total > 0 else 0.0
    return masses, coms
