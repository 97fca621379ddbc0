"""The MuJoCo slave: sensor conventions, tool-weight compensation, squeeze steps, h_r / v_r signs."""

from __future__ import annotations

import numpy as np
import pytest

from qpctrl.cooperative import (
    cooperative_kinematics,
    internal_wrench_in_object,
    nominal_grasp,
    split_wrench,
    tip_wrenches_from_sensors,
)
from qpctrl.description import TOOL
from qpctrl.io import load_task
from qpctrl.sim import MujocoSlave, Slave
from qpctrl.teleop.redundancy_experiment import run_task

STEPS_TASK = """
[task]
name = "squeeze_steps"
[control]
dt = 0.01
relative_mode = ["force", "position", "position", "position", "position", "position"]
internal_force = 50.0
[grasp]
squeeze_time = 0.8
settle_time = 0.4
after_release = 0.4
[[timeline]]
phase = "hold"
duration = 0.6
[[timeline]]
phase = "hold"
duration = 1.5
internal_force = 30.0
[[timeline]]
phase = "hold"
duration = 1.5
internal_force = 50.0
"""


@pytest.fixture(scope="module")
def steps_run(tmp_path_factory):
    path = tmp_path_factory.mktemp("tasks") / "steps.toml"
    path.write_text(STEPS_TASK)
    task = load_task(path)
    return task, run_task(task).log


def _reading(robot, slave):
    q, w = slave.read()
    kin = robot.kinematics(q)
    ck = cooperative_kinematics(kin, nominal_grasp(robot))
    tips = tip_wrenches_from_sensors(w, kin.world_T_ft, ck.world_T_tip[:, :3, 3])
    return q, w, kin, ck, tips


def test_slave_is_a_slave_and_first_reading_is_sane(robot):
    slave = MujocoSlave()
    assert isinstance(slave, Slave)
    q, w = slave.read()
    np.testing.assert_allclose(q, robot.kinematics(q).q)
    assert np.all(np.isfinite(w)) and np.abs(w).max() < 20.0


def test_sensor_reports_the_arm_wrench_on_the_tool(robot):
    """MuJoCo's force sensor on the gripper body = the arm's force on the tool (sensor_sign +1)."""
    slave = MujocoSlave()
    slave.step(0.5)  # settle; the object sits on its fixture, the pads touch it without force
    q, w, kin, _, tips = _reading(robot, slave)
    for a in range(2):
        f_world = kin.world_T_ft[a, :3, :3] @ w[a, :3]
        np.testing.assert_allclose(f_world, [0, 0, TOOL.mass * 9.81], atol=0.05)  # holds it up
    np.testing.assert_allclose(tips, 0.0, atol=0.05)  # tool weight compensated exactly


def test_object_weight_and_squeeze_steps(steps_run):
    task, log = steps_run
    t, hr = log["t"], log["h_r"][:, 0]
    g = task.grasp_duration
    still = (t > g + 0.2) & (t < g + 0.6)
    mg = float(log["object_mass"]) * 9.81
    assert abs(log["h_a"][still, 2].mean() - mg) / mg < 0.02  # h_a = m g within 2 %
    np.testing.assert_allclose(log["h_a"][still, :2], 0.0, atol=0.1)
    # 50 -> 30 -> 50 N, each step tracked within 1 N after 1 s
    for t_end, target in ((g + 0.6, 50.0), (g + 2.1, 30.0), (g + 3.6, 50.0)):
        sel = (t > t_end - 0.3) & (t < t_end)
        assert np.abs(hr[sel] - target).max() < 1.0, (target, hr[sel].min(), hr[sel].max())
    # the object never slipped out: it stays within 3 mm of where it started
    drop = np.linalg.norm(log["object_slave"][:, :3, 3] - log["object_slave"][0, :3, 3], axis=1)
    assert drop.max() < 3e-3


def test_signs_of_h_r_and_v_r(robot):
    """Squeezing reads h_r,x > 0, and a positive v_r,x (arm 1 towards arm 2) squeezes."""
    slave = MujocoSlave()
    slave.step(0.2)
    forces = []
    for sign in (+1.0, -1.0):
        for _ in range(20):
            q, w, kin, ck, tips = _reading(robot, slave)
            R = ck.world_T_object[:3, :3]
            v_r = np.concatenate([R @ np.array([sign * 0.01, 0, 0]), np.zeros(3)])
            qdot = np.linalg.pinv(ck.J_c) @ np.concatenate([np.zeros(6), v_r])
            slave.command(qdot)
            slave.step(0.01)
        q, w, kin, ck, tips = _reading(robot, slave)
        forces.append(internal_wrench_in_object(tips, ck.world_T_object[:3, :3])[0])
        if sign > 0:  # arm 1 pushes along +x_a (world +y), arm 2 along -x_a
            _, h_r_world = split_wrench(tips[0], tips[1])
            assert tips[0][1] > 2.0 and tips[1][1] < -2.0 and h_r_world[1] > 2.0
    assert forces[0] > 5.0  # 2 mm of squeeze: clearly positive
    assert forces[1] < forces[0] - 5.0  # backing off releases it


def test_the_grip_holds_still_with_every_axis_force_controlled(tmp_path):
    """Issue 14: the held object does not turn in the hands. With all six internal components
    force-controlled and the object held for 6 s, the flanges (from the logged joint angles,
    with the model's kinematics) move less than 20 um and 20 urad after the first 2 s; the scene
    before the fix (MuJoCo's default no-slip tolerance) turned them at 0.2 mrad/s."""
    import pinocchio as pin

    from qpctrl.robot import load_robot

    text = STEPS_TASK.replace('relative_mode = ["force", "position", "position", "position", "position", '
                              '"position"]', 'relative_mode = "force"')
    text = text[:text.index("[[timeline]]")] + '[[timeline]]\nphase = "hold"\nduration = 6.0\n'
    path = tmp_path / "hold.toml"
    path.write_text(text)
    task = load_task(path)
    log = run_task(task).log
    t = log["t"]
    late = t >= task.grasp_duration + 2.0
    robot = load_robot("dual_pa10")
    F = np.array([robot.flange_poses(q) for q in log["q_slave"][late]])
    dp = np.linalg.norm(F[:, :, :3, 3] - F[0, :, :3, 3], axis=2).max()
    dr = max(np.linalg.norm(pin.log3(F[0, a, :3, :3].T @ G[a, :3, :3])) for G in F for a in range(2))
    assert dp < 2e-5 and dr < 2e-5, (dp, dr)  # (0.8 mrad before the fix)
    assert np.abs(log["h_r"][late] - log["h_r_des"][late])[:, 3:].max() < 0.01  # and 0 N m held
