"""The stations as two real-time processes over Zenoh (``qpctrl slave`` / ``qpctrl master``).

:func:`run_slave` runs the :class:`~qpctrl.teleop.slave_station.SlaveStation` at the control rate on its
own clock, listening on a Zenoh endpoint; it holds safely until a master appears, enters
SAFE_HOLD when the master falls silent, and stops when the master ends the session or on SIGTERM /
SIGINT, writing its outputs in every case. :func:`run_master` connects, waits for the slave's
first report, runs the :class:`~qpctrl.teleop.master_station.MasterStation` with the task's script (or
a live device), tells the slave when the script is over, and writes the same outputs as
``qpctrl run`` plus the link's round trip and loss.

Over a network the link's delay is the network's own: ``[link].delay`` and ``jitter`` simulate a
link in one process only and are set to zero here.

The link: with ``tls`` (a key folder of ``qpctrl keys new``) the stations use Zenoh's mutual TLS,
and the master's Hello carries its certificate; without, the endpoints must be on loopback (or
``insecure``, recorded in the summaries). Either way the slave admits only the messages of the
one master that owns its session (:mod:`qpctrl.teleop.admission`) and counts the rest by reason.
"""

from __future__ import annotations

import logging
import signal
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from ..io.outputs import write_run_outputs
from ..io.telemetry import (
    _safe_hold_check,
    _setpoint_reached,
    degraded_summary,
    simulation_stability,
    write_log,
)
from ..robot import load_robot
from ..sim.slave import MujocoSlave
from .config import TeleopConfig
from .drive import Interrupted, StopFlag, drive
from .link import Link, ZenohTransport, check_endpoint
from .master_station import MasterStation
from .slave_station import SlaveStation

__all__ = ["run_slave", "run_master", "StopFlag", "slave_summary", "Interrupted", "open_keys"]

log = logging.getLogger("qpctrl")


def open_keys(tls: Any, station: str, endpoints: tuple[tuple[str, str | None], ...],
              insecure: bool) -> Any:
    """Check the endpoints against the link's rules (:func:`~qpctrl.teleop.link.check_endpoint`)
    and load ``station``'s keys from the folder ``tls`` (None: no keys)."""
    for name, ep in endpoints:
        if ep is not None:
            check_endpoint(name, ep, tls is not None, insecure)
    if tls is None:
        return None
    from .security import load_key_dir

    return load_key_dir(tls, station)


def _link_security(keys: Any, insecure: bool) -> dict[str, Any]:
    return {"tls": keys is not None, "ca": str(keys.ca) if keys is not None else None,
            "insecure": bool(insecure)}


def _network_config(cfg: TeleopConfig) -> TeleopConfig:
    return replace(cfg, delay=0.0, jitter=0.0, loss=0.0)


