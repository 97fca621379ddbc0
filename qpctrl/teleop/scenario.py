"""Teleoperation task files (a ``[teleop]`` table and ``[[master]]`` script) and their runs.

A teleoperation task file shares ``[task]``, ``[robot]``, ``[control]``, ``[grasp]``, ``[link]`` and
``[thresholds]`` with the redundancy-experiment format (tasks/README.md) and adds:

``[teleop]``: ``duration`` (master time after the grasp [s]), ``ghost`` (bool), ``K_a``
[(rad/s)/N], ``rehearsal_speed``, ``track_gain`` [1/s], ``divergence_tolerance`` [m];
``[[master]]``: the operator's script, segments of :class:`~qpctrl.teleop.devices.ScriptedMaster`
(``t``, ``until``/``duration``, ``object_twist``, ``force_z``, ``lever``, ``select``).

The file is read by the one reader, :func:`qpctrl.io.taskfile.read_task` (every key of these
tables is in its ``SCHEMA``); :func:`stations_task` is the stations' view of any task file,
:func:`teleop_task` a teleoperation file's. :func:`run_teleop_task` runs it headless and writes
its outputs with the one writer (:func:`qpctrl.io.outputs.write_run_outputs`).
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InvalidInput
from ..io.figures import write_teleop_figures
from ..io.outputs import Output, replay_output, write_run_outputs
from ..io.progress import sim_time_stepper
from ..io.taskfile import KNOWN_SOLVERS, TELEOP, TaskFile, default_force_band, find_task, read_task
from ..io.telemetry import (
    MIN_TRAVEL_FRACTION,
    _safe_hold_check,
    _setpoint_reached,
    degraded_lines,
    degraded_summary,
    flange_drift,
    format_summary,
    link_row,
    simulation_stability,
    write_log,
)
from ..robot import load_robot
from .devices.scripted import ScriptedMaster, TimelineError
from .faults import Fault
from .master_station import suggest_goal
from .phases import Phase
from .session import TeleopConfig, TeleopSession

__all__ = ["TeleopTask", "from_timeline_task", "is_teleop_task", "load_teleop_task", "stations_task",
           "teleop_task", "run_teleop_task",
           "summarize_teleop", "summary_lines", "write_teleop_outputs"]


@dataclass(frozen=True)
class TeleopTask:
    path: Path
    name: str
    description: str
    model: str
    initial_q: np.ndarray
    config: TeleopConfig
    duration: float
    master: tuple[dict[str, Any], ...]
    force_band: float
    faults: tuple[Fault, ...] = ()
    source: Any = None  # the Sec. V task (qpctrl.io.taskfile.Task) this was made from, if any


def from_timeline_task(task: Any) -> TeleopTask:
    """A Sec. V ``[[timeline]]`` task as the stations' task (its timeline plays the operator)."""
    from .redundancy_experiment import teleop_config

    return TeleopTask(path=task.path, name=task.name, description=task.description, model=task.model,
                      initial_q=task.initial_q, config=teleop_config(task),
                      duration=task.duration - task.grasp_duration, master=(),
                      force_band=task.thresholds.force_band, faults=task.faults, source=task)


def is_teleop_task(path: str | Path) -> bool:
    """True if the task file has a ``[teleop]`` table (else it is a redundancy-experiment file)."""
    try:
        return "teleop" in tomllib.loads(find_task(path).read_text())
    except (OSError, tomllib.TOMLDecodeError):
        return False


def stations_task(source: str | Path | TaskFile, live: bool = False) -> TeleopTask:
    """Any task file as the stations' task: the view every station command takes of what
    :func:`qpctrl.io.taskfile.read_task` read.

    A teleoperation file gives its own (:func:`teleop_task`); a Sec. V file its experiment, whose
    timeline plays the operator (:func:`from_timeline_task`), unless ``live`` (a live device
    replaces the operator, and a Sec. V file has none to replace).
    """
    tf = source if isinstance(source, TaskFile) else read_task(source)
    if tf.kind == TELEOP:
        return teleop_task(tf)
    if live:
        raise InvalidInput(f"{tf.path}: a [[timeline]] (Sec. V) file has no operator to replace; "
                           "qpctrl teleop takes teleoperation files ([teleop] and [[master]])")
    return from_timeline_task(tf.experiment())


