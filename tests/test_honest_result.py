"""An honest result (issue 19): a run PASSES only when every check its kind defines was evaluated
and passed. Short task-file variants, written here, each fail for the one reason they are made
for, and say why: no motion, a simulation gone unstable, a task spent in SAFE_HOLD (the
commanded joint never moving), a force setpoint never reached."""

from __future__ import annotations

import re

import pytest

from qpctrl.io import load_task
from qpctrl.io.telemetry import summarize, summary_table
from qpctrl.teleop.redundancy_experiment import run_task

SEC5 = """
[task]
name = "honest"
[control]
dt = 0.01
physics_dt = 0.001
relative_mode = ["force", "position", "position", "position", "position", "position"]
internal_force = [50.0, 0, 0, 0, 0, 0]
[grasp]
squeeze_time = 0.8
settle_time = 0.3
after_release = 0.3
[link]
delay = 0.1
[thresholds]
moment = 5.0
[[timeline]]
phase = "redundancy"
duration = 0.8
profile = "sine"
redundant_rate = [0.3, 0.3]
[[timeline]]
phase = "hold"
duration = 0.2
"""


_RUNS: dict = {}  # name -> (task, RunResult): the slave-side test reuses the runs


def _run(tmp_path, text: str, name: str) -> dict:
    f = tmp_path / f"{name}.toml"
    f.write_text(text)
    task = load_task(f)
    result = run_task(task, faults=task.faults)
    _RUNS[name] = (task, result)
    log = dict(result.log)
    log.update(result.session.slave_station.explanation_columns())
    return summarize(log, task, result.wall_time)


def _checks(s: dict) -> dict:
    return {c["name"]: c for c in s["checks"]}


def test_the_short_run_passes_every_check(tmp_path):
    s = _run(tmp_path, SEC5, "good")
    c = _checks(s)
    assert s["result"] == "PASSED", s.get("failed_because")
    for name in ("redundant_joint_moved", "force_setpoint_reached", "simulation_stable", "no_safe_hold",
                 "flange_position_drift", "internal_force_band"):
        assert c[name]["passed"], (name, c[name])
    assert c["redundant_joint_moved"]["value"] > 0.9  # of the commanded travel
    n = len(s["checks"])
    assert f"PASSED ({n} of {n} checks passed)" in summary_table(s)


def test_no_motion_fails_the_checks_it_cannot_evaluate(tmp_path):
    text = SEC5.replace('phase = "redundancy"\nduration = 0.8\nprofile = "sine"\nredundant_rate = [0.3, 0.3]',
                        'phase = "hold"\nduration = 0.8')
    s = _run(tmp_path, text, "still")
    c = _checks(s)
    assert s["result"] == "FAILED"
    for name in ("internal_force_band", "flange_position_drift", "flange_orientation_drift"):
        assert not c[name]["passed"] and c[name]["reason"].startswith("not evaluated: no motion"), c[name]
    assert "not evaluated" in c["redundant_joint_moved"]["reason"]
    assert c["joint_limits"]["passed"] and c["simulation_stable"]["passed"]  # what could be, was
    table = summary_table(s)
    assert re.search(r"result\s+FAILED \(\d+ of \d+ checks passed\)", table)
    assert "not evaluated: no motion" in table


