"""Run a task file against the simulated slave: grasp, the operator's timeline, telemetry.

One control tick (``task.control.dt``) does, in this order:

1. the master side reads the operator's input for the current time from the timeline and drives
   the **virtual** twin at once (same controller, no force feedback, kinematic integration);
2. the input enters the link and reaches the **slave** ``task.delay`` seconds later;
3. the slave controller reads the slave (joint angles, raw wrist wrenches), closes the
   internal-force loop through the controller's relative rows, and commands joint rates;
4. the simulator advances one tick.

Before the timeline, a grasp phase squeezes the object from contact to the setpoint along a
smooth (raised-cosine) ramp while the object sits on its fixture, holds, and releases the fixture.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import pinocchio as pin

from ..cooperative import (
    Grasp,
    cooperative_kinematics,
    internal_wrench_in_object,
    nominal_grasp,
    split_wrench,
    tip_wrenches_from_sensors,
)
from ..io.taskfile import Segment, Task
from ..robot import DualArm, load_robot
from .slave import MujocoSlave

__all__ = ["OperatorInput", "SlaveController", "QPSlaveController", "run_task", "RunResult",
           "operator_input"]


@dataclass(frozen=True)
class OperatorInput:
    """What the master side sends for one tick (and the link delivers to the slave).

    Attributes:
        phase: "grasp", "hold", "redundancy" or "cooperative".
        redundant_rate: (2,) redundant-axis rates of arm 1, arm 2 [rad/s].
        object_twist: (6,) object twist, world axes [m/s, rad/s].
        internal_force: (6,) h_r,d in Sigma_a [N, N m].
        relative_mode: (6,) "force" | "position" per Sigma_a axis.
        release: True from the tick at which the fixture lets the object go.
    """

    phase: str
    redundant_rate: tuple[float, float]
    object_twist: tuple[float, ...]
    internal_force: tuple[float, ...]
    relative_mode: tuple[str, ...]
    release: bool


def raised_cosine(x: float) -> float:
    """0 -> 1 smoothly over x in [0, 1] (clipped outside): 1/2 - cos(pi x)/2."""
    x = min(max(x, 0.0), 1.0)
    return 0.5 - 0.5 * math.cos(math.pi * x)


def operator_input(task: Task, t: float) -> OperatorInput:
    """The operator's input at master time ``t`` [s] from the run start (grasp first)."""
    g = task.grasp
    c = task.control
    target = np.array(c.internal_force)
    if t < task.grasp_duration:
        s = raised_cosine(t / g.squeeze_time)
        return OperatorInput("grasp", (0.0, 0.0), (0.0,) * 6, tuple(s * target), c.relative_mode,
                             release=t >= g.squeeze_time + g.settle_time)
    tau = t - task.grasp_duration
    force, modes = target, c.relative_mode
    current: Segment | None = None
    for seg in task.timeline:
        if seg.internal_force is not None:
            new = np.array(seg.internal_force)
            if tau < seg.duration:
                ramp = 1.0 if seg.force_ramp == 0.0 else raised_cosine(tau / seg.force_ramp)
                force = force + ramp * (new - force)
            else:
                force = new
        if seg.relative_mode is not None:
            modes = seg.relative_mode
        if tau < seg.duration:
            current = seg
            break
        tau -= seg.duration
    if current is None:  # after the timeline (link delay tail): hold
        return OperatorInput("hold", (0.0, 0.0), (0.0,) * 6, tuple(force), modes, True)
    k = current.shape(tau)
    rate = (k * current.redundant_rate[0], k * current.redundant_rate[1])
    twist = tuple(k * v for v in current.object_twist)
    return OperatorInput(current.phase, rate, twist, tuple(force), modes, True)


class SlaveController(Protocol):
    """What the runner needs from a controller (one per twin: slave and virtual)."""

    def step(self, q: np.ndarray, op: OperatorInput,
             wrenches: np.ndarray | None) -> tuple[np.ndarray, str, dict[str, Any]]:
        """One tick: joint rates (14,) [rad/s], status name, extra telemetry."""
        ...


ControllerFactory = Callable[[DualArm, Task, str], SlaveController]


class QPSlaveController:
    """:class:`qpctrl.Controller` driven by :class:`OperatorInput` (the runner's adapter).

    grasp, hold and cooperative run the cooperative mode (hold and grasp with a zero object
    twist); redundancy runs the redundancy mode with the operator's rates. The setpoint and the
    per-axis relative modes follow the input tick by tick.
    """

    def __init__(self, robot: DualArm, task: Task, solver: str) -> None:
        from ..controller import Command, Controller, Mode

        c = task.control
        self._Command, self._Mode = Command, Mode
        gains = (c.force_gain,) * 3 + (c.moment_gain,) * 3
        self.controller = Controller(robot, solver=solver, dt=c.dt,
                                     redundant_joint=c.redundant_joint, kp=c.pose_gain,
                                     kf=gains, internal_force=np.zeros(6),
                                     relative_mode=c.relative_mode)
        self._modes: tuple[str, ...] = tuple(c.relative_mode)
        self._force: tuple[float, ...] = (0.0,) * 6

    def step(self, q: np.ndarray, op: OperatorInput,
             wrenches: np.ndarray | None) -> tuple[np.ndarray, str, dict[str, Any]]:
        ctrl = self.controller
        if op.internal_force != self._force:
            ctrl.set_internal_force(op.internal_force)
            self._force = op.internal_force
        if op.relative_mode != self._modes:
            ctrl.set_relative_mode(op.relative_mode)
            self._modes = op.relative_mode
        if op.phase == "redundancy":
            cmd = self._Command(mode=self._Mode.REDUNDANCY, redundant_rates=op.redundant_rate)
        else:
            cmd = self._Command(mode=self._Mode.COOPERATIVE, object_twist=op.object_twist)
        tick = ctrl.step(q, cmd, wrenches)
        info = {"time": tick.timings.total if tick.timings else float("nan"), "tick": tick}
        return tick.qdot, tick.status.name, info


