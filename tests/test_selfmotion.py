"""The self-motion map: closed form against continuation, the hand held, best() and the two stops."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest
from conftest import random_configurations

import qpctrl
from qpctrl import InvalidInput, SingularFamily
from qpctrl.cooperative import cooperative_kinematics, nominal_grasp
from qpctrl.description import DUAL_SCENE
from qpctrl.safety import SafetyLimits, check_path
from qpctrl.selfmotion import (
    _SKELETON,
    REDUNDANT_CANDIDATES,
    _clearances,
    _object_half_sizes,
    skeleton_radii,
)

# The stop configurations (both arms, r_S1..r_W2 then l_S1..l_W2 [rad]): the row of out/<task>/log.npz
# where `phase` first turns from COOPERATIVE to HOLD, column `q_virtual`. Obtained by running the
# shipped task files with `[teleop] duration` cut to 9 s (demo) and 5 s (shoulder) so that the runs
# end just after the stop: `qpctrl run <copy of tasks/singularity_avoidance.toml> --out ...` at
# commit 61eb730 (HOLD at t = 10.07 s, w = 0.1588 / 0.0999) and likewise for
# tasks/singularity_avoidance_shoulder.toml (HOLD at t = 5.78 s, w = 0.1429 / 0.0998).
DEMO_STOP = np.array([
    -0.03418491862416802, 0.3153568193114031, 0.31031731819188973, 1.3634978267744056,
    1.501424593873764, 1.3013592392779347, -1.6677936659213661,
    0.7618236132375649, 0.8197285168446747, -0.10607817383966334, 0.594594659004471,
    -1.6252026258013954, 2.261925216646242, 1.3641027024776495])
SHOULDER_STOP = np.array([
    -0.49110027850464305, 0.11682338971793495, 0.10156791093645715, 1.5881786142374255,
    1.5043901274278468, 1.9557805922015237, -1.7150177179588273,
    1.5398295036531306, 0.522694278653962, -1.5720660923927017, 1.5881789785700156,
    -1.0486198401948579, 1.530052439469054, 1.5852171095401577])
ONE_DEG = math.radians(1.0)


def _hand_errors(robot, smap, q_stop):
    """Largest position [m] and rotation [rad] error of the arm's hand over all samples."""
    T0 = robot.frame_poses(q_stop, "hand")[smap.arm]
    dp = dr = 0.0
    for i in range(len(smap)):
        T = robot.frame_poses(smap.configuration(i), "hand")[smap.arm]
        dp = max(dp, float(np.linalg.norm(T[:3, 3] - T0[:3, 3])))
        dr = max(dr, float(np.linalg.norm(pin.log3(T0[:3, :3].T @ T[:3, :3]))))
    return dp, dr


def _one_arm_random(robot, n, seed):
    """Random configurations of arm 1 (w >= 0.05, inside the limits), arm 2 at the nominal pose."""
    qs = random_configurations(robot, n, seed=seed, min_w=0.05, margin=0.1)
    qs[:, 7:] = np.array(DUAL_SCENE.nominal_q)[7:]
    return qs


@pytest.fixture(scope="module")
def random_maps(robot):
    qs = _one_arm_random(robot, 6, seed=3)
    return [(q, qpctrl.self_motion_map(robot, q, 0, check_object=False)) for q in qs]


@pytest.fixture(scope="module")
def stop_maps(robot):
    return {name: qpctrl.self_motion_map(robot, q, 1) for name, q in
            (("demo", DEMO_STOP), ("shoulder", SHOULDER_STOP))}


def test_every_sample_holds_the_hand_pose_and_has_the_robots_w(robot, random_maps, stop_maps):
    cases = list(random_maps) + [(DEMO_STOP, stop_maps["demo"]), (SHOULDER_STOP, stop_maps["shoulder"])]
    for q, m in cases:
        assert m.method == "closed_form"
        dp, dr = _hand_errors(robot, m, q)
        assert dp < 1e-9 and dr < 1e-9, (dp, dr)
        w = np.array([robot.manipulability(m.configuration(i))[m.arm] for i in range(len(m))])
        assert np.max(np.abs(w - m.w)) < 1e-9
        np.testing.assert_allclose(m.q[m.index], q[7 * m.arm: 7 * m.arm + 7], atol=1e-12)
        assert np.max(np.linalg.norm(np.diff(m.q, axis=0), axis=1)) <= ONE_DEG * 1.001
        assert np.all(np.abs(m.q[:, 3] - q[7 * m.arm + 3]) < 1e-12)  # E1 never moves
        np.testing.assert_array_equal(m.angle, m.q[:, 2])


