"""The simulated slave built from a robot's own model (qpctrl.sim.from_spec), for every shipped robot.

The model's (Pinocchio's) forward kinematics against the simulator's, the wrist sensors against
gravity, the tool's weight compensation, and the grasp holding the object at the internal force.
The Panda, Baxter, the Pandas on rails and TIAGo++ come from the ``robots`` extra
(example-robot-data); without it they skip.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

import qpctrl
from qpctrl.cooperative import (
    cooperative_kinematics,
    internal_wrench_in_object,
    nominal_grasp,
    tip_wrenches_from_sensors,
)
from qpctrl.errors import ModelError
from qpctrl.sim import MujocoSlave
from qpctrl.sim.from_spec import build_scene, scene_urdf
from qpctrl.spec import package_roots

HAVE_ERD = any((root / "example-robot-data").is_dir() for root in package_roots())
needs_erd = pytest.mark.skipif(not HAVE_ERD, reason="needs the robots extra (example-robot-data)")
SPEC_ROBOTS = [pytest.param("dual_panda", marks=needs_erd), pytest.param("baxter", marks=needs_erd),
               pytest.param("dual_panda_rail", marks=needs_erd), pytest.param("tiago_dual", marks=needs_erd)]
G = 9.81


@pytest.fixture(scope="module", params=SPEC_ROBOTS)
def robot_and_slave(request) -> tuple[qpctrl.DualArm, MujocoSlave]:
    robot = qpctrl.load_robot(request.param)
    return robot, MujocoSlave(model=robot)


def _site_pose(m: mujoco.MjModel, d: mujoco.MjData, name: str) -> np.ndarray:
    T = np.eye(4)
    s = m.site(name).id
    T[:3, :3] = d.site_xmat[s].reshape(3, 3)
    T[:3, 3] = d.site_xpos[s]
    return T


def test_forward_kinematics_match_the_model_on_random_configurations(robot_and_slave) -> None:
    """flange, hand and sensor frames: Pinocchio's (the controller's) = MuJoCo's to 1e-9."""
    robot, slave = robot_and_slave
    m = slave.model
    d = mujoco.MjData(m)
    qadr = [m.jnt_qposadr[m.joint(n).id] for n in slave.joint_names]
    assert slave.joint_names == robot.joint_names
    rng = np.random.default_rng(7)
    worst = 0.0
    for _ in range(50):
        q = rng.uniform(robot.lower, robot.upper)
        d.qpos[qadr] = q
        mujoco.mj_kinematics(m, d)
        for frame in ("flange", "hand", "ft_frame"):
            poses = robot.frame_poses(q, frame)
            for a, p in enumerate(("r_", "l_")):
                worst = max(worst, float(np.abs(_site_pose(m, d, p + frame) - poses[a]).max()))
    assert worst < 1e-9, worst


def test_joint_limits_and_servos_follow_the_model(robot_and_slave) -> None:
    robot, slave = robot_and_slave
    m = slave.model
    ranges = np.array([m.jnt_range[m.joint(n).id] for n in slave.joint_names])
    np.testing.assert_allclose(ranges[:, 0], robot.lower, atol=1e-12)
    np.testing.assert_allclose(ranges[:, 1], robot.upper, atol=1e-12)
    assert all(m.actuator(n + "_pos").id >= 0 and m.actuator(n + "_vel").id >= 0
               for n in slave.joint_names)


def test_sensors_feel_the_tool_weight_and_the_grasp_starts_without_force(robot_and_slave) -> None:
    """At rest on the nominal grasp: each sensor reports the arm holding its tool up (sensor_sign
    +1, the PA10 scene's convention), and the compensated tip wrench is ~0 (pads just touching)."""
    robot, slave = robot_and_slave
    slave.reset()
    slave.step(0.5)
    q, w = slave.read()
    np.testing.assert_allclose(q, robot.nominal_q, atol=1e-6)  # the drives hold the grasp
    kin = robot.kinematics(q)
    for a in range(2):
        f_world = kin.world_T_ft[a, :3, :3] @ w[a, :3]
        np.testing.assert_allclose(f_world, [0.0, 0.0, robot.tool_mass * G], atol=0.02)
    ck = cooperative_kinematics(kin, nominal_grasp(robot))
    tips = tip_wrenches_from_sensors(w, kin.world_T_ft, ck.world_T_tip[:, :3, 3], robot.tool_mass,
                                     robot.tool_com)
    np.testing.assert_allclose(tips[:, :3], 0.0, atol=0.05)
    # the moment left is the tool's off-axis centre of mass (the compensation's model is on-axis)
    assert np.abs(tips[:, 3:]).max() <= robot.tool_mass * G * robot.tool_com_offaxis + 0.02
    assert robot.tool_mass > 0.1  # a real hand, read from the URDF


