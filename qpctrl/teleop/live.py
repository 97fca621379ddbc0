"""Live teleoperation: a master device, the whole system of :class:`TeleopSession`, real time.

Used by examples/teleop_*.py. The loop is paced with loop-rate-limiters at the control rate; the
Meshcat scene (``viz=True``) shows the virtual arms, the slave overlay and the ghost while the
operator works, and its URL is printed.
"""

from __future__ import annotations

import argparse
import logging
import sys
from dataclasses import replace
from typing import Any

import numpy as np

from ..description import DUAL_SCENE
from ..robot import load_robot
from .drive import drive
from .master import MasterDevice
from .session import TeleopConfig, TeleopSession

__all__ = ["run_live", "example_arguments", "HELP", "status_line", "next_input"]

log = logging.getLogger("qpctrl")

HELP = """Phases: COOPERATIVE (carry the object) -> HOLD when an arm's w < 0.1 -> lever up: PREVIEW
(turn arm S3 on the wire-frame ghost) -> select: REHEARSAL (checked, then the virtual arm runs the
path) -> EXECUTION (the slave follows, 0.5 s away) -> lever down: COOPERATIVE again."""


# What the operator can do next, per device and phase ("{j}": the redundant joint's name).
_NEXT = {
    "keyboard": {
        "GRASP": "wait: the arms close on the object",
        "COOPERATIVE": "carry: w/s a/d r/f move, i/k j/l u/o turn (v: lever up, q: quit)",
        "HOLD": "v: lever up to preview a {j} motion on the ghost",
        "PREVIEW": "1/2 (arm 1), 3/4 (arm 2): turn the ghost's {j}; m: suggest; space: select",
        "REHEARSAL": "wait: the virtual arm rehearses the path",
        "EXECUTION": "wait for the slave; then v: lever down to carry on",
        "REDUNDANCY": "1/2, 3/4: turn {j}; v: lever down to carry on",
        "SAFE_HOLD": "g: resume once the link is back",
    },
    "other": {
        "GRASP": "wait: the arms close on the object",
        "COOPERATIVE": "carry the object (lever up: redundancy)",
        "HOLD": "lever up to preview a {j} motion on the ghost",
        "PREVIEW": "z-force on a master arm turns the ghost's {j}; suggest; select",
        "REHEARSAL": "wait: the virtual arm rehearses the path",
        "EXECUTION": "wait for the slave; then lever down to carry on",
        "REDUNDANCY": "z-force turns {j}; lever down to carry on",
        "SAFE_HOLD": "resume once the link is back",
    },
}


def next_input(phase: str, device: str = "keyboard", joint: str = "S3", grasping: bool = False,
               lever_up: bool = False) -> str:
    """The operator's next possible input in ``phase`` (a :class:`Phase` name), as text."""
    table = _NEXT["keyboard" if device == "keyboard" else "other"]
    key = "GRASP" if grasping else phase.upper()
    if key == "EXECUTION" and not lever_up:
        key = "COOPERATIVE"
    return table.get(key, "").format(j=joint)


def status_line(session: TeleopSession, device: str = "keyboard") -> str:
    """One line for the terminal: time, phase, w of both arms against the threshold, the internal
    force against its band, the ghost's redundant-joint angle and w (PREVIEW), the next input."""
    s = session
    L = s.log
    thr = s.cfg.threshold
    last = L[-1] if len(L) else None
    w = last.w_virtual if last is not None else (np.nan, np.nan)
    marks = ["<" if not wa >= thr else " " for wa in w]
    parts = [f"t {s.t:6.1f} s", f"{s.phase.name:<11}",
             f"w {w[0]:.3f}{marks[0]} {w[1]:.3f}{marks[1]} (thr {thr:g})"]
    h = last.h_r if last is not None else None
    fx = f"{h[0]:5.1f}" if h is not None and np.isfinite(h[0]) else "  -  "  # no reading yet
    parts.append(f"F {fx} N ({s.cfg.internal_force[0]:g})")
    names = s.robot.joint_names
    jidx = s._jidx
    short = names[jidx[0]][len(s.robot.arm_prefixes[0]):]
    qg = s.q_ghost
    if s.phase.name == "PREVIEW" and qg is not None:
        wg = s.robot.manipulability(qg)
        parts.append("ghost " + " ".join(
            f"{a + 1}:{np.degrees(qg[j]):+.1f}deg w{wg[a]:.3f}" for a, j in enumerate(jidx)))
    grasping = s.t < s.cfg.grasp_duration
    lever = bool(getattr(s.last_input, "lever_up", False))
    parts.append("next: " + next_input(s.phase.name, device, short, grasping, lever))
    return " | ".join(parts)


def example_arguments(doc: str) -> argparse.Namespace:
    """The command line every teleop example takes: ``--solver``, ``--steps``, ``--no-viz``."""
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("--solver", default="daqp", help="QP back-end (default daqp)")
    parser.add_argument("--steps", type=int, default=None, help="stop after this many ticks")
    parser.add_argument("--no-viz", dest="viz", action="store_false", help="no Meshcat scene")
    return parser.parse_args()


def run_live(master: MasterDevice, steps: int | None = None, viz: bool = True, solver: str = "daqp",
             realtime: bool = True, config: TeleopConfig | None = None,
             status_every: float = 1.0) -> dict[str, np.ndarray]:
    """Run the teleoperation system with ``master`` until it quits or ``steps`` ticks have run.

    Args:
        master: any :class:`MasterDevice` (keyboard, gamepad, SpaceMouse, scripted).
        steps: number of control ticks (None: until the operator quits).
        viz: show the live Meshcat scene (127.0.0.1 only) and print its URL.
        solver: QP back-end.
        realtime: pace the loop at the control rate (``False``: as fast as possible).
        config: session settings (default :class:`TeleopConfig` with ``solver``).
        status_every: print a status line every this many seconds of session time [s].

    Returns:
        The session log as arrays (see :meth:`TeleopSession.arrays`).
    """
    robot = load_robot("dual_pa10")
    cfg = replace(config or TeleopConfig(), solver=solver)
    scene: Any = None
    if viz:
        from ..viz import Scene

        scene = Scene(robot, live=True, threshold=cfg.threshold)
        print(f"qpctrl: live scene at {scene.url}  (open it in a browser)", flush=True)

    def show(s: TeleopSession) -> None:
        if scene is not None:
            scene.update(s.t, s.phase.name, s.q_virtual, s.slave.read()[0], s.q_ghost,
                         s.slave.object_pose(), robot.manipulability(s.q_virtual))

    session = TeleopSession(robot, master, cfg, np.array(DUAL_SCENE.nominal_q), on_tick=show)
    next_status = [0.0]
    print(HELP, flush=True)
    if hasattr(master, "key_help"):
        print("keys:\n" + master.key_help(), flush=True)

    def tick(k: int) -> str | None:
        session.step()
        if session.last_input is not None and session.last_input.quit:
            return "operator quit"
        if session.t >= next_status[0]:
            print("\r\x1b[2K" + status_line(session, "keyboard" if hasattr(master, "key_help")
                                              else "other"), end="", file=sys.stderr, flush=True)
            next_status[0] += status_every
        return None

    try:
        drive(tick, cfg.dt, realtime=realtime, max_ticks=steps)
    finally:
        print(file=sys.stderr)
        master.close()
        if scene is not None:
            scene.close()
    for tr in session.transitions:
        print(f"t = {tr.t:6.2f} s  {tr.old.name} -> {tr.new.name}: {tr.reason}")
    return session.arrays()
