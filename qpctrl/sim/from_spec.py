"""The simulated slave of any spec robot: a MuJoCo scene built from the robot's own model file.

:func:`build_scene` turns a robot spec (:mod:`qpctrl.spec`) into the same kind of scene as the
PA10 pair's generated ``models/dual_pa10/scene.xml`` (see :mod:`qpctrl.sim.slave`):

1. **The URDF, prepared for MuJoCo's URDF import** (:func:`scene_urdf`): the spec's URDF text
   (both arms, exactly what Pinocchio builds the controller's model from), with

   * every joint outside the arms (fingers, a head pan) turned into a fixed joint at its spec
     ``[lock]`` value (the value Pinocchio's reduced model uses), so the locked joints are held
     exactly, with no servo of their own;
   * a new link ``<p>qpctrl_ft`` at the wrist force/torque sensor frame, fixed to the sensor's
     parent link, and every child of that link re-hung from it: the hand subtree (the **tool**)
     is then one MuJoCo body subtree whose parent is the arm side, which is what a MuJoCo
     ``force``/``torque`` sensor measures;
   * visual geometry dropped (the shipped URDFs' visuals are COLLADA ``.dae``, which MuJoCo cannot
     read) and every collision mesh MuJoCo cannot read (``.dae``) replaced by the box fitted to
     the mesh's bounding box (read with coal, which reads COLLADA); ``.stl``/``.obj`` meshes are
     kept, with their ``package://`` paths resolved in the installed packages;
   * a ``<mujoco><compiler>`` block: static links stay bodies (``fusestatic="false"``, so the
     frames and the sensor split survive), inertias only from the URDF's ``<inertial>``.

2. **MjSpec edits** (:func:`build_scene`): the PA10 scene's options (1 ms step, implicitfast,
   elliptic cones, ``impratio`` 10, the noslip pass); sites ``<p>flange``, ``<p>hand``,
   ``<p>ft_frame`` at the spec's frames; the wrist ``force``/``torque`` sensors at ``<p>ft_frame``;
   per arm joint a position servo ``<joint>_pos`` and a velocity servo ``<joint>_vel`` with the
   drive's gravity compensation of every link up to the sensor (not of the tool, so the sensor
   feels the tool's weight, as on the real arm); a friction pad per hand (the spec's
   ``gripper.pad_size``, its front face at the hand frame, normal along the hand's z); the object
   box (``[scene]`` size, mass, pose) with an acrylic plate at each end, the explicit pad-plate
   contact pairs, and the ``fixture`` weld that :meth:`~qpctrl.sim.MujocoSlave.release` removes.

Servo gains: per joint ``kp = M_jj omega^2`` and ``kv = 2 zeta M_jj omega`` from the diagonal of
the joint-space inertia at the nominal grasp (armature included), so every joint of every robot
gets the same bandwidth (``omega`` 120 rad/s, ``zeta`` 1: the PA10 scene's hand-set gains span
57-167 rad/s). 120, not 60: a PD servo gives ``tau / kp`` under the squeeze's joint torques, and that
deflection changes along a self-motion, which turns the hands; light wrists (small ``M_jj``) are the
soft ones. Measured in Sec. V with a 20 N squeeze, 60 against 120 rad/s: TIAGo++ 0.21 / 0.076 mrad,
two xArm7 from ``qpctrl robot new`` 0.103 / 0.029, Baxter 0.095 / 0.027, the Panda pair
0.004 / 0.001. Joint torques are limited to the URDF's effort limits (gravity compensation counted).
The arm joints' URDF damping and friction are left out of the plant (the drive compensates them;
``[sim] joint_damping`` / ``joint_friction`` put them back), and links fixed to their parent whose
inertia MuJoCo refuses are repaired with a logged note (:func:`_repair_inertias`). Every setting
here can be changed in the spec's ``[sim]`` table (:class:`SpecSimParameters`).

Sign conventions are the PA10 scene's: the sensors report, in the ``<p>ft_frame`` axes, the wrench
the arm side exerts on the tool (``sensor_sign = +1``); :func:`tool_inertia` gives the tool's mass
and centre of mass that the controller compensates.
"""