def test_reachable_range_agrees_with_an_independent_continuation(robot, random_maps, stop_maps):
    cases = list(random_maps) + [(DEMO_STOP, stop_maps["demo"]), (SHOULDER_STOP, stop_maps["shoulder"])]
    nontrivial = turning = 0
    for q, m in cases:
        obj = m.arm == 1  # the stop maps check the object as well
        ref = qpctrl.self_motion_map(robot, q, m.arm, method="continuation", check_object=obj)
        assert ref.method == "continuation"
        lo, hi = m.reachable_range()
        rlo, rhi = ref.reachable_range()
        assert abs(lo - rlo) <= ONE_DEG and abs(hi - rhi) <= ONE_DEG, ((lo, hi), (rlo, rhi))
        assert abs(m.w[m.reachable].max() - ref.w[ref.reachable].max()) < 2e-3
        dp, dr = _hand_errors(robot, ref, q)
        assert dp < 1e-9 and dr < 1e-9
        nontrivial += int(m.reachable.sum() > 20)
        run = np.flatnonzero(m.reachable)
        turning += int(any(run[0] < t < run[-1] for t in m.turning_points()))
    assert nontrivial >= 5
    assert turning >= 1  # some reachable ranges pass a turning point of S3 (and agree)


def test_clearance_is_conservative_against_the_rehearsal_checks(robot, stop_maps):
    """The map's skeleton capsules stand in for the model's collision bodies: along the stop's
    self-motion their gap is never more than the rehearsal check's exact one (coal, the model's
    cylinders) and within 5 cm of it; on arbitrary configurations at most 2.5 cm more (the joint
    housings, short cylinders across the arm, stick out of it: the shoulder by hypot(0.07, 0.075)
    - 0.08 = 2.3 cm) and at most
    10 cm less (the skeleton's hand capsule runs on to the grip point, where the PA10 model has no
    collision body)."""
    m = stop_maps["demo"]
    g = nominal_grasp(robot)
    T = cooperative_kinematics(robot.kinematics(DEMO_STOP), g).world_T_object.copy()
    for i in np.linspace(0, len(m) - 1, 25).astype(int):
        rep = check_path(robot, m.configuration(i)[None], T)
        assert m.clearance[i] <= rep.min_clearance + 1e-9
        assert rep.min_clearance - m.clearance[i] < 0.05
    # the batched capsule distances on arbitrary (colliding, far-apart) configurations
    qs = random_configurations(robot, 30, seed=5, min_w=0.0)
    pts = np.array([robot.skeleton_points(q) for q in qs])
    got = _clearances(pts, T, skeleton_radii(robot), _object_half_sizes(robot))
    want = np.array([check_path(robot, q[None], T).min_clearance for q in qs])
    assert np.all(got - want < 0.025), (got - want).max()
    assert np.all(want - got < 0.10), (want - got).max()  # the hand segment reaches the grip point
    # and the skeleton capsules' gap from coal's capsule distances: exact arm-arm; arm-object
    # from 12 points along each segment, so never less and (1-Lipschitz) at most half a spacing
    # (2.2 cm on the 0.48 m forearm) more
    exact = np.array([_skeleton_gap(robot, p, T) for p in pts])
    assert np.all(got >= exact - 1e-6) and np.all(got - exact < 0.022), (got - exact).max()
    arm_arm = np.array([_skeleton_gap(robot, p, None) for p in pts])
    np.testing.assert_allclose(_clearances(pts, None, skeleton_radii(robot),
                                           _object_half_sizes(robot)), arm_arm, atol=1e-6)


