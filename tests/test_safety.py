"""The rehearsal check: a clean self-motion passes; each kind of danger is refused with a reason."""

from __future__ import annotations

import numpy as np
import pytest

from qpctrl import InvalidInput
from qpctrl.cooperative import nominal_object_pose
from qpctrl.description import DUAL_SCENE
from qpctrl.safety import check_path, point_box_distance, segment_distance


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


def _at_limit(robot, path: np.ndarray, k: int, side: str):
    """A copy of ``robot`` whose joint k has a limit exactly at the path's first sample."""
    r = robot.copy()
    r.lower, r.upper = r.lower.copy(), r.upper.copy()
    if side == "upper":
        r.upper[k] = path[0, k]
    else:
        r.lower[k] = path[0, k]
    return r


def test_a_stop_at_a_limit_can_be_left_but_not_deepened(robot) -> None:
    """A carry that leaves a joint at its limit (margin 0, under the 2 deg required): the path
    along which that joint moves away from the limit is accepted, the same path the other way
    (deeper) is refused, naming the joint and the limit; before, both were refused at sample 0."""
    path = self_motion_path(robot, 1, 100)  # arm 2's S3 (column 9) rising
    assert path[-1, 9] - path[0, 9] > 0.05
    deeper = _at_limit(robot, path, 9, "upper")  # S3 rising goes past the upper limit
    away = _at_limit(robot, path, 9, "lower")    # S3 rising leaves the lower limit
    pose = nominal_object_pose()
    ok = check_path(away, path, pose)
    assert ok.ok, ok.summary()
    assert ok.min_joint_margin == pytest.approx(0.0, abs=1e-12)  # the start, still reported
    bad = check_path(deeper, path, pose)
    assert not bad.ok
    (why,) = [r for r in bad.reasons if "limit" in r]
    assert "l_S3 goes deeper towards its upper limit" in why and "at sample 1" in why, why
    # a joint already beyond its limit (a servo overshoot, margin < 0) may come back, not go on
    over = away.copy()
    over.lower = away.lower.copy()
    over.lower[9] += 1e-4
    assert check_path(over, path, pose).ok
    # a joint that starts clear still needs the full margin
    far = _at_limit(robot, path, 9, "upper")
    far.upper[9] = path[0, 9] + np.radians(5.0)  # 5 deg above the start: reached within the path
    assert path[-1, 9] > far.upper[9] - np.radians(2.0)
    report = check_path(far, path, pose)
    assert not report.ok and any("comes within" in r and "l_S3" in r for r in report.reasons)


def test_the_self_motion_map_opens_the_way_out_of_a_limit(robot) -> None:
    """The suggestion's map (qpctrl.selfmotion) judges limits as the rehearsal does: at a stop
    with arm 2's S3 at its upper limit, the self-motion that lowers S3 is reachable, the one
    that raises it is not, and a goal it cannot reach is answered with what ends it."""
    from qpctrl.selfmotion import self_motion_ends, self_motion_map, suggest_target

    q = np.array(DUAL_SCENE.nominal_q)
    r = robot.copy()
    r.upper = r.upper.copy()
    r.upper[9] = q[9]
    smap = self_motion_map(r, q, 1, "S3")
    reach = smap.angle[smap.reachable] - smap.angle[smap.index]
    assert reach.min() < -0.5 and reach.max() <= 1e-9, (reach.min(), reach.max())
    ends = self_motion_ends(r, smap)
    assert any("l_S3 reaches its upper limit" in e for e in ends), ends
    _, message = suggest_target(smap, 10.0, r)  # no w of 10: says why, naming the limit
    assert "no reachable self-motion" in message and "l_S3 reaches its upper limit" in message
    # the path to a reachable sample passes the rehearsal check
    i = int(np.flatnonzero(smap.reachable)[0])
    assert check_path(r, smap.path_to(i), None).ok
