"""The self-motion dial: a stopped arm's self-motion map drawn as a ring around its redundant joint.

The ring sits around the redundant joint's axis (for S3, the upper arm), fixed in the frame the
joint turns in (its parent link's frame at the current configuration), so that a point of the ring
at angle theta is where the joint's zero mark would be if the joint were at theta: turning the
ghost's joint by d theta moves along the ring by d theta. Because the self-motion can pass a
turning point or cover more than one turn of the joint, the ring is a flat spiral: its radius
grows along the manifold, so two samples with the same joint value never overlap.

What is drawn (Meshcat paths under ``/qpctrl/dial/<prefix><joint>``, e.g. ``/qpctrl/dial/l_S3``):

* ``ring/<k>``: the reachable samples, a thick band, in runs of equal colour; the colour is
  :func:`dial_color` of w (dark red at w = 0, amber at the threshold, green from twice the
  threshold: every channel monotone in w).
* ``blocked/<k>``: the samples beyond the reach, a thin band: grey where a joint limit blocks,
  orange where a collision does, pale grey for the rest beyond a block.
* ``limits/lower``, ``limits/upper``: white radial bars at the joint's position limits.
* ``current``: a white sphere and radial line at the current value; ``target``: a magenta sphere
  (the ghost's colour) and line at :meth:`SelfMotionMap.best` for the goal, absent when None.
* A legend in the head-up display (``<HUD>/dial/<prefix><joint>``) naming the colours and saying
  the target, or that none exists and the nearest singular family.

Scene conventions as in :mod:`qpctrl.viz.scene`: one node per object, poses in world coordinates
under ``/qpctrl`` (which the scene shifts by ``-view_centre``), unlit materials for overlays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import meshcat.geometry as mg
import numpy as np
import pinocchio as pin

from .._validate import positive_float
from ..errors import InvalidInput
from ..robot import PREFIXES
from ..selfmotion import SelfMotionMap
from ._geometry import rgb_int, text_png, textured_plane
from .scene import GHOST_COLOR, HUD, ROOT, Scene

__all__ = ["Dial", "DialGeometry", "PreviewDial", "dial_color", "DIAL_LIMIT_COLOR", "DIAL_COLLISION_COLOR"]

DIAL_LIMIT_COLOR = (0.50, 0.50, 0.55)
DIAL_COLLISION_COLOR = (1.0, 0.45, 0.0)
DIAL_BEYOND_COLOR = (0.80, 0.80, 0.84)
_STOPS = ((0.0, (1.0, 0.10, 0.08)), (0.5, (1.0, 0.62, 0.10)), (0.75, (0.75, 0.85, 0.20)),
          (1.0, (0.15, 0.88, 0.35)))


def dial_color(w: float, threshold: float, levels: int = 16) -> tuple[float, float, float]:
    """Ring colour of manipulability ``w`` [m, rad]: dark red at 0, amber at ``threshold``,
    yellow-green at 1.5 x, green from 2 x ``threshold``; quantised to ``levels`` steps.

    Red never increases with w, green and blue never decrease (so the scale reads one way).
    """
    thr = positive_float(threshold, "threshold")
    t = min(max(float(w) / (2.0 * thr), 0.0), 1.0) if math.isfinite(w) else 0.0
    t = math.floor(t * levels + 1e-9) / levels
    for (t0, c0), (t1, c1) in zip(_STOPS[:-1], _STOPS[1:], strict=True):
        if t <= t1:
            u = (t - t0) / (t1 - t0)
            return tuple(float(a + u * (b - a)) for a, b in zip(c0, c1, strict=True))  # type: ignore
    return _STOPS[-1][1]


@dataclass
class DialGeometry:
    """What :meth:`Dial.show` drew, for tests and callers.

    Attributes:
        root: the dial's Meshcat path (``/qpctrl/dial/l_S3``).
        world_T_dial: (4, 4) the dial frame: z along the joint axis, x at joint value 0 [m].
        arcs: per ``ring/<k>``: (path, mean w of its samples, colour RGB).
        blocked: per ``blocked/<k>``: (path, kind: ``limit``/``collision``/``beyond``, colour).
        current: the current joint value [rad]; target: the target's value, or None.
        message: the legend's text.
    """

    root: str
    world_T_dial: np.ndarray
    arcs: list[tuple[str, float, tuple[float, float, float]]] = field(default_factory=list)
    blocked: list[tuple[str, str, tuple[float, float, float]]] = field(default_factory=list)
    current: float = 0.0
    target: float | None = None
    message: str = ""


def _runs(labels: list) -> list[tuple[int, int]]:
    out, start = [], 0
    for i in range(1, len(labels) + 1):
        if i == len(labels) or labels[i] != labels[start]:
            out.append((start, i - 1))
            start = i
    return out


def _band(points: np.ndarray, radial: np.ndarray, width: float, height: float) -> mg.Geometry:
    """A band of rectangular cross-section (width radial, height along z) along ``points`` (n, 3)."""
    n = len(points)
    z = np.array([0.0, 0.0, 1.0])
    corners = [(-0.5, -0.5), (0.5, -0.5), (0.5, 0.5), (-0.5, 0.5)]
    verts = np.concatenate([points + a * width * radial + b * height * z for a, b in corners])
    faces = []
    for k in range(n - 1):
        for c in range(4):
            c2 = (c + 1) % 4
            i0, i1, j0, j1 = c * n + k, c * n + k + 1, c2 * n + k, c2 * n + k + 1
            faces += [(i0, i1, j1), (i0, j1, j0)]
    for k in (0, n - 1):  # end caps
        faces += [(0 * n + k, 1 * n + k, 2 * n + k), (0 * n + k, 2 * n + k, 3 * n + k)]
    return mg.TriangularMeshGeometry(verts, np.array(faces))


def _flat(color: tuple[float, float, float], on_top: bool = False) -> mg.MeshBasicMaterial:
    """Unlit, double-sided; ``on_top`` draws it over everything (the markers)."""
    extra = {"depthTest": False, "depthWrite": False} if on_top else {}
    return mg.MeshBasicMaterial(color=rgb_int(color), side=2, **extra)


class Dial:
    """Draw :class:`~qpctrl.selfmotion.SelfMotionMap` objects as dials in a :class:`Scene`.

    Call from the thread that calls :meth:`Scene.update` (the dial sends its objects through the
    scene's connection after :meth:`Scene.flush`).

    Args:
        scene: the scene to draw in (live or recording).
        radius: inner radius of the spiral [m].
        spread: how much the radius grows from the first sample to the last [m].
        height: distance of the ring from the joint's origin along its axis [m] (for S3: up the
            upper arm from the shoulder centre).
    """

    def __init__(self, scene: Scene, radius: float = 0.17, spread: float = 0.08,
                 height: float = 0.16) -> None:
        if not isinstance(scene, Scene):
            raise InvalidInput(f"scene must be a qpctrl.viz.Scene, got {type(scene).__name__}")
        self.scene = scene
        self.radius = positive_float(radius, "radius")
        self.spread = positive_float(spread, "spread")
        self.height = float(height)
        self._model = pin.buildModelFromUrdf(str(scene.robot.path))
        self._data = self._model.createData()
        self._q_index = np.array([self._model.idx_qs[self._model.getJointId(n)]
                                  for n in scene.robot.joint_names])
        self._shown: dict[str, list[str]] = {}

    def frame(self, q: np.ndarray, arm: int, joint: str) -> np.ndarray:
        """world_T_dial (4, 4): the redundant joint's frame at joint value 0 (z = its axis)."""
        model, data = self._model, self._data
        qpin = np.zeros(model.nq)
        qpin[self._q_index] = q
        pin.forwardKinematics(model, data, qpin)
        jid = model.getJointId(PREFIXES[arm] + joint)
        T = (data.oMi[model.parents[jid]] * model.jointPlacements[jid]).homogeneous
        return T

    def show(self, smap: SelfMotionMap, threshold: float, w_goal: float | None = None,
             message: str | None = None) -> DialGeometry:
        """Draw (or redraw) the dial of ``smap``; the target is ``smap.best(w_goal)``.

        Args:
            smap: the map (its ``q_full`` gives the frame the ring is fixed in).
            threshold: the HOLD threshold on w [m, rad] (the colour scale's amber).
            w_goal: the target's required w (default ``threshold``).
            message: the legend's last line (default: the target, or why there is none).
        """
        from ..selfmotion import suggest_target

        thr = positive_float(threshold, "threshold")
        goal = thr if w_goal is None else positive_float(w_goal, "w_goal")
        key = PREFIXES[smap.arm] + smap.joint
        root = f"{ROOT}/dial/{key}"
        sink = self.scene._sink
        self.scene.flush()
        for path in self._shown.pop(key, []):  # remove the previous dial's objects
            sink.set_property(path, "visible", False)
        T = self.frame(smap.q_full, smap.arm, smap.joint)
        geo = DialGeometry(root, T, current=float(smap.angle[smap.index]))
        sink.set_transform(root, T)
        sink.set_property(root, "visible", True)
        n = len(smap)
        frac = (smap.s - smap.s[0]) / max(float(smap.s[-1] - smap.s[0]), 1e-12)
        r = self.radius + self.spread * frac
        radial = np.stack([np.cos(smap.angle), np.sin(smap.angle), np.zeros(n)], axis=1)
        pts = r[:, None] * radial + np.array([0.0, 0.0, self.height])
        shown: list[str] = []
        # reachable: thick, coloured by w, in runs of one colour (plus the next sample, to join)
        colors = [dial_color(float(w), thr) if ok else None
                  for w, ok in zip(smap.w, smap.reachable, strict=True)]
        k = 0
        for a, b in _runs(colors):
            color = colors[a]
            if color is None:
                continue
            hi = b + 1 if b + 1 < n and colors[b + 1] is not None else b  # join the next run
            lo = a if hi > a else max(a - 1, 0)  # a band needs two samples
            hi = max(hi, min(lo + 1, n - 1))
            path = f"{root}/ring/{k}"
            sink.set_object(path, mg.Mesh(_band(pts[lo: hi + 1], radial[lo: hi + 1], 0.022, 0.014),
                                          _flat(color)))
            geo.arcs.append((path, float(np.mean(smap.w[a: b + 1])), color))
            shown.append(path)
            k += 1
        # beyond the reach: thin; grey at limits, orange at collisions, pale for the rest
        kind: list[str | None] = []
        for i in range(n):
            if smap.reachable[i]:
                kind.append(None)
            elif smap.blocked_by_limits[i]:
                kind.append("limit")
            elif smap.blocked_by_collision[i]:
                kind.append("collision")
            else:
                kind.append("beyond")
        palette = {"limit": DIAL_LIMIT_COLOR, "collision": DIAL_COLLISION_COLOR,
                   "beyond": DIAL_BEYOND_COLOR}
        k = 0
        for a, b in _runs(kind):
            what = kind[a]
            if what is None:
                continue
            lo, hi = max(a - 1, 0), min(b + 1, n - 1)
            path = f"{root}/blocked/{k}"
            sink.set_object(path, mg.Mesh(_band(pts[lo: hi + 1], radial[lo: hi + 1], 0.008, 0.006),
                                          _flat(palette[what])))
            geo.blocked.append((path, what, palette[what]))
            shown.append(path)
            k += 1
        # the joint's own limits: white radial bars across the spiral
        r_in, r_out = self.radius - 0.02, self.radius + self.spread + 0.02
        for name, value in zip(("lower", "upper"), smap.joint_limits, strict=True):
            path = f"{root}/limits/{name}"
            sink.set_object(path, mg.Mesh(mg.Box([r_out - r_in, 0.006, 0.02]),
                                          _flat((1.0, 1.0, 1.0))))
            sink.set_transform(path, _radial_pose(value, 0.5 * (r_in + r_out), self.height))
            shown.append(path)
        # current value and target
        best = smap.best(goal)
        markers = [("current", smap.index, (1.0, 1.0, 1.0))]
        if best is not None:
            markers.append(("target", best, GHOST_COLOR))
            geo.target = float(smap.angle[best])
        else:
            for sub in ("", "/sphere", "/line"):
                sink.set_property(f"{root}/target{sub}", "visible", False)
        for name, i, color in markers:
            path = f"{root}/{name}"
            sink.set_object(f"{path}/sphere", mg.Mesh(mg.Sphere(0.02), _flat(color, on_top=True)))
            Ts = np.eye(4)
            Ts[:3, 3] = pts[i]
            sink.set_transform(f"{path}/sphere", Ts)
            sink.set_object(f"{path}/line", mg.Mesh(mg.Box([float(r[i]), 0.006, 0.006]),
                                                    _flat(color, on_top=True)))
            sink.set_transform(f"{path}/line", _radial_pose(float(smap.angle[i]), 0.5 * float(r[i]),
                                                            self.height))
            sink.set_property(path, "visible", True)
            shown += [f"{path}/sphere", f"{path}/line"]
        # legend in the HUD
        if message is None:
            _, message = suggest_target(smap, goal)
            if best is not None:
                message = (f"target {smap.joint} {math.degrees(smap.angle[best]):+.0f} deg "
                           f"(now {math.degrees(smap.angle[smap.index]):+.0f}): w {smap.w[best]:.3f}")
            else:
                top = float(smap.w[smap.reachable].max())
                message = f"no target: best reachable w {top:.3f} < {goal:g}" + (
                    f"; nearest family {smap.family.name}" if smap.family is not None else "")
        geo.message = message
        png = text_png([(f"arm {smap.arm + 1} {smap.joint} dial: w along the self-motion", 44),
                        ("ring: red, amber at the threshold, green", 32),
                        ("grey: joint limit   orange: collision", 32),
                        ("white: current   magenta: target", 32), (message, 32)],
                       (0.1, 0.1, 0.12, 0.78), size=(1024, 300))
        legend = f"{HUD}/dial/{key}"
        sink.set_object(legend, textured_plane(png, 0.60, 0.176, depthTest=False, depthWrite=False))
        Tl = np.eye(4)
        Tl[:3, 3] = [0.66, -0.64 + 0.2 * smap.arm, -1.0]  # bottom right, arm 2 above arm 1
        sink.set_transform(legend, Tl)
        sink.set_property(legend, "visible", True)
        shown.append(legend)
        self._shown[key] = shown
        return geo

    def hide(self, arm: int | None = None, joint: str | None = None) -> None:
        """Hide the dial of one arm and joint, or every dial shown."""
        names = self.scene.robot.short_joint_names(0 if arm is None else arm)
        if joint is not None and joint not in names:
            raise InvalidInput(f"unknown joint {joint!r}; accepted values: {', '.join(names)}")
        sink = self.scene._sink
        self.scene.flush()
        for key in list(self._shown):
            if (arm is None or key.startswith(PREFIXES[arm])) and (joint is None or
                                                                   key.endswith(joint)):
                sink.set_property(f"{ROOT}/dial/{key}", "visible", False)
                sink.set_property(f"{HUD}/dial/{key}", "visible", False)


