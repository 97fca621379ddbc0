"""What both stations share: the status names, the logged transition, the path follower, the
controller they build, the guarded tick, the 7-number pose and the stop ramp.

Imports neither station (:mod:`qpctrl.teleop.master_station`, :mod:`qpctrl.teleop.slave_station`).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..controller import Controller, Status
from ..robot import DualArm
from .config import TeleopConfig
from .hold_latch import HOLD_NAMES
from .phases import Phase

__all__ = ["STATUS_NAMES", "HOLD_NAMES", "Transition", "PathFollower", "make_controller", "safe_tick",
           "pose_from7", "stop_scale", "STOP_TIME", "raised_cosine", "degraded_explanation"]

log = logging.getLogger("qpctrl")

STATUS_NAMES = ("OK", "DEGRADED", "FAILED", "FAULT")  # SlaveState.status codes


@dataclass(frozen=True)
class Transition:
    """One logged phase change at master time ``t`` [s]."""

    t: float
    old: Phase
    new: Phase
    reason: str


class PathFollower:
    """Tracks a recorded path's redundant-joint trajectory through the null space.

    rate_i(tau) = (j_i(tau + dt) - j_i(tau)) / dt + k (j_i(tau) - measured_i): feed-forward of the
    recorded motion plus feedback [1/s], so the follower arrives where the path ends.

    Args:
        times: (N,) sample times [s]; joint_values: (N, 2) redundant joints [rad];
        speed: how many times faster than recorded; gain: k [1/s].
    """

    def __init__(self, times: np.ndarray, joint_values: np.ndarray, speed: float, gain: float):
        times = np.asarray(times, dtype=float)
        self.times = (times - times[0]) / speed
        self.values = np.asarray(joint_values, dtype=float)  # (N, 2)
        self.gain = gain

    def target(self, tau: float) -> np.ndarray:
        return np.array([np.interp(tau, self.times, self.values[:, a]) for a in range(2)])

    def rates(self, tau: float, measured: np.ndarray, dt: float) -> np.ndarray:
        ff = (self.target(tau + dt) - self.target(tau)) / dt
        return ff + self.gain * (self.target(tau) - measured)

    @property
    def duration(self) -> float:
        return float(self.times[-1])


def make_controller(robot: DualArm, cfg: TeleopConfig, grasp: Any, **settings: Any) -> Controller:
    """A Controller with the session's gains (``cfg``: a :class:`~qpctrl.teleop.config.TeleopConfig`;
    ``settings``: further :class:`~qpctrl.params.ControllerParams` fields, e.g. the slave's
    ``limit_margin``)."""
    kf = (cfg.force_gain,) * 3 + (cfg.moment_gain,) * 3
    # "auto" is chosen per arm at each stop (MasterStation._choose_joints); until then the default
    joint = "default" if cfg.redundant_joint == "auto" else cfg.redundant_joint
    return Controller(robot, solver=cfg.solver, dt=cfg.dt, redundant_joint=joint,
                      grasp=grasp, kp=cfg.pose_gain, kf=kf, internal_force=cfg.internal_force,
                      relative_mode=tuple(cfg.relative_mode),
                      collision=cfg.collision,
                      tool_mass=robot.tool_mass, tool_com=robot.tool_com, **settings)


def safe_tick(call: Any, *args: Any) -> tuple[Any, str]:
    """Run one controller tick; a raise, a FAILED status or a non-finite velocity is a fault.

    Returns:
        ``(tick, "")`` for a good tick, or ``(None, reason)``: the caller commands zero velocity.
    """
    try:
        tick = call(*args)
    except Exception as err:  # noqa: BLE001 - any back-end failure is a fault, never a crash
        return None, f"controller raised {type(err).__name__}: {err}"
    if tick.status is Status.FAILED:
        return None, f"controller tick FAILED: {tick.message}"
    if not np.all(np.isfinite(tick.qdot)):
        return None, "controller tick returned a non-finite velocity"
    return tick, ""


def raised_cosine(x: float) -> float:
    """0 -> 1 smoothly over x in [0, 1] (clipped outside): 1/2 - cos(pi x)/2."""
    x = min(max(x, 0.0), 1.0)
    return 0.5 - 0.5 * math.cos(math.pi * x)


def degraded_explanation(tick: Any, ctrl: Controller) -> tuple[str, float, str]:
    """Why a tick is DEGRADED: ``(level, residual, binding)``; ``("", 0.0, "")`` for any other tick.

    ``level`` names the highest-priority level not met (``"1"``, or ``"1a"`` / ``"1b"`` where the
    controller splits level 1, ``"2"`` the redundant rates), ``residual`` is its
    ``||A_k qdot - b_k||`` [m/s, rad/s] and ``binding`` the comma-separated names of the joints
    at a bound of level 0 (the limits that stop the level), "" if none is. The one place the
    stations read a tick's explanation: where the Tick names them itself
    (``degraded_level_name``, ``binding_joint_names``) those are used; else the joints at their
    bounds in the tick's own problem (:meth:`~qpctrl.controller.Controller.problem`).
    """
    if tick is None or tick.status is not Status.DEGRADED:
        return "", 0.0, ""
    level = str(getattr(tick, "degraded_level_name", None) or tick.degraded_level or "")
    residual = float(tick.residual)
    names = getattr(tick, "binding_joint_names", None)
    if names is None:
        try:
            prob = ctrl.problem(tick.mode)
            qd = np.asarray(tick.qdot, dtype=float)
            tol = 1e-9 + 1e-7 * np.maximum(np.abs(prob.lb), np.abs(prob.ub))
            at = (qd <= prob.lb + tol) | (qd >= prob.ub - tol)
            names = [ctrl.robot.joint_names[i] for i in np.flatnonzero(at)]
        except Exception:  # noqa: BLE001 - an explanation never stops a tick
            names = []
    return level, residual, ",".join(str(n) for n in names)


def _pose7(T: np.ndarray) -> np.ndarray:
    import pinocchio as pin

    quat = pin.Quaternion(T[:3, :3])  # x, y, z, w
    return np.r_[T[:3, 3], quat.w, quat.x, quat.y, quat.z]


def pose_from7(p: np.ndarray) -> np.ndarray:
    """world_T_object (4, 4) from a position and a (w, x, y, z) quaternion; NaN in, NaN out."""
    if not np.all(np.isfinite(p)):
        return np.full((4, 4), np.nan)
    import pinocchio as pin

    T = np.eye(4)
    T[:3, :3] = pin.Quaternion(p[3], p[4], p[5], p[6]).normalized().toRotationMatrix()
    T[:3, 3] = p[:3]
    return T


# the time the object twist takes to ramp to zero when cooperation stops at HOLD [s]; with
# stop_scale the arms travel a quarter of the carry's speed times this (5 mm at 5 cm/s)
STOP_TIME = 0.4


def stop_scale(x: float) -> float:
    """The fraction of the carry's twist left at ``x`` = time since the stop / STOP_TIME:
    ``(1 - x)^3``, 0 from ``x = 1`` on.

    The arms decelerate hardest at once (3 v_0 / STOP_TIME, 0.375 m/s^2 after a 5 cm/s carry)
    and the deceleration and its rate fall to zero at the end, so the arms arrive at rest on
    their servos: the slave's first HOLD command finds them still. A raised-cosine ramp of the
    same travel (0.2 s) ends at a finite rate of deceleration (a jerk step), and the arms, each a
    servo-sprung mass carrying the object, swung back by 0.05 mm after it (docs/theory.md
    section 9).
    """
    if x >= 1.0 - 1e-9:  # (the tick that ends the ramp, whatever the rounding of its time)
        return 0.0
    return (1.0 - max(x, 0.0)) ** 3
