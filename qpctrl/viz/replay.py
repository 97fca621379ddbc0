"""Self-contained HTML replays of a run: a Meshcat animation saved as one static page.

The page embeds meshcat's viewer JavaScript (shipped with meshcat-python, so it works offline)
and every scene command as a base64 ``data:`` URL: it opens in any browser with no server and no
network. The animation is written directly in three.js's keyframe-track form with float32
``times`` / ``values`` arrays (meshcat's msgpack ``Float32Array`` extension), which is about half
the size of ``meshcat.animation``'s per-key lists; constant stretches are stored as two keys.

Typical use after a run, from logged arrays::

    write_replay("out/run/replay.html", robot, log["t"], log["phase"], log["q_virtual"],
                 q_slave=log["q_slave"])
"""

from __future__ import annotations

import base64
import html
import json
import logging
import os
from pathlib import Path

import numpy as np
import umsgpack

from .._validate import as_finite_array, positive_float
from ..errors import InvalidInput
from ..robot import DualArm
from .scene import FrameState, Scene, phase_name

__all__ = ["Recorder", "write_replay", "static_html", "DEFAULT_FPS", "DEFAULT_MAX_BYTES"]

_log = logging.getLogger("qpctrl")

DEFAULT_FPS = 25.0
DEFAULT_MAX_BYTES = 25_000_000
_LINEAR, _DISCRETE = 2301, 2300  # three.js InterpolateLinear / InterpolateDiscrete


def _viewer_js() -> str:
    import meshcat

    path = Path(meshcat.__file__).parent / "viewer" / "dist" / "main.min.js"
    return path.read_text(encoding="utf-8")


def static_html(commands: list[dict], title: str = "qpctrl replay",
                statuses: list[dict] | None = None) -> str:
    """One self-contained HTML page that replays lowered Meshcat commands (like meshcat's
    ``Visualizer.static_html()``, without a server).

    ``statuses``: the numbers panel's record of every animation frame (each with its ``t``
    [s], in order); the page then shows the panel at the animation's time, and a time slider
    and a play/pause button under the scene.
    """
    from .page import PANEL_CSS, PANEL_HTML, panel_js

    js = _viewer_js().replace("</script", "<\\/script")
    # Everything is inline (base64 strings decoded in place): nothing is fetched, not even a
    # data: URL, and the commands are applied in order, the animation last.
    calls = "".join('viewer.handle_command_bytearray(_b64("{}"));\n'.format(
        base64.b64encode(umsgpack.packb(c)).decode("ascii")) for c in commands)
    calls = ("function _b64(s) { const b = atob(s), a = new Uint8Array(b.length);\n"
             "  for (let i = 0; i < b.length; i++) a[i] = b.charCodeAt(i);\n  return a; }\n"
             + calls + "window.qpctrl_ready = true;\n")
    panel, controls, timeline = "", "", ""
    if statuses:
        panel = PANEL_HTML
        controls = ('<div id="qpctrl-controls"><button id="qpctrl-play">pause</button>'
                    '<input type="range" id="qpctrl-slider" step="0.01">'
                    '<span id="qpctrl-slider-t" style="font-family: monospace"></span></div>')
        series = json.dumps(statuses, separators=(",", ":")).replace("</", "<\\/")
        timeline = _TIMELINE_JS.replace("__STATUSES__", series)
    return f"""<!DOCTYPE html>
<html>
<head><meta charset="utf-8"><title>{html.escape(title)}</title>
<style>{PANEL_CSS}</style></head>
<body>
<div id="meshcat-pane"></div>
{panel}{controls}
<script>{js}</script>
<script>{panel_js()}</script>
<script>
var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
qpctrl_hook(viewer);
{calls}{timeline}</script>
</body>
</html>
"""


