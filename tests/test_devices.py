"""Master devices fed with synthetic input: timelines, key lists and a pty, posted pygame events,
fake SpaceMouse states; missing-device messages; timeline validation."""

from __future__ import annotations

import os
import sys
import termios
import types
from dataclasses import dataclass

import numpy as np
import pytest

from qpctrl.errors import DeviceNotAvailable, InvalidInput
from qpctrl.teleop.devices import (
    GamepadMaster,
    KeyboardMaster,
    ScriptedMaster,
    Segment,
    SpaceMouseMaster,
    TimelineError,
    open_device,
)
from qpctrl.teleop.devices.keyboard import KEYMAP
from qpctrl.teleop.master import MasterInput

# ---------------------------------------------------------------------------------------------------
# open_device


def test_open_device_rejects_unknown_names():
    with pytest.raises(InvalidInput) as err:
        open_device("joystick")
    for name in ("scripted", "keyboard", "gamepad", "spacemouse"):
        assert name in str(err.value)


def test_open_device_builds_each_kind():
    assert isinstance(open_device("scripted", timeline=[]), ScriptedMaster)
    assert isinstance(open_device("keyboard", require_device=False), KeyboardMaster)
    assert isinstance(open_device("spacemouse", state_source=lambda: None), SpaceMouseMaster)


# ---------------------------------------------------------------------------------------------------
# ScriptedMaster

TIMELINE = [
    {"t": 0.0, "until": 2.0, "object_twist": [0.02, 0, 0, 0, 0, 0.1]},
    {"t": 1.0, "duration": 0.5, "force_z": [0.0, 8.0]},
    {"t": 3.0, "lever": "up", "label": "to preview"},
    {"t": 3.5, "select": True},
    {"t": 4.0, "lever": "down"},
    {"t": 4.0, "object_twist": [0, -0.01, 0, 0, 0, 0]},
    {"t": 6.0, "quit": True},
]


def test_scripted_timeline():
    m = ScriptedMaster(TIMELINE)
    r = m.read(0.0)
    assert isinstance(r, MasterInput)
    np.testing.assert_array_equal(r.object_twist, [0.02, 0, 0, 0, 0, 0.1])
    assert not r.lever_up and not r.select and not r.quit
    r = m.read(1.2)  # force overlay on top of the twist segment
    np.testing.assert_array_equal(r.forces[:, 2], [0.0, 8.0])
    assert np.count_nonzero(r.forces) == 1
    np.testing.assert_array_equal(r.object_twist, [0.02, 0, 0, 0, 0, 0.1])
    r = m.read(1.5)  # the force window [1.0, 1.5) is over
    assert not r.forces.any()
    r = m.read(2.0)
    assert not r.object_twist.any()
    assert m.read(3.0).lever_up
    assert m.read(3.49).lever_up and not m.read(3.49).select
    assert m.read(3.51).select  # first read at or after t = 3.5
    assert not m.read(3.52).select  # one tick only
    r = m.read(4.0)
    assert not r.lever_up
    np.testing.assert_array_equal(r.object_twist, [0, -0.01, 0, 0, 0, 0])  # open-ended: until superseded
    assert not m.read(5.9).quit
    assert m.read(6.0).quit and m.read(100.0).quit
    np.testing.assert_array_equal(m.read(100.0).object_twist, [0, -0.01, 0, 0, 0, 0])
    assert m.end_time == 6.0


def test_scripted_select_not_lost_by_coarse_ticks():
    m = ScriptedMaster([{"t": 1.0, "select": True}, {"t": 1.001, "select": True}])
    assert not m.read(0.9).select
    assert m.read(1.1).select  # both presses fall in one tick: reported once
    assert not m.read(1.2).select


def test_scripted_tick_arithmetic():
    m = ScriptedMaster([{"t": 0.3, "select": True}])
    hits = [k for k in range(100) if m.read(k * 0.1).select]  # 3 * 0.1 = 0.30000000000000004 > 0.3
    assert hits == [3]


