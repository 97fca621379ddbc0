"""The slave station of model-based teleoperation (the robot's side), joined to the master by a
:class:`~qpctrl.teleop.link.Link`.

:class:`MasterStation` (the operator's side) holds the master device, the phase machine, the
virtual twin (a kinematic copy of the robot driven at once by its own Controller), the ghost and
the rehearsal. Each master tick it sends one :class:`~qpctrl.teleop.messages.StreamCommand` and,
when they happen, must-arrive messages (the rehearsed path, phase changes, the operator's resume,
the end of the session); it logs its own state with the slave's state as last reported back.

:class:`SlaveStation` (the robot's side) holds the robot (:class:`~qpctrl.sim.MujocoSlave`, or a
real driver behind the :class:`~qpctrl.sim.Slave` interface), its own Controller and a safety
monitor. It plays the master's stream commands out one per tick, in order, validates every wrist
reading (:class:`SensorMonitor`) and runs a link watchdog. Any of

- a bad reading (non-finite, outside the sensor's range, changing faster than physics allows,
  or disagreeing with the expected internal and external wrench),
- no valid master message for ``timeout`` seconds,
- a controller tick that raises, fails or is not finite,

puts it in SAFE_HOLD: the object twist is zero and the pose held; with good sensors the internal
force stays under control, with a bad reading the grasp is held by position (the controller's
relative reference is re-captured at the last good squeeze, and no reading reaches the force
loop); a failed tick commands zero velocity (the servos hold). SAFE_HOLD for a sensor or a
controller fault ends by itself once the readings or ticks have been good for ``recover_time``;
SAFE_HOLD for a lost link ends only when the operator's :class:`~qpctrl.teleop.messages.Resume`
arrives. The master mirrors the slave: while the slave reports SAFE_HOLD (or stops reporting), the
master is in ``Phase.SAFE_HOLD`` with its twin still; when the slave resumes, the twin is set to
the slave's reported configuration and the master continues in HOLD.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace
from functools import partial
from typing import Any

import numpy as np

from ..controller import Command, Mode, Status
from ..cooperative import (
    internal_wrench_in_object,
    nominal_grasp,
    object_frame,
    tip_wrenches_from_sensors,
)
from ..errors import InvalidInput
from ..robot import DualArm
from .command_queue import CommandQueue
from .config import SensorLimits, TeleopConfig
from .faults import (
    JOINT_KINDS,
    SENSOR_KINDS,
    Fault,
    FaultyController,
    active,
    corrupt_joints,
    corrupt_reading,
)
from .hold_latch import HoldChange, HoldLatch
from .link import Link
from .messages import (
    CommandKind,
    EndSession,
    ExecutePath,
    HoldReason,
    PhaseChange,
    Resume,
    SlaveState,
    StreamCommand,
)
from .phases import Phase
from .records import SlaveTick, TickRecords
from .station_common import (
    STATUS_NAMES,
    PathFollower,
    _pose7,
    degraded_explanation,
    make_controller,
    safe_tick,
)

__all__ = ["SlaveStation", "SensorMonitor", "SensorLimits", "SERVO_LIMIT_MARGIN"]

#: how far inside its limits the slave's controller stops a joint [rad]: a carry into a wrist limit
#: (TIAGo++, arm_left_6_joint) whose stop jolted the arm left the simulated servo 7.4e-6 rad past
#: the limit the controller had stopped it on; 0.1 mrad is 13 times that, and 0.04 mm at the hand
SERVO_LIMIT_MARGIN = 1e-4

log = logging.getLogger("qpctrl")


@dataclass(slots=True)
class _Reading:
    """One tick's reading of the robot and what it says (see :meth:`SlaveStation._read_robot`)."""

    q: np.ndarray          # (2n,) joints [rad] (the last good reading while the reading is bad)
    w: np.ndarray          # (2, 6) wrist wrenches as read [N, N m]
    joints_bad: str        # why the joint reading is bad ("" when good)
    released: bool         # the hands alone carry the object (no fixture)
    # what it says (SlaveStation._measure)
    kin: Any = None                   # the controller's TickState at q
    tip_points: Any = None            # (2, 3) stick tips [m]
    R_obj: Any = None                 # (3, 3) world_R_object
    h_r: Any = None                   # (6,) internal wrench in Sigma_a [N, N m] (NaN: bad reading)
    f_a: np.ndarray | None = None     # (3,) the hands' total force [N]
    h_a: Any = None                   # (6,) external wrench [N, N m]
    squeeze: np.ndarray | None = None  # (2,) each hand's own squeeze along x_a [N]


