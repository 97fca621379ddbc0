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

import logging
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

__all__ = ["summarize", "write_log", "write_summary", "summary_table", "format_summary", "link_row",
           "phase_spans", "flange_drift", "simulation_stability", "degraded_summary", "degraded_lines"]

GRAVITY = 9.81
_log = logging.getLogger("qpctrl")


def write_log(log: dict[str, np.ndarray], path: Path, mcap: bool = True,
              session_log: dict[str, np.ndarray] | None = None) -> Path:
    """Write ``log`` as ``path`` (``log.npz``) and, with ``mcap``, ``session.mcap`` beside it,
    each atomically (:mod:`qpctrl.io.outputs`; a run's full set of outputs is
    :func:`~qpctrl.io.outputs.write_run_outputs`).

    Args:
        log: the run's columns (the table above).
        path: the ``.npz`` file.
        mcap: also write ``session.mcap`` (ROS 2 messages, :mod:`qpctrl.io.mcap_writer`) when the
            ``mcap`` extra is installed; without it only ``log.npz`` is written (logged at INFO).
        session_log: more columns for ``session.mcap`` only (a Sec. V run's station log: the
            wrist sensors, the ghost), under those of ``log``.

    A file that cannot be written is logged, never raised (this also writes the log of a run
    stopped by an exception, which must go on).
    """
    from .outputs import mcap_output, npz_output, write_outputs

    path = Path(path)
    outputs = [npz_output(log, path.name)] + ([mcap_output(log, session_log)] if mcap else [])
    write_outputs(path.parent, outputs)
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


#: A simulation is unstable (its figures mean nothing) when a joint moves faster than this [rad/s]
#: (100 times what any shipped arm can: the controller refuses commands beyond physical sense at
#: the same factor), or when the simulator's contact force exceeds UNSTABLE_FORCE_FACTOR times
#: the larger of the internal-force setpoint and the object's weight (plus 100 N) [N].
UNSTABLE_JOINT_RATE = 100.0
UNSTABLE_FORCE_FACTOR = 10.0
#: The commanded joint "moved" when its measured travel is at least this fraction of the travel
#: the operator commanded (the timeline's rate integrated) [1].
MIN_TRAVEL_FRACTION = 0.5


def simulation_stability(q: np.ndarray, qdot: np.ndarray, h_true: np.ndarray | None,
                         obj: np.ndarray | None, setpoint: float,
                         weight: float) -> tuple[bool, str, float, float]:
    """Whether a simulated run stayed physical: ``(ok, why, peak, limit)``, ``why`` naming the
    first bad tick and its figure, ``peak`` the largest contact force component of the
    simulator [N] (NaN without one) and ``limit`` the force beyond which it is unstable [N].

    Args:
        q, qdot: (N, 2n) measured joint angles [rad] and rates [rad/s].
        h_true: (N, 6) the simulator's contact internal wrench [N, N m] (None or NaN: no
            ground truth, not judged).
        obj: (N, 4, 4) the simulated object's pose (None: not judged).
        setpoint: the internal-force setpoint x [N]; weight: the object's m g [N].

    A wrist reading that is NaN is a sensor fault (judged by the SAFE_HOLD checks), not an
    unstable simulation: only the simulator's own state is judged here.
    """
    n = len(q)
    f_max = UNSTABLE_FORCE_FACTOR * max(abs(setpoint), weight) + 100.0
    if n == 0:
        return False, "not evaluated: no data: the run logged no tick", float("nan"), f_max
    bad_q = ~np.all(np.isfinite(q), axis=1) | ~np.all(np.isfinite(qdot), axis=1)
    fast = np.zeros(n, dtype=bool)
    fast[~bad_q] = np.abs(qdot[~bad_q]).max(axis=1) > UNSTABLE_JOINT_RATE
    force = np.zeros(n, dtype=bool)
    peak = float("nan")
    if h_true is not None and len(h_true) == n:
        f = np.abs(np.nan_to_num(np.asarray(h_true, dtype=float)[:, :3], nan=0.0)).max(axis=1)
        force = f > f_max
        if np.isfinite(h_true).any():
            peak = float(f.max())
    lost = np.zeros(n, dtype=bool)
    if obj is not None and len(obj) == n:
        o = np.asarray(obj, dtype=float).reshape(n, -1)
        seen = np.isfinite(o).any(axis=1)  # a slave without an object logs NaN throughout
        lost = seen & ~np.isfinite(o).all(axis=1)
    for mask, why in ((bad_q, "a joint reading or rate became non-finite"),
                      (fast, f"a joint moved faster than {UNSTABLE_JOINT_RATE:g} rad/s"),
                      (force, f"the simulator's contact force exceeded {f_max:.0f} N"),
                      (lost, "the simulated object's pose became non-finite")):
        if mask.any():
            k = int(np.argmax(mask))
            detail = ""
            if mask is force:
                detail = f" ({float(np.nanmax(np.abs(h_true[k, :3]))):.3g} N)"  # type: ignore[index]
            elif mask is fast:
                detail = f" ({float(np.abs(qdot[k]).max()):.3g} rad/s)"
            return False, f"simulation unstable: {why} at tick {k}{detail}", peak, f_max
    return True, "", peak, f_max