def slave_summary(station: SlaveStation, L: dict[str, np.ndarray], task: Any, reason: str) -> dict[str, Any]:
    """The slave's summary: SAFE_HOLD spans with their reasons, true internal force, link counts."""
    t = L["t"]
    sh = L["safe_hold"]
    spans: list[dict[str, Any]] = []
    for k in range(len(t)):
        if sh[k] != "NONE" and (k == 0 or sh[k] != sh[k - 1]):
            spans.append({"reason": str(sh[k]), "start": float(t[k]), "end": float(t[k])})
        if sh[k] != "NONE" and spans:
            spans[-1]["end"] = float(t[k])
    hx = L["h_r_true"][:, 0] if len(t) else np.array([])
    hx = hx[np.isfinite(hx)]
    # a service: the master's end of the session, a signal or the time limit is a clean stop
    clean = reason == "master ended the session" or reason.startswith("signal") or reason == "time limit"
    checks = {"outputs_written": True, "stopped_cleanly": clean}
    gate = getattr(station.link, "gate", None)
    reasons = {} if clean else {"stopped_cleanly": f"stopped: {reason}"}
    # the slave's own judgement of the run (issue 19: an honest result): the simulation stayed
    # physical, the grasp reached its setpoint, no SAFE_HOLD (a fault run: not most of it)
    cfg = station.cfg
    sp = float(cfg.internal_force[0])
    weight = 9.81 * float(getattr(station.slave, "object_mass", 0.0) or 0.0)
    stable, why, _, _ = simulation_stability(L["q_slave"], L["qdot_slave"], L.get("h_r_true"),
                                             L.get("object_slave"), sp, weight)
    checks["simulation_stable"] = stable
    if why:
        reasons["simulation_stable"] = why
    t_grasp = (station._grasp_start if station._grasp_start is not None else np.inf) + cfg.grasp_duration
    after = t >= t_grasp
    from .scenario import _setpoint_band

    band = _setpoint_band(task)
    judged = {"force_setpoint_reached": _setpoint_reached(L["h_r"][after, 0], L["h_r_true"][after, 0]
                                                          if len(t) else None, sp, band),
              # the slave's own faults: a LINK hold is its master's absence (a killed or lost
              # master), its designed response, listed in the spans and judged on the master
              "no_safe_hold": _safe_hold_check(np.where(np.asarray(sh) == "LINK", "NONE", sh), t,
                                               t_grasp, bool(task.faults), cfg.dt,
                                               L.get("safe_hold_cause"))}
    for name, c in judged.items():
        checks[name] = bool(c["ok"])
        if c["reason"]:
            reasons[name] = c["reason"]
    out = {"result": "PASSED" if all(checks.values()) else "FAILED", "station": "slave",
           "task": task.name, "stopped": reason, "ticks": int(len(t)),
           # ticks whose master command was late or lost, played with the last one again
           "extrapolated_ticks": int(station.extrapolated),
           "safe_hold": spans, "events": [{"t": round(a, 3), "event": b} for a, b in station.events],
           "true_internal_force": {"min": float(hx.min()) if hx.size else None,
                                   "max": float(hx.max()) if hx.size else None,
                                   "last": float(hx[-1]) if hx.size else None},
           "link": station.link.stats.as_dict(),
           # every message not let in, by reason: by the link's admission (owner, seal, order)
           # and by the station's check of the values (qpctrl.teleop.admission)
           "refused": {"admission": dict(gate.refused) if gate is not None else {},
                       "values": dict(station.refused),
                       "total": (sum(gate.refused.values()) if gate is not None else 0)
                       + sum(station.refused.values())},
           "masters_bound": gate.binds if gate is not None else None,
           "checks": [{"name": k, "passed": v, **({"reason": reasons[k]} if k in reasons and not v else {})}
                      for k, v in checks.items()]}
    if "degraded_level" in L and len(t):
        out["degraded"] = degraded_summary(t, L["degraded_level"], L["degraded_residual"],
                                           L["degraded_joints"])
    cause = L.get("safe_hold_cause")
    if cause is not None and len(cause) == len(t):
        for span in spans:
            k = int(np.searchsorted(t, span["start"]))
            if k < len(t) and str(cause[k]):
                span["cause"] = str(cause[k])
    if len(t) > 2:
        period = np.diff(L["wall"]) if "wall" in L else np.diff(t)
        out["loop_period_ms"] = {"median": float(np.median(period)) * 1e3,
                                 "p99": float(np.percentile(period, 99)) * 1e3,
                                 "max": float(period.max()) * 1e3}
    return out


