"""The common tick in one compiled call (qpctrl.qp.tick_kernel) against the same tick made from
its parts (state update, build_problem, direct solve): the same bits, tick after tick."""

from __future__ import annotations

import numpy as np
import pytest

import qpctrl
from qpctrl.description import DUAL_SCENE


def _pair(robot):
    fused, parts = qpctrl.Controller(robot), qpctrl.Controller(robot)
    parts._plans = {m: None for m in qpctrl.Mode}  # every tick from the parts
    return fused, parts


def _same(a: qpctrl.Tick, b: qpctrl.Tick) -> None:
    assert a.qdot.tobytes() == b.qdot.tobytes()
    assert a.status == b.status and a.level_residuals == b.level_residuals
    assert a.degraded_level_name == b.degraded_level_name and a.solver == b.solver


@pytest.mark.parametrize("name", ["dual_pa10", "dual_panda_rail"])
def test_fused_tick_is_the_parts_tick(name):
    try:
        robot = qpctrl.load_robot(name)
    except qpctrl.ModelError:
        pytest.skip(f"{name} needs the robots extra")
    fused, parts = _pair(robot)
    q = np.array(robot.nominal_q if robot.nominal_q is not None else DUAL_SCENE.nominal_q)
    rng = np.random.default_rng(3)
    kinds = {"direct": 0, "other": 0}
    for i in range(400):
        mode = (qpctrl.Mode.REDUNDANCY, qpctrl.Mode.COOPERATIVE)[(i // 50) % 2]
        twist = rng.normal(size=6) * 0.02 if mode is qpctrl.Mode.COOPERATIVE else None
        if i % 100 >= 90:  # level 1 out of reach: the fused call writes, the back-end answers
            twist = np.array([0.0, 0.0, 2.0, 0.0, 0.0, 0.0])
            mode = qpctrl.Mode.COOPERATIVE
        cmd = qpctrl.Command(mode, twist, tuple(rng.normal(size=2) * 0.3))
        wrenches = rng.normal(size=(2, 6)) if i % 3 == 0 else None
        reuse = i % 7 == 0
        if reuse:  # a loop that read the state first (the slave station does)
            fused.state_at(q)
            parts.state_at(q)
        a = fused.step(q, cmd, wrenches, reuse_state=reuse)
        b = parts.step(q, cmd, wrenches, reuse_state=reuse)
        _same(a, b)
        assert fused._coop.state.tobytes() == parts._coop.state.tobytes()
        assert fused.state.J_full.tobytes() == parts.state.J_full.tobytes()
        kinds["direct" if a.solver.path == "direct" else "other"] += 1
        q = q + fused.dt * a.qdot
    assert fused._plans[qpctrl.Mode.REDUNDANCY] is not None  # the fused call did run
    assert kinds["direct"] > 300 and kinds["other"] > 0, kinds


@pytest.mark.parametrize("kw, rates", [({}, (-1.0, 0.0)),  # arm 1's forearm into the object
                                       ({"minimum": 0.16, "detection": 0.25}, (-1.0, 1.0))])
def test_fused_tick_with_collision_rows_is_the_parts_tick(kw, rates):
    """S3 swings into the object (the rows bind, the exact lines solve answers) or the elbows
    together (level 1 out of reach beside the rows: DAQP answers): the one compiled call with
    the collision rows against the parts, tick by tick, the binding rows' report included."""
    robot = qpctrl.load_robot("dual_pa10")
    fused, parts = (qpctrl.Controller(robot, collision=qpctrl.qp.CollisionAvoidance(
        0.001, robot, **kw)) for _ in range(2))
    parts._plans = dict.fromkeys(qpctrl.Mode)
    q = np.array(DUAL_SCENE.nominal_q)
    cmd = qpctrl.Command(qpctrl.Mode.REDUNDANCY, None, rates)
    paths = set()
    for i in range(2200):  # (the forearm reaches the object after about 1600 ticks)
        wrenches = np.zeros((2, 6)) if i % 4 == 0 else None
        a, b = fused.step(q, cmd, wrenches), parts.step(q, cmd, wrenches)
        _same(a, b)
        assert a.binding_rows == b.binding_rows
        assert fused.collision.last_distance == parts.collision.last_distance
        paths.add(a.solver.path)
        q = q + fused.dt * a.qdot
    assert len(fused._plans[qpctrl.Mode.REDUNDANCY]) > 20  # the call with the rows did run
    assert "inequality-rows" in paths



def test_set_internal_force_skips_only_the_same_bits():
    """A station sets the setpoint every tick: the same six floats change nothing (the params
    object stays); another value, another sign of zero or a bad one goes through validation."""
    ctrl = qpctrl.Controller(qpctrl.load_robot("dual_pa10"))
    p0 = ctrl.params
    ctrl.set_internal_force(np.array(p0.internal_force, dtype=float))
    assert ctrl.params is p0
    ctrl.set_internal_force(np.array([40.0, 0.0, 0.0, 0.0, 0.0, 0.0]))
    assert ctrl.params is not p0 and ctrl.params.internal_force[0] == 40.0
    p1 = ctrl.params
    ctrl.set_internal_force(np.array([40.0, -0.0, 0.0, 0.0, 0.0, 0.0]))  # -0.0: validated
    assert ctrl.params is not p1 and np.signbit(ctrl.params.internal_force[1])
    with pytest.raises(qpctrl.InvalidInput, match="internal_force"):
        ctrl.set_internal_force(np.array([np.nan, 0.0, 0.0, 0.0, 0.0, 0.0]))
    with pytest.raises(qpctrl.InvalidInput, match="internal_force"):
        ctrl.set_internal_force(np.zeros(5))