class SensorMonitor:
    """Validates the wrist readings tick by tick (see :class:`SensorLimits`)."""

    def __init__(self, limits: SensorLimits, dt: float) -> None:
        self.limits, self.dt = limits, dt
        self._prev: np.ndarray | None = None
        self._same = np.zeros(2, dtype=int)
        self._setpoint: float | None = None
        self._setpoint_t = -np.inf
        self.q_good: np.ndarray | None = None  # the last good joint reading [rad]
        self.real_excursion = False  # the last bad reading was a real force excursion
        self._prev_squeeze: np.ndarray | None = None  # the last reading's squeeze per hand [N]
        self._t_prev = -np.inf  # the time of the previous joint reading [s]

    def check_joints(self, q: np.ndarray, t: float, robot: DualArm) -> str:
        """The reason the joint reading ``q`` (2n,) [rad] at time ``t`` [s] is bad, or "" (then
        it becomes :attr:`q_good`): not finite, beyond a position limit by more than
        ``joint_margin``, or a jump no joint can make (see :class:`SensorLimits`)."""
        L, names = self.limits, robot.joint_names
        elapsed, self._t_prev = t - self._t_prev, t
        finite = np.isfinite(q)
        if not finite.all():
            bad = [n for n, ok in zip(names, finite, strict=True) if not ok]
            return f"joint reading not finite ({', '.join(bad)})"
        beyond = (q < robot.lower - L.joint_margin) | (q > robot.upper + L.joint_margin)
        if beyond.any():
            k = int(np.argmax(beyond))
            return (f"joint reading {names[k]} = {q[k]:.3f} rad is beyond its limits "
                    f"[{robot.lower[k]:.3f}, {robot.upper[k]:.3f}]")
        if self.q_good is not None:
            reach = 2.0 * robot.velocity_limit * max(elapsed, self.dt) + L.joint_jump
            jump = np.abs(q - self.q_good) - reach
            if jump.max() > 0.0:
                k = int(np.argmax(jump))
                return (f"joint reading {names[k]} is {abs(q[k] - self.q_good[k]):.3f} rad from "
                        f"the last good one (at most {reach[k]:.3f} in {elapsed:.3f} s)")
        self.q_good = np.array(q, dtype=float)
        return ""

    def check(self, w: np.ndarray, h_r: np.ndarray | None, h_r_des: np.ndarray,
              f_a: np.ndarray | None, weight: float | None, force_controlled: bool = True,
              t: float | None = None, squeeze: np.ndarray | None = None) -> str:
        """The reason the reading ``w`` (2, 6) is bad, or "" when it is good.

        After a call, :attr:`real_excursion` tells the cases that are not a bad sensor, where
        both sensors and the model agree (each hand's squeeze ``squeeze`` the same within
        ``agreement`` / 2, and the hands' total force the object's weight within ``agreement``):
        the internal force out of its band (a real squeeze), or a reading that changes faster
        than ``max_force_rate`` / ``max_torque_rate`` with both hands' squeeze changing alike
        (within ``agreement`` / 2 since the last reading: a real jolt, e.g. an arm stopped hard
        at a limit). A change on one sensor, or one that unbalances the total, is a bad sensor.

        Args:
            h_r: internal wrench computed from it, Sigma_a [N, N m] (None: not computed).
            h_r_des: the setpoint [N, N m] (its x is compared when >= 1 N).
            f_a: (3,) total force of both hands on the object [N], world axes (None: skip).
            weight: the object's weight m g [N] when the hands alone carry it (None: skip).
            force_controlled: x_a is under force control (else its force is not compared).
            t: the time [s]; the internal force is compared only once the setpoint has been
                steady for ``settle_time`` (a new setpoint takes the loop a moment to reach).
            squeeze: (2,) each hand's force along x_a into the object, from its own sensor [N]
                (None: the excursion cannot be told real).
        """
        L = self.limits
        self.real_excursion = False
        if t is not None:
            if self._setpoint is None or abs(h_r_des[0] - self._setpoint) > 1e-9:
                jump = 0.5 * L.agreement * self.dt
                if self._setpoint is not None and abs(h_r_des[0] - self._setpoint) > jump:
                    self._setpoint_t = t  # a step or a fast ramp, not the grasp's smooth squeeze
                self._setpoint = float(h_r_des[0])
            steady = t - self._setpoint_t >= L.settle_time
        else:
            steady = True
        prev, self._prev = self._prev, np.array(w, dtype=float)
        if not np.all(np.isfinite(w)):
            self._same[:] = 0
            return "wrist reading not finite"
        for a in range(2):  # per sensor: bit-identical readings in a row
            self._same[a] = self._same[a] + 1 if prev is not None and np.array_equal(w[a], prev[a]) else 0
        if self._same.max() + 1 >= L.freeze_ticks:
            a = int(np.argmax(self._same))
            return f"arm {a + 1}'s wrist reading frozen ({self._same[a] + 1} identical readings)"
        if np.abs(w[:, :3]).max() > L.force_range or np.abs(w[:, 3:]).max() > L.torque_range:
            return (f"wrist reading out of range (|f| {np.abs(w[:, :3]).max():.0f} N, "
                    f"|n| {np.abs(w[:, 3:]).max():.1f} N m)")
        good_squeeze = squeeze is not None and bool(np.all(np.isfinite(squeeze)))
        prev_squeeze, self._prev_squeeze = self._prev_squeeze, (
            np.array(squeeze, dtype=float) if good_squeeze else None)
        balanced = f_a is not None and weight is not None and \
            float(np.linalg.norm(f_a - np.array([0.0, 0.0, weight]))) <= L.agreement
        alike = good_squeeze and abs(float(squeeze[0] - squeeze[1])) <= 0.5 * L.agreement  # type: ignore[index]
        if prev is not None and np.all(np.isfinite(prev)):
            df = np.abs(w[:, :3] - prev[:, :3]).max() / self.dt
            dn = np.abs(w[:, 3:] - prev[:, 3:]).max() / self.dt
            if df > L.max_force_rate or dn > L.max_torque_rate:
                # a real jolt (the arms stopped hard, the object's inertia) changes both hands'
                # squeeze alike and keeps their total force on the object's weight; a glitch or
                # a spike is one sensor's, or unbalances the total
                if alike and balanced and prev_squeeze is not None:
                    d = np.asarray(squeeze, dtype=float) - prev_squeeze
                    if abs(float(d[0] - d[1])) <= 0.5 * L.agreement:
                        self.real_excursion = True
                        return (f"real force excursion: the wrist readings change at {df:.0f} N/s "
                                f"({dn:.0f} N m/s); both sensors' squeeze changed alike "
                                f"({d[0]:+.1f} N, {d[1]:+.1f} N) and the object's weight agrees, so "
                                "the sensors are right")
                return (f"bad sensor: wrist reading changes too fast ({df:.0f} N/s, {dn:.0f} N m/s)"
                        + ("" if alike and balanced else
                           "; the sensors disagree on the squeeze" if not alike else
                           "; the hands' total force is off the object's weight"))
        if h_r is not None and force_controlled and steady and h_r_des[0] >= 1.0 and \
                abs(h_r[0] - h_r_des[0]) > L.agreement:
            if balanced and alike:
                self.real_excursion = True
                return (f"real force excursion: internal force {h_r[0]:.1f} N against the setpoint "
                        f"{h_r_des[0]:.1f} N; both sensors ({squeeze[0]:.1f} N, {squeeze[1]:.1f} N "  # type: ignore[index]
                        "of squeeze) and the object's weight agree, so the sensors are right")
            return (f"bad sensor: internal force {h_r[0]:.1f} N disagrees with the setpoint "
                    f"{h_r_des[0]:.1f} N" + ("" if squeeze is None or not np.all(np.isfinite(squeeze))
                                               else f" (the sensors read {squeeze[0]:.1f} N and "
                                                    f"{squeeze[1]:.1f} N of squeeze)")
                    + ("" if balanced or f_a is None or weight is None else
                       ", and the hands' total force is off the object's weight"))
        if f_a is not None and weight is not None:
            err = float(np.linalg.norm(f_a - np.array([0.0, 0.0, weight])))
            if err > L.agreement:
                return f"the hands' total force is {err:.1f} N off the object's weight"
        return ""