def _radial_pose(angle: float, r: float, z: float) -> np.ndarray:
    """Pose of an x-aligned box centred at radius r, angle ``angle``, height z in the dial frame."""
    c, s = math.cos(angle), math.sin(angle)
    T = np.eye(4)
    T[:3, :3] = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    T[:3, 3] = [r * c, r * s, z]
    return T


def dial_record(smap: SelfMotionMap, threshold: float, w_goal: float, samples: int = 160) -> dict:
    """The map as the numbers panel draws it (a flat 2-D dial that no camera angle can hide):
    per sample its joint angle [deg], its place along the self-motion (0..1, the spiral's radius)
    and its colour (:func:`dial_color` where reachable, grey beyond), the current value and the
    target ``best(w_goal)``."""
    n = len(smap)
    idx = np.unique(np.linspace(0, n - 1, min(n, samples)).round().astype(int))
    frac = (smap.s - smap.s[0]) / max(float(smap.s[-1] - smap.s[0]), 1e-12)

    def hexc(c: tuple[float, ...]) -> str:
        return "#" + "".join(f"{int(round(255 * v)):02x}" for v in c[:3])

    pts = [[round(float(np.degrees(smap.angle[i])), 2), round(float(frac[i]), 4),
            hexc(dial_color(float(smap.w[i]), threshold)) if smap.reachable[i] else "#808088"]
           for i in idx]
    best = smap.best(w_goal)
    return {"arm": int(smap.arm) + 1, "joint": smap.joint, "samples": pts,
            "current": float(np.degrees(smap.angle[smap.index])), "current_frac": float(frac[smap.index]),
            "target": None if best is None else float(np.degrees(smap.angle[best])),
            "target_frac": None if best is None else float(frac[best]),
            "w_target": None if best is None else float(smap.w[best]), "w_goal": float(w_goal)}