def _commanded_excursion(task: Any) -> np.ndarray:
    """Per arm, the range [rad] of the redundant joint's commanded position over the timeline
    (the segments' rates integrated, from 0): max - min of the running sum."""
    pos, lo, hi = np.zeros(2), np.zeros(2), np.zeros(2)
    for seg in getattr(task, "timeline", ()):
        if seg.phase != "redundancy":
            continue
        pos = pos + seg.travel()
        lo, hi = np.minimum(lo, pos), np.maximum(hi, pos)
    return hi - lo


def _check(value: float, limit: float, unit: str, ok: bool, reason: str = "") -> dict[str, Any]:
    return {"value": value, "limit": limit, "unit": unit, "ok": bool(ok), "reason": reason}


def _not_evaluated(limit: float, unit: str, reason: str) -> dict[str, Any]:
    """A check that could not be evaluated: it FAILS, with the reason (NaN value)."""
    return _check(float("nan"), limit, unit, False, "not evaluated: " + reason)


def degraded_summary(t: np.ndarray, level: np.ndarray, residual: np.ndarray,
                     joints: np.ndarray) -> dict[str, Any]:
    """Degraded ticks per level: ``{"1": {"ticks", "first_t", "first_joints", "max_residual",
    "joints"}}`` from the slave's per-tick ``degraded_level`` (its name, "" not degraded), its residual
    [m/s, rad/s] and the binding joints (comma-separated names, "" if none)."""
    out: dict[str, Any] = {}
    level = np.asarray(level).astype(str)
    for lv in sorted(str(x) for x in np.unique(level) if str(x) not in ("", "0")):
        idx = np.flatnonzero(level == lv)
        names: dict[str, int] = {}
        for k in idx:
            for j in str(joints[k]).split(","):
                if j:
                    names[j] = names.get(j, 0) + 1
        out[lv] = {"ticks": int(idx.size), "first_t": float(t[idx[0]]),
                        "first_joints": str(joints[idx[0]]),
                        "max_residual": float(np.nanmax(residual[idx])),
                        "joints": dict(sorted(names.items(), key=lambda x: -x[1]))}
    return out


def degraded_lines(d: dict[str, Any]) -> list[tuple[str, str]]:
    """Terminal rows of :func:`degraded_summary`: one per level."""
    rows = []
    for lv, e in d.items():
        top = ", ".join(f"{j} {n}" for j, n in list(e["joints"].items())[:3]) or "none at a bound"
        rows.append((f"degraded level {lv}", f"{e['ticks']} ticks, first at t = {e['first_t']:.2f} s "
                     f"(binding {e['first_joints'] or 'none'}), max residual {e['max_residual']:.3g}; "
                     f"binding joints: {top}"))
    return rows


