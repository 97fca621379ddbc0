"""The viewer as a person uses it: ``qpctrl run TASK --viz`` in real time, its live page loaded in
headless Chromium during the run (what the numbers panel says and what the 3-D view draws), a plain
``chromium --screenshot`` of the same URL, and the replay's numbers at a time set by its slider.

One short Sec. VI file (carry to the stop, lever up, turn arm 2's S3 on the ghost) run once for
the module: about 6 s of simulated time, paced to real time by --viz (slower under load)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from qpctrl.viz.browser import CHROMIUM_FLAGS, evaluate, find_chromium

pytestmark = pytest.mark.skipif(find_chromium() is None,
                                reason="chromium is not installed (Debian: apt-get install chromium)")

ROOT = Path(__file__).resolve().parents[1]
PANEL = 'document.getElementById("qpctrl-panel").innerText'


def _short_task(tmp: Path) -> Path:
    """The shoulder stop (tasks/singularity_avoidance_shoulder.toml) with a short grasp, the lever
    up right after the stop and the ghost's S3 turned for 1.5 s."""
    src = (ROOT / "tasks" / "singularity_avoidance_shoulder.toml").read_text()
    head = src[:src.index("[teleop]")]
    head = head.replace('name = "singularity_avoidance_shoulder"', 'name = "live_preview"')
    head = re.sub(r"squeeze_time = [0-9.]+", "squeeze_time = 0.8", head)
    head = re.sub(r"settle_time = [0-9.]+", "settle_time = 0.3", head)
    head = re.sub(r"after_release = [0-9.]+", "after_release = 0.4", head)
    path = tmp / "live_preview.toml"
    path.write_text(head + """
[teleop]
duration = 4.6
ghost = true
K_a = 0.01

[[master]]
t = 0.0
until = 2.7
object_twist = [-0.05, 0.0, 0.0, 0.0, 0.0, 0.0]

[[master]]
t = 2.6
lever = "up"

[[master]]
t = 2.9
duration = 1.7
force_z = [0.0, -15.0]
""")
    return path


def _image(path: Path) -> np.ndarray:
    import matplotlib.image

    return (matplotlib.image.imread(str(path))[..., :3] * 255).astype(np.int16)


def _magenta(img: np.ndarray) -> int:
    """Ghost-magenta pixels of the 3-D view (the numbers panel's box left out)."""
    view = img.copy()
    view[:240, :450] = 0
    r, g, b = view[..., 0], view[..., 1], view[..., 2]
    return int(((r > 150) & (b > 110) & (g < 0.6 * r) & (np.abs(r - b) < 110)).sum())


@pytest.fixture(scope="module")
def live_run(tmp_path_factory):
    """The run in a child process; yields (process, URL, out dir, tmp dir) once the URL is printed."""
    tmp = tmp_path_factory.mktemp("live")
    out = tmp / "out"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "qpctrl.cli", "run", str(_short_task(tmp)), "--viz",
                             "--no-progress", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    url, lines = None, []
    assert proc.stdout is not None
    for line in proc.stdout:
        lines.append(line)
        m = re.match(r"viewer: (http://127\.0\.0\.1:\d+/static/)", line)
        if m:
            url = m.group(1)
            break
    assert url is not None, "".join(lines)

    def drain() -> None:  # the child must never block on a full pipe
        for line in proc.stdout:
            lines.append(line)

    threading.Thread(target=drain, daemon=True).start()
    yield proc, url, out, tmp, lines
    if proc.poll() is None:
        proc.terminate()
        proc.wait(timeout=20)


