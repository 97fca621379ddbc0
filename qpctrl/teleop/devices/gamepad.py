"""A master device on a gamepad, through pygame's joystick events (the ``devices`` extra)."""

from __future__ import annotations

import logging
import os
from collections.abc import Mapping
from typing import Any

import numpy as np

from ...errors import DeviceNotAvailable, InvalidInput
from ..master import MasterInput
from ._common import EXTRA_HINT, deadzone, motion_gains

__all__ = ["GamepadMaster", "AXES", "BUTTONS"]

log = logging.getLogger("qpctrl")

#: Default axis indices (SDL2's joystick layout of an Xbox-style pad on Linux).
AXES: dict[str, int] = {"left_x": 0, "left_y": 1, "left_trigger": 2, "right_x": 3, "right_y": 4,
                        "right_trigger": 5}
#: Default button indices (same layout).
BUTTONS: dict[str, int] = {"a": 0, "b": 1, "x": 2, "y": 3, "lb": 4, "rb": 5, "back": 6, "start": 7}


def _import_pygame() -> Any:
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    try:
        import pygame
    except ImportError as err:
        raise DeviceNotAvailable(
            f"the gamepad master needs pygame, which is not installed: {EXTRA_HINT}") from err
    return pygame


class GamepadMaster:
    """Drive the master station from a gamepad.

    Map (stick axes: up and left are negative in SDL; "up" below means pushed away from you):

    ==================  ==================================================================
    left stick up/down  object +x / -x, up to ``linear_speed`` [m/s]
    left stick l/r      object +y / -y (left = +y)
    right trigger       object +z (proportional to how far it is pulled)
    left trigger        object -z
    right stick l/r     object rotation about z, left = + (up to ``angular_speed`` [rad/s])
    right stick up/dn   object rotation about y, up = +
    D-pad right/left    object rotation about x, right = +
    LB held             the right stick's up/down becomes Master Arm 1's z-force, up = + (up to
                        ``force`` [N]; arm 1's redundant axis, eq. 6) instead of rotation about y
    RB held             the same for Master Arm 2 (both held: both arms)
    A                   select (a one-tick press)
    X                   suggest: in PREVIEW, the ghost goes to the self-motion map's suggestion
    B                   toggle the lever (down = cooperative, up = redundancy / preview); starts down
    start               quit (stays set)
    ==================  ==================================================================

    Sticks and triggers go through a ``deadzone`` (rescaled so full deflection is still 1). The
    state is updated only from pygame events (JOYAXISMOTION, JOYBUTTONDOWN/UP, JOYHATMOTION,
    JOYDEVICEREMOVED), so tests can ``pygame.event.post`` synthetic ones under ``SDL_VIDEODRIVER=dummy``.
    Unplugging the pad zeroes every motion (the robot holds).

    Args:
        linear_speed: object speed at full deflection [m/s].
        angular_speed: object angular speed at full deflection [rad/s].
        force: master-arm z-force at full deflection [N].
        deadzone: stick/trigger deadzone, fraction of full deflection in [0, 1).
        index: which joystick (pygame's device index).
        require_device: ``False`` runs without a physical joystick (events from any source are
            taken, e.g. posted by tests).
        axes: override entries of :data:`AXES` (name -> axis index).
        buttons: override entries of :data:`BUTTONS` (name -> button index).
        trigger_range: a trigger's axis value at rest and fully pulled (SDL: -1 and 1).

    Raises:
        DeviceNotAvailable: pygame is missing, or no joystick is plugged in (and ``require_device``).
    """

    def __init__(self, linear_speed: float = 0.02, angular_speed: float = 0.1, force: float = 10.0,
                 deadzone: float = 0.1, index: int = 0, require_device: bool = True,
                 axes: Mapping[str, int] | None = None, buttons: Mapping[str, int] | None = None,
                 trigger_range: tuple[float, float] = (-1.0, 1.0)):
        self.linear_speed, self.angular_speed, self.force, self.deadzone = motion_gains(
            linear_speed, angular_speed, force, deadzone)
        self.axes = self._merge(AXES, axes, "axes")
        self.buttons = self._merge(BUTTONS, buttons, "buttons")
        rest, full = (float(v) for v in trigger_range)
        if rest == full:
            raise InvalidInput(f"trigger_range needs different rest and full values, got {trigger_range!r}")
        self._trigger_range = (rest, full)
        self._axis: dict[int, float] = {self.axes["left_trigger"]: rest, self.axes["right_trigger"]: rest}
        self._held: set[int] = set()
        self._hat = (0, 0)
        self._lever_up = False
        self._select = False
        self._suggest = False
        self._quit = False

        pg = _import_pygame()
        self._pg = pg
        if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            os.environ.setdefault("SDL_VIDEODRIVER", "dummy")  # pygame's event queue needs a video driver
        try:
            if not pg.display.get_init():
                pg.display.init()
            pg.joystick.init()
        except pg.error as err:
            raise DeviceNotAvailable(f"pygame could not start its event system: {err} "
                                     "(headless? set SDL_VIDEODRIVER=dummy)") from err
        self._types = (pg.JOYAXISMOTION, pg.JOYBUTTONDOWN, pg.JOYBUTTONUP, pg.JOYHATMOTION,
                       pg.JOYDEVICEREMOVED)
        self._joystick = None
        self._instance_id: int | None = None
        count = pg.joystick.get_count()
        if require_device:
            if count == 0:
                raise DeviceNotAvailable("no gamepad found: plug in a gamepad (pygame sees no joystick)")
            if not 0 <= index < count:
                raise DeviceNotAvailable(f"no gamepad at index {index}: pygame sees {count} joystick(s); "
                                         "plug in a gamepad or choose another index")
            self._joystick = pg.joystick.Joystick(index)
            self._joystick.init()
            self._instance_id = self._joystick.get_instance_id()
            log.info("gamepad master: %s (%d axes, %d buttons)", self._joystick.get_name(),
                     self._joystick.get_numaxes(), self._joystick.get_numbuttons())

    @staticmethod
    def _merge(defaults: dict[str, int], override: Mapping[str, int] | None, name: str) -> dict[str, int]:
        out = dict(defaults)
        for key, value in (override or {}).items():
            if key not in defaults:
                raise InvalidInput(f"unknown {name} entry {key!r}; accepted: {', '.join(defaults)}")
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise InvalidInput(f"{name}[{key!r}] must be a non-negative integer index, got {value!r}")
            out[key] = value
        return out

    def _trigger(self, name: str) -> float:
        rest, full = self._trigger_range
        value = self._axis.get(self.axes[name], rest)
        pulled = min(1.0, max(0.0, (value - rest) / (full - rest)))
        return deadzone(pulled, self.deadzone)

    def _stick(self, name: str) -> float:
        return deadzone(self._axis.get(self.axes[name], 0.0), self.deadzone)

    def _handle(self, event: Any) -> None:
        pg = self._pg
        mine = self._instance_id
        if mine is not None and getattr(event, "instance_id", mine) != mine:
            return
        if event.type == pg.JOYAXISMOTION:
            self._axis[int(event.axis)] = float(event.value)
        elif event.type == pg.JOYHATMOTION:
            if getattr(event, "hat", 0) == 0:
                self._hat = (int(event.value[0]), int(event.value[1]))
        elif event.type == pg.JOYBUTTONDOWN:
            b = int(event.button)
            self._held.add(b)
            if b == self.buttons["a"]:
                self._select = True
            elif b == self.buttons["b"]:
                self._lever_up = not self._lever_up
            elif b == self.buttons["start"]:
                self._quit = True
            elif b == self.buttons["x"]:
                self._suggest = True
        elif event.type == pg.JOYBUTTONUP:
            self._held.discard(int(event.button))
        elif event.type == pg.JOYDEVICEREMOVED:
            log.warning("gamepad master: the gamepad was unplugged; motion zeroed")
            rest = self._trigger_range[0]
            self._axis = {self.axes["left_trigger"]: rest, self.axes["right_trigger"]: rest}
            self._held.clear()
            self._hat = (0, 0)

    def read(self, t: float) -> MasterInput:
        """Process the pending joystick events and return the input at ``t`` [s] (never blocks)."""
        for event in self._pg.event.get(self._types):
            self._handle(event)
        lb = self.buttons["lb"] in self._held
        rb = self.buttons["rb"] in self._held
        right_y = -self._stick("right_y")
        twist = np.array([
            -self._stick("left_y") * self.linear_speed,
            -self._stick("left_x") * self.linear_speed,
            (self._trigger("right_trigger") - self._trigger("left_trigger")) * self.linear_speed,
            float(self._hat[0]) * self.angular_speed,
            0.0 if (lb or rb) else right_y * self.angular_speed,
            -self._stick("right_x") * self.angular_speed,
        ])
        forces = np.zeros((2, 6))
        if lb:
            forces[0, 2] = right_y * self.force
        if rb:
            forces[1, 2] = right_y * self.force
        select_, suggest = self._select, self._suggest
        self._select = self._suggest = False
        return MasterInput(object_twist=twist, forces=forces, lever_up=self._lever_up, select=select_,
                           quit=self._quit, suggest=suggest)

    def close(self) -> None:
        """Release the joystick (pygame itself stays initialised for other users)."""
        if self._joystick is not None:
            try:
                self._joystick.quit()
            except self._pg.error:
                pass
            self._joystick = None

    def __enter__(self) -> GamepadMaster:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
