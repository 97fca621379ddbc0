"""The grasp finder: both hands on the object's end faces with the most manipulability.

For each arm the hand (grip) frame's origin goes to the centre of one end face of the box (arm 1
at -x_a, arm 2 at +x_a) with its z axis into the box; the roll about that axis is free. From
random starts inside the limits (``MARGIN`` from each) the hand pose is solved by damped least
squares, then w climbs along the self-motion (the gradient of w, plus a push away from any limit
closer than ``GOOD_MARGIN``, projected on the null space; the pose held by the same correction),
for arms of any n >= 7 joints. Each arm keeps its best few
results; among the pairs whose model collision geometry (Pinocchio + coal: arm-arm, arm-body,
arm-object) keeps at least ``min_clearance``, those with every joint ``GOOD_MARGIN`` from its
limits come first, then the largest min(w).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from ..robot import DualArm

__all__ = ["GraspResult", "hand_targets", "find_grasp", "find_pairs", "rows_clearance", "MARGIN",
           "GOOD_MARGIN", "ROWS_MARGIN"]

_log = logging.getLogger("qpctrl")
MARGIN = 0.1  # [rad or m] kept from every joint limit
GOOD_MARGIN = 0.35  # [rad] (20 deg) a grasp whose joints all keep this much is preferred
ROWS_MARGIN = 0.01  # [m] a grasp keeps the collision rows' capsules this much above their minimum


@dataclass
class GraspResult:
    """A grasp: the configuration (2n,) [rad], each arm's w, the pose error [m] and the clearance."""

    q: np.ndarray | None
    w: np.ndarray
    error: float
    clearance: float
    pair: tuple[str, str] = ("", "")
    reason: str = ""
    margin: float = 0.0  # smallest joint-limit margin [rad]
    rows_gap: float = np.inf  # the collision rows' capsule gap (rows_clearance) [m]
    rows_pair: str = ""
    alternatives: list[GraspResult] = field(default_factory=list)  # the next best pairs


def hand_targets(world_T_object: np.ndarray, length: float) -> np.ndarray:
    """(2, 4, 4) target hand poses at the box's end faces, z into the box, x the box's z, roll 0."""
    T = world_T_object
    out = np.empty((2, 4, 4))
    for a, sign in enumerate((-1.0, 1.0)):
        z = -sign * T[:3, 0]
        x = T[:3, 2]
        out[a] = np.eye(4)
        out[a, :3, :3] = np.column_stack([x, np.cross(z, x), z])
        out[a, :3, 3] = T[:3, 3] + sign * length / 2 * T[:3, 0]
    return out


def _error(T: np.ndarray, target: np.ndarray) -> np.ndarray:
    return np.concatenate([target[:3, 3] - T[:3, 3], pin.log3(target[:3, :3] @ T[:3, :3].T)])


def solve_arm(robot: DualArm, arm: int, target: np.ndarray, q0: np.ndarray, iters: int = 400
              ) -> tuple[np.ndarray, float, float]:
    """Pose IK then null-space ascent of w for one arm; returns (q, w, pose error [m, rad])."""
    sl = robot.arm_slice(arm)
    lo, hi = robot.lower[sl] + MARGIN, robot.upper[sl] - MARGIN
    q = q0.copy()
    n = robot.arm_dof
    err = np.inf
    for k in range(iters):
        kin = robot.kinematics(q)
        T = kin.world_T_hand[arm]
        e = _error(T, target)
        err = float(np.linalg.norm(e))
        if k == iters // 3 and err > 0.1:
            break  # not converging from this start
        J = robot.jacobians(q, "hand")[arm]
        dq = J.T @ np.linalg.solve(J @ J.T + 1e-4 * np.eye(6), e)
        if k > iters // 2 and err < 1e-6:
            g = robot.manipulability_gradient(q)[arm]
            # keep GOOD_MARGIN from the limits: w's optimum often lies on one, where the
            # self-motion (and so the redundant joint) could not move one way
            qa = q[sl]
            push = (np.maximum(0.0, GOOD_MARGIN - (qa - robot.lower[sl]))
                    - np.maximum(0.0, GOOD_MARGIN - (robot.upper[sl] - qa)))
            g = g + 4.0 * float(robot.manipulability(q)[arm]) * push / GOOD_MARGIN
            N = np.eye(n) - np.linalg.pinv(J) @ J
            dq = dq + 0.5 * N @ g
        q[sl] = np.clip(q[sl] + dq, lo, hi)
    kin = robot.kinematics(q)
    err = float(np.linalg.norm(_error(kin.world_T_hand[arm], target)))
    return q, float(kin.manipulability[arm]), err


