"""The two stations in one process: sensor validation, the link watchdog, controller faults,
must-arrive messages and the slave's SAFE_HOLD (tasks/faults/ exercise the same end to end)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from qpctrl.description import DUAL_SCENE
from qpctrl.teleop import messages as m
from qpctrl.teleop.devices.scripted import ScriptedMaster
from qpctrl.teleop.faults import Fault, FaultyController, InjectedFault, parse_fault
from qpctrl.teleop.phases import Phase
from qpctrl.teleop.session import TeleopConfig, TeleopSession
from qpctrl.teleop.slave_station import SensorLimits, SensorMonitor
from qpctrl.teleop.station_common import safe_tick

CARRY = [dict(t=0.0, until=3.0, object_twist=[0.0, 0.03, 0.0, 0.0, 0.0, 0.0])]


def config(**kw) -> TeleopConfig:
    return replace(TeleopConfig(squeeze_time=1.0, settle_time=0.5, after_release=0.5, delay=0.1), **kw)


def run(robot, faults=(), script=CARRY, duration=4.0, **kw):
    s = TeleopSession(robot, ScriptedMaster(script), config(**kw), np.array(DUAL_SCENE.nominal_q),
                      faults=tuple(faults))
    return s, s.run(duration)


def holds(L, reason):
    return L["safe_hold"] == reason


def settled(L):
    return L["t"] >= 2.0


@pytest.mark.parametrize("kind, arm", [("sensor_nan", 1), ("sensor_zero", None), ("sensor_spike", 2),
                                       ("sensor_freeze", 1)])
def test_bad_reading_holds_by_position_and_resumes(robot, kind, arm):
    fault = Fault(kind, t=1.0, duration=0.3, arm=arm)
    s, L = run(robot, [fault])
    bad = holds(L, "SENSOR")
    assert bad.any(), f"{kind} not detected"
    k0 = int(np.flatnonzero(bad)[0])
    t_fault = 2.0 + 1.0
    # detected at once (a frozen sensor after freeze_ticks identical readings)
    late = SensorLimits().freeze_ticks * 0.01 if kind == "sensor_freeze" else 0.0
    assert t_fault - 1e-9 <= L["t"][k0] <= t_fault + late + 0.011
    # the bad reading never reached the controller: no controller fault, no non-finite velocity
    assert not holds(L, "CONTROLLER").any()
    assert np.all(np.isfinite(L["qdot_slave"]))
    # the grasp is held: true internal force from the contacts, and the object stays in the hands
    hx = L["h_r_true"][settled(L), 0]
    assert np.all(np.abs(hx - 50.0) < 10.0), (hx.min(), hx.max())
    # the hold ends once the readings are good again, and the carry resumes
    assert not bad[-1]
    assert L["t"][np.flatnonzero(bad)[-1]] < t_fault + 0.3 + 0.2
    assert any("SAFE_HOLD ends" in e for _, e in s.events)
    # the master mirrored it and came back through HOLD, its twin at the slave's configuration
    seq = [tr.new for tr in s.transitions]
    assert Phase.SAFE_HOLD in seq and seq[seq.index(Phase.SAFE_HOLD) + 1] is Phase.HOLD


@pytest.mark.parametrize("kind, arm, magnitude", [("joint_nan", 2, 0.0), ("joint_spike", 1, 0.2),
                                                  ("joint_spike", None, -0.05)])
def test_bad_joint_reading_holds_the_servos_and_resumes(robot, kind, arm, magnitude):
    """A NaN or jumping joint reading never reaches the kinematics or the tick: the station works
    on the last good reading, commands zero rates (the servos hold their targets), holds in
    SAFE_HOLD (sensor) and resumes once the readings are good again."""
    fault = Fault(kind, t=1.0, duration=0.3, arm=arm, magnitude=magnitude)
    s, L = run(robot, [fault])
    t_fault = 2.0 + 1.0
    k0 = int(np.flatnonzero(holds(L, "SENSOR"))[0])
    assert t_fault - 1e-9 <= L["t"][k0] <= t_fault + 0.011  # detected at once
    window = (L["t"] >= L["t"][k0] - 1e-9) & (L["t"] < L["t"][k0] + 0.29)
    assert holds(L, "SENSOR")[window].all()
    qdot_cmd = s.slave_station.arrays()["qdot_cmd"]  # the rates sent to the servos
    assert np.all(qdot_cmd[window] == 0.0)  # no tick on a stale configuration
    assert np.all(np.isfinite(L["q_slave"])) and np.all(np.isfinite(qdot_cmd))
    # the logged configuration is the last good one, which the servos hold to a fraction of a mrad
    q0 = L["q_slave"][np.flatnonzero(window)[0]]
    np.testing.assert_array_equal(L["q_slave"][window], np.broadcast_to(q0, L["q_slave"][window].shape))
    assert any("joint reading" in e for _, e in s.events)
    hx = L["h_r_true"][settled(L), 0]
    assert np.all(np.abs(hx - 50.0) < 10.0), (hx.min(), hx.max())
    assert not holds(L, "SENSOR")[-1] and not holds(L, "CONTROLLER").any()


def test_joint_check_names_the_joint_and_the_reason(robot):
    mon = SensorMonitor(SensorLimits(), 0.01)
    q = np.array(DUAL_SCENE.nominal_q)
    assert mon.check_joints(q, 0.0, robot) == ""
    moved = q + 0.9 * 2.0 * robot.velocity_limit * 0.01  # as fast as the joints can go: good
    assert mon.check_joints(moved, 0.01, robot) == ""
    jump = moved.copy()
    jump[9] += 0.1
    assert "l_S3 is 0.100 rad from the last good one" in mon.check_joints(jump, 0.02, robot)
    assert mon.check_joints(jump, 1.02, robot) == ""  # after a 1 s stall the jump is possible
    far = jump.copy()
    far[3] = robot.upper[3] + 0.1
    assert "r_E1" in mon.check_joints(far, 1.03, robot) and "beyond its limits" in \
        mon.check_joints(far, 1.04, robot)
    nan = jump.copy()
    nan[0] = np.nan
    assert mon.check_joints(nan, 1.05, robot) == "joint reading not finite (r_S1)"
    np.testing.assert_array_equal(mon.q_good, jump)  # bad readings never become the reference


def test_bad_reading_is_not_fed_to_the_force_loop(robot):
    """Without validation, a zero reading would make the loop squeeze; with it, h_r_true stays put."""
    s, L = run(robot, [Fault("sensor_zero", t=0.5, duration=1.0)], duration=2.0)
    win = (L["t"] >= 2.5) & (L["t"] < 3.5)
    assert holds(L, "SENSOR")[win].all()
    hx = L["h_r_true"][win, 0]
    assert np.ptp(hx) < 3.0 and abs(hx.mean() - 50.0) < 3.0
    # pose held: the object does not move while the slave holds
    p = L["object_slave"][win][:, :3, 3]
    assert np.linalg.norm(p - p[0], axis=1).max() < 1e-3


def test_link_watchdog_holds_until_the_operator_resumes(robot):
    script = CARRY + [dict(t=2.5, resume=True)]
    s, L = run(robot, [Fault("link_loss", t=1.0, duration=0.5)], script=script, duration=4.0)
    link = holds(L, "LINK")
    assert link.any()
    k0 = int(np.flatnonzero(link)[0])
    # the last message sent before the loss arrives 0.1 s later; the watchdog trips 0.2 s after it
    assert L["t"][k0] == pytest.approx(2.0 + 1.0 + 0.1 + 0.2, abs=0.015)
    assert L["master_age"][k0] > 0.2 if "master_age" in L else True
    # the link is back at 3.5 s, but the slave holds until the resume (sent at 4.5, arrives 4.6)
    assert link[(L["t"] > 3.7) & (L["t"] < 4.55)].all()
    assert not link[L["t"] > 4.7].any()
    # while held: twist zero, internal force kept (sensors good: force control stays on)
    win = link & (L["t"] > 3.5)
    p = L["object_slave"][win][:, :3, 3]
    assert np.linalg.norm(p - p[0], axis=1).max() < 1e-3
    assert np.all(np.abs(L["h_r_true"][win, 0] - 50.0) < 5.0)
    assert s.master_station.phase in (Phase.COOPERATIVE, Phase.HOLD)
    assert s.master_link.stats.blocked > 0


def test_without_resume_the_slave_stays_in_safe_hold(robot):
    s, L = run(robot, [Fault("link_loss", t=1.0, duration=0.5)], duration=4.0)
    assert L["safe_hold"][-1] == "LINK" and s.master_station.phase is Phase.SAFE_HOLD


@pytest.mark.parametrize("kind", ["solver_error", "solver_nan"])
def test_controller_fault_is_a_safe_tick(robot, kind):
    s, L = run(robot, [Fault(kind, t=1.0, duration=0.2)])
    bad = holds(L, "CONTROLLER")
    assert bad.any() and not bad[-1]
    during = (L["t"] >= 3.0) & (L["t"] < 3.2)
    assert bad[during].all()
    assert np.all(np.isfinite(L["qdot_slave"]))
    assert np.all(np.abs(L["h_r_true"][settled(L), 0] - 50.0) < 10.0)
    assert any("controller" in e for _, e in s.events)


class DropFirstExecute:
    """A transport end that loses the first ExecutePath it is asked to send."""

    def __init__(self, inner):
        self.inner, self.dropped = inner, 0

    def send(self, t, data):
        if data[3] == m.ExecutePath.KIND and not self.dropped:
            self.dropped += 1
            return
        self.inner.send(t, data)

    def receive(self, t):
        return self.inner.receive(t)

    def close(self):
        pass


def test_lost_execute_is_resent_and_execution_completes(robot):
    script = [dict(t=0.0, until=3.3, object_twist=[0.0, 0.06, 0.0, 0.0, 0.0, 0.0]),
              dict(t=3.6, lever="up"), dict(t=3.8, duration=2.0, force_z=[0.0, -20.0]),
              dict(t=6.0, select=True), dict(t=12.0, lever="down")]
    s = TeleopSession(robot, ScriptedMaster(script), config(delay=0.2), np.array(DUAL_SCENE.nominal_q))
    s.master_link.transport = DropFirstExecute(s.master_link.transport)
    s.run(13.0)
    seq = [tr.new for tr in s.transitions]
    assert s.master_link.transport.dropped == 1 and s.master_link.stats.resent >= 1
    assert Phase.EXECUTION in seq and seq[-1] in (Phase.COOPERATIVE, Phase.HOLD), seq


def test_lossy_link_reaches_the_same_end(robot):
    """10 % loss each way: stream commands are lost (the slave holds for a tick), must-arrive
    messages are re-sent, and the run ends where the lossless one does, give or take the lost
    twist ticks."""
    _, L0 = run(robot, duration=3.5)
    s, L = run(robot, duration=3.5, loss=0.1)
    assert s.slave_link.stats.lost > 0
    d = np.abs(L["q_slave"][-1] - L0["q_slave"][-1]).max()
    assert d < 0.02


# -- units -------------------------------------------------------------------------------------


def good_reading():
    w = np.zeros((2, 6))
    w[:, 0] = [40.0, -40.0]
    return w


@pytest.mark.parametrize("edit, reason", [
    (lambda w: w.__setitem__((0, 0), np.nan), "not finite"),
    (lambda w: w.__setitem__((1, 2), 400.0), "out of range"),
    (lambda w: w.__setitem__((1, 4), 40.0), "out of range"),
    (lambda w: w.__setitem__((0, 1), 30.0), "too fast"),  # 30 N in one 10 ms tick
])
def test_sensor_monitor_names_what_is_wrong(edit, reason):
    mon = SensorMonitor(SensorLimits(), dt=0.01)
    w = good_reading()
    h = np.array([50.0, 0, 0, 0, 0, 0])
    assert mon.check(w, h, h, None, None) == ""
    w2 = w.copy() + 1e-3
    edit(w2)
    assert reason in mon.check(w2, h, h, None, None)


def test_sensor_monitor_agreement_and_freeze():
    lim = SensorLimits()
    mon = SensorMonitor(lim, dt=0.01)
    h_des = np.array([50.0, 0, 0, 0, 0, 0])
    w = good_reading()
    assert "disagrees" in mon.check(w, np.array([20.0, 0, 0, 0, 0, 0]), h_des, None, None)
    assert "weight" in SensorMonitor(lim, 0.01).check(w, h_des, h_des, np.array([0, 0, 40.0]), 12.0)
    mon = SensorMonitor(lim, dt=0.01)
    out = [mon.check(w, h_des, h_des, None, None) for _ in range(lim.freeze_ticks)]
    assert out[:-1] == [""] * (lim.freeze_ticks - 1) and "frozen" in out[-1]


def test_safe_tick_turns_raises_and_nan_into_faults(robot):
    from qpctrl import Command, Controller

    ctrl = Controller(robot, dt=0.01)
    q = np.array(DUAL_SCENE.nominal_q)
    call = FaultyController(ctrl, (Fault("solver_error", 0.0, 1.0), Fault("solver_nan", 2.0, 1.0)))
    tick, why = safe_tick(call.step, 0.5, q, Command(), None)
    assert tick is None and "InjectedFault" in why
    tick, why = safe_tick(call.step, 2.5, q, Command(), None)
    assert tick is None and "non-finite" in why
    tick, why = safe_tick(call.step, 1.5, q, Command(), None)
    assert why == "" and np.all(np.isfinite(tick.qdot))
    with pytest.raises(InjectedFault):
        call.step(0.1, q, Command(), None)


@pytest.mark.parametrize("raw, key", [
    ({"kind": "sensor_boom", "t": 1, "duration": 1}, "kind"),
    ({"kind": "sensor_nan", "duration": 1}, "t"),
    ({"kind": "sensor_nan", "t": 1, "duration": 0}, "duration"),
    ({"kind": "sensor_nan", "t": 1, "duration": 1, "arm": 3}, "arm"),
    ({"kind": "sensor_nan", "t": 1, "duration": 1, "when": 3}, "unknown"),
])
def test_fault_table_errors_name_the_key(raw, key):
    with pytest.raises(ValueError, match=key):
        parse_fault(0, raw)


def test_rehearsal_duration_depends_on_the_path_not_on_the_preview_time(robot):
    """The same ghost path, chosen after 1 s or after 4 s of idling in PREVIEW, rehearses in the
    same time."""
    def script(idle):
        return [dict(t=0.0, until=3.3, object_twist=[0.0, 0.06, 0.0, 0.0, 0.0, 0.0]),
                dict(t=3.6, lever="up"), dict(t=3.8, duration=1.0, force_z=[0.0, -20.0]),
                dict(t=4.8 + idle, select=True)]

    spans = []
    for idle in (1.0, 4.0):
        s = TeleopSession(robot, ScriptedMaster(script(idle)), config(delay=0.0),
                          np.array(DUAL_SCENE.nominal_q))
        s.run(6.0 + idle + 3.0)
        t_reh = next(tr.t for tr in s.transitions if tr.new is Phase.REHEARSAL)
        t_exe = next(tr.t for tr in s.transitions if tr.new is Phase.EXECUTION)
        spans.append(t_exe - t_reh)
    # 1 s of force at 0.2 rad/s: a ~1 s path (+ arriving within tolerance)
    assert spans[0] == pytest.approx(spans[1], abs=0.015) and spans[0] < 1.6, spans


def test_a_crash_still_leaves_the_log(robot, tmp_path):
    from qpctrl.io.taskfile import load_task
    from qpctrl.teleop.redundancy_experiment import run_task

    path = tmp_path / "t.toml"
    path.write_text('[task]\nname = "t"\n[control]\n[link]\ndelay = 0.0\n[[timeline]]\nphase = "hold"\n'
                    "duration = 2.0\n")
    calls = []

    def boom(*args, **kwargs):
        calls.append(1)
        if len(calls) == 50:
            raise RuntimeError("viewer died")

    with pytest.raises(RuntimeError, match="viewer died"):
        run_task(load_task(path), on_tick=boom, crash_log=tmp_path / "log.npz")
    log = np.load(tmp_path / "log.npz")
    assert log["t"].size == 50 and log["q_slave"].shape == (50, 14)


def test_a_failing_twin_tick_is_a_logged_fault_not_a_crash(robot):
    class Raising:
        def __init__(self, ctrl):
            self.ctrl, self.calls = ctrl, 0

        def step(self, q, command, wrenches=None, **options):
            self.calls += 1
            if 50 <= self.calls < 60:
                raise RuntimeError("back-end blew up")
            return self.ctrl.step(q, command, wrenches, **options)

        def state_at(self, q):
            return self.ctrl.state_at(q)

        def reset(self):
            self.ctrl.reset()

    s = TeleopSession(robot, ScriptedMaster(CARRY), config(), np.array(DUAL_SCENE.nominal_q))
    s.master_station.ctrl_virtual = Raising(s.master_station.ctrl_virtual)
    L = s.run(2.0)
    faults = [e for _, e in s.events if "twin fault" in e]
    assert len(faults) == 10 and "back-end blew up" in faults[0]
    # the twin held still during the faulty ticks, then carried on
    k = np.flatnonzero(L["phase"] == "COOPERATIVE")[0]
    qv = L["q_virtual"][k + 50:k + 60]
    assert np.abs(qv - qv[0]).max() == 0.0
    assert np.abs(L["q_virtual"][-1] - L["q_virtual"][k + 60]).max() > 1e-3


def test_lost_commands_do_not_stop_the_motion_for_a_tick(robot):
    """With a lossy link some commands never arrive: the slave plays the last twist once more
    instead of stopping the arms for a tick (a jolt), so the carry is as long as without the
    loss. (A late command, over a real network, is told from a lost one by its master tick and
    dropped when it comes: the unit test below.)"""
    clean_s, clean = run(robot, duration=4.0)
    s, L = run(robot, duration=4.0, loss=0.05)
    st = s.slave_station
    assert st.extrapolated > 0  # the link really lost commands
    carry = np.array([c == "COOPERATIVE" for c in L["command_slave"]]) & (L["t"] > 2.2) & (L["t"] < 4.8)
    speed = np.linalg.norm(np.diff(L["object_slave"][:, :3, 3], axis=0), axis=1) / 0.01
    # never a tick without motion during the carry (0.03 m/s): the old slave stopped there
    assert speed[carry[1:]].min() > 0.02, speed[carry[1:]].min()
    # the whole carry still arrives (within a tick of motion, 0.3 mm, plus the servo noise)
    travel = L["object_slave"][-1, :3, 3] - L["object_slave"][0, :3, 3]
    travel0 = clean["object_slave"][-1, :3, 3] - clean["object_slave"][0, :3, 3]
    assert np.abs(travel - travel0).max() < 0.5e-3, (travel, travel0)
