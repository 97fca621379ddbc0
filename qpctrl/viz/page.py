"""The numbers panel of the viewer pages: the live page served at ``/static/`` and ``replay.html``.

Both pages are meshcat's viewer with an HTML panel in the top-left corner: the time, the phase,
each arm's w as a bar against the threshold (and the ghost's w as a magenta tick while it is
shown), the internal force against its band, and during PREVIEW the ghost's redundant-joint angle
and w. The numbers come from a status record (:func:`qpctrl.viz.scene.Scene.frame_state` fills
``FrameState.status``) that travels as a Meshcat ``set_property`` on the path
:data:`STATUS_PATH`; the pages take it out of the command stream before meshcat sees it. The
replay embeds the status of every frame and adds a time slider and a play/pause button.

The live page first loads the server's current scene with one synchronous request
(``/qpctrl/scene``) before its ``load`` event, so a plain ``chromium --headless --screenshot`` of
the URL shows the scene, and sets ``window.qpctrl_ready`` once it has drawn it.
"""

from __future__ import annotations

import html
import json

__all__ = ["STATUS_PATH", "STATUS_KEY", "live_page", "PANEL_CSS", "PANEL_JS"]

STATUS_PATH = "/qpctrl_status"
STATUS_KEY = "qpctrl_status"

PANEL_CSS = """
body { margin: 0; }
#meshcat-pane { width: 100vw; height: 100vh; overflow: hidden; }
#qpctrl-panel { position: absolute; left: 10px; top: 10px; z-index: 10; min-width: 330px;
  font: 14px/1.35 "DejaVu Sans", Arial, sans-serif; color: #eef; background: rgba(12,14,20,0.78);
  border-radius: 6px; padding: 8px 10px; pointer-events: none; }
#qpctrl-panel .row { display: flex; align-items: center; gap: 6px; margin: 2px 0; }
#qpctrl-panel .k { width: 112px; color: #aab; }
#qpctrl-panel .v { font-family: "DejaVu Sans Mono", monospace; white-space: pre; }
#qpctrl-phase { font-weight: bold; padding: 1px 8px; border-radius: 4px; }
#qpctrl-panel .bar { position: relative; width: 120px; height: 12px; background: #2a2d36;
  border-radius: 2px; overflow: visible; }
#qpctrl-panel .fill { position: absolute; left: 0; top: 0; bottom: 0; }
#qpctrl-panel .mark { position: absolute; top: -3px; bottom: -3px; width: 2px; }
#qpctrl-panel .band { position: absolute; top: 0; bottom: 0; background: rgba(90,200,120,0.35); }
#qpctrl-ghost { color: #ff6ad9; }
#qpctrl-controls { position: absolute; left: 10px; right: 10px; bottom: 10px; z-index: 10;
  display: flex; gap: 8px; align-items: center; font: 14px "DejaVu Sans", Arial, sans-serif;
  color: #eef; background: rgba(12,14,20,0.78); border-radius: 6px; padding: 6px 10px; }
#qpctrl-slider { flex: 1; }
"""

