"""The Meshcat scene of the master station: virtual arms, slave overlay, ghost, object, frames, HUD.

What is drawn (Meshcat paths under ``/qpctrl``, one arm prefix ``r_`` / ``l_`` as in the model):

* ``virtual/<link>``: the virtual arms, solid. Each arm's links are coloured by its manipulability
  w against the threshold: grey-white when ``w >= 1.5 threshold``, shading to amber as w falls
  to the threshold, red below it.
* ``slave/<link>``: the slave arms, a translucent blue overlay; toggle with
  :meth:`Scene.show_slave`. Hidden while no slave configuration is given.
* ``ghost/<link>``: the wire-frame ghost (few-segment cylinders, colour set on its material at
  load), visible only during the phases in ``ghost_phases`` (PREVIEW by default).
* ``object``: the held object (box) with its frame Sigma_a as a triad; ``tips/<prefix>tip``: each
  virtual stick (a line from the hand) and its tip frame.
* A head-up display attached to the camera (``/Cameras/default/rotated/<object>/qpctrl_hud``): the
  phase as a coloured label, and one bar per arm showing w (coloured like the arm) with a red line
  at the threshold and, while the ghost is shown, a magenta tick at the ghost's w.

The whole robot scene is shifted by ``-view_centre`` so that the viewer's orbit centre (the origin
of the Meshcat world, which meshcat 0.3.2 cannot move) sits in the middle of the workspace; the
floor grid is drawn by the scene itself at the robot's z = 0.

Phases are accepted as strings (or any enum whose ``name`` is one of :data:`PHASES`).
"""

from __future__ import annotations

import contextlib
import enum
import io
import json
import logging
import threading
from dataclasses import dataclass, field
from typing import Any, Protocol

import meshcat.geometry as mg
import numpy as np
import pinocchio as pin
from meshcat.commands import SetObject, SetProperty, SetTransform
from meshcat.path import Path as MeshcatPath

from .._validate import as_finite_array, positive_float
from ..cooperative import Grasp, nominal_grasp
from ..description import TOOL
from ..errors import InvalidInput
from ..robot import DualArm
from ._geometry import Visual, line_segments, read_urdf_visuals, rgb_int, text_png, textured_plane
from .page import PHASE_COLORS

__all__ = ["PHASES", "PHASE_COLORS", "PHASE_CAPTIONS", "GHOST_COLOR", "SLAVE_COLOR", "Scene",
           "FrameState", "phase_name", "manipulability_color"]

_log = logging.getLogger("qpctrl")

PHASES = ("COOPERATIVE", "HOLD", "REDUNDANCY", "PREVIEW", "REHEARSAL", "EXECUTION", "SAFE_HOLD")
PHASE_CAPTIONS = {
    "COOPERATIVE": "virtual + slave arms carry the object",
    "HOLD": "stopped: manipulability below threshold",
    "REDUNDANCY": "S3 self-motion, object held still",
    "PREVIEW": "choose S3 on the wire-frame ghost",
    "REHEARSAL": "virtual arm follows the chosen path",
    "EXECUTION": "slave arm follows the rehearsed path",
    "SAFE_HOLD": "fault: slave holds the object by position",
}
GHOST_COLOR = (1.0, 0.25, 0.85)  # magenta, used nowhere else in the 3-D scene
SLAVE_COLOR = (0.35, 0.65, 1.0)
SLAVE_OPACITY = 0.35
ARM_OK = (0.86, 0.87, 0.90)
ARM_WARN = (1.0, 0.62, 0.10)
ARM_BAD = (0.92, 0.16, 0.12)
TOOL_COLOR = (0.22, 0.23, 0.26)
OBJECT_COLOR = (0.80, 0.92, 1.0)
FLOOR_COLOR = (0.45, 0.48, 0.55)
BACKGROUND = ((0.30, 0.33, 0.40), (0.08, 0.09, 0.12))  # top, bottom

ROOT = "/qpctrl"
CAMERA = "/Cameras/default/rotated/<object>"
HUD = CAMERA + "/qpctrl_hud"
LAYERS = ("virtual", "slave", "ghost")
ARM_PREFIXES = ("r_", "l_")

# HUD layout in camera coordinates [m] at distance _HUD_Z in front of the camera (fov 75 deg:
# the visible half height is 0.77 * distance).
_HUD_Z = -1.0
_GAUGE_X = (-0.86, -0.74)
_GAUGE_Y0, _GAUGE_H, _GAUGE_W = -0.60, 0.45, 0.07
_GAUGE_FULL = 0.25  # w shown as a full bar (w_max of the PA10 is about 0.233) [m, rad]


