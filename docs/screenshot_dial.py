"""Screenshot the self-motion dial at the shoulder task's stop, as in the README.

    python docs/screenshot_dial.py docs/dial.png [--stop shoulder|demo]

Puts the virtual arms at the stop configuration of tasks/singularity_avoidance_shoulder.toml (or
the demo's), the wire-frame ghost at the dial's target (the demo has none: the ghost stays at the
stop), shows arm 2's S3 dial for the goal w = 0.15 and takes a headless-Chromium screenshot of
the live page (loopback only), 1024 x 768.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import qpctrl  # noqa: E402
from qpctrl.viz import Scene  # noqa: E402
from qpctrl.viz.browser import screenshot  # noqa: E402
from qpctrl.viz.dial import Dial  # noqa: E402

sys.path.insert(0, str(ROOT / "docs"))
from selfmotion_figures import STOPS  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("png", type=Path)
    parser.add_argument("--stop", choices=sorted(STOPS), default="shoulder")
    parser.add_argument("--camera", type=float, nargs=3, default=(-0.55, 0.55, 0.95),
                        help="camera offset from the view centre, world axes [m]")
    parser.add_argument("--centre", type=float, nargs=3, default=(0.15, 0.3, 0.5),
                        help="view centre, world [m]")
    args = parser.parse_args(argv)
    robot = qpctrl.load_robot("dual_pa10")
    q = np.array(STOPS[args.stop])
    m = qpctrl.self_motion_map(robot, q, 1)
    target, msg = qpctrl.suggest_target(m, 0.15)
    ghost = q if target is None else target
    with Scene(robot, live=True, view_centre=tuple(args.centre),
               camera_offset=tuple(args.camera)) as scene:
        scene.update(0.0, "PREVIEW", q, q_slave=q, q_ghost=ghost)
        dial = Dial(scene)
        dial.show(m, 0.1, w_goal=0.15)
        scene.flush()
        screenshot(scene.url, args.png, size=(1024, 768), settle=1.5)
    print(f"{args.png}: {msg}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