class SlaveStation:
    """The robot's side: its Controller, its safety monitor, one tick per ``step``.

    Args:
        robot: the dual-arm model (for kinematics).
        slave: the robot (a :class:`~qpctrl.sim.MujocoSlave`, or a driver with ``read``,
            ``command``, ``step``; ``release``, ``contact_wrenches``, ``object_pose``, ``qdot``
            and ``fixture_active`` are used when present).
        config: the session's :class:`~qpctrl.teleop.session.TeleopConfig`.
        link: this station's end of the link.
        faults: injected faults (sensor and solver kinds act here).
        sensor_limits: :class:`SensorLimits`.
    """

    def __init__(self, robot: DualArm, slave: Any, config: TeleopConfig, link: Link,
                 faults: tuple[Fault, ...] = (), sensor_limits: SensorLimits | None = None) -> None:
        self.robot, self.slave, self.cfg, self.link = robot, slave, config, link
        self.grasp = nominal_grasp(robot)
        # the robot's controller stops a joint SERVO_LIMIT_MARGIN inside its limits, so that the
        # servos' lag under load never carries it past (the twin's stops at the limits)
        self.ctrl = make_controller(robot, config, self.grasp, limit_margin=SERVO_LIMIT_MARGIN)
        self.faults = tuple(faults)
        self._call = FaultyController(self.ctrl, self.faults)
        if sensor_limits is None:
            sensor_limits = config.sensors or self._derived_limits(robot, slave, config)
        # (the command vetting reads the sensors' ranges from the config)
        self.cfg = config = replace(config, sensors=sensor_limits)
        self.monitor = SensorMonitor(sensor_limits, config.dt)
        j = self.ctrl.joint_index
        self._jidx = np.array([j[0], robot.arm_dof + j[1]])
        # one stream command a tick, in order; a late or lost motion command is extrapolated
        # for 50 ms (a one-tick stop jolted the flanges by 0.17 mrad in a Sec. V run over Zenoh)
        self.commands = CommandQueue.for_tick(config.dt)
        self.follow: PathFollower | None = None
        self.follow_id = -1
        self._follow_tau = 0.0
        self.done_id = -1
        self.latch = HoldLatch(recover_time=self.monitor.limits.recover_time)
        self._degrading = False  # the last tick was DEGRADED
        # (t, level, residual, binding joints) of the run's first degraded tick (told once)
        self.degraded_first: tuple[float, str, float, str] | None = None
        self._prev_kind = CommandKind.GRASP
        self._default_modes = tuple(config.relative_mode)
        self._modes = self._default_modes
        # While the arms are stopped (HOLD commands, the object released): only the squeeze
        # along x_a stays force-controlled; the other five axes hold the hands' relative pose as
        # it is, so the force loop does not move the hands to settle the shear and moments the
        # carry left (about 0.1 mm in the first second otherwise); they are settled again by force
        # when the arms next move. The references (the object's pose, the hands' relative pose)
        # are re-captured at the first HOLD command after a carry, where the arms have stopped.
        self.hold_by_position = True
        # After a SAFE_HOLD the slave follows the master again only from the master's first phase
        # change after its own SAFE_HOLD (when it has set its twin to the slave's configuration):
        # 1 = waiting for the master's SAFE_HOLD notice, 2 = for the phase after it, 0 = following.
        self._resync = 0
        self._saw_master_safe = False
        self._frozen: np.ndarray | None = None
        self._grasp_start: float | None = None  # slave time of the first master message
        self.started = False
        self.ended = False
        self.t = 0.0
        self.events: list[tuple[float, str]] = []
        self._echo: tuple[int, float, float] = (-1, math.nan, 0.0)
        # every command is vetted against what this robot can do (qpctrl.teleop.admission.vet);
        # refusals by reason (the value named), the last few in the events
        self.refused: dict[str, int] = {}
        self.limits: Any = None  # CommandLimits, made at the first command (at the reading's q)
        self.log: TickRecords[SlaveTick] = TickRecords(SlaveTick)

    def _derived_limits(self, robot: DualArm, slave: Any, config: TeleopConfig) -> SensorLimits:
        """:meth:`SensorLimits.for_task` for this robot, object and task: the tools' weight, the
        object's (the slave's own, else the config's; 0 unknown), the sensor-to-tip lever at the
        spec's grasp."""
        g = 9.81
        mass = getattr(slave, "object_mass", None) or config.object_mass or 0.0
        kin = self.ctrl.state_at(np.array(robot.nominal_q, dtype=float))
        lever = float(np.mean([np.linalg.norm(kin.tips[a][:, 3] - kin.ft[a][:, 3]) for a in range(2)]))
        return SensorLimits.for_task(abs(float(config.internal_force[0])), config.force_band,
                                     float(mass) * g, float(robot.tool_mass) * g, lever, config.dt)

    # -- safety state ---------------------------------------------------------------------------

    @property
    def hold(self) -> HoldReason:
        """Why the slave is in SAFE_HOLD (``HoldReason.NONE``: it is not)."""
        return self.latch.reason

    @property
    def hold_reason(self) -> str:
        return self.latch.why

    @property
    def hold_cause(self) -> str:
        """What a SENSOR hold is: "bad sensor" (no reading reaches the force loop) or "force
        excursion" (the sensors are right: the force loop keeps the squeeze under control); the
        other holds' reason names; "" when not holding."""
        return self.latch.cause

    @property
    def command(self) -> StreamCommand:
        """The stream command the last tick played."""
        return self.commands.command

    @property
    def extrapolated(self) -> int:
        """Ticks of the run that replayed a late or lost motion command."""
        return self.commands.extrapolated

    def _on_latch(self, t: float, was: HoldReason, change: HoldChange) -> None:
        """What SAFE_HOLD means, once the latch has taken it (was: the reason before)."""
        if change is HoldChange.WORSE:
            why = self.latch.why
            self.events.append((t, f"SAFE_HOLD (sensor) is now a bad sensor: {why}"))
            log.warning("slave t = %.2f s: SAFE_HOLD (sensor) is now a bad sensor: %s", t, why)
            return
        if change is not HoldChange.ENTERED:
            return
        if was is HoldReason.NONE:
            self._saw_master_safe = False
        why = self.latch.why
        self.ctrl.reset()  # hold the pose reached, and the grasp's relative pose as it is now
        self.commands.clear()
        self.follow = None
        if self.latch.reason is HoldReason.LINK and getattr(self.link, "gate", None) is not None:
            self.link.gate.release()  # the owner fell silent: the next master may take over
        msg = f"SAFE_HOLD ({self.hold_cause}): {why}"
        self.events.append((t, msg))
        log.warning("slave t = %.2f s: %s", t, msg)

    def _fault(self, t: float, reason: HoldReason, why: str) -> None:
        was = self.latch.reason
        self._on_latch(t, was, self.latch.fault(reason, why))

    def _leave_hold(self, t: float, why: str) -> None:
        self.events.append((t, f"SAFE_HOLD ends: {why}"))
        log.info("slave t = %.2f s: SAFE_HOLD ends: %s", t, why)
        self.latch.clear()
        self._resync = 2 if self._saw_master_safe else 1
        self.ctrl.reset()
        self.commands.clear(StreamCommand(kind=CommandKind.HOLD))

    def _refuse(self, t: float, msg: Any, why: str) -> None:
        """A command this robot cannot do: counted, logged, and a safe tick instead (the last
        accepted command held still; never a clamped version of the refused one)."""
        key = f"{type(msg).__name__}: {' '.join(why.split()[:2]).rstrip(':')}"  # e.g. "object twist"
        self.refused[key] = self.refused.get(key, 0) + 1
        if self.refused[key] <= 3:
            self.events.append((t, f"refused {type(msg).__name__}: {why}"))
            log.warning("slave t = %.2f s: refused %s: %s", t, type(msg).__name__, why)
        if isinstance(msg, StreamCommand):
            q = self.commands.pending
            last = q[-1] if q else self.commands.command
            safe = replace(last, tick=msg.tick, twist=(0.0,) * 6, rates=(0.0, 0.0))
            if safe.kind is not CommandKind.GRASP:
                safe = replace(safe, kind=CommandKind.HOLD)
            if self.hold is HoldReason.NONE and self._resync == 0:
                self.commands.push(safe)

    def _vet(self, t: float, msg: Any) -> str:
        from .admission import limits_for, vet

        if self.limits is None:
            q = self.monitor.q_good if self.monitor.q_good is not None else self.slave.read()[0]
            j0, j1 = self.ctrl.joint_index
            self.limits = limits_for(self.robot, self.cfg, np.asarray(q, dtype=float), (j0, j1))
        if isinstance(msg, StreamCommand) and msg.kind is CommandKind.RATES:
            j = self.ctrl.joint_index  # the rates of the joints in use now
            v = self.robot.velocity_limit
            self.limits = replace(self.limits, rates=(float(v[j[0]]), float(v[self.robot.arm_dof + j[1]])))
        j0, j1 = self.ctrl.joint_index
        return vet(self.limits, msg, self.monitor.q_good, (j0, j1))

    def _use_joints(self, t: float, joints: tuple[int, int]) -> None:
        """Take the redundant joints the master sent (-1: keep the arm's), e.g. the ones
        ``redundant_joint = "auto"`` chose at the stop."""
        new = tuple(int(j) if j >= 0 else self.ctrl.joint_index[a] for a, j in enumerate(joints))
        if new == tuple(self.ctrl.joint_index):
            return
        try:
            names = self.ctrl.set_redundant_joint(new)
        except InvalidInput as err:  # e.g. the PA10's E1: keep the joints, say why
            self.events.append((t, f"redundant joints {new} refused: {err}"))
            log.warning("slave t = %.2f s: redundant joints %s refused: %s", t, new, err)
            return
        self._jidx = np.array([new[0], self.robot.arm_dof + new[1]])
        self.events.append((t, f"redundant joints {names[0]}, {names[1]}"))

    # -- one tick -------------------------------------------------------------------------------

    def _tau(self, t: float) -> float:
        """Time from the end of the grasp [s] on the slave's clock (for the fault table)."""
        if self._grasp_start is None:
            return -math.inf
        return t - self._grasp_start - self.cfg.grasp_duration

    def step(self, t: float) -> SlaveState:
        """One slave tick at slave time ``t`` [s]: read, decide, command, record.

        Read the master's messages and the robot (joints, wrist sensors); decide this tick's
        stream command (:class:`~qpctrl.teleop.command_queue.CommandQueue`), whether the readings
        are good and whether SAFE_HOLD begins or ends (:class:`~qpctrl.teleop.hold_latch.HoldLatch`)
        and the controller's command; command the joint rates the tick gives; record the tick
        (:class:`~qpctrl.teleop.records.SlaveTick`) and report it to the master.
        """
        self.t = t
        self._take_messages(t)
        tau = self._tau(t)
        self._watch_link(t)
        # the command of this tick: one stream command per tick, in order
        if self._resync:
            self.commands.command = StreamCommand(kind=CommandKind.HOLD)
        cmd, fresh = self.commands.next(following=self.hold is HoldReason.NONE and self._resync == 0)
        r = self._read_robot(t, tau, cmd)
        h_des, scale = self._grasp_settings(cmd, r.released)
        self._measure(r)
        wrenches = self._validate(t, r, h_des, scale)
        command = self._controller_command(cmd, fresh, r.q)
        tick, qdot, status, explained = self._command(t, tau, r, command, wrenches)
        return self._record(t, r, cmd, h_des, tick, qdot, status, explained)

    # -- read -----------------------------------------------------------------------------------

    def _take_messages(self, t: float) -> None:
        """The master's messages: admitted by the link, vetted here, then acted on."""
        cfg = self.cfg
        for msg in self.link.receive(t):
            self._echo = (msg.seq, msg.t_sent, self.link.last_received_t)
            if type(msg).__name__ == "Hello":
                continue  # the link's gate bound the session; no command
            if self._grasp_start is None:
                self._grasp_start = t - cfg.delay  # the master started one link delay ago
            self.started = True
            refused = self._vet(t, msg)
            if refused:
                self._refuse(t, msg, refused)
                continue
            if isinstance(msg, StreamCommand):
                if self.hold is HoldReason.NONE and self._resync == 0:
                    self.commands.push(msg)
            elif isinstance(msg, ExecutePath):
                self._use_joints(t, msg.redundant_joints)
                self.follow = PathFollower(np.array(msg.times), np.array(msg.joints), 1.0, cfg.track_gain)
                self.follow_id, self._follow_tau = msg.msg_id, 0.0
            elif isinstance(msg, Resume):
                if self.latch.resume():
                    self._leave_hold(t, "the operator resumed")
            elif isinstance(msg, EndSession):
                self.ended = True
            elif isinstance(msg, PhaseChange):
                self._use_joints(t, msg.redundant_joints)
                if msg.phase == Phase.SAFE_HOLD.name:
                    self._saw_master_safe = True
                    if self._resync == 1:
                        self._resync = 2
                elif self._resync == 2:
                    self._resync = 0  # the master has restarted its twin here: follow it again
        self.link.service(t)

    def _watch_link(self, t: float) -> None:
        """The link watchdog: no admitted master message for ``timeout`` is a lost link."""
        cfg = self.cfg
        if self.started and not self.ended and self.link.last_valid is not None and \
                t - self.link.last_valid > cfg.timeout + 1e-9:
            self._fault(t, HoldReason.LINK,
                        f"no valid master message for {t - self.link.last_valid:.2f} s "
                        f"(timeout {cfg.timeout:g} s)")

    def _read_robot(self, t: float, tau: float, cmd: StreamCommand) -> _Reading:
        """The robot's joints and wrist sensors (faults injected; a bad joint reading replaced by
        the last good one)."""
        slave = self.slave
        if cmd.release and getattr(slave, "fixture_active", False):
            slave.release()
        q, raw = slave.read()
        q = corrupt_joints(active(self.faults, JOINT_KINDS, tau), q)
        joints_bad = self.monitor.check_joints(q, t, self.robot)
        if joints_bad:  # no valid joint reading: work on the last good one; the servos hold
            q = self._last_good_q(slave)
        sensor_faults = active(self.faults, SENSOR_KINDS, tau)
        if sensor_faults:
            if self._frozen is None:
                self._frozen = raw.copy()
            w = corrupt_reading(sensor_faults, raw, self._frozen)
        else:
            self._frozen = raw.copy()
            w = raw
        return _Reading(q=q, w=w, joints_bad=joints_bad,
                        released=not getattr(slave, "fixture_active", False))

    def _measure(self, r: _Reading) -> None:
        """What the reading says, at the controller's own kinematics pass at q (read here, once
        the grasp settings are in, and reused by its tick): the internal and external wrench
        and each hand's squeeze."""
        q, w = r.q, r.w
        kin = self.ctrl.state_at(q)
        tip_points = kin.tips[:, :, 3].copy()
        R_obj = object_frame(kin.tips)[:3, :3]
        squeeze = None
        if np.all(np.isfinite(w)):
            P = self.ctrl.params
            tips = tip_wrenches_from_sensors(w, kin.world_T(kin.ft), tip_points, P.tool_mass,
                                             P.tool_com, P.sensor_sign)
            h_r = internal_wrench_in_object(tips, R_obj)
            f_a = tips[0, :3] + tips[1, :3]
            h_a = tips[0] + tips[1]
            # each hand's own squeeze along x_a (arm 1 to arm 2): what its sensor alone says
            x_a = R_obj[:, 0]
            squeeze = np.array([float(tips[0, :3] @ x_a), -float(tips[1, :3] @ x_a)])
            if h_r[0] * (squeeze[0] + squeeze[1]) < 0.0:  # the squeeze's sign as h_r's
                squeeze = -squeeze
        else:
            h_r, f_a, h_a = np.full(6, np.nan), None, np.full(6, np.nan)
        r.kin, r.tip_points, r.R_obj = kin, tip_points, R_obj
        r.h_r, r.f_a, r.h_a, r.squeeze = h_r, f_a, h_a, squeeze

    # -- decide ---------------------------------------------------------------------------------

    def _grasp_settings(self, cmd: StreamCommand, released: bool) -> tuple[np.ndarray, float]:
        """The command's squeeze and relative modes into the controller; the setpoint h_r,d
        (6,) [N, N m] and the share of the full squeeze it is (the grasp ramp)."""
        # once the hands alone carry the object, no command may loosen the grip (a master that
        # restarts begins with its grasp ramp: the slave keeps the full squeeze)
        scale = cmd.scale if cmd.kind is CommandKind.GRASP and not released else 1.0
        base = np.asarray(cmd.internal_force, dtype=float)
        if not np.all(np.isfinite(base)):
            base = np.asarray(self.cfg.internal_force, dtype=float)
        h_des = scale * base
        self.ctrl.set_internal_force(h_des)
        modes = self._default_modes if cmd.position_mask == 255 else \
            tuple("position" if cmd.position_mask >> i & 1 else "force" for i in range(6))
        stopping = self.hold_by_position and cmd.kind is CommandKind.HOLD and released
        if stopping and cmd.position_mask == 255:
            modes = (modes[0],) + ("position",) * 5
        # the first HOLD command after a carry: hold the object and the hands where they are,
        # not where the carry's references had got to (the pose loop would close the tracking
        # error the stop left, 0.05 mm / 0.1 mrad on the Pandas, in the HOLD). Not after a
        # self-motion (RATES, FOLLOW): its references are where the hands must stay, and
        # re-capturing them would keep whatever drift the motion left
        recapture = stopping and self._prev_kind is CommandKind.COOPERATIVE
        if modes != self._modes:
            held = any(m == "position" and o == "force" for m, o in zip(modes, self._modes,
                                                                         strict=True))
            self.ctrl.set_relative_mode(modes)
            recapture = recapture or held  # the relative pose where the hands are now
            self._modes = modes
        if recapture:
            self.ctrl.reset(keep_warm_start=True)
        return h_des, scale

    def _validate(self, t: float, r: _Reading, h_des: np.ndarray, scale: float) -> np.ndarray | None:
        """Whether the readings are good (the latch takes a bad one), and the wrenches the force
        loop may use: None where no reading may reach it."""
        weight = getattr(self.slave, "object_mass", None)
        # before any master: the servos hold still, and readings steady because nothing moves
        # are no sensor fault (no frozen-reading hold, no squeeze on the slave's own)
        bad = r.joints_bad
        if not bad and self.started:
            bad = self.monitor.check(r.w, r.h_r, h_des,
                                     r.f_a if r.released and scale >= 1.0 else None,
                                     None if weight is None else weight * 9.81,
                                     force_controlled=self._modes[0] == "force", t=t,
                                     squeeze=r.squeeze)
        real = bool(bad) and not r.joints_bad and self.monitor.real_excursion
        was = self.latch.reason
        self._on_latch(t, was, self.latch.reading(t, bad or "", "force excursion" if real else "bad sensor"))
        # a bad sensor reaches no force loop; a real excursion (the sensors are right) does, so
        # the hold brings the squeeze back to its setpoint
        if bad:
            return r.w if real else None
        if self.hold is HoldReason.SENSOR and self.hold_cause != "force excursion":
            return None
        return r.w

    def _controller_command(self, cmd: StreamCommand, fresh: bool, q: np.ndarray) -> Command:
        """The controller's command for the stream command (a stale one moves nothing; SAFE_HOLD
        holds the object still)."""
        cfg, dt = self.cfg, self.cfg.dt
        if self.hold is not HoldReason.NONE:
            command = Command(Mode.COOPERATIVE)
        elif cmd.kind is CommandKind.COOPERATIVE:
            command = Command(Mode.COOPERATIVE, np.array(cmd.twist) if fresh else None)
        elif cmd.kind is CommandKind.RATES:
            command = Command(Mode.REDUNDANCY, redundant_rates=cmd.rates if fresh else (0.0, 0.0))
        elif cmd.kind is CommandKind.FOLLOW and self.follow is not None:
            f = self.follow
            tau_f = self._follow_tau
            command = Command(Mode.REDUNDANCY, redundant_rates=f.rates(tau_f, q[self._jidx], dt))
            self._follow_tau += dt
            err = np.abs(f.target(f.duration) - q[self._jidx]).max()
            if tau_f >= f.duration and err < cfg.arrive_tolerance:
                self.done_id = self.follow_id
        else:
            command = Command(Mode.COOPERATIVE)
        if cmd.kind is CommandKind.COOPERATIVE and self._prev_kind in (CommandKind.FOLLOW, CommandKind.RATES):
            self.ctrl.reset()  # cooperation resumes from the configuration reached
        self._prev_kind = cmd.kind
        return command

    # -- command --------------------------------------------------------------------------------

    def _command(self, t: float, tau: float, r: _Reading, command: Command,
                 wrenches: np.ndarray | None) -> tuple[Any, np.ndarray, int, tuple[str, float, str]]:
        """The controller's tick (guarded: a fault holds the servos), the latch told, and the
        joint rates commanded to the robot. Returns (tick or None, qdot, status code, the
        degraded tick's explanation)."""
        waiting = not self.started
        if r.joints_bad or waiting:  # no tick on a stale configuration / before a master: zero
            tick, why = None, ""      # rates, the servos hold their targets
        else:
            tick, why = safe_tick(partial(self._call.step, reuse_state=True), tau, r.q, command,
                                  wrenches)
        was = self.latch.reason
        self._on_latch(t, was, self.latch.tick(t, tick is not None, why))
        level, residual, binding = degraded_explanation(tick, self.ctrl)
        if level and self.degraded_first is None:
            # the terminal is told once a run, at its first degraded tick
            self.degraded_first = (t, level, residual, binding)
            msg = (f"the run starts degrading: level {level} not met (residual {residual:.3g}), "
                   f"binding joints: {binding.replace(',', ', ') or 'none at a bound'}")
            self.events.append((t, msg))
            log.warning("slave t = %.2f s: %s", t, msg)
        self._degrading = bool(level)
        if tick is None:
            qdot = np.zeros(self.robot.nq)
            status = 0 if waiting and not r.joints_bad else 3
        else:
            qdot = tick.qdot
            status = {Status.OK: 0, Status.DEGRADED: 1, Status.FAILED: 2}[tick.status]
        recovered = self.latch.recovered(t)
        if recovered:
            self._leave_hold(t, recovered)
        self.slave.command(qdot)
        return tick, qdot, status, (level, residual, binding)

    # -- record ---------------------------------------------------------------------------------

    def _record(self, t: float, r: _Reading, cmd: StreamCommand, h_des: np.ndarray, tick: Any,
                qdot: np.ndarray, status: int, explained: tuple[str, float, str]) -> SlaveState:
        """The tick's record, the report to the master, and the robot's step."""
        slave = self.slave
        level, residual, binding = explained
        w_slave, flanges = r.kin.manipulability(), r.kin.world_T(r.kin.flanges)  # (before the tick)
        h_true = np.full(6, np.nan)  # the simulator's truth (a real robot has none)
        if hasattr(slave, "contact_wrenches"):
            h_true = internal_wrench_in_object(slave.contact_wrenches(r.tip_points), r.R_obj)
        pose7 = np.full(7, np.nan)
        T_obj = np.full((4, 4), np.nan)
        if hasattr(slave, "object_pose"):
            T_obj = slave.object_pose()
            pose7 = _pose7(T_obj)
        qd = slave.qdot() if hasattr(slave, "qdot") else np.zeros(self.robot.nq)
        echo_seq, echo_t, echo_rx = self._echo
        tick_time = tick.timings.total if tick is not None and tick.timings else math.nan
        q, h_r, h_a = r.q, r.h_r, r.h_a
        self.log.append(SlaveTick(
            t=t, q_slave=q.copy(), qdot_slave=qd, w_slave=w_slave, h_r=h_r, h_r_true=h_true,
            h_r_des=h_des, object_slave=T_obj, flange_slave=flanges, status_slave=STATUS_NAMES[status],
            safe_hold=self.hold.name, tick_time=tick_time, command_slave=cmd.kind.name,
            master_age=math.nan if self.link.last_valid is None else t - self.link.last_valid,
            qdot_cmd=np.array(qdot, dtype=float), h_a=h_a,
            # which relative axes (bit i: Sigma_a axis i) were held by position, not by force
            position_axes=sum(1 << i for i, m in enumerate(self._modes) if m == "position"),
            degraded_level=level, degraded_residual=residual, degraded_joints=binding,
            safe_hold_cause=self.hold_cause,
            wrench_sensor=np.array(r.w, dtype=float).reshape(2, 6)))  # as read (session.mcap)
        state = SlaveState(t_slave=t, q=tuple(q), qdot=tuple(qd), h_r=tuple(h_r),
                           h_r_true=tuple(h_true), h_r_des=tuple(h_des), object_pose=tuple(pose7),
                           safe_hold=self.hold, status=status, done_id=self.done_id,
                           echo_seq=echo_seq, echo_t=echo_t,
                           echo_age=self.link.now(t) - echo_rx if echo_seq >= 0 else 0.0,
                           tick_time=tick_time, command=cmd.kind, h_a=tuple(h_a))
        self.link.send(t, state)
        slave.step(self.cfg.dt)
        return state

    def _last_good_q(self, slave: Any) -> np.ndarray:
        """The configuration to work on while the joint reading is bad [rad]: the last good
        reading, else (none yet) the servos' targets, else the nominal grasp."""
        if self.monitor.q_good is not None:
            return self.monitor.q_good.copy()
        target = getattr(slave, "servo_target", None)
        if target is not None:
            return np.asarray(target(), dtype=float)
        return np.array(self.robot.nominal_q if self.robot.nominal_q is not None
                        else np.clip(np.zeros(self.robot.nq), self.robot.lower, self.robot.upper))

    def explanation_columns(self) -> dict[str, np.ndarray]:
        """The log's columns that explain the run (for the Sec. V telemetry): per tick the
        degraded level (its name, "": not degraded), its residual, the binding joints (comma-separated) and
        what a SAFE_HOLD is ("force excursion", "bad sensor", "link", "controller"; "" without)."""
        return {k: self.log.column(k) for k in ("degraded_level", "degraded_residual",
                                                     "degraded_joints", "safe_hold_cause")}

    def arrays(self) -> dict[str, np.ndarray]:
        out = self.log.arrays()
        out["joint_names"] = np.array(self.robot.joint_names)
        return out

