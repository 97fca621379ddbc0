"""The simulated slave's settings and repairs (qpctrl.sim.from_spec, qpctrl.sim.slave).

A spec's ``[sim]`` table (validated, applied to the built scene), the repair of bad inertias on
links fixed to their parent (TIAGo++'s URDF has 11), and the servo targets kept inside the joint
limits so that servo lag cannot carry a joint past a limit.
"""

from __future__ import annotations

import logging
import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest

import qpctrl
from qpctrl.errors import ModelError
from qpctrl.sim import MujocoSlave
from qpctrl.sim.from_spec import SPEC_SIM, _repair_inertias, build_scene, sim_parameters
from qpctrl.spec import load_spec, package_roots

HAVE_ERD = any((root / "example-robot-data").is_dir() for root in package_roots())
needs_erd = pytest.mark.skipif(not HAVE_ERD, reason="needs the robots extra (example-robot-data)")


# ------------------------------------------------------------------------------------------------
# [sim]

def _spec_with_sim(tmp_path, table: str):  # noqa: ANN202
    """The shipped PA10 pair's spec (a URDF of this repository) with a [sim] table."""
    from qpctrl._paths import models_dir

    src = (models_dir() / "dual_pa10" / "dual_pa10.toml").read_text()
    urdf = (models_dir() / "dual_pa10" / "dual_pa10.urdf").as_posix()
    src = src.replace('model = "dual_pa10.urdf"', f'model = "{urdf}"')
    path = tmp_path / "robot.toml"
    path.write_text(src + "\n[sim]\n" + table + "\n")
    return path


@pytest.mark.parametrize(("table", "match"), [
    ("omega = -1.0", r"'sim.omega'.*number > 0"),
    ("stiffness = 3.0", r"'sim.stiffness'.*unknown key; accepted keys: armature, condim"),
    ("joint_friction = \"yes\"", r"'sim.joint_friction'.*\"urdf\".*or a number >= 0"),
    ("condim = 2", r"'sim.condim'.*1, 3, 4 or 6"),
    ("solimp = [0.9, 1.2, 0.001]", r"'sim.solimp'.*in \(0, 1\)"),
    ("friction = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]", r"'sim.friction'.*1 to 5 numbers"),
    ("noslip_iterations = 2.5", r"'sim.noslip_iterations'.*integer >= 0"),
])
def test_a_bad_sim_table_names_the_key_and_what_it_accepts(tmp_path, table, match) -> None:
    with pytest.raises(ModelError, match=match):
        load_spec(_spec_with_sim(tmp_path, table))


def test_the_sim_table_sets_the_scene(tmp_path) -> None:
    spec = load_spec(_spec_with_sim(tmp_path, "omega = 30.0\nfriction = [0.8]\njoint_damping = 0.5"))
    sim = sim_parameters(spec)
    assert sim.omega == 30.0 and sim.joint_damping == 0.5
    assert sim.friction == (0.8,) + SPEC_SIM.friction[1:]  # the rest of the 5-vector: default
    assert sim_parameters(load_spec(_spec_with_sim(tmp_path, ""))) == SPEC_SIM


@needs_erd
def test_sim_settings_reach_the_built_scene(tmp_path) -> None:
    """TIAGo++: by default its URDF's joint friction and damping (1 N m, 1 N m s/rad) are left
    out of the plant; ``"urdf"`` puts them back; omega scales the servo gains as omega^2."""
    from qpctrl._paths import models_dir

    src = _without_sim((models_dir() / "tiago_dual" / "tiago_dual.toml").read_text())
    plain, urdf_path = tmp_path / "plain.toml", tmp_path / "tiago.toml"
    plain.write_text(src)
    urdf_path.write_text(src + '\n[sim]\nomega = 30.0\njoint_friction = "urdf"\njoint_damping = "urdf"\n')
    default = build_scene(qpctrl.load_robot(plain))
    urdf = build_scene(qpctrl.load_robot(urdf_path))
    dofs = [default.model.jnt_dofadr[default.model.joint(n).id] for n in default.joint_names]
    np.testing.assert_array_equal(default.model.dof_frictionloss[dofs], 0.0)
    np.testing.assert_array_equal(default.model.dof_damping[dofs], 0.0)
    np.testing.assert_array_equal(urdf.model.dof_frictionloss[dofs], 1.0)  # the URDF's values
    np.testing.assert_array_equal(urdf.model.dof_damping[dofs], 1.0)
    np.testing.assert_allclose(urdf.kp, default.kp / 16.0, rtol=1e-9)  # omega 30 against 120