# The replay's clock: the panel shows the status of the frame at the animation's time; the slider
# seeks (and pauses), the button plays and pauses.
_TIMELINE_JS = """
(function () {
  const S = __STATUSES__;
  const t0 = S[0].t, t1 = S[S.length - 1].t;
  const slider = document.getElementById("qpctrl-slider");
  const label = document.getElementById("qpctrl-slider-t");
  const button = document.getElementById("qpctrl-play");
  slider.min = t0; slider.max = t1; slider.value = t0;
  function at(t) {  // the last frame at or before t
    let lo = 0, hi = S.length - 1;
    while (lo < hi) { const mid = (lo + hi + 1) >> 1; if (S[mid].t <= t + 1e-9) lo = mid; else hi = mid - 1; }
    return S[lo];
  }
  function show(t) {
    qpctrl_show(at(t));
    slider.value = t;
    label.textContent = t.toFixed(2) + " / " + t1.toFixed(2) + " s";
  }
  window.qpctrl_seek = function (t) {
    viewer.animator.pause(); button.textContent = "play";
    viewer.animator.seek(t - t0); show(t);
  };
  slider.addEventListener("input", () => window.qpctrl_seek(parseFloat(slider.value)));
  button.addEventListener("click", () => {
    if (viewer.animator.playing) { viewer.animator.pause(); button.textContent = "play"; }
    else { viewer.animator.play(); button.textContent = "pause"; }
  });
  function tick() {
    if (viewer.animator.playing) show(t0 + viewer.animator.time);
    requestAnimationFrame(tick);
  }
  show(t0);
  requestAnimationFrame(tick);
})();
"""


def _f32(values: np.ndarray) -> umsgpack.Ext:
    return umsgpack.Ext(0x17, np.ascontiguousarray(values, dtype=np.float32).tobytes())


def _quats(mats: np.ndarray) -> np.ndarray:
    """three.js (x, y, z, w) quaternions of a stack of poses (k, 4, 4) (scale removed)."""
    norms = np.linalg.norm(mats[:, :3, :3], axis=1, keepdims=True)
    # a pose not known at a tick (NaN, or a zero matrix) gives a NaN quaternion, without a warning
    R = np.divide(mats[:, :3, :3], norms, out=np.full_like(mats[:, :3, :3], np.nan), where=norms > 0)
    # Shepperd's method, branch chosen per row by the largest of trace and diagonal (robust at
    # 180-degree rotations).
    d0, d1, d2 = R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]
    tr = d0 + d1 + d2
    case = np.argmax(np.stack([tr, d0, d1, d2], axis=1), axis=1)
    q = np.empty((len(R), 4))
    sw = np.sqrt(np.maximum(1.0 + tr, 1e-300)) * 2  # 4 w
    sx = np.sqrt(np.maximum(1.0 + d0 - d1 - d2, 1e-300)) * 2  # 4 x
    sy = np.sqrt(np.maximum(1.0 - d0 + d1 - d2, 1e-300)) * 2  # 4 y
    sz = np.sqrt(np.maximum(1.0 - d0 - d1 + d2, 1e-300)) * 2  # 4 z
    r21, r12, r02, r20, r10, r01 = (R[:, 2, 1], R[:, 1, 2], R[:, 0, 2], R[:, 2, 0], R[:, 1, 0],
                                    R[:, 0, 1])
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        branches = [
            np.stack([(r21 - r12) / sw, (r02 - r20) / sw, (r10 - r01) / sw, sw / 4], axis=1),
            np.stack([sx / 4, (r01 + r10) / sx, (r02 + r20) / sx, (r21 - r12) / sx], axis=1),
            np.stack([(r01 + r10) / sy, sy / 4, (r12 + r21) / sy, (r02 - r20) / sy], axis=1),
            np.stack([(r02 + r20) / sz, (r12 + r21) / sz, sz / 4, (r10 - r01) / sz], axis=1),
        ]
    for k, b in enumerate(branches):  # (each branch divides by zero only where it is not used)
        q[case == k] = b[case == k]
    # Keep the sign continuous so that interpolation takes the short way.
    flips = np.r_[False, np.einsum("ij,ij->i", q[1:], q[:-1]) < 0]
    return q * np.where(np.cumsum(flips) % 2 == 1, -1.0, 1.0)[:, None]


