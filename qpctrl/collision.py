"""Collision geometry from the robot's own model: arm-arm and arm-object distances (coal).

The geometry is the model's ``<collision>`` elements, read by Pinocchio
(``pinocchio.buildGeomFromUrdfString`` with ``COLLISION``, meshes resolved in the installed
packages), and the held object is a coal box of the scene's size at its pose. Distances come from
coal (``coal.distance``: exact for primitives, GJK/EPA or BVH for meshes); a negative distance is a
penetration depth.

Which pairs are checked:

* ``arm-arm``: every collision body of arm 1 against every one of arm 2. A body belongs to an arm
  when it moves with one of the arm's joints (the gripper's fingers included); bodies fixed to the
  world or to a locked joint outside the arms (a torso, a pedestal, a Panda's base link) are the
  robot's ``body`` and are not checked against the arms.
* ``arm-object``: every arm body that does not move with the arm's last joint (the wrist and the
  hand, which hold the object by design) against the object box.
* ``arm-body``: every arm body not moved by the arm's first joint only (the first link sits on its
  mount by design) against every body of the robot's ``body`` (both arms' bases, a torso, a head,
  a pedestal).

Typical use, by the rehearsal check or anyone else::

    geometry = qpctrl.collision.CollisionGeometry(robot)
    c = geometry.clearance(q)                 # the closest pair at q
    c.distance, c.pair, c.kind, c.points      # [m], (name, name), kind ("arm-arm", ...), (2, 3)
    geometry.min_distance_along(path)         # the closest pair over a (N, 2n) path
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from dataclasses import dataclass

import coal
import numpy as np
import pinocchio as pin

from ._validate import as_finite_array
from .errors import InvalidInput, ModelError
from .robot import DualArm

__all__ = ["Capsule", "Clearance", "CollisionGeometry", "PAIR_KINDS"]

log = logging.getLogger("qpctrl")

PAIR_KINDS = ("arm-arm", "arm-object", "arm-body")


# the arm joints' short names: a capsule on joint k of any arm is carried by the frame of
# TickState point joint_point(k) (the origin of that arm's k-th joint): the PA10's names for the
# first seven, then joint8, joint9, ...
_JOINT_POINTS = ("S1", "S2", "S3", "E1", "E2", "W1", "W2")
MAX_JOINT = 32  # a capsule's joint index is below this


def joint_point(k: int) -> str:
    """The TickState point carrying a capsule on joint k (0-based) of an arm."""
    return _JOINT_POINTS[k] if k < len(_JOINT_POINTS) else f"joint{k + 1}"


class Capsule:
    """A capsule on one arm: the segment [a, b] in the frame of the arm's joint ``joint``
    (0..n-1, which moves it together with the joints before it), and ``radius`` [m].

    ``near_hand``: moved by the arm's last joint (no arm–object pair, no pair with the other
    hand's); ``first_link``: moved by the first joint only (no pair with the other first link).
    """

    __slots__ = ("name", "arm", "joint", "a", "b", "radius", "near_hand", "first_link")

    def __init__(self, name: str, arm: int, joint: int, a: object, b: object, radius: float, *,
                 near_hand: bool = False, first_link: bool = False) -> None:
        if arm not in (0, 1) or not 0 <= int(joint) < MAX_JOINT:
            raise InvalidInput(f"capsule {name!r}: arm must be 0 or 1 and joint 0..{MAX_JOINT - 1}, "
                               f"got arm {arm}, joint {joint}")
        if not float(radius) >= 0.0:
            raise InvalidInput(f"capsule {name!r}: radius must be >= 0 [m], got {radius}")
        self.name, self.arm, self.joint = name, int(arm), int(joint)
        self.a = as_finite_array(a, (3,), f"capsule {name!r} end a")
        self.b = as_finite_array(b, (3,), f"capsule {name!r} end b")
        self.radius = float(radius)
        self.near_hand, self.first_link = bool(near_hand), bool(first_link)

    @property
    def moved_by(self) -> int:
        """How many of the arm's first joints move it."""
        return self.joint + 1

    def __repr__(self) -> str:
        return (f"Capsule({self.name!r}, arm {self.arm + 1}, joint {self.joint}, "
                f"radius {self.radius:.3f} m, length {np.linalg.norm(self.b - self.a):.3f} m)")