def test_scripted_later_segment_wins_then_earlier_resumes():
    m = ScriptedMaster([{"t": 0.0, "until": 10.0, "object_twist": [1, 0, 0, 0, 0, 0]},
                        {"t": 2.0, "until": 3.0, "object_twist": [0, 1, 0, 0, 0, 0]}])
    assert m.read(1.0).object_twist[0] == 1
    assert m.read(2.5).object_twist[1] == 1 and m.read(2.5).object_twist[0] == 0
    assert m.read(3.0).object_twist[0] == 1


def test_scripted_accepts_dataclasses():
    @dataclass
    class Seg:
        t: float
        duration: float | None = None
        force_z: list[float] | None = None

    m = ScriptedMaster([Seg(t=0.0, duration=1.0, force_z=[1.0, -1.0]),
                        Segment(t=2.0, end=3.0, object_twist=(0, 0, 0.01, 0, 0, 0))])
    np.testing.assert_array_equal(m.read(0.5).forces[:, 2], [1.0, -1.0])
    assert m.read(2.5).object_twist[2] == 0.01
    assert not m.read(3.0).object_twist.any()


@pytest.mark.parametrize("timeline, index, key, words", [
    ([{"until": 1.0, "object_twist": [0] * 6}], 0, "t", "missing"),
    ([{"t": -1.0}], 0, "t", ">= 0"),
    ([{"t": "soon"}], 0, "t", "number"),
    ([{"t": True}], 0, "t", "number"),
    ([{"t": 1.0}, {"t": 0.5}], 1, "t", "time order"),
    ([{"t": 1.0, "until": 1.0, "object_twist": [0] * 6}], 0, "until", "after"),
    ([{"t": 1.0, "duration": 0.0, "force_z": [0, 0]}], 0, "duration", "> 0"),
    ([{"t": 1.0, "until": 2.0, "duration": 1.0, "force_z": [0, 0]}], 0, "duration", "not both"),
    ([{"t": 0.0}, {"t": 1.0, "object_twist": [0] * 5}], 1, "object_twist", "6 entries"),
    ([{"t": 0.0, "object_twist": "fast"}], 0, "object_twist", "list of 6"),
    ([{"t": 0.0, "object_twist": [0, 0, "x", 0, 0, 0]}], 0, "object_twist[2]", "number"),
    ([{"t": 0.0, "force_z": [1.0]}], 0, "force_z", "2 entries"),
    ([{"t": 0.0, "force_z": [1.0, float("nan")]}], 0, "force_z[1]", "finite"),
    ([{"t": 0.0, "lever": "middle"}], 0, "lever", "'up' or 'down'"),
    ([{"t": 0.0, "select": "yes"}], 0, "select", "true or false"),
    ([{"t": 0.0, "quit": 1}], 0, "quit", "true or false"),
    ([{"t": 0.0, "label": 3}], 0, "label", "string"),
    ([{"t": 0.0}, {"t": 0.0}, {"t": 0.0, "speed": 1.0}], 2, "speed", "accepted keys"),
    ([{"t": 0.0, "duration": 1.0, "lever": "up"}], 0, "duration", "neither"),
    ([{"t": 0.0}, 5], 1, None, "table"),
])
def test_scripted_validation(timeline, index, key, words):
    with pytest.raises(TimelineError) as err:
        ScriptedMaster(timeline)
    assert isinstance(err.value, InvalidInput)
    assert err.value.index == index and err.value.key == key
    assert f"timeline segment {index}" in str(err.value)
    if key is not None:
        assert repr(key) in str(err.value)
    assert words in str(err.value)


def test_scripted_bad_timeline_and_time():
    with pytest.raises(InvalidInput, match="list of segments"):
        ScriptedMaster({"t": 0.0})
    m = ScriptedMaster([])
    m.read(1.0)
    with pytest.raises(InvalidInput, match="backwards"):
        m.read(0.5)


# ---------------------------------------------------------------------------------------------------
# KeyboardMaster: the pure decoder


@pytest.fixture
def kb() -> KeyboardMaster:
    return KeyboardMaster(linear_speed=0.05, angular_speed=0.3, force=7.0, hold=0.15, initial_hold=0.6,
                          require_device=False)


