"""Find a nominal grasp configuration for a robot spec and print it as ``nominal_q``.

    python models/find_spec_grasp.py dual_panda [--starts 40] [--seed 0]

A thin wrapper around the library's grasp finder, :func:`qpctrl.authoring.grasp.find_grasp`
(any n >= 7 joints per arm, clearance to the robot's own collision geometry, joints kept from
their limits), for a spec that already has a ``[scene]`` object; ``qpctrl robot new`` runs the
same finder and also places the object. The Panda's and the Baxter's shipped grasps were found
by this script's earlier, stand-alone version (7 joints, no clearance test).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import qpctrl  # noqa: E402
from qpctrl.authoring.grasp import find_grasp  # noqa: E402
from qpctrl.collision import CollisionGeometry  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("robot")
    parser.add_argument("--starts", type=int, default=40)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    robot = qpctrl.load_robot(args.robot)
    if robot.world_T_object is None or robot.object_size is None:
        print(f"{args.robot}: the spec has no [scene] object_pose / object_size", file=sys.stderr)
        return 2
    g = find_grasp(robot, robot.world_T_object, float(robot.object_size[0]), starts=args.starts,
                   seed=args.seed, geometry=CollisionGeometry(robot))
    if g.q is None:
        print(f"{args.robot}: {g.reason}", file=sys.stderr)
        return 1
    print(f"w = {g.w[0]:.4f} / {g.w[1]:.4f}, position error {g.error:.2e} m, clearance "
          f"{1e3 * g.clearance:.0f} mm, least joint margin {g.margin:.2f} rad", file=sys.stderr)
    print("nominal_q = [" + ", ".join(repr(float(v)) for v in g.q) + "]")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