from __future__ import annotations

import logging
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, replace
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin

from ..description import SIM
from ..errors import ModelError
from ..robot import PREFIXES, DualArm
from ..spec import (
    FrameSpec,
    RobotSpec,
    joint_motion,
    locked_values,
    origin_pose,
    resolve_model_path,
    tool_inertia,
)

__all__ = ["SceneBuild", "SpecSimParameters", "SPEC_SIM", "build_scene", "scene_urdf", "sim_parameters"]

log = logging.getLogger("qpctrl")

_READABLE_MESHES = (".stl", ".obj", ".msh")
FT_LINK = "qpctrl_ft"  # the sensor split link, after the arm's frame prefix (r_qpctrl_ft)


@dataclass(frozen=True)
class SpecSimParameters:
    """The spec scene's drive and contact settings (contact model shared with the PA10 scene).

    Attributes:
        omega: servo bandwidth [rad/s]; zeta: its damping ratio [-].
        armature: reflected rotor inertia added to every arm joint [kg m^2].
        friction, solref, solimp, condim, solreffriction: the pad-plate contact pairs (MuJoCo's
            5-vector [-, m, m], soft contact parameters, contact dimension, the friction rows'
            time constant), the PA10 scene's :data:`qpctrl.description.SIM`.
        noslip_iterations, noslip_tolerance: MuJoCo's no-slip pass, run to convergence so that
            a held object does not creep (see :class:`qpctrl.description.SimParameters`).
        plate_thickness: the object's end plates [m]; plate_share: each plate's share of the
            object's mass [-].
        timestep: physics step [s].
        joint_damping: viscous damping of every arm joint in the plant [N m s/rad], or None for
            the URDF's ``<dynamics damping>``; joint_friction: its dry friction (MuJoCo's
            ``frictionloss``) [N m], or None for the URDF's ``<dynamics friction>``. Default 0:
            the drive compensates its joints' friction and damping (the servo here is a plain
            PD on the target, with no integral action, so a URDF's 1 N m of friction, TIAGo++'s,
            would leave a 2.5-3.6 mrad tracking error on its wrist joints and turn the hands by
            3.9 mrad in a self-motion; see models/tiago_dual/README.md).

        integral: an optional integral action of the servos, ``ki = integral kp omega``
            [N m/(rad s)]; default 0, a PD servo. (0.1 puts the servo's poles at -1.28, -0.59
            and -0.13 times omega; in TIAGo++'s Sec. V it stiffened the hands against the
            squeeze and turned the flanges by 2.2 mrad instead of 0.37 mrad, so it is off.)

    Every field can be set in a robot spec's ``[sim]`` table (:func:`sim_parameters`).
    """

    omega: float = 120.0
    zeta: float = 1.0
    armature: float = 0.05
    friction: tuple[float, ...] = SIM.friction
    solref: tuple[float, float] = SIM.solref
    solimp: tuple[float, float, float] = SIM.solimp
    condim: int = SIM.condim
    solreffriction: tuple[float, float] = SIM.solreffriction
    noslip_iterations: int = SIM.noslip_iterations
    noslip_tolerance: float = SIM.noslip_tolerance
    plate_thickness: float = SIM.plate_thickness
    plate_share: float = 0.08
    timestep: float = SIM.timestep
    joint_damping: float | None = 0.0
    joint_friction: float | None = 0.0
    integral: float = 0.0


SPEC_SIM = SpecSimParameters()


def sim_parameters(spec: RobotSpec | None) -> SpecSimParameters:
    """The simulator settings of a spec: :data:`SPEC_SIM` with its ``[sim]`` table's values."""
    if spec is None or not spec.sim:
        return SPEC_SIM
    return replace(SPEC_SIM, **spec.sim)