@dataclass
class RunResult:
    """A finished run: the telemetry arrays (see :mod:`qpctrl.io.telemetry`) and the task."""

    task: Task
    log: dict[str, np.ndarray]
    wall_time: float


def _measure(robot: DualArm, grasp: Grasp, q: np.ndarray, w: np.ndarray,
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """h_r and h_a in Sigma_a axes (6,) each, and the flange poses (2, 4, 4), from a reading."""
    kin = robot.kinematics(q)
    ck = cooperative_kinematics(kin, grasp)
    tips = tip_wrenches_from_sensors(w, kin.world_T_ft, ck.world_T_tip[:, :3, 3])
    R = ck.world_T_object[:3, :3]
    h_r = internal_wrench_in_object(tips, R)
    h_a_world, _ = split_wrench(tips[0], tips[1])
    return h_r, h_a_world, kin.world_T_flange.copy()


def run_task(task: Task, controller_factory: ControllerFactory | None = None, solver: str | None = None,
             progress: Callable[[float], None] | None = None,
             on_tick: Callable[..., None] | None = None) -> RunResult:
    """Simulate ``task`` and return its telemetry.

    Args:
        task: a loaded task file.
        controller_factory: ``(robot, task, solver) -> SlaveController``, called twice (slave
            and virtual twin); default :class:`QPSlaveController`.
        solver: override ``task.control.solver``.
        progress: called with the simulated time advanced by each tick [s].
        on_tick: called each tick as ``on_tick(t, phase, q_virtual, q_slave, object_pose, w)``
            (a live viewer).
    """
    if controller_factory is None:
        controller_factory = QPSlaveController
    robot = load_robot(task.model)
    grasp = nominal_grasp(robot)
    solver = solver or task.control.solver
    dt = task.control.dt
    slave = MujocoSlave(task.initial_q, model=task.model, timestep=task.control.physics_dt,
                        object_mass=task.object_mass)
    ctrl_slave = controller_factory(robot, task, solver)
    ctrl_virtual = controller_factory(robot, task, solver)
    n = int(round(task.duration / dt))
    delay_ticks = int(round(task.delay / dt))
    link: deque[OperatorInput] = deque()
    q_v = task.initial_q.copy()

    L: dict[str, Any] = {k: [] for k in (
        "t", "phase", "phase_slave", "q_virtual", "q_slave", "qdot_slave", "qdot_cmd", "w_slave",
        "w_virtual", "h_r", "h_a", "h_r_des", "s3_rate_cmd", "flange_slave", "object_slave",
        "status", "tick_time")}
    hold_op = operator_input(task, 0.0)
    t0 = time.perf_counter()
    for k in range(n):
        t = k * dt
        op = operator_input(task, t)
        link.append(op)
        op_slave = link.popleft() if len(link) > delay_ticks else hold_op
        # virtual twin: driven at once, no force feedback
        qd_v, _, _ = ctrl_virtual.step(q_v, op, None)
        # slave
        if op_slave.release and slave.fixture_active:
            slave.release()
        q, w = slave.read()
        c0 = time.perf_counter()
        qd, status, info = ctrl_slave.step(q, op_slave, w)
        tick_time = info.get("time", time.perf_counter() - c0)
        h_r, h_a, flanges = _measure(robot, grasp, q, w)
        L["t"].append(t)
        L["phase"].append(op.phase)
        L["phase_slave"].append(op_slave.phase)
        L["q_virtual"].append(q_v.copy())
        L["q_slave"].append(q)
        L["qdot_slave"].append(slave.qdot())
        L["qdot_cmd"].append(qd)
        L["w_slave"].append(robot.manipulability(q))
        L["w_virtual"].append(robot.manipulability(q_v))
        L["h_r"].append(h_r)
        L["h_a"].append(h_a)
        L["h_r_des"].append(op_slave.internal_force)
        L["s3_rate_cmd"].append(op.redundant_rate)
        L["flange_slave"].append(flanges)
        L["object_slave"].append(slave.object_pose())
        L["status"].append(status)
        L["tick_time"].append(tick_time)
        if on_tick is not None:
            on_tick(t, op.phase, q_v, q, L["object_slave"][-1], L["w_slave"][-1])
        slave.command(qd)
        slave.step(dt)
        q_v = q_v + dt * qd_v
        if progress is not None:
            progress(dt)
    wall = time.perf_counter() - t0
    log = {k: np.asarray(v) for k, v in L.items()}
    log["joint_names"] = np.array(robot.joint_names)
    log["lower"] = np.asarray(robot.lower)
    log["upper"] = np.asarray(robot.upper)
    log["object_mass"] = np.array(slave.object_mass)
    log["dt"] = np.array(dt)
    log["delay"] = np.array(task.delay)
    j = list(robot.joint_names).index("r_" + task.control.redundant_joint)
    log["redundant_index"] = np.array([j, j + 7])
    return RunResult(task=task, log=log, wall_time=wall)


def rotation_error(R: np.ndarray, R0: np.ndarray) -> float:
    """Angle between two rotations [rad]."""
    return float(np.linalg.norm(pin.log3(R0.T @ R)))
