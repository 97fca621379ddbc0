"""``qpctrl robot check``: what a user must know about a robot spec before a run.

:func:`check_robot` reports w at the grasp and the threshold, each arm's joint-limit margins,
the redundant joint's reachable range along the self-motion at the grasp (the self-motion map,
:mod:`qpctrl.selfmotion`) and what ends it (which joint limit, which pair of bodies), the
clearance to the other arm and to the robot's body, the tool mass the wrist sensors carry, and
whether the simulated slave builds. ``problems`` lists what keeps the robot from the paper's
tasks (the CLI exits 1 on any).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..robot import DualArm

__all__ = ["RobotCheck", "check_robot", "redundant_name", "MIN_RANGE", "MIN_CLEARANCE"]

MIN_RANGE = 0.3  # [rad] of reachable redundant-joint travel each arm needs for the Sec. V task
MIN_CLEARANCE = 0.01  # [m] the rehearsal check's clearance


@dataclass
class RobotCheck:
    """The figures of :func:`check_robot` (``lines``: the printed report, ``problems``: why not)."""

    lines: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    w: np.ndarray | None = None
    threshold: float = 0.0
    ranges: list[tuple[float, float, float]] = field(default_factory=list)  # (lo, current, hi) [rad]
    maps: list[object] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems


def redundant_name(robot: DualArm, arm: int, joint: object = None) -> str:
    """The short (unprefixed) name of arm ``arm``'s redundant joint (the spec's default)."""
    j = robot.default_redundant_joint[arm] if joint is None else joint
    if j == "auto":
        shares = robot.self_motion_shares()[arm]
        return robot.short_joint_names(arm)[int(np.argmax(shares))]
    return robot.short_joint_names(arm)[robot.redundant_joint_index(j, arm)]


def _end_reason(robot: DualArm, smap: object, end: int, geometry: object | None) -> str:
    """Why the reachable part of the map ends at sample ``end`` (the first blocked one)."""
    m = smap  # SelfMotionMap
    if end < 0 or end >= len(m):  # type: ignore[arg-type]
        return "the traced self-motion ends (turning back on itself)"
    q = m.configuration(end)  # type: ignore[attr-defined]
    if m.blocked_by_limits[end]:  # type: ignore[attr-defined]
        sl = robot.arm_slice(m.arm)  # type: ignore[attr-defined]
        margins = np.minimum(q[sl] - robot.lower[sl], robot.upper[sl] - q[sl])
        k = int(np.argmin(margins))
        name = robot.short_joint_names(m.arm)[k]  # type: ignore[attr-defined]
        side = "lower" if q[sl][k] - robot.lower[sl][k] < robot.upper[sl][k] - q[sl][k] else "upper"
        return f"joint {name} at its {side} limit ({math.degrees(margins[k]):.1f} deg left)"
    if geometry is not None:
        c = geometry.clearance(q)  # type: ignore[attr-defined]
        return f"collision {c.pair[0]} - {c.pair[1]} ({c.kind}, {1e3 * c.distance:.0f} mm)"
    return f"a collision (clearance {1e3 * m.clearance[end]:.0f} mm)"  # type: ignore[attr-defined]


def reachable_interval(smap: object) -> tuple[int, int]:
    """First and last sample of the reachable run around the current one."""
    r = smap.reachable  # type: ignore[attr-defined]
    i = smap.index  # type: ignore[attr-defined]
    lo = i
    while lo - 1 >= 0 and r[lo - 1]:
        lo -= 1
    hi = i
    while hi + 1 < len(r) and r[hi + 1]:
        hi += 1
    return lo, hi


def check_robot(robot: DualArm, *, simulate: bool = True) -> RobotCheck:
    """Check the robot's spec for the paper's tasks (see the module doc)."""
    from ..collision import CollisionGeometry
    from ..selfmotion import self_motion_map

    out = RobotCheck()
    L = out.lines
    where = robot.spec.path if robot.spec else robot.path
    L.append(f"robot {robot.name}: {robot.arm_dof} joints per arm, spec {where}")
    if robot.nominal_q is None or robot.world_T_object is None:
        out.problems.append("the spec has no [scene] object_pose / nominal_q: no grasp to check "
                            "(qpctrl robot new writes one)")
        return out
    q = robot.nominal_q
    w = robot.manipulability(q)
    thr = robot.manipulability_threshold
    out.w, out.threshold = w, thr
    L.append(f"w at the grasp            {w[0]:.4f} / {w[1]:.4f} (threshold {thr:g}, "
             f"{100 * thr / min(w):.0f} % of the smaller)")
    if min(w) <= thr:
        out.problems.append(f"w at the grasp ({min(w):.4f}) is not above the threshold {thr:g}: the "
                            "arms would stop at once")
    for a in range(2):
        sl = robot.arm_slice(a)
        margins = np.minimum(q[sl] - robot.lower[sl], robot.upper[sl] - q[sl])
        names = robot.short_joint_names(a)
        k = int(np.argmin(margins))
        L.append(f"arm {a + 1} joint margins      " + ", ".join(
            f"{n} {math.degrees(m):.0f}" for n, m in zip(names, margins, strict=True))
            + f" deg (least: {names[k]})")
        if margins[k] < math.radians(5):
            out.problems.append(f"arm {a + 1}'s {names[k]} is {math.degrees(margins[k]):.1f} deg from "
                                "its limit at the grasp (needs 5)")
    try:
        geometry: CollisionGeometry | None = CollisionGeometry(robot)
    except Exception as err:  # noqa: BLE001 - a model without collision geometry: say so
        geometry = None
        L.append(f"collision geometry        none ({err})")
    if geometry is not None:
        for kinds, label in ((("arm-arm",), "the other arm"), (("arm-body",), "the body"),
                             (("arm-object",), "the box")):
            try:
                c = geometry.clearance(q, kinds=kinds)
            except Exception:  # noqa: BLE001 - no pair of that kind in this model
                L.append(f"clearance to {label:<12} no such pairs")
                continue
            L.append(f"clearance to {label:<12} {1e3 * c.distance:.0f} mm ({c.pair[0]} - {c.pair[1]})")
            if kinds != ("arm-object",) and c.distance < MIN_CLEARANCE:
                out.problems.append(f"at the grasp {c.pair[0]} and {c.pair[1]} are "
                                    f"{1e3 * c.distance:.0f} mm apart (the rehearsal needs "
                                    f"{1e3 * MIN_CLEARANCE:.0f} mm)")
    if robot.world_T_object is not None:
        from .grasp import rows_clearance

        gap, pair, minimum = rows_clearance(robot, q, robot.world_T_object)
        L.append(f"collision rows' capsules {1e3 * gap:.0f} mm apart ({pair}; the rows keep "
                 f"{1e3 * minimum:.0f} mm)")
        if gap < minimum:
            out.problems.append(f"at the grasp the collision rows' capsules of {pair} are "
                                f"{1e3 * gap:.1f} mm apart, under their {1e3 * minimum:.0f} mm: "
                                "every tick would ask them to open faster than the joints can "
                                "(give the hand a tool, or move the grasp)")
    for a in range(2):
        joint = redundant_name(robot, a)
        m = self_motion_map(robot, q, a, joint=joint)
        out.maps.append(m)
        lo_i, hi_i = reachable_interval(m)
        seg = m.angle[lo_i:hi_i + 1]
        a0 = float(m.angle[m.index])
        lo, hi = float(seg.min()), float(seg.max())
        out.ranges.append((lo, a0, hi))
        low_end = lo_i - 1 if m.angle[lo_i] <= m.angle[hi_i] else hi_i + 1
        high_end = hi_i + 1 if low_end == lo_i - 1 else lo_i - 1
        wr = m.w[lo_i:hi_i + 1]
        L.append(f"arm {a + 1} {joint} self-motion   at {a0:+.3f} rad, reachable {lo:+.3f} .. {hi:+.3f} rad "
                 f"({math.degrees(hi - lo):.0f} deg; w {wr.min():.3f} .. {wr.max():.3f}, {m.method})")
        if m.closed and bool(np.all(m.reachable)):
            L.append("    the self-motion is a closed loop, all of it reachable")
        else:
            L.append(f"    below: {_end_reason(robot, m, low_end, geometry)}; above: "
                     f"{_end_reason(robot, m, high_end, geometry)}")
        if min(a0 - lo, hi - a0) < MIN_RANGE / 2:
            out.problems.append(f"arm {a + 1}'s {joint} can move only {a0 - lo:+.2f} / {hi - a0:+.2f} rad "
                                f"along its self-motion at the grasp (the Sec. V task needs "
                                f"{MIN_RANGE / 2:.2f} each way)")
    off = float(getattr(robot, "tool_com_offaxis", 0.0))
    L.append(f"tool seen by the sensors  {robot.tool_mass:.3f} kg, centre of mass "
             f"{1e3 * robot.tool_com:.0f} mm "
             f"along the sensor z ({1e3 * off:.0f} mm off that axis: its moment is not compensated)")
    if off > 0.02:
        out.problems.append(f"the tool's centre of mass is {1e3 * off:.0f} mm off the sensor's z axis "
                            "(> 20 mm): the wrench compensation cannot represent it; move ft_sensor")
    if simulate:
        try:
            from ..sim import MujocoSlave

            slave = MujocoSlave(model=robot)
            qs = slave.read()[0]
            gap = float(np.max(np.abs(qs - q)))
            L.append(f"simulated slave           builds (MuJoCo, {slave.model.nbody} bodies; joints at the "
                     f"grasp to {gap:.1e} rad)")
        except ImportError as err:
            L.append(f"simulated slave           not checked ({err}; install the sim extra)")
        except Exception as err:  # noqa: BLE001 - any build failure is the report's answer
            L.append(f"simulated slave           does not build: {err}")
            out.problems.append(f"the simulated slave does not build: {err}")
    L.append("result                    " + ("ready for the paper's tasks" if out.ok else
                                             "NOT ready: " + "; ".join(out.problems)))
    return out
