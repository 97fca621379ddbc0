"""Run a Sec. V task file (``[[timeline]]``) through the two stations: grasp, timeline, telemetry.

The timeline is the operator (:class:`~qpctrl.teleop.devices.timeline.TimelineMaster`); the
master station drives the **virtual** twin at once, the link (``task.delay``) carries its commands
to the **slave** station, which reads the simulated robot (joint angles, raw wrist wrenches),
validates the reading, closes the internal-force loop and commands joint rates (the same runtime
as every teleoperation file, :mod:`qpctrl.teleop.slave_station`).

Before the timeline, a grasp phase squeezes the object from contact to the setpoint along a
smooth (raised-cosine) ramp while the object sits on its fixture, holds, and releases the fixture.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from ..io.taskfile import Task
from ..robot import DualArm, load_robot
from .drive import drive

__all__ = ["run_task", "RunResult", "teleop_config", "experiment_log"]


@dataclass
class RunResult:
    """A finished run: the telemetry arrays (see :mod:`qpctrl.io.telemetry`) and the task."""

    task: Task
    log: dict[str, np.ndarray]
    wall_time: float
    session: Any = None


def teleop_config(task: Task, solver: str | None = None) -> Any:
    """The stations' settings for a Sec. V task file (the ghost off, as in the experiment)."""
    from .config import TeleopConfig

    c, g = task.control, task.grasp
    return TeleopConfig(dt=c.dt, physics_dt=c.physics_dt, solver=solver or c.solver,
                        redundant_joint=c.redundant_joint, delay=task.delay,
                        threshold=task.thresholds.manipulability,
                        internal_force=tuple(c.internal_force), force_gain=c.force_gain,
                        moment_gain=c.moment_gain, pose_gain=c.pose_gain,
                        squeeze_time=g.squeeze_time, settle_time=g.settle_time,
                        after_release=g.after_release, ghost=False,
                        relative_mode=tuple(c.relative_mode), object_mass=task.object_mass,
                        model=task.model, force_band=task.thresholds.force_band)


_SLAVE_PHASE = {"GRASP": "HOLD", "HOLD": "HOLD", "COOPERATIVE": "COOPERATIVE", "RATES": "REDUNDANCY",
                "FOLLOW": "EXECUTION"}


def run_task(task: Task, solver: str | None = None, progress: Callable[[float], None] | None = None,
             on_tick: Callable[..., None] | None = None, faults: tuple = (),
             crash_log: Any = None, realtime: bool = False) -> RunResult:
    """Run a Sec. V task file through the two stations (one process) and return its telemetry.

    The timeline is played by :class:`~qpctrl.teleop.devices.timeline.TimelineMaster` on the
    master station; the slave station closes the force loop on the simulated robot.

    Args:
        task: a loaded task file.
        solver: override ``task.control.solver``.
        progress: called with the simulated time advanced by each tick [s].
        on_tick: called each tick as ``on_tick(t, phase, q_virtual, q_slave, object_pose, w,
            internal_force=h_r,x)`` (a live viewer; the force [N], NaN on a bad reading).
        faults: injected faults (:class:`qpctrl.teleop.faults.Fault`).
        crash_log: a path: if the run stops on an exception (or Ctrl-C), the ticks run so far
            are written there as ``log.npz`` before the exception goes on.
        realtime: pace the ticks on the wall clock (a run someone watches); else as fast as
            possible.

    Returns:
        a :class:`RunResult`; its log has the master's ``phase`` and the slave's ``phase_slave``
        (the phase its command belongs to) in the ``Phase`` vocabulary.
    """
    from .devices.timeline import TimelineMaster
    from .session import TeleopSession

    cfg = teleop_config(task, solver)
    robot = load_robot(task.model)
    session = TeleopSession(robot, TimelineMaster(task, cfg.K_a), cfg, task.initial_q,
                            faults=tuple(faults))
    n = int(round(task.duration / cfg.dt))
    t0 = time.perf_counter()

    def tick(k: int) -> None:
        session.step()
        if on_tick is not None:
            last = session.slave_station.log[-1]
            on_tick(session.master_station.t - cfg.dt, session.phase.name, session.q_virtual,
                    last.q_slave, last.object_slave, last.w_slave, internal_force=float(last.h_r[0]))

    try:
        drive(tick, cfg.dt, realtime=realtime, max_ticks=n, progress=progress)
    except BaseException:
        if crash_log is not None:
            from ..io.telemetry import write_log

            write_log(session.arrays(), crash_log)
        raise
    wall = time.perf_counter() - t0
    return RunResult(task=task, log=experiment_log(session, task), wall_time=wall, session=session)


def experiment_log(session: Any, task: Task) -> dict[str, np.ndarray]:
    """The log of a one-process session as the Sec. V telemetry (:mod:`qpctrl.io.telemetry`)."""
    return experiment_log_from(session.arrays(), session.robot, task, session.slave.object_mass)


def experiment_log_from(M: dict[str, np.ndarray], robot: DualArm, task: Task,
                        object_mass: float) -> dict[str, np.ndarray]:
    """A station log (the master's: its state and the slave's) as the Sec. V telemetry.

    Works for a one-process log and for a master's log over a network (the slave's columns as
    reported back).
    """
    log = {k: M[k] for k in ("t", "phase", "q_virtual", "q_slave", "qdot_slave", "w_slave",
                             "w_virtual", "h_r", "h_r_true", "h_r_des", "s3_rate_cmd",
                             "flange_slave", "object_slave", "tick_time", "safe_hold",
                             "twist_cmd", "h_a", "joint_names")}
    log["phase_slave"] = np.array([_SLAVE_PHASE[str(k)] for k in M["command_slave"]])
    log["status"] = M["status_slave"]
    log["lower"] = np.asarray(robot.lower)
    log["upper"] = np.asarray(robot.upper)
    log["object_mass"] = np.array(object_mass)
    log["dt"] = np.array(task.control.dt)
    log["delay"] = np.array(task.delay)
    log["grasp_duration"] = np.array(task.grasp_duration)
    # the robot's reading of the name (its short names, "auto", an index), as the controller's
    log["redundant_index"] = np.array([robot.redundant_joint_index(task.control.redundant_joint, 0),
                                       robot.arm_dof
                                       + robot.redundant_joint_index(task.control.redundant_joint, 1)])
    return log


def rotation_error(R: np.ndarray, R0: np.ndarray) -> float:
    """Angle between two rotations [rad]."""
    return float(np.linalg.norm(pin.log3(R0.T @ R)))
