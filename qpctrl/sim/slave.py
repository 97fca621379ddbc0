"""The slave robot interface, and the MuJoCo simulator behind it.

Two kinds of scene, one simulator: the PA10 pair's generated ``models/dual_pa10/scene.xml``
(described below, with the PA10's numbers), and the scene of any other spec robot, built from its
own URDF by :mod:`qpctrl.sim.from_spec` with the same grasp model, servos and sensor convention
(its tool's weight is compensated in the drive as joint torques, see
:meth:`MujocoSlave._tool_gravity`). ``MujocoSlave(model=...)`` picks the scene.

Grasp model: **contact friction pads**, not soft site welds. Each gripper's pad (120 x 120 mm)
presses on the object's acrylic plate through an explicit MuJoCo contact pair (elliptic friction
cone, sliding and torsional friction, ``impratio`` 10; four corner contacts per pad carry the
rolling moments). Contacts were chosen because they make the
internal force physical: it exists only while the pads squeeze, it is measured by the wrist
sensors exactly as on the real robot, and losing it has the real consequence (the object slips or
drops). A weld would hold the object at any internal force, even a pulling one, so it could not
show that the force loop works. MuJoCo's soft friction lets a loaded contact creep (the object
slid down about 0.1 mm/s at 50 N); the scene's no-slip solver pass, run to convergence, and
friction rows with a 2 ms time constant remove that, so static friction holds as it does between
acrylic and rubber (the parameters and what each one fixed: :class:`qpctrl.description.SimParameters`,
docs/theory.md section 9). Before the squeeze the object hangs on a temporary fixture (a
site-to-site weld to the world, the "stand" of the experiment) that :meth:`MujocoSlave.release`
removes once the pads carry it.

Joint servos: per joint ``tau = kp (q_d - q) + kv (qdot_d - qdot)`` (a spec scene can add an
integral action ``ki * integral of (q_d - q)``, :class:`qpctrl.sim.from_spec.SpecSimParameters`)
plus the drive's gravity compensation of the arm links (MuJoCo's ``gravcomp``, counted as actuator
torque and limited with it). :meth:`MujocoSlave.command` sets ``qdot_d``; every physics step
integrates it into ``q_d``, so a commanded rate is followed without a steady lag. The targets never
leave the joint limits, and one nearing a limit slows down first
(:meth:`MujocoSlave._limit_target`), so that servo lag does not carry a joint past a limit where
the controller stops it exactly at the limit. (A pure velocity servo limit-cycled against the
force loop; this position-plus-velocity drive did not.) The gravity compensation covers the links
and the sensor body, not the gripper beyond the sensor, so the sensor feels the tool's weight and
the controller subtracts it, as on the real arm.

Wrist sensors: MuJoCo ``force``/``torque`` sensors at ``<p>ft_frame`` on the gripper body report,
in the site's axes, the wrench that the parent (the arm side) exerts on the gripper subtree: the
``sensor_sign = +1`` convention of :func:`qpctrl.cooperative.tip_wrenches_from_sensors`
(tests/test_sim.py checks it against gravity).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import mujoco
import numpy as np

from .._paths import models_dir
from .._validate import as_finite_array
from ..description import DUAL_SCENE, JOINTS, PREFIXES
from ..errors import InvalidInput, ModelError

if TYPE_CHECKING:
    from ..robot import DualArm

__all__ = ["Slave", "MujocoSlave", "LoadedScene", "scene_path"]

JOINT_NAMES = tuple(p + j for p in PREFIXES for j in JOINTS)
LIMIT_APPROACH = 4.0  # a servo target nears a joint limit at 1/LIMIT_APPROACH of the servo's bandwidth
# the servo targets stop this far inside a joint limit [rad]: a joint pressed against its limit by
# the controller (a carry into a wrist limit) rests within its servo's error of the target, which
# limit-cycled +/-2.4e-7 rad across the limit itself with the controller's position bound (TIAGo++,
# arm_left_6_joint); from 1e-6 inside, the controller's bound keeps one sign and the joint stays in
LIMIT_MARGIN = 1e-6


def scene_path(model: str = "dual_pa10") -> Path:
    """The simulation scene of a model: ``models/<model>/scene.xml``."""
    path = models_dir() / model / "scene.xml"
    if not path.is_file():
        raise ModelError(f"no simulation scene for robot model {model!r}: {path} does not exist "
                         "(regenerate with `python -m qpctrl.description models`)")
    return path


@dataclass
class LoadedScene:
    """A compiled slave scene: the model, its arm joints (2n,) and nominal grasp (2n,) [rad]."""

    model: mujoco.MjModel
    joint_names: tuple[str, ...]
    nominal_q: np.ndarray
    tool_bodies: tuple[str, ...] = ()  # the drive compensates these tools' weight (spec scenes)


def _load_scene(model: str | Path | DualArm) -> LoadedScene:
    """The scene ``model`` names (see :class:`MujocoSlave`)."""
    from ..robot import DualArm, load_robot

    if isinstance(model, DualArm):
        folder = models_dir() / model.name
        if model.capabilities.generated_model and (folder / "scene.xml").is_file():
            return _xml_scene(folder / "scene.xml")
        return _spec_scene(model)
    path = Path(model)
    if path.suffix == ".xml":
        return _xml_scene(path)
    if path.suffix == ".toml":
        return _spec_scene(load_robot(path))
    name = str(model)
    if (models_dir() / name / "scene.xml").is_file():
        return _xml_scene(scene_path(name))
    if (models_dir() / name / f"{name}.toml").is_file():
        return _spec_scene(load_robot(name))
    return _xml_scene(scene_path(name))  # raises: no such scene


def _xml_scene(path: Path) -> LoadedScene:
    """A scene file with the PA10 naming (the generated ``models/dual_pa10/scene.xml``)."""
    try:
        m = mujoco.MjModel.from_xml_path(str(path))
    except ValueError as err:
        raise ModelError(f"cannot load simulation scene {str(path)!r}: {err}") from err
    return LoadedScene(m, JOINT_NAMES, np.array(DUAL_SCENE.nominal_q))


def _spec_scene(robot: DualArm) -> LoadedScene:
    from .from_spec import build_scene

    b = build_scene(robot)
    return LoadedScene(b.model, b.joint_names, b.nominal_q, b.tool_bodies)


@runtime_checkable
class Slave(Protocol):
    """What the controller needs from the slave robot; a real robot driver implements the same.

    ``read`` returns the measured joint angles (2n,) [rad] (arm 1 first) and the raw wrist
    sensor wrenches (2, 6) ``[f; n]`` in each sensor's axes [N, N m]; ``command`` sets the joint
    rates (2n,) [rad/s] that the servos follow until the next command; ``step`` lets ``dt`` [s]
    of real (or simulated) time pass; ``time`` is the slave's clock [s].
    """

    @property
    def time(self) -> float: ...

    def read(self) -> tuple[np.ndarray, np.ndarray]: ...

    def command(self, qdot: np.ndarray) -> None: ...

    def step(self, dt: float) -> None: ...


class MujocoSlave:
    """The dual-arm slave simulated in MuJoCo, holding the robot's object.

    The PA10 pair runs its generated scene (``models/dual_pa10/scene.xml``); every other robot
    a scene built from its own model file by :func:`qpctrl.sim.from_spec.build_scene` (the same
    servos, sensors, pads and object, see there).

    Args:
        q0: (2n,) initial joint angles [rad]; default the nominal grasp configuration, in which
            the pads touch the plates with zero force.
        model: a robot model name (its folder under models/ holds ``scene.xml``, or a spec
            ``<name>.toml``), a path to a scene ``.xml`` or a spec ``.toml``, or a
            :class:`~qpctrl.robot.DualArm` (from :func:`qpctrl.load_robot`).
        timestep: physics step [s]; default the scene's (1 ms).
        object_mass: override the object's mass [kg] (scales core and plates together).
    """

    def __init__(self, q0: object | None = None, model: str | Path | DualArm = "dual_pa10",
                 timestep: float | None = None, object_mass: float | None = None) -> None:
        self.scene = _load_scene(model)
        self.model = self.scene.model
        m = self.model
        if timestep is not None:
            if not timestep > 0.0:
                raise InvalidInput(f"timestep must be > 0 [s], got {timestep!r}")
            m.opt.timestep = float(timestep)
        obj = m.body("object").id
        if object_mass is not None:
            if not object_mass > 0.0:
                raise InvalidInput(f"object_mass must be > 0 [kg], got {object_mass!r}")
            scale = object_mass / m.body_mass[obj]
            m.body_mass[obj] *= scale
            m.body_inertia[obj] *= scale
        self.data = mujoco.MjData(m)
        names = self.scene.joint_names
        self._joint_names = names
        self._qadr = np.array([m.jnt_qposadr[m.joint(n).id] for n in names])
        self._vadr = np.array([m.jnt_dofadr[m.joint(n).id] for n in names])
        # ctrl index of every servo input, through actuator_ctrladr (nu need not equal the
        # number of actuators in MuJoCo 4).
        self._pos_ctrl = np.array([m.actuator_ctrladr[m.actuator(n + "_pos").id] for n in names])
        self._vel_ctrl = np.array([m.actuator_ctrladr[m.actuator(n + "_vel").id] for n in names])
        self._sensor = []
        for p in PREFIXES:
            f, t = m.sensor(p + "ft_force"), m.sensor(p + "ft_torque")
            self._sensor.append((int(m.sensor_adr[f.id]), int(m.sensor_adr[t.id])))
        self._obj_pos = int(m.sensor_adr[m.sensor("object_pos").id])
        self._obj_quat = int(m.sensor_adr[m.sensor("object_quat").id])
        self._fixture = m.equality("fixture").id
        self._obj_free = m.jnt_qposadr[m.joint("object_free").id]
        self.object_mass = float(m.body_subtreemass[obj])
        self._pads = tuple(m.geom(p + "pad").id for p in PREFIXES)
        self._plates = tuple(m.geom("object_plate_" + p.rstrip("_")).id for p in PREFIXES)
        self._tools = tuple(m.body(n).id for n in self.scene.tool_bodies)
        # servo targets stay inside the joint limits (see _limit_target)
        jids = [m.joint(n).id for n in names]
        limited = np.array([bool(m.jnt_limited[j]) for j in jids])
        rng = np.array([m.jnt_range[j] for j in jids], dtype=float).reshape(len(jids), 2)
        self._lower = np.where(limited, rng[:, 0], -np.inf)
        self._upper = np.where(limited, rng[:, 1], np.inf)
        margin = np.where(rng[:, 1] - rng[:, 0] > 4.0 * LIMIT_MARGIN, LIMIT_MARGIN, 0.0)
        self._lower_d, self._upper_d = self._lower + margin, self._upper - margin  # (see LIMIT_MARGIN)
        kp = m.actuator_gainprm[[m.actuator(n + "_pos").id for n in names], 0]
        kv = m.actuator_gainprm[[m.actuator(n + "_vel").id for n in names], 0]
        # each servo's bandwidth (2 kp / kv = omega for a critically damped servo, less when
        # overdamped) [rad/s]; a target approaching a limit slows at a quarter of it
        self._approach = np.where(kv > 0, 2.0 * kp / np.maximum(kv, 1e-12), 0.0) / LIMIT_APPROACH
        # the servos' integral action (spec scenes: <joint>_int, force = ki * ctrl)
        self._int_ctrl: np.ndarray | None = None
        if all(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, n + "_int") >= 0 for n in names):
            ids = [m.actuator(n + "_int").id for n in names]
            self._int_ctrl = np.array([m.actuator_ctrladr[i] for i in ids])
            self._ki = m.actuator_gainprm[ids, 0].copy()
            frc = np.array([m.jnt_actfrcrange[j, 1] if m.jnt_actfrclimited[j] else np.inf for j in jids])
            # anti-windup: the integral alone never asks for more than the joint's torque limit
            self._int_max = np.where(self._ki > 0, frc / np.maximum(self._ki, 1e-300), 0.0)
        self._jac = np.zeros((3, m.nv))
        self.reset(q0)

    # ------------------------------------------------------------------------------------------

    @property
    def timestep(self) -> float:
        """Physics step [s]."""
        return float(self.model.opt.timestep)

    @property
    def time(self) -> float:
        """Simulated time since :meth:`reset` [s]."""
        return float(self.data.time)

    @property
    def joint_names(self) -> tuple[str, ...]:
        """The arms' joints (2n,), arm 1 first, in the order of ``q`` and ``qdot``."""
        return self._joint_names

    @property
    def fixture_active(self) -> bool:
        """True while the object is still held by its fixture (before :meth:`release`)."""
        return bool(self.data.eq_active[self._fixture])

    def reset(self, q0: object | None = None) -> None:
        """Back to ``q0`` (default nominal) at rest, object on its fixture, servos holding q0."""
        q = self.scene.nominal_q.copy() if q0 is None else as_finite_array(q0, (len(self._qadr),), "q0")
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.qpos[self._qadr] = q
        d.eq_active[self._fixture] = 1
        self._q_d = np.clip(q, self._lower, self._upper)
        self._qdot_d = np.zeros(len(self._qadr))
        self._err_int = np.zeros(len(self._qadr))  # the servos' integrated error [rad s]
        if self._int_ctrl is not None:
            d.ctrl[self._int_ctrl] = 0.0
        # Controls before the first mj_forward, or the first sensor reading is garbage.
        d.ctrl[self._pos_ctrl] = self._q_d
        d.ctrl[self._vel_ctrl] = 0.0
        mujoco.mj_forward(m, d)

    def release(self) -> None:
        """Remove the object's fixture: from now on only the grip holds it."""
        self.data.eq_active[self._fixture] = 0

    # ------------------------------------------------------------------------------------------
    # the Slave interface

    def read(self) -> tuple[np.ndarray, np.ndarray]:
        """Measured joint angles (2n,) [rad] and raw wrist wrenches (2, 6) in sensor axes."""
        d = self.data
        w = np.empty((2, 6))
        for a, (fa, ta) in enumerate(self._sensor):
            w[a, :3] = d.sensordata[fa:fa + 3]
            w[a, 3:] = d.sensordata[ta:ta + 3]
        return d.qpos[self._qadr].copy(), w

    def command(self, qdot: object) -> None:
        """Joint rates (2n,) [rad/s] for the servos to follow from now on."""
        self._qdot_d = as_finite_array(qdot, (len(self._qadr),), "qdot").copy()

    def step(self, dt: float) -> None:
        """Simulate ``dt`` [s] (rounded to whole physics steps, at least one)."""
        m, d = self.model, self.data
        h = m.opt.timestep
        n = max(1, int(round(dt / h)))
        pos, vel = self._pos_ctrl, self._vel_ctrl
        for _ in range(n):
            rate = self._limit_target(h)
            d.ctrl[vel] = rate
            d.ctrl[pos] = self._q_d
            if self._int_ctrl is not None:
                self._err_int = np.clip(self._err_int + (self._q_d - d.qpos[self._qadr]) * h,
                                        -self._int_max, self._int_max)
                d.ctrl[self._int_ctrl] = self._err_int
            if self._tools:
                self._tool_gravity()
            mujoco.mj_step(m, d)
        # Sensors of the state reached (mj_step evaluates them before integrating).
        mujoco.mj_forward(m, d)

    def _limit_target(self, h: float) -> np.ndarray:
        """Advance the servo targets by one physics step ``h`` [s]; returns their rates (2n,) [rad/s].

        The targets integrate the commanded rates but never leave the joint limits, and a target
        nearing a limit slows down, ``|qdot_d| <= lambda (limit - LIMIT_MARGIN - q_d)``, with
        ``lambda`` a quarter of the servo's bandwidth: it reaches the limit exponentially, never
        stepping from a rate to rest there. A servo with velocity feedforward overshoots a target
        that stops abruptly by about ``v / (e omega)`` (0.9 mrad at 0.15 rad/s and 60 rad/s, which a
        self-motion stopped by the controller exactly at a limit showed); following this approach it
        does not (a critically damped servo's overshoot is below 1e-9 rad up to 1.5 rad/s). A
        commanded rate out of a limit is followed at once.
        """
        with np.errstate(invalid="ignore"):  # 0 * inf of a servo without velocity gain
            rate = np.minimum(self._qdot_d, self._approach * (self._upper_d - self._q_d))
            rate = np.maximum(rate, self._approach * (self._lower_d - self._q_d))
        rate = np.where(np.isfinite(rate), rate, self._qdot_d)  # unlimited joints
        self._q_d = np.clip(self._q_d + rate * h, self._lower, self._upper)
        return rate

    def _tool_gravity(self) -> None:
        """The drive's compensation of each tool's weight, as joint torques (spec scenes).

        A real arm's drive knows its end-effector load and adds ``-J_c^T m g`` (``J_c`` the
        translational Jacobian of the tool's centre of mass) to its joint torques; the wrist
        sensor between arm and tool still feels the tool's full weight. (The gravcomp of the
        tool's bodies would instead lift the tool itself, and the sensor would feel nothing.)
        Uses the centre of mass of the last :func:`mujoco.mj_step` (1 physics step old).
        """
        m, d = self.model, self.data
        d.qfrc_applied[:] = 0.0
        for b in self._tools:
            mujoco.mj_jac(m, d, self._jac, None, d.subtree_com[b], b)
            d.qfrc_applied -= m.body_subtreemass[b] * (self._jac.T @ m.opt.gravity)

    # ------------------------------------------------------------------------------------------
    # ground truth, for logs and tests (a real robot has no such thing)

    def qdot(self) -> np.ndarray:
        """Measured joint rates (2n,) [rad/s]."""
        return self.data.qvel[self._vadr].copy()

    def object_pose(self) -> np.ndarray:
        """world_T_object of the simulated object (4, 4) [m]."""
        d = self.data
        T = np.eye(4)
        mat = np.empty(9)
        mujoco.mju_quat2Mat(mat, d.sensordata[self._obj_quat:self._obj_quat + 4])
        T[:3, :3] = mat.reshape(3, 3)
        T[:3, 3] = d.sensordata[self._obj_pos:self._obj_pos + 3]
        return T

    def contact_wrenches(self, points: np.ndarray) -> np.ndarray:
        """The wrench each hand's pad applies to the object, from the simulator's contacts, (2, 6).

        The ground truth behind the wrist sensors: every active contact between arm a's pad and
        its plate, summed in world axes, forces [N] and moments about ``points[a]`` [N m]; the
        same convention as :func:`qpctrl.cooperative.tip_wrenches_from_sensors`.

        Args:
            points: (2, 3) the point of each hand about which moments are taken (the stick
                tips), world [m].
        """
        m, d = self.model, self.data
        out = np.zeros((2, 6))
        f6 = np.empty(6)
        for k in range(d.ncon):
            c = d.contact[k]
            for a in range(2):
                if {int(c.geom1), int(c.geom2)} != {self._pads[a], self._plates[a]}:
                    continue
                mujoco.mj_contactForce(m, d, k, f6)
                frame = c.frame.reshape(3, 3)  # rows: normal, tangent 1, tangent 2
                f = frame.T @ f6[:3]
                n = frame.T @ f6[3:]
                # mj_contactForce is the force of geom1 on geom2; turn it into the pad's on the plate
                sign = 1.0 if int(c.geom1) == self._pads[a] else -1.0
                f, n = sign * f, sign * n
                out[a, :3] += f
                # r x f by hand (np.cross costs ~10x a contact's other work here), the same
                # products and differences as np.cross, so the same bits
                r0, r1, r2 = (c.pos - points[a]).tolist()
                f0, f1, f2 = f.tolist()
                n0, n1, n2 = n.tolist()
                o = out[a]
                o[3] += n0 + (r1 * f2 - r2 * f1)
                o[4] += n1 + (r2 * f0 - r0 * f2)
                o[5] += n2 + (r0 * f1 - r1 * f0)
        return out

    def servo_target(self) -> np.ndarray:
        """The servos' integrated target angles q_d (2n,) [rad]."""
        return self._q_d.copy()