def run_slave(task: Any, listen: str, out_dir: Path, key: str = "qpctrl",
              max_time: float | None = None, tls: Any = None, insecure: bool = False) -> dict[str, Any]:
    """Run the slave station in real time until the master ends the session, or SIGTERM/SIGINT.

    Args:
        task: a :class:`~qpctrl.teleop.scenario.TeleopTask`.
        listen: the Zenoh endpoint to listen on, ``tcp/127.0.0.1:PORT``.
        out_dir: where log.npz and summary.json go.
        max_time: stop after this long on the slave's clock [s] (None: no limit).
        tls: the key folder (``qpctrl keys new``): mutual TLS, and only a master certificate of
            its CA may own the session; None: loopback only (or ``insecure``).
        insecure: allow a plain tcp/ endpoint off loopback (recorded in the summary).

    Raises:
        InvalidInput: an endpoint the rules refuse; LinkError: Zenoh cannot open it.
    """
    from .admission import Gatekeeper

    keys = open_keys(tls, "slave", (("listen", listen),), insecure)
    cfg = _network_config(task.config)
    # the endpoint first: a busy or foreign one fails before the robot is loaded
    link = Link(ZenohTransport("slave", listen=listen, key=key, tls=keys), cfg.resend_after,
                clock=ZenohTransport.clock, gate=Gatekeeper(keys.ca if keys is not None else None))
    try:
        robot = load_robot(task.model)
        slave = MujocoSlave(task.initial_q, model=task.model, timestep=cfg.physics_dt,
                            object_mass=cfg.object_mass)
    except BaseException:
        link.close()
        raise
    station = SlaveStation(robot, slave, cfg, link, task.faults, cfg.sensors)
    reason = "stopped"
    walls: list[float] = []
    log.info("slave listening on %s (key %s)", listen, key)
    t0 = time.monotonic()
    ended_at: list[float] = []

    def tick(k: int) -> str | None:
        t = time.monotonic() - t0  # the slave's clock is the wall clock
        walls.append(t)
        station.step(t)
        if station.ended and not ended_at:
            ended_at.append(t)
        if ended_at and t - ended_at[0] > 0.3:  # let the acks get out
            return "master ended the session"
        if max_time is not None and t >= max_time:
            return "time limit"
        return None

    try:
        with StopFlag() as stop:
            reason = drive(tick, cfg.dt, realtime=True, stop=stop).reason
    finally:
        L = station.arrays()
        L["wall"] = np.array(walls[:len(L["t"])])
        try:
            summary = slave_summary(station, L, task, reason)
            summary["link_security"] = _link_security(keys, insecure)
            # the slave's outputs: its log and summary (no figures: the master draws them)
            write_run_outputs(out_dir, L, summary)
        finally:
            link.close()
    return summary