def teleop_task(tf: TaskFile) -> TeleopTask:
    """A teleoperation file (``[teleop]``) as the stations' task; its ``[[master]]`` script is
    validated here, by the script's own reader (its errors name the entry and the line)."""
    if tf.kind != TELEOP:
        raise tf.fail("timeline", "this is a Sec. V task file ([[timeline]]); its stations' task is "
                                  "stations_task(path)")
    v = tf.values
    config = TeleopConfig(
        dt=v["control.dt"], physics_dt=v["control.physics_dt"], solver=v["control.solver"],
        redundant_joint=v["control.redundant_joint"], delay=v["link.delay"], jitter=v["link.jitter"],
        timeout=v["link.timeout"], loss=v["link.loss"], object_mass=v["object.mass"], model=tf.model,
        threshold=v["thresholds.manipulability"], hysteresis=v["thresholds.hysteresis"],
        K_a=v["teleop.K_a"], internal_force=v["control.internal_force"],
        relative_mode=v["control.relative_mode"], collision=v["control.collision"],
        force_gain=v["control.force_gain"], moment_gain=v["control.moment_gain"],
        pose_gain=v["control.pose_gain"], squeeze_time=v["grasp.squeeze_time"],
        settle_time=v["grasp.settle_time"], after_release=v["grasp.after_release"],
        ghost=v["teleop.ghost"], rehearsal_speed=v["teleop.rehearsal_speed"],
        track_gain=v["teleop.track_gain"], divergence_tolerance=v["teleop.divergence_tolerance"],
        force_band=v["thresholds.force_band"])
    try:
        ScriptedMaster(list(tf.master))
    except TimelineError as err:
        key = f"master[{err.index + 1}]" + (f".{err.key}" if err.key else "")
        raise tf.fail(key, err.detail) from err
    return TeleopTask(path=tf.path, name=tf.name, description=v["task.description"], model=tf.model,
                      initial_q=tf.initial_q, config=config, duration=v["teleop.duration"],
                      master=tf.master, faults=tf.faults, force_band=v["thresholds.force_band"])


def load_teleop_task(path: str | Path) -> TeleopTask:
    """A teleoperation task file as the stations' task: ``teleop_task(read_task(path))``;
    errors name the file, the key and the line."""
    return teleop_task(read_task(path))


def _max_drift(flanges: np.ndarray) -> tuple[float, float]:
    """Largest position [m] and rotation [rad] drift of either flange from the first sample."""
    if len(flanges) == 0:
        return 0.0, 0.0
    dp, dr = flange_drift(flanges, flanges[0])
    return float(dp.max()), float(dr.max())


#: The slave's hold (issue 14): while it executes HOLD commands its flanges stay within these [mm],
#: [mrad] over a phase, from its first held tick.
HELD_LIMITS_MM_MRAD = (0.05, 0.05)
#: The held figures are also reported from this long after the slave's first HOLD command on
#: (``after_settle``) [s]: what is left once anything the stop may have set swinging has died
#: out (with the stop of :func:`qpctrl.teleop.station_common.stop_scale`, nothing measurable: the HOLD
#: figure from the first HOLD tick is within the limits too, docs/theory.md section 9).
HOLD_SETTLE = 1.0


def _slave_held(L: dict[str, np.ndarray], delay: float, dt: float, t0: float,
                robot: Any = None) -> dict[str, Any]:
    """The slave's flange drift while it is held, per master phase (HOLD, PREVIEW, REHEARSAL).

    The slave's rows of the log act on the master's commands ``delay`` [s] after the master's tick
    (one link delay in one process, a round trip in a master's log over a network), so the rows
    that belong to master phase P are those ``delay`` later; only ticks after
    ``t0`` [s] (the grasp) on which the slave executes a HOLD command count. Each phase's drift is
    measured from its own first such tick, [mm] and [mrad]. With ``robot`` the flange poses are
    recomputed from the logged joint angles ``q_slave`` with the model (the summary does: an
    independent check of the logged ``flange_slave`` rows); without, ``flange_slave`` is used.
    """
    if "command_slave" not in L or not len(L["t"]):
        return {}
    t, phase = L["t"], np.asarray(L["phase"]).astype(str)
    shift = int(round(delay / dt))
    source = phase if shift == 0 else np.concatenate([np.full(shift, phase[0]), phase[:-shift]])
    held = (np.asarray(L["command_slave"]).astype(str) == "HOLD") & (t >= t0)
    flanges = np.asarray(L["flange_slave"]).copy() if robot is None else np.full((len(t), 2, 4, 4), np.nan)
    if robot is not None:
        for k in np.flatnonzero(held):
            flanges[k] = robot.flange_poses(L["q_slave"][k])
    out: dict[str, Any] = {}
    for name in ("HOLD", "PREVIEW", "REHEARSAL"):
        idx = np.flatnonzero(held & (source == name))
        if idx.size == 0:
            continue
        dp, dr = _max_drift(flanges[idx])
        out[name] = {"start": float(t[idx[0]]), "end": float(t[idx[-1]] + dt),
                     "flange_mm": dp * 1e3, "flange_mrad": dr * 1e3}
    idx = np.flatnonzero(held)
    if idx.size:
        # the first held span (consecutive ticks), from HOLD_SETTLE after its start
        breaks = np.flatnonzero(np.diff(idx) > 1)
        span = idx[:breaks[0] + 1] if breaks.size else idx
        late = span[t[span] >= t[span[0]] + HOLD_SETTLE]
        if late.size:
            dp, dr = _max_drift(flanges[late])
            out["after_settle"] = {"start": float(t[late[0]]), "end": float(t[late[-1]] + dt),
                                   "flange_mm": dp * 1e3, "flange_mrad": dr * 1e3}
    return out


