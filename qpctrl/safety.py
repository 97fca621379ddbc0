"""The rehearsal's safety check over a whole joint path (docs/theory.md section 8).

Before the slave moves, the path chosen on the ghost is checked end to end: joint limits with a
margin, arm-arm and arm-object collisions, manipulability above the threshold at the end, and
drift of each flange from where it started (the path is a self-motion, so the hands must stay
put). A refused path says why, naming the first sample, the bodies and the figure.

Collisions: the robot model's own ``<collision>`` bodies and the held object box, through
:class:`qpctrl.collision.CollisionGeometry` (Pinocchio's GeometryModel and coal): every body of
arm 1 against every body of arm 2, every arm body not moved by the arm's last joint (the wrist
and the hand hold the object by design) against the object, and (robots other than the PA10
pair) the arms against the robot's other bodies (bases, a torso, a head). Any robot, from its
URDF.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from ._geometry import point_box_distances
from .collision import CollisionGeometry
from .qp.collision_limit import closest_points
from .robot import DualArm

__all__ = ["SafetyLimits", "SafetyReport", "check_path", "collision_geometry", "segment_distance",
           "point_box_distance"]

_KINDS = ("arm-arm", "arm-object", "arm-body")
#: How far [rad] a joint that starts inside the required margin may go deeper before the path is
#: refused: rounding only (a self-motion that keeps the joint still moves it by ~1e-12 rad).
LIMIT_TOLERANCE = 1e-9  # arm-body: robots other than the PA10 pair
_GEOMETRY: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def collision_geometry(robot: DualArm) -> CollisionGeometry:
    """The rehearsal's collision geometry of ``robot`` (arm-arm, arm-object and arm-body
    pairs), built once per robot."""
    found = _GEOMETRY.get(robot)
    if found is None:
        found = _GEOMETRY[robot] = CollisionGeometry(robot, kinds=_KINDS)
    return found


@dataclass(frozen=True)
class SafetyLimits:
    """Thresholds of the rehearsal check.

    Attributes:
        joint_margin: required distance from every position limit [rad]; a joint that starts
            closer (a stop next to a limit) is held to its own margin at the start instead: a
            path may move it away from the limit, not deeper (:func:`check_path`).
        clearance: required gap between the two arms' collision bodies, and between an arm and
            the object [m].
        min_manipulability: w both arms must have at the end of the path [m, rad].
        max_drift_position, max_drift_rotation: allowed flange drift from the first sample
            [m], [rad] (0.5 mm and 0.5 mrad by default).
    """

    joint_margin: float = np.radians(2.0)
    clearance: float = 0.01
    min_manipulability: float = 0.1
    max_drift_position: float = 5e-4
    max_drift_rotation: float = 5e-4


@dataclass
class SafetyReport:
    """Outcome of :func:`check_path`: ``ok`` and, when refused, every reason found."""

    ok: bool
    reasons: list[str] = field(default_factory=list)
    min_joint_margin: float = np.inf
    min_clearance: float = np.inf
    final_manipulability: tuple[float, float] = (0.0, 0.0)
    max_drift_position: float = 0.0
    max_drift_rotation: float = 0.0

    def summary(self) -> str:
        if self.ok:
            return (f"path accepted: joint margin {np.degrees(self.min_joint_margin):.1f} deg, "
                    f"clearance {self.min_clearance * 1e3:.0f} mm, final w "
                    f"{self.final_manipulability[0]:.3f}/{self.final_manipulability[1]:.3f}, "
                    f"flange drift {self.max_drift_position * 1e3:.3f} mm")
        return "path refused: " + "; ".join(self.reasons)


def segment_distance(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray) -> float:
    """Shortest distance between segments [p0, p1] and [q0, q1] in 3-D [m]."""
    c1, c2 = closest_points(np.asarray(p0, dtype=float), np.asarray(p1, dtype=float),
                            np.asarray(q0, dtype=float), np.asarray(q1, dtype=float))
    return float(np.linalg.norm(c1 - c2))


def point_box_distance(points: np.ndarray, world_T_box: np.ndarray,
                       half_sizes: np.ndarray) -> np.ndarray:
    """Signed distance of points (k, 3) to a box (negative inside) [m] (the compiled
    :func:`qpctrl._geometry.box_sdf`, the collision rows' own)."""
    pts = np.ascontiguousarray(points, dtype=float).reshape(-1, 3)
    out = np.empty(len(pts))
    point_box_distances(pts, np.ascontiguousarray(world_T_box, dtype=float),
                        np.ascontiguousarray(half_sizes, dtype=float), out)
    return out


def _clearance(robot: DualArm, q: np.ndarray, world_T_object: np.ndarray | None) -> tuple[float, str]:
    """Smallest gap [m] (arm-arm; arm-object with an object pose; arm-body, an arm against the
    bases or a torso, for robots other than the PA10 pair, whose arms stand on bare pedestals)
    in one configuration, and which bodies it is between."""
    kinds = tuple(k for k in _KINDS if (k != "arm-object" or world_T_object is not None and
                                        robot.object_size is not None)
                  and (k != "arm-body" or robot.capabilities.body))
    c = collision_geometry(robot).clearance(q, world_T_object, kinds=kinds)
    return c.distance, f"{c.pair[0]} / {c.pair[1]}"


def check_path(robot: DualArm, path: np.ndarray, world_T_object: np.ndarray | None = None,
               limits: SafetyLimits | None = None, stride: int = 1) -> SafetyReport:
    """Check a joint path (N, 2n) [rad] for the rehearsal; every ``stride``-th sample and the last.

    Args:
        robot: the dual-arm model.
        path: configurations along the path, the first being the stop configuration.
        world_T_object: the held object's pose (4, 4), fixed during a self-motion; None skips
            the arm-object test.
        limits: thresholds (defaults of :class:`SafetyLimits`).
        stride: check every stride-th sample (collision tests cost ~0.4 ms per sample).
    """
    lim = limits or SafetyLimits()
    path = np.asarray(path, dtype=float)
    if path.ndim != 2 or path.shape[1] != robot.nq or len(path) == 0:
        from .errors import InvalidInput

        raise InvalidInput(f"path must have shape (N, {robot.nq}) with N >= 1, got {path.shape}")
    report = SafetyReport(ok=True)
    reasons: dict[str, str] = {}
    start = robot.flange_poses(path[0])
    idx = list(range(0, len(path), max(1, stride)))
    if idx[-1] != len(path) - 1:
        idx.append(len(path) - 1)
    # a joint that starts within the required margin (a stop next to a limit: the carry may
    # leave a joint at its limit) may stay there or move away, never deeper: its own margin at
    # the start is what it is held to; every other joint keeps the full margin
    margin0 = np.minimum(path[0] - robot.lower, robot.upper - path[0])
    required = np.minimum(lim.joint_margin, margin0) - LIMIT_TOLERANCE
    for k in idx:
        q = path[k]
        per_joint = np.minimum(q - robot.lower, robot.upper - q)
        margin = float(np.min(per_joint))
        if margin < report.min_joint_margin:
            report.min_joint_margin = margin
        deficit = required - per_joint
        if deficit.max() > 0.0 and "limits" not in reasons:
            j = int(np.argmax(deficit))
            side = "lower" if q[j] - robot.lower[j] < robot.upper[j] - q[j] else "upper"
            if margin0[j] < lim.joint_margin:
                reasons["limits"] = (f"joint {robot.joint_names[j]} goes deeper towards its {side} "
                                     f"limit: {np.degrees(per_joint[j]):.2f} deg from it at sample {k}, "
                                     f"{np.degrees(margin0[j]):.2f} deg at the start (a path may "
                                     f"keep or widen a margin under {np.degrees(lim.joint_margin):.1f}"
                                     f" deg, not narrow it)")
            else:
                reasons["limits"] = (f"joint {robot.joint_names[j]} comes within "
                                     f"{np.degrees(per_joint[j]):.2f} deg of its {side} limit at "
                                     f"sample {k} (margin required {np.degrees(lim.joint_margin):.1f} deg)")
        gap, where = _clearance(robot, q, world_T_object)
        if gap < report.min_clearance:
            report.min_clearance = gap
        if gap < lim.clearance and "collision" not in reasons:
            reasons["collision"] = (f"collision risk {where}: gap {gap * 1e3:.0f} mm at sample {k} "
                                    f"(clearance required {lim.clearance * 1e3:.0f} mm)")
        T = robot.flange_poses(q)
        for arm in range(2):
            dp = float(np.linalg.norm(T[arm, :3, 3] - start[arm, :3, 3]))
            dr = float(np.linalg.norm(pin.log3(start[arm, :3, :3].T @ T[arm, :3, :3])))
            report.max_drift_position = max(report.max_drift_position, dp)
            report.max_drift_rotation = max(report.max_drift_rotation, dr)
            if (dp > lim.max_drift_position or dr > lim.max_drift_rotation) and \
                    "drift" not in reasons:
                reasons["drift"] = (f"arm {arm + 1} flange drifts {dp * 1e3:.2f} mm / "
                                    f"{dr * 1e3:.2f} mrad at sample {k} (allowed "
                                    f"{lim.max_drift_position * 1e3:.1f} mm / "
                                    f"{lim.max_drift_rotation * 1e3:.1f} mrad)")
    w = robot.manipulability(path[-1])
    report.final_manipulability = (float(w[0]), float(w[1]))
    if np.min(w) < lim.min_manipulability:
        arm = int(np.argmin(w))
        reasons["manipulability"] = (f"arm {arm + 1} ends at w = {w[arm]:.4f}, below the "
                                     f"threshold {lim.min_manipulability:g}")
    report.reasons = list(reasons.values())
    report.ok = not report.reasons
    return report