def run_master(task: Any, connect: str, out_dir: Path, device: Any = None, key: str = "qpctrl",
               wait: float = 30.0, progress: Any = None, tls: Any = None,
               insecure: bool = False, replay: bool = False) -> dict[str, Any]:
    """Run the master station in real time against a slave over Zenoh; write the outputs.

    Args:
        task: a :class:`~qpctrl.teleop.scenario.TeleopTask`.
        connect: the slave's Zenoh endpoint, ``tcp/127.0.0.1:PORT``.
        out_dir: output folder (the same outputs as ``qpctrl run``).
        device: a master device (default: the task's ``[[master]]`` script).
        wait: give up when no slave has reported after this long [s].
        progress: optional ``f(dt)`` called every tick.
        tls: the key folder (``qpctrl keys new``); None: loopback only (or ``insecure``).
        replay: also write ``replay.html`` (``qpctrl master`` does).

    Raises:
        QpctrlError: no slave answered within ``wait``, or the slave is taken by another master.
        Interrupted: SIGINT or SIGTERM; the outputs are written first.
    """
    from ..errors import QpctrlError
    from .devices.scripted import ScriptedMaster
    from .scenario import write_teleop_outputs
    from .security import Sealer

    keys = open_keys(tls, "master", (("connect", connect),), insecure)

    cfg = _network_config(task.config)
    robot = load_robot(task.model)
    if device is not None:
        master = device
    elif task.source is not None:  # a Sec. V file: the timeline is the operator
        from .devices.timeline import TimelineMaster

        master = TimelineMaster(task.source, cfg.K_a)
    else:
        master = ScriptedMaster(list(task.master))
    grasp_end = cfg.grasp_duration
    losses = tuple(f for f in task.faults if f.kind == "link_loss")

    def blocked(t: float) -> bool:
        return any(f.active(t - grasp_end) for f in losses)

    link = Link(ZenohTransport("master", connect=connect, key=key, tls=keys), cfg.resend_after,
                blocked=blocked if losses else None, clock=ZenohTransport.clock, sealer=Sealer(keys))
    station = MasterStation(robot, master, cfg, task.initial_q, link, task.faults, background=True)
    reason = "script finished"
    t_start = time.perf_counter()
    try:
        with StopFlag() as stop:
            t_wait = time.monotonic()
            taken_since: float | None = None
            # wait for the slave's report naming this master its owner (the link sends the Hello)
            while not station.link.owns_peer:
                now = time.monotonic() - t_wait
                station.link.receive(now)
                if station.link.owner not in (None, 0, station.link.session):
                    taken_since = now if taken_since is None else taken_since
                    if now - taken_since > 1.0:
                        raise QpctrlError(f"the slave on {connect} is taken: another master "
                                          f"(session {station.link.owner:08x}) owns its session")
                if now > wait:
                    raise QpctrlError(f"no slave answered on {connect} within {wait:g} s "
                                      "(start `qpctrl slave TASK --listen ...` first"
                                      + (", with keys of the same CA" if keys is not None else "") + ")")
                if stop:
                    raise Interrupted(stop.signal or signal.SIGINT)
                time.sleep(0.01)
            station.link.last_valid = None
            t0 = time.monotonic()
            n = int(round((grasp_end + task.duration) / cfg.dt))

            def tick(k: int) -> str | None:
                station.step(k * cfg.dt)  # real time: tick k runs at t0 + k dt on the wall clock
                if station.last_input is not None and station.last_input.quit:
                    return "operator quit"
                return None

            run = drive(tick, cfg.dt, realtime=True, max_ticks=n, limit_reason="script finished",
                        progress=progress, stop=stop)
            reason = run.reason
            # tell the slave; wait (bounded) for the acknowledgement
            t_end = run.ticks * cfg.dt
            station.finish(t_end)
            deadline = time.monotonic() + 2.0
            while station.link.unacknowledged and time.monotonic() < deadline:
                now = t_end + (time.monotonic() - t0 - t_end)
                station.link.receive(now)
                station.link.service(now)
                time.sleep(cfg.dt)
    except BaseException:
        try:  # the log of the ticks run so far; the link closed whatever happens (or Zenoh's
            write_log(station.arrays(), out_dir / "log.npz")  # threads keep the process alive)
        finally:
            station.close()
            link.close()
        raise
    station.close()
    L = station.arrays()
    extra = {"transport": {"kind": "zenoh", "connect": connect, "key": key,
                           **_link_security(keys, insecure)}, "stopped": reason}
    def finish(summary: dict[str, Any]) -> None:
        _finish_master_summary(summary, station.link)

    try:
        if task.source is not None:
            summary = _write_timeline_outputs(station, L, task, out_dir, time.perf_counter() - t_start,
                                              extra, finish, replay)
        else:
            summary = write_teleop_outputs(station, L, task, out_dir, time.perf_counter() - t_start, extra,
                                           finish, replay)
    finally:
        link.close()
    if stop.signal is not None:
        raise Interrupted(stop.signal, summary)
    return summary


def _finish_master_summary(summary: dict[str, Any], link: Link) -> None:
    """Add the link's stalls and the check that the slave followed this master (it named this
    master its owner in every report after the handshake), before the summary is written."""
    gaps = [g for _, g in link.gaps]
    summary["link_stalls"] = {"count": len(gaps), "longest_ms": max(gaps) * 1e3 if gaps else 0.0,
                              "total_ms": sum(gaps) * 1e3, "threshold_ms": link.gap * 1e3}
    ok = link.bound and link.reports_not_owned == 0
    checks = summary.setdefault("checks", [])
    if checks and "limit" in checks[0]:  # a Sec. V summary: numbers against a limit
        checks.append({"name": "slave_followed_this_master", "passed": ok,
                       "value": float(link.reports_not_owned if link.bound else -1), "limit": 0.0,
                       "unit": "slave reports naming another owner (-1: never accepted)"})
    else:
        checks.append({"name": "slave_followed_this_master", "passed": ok,
                       "value": f"{link.reports_not_owned} slave reports named another owner or none"
                       if link.bound else "the slave never accepted this master"})
    summary["passed"] = all(c["passed"] for c in summary["checks"])
    summary["result"] = "PASSED" if summary["passed"] else "FAILED"