def _without_sim(text: str) -> str:
    """A spec's text without its [sim] table (the last table of the shipped specs)."""
    return text.split("\n[sim]")[0] + "\n"


# ------------------------------------------------------------------------------------------------
# inertias

URDF = """<robot name="r">
  <link name="base"><inertial><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial></link>
  <link name="antenna"><inertial><origin xyz="0.1 0 0"/><mass value="1e-6"/>
    <inertia ixx="1e-8" ixy="5e-8" ixz="0" iyy="1e-8" iyz="0" izz="1e-8"/></inertial></link>
  <link name="arm"><inertial><mass value="2"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial></link>
  <link name="sensor"><inertial><mass value="0.1"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial></link>
  <link name="good"><inertial><mass value="1"/>
    <inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/>
    </inertial></link>
  <joint name="a" type="fixed"><parent link="base"/><child link="antenna"/></joint>
  <joint name="j1" type="revolute"><parent link="base"/><child link="arm"/><axis xyz="0 0 1"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
  <joint name="s" type="fixed"><parent link="arm"/><child link="sensor"/></joint>
  <joint name="g" type="fixed"><parent link="arm"/><child link="good"/></joint>
</robot>"""


def test_bad_inertias_of_fixed_links_are_repaired_and_logged(caplog) -> None:
    root = ET.fromstring(URDF)
    with caplog.at_level(logging.INFO, logger="qpctrl"):
        repaired = _repair_inertias("r", root)
    assert [r.split()[0] for r in repaired] == ["base", "antenna", "sensor"]
    assert "repaired 3 fixed links' inertias" in caplog.text and "antenna" in caplog.text
    links = {lk.get("name"): lk for lk in root.findall("link")}
    assert links["base"].find("inertial") is None  # no mass: a massless body
    for name, mass in (("antenna", 1e-6), ("sensor", 0.1)):
        inertial = links[name].find("inertial")
        assert float(inertial.find("mass").get("value")) == mass  # the mass is kept
        i = inertial.find("inertia")
        r = (3 * mass / (4 * math.pi * 1000.0)) ** (1 / 3)  # a solid sphere at water's density
        assert float(i.get("ixx")) == pytest.approx(0.4 * mass * r * r) == float(i.get("izz"))
        assert float(i.get("ixy")) == 0.0
    assert links["antenna"].find("inertial/origin").get("xyz") == "0.1 0 0"  # centre of mass kept
    # the link behind the revolute joint is the arm's dynamics: left alone; a good one too
    assert float(links["arm"].find("inertial/inertia").get("ixx")) == 0.0
    assert float(links["good"].find("inertial/inertia").get("ixx")) == 0.1


@needs_erd
def test_tiago_builds_despite_its_urdfs_inertias(caplog) -> None:
    """TIAGo++'s URDF: MuJoCo refuses base_antenna_left_link as it comes ("inertia must have
    positive eigenvalues"); the scene builds, with one note naming the 11 links repaired."""
    with caplog.at_level(logging.INFO, logger="qpctrl"):
        slave = MujocoSlave(model="tiago_dual")
    assert "repaired 11 fixed links' inertias" in caplog.text
    assert "base_antenna_left_link" in caplog.text
    robot = qpctrl.load_robot("tiago_dual")
    m = slave.model
    for p in ("r_", "l_"):  # the tool's mass (beyond the sensor) is unchanged by the repair
        assert m.body_subtreemass[m.body(p + "qpctrl_ft").id] == pytest.approx(robot.tool_mass, abs=1e-9)


# ------------------------------------------------------------------------------------------------
# servo targets inside the limits

def _drive_into_limit(slave: MujocoSlave, joint: int, rate: float, seconds: float) -> tuple[float, float]:
    """From 10 mrad below joint ``joint``'s upper limit, command ``rate`` into it; the worst
    measured excess over the limit [rad] and the worst servo target's excess."""
    q0 = slave.scene.nominal_q.copy()
    upper = slave.model.jnt_range[slave.model.joint(slave.joint_names[joint]).id, 1]
    q0[joint] = upper - 0.01
    slave.reset(q0)
    qdot = np.zeros(len(q0))
    qdot[joint] = rate
    slave.command(qdot)
    worst, worst_target = -np.inf, -np.inf
    for _ in range(int(seconds / 0.001)):
        slave.step(0.001)
        worst = max(worst, slave.read()[0][joint] - upper)
        worst_target = max(worst_target, slave.servo_target()[joint] - upper)
    return worst, worst_target


