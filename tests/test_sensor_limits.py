"""Issue 19: the slave's sensor limits scale with the robot, the object and the task, and a SAFE_HOLD
on a reading that changes too fast tells a real jolt (both sensors and the object's weight agree)
from a bad sensor."""

from __future__ import annotations

import numpy as np
import pytest

from qpctrl.errors import QpctrlError
from qpctrl.teleop.config import SensorLimits
from qpctrl.teleop.slave_station import SensorMonitor

G = 9.81


def test_the_derived_limits_reproduce_the_pa10s_and_scale():
    """The PA10's task (50 N, 5 N band, 1.23 kg box, 0.7 kg tools, 0.395 m lever, 10 ms) gives
    its hand-set numbers within 8 %; a task with twice the band, a robot with twice the lever and
    a tick of half the length scale the figures that depend on them, and nothing else."""
    pa10 = SensorLimits.for_task(50.0, 5.0, 1.23 * G, 0.7 * G, 0.395, 0.01)
    ref = SensorLimits()
    for name in ("agreement", "max_force_rate", "max_torque_rate", "force_range", "torque_range"):
        assert getattr(pa10, name) == pytest.approx(getattr(ref, name), rel=0.08), name
    wide = SensorLimits.for_task(50.0, 10.0, 1.23 * G, 0.7 * G, 0.395, 0.01)
    assert wide.agreement == pytest.approx(2 * pa10.agreement)
    assert wide.max_force_rate == pytest.approx(2 * pa10.max_force_rate)
    long = SensorLimits.for_task(50.0, 5.0, 1.23 * G, 0.7 * G, 0.79, 0.01)
    assert long.max_torque_rate == pytest.approx(2 * pa10.max_torque_rate)
    assert long.torque_range == pytest.approx(2 * pa10.torque_range)
    assert long.max_force_rate == pa10.max_force_rate and long.agreement == pa10.agreement
    fast = SensorLimits.for_task(50.0, 5.0, 1.23 * G, 0.7 * G, 0.395, 0.005)
    assert fast.max_force_rate == pytest.approx(2 * pa10.max_force_rate)  # the same per tick
    # a heavy load: the weight balance cannot be held to four bands
    heavy = SensorLimits.for_task(20.0, 2.0, 5.0 * G, 1.0 * G, 0.3, 0.01)
    assert heavy.agreement == pytest.approx(6.0 * G)
    # no band given: 10 % of the setpoint, as the task files' default
    assert SensorLimits.for_task(20.0, None, 0.0, 0.0, 0.3, 0.01).agreement == pytest.approx(8.0)
    with pytest.raises(QpctrlError, match="force_band"):
        SensorLimits.for_task(20.0, -1.0, 0.0, 0.0, 0.3, 0.01)


def test_the_slave_derives_its_limits_from_the_task(tmp_path):
    """A slave station given no limits uses the task's: the Panda pair's Sec. V file (3 N band)
    accepts a narrower agreement than the PA10's hand-set 20 N."""
    from qpctrl._paths import tasks_dir
    from qpctrl.io import load_task
    from qpctrl.robot import load_robot
    from qpctrl.teleop.link import Link, in_process_pair
    from qpctrl.teleop.redundancy_experiment import teleop_config
    from qpctrl.teleop.slave_station import SlaveStation

    task = load_task(tasks_dir() / "redundancy_experiment.toml")  # the PA10's Sec. V
    cfg = teleop_config(task)
    assert cfg.force_band == task.thresholds.force_band == 3.0
    robot = load_robot(task.model)

    class NoSlave:  # the station reads only the object's mass here
        object_mass = task.object_mass

    _, end = in_process_pair(0.0, 0.0, 0.0, seed=1)
    station = SlaveStation(robot, NoSlave(), cfg, Link(end, cfg.resend_after))
    lim = station.monitor.limits
    expect = max(4 * 3.0, (task.object_mass + robot.tool_mass) * G)
    assert lim.agreement == pytest.approx(expect) and lim.agreement < SensorLimits().agreement
    assert station.cfg.sensors is lim  # what the command vetting reads


def _monitor_pair(d1: float, d2: float, f_off: float = 0.0) -> tuple[str, bool]:
    """Two readings 10 ms apart: each hand's squeeze (and its sensor's x force) changes by d1, d2
    [N]; the hands' total force is off the object's weight by f_off [N] in the second."""
    weight = 5.0
    mon = SensorMonitor(SensorLimits(), 0.01)
    des = np.array([20.0, 0, 0, 0, 0, 0])
    w = np.zeros((2, 6))
    w[:, 0] = [20.0, -20.0]
    w[:, 2] = 2.5
    sq = np.array([20.0, 20.2])
    f_a = np.array([0.0, 0.0, weight])
    assert mon.check(w, des, des, f_a, weight, t=5.0, squeeze=sq) == ""
    w2 = w.copy()
    w2[0, 0] += d1
    w2[1, 0] -= d2
    sq2 = sq + [d1, d2]
    h_r = des.copy()
    h_r[0] = 0.5 * (sq2[0] + sq2[1])
    why = mon.check(w2, h_r, des, f_a + [f_off, 0.0, 0.0], weight, t=5.01, squeeze=sq2)
    return why, mon.real_excursion


def test_a_fast_change_both_sensors_and_the_weight_agree_on_is_a_real_excursion():
    why, real = _monitor_pair(18.0, 18.5)  # 1800 N/s on both hands alike: a jolt
    assert real and why.startswith("real force excursion") and "1850 N/s" in why, why
    assert "+18.0 N, +18.5 N" in why


def test_a_fast_change_on_one_sensor_is_a_bad_sensor():
    why, real = _monitor_pair(18.0, 0.0)
    assert not real and why.startswith("bad sensor: wrist reading changes too fast"), why
    assert "disagree on the squeeze" in why


def test_a_fast_change_that_unbalances_the_weight_is_a_bad_sensor():
    why, real = _monitor_pair(18.0, 18.5, f_off=25.0)
    assert not real and why.startswith("bad sensor") and "off the object's weight" in why, why


def test_a_slow_change_is_no_fault():
    why, real = _monitor_pair(1.0, 1.0)
    assert why == "" and not real