# Renders one status record into the panel; a replay calls it for the frame at the slider's time.
PANEL_JS = """
var QPCTRL_COLORS = %(colors)s;
function qpctrl_fmt(x, d) { return (x === null || x === undefined || !isFinite(x)) ? "  -  " : x.toFixed(d); }
function qpctrl_show(s) {
  window.qpctrl_status = s;
  window.qpctrl_ready = true;
  const $ = (id) => document.getElementById(id);
  $("qpctrl-t").textContent = (s.t === null ? "" : "t = " + qpctrl_fmt(s.t, 2) + " s");
  const ph = $("qpctrl-phase");
  ph.textContent = s.phase;
  const c = QPCTRL_COLORS[s.phase] || [0.3, 0.3, 0.3];
  ph.style.background = "rgb(" + c.map((v) => Math.round(255 * v)).join(",") + ")";
  $("qpctrl-caption").textContent = s.caption || "";
  $("qpctrl-thr").textContent = "threshold " + s.threshold.toPrecision(3);
  const full = s.w_full;
  for (let a = 0; a < 2; a++) {
    const arm = s.arms[a];
    const low = !(arm.w >= s.threshold);
    $("qpctrl-w" + a).textContent = qpctrl_fmt(arm.w, 4) + (low ? " < thr" : "      ");
    const fill = $("qpctrl-wfill" + a);
    fill.style.width = Math.max(0, Math.min(1, arm.w / full)) * 100 + "%%";
    fill.style.background = "rgb(" + arm.color.map((v) => Math.round(255 * v)).join(",") + ")";
    $("qpctrl-wthr" + a).style.left = Math.min(1, s.threshold / full) * 100 + "%%";
    const g = $("qpctrl-wghost" + a);
    g.style.display = (s.ghost_shown && arm.w_ghost !== null) ? "block" : "none";
    if (arm.w_ghost !== null) g.style.left = Math.max(0, Math.min(1, arm.w_ghost / full)) * 100 + "%%";
  }
  const f = s.force;
  const frow = $("qpctrl-force-row");
  if (f && f.value !== null) {
    frow.style.display = "flex";
    const out = Math.abs(f.value - f.setpoint) > f.band;
    $("qpctrl-force").textContent = qpctrl_fmt(f.value, 2) + " N (" + qpctrl_fmt(f.setpoint, 0) +
        " +/- " + qpctrl_fmt(f.band, 0) + ")" + (out ? " OUT" : "");
    const lo = f.setpoint - 2 * f.band, span = 4 * f.band;
    const pos = (x) => Math.max(0, Math.min(1, (x - lo) / span)) * 100;
    $("qpctrl-fband").style.left = pos(f.setpoint - f.band) + "%%";
    $("qpctrl-fband").style.width = (pos(f.setpoint + f.band) - pos(f.setpoint - f.band)) + "%%";
    $("qpctrl-fmark").style.left = pos(f.value) + "%%";
    $("qpctrl-fmark").style.background = out ? "#eb2a1f" : "#fff";
  } else {
    frow.style.display = "none";
  }
  qpctrl_dial(s.dial);
  const gh = $("qpctrl-ghost");
  if (s.ghost_shown) {
    gh.style.display = "block";
    gh.textContent = s.arms.map((arm, a) => "ghost arm " + (a + 1) + ": " + arm.joint + " = " +
        qpctrl_fmt(arm.ghost_angle_deg, 1) + " deg, w = " + qpctrl_fmt(arm.w_ghost, 4)).join("\\n");
  } else {
    gh.style.display = "none";
  }
}
function qpctrl_dial(d) {  // the stopped arm's self-motion map as a flat spiral ring
  const box = document.getElementById("qpctrl-dial");
  if (!d) { box.style.display = "none"; return; }
  box.style.display = "flex";
  const c = document.getElementById("qpctrl-dial-canvas"), g = c.getContext("2d");
  const W = c.width, cx = W / 2, cy = W / 2, r0 = 0.30 * W, dr = 0.16 * W;
  g.clearRect(0, 0, W, W);
  const xy = (deg, f) => { const a = deg * Math.PI / 180, r = r0 + dr * f;
    return [cx + r * Math.cos(a), cy - r * Math.sin(a)]; };
  g.lineWidth = 7; g.lineCap = "round";
  for (let i = 1; i < d.samples.length; i++) {
    const p = d.samples[i - 1], q = d.samples[i];
    if (Math.abs(q[0] - p[0]) > 30) continue;  // a wrap of the joint: no chord across the dial
    g.strokeStyle = q[2]; g.beginPath(); g.moveTo(...xy(p[0], p[1])); g.lineTo(...xy(q[0], q[1])); g.stroke();
  }
  const dot = (deg, f, col) => { const [x, y] = xy(deg, f);
    g.strokeStyle = col; g.lineWidth = 2; g.beginPath(); g.moveTo(cx, cy); g.lineTo(x, y); g.stroke();
    g.fillStyle = col; g.beginPath(); g.arc(x, y, 6, 0, 2 * Math.PI); g.fill(); };
  if (d.target !== null) dot(d.target, d.target_frac, "#ff40d9");
  dot(d.current, d.current_frac, "#ffffff");
  document.getElementById("qpctrl-dial-text").textContent =
      "arm " + d.arm + " " + d.joint + " self-motion\\nnow " + qpctrl_fmt(d.current, 1) + " deg\\n" +
      (d.target === null ? "no reachable w >= " + qpctrl_fmt(d.w_goal, 3)
       : "target " + qpctrl_fmt(d.target, 1) + " deg\\n(w " + qpctrl_fmt(d.w_target, 3) + ")") +
      "\\nring: w red < amber\\n(threshold) < green";
}
function qpctrl_hook(viewer) {
  const handle = viewer.handle_command.bind(viewer);
  viewer.handle_command = function (cmd) {
    if (cmd.type === "set_property" && cmd.path === "%(path)s") {
      qpctrl_show(JSON.parse(cmd.value));
      return;
    }
    handle(cmd);
  };
}
"""

