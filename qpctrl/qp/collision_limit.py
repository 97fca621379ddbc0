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

from .._validate import as_finite_array
from ..errors import InvalidInput
from . import kernel
from .problem import HierarchyProblem

if TYPE_CHECKING:
    from ..robot import DualArm
    from .state import TickState

__all__ = ["CollisionAvoidance", "Capsule", "closest_points", "model_capsules"]

# the arm joints' short names: a capsule on joint k of any arm is carried by the frame of
# TickState point _joint_point(k) (the origin of that arm's k-th joint): the PA10's names for the
# first seven, then joint8, joint9, ...
_JOINT_POINTS = ("S1", "S2", "S3", "E1", "E2", "W1", "W2")
MAX_JOINT = 32  # a capsule's joint index is below this


def _joint_point(k: int) -> str:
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


_FITTED: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def model_capsules(robot: DualArm) -> tuple[Capsule, ...]:
    """The capsules fitted to ``robot``'s collision geometry (computed once per robot)."""
    found = _FITTED.get(robot)
    if found is None:
        from ..collision import CollisionGeometry

        found = _FITTED[robot] = CollisionGeometry(robot, kinds=("arm-arm",)).capsules()
    return found


def closest_points(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """The closest points of segments [p0, p1] and [q0, q1] (3-D), one on each (the rehearsal's
    :func:`qpctrl.teleop.safety.segment_distance` uses it; the compiled rows have their own,
    :func:`qpctrl.qp.kernel.collision_rows`, tested against this one)."""
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a, e, f = float(d1 @ d1), float(d2 @ d2), float(d2 @ r)
    eps = 1e-12
    if a <= eps and e <= eps:
        return p0.copy(), q0.copy()
    if a <= eps:
        s, t = 0.0, min(max(f / e, 0.0), 1.0)
    else:
        c = float(d1 @ r)
        if e <= eps:
            s, t = min(max(-c / a, 0.0), 1.0), 0.0
        else:
            b = float(d1 @ d2)
            denom = a * e - b * b
            s = min(max((b * f - c * e) / denom, 0.0), 1.0) if denom > eps else 0.0
            t = (b * s + f) / e
            if t < 0.0:
                s, t = min(max(-c / a, 0.0), 1.0), 0.0
            elif t > 1.0:
                s, t = min(max((b - c) / a, 0.0), 1.0), 1.0
    return p0 + s * d1, q0 + t * d2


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
        self.point_names = tuple(_joint_point(k) for k in used)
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

    @property
    def n_pairs(self) -> tuple[int, int]:
        """How many (arm–arm, arm–object) pairs are checked every tick."""
        return len(self._pairs), len(self._objects)

    def inequalities(self, state: TickState) -> tuple[np.ndarray, np.ndarray]:
        """``(G (k, 2n), h (k,))`` for every pair within ``detection``; k may be 0."""
        if state.point_names != self.point_names:
            raise InvalidInput(f"the tick state carries the points {state.point_names}; this "
                               f"limit needs {self.point_names} (TickState(..., points=...))")
        k = kernel.collision_rows(state.points_view, state.J, state.tips, self._ints,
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
        m, K = int(self._closest[1]), len(self._pairs)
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