def test_an_unstable_simulation_fails(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo writes its warnings to MUJOCO_LOG.TXT here
    text = SEC5.replace("dt = 0.01\nphysics_dt = 0.001", "dt = 0.05\nphysics_dt = 0.05")
    s = _run(tmp_path, text, "unstable")
    c = _checks(s)
    assert s["result"] == "FAILED"
    assert not c["simulation_stable"]["passed"], c["simulation_stable"]
    assert c["simulation_stable"]["reason"].startswith("simulation unstable"), c["simulation_stable"]


def test_a_task_spent_in_safe_hold_fails_and_the_joint_never_moved(tmp_path):
    """A sensor that reads zero through the whole motion: the slave holds in SAFE_HOLD (a bad
    sensor, not a force excursion), the redundant joints never turn."""
    text = SEC5 + '[[faults]]\nkind = "sensor_zero"\nt = 0.0\nduration = 1.0\narm = 2\n'
    s = _run(tmp_path, text, "held")
    c = _checks(s)
    assert s["result"] == "FAILED"
    assert not c["no_safe_hold"]["passed"] and "bad sensor" in c["no_safe_hold"]["reason"], c["no_safe_hold"]
    moved = c["redundant_joint_moved"]  # the slave never got a redundancy command to play
    assert not moved["passed"] and "not evaluated: no motion" in moved["reason"], moved
    assert "redundant_joint_moved: not evaluated" in " ".join(s["failed_because"])


def test_a_setpoint_never_reached_fails(tmp_path):
    """A force loop too weak to squeeze (K_f 1e-6): the measured and the true internal force
    stay near 0 N against a 15 N setpoint (below the sensor monitor's 20 N agreement band, so no
    SAFE_HOLD hides it)."""
    text = SEC5.replace("internal_force = [50.0, 0, 0, 0, 0, 0]",
                        "internal_force = [15.0, 0, 0, 0, 0, 0]\nforce_gain = 1e-6")
    s = _run(tmp_path, text, "loose")
    c = _checks(s)
    assert s["result"] == "FAILED"
    reached = c["force_setpoint_reached"]
    assert not reached["passed"] and "never settled at the setpoint" in reached["reason"], reached
    assert reached["value"] > 10.0  # N off the setpoint




def test_safe_hold_tells_a_real_force_excursion_from_a_bad_sensor():
    """The sensor monitor's internal-force check: both sensors reading the same squeeze and the
    hands' total force the object's weight is a real excursion (the sensors are right); one
    sensor off (the squeezes disagree, or the forces do not balance the weight) is a bad sensor."""
    import numpy as np

    from qpctrl.teleop.slave_station import SensorLimits, SensorMonitor

    weight = 12.0
    des = np.array([20.0, 0, 0, 0, 0, 0])
    h_r = np.array([40.35, 0, 0, 0, 0, 0])

    def check(squeeze, f_a, k: int) -> tuple[str, bool]:
        mon = SensorMonitor(SensorLimits(), 0.01)
        w = np.full((2, 6), 1.0) + 1e-3 * k  # finite, in range, not frozen
        why = mon.check(w, h_r, des, np.asarray(f_a, dtype=float), weight, t=5.0,
                        squeeze=np.asarray(squeeze, dtype=float))
        return why, mon.real_excursion

    why, real = check([40.1, 40.6], [0.0, 0.0, weight + 0.5], 0)
    assert real and why.startswith("real force excursion") and "40.4 N" in why, why
    why, real = check([60.0, 20.7], [0.0, 0.0, weight], 1)  # one sensor reads 20 N more
    assert not real and why.startswith("bad sensor"), why
    why, real = check([40.1, 40.6], [0.0, 30.0, weight], 2)  # the forces do not balance
    assert not real and "off the object's weight" in why, why


def test_a_real_under_squeeze_is_reported_as_a_force_excursion(tmp_path):
    """A force loop too slow for the grasp (K_f 1e-4): 1 s after the squeeze ramp the hands
    hold 29 N against 50 N, both sensors and the object's weight agreeing. The SAFE_HOLD says
    it is a real force excursion (not "sensor"), keeps the force loop closed (the squeeze goes
    on rising, the hold ends by itself) and the run FAILS its no_safe_hold check saying so."""
    import numpy as np

    text = SEC5.replace("internal_force = [50.0, 0, 0, 0, 0, 0]",
                        "internal_force = [50.0, 0, 0, 0, 0, 0]\nforce_gain = 1e-4")
    f = tmp_path / "slow.toml"
    f.write_text(text)
    task = load_task(f)
    result = run_task(task)
    S = result.session.slave_station
    events = [e for _, e in S.events if "SAFE_HOLD (" in e]
    assert events and events[0].startswith("SAFE_HOLD (force excursion): real force excursion"), events
    L = S.arrays()
    held = L["safe_hold"] != "NONE"
    assert set(L["safe_hold_cause"][held]) == {"force excursion"}
    k = int(np.flatnonzero(held)[0])
    assert abs(L["h_r"][k, 0] - L["h_r_true"][k, 0]) < 2.0  # the sensors were right
    assert L["h_r_true"][held, 0][-1] > L["h_r_true"][k, 0]  # the loop kept squeezing in the hold
    assert L["safe_hold"][-1] == "NONE"
    log = result.log
    log.update(S.explanation_columns())
    c = _checks(summarize(log, task))
    assert not c["no_safe_hold"]["passed"] and "force excursion" in c["no_safe_hold"]["reason"]


def test_degraded_explanation_names_the_level_and_the_binding_joints():
    """S3 at 3 rad/s: the self-motion needs the shoulder S1 faster than its 1 rad/s limit, so
    level 2 degrades; the explanation names level 2, its residual and S1 of both arms (at their
    velocity bound), and no joint that is inside its bounds."""
    import numpy as np

    import qpctrl
    from qpctrl.description import DUAL_SCENE
    from qpctrl.teleop.station_common import degraded_explanation

    robot = qpctrl.load_robot("dual_pa10")
    ctrl = qpctrl.Controller(robot, redundant_joint="S3")
    q = np.array(DUAL_SCENE.nominal_q)
    ok = ctrl.step(q, qpctrl.Command(qpctrl.Mode.REDUNDANCY, redundant_rates=(0.1, -0.1)))
    assert degraded_explanation(ok, ctrl) == ("", 0.0, "")
    tick = ctrl.step(q, qpctrl.Command(qpctrl.Mode.REDUNDANCY, redundant_rates=(3.0, -3.0)))
    level, residual, binding = degraded_explanation(tick, ctrl)
    assert level == "2" and residual == pytest.approx(tick.level_residuals[-1]) and residual > 1.0
    names = binding.split(",")
    assert set(names) == {"r_S1", "l_S1"}, names
    at = np.isclose(np.abs(tick.qdot), robot.velocity_limit, rtol=1e-9)
    assert {robot.joint_names[i] for i in np.flatnonzero(at)} == set(names)


def test_the_summary_counts_degraded_ticks_per_level(tmp_path, caplog):
    """A redundancy sine peaking at 2 rad/s on S3: its middle degrades at level 2 (S1 binds);
    the summary counts those ticks with the first time and the joints, the terminal is told
    once (one warning), the table has the row."""
    import logging

    text = SEC5.replace("redundant_rate = [0.3, 0.3]", "redundant_rate = [2.0, 2.0]")
    with caplog.at_level(logging.WARNING, logger="qpctrl"):
        s = _run(tmp_path, text, "fast")
    d = s["degraded"]
    assert set(d) == {"2"}, d
    e = d["2"]
    assert e["ticks"] > 5 and "S1" in e["first_joints"]
    assert max(e["joints"], key=e["joints"].get).endswith("S1")
    assert s["status_counts"]["DEGRADED"] == e["ticks"]
    told = [r for r in caplog.records if "starts degrading" in r.getMessage()]
    assert len(told) == 1 and "level 2" in told[0].getMessage()
    assert "degraded level 2" in summary_table(s)


def test_the_two_process_slave_judges_its_own_run(tmp_path):
    """``qpctrl slave``'s summary (qpctrl.teleop.runtime.slave_summary) from the slave station's
    own log: the clean run passes, the run whose task was spent in SAFE_HOLD by a bad sensor
    fails, saying so (runs made by the tests above, or here)."""
    from qpctrl.teleop.runtime import slave_summary
    from qpctrl.teleop.scenario import from_timeline_task

    for name, text in (("good", SEC5), ("loose", SEC5.replace(
            "internal_force = [50.0, 0, 0, 0, 0, 0]",
            "internal_force = [15.0, 0, 0, 0, 0, 0]\nforce_gain = 1e-6"))):
        if name not in _RUNS:
            _run(tmp_path, text, name)
    task, result = _RUNS["good"]
    S = result.session.slave_station
    ss = slave_summary(S, S.arrays(), from_timeline_task(task), "master ended the session")
    assert ss["result"] == "PASSED", ss["checks"]
    names = {c["name"] for c in ss["checks"]}
    assert {"simulation_stable", "force_setpoint_reached", "no_safe_hold"} <= names
    task, result = _RUNS["loose"]
    S = result.session.slave_station
    ss = slave_summary(S, S.arrays(), from_timeline_task(task), "master ended the session")
    bad = {c["name"]: c for c in ss["checks"] if not c["passed"]}
    assert ss["result"] == "FAILED" and set(bad) == {"force_setpoint_reached"}, ss["checks"]
    assert "never settled at the setpoint" in bad["force_setpoint_reached"]["reason"]


def test_a_sec6_run_that_never_stops_fails_every_check_it_never_reached(tmp_path):
    """The demo cut to 2 s of carry: it never reaches the threshold, so HOLD, PREVIEW,
    REHEARSAL and EXECUTION are never evaluated; each of their checks FAILS saying so, while
    the checks the run could evaluate (force, limits, stability) pass."""
    from pathlib import Path

    from qpctrl.teleop.scenario import load_teleop_task, run_teleop_task, summary_lines

    text = (Path(__file__).resolve().parents[1] / "tasks" / "singularity_avoidance.toml").read_text()
    assert "duration = 50.0" in text
    f = tmp_path / "short_sec6.toml"
    f.write_text(text.replace("duration = 50.0", "duration = 2.0"))
    s = run_teleop_task(load_teleop_task(f), tmp_path / "out", progress=False)
    c = _checks(s)
    assert s["result"] == "FAILED"
    assert c["hold_at_threshold"]["reason"].startswith("not evaluated: the run never stopped"), c
    for name in ("still_during_preview", "rehearsal_within_0.5mm", "execution_within_1mm",
                 "slave_at_rehearsed_configuration", "redundant_joint_moved"):
        assert not c[name]["passed"], c[name]
        assert c[name]["reason"].startswith("not evaluated: the run has no"), c[name]
    for name in ("internal_force_in_band", "force_setpoint_reached", "no_safe_hold", "joint_limits_ok",
                 "simulation_stable"):
        assert c[name]["passed"], c[name]
    lines = "\n".join(summary_lines(s))
    assert any(ln.startswith("check hold_at_threshold") and "FAIL (not evaluated" in ln
               for ln in lines.splitlines()), lines
