"""The rehearsal's safety check over a whole joint path (docs/theory.md section 8).

Before the slave moves, the path chosen on the ghost is checked end to end: joint limits with a
margin, arm-arm and arm-object collisions (capsule distances), manipulability above the threshold
at the end, and drift of each flange from where it started (the path is a self-motion, so the
hands must stay put). A refused path says why, naming the first sample, the arm and the figure.

Capsules: each arm is four capsules on its skeleton (base-shoulder, shoulder-elbow, elbow-wrist,
wrist-hand) with radii from the model's link radii plus a clearance margin. The object is a box;
the hand segment of each arm (which holds the object) is excluded from the arm-object test, and
the grippers' segments from each other are not compared (they hold the same object apart).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from ..description import OBJECT, PA10
from ..qp.collision_limit import closest_points
from ..robot import DualArm

__all__ = ["SafetyLimits", "SafetyReport", "check_path", "segment_distance", "point_box_distance"]

# Capsule k joins skeleton points k and k+1 (see DualArm.skeleton_points): radius [m].
_CAPSULE_RADII = (PA10.link_radius[0], PA10.link_radius[2], PA10.link_radius[4], 0.06)
_CAPSULE_NAMES = ("column", "upper arm", "forearm", "wrist+gripper")
_SKELETON = ((0, 1), (1, 2), (2, 3), (3, 5))


@dataclass(frozen=True)
class SafetyLimits:
    """Thresholds of the rehearsal check.

    Attributes:
        joint_margin: required distance from every position limit [rad].
        clearance: required gap between capsules, and between capsules and the object [m].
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
    """Signed distance of points (k, 3) to a box (negative inside) [m]."""
    local = (points - world_T_box[:3, 3]) @ world_T_box[:3, :3]
    d = np.abs(local) - half_sizes
    outside = np.linalg.norm(np.maximum(d, 0.0), axis=1)
    inside = np.minimum(d.max(axis=1), 0.0)
    return outside + inside


def _capsule_clearances(points: np.ndarray, world_T_object: np.ndarray | None,
                        half_sizes: np.ndarray) -> tuple[float, str]:
    """Smallest gap (surface to surface) in one configuration, and which pair it is."""
    best, where = np.inf, ""
    for i, (a0, a1) in enumerate(_SKELETON):
        for j, (b0, b1) in enumerate(_SKELETON):
            if i == 3 and j == 3:  # both grippers hold the same object apart
                continue
            gap = segment_distance(points[0, a0], points[0, a1], points[1, b0], points[1, b1])
            gap -= _CAPSULE_RADII[i] + _CAPSULE_RADII[j]
            if gap < best:
                best, where = gap, f"arm 1 {_CAPSULE_NAMES[i]} / arm 2 {_CAPSULE_NAMES[j]}"
    if world_T_object is not None:
        s = np.linspace(0.0, 1.0, 12)[:, None]
        for arm in range(2):
            for i, (a0, a1) in enumerate(_SKELETON[:3]):  # the hand segment holds the object
                pts = points[arm, a0] + s * (points[arm, a1] - points[arm, a0])
                gap = float(point_box_distance(pts, world_T_object, half_sizes).min())
                gap -= _CAPSULE_RADII[i]
                if gap < best:
                    best, where = gap, f"arm {arm + 1} {_CAPSULE_NAMES[i]} / object"
    return best, where


def check_path(robot: DualArm, path: np.ndarray, world_T_object: np.ndarray | None = None,
               limits: SafetyLimits | None = None, stride: int = 1) -> SafetyReport:
    """Check a joint path (N, 14) [rad] for the rehearsal; every ``stride``-th sample and the last.

    Args:
        robot: the dual-arm model.
        path: configurations along the path, the first being the stop configuration.
        world_T_object: the held object's pose (4, 4), fixed during a self-motion; None skips
            the arm-object test.
        limits: thresholds (defaults of :class:`SafetyLimits`).
        stride: check every stride-th sample (collision tests cost ~0.5 ms per sample).
    """
    lim = limits or SafetyLimits()
    path = np.asarray(path, dtype=float)
    if path.ndim != 2 or path.shape[1] != 14 or len(path) == 0:
        from ..errors import InvalidInput

        raise InvalidInput(f"path must have shape (N, 14) with N >= 1, got {path.shape}")
    half = np.array([OBJECT.length, OBJECT.width, OBJECT.height]) / 2 - 1e-3
    report = SafetyReport(ok=True)
    reasons: dict[str, str] = {}
    start = robot.flange_poses(path[0])
    idx = list(range(0, len(path), max(1, stride)))
    if idx[-1] != len(path) - 1:
        idx.append(len(path) - 1)
    for k in idx:
        q = path[k]
        margin = float(np.min(np.minimum(q - robot.lower, robot.upper - q)))
        if margin < report.min_joint_margin:
            report.min_joint_margin = margin
        if margin < lim.joint_margin and "limits" not in reasons:
            j = int(np.argmin(np.minimum(q - robot.lower, robot.upper - q)))
            reasons["limits"] = (f"joint {robot.joint_names[j]} comes within "
                                 f"{np.degrees(margin):.2f} deg of its limit at sample {k} "
                                 f"(margin required {np.degrees(lim.joint_margin):.1f} deg)")
        gap, where = _capsule_clearances(robot.skeleton_points(q), world_T_object, half)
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
