"""qpctrl.collision: coal distances between the model's collision bodies and the object box,
against a brute-force check on sampled surface points of the PA10's cylinders."""

from __future__ import annotations

import coal
import numpy as np
import pytest
from scipy.spatial import cKDTree

import qpctrl
from qpctrl.collision import PAIR_KINDS, CollisionGeometry
from qpctrl.spec import package_roots

HAVE_ERD = any((root / "example-robot-data").is_dir() for root in package_roots())


@pytest.fixture(scope="module")
def geometry(robot) -> CollisionGeometry:
    return CollisionGeometry(robot)


def _cylinder_points(shape: coal.Cylinder, T: np.ndarray, n_around: int = 120,
                     n_along: int = 60, n_radial: int = 20) -> np.ndarray:
    """Points on a coal cylinder's surface (axis z, centred), world (N, 3) [m]."""
    r, h = shape.radius, shape.halfLength
    t = np.linspace(0.0, 2 * np.pi, n_around, endpoint=False)
    z = np.linspace(-h, h, n_along)
    side = np.stack([np.outer(np.cos(t), np.ones_like(z)) * r, np.outer(np.sin(t), np.ones_like(z)) * r,
                     np.outer(np.ones_like(t), z)], axis=-1).reshape(-1, 3)
    rho = np.linspace(0.0, r, n_radial)
    disk = np.stack([np.outer(np.cos(t), rho), np.outer(np.sin(t), rho)], axis=-1).reshape(-1, 2)
    caps = np.concatenate([np.column_stack([disk, np.full(len(disk), s * h)]) for s in (-1.0, 1.0)])
    pts = np.concatenate([side, caps])
    return pts @ T[:3, :3].T + T[:3, 3]


