"""Level 0 inequality rows: collision avoidance between the two arms, as velocity dampers.

For every pair of capsules (one on each arm) closer than ``detection`` (surface to surface), with
closest points c1, c2 and unit normal n = (c1 - c2) / |c1 - c2|, the distance's rate is
``d' = n^T (J_c1 qdot_1 - J_c2 qdot_2)``, with J_c the linear Jacobian of the point c on its link.
The damper (as mink's collision-avoidance limit) lets the gap close by at most a fraction
``gain`` of what is left above ``minimum`` per tick:

    -d' <= gain (d - minimum) / dt          i.e.   G qdot <= h,  G = -n^T [J_c1, -J_c2]

Far from contact the limit has no rows (the tick is unchanged and as fast). The capsules are the
arms' skeletons (shoulder to elbow, elbow to wrist, wrist to hand) with the radii of the model's
links; the gripper capsules are left out of arm–arm pairs (both hold the same object apart).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ..errors import InvalidInput
from . import kernel
from .problem import HierarchyProblem

if TYPE_CHECKING:
    from .state import TickState

__all__ = ["CollisionAvoidance", "Capsule", "closest_points"]

_EMPTY = np.zeros((0, 14)), np.zeros(0)


class Capsule:
    """A capsule between two points of one arm: ``start``, ``end`` are joint names whose
    origins it spans (or ``"hand"``/``"flange"`` for those frames), ``radius`` [m], and
    ``moved_by`` the number of the arm's first joints that move it (its link's chain)."""

    __slots__ = ("name", "start", "end", "radius", "moved_by")

    def __init__(self, name: str, start: str, end: str, radius: float, moved_by: int) -> None:
        self.name, self.start, self.end = name, start, end
        self.radius, self.moved_by = float(radius), int(moved_by)


def _pa10_capsules() -> tuple[Capsule, ...]:
    from ..description import PA10

    r = PA10.link_radius
    return (Capsule("upper arm", "S2", "E1", r[2], 3), Capsule("forearm", "E1", "W1", r[4], 5),
            Capsule("wrist", "W1", "hand", 0.06, 7))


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
    """Arm–arm collision avoidance rows (hard, level 0) from the tick's state.

    The controller's :class:`~qpctrl.qp.state.TickState` must carry the capsules' end points
    (``TickState(..., points=limit.point_names)``; :class:`~qpctrl.Controller` does this).

    Args:
        dt: control period [s].
        minimum: the smallest surface gap allowed [m].
        detection: pairs closer than this get a row [m] (> minimum).
        gain: fraction of the gap above ``minimum`` that may close per tick, (0, 1].
        capsules: the capsules of each arm (the same for both), default the PA10 skeleton.

    A limit with inequality rows (``kind = "rows"``): :func:`~qpctrl.qp.build.build_problem`
    sets ``problem.G``, ``problem.h`` from it and leaves the box bounds to the box limits.
    """

    kind = "rows"

    def __init__(self, dt: float, minimum: float = 0.02, detection: float = 0.10,
                 gain: float = 0.5, capsules: tuple[Capsule, ...] | None = None) -> None:
        if not (0.0 <= minimum < detection):
            raise InvalidInput(f"collision distances must satisfy 0 <= minimum < detection, got "
                               f"minimum={minimum} m, detection={detection} m")
        if not 0.0 < gain <= 1.0:
            raise InvalidInput(f"collision gain must be in (0, 1], got {gain}")
        self.dt, self.minimum, self.detection, self.gain = dt, minimum, detection, gain
        self.capsules = _pa10_capsules() if capsules is None else tuple(capsules)
        names = sorted({c.start for c in self.capsules} | {c.end for c in self.capsules})
        self.point_names = tuple(names)
        index = {n: i for i, n in enumerate(names)}
        self._spec = np.array([[index[c.start], index[c.end], c.moved_by, int(c.end == "hand")]
                               for c in self.capsules], dtype=np.int64)
        self._radii = np.array([c.radius for c in self.capsules])
        self._params = np.array([minimum, detection, gain, dt])
        k = len(self.capsules) ** 2
        self._G, self._h = np.zeros((k, 14)), np.zeros(k)
        self._closest = np.array([np.inf, -1.0])

    def inequalities(self, state: TickState) -> tuple[np.ndarray, np.ndarray]:
        """``(G (k, 14), h (k,))`` for every capsule pair within ``detection``; k may be 0."""
        if state.point_names != self.point_names:
            raise InvalidInput(f"the tick state carries the points {state.point_names}; this "
                               f"limit needs {self.point_names} (TickState(..., points=...))")
        k = kernel.collision_rows(state.points_view, state.J, self._spec, self._radii,
                                  self._params, self._G, self._h, self._closest)
        if k == 0:
            return _EMPTY
        return self._G[:k], self._h[:k]  # views, rewritten by the next tick

    @property
    def last_distance(self) -> float:
        """The smallest arm–arm surface gap of the last tick [m] (inf before the first)."""
        return float(self._closest[0])

    @property
    def last_pair(self) -> str:
        """Which capsules that was, e.g. ``arm 1 forearm / arm 2 forearm``."""
        pair, C = int(self._closest[1]), len(self.capsules)
        if pair < 0:
            return ""
        return f"arm 1 {self.capsules[pair // C].name} / arm 2 {self.capsules[pair % C].name}"

    def write(self, state: TickState, problem: HierarchyProblem) -> None:
        """Set ``problem.G``, ``problem.h`` (the box bounds are another limit's)."""
        problem.G, problem.h = self.inequalities(state)
