"""Shared fixtures: the robot model loaded once per session, seeded random configurations; the
marks of the fast tier (``slow``) and of the real-time lane (``realtime``, see tests/run_suite.py)."""

from __future__ import annotations

import numpy as np
import pytest

import qpctrl

#: The modules the fast tier (``make test-fast``: ``pytest -m "not slow"``) leaves out, and why:
#: they start processes or simulate whole task files (and every module of REALTIME_MODULES).
SLOW_MODULES = {
    "test_examples": "every example as a subprocess",
    "test_readme": "the README's command blocks as processes",
    "test_cli": "the command line as processes, with simulated runs",
    "test_sim": "whole simulated Sec. V task files",
    "test_sim_spec": "simulated robots built from their specs",
    "test_robot_tasks": "every robot's simulated task files",
    "test_faults": "every fault task file, simulated",
    "test_teleop": "simulated teleoperation sessions",
    "test_teleop_auto": "simulated Sec. VI sessions",
    "test_suggest": "simulated Sec. VI sessions",
    "test_stations": "simulated sessions over lossy links",
    "test_honest_result": "simulated runs that must fail",
    "test_authoring": "robots written from URDFs and their generated task files, simulated",
}


#: The modules that run on the wall clock: ``make test`` runs them one at a time at normal
#: priority while the rest of the suite runs at the lowest (tests/run_suite.py), because a
#: busy CPU makes their 10 ms ticks late.
REALTIME_MODULES = {
    "test_two_stations": "two stations over Zenoh in real time",
    "test_impaired_link": "real-time stations over an impaired mutual-TLS link",
    "test_viz_live": "a live viewer paced by the wall clock",
    "test_viz": "a browser on live runs",
    "test_dial": "a browser",
    "test_foxglove": "a live WebSocket server",
}


def _module_fixture_group(item: pytest.Item, module: str) -> str | None:
    """The module's name when the item uses a module-scoped fixture of its own module, so that
    pytest-xdist (``--dist loadgroup``) runs that module on one worker and builds the fixture once."""
    defs = getattr(getattr(item, "_fixtureinfo", None), "name2fixturedefs", {})
    for fixturedefs in defs.values():
        for d in fixturedefs:
            if getattr(d, "scope", None) == "module" and module in str(getattr(d, "baseid", "")):
                return module
    return None


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        module = item.module.__name__.rpartition(".")[2] if item.module is not None else ""
        if module in SLOW_MODULES or module in REALTIME_MODULES:
            item.add_marker(pytest.mark.slow)
        if module in REALTIME_MODULES:
            item.add_marker(pytest.mark.realtime)
        group = _module_fixture_group(item, module)
        if group is not None:
            item.add_marker(pytest.mark.xdist_group(group))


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
