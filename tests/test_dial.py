"""qpctrl.viz.dial: the self-motion map drawn as a ring around the redundant joint."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_selfmotion import DEMO_STOP, SHOULDER_STOP

import qpctrl
from qpctrl import InvalidInput
from qpctrl.viz import Scene
from qpctrl.viz._geometry import rgb_int
from qpctrl.viz.browser import find_chromium, screenshot
from qpctrl.viz.dial import DIAL_COLLISION_COLOR, DIAL_LIMIT_COLOR, Dial, dial_color
from qpctrl.viz.scene import GHOST_COLOR, HUD

chromium = pytest.mark.skipif(find_chromium() is None,
                              reason="chromium not installed (apt-get install chromium)")


@pytest.fixture(scope="module")
def maps(robot):
    return {"demo": qpctrl.self_motion_map(robot, DEMO_STOP, 1),
            "shoulder": qpctrl.self_motion_map(robot, SHOULDER_STOP, 1)}


def _translation(node: dict) -> np.ndarray:
    return np.array(node["transform"]["matrix"], dtype=float).reshape(4, 4, order="F")[:3, 3]


def _material_color(node: dict) -> int:
    return node["object"]["object"]["materials"][0]["color"]


def test_dial_color_is_monotone_in_w():
    w = np.linspace(0.0, 0.4, 400)
    c = np.array([dial_color(x, 0.1) for x in w])
    assert np.all(np.diff(c[:, 0]) <= 1e-12)  # red never rises
    assert np.all(np.diff(c[:, 1]) >= -1e-12) and np.all(np.diff(c[:, 2]) >= -1e-12)
    assert len({tuple(x) for x in c}) >= 12  # and it does change
    assert c[0, 0] > 0.9 and c[0, 1] < 0.2  # red at w = 0
    assert c[-1, 1] > 0.8 and c[-1, 0] < 0.3  # green far above the threshold
    with pytest.raises(InvalidInput, match="threshold"):
        dial_color(0.1, 0.0)


def test_dial_geometry_is_set_under_its_paths(robot, maps):
    scene = Scene(robot, live=False)
    m = maps["shoulder"]
    geo = Dial(scene).show(m, 0.1, w_goal=0.15)
    nodes = scene._sink.nodes
    assert geo.root == "/qpctrl/dial/l_S3"
    # the frame: z along arm 2's S3 axis at the stop (the spatial Jacobian's S3 column)
    axis = robot.spatial_jacobians(SHOULDER_STOP)[1][3:, 2]
    np.testing.assert_allclose(geo.world_T_dial[:3, 2], axis, atol=1e-12)
    assert len(geo.arcs) >= 5
    for path, w_mean, color in geo.arcs:
        assert path.startswith(geo.root + "/ring/") and path in nodes
        assert _material_color(nodes[path]) == rgb_int(color)
        assert color == dial_color(w_mean, 0.1)
    # colours along the arcs, ordered by their w, are monotone (red falls, green rises)
    by_w = sorted(geo.arcs, key=lambda a: a[1])
    reds = [c[0] for _, _, c in by_w]
    greens = [c[1] for _, _, c in by_w]
    assert all(a >= b - 1e-12 for a, b in zip(reds, reds[1:], strict=False))
    assert all(a <= b + 1e-12 for a, b in zip(greens, greens[1:], strict=False))
    # both kinds of block are marked, in their colours
    kinds = {k: c for _, k, c in geo.blocked}
    assert kinds["limit"] == DIAL_LIMIT_COLOR and kinds["collision"] == DIAL_COLLISION_COLOR
    for path, _, color in geo.blocked:
        assert _material_color(nodes[path]) == rgb_int(color)
    # markers sit on the ring at the joint values they stand for
    i = m.best(0.15)
    for name, value in (("current", SHOULDER_STOP[9]), ("target", m.angle[i])):
        p = _translation(nodes[f"{geo.root}/{name}/sphere"])
        assert math.isclose(math.remainder(math.atan2(p[1], p[0]) - value, 2 * math.pi), 0.0,
                            abs_tol=1e-9)
    assert _material_color(nodes[f"{geo.root}/target/sphere"]) == rgb_int(GHOST_COLOR)
    assert math.isclose(geo.target, m.angle[i]) and math.isclose(geo.current, SHOULDER_STOP[9])
    for name, value in (("lower", robot.lower[9]), ("upper", robot.upper[9])):
        p = _translation(nodes[f"{geo.root}/limits/{name}"])
        assert math.isclose(math.atan2(p[1], p[0]), math.remainder(value, 2 * math.pi), abs_tol=1e-9)
    assert f"{HUD}/dial/l_S3" in nodes and "target S3" in geo.message


def test_dial_without_a_target_says_why(robot, maps):
    scene = Scene(robot, live=False)
    dial = Dial(scene)
    geo = dial.show(maps["demo"], 0.1, w_goal=0.15)
    assert geo.target is None
    assert "no target" in geo.message and "family A" in geo.message
    props = scene._sink.nodes[f"{geo.root}/target"]["props"]
    assert props["visible"]["value"] is False
    dial.hide(arm=1)
    assert scene._sink.nodes[geo.root]["props"]["visible"]["value"] is False
    with pytest.raises(InvalidInput, match="scene"):
        Dial(object())  # type: ignore[arg-type]


@chromium
def test_dial_in_chromium(robot, maps, tmp_path):
    m = maps["shoulder"]
    target, _ = qpctrl.suggest_target(m, 0.15)
    with Scene(robot, live=True, view_centre=(0.25, 0.2, 0.6),
               camera_offset=(-1.1, 0.55, 0.75)) as scene:
        scene.update(0.0, "PREVIEW", SHOULDER_STOP, q_ghost=target)
        Dial(scene).show(m, 0.1, w_goal=0.15)
        assert scene.flush()
        import matplotlib.image

        img = matplotlib.image.imread(str(screenshot(scene.url, tmp_path / "dial.png", settle=1.5)))
    rgb = (img[..., :3] * 255).astype(int)
    view = rgb[100:, 150:]  # the 3-D view, without the HUD's top label and left gauges

    def count(color, tol=40):
        return int(np.all(np.abs(view - np.array(color) * 255) <= tol, axis=2).sum())

    assert count((0.15, 0.88, 0.35)) + count((0.75, 0.85, 0.20)) > 100  # green/yellow ring parts
    assert count(DIAL_COLLISION_COLOR) > 20
    assert count(GHOST_COLOR, tol=50) > 50


class _Station:
    """What PreviewDial reads of a master station."""

    def __init__(self, robot, phase, q_ghost, t):
        from qpctrl.teleop.phases import Phase

        self.phase, self.q_ghost, self.t = Phase[phase], q_ghost, t
        self.ctrl_ghost = qpctrl.Controller(robot)


def test_the_preview_dial_follows_the_phase(robot):
    from qpctrl.viz.dial import PreviewDial

    scene = Scene(robot, live=False)
    dial = PreviewDial(scene, 0.1, period=0.5)
    assert dial.update(_Station(robot, "COOPERATIVE", None, 0.0)) is None
    geo = dial.update(_Station(robot, "PREVIEW", SHOULDER_STOP, 1.0))
    assert geo is not None and geo.root == "/qpctrl/dial/l_S3"  # arm 2 has the lowest w
    assert scene._sink.nodes[geo.root]["props"]["visible"]["value"] is True
    moved = SHOULDER_STOP.copy()
    assert dial.update(_Station(robot, "PREVIEW", moved, 1.2)) is geo  # not redrawn yet
    assert dial.update(_Station(robot, "PREVIEW", moved, 1.6)) is not geo  # redrawn
    assert dial.update(_Station(robot, "REHEARSAL", moved, 2.0)) is None
    assert scene._sink.nodes[geo.root]["props"]["visible"]["value"] is False
