"""The controller's settings as one frozen, validated dataclass: :class:`ControllerParams`.

``Controller(robot, ..., kp=20.0)`` builds one from its keyword arguments;
``Controller.update_params(internal_force=...)`` replaces it at run time (validated again, the
controller keeps the old one if the new one is invalid).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from ._validate import as_finite_array, nonnegative_float, positive_float, real_number
from .description import TOOL
from .errors import InvalidInput

__all__ = ["ControllerParams", "RELATIVE_MODES"]

RELATIVE_MODES = ("force", "position")


def _relative_modes(mode: object) -> tuple[str, ...]:
    """Six per-axis modes from one mode name or a sequence of six."""
    if isinstance(mode, str):
        modes: tuple[object, ...] = (mode,) * 6
    elif isinstance(mode, list | tuple):
        modes = tuple(mode)
    else:
        modes = ()
    if len(modes) != 6 or not all(isinstance(m, str) for m in modes):
        raise InvalidInput(f"relative_mode must be one of {RELATIVE_MODES} or a sequence of 6 of "
                           f"them (axes x, y, z, rx, ry, rz of Sigma_a), got {mode!r}")
    for m in modes:
        if m not in RELATIVE_MODES:
            raise InvalidInput(f"unknown relative_mode {m!r}; accepted values: "
                               f"{', '.join(RELATIVE_MODES)}")
    return tuple(str(m) for m in modes)


def _six(value: object, name: str) -> tuple[float, ...]:
    if np.ndim(value) == 0:  # type: ignore[arg-type]
        x = as_finite_array(value, (), name).item()
        return (x,) * 6
    return tuple(as_finite_array(value, (6,), name).tolist())


@dataclass(frozen=True)
class ControllerParams:
    """Every gain and setting of a tick, validated on construction.

    Attributes:
        dt: control period [s].
        kp: pose-feedback gain [1/s] on the object pose and the grasp's relative pose;
            ``kp * dt`` must be below 1.
        kf: internal-force gain (6,) [(m/s)/N on forces, (rad/s)/(N m) on torques] (a scalar is
            broadcast); 0.001 worked at a 10 ms tick, 0.002 limit-cycled (docs/theory.md).
        internal_force: the setpoint h_r,d (6,) in Sigma_a [N, N m]; squeezing is +x.
        relative_mode: ``force`` or ``position`` per axis of Sigma_a (x, y, z, rx, ry, rz); one
            name is broadcast.
        position_gamma: fraction of the distance to a position limit allowed per tick, (0, 1].
        max_pose_error: (position [m], rotation [rad]) caps of the fed-back pose errors; the
            object reference is dragged along so that it never runs further than this.
        sensor_sign: +1: the F/T sensors read the arm's wrench on the tool; -1: the tool's on
            the arm.
        tool_mass: mass between each wrist sensor and the object [kg] (compensated).
        tool_com: the tool's centre of mass along each sensor's z axis [m].
        authority_threshold: report an arm when ``|n_j| / |n|`` of its redundant joint is below.
        degraded_tol: a level residual above this makes the tick DEGRADED [m/s, rad/s].
        degraded_damping: where the object's rows (level 1b) are out of reach, their least squares
            is damped by ``lam = degraded_damping * rms column norm`` of their rows
            (dimensionless, >= 0; 0: the exact bounded least squares). The exact optimum of an
            unreachable twist is a vertex of the bounds: next to a wrist limit it runs the
            self-motion at the velocity limits, flipping sign tick by tick, for a few per cent
            of residual (:func:`qpctrl.qp.kernel.level1_optimum`).
        limit_margin: the position bounds stop each joint this far inside its limits [rad] (0:
            at the limits; a slave sets it to its servos' error, so that lag under load never
            carries a joint past a limit the controller stopped it on).
        solver_budget: time budget of a back-end's solve in one tick [s]; None: 10 dt.
    """

    dt: float = 0.001
    kp: float = 10.0
    kf: Any = 0.001
    internal_force: Any = (50.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    relative_mode: Any = "force"
    position_gamma: float = 0.5
    max_pose_error: Any = (0.02, 0.1)
    sensor_sign: float = 1.0
    tool_mass: float = TOOL.mass
    tool_com: float = TOOL.com
    authority_threshold: float = 0.02
    degraded_tol: float = 1e-5
    degraded_damping: float = 0.05
    limit_margin: float = 0.0
    solver_budget: float | None = None
    force_axes: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        put = object.__setattr__
        dt = positive_float(self.dt, "dt")
        kp = positive_float(self.kp, "kp")
        if kp * dt >= 1.0:
            raise InvalidInput(f"kp * dt must be below 1 for a stable pose loop, got kp={kp} 1/s "
                               f"with dt={dt} s")
        kf = _six(self.kf, "kf")
        if min(kf) < 0.0:
            raise InvalidInput(f"kf must be non-negative, got {self.kf!r}")
        gamma = positive_float(self.position_gamma, "position_gamma")
        if gamma > 1.0:
            raise InvalidInput(f"position_gamma must be in (0, 1], got {self.position_gamma}")
        caps = self.max_pose_error
        if not isinstance(caps, list | tuple | np.ndarray) or len(caps) != 2:
            raise InvalidInput(f"max_pose_error must be a pair (position [m], rotation [rad]), "
                               f"got {caps!r}")
        sign = self.sensor_sign
        if isinstance(sign, bool) or sign not in (1, -1):
            raise InvalidInput(f"sensor_sign must be +1 or -1, got {sign!r}")
        budget = self.solver_budget
        modes = _relative_modes(self.relative_mode)
        put(self, "dt", dt)
        put(self, "kp", kp)
        put(self, "kf", kf)
        put(self, "internal_force", tuple(as_finite_array(self.internal_force, (6,),
                                                          "internal_force").tolist()))
        put(self, "relative_mode", modes)
        put(self, "force_axes", np.array([m == "force" for m in modes]))
        put(self, "position_gamma", gamma)
        put(self, "max_pose_error", tuple(positive_float(v, "max_pose_error") for v in caps))
        put(self, "sensor_sign", float(sign))
        put(self, "tool_mass", nonnegative_float(self.tool_mass, "tool_mass", "kg"))
        com = real_number(self.tool_com, "tool_com", "a finite number [m]")
        if not np.isfinite(com):
            raise InvalidInput(f"tool_com must be a finite number [m], got {self.tool_com!r}")
        put(self, "tool_com", com)
        put(self, "authority_threshold", positive_float(self.authority_threshold,
                                                        "authority_threshold"))
        put(self, "degraded_tol", positive_float(self.degraded_tol, "degraded_tol"))
        put(self, "limit_margin", nonnegative_float(self.limit_margin, "limit_margin", "rad"))
        put(self, "degraded_damping", nonnegative_float(self.degraded_damping, "degraded_damping",
                                                        "1"))
        put(self, "solver_budget", 10.0 * dt if budget is None else
            positive_float(budget, "solver_budget"))

    def replace(self, **changes: Any) -> ControllerParams:
        """A validated copy with ``changes`` (field names as in the class)."""
        names = {f.name for f in fields(self) if f.init}
        unknown = sorted(set(changes) - names)
        if unknown:
            raise InvalidInput(f"unknown controller parameter(s) {', '.join(unknown)}; accepted "
                               f"values: {', '.join(sorted(names))}")
        return replace(self, **changes)
