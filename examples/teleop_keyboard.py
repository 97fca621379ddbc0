"""Live teleoperation of the dual PA10 from the terminal keyboard, with the ghost and the slave.

Keys: w/s a/d r/f move the object along x/y/z, i/k j/l u/o turn it; v toggles the lever;
3/4 push Master Arm 2 up/down (arm 2's S3 on the ghost, eq. 6); 1/2 the same for arm 1;
space selects the ghost's configuration; q quits.

    python examples/teleop_keyboard.py            # live, real time, scene in the browser
    python examples/teleop_keyboard.py --steps 20 --no-viz
"""

from __future__ import annotations

import sys

from qpctrl import DeviceNotAvailable
from qpctrl.teleop.devices import KeyboardMaster
from qpctrl.teleop.live import example_arguments, run_live


def main() -> int:
    args = example_arguments(__doc__)
    try:
        master = KeyboardMaster(linear_speed=0.03, angular_speed=0.1, force=15.0)  # [m/s] [rad/s] [N]
    except DeviceNotAvailable as err:
        # Not a terminal (a pipe, CI): run the system without operator input.
        print(f"teleop_keyboard: {err}; running without keyboard input", file=sys.stderr)
        master = KeyboardMaster(require_device=False)
    run_live(master, steps=args.steps, viz=args.viz, solver=args.solver, realtime=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
