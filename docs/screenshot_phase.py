"""Screenshot one moment of a run's replay, as in the README's Sec. VI pictures.

    python docs/screenshot_phase.py out/singularity_avoidance/log.npz REHEARSAL 28.0 \
        docs/sec6_rehearsal.png

Writes a replay of the logged samples of ``PHASE`` within 0.3 s of ``TIME`` [s] and takes a
headless-Chromium screenshot of it (offline, 1024 x 768) 1.5 s into its animation.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

import qpctrl
from qpctrl.viz import write_replay
from qpctrl.viz.browser import screenshot


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("log", type=Path, help="log.npz of a teleoperation run")
    parser.add_argument("phase", help="phase name, e.g. PREVIEW, REHEARSAL, EXECUTION")
    parser.add_argument("time", type=float, help="the moment [s]")
    parser.add_argument("png", type=Path, help="the screenshot to write")
    parser.add_argument("--threshold", type=float, default=0.1, help="w threshold of the colours")
    parser.add_argument("--robot", default="dual_pa10", help="the run's robot (a spec name or path)")
    args = parser.parse_args(argv)
    # The log holds only numeric and fixed-width string arrays: loading needs no pickle (a log
    # that would need it is refused by numpy with a clear error rather than run).
    d = np.load(args.log)
    t = d["t"]
    m = np.where((d["phase"] == args.phase) & (np.abs(t - args.time) <= 0.3))[0]
    if len(m) == 0:
        parser.error(f"no {args.phase} sample within 0.3 s of t = {args.time} s in {args.log}")
    robot = qpctrl.load_robot(args.robot)
    with tempfile.TemporaryDirectory() as tmp:
        page = write_replay(Path(tmp) / "replay.html", robot, t[m], list(d["phase"][m]),
                            d["q_virtual"][m], q_slave=d["q_slave"][m], q_ghost=d["q_ghost"][m],
                            object_pose=d["object_slave"][m], manipulability=d["w_virtual"][m],
                            title="qpctrl replay", threshold=args.threshold)
        screenshot(page.as_uri(), args.png, size=(1024, 768), settle=1.5, offline=True)
    print(args.png)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