@pytest.mark.parametrize("key", sorted(KEYMAP))
def test_keyboard_motion_keys(kb, key):
    what, idx, sign = KEYMAP[key]
    r = kb.feed(key, 0.0)
    if what == "twist":
        expected = np.zeros(6)
        expected[idx] = sign * (0.05 if idx < 3 else 0.3)
        np.testing.assert_array_equal(r.object_twist, expected)
        assert not r.forces.any()
    else:
        assert not r.object_twist.any()
        assert r.forces[idx, 2] == sign * 7.0 and np.count_nonzero(r.forces) == 1


def test_keyboard_documented_map():
    # the map in the docstring, spelled out
    kb = KeyboardMaster(linear_speed=1.0, angular_speed=1.0, force=1.0, require_device=False)
    r = kb.feed("wrjo13", 0.0)
    np.testing.assert_array_equal(r.object_twist, [1, 0, 1, 0, 1, -1])
    np.testing.assert_array_equal(r.forces[:, 2], [1, 1])
    r = kb.feed("sfadikl24", 0.01)  # the latest key of an axis sets its direction at once
    np.testing.assert_array_equal(r.object_twist, [-1, -1, -1, -1, -1, -1])
    np.testing.assert_array_equal(r.forces[:, 2], [-1, -1])


def test_keyboard_hold_to_move(kb):
    assert kb.feed("w", 0.0).object_twist[0] == 0.05
    assert kb.feed("", 0.59).object_twist[0] == 0.05  # first press covers the repeat delay
    assert kb.feed("", 0.6).object_twist[0] == 0.0
    # held: first press at 1.0 s, auto-repeat every 30 ms from 1.5 s, released before 2.0 s
    key_ticks = {100} | set(range(150, 200, 3))
    moving = [kb.feed("w" if k in key_ticks else "", 0.01 * k).object_twist[0] != 0.0
              for k in range(100, 300)]
    # moving from the press to 0.15 s after the last repeat (1.98 s), without a gap at 1.15 s
    assert moving == [k < 213 for k in range(100, 300)]


def test_keyboard_buttons(kb):
    r = kb.feed(" ", 0.0)
    assert r.select and not r.lever_up
    assert not kb.feed("", 0.01).select  # one tick
    assert kb.feed("v", 0.02).lever_up
    assert kb.feed("", 5.0).lever_up  # latched
    assert not kb.feed("V", 5.1).lever_up  # toggles; case-insensitive
    assert not kb.feed("", 5.2).quit
    assert kb.feed(["q"], 5.3).quit and kb.feed("", 9.0).quit


def test_keyboard_stop_key(kb):
    kb.feed("wau", 0.0)
    r = kb.feed("x", 0.1)
    assert not r.object_twist.any()


def test_keyboard_ignores_escape_sequences(kb):
    r = kb.feed("\x1b[A\x1b[D\x1bOB", 0.0)  # arrow keys (CSI and SS3): not 'a' (+y) nor 'd'
    assert not r.object_twist.any()
    kb.feed("\x1b[1;5", 0.1)  # split across two reads
    assert not kb.feed("C", 0.11).object_twist.any()
    assert kb.feed("\x1bw", 0.2).object_twist[0] == 0.0  # Alt+w
    kb.feed("\x1b", 0.3)  # a lone ESC, then a real key much later
    assert kb.feed("w", 1.0).object_twist[0] == 0.05
    assert kb.feed(b"s", 1.1).object_twist[0] == -0.05  # bytes accepted


def test_keyboard_gain_validation():
    with pytest.raises(InvalidInput, match=r"linear_speed.*m/s"):
        KeyboardMaster(linear_speed=-1, require_device=False)
    with pytest.raises(InvalidInput, match=r"force.*\[N\]"):
        KeyboardMaster(force="strong", require_device=False)


# ---------------------------------------------------------------------------------------------------
# KeyboardMaster: terminals


def test_keyboard_not_a_tty():
    r, w = os.pipe()
    try:
        with pytest.raises(DeviceNotAvailable, match="not a TTY"):
            KeyboardMaster(stream=r)
    finally:
        os.close(r)
        os.close(w)


def test_keyboard_stream_without_fd():
    class NoFd:
        def fileno(self):
            raise OSError("no fd")

    with pytest.raises(DeviceNotAvailable, match="terminal"):
        KeyboardMaster(stream=NoFd())


