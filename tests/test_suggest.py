"""The operator's "suggest" input in PREVIEW: the ghost goes where the self-motion map says."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from qpctrl.teleop.devices import ScriptedMaster
from qpctrl.teleop.scenario import load_teleop_task, run_teleop_task

TASKS = Path(__file__).resolve().parents[1] / "tasks"


def test_the_shoulder_singularity_is_escaped_with_the_suggestion_alone(tmp_path):
    task = load_teleop_task(TASKS / "singularity_avoidance_suggest.toml")
    assert not any("force_z" in str(seg) for seg in task.master)  # no hand-turned S3 at all
    s = run_teleop_task(task, tmp_path / "out", progress=False)
    assert s["result"] == "PASSED", [c for c in s["checks"] if not c["passed"]]
    (sug,) = s["suggestions"]
    assert sug["found"] and sug["arm"] == 1 and sug["joint"] == "S3"
    assert sug["w_target"] >= sug["w_goal"] == pytest.approx(0.12)
    assert min(s["execution"]["w_slave_end"]) >= 0.12 - 2e-3  # the slave got there
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["suggestions"][0]["found"]
    fig = tmp_path / "out" / "selfmotion.png"  # w along the stopped arm's self-motion at the HOLD
    assert fig.is_file() and fig.stat().st_size > 10_000 and str(fig) in summary["figures"]
    log = np.load(tmp_path / "out" / "log.npz")
    prev = log["phase"] == "PREVIEW"
    s3 = log["q_ghost"][prev][:, 9]
    assert np.nanmax(np.abs(np.diff(s3))) <= 0.3 * 0.01 + 1e-9  # walked at 0.3 rad/s (0.15 of 2), no jump


def test_no_suggestion_out_of_family_A_and_the_summary_says_why(tmp_path, monkeypatch):
    """The demo's stop (elbow stretched, family A): S3's self-motion reaches w = 0.128 at most,
    so a goal of 0.15 (a 0.05 margin) has no reachable sample."""
    import qpctrl.teleop.master_station as stations

    monkeypatch.setattr(stations, "SUGGEST_MARGIN_FRACTION", 0.5)  # 0.05 above 0.1
    text = (TASKS / "singularity_avoidance.toml").read_text()
    start = text.index("[[master]]                   # push Master Arm 2 down")
    text = text[:start] + "[[master]]\nt = 8.5\nsuggest = true\n"
    text = text.replace("duration = 50.0", "duration = 9.0")
    f = tmp_path / "demo_suggest.toml"
    f.write_text(text)
    s = run_teleop_task(load_teleop_task(f), tmp_path / "out", progress=False)
    (sug,) = s["suggestions"]
    assert not sug["found"] and sug["arm"] == 1
    assert "family A" in sug["message"] or " A " in sug["message"], sug["message"]
    assert "other arm" in sug["message"] and "lower" in sug["message"], sug["message"]
    log = np.load(tmp_path / "out" / "log.npz")
    prev = log["phase"] == "PREVIEW"
    assert np.nanmax(np.abs(np.diff(log["q_ghost"][prev], axis=0))) == 0.0  # the ghost stays


def test_scripted_suggest_is_a_one_tick_press():
    m = ScriptedMaster([{"t": 1.0, "suggest": True}])
    presses = [m.read(t).suggest for t in np.arange(0.0, 2.0, 0.01)]
    assert sum(presses) == 1 and presses[100]
