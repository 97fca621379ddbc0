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
from .master import MasterDevice
from .session import TeleopConfig, TeleopSession

__all__ = ["run_live", "example_arguments", "HELP"]

log = logging.getLogger("qpctrl")

HELP = """Phases: COOPERATIVE (carry the object) -> HOLD when an arm's w < 0.1 -> lever up: PREVIEW
(turn arm S3 on the wire-frame ghost) -> select: REHEARSAL (checked, then the virtual arm runs the
path) -> EXECUTION (the slave follows, 0.5 s away) -> lever down: COOPERATIVE again."""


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
    from loop_rate_limiters import RateLimiter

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
    rate = RateLimiter(frequency=1.0 / cfg.dt, warn=False)
    next_status = 0.0
    print(HELP, flush=True)
    k = 0
    try:
        while steps is None or k < steps:
            session.step()
            k += 1
            if session.last_input is not None and session.last_input.quit:
                break
            if session.t >= next_status:
                w = robot.manipulability(session.q_virtual)
                print(f"\rt = {session.t:6.1f} s  {session.phase.name:<12} w = {w[0]:.3f} / {w[1]:.3f}"
                      f"  h_r,x = {session.log[-1].h_r[0]:5.1f} N", end="", file=sys.stderr,
                      flush=True)
                next_status += status_every
            if realtime:
                rate.sleep()
    finally:
        print(file=sys.stderr)
        master.close()
        if scene is not None:
            scene.close()
    for tr in session.transitions:
        print(f"t = {tr.t:6.2f} s  {tr.old.name} -> {tr.new.name}: {tr.reason}")
    return session.arrays()
