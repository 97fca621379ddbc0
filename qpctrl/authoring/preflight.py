"""The kinematic twin and the preflight of a task file's planned motion.

The twin is the master station's: a :class:`~qpctrl.controller.Controller` on the robot model,
its output integrated (q += dt q̇), no simulator and no force feedback. :func:`twin_run` plays
a command function on it; :func:`preflight` plays a task file's planned motion (a Sec. V
``[[timeline]]``, or a Sec. VI ``[[master]]`` script's object twist up to the first stop) and
returns warnings: a joint that comes within ``LIMIT_WARN`` of a limit, an arm that reaches the
threshold in a Sec. V file, or the wrong arm reaching it first in a Sec. VI file (the one the
script's escape does not address).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..controller import Command, Controller, Mode, Status
from ..io.taskfile import TaskFile
from ..robot import DualArm

__all__ = ["TwinRun", "twin_run", "preflight", "LIMIT_WARN"]

LIMIT_WARN = math.radians(2.0)  # [rad] the rehearsal check's joint margin


@dataclass
class TwinRun:
    """A twin run: time (N,) [s], q (N, 2n) [rad], w (N, 2), the joint-limit margin (N,) [rad],
    peak |q̇| / velocity limit, the degraded or failed ticks, and where it stopped (or -1)."""

    t: np.ndarray
    q: np.ndarray
    w: np.ndarray
    margin: np.ndarray
    rate_ratio: float
    bad_ticks: int
    stop: int = -1  # index of the first sample with min(w) below the threshold
    stop_arm: int = -1
    notes: list[str] = field(default_factory=list)

    def margin_joint(self, robot: DualArm, upto: int | None = None) -> tuple[float, str]:
        """The smallest joint margin up to sample ``upto`` [rad] and the joint's name."""
        end = len(self.t) if upto is None else upto + 1
        qs = self.q[:end]
        m = np.minimum(qs - robot.lower, robot.upper - qs)
        i, k = np.unravel_index(int(np.argmin(m)), m.shape)
        return float(m[i, k]), robot.joint_names[k]


def twin_run(robot: DualArm, q0: np.ndarray, command: Callable[[float], Command], duration: float,
             *, dt: float = 0.01, redundant_joint: object = "default", threshold: float | None = None,
             stop_on_threshold: bool = False, give_up: float | None = None) -> TwinRun:
    """Play ``command(t)`` on the kinematic twin from ``q0`` for ``duration`` [s].

    With ``threshold`` the first sample where an arm's w falls below it is ``stop``; with
    ``stop_on_threshold`` the run ends there. With ``give_up`` [rad] the run ends at the first tick
    that is not OK or that leaves a joint closer than that to a limit (a search's early out).
    """
    ctrl = Controller(robot, solver="daqp", dt=dt, redundant_joint=redundant_joint)
    n = int(round(duration / dt))
    q = np.array(q0, dtype=float)
    ts, qs, ws = [0.0], [q.copy()], [robot.manipulability(q)]
    bad, ratio, stop, arm = 0, 0.0, -1, -1
    vmax = robot.velocity_limit
    for k in range(n):
        t = k * dt
        tick = ctrl.step(q, command(t))
        if tick.status is not Status.OK:
            bad += 1
        if tick.status is Status.FAILED or (give_up is not None and bad):
            break
        ratio = max(ratio, float(np.max(np.abs(tick.qdot) / vmax)))
        q = q + dt * tick.qdot
        w = robot.manipulability(q)
        ts.append(t + dt)
        qs.append(q.copy())
        ws.append(w)
        if give_up is not None and float(np.min(np.minimum(q - robot.lower, robot.upper - q))) < give_up:
            break
        if threshold is not None and stop < 0 and float(w.min()) < threshold:
            stop, arm = len(ts) - 1, int(np.argmin(w))
            if stop_on_threshold:
                break
    Q = np.array(qs)
    margin = np.min(np.minimum(Q - robot.lower, robot.upper - Q), axis=1)
    return TwinRun(np.array(ts), Q, np.array(ws), margin, ratio, bad, stop, arm)


