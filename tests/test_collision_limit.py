"""Arm–arm and arm–object collision avoidance rows (qpctrl.qp.collision_limit) in every tick.

The distances the tests compare with are coal's, between coal capsules placed from the robot's
own Pinocchio kinematics and a coal box at the object frame: independent of the tick's state
and of the compiled rows' closest-point routines.
"""

from __future__ import annotations

import coal
import numpy as np
import pinocchio as pin
import pytest

import qpctrl
from qpctrl.collision import CollisionGeometry
from qpctrl.cooperative import cooperative_kinematics, nominal_grasp
from qpctrl.description import DUAL_SCENE
from qpctrl.qp import Capsule, CollisionAvoidance, TickState

Q0 = np.array(DUAL_SCENE.nominal_q)
RED = qpctrl.Mode.REDUNDANCY


class Reference:
    """coal distances of every pair the limit checks, at any q (independent of the kernel)."""

    def __init__(self, robot, limit: CollisionAvoidance) -> None:
        self.robot, self.limit = robot, limit
        self.model, _ = robot.full_model()
        self.data = self.model.createData()
        self.grasp = nominal_grasp(robot)
        self.request, self.result = coal.DistanceRequest(), coal.DistanceResult()

    def _capsule(self, c: Capsule) -> tuple[coal.Capsule, coal.Transform3s]:
        M = self.data.oMi[self.model.getJointId(self.robot.arm_joints[c.arm][c.joint])]
        a, b = M.act(c.a), M.act(c.b)
        axis = b - a
        length = float(np.linalg.norm(axis))
        R = np.eye(3)
        if length > 1e-12:  # the capsule's z along the segment
            z = axis / length
            x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
            x /= np.linalg.norm(x)
            R = np.column_stack([x, np.cross(z, x), z])
        return coal.Capsule(c.radius, length), coal.Transform3s(R, (a + b) / 2)

    def distances(self, q: np.ndarray) -> np.ndarray:
        """arm–arm pairs, then arm–object pairs, in the limit's order [m]."""
        pin.forwardKinematics(self.model, self.data, self.robot.full_configuration(q))
        caps = self.limit.capsules
        tips = cooperative_kinematics(self.robot.kinematics(q), self.grasp).world_T_tip
        size = self.limit.object_size
        out = []
        for i, j in self.limit._pairs:
            (g1, T1), (g2, T2) = self._capsule(caps[i]), self._capsule(caps[j])
            self.result.clear()
            out.append(coal.distance(g1, T1, g2, T2, self.request, self.result))
        for i in self.limit._objects:
            g1, T1 = self._capsule(caps[i])
            T = tips[caps[i].arm]
            self.result.clear()
            out.append(coal.distance(g1, T1, coal.Box(*size), coal.Transform3s(T[:3, :3], T[:3, 3]),
                                     self.request, self.result))
        return np.array(out)


def _object_gap(robot, geometry, q):
    """The model's own arm–object distance (cylinders, coal) with the object where the hands are."""
    T = cooperative_kinematics(robot.kinematics(q), nominal_grasp(robot)).world_T_object
    return geometry.clearance(q, T, kinds=["arm-object"]).distance


def test_the_capsules_enclose_the_models_collision_bodies(robot):
    limit = CollisionAvoidance(0.001, robot)
    assert limit.n_pairs == (64 - 1 - 4, 12)  # no first/first link, no hand/hand pair
    geometry = CollisionGeometry(robot)
    ref = Reference(robot, limit)
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = Q0 + rng.uniform(-0.6, 0.6, 14)
        # a capsule encloses its cylinder: never farther than the model's own bodies
        caps = ref.distances(q)
        assert caps[: limit.n_pairs[0]].min() <= geometry.clearance(q, kinds=["arm-arm"]).distance + 1e-9


def test_rows_are_the_distance_rates_by_finite_differences(robot):
    rng = np.random.default_rng(0)
    limit = CollisionAvoidance(0.001, robot, minimum=0.0, detection=10.0)  # every pair has a row
    ctrl = qpctrl.Controller(robot)
    state = TickState(robot, ctrl.cooperative_task.hand_T_tip, limit.point_names)
    ref = Reference(robot, limit)
    checked = 0
    for _ in range(10):
        q = Q0 + rng.uniform(-0.5, 0.5, 14)
        state.update(q)
        G, h = limit.inequalities(state)
        d = ref.distances(q)
        assert G.shape == (len(d), 14) and h.shape == (len(d),)
        np.testing.assert_allclose(h * 0.001 / 0.5, d, atol=1e-8)  # h = gain d / dt
        qdot = rng.normal(size=14)
        eps = 1e-6
        rate = (ref.distances(q + eps * qdot) - ref.distances(q - eps * qdot)) / (2 * eps)
        np.testing.assert_allclose(-G @ qdot, rate, atol=1e-5)  # G = -d'(qdot)
        checked += len(d)
    assert checked == 10 * (59 + 12)