def _skeleton_gap(robot, pts, T):
    """The skeleton capsules' smallest gap (arm-arm, arm-object) from coal, for one (2, 6, 3)."""
    import coal

    radii = skeleton_radii(robot)
    req, res = coal.DistanceRequest(), coal.DistanceResult()

    def capsule(arm, k):
        a, b = pts[arm, _SKELETON[k][0]], pts[arm, _SKELETON[k][1]]
        z = (b - a) / np.linalg.norm(b - a)
        x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
        x /= np.linalg.norm(x)
        R = np.column_stack([x, np.cross(z, x), z])
        return coal.Capsule(radii[arm, k], np.linalg.norm(b - a)), coal.Transform3s(R, (a + b) / 2)

    best = np.inf
    for i in range(4):
        for j in range(4):
            if i == 3 and j == 3:
                continue
            res.clear()
            best = min(best, coal.distance(*capsule(0, i), *capsule(1, j), req, res))
    if T is None:
        return best
    box = coal.Box(*(2 * _object_half_sizes(robot)))
    for arm in range(2):
        for i in range(3):
            res.clear()
            best = min(best, coal.distance(*capsule(arm, i), box,
                                           coal.Transform3s(T[:3, :3], T[:3, 3]), req, res))
    return best


def test_limit_margin_and_reachable_are_consistent(random_maps, stop_maps, robot):
    for _, m in list(random_maps) + [(None, v) for v in stop_maps.values()]:
        lo, hi = robot.lower[7 * m.arm: 7 * m.arm + 7], robot.upper[7 * m.arm: 7 * m.arm + 7]
        inside = np.all((m.q >= lo) & (m.q <= hi), axis=1)
        assert np.array_equal(inside, m.limit_margin >= 0)
        run = np.flatnonzero(m.reachable)
        assert m.index in run and np.all(np.diff(run) == 1)  # one run through the current sample
        blocked = m.blocked_by_limits | m.blocked_by_collision
        inner = np.setdiff1d(run, [m.index])
        assert not np.any(blocked[inner])
        for end in (run[0] - 1, run[-1] + 1):  # the run stops at a blocked sample (or the end)
            if 0 <= end < len(m):
                assert blocked[end]


def test_best_properties(random_maps, stop_maps):
    for _, m in list(random_maps) + [(None, v) for v in stop_maps.values()]:
        top = m.w[m.reachable].max()
        assert m.best(top + 1e-6) is None
        d = m.path_length()
        for goal in np.linspace(0.02, top, 7):
            i = m.best(goal)
            assert i is not None
            assert m.reachable[i] and m.w[i] >= goal
            ok = m.reachable & (m.w >= goal)
            assert d[i] <= d[ok].min() + 0.5 * m.length / (len(m) - 1) + 1e-12
    with pytest.raises(InvalidInput, match="w_goal"):
        stop_maps["demo"].best(-0.1)


def test_demo_stop_cannot_reach_015_but_the_shoulder_stop_can(robot, stop_maps):
    demo, shoulder = stop_maps["demo"], stop_maps["shoulder"]
    assert demo.family is SingularFamily.A
    assert shoulder.family is SingularFamily.B_MINUS
    assert demo.best(0.15) is None
    assert demo.w[demo.reachable].max() < 0.15
    q, msg = qpctrl.suggest_target(demo, 0.15)
    assert q is None
    assert "family A" in msg and "elbow stretched" in msg and "other arm" in msg
    i = shoulder.best(0.15)
    assert i is not None
    q, msg = qpctrl.suggest_target(shoulder, 0.15)
    assert q is not None and "arm 2 S3" in msg
    assert robot.manipulability(q)[1] >= 0.15
    T0, T = robot.frame_poses(SHOULDER_STOP, "hand"), robot.frame_poses(q, "hand")
    assert np.max(np.abs(T - T0)) < 1e-9  # both hands where they were
    np.testing.assert_array_equal(q[:7], SHOULDER_STOP[:7])