def _write_timeline_outputs(station: MasterStation, L: dict[str, np.ndarray], task: Any, out_dir: Path,
                            wall: float, extra: dict[str, Any], finish: Any = None,
                            replay: bool = False) -> dict[str, Any]:
    """A Sec. V run's outputs from the master's log (the slave's state as reported back)."""
    from ..io.figures import write_figures
    from ..io.outputs import Output, replay_output
    from ..io.telemetry import summarize
    from .redundancy_experiment import experiment_log_from

    src = task.source
    mass = src.object_mass
    log = experiment_log_from(L, station.robot, src, mass)
    log["solver"] = np.array(task.config.solver)
    summary = summarize(log, src, wall)
    rtt = L["rtt"][np.isfinite(L["rtt"])]
    st = station.link.stats.as_dict()
    summary["link"] = {"round_trip_ms": {"median": float(np.median(rtt)) * 1e3 if rtt.size else None,
                                         "p99": float(np.percentile(rtt, 99)) * 1e3 if rtt.size else None},
                       "master": st, "loss": st["lost"] / max(1, st["lost"] + st["received"])}
    summary.update(extra)
    if finish is not None:
        finish(summary)
    figures = Output("figures", lambda folder: write_figures(log, folder, summary))
    summary["_outputs"] = write_run_outputs(
        out_dir, log, summary, figures=[figures],
        replay=replay_output(log, task.model, src.thresholds.manipulability, f"qpctrl replay: {task.name}",
                             float(src.control.internal_force[0]), float(src.thresholds.force_band))
        if replay else None)
    summary["_log"] = log
    summary["_session"] = station
    return summary


def run_teleop_live(task: Any, device: Any, out_dir: Path, realtime: bool = True,
                    max_time: float | None = None, on_tick: Any = None,
                    status: Any = None, replay: bool = False) -> dict[str, Any]:
    """A live-device session, both stations in one process; records the operator's input.

    Runs until the operator quits (``MasterInput.quit``), ``max_time`` [s] of master time after
    the grasp, or SIGTERM/SIGINT; then writes the outputs of ``qpctrl run`` and
    ``recorded.toml``: the task file with the operator's input as its ``[[master]]`` script.

    Args:
        task: a :class:`~qpctrl.teleop.scenario.TeleopTask` (its script is not used).
        device: the master device.
        realtime: pace the loop at the control rate (False: as fast as possible, for tests).
        on_tick: called with the session after every tick (the live viewer).
        status: called with the session about once a second (a status line).
        replay: also write ``replay.html`` (``qpctrl teleop`` does).
    """
    from .scenario import write_teleop_outputs
    from .session import TeleopSession

    cfg = task.config
    robot = load_robot(task.model)
    session = TeleopSession(robot, device, cfg, task.initial_q, on_tick=on_tick, faults=task.faults)
    t_start = time.perf_counter()
    reason = "time limit"
    next_status = [0.0]
    out_dir.mkdir(parents=True, exist_ok=True)

    def tick(k: int) -> str | None:
        session.step()
        if session.last_input is not None and session.last_input.quit:
            return "operator quit"
        if max_time is not None and session.t - cfg.grasp_duration >= max_time - 1e-9:
            return "time limit"
        if status is not None and session.t >= next_status[0]:
            status(session)
            next_status[0] += 1.0
        return None

    try:
        with StopFlag() as stop:
            reason = drive(tick, cfg.dt, realtime=realtime, stop=stop).reason
    except BaseException:
        write_log(session.arrays(), out_dir / "log.npz")  # the ticks run so far
        raise
    L = session.arrays()
    extra = {"stopped": reason}
    return write_teleop_outputs(session, L, task, out_dir, time.perf_counter() - t_start, extra,
                                replay=replay)
