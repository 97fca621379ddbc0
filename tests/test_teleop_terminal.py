"""What the operator reads in the terminal of ``qpctrl teleop``: the key map in plain text with
its speeds, and one status line with the phase, w, the force, the ghost and the next input."""

from __future__ import annotations

import re

import numpy as np
import pytest

from qpctrl.teleop.devices.keyboard import KeyboardMaster
from qpctrl.teleop.live import next_input, status_line


def test_the_key_map_is_plain_text_with_speeds_and_tap_and_hold() -> None:
    k = KeyboardMaster(require_device=False)
    text = k.key_help()
    assert "``" not in text and "==" not in text  # no reST markup
    assert "object +x / -x at 0.05 m/s" in text
    assert "at 0.1 rad/s" in text and "10 N z-force on Master Arm 2" in text
    # a tap: 0.6 s of motion, 3 cm at 0.05 m/s; a hold: steady, stops within 0.6 s of release
    assert re.search(r"a tap of a motion key moves for 0\.6 s \(3\.0 cm at 0\.05 m/s\)", text), text
    assert "holding it moves steadily" in text
    for key in ("w / s", "1 / 2", "3 / 4", "v ", "space", "m ", "g ", "x ", "q "):
        assert f"  {key}" in text, key
    slow = KeyboardMaster(linear_speed=0.02, initial_hold=0.3, require_device=False).key_help()
    assert "0.3 s (0.6 cm at 0.02 m/s)" in slow  # the numbers are the device's own


def test_the_next_input_follows_the_phase() -> None:
    assert next_input("HOLD", joint="S3").startswith("v: lever up")
    assert "turn the ghost's panda_joint3" in next_input("PREVIEW", joint="panda_joint3")
    assert "space: select" in next_input("PREVIEW")
    assert next_input("SAFE_HOLD").startswith("g: resume")
    assert next_input("COOPERATIVE", grasping=True).startswith("wait")
    assert "lever down" in next_input("EXECUTION", lever_up=True)
    pad = next_input("HOLD", device="gamepad")
    assert "lever" in pad and "v:" not in pad


@pytest.fixture(scope="module")
def session(robot):
    pytest.importorskip("mujoco", reason="the sim extra")
    from qpctrl.description import DUAL_SCENE
    from qpctrl.teleop.devices import ScriptedMaster
    from qpctrl.teleop.session import TeleopConfig, TeleopSession

    s = TeleopSession(robot, ScriptedMaster([]), TeleopConfig(), np.array(DUAL_SCENE.nominal_q))
    for _ in range(5):
        s.step()
    return s


def test_the_status_line_of_a_real_session(session) -> None:
    line = status_line(session)
    w = session.log[-1].w_virtual
    assert "\n" not in line
    assert line.startswith(f"t {session.t:6.1f} s | HOLD")  # the grasp runs in HOLD
    assert f"w {w[0]:.3f}  {w[1]:.3f}  (thr 0.1)" in line  # no "<": both above the threshold
    f = session.log[-1].h_r[0]
    assert (f"F {f:5.1f} N (50)" if np.isfinite(f) else "F   -   N (50)") in line
    assert line.endswith("next: wait: the arms close on the object")
    assert "ghost" not in line  # only in PREVIEW