def summarize_teleop(session: TeleopSession, L: dict[str, np.ndarray], task: TeleopTask,
                     wall_time: float) -> dict[str, Any]:
    """The figures the Sec. VI run must show (issue 5), as a JSON-ready dict."""
    cfg, robot = task.config, session.robot
    t, phase = L["t"], L["phase"]
    # the figures' vocabulary: the grasp before the operator starts is GRASP (the master holds)
    label = np.where((t < cfg.grasp_duration - 1e-9) & (phase == "HOLD"), "GRASP", phase)
    spans = []
    for k in range(len(t)):
        if k == 0 or label[k] != label[k - 1]:
            spans.append({"phase": str(label[k]), "start": float(t[k]), "end": float(t[k])})
        spans[-1]["end"] = float(t[k] + cfg.dt)
    out: dict[str, Any] = {"task": task.name, "solver": cfg.solver, "delay": cfg.delay,
                           "redundant_joint": _joint_text(cfg.redundant_joint, robot),
                           "phases": spans,
                           "transitions": [{"t": round(x.t, 3), "from": x.old.name, "to": x.new.name,
                                            "reason": x.reason} for x in session.transitions],
                           "events": [{"t": round(a, 3), "event": b} for a, b in session.events]}
    hold = [x for x in session.transitions if x.new is Phase.HOLD and x.old is Phase.COOPERATIVE]
    if hold:
        k = int(np.searchsorted(t, hold[0].t))
        arm = int(np.argmin(L["w_virtual"][k]))
        out["hold"] = {"t": hold[0].t, "w_virtual": L["w_virtual"][k].tolist(),
                       "threshold": cfg.threshold, "reason": hold[0].reason}
        if robot.capabilities.singular_families:
            report = robot.singularity(L["q_virtual"][k])[arm]
            out["hold"]["nearest_family"] = {"arm": arm + 1, "family": report.family.name,
                                             "description": report.family.value,
                                             "distance_rad": report.distance}
            if cfg.redundant_joint in ("S3", "r_S3", "l_S3", "auto", "default", 2):
                out["hold"]["nearest_family"]["s3_escape"] = report.family.s3_escape
        # any arm: sigma_min, its direction, and whether the redundant joint's self-motion raises w
        j = session._jidx
        gen = robot.singularity_report(L["q_virtual"][k], (int(j[0]), int(j[1]) - robot.arm_dof))[arm]
        out["hold"]["singularity"] = {
            "arm": arm + 1, "sigma_min": gen.sigma_min,
            "weakest_direction": gen.weakest_direction.tolist(),
            "redundant_joint": robot.arm_joints[arm][gen.redundant_joint],
            "redundant_share": gen.redundant_share, "dw_dredundant": gen.dw_dredundant,
            "raises_w_forwards": gen.raises_w}
    if cfg.redundant_joint == "auto":  # which joint each stop chose, and why (w per candidate)
        choices = getattr(getattr(session, "master_station", None), "joint_choices", [])
        out["auto_redundant_joint"] = {"choices": [
            {k: _rounded(v) for k, v in e.as_dict().items()} for e in choices]}

    def mask(name: str) -> np.ndarray:
        return phase == name

    prev = mask("PREVIEW")
    if prev.any():
        out["preview"] = {
            "virtual_joint_motion": float(np.abs(L["q_virtual"][prev] - L["q_virtual"][prev][0]).max()),
            "slave_joint_motion": float(np.abs(L["q_slave"][prev] - L["q_slave"][prev][0]).max()),
            "slave_flange_motion_mm": 1e3 * _max_drift(L["flange_slave"][prev])[0],
            "slave_flange_motion_mrad": 1e3 * _max_drift(L["flange_slave"][prev])[1],
            "ghost_redundant_travel": (np.nanmax(L["q_ghost"][prev][:, session._jidx], axis=0)
                                       - np.nanmin(L["q_ghost"][prev][:, session._jidx], axis=0)).tolist(),
        }
    # one process: the log has the slave's own rows, which act on the master's commands one link
    # delay later; a master over a network logs the slave's state as reported back, one round
    # trip after the command it acted on
    lag = cfg.delay
    if not hasattr(session, "slave_station") and "rtt" in L and np.isfinite(L["rtt"]).any():
        lag = float(np.median(L["rtt"][np.isfinite(L["rtt"])]))
    held = _slave_held(L, lag, cfg.dt, cfg.grasp_duration, robot)
    if held:
        out["slave_held"] = held
    suggestions = getattr(session, "suggestions", [])
    if suggestions:  # the operator's "suggest" presses in PREVIEW and what the map answered
        out["suggestions"] = [{k: (round(v, 4) if isinstance(v, float) else v)
                               for k, v in e.as_dict().items()} for e in suggestions]
    reh = mask("REHEARSAL")
    if reh.any():
        dp, dr = _max_drift(L["flange_virtual"][reh])
        out["rehearsal"] = {"virtual_flange_drift_mm": dp * 1e3, "virtual_flange_drift_mrad": dr * 1e3,
                            "check": session.rehearsal_report.summary() if session.rehearsal_report
                            else None}
    ex = mask("EXECUTION")
    if ex.any():
        dp, dr = _max_drift(L["flange_slave"][ex])
        k_end = int(np.nonzero(ex)[0][-1])
        target = session._virtual_path.q[-1] if session._virtual_path.q else L["q_virtual"][k_end]
        out["execution"] = {
            "slave_flange_drift_mm": dp * 1e3, "slave_flange_drift_mrad": dr * 1e3,
            "slave_end_error_rad": float(np.abs(L["q_slave"][k_end] - target).max()),
            "slave_end_redundant_error_rad": float(np.abs(L["q_slave"][k_end] - target)[session._jidx].max()),
            "w_slave_end": L["w_slave"][k_end].tolist(),
        }
        # the commanded joint moved: the slave's redundant joints' range during EXECUTION
        # against the rehearsed path's (the larger arm's)
        qv = np.array(session._virtual_path.q) if session._virtual_path.q else L["q_virtual"][ex]
        want = np.ptp(qv[:, session._jidx], axis=0)
        got = np.ptp(L["q_slave"][ex][:, session._jidx], axis=0)
        a = int(np.argmax(want))
        out["execution"].update(rehearsed_travel_rad=float(want[a]), slave_travel_rad=float(got[a]),
                                redundant_travel_fraction=float(got[a] / want[a]) if want[a] > 1e-3 else 0.0)
    settled = t >= cfg.grasp_duration
    hr = L["h_r"][settled, 0]
    hr_ok = hr[np.isfinite(hr)]
    in_band = bool(hr_ok.size) and bool(np.all(np.abs(hr - cfg.internal_force[0]) <= task.force_band))
    out["internal_force"] = {"setpoint": cfg.internal_force[0],
                             "min": float(hr_ok.min()) if hr_ok.size else None,
                             "max": float(hr_ok.max()) if hr_ok.size else None,
                             "band": task.force_band, "within_band": in_band}
    q_all = np.concatenate([L["q_slave"], L["q_virtual"]])
    out["joint_limits_ok"] = bool(len(t)) and bool(np.all(q_all >= robot.lower)
                                                  and np.all(q_all <= robot.upper))
    if len(t):
        margin = np.minimum(L["q_slave"] - robot.lower, robot.upper - L["q_slave"])
        kk, jj = np.unravel_index(int(np.argmin(margin)), margin.shape)
        out["slave_joint_limit_margin"] = {"min_rad": float(margin.min()),
                                           "joint": robot.joint_names[int(jj)], "t": float(t[int(kk)])}
    out["min_manipulability"] = {"slave": L["w_slave"].min(axis=0).tolist(),
                                 "virtual": L["w_virtual"].min(axis=0).tolist()}
    out["max_divergence_mm"] = float(np.max(L["divergence"]) * 1e3) if len(t) else 0.0
    tt = L["tick_time"][np.isfinite(L["tick_time"])] * 1e6
    out["solver_tick_us"] = {"median": float(np.median(tt)) if tt.size else float("nan"),
                             "p99": float(np.percentile(tt, 99)) if tt.size else float("nan")}
    out["wall_time_s"] = wall_time
    out.update(_safety_figures(L, cfg, session))
    if "degraded_level" in L:
        out["degraded"] = degraded_summary(t, L["degraded_level"], L["degraded_residual"],
                                           L["degraded_joints"])
    sp = float(cfg.internal_force[0])
    weight = 9.81 * float(getattr(getattr(session, "slave", None), "object_mass", None)
                          or cfg.object_mass or 0.0)
    stable, why_unstable, peak, f_max = simulation_stability(
        L["q_slave"], L["qdot_slave"], L.get("h_r_true"), L.get("object_slave"), sp, weight)
    out["simulation_stable"] = {"ok": stable, "reason": why_unstable, "peak_contact_force": peak,
                                "limit": f_max}
    reasons: dict[str, str] = {}
    if not stable:
        reasons["simulation_stable"] = why_unstable
    if task.faults:
        # a fault run is judged on surviving it (tasks/README.md): the grip holds, the object
        # stays in the hands, no arm is driven into the singularity, the session ends normally;
        # the bands scale with the robot (PA10: 50 +/- 10 N, w >= 0.095)
        band = FAULT_FORCE_BAND * abs(sp)
        tf = out["true_internal_force"]
        tf["band"] = band
        tf["within_band"] = tf["min"] is not None and sp - band <= tf["min"] and tf["max"] <= sp + band
        checks = {
            "true_internal_force_in_band": tf["within_band"],
            "slip_below_2mm": out["slip_mm"] < 2.0,
            "no_arm_below_threshold": min(out["min_manipulability"]["slave"])
            >= FAULT_W_FRACTION * cfg.threshold,
            "not_stuck": out["final_phase"] in ("COOPERATIVE", "HOLD")
            and not out["ends_in_safe_hold"],
            "joint_limits_ok": out["joint_limits_ok"],
            "simulation_stable": stable,
        }
        if tf["min"] is None:
            reasons["true_internal_force_in_band"] = "not evaluated: no simulator contact force logged"
        out["faults"] = [dict(f.__dict__) for f in task.faults]
    else:
        exe = out.get("execution")
        checks = {
            "hold_at_threshold": bool(hold) and min(out["hold"]["w_virtual"]) < cfg.threshold,
            "still_during_preview": "preview" in out and out["preview"]["virtual_joint_motion"] == 0.0
            and out["preview"]["slave_flange_motion_mm"] < 0.5,
            "slave_held_still": _held_still(out.get("slave_held", {})),
            "rehearsal_within_0.5mm": "rehearsal" in out
            and out["rehearsal"]["virtual_flange_drift_mm"] <= 0.5,
            "execution_within_1mm": exe is not None and exe["slave_flange_drift_mm"] <= 1.0,
            "slave_at_rehearsed_configuration": exe is not None
            and exe["slave_end_redundant_error_rad"] < 5e-3
            and exe["slave_end_error_rad"] < 0.02
            and min(exe["w_slave_end"]) >= cfg.threshold,
            "redundant_joint_moved": exe is not None
            and exe["redundant_travel_fraction"] >= MIN_TRAVEL_FRACTION,
            "internal_force_in_band": out["internal_force"]["within_band"],
            "force_setpoint_reached": False,
            "no_safe_hold": False,
            "joint_limits_ok": out["joint_limits_ok"],
            "simulation_stable": stable,
        }
        reached = _setpoint_reached(hr, L["h_r_true"][settled, 0], sp, task.force_band)
        checks["force_setpoint_reached"] = reached["ok"]
        held_c = _safe_hold_check(L["safe_hold"], t, cfg.grasp_duration, False, cfg.dt,
                                  L.get("safe_hold_cause"))
        checks["no_safe_hold"] = held_c["ok"]
        for name, c in (("force_setpoint_reached", reached), ("no_safe_hold", held_c)):
            if c["reason"]:
                reasons[name] = c["reason"]
        reasons.update(_sec6_reasons(out, checks, cfg))
    out["passed"] = all(checks.values())
    out["checks"] = []
    for name, ok in checks.items():
        value = _check_values(name, out)
        why = "" if ok else reasons.get(name, "")
        out["checks"].append({"name": name, "passed": bool(ok), **({"value": value} if value else {}),
                              **({"reason": why} if why else {})})
    if not out["passed"]:
        out["failed_because"] = [f"{c['name']}: {c.get('reason', 'out of its limit')}"
                                 for c in out["checks"] if not c["passed"]]
    out = {"result": "PASSED" if out["passed"] else "FAILED", **out}
    return out