def test_auto_redundant_joint(robot):
    for q in (DEMO_STOP, SHOULDER_STOP):
        choice = qpctrl.auto_redundant_joint(robot, q, 1, 0.15)
        assert choice.joint in REDUNDANT_CANDIDATES
        assert set(choice.best_w) == set(REDUNDANT_CANDIDATES)
        assert choice.joint in choice.reason and "arm 2" in choice.reason
        if any(choice.reaches_goal.values()):
            assert choice.reaches_goal[choice.joint]
        else:
            assert choice.best_w[choice.joint] == max(choice.best_w.values())
        # a joint's drivable w never exceeds what the self-motion itself reaches
        m = qpctrl.self_motion_map(robot, q, 1)
        assert max(choice.best_w.values()) <= m.w[m.reachable].max() + 1e-12
    # "reaches the goal" means: driving that joint alone (monotone in it) gets to w >= goal
    for q, arm in ((SHOULDER_STOP, 0), (SHOULDER_STOP, 1), (DEMO_STOP, 0)):
        choice = qpctrl.auto_redundant_joint(robot, q, arm, 0.15)
        for name in REDUNDANT_CANDIDATES:
            m = qpctrl.self_motion_map(robot, q, arm, joint=name)
            found = False
            for direction in (1, -1):
                i, prev_step = m.index, 0.0
                while 0 <= i + direction < len(m) and m.reachable[i + direction]:
                    d = m.angle[i + direction] - m.angle[i]
                    if prev_step and d * prev_step < 0:
                        break  # the joint turns back here
                    prev_step = d if d else prev_step
                    i += direction
                    if m.w[i] >= 0.15:
                        found = True
                        break
            found = found or m.w[m.index] >= 0.15
            assert found == choice.reaches_goal[name], (arm, name)
    demo = qpctrl.auto_redundant_joint(robot, DEMO_STOP, 1, 0.15)
    assert not any(demo.reaches_goal.values()) and "family A" in demo.reason
    with pytest.raises(InvalidInput, match="E1"):
        qpctrl.auto_redundant_joint(robot, DEMO_STOP, 1, 0.15, candidates=("S3", "E1"))


def test_auto_redundant_joint_ties_go_by_authority(robot, stop_maps):
    """At the shoulder stop S1, S2, S3 and E2 all reach w = 0.12 after the same self-motion; the
    preferred S3 is kept (it turns 0.12 rad on the way, over half of the most, 0.15); without S3
    the joint that turns the most wins, never S1, which turns 0.02 rad (driving it at a given
    rate would race the rest of the arm)."""
    m = stop_maps["shoulder"]
    c = qpctrl.auto_redundant_joint(robot, SHOULDER_STOP, 1, 0.12)
    assert c.joint == "S3" and all(c.reaches_goal[n] for n in ("S1", "S2", "S3", "E2"))
    # the travel is the joint's own change between the current sample and the target
    ok = np.flatnonzero(m.reachable & (m.w >= 0.12))
    i = int(ok[np.argmin(m.path_length()[ok])])
    for n in REDUNDANT_CANDIDATES:
        jj = qpctrl.robot.JOINTS.index(n)
        if c.reaches_goal[n]:
            assert c.travel[n] == pytest.approx(abs(m.q[i, jj] - m.q[m.index, jj]), abs=1e-12)
    assert c.travel["S1"] < 0.25 * c.travel["S3"] < 0.25 * max(c.travel.values())
    other = qpctrl.auto_redundant_joint(robot, SHOULDER_STOP, 1, 0.12,
                                        candidates=("S1", "S2", "E2", "W1", "W2"))
    tied = [n for n in ("S1", "S2", "E2") if other.reaches_goal[n]]
    assert other.joint == max(tied, key=lambda n: other.travel[n]) and other.joint != "S1"
    assert "turning" in other.reason
    # a preferred joint with under half the authority is not kept (S1), one with over half is
    # (W2 turns 0.077 rad, the most 0.151)
    assert qpctrl.auto_redundant_joint(robot, SHOULDER_STOP, 1, 0.12, prefer="S1").joint == other.joint
    assert qpctrl.auto_redundant_joint(robot, SHOULDER_STOP, 1, 0.12, prefer="W2").joint == "W2"


def test_other_redundant_joint_same_manifold(robot, stop_maps):
    m = qpctrl.self_motion_map(robot, SHOULDER_STOP, 1, joint="W1")
    np.testing.assert_allclose(m.q, stop_maps["shoulder"].q, atol=1e-12)
    np.testing.assert_array_equal(m.angle, m.q[:, 5])


