"""Level 0 inequality rows: collision avoidance between the arms and with the held object.

Each arm body of the model's collision geometry is enclosed by a capsule fitted to it
(:meth:`qpctrl.collision.CollisionGeometry.capsules`: any robot, from its own URDF). For every pair
closer than ``detection`` (surface to surface), with closest points c1, c2 and unit normal
n = (c1 - c2) / |c1 - c2|, the distance's rate is ``d' = n^T (v_c1 - v_c2)``, with v_c the
velocity of the point c (the linear Jacobian of the point on its link times qdot). The damper (as
mink's collision-avoidance limit) lets the gap close by at most a fraction ``gain`` of what is
left above ``minimum`` per tick:

    -d' <= gain (d - minimum) / dt          i.e.   G qdot <= h

The pairs:

* arm–arm: every capsule of arm 1 against every one of arm 2, except hand against hand (bodies
  moved by the last joint hold the same object apart) and first link against first link (both
  turn about their fixed bases: their gap does not change).
* arm–object: every capsule not moved by the arm's last joint (the wrist and the hand hold the
  object by design) against the object box, at the object frame as that arm's hand carries it
  (the grasp's stick tip): its point moves with all seven joints of that arm.

Far from contact the limit has no rows (the tick is unchanged); a pair whose bounding spheres
(of each capsule; of the box) are farther apart than ``detection`` is not computed at all.
"""

from __future__ import annotations

import weakref
from typing import TYPE_CHECKING

import numpy as np

from .._geometry import collision_rows, segment_closest
from .._validate import as_finite_array
from ..collision import Capsule, CollisionGeometry, joint_point
from ..errors import InvalidInput
from . import rows_kernel
from .problem import HierarchyProblem

if TYPE_CHECKING:
    from ..robot import DualArm
    from .state import TickState

__all__ = ["CollisionAvoidance", "Capsule", "closest_points", "model_capsules"]

_FITTED: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def model_capsules(robot: DualArm) -> tuple[Capsule, ...]:
    """The capsules fitted to ``robot``'s collision geometry (computed once per robot)."""
    found = _FITTED.get(robot)
    if found is None:
        found = _FITTED[robot] = CollisionGeometry(robot, kinds=("arm-arm",)).capsules()
    return found


