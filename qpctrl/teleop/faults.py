"""Injected faults (a task file's ``[[faults]]`` tables) and the station-side injectors.

A fault is active for master time ``t`` from the end of the grasp (like ``[[master]]``) over
``duration`` seconds. Kinds:

- ``sensor_nan``, ``sensor_zero``, ``sensor_freeze``, ``sensor_spike``: the slave's wrist reading of
  ``arm`` (1, 2, or both when omitted) reads NaN, zero, the last reading before the fault, or the
  true reading plus ``magnitude`` newtons along each force axis (default 500 N);
- ``joint_nan``, ``joint_spike``: the slave's joint reading of ``arm`` (1, 2, or both) reads NaN,
  or the true angles plus ``magnitude`` radians on every joint of the arm (default 0.2 rad: an
  encoder glitch);
- ``link_loss``: nothing gets through the link in either direction;
- ``solver_error``, ``solver_nan``: the slave station's controller call raises, or returns a
  non-finite velocity (injected around the station's call to :meth:`qpctrl.Controller.step`, not in
  the QP back-end).

Fault times are on the master's clock from the grasp's end; the slave is given the same table and
converts with its own clock, so over Zenoh a fault starts within one tick and the link latency of
the intended time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import InvalidInput

__all__ = ["FAULT_KINDS", "Fault", "parse_fault", "FaultyController", "InjectedFault",
           "corrupt_reading", "corrupt_joints", "active"]

FAULT_KINDS = ("sensor_nan", "sensor_zero", "sensor_freeze", "sensor_spike", "link_loss",
               "solver_error", "solver_nan", "joint_nan", "joint_spike")
SENSOR_KINDS = FAULT_KINDS[:4]
JOINT_KINDS = ("joint_nan", "joint_spike")
_DEFAULT_MAGNITUDE = {"sensor_spike": 500.0, "joint_spike": 0.2}  # [N], [rad]


class InjectedFault(RuntimeError):
    """The exception a ``solver_error`` fault raises in place of the controller's tick."""


@dataclass(frozen=True)
class Fault:
    """One injected fault.

    Attributes:
        kind: one of :data:`FAULT_KINDS`.
        t: start, master time from the end of the grasp [s].
        duration: how long it lasts [s], > 0.
        magnitude: the spike's size: [N] for sensor_spike, [rad] for joint_spike.
        arm: 1 or 2, or None for both (sensor and joint faults only).
    """

    kind: str
    t: float
    duration: float
    magnitude: float = 500.0
    arm: int | None = None

    def active(self, tau: float) -> bool:
        """True at time ``tau`` [s] from the grasp's end."""
        return self.t <= tau < self.t + self.duration

    @property
    def arms(self) -> tuple[int, ...]:
        return (0, 1) if self.arm is None else (self.arm - 1,)


def parse_fault(index: int, raw: object) -> Fault:
    """A ``[[faults]]`` entry as a :class:`Fault`; errors name ``faults[index].key``."""
    where = f"faults[{index + 1}]"
    if not isinstance(raw, dict):
        raise InvalidInput(f"{where}: must be a table with kind, t, duration")
    unknown = set(raw) - {"kind", "t", "duration", "magnitude", "arm"}
    if unknown:
        raise InvalidInput(f"{where}: unknown key(s) {', '.join(sorted(unknown))}; accepted: kind, t, "
                           "duration, magnitude, arm")
    kind = raw.get("kind")
    if kind not in FAULT_KINDS:
        raise InvalidInput(f"{where}.kind: {kind!r} is not a fault kind; accepted: {', '.join(FAULT_KINDS)}")

    def number(key: str, default: float | None = None, positive: bool = False) -> float:
        v = raw.get(key, default)
        if v is None:
            raise InvalidInput(f"{where}.{key}: missing (a number [s])")
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise InvalidInput(f"{where}.{key}: must be a finite number, got {v!r}")
        if (positive and v <= 0) or v < 0:
            raise InvalidInput(f"{where}.{key}: must be {'> 0' if positive else '>= 0'}, got {v!r}")
        return float(v)

    arm = raw.get("arm")
    if arm is not None and (isinstance(arm, bool) or arm not in (1, 2)):
        raise InvalidInput(f"{where}.arm: must be 1 or 2, got {arm!r}")
    return Fault(kind=kind, t=number("t"), duration=number("duration", positive=True),
                 magnitude=number("magnitude", _DEFAULT_MAGNITUDE.get(kind, 500.0)), arm=arm)


def active(faults: tuple[Fault, ...], kinds: tuple[str, ...], tau: float) -> list[Fault]:
    """The faults of these kinds active at ``tau`` [s from the grasp's end]."""
    return [f for f in faults if f.kind in kinds and f.active(tau)]


def corrupt_reading(faults: list[Fault], wrenches: np.ndarray, frozen: np.ndarray | None) -> np.ndarray:
    """The wrist reading (2, 6) the station sees while ``faults`` (sensor kinds) are active."""
    w = np.array(wrenches, dtype=float)
    for f in faults:
        for a in f.arms:
            if f.kind == "sensor_nan":
                w[a] = np.nan
            elif f.kind == "sensor_zero":
                w[a] = 0.0
            elif f.kind == "sensor_freeze" and frozen is not None:
                w[a] = frozen[a]
            elif f.kind == "sensor_spike":
                w[a, :3] += f.magnitude
    return w


def corrupt_joints(faults: list[Fault], q: np.ndarray) -> np.ndarray:
    """The joint reading (2n,) [rad] the station sees while ``faults`` (joint kinds) are active."""
    if not faults:
        return q
    out = np.array(q, dtype=float)
    n = out.shape[0] // 2
    for f in faults:
        for a in f.arms:
            if f.kind == "joint_nan":
                out[n * a:n * a + n] = np.nan
            elif f.kind == "joint_spike":
                out[n * a:n * a + n] += f.magnitude
    return out


class FaultyController:
    """The station's controller call with ``solver_error`` / ``solver_nan`` faults around it.

    ``step(tau, q, command, wrenches)`` calls the wrapped :class:`qpctrl.Controller` unless a
    solver fault is active at ``tau``: ``solver_error`` raises :class:`InjectedFault`,
    ``solver_nan`` returns the real tick with its velocity replaced by NaN.
    """

    def __init__(self, controller: Any, faults: tuple[Fault, ...] = ()) -> None:
        self.controller = controller
        self.faults = tuple(f for f in faults if f.kind in ("solver_error", "solver_nan"))

    def step(self, tau: float, q: np.ndarray, command: Any, wrenches: Any, **options: Any) -> Any:
        from dataclasses import replace

        now = [f.kind for f in self.faults if f.active(tau)]
        if "solver_error" in now:
            raise InjectedFault("injected back-end error (solver_error fault)")
        tick = self.controller.step(q, command, wrenches, **options)
        if "solver_nan" in now:
            return replace(tick, qdot=np.full_like(tick.qdot, np.nan))
        return tick