@pytest.fixture
def pty_pair():
    master, slave = os.openpty()
    yield master, slave
    os.close(master)
    os.close(slave)


def test_keyboard_reads_a_real_pty(pty_pair):
    master, slave = pty_pair
    before = termios.tcgetattr(slave)
    kb = KeyboardMaster(linear_speed=0.05, stream=slave)
    assert kb.is_terminal
    mode = termios.tcgetattr(slave)
    assert not mode[3] & termios.ICANON and not mode[3] & termios.ECHO  # cbreak, no echo
    assert not kb.read(0.0).object_twist.any()  # nothing typed: returns at once
    os.write(master, b"w ")
    r = kb.read(0.01)
    assert r.object_twist[0] == 0.05 and r.select
    os.write(master, "v\u00e9q".encode())  # a non-ASCII key is ignored
    r = kb.read(0.02)
    assert r.lever_up and r.quit
    kb.close()
    assert termios.tcgetattr(slave) == before
    kb.close()  # idempotent


def test_keyboard_restores_terminal_on_exceptions(pty_pair, monkeypatch):
    master, slave = pty_pair
    before = termios.tcgetattr(slave)
    with pytest.raises(RuntimeError), KeyboardMaster(stream=slave):
        assert termios.tcgetattr(slave) != before
        raise RuntimeError("operator code failed")
    assert termios.tcgetattr(slave) == before

    kb = KeyboardMaster(stream=slave)
    os.write(master, b"w")

    def broken_read(fd, n):
        raise OSError("terminal gone")

    monkeypatch.setattr(os, "read", broken_read)
    with pytest.raises(OSError, match="terminal gone"):
        kb.read(0.0)
    assert not kb.is_terminal
    assert termios.tcgetattr(slave) == before


# ---------------------------------------------------------------------------------------------------
# GamepadMaster: posted pygame events


@pytest.fixture(scope="module")
def pygame_dummy():
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("SDL_VIDEODRIVER", "dummy")
        mp.setenv("PYGAME_HIDE_SUPPORT_PROMPT", "1")
        pygame = pytest.importorskip("pygame")
        yield pygame


@pytest.fixture
def pad(pygame_dummy):
    m = GamepadMaster(linear_speed=0.1, angular_speed=0.5, force=10.0, deadzone=0.1, require_device=False)
    pygame_dummy.event.clear()
    yield m
    m.close()


def axis(pg, index, value):
    pg.event.post(pg.event.Event(pg.JOYAXISMOTION, joy=0, instance_id=0, axis=index, value=value))


def button(pg, index, down=True):
    kind = pg.JOYBUTTONDOWN if down else pg.JOYBUTTONUP
    pg.event.post(pg.event.Event(kind, joy=0, instance_id=0, button=index))


def test_gamepad_at_rest(pad):
    r = pad.read(0.0)
    assert not r.object_twist.any() and not r.forces.any()
    assert not (r.lever_up or r.select or r.quit)


def test_gamepad_sticks_and_triggers(pygame_dummy, pad):
    pg = pygame_dummy
    axis(pg, 1, -1.0)  # left stick fully up -> +x
    axis(pg, 0, 0.55)  # left stick half right -> -y
    r = pad.read(0.0)
    assert r.object_twist[0] == pytest.approx(0.1)
    assert r.object_twist[1] == pytest.approx(-0.1 * (0.55 - 0.1) / 0.9)
    axis(pg, 0, 0.05)  # inside the deadzone
    axis(pg, 1, 0.0)
    axis(pg, 5, 1.0)  # right trigger fully pulled -> +z
    r = pad.read(0.01)
    np.testing.assert_allclose(r.object_twist, [0, 0, 0.1, 0, 0, 0])
    axis(pg, 2, 1.0)  # left trigger too: they cancel
    assert pad.read(0.02).object_twist[2] == pytest.approx(0.0)
    axis(pg, 5, -1.0)
    assert pad.read(0.03).object_twist[2] == pytest.approx(-0.1)
    axis(pg, 2, -1.0)
    axis(pg, 3, -1.0)  # right stick left -> +wz
    axis(pg, 4, -1.0)  # right stick up -> +wy
    pg.event.post(pg.event.Event(pg.JOYHATMOTION, joy=0, instance_id=0, hat=0, value=(1, 0)))  # -> +wx
    np.testing.assert_allclose(pad.read(0.04).object_twist, [0, 0, 0, 0.5, 0.5, 0.5])