PANEL_HTML = """<div id="qpctrl-panel">
 <div class="row"><span id="qpctrl-phase">waiting for the run</span>
  <span class="v" id="qpctrl-t"></span></div>
 <div class="row"><span id="qpctrl-caption" style="color:#ccd"></span></div>
 <div class="row"><span class="k">w (m, rad)</span><span class="v" id="qpctrl-thr"></span></div>
 <div class="row"><span class="k">arm 1</span><div class="bar"><div class="fill" id="qpctrl-wfill0"></div>
  <div class="mark" id="qpctrl-wthr0" style="background:#ff3b30"></div>
  <div class="mark" id="qpctrl-wghost0" style="background:#ff40d9"></div></div>
  <span class="v" id="qpctrl-w0"></span></div>
 <div class="row"><span class="k">arm 2</span><div class="bar"><div class="fill" id="qpctrl-wfill1"></div>
  <div class="mark" id="qpctrl-wthr1" style="background:#ff3b30"></div>
  <div class="mark" id="qpctrl-wghost1" style="background:#ff40d9"></div></div>
  <span class="v" id="qpctrl-w1"></span></div>
 <div class="row" id="qpctrl-force-row"><span class="k">internal force</span><div class="bar">
  <div class="band" id="qpctrl-fband"></div><div class="mark" id="qpctrl-fmark"></div></div>
  <span class="v" id="qpctrl-force"></span></div>
 <div class="v" id="qpctrl-ghost" style="display:none"></div>
 <div class="row" id="qpctrl-dial" style="display:none">
  <canvas id="qpctrl-dial-canvas" width="150" height="150"></canvas>
  <span class="v" id="qpctrl-dial-text" style="font-size:12px"></span></div>
</div>"""


PHASE_COLORS = {  # label backgrounds, RGB in [0, 1]
    "COOPERATIVE": (0.16, 0.55, 0.30),
    "HOLD": (0.80, 0.22, 0.16),
    "REDUNDANCY": (0.20, 0.42, 0.80),
    "PREVIEW": (0.78, 0.16, 0.62),
    "REHEARSAL": (0.05, 0.55, 0.60),  # teal: apart from the amber of a low-w arm
    "EXECUTION": (0.45, 0.25, 0.75),
    "SAFE_HOLD": (0.95, 0.45, 0.05),  # orange: a fault hold, apart from the red of a w stop
}


def panel_js() -> str:
    """The panel's script (the phase colours of :data:`PHASE_COLORS`)."""
    return PANEL_JS % {"colors": json.dumps(PHASE_COLORS), "path": STATUS_PATH}


def live_page(title: str = "qpctrl viewer") -> str:
    """The live viewer page (served by :class:`qpctrl.viz.server.MeshcatServer` at ``/static/``)."""
    return f"""<!DOCTYPE html>
<html>
<head><meta charset="utf-8"><title>{html.escape(title)}</title><style>{PANEL_CSS}</style></head>
<body>
<div id="meshcat-pane"></div>
{PANEL_HTML}
<script src="main.min.js"></script>
<script>{panel_js()}</script>
<script>
var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
qpctrl_hook(viewer);
// The scene as the server holds it now, before the load event (so that a plain --screenshot
// shows it), then the live stream.
try {{
  const x = new XMLHttpRequest();
  x.open("GET", "/qpctrl/scene", false);
  x.overrideMimeType("text/plain; charset=x-user-defined");
  x.send(null);
  if (x.status === 200) {{
    const s = x.responseText, n = s.length, b = new Uint8Array(n);
    for (let i = 0; i < n; i++) b[i] = s.charCodeAt(i) & 0xff;
    const v = new DataView(b.buffer);
    for (let i = 0; i + 4 <= n;) {{
      const len = v.getUint32(i, true);
      viewer.handle_command_bytearray(b.subarray(i + 4, i + 4 + len));
      i += 4 + len;
    }}
    viewer.render();
    if (n > 0) window.qpctrl_ready = true;
  }}
}} catch (e) {{ console.info("qpctrl: no initial scene", e); }}
viewer.connect();
</script>
</body>
</html>
"""