def _keep_mask(values: np.ndarray, tol: float) -> np.ndarray:
    """Keys to keep: the ends, and every key that differs from a neighbour by more than tol."""
    n = len(values)
    keep = np.ones(n, dtype=bool)
    if n > 2:
        d = np.abs(np.diff(values.reshape(n, -1), axis=0)).max(axis=1) > tol
        keep[1:-1] = d[:-1] | d[1:]
    return keep


class Recorder:
    """Accumulates frames of a :class:`Scene` and writes them as ``replay.html``.

    Frames are subsampled to ``fps`` on the way in (a change of phase is always kept); on
    :meth:`write`, if the estimated file is larger than ``max_bytes``, the frame rate is lowered
    further until it fits.

    Args:
        robot: the dual arm.
        fps: frames per second of the replay.
        max_bytes: upper bound of the HTML file size [bytes] (the viewer alone is about 1.2 MB).
        scene_kwargs: passed to :class:`Scene` (``threshold``, ``grasp``, ``view_centre``, ...).
    """

    def __init__(self, robot: DualArm, fps: float = DEFAULT_FPS,
                 max_bytes: int = DEFAULT_MAX_BYTES, **scene_kwargs: object) -> None:
        self.fps = positive_float(fps, "fps")
        self.max_bytes = int(positive_float(max_bytes, "max_bytes"))
        self.scene = Scene(robot, live=False, **scene_kwargs)  # type: ignore[arg-type]
        self._times: list[float] = []
        self._phases: list[str] = []
        self._tracks: dict[tuple[str, str], dict[int, object]] = {}
        self._statuses: list[dict | None] = []

    def __len__(self) -> int:
        return len(self._times)

    @property
    def duration(self) -> float:
        """Time span of the recorded frames [s]."""
        return self._times[-1] - self._times[0] if self._times else 0.0

    def add(self, t: float, phase: object, q_virtual: object, q_slave: object | None = None,
            q_ghost: object | None = None, object_pose: object | None = None,
            manipulability: object | None = None, *, internal_force: float | None = None,
            redundant_joints: object | None = None) -> bool:
        """Record one instant (arguments as :meth:`Scene.frame_state`); True if kept."""
        t = float(t)
        name = phase_name(phase)
        if self._times:
            if t < self._times[-1]:
                raise InvalidInput(f"t must not decrease: {t} after {self._times[-1]}")
            if name == self._phases[-1] and t - self._times[-1] < 1.0 / self.fps - 1e-9:
                return False
        st = self.scene.frame_state(name, q_virtual, q_slave, q_ghost, object_pose,
                                    manipulability, t=t, internal_force=internal_force,
                                    redundant_joints=redundant_joints)
        self._append(t, name, st)
        return True

    def _append(self, t: float, name: str, st: FrameState) -> None:
        i = len(self._times)
        self._times.append(t)
        self._phases.append(name)
        self._statuses.append(st.status)
        for path, T in st.transforms.items():
            self._tracks.setdefault((path, "transform"), {})[i] = T
        for path, vis in st.visible.items():
            self._tracks.setdefault((path, "visible"), {})[i] = bool(vis)
        for path, color in st.colors.items():
            self._tracks.setdefault((path, "color"), {})[i] = color
        if i == 0:
            self.scene.apply(st)  # the page's state before the animation starts

    # ------------------------------------------------------------------------------------------

    def _dense(self, samples: dict[int, object], n: int) -> list[object]:
        """Forward-fill (and back-fill before the first sample) to n frames."""
        if len(samples) == n:  # sampled in every frame (the usual case)
            return [samples[i] for i in range(n)]
        first = min(samples)
        out, last = [], samples[first]
        for i in range(n):
            last = samples.get(i, last)
            out.append(last)
        return out

    def _animation(self, frames: np.ndarray) -> tuple[dict, int]:
        n = len(self._times)
        times = np.asarray(self._times)[frames] - self._times[0]
        clips: dict[str, list[dict]] = {}
        size = 0
        for (path, kind), samples in self._tracks.items():
            dense = self._dense(samples, n)
            series = [dense[i] for i in frames]
            if kind == "transform":
                mats = np.stack([np.asarray(m) for m in series])
                pos = mats[:, :3, 3]
                quat = _quats(mats)
                scale = np.linalg.norm(mats[:, :3, :3], axis=1)
                parts = [("position", "vector3", pos, _LINEAR),
                         ("quaternion", "quaternion", quat, _LINEAR)]
                if np.abs(scale - 1.0).max() > 1e-9:
                    parts.append(("scale", "vector3", scale, _LINEAR))
                target = path
            elif kind == "visible":
                parts = [("visible", "boolean", np.array(series, dtype=float), _DISCRETE)]
                target = path
            else:
                parts = [("material.color", "color", np.array(series, dtype=float), _DISCRETE)]
                target = path + "/<object>"
            for prop, jstype, values, interp in parts:
                keep = _keep_mask(values, 1e-6 if interp == _LINEAR else 0.0)
                v, tt = values[keep], times[keep]
                track = {"name": "." + prop, "type": jstype, "times": _f32(tt),
                         "interpolation": interp}
                if jstype == "boolean":
                    track["values"] = [bool(x) for x in v]
                else:
                    track["values"] = _f32(v.reshape(len(v), -1))
                size += int(len(tt) * (4 + 4 * v.reshape(len(v), -1).shape[1]))
                clips.setdefault(target, []).append(track)
        animations = [{"path": path, "clip": {"fps": 1, "name": "default", "tracks": tracks}}
                      for path, tracks in clips.items()]
        command = {"type": "set_animation", "animations": animations,
                   "options": {"play": True, "repetitions": 1}, "path": ""}
        return command, size

    def html(self, title: str = "qpctrl replay") -> str:
        """The replay page as a string (see :meth:`write`)."""
        if not self._times:
            raise InvalidInput("the recorder holds no frames: call add() first")
        base = self.scene._sink.commands()  # type: ignore[attr-defined]
        base_size = len(static_html(base, title).encode("utf-8"))
        phases = np.array(self._phases)
        change = np.r_[True, phases[1:] != phases[:-1]]
        change[-1] = True
        step = 1
        while True:
            frames = np.flatnonzero(change | (np.arange(len(phases)) % step == 0))
            command, size = self._animation(frames)
            estimate = base_size + size * 4 // 3 + 4096
            if estimate <= self.max_bytes or len(frames) <= int(change.sum()) + 1:
                break
            step = max(step + 1, int(step * estimate / self.max_bytes) + 1)
        if step > 1:
            _log.info("replay: %d of %d frames kept (every %d-th) to stay under %d bytes",
                      len(frames), len(phases), step, self.max_bytes)
        statuses = [x for x in (self._statuses[i] for i in frames) if x is not None]
        return static_html(base + [command], title,
                           statuses=statuses if len(statuses) == len(frames) else None)

    def write(self, path: str | os.PathLike, title: str = "qpctrl replay") -> Path:
        """Write the replay page to ``path`` (parent folders are created), atomically: a temporary
        file beside it, renamed over it, so a failed write leaves no half page; returns the path."""
        out = Path(path)
        out.parent.mkdir(parents=True, exist_ok=True)
        text = self.html(title)
        tmp = out.with_name(f".{out.name}.{os.getpid()}.partial")
        try:
            tmp.write_text(text, encoding="utf-8")
            os.replace(tmp, out)
        finally:
            tmp.unlink(missing_ok=True)
        return out


