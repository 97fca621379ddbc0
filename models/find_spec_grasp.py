"""Find a nominal grasp configuration for a robot spec numerically and print it as ``nominal_q``.

    python models/find_spec_grasp.py dual_panda [--starts 40] [--seed 0] [--margin 0.1]

For each arm: the hand (grip) frame's origin at the centre of the object's end face (arm 1 at
-x_a, arm 2 at +x_a) with its z axis pointing into the object; the roll about that axis is free.
From random starts inside the limits (``--margin``, 0.1 rad by default, kept from every limit) it
solves the hand pose by damped least squares, then climbs w along the self-motion (the gradient of
w projected on the null space, the pose held by the same correction), and keeps the feasible
result with the largest w. Both arms are solved independently (they do not interact
kinematically). Prints the configuration, each arm's w and the pose error; paste the list into
the spec's ``[scene]`` table.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import qpctrl  # noqa: E402

MARGIN = 0.1  # [rad] kept from every joint limit (--margin)


def hand_targets(robot: qpctrl.DualArm) -> np.ndarray:
    """(2, 4, 4) target hand poses at the object's end faces, z into the object, roll 0."""
    T = robot.world_T_object
    half = robot.object_size[0] / 2
    out = np.empty((2, 4, 4))
    for a, sign in enumerate((-1.0, 1.0)):
        z = -sign * T[:3, 0]  # into the object
        x = T[:3, 2]  # object up
        y = np.cross(z, x)
        out[a] = np.eye(4)
        out[a, :3, :3] = np.column_stack([x, y, z])
        out[a, :3, 3] = T[:3, 3] + sign * half * T[:3, 0]
    return out


def _error(T: np.ndarray, target: np.ndarray) -> np.ndarray:
    return np.concatenate([target[:3, 3] - T[:3, 3], pin.log3(target[:3, :3] @ T[:3, :3].T)])


def solve_arm(robot: qpctrl.DualArm, arm: int, target: np.ndarray, q0: np.ndarray,
              iters: int = 400, margin: float = MARGIN) -> tuple[np.ndarray, float, float]:
    """Pose IK then null-space ascent of w for one arm; returns (q, w, pose error)."""
    sl = robot.arm_slice(arm)
    lo, hi = robot.lower[sl] + margin, robot.upper[sl] - margin
    q = q0.copy()
    for k in range(iters):
        T = robot.frame_poses(q, "hand")[arm]
        e = _error(T, target)
        J = robot.jacobians(q, "hand")[arm]
        dq = J.T @ np.linalg.solve(J @ J.T + 1e-4 * np.eye(6), e)
        if k > iters // 2 and np.linalg.norm(e) < 1e-6:
            g = robot.manipulability_gradient(q)[arm]
            N = np.eye(robot.arm_dof) - np.linalg.pinv(J) @ J
            dq = dq + 0.5 * N @ g
        q[sl] = np.clip(q[sl] + dq, lo, hi)
    T = robot.frame_poses(q, "hand")[arm]
    return q, float(robot.manipulability(q)[arm]), float(np.linalg.norm(_error(T, target)))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("robot")
    parser.add_argument("--starts", type=int, default=40)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--margin", type=float, default=MARGIN,
                        help="distance kept from every joint limit [rad] (default %(default)s)")
    args = parser.parse_args(argv)
    margin = args.margin
    robot = qpctrl.load_robot(args.robot)
    targets = hand_targets(robot)
    rng = np.random.default_rng(args.seed)
    best = np.clip(np.zeros(robot.nq), robot.lower + margin, robot.upper - margin)
    for arm in range(2):
        sl = robot.arm_slice(arm)
        best_w = -1.0
        for roll in np.linspace(0, 2 * np.pi, 8, endpoint=False):
            target = targets[arm].copy()
            target[:3, :3] = target[:3, :3] @ pin.rpy.rpyToMatrix(0.0, 0.0, roll)
            for _ in range(args.starts // 8 + 1):
                q0 = best.copy()
                q0[sl] = rng.uniform(robot.lower[sl] + margin, robot.upper[sl] - margin)
                q, w, err = solve_arm(robot, arm, target, q0, margin=margin)
                if err < 1e-6 and w > best_w:
                    best_w, best[sl] = w, q[sl]
        print(f"arm {arm + 1}: w = {best_w:.4f}", file=sys.stderr)
    T = robot.frame_poses(best, "hand")
    for a in range(2):  # the roll about the approach axis is free: report position and z only
        dp = np.linalg.norm(T[a, :3, 3] - targets[a, :3, 3])
        dz = np.arccos(np.clip(T[a, :3, 2] @ targets[a, :3, 2], -1.0, 1.0))
        print(f"arm {a + 1}: position error {dp:.2e} m, approach-axis error {dz:.2e} rad",
              file=sys.stderr)
    print("nominal_q = [" + ", ".join(repr(float(v)) for v in best) + "]")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
