"""The MuJoCo slave: arms, object, contact grasp, wrist F/T sensors, joint servos.

See :mod:`qpctrl.sim.slave` for the modelling choices and :mod:`qpctrl.sim.from_spec` for the
scene of a robot spec (built from the robot's own model file).
"""

from __future__ import annotations

from .slave import MujocoSlave, Slave, scene_path

__all__ = ["MujocoSlave", "Slave", "scene_path"]
