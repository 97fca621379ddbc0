"""``qpctrl task new``: the paper's two task files tuned to a robot on its kinematic twin.

* **Sec. V** (``--kind redundancy``): the redundant joints of both arms turn plus, minus and back
  (half-sine rates over 3, 6 and 3 s) while the hands hold the box at 20 N. Each arm's travel is
  at most ``RANGE_SHARE`` (80 %) of its reachable self-motion range each way at the grasp (the
  self-motion map) and at most ``MAX_TRAVEL``; the twin then plays the timeline and the travel
  shrinks until every joint rate stays within ``RATE_SHARE`` of its velocity limit, every tick is
  OK, no joint comes within ``LIMIT_MARGIN`` of a limit and w stays above the threshold.
* **Sec. VI** (``--kind singularity``): from the grasp (then from starts moved along either arm's
  self-motion) the twin carries the box at ``SPEED`` along each of 18 directions (the axes and the
  diagonals between two of them). A direction is kept when exactly one arm reaches the threshold
  within ``MAX_STOP_TIME`` while the other stays ``OTHER_MARGIN`` (20 %) above it, no joint comes
  within ``LIMIT_MARGIN`` (5 deg) of a limit, and the stopped arm's self-motion map has a
  reachable configuration with w >= 1.1 x threshold (and threshold + 0.01) that turning the
  redundant joint one way
  reaches (:func:`escape_along`). The escape is a master force on the stopped arm (eq. 6);
  cooperation then goes on in the opposite direction.
  When no direction passes, :class:`~qpctrl.errors.InvalidInput` says why for each.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..controller import Command, Mode
from ..errors import InvalidInput
from ..robot import DualArm
from .check import reachable_interval, redundant_name
from .preflight import TwinRun, twin_run

__all__ = ["write_redundancy_task", "write_singularity_task", "Carry", "directions",
           "RANGE_SHARE", "MAX_TRAVEL", "RATE_SHARE", "LIMIT_MARGIN", "SPEED", "MAX_STOP_TIME",
           "OTHER_MARGIN"]

RANGE_SHARE = 0.8  # of the reachable redundant-joint range, each way (Sec. V)
MAX_TRAVEL = 0.29  # [rad] the PA10 file's travel (0.15 rad/s peak over 3 s)
RATE_SHARE = 0.5  # of each joint's velocity limit the twin's rates may reach
LIMIT_MARGIN = math.radians(5.0)  # [rad]
SPEED = 0.05  # [m/s] the carry (the PA10 file's)
MAX_STOP_TIME = 15.0  # [s]
OTHER_MARGIN = 1.2  # the other arm stays this many times the threshold
GOAL_RATIO = 1.1  # the escape must reach w >= this x threshold (the PA10's 0.11) ...
HYSTERESIS = 0.005  # ... and 2 x the files' hysteresis above it, so that cooperation resumes
ESCAPE_RATE = 0.15  # [rad/s] the ghost's redundant joint under the operator's push (the Panda file's)
OVERSHOOT = 0.15  # of the escape travel past the first sample at the goal
K_A = 0.01  # eq. 6: master z-force -> redundant-joint rate [(rad/s)/N]
DT = 0.01  # [s] the task's tick, and the twin's for the Sec. V timeline and the escape
SEARCH_DT = 0.02  # [s] the twin's tick in the direction search (18 directions x starts)
START_ROOM = 0.15  # [rad] an arm with less redundant-joint room at the grasp starts further along
T_SEG = 3.0  # [s] the Sec. V plus segment (minus: 2 T_SEG)


def _model_ref(robot: DualArm, out: Path) -> str:
    from .._paths import models_dir

    assert robot.spec is not None
    spec = robot.spec.path.resolve()
    shipped = (models_dir() / robot.name / f"{robot.name}.toml").resolve()
    if spec == shipped:
        return robot.name
    return str(spec)  # absolute: the runners load [robot] model as given


def _joint(robot: DualArm) -> str:
    names = {redundant_name(robot, a) for a in range(2)}
    if len(names) != 1:
        raise InvalidInput(f"the arms' redundant joints have different short names {sorted(names)}; a task "
                           "file names one for both (rename them in the spec's redundant_joint)")
    return names.pop()


def _q_list(q: np.ndarray) -> str:
    return "[" + ", ".join(repr(round(float(v), 10)) for v in q) + "]"


def _common(robot: DualArm, model: str, joint: str, delay: float) -> str:
    return f'''[object]
mass = {robot.object_mass}                   # [kg] the spec's box

[control]
solver = "daqp"
dt = {DT}                    # control tick [s] (100 Hz)
physics_dt = 0.001           # simulator step [s]
redundant_joint = "{joint}"
# x_a internal-force controlled, the other five hold the grasp's relative pose (as the shipped
# Panda and Baxter files: with all six by force small pads let the box creep)
relative_mode = ["force", "position", "position", "position", "position", "position"]
internal_force = [20.0, 0.0, 0.0, 0.0, 0.0, 0.0]   # h_r,d in Sigma_a [N, N m]: 20 N, as the Panda files
force_gain = 0.001           # K_f [(m/s)/N]
moment_gain = 0.01           # [(rad/s)/(N m)]
pose_gain = 5.0              # K_p of the pose feedback [1/s]

[grasp]
squeeze_time = 1.5           # contact -> 20 N, smooth ramp [s]
settle_time = 1.0            # at 20 N before the fixture lets go [s]
after_release = 1.0          # [s]

[link]
delay = {delay}                  # master -> slave [s]
'''


def _sec5_run(robot: DualArm, q0: np.ndarray, joint: str, rates: np.ndarray) -> TwinRun:
    def command(t: float) -> Command:
        for start, dur, sign in ((1.0, T_SEG, 1.0), (1.0 + T_SEG, 2 * T_SEG, -1.0),
                                 (1.0 + 3 * T_SEG, T_SEG, 1.0)):
            if start <= t < start + dur:
                x = math.sin(math.pi * (t - start) / dur)
                return Command(Mode.REDUNDANCY, redundant_rates=tuple(sign * x * rates))
        return Command(Mode.COOPERATIVE, object_twist=np.zeros(6))

    return twin_run(robot, q0, command, 2.0 + 4 * T_SEG, dt=DT, redundant_joint=joint,
                    threshold=robot.manipulability_threshold)


def write_redundancy_task(robot: DualArm, out: Path) -> list[str]:
    """Write the Sec. V task file for ``robot`` to ``out``; returns the lines that say why.

    Raises:
        InvalidInput: no travel passes the twin (the message gives the last run's numbers).
    """
    from ..selfmotion import self_motion_map

    if robot.nominal_q is None:
        raise InvalidInput(f"robot {robot.name!r} has no [scene] nominal_q (qpctrl robot new writes one)")
    joint = _joint(robot)
    q0 = robot.nominal_q.copy()
    room = np.zeros(2)
    ranges = []
    moved = []
    for a in range(2):
        smap = self_motion_map(robot, q0, a, joint=joint)
        lo_i, hi_i = reachable_interval(smap)
        seg = smap.angle[lo_i:hi_i + 1]
        a0 = float(smap.angle[smap.index])
        room[a] = min(a0 - seg.min(), seg.max() - a0)
        if room[a] < START_ROOM:  # start this arm further along its self-motion (same hand pose)
            idx = np.arange(lo_i, hi_i + 1)
            rooms = np.minimum(seg - seg.min(), seg.max() - seg)
            ok = rooms >= min(2 * START_ROOM, 0.45 * (seg.max() - seg.min()))
            dist = np.abs(smap.path_length()[idx])
            i = int(idx[np.argmin(np.where(ok, dist, np.inf))]) if ok.any() \
                else int(idx[np.argmax(rooms)])
            q0[robot.arm_slice(a)] = smap.q[i]
            moved.append(f"arm {a + 1} starts {float(smap.angle[i]) - a0:+.3f} rad of {joint} along its "
                         f"self-motion from the spec's grasp (same hand pose): there it had only "
                         f"{room[a]:.3f} rad to the nearer end")
            a0 = float(smap.angle[i])
            room[a] = min(a0 - seg.min(), seg.max() - a0)
        ranges.append((float(seg.min()), a0, float(seg.max())))
    travel = np.minimum(RANGE_SHARE * room, MAX_TRAVEL)
    why = []
    run = None
    for _ in range(6):
        rates = travel * math.pi / (2 * T_SEG)  # sine: travel = 2 peak T / pi
        run = _sec5_run(robot, q0, joint, rates)
        lm, lj = run.margin_joint(robot)
        problems = []
        if run.rate_ratio > RATE_SHARE:
            problems.append(f"a joint rate reaches {100 * run.rate_ratio:.0f} % of its limit")
        if run.bad_ticks:
            problems.append(f"{run.bad_ticks} ticks not OK")
        if lm < LIMIT_MARGIN:
            problems.append(f"{lj} {math.degrees(lm):.1f} deg from its limit")
        if run.stop >= 0:
            problems.append(f"arm {run.stop_arm + 1} reaches the threshold")
        if not problems:
            break
        why.append(f"travel {np.round(travel, 3).tolist()} rad: {'; '.join(problems)}; shrunk to 70 %")
        travel = 0.7 * travel
    else:
        raise InvalidInput(f"no redundant-joint travel passes the kinematic twin for {robot.name}: "
                           + " / ".join(why))
    if float(travel.min()) < 0.02:
        raise InvalidInput(f"{robot.name}: the redundant joint {joint} can travel only "
                           f"{np.round(travel, 3).tolist()} rad each way at the grasp (reachable ranges "
                           f"{[tuple(round(x, 3) for x in r) for r in ranges]}); move the grasp in the spec")
    assert run is not None
    lm, lj = run.margin_joint(robot)
    model = _model_ref(robot, out)
    initial = ('"nominal"        # the spec\'s grasp: pads touching the box, no force yet' if not moved
               else _q_list(q0) + "  # see the comments above")
    name = f"{robot.name}_redundancy_experiment"
    length = float(robot.object_size[0]) if robot.object_size is not None else 0.4
    moment_share = float(robot.object_mass or 0.5) * 9.81 * length / 4
    moment_limit = max(0.5, 1.5 * moment_share)
    notes = [
        f"# Sec. V of the seed paper (Hayakawa et al.) on {robot.name}, written by `qpctrl task new "
        f"{robot.name} --kind redundancy`:",
        "# the hands hold the spec's box at 20 N along x_a while the operator turns each arm's redundant",
        f"# joint {joint} plus, minus and back; the force should stay at 20 N and the hands still.",
        "#",
        f"#   qpctrl run {out}",
        "#",
        "# How the numbers were chosen (on the kinematic twin: the Controller on the robot model):",
    ]
    for a in range(2):
        lo, a0, hi = ranges[a]
        notes.append(f"# * arm {a + 1}: {joint} at {a0:+.3f} rad, reachable along the self-motion at the "
                     f"grasp {lo:+.3f} .. {hi:+.3f} rad (the self-motion map);")
        notes.append(f"#   travel +/- {travel[a]:.3f} rad = min({RANGE_SHARE:.0%} of the nearer end "
                     f"{room[a]:.3f} rad, {MAX_TRAVEL} rad), peak rate {rates[a]:.3f} rad/s "
                     f"(half sine over {T_SEG:g} s: travel = 2 peak T / pi).")
    notes += [f"# * {w}" for w in moved + why]
    notes.append(f"# * the twin: peak joint rate {100 * run.rate_ratio:.0f} % of its limit (<= "
                 f"{RATE_SHARE:.0%}), every tick OK, nearest limit {math.degrees(lm):.0f} deg ({lj}), "
                 "lowest w "
                 f"{run.w.min(axis=0).round(4).tolist()} (threshold {robot.manipulability_threshold:g}).")
    body = f'''[task]
name = "{name}"
description = "Sec. V on {robot.name}: {joint} null-space motion while holding the box at 20 N"

[robot]
model = "{model}"
initial_q = {initial}

{_common(robot, model, joint, 0.0)}
[thresholds]
manipulability = {robot.manipulability_threshold:g}       # the spec's threshold [m, rad]
force_band = 3.0             # [N] around the setpoint during the timeline
drift_position = 0.001       # [m] flange drift allowed during the motion
drift_orientation = 0.001    # [rad]
# the internal moments are held by relative position (relative_mode), not controlled to 0: they
# keep the object's weight shared by the pads, m g L / 4 = {moment_share:.2f} N m for this box
# (0.49 N m measured on the Panda files' box); the limit is 1.5 times that, at least 0.5 N m
moment = {moment_limit:.2f}                # [N m]

[[timeline]]
phase = "hold"
duration = 1.0

[[timeline]]                 # plus: {joint} of arm 1 +{travel[0]:.3f} rad, arm 2 +{travel[1]:.3f} rad
phase = "redundancy"
duration = {T_SEG}
profile = "sine"
redundant_rate = [{rates[0]:.4f}, {rates[1]:.4f}]     # peak [rad/s], arm 1, arm 2

[[timeline]]                 # minus: back through the start to the other side
phase = "redundancy"
duration = {2 * T_SEG}
profile = "sine"
redundant_rate = [{-rates[0]:.4f}, {-rates[1]:.4f}]

[[timeline]]                 # plus again: back to the start
phase = "redundancy"
duration = {T_SEG}
profile = "sine"
redundant_rate = [{rates[0]:.4f}, {rates[1]:.4f}]

[[timeline]]
phase = "hold"
duration = 1.0
'''
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(notes) + "\n\n" + body)
    return [n[2:] for n in notes[7:]]


def _goal(thr: float) -> float:
    """The w an escape must reach [m, rad]: 1.1 x threshold, at least threshold + 2 x hysteresis."""
    return max(GOAL_RATIO * thr, thr + 2 * HYSTERESIS)


def directions() -> list[np.ndarray]:
    """The 18 carry directions: the six axes and the twelve diagonals between two of them."""
    out = [s * np.eye(3)[k] for k in range(3) for s in (1.0, -1.0)]
    for i in range(3):
        for j in range(i + 1, 3):
            for si in (1.0, -1.0):
                for sj in (1.0, -1.0):
                    v = np.zeros(3)
                    v[i], v[j] = si, sj
                    out.append(v / math.sqrt(2))
    return out


@dataclass
class Carry:
    """One carry tried on the twin: direction (3,), start, the run and the verdict."""

    direction: np.ndarray
    start_label: str
    q0: np.ndarray
    run: TwinRun
    ok: bool
    reason: str
    t_stop: float = 0.0
    escape: tuple[float, float, float] | None = None  # (joint travel [rad], rate [rad/s], w on the twin)
    margin: float = 0.0


def _name(d: np.ndarray) -> str:
    parts = [f"{'+' if v > 0 else '-'}{ax}" for v, ax in zip(d, "xyz", strict=True) if abs(v) > 1e-9]
    return "".join(parts)


def _try(robot: DualArm, joint: str, q0: np.ndarray, label: str, d: np.ndarray) -> Carry:
    from ..selfmotion import self_motion_map

    thr = robot.manipulability_threshold
    twist = np.concatenate([SPEED * d, np.zeros(3)])

    def command(t: float) -> Command:
        return Command(Mode.COOPERATIVE, object_twist=twist)

    run = twin_run(robot, q0, command, MAX_STOP_TIME, dt=SEARCH_DT, redundant_joint=joint, threshold=thr,
                   stop_on_threshold=True, give_up=0.9 * LIMIT_MARGIN)
    c = Carry(d, label, q0, run, False, "")
    end = run.stop if run.stop >= 0 else len(run.t) - 1
    m, mj = run.margin_joint(robot, end)
    c.margin = m
    if run.bad_ticks:
        c.reason = f"a tick is not OK at t = {run.t[-1]:.1f} s (the carry leaves the arms' reach)"
        return c
    if m < LIMIT_MARGIN:
        i = int(np.argmin(run.margin[:end + 1]))
        c.reason = f"{mj} comes {math.degrees(m):.1f} deg from its limit at t = {run.t[i]:.1f} s"
        return c
    if run.stop < 0:
        c.reason = f"no arm reaches the threshold in {MAX_STOP_TIME:g} s (w {run.w[-1].round(3).tolist()})"
        return c
    c.t_stop = float(run.t[run.stop])
    other = 1 - run.stop_arm
    w_other = float(run.w[:run.stop + 1, other].min())
    if w_other < OTHER_MARGIN * thr:
        c.reason = (f"arm {run.stop_arm + 1} stops at t = {c.t_stop:.1f} s but arm {other + 1}'s w is "
                    f"{w_other:.4f} < {OTHER_MARGIN:g} x threshold")
        return c
    if c.t_stop < 2.0:
        c.reason = f"arm {run.stop_arm + 1} stops after only {c.t_stop:.1f} s"
        return c
    q_stop = run.q[run.stop]
    smap = self_motion_map(robot, q_stop, run.stop_arm, joint=joint)
    esc = escape_along(smap, _goal(thr), robot.velocity_limit[robot.arm_slice(run.stop_arm)])
    if esc is None:
        reach = smap.w[smap.reachable]
        c.reason = (f"arm {run.stop_arm + 1} stops at t = {c.t_stop:.1f} s, but turning its {joint} either "
                    f"way (up to a turning point or a block) never gets w to {_goal(thr):.4f} "
                    f"(best reachable {reach.max():.4f})")
        return c
    travel, w_end, rate = esc
    # the ghost's push, played on the twin: the joint turned at ``rate`` for travel / rate
    arm = run.stop_arm
    rates = np.zeros(2)
    rates[arm] = math.copysign(rate, travel)
    push = abs(travel) / rate

    def turn(t: float) -> Command:
        return Command(Mode.REDUNDANCY, redundant_rates=tuple(rates if t < push else 0.0 * rates))

    ghost = twin_run(robot, q_stop, turn, push + 0.2, dt=DT, redundant_joint=joint)
    gm, gj = ghost.margin_joint(robot)
    if ghost.bad_ticks or gm < LIMIT_MARGIN or ghost.w[-1, arm] < thr + 1.5 * HYSTERESIS:
        c.reason = (f"arm {arm + 1} stops at t = {c.t_stop:.1f} s; turning its {joint} {travel:+.3f} rad at "
                    f"{rate:.3f} rad/s on the twin: {ghost.bad_ticks} ticks not OK, {gj} "
                    f"{math.degrees(gm):.1f} deg from its limit, w {ghost.w[-1, arm]:.4f}")
        return c
    c.escape = (travel, rate, float(ghost.w[-1, arm]))
    c.ok = True
    c.reason = (f"arm {run.stop_arm + 1} stops at t = {c.t_stop:.1f} s (arm {other + 1}'s w >= "
                f"{w_other:.4f}); escape: {joint} {travel:+.3f} rad to w {w_end:.4f}")
    return c


def escape_along(smap: Any, w_goal: float, vmax: np.ndarray) -> tuple[float, float, float] | None:
    """The redundant-joint travel [rad] that a master force on the stopped arm should make, and
    the w it reaches: turning the joint one way (the ghost follows the self-motion only while
    the joint keeps turning that way, so up to the first turning point or block), the first
    sample with w >= ``w_goal``, then ``OVERSHOOT`` further while w stays >= ``w_goal``; every
    sample on the way keeps ``LIMIT_MARGIN`` from the joint limits and 20 mm of clearance (the
    ghost's tick bends its path near a limit bound, and the rehearsal refuses a path that drifts
    or comes within 2 deg of one). The rate [rad/s]: at most ``ESCAPE_RATE``, and slow enough that
    every joint of the arm stays within ``RATE_SHARE`` of its velocity limit (``vmax``) along the
    map. Returns (travel, w there, rate) of the quicker way, or None when neither gets there."""
    m = smap
    best = None
    for step in (1, -1):
        i0 = m.index  # type: ignore[attr-defined]
        idx = []
        i = i0
        sign = 0.0
        while 0 <= i + step < len(m.angle) and m.reachable[i + step] \
                and m.limit_margin[i + step] >= LIMIT_MARGIN and m.clearance[i + step] >= 0.02:  # type: ignore[attr-defined]
            da = m.angle[i + step] - m.angle[i]  # type: ignore[attr-defined]
            if sign == 0.0 and abs(da) > 1e-9:
                sign = float(np.sign(da))
            if sign != 0.0 and da * sign < -1e-9:
                break  # a turning point: the joint would have to reverse
            i += step
            idx.append(i)
        hits = [k for k in idx if m.w[k] >= w_goal]  # type: ignore[attr-defined]
        if not hits:
            continue
        k = hits[0]
        a0 = m.angle[i0]  # type: ignore[attr-defined]
        target = a0 + (1.0 + OVERSHOOT) * (m.angle[k] - a0)  # type: ignore[attr-defined]
        for j in idx[idx.index(k):]:
            if m.w[j] < w_goal or (m.angle[j] - target) * sign > 0:  # type: ignore[attr-defined]
                break
            k = j
        travel = float(m.angle[k] - a0)  # type: ignore[attr-defined]
        # the rate the other joints can follow: RATE_SHARE of each one's limit along the way
        seg = sorted([i0, k])
        dq = np.diff(m.q[seg[0]:seg[1] + 1], axis=0)  # type: ignore[attr-defined]
        da = np.abs(np.diff(m.angle[seg[0]:seg[1] + 1]))  # type: ignore[attr-defined]
        ok = da > 1e-9
        slope = np.max(np.abs(dq[ok]) / da[ok, None], axis=0) if ok.any() else np.ones(dq.shape[1])
        rate = float(min(ESCAPE_RATE, RATE_SHARE * np.min(vmax / np.maximum(slope, 1e-9))))
        if best is None or abs(travel) / rate < abs(best[0]) / best[2]:
            best = (travel, float(m.w[k]), rate)  # type: ignore[attr-defined]
    return best


def _starts(robot: DualArm, joint: str) -> list[tuple[str, np.ndarray]]:
    """The grasp, then each arm moved +/- 0.5 and 1.0 rad of its redundant joint along its
    self-motion (reachable samples with 10 deg of joint margin; the hands where they were)."""
    from ..selfmotion import self_motion_map

    assert robot.nominal_q is not None
    out = [("the spec's grasp", robot.nominal_q.copy())]
    for a in range(2):
        m = self_motion_map(robot, robot.nominal_q, a, joint=joint)
        a0 = m.angle[m.index]
        ok = m.reachable & (m.limit_margin > math.radians(10))
        for off in (0.5, -0.5, 1.0, -1.0):
            cand = np.flatnonzero(ok & (np.abs(m.angle - (a0 + off)) < 0.05))
            if len(cand):
                i = int(cand[np.argmin(np.abs(m.path_length()[cand]))])
                out.append((f"the grasp with arm {a + 1}'s {joint} moved {off:+.1f} rad along its "
                            "self-motion (same hand poses)", m.configuration(i)))
    return out


def write_singularity_task(robot: DualArm, out: Path) -> list[str]:
    """Write the Sec. VI task file for ``robot`` to ``out``; returns the lines that say why.

    Raises:
        InvalidInput: no carry direction gives a stop that the self-motion can leave (the message
            says why for each direction of the grasp start).
    """
    if robot.nominal_q is None:
        raise InvalidInput(f"robot {robot.name!r} has no [scene] nominal_q (qpctrl robot new writes one)")
    joint = _joint(robot)
    thr = robot.manipulability_threshold
    tried: list[Carry] = []
    chosen = None
    for label, q0 in _starts(robot, joint):
        carries = [_try(robot, joint, q0, label, d) for d in directions()]
        tried += carries
        good = [c for c in carries if c.ok]
        if good:  # the most joint margin, then the earlier stop
            chosen = max(good, key=lambda c: (round(math.degrees(c.margin) / 5), -c.t_stop))
            break
    if chosen is None:
        first = [c for c in tried if c.start_label == "the spec's grasp"]
        raise InvalidInput(f"{robot.name}: no carry direction takes exactly one arm to the threshold "
                           f"{thr:g} with an escape along its self-motion, from the grasp or from "
                           f"{len({c.start_label for c in tried}) - 1} starts along the self-motions. From "
                           "the grasp: " + "; ".join(f"{_name(c.direction)}: {c.reason}" for c in first))
    c = chosen
    assert c.escape is not None
    run = c.run
    arm = run.stop_arm
    travel, rate, w_goal = c.escape
    t_stop = c.t_stop
    t_lever = round(t_stop + 1.0, 1)
    t_suggest = round(t_lever + 0.5, 1)
    walk = round(abs(travel) / rate, 2)
    force = round(math.copysign(rate / K_A, travel), 3)
    t_select = round(t_suggest + walk + 1.0, 1)
    t_down = round(t_select + 2 * walk + 11.0, 1)
    t_back = round(t_down + 2.5, 1)
    t_back_end = round(t_back + 3.5, 1)
    duration = round(t_back_end + 3.0, 1)
    d = c.direction
    v = np.round(SPEED * d, 6)
    vb = np.round(-0.6 * SPEED * d, 6)
    model = _model_ref(robot, out)
    m_deg = math.degrees(c.margin)
    rejected = [x for x in tried if not x.ok and x.start_label == c.start_label]
    notes = [
        f"# Sec. VI of the seed paper (Hayakawa et al.) on {robot.name}, written by `qpctrl task new "
        f"{robot.name} --kind singularity`:",
        f"# during cooperative carrying arm {arm + 1} is led towards a singularity; at w < {thr:g} (the "
        "spec's threshold) both arms stop (HOLD). Lever up -> PREVIEW; the operator turns arm",
        f"# {arm + 1}'s {joint} on the ghost (Master Arm {arm + 1}'s z-force); select -> REHEARSAL -> "
        "EXECUTION; lever down -> cooperation resumes.",
        "#",
        f"#   qpctrl run {out}",
        "#",
        "# How the numbers were chosen (on the kinematic twin: the Controller on the robot model):",
        f"# * the start: {c.start_label}.",
        f"# * the carry: {_name(d)} at {SPEED} m/s, searched over {len(directions())} directions (axes "
        "and diagonals): arm "
        f"{arm + 1}'s w reaches {thr:g} at t = {t_stop:.1f} s (<= {MAX_STOP_TIME:g} s) while arm {2 - arm}'s "
        f"stays >= {OTHER_MARGIN:g} x threshold,",
        f"#   every joint >= {m_deg:.0f} deg from its limits (>= {math.degrees(LIMIT_MARGIN):.0f}), every "
        "tick OK.",
        f"# * the escape: at that stop the self-motion map of arm {arm + 1}'s {joint} reaches w "
        f">= {_goal(thr):.4f} turning it {travel:+.3f} rad one way (no turning point on the way; "
        f"every joint {math.degrees(LIMIT_MARGIN):.0f} deg from its limits;",
        f"#   {OVERSHOOT:.0%} past the first such sample; w {w_goal:.4f} on the twin; the rate keeps "
        f"every joint within {RATE_SHARE:.0%} of its speed limit):",
        f"#   the operator pushes Master Arm {arm + 1} with {force:+.1f} N "
        f"(x K_a {K_A} = {force * K_A:+.3f} rad/s) for {walk} s, then selects.",
        f"# * afterwards the box goes back ({_name(-d)}) at {0.6 * SPEED:.2f} m/s for 3.5 s.",
        "# * the other directions from this start:",
        *[f"#   {_name(x.direction)}: {x.reason}" for x in rejected],
        "# * 20 N internal force (as the Panda and Baxter files), force band 5 N as the PA10 file.",
    ]
    initial = ('"nominal"' if c.start_label == "the spec's grasp" else _q_list(c.q0))
    body = f'''[task]
name = "{robot.name}_singularity_avoidance"
description = "Sec. VI on {robot.name}: singularity stop, ghost preview, rehearsal, execution"

[robot]
model = "{model}"
initial_q = {initial}

{_common(robot, model, joint, 0.5)}jitter = 0.0

[thresholds]
manipulability = {thr:g}       # HOLD below this: the spec's threshold [m, rad]
hysteresis = 0.005           # cooperation resumes at w >= {thr + 0.005:g}
force_band = 5.0             # [N] around the setpoint once the grasp has settled

[teleop]
duration = {duration}              # master time after the grasp [s]
ghost = true
K_a = {K_A}                   # eq. 6: master z-force -> {joint} rate [(rad/s)/N]
rehearsal_speed = 1.0
divergence_tolerance = 0.01  # [m]

# The operator's script (master time, from the end of the grasp).
[[master]]                   # carry {_name(d)}: arm {arm + 1}'s w falls to {thr:g} near {t_stop:.1f} s
t = 0.0
until = {round(t_stop + 1.5, 1)}
object_twist = [{v[0]}, {v[1]}, {v[2]}, 0.0, 0.0, 0.0]

[[master]]                   # lever up: the wire-frame ghost appears
t = {t_lever}
lever = "up"

[[master]]                   # push Master Arm {arm + 1}: the ghost's {joint} at {force * K_A:+.3f} rad/s
t = {t_suggest}
duration = {walk}
force_z = [{force if arm == 0 else 0.0}, {force if arm == 1 else 0.0}]

[[master]]                   # this configuration: rehearse it
t = {t_select}
select = true

[[master]]                   # after the slave has followed: lever down
t = {t_down}
lever = "down"

[[master]]                   # cooperation goes on: the box back, away from the singularity
t = {t_back}
until = {t_back_end}
object_twist = [{vb[0]}, {vb[1]}, {vb[2]}, 0.0, 0.0, 0.0]
'''
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(notes) + "\n\n" + body)
    return [n[2:] for n in notes[7:]]
