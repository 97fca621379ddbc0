"""Issue 19: a carry that runs into a joint limit keeps the grasp, on the model and in simulation.

TIAGo++ (models/tiago_dual) carrying the box +y at 5 cm/s from the spec's grasp runs
arm_left_6_joint into its upper limit after 3.3 s; the object's motion is then out of reach
(level 1b degrades) and the grasp (level 1a) must still be met. The exact least squares of the
unreachable 1b ran the left arm's self-motion at its velocity limits, its sign flipping every tick
(arm_left_5_joint -1.95, +1.95, ... rad/s), which the simulated arms could not follow with the grasp
held: 33 N of true internal force against 20 +/- 5 N, and a SAFE_HOLD. The damped 1b
(ControllerParams.degraded_damping) and the slave's limit margin keep it in its band.
The robots come from the ``robots`` extra (example-robot-data); without it the tests skip.
"""

from __future__ import annotations

import numpy as np
import pytest

import qpctrl
from qpctrl.spec import package_roots

HAVE_ERD = any((root / "example-robot-data").is_dir() for root in package_roots())
pytestmark = pytest.mark.skipif(not HAVE_ERD, reason="needs the robots extra (example-robot-data)")

CARRY = np.array([0.0, 0.05, 0.0, 0.0, 0.0, 0.0])  # the Panda file's carry [m/s]
SETPOINT, BAND = 20.0, 5.0  # [N]

TASK = """
[task]
name = "tiago_carry_into_a_wrist_limit"
description = "TIAGo++: a +y carry at 5 cm/s runs arm_left_6_joint into its limit, then stops"

[robot]
model = "tiago_dual"

[object]
mass = 0.5

[control]
dt = 0.01
physics_dt = 0.001
redundant_joint = "3_joint"
relative_mode = ["force", "position", "position", "position", "position", "position"]
internal_force = [20.0, 0.0, 0.0, 0.0, 0.0, 0.0]
force_gain = 0.001
moment_gain = 0.01
pose_gain = 5.0

[grasp]
squeeze_time = 1.5
settle_time = 1.0
after_release = 1.0

[link]
delay = 0.5

[thresholds]
manipulability = 0.054
force_band = 5.0

[teleop]
duration = 5.0

[[master]]
t = 0.0
until = 4.5
object_twist = [0.0, 0.05, 0.0, 0.0, 0.0, 0.0]
"""


@pytest.fixture(scope="module")
def tiago():
    from qpctrl.robot import load_robot

    return load_robot("tiago_dual")


def _model_carry(robot, damping: float | None, ticks: int = 420):
    """The carry on the kinematic model (the master's twin): the ticks' rates and residuals."""
    settings = {} if damping is None else {"degraded_damping": damping}
    ctrl = qpctrl.Controller(robot, dt=0.01, redundant_joint="3_joint", kp=5.0,
                             internal_force=(20.0, 0, 0, 0, 0, 0), **settings)
    q = np.array(robot.nominal_q, dtype=float)
    rates, res, degraded, qs = [], [], [], []
    for _ in range(ticks):
        tick = ctrl.step(q, qpctrl.Command(qpctrl.Mode.COOPERATIVE, CARRY))
        rates.append(tick.qdot), res.append(tick.level_residuals), qs.append(q)
        degraded.append(tick.degraded_level_name)
        q = q + ctrl.dt * tick.qdot
    return np.array(rates), np.array(res), degraded, np.array(qs)


def test_the_model_carry_into_a_wrist_limit_degrades_smoothly(tiago):
    rates, res, degraded, qs = _model_carry(tiago, None)
    where = [k for k, d in enumerate(degraded) if d]
    assert len(where) >= 50 and set(degraded[k] for k in where) == {"1b"}  # the carry is out of reach
    assert res[:, 0].max() < 1e-11, res[:, 0].max()  # the grasp's rows at rounding size
    assert np.all(qs >= tiago.lower) and np.all(qs <= tiago.upper)
    steps = np.abs(np.diff(rates, axis=0)).max(axis=1)
    smooth = steps[where[0] - 1:].max()  # from the tick before the first degraded one
    # the exact least squares flips the wrist's self-motion at its velocity limits tick by tick
    rates0, res0, _, _ = _model_carry(tiago, 0.0)
    flip = np.abs(np.diff(rates0, axis=0)).max(axis=1)[where[0] - 1:].max()
    print(f"largest rate step after the limit: damped {smooth:.4f} rad/s, exact {flip:.3f} rad/s; "
          f"1b residual at the end {res[-1, 1]:.4f} (exact {res0[-1, 1]:.4f}) m/s")
    assert flip > 2.0 * 0.9 * tiago.velocity_limit[11]  # arm_left_5_joint: -v_max -> +v_max
    assert smooth < 0.1, smooth  # [rad/s] per 10 ms tick: within the braking deceleration
    assert res[-1, 1] < 1.1 * res0[-1, 1]  # for a few per cent of the object's motion


def test_a_simulated_carry_into_a_joint_limit_keeps_the_grasp(tiago, tmp_path, monkeypatch):
    """In simulation, both stations in one process: the true internal force (the simulator's
    contacts) stays in its band, the slave's relative rows at rounding size, no SAFE_HOLD, and no
    joint crosses a limit, through the stop at the limit and the stop of the carry."""
    from qpctrl.controller import Controller
    from qpctrl.teleop.devices.scripted import ScriptedMaster
    from qpctrl.teleop.scenario import load_teleop_task
    from qpctrl.teleop.session import TeleopSession

    slave_res: list[np.ndarray] = []
    step = Controller.step

    def recording(self, *args, **kwargs):  # the slave's controller is the one with a margin
        tick = step(self, *args, **kwargs)
        if self.params.limit_margin > 0.0:
            slave_res.append(np.array(tick.level_residuals))
        return tick

    monkeypatch.setattr(Controller, "step", recording)
    path = tmp_path / "carry.toml"
    path.write_text(TASK)
    task = load_teleop_task(path)
    session = TeleopSession(tiago, ScriptedMaster(list(task.master)), task.config, task.initial_q)
    L = session.run(task.duration)
    t = L["t"]
    res = np.array(slave_res)
    assert len(res) >= 0.9 * len(t)
    degraded = L["degraded_level"] == "1b"
    assert degraded.sum() >= 100, degraded.sum()  # the limit really was reached and pushed on
    assert set(L["degraded_level"]) <= {"", "1b"}, set(L["degraded_level"])
    assert res[:, 0].max() < 1e-9, res[:, 0].max()  # the relative rows [m/s, rad/s]
    assert set(L["safe_hold"]) == {"NONE"}, set(L["safe_hold"])
    settled = t >= task.config.grasp_duration
    true_f = L["h_r_true"][settled, 0]
    print(f"true internal force {true_f.min():.2f} .. {true_f.max():.2f} N; 1a residual "
          f"{res[:, 0].max():.1e}; {degraded.sum()} degraded ticks")
    assert np.all(np.abs(true_f - SETPOINT) < BAND), (true_f.min(), true_f.max())
    q = L["q_slave"]
    margin = np.minimum(q - tiago.lower, tiago.upper - q).min()
    assert margin >= 0.0, margin
    # (the stop at the limit: arm_left_6_joint within the slave's margin of it)
    assert (tiago.upper[12] - q[:, 12]).min() < 2e-4
