"""Run telemetry: the ``log.npz`` arrays, the figures that matter (``summary.json``), the table.

``log.npz`` keys (N control ticks; arm 1 first everywhere):

==================  ============  ==========================================================
``t``               (N,)          master time since the run start [s]
``phase``           (N,)          master-side phase: grasp, hold, redundancy, cooperative
``phase_slave``     (N,)          the phase the slave was executing (delayed by the link)
``q_virtual``       (N, 2n)       virtual twin's joint angles [rad]
``q_slave``         (N, 2n)       measured slave joint angles [rad]
``qdot_slave``      (N, 2n)       measured slave joint rates [rad/s]
``qdot_cmd``        (N, 2n)       joint rates commanded to the slave servos [rad/s]
``w_slave``         (N, 2)        manipulability of each slave arm [m, rad]
``w_virtual``       (N, 2)        manipulability of each virtual arm
``h_r``             (N, 6)        measured internal wrench in Sigma_a [N, N m]
``h_r_des``         (N, 6)        its setpoint h_r,d
``h_a``             (N, 6)        measured external wrench the arms apply, world axes [N, N m]
``s3_rate_cmd``     (N, 2)        the operator's redundant-axis rate command [rad/s]
``flange_slave``    (N, 2, 4, 4)  world_T_flange of both slave arms (from measured q)
``object_slave``    (N, 4, 4)     the simulated object's pose (ground truth)
``status``          (N,)          the slave controller's tick status
``tick_time``       (N,)          slave controller step time [s]
``joint_names``     (2n,)         ``lower``, ``upper`` (2n,) limits [rad]; scalars ``dt``,
                                  ``delay``, ``object_mass``; ``redundant_index`` (2,)
==================  ============  ==========================================================
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

__all__ = ["summarize", "write_log", "write_summary", "summary_table", "format_summary", "link_row",
           "phase_spans", "flange_drift"]

GRAVITY = 9.81
_log = logging.getLogger("qpctrl")


def write_log(log: dict[str, np.ndarray], path: Path, mcap: bool = True,
              session_log: dict[str, np.ndarray] | None = None) -> Path:
    """Write ``log`` as ``path`` (``log.npz``) and, with ``mcap``, ``session.mcap`` beside it.

    Args:
        log: the run's columns (the table above).
        path: the ``.npz`` file.
        mcap: also write ``session.mcap`` (ROS 2 messages, :mod:`qpctrl.io.mcap_writer`) when the
            ``mcap`` extra is installed; without it only ``log.npz`` is written (logged at INFO).
        session_log: more columns for ``session.mcap`` only (a Sec. V run's station log: the
            wrist sensors, the ghost), under those of ``log``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **log)  # type: ignore[arg-type]
    if mcap:
        try:
            from .mcap_writer import write_session_mcap

            write_session_mcap({**(session_log or {}), **log}, path.with_name("session.mcap"))
        except ImportError as err:
            _log.info("session.mcap not written: %s", err)
    return path


def phase_spans(t: np.ndarray, phase: np.ndarray, dt: float) -> list[dict[str, Any]]:
    """Consecutive runs of one phase: [{phase, start, end}] [s]."""
    spans: list[dict[str, Any]] = []
    for i, p in enumerate(phase):
        if spans and spans[-1]["phase"] == p:
            spans[-1]["end"] = float(t[i] + dt)
        else:
            spans.append({"phase": str(p), "start": float(t[i]), "end": float(t[i] + dt)})
    return spans


def _interval(mask: np.ndarray) -> slice:
    idx = np.flatnonzero(mask)
    if idx.size == 0:
        return slice(0, 0)
    return slice(int(idx[0]), int(idx[-1]) + 1)


