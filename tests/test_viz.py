"""qpctrl.viz: scene state, loopback-only server, self-contained replay, real-browser screenshots."""

from __future__ import annotations

import enum
import json
import re
import socket
import urllib.request

import numpy as np
import pytest

from qpctrl import InvalidInput
from qpctrl.cooperative import nominal_object_pose
from qpctrl.description import DUAL_SCENE
from qpctrl.viz import (
    PHASES,
    MeshcatServer,
    Recorder,
    Scene,
    manipulability_color,
    phase_name,
    write_replay,
)
from qpctrl.viz.browser import find_chromium, screenshot
from qpctrl.viz.demo import sweep_log
from qpctrl.viz.scene import ARM_BAD, ARM_OK, HUD, ROOT

Q0 = np.array(DUAL_SCENE.nominal_q)


@pytest.fixture(scope="module")
def offline_scene(robot):
    return Scene(robot, live=False)


@pytest.fixture(scope="module")
def sweep(robot):
    return sweep_log(robot, dt=0.04)


def _ghost_q() -> np.ndarray:
    q = Q0.copy()
    q[7 + 2] -= 1.5  # arm 2's S3 (not a self-motion, but far from the virtual arm: easy to see)
    return q


# ----------------------------------------------------------------------------------------------
# phases and colours


def test_phase_name_accepts_strings_and_enums():
    Phase = enum.Enum("Phase", PHASES)
    assert phase_name("preview") == "PREVIEW"
    assert phase_name(Phase.HOLD) == "HOLD"
    with pytest.raises(InvalidInput, match="COOPERATIVE"):
        phase_name("LUNCH")


def test_manipulability_color_against_threshold():
    assert manipulability_color(0.05, 0.1) == ARM_BAD
    assert manipulability_color(float("nan"), 0.1) == ARM_BAD
    assert manipulability_color(0.2, 0.1) == pytest.approx(ARM_OK)
    mid = manipulability_color(0.12, 0.1)
    assert mid != ARM_BAD and mid != pytest.approx(ARM_OK)


# ----------------------------------------------------------------------------------------------
# the scene without a browser


def test_frame_state_poses_and_visibility(robot, offline_scene):
    s = offline_scene
    st = s.frame_state("COOPERATIVE", Q0, q_slave=Q0, q_ghost=_ghost_q())
    kin = robot.kinematics(Q0)
    # The hands carry the sticks; the object is carried by arm 1's stick (the nominal pose here).
    np.testing.assert_allclose(st.transforms[f"{ROOT}/tips/r_hand"], kin.world_T_hand[0])
    np.testing.assert_allclose(st.transforms[f"{ROOT}/object"], nominal_object_pose(), atol=1e-9)
    # The ghost only shows in PREVIEW; the slave when given and switched on.
    assert st.visible[f"{ROOT}/ghost"] is False and st.visible[f"{ROOT}/slave"] is True
    assert s.frame_state("PREVIEW", Q0, q_ghost=_ghost_q()).visible[f"{ROOT}/ghost"] is True
    assert s.frame_state("PREVIEW", Q0).visible[f"{ROOT}/ghost"] is False
    assert s.frame_state("HOLD", Q0).visible[f"{ROOT}/slave"] is False
    # Exactly one phase label is shown.
    labels = {k: v for k, v in st.visible.items() if k.startswith(f"{HUD}/phase/")}
    assert [k.rsplit("/", 1)[1] for k, v in labels.items() if v] == ["COOPERATIVE"]
    # Links coloured by the manipulability given.
    bad = s.frame_state("HOLD", Q0, manipulability=[0.05, 0.2])
    arm1 = {c for k, c in bad.colors.items() if k.startswith(f"{ROOT}/virtual/r_")}
    arm2 = {c for k, c in bad.colors.items() if k.startswith(f"{ROOT}/virtual/l_")}
    assert arm1 == {ARM_BAD} and len(arm2) == 1 and arm2.pop() == pytest.approx(ARM_OK)


def test_frame_state_ghost_moves_its_links(offline_scene):
    st = offline_scene.frame_state("PREVIEW", Q0, q_ghost=_ghost_q())
    assert np.allclose(st.transforms[f"{ROOT}/ghost/r_link4"], st.transforms[f"{ROOT}/virtual/r_link4"])
    assert not np.allclose(st.transforms[f"{ROOT}/ghost/l_link4"],
                           st.transforms[f"{ROOT}/virtual/l_link4"])