@pytest.mark.parametrize("kwargs, match", [
    ({"joint": "E1"}, "E1"), ({"joint": "S9"}, "accepted values"), ({"arm": 2}, "arm must be"),
    ({"step": -1.0}, "step"), ({"step": 0.5}, "step"), ({"method": "magic"}, "method"),
    ({"q": np.zeros(7)}, "shape"), ({"world_T_object": np.eye(3)}, "world_T_object"),
    ({"q": np.concatenate([SHOULDER_STOP[:10], [0.0], SHOULDER_STOP[11:]])}, "family A"),
])
def test_bad_input_names_the_field(robot, kwargs, match):
    args = {"q": SHOULDER_STOP, "arm": 1, **kwargs}
    with pytest.raises(InvalidInput, match=match):
        qpctrl.self_motion_map(robot, **args)


def test_limits_change_reachable(robot):
    strict = qpctrl.self_motion_map(robot, SHOULDER_STOP, 1, limits=SafetyLimits(clearance=0.3))
    loose = qpctrl.self_motion_map(robot, SHOULDER_STOP, 1, limits=SafetyLimits(clearance=-1.0))
    assert strict.reachable.sum() < loose.reachable.sum()
    assert np.all(loose.clearance[loose.reachable] >= -1.0)


def test_plot_self_motion_writes_a_figure_with_the_blocked_intervals(tmp_path, stop_maps):
    from PIL import Image

    m = stop_maps["shoulder"]
    path = qpctrl.selfmotion.plot_self_motion(m, 0.1, tmp_path / "f" / "map.png", w_goal=0.15)
    img = np.asarray(Image.open(path).convert("RGB")).astype(int)
    assert img.shape[0] > 400 and img.shape[1] > 600
    # the limit (pale red) and collision (pale orange) shadings are drawn, and the magenta star
    pale_red = np.all(np.abs(img - [246, 216, 215]) <= 6, axis=2).sum()
    pale_orange = np.all(np.abs(img - [255, 236, 214]) <= 6, axis=2).sum()
    magenta = np.all(np.abs(img - [255, 64, 217]) <= 30, axis=2).sum()
    assert pale_red > 1000 and pale_orange > 1000 and magenta > 20
    with pytest.raises(InvalidInput, match="threshold"):
        qpctrl.selfmotion.plot_self_motion(m, -1.0, tmp_path / "x.png")


def test_path_to_the_target_passes_the_rehearsal_check(robot, stop_maps):
    m = stop_maps["shoulder"]
    i = m.best(0.15)
    path = m.path_to(i)
    assert len(path) == abs(i - m.index) + 1
    np.testing.assert_array_equal(path[0], SHOULDER_STOP)
    np.testing.assert_array_equal(path[-1], m.configuration(i))
    assert np.max(np.linalg.norm(np.diff(path, axis=0), axis=1)) <= ONE_DEG * 1.001
    g = nominal_grasp(robot)
    T = cooperative_kinematics(robot.kinematics(SHOULDER_STOP), g).world_T_object.copy()
    report = check_path(robot, path, T)
    assert report.ok, report.summary()
    # and a path into a blocked part is refused by the same check
    blocked = np.flatnonzero(m.blocked_by_collision)
    far = int(blocked[np.argmin(np.abs(blocked - m.index))])
    assert not check_path(robot, m.path_to(far), T).ok
    with pytest.raises(InvalidInput, match="sample index"):
        m.path_to(len(m))


def test_a_blocked_stop_is_reported(robot):
    # arm 2 at the shoulder stop with a clearance demand no sample meets: nothing reachable
    m = qpctrl.self_motion_map(robot, SHOULDER_STOP, 1, limits=SafetyLimits(clearance=0.5))
    assert m.reachable.sum() == 1 and m.reachable[m.index]
    assert m.best(0.05) is None or m.best(0.05) == m.index
    q, msg = qpctrl.suggest_target(m, 0.15)
    assert q is None and "current configuration itself" in msg and "refuses" in msg
