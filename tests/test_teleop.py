"""The teleoperation system end to end (a short Sec. VI run) and a refused rehearsal."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from qpctrl import TaskFileError
from qpctrl.description import DUAL_SCENE
from qpctrl.safety import SafetyLimits
from qpctrl.teleop.devices.scripted import ScriptedMaster
from qpctrl.teleop.phases import Phase
from qpctrl.teleop.scenario import load_teleop_task, run_teleop_task
from qpctrl.teleop.session import TeleopConfig, TeleopSession

# A faster Sec. VI: carry at 0.06 m/s (HOLD near 5.5 s), scrub S3 at 0.2 rad/s for 6 s.
SHORT_SCRIPT = [
    dict(t=0.0, until=7.0, object_twist=[0.0, 0.06, 0.0, 0.0, 0.0, 0.0]),
    dict(t=6.5, lever="up"),
    dict(t=6.7, duration=6.0, force_z=[0.0, -20.0]),
    dict(t=13.0, select=True),
    dict(t=26.0, lever="down"),
]


def short_config(**kw) -> TeleopConfig:
    return replace(TeleopConfig(squeeze_time=1.0, settle_time=0.5, after_release=0.5,
                                rehearsal_speed=1.0, delay=0.5), **kw)


@pytest.fixture(scope="module")
def short_run(robot):
    session = TeleopSession(robot, ScriptedMaster(SHORT_SCRIPT), short_config(),
                            np.array(DUAL_SCENE.nominal_q))
    return session, session.run(28.0)


def test_short_sec6_run_goes_through_every_phase(short_run) -> None:
    session, L = short_run
    seq = [tr.new for tr in session.transitions]
    assert seq == [Phase.COOPERATIVE, Phase.HOLD, Phase.PREVIEW, Phase.REHEARSAL, Phase.EXECUTION,
                   Phase.COOPERATIVE], [tr.reason for tr in session.transitions]


def test_hold_is_entered_at_the_threshold(short_run) -> None:
    session, L = short_run
    hold = next(tr for tr in session.transitions if tr.new is Phase.HOLD)
    k = int(np.searchsorted(L["t"], hold.t))
    w = L["w_virtual"][k]
    assert 0.095 < w.min() < 0.1 and w.argmin() == 1  # arm 2, just below 0.1
    assert "arm 2" in hold.reason


def test_virtual_and_slave_still_during_preview_ghost_moves(short_run) -> None:
    session, L = short_run
    m = L["phase"] == "PREVIEW"
    assert np.abs(L["q_virtual"][m] - L["q_virtual"][m][0]).max() == 0.0
    fl = L["flange_slave"][m][:, :, :3, 3]
    assert np.linalg.norm(fl - fl[0], axis=2).max() < 5e-4
    s3 = L["q_ghost"][m][:, 7 + 2]
    assert s3.max() - s3.min() > 0.5  # the ghost's S3 travelled


def test_rehearsal_and_execution_keep_the_hands_still(short_run) -> None:
    session, L = short_run
    for phase, key, tol in (("REHEARSAL", "flange_virtual", 5e-4), ("EXECUTION", "flange_slave", 1e-3)):
        m = L["phase"] == phase
        p = L[key][m][:, :, :3, 3]
        assert np.linalg.norm(p - p[0], axis=2).max() < tol, phase


def test_slave_ends_at_the_rehearsed_configuration(short_run, robot) -> None:
    session, L = short_run
    k = int(np.nonzero(L["phase"] == "EXECUTION")[0][-1])
    target = session._virtual_path.q[-1]
    assert np.abs(L["q_slave"][k] - target).max() < 0.01
    assert np.all(robot.manipulability(L["q_slave"][k]) >= 0.1)


def test_internal_force_and_limits(short_run, robot) -> None:
    session, L = short_run
    settled = L["t"] >= session.cfg.grasp_duration
    hr = L["h_r"][settled, 0]
    assert np.all(np.abs(hr - 50.0) <= 5.0), (hr.min(), hr.max())
    for key in ("q_slave", "q_virtual"):
        assert np.all(L[key] >= robot.lower) and np.all(L[key] <= robot.upper)


def test_refused_rehearsal_returns_to_preview(robot) -> None:
    """A demanding check (final w >= 0.3, unreachable) refuses the path and says why."""
    cfg = short_config(safety=SafetyLimits(min_manipulability=0.3), divergence_tolerance=1e-4)
    session = TeleopSession(robot, ScriptedMaster(SHORT_SCRIPT), cfg, np.array(DUAL_SCENE.nominal_q))
    session.run(14.5)
    phases = [tr.new for tr in session.transitions]
    assert Phase.REHEARSAL in phases
    k = phases.index(Phase.REHEARSAL)
    assert phases[k + 1] is Phase.PREVIEW
    assert "refused" in session.transitions[k + 1].reason
    assert session.rehearsal_report is not None and not session.rehearsal_report.ok
    assert any("below the threshold 0.3" in r for r in session.rehearsal_report.reasons)
    assert Phase.EXECUTION not in phases
    # The divergence monitor, set to 0.1 mm, reports the slave's tracking lag while carrying.
    assert any("virtual/slave diverge" in e for _, e in session.events)


def test_no_divergence_reported_in_a_normal_run(short_run) -> None:
    session, L = short_run
    assert not any("diverge" in e for _, e in session.events), session.events
    assert L["divergence"].max() < session.cfg.divergence_tolerance


def test_eq6_gates_the_master_force_by_S1() -> None:
    from qpctrl.teleop.master import redundant_rates_from_forces

    forces = np.zeros((2, 6))
    forces[:, 2] = (10.0, -20.0)  # z-forces of Master Arm 1 and 2 [N]
    np.testing.assert_allclose(redundant_rates_from_forces(forces, 0.01, np.zeros((6, 6))), (0.1, -0.2))
    np.testing.assert_allclose(redundant_rates_from_forces(forces, 0.01, np.eye(6)), (0.0, 0.0))


def test_teleop_task_file_runs_and_writes_outputs(tmp_path: Path) -> None:
    text = Path("tasks/singularity_avoidance.toml").read_text()
    text = text.replace("duration = 50.0", "duration = 2.0")
    f = tmp_path / "short.toml"
    f.write_text(text)
    task = load_teleop_task(f)
    s = run_teleop_task(task, tmp_path / "out", progress=False)
    for name in ("log.npz", "summary.json", "timeline.png"):
        assert (tmp_path / "out" / name).is_file()
    log = np.load(tmp_path / "out" / "log.npz")
    for key in ("t", "phase", "q_virtual", "q_slave", "qdot_slave", "w_slave", "h_r", "s3_rate_cmd",
                "joint_names"):
        assert key in log.files
    assert s["joint_limits_ok"]


@pytest.mark.parametrize("edit, match", [
    (("[teleop]", "[teleopp]"), "unknown key"),
    (("K_a = 0.01", "K_a = \"fast\""), "teleop.K_a.*must be a number"),
    (("lever = \"up\"", "lever = \"sideways\""), r"master\[2\].lever"),
    (("solver = \"daqp\"", "solver = \"gurobi\""), "unknown solver 'gurobi'"),
])
def test_malformed_teleop_task_files(tmp_path: Path, edit, match) -> None:
    text = Path("tasks/singularity_avoidance.toml").read_text().replace(*edit, 1)
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(TaskFileError, match=match) as info:
        load_teleop_task(f)
    assert str(f) in str(info.value)


def test_cli_routes_teleop_task_files(tmp_path: Path, capsys) -> None:
    from qpctrl.cli import main

    text = Path("tasks/singularity_avoidance.toml").read_text().replace("duration = 50.0", "duration = 1.0")
    f = tmp_path / "short.toml"
    f.write_text(text)
    code = main(["run", str(f), "--out", str(tmp_path / "out"), "--no-progress", "--delay", "0.2"])
    out = capsys.readouterr().out
    assert "internal force" in out and "outputs in" in out
    assert (tmp_path / "out" / "replay.html").is_file()
    assert code == 1  # a 1 s run never reaches HOLD: the summary's checks say so
    summary = __import__("json").loads((tmp_path / "out" / "summary.json").read_text())
    checks = {c["name"]: c["passed"] for c in summary["checks"]}
    assert summary["delay"] == 0.2 and not checks["hold_at_threshold"]


def test_shoulder_singularity_task_escapes_with_a_short_s3_turn(tmp_path: Path) -> None:
    """tasks/singularity_avoidance_shoulder.toml, whole: arm 2 stops near the shoulder family B-
    (the paper's most likely case, the reason it chose S3), and about 30 deg of S3 lift w well
    clear of the threshold without disturbing the object."""
    task = load_teleop_task(Path("tasks/singularity_avoidance_shoulder.toml"))
    s = run_teleop_task(task, tmp_path / "out", progress=False)
    assert s["passed"] and s["result"] == "PASSED", s["checks"]
    fam = s["hold"]["nearest_family"]
    assert fam["family"] == "B_MINUS" and fam["arm"] == 2 and fam["s3_escape"] == "yes, fastest"
    travel = s["preview"]["ghost_redundant_travel"]
    assert travel[0] == 0.0 and 0.4 < travel[1] < 0.6  # arm 2's S3 only, ~30 deg
    assert s["execution"]["w_slave_end"][1] > 0.18  # from 0.0998 at HOLD
    assert s["execution"]["slave_flange_drift_mm"] < 1.0


def test_sec6_files_take_a_relative_mode_per_axis(tmp_path: Path) -> None:
    text = Path("tasks/singularity_avoidance.toml").read_text()
    modes = '["force", "force", "force", "position", "force", "force"]'
    f = tmp_path / "rx.toml"
    f.write_text(text.replace('redundant_joint = "S3"',
                              f'redundant_joint = "S3"\nrelative_mode = {modes}', 1))
    task = load_teleop_task(f)
    assert task.config.relative_mode == ("force", "force", "force", "position", "force", "force")
    f.write_text(text.replace('redundant_joint = "S3"', 'redundant_joint = "S3"\nrelative_mode = "stiff"', 1))
    with pytest.raises(TaskFileError, match="relative_mode"):
        load_teleop_task(f)


def test_the_stop_at_hold_is_smooth_and_keeps_the_internal_force(tmp_path: Path) -> None:
    """An abrupt stop of the 5 cm/s carry dipped the force to 46.3 N; the ramp (0.4 s) keeps it at
    50 +/- 2 N through the HOLD (and the twist never steps). The ramp ends with the deceleration
    at zero, so the slave is still from its first HOLD command on (issue 14: the raised-cosine
    ramp of 0.2 s left 0.091 mm / 0.096 mrad in the HOLD)."""
    from qpctrl.teleop.scenario import HELD_LIMITS_MM_MRAD
    from qpctrl.teleop.station_common import STOP_TIME

    text = Path("tasks/singularity_avoidance.toml").read_text().replace("duration = 50.0", "duration = 9.5")
    f = tmp_path / "stop.toml"
    f.write_text(text)
    task = load_teleop_task(f)
    s = run_teleop_task(task, tmp_path / "out", progress=False)
    log = np.load(tmp_path / "out" / "log.npz")
    t, phase, h = log["t"], log["phase"], log["h_r"][:, 0]
    k0 = int(np.argmax((phase == "HOLD") & (t > task.config.grasp_duration)))
    window = (t >= t[k0] - 0.5) & (t <= t[k0] + 2.5)
    assert np.nanmin(h[window]) >= 48.0 and np.nanmax(h[window]) <= 52.0, (np.nanmin(h[window]),
                                                                             np.nanmax(h[window]))
    v = np.linalg.norm(log["twist_cmd"], axis=1)
    ramp = (t >= t[k0]) & (t <= t[k0] + STOP_TIME + 0.05)
    assert v[k0 - 1] > 0.04 and v[ramp][-1] == 0.0  # from the carry's 5 cm/s down to rest
    assert np.max(np.abs(np.diff(v[k0 - 1:k0 + 40]))) < 0.05 * 0.2  # no step, a ramp
    # the ramp's extra travel costs a little w (0.0999 -> 0.097 here, near family A)
    assert min(s["min_manipulability"]["virtual"]) > 0.096
    # the slave's HOLD, from its first HOLD command to PREVIEW, within issue 14's limits
    hold = s["slave_held"]["HOLD"]
    assert hold["end"] - hold["start"] > 0.9
    assert hold["flange_mm"] <= HELD_LIMITS_MM_MRAD[0] and hold["flange_mrad"] <= HELD_LIMITS_MM_MRAD[1], hold
    # the twist's rate of change falls to zero at the end of the ramp (the arms arrive at rest)
    k_end = int(np.flatnonzero(ramp & (v > 0.0))[-1])
    assert abs(v[k_end] - v[k_end - 1]) < 0.01 * abs(v[k0] - v[k0 - 1])


def test_the_stations_tick_with_collision_rows_unless_the_task_says_not(tmp_path: Path, robot) -> None:
    from qpctrl.cooperative import nominal_grasp
    from qpctrl.teleop.station_common import make_controller

    text = Path("tasks/singularity_avoidance.toml").read_text()
    task = load_teleop_task(Path("tasks/singularity_avoidance.toml"))
    assert task.config.collision and make_controller(robot, task.config, nominal_grasp(robot)).collision
    f = tmp_path / "off.toml"
    f.write_text(text.replace('redundant_joint = "S3"', 'redundant_joint = "S3"\ncollision = false', 1))
    off = load_teleop_task(f)
    assert make_controller(robot, off.config, nominal_grasp(robot)).collision is None
    f.write_text(text.replace('redundant_joint = "S3"', 'redundant_joint = "S3"\ncollision = "yes"', 1))
    with pytest.raises(TaskFileError, match="control.collision"):
        load_teleop_task(f)


def test_the_slave_holds_still_from_its_first_hold_command(short_run, robot) -> None:
    """Issue 14: while the slave executes HOLD commands (the master in HOLD, PREVIEW, REHEARSAL)
    its flanges stay within 0.05 mm and 0.05 mrad, from its first HOLD command after the stop of a
    6 cm/s carry to the end of the REHEARSAL (the stop's settling included); measured here with
    the model's own kinematics from the logged joint angles."""
    import pinocchio as pin

    session, L = short_run
    t = L["t"]
    held = np.flatnonzero(np.asarray(L["command_slave"]).astype(str) == "HOLD")
    held = held[t[held] > session.cfg.grasp_duration]
    span = held[:np.flatnonzero(np.diff(held) > 1)[0] + 1] if np.any(np.diff(held) > 1) else held
    assert t[span[-1]] - t[span[0]] > 8.0  # HOLD, the 6 s PREVIEW and the REHEARSAL
    assert np.asarray(L["command_slave"]).astype(str)[span[0] - 1] == "COOPERATIVE"  # the stop's end
    F = np.array([robot.flange_poses(q) for q in L["q_slave"][span]])
    dp = np.linalg.norm(F[:, :, :3, 3] - F[0, :, :3, 3], axis=2).max()
    dr = max(np.linalg.norm(pin.log3(F[0, a, :3, :3].T @ G[a, :3, :3])) for G in F for a in range(2))
    assert dp < 5e-5 and dr < 5e-5, (dp, dr)


def test_a_slave_that_always_holds_the_relative_pose_stops_where_its_arms_stop(robot) -> None:
    """With the five relative axes by position all along (as the Panda and Baxter tasks), the
    switch to HOLD changes no mode; the slave still re-captures its references at its first HOLD
    command, so the pose loop does not close the tracking error the stop left during the HOLD
    (here, without the re-capture: 0.040 mm / 0.044 mrad of error, a HOLD of 0.045 mm / 0.050 mrad;
    on the Pandas 0.059 mm / 0.130 mrad)."""
    from qpctrl.teleop.scenario import _slave_held

    cfg = short_config(relative_mode=("force",) + ("position",) * 5)
    first: list[np.ndarray] = []

    def at_first_hold(s: TeleopSession) -> None:
        st = s.slave_station
        if not first and st.command.kind.name == "HOLD" and s.t > cfg.grasp_duration + 0.1:
            first.append(st.ctrl.cooperative_task.e_abs)  # the pose error of that tick

    session = TeleopSession(robot, ScriptedMaster(SHORT_SCRIPT), cfg, np.array(DUAL_SCENE.nominal_q),
                            on_tick=at_first_hold)
    L = session.run(7.2)  # the carry, its stop and the HOLD up to the lever (6.5 s + the delay)
    after = L["t"] > cfg.grasp_duration
    assert np.all(L["position_axes"][after] == 0b111110)  # the same modes moving and held
    assert first and np.abs(first[0]).max() < 1e-9, first  # held where the arms stopped
    hold = _slave_held(L, cfg.delay, cfg.dt, cfg.grasp_duration, robot)["HOLD"]
    assert hold["end"] - hold["start"] > 0.5
    assert hold["flange_mm"] < 0.02 and hold["flange_mrad"] < 0.02, hold  # 0.003 / 0.005 here


def test_slave_held_figures_belong_to_the_master_phase_one_delay_earlier() -> None:
    """The summary's per-phase hold figures: a slave tick belongs to the master's phase one link
    delay earlier, and only HOLD commands after the grasp count."""
    from qpctrl.teleop.scenario import _slave_held

    dt, delay, n = 0.1, 0.3, 40
    t = np.arange(n) * dt
    phase = np.array(["COOPERATIVE"] * 10 + ["HOLD"] * 10 + ["PREVIEW"] * 20)
    command = np.array(["COOPERATIVE"] * 13 + ["HOLD"] * 27)  # the slave stops 3 ticks later
    flanges = np.tile(np.eye(4), (n, 2, 1, 1))
    flanges[:13, :, 0, 3] = np.arange(13)[:, None] * 0.01  # carried, then still ...
    flanges[12:, :, 0, 3] = 0.12
    flanges[30:, 0, 1, 3] = 2e-5  # ... but for a 0.02 mm step of arm 1 in PREVIEW
    L = {"t": t, "phase": phase, "command_slave": command, "flange_slave": flanges}
    held = _slave_held(L, delay, dt, t0=0.0)
    assert (held["HOLD"]["start"], held["HOLD"]["end"]) == pytest.approx((1.3, 2.3))
    assert (held["PREVIEW"]["start"], held["PREVIEW"]["end"]) == pytest.approx((2.3, 4.0))
    assert held["HOLD"]["flange_mm"] == pytest.approx(0.0)
    assert held["PREVIEW"]["flange_mm"] == pytest.approx(0.02)
    assert held["after_settle"]["start"] == pytest.approx(2.3)  # 1 s after the first HOLD command


def test_slave_held_still_judges_hold_preview_and_rehearsal() -> None:
    """The check ``slave_held_still`` fails when the slave moves beyond 0.05 mm or 0.05 mrad in any
    of HOLD, PREVIEW and REHEARSAL, the HOLD (the stop's settling) included."""
    from qpctrl.teleop.scenario import _held_still

    def span(mm: float, mrad: float) -> dict:
        return {"start": 0.0, "end": 1.0, "flange_mm": mm, "flange_mrad": mrad}

    still = {k: span(0.01, 0.01) for k in ("HOLD", "PREVIEW", "REHEARSAL")}
    assert _held_still(still)
    for name in ("HOLD", "PREVIEW", "REHEARSAL"):
        for bad in (span(0.06, 0.01), span(0.01, 0.06)):
            assert not _held_still({**still, name: bad}), name
    assert not _held_still({"after_settle": span(0.0, 0.0)})  # nothing held in a judged phase


def test_the_stopped_slave_holds_all_but_the_squeeze_by_position(short_run) -> None:
    """While the slave executes HOLD commands with the object released, the five relative axes
    besides the squeeze are held by position (bits 1..5 of the logged ``position_axes``); while
    it carries or follows a path, every axis is force-controlled as the task says."""
    session, L = short_run
    t, cmd, axes = L["t"], np.asarray(L["command_slave"]).astype(str), L["position_axes"]
    after = t > session.cfg.grasp_duration
    assert np.all(axes[after & (cmd == "HOLD")] == 0b111110)
    moving = after & np.isin(cmd, ["COOPERATIVE", "FOLLOW"])
    assert moving.sum() > 100 and np.all(axes[moving] == 0)


def test_a_lever_lifted_during_the_stop_waits_for_the_arms_to_rest(short_run, robot) -> None:
    """The operator lifts the lever 0.1 s into the stop's ramp: PREVIEW begins only when the ramp
    has brought the arms to rest (STOP_TIME after HOLD), and the commanded twist falls along the
    whole ramp instead of jumping to zero."""
    from qpctrl.teleop.station_common import STOP_TIME, stop_scale

    session, _ = short_run
    cfg = short_config()
    t_hold = next(x.t for x in session.transitions if x.new is Phase.HOLD and x.old is Phase.COOPERATIVE)
    lift = t_hold - cfg.grasp_duration + 0.1  # script time, from the grasp's end
    script = [dict(t=0.0, until=7.0, object_twist=[0.0, 0.06, 0.0, 0.0, 0.0, 0.0]),
              dict(t=lift, lever="up")]
    s = TeleopSession(robot, ScriptedMaster(script), cfg, np.array(DUAL_SCENE.nominal_q))
    L = s.run(t_hold - cfg.grasp_duration + 1.0)
    seq = [(x.old, x.new, x.t) for x in s.transitions]
    hold = next(t for old, new, t in seq if new is Phase.HOLD and old is Phase.COOPERATIVE)
    assert hold == pytest.approx(t_hold)
    preview = next(t for old, new, t in seq if new is Phase.PREVIEW)
    assert preview >= hold + STOP_TIME - cfg.dt - 1e-9  # not at the lift, 0.1 s in
    ramp = (L["t"] > hold) & (L["t"] < hold + STOP_TIME - cfg.dt)
    speed = np.linalg.norm(L["twist_cmd"][ramp][:, :3], axis=1)
    expected = 0.06 * np.array([stop_scale((t + cfg.dt - hold) / STOP_TIME) for t in L["t"][ramp]])
    np.testing.assert_allclose(speed, expected, atol=1e-12)  # the whole ramp, through the lift