def flange_drift(flanges: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Max position [m] and orientation [rad] departure of each arm's flange from ``ref``."""
    dp = np.linalg.norm(flanges[:, :, :3, 3] - ref[None, :, :3, 3], axis=2).max(axis=0)
    dr = np.array([max(float(np.linalg.norm(pin.log3(ref[a, :3, :3].T @ F[a, :3, :3])))
                       for F in flanges) for a in range(2)])
    return dp, dr


def _force_stats(h: np.ndarray, hd: np.ndarray) -> dict[str, Any]:
    err = h - hd
    return {
        "min": float(h[:, 0].min()), "max": float(h[:, 0].max()),
        "max_abs_error": float(np.abs(err[:, 0]).max()),
        "rms_error": float(np.sqrt(np.mean(err[:, 0] ** 2))),
        "max_abs_other_force": float(np.abs(err[:, 1:3]).max()),
        "max_abs_moment": float(np.abs(err[:, 3:]).max()),
    }


def summarize(log: dict[str, np.ndarray], task: Any, wall_time: float | None = None) -> dict[str, Any]:
    """The figures that matter, with pass/fail against the task's thresholds.

    Interval (i) (the paper's Figs. 9-10) is the slave's redundancy motion: from its first to its
    last ``REDUNDANCY`` tick. Drift is measured from the flange poses at the start of (i).
    The summary has a top-level ``"result": "PASSED" | "FAILED"`` and ``checks``, a list of
    ``{name, passed, value, limit, unit}``.
    """
    t, dt = log["t"], float(log["dt"])
    ph = log["phase_slave"]
    th = task.thresholds
    motion = _interval(ph == "REDUNDANCY")
    held = _interval(t >= float(log["grasp_duration"]) + float(log["delay"]))
    out: dict[str, Any] = {"task": task.name, "task_file": str(task.path),
                           "simulated_time": float(t[-1] + dt), "ticks": int(t.size),
                           "control_dt": dt, "link_delay": float(log["delay"])}
    if wall_time is not None:
        out["wall_time"] = float(wall_time)
    out["phases"] = phase_spans(t, log["phase"], dt)
    checks: dict[str, dict[str, Any]] = {}
    setpoint_x = float(task.control.internal_force[0])
    if motion.stop > motion.start:
        sl = motion
        out["interval_i"] = {"start": float(t[sl.start]), "end": float(t[sl.stop - 1] + dt)}
        fs = _force_stats(log["h_r"][sl], log["h_r_des"][sl])
        out["internal_force_during_motion"] = fs
        checks["internal_force_band"] = {"value": fs["max_abs_error"], "limit": th.force_band,
                                         "unit": "N", "ok": fs["max_abs_error"] <= th.force_band}
        # the internal components besides x_a: controlled to 0 by force, or left to the grasp
        # when held by relative position; either way the object must not be twisted or sheared
        checks["internal_other_force"] = {"value": fs["max_abs_other_force"], "limit": th.other_force,
                                          "unit": "N", "ok": fs["max_abs_other_force"] <= th.other_force}
        checks["internal_moment"] = {"value": fs["max_abs_moment"], "limit": th.moment,
                                     "unit": "N m", "ok": fs["max_abs_moment"] <= th.moment}
        ref = log["flange_slave"][sl.start]
        dp, dr = flange_drift(log["flange_slave"][sl], ref)
        out["flange_drift_during_motion"] = {"position": dp.tolist(), "orientation": dr.tolist()}
        checks["flange_position_drift"] = {"value": float(dp.max()), "limit": th.drift_position,
                                           "unit": "m", "ok": bool(dp.max() <= th.drift_position)}
        checks["flange_orientation_drift"] = {"value": float(dr.max()),
                                              "limit": th.drift_orientation, "unit": "rad",
                                              "ok": bool(dr.max() <= th.drift_orientation)}
        j = log["redundant_index"]
        qj = log["q_slave"][sl][:, j] - log["q_slave"][sl.start, j]
        out["redundant_travel"] = {"joint": str(task.control.redundant_joint),
                                   "plus": qj.max(axis=0).tolist(), "minus": qj.min(axis=0).tolist()}
    if held.stop > held.start:
        sl = held
        out["internal_force_after_grasp"] = _force_stats(log["h_r"][sl], log["h_r_des"][sl])
        still = (ph[sl] != "REDUNDANCY") & (np.abs(log["s3_rate_cmd"][sl]).sum(axis=1) == 0) & \
            (np.abs(log["twist_cmd"][sl]).sum(axis=1) == 0)
        if still.any():
            hz = log["h_a"][sl][still, 2]
            mg = float(log["object_mass"]) * GRAVITY
            out["object_weight"] = {"h_a_z_mean": float(hz.mean()), "m_g": mg,
                                    "relative_error": float(abs(hz.mean() - mg) / mg)}
    q, lo, hi = log["q_slave"], log["lower"], log["upper"]
    margin = np.minimum(q - lo, hi - q)
    worst = np.unravel_index(int(np.argmin(margin)), margin.shape)
    out["joint_limit_margin"] = {"min": float(margin.min()),
                                 "joint": str(log["joint_names"][worst[1]]),
                                 "at": float(t[worst[0]])}
    checks["joint_limits"] = {"value": float(margin.min()), "limit": 0.0, "unit": "rad",
                              "ok": bool(margin.min() >= 0.0)}
    w = log["w_slave"]
    out["min_manipulability"] = w.min(axis=0).tolist()
    tt = log["tick_time"] * 1e6
    out["solver"] = {"name": str(task.control.solver) if "solver" not in log else str(log["solver"]),
                     "tick_us_median": float(np.median(tt)), "tick_us_p99": float(np.percentile(tt, 99)),
                     "tick_us_max": float(tt.max())}
    st = log["status"]
    out["status_counts"] = {str(s): int((st == s).sum()) for s in np.unique(st)}
    out["setpoint_x"] = setpoint_x
    if "h_r_true" in log and held.stop > held.start:
        hx = log["h_r_true"][held, 0]
        out["true_internal_force"] = {"min": float(np.nanmin(hx)), "max": float(np.nanmax(hx))}
    if "safe_hold" in log:
        out["safe_hold_ticks"] = int((log["safe_hold"] != "NONE").sum())
    out["checks"] = [{"name": k, "passed": bool(c["ok"]), "value": c["value"], "limit": c["limit"],
                      "unit": c["unit"]} for k, c in checks.items()]
    out["passed"] = all(c["ok"] for c in checks.values())
    return {"result": "PASSED" if out["passed"] else "FAILED", **out}


def write_summary(summary: dict[str, Any], path: Path) -> Path:
    path = Path(path)
    path.write_text(json.dumps(summary, indent=2) + "\n")
    return path


def summary_table(s: dict[str, Any]) -> str:
    """A plain-text table of the summary for the terminal."""
    rows: list[tuple[str, str, str]] = []
    f = s.get("internal_force_during_motion")
    if f:
        rows.append(("internal force x_a during (i) [N]", f"{f['min']:.2f} .. {f['max']:.2f}",
                     f"setpoint {s['setpoint_x']:.1f}, max |err| {f['max_abs_error']:.2f}"))
        rows.append(("other internal components [N, N m]",
                     f"{f['max_abs_other_force']:.3f}, {f['max_abs_moment']:.4f}", "max |err|"))
    d = s.get("flange_drift_during_motion")
    if d:
        rows.append(("flange drift during (i) [mm]",
                     " / ".join(f"{1e3 * v:.3f}" for v in d["position"]), "arm 1 / arm 2"))
        rows.append(("flange drift during (i) [mrad]",
                     " / ".join(f"{1e3 * v:.3f}" for v in d["orientation"]), "arm 1 / arm 2"))
    r = s.get("redundant_travel")
    if r:
        rows.append((f"{r['joint']} travel [rad]",
                     " / ".join(f"+{p:.3f} {m:.3f}" for p, m in zip(r["plus"], r["minus"], strict=True)),
                     "arm 1 / arm 2"))
    w = s.get("object_weight")
    if w:
        rows.append(("h_a,z held still [N]", f"{w['h_a_z_mean']:.3f}",
                     f"m g = {w['m_g']:.3f} ({100 * w['relative_error']:.2f} %)"))
    j = s["joint_limit_margin"]
    rows.append(("min joint-limit margin [rad]", f"{j['min']:.3f}", f"{j['joint']} at {j['at']:.2f} s"))
    rows.append(("min manipulability", " / ".join(f"{v:.4f}" for v in s["min_manipulability"]),
                 "arm 1 / arm 2"))
    sv = s["solver"]
    rows.append((f"tick time ({sv['name']}) [us]", f"{sv['tick_us_median']:.0f}",
                 f"p99 {sv['tick_us_p99']:.0f}, max {sv['tick_us_max']:.0f}"))
    rows.append(("status", ", ".join(f"{k} {v}" for k, v in s["status_counts"].items()), ""))
    if "link" in s or "link_delay" in s:
        rows.append((*link_row(s), ""))
    head = f"{s['task']}: {s['simulated_time']:.2f} s simulated"
    if "wall_time" in s:
        head += f" in {s['wall_time']:.1f} s"
    return format_summary([(a, f"{b}  {c}".rstrip()) for a, b, c in rows], s["checks"], s["result"],
                          head=head)


def link_row(s: dict[str, Any]) -> tuple[str, str]:
    """The summary's link line: over a network the round trip measured between the stations'
    loops; in one process the simulated delay (``[link].delay``), which is not a measurement."""
    link = s.get("link", {})
    loss = 100 * float(link.get("loss", 0.0) or 0.0)
    rt = link.get("round_trip_ms", {})
    if s.get("transport", {}).get("kind") not in (None, "in-process"):
        return ("link round trip", f"median {rt['median']:.2f} ms, p99 {rt['p99']:.2f} ms "
                f"(measured between the stations' loops), loss {loss:.1f} %")
    delay = s.get("delay", s.get("link_delay"))
    text = "in process" if delay is None else \
        f"in process, simulated delay {1e3 * float(delay):.0f} ms each way"
    return ("link", text + f", loss {loss:.1f} %")


def _check_detail(c: dict[str, Any]) -> str:
    v = c.get("value")
    if isinstance(v, (int, float)) and not isinstance(v, bool) and "limit" in c:
        return f"{v:.4g} vs limit {c['limit']:.4g} {c.get('unit', '')}".rstrip()
    return str(v) if v not in (None, "", False, True) else ""


def format_summary(rows: list[tuple[str, str]], checks: list[dict[str, Any]], result: str,
                   head: str | None = None) -> str:
    """The one summary printer of every task file (Sec. V and Sec. VI alike).

    Args:
        rows: (label, text) of the run's figures, in order.
        checks: the summary's ``checks`` (``name``, ``passed``, and ``value`` with ``limit`` and
            ``unit``, or a ``value`` text), one line each: ``check NAME  pass`` or ``FAIL``.
        result: ``"PASSED"`` or ``"FAILED"``, the last line with the count of checks passed.
        head: a first line (the task and its times), or None.

    Returns:
        The table as text, two columns aligned.
    """
    lines = list(rows)
    for c in checks:
        detail = _check_detail(c)
        lines.append((f"check {c['name']}", ("pass" if c["passed"] else "FAIL")
                      + (f" ({detail})" if detail else "")))
    n_ok = sum(bool(c["passed"]) for c in checks)
    lines.append(("result", f"{result} ({n_ok} of {len(checks)} checks passed)"))
    width = max(len(k) for k, _ in lines)
    out = [f"{k:<{width}}  {v}".rstrip() for k, v in lines]
    return "\n".join(([head] if head else []) + out)