def _num(x: object) -> float | None:
    """A finite float for the panel's JSON, or None."""
    v = float(x)  # type: ignore[arg-type]
    return v if np.isfinite(v) else None


def phase_name(phase: object) -> str:
    """The phase as one of :data:`PHASES` (accepts strings, any case, or an enum member)."""
    name = phase.name if isinstance(phase, enum.Enum) else phase
    if isinstance(name, str) and name.upper() in PHASES:
        return name.upper()
    raise InvalidInput(f"unknown phase {phase!r}; accepted values: {', '.join(PHASES)}")


def manipulability_color(w: float, threshold: float, levels: int = 8) -> tuple[float, ...]:
    """Arm colour for manipulability ``w`` [m, rad]: red below ``threshold``, amber at it,
    shading to grey-white at 1.5 x threshold and above (quantised to ``levels`` steps)."""
    if not w >= threshold:  # also NaN
        return ARM_BAD
    s = min((w - threshold) / (0.5 * threshold), 1.0)
    s = round(s * levels) / levels
    return tuple(float(a + s * (b - a)) for a, b in zip(ARM_WARN, ARM_OK, strict=True))


@dataclass
class FrameState:
    """Everything that can change between frames, keyed by Meshcat path.

    Attributes:
        transforms: path -> (4, 4) node pose (may carry a scale, for the HUD bars).
        visible: path -> bool.
        colors: path -> RGB of the mesh at that path.
        status: the numbers panel's record (:mod:`qpctrl.viz.page`): ``t`` [s], ``phase``,
            ``threshold``, per arm ``w``, ``w_ghost``, ``joint`` and ``ghost_angle_deg``, and
            ``force`` (``value``, ``setpoint``, ``band`` [N]) or None.
    """

    transforms: dict[str, np.ndarray] = field(default_factory=dict)
    visible: dict[str, bool] = field(default_factory=dict)
    colors: dict[str, tuple[float, ...]] = field(default_factory=dict)
    status: dict[str, Any] | None = None


class Sink(Protocol):
    """Where scene commands go: a live Meshcat server, or a recording for a static page."""

    def set_object(self, path: str, obj: Any) -> None: ...

    def set_transform(self, path: str, matrix: np.ndarray) -> None: ...

    def set_property(self, path: str, key: str, value: Any) -> None: ...

    def close(self) -> None: ...


class _LiveSink:
    """Sends commands to a Meshcat server through meshcat's ZMQ client."""

    def __init__(self, zmq_url: str) -> None:
        from meshcat.visualizer import ViewerWindow

        with contextlib.redirect_stdout(io.StringIO()):  # meshcat prints the URL
            self.window = ViewerWindow(zmq_url=zmq_url, start_server=False, server_args=[])

    def set_object(self, path: str, obj: Any) -> None:
        self.window.send(SetObject(obj, path=_mpath(path)))

    def set_transform(self, path: str, matrix: np.ndarray) -> None:
        self.window.send(SetTransform(np.asarray(matrix, dtype=float), _mpath(path)))

    def set_property(self, path: str, key: str, value: Any) -> None:
        self.window.send(SetProperty(key, value, _mpath(path)))

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.window.zmq_socket.close(linger=0)


class _RecordSink:
    """Keeps the last command per path and kind, in first-seen path order (like meshcat's server
    tree), so that a static HTML page can replay them."""

    def __init__(self) -> None:
        self.nodes: dict[str, dict] = {}

    def _node(self, path: str) -> dict:
        return self.nodes.setdefault(path, {"object": None, "props": {}, "transform": None})

    def set_object(self, path: str, obj: Any) -> None:
        node = self._node(path)
        node["object"] = SetObject(obj, path=_mpath(path)).lower()
        node["props"] = {}

    def set_transform(self, path: str, matrix: np.ndarray) -> None:
        self._node(path)["transform"] = SetTransform(np.asarray(matrix, dtype=float),
                                                     _mpath(path)).lower()

    def set_property(self, path: str, key: str, value: Any) -> None:
        self._node(path)["props"][key] = SetProperty(key, value, _mpath(path)).lower()

    def commands(self) -> list[dict]:
        out: list[dict] = []
        for node in self.nodes.values():
            if node["object"] is not None:
                out.append(node["object"])
            out.extend(node["props"].values())
            if node["transform"] is not None:
                out.append(node["transform"])
        return out

    def close(self) -> None:
        pass


def _mpath(path: str) -> MeshcatPath:
    return MeshcatPath(tuple(p for p in path.split("/") if p))


