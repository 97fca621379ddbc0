"""A master device on a 3Dconnexion SpaceMouse, through pyspacemouse (the ``devices`` extra)."""

from __future__ import annotations

import contextlib
import io
import logging
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np

from ...errors import DeviceNotAvailable, InvalidInput
from ..master import MasterInput
from ._common import EXTRA_HINT, HIDAPI_HINT, deadzone, motion_gains

__all__ = ["SpaceMouseMaster"]

log = logging.getLogger("qpctrl")

_READS_PER_TICK = 8  # non-blocking HID reads per tick: translation and rotation can come as separate reports


def _open_pyspacemouse(device: str | None) -> Any:
    try:
        import pyspacemouse
    except ImportError as err:
        raise DeviceNotAvailable(f"the SpaceMouse master needs pyspacemouse, which is not installed: "
                                 f"{EXTRA_HINT} (and the HID library: {HIDAPI_HINT})") from err
    except (OSError, AttributeError) as err:  # some versions load the HID library at import
        raise DeviceNotAvailable(f"pyspacemouse cannot load the HID library ({err}): {HIDAPI_HINT}") from err
    kwargs: dict[str, Any] = {"nonblocking": True}
    if device is not None:
        kwargs["device"] = device
    convention = getattr(pyspacemouse, "AxisConvention", None)
    if convention is not None and hasattr(convention, "HID_Z_UP"):
        kwargs["axis_convention"] = convention.HID_Z_UP  # right-handed, z up (pyspacemouse >= 2)
    out = io.StringIO()
    try:
        with contextlib.redirect_stdout(out), warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            dev = pyspacemouse.open(**kwargs)
    except (RuntimeError, ValueError, OSError, AttributeError) as err:
        text = str(err)
        if "HID" in text or isinstance(err, OSError | AttributeError):
            raise DeviceNotAvailable(
                f"pyspacemouse cannot use the HID library ({text}): {HIDAPI_HINT}, "
                "and allow access to /dev/hidraw* (udev rule or the plugdev group)") from err
        raise DeviceNotAvailable(f"no SpaceMouse found ({text}): plug in a SpaceMouse") from err
    if dev is None:  # pyspacemouse 1.x returns None when nothing is found
        raise DeviceNotAvailable("no SpaceMouse found: plug in a SpaceMouse")
    if out.getvalue().strip():
        log.info("spacemouse master: %s", out.getvalue().strip())
    return dev


