"""Shared fixtures: the robot model loaded once per session, seeded random configurations."""

from __future__ import annotations

import numpy as np
import pytest

import qpctrl


@pytest.fixture(scope="session")
def robot() -> qpctrl.DualArm:
    return qpctrl.load_robot("dual_pa10")


def random_configurations(robot: qpctrl.DualArm, n: int, seed: int = 0, min_w: float = 0.05,
                          margin: float = 0.05) -> np.ndarray:
    """n configurations (n, 14) uniform inside the limits (shrunk by margin [rad]), both arms w >= min_w."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        q = rng.uniform(robot.lower + margin, robot.upper - margin)
        if min_w <= 0.0 or np.all(robot.manipulability(q) >= min_w):
            out.append(q)
    return np.array(out)


def worst_gradient_error(robot: qpctrl.DualArm, configurations, h: float = 1e-6) -> tuple[float, str | None]:
    """The largest error of ``robot.manipulability_gradient`` against central differences (step
    ``h`` [rad]) over the configurations, and the joint (column) where it occurs."""
    worst, worst_col = 0.0, None
    for q in configurations:
        g = robot.manipulability_gradient(q)
        for k in range(robot.nq):
            e = np.zeros(robot.nq)
            e[k] = h
            arm, col = divmod(k, robot.arm_dof)
            fd = (robot.manipulability(q + e) - robot.manipulability(q - e))[arm] / (2 * h)
            err = abs(fd - g[arm, col])
            if err > worst:
                worst, worst_col = err, robot.joint_names[k]
    return worst, worst_col


@pytest.fixture(scope="session")
def configs(robot: qpctrl.DualArm) -> np.ndarray:
    """200 non-singular configurations (w >= 0.05 on both arms)."""
    return random_configurations(robot, 200)
