"""qpctrl: per-tick QP control for teleoperating a redundant dual-arm robot.

Implements Hayakawa et al., "Singularity Avoidance by Inputting Angular Velocity to a Redundant
Axis During Cooperative Control of a Teleoperated Dual-Arm Robot": two 7-DOF PA10 arms hold an
object with a controlled internal force; near a singularity the operator turns the redundant
axis through the null space without disturbing the object.
"""

from __future__ import annotations

from .controller import BindingJoint, Command, Controller, Mode, Status, Tick
from .errors import (
    DeviceNotAvailable,
    InvalidInput,
    ModelError,
    QpctrlError,
    SolverNotAvailable,
    TaskFileError,
)
from .params import ControllerParams
from .qp import available_solvers
from .robot import (
    DualArm,
    KinematicState,
    SingularFamily,
    SingularityReport,
    known_models,
    load_robot,
)
from .selfmotion import SelfMotionMap, auto_redundant_joint, self_motion_map, suggest_target

__version__ = "0.1.0"

__all__ = [
    "Command",
    "Controller",
    "ControllerParams",
    "Mode",
    "Status",
    "Tick",
    "BindingJoint",
    "available_solvers",
    "DeviceNotAvailable",
    "DualArm",
    "InvalidInput",
    "KinematicState",
    "ModelError",
    "QpctrlError",
    "SingularFamily",
    "SingularityReport",
    "SelfMotionMap",
    "SolverNotAvailable",
    "TaskFileError",
    "auto_redundant_joint",
    "known_models",
    "load_robot",
    "self_motion_map",
    "suggest_target",
]