def test_gamepad_bumpers_drive_s3_forces(pygame_dummy, pad):
    pg = pygame_dummy
    axis(pg, 4, -1.0)  # right stick up
    button(pg, 4)  # LB: Master Arm 1
    r = pad.read(0.0)
    np.testing.assert_allclose(r.forces[:, 2], [10.0, 0.0])
    assert r.object_twist[4] == 0.0  # the stick's vertical is taken by the force
    button(pg, 5)  # RB too
    axis(pg, 4, 0.55)  # half down
    r = pad.read(0.01)
    np.testing.assert_allclose(r.forces[:, 2], [-5.0, -5.0])
    button(pg, 4, down=False)
    button(pg, 5, down=False)
    r = pad.read(0.02)
    assert not r.forces.any() and r.object_twist[4] == pytest.approx(-0.25)


def test_gamepad_buttons(pygame_dummy, pad):
    pg = pygame_dummy
    button(pg, 0)  # A
    r = pad.read(0.0)
    assert r.select and not r.lever_up
    button(pg, 0, down=False)
    assert not pad.read(0.01).select
    button(pg, 1)  # B
    assert pad.read(0.02).lever_up
    button(pg, 1, down=False)
    assert pad.read(0.03).lever_up  # latched
    button(pg, 1)
    assert not pad.read(0.04).lever_up
    button(pg, 7)  # start
    assert pad.read(0.05).quit and pad.read(0.06).quit


def test_gamepad_unplugged_zeroes_motion(pygame_dummy, pad):
    pg = pygame_dummy
    axis(pg, 1, -1.0)
    button(pg, 4)
    assert pad.read(0.0).object_twist[0] > 0
    pg.event.post(pg.event.Event(pg.JOYDEVICEREMOVED, instance_id=0))
    r = pad.read(0.01)
    assert not r.object_twist.any() and not r.forces.any()


def test_gamepad_custom_map_and_validation(pygame_dummy):
    pg = pygame_dummy
    m = GamepadMaster(require_device=False, buttons={"a": 3}, deadzone=0.0, trigger_range=(0.0, 1.0))
    pg.event.clear()
    button(pg, 3)
    axis(pg, 5, 0.5)  # triggers rest at 0 on this pad
    r = m.read(0.0)
    assert r.select and r.object_twist[2] == pytest.approx(0.5 * m.linear_speed)
    with pytest.raises(InvalidInput, match="accepted"):
        GamepadMaster(require_device=False, axes={"throttle": 6})
    with pytest.raises(InvalidInput, match="deadzone"):
        GamepadMaster(require_device=False, deadzone=1.0)


def test_gamepad_needs_a_joystick(pygame_dummy):
    pygame_dummy.joystick.init()
    if pygame_dummy.joystick.get_count() > 0:  # pragma: no cover
        pytest.skip("a joystick is plugged in")
    with pytest.raises(DeviceNotAvailable, match="plug in a gamepad"):
        GamepadMaster()


def test_gamepad_without_pygame(monkeypatch):
    monkeypatch.setitem(sys.modules, "pygame", None)  # import pygame -> ImportError
    with pytest.raises(DeviceNotAvailable, match=r"pygame.*pip install 'qpctrl\[devices\]'"):
        GamepadMaster(require_device=False)


# ---------------------------------------------------------------------------------------------------
# SpaceMouseMaster: fake states


@dataclass
class FakeState:
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0
    buttons: list[int] | None = None


class Feed:
    """A state source the test sets between reads."""

    def __init__(self):
        self.state = FakeState(buttons=[0, 0, 0])

    def __call__(self):
        return self.state

    def set(self, **kw):
        kw.setdefault("buttons", [0, 0, 0])
        self.state = FakeState(**kw)