def test_tool_mass_is_the_simulated_subtree_beyond_the_sensor(robot_and_slave) -> None:
    robot, slave = robot_and_slave
    m = slave.model
    for p in ("r_", "l_"):
        assert m.body_subtreemass[m.body(p + "qpctrl_ft").id] == pytest.approx(robot.tool_mass, abs=1e-9)


def test_object_on_its_fixture_at_the_robots_pose(robot_and_slave) -> None:
    robot, slave = robot_and_slave
    slave.reset()
    assert slave.fixture_active
    np.testing.assert_allclose(slave.object_pose(), robot.world_T_object, atol=1e-12)
    assert slave.object_mass == pytest.approx(robot.object_mass)
    slave.step(0.3)
    assert np.abs(slave.object_pose() - robot.world_T_object).max() < 1e-3  # the fixture holds it


HOLD_TASK = """
[task]
name = "hold"
[robot]
model = "{model}"
[control]
relative_mode = ["force", "position", "position", "position", "position", "position"]
internal_force = {setpoint}
[grasp]
squeeze_time = 1.0
settle_time = 0.5
after_release = 0.5
[link]
delay = 0.0
[[timeline]]
phase = "hold"
duration = 1.5
"""


def test_the_grasp_holds_the_object_at_the_internal_force(robot_and_slave, tmp_path) -> None:
    """The stations' force loop on this slave: squeeze to the setpoint, release the fixture,
    hold: the internal force (sensors and simulator contacts) stays at the setpoint and the
    object stays in the hands."""
    from qpctrl.io import load_task
    from qpctrl.teleop.devices.timeline import TimelineMaster
    from qpctrl.teleop.redundancy_experiment import teleop_config
    from qpctrl.teleop.session import TeleopSession

    robot, _ = robot_and_slave
    path = tmp_path / "hold.toml"
    path.write_text(HOLD_TASK.format(model=robot.name, setpoint=20.0))
    task = load_task(path)
    assert task.object_mass == robot.object_mass  # the spec's, as the file gives none
    cfg = teleop_config(task)
    session = TeleopSession(robot, TimelineMaster(task, cfg.K_a), cfg, task.initial_q)
    for _ in range(int(round(task.duration / cfg.dt))):
        session.step()
    L = session.slave_station.arrays()
    t = np.array(L["t"])
    after = t >= task.grasp_duration  # from 0.5 s after the release (the load transfer) to the end
    h_r = np.array(L["h_r"])[after, 0]
    true = np.array(L["h_r_true"])[after, 0]
    assert np.abs(h_r - 20.0).max() < 1.0, (h_r.min(), h_r.max())
    assert np.abs(true - 20.0).max() < 1.0, (true.min(), true.max())
    assert not session.slave.fixture_active
    obj = np.array(L["object_slave"])
    drop = np.linalg.norm(obj[after][:, :3, 3] - obj[after][0, :3, 3], axis=1)
    assert drop.max() < 1e-3  # no slip out of the hands
    # the sensors and the contacts agree on the squeeze
    q, w = session.slave.read()
    kin = robot.kinematics(q)
    ck = cooperative_kinematics(kin, session.slave_station.grasp)
    tips = tip_wrenches_from_sensors(w, kin.world_T_ft, ck.world_T_tip[:, :3, 3], robot.tool_mass,
                                     robot.tool_com)
    true_tips = session.slave.contact_wrenches(ck.world_T_tip[:, :3, 3])
    R = ck.world_T_object[:3, :3]
    assert internal_wrench_in_object(tips, R)[0] == pytest.approx(
        internal_wrench_in_object(true_tips, R)[0], abs=0.5)


@needs_erd
def test_scene_urdf_locks_joints_and_replaces_collada_meshes() -> None:
    """Baxter: fingers and head fixed at their lock values, no .dae left, the sensor split link."""
    robot = qpctrl.load_robot("baxter")
    text = scene_urdf(robot)
    assert ".dae" not in text.lower()
    assert 'name="r_qpctrl_ft"' in text and 'name="l_qpctrl_ft"' in text
    m = build_scene(robot).model
    movable = {m.joint(i).name for i in range(m.njnt)} - {"object_free"}
    assert movable == set(robot.joint_names)  # every other joint is locked (fixed)


def test_a_scene_needs_a_spec() -> None:
    robot = qpctrl.load_robot("models/dual_pa10/dual_pa10.urdf")  # no spec
    with pytest.raises(ModelError, match="no spec"):
        build_scene(robot)


def test_pa10_keeps_its_generated_scene() -> None:
    slave = MujocoSlave(model=qpctrl.load_robot("dual_pa10"))
    assert slave.model.nbody == MujocoSlave().model.nbody
    assert slave.joint_names[0] == "r_S1"
    assert MujocoSlave(model="dual_pa10").model.opt.timestep == pytest.approx(0.001)
