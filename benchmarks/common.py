"""What the benchmarks share: the Sec. VI stops, the self-motion map's cases and the tick timer.

It imports no qpctrl at module level, so ``compare.py``'s worker (run with the tree under test
on ``PYTHONPATH``) times either tree with the same code.
"""

from __future__ import annotations

import gc
import time
from collections.abc import Callable

import numpy as np

# The Sec. VI stops (see tests/test_selfmotion.py for how they were obtained).
DEMO_STOP = [-0.03418491862416802, 0.3153568193114031, 0.31031731819188973, 1.3634978267744056,
             1.501424593873764, 1.3013592392779347, -1.6677936659213661, 0.7618236132375649,
             0.8197285168446747, -0.10607817383966334, 0.594594659004471, -1.6252026258013954,
             2.261925216646242, 1.3641027024776495]
SHOULDER_STOP = [-0.49110027850464305, 0.11682338971793495, 0.10156791093645715,
                 1.5881786142374255, 1.5043901274278468, 1.9557805922015237, -1.7150177179588273,
                 1.5398295036531306, 0.522694278653962, -1.5720660923927017, 1.5881789785700156,
                 -1.0486198401948579, 1.530052439469054, 1.5852171095401577]


def selfmotion_cases(robot, nominal_q, n_random: int) -> list[tuple[str, np.ndarray, int]]:
    """(label, q (14,) [rad], arm) of the map benchmark: the two Sec. VI stops (arm 2), then per
    arm ``n_random`` seeded configurations of that arm inside its limits (0.1 rad in) with
    w >= 0.05, the other arm at ``nominal_q``."""
    cases = [("demo stop, arm 2 (family A)", np.array(DEMO_STOP), 1),
             ("shoulder stop, arm 2 (family B-)", np.array(SHOULDER_STOP), 1)]
    rng = np.random.default_rng(0)
    nominal = np.array(nominal_q)
    for arm in (0, 1):
        sl = robot.arm_slice(arm)
        k = 0
        while k < n_random:
            q = nominal.copy()
            q[sl] = rng.uniform(robot.lower[sl] + 0.1, robot.upper[sl] - 0.1)
            if robot.manipulability(q)[arm] >= 0.05:
                cases.append((f"random, arm {arm + 1}", q, arm))
                k += 1
    return cases


def time_calls(fn: Callable[[], object], n: int, warmup: int = 200) -> np.ndarray:
    """(n,) wall time of each of ``n`` calls of ``fn`` after ``warmup`` untimed ones [us], with
    the garbage collector off while timing."""
    for _ in range(warmup):
        fn()
    out = np.empty(n)
    gc.disable()
    try:
        for i in range(n):
            t0 = time.perf_counter()
            fn()
            out[i] = time.perf_counter() - t0
    finally:
        gc.enable()
    return out * 1e6