def test_update_sends_only_changes_and_slave_toggle(robot):
    sent = []

    class Sink:
        def set_object(self, path, obj):
            pass

        def set_transform(self, path, matrix):
            sent.append(("T", path))

        def set_property(self, path, key, value):
            sent.append((key, path, value))

        def close(self):
            pass

    s = Scene(robot, _sink=Sink())
    s.update(0.0, "COOPERATIVE", Q0, q_slave=Q0)
    first = len(sent)
    sent.clear()
    s.update(0.1, "COOPERATIVE", Q0, q_slave=Q0)
    # nothing in the scene changed, nothing of it sent; only the numbers panel's record (new t)
    assert first > 30 and [x for x in sent if x[0] != "qpctrl_status"] == []
    assert [json.loads(x[2])["t"] for x in sent] == [0.1]
    s.show_slave(False)
    assert ("visible", f"{ROOT}/slave", False) in sent and not s.slave_shown
    sent.clear()
    q = Q0.copy()
    q[0] += 0.1
    s.update(0.2, "COOPERATIVE", q, q_slave=Q0)
    paths = {p[1] for p in sent}
    assert f"{ROOT}/virtual/r_link1" in paths and f"{ROOT}/virtual/l_link1" not in paths
    assert ("visible", f"{ROOT}/slave", True) not in sent  # stays hidden while toggled off


def test_invalid_input_is_rejected(offline_scene):
    with pytest.raises(InvalidInput, match="q_virtual"):
        offline_scene.frame_state("HOLD", np.zeros(13))
    with pytest.raises(InvalidInput, match="q_ghost"):
        offline_scene.frame_state("PREVIEW", Q0, q_ghost=np.full(14, np.nan))


# ----------------------------------------------------------------------------------------------
# replay.html

_FETCHING = re.compile(
    r"""(?:\bsrc\s*=|\bhref\s*=|\burl\(|\bfetch\(|\bimport\s*\(|\bfrom\s|WebSocket\(|\.open\()\s*["']?\s*(?:https?|wss?|ftp):""",
    re.IGNORECASE)


def test_write_replay_is_self_contained(robot, sweep, tmp_path):
    path = write_replay(tmp_path / "replay.html", robot, sweep["t"], sweep["phase"],
                        sweep["q_virtual"], sweep["q_slave"], sweep["q_ghost"],
                        manipulability=sweep["manipulability"], fps=10)
    text = path.read_text()
    assert text.startswith("<!DOCTYPE html>") and "MeshCat.Viewer" in text
    assert not _FETCHING.findall(text), _FETCHING.findall(text)[:3]
    assert not re.search(r"<(?:script|img|iframe|link)[^>]+(?:src|href)=", text, re.IGNORECASE)
    assert "fetch(" not in text.split("</script>")[-2]  # our loader: inline, no fetch at all
    assert path.stat().st_size < 5_000_000


def test_recorder_subsamples_and_caps_size(robot):
    rec = Recorder(robot, fps=10, max_bytes=1_600_000)
    t = np.arange(0.0, 6.0, 0.01)
    for ti in t:  # 600 samples, one phase change
        q = Q0.copy()
        q[9] -= 0.2 * ti
        rec.add(ti, "COOPERATIVE" if ti < 3 else "REDUNDANCY", q, q_slave=q)
    assert 55 <= len(rec) <= 65
    html = rec.html()
    assert len(html.encode()) <= 1_600_000
    with pytest.raises(InvalidInput, match="decrease"):
        rec.add(1.0, "HOLD", Q0)


def test_write_replay_validates_shapes(robot, tmp_path):
    with pytest.raises(InvalidInput, match="q_virtual"):
        write_replay(tmp_path / "r.html", robot, [0.0, 1.0], ["HOLD", "HOLD"], np.zeros((3, 14)))
    with pytest.raises(InvalidInput, match="phase"):
        write_replay(tmp_path / "r.html", robot, [0.0, 1.0], ["HOLD"], np.zeros((2, 14)))


# ----------------------------------------------------------------------------------------------
# the server listens on 127.0.0.1 only


def _listening_addresses(port: int) -> list[str]:
    """Local addresses of the LISTEN sockets on ``port`` (from /proc/net/tcp and tcp6)."""
    found = []
    for name in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = open(name).read().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            local, state = line.split()[1], line.split()[3]
            addr, p = local.split(":")
            if state == "0A" and int(p, 16) == port:
                if len(addr) == 8:
                    found.append(socket.inet_ntop(socket.AF_INET, bytes.fromhex(addr)[::-1]))
                else:
                    raw = bytes.fromhex(addr)
                    words = b"".join(raw[i:i + 4][::-1] for i in range(0, 16, 4))
                    found.append(socket.inet_ntop(socket.AF_INET6, words))
    return found


def _non_loopback_ipv4() -> list[str]:
    addrs = set()
    try:
        for info in socket.getaddrinfo(socket.gethostname(), None, socket.AF_INET):
            addrs.add(info[4][0])
    except OSError:
        pass
    try:  # the address of the default route's interface (no packet is sent)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.connect(("192.0.2.1", 9))
            addrs.add(s.getsockname()[0])
    except OSError:
        pass
    return sorted(a for a in addrs if not a.startswith("127."))


