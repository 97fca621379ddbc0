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


@pytest.fixture(scope="session")
def configs(robot: qpctrl.DualArm) -> np.ndarray:
    """200 non-singular configurations (w >= 0.05 on both arms)."""
    return random_configurations(robot, 200)