class PreviewDial:
    """The dial of the stopped arm, shown while the master is in PREVIEW (the live viewer's).

    Call :meth:`update` once per master tick with the station (or session): in PREVIEW it shows
    the map of the arm with the lowest w at the ghost, redrawn every ``period`` seconds so that
    its current marker follows the ghost; in any other phase it hides the dial.

    Args:
        scene: the live (or recording) scene.
        threshold: the HOLD threshold on w [m, rad]; the target is at ``threshold + margin``.
        margin: as the master's "suggest" uses [m, rad].
        period: how often the map is traced again while the ghost moves [s].
    """

    def __init__(self, scene: Scene, threshold: float, margin: float = 0.02,
                 period: float = 0.5) -> None:
        self.dial = Dial(scene)
        self.threshold = positive_float(threshold, "threshold")
        self.goal = self.threshold + positive_float(margin, "margin")
        self.period = positive_float(period, "period")
        self.shown_at: float | None = None  # master time of the last redraw, None: hidden
        self.geometry: DialGeometry | None = None

    def update(self, station) -> DialGeometry | None:  # noqa: ANN001 - a master station or session
        """Show, redraw or hide the dial for this tick; the geometry drawn, if any."""
        from ..selfmotion import self_motion_map

        station = getattr(station, "master_station", station)  # a session holds its station
        phase = getattr(station.phase, "name", str(station.phase))
        q = station.q_ghost
        if phase != "PREVIEW" or q is None:
            if self.shown_at is not None:
                self.dial.hide()
                self.shown_at, self.geometry = None, None
                self.dial.scene.dial_status = None
            return None
        t = float(station.t)
        if self.shown_at is not None and t - self.shown_at < self.period:
            return self.geometry
        robot = self.dial.scene.robot
        arm = int(np.argmin(robot.manipulability(q)))
        joint = robot.short_joint_names(arm)[station.ctrl_ghost.joint_index[arm]]
        try:
            smap = self_motion_map(robot, q, arm, joint=joint)
        except Exception:  # noqa: BLE001 - a map that cannot be traced leaves the dial as it was
            return self.geometry
        self.geometry = self.dial.show(smap, self.threshold, w_goal=self.goal)
        self.dial.scene.dial_status = dial_record(smap, self.threshold, self.goal)
        self.shown_at = t
        return self.geometry