def summarize(log: dict[str, np.ndarray], task: Any, wall_time: float | None = None) -> dict[str, Any]:
    """The figures that matter, with pass/fail against the task's thresholds.

    Interval (i) (the paper's Figs. 9-10) is the slave's redundancy motion: from its first to its
    last ``REDUNDANCY`` tick. Drift is measured from the flange poses at the start of (i).
    The summary has a top-level ``"result": "PASSED" | "FAILED"`` and ``checks``, a list of
    ``{name, passed, value, limit, unit, reason}``. Every check is always there: one that
    cannot be evaluated (no interval (i), no data after the grasp) FAILS with its reason, so a
    run PASSES only when every check was evaluated and passed (tasks/README.md, "The result").
    """
    t, dt = log["t"], float(log["dt"])
    ph = log["phase_slave"]
    th = task.thresholds
    motion = _interval(ph == "REDUNDANCY")
    held = _interval(t >= float(log["grasp_duration"]) + float(log["delay"]))
    out: dict[str, Any] = {"task": task.name, "task_file": str(task.path),
                           "simulated_time": float(t[-1] + dt) if t.size else 0.0, "ticks": int(t.size),
                           "control_dt": dt, "link_delay": float(log["delay"])}
    if wall_time is not None:
        out["wall_time"] = float(wall_time)
    out["phases"] = phase_spans(t, log["phase"], dt)
    checks: dict[str, dict[str, Any]] = {}
    setpoint_x = float(task.control.internal_force[0])
    weight = float(log["object_mass"]) * GRAVITY
    no_motion = "no motion: the slave executed no redundancy command (no interval (i))"
    if motion.stop > motion.start:
        sl = motion
        out["interval_i"] = {"start": float(t[sl.start]), "end": float(t[sl.stop - 1] + dt)}
        fs = _force_stats(log["h_r"][sl], log["h_r_des"][sl])
        out["internal_force_during_motion"] = fs
        finite = bool(np.all(np.isfinite(log["h_r"][sl])))
        why = "" if finite else "a wrist reading was not finite during (i)"
        checks["internal_force_band"] = _check(fs["max_abs_error"], th.force_band, "N",
                                               finite and fs["max_abs_error"] <= th.force_band, why)
        # the internal components besides x_a: controlled to 0 by force, or left to the grasp
        # when held by relative position; either way the object must not be twisted or sheared
        checks["internal_other_force"] = _check(fs["max_abs_other_force"], th.other_force, "N",
                                                finite and fs["max_abs_other_force"] <= th.other_force, why)
        checks["internal_moment"] = _check(fs["max_abs_moment"], th.moment, "N m",
                                           finite and fs["max_abs_moment"] <= th.moment, why)
        ref = log["flange_slave"][sl.start]
        dp, dr = flange_drift(log["flange_slave"][sl], ref)
        out["flange_drift_during_motion"] = {"position": dp.tolist(), "orientation": dr.tolist()}
        checks["flange_position_drift"] = _check(float(dp.max()), th.drift_position, "m",
                                                 bool(dp.max() <= th.drift_position))
        checks["flange_orientation_drift"] = _check(float(dr.max()), th.drift_orientation, "rad",
                                                    bool(dr.max() <= th.drift_orientation))
        j = log["redundant_index"]
        qj = log["q_slave"][sl][:, j] - log["q_slave"][sl.start, j]
        out["redundant_travel"] = {"joint": str(task.control.redundant_joint),
                                   "plus": qj.max(axis=0).tolist(), "minus": qj.min(axis=0).tolist()}
    else:
        for name, lim, unit in (("internal_force_band", th.force_band, "N"),
                                ("internal_other_force", th.other_force, "N"),
                                ("internal_moment", th.moment, "N m"),
                                ("flange_position_drift", th.drift_position, "m"),
                                ("flange_orientation_drift", th.drift_orientation, "rad")):
            checks[name] = _not_evaluated(lim, unit, no_motion)
    # the commanded joint moved: its measured range over (i) against the timeline's, per arm
    wanted = _commanded_excursion(task)
    arms = np.flatnonzero(wanted > 1e-3)
    if arms.size == 0:
        checks["redundant_joint_moved"] = _not_evaluated(MIN_TRAVEL_FRACTION, "of commanded",
                                                         "the timeline commands no redundant-joint motion")
    elif motion.stop <= motion.start:
        checks["redundant_joint_moved"] = _not_evaluated(MIN_TRAVEL_FRACTION, "of commanded", no_motion)
    else:
        qj = log["q_slave"][motion][:, log["redundant_index"]]
        got = np.nanmax(qj, axis=0) - np.nanmin(qj, axis=0)
        frac = float(min(got[a] / wanted[a] for a in arms))
        a = int(arms[np.argmin([got[a] / wanted[a] for a in arms])])
        checks["redundant_joint_moved"] = _check(
            frac, MIN_TRAVEL_FRACTION, "of commanded", frac >= MIN_TRAVEL_FRACTION,
            "" if frac >= MIN_TRAVEL_FRACTION else
            f"arm {a + 1}'s redundant joint moved {got[a]:.3f} rad of the {wanted[a]:.3f} rad commanded")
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
    checks["force_setpoint_reached"] = _setpoint_reached(
        log["h_r"][held, 0], log["h_r_true"][held, 0] if "h_r_true" in log else None,
        setpoint_x, th.force_band)
    q, lo, hi = log["q_slave"], log["lower"], log["upper"]
    if q.size:
        margin = np.minimum(q - lo, hi - q)
        worst = np.unravel_index(int(np.argmin(margin)), margin.shape)
        out["joint_limit_margin"] = {"min": float(margin.min()),
                                     "joint": str(log["joint_names"][worst[1]]),
                                     "at": float(t[worst[0]])}
        checks["joint_limits"] = _check(float(margin.min()), 0.0, "rad", bool(margin.min() >= 0.0))
    else:
        out["joint_limit_margin"] = {"min": float("nan"), "joint": "", "at": float("nan")}
        checks["joint_limits"] = _not_evaluated(0.0, "rad", "no data: the run logged no tick")
    stable, why, peak, f_max = simulation_stability(q, log["qdot_slave"], log.get("h_r_true"),
                                                    log.get("object_slave"), setpoint_x, weight)
    checks["simulation_stable"] = _check(peak, f_max, "N", stable, why)
    w = log["w_slave"]
    out["min_manipulability"] = w.min(axis=0).tolist() if w.size else [float("nan")] * 2
    tt = log["tick_time"] * 1e6
    tt = tt[np.isfinite(tt)]
    out["solver"] = {"name": str(task.control.solver) if "solver" not in log else str(log["solver"]),
                     "tick_us_median": float(np.median(tt)) if tt.size else float("nan"),
                     "tick_us_p99": float(np.percentile(tt, 99)) if tt.size else float("nan"),
                     "tick_us_max": float(tt.max()) if tt.size else float("nan")}
    st = log["status"]
    out["status_counts"] = {str(s): int((st == s).sum()) for s in np.unique(st)}
    if "degraded_level" in log:
        out["degraded"] = degraded_summary(t, log["degraded_level"], log["degraded_residual"],
                                           log["degraded_joints"])
    out["setpoint_x"] = setpoint_x
    if "h_r_true" in log and held.stop > held.start:
        hx = log["h_r_true"][held, 0]
        if np.isfinite(hx).any():
            out["true_internal_force"] = {"min": float(np.nanmin(hx)), "max": float(np.nanmax(hx))}
    if "safe_hold" in log:
        out["safe_hold_ticks"] = int((log["safe_hold"] != "NONE").sum())
        checks["no_safe_hold"] = _safe_hold_check(log["safe_hold"], t, float(log["grasp_duration"]),
                                                  bool(getattr(task, "faults", ())), dt,
                                                  log.get("safe_hold_cause"))
    out["checks"] = [{"name": k, "passed": bool(c["ok"]), "value": c["value"], "limit": c["limit"],
                      "unit": c["unit"], **({"reason": c["reason"]} if c["reason"] else {})}
                     for k, c in checks.items()]
    out["passed"] = all(c["ok"] for c in checks.values())
    if not out["passed"]:
        out["failed_because"] = [f"{k}: {c['reason'] or 'out of its limit'}" for k, c in checks.items()
                                 if not c["ok"]]
    return {"result": "PASSED" if out["passed"] else "FAILED", **out}


