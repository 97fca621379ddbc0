"""Every shipped fault file (tasks/faults/*.toml) runs end to end through `qpctrl run` and survives."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
FAULT_FILES = sorted((ROOT / "tasks" / "faults").glob("*.toml"))
EXPECTED_HOLD = {"sensor_nan": "SENSOR", "sensor_zero": "SENSOR", "sensor_freeze": "SENSOR",
                 "sensor_spike": "SENSOR", "link_loss": "LINK", "solver_error": "CONTROLLER",
                 "solver_nan": "CONTROLLER", "joint_nan": "SENSOR", "joint_spike": "SENSOR"}


def test_one_file_per_kind():
    from qpctrl.teleop.faults import FAULT_KINDS

    assert sorted(p.stem for p in FAULT_FILES) == sorted(FAULT_KINDS)


@pytest.mark.parametrize("path", FAULT_FILES, ids=lambda p: p.stem)
def test_fault_file_survives(path, tmp_path):
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, "-m", "qpctrl.cli", "run", str(path), "--out", str(out),
                           "--no-progress"], capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    for name in ("log.npz", "summary.json", "timeline.png", "replay.html"):
        assert (out / name).is_file(), name
    s = json.loads((out / "summary.json").read_text())
    assert s["result"] == "PASSED" and all(c["passed"] for c in s["checks"]), s["checks"]
    L = dict(np.load(out / "log.npz"))
    after = L["t"] >= 3.5  # the grasp of the Sec. VI file lasts 3.5 s
    # the fault happened and was met by the expected SAFE_HOLD
    assert (L["safe_hold"] == EXPECTED_HOLD[path.stem]).any()
    # judged from the log, not from the summary: true internal force, the hands, w, the end
    hx = L["h_r_true"][after, 0]
    assert np.all(np.abs(hx - 50.0) <= 10.0), (hx.min(), hx.max())
    assert L["w_slave"].min() >= 0.095
    assert str(L["phase"][-1]) in ("COOPERATIVE", "HOLD") and str(L["safe_hold"][-1]) == "NONE"
    obj, fl = L["object_slave"][after], L["flange_slave"][after]
    for a in range(2):
        rel = [np.linalg.solve(fl[k, a], obj[k])[:3, 3] for k in range(0, len(obj), 10)]
        assert np.linalg.norm(np.array(rel) - rel[0], axis=1).max() < 2e-3