@dataclass(frozen=True)
class Clearance:
    """The closest pair of collision bodies at one configuration.

    Attributes:
        distance: signed distance [m] (negative: penetration depth).
        pair: the two bodies' names (arm 1's first for arm-arm; the arm's first for arm-object).
        kind: ``"arm-arm"``, ``"arm-object"`` or ``"arm-body"``.
        points: (2, 3) the nearest points on the two bodies, world [m].
        index: for :meth:`CollisionGeometry.min_distance_along`, the path index; else 0.
    """

    distance: float
    pair: tuple[str, str]
    kind: str
    points: np.ndarray
    index: int = 0


def _fit_segment(shape: coal.CollisionGeometry) -> tuple[np.ndarray, np.ndarray, float]:
    """A capsule enclosing ``shape``: its segment's ends (2 x (3,)) in the shape's frame and its
    radius [m] (see :meth:`CollisionGeometry.capsules`)."""
    if isinstance(shape, coal.Cylinder | coal.Capsule):
        h = float(shape.halfLength)
        return np.array([0.0, 0.0, -h]), np.array([0.0, 0.0, h]), float(shape.radius)
    if isinstance(shape, coal.Sphere):
        return np.zeros(3), np.zeros(3), float(shape.radius)
    if isinstance(shape, coal.Box):
        centre, half = np.zeros(3), np.array(shape.halfSide, dtype=float)
    else:  # a mesh, a convex hull, a cone...: its local bounding box
        shape.computeLocalAABB()
        lo, hi = np.array(shape.aabb_local.min_), np.array(shape.aabb_local.max_)
        centre, half = (lo + hi) / 2, (hi - lo) / 2
    axis = int(np.argmax(half))
    along = np.zeros(3)
    along[axis] = half[axis]
    others = np.delete(half, axis)
    return centre - along, centre + along, float(np.hypot(*others))


