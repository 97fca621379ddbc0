"""Live teleoperation of the dual PA10 with a 3Dconnexion SpaceMouse (pyspacemouse).

Lever down: the cap's 6-D motion drives the object. Button 1 toggles the lever; lever up: pushing
the cap down/up turns arm 2's S3 on the ghost. Button 0 selects the ghost's configuration.
Needs `pip install 'qpctrl[devices]'` and Debian's libhidapi-hidraw0.

    python examples/teleop_spacemouse.py
    python examples/teleop_spacemouse.py --steps 20 --no-viz
"""

from __future__ import annotations

import sys
from types import SimpleNamespace

from qpctrl import DeviceNotAvailable
from qpctrl.teleop.devices import SpaceMouseMaster
from qpctrl.teleop.live import example_arguments, run_live


def _idle_state() -> SimpleNamespace:
    return SimpleNamespace(x=0.0, y=0.0, z=0.0, roll=0.0, pitch=0.0, yaw=0.0, buttons=[0, 0])


def main() -> int:
    args = example_arguments(__doc__)
    try:
        master = SpaceMouseMaster(linear_speed=0.05, angular_speed=0.2, force=20.0)  # [m/s] [rad/s] [N]
    except DeviceNotAvailable as err:
        if args.steps is None:
            print(f"teleop_spacemouse: {err}", file=sys.stderr)
            return 2
        print(f"teleop_spacemouse: {err}; running {args.steps} ticks with the cap at rest",
              file=sys.stderr)
        master = SpaceMouseMaster(state_source=_idle_state)
    run_live(master, steps=args.steps, viz=args.viz, solver=args.solver, realtime=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