@dataclass
class SceneBuild:
    """A compiled spec scene and the names :class:`~qpctrl.sim.MujocoSlave` reads it by.

    Attributes:
        model: the compiled MuJoCo model.
        spec: the MjSpec it was compiled from (``spec.to_xml()`` writes it out).
        joint_names: (2n,) the arms' joints, arm 1 first (the robot's own names).
        nominal_q: (2n,) the spec's grasp configuration [rad].
        kp, kv: (2n,) the servo gains [N m/rad], [N m s/rad] ([N/m], [N s/m] for a prismatic joint).
        tool_mass: mass beyond each wrist sensor [kg]; tool_com: its centre of mass in each
            sensor frame, (2, 3) [m].
        tool_bodies: the body of each tool (the sensor split body ``<p>qpctrl_ft``, whose
            subtree is the tool).
    """

    model: mujoco.MjModel
    spec: mujoco.MjSpec
    joint_names: tuple[str, ...]
    nominal_q: np.ndarray
    kp: np.ndarray
    kv: np.ndarray
    tool_mass: np.ndarray
    tool_com: np.ndarray
    tool_bodies: tuple[str, ...] = ()


# ------------------------------------------------------------------------------------------------
# the URDF


def _set_origin(joint_or_geom: ET.Element, T: np.ndarray) -> None:
    el = joint_or_geom.find("origin")
    if el is None:
        el = ET.SubElement(joint_or_geom, "origin")
    el.set("xyz", " ".join(repr(float(v)) for v in T[:3, 3]))
    el.set("rpy", " ".join(repr(float(v)) for v in pin.rpy.matrixToRpy(T[:3, :3])))


