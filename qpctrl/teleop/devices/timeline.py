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

from typing import Any

import numpy as np

from ..master import MasterInput

__all__ = ["TimelineMaster"]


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
        from ...sim.experiment import operator_input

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