def test_the_rows_keep_the_elbows_apart(robot):
    """S3 turned so that the elbows swing towards each other: without the rows the gap
    falls to ~0.13 m; with a 0.16 m minimum it never goes below it."""
    probe = CollisionAvoidance(0.001, robot, arm_object=False, detection=10.0)
    ref = Reference(robot, probe)

    def run(collision):
        ctrl = qpctrl.Controller(robot, collision=collision)
        q, gaps = Q0.copy(), []
        for k in range(4000):
            tick = ctrl.step(q, qpctrl.Command(RED, None, (-1.0, 1.0)))
            assert np.all(np.isfinite(tick.qdot)) and tick.status is not qpctrl.Status.FAILED
            q = q + ctrl.dt * tick.qdot
            if k % 20 == 0:
                gaps.append(ref.distances(q).min())
        return q, min(gaps)

    q_free, gap_free = run(False)
    limit = CollisionAvoidance(0.001, robot, minimum=0.16, detection=0.25, arm_object=False)
    q_safe, gap_safe = run(limit)
    assert gap_free < 0.14 and gap_safe >= 0.16 - 1e-4, (gap_free, gap_safe)
    assert limit.last_pair == "arm 1 r_link4_0 / arm 2 l_link4_0"  # the elbow housings
    drift = robot.flange_poses(q_safe)[:, :3, 3] - robot.flange_poses(Q0)[:, :3, 3]
    assert np.abs(drift).max() < 1e-4  # the object stays put while the elbows stop


def test_the_rows_keep_the_forearm_off_the_object(robot):
    """Arm 1's S3 at -1 rad/s swings its forearm through the held object (the model's own
    cylinders reach -27 mm: inside it); with the rows on the forearm stops at the 2 cm minimum."""
    geometry = CollisionGeometry(robot, kinds=("arm-object",))

    def run(collision):
        ctrl = qpctrl.Controller(robot, collision=collision)
        q, gaps = Q0.copy(), []
        for k in range(3000):
            tick = ctrl.step(q, qpctrl.Command(RED, None, (-1.0, 0.0)))
            assert tick.status is not qpctrl.Status.FAILED
            q = q + ctrl.dt * tick.qdot
            if k % 25 == 0:
                gaps.append(_object_gap(robot, geometry, q))
        return q, min(gaps), ctrl

    _, gap_free, _ = run(False)
    q_safe, gap_safe, ctrl = run(True)
    assert gap_free < -0.02, gap_free
    assert 0.02 - 2e-4 <= gap_safe < 0.03, gap_safe
    assert ctrl.collision.last_pair == "arm 1 r_link5_0 / object"
    assert ctrl.collision.last_distance == pytest.approx(0.02, abs=2e-4)
    drift = robot.flange_poses(q_safe)[:, :3, 3] - robot.flange_poses(Q0)[:, :3, 3]
    assert np.abs(drift).max() < 1e-4  # a self-motion: the hands and the object stay put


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
    ({"object_size": (0.1, -1.0, 0.1)}, "object_size must be three lengths"),
])
def test_bad_settings(robot, kwargs, match):
    with pytest.raises(ValueError, match=match):
        CollisionAvoidance(0.001, robot, **kwargs)


def test_needs_a_robot_or_capsules():
    with pytest.raises(ValueError, match="needs the robot"):
        CollisionAvoidance(0.001)
    with pytest.raises(ValueError, match="one of each arm"):
        CollisionAvoidance(0.001, capsules=(Capsule("x", 0, 2, (0, 0, 0), (0, 0, 1), 0.1),))
    with pytest.raises(ValueError, match="joint 0..31"):
        Capsule("x", 0, 32, (0, 0, 0), (0, 0, 1), 0.1)
    caps = (Capsule("a", 0, 7, (0, 0, 0), (0, 0, 1), 0.1), Capsule("b", 1, 2, (0, 0, 0), (0, 0, 1), 0.1))
    with pytest.raises(ValueError, match="beyond the arm's 7 joints"):
        CollisionAvoidance(0.001, capsules=caps)  # capsules alone: 7 joints per arm


def test_a_controller_refuses_something_else(robot):
    with pytest.raises(qpctrl.InvalidInput, match="collision must be True, False or"):
        qpctrl.Controller(robot, collision="yes")


def test_segment_box_distance_against_dense_sampling():
    """The compiled segment-box signed distance (exact outside, golden-section inside) against
    the box's signed distance sampled densely along the segment, outside, touching and through."""
    from qpctrl.qp import kernel
    from qpctrl.safety import point_box_distance

    rng = np.random.default_rng(7)
    half = np.array([0.295, 0.1, 0.1])
    ts, cs, cb = np.zeros(8), np.zeros(3), np.zeros(3)
    s = np.linspace(0.0, 1.0, 20001)[:, None]
    inside = 0
    for _ in range(300):
        l0, l1 = rng.uniform(-0.6, 0.6, 3), rng.uniform(-0.6, 0.6, 3)
        d = kernel._segment_box(l0, l1, half, np.inf, ts, cs, cb)
        dense = point_box_distance(l0 + s * (l1 - l0), np.eye(4), half)
        step = np.linalg.norm(l1 - l0) / 20000
        assert dense.min() - step <= d <= dense.min() + 1e-9, (l0, l1, d, dense.min())
        # the witness points: c_seg on the segment, c_box on the box's surface, d apart
        t = np.dot(cs - l0, l1 - l0) / np.dot(l1 - l0, l1 - l0)
        np.testing.assert_allclose(cs, l0 + t * (l1 - l0), atol=1e-9)
        assert abs(np.abs(cb) - half).min() < 1e-12 and np.all(np.abs(cb) <= half + 1e-12)
        assert abs(abs(d) - np.linalg.norm(cs - cb)) < 1e-9
        inside += d < 0
    assert 20 < inside < 280  # both cases exercised
    # far away: a lower bound only when the slack allows it
    far = kernel._segment_box(np.array([2.0, 0, 0]), np.array([2.0, 0.5, 0]), half, 0.1, ts, cs, cb)
    assert 0.1 <= far <= 2.0 - 0.295