class SpaceMouseMaster:
    """Drive the master station from a SpaceMouse.

    Map (pyspacemouse's right-handed, z-up convention; each axis in [-1, 1]):

    ======================  ===============================================================
    lever down: x, y, z     object twist [vx, vy, vz] = ``linear_speed`` * (x, y, z) [m/s]
    lever down: roll,       object twist [wx, wy, wz] = ``angular_speed`` * (roll, pitch, yaw)
    pitch, yaw              [rad/s]
    lever up: z             z-force of the selected master arm (``arm``) = ``force`` * z [N]
                            (that arm's redundant axis, eq. 6); the object twist is zero
    ``select_button`` (0)   select (one tick, on press)
    ``lever_button`` (1)    toggle the lever (down = cooperative, up = redundancy / preview)
    ``arm_button`` (none)   toggle the selected arm between 1 and 2
    ``quit_button`` (none)  quit (stays set)
    ``suggest_button`` (none) suggest: in PREVIEW, the ghost goes to the map's suggestion
    ======================  ===============================================================

    Axes go through ``deadzone`` (rescaled so full deflection is still 1). Buttons act on the press
    (a 0 -> 1 change between two reads).

    Args:
        linear_speed: object speed at full deflection [m/s].
        angular_speed: object angular speed at full deflection [rad/s].
        force: master-arm z-force at full deflection [N].
        deadzone: fraction of full deflection ignored, in [0, 1).
        arm: the master arm (1 or 2) whose z-force the puck drives with the lever up.
        select_button, lever_button, arm_button, quit_button, suggest_button: button indices
            (``None``: unused; a two-button puck has no spare one for suggest by default).
        device: pyspacemouse device name (``None``: the first one found).
        state_source: instead of a device, a zero-argument callable (or an object with ``read()``)
            returning states with ``x, y, z, roll, pitch, yaw`` and ``buttons`` (a list of 0/1); for
            tests and replays.

    Raises:
        DeviceNotAvailable: pyspacemouse or libhidapi is missing, or no SpaceMouse is plugged in.
    """

    def __init__(self, linear_speed: float = 0.02, angular_speed: float = 0.1, force: float = 10.0,
                 deadzone: float = 0.05, arm: int = 2, select_button: int | None = 0,
                 lever_button: int | None = 1, arm_button: int | None = None, quit_button: int | None = None,
                 suggest_button: int | None = None,
                 device: str | None = None, state_source: Callable[[], Any] | Any | None = None):
        self.linear_speed, self.angular_speed, self.force, self.deadzone = motion_gains(
            linear_speed, angular_speed, force, deadzone)
        if arm not in (1, 2) or isinstance(arm, bool):
            raise InvalidInput(f"arm must be 1 or 2, got {arm!r}")
        self.selected_arm = int(arm)
        self._button_of: dict[str, int | None] = {}
        for name, value in (("select_button", select_button), ("lever_button", lever_button),
                            ("arm_button", arm_button), ("quit_button", quit_button),
                            ("suggest_button", suggest_button)):
            if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 0):
                raise InvalidInput(f"{name} must be a non-negative button index or None, got {value!r}")
            self._button_of[name] = value
        self._prev_buttons: list[int] = []
        self._lever_up = False
        self._quit = False
        self._device: Any = None
        if state_source is not None:
            read = getattr(state_source, "read", state_source)
            if not callable(read):
                raise InvalidInput("state_source must be a callable or have a read() method")
            self._source: Callable[[], Any] = read
            self._reads = 1
        else:
            self._device = _open_pyspacemouse(device)
            self._source = self._device.read
            self._reads = _READS_PER_TICK

    def _pressed(self, buttons: list[int], name: str) -> bool:
        b = self._button_of[name]
        if b is None or b >= len(buttons):
            return False
        was = self._prev_buttons[b] if b < len(self._prev_buttons) else 0
        return bool(buttons[b]) and not was

    def read(self, t: float) -> MasterInput:
        """Read the puck (never blocks) and return the input at ``t`` [s]."""
        state = None
        for _ in range(self._reads):
            state = self._source()
        if state is None:
            return MasterInput(lever_up=self._lever_up, quit=self._quit)
        axes = [deadzone(float(getattr(state, k)), self.deadzone)
                for k in ("x", "y", "z", "roll", "pitch", "yaw")]
        buttons = [int(bool(b)) for b in (getattr(state, "buttons", None) or [])]
        select_ = self._pressed(buttons, "select_button")
        if self._pressed(buttons, "lever_button"):
            self._lever_up = not self._lever_up
        if self._pressed(buttons, "arm_button"):
            self.selected_arm = 3 - self.selected_arm
        if self._pressed(buttons, "quit_button"):
            self._quit = True
        suggest = self._pressed(buttons, "suggest_button")
        self._prev_buttons = buttons
        twist = np.zeros(6)
        forces = np.zeros((2, 6))
        if self._lever_up:
            forces[self.selected_arm - 1, 2] = axes[2] * self.force
        else:
            twist[:3] = np.array(axes[:3]) * self.linear_speed
            twist[3:] = np.array(axes[3:]) * self.angular_speed
        return MasterInput(object_twist=twist, forces=forces, lever_up=self._lever_up, select=select_,
                           quit=self._quit, suggest=suggest)

    def close(self) -> None:
        """Release the HID device (idempotent)."""
        if self._device is not None:
            dev, self._device = self._device, None
            close = getattr(dev, "close", None)
            if callable(close):
                close()

    def __enter__(self) -> SpaceMouseMaster:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