#: A fault run's true internal force must stay within this fraction of the setpoint (the PA10's
#: 50 +/- 10 N), and no slave arm's w below this fraction of the threshold (0.095 of 0.1).
FAULT_FORCE_BAND = 0.2
FAULT_W_FRACTION = 0.95


def _sec6_reasons(out: dict[str, Any], checks: dict[str, bool], cfg: Any) -> dict[str, str]:
    """Why each failed Sec. VI check failed; "not evaluated: ..." when the run never got to it."""
    why: dict[str, str] = {}
    stop = "the run never stopped at the threshold (no HOLD from COOPERATIVE)"
    if not checks["hold_at_threshold"]:
        why["hold_at_threshold"] = ("not evaluated: " + stop) if "hold" not in out else \
            f"HOLD entered at w = {min(out['hold']['w_virtual']):.4f}, not below {cfg.threshold:g}"
    for name, key, what in (("still_during_preview", "preview", "PREVIEW"),
                            ("rehearsal_within_0.5mm", "rehearsal", "REHEARSAL"),
                            ("execution_within_1mm", "execution", "EXECUTION"),
                            ("slave_at_rehearsed_configuration", "execution", "EXECUTION"),
                            ("redundant_joint_moved", "execution", "EXECUTION")):
        if not checks[name] and key not in out:
            why[name] = f"not evaluated: the run has no {what} phase"
    if not checks["slave_held_still"] and not out.get("slave_held"):
        why["slave_held_still"] = "not evaluated: the slave never executed a HOLD command after the grasp"
    ex = out.get("execution")
    if ex is not None and not checks["redundant_joint_moved"]:
        why["redundant_joint_moved"] = (
            "the rehearsed path moves no redundant joint" if ex["rehearsed_travel_rad"] <= 1e-3 else
            f"the slave's redundant joints moved {ex['slave_travel_rad']:.3f} rad of the "
            f"{ex['rehearsed_travel_rad']:.3f} rad rehearsed")
    if not checks["internal_force_in_band"]:
        f = out["internal_force"]
        why["internal_force_in_band"] = "not evaluated: no finite wrist reading after the grasp" \
            if f["min"] is None else (f"{f['min']:.2f} .. {f['max']:.2f} N, setpoint {f['setpoint']:g} "
                                      f"+/- {f['band']:g} N")
    if not checks["joint_limits_ok"] and "slave_joint_limit_margin" in out:
        m = out["slave_joint_limit_margin"]
        why["joint_limits_ok"] = (f"slave {m['joint']} {-m['min_rad'] * 1e3:.2f} mrad beyond its limit "
                                  f"at t = {m['t']:.2f} s" if m["min_rad"] < 0
                                  else "the virtual arm passed a limit")
    return why


