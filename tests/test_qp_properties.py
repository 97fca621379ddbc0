"""Property tests: 10,000 random ticks near the limits with oversized commands, both modes.

Never non-finite, never outside the velocity limits, one Euler step never outside the position
limits. 8,000 ticks in a seeded sweep (fast), 2,000 more drawn by hypothesis.
"""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import qpctrl

MODES = (qpctrl.Mode.COOPERATIVE, qpctrl.Mode.REDUNDANCY)


def _check(robot, ctrl, q, tick):
    qd = tick.qdot
    assert qd.shape == (14,) and np.all(np.isfinite(qd))
    assert np.all(np.abs(qd) <= robot.velocity_limit * (1 + 1e-12))
    q1 = q + ctrl.dt * qd
    assert np.all(q1 >= robot.lower - 1e-12) and np.all(q1 <= robot.upper + 1e-12)


def _near_limits(robot, rng):
    q = rng.uniform(robot.lower, robot.upper)
    pick = rng.random(14) < 0.4  # push ~40 % of the joints to within 1 mrad of a limit
    side = rng.random(14) < 0.5
    edge = np.where(side, robot.upper - rng.uniform(0, 1e-3, 14), robot.lower + rng.uniform(0, 1e-3, 14))
    return np.where(pick, edge, q)


def test_seeded_sweep_near_limits(robot):
    """Half the ticks on the default controller, half with DAQP alone (direct_solve=False)."""
    rng = np.random.default_rng(0)
    ctrls = (qpctrl.Controller(robot), qpctrl.Controller(robot, direct_solve=False))
    statuses = {s: 0 for s in qpctrl.Status}
    paths: dict[str, int] = {}
    for k in range(8000):
        q = _near_limits(robot, rng)
        ctrl = ctrls[(k // 2) % 2]
        if k % 50 == 0:
            ctrl.reset(keep_warm_start=True)
        cmd = qpctrl.Command(MODES[k % 2], rng.normal(0, 3.0, 6),
                             np.clip(rng.normal(0, 10.0, 2), -150.0, 150.0))
        tick = ctrl.step(q, cmd)
        _check(robot, ctrl, q, tick)
        statuses[tick.status] += 1
        path = tick.solver.path.removesuffix("+polish")  # (level 1 made exact after DAQP)
        paths[path] = paths.get(path, 0) + 1
    assert statuses[qpctrl.Status.DEGRADED] > 1000  # the commands really are oversized
    # every path occurs: the direct solve, DAQP, and the degraded two stages on both
    for path in ("direct", "native-hierarchy", "direct+bounded-lsq", "native-hierarchy+bounded-lsq"):
        assert paths.get(path, 0) > 100, paths


@settings(max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), mode=st.sampled_from(MODES),
       scale=st.floats(0.0, 100.0), wrench=st.booleans())
def test_hypothesis_ticks(robot, seed, mode, scale, wrench):
    rng = np.random.default_rng(seed)
    ctrl = _CTRL.setdefault("c", qpctrl.Controller(robot))
    q = _near_limits(robot, rng)
    w = rng.normal(0, 200.0, (2, 6)) if wrench else None
    rates = np.clip(rng.normal(0, scale, 2), -199.0, 199.0)  # beyond 200 rad/s is refused
    tick = ctrl.step(q, qpctrl.Command(mode, rng.normal(0, scale, 6), rates), w)
    _check(robot, ctrl, q, tick)


@settings(max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(q=st.lists(st.floats(-1.0, 1.0), min_size=14, max_size=14),
       twist=st.lists(st.floats(-500.0, 500.0), min_size=6, max_size=6),  # within 100x reach
       rates=st.lists(st.floats(-199.0, 199.0), min_size=2, max_size=2),
       mode=st.sampled_from(MODES))
def test_hypothesis_arbitrary_inputs(robot, q, twist, rates, mode):
    """Positions anywhere in the limits (scaled from [-1, 1]) and huge commands."""
    u = np.asarray(q)
    qv = 0.5 * (robot.lower + robot.upper) + 0.5 * u * (robot.upper - robot.lower)
    ctrl = _CTRL.setdefault("c", qpctrl.Controller(robot))
    tick = ctrl.step(qv, qpctrl.Command(mode, twist, tuple(rates)))
    _check(robot, ctrl, qv, tick)


_CTRL: dict[str, qpctrl.Controller] = {}