def _mesh_box(path: Path, scale: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centre and full size (3,) of a mesh's bounding box in its own frame, scaled [m]."""
    import coal

    bvh = coal.MeshLoader().load(str(path), scale)
    bvh.computeLocalAABB()
    lo, hi = np.array(bvh.aabb_local.min_), np.array(bvh.aabb_local.max_)
    return 0.5 * (lo + hi), np.maximum(hi - lo, 1e-4)


def _resolve_mesh(spec: RobotSpec, filename: str) -> Path:
    if filename.startswith("package://"):
        return resolve_model_path(spec.path, filename, "arms[0].model (a mesh)")
    p = Path(filename.removeprefix("file://"))
    if not p.is_absolute():
        files = [resolve_model_path(spec.path, a.model) for a in spec.arms]
        p = files[0].parent / p
    return p


def scene_urdf(robot: DualArm) -> str:
    """The robot's URDF prepared for MuJoCo's URDF import (see the module docstring, step 1)."""
    spec = _spec_of(robot)
    root = ET.fromstring(robot.urdf_text)
    joints = {j.get("name"): j for j in root.findall("joint")}
    links = {lk.get("name"): lk for lk in root.findall("link")}
    # 1. locked joints become fixed at their value
    for name, value in _locked(robot).items():
        j = joints.get(name)
        if j is None or j.get("type") == "fixed":
            continue
        if j.get("type") not in ("revolute", "prismatic", "continuous"):
            raise ModelError(f"robot {robot.name!r}: cannot lock joint {name!r} of type "
                             f"{j.get('type')!r} in the simulator")
        T = origin_pose(j.find("origin")) @ joint_motion(j, value)
        for tag in ("limit", "axis", "dynamics", "mimic", "calibration", "safety_controller"):
            for el in j.findall(tag):
                j.remove(el)
        j.set("type", "fixed")
        _set_origin(j, T)
    # 1b. bad inertias of links that do not move relative to their parent (MuJoCo refuses them)
    _repair_inertias(robot.name, root)
    # 2. the sensor split: <p>qpctrl_ft at the sensor frame; the sensor link's children hang from it
    for k, (arm, p) in enumerate(zip(spec.arms, PREFIXES, strict=True)):
        parent = arm.prefix + arm.ft_sensor.parent
        if parent not in links:
            raise ModelError(f"robot spec {str(spec.path)!r}, field 'arms[{k}].ft_sensor': the simulator "
                             f"needs the sensor frame's parent to be a link of the URDF; "
                             f"{arm.ft_sensor.parent!r} is not one")
        offset = np.eye(4) if arm.ft_sensor.offset is None else arm.ft_sensor.offset
        inv = np.linalg.inv(offset)
        name = p + FT_LINK
        for j in root.findall("joint"):
            par = j.find("parent")
            if par is not None and par.get("link") == parent:
                par.set("link", name)
                _set_origin(j, inv @ origin_pose(j.find("origin")))
        ET.SubElement(root, "link", {"name": name})
        fj = ET.SubElement(root, "joint", {"name": name + "_joint", "type": "fixed"})
        ET.SubElement(fj, "parent", {"link": parent})
        ET.SubElement(fj, "child", {"link": name})
        _set_origin(fj, offset)
    # 3. geometry: no visuals; collision meshes MuJoCo reads, or their bounding boxes
    for link in root.findall("link"):
        for vis in link.findall("visual"):
            link.remove(vis)
        for col in link.findall("collision"):
            geom = col.find("geometry")
            mesh = None if geom is None else geom.find("mesh")
            if mesh is None or geom is None:
                continue
            path = _resolve_mesh(spec, mesh.get("filename", ""))
            if not path.is_file():
                raise ModelError(f"robot {robot.name!r}: collision mesh {str(path)!r} of link "
                                 f"{link.get('name')!r} does not exist")
            scale = np.array([float(v) for v in mesh.get("scale", "1 1 1").split()])
            if path.suffix.lower() in _READABLE_MESHES:
                mesh.set("filename", str(path))
                continue
            centre, size = _mesh_box(path, scale)
            geom.remove(mesh)
            ET.SubElement(geom, "box", {"size": " ".join(repr(float(v)) for v in size)})
            T = origin_pose(col.find("origin"))
            T[:3, 3] = T[:3, :3] @ centre + T[:3, 3]
            _set_origin(col, T)
    # transmissions, gazebo blocks: MuJoCo ignores them, but keep the text small
    for el in list(root):
        if el.tag in ("transmission", "gazebo", "mujoco"):
            root.remove(el)
    ext = ET.SubElement(root, "mujoco")
    ET.SubElement(ext, "compiler", {"fusestatic": "false", "discardvisual": "true",
                                    "strippath": "false", "inertiafromgeom": "false",
                                    "balanceinertia": "true", "angle": "radian"})
    return ET.tostring(root, encoding="unicode")


_REPAIR_DENSITY = 1000.0  # [kg/m^3] of the sphere that replaces a bad inertia (water)


def _inertia_problem(inertial: ET.Element) -> tuple[str, float] | None:
    """What is wrong with a URDF ``<inertial>`` (a reason and the mass [kg]), or None."""
    mass_el, inertia_el = inertial.find("mass"), inertial.find("inertia")
    try:
        mass = float(mass_el.get("value", "0")) if mass_el is not None else 0.0
        keys = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")
        v = dict.fromkeys(keys, 0.0) if inertia_el is None else \
            {k: float(inertia_el.get(k, "0")) for k in keys}
    except ValueError:
        return "unreadable numbers", 0.0
    if not math.isfinite(mass) or mass <= 0.0:
        return f"mass {mass:g} kg", mass
    inertia = np.array([[v["ixx"], v["ixy"], v["ixz"]], [v["ixy"], v["iyy"], v["iyz"]],
                        [v["ixz"], v["iyz"], v["izz"]]])
    if not np.all(np.isfinite(inertia)):
        return "a non-finite inertia", mass
    eig = np.linalg.eigvalsh(inertia)
    if eig[0] <= 1e-12 * max(1.0, float(eig[-1])):
        return f"inertia eigenvalues {', '.join(f'{e:.3g}' for e in eig)} kg m^2 (not all positive)", mass
    return None


def _repair_inertias(robot_name: str, root: ET.Element) -> list[str]:
    """Repair the bad ``<inertial>`` of every link fixed to its parent; returns the links repaired.

    Real URDFs carry placeholder inertias on links that never move by themselves (TIAGo++'s
    antennas: 1e-6 kg, eigenvalues -0; its tool and sensor links: 0.1 kg, no inertia), and MuJoCo
    refuses to compile them. Such a link's inertia only adds to its moving parent's, so: a link of
    no mass loses its ``<inertial>`` (a massless body); a link with a mass keeps it and its centre
    of mass and gets the inertia of a solid sphere of that mass at water's density (the tool's
    mass, which the controller compensates, is unchanged). Links behind a moving (arm) joint are
    left alone: their inertia is the robot's dynamics, and MuJoCo's error names them.
    """
    parent_type = {}  # each link's joint to its parent: its type
    for joint in root.findall("joint"):
        ch = joint.find("child")
        if ch is not None:
            parent_type[ch.get("link", "")] = joint.get("type")
    repaired = []
    for link in root.findall("link"):
        kind = parent_type.get(link.get("name", ""), "fixed")  # the root link: fixed to the world
        if kind != "fixed":
            continue
        inertial = link.find("inertial")
        if inertial is None:
            continue
        problem = _inertia_problem(inertial)
        if problem is None:
            continue
        reason, mass = problem
        name = link.get("name", "")
        if not math.isfinite(mass) or mass <= 0.0:
            link.remove(inertial)
            repaired.append(f"{name} ({reason}: made massless)")
            continue
        radius = (3.0 * mass / (4.0 * math.pi * _REPAIR_DENSITY)) ** (1.0 / 3.0)
        i = 0.4 * mass * radius ** 2
        for el in inertial.findall("inertia"):
            inertial.remove(el)
        ET.SubElement(inertial, "inertia", {"ixx": repr(i), "iyy": repr(i), "izz": repr(i),
                                            "ixy": "0", "ixz": "0", "iyz": "0"})
        repaired.append(f"{name} ({reason}: a {radius * 1000:.0f} mm sphere of {mass:g} kg)")
    if repaired:
        log.info("robot %r: the simulator repaired %d fixed links' inertias that MuJoCo refuses: %s",
                 robot_name, len(repaired), "; ".join(repaired))
    return repaired


def _locked(robot: DualArm) -> dict[str, float]:
    full, q_locked = robot.full_model()
    return locked_values(full, q_locked, robot.joint_names, robot.name)


def _spec_of(robot: DualArm) -> RobotSpec:
    if robot.spec is None:
        raise ModelError(f"robot {robot.name!r} has no spec: the simulator builds scenes from a "
                         "robot spec (models/<name>/<name>.toml)")
    return robot.spec


# ------------------------------------------------------------------------------------------------
# the scene


def _frame_site(mj: mujoco.MjSpec, spec: RobotSpec, k: int, role: str, fs: FrameSpec,
                name: str) -> None:
    """A site ``name`` at the spec's frame ``fs`` of arm ``k`` (on the body of its parent link)."""
    arm = spec.arms[k]
    body = mj.body(arm.prefix + fs.parent)
    if body is None:
        raise ModelError(f"robot spec {str(spec.path)!r}, field 'arms[{k}].{role}': the simulator needs "
                         f"the frame's parent to be a link of the URDF; {fs.parent!r} is not one")
    T = np.eye(4) if fs.offset is None else fs.offset
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, T[:3, :3].ravel())
    body.add_site(name=name, pos=T[:3, 3], quat=quat, size=[0.01, 0.01, 0.01], group=3)