def _setpoint_reached(hx: np.ndarray, hx_true: np.ndarray | None, setpoint: float,
                      band: float) -> dict[str, Any]:
    """``force_setpoint_reached``: after the grasp, the median internal force x_a, measured and
    (where the simulator gives it) true, is within ``band`` [N] of the setpoint."""
    if hx.size == 0:
        return _not_evaluated(band, "N", "no data after the grasp")
    errs = []
    for name, x in (("measured", hx), ("true", hx_true)):
        if x is None:
            continue
        x = x[np.isfinite(x)]
        if x.size == 0:
            if name == "measured":
                return _not_evaluated(band, "N", "no finite wrist reading after the grasp")
            continue
        errs.append((abs(float(np.median(x)) - setpoint), name, float(np.median(x))))
    err, name, med = max(errs)
    ok = err <= band
    return _check(err, band, "N", ok, "" if ok else
                  f"the {name} internal force never settled at the setpoint: median {med:.2f} N "
                  f"after the grasp, setpoint {setpoint:g} N")


def _safe_hold_check(sh: np.ndarray, t: np.ndarray, t_grasp: float, faults: bool, dt: float,
                     cause: np.ndarray | None = None) -> dict[str, Any]:
    """``no_safe_hold``: a run without injected faults never enters SAFE_HOLD after the grasp
    (any SAFE_HOLD there is a real fault of the run: a sensor or a squeeze out of band, a lost
    link, a failed tick); a fault run must not spend more than half of its task in SAFE_HOLD
    nor end in it. Value: the time spent in SAFE_HOLD after the grasp [s]."""
    sh = np.asarray(sh).astype(str)
    after = t >= t_grasp
    if not after.any():
        return _not_evaluated(0.0, "s", "no data after the grasp")
    held = after & (sh != "NONE")
    spent = float(held.sum() * dt)
    if not held.any():
        return _check(0.0, 0.0, "s", True)
    k = int(np.argmax(held))
    what = str(cause[k]) if cause is not None and len(cause) == len(sh) and str(cause[k]) else sh[k].lower()
    share = held.sum() / after.sum()
    if faults:
        ok = share <= 0.5 and sh[-1] == "NONE"
        return _check(spent, 0.5 * float(after.sum()) * dt, "s", ok, "" if ok else
                      f"spent {100 * share:.0f} % of its task in SAFE_HOLD ({what} from t = {t[k]:.2f} s)"
                      + (", and ends in it" if sh[-1] != "NONE" else ""))
    return _check(spent, 0.0, "s", False, f"SAFE_HOLD ({what}) from t = {t[k]:.2f} s, "
                                          f"{spent:.2f} s in all ({100 * share:.0f} % of the task)")


