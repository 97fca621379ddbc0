"""A master device on the terminal keyboard (stdlib only: termios, tty, select)."""

from __future__ import annotations

import atexit
import codecs
import logging
import math
import os
import select
import sys
from collections.abc import Iterable
from typing import IO, Any

import numpy as np

from ..._validate import finite_time
from ...errors import DeviceNotAvailable
from ..master import MasterInput
from ._common import gain

__all__ = ["KeyboardMaster", "KEYMAP"]

log = logging.getLogger("qpctrl")

#: Motion keys: character -> (what, index, sign). ``what`` is "twist" (index into the object twist
#: [vx, vy, vz, wx, wy, wz]) or "force" (index of the master arm, 0 = Master Arm 1).
KEYMAP: dict[str, tuple[str, int, float]] = {
    "w": ("twist", 0, +1.0), "s": ("twist", 0, -1.0),   # translate x
    "a": ("twist", 1, +1.0), "d": ("twist", 1, -1.0),   # translate y
    "r": ("twist", 2, +1.0), "f": ("twist", 2, -1.0),   # translate z
    "i": ("twist", 3, +1.0), "k": ("twist", 3, -1.0),   # rotate about x
    "j": ("twist", 4, +1.0), "l": ("twist", 4, -1.0),   # rotate about y
    "u": ("twist", 5, +1.0), "o": ("twist", 5, -1.0),   # rotate about z
    "1": ("force", 0, +1.0), "2": ("force", 0, -1.0),   # z-force on Master Arm 1 (arm 1's S3)
    "3": ("force", 1, +1.0), "4": ("force", 1, -1.0),   # z-force on Master Arm 2 (arm 2's S3)
}
SELECT_KEY = " "
LEVER_KEY = "v"
RESUME_KEY = "g"  # "go on": leave a link SAFE_HOLD
SUGGEST_KEY = "m"  # the self-motion map's suggestion (PREVIEW)
QUIT_KEYS = ("q", "\x03")  # q, or Ctrl-C if it reaches us as a character
STOP_KEY = "x"

_ESC = "\x1b"
_ESC_TIMEOUT = 0.1  # [s] a lone ESC older than this is dropped instead of starting a sequence