def test_servo_lag_does_not_carry_a_joint_past_its_limit() -> None:
    """PA10 pair, W1 of arm 1 driven into its upper limit at 0.5 rad/s: the joint stops at the
    limit (the target nears it exponentially), where a target clipped at the limit alone lets the
    servo overshoot it (by about v / (e omega)); a rate out of the limit is followed at once."""
    slave = MujocoSlave()
    worst, worst_target = _drive_into_limit(slave, 5, 0.5, 0.3)
    assert worst_target <= 0.0 and worst <= 1e-6, (worst, worst_target)
    assert worst > -2e-4  # it did reach the limit
    clip_only = MujocoSlave()
    clip_only._approach[:] = np.inf  # the target clipped at the limit, no approach
    over, target_over = _drive_into_limit(clip_only, 5, 0.5, 0.3)
    assert target_over <= 0.0 and over > 5e-4, over  # the overshoot the approach removes
    qdot = np.zeros(14)
    qdot[5] = -0.2
    slave.command(qdot)
    q_before = slave.read()[0][5]
    slave.step(0.05)
    assert slave.read()[0][5] < q_before - 0.005  # out of the limit without delay


# ------------------------------------------------------------------------------------------------
# the hands stay still: servo tracking of a self-motion

def _open_loop_flange_error(robot: qpctrl.DualArm, slave: MujocoSlave, seconds: float = 3.0) -> float:
    """Joint 3's self-motion (0.15 rad/s peak, the kinematic model's rates, the hands held by
    construction) played open loop into the simulator: the worst flange orientation error of the
    simulated arm against the kinematic model at the same time [rad]."""
    import pinocchio as pin

    n = robot.arm_dof
    q = robot.nominal_q.copy()
    slave.reset(q)
    worst = 0.0
    for k in range(int(seconds / 0.01)):
        rate = 0.15 * math.sin(math.pi * k * 0.01 / seconds)
        N = robot.null_vectors(q)
        qdot = np.concatenate([rate * N[a] / N[a][2] for a in range(2)])
        slave.command(qdot)
        slave.step(0.01)
        q = q + qdot * 0.01
        sim, kin = robot.flange_poses(slave.read()[0]), robot.flange_poses(q)
        worst = max(worst, *(float(np.linalg.norm(pin.log3(sim[a, :3, :3] @ kin[a, :3, :3].T)))
                             for a in range(2)))
        assert robot.within_limits(q)
    assert n == 7
    return worst


@needs_erd
def test_tiagos_servos_hold_the_hands_in_a_self_motion(tmp_path) -> None:
    """The root cause of TIAGo++'s 3-5 mrad hand turn in Sec. V: its URDF's joint friction (1 N m
    per joint) against servo stiffnesses of 314-412 N m/rad on the wrist. Left out of the plant (the
    default), the simulated flanges follow the kinematic model's to < 0.1 mrad; with the URDF's
    friction and damping (``[sim] joint_friction = "urdf"``) they turn by more than 3 mrad."""
    from qpctrl._paths import models_dir

    src = _without_sim((models_dir() / "tiago_dual" / "tiago_dual.toml").read_text())
    plain, urdf_path = tmp_path / "plain.toml", tmp_path / "tiago.toml"
    # the softer servos of the measurement (60 rad/s; 120 is the default): friction / kp is the error
    plain.write_text(src + "\n[sim]\nomega = 60.0\n")
    urdf_path.write_text(src + '\n[sim]\nomega = 60.0\njoint_friction = "urdf"\njoint_damping = "urdf"\n')
    robot, urdf = qpctrl.load_robot(plain), qpctrl.load_robot(urdf_path)
    error, error_urdf = (_open_loop_flange_error(r, MujocoSlave(model=r)) for r in (robot, urdf))
    assert error < 1e-4 and error_urdf > 2e-3, (error, error_urdf)


@needs_erd
@pytest.mark.parametrize("integral", [0.0, 0.1])
def test_a_spec_scenes_servo_stops_at_the_limit_too(tmp_path, integral) -> None:
    """The Panda pair's scene built from its spec (its gains from the inertia, and with the
    optional integral action): panda_joint6 of arm 1 driven into its upper limit at 0.5 rad/s
    stops at the limit and stays there without creeping over."""
    from qpctrl._paths import models_dir

    path = tmp_path / "panda.toml"
    path.write_text((models_dir() / "dual_panda" / "dual_panda.toml").read_text()
                    + f"\n[sim]\nintegral = {integral}\n")
    slave = MujocoSlave(model=qpctrl.load_robot(path))
    assert (slave._int_ctrl is not None) == (integral > 0)
    worst, worst_target = _drive_into_limit(slave, 5, 0.5, 0.6)
    assert worst_target <= 0.0 and worst <= 1e-6, (worst, worst_target)
    assert worst > -2e-4
