"""How the nominal grasp in qpctrl/description.py was found (re-run to check; it prints arm 1's q).

For the scene's object pose, solve arm 1's IK for its grip face at the object's end (hand z axis
along x_a, hand x axis down) by Gauss-Newton, while ascending the exact manipulability gradient in
the null space; arm 2 is the mirror image. Usage: python models/find_nominal_grasp.py
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

import qpctrl
from qpctrl.cooperative import nominal_object_pose
from qpctrl.description import OBJECT


def main() -> None:
    robot = qpctrl.load_robot("dual_pa10")
    obj = nominal_object_pose()
    target = np.eye(4)
    target[:3, :3] = np.column_stack([[0, 0, -1.0], [-1.0, 0, 0], [0, 1.0, 0]])  # x down, z = x_a
    target[:3, 3] = obj[:3, 3] - obj[:3, 0] * OBJECT.length / 2
    q = np.zeros(14)
    q[:7] = np.radians([-20, 20, 5, 75, 85, 105, -95])  # a seed near the elbow-up family
    for _ in range(400):
        kin = robot.kinematics(q)
        T = kin.world_T_hand[0]
        err = np.r_[target[:3, 3] - T[:3, 3], pin.log3(target[:3, :3] @ T[:3, :3].T)]
        J = kin.J_hand[0]
        Jp = np.linalg.pinv(J)
        grad = robot.manipulability_gradient(q)[0]
        q[:7] += Jp @ err + (np.eye(7) - Jp @ J) @ grad
    print("arm 1 q [rad]:", tuple(float(x) for x in q[:7]))
    print("residual:", np.linalg.norm(err), " w:", robot.manipulability(q)[0])


if __name__ == "__main__":
    main()