class KeyboardMaster:
    """Drive the master station from a terminal.

    Key map (case-insensitive; arrow and other escape-sequence keys are ignored):

    =========  ===========================================================
    w / s      object +x / -x at ``linear_speed`` [m/s] (default 0.05)
    a / d      object +y / -y
    r / f      object +z / -z
    i / k      object rotation +/- about x at ``angular_speed`` [rad/s]
    j / l      object rotation +/- about y
    u / o      object rotation +/- about z
    1 / 2      +/- ``force`` [N] z-force on Master Arm 1 (arm 1's redundant axis, eq. 6)
    3 / 4      +/- ``force`` [N] z-force on Master Arm 2 (arm 2's redundant axis)
    space      select (a one-tick press)
    v          toggle the lever (down = cooperative, up = redundancy / preview); starts down
    g          resume: the explicit action that ends a link SAFE_HOLD (a one-tick press)
    m          suggest: in PREVIEW, the ghost goes to the self-motion map's suggestion
    x          stop: release every held motion key at once
    q          quit (stays set)
    =========  ===========================================================

    Hold-to-move: a terminal sends a key once, then (after its auto-repeat delay, typically
    0.25-0.6 s) repeats it ~30 times a second while held. A first press keeps its axis moving for
    ``initial_hold`` [s]; each repeat extends the motion to ``hold`` [s] after it. So a held key
    moves steadily and the motion stops at most ``max(initial_hold, hold)`` after release. The
    opposite key of an axis replaces the current direction at once.

    The decoding is the pure method :meth:`feed` (no I/O), which tests and scripted key playback
    call directly; :meth:`read` drains the terminal without blocking and calls it.

    Args:
        linear_speed: object speed per translation key [m/s].
        angular_speed: object angular speed per rotation key [rad/s].
        force: z-force per force key [N].
        hold: motion kept after an auto-repeat [s].
        initial_hold: motion kept after a first press [s] (covers the terminal's repeat delay).
        stream: the terminal: a file object with ``fileno()`` or a file descriptor; ``None`` means
            ``sys.stdin``. It is put in cbreak mode (no line buffering, no echo) and restored by
            :meth:`close`, on leaving a ``with`` block, on an exception inside :meth:`read`, and at exit.
        require_device: ``False`` opens no terminal at all (for :meth:`feed`-only use in tests).

    Raises:
        DeviceNotAvailable: ``stream`` is not a TTY (a pipe, a file, a test runner's stdin).
    """

    def key_help(self) -> str:
        """The key map as plain text, with this device's speeds and what a tap and a hold do."""
        v, om, f = self.linear_speed, self.angular_speed, self.force
        tap = max(self.initial_hold, self.hold)
        rows = [
            ("w / s", f"object +x / -x at {v:g} m/s"),
            ("a / d", f"object +y / -y at {v:g} m/s"),
            ("r / f", f"object +z / -z at {v:g} m/s"),
            ("i / k", f"turn the object +/- about x at {om:g} rad/s"),
            ("j / l", f"turn the object +/- about y at {om:g} rad/s"),
            ("u / o", f"turn the object +/- about z at {om:g} rad/s"),
            ("1 / 2", f"+/- {f:g} N z-force on Master Arm 1: turns arm 1's redundant joint"),
            ("3 / 4", f"+/- {f:g} N z-force on Master Arm 2: turns arm 2's redundant joint"),
            ("v", "lever up / down (starts down: carry; up: preview on the ghost or redundancy)"),
            ("space", "select: accept the ghost's configuration (rehearse, then execute)"),
            ("m", "suggest: in PREVIEW the ghost goes where the self-motion map points"),
            ("g", "resume after a lost link (SAFE_HOLD)"),
            ("x", "stop every motion at once"),
            ("q", "quit (the outputs are written)"),
        ]
        lines = [f"  {k:<6} {what}" for k, what in rows]
        cm = v * self.initial_hold * 100
        lines.append(f"  a tap of a motion key moves for {self.initial_hold:g} s ({cm:.1f} cm "
                     f"at {v:g} m/s); holding it moves steadily and stops within {tap:g} s of release")
        return "\n".join(lines)

    def __init__(self, linear_speed: float = 0.05, angular_speed: float = 0.1, force: float = 10.0,
                 hold: float = 0.15, initial_hold: float = 0.6, stream: IO[str] | int | None = None,
                 require_device: bool = True):
        self.linear_speed = gain(linear_speed, "linear_speed", "m/s")
        self.angular_speed = gain(angular_speed, "angular_speed", "rad/s")
        self.force = gain(force, "force", "N")
        self.hold = gain(hold, "hold", "s")
        self.initial_hold = gain(initial_hold, "initial_hold", "s")
        # (what, index) -> [sign, expiry time]
        self._held: dict[tuple[str, int], list[float]] = {}
        self._lever_up = False
        self._select = False
        self._resume = False
        self._suggest = False
        self._quit = False
        self._esc: str | None = None
        self._esc_t = -math.inf
        self._fd: int | None = None
        self._saved: list[Any] = []
        self._decoder = codecs.getincrementaldecoder("utf-8")(errors="ignore")
        if require_device:
            self._open_terminal(sys.stdin if stream is None else stream)

    # -- terminal -------------------------------------------------------------------------------

    def _open_terminal(self, stream: IO[str] | int) -> None:
        try:
            fd = stream if isinstance(stream, int) else stream.fileno()
        except (AttributeError, OSError, ValueError) as err:
            raise DeviceNotAvailable(
                "the keyboard master needs an interactive terminal, and its input has no file descriptor "
                "(run in a terminal, or use the 'scripted' device for non-interactive runs)") from err
        if not os.isatty(fd):
            raise DeviceNotAvailable(
                "the keyboard master needs an interactive terminal: its input is not a TTY (a pipe, a file "
                "or a test runner?); run it in a terminal, or use the 'scripted' device")
        import termios
        import tty

        try:
            self._saved = termios.tcgetattr(fd)
            tty.setcbreak(fd, termios.TCSANOW)
        except termios.error as err:
            raise DeviceNotAvailable(f"cannot put the terminal in cbreak mode: {err}") from err
        self._fd = fd
        atexit.register(self.close)
        log.debug("keyboard master: terminal fd %d in cbreak mode", fd)

    def _drain(self) -> str:
        fd = self._fd
        chunks: list[str] = []
        while fd is not None and select.select([fd], [], [], 0.0)[0]:
            data = os.read(fd, 1024)
            if not data:  # end of file: the terminal went away
                break
            chunks.append(self._decoder.decode(data))
        return "".join(chunks)

    @property
    def is_terminal(self) -> bool:
        """Whether a terminal is open (and in cbreak mode)."""
        return self._fd is not None

    def close(self) -> None:
        """Restore the terminal's saved mode (idempotent)."""
        if self._fd is None:
            return
        import termios

        fd, saved = self._fd, self._saved
        self._fd = None
        atexit.unregister(self.close)
        try:
            termios.tcsetattr(fd, termios.TCSADRAIN, saved)
        except termios.error as err:  # the terminal may be gone already
            log.warning("keyboard master: could not restore the terminal: %s", err)

    def __enter__(self) -> KeyboardMaster:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- decoding -------------------------------------------------------------------------------

    def read(self, t: float) -> MasterInput:
        """Drain the keys typed since the last call (never blocks) and return the input at ``t`` [s]."""
        chars = ""
        if self._fd is not None:
            try:
                chars = self._drain()
            except BaseException:
                self.close()
                raise
        return self.feed(chars, t)

    def _strip_escapes(self, chars: str, t: float) -> str:
        if self._esc is not None and t - self._esc_t > _ESC_TIMEOUT:
            self._esc = None
        out = []
        for c in chars:
            if self._esc is not None:
                self._esc += c
                seq = self._esc
                # ESC [ ... final (CSI), ESC O x (SS3), or ESC x (Alt + key): drop it whole.
                if (seq[1] == "[" and len(seq) > 2 and "\x40" <= c <= "\x7e") or \
                        (seq[1] == "O" and len(seq) == 3) or seq[1] not in "[O":
                    self._esc = None
                continue
            if c == _ESC:
                self._esc = _ESC
                self._esc_t = t
                continue
            out.append(c)
        return "".join(out)

    def feed(self, chars: str | bytes | Iterable[str], t: float) -> MasterInput:
        """Decode keys typed at time ``t`` [s] and return the input at ``t`` (pure: no I/O).

        Args:
            chars: the characters typed since the previous call: a string, UTF-8 bytes, or a list of
                one-character strings. Empty means "no key this tick".
            t: the time [s]; non-decreasing across calls.
        """
        t = finite_time(t, "feed time t")
        if isinstance(chars, bytes):
            text = chars.decode("utf-8", errors="ignore")
        elif isinstance(chars, str):
            text = chars
        else:
            text = "".join(chars)
        for c in self._strip_escapes(text, t):
            key = c.lower()
            if key in KEYMAP:
                what, idx, sign = KEYMAP[key]
                slot = self._held.get((what, idx))
                if slot is not None and slot[0] == sign and t < slot[1]:
                    slot[1] = max(slot[1], t + self.hold)  # auto-repeat of a held key
                else:
                    self._held[(what, idx)] = [sign, t + self.initial_hold]
            elif key == SELECT_KEY:
                self._select = True
            elif key == LEVER_KEY:
                self._lever_up = not self._lever_up
            elif key == RESUME_KEY:
                self._resume = True
            elif key == SUGGEST_KEY:
                self._suggest = True
            elif key in QUIT_KEYS:
                self._quit = True
            elif key == STOP_KEY:
                self._held.clear()
        return self._state(t)

    def _state(self, t: float) -> MasterInput:
        twist = np.zeros(6)
        forces = np.zeros((2, 6))
        for (what, idx), (sign, expiry) in list(self._held.items()):
            if t >= expiry:
                del self._held[(what, idx)]
                continue
            if what == "twist":
                twist[idx] = sign * (self.linear_speed if idx < 3 else self.angular_speed)
            else:
                forces[idx, 2] = sign * self.force
        select_, resume, suggest = self._select, self._resume, self._suggest
        self._select = self._resume = self._suggest = False
        return MasterInput(object_twist=twist, forces=forces, lever_up=self._lever_up, select=select_,
                           quit=self._quit, resume=resume, suggest=suggest)