def test_server_listens_on_loopback_only():
    with MeshcatServer() as server:
        web_port = server.bound[0][1]
        zmq_port = int(server.zmq_url.rsplit(":", 1)[1])
        assert server.web_url == f"http://127.0.0.1:{web_port}/static/"
        assert server.zmq_url.startswith("tcp://127.0.0.1:")
        assert all(host == "127.0.0.1" for host, _ in server.bound)
        for port in (web_port, zmq_port):
            addrs = _listening_addresses(port)
            assert addrs and set(addrs) == {"127.0.0.1"}, (port, addrs)
        page = urllib.request.urlopen(server.web_url, timeout=5).read()
        assert b"<html" in page.lower()
        for addr in _non_loopback_ipv4():
            with pytest.raises(OSError):
                socket.create_connection((addr, web_port), timeout=2).close()
        pid = server.pid
    assert not server.running
    with pytest.raises(OSError):
        socket.create_connection(("127.0.0.1", web_port), timeout=2).close()
    assert pid > 0


# ----------------------------------------------------------------------------------------------
# real browser

chromium = pytest.mark.skipif(find_chromium() is None,
                              reason="chromium not installed (Debian: apt-get install chromium)")


def _image(path):
    import matplotlib.image

    return (matplotlib.image.imread(str(path))[..., :3] * 255).astype(np.int16)


def _ghost_pixels(img: np.ndarray) -> int:
    """Pixels near the ghost's magenta in the 3-D view (the numbers panel, top left, and the HUD
    excluded)."""
    view = img[130:, 200:].copy()
    view[: 240 - 130, : 450 - 200] = 0  # the panel's box, whose ghost line is magenta too
    r, g, b = view[..., 0], view[..., 1], view[..., 2]
    near = (r > 150) & (b > 110) & (g < 0.6 * r) & (np.abs(r - b) < 110)
    return int(near.sum())


def _assert_not_blank(img: np.ndarray) -> None:
    assert img.std() > 12, "screenshot is (nearly) uniform"
    assert len(np.unique(img.reshape(-1, 3)[::7], axis=0)) > 200, "too few colours"


@chromium
def test_live_page_in_chromium_shows_robot_and_ghost(robot, tmp_path):
    with Scene(robot, live=True) as scene:
        assert scene.url.startswith("http://127.0.0.1:")
        scene.update(0.0, "PREVIEW", Q0, q_slave=Q0, q_ghost=_ghost_q())
        assert scene.flush()
        preview = _image(screenshot(scene.url, tmp_path / "live_preview.png"))
        scene.update(1.0, "COOPERATIVE", Q0, q_slave=Q0, q_ghost=_ghost_q())
        assert scene.flush()
        coop = _image(screenshot(scene.url, tmp_path / "live_coop.png"))
    _assert_not_blank(preview)
    _assert_not_blank(coop)
    assert _ghost_pixels(preview) > 400, _ghost_pixels(preview)
    assert _ghost_pixels(coop) < 0.1 * _ghost_pixels(preview)


@chromium
def test_replay_in_chromium_offline_plays_the_animation(robot, tmp_path):
    # The page's state before the animation is frame 0 (COOPERATIVE, no ghost): ghost pixels in
    # the screenshot can only come from the animation, decoded and playing, with no network.
    n = 80
    t = np.linspace(0.0, 8.0, n)
    phases = ["COOPERATIVE"] + ["PREVIEW"] * (n - 1)
    qg = np.tile(_ghost_q(), (n, 1))
    path = write_replay(tmp_path / "replay.html", robot, t, phases, np.tile(Q0, (n, 1)),
                        q_ghost=qg)
    img = _image(screenshot(path.as_uri(), tmp_path / "replay.png", settle=1.5,
                            offline=True))
    _assert_not_blank(img)
    assert _ghost_pixels(img) > 400, _ghost_pixels(img)


def test_safe_hold_has_its_own_label(robot):
    from qpctrl.teleop.phases import Phase
    from qpctrl.viz.scene import PHASE_CAPTIONS, PHASE_COLORS, Scene

    assert Phase.SAFE_HOLD.name in PHASE_COLORS and Phase.SAFE_HOLD.name in PHASE_CAPTIONS
    assert PHASE_COLORS["SAFE_HOLD"] != PHASE_COLORS["HOLD"]
    scene = Scene(robot, live=False)
    st = scene.frame_state(Phase.SAFE_HOLD, np.array(DUAL_SCENE.nominal_q))
    shown = {path for path, on in st.visible.items() if on and "phase" in path.lower()}
    assert any("SAFE_HOLD" in path for path in shown), shown  # its label is the one shown


def test_replay_quaternions_of_unknown_poses_are_nan_without_a_warning():
    """A tick whose pose is not known (NaN, or a zero matrix before the first report) gives a NaN
    quaternion, and no 'invalid value encountered in divide' in a normal run."""
    import warnings

    from qpctrl.viz.replay import _quats

    mats = np.stack([np.eye(4), np.zeros((4, 4)), np.full((4, 4), np.nan)])
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        q = _quats(mats)
    assert np.allclose(q[0], [0.0, 0.0, 0.0, 1.0]) and np.isnan(q[1:]).all()
