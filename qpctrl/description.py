"""One parameter set for the PA10-7C and the dual-arm scene, and the writers that turn it into models.

The URDF (for Pinocchio) and the MJCF (for MuJoCo) are both generated from :data:`PA10` and
:data:`DUAL_SCENE`, so the two can never disagree. Regenerate the committed files with::

    python -m qpctrl.description models        # or: make models

Kinematics follow the standard DH table of the PA10-7C (``A_i = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``,
all ``a_i = 0``): joint ``i`` turns about the z axis of the frame that ends link ``i - 1``. Each URDF
link / MJCF body ``<p>link<i>`` is the DH frame ``i - 1`` turned by ``q_i``; the next joint sits at
``Tz(d_i) Rx(alpha_i)`` in it. The flange is ``Tz(d_7)`` beyond the W2 joint.

Tool stack beyond the flange (world-aligned with the flange frame, along its z axis):
flange -> wrist force/torque sensor body (jointless) -> gripper (palm and a square pad). The sensor's
measurement frame ``<p>ft_frame`` is at the sensor's tool-side face; the hand frame ``<p>hand`` (the
paper's Sigma_h) is at the centre of the pad's grip face.

``models/dual_pa10/scene.xml`` (:func:`mjcf_dual_scene`) is the simulated slave: the same arms with
servo drives and gravity compensation, the held object, the pad-plate contact pairs and the
object's fixture (see :mod:`qpctrl.sim`).
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ._validate import check_choice

__all__ = ["spec_dual",
           "ArmParameters", "ToolParameters", "SceneParameters", "SimParameters", "PA10", "PA10_MHI",
           "ARM_VARIANTS", "arm_parameters", "TOOL", "DUAL_SCENE", "SIM", "dh_transform",
           "dh_flange_pose", "write_models", "mjcf_dual_scene"]

JOINTS = ("S1", "S2", "S3", "E1", "E2", "W1", "W2")
PREFIXES = ("r_", "l_")  # arm 1 (right), arm 2 (left)


@dataclass(frozen=True)
class ArmParameters:
    """Kinematic and inertial parameters of one 7-DOF arm (docs/theory.md, "The PA10-7C").

    The defaults are the PA10-7C geometry 0.317 / 0.450 / 0.480 / 0.070 m; :data:`PA10_MHI` is the
    older 0.315 / 0.450 / 0.500 / 0.080 m geometry (see :data:`ARM_VARIANTS`).

    Attributes:
        d: DH offsets d_1..d_7 [m].
        alpha: DH twists alpha_1..alpha_7 [rad].
        lower, upper: joint position limits [rad].
        velocity_limit: joint speed limits S1..W2 [rad/s]: 1, 1, 2, 2, 2, 2 pi, 2 pi, as the one
            public source that states them gives them (otherwise unverified).
        effort_limit: joint torque limits used by the simulator's servos [N m] (unverified).
        link_mass: mass moved by each joint, S1..W2 [kg]; base_mass [kg].
        link_radius: radius of each link's primitive cylinder [m] (visual/collision, unverified).
    """

    d: tuple[float, ...] = (0.317, 0.0, 0.450, 0.0, 0.480, 0.0, 0.070)
    alpha: tuple[float, ...] = (-math.pi / 2, math.pi / 2, -math.pi / 2, math.pi / 2,
                                -math.pi / 2, math.pi / 2, 0.0)
    lower: tuple[float, ...] = tuple(math.radians(-v) for v in (177, 94, 174, 137, 255, 165, 255))
    upper: tuple[float, ...] = tuple(math.radians(v) for v in (177, 94, 174, 137, 255, 165, 255))
    velocity_limit: tuple[float, ...] = (1.0, 1.0, 2.0, 2.0, 2.0, 2 * math.pi, 2 * math.pi)
    effort_limit: tuple[float, ...] = (232.0, 232.0, 100.0, 100.0, 14.5, 14.5, 14.5)
    link_mass: tuple[float, ...] = (9.78, 8.41, 3.52, 4.31, 3.45, 1.46, 0.24)
    base_mass: float = 3.04
    link_radius: tuple[float, ...] = (0.080, 0.075, 0.065, 0.060, 0.050, 0.045, 0.040)
    housing_length: float = 0.14  # length of the joint housing drawn on zero-length links [m]


@dataclass(frozen=True)
class ToolParameters:
    """Wrist force/torque sensor and parallel-plate gripper, stacked along the flange z axis.

    All values are unverified design choices, documented in models/*/README.md.

    Attributes:
        sensor_length, sensor_radius, sensor_mass: the F/T sensor cylinder [m], [m], [kg].
        palm_size, palm_mass: gripper palm box (x, y, z) [m], [kg].
        pad_size, pad_mass: square grip pad (x, y, z) [m], [kg]; its far face is the grip face.
    """

    sensor_length: float = 0.040
    sensor_radius: float = 0.045
    sensor_mass: float = 0.30
    palm_size: tuple[float, float, float] = (0.08, 0.08, 0.08)
    palm_mass: float = 0.50
    pad_size: tuple[float, float, float] = (0.12, 0.12, 0.02)
    pad_mass: float = 0.20

    @property
    def hand_offset(self) -> float:
        """Distance from the flange to the grip face (the hand frame) along flange z [m]."""
        return self.sensor_length + self.palm_size[2] + self.pad_size[2]

    @property
    def mass(self) -> float:
        """Mass carried by the wrist sensor: palm and pad [kg] (the sensor body is arm side)."""
        return self.palm_mass + self.pad_mass

    @property
    def com(self) -> float:
        """Centre of mass of palm and pad on the flange z axis, from the sensor frame [m]."""
        zp = self.palm_size[2] / 2
        zd = self.palm_size[2] + self.pad_size[2] / 2
        return (self.palm_mass * zp + self.pad_mass * zd) / self.mass


@dataclass(frozen=True)
class ObjectParameters:
    """The paper's held object (Sec. V): 590 mm between grip faces, 200 x 200 mm plates, 1.23 kg."""

    length: float = 0.590
    width: float = 0.200
    height: float = 0.200
    mass: float = 1.23


# Nominal grasp of arm 1 (found by models/find_nominal_grasp.py: IK for the grip face at the object's
# end, then null-space ascent of w). Arm 2 holds the mirror image: reflecting the scene in the world
# xz-plane negates the z-axis (yaw/roll) joints S1, S3, E2, W2 and keeps the pitch joints.
_NOMINAL_ARM1 = (-0.425713505116598, 0.3554305278154663, 0.1324718176274083, 1.2993885326367554,
                 1.4998212193192666, 1.8674837408342009, -1.6555843582018825)
_MIRROR = (-1.0, 1.0, -1.0, 1.0, -1.0, 1.0, -1.0)


@dataclass(frozen=True)
class SceneParameters:
    """Two upright arms side by side facing world +x, holding the object in front of them.

    Arm 1 (right, ``r_``) stands at ``y = -base_half_spacing``, arm 2 (left, ``l_``) at
    ``+base_half_spacing``. The object's centre is at ``object_centre``; its long axis (x_a, from
    arm 1 towards arm 2) is world +y. ``nominal_q`` is the grasp configuration [rad] (arm 1 first)
    in which each arm's grip face touches one end of the object, both with w >= 0.12.
    """

    base_half_spacing: float = 0.30
    object_centre: tuple[float, float, float] = (0.60, 0.0, 0.70)
    nominal_q: tuple[float, ...] = _NOMINAL_ARM1 + tuple(
        s * q for s, q in zip(_MIRROR, _NOMINAL_ARM1, strict=True))


PA10 = ArmParameters()
"""The PA10-7C as generated into models/: 0.317 / 0.450 / 0.480 / 0.070 m (the default)."""

PA10_MHI = ArmParameters(d=(0.315, 0.0, 0.450, 0.0, 0.500, 0.0, 0.080))
"""The older PA-10 geometry of the models built from MHI data: 0.315 / 0.450 / 0.500 / 0.080 m.

Every other parameter (limits, masses, radii) is the default's. The flange sits 1.345 m above the
base at q = 0; over random configurations its flange lies 9-32 mm from :data:`PA10`'s. The scene's
nominal grasp (:data:`DUAL_SCENE`) is computed for :data:`PA10` only: a scene on this variant needs
its own.
"""

ARM_VARIANTS: dict[str, ArmParameters] = {"pa10-7c": PA10, "pa10-mhi": PA10_MHI}
"""The named geometry variants: ``"pa10-7c"`` (default) and ``"pa10-mhi"``."""
TOOL = ToolParameters()
OBJECT = ObjectParameters()
DUAL_SCENE = SceneParameters()


def arm_parameters(name: str) -> ArmParameters:
    """The named arm parameter set of :data:`ARM_VARIANTS`.

    Raises:
        InvalidInput: ``name`` is not one of the variants (the message lists them).
    """
    return ARM_VARIANTS[check_choice(name, ARM_VARIANTS, "arm variant")]


def dh_transform(theta: float, d: float, alpha: float) -> np.ndarray:
    """Standard DH transform ``Rz(theta) Tz(d) Rx(alpha)`` (a = 0), (4, 4)."""
    c, s = math.cos(theta), math.sin(theta)
    ca, sa = math.cos(alpha), math.sin(alpha)
    return np.array([[c, -s * ca, s * sa, 0.0],
                     [s, c * ca, -c * sa, 0.0],
                     [0.0, sa, ca, d],
                     [0.0, 0.0, 0.0, 1.0]])


def dh_flange_pose(q: np.ndarray, arm: ArmParameters = PA10) -> np.ndarray:
    """base_T_flange of one arm straight from the DH table, (4, 4) [m]."""
    T = np.eye(4)
    for qi, d, a in zip(q, arm.d, arm.alpha, strict=True):
        T = T @ dh_transform(float(qi), d, a)
    return T


# --------------------------------------------------------------------------------------------
# Geometry shared by both writers: per link, the primitive cylinder and its inertia.


@dataclass(frozen=True)
class _Segment:
    """A solid cylinder along the link frame's z axis from z0 to z1 with mass m."""

    z0: float
    z1: float
    radius: float
    mass: float

    @property
    def length(self) -> float:
        return self.z1 - self.z0

    @property
    def centre(self) -> float:
        return 0.5 * (self.z0 + self.z1)

    def inertia(self) -> tuple[float, float, float]:
        """Principal moments about the centre of mass (ixx, iyy, izz) [kg m^2]."""
        m, r, h = self.mass, self.radius, self.length
        ixx = m * (3 * r * r + h * h) / 12.0
        return ixx, ixx, 0.5 * m * r * r


def _link_segments(arm: ArmParameters) -> list[_Segment]:
    segs = []
    for i in range(7):
        d = arm.d[i]
        if d > 0.0:
            segs.append(_Segment(0.0, d, arm.link_radius[i], arm.link_mass[i]))
        else:  # a joint housing centred on the joint
            h = arm.housing_length / 2
            segs.append(_Segment(-h, h, arm.link_radius[i], arm.link_mass[i]))
    return segs


def _f(x: float) -> str:
    """Format a float exactly enough for 1e-12 agreement (repr round-trips)."""
    if x == 0.0:
        return "0"
    return repr(float(x))


def _v(*xs: float) -> str:
    return " ".join(_f(x) for x in xs)


def _quat_rx(alpha: float) -> tuple[float, float, float, float]:
    return (math.cos(alpha / 2), math.sin(alpha / 2), 0.0, 0.0)


def _base_positions(scene: SceneParameters) -> list[tuple[float, float, float]]:
    b = scene.base_half_spacing
    return [(0.0, -b, 0.0), (0.0, b, 0.0)]


# --------------------------------------------------------------------------------------------
# URDF


def _urdf_inertial(mass: float, z: float, inertia: tuple[float, float, float]) -> str:
    ixx, iyy, izz = inertia
    return (f'    <inertial><origin xyz="0 0 {_f(z)}" rpy="0 0 0"/><mass value="{_f(mass)}"/>'
            f'<inertia ixx="{_f(ixx)}" ixy="0" ixz="0" iyy="{_f(iyy)}" iyz="0" izz="{_f(izz)}"/>'
            "</inertial>\n")


def _urdf_cylinder(seg: _Segment) -> str:
    geom = f'<cylinder radius="{_f(seg.radius)}" length="{_f(seg.length)}"/>'
    origin = f'<origin xyz="0 0 {_f(seg.centre)}" rpy="0 0 0"/>'
    return (f"    <visual>{origin}<geometry>{geom}</geometry></visual>\n"
            f"    <collision>{origin}<geometry>{geom}</geometry></collision>\n")


def _urdf_arm(p: str, arm: ArmParameters, tool: ToolParameters) -> str:
    out = [f'  <link name="{p}base">\n',
           _urdf_inertial(arm.base_mass, 0.03, _Segment(0, 0.06, 0.09, arm.base_mass).inertia()),
           _urdf_cylinder(_Segment(0.0, 0.06, 0.09, arm.base_mass)), "  </link>\n"]
    parent, origin_z, origin_alpha = f"{p}base", 0.0, 0.0
    for i, seg in enumerate(_link_segments(arm)):
        link = f"{p}link{i + 1}"
        out.append(f'  <joint name="{p}{JOINTS[i]}" type="revolute">\n'
                   f'    <parent link="{parent}"/><child link="{link}"/>\n'
                   f'    <origin xyz="0 0 {_f(origin_z)}" rpy="{_f(origin_alpha)} 0 0"/>\n'
                   f'    <axis xyz="0 0 1"/>\n'
                   f'    <limit lower="{_f(arm.lower[i])}" upper="{_f(arm.upper[i])}" '
                   f'velocity="{_f(arm.velocity_limit[i])}" effort="{_f(arm.effort_limit[i])}"/>\n'
                   "  </joint>\n")
        out += [f'  <link name="{link}">\n', _urdf_inertial(seg.mass, seg.centre, seg.inertia()),
                _urdf_cylinder(seg), "  </link>\n"]
        parent, origin_z, origin_alpha = link, arm.d[i], arm.alpha[i]
    # Tool stack: flange, F/T sensor body, its measurement frame, hand (grip face). The URDF has
    # no separate gripper link: the gripper's mass is lumped at its centre on the hand link.
    sensor = _Segment(0.0, tool.sensor_length, tool.sensor_radius, tool.sensor_mass)
    grip = tool.palm_size[2] + tool.pad_size[2]
    frames = [
        (f"{p}flange", parent, arm.d[6], ""),
        (f"{p}ft_sensor", f"{p}flange", 0.0,
         _urdf_inertial(sensor.mass, sensor.centre, sensor.inertia()) + _urdf_cylinder(sensor)),
        (f"{p}ft_frame", f"{p}ft_sensor", tool.sensor_length, ""),
        (f"{p}hand", f"{p}ft_frame", grip,
         _urdf_inertial(tool.mass, tool.com - grip, (1e-3, 1e-3, 1e-3))),
    ]
    for name, par, z, body in frames:
        out.append(f'  <joint name="{name}_joint" type="fixed"><parent link="{par}"/>'
                   f'<child link="{name}"/><origin xyz="0 0 {_f(z)}" rpy="0 0 0"/></joint>\n')
        out.append(f'  <link name="{name}">\n{body}  </link>\n' if body else f'  <link name="{name}"/>\n')
    return "".join(out)


def urdf_single(arm: ArmParameters = PA10, tool: ToolParameters = TOOL) -> str:
    """URDF of one PA10-7C with its tool stack; joints named ``S1``..``W2`` (no prefix)."""
    return ('<?xml version="1.0"?>\n<!-- Generated by qpctrl.description; do not edit. -->\n'
            '<robot name="pa10">\n' + _urdf_arm("", arm, tool) + "</robot>\n")


def urdf_dual(scene: SceneParameters = DUAL_SCENE, arm: ArmParameters = PA10,
              tool: ToolParameters = TOOL) -> str:
    """URDF of the dual-arm scene: a world link and two arms ``r_`` (arm 1) and ``l_`` (arm 2)."""
    out = ['<?xml version="1.0"?>\n<!-- Generated by qpctrl.description; do not edit. -->\n',
           '<robot name="dual_pa10">\n  <link name="world"/>\n']
    for p, pos in zip(PREFIXES, _base_positions(scene), strict=True):
        out.append(f'  <joint name="{p}base_joint" type="fixed"><parent link="world"/>'
                   f'<child link="{p}base"/><origin xyz="{_v(*pos)}" rpy="0 0 0"/></joint>\n')
        out.append(_urdf_arm(p, arm, tool))
    out.append("</robot>\n")
    return "".join(out)


# --------------------------------------------------------------------------------------------
# MJCF


def _mj_inertial(mass: float, z: float, inertia: tuple[float, float, float]) -> str:
    return (f'<inertial pos="0 0 {_f(z)}" mass="{_f(mass)}" '
            f'diaginertia="{_v(*inertia)}"/>')


def _mj_cylinder(name: str, seg: _Segment, rgba: str, contype: int = 0) -> str:
    return (f'<geom name="{name}" type="cylinder" size="{_f(seg.radius)} {_f(seg.length / 2)}" '
            f'pos="0 0 {_f(seg.centre)}" rgba="{rgba}" contype="{contype}" conaffinity="0" '
            'group="1" mass="0"/>')


def _mjcf_arm(p: str, pos: tuple[float, float, float], arm: ArmParameters,
              tool: ToolParameters, indent: int = 4, servo: bool = False) -> str:
    """One arm's bodies. ``servo=True`` (the simulation scene) adds the servo drive's gravity
    compensation on the arm-side bodies (links and sensor body, not the gripper beyond the sensor,
    so the sensor still feels the tool's weight) and the joints' torque limits."""
    sp = " " * indent
    gc = ' gravcomp="1"' if servo else ""
    base = _Segment(0.0, 0.06, 0.09, arm.base_mass)
    lines = [f'{sp}<body name="{p}base" pos="{_v(*pos)}">',
             f"{sp}  {_mj_inertial(base.mass, base.centre, base.inertia())}",
             f"{sp}  {_mj_cylinder(p + 'base_geom', base, '0.3 0.3 0.3 1')}"]
    depth = 1
    origin_z, origin_alpha = 0.0, 0.0
    colours = ("0.9 0.9 0.9 1", "0.2 0.4 0.8 1")
    for i, seg in enumerate(_link_segments(arm)):
        s = sp + "  " * depth
        q = _quat_rx(origin_alpha)
        jx = (f' actuatorfrcrange="{_v(-arm.effort_limit[i], arm.effort_limit[i])}"'
              ' actuatorgravcomp="true"') if servo else ""
        lines += [f'{s}<body name="{p}link{i + 1}" pos="0 0 {_f(origin_z)}" quat="{_v(*q)}"{gc}>',
                  f"{s}  {_mj_inertial(seg.mass, seg.centre, seg.inertia())}",
                  f'{s}  <joint name="{p}{JOINTS[i]}" axis="0 0 1" '
                  f'range="{_f(arm.lower[i])} {_f(arm.upper[i])}"{jx}/>',
                  f"{s}  {_mj_cylinder(f'{p}link{i + 1}_geom', seg, colours[i % 2])}"]
        depth += 1
        origin_z, origin_alpha = arm.d[i], arm.alpha[i]
    s = sp + "  " * depth
    sensor = _Segment(0.0, tool.sensor_length, tool.sensor_radius, tool.sensor_mass)
    px, py, pz = tool.palm_size
    dx, dy, dz = tool.pad_size
    lines += [f'{s}<site name="{p}flange" pos="0 0 {_f(origin_z)}" size="0.01" group="3"/>',
              f'{s}<body name="{p}ft_sensor" pos="0 0 {_f(origin_z)}"{gc}>',
              f"{s}  {_mj_inertial(sensor.mass, sensor.centre, sensor.inertia())}",
              f"{s}  {_mj_cylinder(p + 'ft_sensor_geom', sensor, '0.8 0.6 0.1 1')}",
              f'{s}  <body name="{p}gripper" pos="0 0 {_f(tool.sensor_length)}">',
              f'{s}    <site name="{p}ft_frame" pos="0 0 0" size="0.01" group="3"/>',
              f'{s}    <geom name="{p}palm" type="box" size="{_v(px / 2, py / 2, pz / 2)}" '
              f'pos="0 0 {_f(pz / 2)}" mass="{_f(tool.palm_mass)}" rgba="0.25 0.25 0.25 1" '
              'contype="0" conaffinity="0" group="1"/>',
              f'{s}    <geom name="{p}pad" type="box" size="{_v(dx / 2, dy / 2, dz / 2)}" '
              f'pos="0 0 {_f(pz + dz / 2)}" mass="{_f(tool.pad_mass)}" rgba="0.1 0.1 0.1 1" '
              'contype="2" conaffinity="1" condim="6" friction="1.0 0.02 0.002" group="1"/>',
              f'{s}    <site name="{p}hand" pos="0 0 {_f(pz + dz)}" size="0.01" group="3"/>',
              f"{s}  </body>", f"{s}</body>"]
    for d in range(depth - 1, -1, -1):
        lines.append(sp + "  " * d + "</body>")
    return "\n".join(lines) + "\n"


def _mjcf_sensors(prefixes: tuple[str, ...]) -> str:
    rows = []
    for p in prefixes:
        rows.append(f'    <force name="{p}ft_force" site="{p}ft_frame"/>')
        rows.append(f'    <torque name="{p}ft_torque" site="{p}ft_frame"/>')
    return "  <sensor>\n" + "\n".join(rows) + "\n  </sensor>\n"


_MJ_HEADER = """<mujoco model="{name}">
  <!-- Generated by qpctrl.description; do not edit. -->
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" gravity="0 0 -9.81" integrator="implicitfast"/>
  <default><joint damping="2.0" armature="0.05"/></default>
  <visual><global offwidth="1280" offheight="960"/></visual>
  <worldbody>
    <light name="sun" pos="0 0 3" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="2 2 0.05" rgba="0.8 0.8 0.8 1" contype="0" conaffinity="0"/>
"""


def mjcf_single(arm: ArmParameters = PA10, tool: ToolParameters = TOOL) -> str:
    """MJCF of one PA10-7C with its tool stack and wrist sensor; joints ``S1``..``W2``."""
    return (_MJ_HEADER.format(name="pa10") + _mjcf_arm("", (0.0, 0.0, 0.0), arm, tool)
            + "  </worldbody>\n" + _mjcf_sensors(("",)) + "</mujoco>\n")


def mjcf_dual(scene: SceneParameters = DUAL_SCENE, arm: ArmParameters = PA10,
              tool: ToolParameters = TOOL) -> str:
    """MJCF of the dual-arm scene (arms and wrist sensors; the simulator adds object and servos)."""
    body = "".join(_mjcf_arm(p, pos, arm, tool)
                   for p, pos in zip(PREFIXES, _base_positions(scene), strict=True))
    return (_MJ_HEADER.format(name="dual_pa10") + body + "  </worldbody>\n"
            + _mjcf_sensors(PREFIXES) + "</mujoco>\n")


@dataclass(frozen=True)
class SimParameters:
    """The simulation scene's servo drives, grasp contacts and object build (all unverified).

    Attributes:
        kp: joint position-servo stiffness S1..W2 [N m/rad]; ``kv``: its velocity gain [N m s/rad].
            Each joint's drive is ``tau = kp (q_d - q) + kv (qdot_d - qdot) + gravity``, where the
            simulator integrates the commanded rate into ``q_d`` (so a constant command is
            followed without lag); ``kv`` gives a damping ratio of about 1 for the reflected
            inertias of the nominal posture.
        friction: pad-plate friction (slide, torsion, roll, as MuJoCo's 5-vector) [-, m, m].
        condim: the pad-plate contacts' dimension: 4 = sliding and torsional friction. Rolling
            friction (6) is left out: each pad touches its plate at four corner contacts, so the
            normal forces already carry rolling moments, as on a flat rubber pad; the rolling
            rows cost more than half the simulation time and only added creep.
        solref, solimp: MuJoCo soft-contact parameters of the pad-plate pairs (the normal
            direction: its stiffness is the grasp's compliance).
        solreffriction: the friction rows' own ``solref``. MuJoCo's friction is a constraint on
            the slip *velocity* with no position term, so a contact under a changing tangential
            load slips at a rate set by this time constant; 2 ms (two physics steps, the
            shortest MuJoCo accepts) instead of the normal's 20 ms cut the slip rate during the
            S3 motion from 9e-5 to 1e-6 m/s (median over the Sec. V run).
        noslip_iterations, noslip_tolerance: MuJoCo's no-slip pass (friction re-solved without
            the soft-constraint regulariser), so a steady load does not creep. With MuJoCo's
            default tolerance (1e-6) the pass stopped before it converged and the pads kept
            turning on the plates (0.2 mrad/s, the held object's creep); 1e-12 converges.
        plate_thickness, plate_mass: the acrylic grip plates at both ends [m], [kg] each.
        timestep: physics step [s].
    """

    kp: tuple[float, ...] = (10000.0, 10000.0, 8000.0, 8000.0, 3000.0, 3000.0, 1500.0)
    kv: tuple[float, ...] = (350.0, 350.0, 170.0, 170.0, 30.0, 30.0, 18.0)
    friction: tuple[float, ...] = (1.0, 1.0, 0.02, 0.002, 0.002)
    solref: tuple[float, float] = (0.02, 1.0)
    solimp: tuple[float, float, float] = (0.9, 0.95, 0.001)
    condim: int = 4
    solreffriction: tuple[float, float] = (0.002, 1.0)
    noslip_iterations: int = 20
    noslip_tolerance: float = 1e-12
    plate_thickness: float = 0.002
    plate_mass: float = 0.095
    timestep: float = 0.001


SIM = SimParameters()


def mjcf_dual_scene(scene: SceneParameters = DUAL_SCENE, arm: ArmParameters = PA10,
                    tool: ToolParameters = TOOL, obj: ObjectParameters = OBJECT,
                    sim: SimParameters = SIM) -> str:
    """MJCF of the simulated slave: both arms with servo drives, wrist sensors and the object.

    The object is a free body (foam core and two acrylic grip plates) whose frame is Sigma_a of
    the nominal grasp (x_a = world +y). Only the explicit pad-plate contact pairs collide. The
    equality ``fixture`` (a site-to-site weld, object to world) holds the object until the grasp
    has squeezed it; the simulator then releases it. Actuators, per arm and joint: a position
    servo ``<p><J>_pos`` (ctrl = target angle) and a velocity servo ``<p><J>_vel`` (ctrl = rate).
    """
    body = "".join(_mjcf_arm(p, pos, arm, tool, servo=True)
                   for p, pos in zip(PREFIXES, _base_positions(scene), strict=True))
    c = scene.object_centre
    half = obj.length / 2
    t = sim.plate_thickness
    core_mass = obj.mass - 2 * sim.plate_mass
    w, h = obj.width / 2, obj.height / 2
    q45 = _v(math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4))
    plates = []
    for side, sign in (("r", -1.0), ("l", 1.0)):
        plates.append(f'      <geom name="object_plate_{side}" type="box" size="{_v(t / 2, w, h)}" '
                      f'pos="{_v(sign * (half - t / 2), 0.0, 0.0)}" mass="{_f(sim.plate_mass)}" '
                      'rgba="0.7 0.85 0.95 0.9" contype="0" conaffinity="0"/>')
    obj_xml = "\n".join([
        f'    <site name="fixture" pos="{_v(*c)}" quat="{q45}" size="0.01" group="3"/>',
        f'    <body name="object" pos="{_v(*c)}" quat="{q45}">',
        '      <freejoint name="object_free"/>',
        f'      <geom name="object_core" type="box" size="{_v(half - t, w, h)}" '
        f'mass="{_f(core_mass)}" rgba="0.95 0.95 0.9 1" contype="0" conaffinity="0"/>',
        *plates,
        '      <site name="object_frame" pos="0 0 0" size="0.01" group="3"/>',
        "    </body>",
    ]) + "\n"
    fr = _v(*sim.friction)
    pairs = "".join(
        f'    <pair name="{p}grip" geom1="{p}pad" geom2="object_plate_{p[0]}" condim="{sim.condim}" '
        f'friction="{fr}" solref="{_v(*sim.solref)}" solreffriction="{_v(*sim.solreffriction)}" '
        f'solimp="{_v(*sim.solimp)}"/>\n'
        for p in PREFIXES)
    acts = []
    for p in PREFIXES:
        for j, name in enumerate(JOINTS):
            acts.append(f'    <position name="{p}{name}_pos" joint="{p}{name}" kp="{_f(sim.kp[j])}"/>')
    for p in PREFIXES:
        for j, name in enumerate(JOINTS):
            acts.append(f'    <velocity name="{p}{name}_vel" joint="{p}{name}" kv="{_f(sim.kv[j])}"/>')
    header = _MJ_HEADER.format(name="dual_pa10_scene").replace(
        'integrator="implicitfast"/>',
        'integrator="implicitfast" cone="elliptic" impratio="10" '
        f'noslip_iterations="{sim.noslip_iterations}" noslip_tolerance="{sim.noslip_tolerance!r}"/>').replace(
        'timestep="0.001"', f'timestep="{_f(sim.timestep)}"')
    sensors = _mjcf_sensors(PREFIXES).replace(
        "  </sensor>\n",
        '    <framepos name="object_pos" objtype="site" objname="object_frame"/>\n'
        '    <framequat name="object_quat" objtype="site" objname="object_frame"/>\n  </sensor>\n')
    return (header + body + obj_xml + "  </worldbody>\n"
            + "  <equality>\n"
            '    <weld name="fixture" site1="object_frame" site2="fixture"/>\n'
            + "  </equality>\n"
            + "  <contact>\n" + pairs + "  </contact>\n"
            + "  <actuator>\n" + "\n".join(acts) + "\n  </actuator>\n"
            + sensors + "</mujoco>\n")


def _toml_floats(values) -> str:
    return "[" + ", ".join(repr(float(v)) for v in values) + "]"


def spec_dual(scene: SceneParameters = DUAL_SCENE, tool: ToolParameters = TOOL,
              obj: ObjectParameters = OBJECT) -> str:
    """The robot spec (TOML) of the generated PA10 pair: models/dual_pa10/dual_pa10.toml.

    Both arms live in one URDF (``dual_pa10.urdf``) whose frames already carry qpctrl's names; the
    scene is :data:`DUAL_SCENE` (object centre, x_a = world +y, z_a up) with :data:`OBJECT`.
    """
    arms = []
    for p, name in zip(PREFIXES, ("right", "left"), strict=True):
        arms.append(
            "[[arms]]\n"
            f'name = "{name}"\n'
            'model = "dual_pa10.urdf"\n'
            "joints = [" + ", ".join(f'"{p}{j}"' for j in JOINTS) + "]\n"
            f'base = "{p}base"\n'
            f'flange = "{p}flange"\n'
            f'hand = "{p}hand"\n'
            f'ft_sensor = "{p}ft_frame"\n'
            f'redundant_joint = "{p}S3"\n'
            f"gripper = {{ pad_size = {_toml_floats(tool.pad_size)}, "
            f"finger_length = {tool.palm_size[2] + tool.pad_size[2]!r} }}\n")
    return ("# Generated by qpctrl/description.py (python -m qpctrl.description models); do not edit.\n"
            'name = "dual_pa10"\n'
            'description = "Two Mitsubishi PA10-7C arms side by side, generated from one parameter set"\n'
            'provenance = "qpctrl.description: DH table of docs/theory.md section 2, unverified tool"\n'
            "manipulability_threshold = 0.1\n\n"
            + "\n".join(arms)
            + "\n[scene]\n"
            f"object_size = {_toml_floats((obj.length, obj.width, obj.height))}\n"
            f"object_mass = {obj.mass!r}\n"
            f"object_pose = {{ xyz = {_toml_floats(scene.object_centre)}, "
            f"rpy = [0.0, 0.0, {math.pi / 2!r}] }}\n"
            f"nominal_q = {_toml_floats(scene.nominal_q)}\n")


def generated_files() -> dict[str, str]:
    """Relative path under models/ -> file contents, for every generated model file."""
    return {
        "dual_pa10/dual_pa10.toml": spec_dual(),
        "pa10/pa10.urdf": urdf_single(),
        "pa10/pa10.xml": mjcf_single(),
        "dual_pa10/dual_pa10.urdf": urdf_dual(),
        "dual_pa10/dual_pa10.xml": mjcf_dual(),
        "dual_pa10/scene.xml": mjcf_dual_scene(),
    }


def write_models(root: Path) -> list[Path]:
    """Write every generated model file under ``root`` and return the paths written."""
    written = []
    for rel, text in generated_files().items():
        path = Path(root) / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
        written.append(path)
    return written


if __name__ == "__main__":
    target = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("models")
    for path in write_models(target):
        print(f"wrote {path}")
