"""The rehearsal check: a clean self-motion passes; each kind of danger is refused with a reason."""

from __future__ import annotations

import numpy as np
import pytest

from qpctrl import InvalidInput
from qpctrl.cooperative import nominal_object_pose
from qpctrl.description import DUAL_SCENE
from qpctrl.teleop.safety import check_path, point_box_distance, segment_distance


def self_motion_path(robot, arm: int, steps: int, step: float = 0.002) -> np.ndarray:
    """Arm's self-motion from the nominal grasp, integrated along the null vector (S3 rising)."""
    q = np.array(DUAL_SCENE.nominal_q)
    sl = robot.arm_slice(arm)
    path = [q.copy()]
    for _ in range(steps):
        n = robot.null_vectors(q)[arm]
        q = q.copy()
        q[sl] += step * n * np.sign(n[2])
        path.append(q)
    return np.array(path)


def test_segment_distance_cases() -> None:
    o, x, y = np.zeros(3), np.array([1.0, 0, 0]), np.array([0, 1.0, 0])
    assert segment_distance(o, x, o + [0, 0, 1], x + [0, 0, 1]) == pytest.approx(1.0)  # parallel
    crossing = segment_distance(o, x, np.array([0.5, -1, 2]), np.array([0.5, 1, 2]))
    assert crossing == pytest.approx(2.0)
    collinear = segment_distance(o, x, np.array([2.0, 0, 0]), np.array([3.0, 0, 0]))
    assert collinear == pytest.approx(1.0)
    assert segment_distance(o, o, y, y) == pytest.approx(1.0)  # points


def test_point_box_distance_signs() -> None:
    T = np.eye(4)
    d = point_box_distance(np.array([[0, 0, 0], [2, 0, 0], [0.5, 0, 0]]), T, np.ones(3) * 0.5)
    np.testing.assert_allclose(d, [-0.5, 1.5, 0.0])


def test_clean_self_motion_is_accepted(robot) -> None:
    path = self_motion_path(robot, 1, 100)
    report = check_path(robot, path, nominal_object_pose())
    assert report.ok, report.summary()
    assert report.max_drift_position < 1e-4
    assert "accepted" in report.summary()


def test_joint_limit_margin_is_refused(robot) -> None:
    path = self_motion_path(robot, 0, 10)
    path[5, 2] = robot.upper[2] - 0.01  # S3 of arm 1 within 0.6 deg of its limit
    report = check_path(robot, path, nominal_object_pose())
    assert not report.ok
    assert any("r_S3" in r and "limit" in r for r in report.reasons)


def test_drift_is_refused(robot) -> None:
    path = self_motion_path(robot, 0, 10)
    path[-1, 3] += 0.01  # the elbow never takes part in a self-motion: the hand moves
    report = check_path(robot, path, nominal_object_pose())
    assert not report.ok
    assert any("arm 1 flange drifts" in r for r in report.reasons)


def test_low_final_manipulability_is_refused(robot) -> None:
    q = np.array(DUAL_SCENE.nominal_q)
    q[10] = 0.02  # arm 2's elbow almost stretched
    report = check_path(robot, np.array([q]), None)
    assert not report.ok
    assert any("arm 2 ends at w" in r for r in report.reasons)


def test_collision_is_refused(robot) -> None:
    q = np.array(DUAL_SCENE.nominal_q)
    q[0] = 1.2  # swing arm 1 towards arm 2
    q[7] = -1.2
    report = check_path(robot, np.array([q]), nominal_object_pose())
    assert not report.ok
    assert any("collision risk" in r for r in report.reasons), report.reasons


def test_bad_path_shape(robot) -> None:
    with pytest.raises(InvalidInput, match=r"\(N, 14\)"):
        check_path(robot, np.zeros((3, 7)))
