"""Arm–arm collision avoidance rows (qpctrl.qp.collision_limit) in every tick."""

from __future__ import annotations

import numpy as np
import pytest

import qpctrl
from qpctrl.description import DUAL_SCENE
from qpctrl.qp import CollisionAvoidance, TickState
from qpctrl.qp.collision_limit import closest_points

Q0 = np.array(DUAL_SCENE.nominal_q)
RED = qpctrl.Mode.REDUNDANCY
# the capsules' end points in robot.skeleton_points' order: base, shoulder, elbow, wrist, flange, hand
_SKELETON_INDEX = {"S2": 1, "E1": 2, "W1": 3, "hand": 5}


def _gaps(robot, limit, q):
    """Surface gap of every arm–arm capsule pair, from the robot's own kinematics (independent
    of the tick's state and of the compiled rows)."""
    pts = robot.skeleton_points(q)
    out = {}
    for i, c1 in enumerate(limit.capsules):
        for j, c2 in enumerate(limit.capsules):
            if c1.end == "hand" and c2.end == "hand":
                continue
            p, r = closest_points(pts[0, _SKELETON_INDEX[c1.start]], pts[0, _SKELETON_INDEX[c1.end]],
                                  pts[1, _SKELETON_INDEX[c2.start]], pts[1, _SKELETON_INDEX[c2.end]])
            out[(i, j)] = float(np.linalg.norm(p - r)) - c1.radius - c2.radius
    return out


def test_rows_are_the_distance_rates_by_finite_differences(robot):
    rng = np.random.default_rng(0)
    limit = CollisionAvoidance(0.001, minimum=0.0, detection=10.0)  # every pair has a row
    ctrl = qpctrl.Controller(robot)
    state = TickState(robot, ctrl.cooperative_task.hand_T_tip, limit.point_names)
    checked = 0
    for _ in range(20):
        q = Q0 + rng.uniform(-0.5, 0.5, 14)
        state.update(q)
        G, h = limit.inequalities(state)
        gaps = _gaps(robot, limit, q)
        assert G.shape == (len(gaps), 14) and h.shape == (len(gaps),)
        np.testing.assert_allclose(h, 0.5 * np.array(list(gaps.values())) / 0.001, rtol=1e-9)
        qdot = rng.normal(size=14)
        eps = 1e-6
        plus, minus = _gaps(robot, limit, q + eps * qdot), _gaps(robot, limit, q - eps * qdot)
        rate = np.array([(plus[k] - minus[k]) / (2 * eps) for k in gaps])
        np.testing.assert_allclose(-G @ qdot, rate, atol=1e-6)  # G = -d'(qdot)
        checked += len(gaps)
    assert checked == 20 * 8


def test_the_rows_keep_the_elbows_apart(robot):
    """S3 turned so that the upper arms swing towards each other: without the rows the gap
    falls to ~0.125 m; with a 0.16 m minimum it never goes below it."""
    def run(collision):
        ctrl = qpctrl.Controller(robot, collision=collision)
        q, gaps = Q0.copy(), []
        for _ in range(4000):
            tick = ctrl.step(q, qpctrl.Command(RED, None, (-1.0, 1.0)))
            assert np.all(np.isfinite(tick.qdot)) and tick.status is not qpctrl.Status.FAILED
            q = q + ctrl.dt * tick.qdot
            gaps.append(min(_gaps(robot, CollisionAvoidance(0.001), q).values()))
        return q, min(gaps)

    q_free, gap_free = run(False)
    limit = CollisionAvoidance(0.001, minimum=0.16, detection=0.25)
    q_safe, gap_safe = run(limit)
    assert gap_free < 0.13 and gap_safe >= 0.16 - 1e-4, (gap_free, gap_safe)
    assert limit.last_pair == "arm 1 upper arm / arm 2 upper arm"
    drift = robot.flange_poses(q_safe)[:, :3, 3] - robot.flange_poses(Q0)[:, :3, 3]
    assert np.abs(drift).max() < 1e-4  # the object stays put while the elbows stop


def test_far_from_contact_the_tick_is_unchanged(robot):
    plain, guarded = qpctrl.Controller(robot), qpctrl.Controller(robot, collision=True)
    cmd = qpctrl.Command(RED, None, (0.1, -0.1))
    a, b = plain.step(Q0, cmd), guarded.step(Q0, cmd)
    assert b.solver.path == "direct" and guarded.collision.last_distance > 0.10
    np.testing.assert_array_equal(a.qdot, b.qdot)
    assert guarded.problem(RED).G.shape == (0, 14)


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"minimum": 0.2, "detection": 0.1}, "minimum < detection"),
    ({"minimum": -0.1}, "minimum < detection"),
    ({"gain": 0.0}, r"gain must be in \(0, 1\]"),
])
def test_bad_settings(kwargs, match):
    with pytest.raises(ValueError, match=match):
        CollisionAvoidance(0.001, **kwargs)


def test_a_controller_refuses_something_else(robot):
    with pytest.raises(qpctrl.InvalidInput, match="collision must be True, False or"):
        qpctrl.Controller(robot, collision="yes")
