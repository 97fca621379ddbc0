"""Every bad argument of the public API gets a clear error that is a QpctrlError and a ValueError."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import qpctrl
from qpctrl.cooperative import Grasp, nominal_grasp
from qpctrl.description import DUAL_SCENE

Q0 = np.array(DUAL_SCENE.nominal_q)
COOP, RED = qpctrl.Mode.COOPERATIVE, qpctrl.Mode.REDUNDANCY


def _raises(fn, match):
    with pytest.raises(qpctrl.QpctrlError, match=match) as err:
        fn()
    assert isinstance(err.value, ValueError), type(err.value).__mro__


@pytest.mark.parametrize(("arg", "match"), [
    (None, "model name .* or a path"),
    (3, "model name .* or a path"),
    ("", "model name .* or a path"),
    ("no_such_robot", "unknown robot model 'no_such_robot'; known models: dual_pa10"),
    ("/nonexistent/robot.urdf", "no such file"),
])
def test_load_robot(arg, match):
    _raises(lambda: qpctrl.load_robot(arg), match)


def test_load_robot_refuses_swapped_limits(tmp_path):
    text = (qpctrl._paths.models_dir() / "dual_pa10" / "dual_pa10.urdf").read_text()
    start = text.index('<joint name="r_S2"')
    limit = text.index("<limit", start)
    end = text.index("/>", limit)
    tag = text[limit:end]
    lower = tag.split('lower="')[1].split('"')[0]
    upper = tag.split('upper="')[1].split('"')[0]
    swapped = tag.replace(f'lower="{lower}"', "LOWER").replace(f'upper="{upper}"', f'upper="{lower}"')
    swapped = swapped.replace("LOWER", f'lower="{upper}"')
    path = tmp_path / "swapped.urdf"
    path.write_text(text[:limit] + swapped + text[end:])
    _raises(lambda: qpctrl.load_robot(path), "joint r_S2 has limits lower=.*upper=.*lower < upper")


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"dt": "0.01"}, "dt must be a positive number, got '0.01'"),
    ({"dt": True}, "dt must be a positive number, got True"),
    ({"dt": 0.0}, "dt must be a positive finite number"),
    ({"dt": float("nan")}, "dt must be a positive finite number"),
    ({"kp": -1.0}, "kp must be a positive finite number"),
    ({"redundant_joint": None}, "redundant_joint must be one joint name or one per arm"),
    ({"redundant_joint": 3}, "E1 is not allowed"),
    ({"redundant_joint": 9}, "index 9 is out of range"),
    ({"redundant_joint": "S9"}, "unknown redundant_joint of arm 1 'S9'; accepted values: S1, S2, S3"),
    ({"redundant_joint": ("S3",)}, "one joint name or one per arm"),
    ({"redundant_joint": ("S3", None)}, "redundant_joint of arm 2 must be"),
    ({"relative_mode": None}, "relative_mode must be one of"),
    ({"relative_mode": 1}, "relative_mode must be one of"),
    ({"relative_mode": ("force",) * 5}, "relative_mode must be one of"),
    ({"relative_mode": "pressure"}, "unknown relative_mode 'pressure'; accepted values: force, position"),
    ({"max_pose_error": 0.1}, r"max_pose_error must be a pair \(position \[m\], rotation \[rad\]\)"),
    ({"max_pose_error": (0.1, -1.0)}, "max_pose_error must be a positive finite number"),
    ({"failure_dir": 123}, "failure_dir must be a folder path"),
    ({"position_gamma": 1.5}, r"position_gamma must be in \(0, 1\]"),
    ({"position_gamma": False}, "position_gamma must be a positive number"),
    ({"solver": "cplex"}, "unknown or uninstalled solver 'cplex'; accepted values: daqp"),
    ({"solver": 42}, "solver must be a name"),
    ({"qp_path": "slow"}, "unknown QP path 'slow'; accepted values: fast, generic"),
    ({"kf": "1"}, "kf must be real numbers"),
    ({"kf": -1.0}, "kf must be non-negative"),
    ({"internal_force": [50, 0, 0]}, r"internal_force must have shape \(6,\)"),
    ({"internal_force": [50j, 0, 0, 0, 0, 0]}, "internal_force must be real numbers"),
    ({"sensor_sign": 2}, "sensor_sign must be \\+1 or -1"),
    ({"tool_mass": -0.1}, r"tool_mass must be a non-negative finite number \[kg\]"),
    ({"direct_solve": 1}, "direct_solve must be True or False"),
    ({"solver_budget": 0.0}, "solver_budget must be a positive finite number"),
    ({"grasp": "nominal"}, "grasp must be a qpctrl.cooperative.Grasp"),
])
def test_controller(robot, kwargs, match):
    _raises(lambda: qpctrl.Controller(robot, **kwargs), match)


def test_controller_needs_a_robot():
    _raises(lambda: qpctrl.Controller("dual_pa10"), "robot must be a qpctrl.DualArm")


@pytest.mark.parametrize(("q", "cmd", "wrenches", "match"), [
    (["a"] * 14, qpctrl.Command(COOP), None, "q must be real numbers"),
    (np.zeros(14, dtype=bool), qpctrl.Command(COOP), None, "q must be real numbers"),
    (Q0.astype(complex), qpctrl.Command(COOP), None, "q must be real numbers"),
    (Q0, qpctrl.Command(COOP, ["x"] * 6), None, "object_twist must be real numbers"),
    (Q0, qpctrl.Command(COOP, [True] * 6), None, "object_twist must be real numbers"),
    (Q0, qpctrl.Command(COOP, [1e200, 0, 0, 0, 0, 0]), None, "object_twist .* beyond physical sense"),
    (Q0, qpctrl.Command(RED, None, ("a", "b")), None, "redundant_rates must be real numbers"),
    (Q0, qpctrl.Command(RED, None, (1e9, 0.0)), None, "redundant_rates .* beyond physical sense"),
    (Q0, qpctrl.Command(COOP), np.full((2, 6), "1"), "wrenches must be real numbers"),
    (Q0, qpctrl.Command(COOP), np.zeros((2, 6), dtype=complex), "wrenches must be real numbers"),
])
def test_step(robot, q, cmd, wrenches, match):
    ctrl = qpctrl.Controller(robot)
    _raises(lambda: ctrl.step(q, cmd, wrenches), match)


@pytest.mark.parametrize(("mass", "match"), [
    (-5.0, "object_mass must be a positive finite number"),
    (0.0, "object_mass must be a positive finite number"),
    ("1.2", "object_mass must be a positive number"),
])
def test_grasp(robot, mass, match):
    g = nominal_grasp(robot)
    _raises(lambda: Grasp(g.sticks, g.hand_R_object, mass), match)


def test_a_redundant_joint_by_index_is_the_same_as_by_name(robot):
    by_name = qpctrl.Controller(robot, redundant_joint=("S3", "S2"))
    by_index = qpctrl.Controller(robot, redundant_joint=(2, 1))
    assert by_name.redundant_joints == by_index.redundant_joints == ("r_S3", "l_S2")
    assert isinstance(Path(qpctrl.__file__), Path)


def test_params_and_keyword_settings_combine(robot):
    p = qpctrl.ControllerParams(dt=0.01, kp=20.0, relative_mode="position")
    ctrl = qpctrl.Controller(robot, params=p)
    assert ctrl.dt == 0.01 and ctrl.kp == 20.0 and ctrl.relative_mode == ("position",) * 6
    ctrl = qpctrl.Controller(robot, params=p, dt=0.002, kp=30.0)
    assert ctrl.dt == 0.002 and ctrl.kp == 30.0 and p.dt == 0.01  # params is frozen
    ctrl.update_params(internal_force=[30.0, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(ctrl.internal_force, [30.0, 0, 0, 0, 0, 0])
    for bad, match in (({"dt": 0.01}, "cannot change at run time"),
                       ({"gain": 1.0}, "unknown controller parameter"),
                       ({"kf": -1.0}, "kf must be non-negative")):
        before = ctrl.params
        _raises(lambda bad=bad: ctrl.update_params(**bad), match)
        assert ctrl.params is before  # nothing changed
    _raises(lambda: qpctrl.Controller(robot, params={"kp": 1.0}), "params must be a qpctrl.ControllerParams")