def _check_values(name: str, out: dict[str, Any]) -> str:
    """The flange figures behind a Sec. VI check, position and orientation ("" if none)."""
    def mm_mrad(d: dict[str, Any], mm: str, mrad: str) -> str:
        return f"{d[mm]:.3f} mm / {d[mrad]:.3f} mrad"

    if name == "still_during_preview" and "preview" in out:
        return "slave " + mm_mrad(out["preview"], "slave_flange_motion_mm", "slave_flange_motion_mrad")
    if name == "slave_held_still" and out.get("slave_held"):
        held = out["slave_held"]
        return "; ".join(f"{k} {mm_mrad(held[k], 'flange_mm', 'flange_mrad')}"
                         for k in HELD_PHASES if k in held)
    if name == "rehearsal_within_0.5mm" and "rehearsal" in out:
        return "virtual " + mm_mrad(out["rehearsal"], "virtual_flange_drift_mm", "virtual_flange_drift_mrad")
    if name == "execution_within_1mm" and "execution" in out:
        return "slave " + mm_mrad(out["execution"], "slave_flange_drift_mm", "slave_flange_drift_mrad")
    return ""


#: The master phases in which the slave executes HOLD commands, each judged by ``slave_held_still``.
HELD_PHASES = ("HOLD", "PREVIEW", "REHEARSAL")


