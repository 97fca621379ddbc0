"""A live session's input recorded as a [[master]] script replays to the same phases and end."""

from __future__ import annotations

import tomllib

import numpy as np

from qpctrl.teleop.devices.keyboard import KeyboardMaster
from qpctrl.teleop.devices.scripted import ScriptedMaster
from qpctrl.teleop.master import MasterInput
from qpctrl.teleop.recording import dumps_toml, script_from_inputs
from qpctrl.teleop.runtime import run_teleop_live
from qpctrl.teleop.scenario import load_teleop_task, run_teleop_task

TASK = """
[task]
name = "live"
[control]
dt = 0.01
[grasp]
squeeze_time = 1.0
settle_time = 0.5
after_release = 0.5
[link]
delay = 0.1
[teleop]
duration = 1.0
[[master]]
t = 0.0
lever = "down"
"""


class TypedKeys:
    """A keyboard fed with keys at given times (master time from the end of the grasp)."""

    def __init__(self, keys: dict[float, str]):
        self.kb = KeyboardMaster(require_device=False, initial_hold=0.6, hold=0.15)
        self.keys = sorted(keys.items())

    def read(self, t: float) -> MasterInput:
        typed = ""
        while self.keys and self.keys[0][0] <= t + 1e-9:
            typed += self.keys.pop(0)[1]
        return self.kb.feed(typed, t)

    def close(self) -> None:
        pass


def phases(L):
    p = [str(x) for x in L["phase"]]
    return [p[0]] + [p[k] for k in range(1, len(p)) if p[k] != p[k - 1]]


def test_keyboard_session_replays(tmp_path):
    src = tmp_path / "live.toml"
    src.write_text(TASK)
    task = load_teleop_task(src)
    # carry along +y (key a, held by repeats), stop, lever up, scrub arm 2's S3, lever down
    keys = {0.0: "a"}
    keys.update({0.1 * k: "a" for k in range(1, 30)})
    keys.update({3.5: "v", 3.7: "4"})
    keys.update({3.7 + 0.1 * k: "4" for k in range(1, 10)})
    keys.update({5.0: "v", 5.5: "d", 6.2: "q"})
    live = run_teleop_live(task, TypedKeys(keys), tmp_path / "live", realtime=False, max_time=20.0)
    assert live["stopped"] == "operator quit"
    rec = tmp_path / "live" / "recorded.toml"
    doc = tomllib.loads(rec.read_text())
    assert doc["task"]["name"] == "live_recorded" and doc["master"]
    assert any("object_twist" in s for s in doc["master"]) and any("force_z" in s for s in doc["master"])
    replay = run_teleop_task(load_teleop_task(rec), tmp_path / "replay", progress=False)
    a, b = live["_log"], replay["_log"]
    assert len(a["t"]) == len(b["t"])
    assert phases(a) == phases(b) and "REDUNDANCY" not in phases(a) and "PREVIEW" in phases(a)
    assert np.abs(a["q_slave"][-1] - b["q_slave"][-1]).max() < 1e-9
    assert np.abs(a["q_virtual"] - b["q_virtual"]).max() < 1e-12


def test_script_from_inputs_segments():
    z = np.zeros(6)
    tw = np.array([0.0, 0.02, 0, 0, 0, 0])
    rows = [(0.0, MasterInput()), (0.0, MasterInput(object_twist=tw)),
            (0.01, MasterInput(object_twist=tw)),
            (0.02, MasterInput(object_twist=z, lever_up=True, select=True)),
            (0.03, MasterInput(lever_up=True))]
    script = script_from_inputs(rows, 0.01)
    assert script == [{"t": 0.0, "until": 0.02, "object_twist": [0.0, 0.02, 0.0, 0.0, 0.0, 0.0]},
                      {"t": 0.0, "lever": "down"}, {"t": 0.02, "lever": "up"}, {"t": 0.02, "select": True}]
    # and the scripted device reads back what was recorded
    dev = ScriptedMaster(script)
    got = [dev.read(t) for t in (0.0, 0.01, 0.02, 0.03)]
    assert [g.object_twist[1] for g in got] == [0.02, 0.02, 0.0, 0.0]
    assert [g.lever_up for g in got] == [False, False, True, True] and [g.select for g in got][2]


def test_dumps_toml_round_trips():
    doc = {"task": {"name": 'a "b"', "description": ""},
           "control": {"dt": 0.01, "internal_force": [50.0, 0, 0]},
           "teleop": {"ghost": True, "duration": 1e-05}, "master": [{"t": 0.0, "lever": "up"}]}
    assert tomllib.loads(dumps_toml(doc)) == doc
