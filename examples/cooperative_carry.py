"""Carry the held object around a circle with the simulated slave: cooperative mode at 50 N.

The library at its lowest level: a MuJoCo slave, one qpctrl.Controller closing the internal-force
loop through the wrist sensors, and the object twist fed tick by tick. Writes carry.png.

    python examples/cooperative_carry.py
    python examples/cooperative_carry.py --steps 20 --no-viz
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

import qpctrl
from qpctrl.cooperative import (
    cooperative_kinematics,
    internal_wrench_in_object,
    nominal_grasp,
    tip_wrenches_from_sensors,
)
from qpctrl.description import DUAL_SCENE
from qpctrl.sim import MujocoSlave

DT = 0.01            # control tick [s]
SQUEEZE = 1.5        # contact -> 50 N [s]
RADIUS = 0.06        # circle radius [m]
PERIOD = 8.0         # one lap [s]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--solver", default="daqp", help="QP back-end (default daqp)")
    parser.add_argument("--steps", type=int, default=None, help="ticks to run (default one lap)")
    parser.add_argument("--no-viz", dest="viz", action="store_false", help="no Meshcat scene")
    parser.add_argument("--out", type=Path, default=Path("out/cooperative_carry"))
    args = parser.parse_args()

    robot = qpctrl.load_robot("dual_pa10")
    grasp = nominal_grasp(robot)
    slave = MujocoSlave(np.array(DUAL_SCENE.nominal_q))
    ctrl = qpctrl.Controller(robot, solver=args.solver, dt=DT, kp=5.0,  # pose feedback [1/s]
                             kf=(0.001,) * 3 + (0.01,) * 3)  # [(m/s)/N], [(rad/s)/(N m)]
    scene = None
    if args.viz:
        from qpctrl.viz import Scene

        scene = Scene(robot, live=True)
        print(f"live scene at {scene.url}")
    start = 2 * SQUEEZE
    n = args.steps if args.steps is not None else int((start + PERIOD) / DT)
    t_log, force, centre = [], [], []
    for k in range(n):
        t = k * DT
        ramp = 0.5 - 0.5 * math.cos(math.pi * min(t / SQUEEZE, 1.0))
        ctrl.set_internal_force([50.0 * ramp, 0, 0, 0, 0, 0])
        if t >= SQUEEZE + 0.5 and slave.fixture_active:
            slave.release()
        s = max(t - start, 0.0)
        w = 2 * math.pi / PERIOD  # [rad/s]
        twist = np.zeros(6)
        if 0.0 < s <= PERIOD:  # a circle in the x-z plane, starting and ending at rest
            twist[[0, 2]] = RADIUS * w * np.array([-math.sin(w * s), math.cos(w * s)])
        q, wrenches = slave.read()
        tick = ctrl.step(q, qpctrl.Command(qpctrl.Mode.COOPERATIVE, object_twist=twist), wrenches)
        slave.command(tick.qdot)
        slave.step(DT)
        kin = robot.kinematics(q)
        ck = cooperative_kinematics(kin, grasp)
        tips = tip_wrenches_from_sensors(wrenches, kin.world_T_ft, ck.world_T_tip[:, :3, 3])
        t_log.append(t)
        force.append(internal_wrench_in_object(tips, ck.world_T_object[:3, :3])[0])
        centre.append(slave.object_pose()[:3, 3])
        if scene is not None:
            scene.update(t, "COOPERATIVE", q, None, None, slave.object_pose(), kin.manipulability)
    if scene is not None:
        scene.close()
    force_arr, centre_arr = np.array(force), np.array(centre)
    carried = np.array(t_log) >= start
    if carried.any():
        print(f"internal force while carrying: {force_arr[carried].min():.1f} .. "
              f"{force_arr[carried].max():.1f} N (setpoint 50 N)")
    args.out.mkdir(parents=True, exist_ok=True)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    a.plot(centre_arr[:, 0], centre_arr[:, 2])
    a.set_xlabel("object x [m]")
    a.set_ylabel("object z [m]")
    a.set_aspect("equal", "datalim")
    a.set_title("object centre (slave)")
    b.plot(t_log, force_arr, label="[h_r]_x")
    b.axhline(50.0, color="k", ls="--", lw=1, label="setpoint")
    b.set_xlabel("time [s]")
    b.set_ylabel("internal force [N]")
    b.legend()
    fig.tight_layout()
    fig.savefig(args.out / "carry.png", dpi=100)
    print(f"wrote {args.out / 'carry.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