class Scene:
    """The master station's Meshcat scene.

    Args:
        robot: the dual arm (its URDF gives the geometry; its kinematics the frames).
        live: start a loopback-only Meshcat server (:class:`qpctrl.viz.server.MeshcatServer`)
            and stream every :meth:`update` to it; ``False`` builds the scene for a replay only.
        threshold: manipulability threshold [m, rad] for the arm colours and the HUD bars.
        grasp: the virtual sticks; default the scene's nominal grasp.
        show_slave: start with the slave overlay shown.
        ghost_phases: phases during which the ghost is visible.
        view_centre: world point [m] the camera orbits around (default: halfway from the world
            origin to the robot's object, 0.15 m below it).
        camera_offset: camera position relative to ``view_centre``, world axes [m] (default:
            behind the arms, (-1.30, -0.50, 0.80); in front for a robot with a torso).
        max_rate: in live mode, at most this many updates per second reach the browser [Hz];
            a change of phase always goes through.
        redundant_joints: (2,) indices into q of each arm's redundant joint, whose ghost angle
            the numbers panel shows (default: the robot spec's default joint of each arm).
        force_setpoint, force_band: the internal force's setpoint along x_a and its band [N]
            that the panel draws the measured force against.

    Attributes:
        url: the viewer page (``http://127.0.0.1:<port>/static/``), or ``None`` if not live.
    """

    def __init__(self, robot: DualArm, live: bool = True, *, threshold: float = 0.1,
                 grasp: Grasp | None = None, show_slave: bool = True,
                 ghost_phases: tuple[str, ...] = ("PREVIEW",),
                 view_centre: tuple[float, float, float] | None = None,
                 camera_offset: tuple[float, float, float] | None = None,
                 max_rate: float = 30.0, redundant_joints: tuple[int, int] | None = None,
                 force_setpoint: float = 50.0, force_band: float = 5.0,
                 _sink: Sink | None = None) -> None:
        if not isinstance(robot, DualArm):
            raise InvalidInput(f"robot must be a qpctrl.DualArm, got {type(robot).__name__}")
        self.robot = robot
        if view_centre is None:
            # halfway from the world origin to the object, 0.15 m below it: (0.30, 0, 0.55) for
            # the PA10 pair's object at (0.6, 0, 0.7)
            c = robot.world_T_object[:3, 3] if robot.world_T_object is not None else np.array([0.6, 0, 0.7])
            view_centre = (0.5 * float(c[0]), float(c[1]), float(c[2]) - 0.15)
        if camera_offset is None:
            # from behind the arms; a robot whose arms share one model file (a torso between
            # them, the Baxter) from the front, where the torso does not hide the arms
            torso = robot.spec is not None and not robot.spec.two_copies and robot.capabilities.body
            camera_offset = (1.50, -0.70, 0.60) if torso else (-1.30, -0.50, 0.80)
        self.threshold = positive_float(threshold, "threshold")
        self.grasp = nominal_grasp(robot) if grasp is None else grasp
        self.ghost_phases = tuple(phase_name(p) for p in ghost_phases)
        self.view_centre = as_finite_array(view_centre, (3,), "view_centre")
        self.camera_offset = as_finite_array(camera_offset, (3,), "camera_offset")
        self.max_rate = positive_float(max_rate, "max_rate")
        if redundant_joints is None:
            try:
                redundant_joints = tuple(a * robot.arm_dof + robot.redundant_joint_index("default", a)
                                         for a in range(2))  # type: ignore[assignment]
            except Exception:  # noqa: BLE001 - a model without a default: the third joint
                redundant_joints = (2, robot.arm_dof + 2)
        self.redundant_joints = tuple(int(j) for j in redundant_joints)  # type: ignore[union-attr]
        self.force_setpoint = float(force_setpoint)
        self.force_band = positive_float(force_band, "force_band")
        self._slave_on = bool(show_slave)
        self._server = None
        self.url: str | None = None
        self._sink: Sink
        if _sink is not None:
            self._sink = _sink
        elif live:
            from .server import MeshcatServer

            self._server = MeshcatServer()
            self.url = self._server.web_url
            self._sink = _LiveSink(self._server.zmq_url)
        else:
            self._sink = _RecordSink()
        self._live = isinstance(self._sink, _LiveSink)
        # In live mode a worker thread sends the frames, so update() never waits for the
        # browser side; only the newest state of each node is kept while it is busy.
        self._cond = threading.Condition()
        self._pending: FrameState | None = None
        self._busy = False
        self._closing = False
        self._worker: threading.Thread | None = None
        self._sent = FrameState()
        self._alpha: dict[str, float] = {}  # opacity kept by "color" (which also sets it)
        self._last_live_t: float | None = None
        self._last_phase: str | None = None
        #: the stopped arm's self-motion map for the numbers panel's 2-D dial, set by
        #: :class:`qpctrl.viz.dial.PreviewDial` in PREVIEW (None: no dial)
        self.dial_status: dict | None = None
        self._load_kinematics()
        self._build()
        if self._live:
            self._worker = threading.Thread(target=self._run, name="qpctrl-viz", daemon=True)
            self._worker.start()

    # ------------------------------------------------------------------------------------------
    # model

    def _load_kinematics(self) -> None:
        if self.robot.spec is not None and not self.robot.capabilities.generated_model:
            # a spec robot: both arms' URDF text, its meshes from the installed packages
            visuals, carrier_of = read_urdf_visuals(self.robot.spec.path, self.robot.urdf_text,
                                                    self.robot.package_dirs)
            model = pin.buildModelFromXML(self.robot.urdf_text)
        else:
            visuals, carrier_of = read_urdf_visuals(self.robot.path)
            model = pin.buildModelFromUrdf(str(self.robot.path))
        self._visuals, self._carrier_of = visuals, carrier_of
        self._model, self._data = model, model.createData()
        self._q_index = np.array([model.idx_qs[model.getJointId(n)]
                                  for n in self.robot.joint_names])
        carriers = sorted({c for c, _ in carrier_of.values() if c != "world"})
        self._carriers = [c for c in carriers if model.existFrame(c)]
        self._carrier_ids = [model.getFrameId(c) for c in self._carriers]
        # The gripper (palm and pad), drawn from the tool parameters on the hand frame.
        self._tool: list[Visual] = []
        self._hand_carrier: dict[str, tuple[str, np.ndarray]] = {}
        for p in ARM_PREFIXES:
            hand = p + "hand"
            if hand not in carrier_of or carrier_of[hand][0] == "world":
                continue
            c, c_T_hand = carrier_of[hand]
            pad, palm = TOOL.pad_size, TOOL.palm_size
            parts = [("palm", palm, -pad[2] - palm[2] / 2), ("pad", pad, -pad[2] / 2)]
            if not self.robot.capabilities.generated_model and self.robot.spec is not None:
                # a spec robot draws its own hand; add the simulator's pad (gripper.pad_size)
                k = ARM_PREFIXES.index(p)
                pad = self.robot.spec.arms[k].gripper.get("pad_size", (0.02, 0.02, 0.01))
                parts = [("pad", pad, -pad[2] / 2)]
            for name, size, z in parts:
                T = np.eye(4)
                T[2, 3] = z
                self._tool.append(Visual(p + name, "box", tuple(size), c_T_hand @ T))
            self._hand_carrier[p] = (c, c_T_hand)

    def _carrier_poses(self, q: np.ndarray) -> np.ndarray:
        qpin = np.zeros(self._model.nq)
        qpin[self._q_index] = q
        pin.framesForwardKinematics(self._model, self._data, qpin)
        return np.stack([self._data.oMf[i].homogeneous for i in self._carrier_ids])

    # ------------------------------------------------------------------------------------------
    # building

    def _build(self) -> None:
        s = self._sink
        # Viewer chrome: background, no default grid and axes, camera.
        s.set_property("/Background", "top_color", list(BACKGROUND[0]))
        s.set_property("/Background", "bottom_color", list(BACKGROUND[1]))
        s.set_property("/Grid", "visible", False)
        s.set_property("/Axes", "visible", False)
        off = self.camera_offset  # world (x, y, z) -> the camera node's rotated frame (x, z, -y)
        s.set_property(CAMERA, "position", [float(off[0]), float(off[2]), float(-off[1])])
        root_T = np.eye(4)
        root_T[:3, 3] = -self.view_centre
        s.set_transform(ROOT, root_T)
        self._build_floor()
        # Robot layers. Each visual sits under its carrier node, at a fixed offset.
        self._visual_carrier = {id(v): self._carrier_of[v.link][0] for v in self._visuals}
        for v in self._tool:
            self._visual_carrier[id(v)] = self._hand_carrier[v.link[:2]][0]
        self._colored: dict[str, list[str]] = {p: [] for p in ARM_PREFIXES}
        arm_of = self._arm_of_carrier()
        for layer in LAYERS:
            for i, v in enumerate(self._visuals + self._tool):
                carrier = self._visual_carrier[id(v)]
                path = (f"{ROOT}/{layer}/{carrier}/{v.link}_{i}" if carrier != "world"
                        else f"{ROOT}/{layer}/static/{v.link}_{i}")
                is_tool = v in self._tool or v.link.endswith("ft_sensor")
                s.set_object(path, self._mesh(layer, v, is_tool))
                s.set_transform(path, v.carrier_T_visual)
                if layer == "ghost":  # a faint fill behind the wires, so the ghost reads at a glance
                    s.set_object(path + "_fill", mg.Mesh(v.geometry(8), mg.MeshBasicMaterial(
                        color=rgb_int(GHOST_COLOR), opacity=0.18, transparent=True,
                        depthWrite=False)))
                    s.set_transform(path + "_fill", v.carrier_T_visual)
                if layer == "virtual" and not is_tool and carrier in arm_of:
                    self._colored[arm_of[carrier]].append(path)
        s.set_property(f"{ROOT}/ghost", "visible", False)
        s.set_property(f"{ROOT}/slave", "visible", False)
        # Object and frames.
        from ..description import OBJECT

        size = (self.robot.object_size if self.robot.object_size is not None
                else (OBJECT.length, OBJECT.width, OBJECT.height))
        box = mg.Box([float(v) for v in size])  # x_a along the long side
        s.set_object(f"{ROOT}/object/box", mg.Mesh(box, mg.MeshPhongMaterial(
            color=rgb_int(OBJECT_COLOR), opacity=0.55, transparent=True, depthWrite=False)))
        s.set_object(f"{ROOT}/object/frame", mg.triad(0.18))
        for a, p in enumerate(ARM_PREFIXES):
            stick = self.grasp.sticks[a]
            s.set_object(f"{ROOT}/tips/{p}hand/stick",
                     line_segments(np.array([[0, 0, 0], stick]), 0xffe27a))
            tip_T = np.eye(4)
            tip_T[:3, :3] = self.grasp.hand_R_object[a]
            tip_T[:3, 3] = stick
            s.set_object(f"{ROOT}/tips/{p}hand/tip", mg.triad(0.10))
            s.set_transform(f"{ROOT}/tips/{p}hand/tip", tip_T)
        self._build_hud()

    def _arm_of_carrier(self) -> dict[str, str]:
        """The arm prefix (``r_``/``l_``) of every carrier link an arm's joint moves."""
        model = self._model
        arm_joint = {model.getJointId(n): ARM_PREFIXES[k // self.robot.arm_dof]
                     for k, n in enumerate(self.robot.joint_names)}
        out = {}
        for c, fid in zip(self._carriers, self._carrier_ids, strict=True):
            j = model.frames[fid].parentJoint
            while j > 0 and j not in arm_joint:
                j = model.parents[j]
            if j in arm_joint:
                out[c] = arm_joint[j]
        return out

    def _mesh(self, layer: str, v: Visual, is_tool: bool) -> mg.Mesh:
        if layer == "ghost":
            # Same size as the solid arm: where the two coincide the ghost mostly hides inside it
            # (an inflated ghost tinted the whole arm and hid its w colour).
            mat = mg.MeshBasicMaterial(color=rgb_int(GHOST_COLOR), wireframe=True)
            return mg.Mesh(v.geometry(segments=8), mat)
        if layer == "slave":
            mat = mg.MeshLambertMaterial(color=rgb_int(SLAVE_COLOR), opacity=SLAVE_OPACITY,
                                         transparent=True, depthWrite=False)
            return mg.Mesh(v.geometry(segments=24), mat)
        color = TOOL_COLOR if is_tool else ARM_OK
        return mg.Mesh(v.geometry(segments=32), mg.MeshPhongMaterial(color=rgb_int(color)))

    def _build_floor(self) -> None:
        xs, ys = np.arange(-0.6, 1.21, 0.2), np.arange(-1.0, 1.01, 0.2)
        pts = [p for x in xs for p in ([x, ys[0], 0.0], [x, ys[-1], 0.0])]
        pts += [p for y in ys for p in ([xs[0], y, 0.0], [xs[-1], y, 0.0])]
        self._sink.set_object(f"{ROOT}/floor/grid", line_segments(np.array(pts), rgb_int(FLOOR_COLOR),
                                                              opacity=0.8))
        # World axes at the origin, small.
        self._sink.set_object(f"{ROOT}/floor/axes", mg.triad(0.25))

    def _build_hud(self) -> None:
        s = self._sink
        hud = dict(depthTest=False, depthWrite=False)
        for name in PHASES:
            png = text_png([(name, 110), (self.caption(name), 44)],
                           PHASE_COLORS[name] + (0.88,))
            path = f"{HUD}/phase/{name}"
            s.set_object(path, textured_plane(png, 0.80, 0.20, **hud))
            s.set_property(path, "visible", False)
        T = np.eye(4)
        T[:3, 3] = [0.0, 0.64, _HUD_Z]
        s.set_transform(f"{HUD}/phase", T)
        for a, p in enumerate(ARM_PREFIXES):
            x = _GAUGE_X[a]
            base = f"{HUD}/gauge/{p}"
            Tb = np.eye(4)
            Tb[:3, 3] = [x, 0.0, _HUD_Z]
            s.set_transform(base, Tb)
            s.set_object(f"{base}/frame", mg.Mesh(
                mg.Box([_GAUGE_W + 0.012, _GAUGE_H + 0.012, 0.001]),
                mg.MeshBasicMaterial(color=0x101218, opacity=0.55, transparent=True, **hud)))
            Tf = np.eye(4)
            Tf[1, 3] = _GAUGE_Y0 + _GAUGE_H / 2
            Tf[2, 3] = -0.01
            s.set_transform(f"{base}/frame", Tf)
            s.set_object(f"{base}/bar", mg.Mesh(mg.Box([_GAUGE_W, 1.0, 0.001]), mg.MeshBasicMaterial(
                color=rgb_int(ARM_OK), opacity=0.95, transparent=True, **hud)))
            self._alpha[f"{base}/bar"] = 0.95
            s.set_object(f"{base}/threshold", mg.Mesh(
                mg.Box([_GAUGE_W + 0.03, 0.006, 0.001]),
                mg.MeshBasicMaterial(color=0xff3b30, opacity=0.98, transparent=True, **hud)))
            Tt = np.eye(4)
            Tt[1, 3] = _GAUGE_Y0 + _GAUGE_H * self.threshold / _GAUGE_FULL
            Tt[2, 3] = 0.001
            s.set_transform(f"{base}/threshold", Tt)
            s.set_object(f"{base}/ghost", mg.Mesh(  # the ghost's w, while the ghost is shown
                mg.Box([_GAUGE_W + 0.03, 0.008, 0.001]),
                mg.MeshBasicMaterial(color=rgb_int(GHOST_COLOR), opacity=0.98, transparent=True,
                                     **hud)))
            s.set_property(f"{base}/ghost", "visible", False)
            label = text_png([(f"arm {a + 1}", 150)], (0.1, 0.1, 0.12, 0.7), size=(512, 256))
            s.set_object(f"{base}/label", textured_plane(label, 0.11, 0.055, **hud))
            Tl = np.eye(4)
            Tl[1, 3] = _GAUGE_Y0 - 0.04
            s.set_transform(f"{base}/label", Tl)
        legend = text_png([("manipulability w", 64), (f"red line: threshold {self.threshold:g}", 48)],
                          (0.1, 0.1, 0.12, 0.7), size=(768, 192))
        s.set_object(f"{HUD}/gauge/legend", textured_plane(legend, 0.24, 0.06, **hud))
        Tg = np.eye(4)
        Tg[:3, 3] = [(_GAUGE_X[0] + _GAUGE_X[1]) / 2, _GAUGE_Y0 + _GAUGE_H + 0.05, _HUD_Z]
        s.set_transform(f"{HUD}/gauge/legend", Tg)
        # The pages' HTML panel (qpctrl.viz.page) shows the phase and w with their numbers, so
        # the 3-D label and bars stay built (for frame_state and its tests) but hidden.
        s.set_property(f"{HUD}/phase", "visible", False)
        s.set_property(f"{HUD}/gauge", "visible", False)

    # ------------------------------------------------------------------------------------------
    # per-frame state

    def frame_state(self, phase: object, q_virtual: object, q_slave: object | None = None,
                    q_ghost: object | None = None, object_pose: object | None = None,
                    manipulability: object | None = None, *, t: float | None = None,
                    internal_force: float | None = None,
                    redundant_joints: object | None = None) -> FrameState:
        """The node poses, visibilities and colours of one frame (nothing is sent).

        Args:
            phase: one of :data:`PHASES` (string or enum).
            q_virtual: (2n,) virtual arms [rad].
            q_slave: (2n,) slave arms [rad], or ``None`` to hide the overlay.
            q_ghost: (2n,) ghost [rad], or ``None`` to hide it.
            object_pose: (4, 4) world_T_object; default carried by the virtual arm 1's stick.
            manipulability: (2,) w of the arms that the colours show [m, rad]; default the
                virtual arms' w.
            t: the time the numbers panel shows [s].
            internal_force: the measured internal force along x_a [N] for the panel, or None.
            redundant_joints: (2,) indices into q of the redundant joints now (default the
                scene's ``redundant_joints``).
        """
        name = phase_name(phase)
        qv = self.robot.check_q(q_virtual, "q_virtual")
        st = FrameState()
        kin = self.robot.kinematics(qv)
        self._layer_state(st, "virtual", qv)
        for a, p in enumerate(ARM_PREFIXES):
            st.transforms[f"{ROOT}/tips/{p}hand"] = kin.world_T_hand[a].copy()
        if object_pose is None:
            To = np.eye(4)
            To[:3, :3] = kin.world_T_hand[0, :3, :3] @ self.grasp.hand_R_object[0]
            To[:3, 3] = kin.world_T_hand[0, :3, 3] + kin.world_T_hand[0, :3, :3] @ \
                self.grasp.sticks[0]
        else:
            To = as_finite_array(object_pose, (4, 4), "object_pose")
        st.transforms[f"{ROOT}/object"] = To
        w = (kin.manipulability.copy() if manipulability is None
             else as_finite_array(manipulability, (2,), "manipulability"))
        slave_visible = q_slave is not None and self._slave_on
        if q_slave is not None:
            self._layer_state(st, "slave", self.robot.check_q(q_slave, "q_slave"))
        st.visible[f"{ROOT}/slave"] = slave_visible
        ghost_visible = q_ghost is not None and name in self.ghost_phases
        w_ghost = None
        if q_ghost is not None:
            qg = self.robot.check_q(q_ghost, "q_ghost")
            self._layer_state(st, "ghost", qg)
            w_ghost = self.robot.manipulability(qg)
        st.visible[f"{ROOT}/ghost"] = ghost_visible
        for a, p in enumerate(ARM_PREFIXES):
            color = manipulability_color(float(w[a]), self.threshold)
            for path in self._colored[p]:
                st.colors[path] = color
            h = float(np.clip(w[a] / _GAUGE_FULL, 0.0, 1.0)) * _GAUGE_H
            Tbar = np.diag([1.0, max(h, 1e-4), 1.0, 1.0])
            Tbar[1, 3] = _GAUGE_Y0 + h / 2
            st.transforms[f"{HUD}/gauge/{p}/bar"] = Tbar
            st.colors[f"{HUD}/gauge/{p}/bar"] = color
            st.visible[f"{HUD}/gauge/{p}/ghost"] = ghost_visible
            if w_ghost is not None:
                Tg = np.eye(4)
                Tg[1, 3] = _GAUGE_Y0 + _GAUGE_H * float(np.clip(w_ghost[a] / _GAUGE_FULL, 0, 1))
                Tg[2, 3] = 0.002
                st.transforms[f"{HUD}/gauge/{p}/ghost"] = Tg
        for other in PHASES:
            st.visible[f"{HUD}/phase/{other}"] = other == name
        joints = self.redundant_joints if redundant_joints is None else \
            tuple(int(j) for j in np.asarray(redundant_joints).reshape(2))
        names = self.robot.joint_names
        arms = []
        for a in range(2):
            j = joints[a]
            short = names[j][len(self.robot.arm_prefixes[a]):] if 0 <= j < len(names) else str(j)
            arms.append({"w": _num(w[a]), "color": list(manipulability_color(float(w[a]), self.threshold)),
                         "w_ghost": None if w_ghost is None else _num(w_ghost[a]),
                         "joint": short,
                         "ghost_angle_deg": None if q_ghost is None or not 0 <= j < len(names)
                         else _num(np.degrees(qg[j]))})
        force = internal_force if internal_force is None or np.isfinite(internal_force) else None
        st.status = {"t": None if t is None else _num(t), "phase": name,
                     "caption": self.caption(name),
                     "threshold": self.threshold,
                     "w_full": _GAUGE_FULL if self.robot.capabilities.generated_model
                     else max(2.5 * self.threshold, float(np.max(w)) * 1.2),
                     "ghost_shown": bool(ghost_visible), "arms": arms,
                     "force": None if force is None else {"value": float(force),
                                                          "setpoint": self.force_setpoint,
                                                          "band": self.force_band},
                     "dial": self.dial_status if ghost_visible else None}
        return st

    def caption(self, phase: object) -> str:
        """The phase's caption, naming this robot's redundant joint (``S3`` on the PA10,
        ``panda_joint3`` on a Panda; "the redundant joint" when the arms' differ)."""
        text = PHASE_CAPTIONS[phase_name(phase)]
        names = [self.robot.joint_names[j][len(self.robot.arm_prefixes[a]):]
                 for a, j in enumerate(self.redundant_joints)]
        return text.replace("S3", names[0] if names[0] == names[1] else "redundant joint")

    def _layer_state(self, st: FrameState, layer: str, q: np.ndarray) -> None:
        poses = self._carrier_poses(q)
        for c, T in zip(self._carriers, poses, strict=True):
            st.transforms[f"{ROOT}/{layer}/{c}"] = T

    # ------------------------------------------------------------------------------------------
    # public

    def update(self, t: float, phase: object, q_virtual: object, q_slave: object | None = None,
               q_ghost: object | None = None, object_pose: object | None = None,
               manipulability: object | None = None, *, internal_force: float | None = None,
               redundant_joints: object | None = None, force: bool = False) -> bool:
        """Show one instant. Arguments as in :meth:`frame_state`; ``t`` is the time [s];
        ``force`` sends the frame even if rate-limited (the last frame of a run).

        In live mode, updates closer than ``1 / max_rate`` to the previous one are dropped
        unless the phase changed. Only what changed is sent.

        Returns:
            True if the frame was sent (or recorded), False if rate-limited.
        """
        name = phase_name(phase)
        t = float(t)
        if (self._live and not force and self._last_live_t is not None and name == self._last_phase
                and 0.0 <= t - self._last_live_t < 1.0 / self.max_rate):
            return False
        st = self.frame_state(name, q_virtual, q_slave, q_ghost, object_pose, manipulability, t=t,
                              internal_force=internal_force, redundant_joints=redundant_joints)
        self.apply(st)
        self._last_live_t, self._last_phase = t, name
        return True

    def apply(self, st: FrameState) -> None:
        """Send a :class:`FrameState`, skipping what equals the last state sent (in live mode
        through the worker thread: this returns at once, see :meth:`flush`)."""
        if self._worker is None:
            self._apply_now(st)
            return
        with self._cond:
            if self._pending is None:
                self._pending = FrameState(dict(st.transforms), dict(st.visible),
                                           dict(st.colors), st.status)
            else:  # merge: the newest value of each node wins
                self._pending.transforms.update(st.transforms)
                self._pending.visible.update(st.visible)
                self._pending.colors.update(st.colors)
                if st.status is not None:
                    self._pending.status = st.status
            self._cond.notify_all()

    def flush(self, timeout: float = 10.0) -> bool:
        """Wait until every state given so far has been sent; False on timeout."""
        with self._cond:
            return self._cond.wait_for(lambda: self._pending is None and not self._busy,
                                       timeout)

    def _run(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._pending is not None or self._closing)
                if self._pending is None:
                    return
                st, self._pending, self._busy = self._pending, None, True
            try:
                self._apply_now(st)
            except Exception:  # keep serving; a broken server must not kill the caller
                _log.exception("qpctrl.viz: sending a frame failed")
            finally:
                with self._cond:
                    self._busy = False
                    self._cond.notify_all()

    def _apply_now(self, st: FrameState) -> None:
        sent, s = self._sent, self._sink
        for path, T in st.transforms.items():
            old = sent.transforms.get(path)
            if old is None or not np.array_equal(old, T):
                s.set_transform(path, T)
                sent.transforms[path] = T
        for path, vis in st.visible.items():
            if sent.visible.get(path) != vis:
                s.set_property(path, "visible", bool(vis))
                sent.visible[path] = vis
        for path, color in st.colors.items():
            if sent.colors.get(path) != color:
                s.set_property(path, "color", [*color, self._alpha.get(path, 1.0)])
                sent.colors[path] = color
        if st.status is not None and st.status != sent.status:
            from .page import STATUS_KEY, STATUS_PATH

            s.set_property(STATUS_PATH, STATUS_KEY, json.dumps(st.status))
            sent.status = st.status

    def show_slave(self, on: bool = True) -> None:
        """Show or hide the slave overlay (it also stays hidden while no q_slave is given)."""
        self._slave_on = bool(on)
        if not on:
            self.apply(FrameState(visible={f"{ROOT}/slave": False}))

    @property
    def slave_shown(self) -> bool:
        """Whether the slave overlay is switched on."""
        return self._slave_on

    @property
    def server(self):
        """The :class:`~qpctrl.viz.server.MeshcatServer` in live mode, else ``None``."""
        return self._server

    def close(self) -> None:
        """Send what is pending, disconnect and stop the server (idempotent)."""
        if self._worker is not None:
            with self._cond:
                self._closing = True
                self._cond.notify_all()
            self._worker.join(timeout=10.0)
            self._worker = None
        self._sink.close()
        if self._server is not None:
            self._server.close()

    def __enter__(self) -> Scene:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