def _timeline_command(task: object) -> tuple[Callable[[float], Command], float]:
    """The Sec. V timeline as the twin's command function (twist or rates times the profile)."""
    segs = list(task.timeline)  # type: ignore[attr-defined]
    starts = np.cumsum([0.0] + [s.duration for s in segs])

    def command(t: float) -> Command:
        k = int(np.searchsorted(starts, t, side="right") - 1)
        if k >= len(segs):
            return Command(Mode.COOPERATIVE, object_twist=np.zeros(6))
        s = segs[k]
        x = s.shape(t - starts[k])
        if s.phase == "redundancy":
            return Command(Mode.REDUNDANCY, redundant_rates=tuple(x * r for r in s.redundant_rate))
        if s.phase == "cooperative":
            return Command(Mode.COOPERATIVE, object_twist=x * np.array(s.object_twist))
        return Command(Mode.COOPERATIVE, object_twist=np.zeros(6))

    return command, float(starts[-1])


def preflight(taskfile: str | Path | TaskFile) -> list[str]:
    """Warnings about a task file's planned motion, played on the kinematic twin (empty: none).

    Sec. V (``[[timeline]]``): a joint within ``LIMIT_WARN`` of a limit, or an arm below the
    threshold. Sec. VI (``[teleop]``): the same for the carry before the first stop, and the
    stopping arm when the script's escape (``force_z`` on one arm) is meant for the other.
    """
    from ..io.taskfile import TELEOP, read_task
    from ..robot import load_robot
    from ..teleop.scenario import teleop_task

    out: list[str] = []
    tf = taskfile if isinstance(taskfile, TaskFile) else read_task(taskfile)  # a path, or the file read
    if tf.kind != TELEOP:
        task = tf.experiment()
        robot = load_robot(_model_path(task))
        command, duration = _timeline_command(task)
        thr = task.thresholds.manipulability
        run = twin_run(robot, task.initial_q, command, duration, dt=task.control.dt,
                       redundant_joint=task.control.redundant_joint, threshold=thr)
        m, joint = run.margin_joint(robot)
        if m < LIMIT_WARN:
            i = int(np.argmin(run.margin))
            out.append(f"the planned motion takes {joint} to {math.degrees(m):+.1f} deg from its limit "
                       f"at t = {run.t[i]:.1f} s of the timeline (kinematic twin)")
        if run.stop >= 0:
            out.append(f"arm {run.stop_arm + 1}'s w falls to the threshold {thr:g} at t = "
                       f"{run.t[run.stop]:.1f} s of the timeline (a Sec. V file should stay above it)")
        return out
    from ..teleop.devices.scripted import ScriptedMaster

    tt = teleop_task(tf)
    robot = load_robot(_model_path(tt))
    script = ScriptedMaster(list(tt.master))
    cfg = tt.config
    escape_arm = None
    for e in tt.master:
        fz = e.get("force_z")
        if fz is not None and any(abs(float(v)) > 0 for v in fz):
            nz = [a for a in range(2) if abs(float(fz[a])) > 0]
            if len(nz) == 1:
                escape_arm = nz[0]
    horizon = min(tt.duration, 60.0)

    def carry(t: float) -> Command:
        return Command(Mode.COOPERATIVE, object_twist=script.read(t).object_twist)

    rj: str | int | tuple = "default" if cfg.redundant_joint == "auto" else cfg.redundant_joint
    run = twin_run(robot, tt.initial_q, carry, horizon, dt=cfg.dt, redundant_joint=rj,
                   threshold=cfg.threshold, stop_on_threshold=True)
    upto = run.stop if run.stop >= 0 else None
    m, jname = run.margin_joint(robot, upto)
    if m < LIMIT_WARN:
        out.append(f"the planned carry takes {jname} to {math.degrees(m):+.1f} deg from its limit before "
                   "any arm reaches the threshold (kinematic twin)")
    if run.stop < 0:
        out.append(f"the planned carry never takes an arm to the threshold {cfg.threshold:g} "
                   f"(lowest w {run.w.min(axis=0).round(4).tolist()}, kinematic twin): no HOLD")
    elif escape_arm is not None and run.stop_arm != escape_arm:
        out.append(f"arm {run.stop_arm + 1} reaches the threshold first (t = {run.t[run.stop]:.1f} s, w = "
                   f"{run.w[run.stop].round(4).tolist()}), but the script's escape force_z moves arm "
                   f"{escape_arm + 1} (kinematic twin)")
    return out


def _model_path(task: object) -> str:
    """The task's ``[robot] model`` as load_robot takes it (a spec path relative to the file)."""
    model = str(task.model)  # type: ignore[attr-defined]
    if model.endswith(".toml") and not Path(model).is_absolute():
        return str(Path(task.path).parent / model)  # type: ignore[attr-defined]
    return model