def _box_distance(points: np.ndarray, size: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Exact distance of world points (N, 3) to a solid box (edges ``size``) at pose T (0 inside)."""
    local = (points - T[:3, 3]) @ T[:3, :3]
    excess = np.maximum(np.abs(local) - size / 2, 0.0)
    return np.linalg.norm(excess, axis=1)


def _configurations(robot, n, seed):
    rng = np.random.default_rng(seed)
    return [np.clip(robot.nominal_q + rng.uniform(-0.7, 0.7, 14), robot.lower, robot.upper)
            for _ in range(n)]


def test_pa10_bodies_and_pairs(geometry) -> None:
    assert all(name.startswith("r_") for name in geometry.bodies[0])
    assert all(name.startswith("l_") for name in geometry.bodies[1])
    kinds = {k for _, _, k in geometry.pair_names}
    assert kinds == set(PAIR_KINDS)
    # the hand (last joint's bodies) never pairs with the object it holds
    assert not any(a.startswith(("r_link7", "l_link7")) and b == "object"
                   for a, b, _ in geometry.pair_names)
    # the bases are the body; each arm's first link (on its own base) is not checked against it
    assert set(geometry.body) == {"r_base_0", "l_base_0"}
    body_pairs = [(a, b) for a, b, k in geometry.pair_names if k == "arm-body"]
    assert ("r_link2_0", "l_base_0") in body_pairs and ("r_link2_0", "r_base_0") in body_pairs
    assert not any(a.startswith(("r_link1", "l_link1")) for a, _ in body_pairs)


def test_arm_object_distance_matches_brute_force(robot, geometry) -> None:
    """coal's cylinder-box distance against the exact point-box distance of sampled surface
    points: never below coal's (the samples lie on the surface) and within the sampling error."""
    T_obj = robot.world_T_object
    size = robot.object_size
    checked = 0
    for q in _configurations(robot, 6, 0):
        d = geometry.distances(q)
        poses = geometry.body_poses(q)
        for k, (a, _b, kind) in enumerate(geometry.pair_names):
            if kind != "arm-object" or d[k] <= 1e-3:
                continue
            shape = geometry.shape(a)
            if not isinstance(shape, coal.Cylinder):
                continue
            brute = float(_box_distance(_cylinder_points(shape, poses[a]), size, T_obj).min())
            assert brute >= d[k] - 1e-6, (a, brute, d[k])  # coal's GJK tolerance
            assert brute - d[k] < 4e-3, (a, brute, d[k])
            checked += 1
    assert checked > 20


def test_arm_arm_distance_matches_brute_force(robot, geometry) -> None:
    """Cylinder-cylinder pairs against the minimum distance between sampled surface points."""
    checked = 0
    for q in _configurations(robot, 4, 1):
        d = geometry.distances(q)
        poses = geometry.body_poses(q)
        for k, (a, b, kind) in enumerate(geometry.pair_names):
            if kind != "arm-arm" or d[k] <= 1e-3 or k % 5:
                continue
            sa, sb = geometry.shape(a), geometry.shape(b)
            if not (isinstance(sa, coal.Cylinder) and isinstance(sb, coal.Cylinder)):
                continue
            pa = _cylinder_points(sa, poses[a])
            pb = _cylinder_points(sb, poses[b])
            brute = float(cKDTree(pb).query(pa)[0].min())  # every pair of samples, by a k-d tree
            assert brute >= d[k] - 1e-6, (a, b, brute, d[k])
            assert brute - d[k] < 6e-3, (a, b, brute, d[k])
            checked += 1
    assert checked > 10


def test_clearance_is_the_minimum_over_all_pairs(robot, geometry) -> None:
    """The broad phase (bounding spheres) never changes the answer."""
    for q in _configurations(robot, 20, 2):
        d = geometry.distances(q)
        c = geometry.clearance(q)
        k = int(np.argmin(d))
        assert c.distance == pytest.approx(d[k], abs=1e-12)
        assert geometry.pair_names[k][:2] == c.pair and geometry.pair_names[k][2] == c.kind
        assert np.linalg.norm(c.points[0] - c.points[1]) == pytest.approx(abs(c.distance), abs=1e-6)
        arm = geometry.clearance(q, kinds=["arm-arm"])
        assert arm.kind == "arm-arm" and arm.distance >= c.distance


def test_arms_pushed_into_each_other_give_a_negative_distance(robot, geometry) -> None:
    """Swing both arms inwards (S1 towards the other arm, elbows bent): they overlap."""
    q = np.zeros(14)
    q[[1, 8]] = 1.2  # S2: lean forward
    q[0], q[7] = 1.3, -1.3  # S1: arm 1 turns towards +y, arm 2 towards -y
    c = geometry.clearance(q, kinds=["arm-arm"])
    assert c.distance < 0.0


def test_min_distance_along_a_path(robot, geometry) -> None:
    path = np.array(_configurations(robot, 8, 3))
    best = geometry.min_distance_along(path)
    each = [geometry.min_distance(q)[0] for q in path]
    assert best.index == int(np.argmin(each)) and best.distance == pytest.approx(min(each))
    moved = robot.world_T_object.copy()
    moved[2, 3] += 5.0  # the object far above: it cannot be in the closest pair
    assert geometry.clearance(path[0], moved).kind != "arm-object"
    assert geometry.clearance(path[0], moved, kinds=["arm-object"]).distance > 3.0


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"kinds": ["arm-floor"]}, "unknown pair kind 'arm-floor'; accepted values: arm-arm, arm-object, "
                               "arm-body"),
    ({"skip_neighbours": 9}, "skip_neighbours must be an int 0..7"),
    ({"object_size": [0.1, 0.2]}, "object_size"),
    ({"object_size": [0.1, -0.2, 0.3]}, "object_size must be three lengths > 0"),
])
def test_bad_arguments(robot, kwargs, match) -> None:
    with pytest.raises(qpctrl.InvalidInput, match=match):
        CollisionGeometry(robot, **kwargs)


@pytest.mark.skipif(not HAVE_ERD, reason="needs the robots extra (example-robot-data)")
@pytest.mark.parametrize("name", ["dual_panda", "baxter"])
def test_mesh_robots_load_their_collision_geometry(name) -> None:
    robot = qpctrl.load_robot(name)
    geometry = CollisionGeometry(robot)
    assert len(geometry.bodies[0]) >= 7 and len(geometry.bodies[1]) >= 7
    c = geometry.clearance(robot.nominal_q)
    assert c.distance > 0.0, c  # the nominal grasp is collision-free, the body included
    for q in _configurations(robot, 5, 4):
        d = geometry.distances(q)
        assert geometry.clearance(q).distance == pytest.approx(d.min(), abs=1e-12)
