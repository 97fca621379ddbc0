"""Sweep one arm's self-motion for a fixed hand pose and plot w against its S3 angle.

The whole one-dimensional family of configurations that the operator can reach by turning S3
(the paper's redundancy control) is traced through the null space in both directions; the plot
marks where the joint limits (with a 2 deg margin) and collisions (the model's collision bodies,
10 mm clearance) allow the arm to be, and the threshold 0.1. Writes redundancy_sweep.png.

    python examples/redundancy_sweep.py --arm 2
    python examples/redundancy_sweep.py --steps 20 --no-viz
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import qpctrl
from qpctrl.cooperative import nominal_object_pose
from qpctrl.description import DUAL_SCENE
from qpctrl.safety import SafetyLimits, check_path

RATE = 0.2   # S3 rate along the sweep [rad/s]
DT = 0.02    # integration step [s]: 0.004 rad of S3 per step


def sweep(robot: qpctrl.DualArm, arm: int, steps: int, solver: str, sign: float) -> np.ndarray:
    """Configurations along the self-motion, S3 turning at ``sign * RATE`` (the QP keeps the hands)."""
    ctrl = qpctrl.Controller(robot, solver=solver, dt=DT)
    q = np.array(DUAL_SCENE.nominal_q)
    rates = np.zeros(2)
    rates[arm] = sign * RATE
    out = [q.copy()]
    for _ in range(steps):
        tick = ctrl.step(q, qpctrl.Command(qpctrl.Mode.REDUNDANCY, redundant_rates=rates))
        if tick.status is not qpctrl.Status.OK:  # a limit stops the sweep
            break
        q = q + DT * tick.qdot
        out.append(q.copy())
    return np.array(out)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--arm", type=int, choices=(1, 2), default=2, help="arm to sweep")
    parser.add_argument("--solver", default="daqp", help="QP back-end (default daqp)")
    parser.add_argument("--steps", type=int, default=1000, help="sweep steps each way (0.004 rad of S3 each)")
    parser.add_argument("--no-viz", dest="viz", action="store_false", help="do not open the plot")
    parser.add_argument("--out", type=Path, default=Path("out/redundancy_sweep"))
    args = parser.parse_args()
    robot = qpctrl.load_robot("dual_pa10")
    arm = args.arm - 1
    j = 7 * arm + 2  # S3
    path = np.concatenate([sweep(robot, arm, args.steps, args.solver, -1.0)[::-1],
                           sweep(robot, arm, args.steps, args.solver, +1.0)[1:]])
    s3 = np.degrees(path[:, j])
    w = np.array([robot.manipulability(q)[arm] for q in path])
    limits = SafetyLimits()
    obj = nominal_object_pose()
    ok_limits = np.array([check_path(robot, q[None], None, limits).min_joint_margin >= limits.joint_margin
                          for q in path])
    ok_collision = np.array([check_path(robot, q[None], obj, limits).min_clearance >= limits.clearance
                             for q in path])
    best = int(np.argmax(np.where(ok_limits & ok_collision, w, -1)))
    print(f"arm {args.arm}: S3 from {s3.min():.1f} to {s3.max():.1f} deg; w from {w.min():.3f} to "
          f"{w.max():.3f}; best safe w = {w[best]:.3f} at S3 = {s3[best]:.1f} deg")

    import matplotlib

    if not args.viz:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 4.5))
    top = 1.15 * max(w.max(), 0.12)
    ax.fill_between(s3, 0, top, where=~ok_limits, color="tab:red", alpha=0.15, step="mid",
                    label="joint limit margin < 2 deg")
    ax.fill_between(s3, 0, top, where=~ok_collision, color="tab:purple", alpha=0.15, step="mid",
                    label="collision risk")
    ax.plot(s3, w, color="k", lw=2, label="manipulability w")
    ax.axhline(0.1, color="tab:red", ls="--", label="threshold 0.1")
    ax.axvline(np.degrees(DUAL_SCENE.nominal_q[j]), color="tab:blue", ls=":", label="nominal grasp")
    ax.plot(s3[best], w[best], "o", color="tab:green", label="best safe configuration")
    ax.set_xlabel(f"arm {args.arm} S3 [deg]")
    ax.set_ylabel("w [m, rad]")
    ax.set_ylim(0, top)
    ax.set_title(f"Self-motion of arm {args.arm} for a fixed hand pose")
    ax.legend(loc="lower center", fontsize=8, ncol=3)
    fig.tight_layout()
    args.out.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out / "redundancy_sweep.png", dpi=100)
    print(f"wrote {args.out / 'redundancy_sweep.png'}")
    if args.viz:
        plt.show()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
