"""A master device that plays a redundancy-experiment timeline (the paper's Sec. V files).

A Sec. V ``[[timeline]]`` states what the operator does segment by segment: hold, move the
redundant axes at a profiled rate, or carry the object; it may change the internal-force setpoint
and the per-axis relative control. :class:`TimelineMaster` turns it into the master station's
:class:`~qpctrl.teleop.master.MasterInput`, so Sec. V runs through the same two stations as every
other task file (with the ghost off, the lever goes straight to REDUNDANCY):

- ``redundancy``: lever up, Master Arm i's z-force ``f_z,i = rate_i / K_a`` (eq. 6 returns the
  rate);
- ``cooperative``: lever down, the object twist;
- ``hold``: lever down, nothing (cooperative control with a zero twist);
- every tick: the setpoint and the relative modes the timeline has reached.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ...io.taskfile import Segment, Task
from ..master import MasterInput
from ..station_common import raised_cosine

__all__ = ["TimelineMaster", "OperatorInput", "operator_input"]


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


class TimelineMaster:
    """Plays ``task``'s timeline (a :class:`qpctrl.io.taskfile.Task`).

    Args:
        task: the loaded Sec. V task file.
        K_a: the master station's eq. 6 gain [(rad/s)/N].
    """

    def __init__(self, task: Any, K_a: float) -> None:
        self.task, self.K_a = task, float(K_a)

    def read(self, t: float) -> MasterInput:
        """The input at master time ``t`` [s] from the end of the grasp."""

        op = operator_input(self.task, self.task.grasp_duration + t)
        forces = np.zeros((2, 6))
        lever = op.phase == "redundancy"
        if lever:
            forces[:, 2] = np.array(op.redundant_rate) / self.K_a
        twist = np.array(op.object_twist) if op.phase == "cooperative" else np.zeros(6)
        return MasterInput(object_twist=twist, forces=forces, lever_up=lever,
                           internal_force=np.array(op.internal_force),
                           relative_mode=tuple(op.relative_mode))

    def close(self) -> None:
        """Nothing to release."""