def write_summary(summary: dict[str, Any], path: Path) -> Path:
    """Write ``summary`` as ``path`` (JSON), atomically; a failure is logged, not raised."""
    from .outputs import json_output, write_outputs

    path = Path(path)
    write_outputs(path.parent, [json_output(summary, path.name)])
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
    if j["joint"]:
        rows.append(("min joint-limit margin [rad]", f"{j['min']:.3f}", f"{j['joint']} at {j['at']:.2f} s"))
    rows.append(("min manipulability", " / ".join(f"{v:.4f}" for v in s["min_manipulability"]),
                 "arm 1 / arm 2"))
    sv = s["solver"]
    rows.append((f"tick time ({sv['name']}) [us]", f"{sv['tick_us_median']:.0f}",
                 f"p99 {sv['tick_us_p99']:.0f}, max {sv['tick_us_max']:.0f}"))
    rows.append(("status", ", ".join(f"{k} {v}" for k, v in s["status_counts"].items()), ""))
    for label, text in degraded_lines(s.get("degraded", {})):
        rows.append((label, text, ""))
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
    """A check's figure against its limit, and the reason it failed or could not be judged."""
    v = c.get("value")
    if isinstance(v, (int, float)) and not isinstance(v, bool) and "limit" in c:
        figure = (f"{v:.4g} vs limit {c['limit']:.4g} {c.get('unit', '')}".rstrip()
                  if np.isfinite(v) else "")
    else:
        figure = str(v) if v not in (None, "", False, True) else ""
    reason = c.get("reason") or ""
    return f"{figure}: {reason}" if figure and reason else figure or reason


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