def _subtree(body: mujoco.MjsBody) -> list[mujoco.MjsBody]:
    out, stack = [], [body]
    while stack:
        b = stack.pop()
        out.append(b)
        stack.extend(b.bodies)
    return out


PAD_DENSITY = 1000.0  # [kg/m^3] a pad that is the only mass beyond a wrist sensor


def build_scene(robot: DualArm, sim: SpecSimParameters | None = None,
                object_mass: float | None = None) -> SceneBuild:
    """The MuJoCo scene of a spec robot (see the module docstring).

    Args:
        robot: a robot loaded from a spec, whose ``[scene]`` has ``object_size``,
            ``object_mass``, ``object_pose`` and ``nominal_q``.
        sim: drive and contact settings; default the spec's (:func:`sim_parameters`).
        object_mass: override the spec's object mass [kg].

    Raises:
        ModelError: no spec, a scene without the object or grasp, a frame that is not on a link,
            a hand that is not beyond its wrist sensor, or a model MuJoCo cannot compile.
    """
    spec = _spec_of(robot)
    if sim is None:
        sim = sim_parameters(spec)
    sc = spec.scene
    missing = [n for n, v in (("object_size", sc.object_size), ("object_mass", sc.object_mass),
                              ("object_pose", sc.world_T_object), ("nominal_q", sc.nominal_q))
               if v is None]
    if missing:
        raise ModelError(f"robot spec {str(spec.path)!r}, field 'scene.{missing[0]}': missing; the "
                         "simulated slave needs the object (size, mass, pose) and the grasp "
                         "configuration")
    assert sc.object_size is not None and sc.world_T_object is not None and sc.nominal_q is not None
    mass = float(sc.object_mass if object_mass is None else object_mass)  # type: ignore[arg-type]
    text = scene_urdf(robot)
    try:
        mj = mujoco.MjSpec.from_string(text)
    except ValueError as err:
        raise ModelError(f"MuJoCo cannot import robot {robot.name!r}'s URDF: {err}") from err
    mj.modelname = f"{spec.name}_scene"
    opt = mj.option
    opt.timestep = sim.timestep
    opt.gravity = [0.0, 0.0, -9.81]
    opt.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    opt.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    opt.impratio = 10.0
    opt.noslip_iterations = sim.noslip_iterations
    opt.noslip_tolerance = sim.noslip_tolerance
    mj.visual.global_.offwidth, mj.visual.global_.offheight = 1280, 960
    # every geom of the robot is display only: the grasp is the explicit pad-plate pairs
    for g in mj.geoms:
        g.contype, g.conaffinity, g.group = 0, 0, 1
    world = mj.worldbody
    world.add_light(name="sun", pos=[0, 0, 3], dir=[0, 0, -1], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)
    # sites at the spec's frames, the sensors, the tool's bodies without gravity compensation
    tool_bodies: set[str] = set()
    for k, (arm, p) in enumerate(zip(spec.arms, PREFIXES, strict=True)):
        _frame_site(mj, spec, k, "flange", arm.flange, p + "flange")
        _frame_site(mj, spec, k, "hand", arm.hand, p + "hand")
        ft_body = mj.body(p + FT_LINK)
        ft_body.add_site(name=p + "ft_frame", size=[0.01, 0.01, 0.01], group=3)
        tool_bodies |= {b.name for b in _subtree(ft_body)}
        hand_body = arm.prefix + arm.hand.parent
        if hand_body not in tool_bodies:
            raise ModelError(f"robot spec {str(spec.path)!r}, field 'arms[{k}].hand': the hand frame's "
                             f"link {arm.hand.parent!r} is not beyond the wrist sensor "
                             f"({arm.ft_sensor.parent!r}); the sensor would not feel the grasp")
        mj.add_sensor(name=p + "ft_force", type=mujoco.mjtSensor.mjSENS_FORCE,
                      objtype=mujoco.mjtObj.mjOBJ_SITE, objname=p + "ft_frame")
        mj.add_sensor(name=p + "ft_torque", type=mujoco.mjtSensor.mjSENS_TORQUE,
                      objtype=mujoco.mjtObj.mjOBJ_SITE, objname=p + "ft_frame")
        # the pad: front face at the hand frame, normal along its z (into the object)
        hz = np.array(arm.gripper.get("pad_size", (0.02, 0.02, 0.01)), dtype=float) / 2
        T = (np.eye(4) if arm.hand.offset is None else arm.hand.offset).copy()
        T[:3, 3] += T[:3, 2] * -hz[2]
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, T[:3, :3].ravel())
        mj.body(hand_body).add_geom(name=p + "pad", type=mujoco.mjtGeom.mjGEOM_BOX, size=hz,
                                    pos=T[:3, 3], quat=quat, rgba=[0.1, 0.1, 0.1, 1], contype=2,
                                    conaffinity=1, condim=sim.condim,
                                    friction=sim.friction[:1] + sim.friction[2:4],
                                    group=1)
        if sum(float(b.mass) for b in _subtree(ft_body)) == 0.0:
            # a hand with no body of its own (a bare flange): a sensor carrying nothing reads
            # exact zeros until contact, which the slave's frozen-sensor check rightly refuses;
            # the pad gets its own mass (PAD_DENSITY), as a real pad or tool has
            hb = mj.body(hand_body)
            pad_mass = PAD_DENSITY * float(np.prod(2 * hz))
            hb.explicitinertial = True
            hb.mass, hb.ipos = pad_mass, T[:3, 3]
            hb.iquat = quat
            hb.inertia = pad_mass / 3 * (np.sum(hz ** 2) - hz ** 2)  # a solid box's
            log.info("robot %s arm %d: nothing beyond the wrist sensor has mass; the pad weighs "
                     "%.1f g", robot.name, k + 1, 1e3 * pad_mass)
    for b in mj.bodies:
        if b.name != "world":
            b.gravcomp = 0.0 if b.name in tool_bodies else 1.0
    names = robot.joint_names
    for name in names:
        j = mj.joint(name)
        j.armature = sim.armature
        j.actgravcomp = True
        if sim.joint_damping is not None:
            damping = np.zeros_like(np.asarray(j.damping, dtype=float))
            damping.flat[0] = sim.joint_damping
            j.damping = damping
        if sim.joint_friction is not None:
            j.frictionloss = sim.joint_friction
    _add_object(mj, spec, sc.world_T_object, np.array(sc.object_size, dtype=float), mass, sim)
    # gains from the inertia at the nominal grasp: compile once without actuators
    try:
        m0 = mj.compile()
    except ValueError as err:
        raise ModelError(f"MuJoCo cannot compile robot {robot.name!r}'s scene: {err}") from err
    d0 = mujoco.MjData(m0)
    qadr = [m0.jnt_qposadr[m0.joint(n).id] for n in names]
    dadr = [m0.jnt_dofadr[m0.joint(n).id] for n in names]
    d0.qpos[qadr] = sc.nominal_q
    mujoco.mj_forward(m0, d0)
    M = np.zeros((m0.nv, m0.nv))
    mujoco.mj_fullM(m0, d0, M)
    Mjj = np.diag(M)[dadr]
    kp = Mjj * sim.omega ** 2
    kv = 2.0 * sim.zeta * Mjj * sim.omega
    full, _ = robot.full_model()
    for i, name in enumerate(names):
        effort = float(full.effortLimit[full.idx_vs[full.getJointId(name)]])
        j = mj.joint(name)
        if math.isfinite(effort) and effort > 0:
            j.actfrclimited = mujoco.mjtLimited.mjLIMITED_TRUE
            j.actfrcrange = [-effort, effort]
        mj.add_actuator(name=name + "_pos", target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT).set_to_position(
            kp=float(kp[i]))
    for i, name in enumerate(names):
        mj.add_actuator(name=name + "_vel", target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT).set_to_velocity(
            kv=float(kv[i]))
    if sim.integral > 0:  # the integral action: ctrl is the integrated error [rad s], gain ki
        for i, name in enumerate(names):
            act = mj.add_actuator(name=name + "_int", target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
            act.set_to_motor()
            gain = np.array(act.gainprm, dtype=float)
            gain[0] = sim.integral * kp[i] * sim.omega
            act.gainprm = gain
    try:
        model = mj.compile()
    except ValueError as err:
        raise ModelError(f"MuJoCo cannot compile robot {robot.name!r}'s scene: {err}") from err
    masses, coms = tool_inertia(spec, robot.urdf_text, _locked(robot))
    return SceneBuild(model=model, spec=mj, joint_names=tuple(names), nominal_q=sc.nominal_q.copy(),
                      kp=kp, kv=kv, tool_mass=masses, tool_com=coms,
                      tool_bodies=tuple(p + FT_LINK for p in PREFIXES))


def _add_object(mj: mujoco.MjSpec, spec: RobotSpec, world_T_object: np.ndarray, size: np.ndarray,
                mass: float, sim: SpecSimParameters) -> None:
    """The object box on its fixture, its end plates and the pad-plate contact pairs."""
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, world_T_object[:3, :3].ravel())
    pos = world_T_object[:3, 3]
    world = mj.worldbody
    world.add_site(name="fixture", pos=pos, quat=quat, size=[0.01, 0.01, 0.01], group=3)
    # a floor under the lowest of the robot's bases and the object (display only)
    world.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[2, 2, 0.05],
                   pos=[0, 0, min(0.0, float(pos[2] - size[2]))], rgba=[0.8, 0.8, 0.8, 1],
                   contype=0, conaffinity=0)
    body = world.add_body(name="object", pos=pos, quat=quat)
    body.add_freejoint(name="object_free")
    half = size / 2
    t = sim.plate_thickness
    plate_mass = sim.plate_share * mass
    body.add_geom(name="object_core", type=mujoco.mjtGeom.mjGEOM_BOX, size=[half[0] - t, half[1], half[2]],
                  mass=mass - 2 * plate_mass, rgba=[0.95, 0.95, 0.9, 1], contype=0, conaffinity=0)
    for side, sign in (("r", -1.0), ("l", 1.0)):
        body.add_geom(name=f"object_plate_{side}", type=mujoco.mjtGeom.mjGEOM_BOX,
                      size=[t / 2, half[1], half[2]], pos=[sign * (half[0] - t / 2), 0, 0],
                      mass=plate_mass, rgba=[0.7, 0.85, 0.95, 0.9], contype=0, conaffinity=0)
    body.add_site(name="object_frame", size=[0.01, 0.01, 0.01], group=3)
    # explicit inertia: the URDF import reads inertias from <inertial> only, never from geoms
    # (a uniform box: the plates are thin and at the ends, 2 x 8 % of the mass)
    body.mass = mass
    body.inertia = mass / 12.0 * np.array([size[1] ** 2 + size[2] ** 2, size[0] ** 2 + size[2] ** 2,
                                           size[0] ** 2 + size[1] ** 2])
    body.ipos, body.iquat = [0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]
    body.explicitinertial = True
    mj.add_equality(name="fixture", type=mujoco.mjtEq.mjEQ_WELD, objtype=mujoco.mjtObj.mjOBJ_SITE,
                    name1="object_frame", name2="fixture")
    for p in PREFIXES:
        mj.add_pair(name=p + "grip", geomname1=p + "pad", geomname2="object_plate_" + p[0],
                    condim=sim.condim, friction=list(sim.friction), solref=list(sim.solref),
                    solreffriction=list(sim.solreffriction), solimp=[*sim.solimp, 0.5, 2.0])
    mj.add_sensor(name="object_pos", type=mujoco.mjtSensor.mjSENS_FRAMEPOS,
                  objtype=mujoco.mjtObj.mjOBJ_SITE, objname="object_frame")
    mj.add_sensor(name="object_quat", type=mujoco.mjtSensor.mjSENS_FRAMEQUAT,
                  objtype=mujoco.mjtObj.mjOBJ_SITE, objname="object_frame")