@pytest.fixture
def puck():
    feed = Feed()
    m = SpaceMouseMaster(linear_speed=0.1, angular_speed=0.5, force=10.0, deadzone=0.05, arm=2,
                         arm_button=2, state_source=feed)
    return m, feed


def test_spacemouse_twist(puck):
    m, feed = puck
    feed.set(x=1.0, y=-0.525, z=0.02, roll=0.5, pitch=-1.0, yaw=1.0)
    r = m.read(0.0)
    # deadzone 0.05 rescaled: 0.525 -> 0.5, 0.5 -> 0.45 / 0.95, 0.02 -> 0
    np.testing.assert_allclose(r.object_twist, [0.1, -0.05, 0.0, 0.5 * 0.45 / 0.95, -0.5, 0.5])
    assert not r.forces.any() and not r.lever_up


def test_spacemouse_lever_up_drives_selected_arm(puck):
    m, feed = puck
    feed.set(z=1.0, x=1.0, buttons=[0, 1, 0])  # press the lever button
    r = m.read(0.0)
    assert r.lever_up
    assert not r.object_twist.any()
    np.testing.assert_allclose(r.forces[:, 2], [0.0, 10.0])  # arm 2 selected
    feed.set(z=-1.0, buttons=[0, 1, 1])  # lever button still held: no second toggle; arm button pressed
    r = m.read(0.01)
    assert r.lever_up and m.selected_arm == 1
    np.testing.assert_allclose(r.forces[:, 2], [-10.0, 0.0])
    feed.set(buttons=[0, 0, 0])  # release both buttons
    assert m.read(0.02).lever_up
    feed.set(x=1.0, buttons=[0, 1, 0])  # press the lever button again: lever down, x drives the object
    r = m.read(0.03)
    assert not r.lever_up and r.object_twist[0] == pytest.approx(0.1) and not r.forces.any()


def test_spacemouse_select_on_press(puck):
    m, feed = puck
    feed.set(buttons=[1, 0, 0])
    assert m.read(0.0).select
    assert not m.read(0.01).select  # held: one tick only
    feed.set(buttons=[0, 0, 0])
    assert not m.read(0.02).select
    feed.set(buttons=[1, 0, 0])
    assert m.read(0.03).select


def test_spacemouse_state_source_variants():
    class Dev:
        def read(self):
            return FakeState(yaw=1.0, buttons=[])

    m = SpaceMouseMaster(angular_speed=0.2, state_source=Dev())
    assert m.read(0.0).object_twist[5] == pytest.approx(0.2)
    assert not SpaceMouseMaster(state_source=lambda: None).read(0.0).object_twist.any()
    with pytest.raises(InvalidInput, match="state_source"):
        SpaceMouseMaster(state_source=42)
    with pytest.raises(InvalidInput, match="arm"):
        SpaceMouseMaster(arm=3, state_source=Dev())


def test_spacemouse_without_pyspacemouse(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyspacemouse", None)
    with pytest.raises(DeviceNotAvailable) as err:
        SpaceMouseMaster()
    assert "pip install 'qpctrl[devices]'" in str(err.value)
    assert "libhidapi-hidraw0" in str(err.value)


def fake_pyspacemouse(error: Exception) -> types.ModuleType:
    mod = types.ModuleType("pyspacemouse")

    def open_(**kw):
        raise error

    mod.open = open_  # type: ignore[attr-defined]
    return mod


def test_spacemouse_messages(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyspacemouse", fake_pyspacemouse(
        RuntimeError("No connected or supported devices found.")))
    with pytest.raises(DeviceNotAvailable, match="plug in a SpaceMouse"):
        SpaceMouseMaster()
    monkeypatch.setitem(sys.modules, "pyspacemouse", fake_pyspacemouse(
        RuntimeError("HID API is probably not installed.")))
    with pytest.raises(DeviceNotAvailable, match="apt-get install libhidapi-hidraw0"):
        SpaceMouseMaster()


def test_spacemouse_real_library_fails_cleanly():
    pytest.importorskip("pyspacemouse")
    with pytest.raises(DeviceNotAvailable, match="libhidapi-hidraw0|plug in a SpaceMouse"):
        SpaceMouseMaster()