def _held_still(held: dict[str, Any]) -> bool:
    """The slave's flanges within :data:`HELD_LIMITS_MM_MRAD` in HOLD, PREVIEW and REHEARSAL,
    each from its own first held tick (HOLD from the slave's first HOLD command after the stop).

    Judges the phases the run has (False if none: a Sec. VI run stops before it previews).
    """
    lim_mm, lim_mrad = HELD_LIMITS_MM_MRAD
    spans = [held[k] for k in HELD_PHASES if k in held]
    return bool(spans) and all(h["flange_mm"] <= lim_mm and h["flange_mrad"] <= lim_mrad for h in spans)


def _safety_figures(L: dict[str, np.ndarray], cfg: Any, session: Any) -> dict[str, Any]:
    """True internal force, slip in the hands, SAFE_HOLD spans, final phase, link figures."""
    t = L["t"]
    settled = t >= cfg.grasp_duration
    out: dict[str, Any] = {}
    hx = L["h_r_true"][settled, 0]
    hx = hx[np.isfinite(hx)]
    sp = float(cfg.internal_force[0])
    out["true_internal_force"] = {
        "min": float(hx.min()) if hx.size else None, "max": float(hx.max()) if hx.size else None,
        "setpoint": sp}
    slip = 0.0
    obj, fl = L["object_slave"], L["flange_slave"]
    ok = settled & np.all(np.isfinite(obj.reshape(len(t), -1)), axis=1)
    if ok.any():
        k0 = int(np.flatnonzero(ok)[0])
        for a in range(2):
            rel = np.einsum("nji,nj->ni", fl[ok][:, a, :3, :3], obj[ok][:, :3, 3] - fl[ok][:, a, :3, 3])
            ref = np.linalg.inv(fl[k0, a]) @ obj[k0]
            slip = max(slip, float(np.linalg.norm(rel - ref[:3, 3], axis=1).max()))
    out["slip_mm"] = slip * 1e3
    spans = []
    sh = L["safe_hold"]
    cause = L.get("safe_hold_cause")
    for k in range(len(t)):
        if sh[k] != "NONE" and (k == 0 or sh[k] != sh[k - 1]):
            spans.append({"reason": str(sh[k]), "start": float(t[k]), "end": float(t[k])})
            if cause is not None and len(cause) == len(t) and str(cause[k]):
                spans[-1]["cause"] = str(cause[k])  # "force excursion" | "bad sensor" | ...
        if sh[k] != "NONE" and spans:
            spans[-1]["end"] = float(t[k] + cfg.dt)
    out["safe_hold"] = spans
    out["final_phase"] = str(L["phase"][-1]) if len(t) else None
    out["ends_in_safe_hold"] = bool(len(t)) and str(sh[-1]) != "NONE"
    rtt = L["rtt"][np.isfinite(L["rtt"])] if "rtt" in L else np.array([])
    out["link"] = {"round_trip_ms": {"median": float(np.median(rtt)) * 1e3 if rtt.size else None,
                                     "p99": float(np.percentile(rtt, 99)) * 1e3 if rtt.size else None},
                   "master": _link_of(session).stats.as_dict() if _link_of(session) else None}
    st = out["link"]["master"]
    if st:
        out["link"]["loss"] = st["lost"] / max(1, st["lost"] + st["received"])
    return out


def _link_of(session: Any) -> Any:
    return getattr(session, "master_link", None) or getattr(session, "link", None)


def run_teleop_task(task: TeleopTask, out_dir: Path, solver: str | None = None,
                    progress: bool = True, on_tick: Any = None,
                    realtime: bool = False, replay: bool = False) -> dict[str, Any]:
    """Run a teleoperation task headless, both stations in one process; write the outputs.

    ``on_tick(session)`` is called after every tick (a live viewer); ``realtime`` paces the ticks
    on the wall clock (a run someone watches), else they run as fast as possible.
    ``log.npz`` is written even when the run stops on an exception or Ctrl-C (the ticks run so
    far), and the exception is raised again after it. ``replay``: also write ``replay.html``
    (the command line's runs do; 2-10 s of a run's writing).
    """
    import time

    from tqdm import tqdm

    cfg = task.config
    if solver is not None:
        from dataclasses import replace

        if solver not in KNOWN_SOLVERS:
            raise InvalidInput(f"unknown solver {solver!r}; accepted values: {', '.join(KNOWN_SOLVERS)}")
        cfg = replace(cfg, solver=solver)
        task = replace(task, config=cfg)
    robot = load_robot(task.model)
    session = TeleopSession(robot, ScriptedMaster(list(task.master)), cfg, task.initial_q,
                            on_tick=on_tick, faults=task.faults)
    total = cfg.grasp_duration + task.duration
    t0 = time.perf_counter()
    out_dir.mkdir(parents=True, exist_ok=True)
    try:
        with tqdm(total=round(total, 2), unit="sim s", disable=not progress,
                  bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} sim s [{elapsed}<{remaining}]") as bar:
            L = session.run(task.duration, progress=sim_time_stepper(bar), realtime=realtime)
    except BaseException:
        write_log(session.arrays(), out_dir / "log.npz")
        raise
    return write_teleop_outputs(session, L, task, out_dir, time.perf_counter() - t0, replay=replay)