def find_grasp(robot: DualArm, world_T_object: np.ndarray, length: float, *, starts: int = 16,
               seed: int = 0, rolls: int = 8, keep: int = 6, min_clearance: float = 0.012,
               geometry: object | None = None, q_seed: np.ndarray | None = None,
               rows_min: float | None = None) -> GraspResult:
    """The grasp of the box of ``length`` along its x at ``world_T_object`` (see the module doc).

    Args:
        robot: the dual arm; world_T_object: (4, 4) [m]; length: the box's x edge [m].
        starts: random starts per arm (spread over ``rolls`` rolls about the approach axis).
        keep: best results kept per arm for the pair search.
        min_clearance: the smallest gap of the model's collision bodies a grasp may have [m].
        geometry: a :class:`qpctrl.collision.CollisionGeometry` of the robot (with the object), or
            None for no clearance check.
        q_seed: (2n,) a configuration for the other arm while one is solved (default: mid-limits).
        rows_min: the smallest gap of the controller's collision rows' capsules a grasp may have
            (:func:`rows_clearance`) [m], or None for no such check.

    Returns:
        The :class:`GraspResult` (``q`` None and ``reason`` when no pair reaches both faces).
    """
    targets = hand_targets(world_T_object, length)
    rng = np.random.default_rng(seed)
    lo, hi = robot.lower + MARGIN, robot.upper - MARGIN
    base = np.clip(np.zeros(robot.nq) if q_seed is None else q_seed, lo, hi)
    found: list[list[tuple[float, np.ndarray]]] = [[], []]
    per_roll = max(1, starts // rolls)
    for arm in range(2):
        sl = robot.arm_slice(arm)
        for roll in np.linspace(0, 2 * np.pi, rolls, endpoint=False):
            target = targets[arm].copy()
            target[:3, :3] = target[:3, :3] @ pin.rpy.rpyToMatrix(0.0, 0.0, roll)
            for _ in range(per_roll):
                q0 = base.copy()
                q0[sl] = rng.uniform(lo[sl], hi[sl])
                q, w, err = solve_arm(robot, arm, target, q0)
                if err < 1e-6:
                    found[arm].append((w, q[sl].copy()))
        found[arm].sort(key=lambda x: (_margin(robot, arm, x[1]) < GOOD_MARGIN, -x[0]))
    if not found[0] or not found[1]:
        missing = [f"arm {a + 1}" for a in range(2) if not found[a]]
        return GraspResult(None, np.zeros(2), np.inf, -np.inf,
                           reason=f"{' and '.join(missing)} cannot put the hand on the box's end face")
    rejected: list[tuple[float, str]] = []
    pairs = find_pairs(robot, found, world_T_object, keep, min_clearance, geometry, rows_min,
                       rejected)
    if not pairs:
        if rejected:
            gap, pair = max(rejected)
            return GraspResult(None, np.zeros(2), 0.0, -np.inf, rows_gap=gap, rows_pair=pair,
                               reason=f"every grasp found has the collision rows' capsules closer "
                                      f"than {1e3 * rows_min:.0f} mm (best {1e3 * gap:.1f} mm, "  # type: ignore[operator]
                                      f"{pair})")
        return GraspResult(None, np.zeros(2), 0.0, -np.inf,
                           reason="every grasp found touches the robot (closer than "
                                  f"{1e3 * min_clearance:.0f} mm)")
    best = pairs[0]
    assert best.q is not None
    T = robot.frame_poses(best.q, "hand")
    best.error = float(max(np.linalg.norm(T[a, :3, 3] - targets[a, :3, 3]) for a in range(2)))
    best.alternatives = pairs[1:]
    return best


def rows_clearance(robot: DualArm, q: np.ndarray, world_T_object: np.ndarray
                   ) -> tuple[float, str, float]:
    """The gap the controller's collision rows see at ``q`` (2n,) [rad] with the box at
    ``world_T_object`` (4, 4) [m]: the smallest surface gap of the capsules fitted to the arms'
    bodies (:class:`qpctrl.qp.CollisionAvoidance` with its defaults, the task files'), the pair,
    and the rows' ``minimum`` [m]. A grasp closer than that minimum starts every tick with a
    row that asks the pair to open faster than the joints can: the tick fails.
    """
    from ..cooperative import Grasp
    from ..qp.collision_limit import CollisionAvoidance
    from ..qp.state import TickState
    from ..qp.tasks import CooperativeTask

    lim = CollisionAvoidance(0.01, robot)
    grasp = Grasp.from_object_pose(robot.frame_poses(q, "hand"), world_T_object)
    state = TickState(robot, CooperativeTask(grasp).hand_T_tip, lim.point_names)
    state.update(np.asarray(q, dtype=float))
    lim.inequalities(state)
    return lim.last_distance, lim.last_pair, lim.minimum


def _margin(robot: DualArm, arm: int, qa: np.ndarray) -> float:
    sl = robot.arm_slice(arm)
    return float(np.min(np.minimum(qa - robot.lower[sl], robot.upper[sl] - qa)))


def find_pairs(robot: DualArm, found: list[list[tuple[float, np.ndarray]]], world_T_object: np.ndarray,
               keep: int, min_clearance: float, geometry: object | None,
               rows_min: float | None = None,
               rejected: list[tuple[float, str]] | None = None) -> list[GraspResult]:
    """The collision-free pairs of the arms' results, best first: those whose joints all keep
    ``GOOD_MARGIN`` from their limits first, then by min(w). With ``rows_min`` [m] a pair must
    also keep the collision rows' capsules that far apart (:func:`rows_clearance`); the gaps of
    the pairs refused for it are appended to ``rejected``."""
    out = []
    for w1, q1 in found[0][:keep]:
        for w2, q2 in found[1][:keep]:
            q = np.concatenate([q1, q2])
            clear, pair = np.inf, ("", "")
            if geometry is not None:
                c = geometry.clearance(q, world_T_object)  # type: ignore[attr-defined]
                clear, pair = float(c.distance), c.pair
                if clear < min_clearance:
                    continue
            rows_gap, rows_pair = np.inf, ""
            if rows_min is not None:
                rows_gap, rows_pair, _ = rows_clearance(robot, q, world_T_object)
                if rows_gap < rows_min:
                    if rejected is not None:
                        rejected.append((rows_gap, rows_pair))
                    continue
            margin = min(_margin(robot, 0, q1), _margin(robot, 1, q2))
            out.append(GraspResult(q, np.array([w1, w2]), 0.0, clear, pair, margin=margin,
                                   rows_gap=rows_gap, rows_pair=rows_pair))
    out.sort(key=lambda g: (g.margin < GOOD_MARGIN, -min(g.w)))
    return out
