"""Master devices: each produces one :class:`~qpctrl.teleop.master.MasterInput` per tick.

- ``scripted``: :class:`ScriptedMaster`, a timeline (the task file's operator script).
- ``keyboard``: :class:`KeyboardMaster`, the terminal (stdlib only).
- ``gamepad``: :class:`GamepadMaster`, pygame joystick events (``pip install 'qpctrl[devices]'``).
- ``spacemouse``: :class:`SpaceMouseMaster`, pyspacemouse (the same extra, plus Debian's
  ``libhidapi-hidraw0``).

pygame and pyspacemouse are imported only when their device is opened; a missing package or device
raises :class:`~qpctrl.errors.DeviceNotAvailable` saying what to install or plug in.
"""

from __future__ import annotations

from typing import Any

from ..._validate import check_choice
from ..master import MasterDevice
from .gamepad import GamepadMaster
from .keyboard import KeyboardMaster
from .scripted import ScriptedMaster, Segment, TimelineError
from .spacemouse import SpaceMouseMaster

__all__ = [
    "DEVICES",
    "GamepadMaster",
    "KeyboardMaster",
    "ScriptedMaster",
    "Segment",
    "SpaceMouseMaster",
    "TimelineError",
    "open_device",
]

DEVICES: dict[str, type] = {
    "scripted": ScriptedMaster,
    "keyboard": KeyboardMaster,
    "gamepad": GamepadMaster,
    "spacemouse": SpaceMouseMaster,
}


def open_device(name: str, **kw: Any) -> MasterDevice:
    """Open the master device ``name`` ("scripted", "keyboard", "gamepad" or "spacemouse").

    Args:
        name: the device.
        **kw: its constructor's arguments (``timeline`` for "scripted"; gains for the others).

    Raises:
        InvalidInput: ``name`` is not one of the accepted values.
        DeviceNotAvailable: the device's package or hardware is missing.
    """
    check_choice(name, DEVICES, "master device")
    return DEVICES[name](**kw)