def write_teleop_outputs(session: Any, L: dict[str, np.ndarray], task: TeleopTask, out_dir: Path,
                         wall: float, extra: dict[str, Any] | None = None,
                         finish: Any = None, replay: bool = False) -> dict[str, Any]:
    """Summarise a session and write its outputs (:func:`qpctrl.io.outputs.write_run_outputs`):
    log.npz, summary.json, session.mcap, recorded.toml, the figures (and replay.html); return the
    summary (``"outputs"`` names what was written and what failed).

    Args:
        session: a :class:`TeleopSession` or a :class:`~qpctrl.teleop.master_station.MasterStation`.
        extra: more entries for summary.json (e.g. the transport's endpoints).
        finish: ``finish(summary)`` completes the summary before anything is written (the
            master's link checks).
        replay: also write ``replay.html`` (the viz extra).
    """
    from .recording import script_from_inputs, write_recorded_task

    summary = summarize_teleop(session, L, task, wall)
    if extra:
        summary.update(extra)
    if finish is not None:
        finish(summary)
    # every session records the operator's input as a [[master]] script that `qpctrl run` replays
    station = getattr(session, "master_station", session)
    files = []
    if "recorded_script" not in summary and getattr(station, "inputs", None):
        script = script_from_inputs(station.inputs, task.config.dt)
        duration = max(0.0, len(L["t"]) * task.config.dt - task.config.grasp_duration)
        summary["recorded_script"] = str(Path(out_dir) / "recorded.toml")
        files.append(Output("recorded.toml", lambda folder: write_recorded_task(
            folder / "recorded.toml", task.path, script, duration, name=f"{task.name}_recorded")))
    cfg = task.config
    written = write_run_outputs(
        Path(out_dir), L, summary, extra=files,
        figures=[Output("timeline.png", lambda folder: write_teleop_figures(L, folder, task.name, cfg)),
                 Output("selfmotion.png", lambda folder: _self_motion_figure(session, L, task, summary,
                                                                             folder))],
        replay=replay_output(L, task.model, cfg.threshold, f"qpctrl replay: {task.name}",
                             float(cfg.internal_force[0]), float(task.force_band)) if replay else None)
    summary["_log"] = L
    summary["_session"] = session
    summary["_outputs"] = written
    return summary


def _self_motion_figure(session: Any, L: dict[str, np.ndarray], task: TeleopTask,
                        summary: dict[str, Any], out_dir: Path) -> Path | None:
    """``selfmotion.png``: w along the stopped arm's self-motion at the HOLD (none without one).

    A figure that cannot be made (a map that cannot be traced) raises; the writer logs it and
    names it in the summary's ``outputs``, and the run's other outputs stand.
    """
    hold = summary.get("hold")
    if not hold:
        return None
    from ..selfmotion import plot_self_motion, self_motion_map

    k = int(np.searchsorted(L["t"], hold["t"]))
    q = L["q_virtual"][min(k, len(L["t"]) - 1)]
    arm = int(np.argmin(L["w_virtual"][min(k, len(L["t"]) - 1)]))
    auto = summary.get("auto_redundant_joint", {}).get("choices", [])
    if task.config.redundant_joint == "auto" and auto:  # the joint chosen at the stop
        joint = auto[0]["joint"]
    else:  # the joint in use at the stop (this robot's name, whatever the file wrote)
        station = getattr(session, "master_station", session)
        joint = session.robot.short_joint_names(arm)[int(station._default_joints[arm])]
    smap = self_motion_map(session.robot, q, arm, joint=joint)
    goal = suggest_goal(task.config.threshold)
    return Path(plot_self_motion(smap, task.config.threshold, out_dir / "selfmotion.png",
                                 w_goal=goal, title=f"{task.name}: arm {arm + 1} at the HOLD"))


def _joint_text(joint: Any, robot: Any) -> str:
    """``redundant_joint`` as the summary writes it: the file's name, or each arm's joint name
    (an index or a pair: ``"arm_right_3_joint / arm_left_3_joint"``)."""
    if joint == "default":
        return " / ".join(robot.default_redundant_joint)
    if isinstance(joint, str):
        return joint
    pair = joint if isinstance(joint, tuple | list) else (joint, joint)
    return " / ".join(robot.arm_joints[a][robot.redundant_joint_index(j, a)] for a, j in enumerate(pair))


def _setpoint_band(task: Any) -> float:
    """The force band [N] a task judges its internal force by: a Sec. VI file's, or a Sec. V
    file's (a :class:`TeleopTask` made from one), else the default for its setpoint."""
    band = getattr(task, "force_band", None)
    if band is None and getattr(task, "source", None) is not None:
        band = task.source.thresholds.force_band
    return float(band) if band is not None else default_force_band(tuple(task.config.internal_force))


def _rounded(v: Any) -> Any:
    """Floats (and a dict's float values) to 4 decimals, for the summary."""
    if isinstance(v, float):
        return round(v, 4)
    if isinstance(v, dict):
        return {k: _rounded(x) for k, x in v.items()}
    return v