def write_replay(path: str | os.PathLike, robot: DualArm, t: object, phase: object,
                 q_virtual: object, q_slave: object | None = None, q_ghost: object | None = None,
                 object_pose: object | None = None, manipulability: object | None = None, *,
                 internal_force: object | None = None, redundant_joints: object | None = None,
                 fps: float = DEFAULT_FPS, max_bytes: int = DEFAULT_MAX_BYTES,
                 title: str = "qpctrl replay", **scene_kwargs: object) -> Path:
    """Write ``replay.html`` from logged arrays of a run.

    Args:
        path: the HTML file to write.
        robot: the dual arm.
        t: (N,) time [s], non-decreasing.
        phase: (N,) phase names (strings or enum members), one of :data:`PHASES` each.
        q_virtual: (N, 2n) virtual arms [rad].
        q_slave: (N, 2n) slave arms [rad], or None.
        q_ghost: (N, 2n) ghost [rad], or None; rows outside the ghost phases are ignored, and
            rows with NaN hide the ghost.
        object_pose: (N, 4, 4) world_T_object, or None (carried by virtual arm 1's stick).
        manipulability: (N, 2) w shown by the colours [m, rad], or None (the virtual arms').
        internal_force: (N,) the measured internal force along x_a [N] for the numbers panel
            (NaN rows show none), or None.
        redundant_joints: (N, 2) each arm's redundant joint as an index into q (the log's
            ``redundant_joints``), or None (the scene's default).
        fps: replay frame rate; max_bytes: file size bound (the frame rate drops to fit).
        scene_kwargs: passed to :class:`Scene`.

    Returns:
        The path written.
    """
    tt = np.asarray(t, dtype=float).reshape(-1)
    n = len(tt)
    if n == 0:
        raise InvalidInput("t must hold at least one sample")
    phases: list = [phase] * n if isinstance(phase, str) else list(phase)  # type: ignore[call-overload]
    if len(phases) != n:
        raise InvalidInput(f"phase must have length {n} (like t), got {len(phases)}")
    nq = robot.nq
    qv = as_finite_array(q_virtual, (n, nq), "q_virtual")
    qs = None if q_slave is None else as_finite_array(q_slave, (n, nq), "q_slave")
    qg = None
    if q_ghost is not None:
        qg = np.asarray(q_ghost, dtype=float)
        if qg.shape != (n, nq):
            raise InvalidInput(f"q_ghost must have shape {(n, nq)}, got {qg.shape}")
    To = None if object_pose is None else as_finite_array(object_pose, (n, 4, 4), "object_pose")
    w = None if manipulability is None else as_finite_array(manipulability, (n, 2),
                                                            "manipulability")
    fx = None
    if internal_force is not None:
        fx = np.asarray(internal_force, dtype=float)
        fx = fx[:, 0] if fx.ndim == 2 else fx
        if fx.shape != (n,):
            raise InvalidInput(f"internal_force must have shape ({n},) or ({n}, 6), got {fx.shape}")
    rj = None
    if redundant_joints is not None:
        rj = np.asarray(redundant_joints, dtype=int)
        if rj.shape != (n, 2):
            raise InvalidInput(f"redundant_joints must have shape ({n}, 2), got {rj.shape}")
    rec = Recorder(robot, fps=fps, max_bytes=max_bytes, **scene_kwargs)
    for i in range(n):
        g = None
        if qg is not None and np.all(np.isfinite(qg[i])):
            g = qg[i]
        rec.add(tt[i], phases[i], qv[i], None if qs is None else qs[i], g,
                None if To is None else To[i], None if w is None else w[i],
                internal_force=None if fx is None or not np.isfinite(fx[i]) else float(fx[i]),
                redundant_joints=None if rj is None else rj[i])
    return rec.write(path, title)

