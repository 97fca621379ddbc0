"""The MuJoCo slave: arms, object, contact grasp, wrist F/T sensors, joint servos.

See :mod:`qpctrl.sim.slave` for the modelling choices.
"""

from __future__ import annotations

from .slave import MujocoSlave, Slave, scene_path

__all__ = ["MujocoSlave", "Slave", "scene_path"]
