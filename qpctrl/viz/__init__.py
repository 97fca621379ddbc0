"""Meshcat visualisation: the live master-station scene and self-contained HTML replays.

* :class:`Scene` draws the virtual arms (solid, coloured by manipulability), the slave (translucent
  overlay), the wire-frame ghost (PREVIEW), the object with its frame and the stick tips, and a
  head-up display with the phase and each arm's manipulability. ``Scene(robot, live=True)``
  serves it on 127.0.0.1 only (:class:`MeshcatServer`); ``scene.url`` is the page.
* :class:`Recorder` / :func:`write_replay` save a run as one ``replay.html`` that plays with no
  server and no network.
* ``python -m qpctrl.viz.demo --out DIR`` writes a replay of a synthetic self-motion sweep.
"""

from __future__ import annotations

from .replay import DEFAULT_FPS, DEFAULT_MAX_BYTES, Recorder, static_html, write_replay
from .scene import (
    GHOST_COLOR,
    PHASE_CAPTIONS,
    PHASE_COLORS,
    PHASES,
    SLAVE_COLOR,
    FrameState,
    Scene,
    manipulability_color,
    phase_name,
)
from .server import HOST, MeshcatServer, ServerError

__all__ = [
    "DEFAULT_FPS",
    "DEFAULT_MAX_BYTES",
    "GHOST_COLOR",
    "HOST",
    "PHASES",
    "PHASE_CAPTIONS",
    "PHASE_COLORS",
    "SLAVE_COLOR",
    "FrameState",
    "MeshcatServer",
    "Recorder",
    "Scene",
    "ServerError",
    "manipulability_color",
    "phase_name",
    "static_html",
    "write_replay",
]
