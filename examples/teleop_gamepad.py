"""Live teleoperation of the dual PA10 with a gamepad (pygame; `pip install 'qpctrl[devices]'`).

Left stick moves the object in the horizontal plane, triggers move it up/down, the right stick
turns it; B toggles the lever; with the lever up, hold RB and push the right stick up/down to
turn arm 2's S3 on the ghost (LB for arm 1); A selects the ghost's configuration; start quits.

    python examples/teleop_gamepad.py
    python examples/teleop_gamepad.py --steps 20 --no-viz
"""

from __future__ import annotations

import sys

from qpctrl import DeviceNotAvailable
from qpctrl.teleop.devices import GamepadMaster
from qpctrl.teleop.live import example_arguments, run_live


def main() -> int:
    args = example_arguments(__doc__)
    try:
        master = GamepadMaster(linear_speed=0.05, angular_speed=0.2, force=20.0)  # [m/s] [rad/s] [N]
    except DeviceNotAvailable as err:
        if args.steps is None:
            print(f"teleop_gamepad: {err}", file=sys.stderr)
            return 2
        print(f"teleop_gamepad: {err}; running {args.steps} ticks without a gamepad", file=sys.stderr)
        master = GamepadMaster(require_device=False)
    run_live(master, steps=args.steps, viz=args.viz, solver=args.solver, realtime=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