def summary_lines(s: dict[str, Any]) -> list[str]:
    """The summary as a table for the terminal."""
    rows = [("phases", " -> ".join(f"{p['phase']} {p['start']:.1f}s" for p in s["phases"]))]
    joint = str(s.get("redundant_joint", "S3")).removeprefix("r_").removeprefix("l_")
    chosen = s.get("auto_redundant_joint", {}).get("choices", [])
    if joint == "auto" and chosen:  # the joint the last stop chose
        joint = str(chosen[-1]["joint"])
    if "hold" in s:
        rows.append(("HOLD entered", f"t = {s['hold']['t']:.2f} s, w = "
                     f"{s['hold']['w_virtual'][0]:.4f} / {s['hold']['w_virtual'][1]:.4f} "
                     f"(threshold {s['hold']['threshold']:g})"))
        fam = s["hold"].get("nearest_family")
        if fam is not None:
            rows.append(("nearest singular family", f"arm {fam['arm']}: {fam['family']} "
                         f"({fam['description']}), {fam['distance_rad']:.2f} rad away in joint space"))
            if "s3_escape" in fam:
                rows.append(("S3 self-motion escapes it", fam["s3_escape"]))
        else:
            g = s["hold"]["singularity"]
            rows.append(("singularity", f"arm {g['arm']}: sigma_min {g['sigma_min']:.4f}; "
                         f"{g['redundant_joint']} {'raises' if g['raises_w_forwards'] else 'lowers'} "
                         f"w turning forwards ({g['dw_dredundant']:+.4f} per rad)"))
    if "preview" in s:
        p = s["preview"]
        rows.append(("PREVIEW", f"virtual moved {p['virtual_joint_motion']:.1e} rad, slave flange "
                     f"{p['slave_flange_motion_mm']:.3f} mm / {p['slave_flange_motion_mrad']:.3f} mrad; "
                     f"ghost {joint} travel "
                     f"{max(p['ghost_redundant_travel']):.2f} rad"))
    for e in s.get("auto_redundant_joint", {}).get("choices", []):
        rows.append(("auto redundant joint", f"t = {e['t']:.2f} s: {e['reason']}"))
    lim_mm, lim_mrad = HELD_LIMITS_MM_MRAD
    for name, h in s.get("slave_held", {}).items():
        label = "slave held, settled" if name == "after_settle" else f"slave held in {name}"
        rows.append((label, f"{h['flange_mm']:.3f} mm / {h['flange_mrad']:.3f} mrad over "
                     f"{h['start']:.1f} .. {h['end']:.1f} s (limit {lim_mm:g} mm / {lim_mrad:g} mrad"
                     + (", from the slave's first HOLD command)" if name == "HOLD" else ")")))
    for e in s.get("suggestions", []):
        rows.append(("suggest", f"t = {e['t']:.2f} s: {e['message']}"))
    if "rehearsal" in s:
        r = s["rehearsal"]
        rows.append(("REHEARSAL", f"virtual flange drift {r['virtual_flange_drift_mm']:.3f} mm / "
                     f"{r['virtual_flange_drift_mrad']:.3f} mrad ({r['check']})"))
    if "execution" in s:
        e = s["execution"]
        rows.append(("EXECUTION", f"slave flange drift {e['slave_flange_drift_mm']:.3f} mm / "
                     f"{e['slave_flange_drift_mrad']:.3f} mrad; end error {joint} "
                     f"{e['slave_end_redundant_error_rad']:.4f} rad, all joints "
                     f"{e['slave_end_error_rad']:.4f} rad (squeezed grasp); "
                     f"w = {e['w_slave_end'][0]:.3f} / {e['w_slave_end'][1]:.3f}"))
    f = s["internal_force"]
    if f["min"] is not None:
        rows.append(("internal force", f"{f['min']:.2f} .. {f['max']:.2f} N (setpoint {f['setpoint']:g} "
                     f"+/- {f['band']:g} N)"))
    else:
        rows.append(("internal force", "no finite wrist reading after the grasp"))
    rows.append(("joint limits", "never exceeded" if s["joint_limits_ok"] else "EXCEEDED"))
    rows.append(("slave tick", f"median {s['solver_tick_us']['median']:.0f} us, "
                 f"p99 {s['solver_tick_us']['p99']:.0f} us"))
    tf = s["true_internal_force"]
    if tf["min"] is not None:
        rows.append(("true internal force", f"{tf['min']:.2f} .. {tf['max']:.2f} N (simulator contacts)"))
    rows.append(("slip in the hands", f"{s['slip_mm']:.3f} mm"))
    for span in s["safe_hold"]:
        rows.append(("SAFE_HOLD", f"{span.get('cause', span['reason'].lower())} "
                     f"{span['start']:.2f} .. {span['end']:.2f} s"))
    rt = s["link"]["round_trip_ms"]
    if rt["median"] is not None:
        rows.append(link_row(s))
    rows.extend(degraded_lines(s.get("degraded", {})))
    if not s.get("simulation_stable", {"ok": True})["ok"]:
        rows.append(("simulation", s["simulation_stable"]["reason"]))
    return format_summary(rows, s["checks"], s["result"]).splitlines()
