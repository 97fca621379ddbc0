"""What the operator's master station produces each tick: one :class:`MasterInput`.

The seed system's master arms each have a 6-axis force sensor in the grip, a button and a jog-dial
lever. Master Arm 2 drives the object (its force maps to the object twist); in redundancy control
Master Arm i's z-force drives arm i's redundant axis (the paper's eq. 6,
``omega_i = K_a [(I - S1)]_33 f_z,i``). Devices (scripted, keyboard, gamepad, SpaceMouse) all
reduce to this one record, so the rest of the system never knows which device is plugged in.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from .._validate import as_finite_array

__all__ = ["MasterInput", "MasterDevice", "redundant_rates_from_forces"]


def _zeros6() -> np.ndarray:
    return np.zeros(6)


def _zeros26() -> np.ndarray:
    return np.zeros((2, 6))


@dataclass
class MasterInput:
    """One tick of operator input.

    Attributes:
        object_twist: (6,) commanded twist of the object frame Sigma_a, world axes [m/s, rad/s]
            (Master Arm 2, already scaled by the device's gains).
        forces: (2, 6) force/torque the operator applies to Master Arm 1 and 2, grip axes [N, N m];
            only the z-force (index 2) is used, for the redundant-axis rates (eq. 6).
        lever_up: the jog-dial lever: up = redundancy control, down = cooperative control.
        select: the grip button, pressed this tick (selects the ghost's configuration).
        quit: the operator asked to end the session (keyboard ``q``, gamepad start button).
        resume: the operator's explicit action that ends a link SAFE_HOLD, pressed this tick.
        suggest: in PREVIEW, move the ghost to the self-motion map's suggestion (the nearest
            reachable configuration with w at the threshold plus a margin), pressed this tick.
        internal_force: (6,) a new internal-force setpoint h_r,d in Sigma_a [N, N m], or None
            for the task's.
        relative_mode: six "force" | "position", the per-axis relative control, or None for
            the task's.
    """

    object_twist: np.ndarray = field(default_factory=_zeros6)
    forces: np.ndarray = field(default_factory=_zeros26)
    lever_up: bool = False
    select: bool = False
    quit: bool = False
    resume: bool = False
    suggest: bool = False
    internal_force: np.ndarray | None = None
    relative_mode: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        self.object_twist = as_finite_array(self.object_twist, (6,), "object_twist")
        self.forces = as_finite_array(self.forces, (2, 6), "forces")
        if self.internal_force is not None:
            self.internal_force = as_finite_array(self.internal_force, (6,), "internal_force")


def redundant_rates_from_forces(forces: np.ndarray, K_a: float, S1: np.ndarray) -> np.ndarray:
    """Eq. 6: ``omega_i = K_a [(I - S1)]_33 f_z,i`` for both arms, (2,) [rad/s].

    Args:
        forces: (2, 6) master-arm forces [N, N m].
        K_a: force-to-rate gain [(rad/s)/N].
        S1: (6, 6) the current master selection matrix (I in cooperative mode, 0 in redundancy).
    """
    gate = (np.eye(6) - S1)[2, 2]
    return K_a * gate * np.asarray(forces)[:, 2]


class MasterDevice(Protocol):
    """A source of operator input, polled once per control tick."""

    def read(self, t: float) -> MasterInput:
        """The operator's input at time ``t`` [s]; never blocks."""
        ...

    def close(self) -> None:
        """Release the device (terminal mode, joystick, HID handle)."""
        ...