class CollisionGeometry:
    """The model's collision bodies of both arms and the held object, and their distances.

    Args:
        robot: the dual arm (any spec or the PA10 URDF).
        object_size: (3,) the object box's edges along its frame's x, y, z [m]; default the
            robot's scene. None with no scene: no arm-object pairs.
        kinds: which pair kinds to check (``PAIR_KINDS`` by default).
        skip_neighbours: also leave out arm-object pairs for the bodies of the last
            ``skip_neighbours`` joints of each arm (default 1: the wrist and the hand).

    Raises:
        ModelError: the model file has no collision geometry, or a mesh cannot be read.
    """

    def __init__(self, robot: DualArm, object_size: object | None = None,
                 kinds: Iterable[str] = PAIR_KINDS, skip_neighbours: int = 1) -> None:
        if not isinstance(robot, DualArm):
            raise InvalidInput(f"robot must be a qpctrl.DualArm, got {type(robot).__name__}")
        kinds = tuple(kinds)
        bad = [k for k in kinds if k not in PAIR_KINDS]
        if bad or not kinds:
            raise InvalidInput(f"unknown pair kind {bad[0] if bad else kinds!r}; accepted values: "
                               f"{', '.join(PAIR_KINDS)}")
        if not isinstance(skip_neighbours, int) or not 0 <= skip_neighbours <= robot.arm_dof:
            raise InvalidInput(f"skip_neighbours must be an int 0..{robot.arm_dof}, got "
                               f"{skip_neighbours!r}")
        self.robot = robot
        model, self._q_full = robot.full_model()
        self._model, self._data = model, model.createData()
        try:
            geom = pin.buildGeomFromUrdfString(model, robot.urdf_text, pin.COLLISION, None,
                                               robot.package_dirs)
        except (RuntimeError, ValueError) as err:
            raise ModelError(f"robot model {robot.name!r}: cannot read its collision geometry: "
                             f"{err}") from err
        if geom.ngeoms == 0:
            raise ModelError(f"robot model {robot.name!r} has no <collision> geometry")
        self._geom = geom
        self._gdata = pin.GeometryData(geom)
        self._q_index = np.array([model.idx_qs[model.getJointId(n)] for n in robot.joint_names])
        # Which arm each body moves with: the arm whose joints are among its joint's ancestors.
        arm_of_joint = np.full(model.njoints, -1)
        depth_of_joint = np.full(model.njoints, -1)  # index within the arm of the nearest arm joint
        arm_ids = [[model.getJointId(n) for n in robot.arm_joints[a]] for a in range(2)]
        for jid in range(1, model.njoints):
            k = jid
            while k > 0:
                for a in range(2):
                    if k in arm_ids[a]:
                        arm_of_joint[jid], depth_of_joint[jid] = a, arm_ids[a].index(k)
                        break
                if arm_of_joint[jid] >= 0:
                    break
                k = model.parents[k]
        self.bodies: tuple[tuple[str, ...], tuple[str, ...]] = ((), ())
        members: list[list[int]] = [[], []]
        near_hand: list[set[int]] = [set(), set()]
        first_link: list[set[int]] = [set(), set()]
        body: list[int] = []
        for g, obj in enumerate(geom.geometryObjects):
            a = int(arm_of_joint[obj.parentJoint]) if obj.parentJoint > 0 else -1
            if a >= 0:
                members[a].append(g)
                if depth_of_joint[obj.parentJoint] >= robot.arm_dof - skip_neighbours:
                    near_hand[a].add(g)
                if depth_of_joint[obj.parentJoint] == 0:
                    first_link[a].add(g)
            else:
                body.append(g)
        self._members, self._near_hand, self._first_link = members, near_hand, first_link
        self._arm_ids, self._depth_of_joint = arm_ids, depth_of_joint
        self.body = tuple(geom.geometryObjects[g].name for g in body)
        self.bodies = (tuple(geom.geometryObjects[g].name for g in members[0]),
                       tuple(geom.geometryObjects[g].name for g in members[1]))
        if not members[0] or not members[1]:
            raise ModelError(f"robot model {robot.name!r}: arm {1 if not members[0] else 2} has no "
                             "collision bodies")
        size = robot.object_size if object_size is None else object_size
        self.object_size = None if size is None else as_finite_array(size, (3,), "object_size")
        if self.object_size is not None and np.any(self.object_size <= 0):
            raise InvalidInput(f"object_size must be three lengths > 0 [m], got {self.object_size}")
        self._box = None if self.object_size is None else coal.Box(*self.object_size)
        pairs: list[tuple[int, int, str]] = []
        if "arm-arm" in kinds:
            pairs += [(g1, g2, "arm-arm") for g1 in members[0] for g2 in members[1]]
        if "arm-object" in kinds and self._box is not None:
            pairs += [(g, -1, "arm-object") for a in range(2) for g in members[a]
                      if g not in near_hand[a]]
        if "arm-body" in kinds:
            pairs += [(g, b, "arm-body") for a in range(2) for g in members[a]
                      if g not in first_link[a] for b in body]
        self.pairs = tuple(pairs)
        # Bounding spheres (local centre, radius) for the broad phase of clearance(): a pair whose
        # spheres are farther apart than the best distance so far cannot be the closest.
        centres, radii = [], []
        for obj in list(geom.geometryObjects):
            obj.geometry.computeLocalAABB()
            centres.append(np.array(obj.geometry.aabb_center))
            radii.append(float(obj.geometry.aabb_radius))
        if self.object_size is not None:
            centres.append(np.zeros(3))
            radii.append(float(np.linalg.norm(self.object_size) / 2))
        self._centres, self._radii = np.array(centres), np.array(radii)
        self._g1 = np.array([p[0] for p in pairs], dtype=int)
        self._g2 = np.array([p[1] for p in pairs], dtype=int)  # -1: the object (last sphere)
        self._request = coal.DistanceRequest()
        self._request.enable_signed_distance = True  # penetration depth, negative
        self._result = coal.DistanceResult()
        log.debug("collision geometry of %s: %d + %d arm bodies, %d pairs", robot.name,
                  len(members[0]), len(members[1]), len(pairs))

    @property
    def pair_names(self) -> tuple[tuple[str, str, str], ...]:
        """Every checked pair as (body, body or ``"object"``, kind)."""
        names = [o.name for o in self._geom.geometryObjects]
        return tuple((names[g1], "object" if g2 < 0 else names[g2], kind) for g1, g2, kind in self.pairs)

    def shape(self, name: str) -> coal.CollisionGeometry:
        """The coal shape of body ``name`` (``"object"``: the object box), in its own frame."""
        if name == "object" and self._box is not None:
            return self._box
        for obj in self._geom.geometryObjects:
            if obj.name == name:
                return obj.geometry
        raise InvalidInput(f"unknown collision body {name!r}; bodies: "
                           f"{', '.join(self.bodies[0] + self.bodies[1])}")

    def capsules(self) -> tuple[Capsule, ...]:
        """One capsule enclosing each arm body, in the frame of the arm joint that moves it.

        The fit is exact for a capsule or a sphere and encloses a cylinder (its axis, its
        radius), a box (its longest axis, the half diagonal of the other two) and a mesh or any
        other shape (the box of its local bounding box). Arm 1's capsules first. These are the
        per-tick collision rows' geometry (:class:`qpctrl.qp.CollisionAvoidance`): never smaller
        than the body, so a gap the rows keep is kept by the model's geometry too.
        """
        model, data = self._model, self._data
        pin.forwardKinematics(model, data, self._q_full)
        pin.updateGeometryPlacements(model, data, self._geom, self._gdata, self._q_full)
        out = []
        for a in range(2):
            for g in self._members[a]:
                obj = self._geom.geometryObjects[g]
                k = int(self._depth_of_joint[obj.parentJoint])
                joint_T_geom = data.oMi[self._arm_ids[a][k]].actInv(self._gdata.oMg[g])
                e0, e1, radius = _fit_segment(obj.geometry)
                out.append(Capsule(obj.name, a, k, joint_T_geom.act(e0), joint_T_geom.act(e1),
                                   radius, near_hand=g in self._near_hand[a],
                                   first_link=g in self._first_link[a]))
        return tuple(out)

    def body_poses(self, q: object) -> dict[str, np.ndarray]:
        """world_T_body (4, 4) [m] of every collision body at ``q`` (2n,) [rad], by name."""
        self._update(self.robot.check_q(q))
        return {obj.name: self._gdata.oMg[g].homogeneous.copy()
                for g, obj in enumerate(self._geom.geometryObjects)}

    def _update(self, q: np.ndarray) -> None:
        self._q_full[self._q_index] = q
        pin.updateGeometryPlacements(self._model, self._data, self._geom, self._gdata, self._q_full)

    def _distance(self, g1: int, T1: pin.SE3, g2: int, T2: pin.SE3) -> tuple[float, np.ndarray]:
        objs = self._geom.geometryObjects
        geo1 = objs[g1].geometry
        geo2 = self._box if g2 < 0 else objs[g2].geometry
        self._result.clear()
        d = coal.distance(geo1, coal.Transform3s(T1.rotation, T1.translation), geo2,
                          coal.Transform3s(T2.rotation, T2.translation), self._request, self._result)
        pts = np.array([self._result.getNearestPoint1(), self._result.getNearestPoint2()])
        return float(d), pts

    def distances(self, q: object, world_T_object: object | None = None) -> np.ndarray:
        """Signed distance of every pair in :attr:`pairs` at ``q`` (2n,) [rad], (n_pairs,) [m].

        ``world_T_object`` (4, 4) is the object's pose; default the robot's scene pose.
        """
        qv = self.robot.check_q(q)
        T_obj = self._object_pose(world_T_object)
        self._update(qv)
        placements = self._gdata.oMg
        out = np.empty(len(self.pairs))
        for k, (g1, g2, _) in enumerate(self.pairs):
            out[k] = self._distance(g1, placements[g1], g2, T_obj if g2 < 0 else placements[g2])[0]
        return out

    def clearance(self, q: object, world_T_object: object | None = None,
                  kinds: Iterable[str] | None = None) -> Clearance:
        """The closest pair at ``q`` (2n,) [rad]: its distance [m], names, kind and points.

        Args:
            world_T_object: (4, 4) the object's pose [m]; default the robot's scene pose.
            kinds: restrict to these pair kinds (default all that were built).
        """
        want = None if kinds is None else set(kinds)
        mask = np.array([want is None or kind in want for _, _, kind in self.pairs], dtype=bool)
        if not mask.any():
            raise InvalidInput(f"no pairs of kinds {sorted(want or ())} were built; built kinds: "
                               f"{sorted({k for _, _, k in self.pairs})}")
        qv = self.robot.check_q(q)
        T_obj = self._object_pose(world_T_object)
        self._update(qv)
        placements = self._gdata.oMg
        # broad phase: world bounding-sphere centres, a lower bound per pair, nearest first
        n = len(self._geom.geometryObjects)
        world_c = np.empty((n + 1, 3))
        for g in range(n):
            M = placements[g]
            world_c[g] = M.rotation @ self._centres[g] + M.translation
        world_c[n] = T_obj.translation
        radii = self._radii if len(self._radii) == n + 1 else np.append(self._radii, 0.0)
        g2 = np.where(self._g2 < 0, n, self._g2)
        lower = (np.linalg.norm(world_c[self._g1] - world_c[g2], axis=1) - radii[self._g1]
                 - radii[g2])
        lower = np.where(mask, lower, np.inf)
        best: tuple[float, int, np.ndarray] | None = None
        for k in np.argsort(lower, kind="stable"):
            if not mask[k] or (best is not None and lower[k] >= best[0]):
                break
            a, b, _ = self.pairs[k]
            d, pts = self._distance(a, placements[a], b, T_obj if b < 0 else placements[b])
            if best is None or d < best[0]:
                best = (d, int(k), pts)
        if best is None:  # pragma: no cover (mask has a pair, so the loop ran at least once)
            raise InvalidInput("no collision pair to check")
        dist, k, pts = best
        a, b, kind = self.pairs[k]
        names = self._geom.geometryObjects
        return Clearance(dist, (names[a].name, "object" if b < 0 else names[b].name), kind, pts)

    def min_distance(self, q: object, world_T_object: object | None = None) -> tuple[float, tuple[str, str]]:
        """The minimum signed distance [m] over every pair at ``q`` and the closest pair's names."""
        c = self.clearance(q, world_T_object)
        return c.distance, c.pair

    def min_distance_along(self, path: object, world_T_object: object | None = None) -> Clearance:
        """The closest pair over a path of configurations (N, 2n) [rad]; ``index`` says where.

        ``world_T_object`` is one pose (4, 4) or one per configuration (N, 4, 4).
        """
        qs = np.asarray(path, dtype=float)
        nq = self.robot.nq
        if qs.ndim != 2 or qs.shape[1] != nq or len(qs) == 0:
            raise InvalidInput(f"path must be a non-empty (N, {nq}) array, got shape {qs.shape}")
        poses = None if world_T_object is None else np.asarray(world_T_object, dtype=float)
        found = []
        for i, q in enumerate(qs):
            T = poses if poses is None or poses.ndim == 2 else poses[i]
            c = self.clearance(q, T)
            found.append(Clearance(c.distance, c.pair, c.kind, c.points, i))
        return min(found, key=lambda c: c.distance)

    def _object_pose(self, world_T_object: object | None) -> pin.SE3:
        if world_T_object is None:
            T = self.robot.world_T_object
            if T is None:
                return pin.SE3.Identity()
            return pin.SE3(T)
        T = as_finite_array(world_T_object, (4, 4), "world_T_object")
        R = T[:3, :3]
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-9) or np.linalg.det(R) < 0:
            raise InvalidInput("world_T_object must hold a rotation matrix in its top-left 3 x 3")
        return pin.SE3(R, T[:3, 3])