def closest_points(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """The closest points (3,) of segments [p0, p1] and [q0, q1] (3-D) [m], one on each: the
    compiled :func:`qpctrl._geometry.segment_closest`, which the collision rows use (the
    rehearsal's :func:`qpctrl.safety.segment_distance` calls this)."""
    c1, c2 = np.empty(3), np.empty(3)
    segment_closest(np.ascontiguousarray(p0, dtype=float), np.ascontiguousarray(p1, dtype=float),
                    np.ascontiguousarray(q0, dtype=float), np.ascontiguousarray(q1, dtype=float),
                    c1, c2)
    return c1, c2


class CollisionAvoidance:
    """Arm–arm and arm–object collision avoidance rows (hard, level 0) from the tick's state.

    The controller's :class:`~qpctrl.qp.state.TickState` must carry the capsules' joint frames
    (``TickState(..., points=limit.point_names)``; :class:`~qpctrl.Controller` does this).

    Args:
        dt: control period [s].
        robot: the dual arm whose collision geometry gives the capsules
            (:func:`model_capsules`); or give ``capsules``.
        minimum: the smallest surface gap allowed [m].
        detection: pairs closer than this get a row [m] (> minimum).
        gain: fraction of the gap above ``minimum`` that may close per tick, (0, 1].
        capsules: the capsules of both arms (:class:`Capsule`), instead of the robot's.
        object_size: (3,) the held object box's edges along the object frame's x, y, z [m];
            default the robot's scene object; None with no scene: no arm–object rows.
        arm_object: False leaves the arm–object pairs out.

    A limit with inequality rows (``kind = "rows"``): :func:`~qpctrl.qp.build.build_problem`
    sets ``problem.G``, ``problem.h`` from it and leaves the box bounds to the box limits.
    """

    kind = "rows"

    def __init__(self, dt: float, robot: DualArm | None = None, minimum: float = 0.02,
                 detection: float = 0.10, gain: float = 0.5,
                 capsules: tuple[Capsule, ...] | None = None, object_size: object | None = None,
                 arm_object: bool = True) -> None:
        if not (0.0 <= minimum < detection):
            raise InvalidInput(f"collision distances must satisfy 0 <= minimum < detection, got "
                               f"minimum={minimum} m, detection={detection} m")
        if not 0.0 < gain <= 1.0:
            raise InvalidInput(f"collision gain must be in (0, 1], got {gain}")
        nq = 14 if robot is None else robot.nq  # (capsules alone: 7 joints per arm)
        if capsules is None:
            if robot is None:
                raise InvalidInput("CollisionAvoidance needs the robot (its collision geometry "
                                   "gives the capsules) or capsules=")
            capsules = model_capsules(robot)
        self.capsules = tuple(capsules)
        if not all(isinstance(c, Capsule) for c in self.capsules):
            raise InvalidInput("capsules must be qpctrl.qp.Capsule objects")
        if not any(c.arm == 0 for c in self.capsules) or not any(c.arm == 1 for c in self.capsules):
            raise InvalidInput("capsules must include at least one of each arm")
        self.dt, self.minimum, self.detection, self.gain = dt, minimum, detection, gain
        if any(c.joint >= nq // 2 for c in self.capsules):
            raise InvalidInput(f"a capsule's joint index is beyond the arm's {nq // 2} joints")
        used = sorted({c.joint for c in self.capsules})
        self.point_names = tuple(joint_point(k) for k in used)
        index = {k: i for i, k in enumerate(used)}
        self._cap_i = np.array([[c.arm, index[c.joint], c.moved_by] for c in self.capsules],
                               dtype=np.int64)
        self._cap_f = np.array([np.r_[c.a, c.b, c.radius] for c in self.capsules])
        arm1 = [i for i, c in enumerate(self.capsules) if c.arm == 0]
        arm2 = [i for i, c in enumerate(self.capsules) if c.arm == 1]
        caps = self.capsules
        self._pairs = np.array([(i, j) for i in arm1 for j in arm2
                                if not (caps[i].near_hand and caps[j].near_hand)
                                and not (caps[i].first_link and caps[j].first_link)],
                               dtype=np.int64).reshape(-1, 2)
        size = None
        if arm_object:
            size = getattr(robot, "object_size", None) if object_size is None else object_size
        if size is None:
            self.object_size = None
            self._objects = np.zeros(0, dtype=np.int64)
            self._half = np.zeros(3)
        else:
            self.object_size = as_finite_array(size, (3,), "object_size")
            if np.any(self.object_size <= 0):
                raise InvalidInput(f"object_size must be three lengths > 0 [m], got {size}")
            self._half = self.object_size / 2
            self._objects = np.array([i for i, c in enumerate(caps) if not c.near_hand],
                                     dtype=np.int64)
        C, K, M = len(caps), len(self._pairs), len(self._objects)
        self._ints = np.zeros((1 + C + K + M, 3), dtype=np.int64)
        self._ints[0] = C, K, M
        self._ints[1:1 + C] = self._cap_i
        self._ints[1 + C:1 + C + K, :2] = self._pairs
        self._ints[1 + C + K:, 0] = self._objects
        self._floats = np.zeros((1 + C, 7))
        self._floats[0] = np.r_[minimum, detection, gain, dt, self._half]
        self._floats[1:] = self._cap_f
        k = K + M
        self._ends = np.zeros((len(caps), 3, 3))
        self._G, self._h = np.zeros((k, nq)), np.zeros(k)
        self._empty = np.zeros((0, nq)), np.zeros(0)
        self._closest = np.array([np.inf, -1.0])
        rows_kernel.warm_up()  # the binding tick's compiled solve, compiled now, not in a tick

    @property
    def n_pairs(self) -> tuple[int, int]:
        """How many (arm–arm, arm–object) pairs are checked every tick."""
        return len(self._pairs), len(self._objects)

    def inequalities(self, state: TickState) -> tuple[np.ndarray, np.ndarray]:
        """``(G (k, 2n), h (k,))`` for every pair within ``detection``; k may be 0."""
        if state.point_names != self.point_names:
            raise InvalidInput(f"the tick state carries the points {state.point_names}; this "
                               f"limit needs {self.point_names} (TickState(..., points=...))")
        k = collision_rows(state.points_view, state.J, state.tips, self._ints,
                                  self._floats, self._ends, self._G, self._h, self._closest)
        if k == 0:
            return self._empty
        return self._G[:k], self._h[:k]  # views, rewritten by the next tick

    @property
    def last_distance(self) -> float:
        """The smallest surface gap of the last tick [m] (inf before the first; an arm–object
        pair beyond ``detection`` may count with a lower bound of its gap)."""
        return float(self._closest[0])

    @property
    def last_pair(self) -> str:
        """Which pair that was, e.g. ``arm 1 r_link3_0 / arm 2 l_link3_0`` or ``arm 2 l_link5_0 /
        object``."""
        return self.pair_name(int(self._closest[1]))

    def pair_name(self, m: int) -> str:
        """The name of pair ``m`` (arm-arm pairs first, then arm-object; "" for -1), as
        :attr:`last_pair` gives it."""
        K = len(self._pairs)
        if m < 0:
            return ""
        if m < K:
            i, j = self._pairs[m]
            return f"arm 1 {self.capsules[i].name} / arm 2 {self.capsules[j].name}"
        c = self.capsules[self._objects[m - K]]
        return f"arm {c.arm + 1} {c.name} / object"

    def write(self, state: TickState, problem: HierarchyProblem) -> None:
        """Set ``problem.G``, ``problem.h`` (the box bounds are another limit's)."""
        problem.G, problem.h = self.inequalities(state)