def test_the_live_page_during_preview_shows_the_numbers_and_the_ghost(live_run) -> None:
    proc, url, out, tmp, lines = live_run
    # the page during PREVIEW, once the ghost's S3 has turned 3 degrees from where it appeared
    ready = ('window.qpctrl_status !== undefined && window.qpctrl_status.phase === "PREVIEW" && '
             'window.qpctrl_status.ghost_shown && Math.abs(window.qpctrl_status.arms[1].ghost_angle_deg - '
             '(window.__g0 === undefined ? (window.__g0 = window.qpctrl_status.arms[1].ghost_angle_deg) '
             ': window.__g0)) > 3')
    got = evaluate(url, f"JSON.stringify([window.qpctrl_status, {PANEL}])", png=tmp / "preview.png",
                   ready=ready, settle=0.3, timeout=150)
    running = proc.poll() is None
    status, text = json.loads(got)
    assert status["phase"] == "PREVIEW" and status["ghost_shown"]
    assert 1.5 + 2.6 < status["t"] < 1.5 + 4.6 + 0.01
    assert running or status["t"] < 1.5 + 4.6 - 0.1, "the page was read only after the run"
    arm2 = status["arms"][1]
    assert arm2["w"] < 0.1 <= status["threshold"]  # stopped below the threshold
    assert arm2["joint"] == "S3" and arm2["w_ghost"] > arm2["w"]  # the ghost's S3 raises w
    assert 45.0 < status["force"]["value"] < 55.0 and status["force"]["band"] == 5.0
    # what the panel says, as text
    assert text.startswith("PREVIEW")
    assert f"t = {status['t']:.2f} s" in text
    assert re.search(r"arm 2\n0\.0\d{3} < thr", text), text
    assert "threshold 0.100" in text and re.search(r"internal force\n\d\d\.\d\d N \(50 \+/- 5\)", text), text
    ghost = f"ghost arm 2: S3 = {arm2['ghost_angle_deg']:.1f} deg, w = {arm2['w_ghost']:.4f}"
    assert ghost in text, text
    # and what the 3-D view draws: the magenta wire-frame ghost
    assert _magenta(_image(tmp / "preview.png")) > 400


def test_a_plain_screenshot_of_the_live_url_is_not_blank(live_run) -> None:
    """``chromium --headless --screenshot URL`` (no DevTools, no waiting): the page draws the
    server's scene before its load event. The page stays open after the run (no --viz-close)."""
    proc, url, out, tmp, lines = live_run
    plain = tmp / "plain.png"
    profile = tempfile.mkdtemp(prefix="qpctrl-chromium-")
    subprocess.run([find_chromium(), *CHROMIUM_FLAGS, f"--user-data-dir={profile}", "--window-size=1024,768",
                    f"--screenshot={plain}", url], capture_output=True, timeout=120, check=False)
    img = _image(plain)
    assert img.std() > 12 and len(np.unique(img.reshape(-1, 3)[::7], axis=0)) > 200, "blank page"
    assert _magenta(img) > 400  # the ghost of PREVIEW (the run ends in it)


def test_the_run_ends_with_its_replay_whose_slider_sets_the_numbers(live_run) -> None:
    proc, url, out, tmp, lines = live_run
    deadline = time.monotonic() + 300
    while not any("viewer still open" in x for x in lines) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert proc.poll() is None, "".join(lines)  # the page is kept open after the run ...
    proc.terminate()  # ... until Ctrl-C (SIGTERM here): then it ends, outputs written
    assert proc.wait(timeout=30) in (0, 1)  # (this short file's rehearsal checks fail: it stops in PREVIEW)
    assert any("outputs in" in x for x in lines)
    with np.load(out / "log.npz") as z:
        t, phase, w = z["t"], z["phase"], z["w_virtual"]
        i = int(np.flatnonzero(phase == "PREVIEW")[5])
    t_seek = float(t[i])
    got = evaluate((out / "replay.html").as_uri(), f"JSON.stringify([window.qpctrl_status, {PANEL}])",
                   before=f"qpctrl_seek({t_seek})", offline=True, settle=0.5, timeout=90)
    status, text = json.loads(got)
    assert status["phase"] == "PREVIEW" and abs(status["t"] - t_seek) < 0.05
    assert abs(status["arms"][1]["w"] - w[i, 1]) < 2e-3  # the replay's frames are 25 a second
    assert text.startswith("PREVIEW") and "ghost arm 2: S3 =" in text
    assert (out / "session.mcap").stat().st_size > 10_000
