"""The two stations of model-based teleoperation, joined by a :class:`~qpctrl.teleop.link.Link`.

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
from collections import deque
from dataclasses import dataclass, field, replace
from functools import partial
from typing import Any

import numpy as np

from ..controller import Command, Controller, Mode, Status
from ..cooperative import (
    cooperative_kinematics,
    internal_wrench_in_object,
    nominal_grasp,
    object_frame,
    tip_wrenches_from_sensors,
)
from ..errors import InvalidInput
from ..robot import DualArm
from ..sim.experiment import raised_cosine
from .faults import (
    JOINT_KINDS,
    SENSOR_KINDS,
    Fault,
    FaultyController,
    active,
    corrupt_joints,
    corrupt_reading,
)
from .link import Link
from .master import MasterDevice, MasterInput, redundant_rates_from_forces
from .messages import (
    Ack,
    CommandKind,
    EndSession,
    ExecutePath,
    HoldReason,
    PhaseChange,
    Resume,
    SlaveState,
    StreamCommand,
)
from .phases import PHASES, Phase, RehearsalOutcome, Signals, next_phase, update_held
from .safety import SafetyLimits, SafetyReport, check_path

__all__ = ["MasterStation", "SlaveStation", "SensorMonitor", "SensorLimits", "Transition",
           "PathFollower", "safe_tick", "make_controller", "raised_cosine", "stop_scale",
           "STOP_TIME"]

log = logging.getLogger("qpctrl")

STATUS_NAMES = ("OK", "DEGRADED", "FAILED", "FAULT")  # SlaveState.status codes
_HOLD_NAMES = {HoldReason.SENSOR: "sensor", HoldReason.LINK: "link", HoldReason.CONTROLLER: "controller"}


@dataclass(frozen=True)
class Transition:
    """One logged phase change at master time ``t`` [s]."""

    t: float
    old: Phase
    new: Phase
    reason: str


class PathFollower:
    """Tracks a recorded path's redundant-joint trajectory through the null space.

    rate_i(tau) = (j_i(tau + dt) - j_i(tau)) / dt + k (j_i(tau) - measured_i): feed-forward of the
    recorded motion plus feedback [1/s], so the follower arrives where the path ends.

    Args:
        times: (N,) sample times [s]; joint_values: (N, 2) redundant joints [rad];
        speed: how many times faster than recorded; gain: k [1/s].
    """

    def __init__(self, times: np.ndarray, joint_values: np.ndarray, speed: float, gain: float):
        times = np.asarray(times, dtype=float)
        self.times = (times - times[0]) / speed
        self.values = np.asarray(joint_values, dtype=float)  # (N, 2)
        self.gain = gain

    def target(self, tau: float) -> np.ndarray:
        return np.array([np.interp(tau, self.times, self.values[:, a]) for a in range(2)])

    def rates(self, tau: float, measured: np.ndarray, dt: float) -> np.ndarray:
        ff = (self.target(tau + dt) - self.target(tau)) / dt
        return ff + self.gain * (self.target(tau) - measured)

    @property
    def duration(self) -> float:
        return float(self.times[-1])


def make_controller(robot: DualArm, cfg: Any, grasp: Any) -> Controller:
    """A Controller with the session's gains (``cfg``: a :class:`~qpctrl.teleop.session.TeleopConfig`)."""
    kf = (cfg.force_gain,) * 3 + (cfg.moment_gain,) * 3
    # "auto" is chosen per arm at each stop (MasterStation._choose_joints); until then the default
    joint = "default" if cfg.redundant_joint == "auto" else cfg.redundant_joint
    return Controller(robot, solver=cfg.solver, dt=cfg.dt, redundant_joint=joint,
                      grasp=grasp, kp=cfg.pose_gain, kf=kf, internal_force=cfg.internal_force,
                      relative_mode=tuple(getattr(cfg, "relative_mode", ("force",) * 6)),
                      collision=bool(getattr(cfg, "collision", True)),
                      tool_mass=robot.tool_mass, tool_com=robot.tool_com)


def safe_tick(call: Any, *args: Any) -> tuple[Any, str]:
    """Run one controller tick; a raise, a FAILED status or a non-finite velocity is a fault.

    Returns:
        ``(tick, "")`` for a good tick, or ``(None, reason)``: the caller commands zero velocity.
    """
    try:
        tick = call(*args)
    except Exception as err:  # noqa: BLE001 - any back-end failure is a fault, never a crash
        return None, f"controller raised {type(err).__name__}: {err}"
    if tick.status is Status.FAILED:
        return None, f"controller tick FAILED: {tick.message}"
    if not np.all(np.isfinite(tick.qdot)):
        return None, "controller tick returned a non-finite velocity"
    return tick, ""


# ----------------------------------------------------------------------------------------------
# the slave station


@dataclass(frozen=True)
class SensorLimits:
    """What a valid wrist reading (and joint reading) looks like.

    Attributes:
        force_range: |each force component| below this [N]; torque_range: [N m].
        max_force_rate: change of any force component per second [N/s]; max_torque_rate [N m/s].
        agreement: |[h_r]_x - [h_r,d]_x| and |f_a - m g| (the arms carry the object's weight)
            below this [N], once the grasp is under way.
        freeze_ticks: this many bit-identical readings in a row is a frozen sensor.
        settle_time: after a step of the setpoint, the internal force is not compared for this
            long [s].
        recover_time: readings good for this long end a sensor SAFE_HOLD [s].
        joint_margin: a joint reading beyond its position limit by more than this is bad [rad].
        joint_jump: a joint reading further from the last good reading than twice the joint's
            velocity limit times the time since the previous reading, plus this, is bad (an
            encoder glitch) [rad]. While readings are bad the servos hold their targets (zero
            rates), so the joints do not move away from the last good reading.
    """

    force_range: float = 300.0
    torque_range: float = 30.0
    max_force_rate: float = 1500.0
    max_torque_rate: float = 300.0
    agreement: float = 20.0
    freeze_ticks: int = 5
    recover_time: float = 0.1
    settle_time: float = 1.0
    joint_margin: float = 0.05
    joint_jump: float = 0.01


class SensorMonitor:
    """Validates the wrist readings tick by tick (see :class:`SensorLimits`)."""

    def __init__(self, limits: SensorLimits, dt: float) -> None:
        self.limits, self.dt = limits, dt
        self._prev: np.ndarray | None = None
        self._same = np.zeros(2, dtype=int)
        self._setpoint: float | None = None
        self._setpoint_t = -np.inf
        self.q_good: np.ndarray | None = None  # the last good joint reading [rad]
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
              t: float | None = None) -> str:
        """The reason the reading ``w`` (2, 6) is bad, or "" when it is good.

        Args:
            h_r: internal wrench computed from it, Sigma_a [N, N m] (None: not computed).
            h_r_des: the setpoint [N, N m] (its x is compared when >= 1 N).
            f_a: (3,) total force of both hands on the object [N], world axes (None: skip).
            weight: the object's weight m g [N] when the hands alone carry it (None: skip).
            force_controlled: x_a is under force control (else its force is not compared).
            t: the time [s]; the internal force is compared only once the setpoint has been
                steady for ``settle_time`` (a new setpoint takes the loop a moment to reach).
        """
        L = self.limits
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
        if prev is not None and np.all(np.isfinite(prev)):
            df = np.abs(w[:, :3] - prev[:, :3]).max() / self.dt
            dn = np.abs(w[:, 3:] - prev[:, 3:]).max() / self.dt
            if df > L.max_force_rate or dn > L.max_torque_rate:
                return f"wrist reading changes too fast ({df:.0f} N/s, {dn:.0f} N m/s)"
        if h_r is not None and force_controlled and steady and h_r_des[0] >= 1.0 and \
                abs(h_r[0] - h_r_des[0]) > L.agreement:
            return f"internal force {h_r[0]:.1f} N disagrees with the setpoint {h_r_des[0]:.1f} N"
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

    def __init__(self, robot: DualArm, slave: Any, config: Any, link: Link,
                 faults: tuple[Fault, ...] = (), sensor_limits: SensorLimits | None = None) -> None:
        self.robot, self.slave, self.cfg, self.link = robot, slave, config, link
        self.grasp = nominal_grasp(robot)
        self.ctrl = make_controller(robot, config, self.grasp)
        self.faults = tuple(faults)
        self._call = FaultyController(self.ctrl, self.faults)
        self.monitor = SensorMonitor(sensor_limits or SensorLimits(), config.dt)
        j = self.ctrl.joint_index
        self._jidx = np.array([j[0], robot.arm_dof + j[1]])
        self.queue: deque[StreamCommand] = deque()
        # A slave that fell behind (a stalled loop) plays the backlog out one command per tick
        # while it catches up; beyond this many it merges commands (a jerk, so only then).
        self.max_backlog = max(3, int(round(0.5 / config.dt)))
        # A tick whose command is late (jitter) or lost repeats the last twist or rates instead of
        # stopping the arms for a tick (a jolt the wrist and the grasp feel: 0.17 mrad at the
        # flanges for one late command of a Sec. V run over Zenoh), for at most this many ticks
        # (50 ms). The master's tick numbers tell a late command from a lost one: a late one,
        # arriving after its tick was played ahead, is dropped, so the motion stays whole either
        # way. _played: the master tick last played; _ahead: how many of them were extrapolated;
        # extrapolated: all such ticks of the run.
        self.max_extrapolation = max(1, int(round(0.05 / config.dt)))
        self._played, self._ahead = -1, 0
        self.extrapolated = 0
        self.command = StreamCommand(kind=CommandKind.GRASP, scale=0.0)
        self.follow: PathFollower | None = None
        self.follow_id = -1
        self._follow_tau = 0.0
        self.done_id = -1
        self.hold = HoldReason.NONE
        self.hold_reason = ""
        self._good_since: float | None = None
        self._sensor_bad = False
        self._prev_kind = CommandKind.GRASP
        self._default_modes = tuple(getattr(config, "relative_mode", ("force",) * 6))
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
        self.log: dict[str, list[Any]] = {k: [] for k in (
            "t", "q_slave", "qdot_slave", "w_slave", "h_r", "h_r_true", "h_r_des", "object_slave",
            "flange_slave", "status_slave", "safe_hold", "tick_time", "command", "master_age",
            "qdot_cmd", "h_a", "position_axes")}

    # -- safety state ---------------------------------------------------------------------------

    def _enter_hold(self, t: float, reason: HoldReason, why: str) -> None:
        if self.hold is HoldReason.LINK and reason is not HoldReason.LINK:
            return  # a link SAFE_HOLD is left only by the operator
        if self.hold is reason:
            return
        if self.hold is HoldReason.NONE:
            self._saw_master_safe = False
        self.hold, self.hold_reason = reason, why
        self._good_since = None
        self.ctrl.reset()  # hold the pose reached, and the grasp's relative pose as it is now
        self.queue.clear()
        self._ahead = 0
        self.follow = None
        msg = f"SAFE_HOLD ({_HOLD_NAMES[reason]}): {why}"
        self.events.append((t, msg))
        log.warning("slave t = %.2f s: %s", t, msg)

    def _leave_hold(self, t: float, why: str) -> None:
        self.events.append((t, f"SAFE_HOLD ends: {why}"))
        log.info("slave t = %.2f s: SAFE_HOLD ends: %s", t, why)
        self.hold, self.hold_reason = HoldReason.NONE, ""
        self._resync = 2 if self._saw_master_safe else 1
        self.ctrl.reset()
        self.queue.clear()
        self._ahead = 0
        self.command = StreamCommand(kind=CommandKind.HOLD)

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
        """One slave tick at slave time ``t`` [s]: messages, safety, controller, robot, report."""
        cfg, dt = self.cfg, self.cfg.dt
        self.t = t
        for msg in self.link.receive(t):
            self._echo = (msg.seq, msg.t_sent, self.link.last_received_t)
            if self._grasp_start is None:
                self._grasp_start = t - cfg.delay  # the master started one link delay ago
            self.started = True
            if isinstance(msg, StreamCommand):
                if self.hold is HoldReason.NONE and self._resync == 0:
                    self.queue.append(msg)
            elif isinstance(msg, ExecutePath):
                self._use_joints(t, msg.redundant_joints)
                self.follow = PathFollower(np.array(msg.times), np.array(msg.joints), 1.0, cfg.track_gain)
                self.follow_id, self._follow_tau = msg.msg_id, 0.0
            elif isinstance(msg, Resume):
                if self.hold is HoldReason.LINK:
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
        tau = self._tau(t)
        if self.started and not self.ended and self.link.last_valid is not None and \
                t - self.link.last_valid > cfg.timeout + 1e-9:
            self._enter_hold(t, HoldReason.LINK,
                             f"no valid master message for {t - self.link.last_valid:.2f} s "
                             f"(timeout {cfg.timeout:g} s)")

        # the command of this tick: one stream command per tick, in order
        if self._resync:
            self.command = StreamCommand(kind=CommandKind.HOLD)
        following = self.hold is HoldReason.NONE and self._resync == 0
        if following and self.queue:
            while len(self.queue) > self.max_backlog:  # far behind: merge, keeping the total motion
                a = self.queue.popleft()
                b = self.queue[0]
                if a.kind is b.kind and a.kind in (CommandKind.COOPERATIVE, CommandKind.RATES):
                    self.queue[0] = replace(b, twist=tuple(np.add(a.twist, b.twist)),
                                            rates=tuple(np.add(a.rates, b.rates)))
            while self.queue and self._ahead and self.queue[0].kind is self.command.kind and \
                    self._played - self._ahead < self.queue[0].tick <= self._played:
                self.queue.popleft()  # late: its tick was already played ahead
        if following and self.queue:
            self.command = self.queue.popleft()
            self._played, self._ahead = self.command.tick, 0
            fresh = True
        elif following and self.command.kind in (CommandKind.COOPERATIVE, CommandKind.RATES) \
                and self._ahead < self.max_extrapolation:
            fresh = True  # late or lost: the last twist or rates once more (see max_extrapolation)
            self._played += 1
            self._ahead += 1
            self.extrapolated += 1
        else:
            fresh = False
        cmd = self.command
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
        released = not getattr(slave, "fixture_active", False)
        # once the hands alone carry the object, no command may loosen the grip (a master that
        # restarts begins with its grasp ramp: the slave keeps the full squeeze)
        scale = cmd.scale if cmd.kind is CommandKind.GRASP and not released else 1.0
        base = np.asarray(cmd.internal_force, dtype=float)
        if not np.all(np.isfinite(base)):
            base = np.asarray(cfg.internal_force, dtype=float)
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
        # the controller's own kinematics pass at q, read here and reused by its tick
        kin = self.ctrl.state_at(q)
        tip_points = kin.tips[:, :, 3].copy()
        R_obj = object_frame(kin.tips)[:3, :3]
        if np.all(np.isfinite(w)):
            P = self.ctrl.params
            tips = tip_wrenches_from_sensors(w, kin.world_T(kin.ft), tip_points, P.tool_mass,
                                             P.tool_com, P.sensor_sign)
            h_r = internal_wrench_in_object(tips, R_obj)
            f_a = tips[0, :3] + tips[1, :3]
            h_a = tips[0] + tips[1]
        else:
            h_r, f_a, h_a = np.full(6, np.nan), None, np.full(6, np.nan)
        weight = getattr(slave, "object_mass", None)
        bad = joints_bad or self.monitor.check(w, h_r, h_des,
                                               f_a if released and scale >= 1.0 else None,
                                               None if weight is None else weight * 9.81,
                                               force_controlled=self._modes[0] == "force", t=t)
        if bad:
            self._sensor_bad = True
            self._enter_hold(t, HoldReason.SENSOR, bad)
            self._good_since = None
        elif self._sensor_bad:
            self._sensor_bad = False
            self._good_since = t
        # the controller command
        wrenches: np.ndarray | None = None if bad or self.hold is HoldReason.SENSOR else w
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
        w_slave, flanges = kin.manipulability(), kin.world_T(kin.flanges)  # (before the tick)
        if joints_bad:  # no tick on a stale configuration: zero rates, the servos hold their targets
            tick, why = None, ""
        else:
            tick, why = safe_tick(partial(self._call.step, reuse_state=True), tau, q, command,
                                  wrenches)
        if tick is None:
            if why:
                self._enter_hold(t, HoldReason.CONTROLLER, why)
                self._good_since = None
            qdot = np.zeros(self.robot.nq)
            status = 3
        else:
            qdot = tick.qdot
            status = {Status.OK: 0, Status.DEGRADED: 1, Status.FAILED: 2}[tick.status]
            if self.hold is HoldReason.CONTROLLER and self._good_since is None:
                self._good_since = t
        if self.hold in (HoldReason.SENSOR, HoldReason.CONTROLLER) and self._good_since is not None \
                and not self._sensor_bad and t - self._good_since >= self.monitor.limits.recover_time - 1e-9:
            self._leave_hold(t, f"readings and ticks good for {self.monitor.limits.recover_time:g} s")
            self._good_since = None
        slave.command(qdot)

        # ground truth and the report
        h_true = np.full(6, np.nan)
        if hasattr(slave, "contact_wrenches"):
            h_true = internal_wrench_in_object(slave.contact_wrenches(tip_points), R_obj)
        pose7 = np.full(7, np.nan)
        T_obj = np.full((4, 4), np.nan)
        if hasattr(slave, "object_pose"):
            T_obj = slave.object_pose()
            pose7 = _pose7(T_obj)
        qd = slave.qdot() if hasattr(slave, "qdot") else np.zeros(self.robot.nq)
        echo_seq, echo_t, echo_rx = self._echo
        tick_time = tick.timings.total if tick is not None and tick.timings else math.nan
        L = self.log
        L["t"].append(t)
        L["q_slave"].append(q.copy())
        L["qdot_slave"].append(qd)
        L["w_slave"].append(w_slave)
        L["h_r"].append(h_r)
        L["h_r_true"].append(h_true)
        L["h_r_des"].append(h_des)
        L["object_slave"].append(T_obj)
        L["flange_slave"].append(flanges)
        L["status_slave"].append(status)
        L["safe_hold"].append(self.hold.name)
        L["tick_time"].append(tick_time)
        L["command"].append(cmd.kind.name)
        L["qdot_cmd"].append(np.array(qdot, dtype=float))
        L["h_a"].append(h_a)
        L["master_age"].append(math.nan if self.link.last_valid is None else t - self.link.last_valid)
        # which relative axes (bit i: Sigma_a axis i) were held by position, not by force
        L["position_axes"].append(sum(1 << i for i, m in enumerate(self._modes) if m == "position"))
        state = SlaveState(t_slave=t, q=tuple(q), qdot=tuple(qd), h_r=tuple(h_r),
                           h_r_true=tuple(h_true), h_r_des=tuple(h_des), object_pose=tuple(pose7),
                           safe_hold=self.hold, status=status, done_id=self.done_id,
                           echo_seq=echo_seq, echo_t=echo_t,
                           echo_age=self.link.now(t) - echo_rx if echo_seq >= 0 else 0.0,
                           tick_time=tick_time, command=cmd.kind, h_a=tuple(h_a))
        self.link.send(t, state)
        slave.step(dt)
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

    def arrays(self) -> dict[str, np.ndarray]:
        out = {k: np.asarray(v) for k, v in self.log.items()}
        out["joint_names"] = np.array(self.robot.joint_names)
        return out


def _pose7(T: np.ndarray) -> np.ndarray:
    import pinocchio as pin

    quat = pin.Quaternion(T[:3, :3])  # x, y, z, w
    return np.r_[T[:3, 3], quat.w, quat.x, quat.y, quat.z]


def pose_from7(p: np.ndarray) -> np.ndarray:
    """world_T_object (4, 4) from a position and a (w, x, y, z) quaternion; NaN in, NaN out."""
    if not np.all(np.isfinite(p)):
        return np.full((4, 4), np.nan)
    import pinocchio as pin

    T = np.eye(4)
    T[:3, :3] = pin.Quaternion(p[3], p[4], p[5], p[6]).normalized().toRotationMatrix()
    T[:3, 3] = p[:3]
    return T


# ----------------------------------------------------------------------------------------------
# the master station


@dataclass
class _Path:
    """A recorded joint path: times [s] from its start and configurations (N, 2n) [rad]."""

    t: list[float] = field(default_factory=list)
    q: list[np.ndarray] = field(default_factory=list)

    def add(self, t: float, q: np.ndarray) -> None:
        self.t.append(t)
        self.q.append(q.copy())

    def array(self) -> np.ndarray:
        return np.array(self.q)


class MasterStation:
    """The operator's side: device, phase machine, virtual twin, ghost, rehearsal, log.

    Args:
        robot: the dual-arm model.
        master: the operator's device.
        config: :class:`~qpctrl.teleop.session.TeleopConfig`.
        q0: (2n,) the configuration the robot starts in [rad].
        link: this station's end of the link.
        faults: injected faults (recorded in the summary; they act in the slave and the link).
        background: check the rehearsal path in a worker thread (a real-time master keeps its
            tick rate meanwhile; the virtual arm starts once the check is done). False: in the
            tick, deterministically (one process).
    """

    def __init__(self, robot: DualArm, master: MasterDevice, config: Any, q0: np.ndarray,
                 link: Link, faults: tuple[Fault, ...] = (), background: bool = False) -> None:
        self.background = background
        self._pool: Any = None
        self._pending_check: Any = None
        self.robot, self.master, self.cfg, self.link = robot, master, config, link
        self.grasp = nominal_grasp(robot)
        self.ctrl_virtual = make_controller(robot, config, self.grasp)
        self.ctrl_ghost = make_controller(robot, config, self.grasp)
        self.j = self.ctrl_virtual.joint_index
        self._jidx = np.array([self.j[0], self.robot.arm_dof + self.j[1]])
        # redundant_joint = "auto": chosen per arm at each stop (_choose_joints), from these
        self.auto_joint = getattr(config, "redundant_joint", "") == "auto"
        self._default_joints = tuple(self.j)
        self.joint_choices: list[dict[str, Any]] = []  # every auto choice: arm, joint, why
        self.faults = tuple(faults)
        self.t = 0.0
        self.k = 0
        self.last_input: MasterInput | None = None
        self.inputs: list[tuple[float, MasterInput]] = []
        self.phase = Phase.HOLD  # during the grasp; COOPERATIVE once the grasp has settled
        self.q0 = np.array(q0, dtype=float)
        self.q_virtual = self.q0.copy()
        self.q_ghost: np.ndarray | None = None
        self.q_stop: np.ndarray | None = None
        self.held = False
        self.transitions: list[Transition] = []
        self.events: list[tuple[float, str]] = []
        self.rehearsal_report: SafetyReport | None = None
        self._check_robot: DualArm | None = None  # the background check's copy of the robot
        self._ghost_path = _Path()
        self._virtual_path = _Path()
        self._rehearsal: PathFollower | None = None
        self._suggested: list[np.ndarray] = []  # the ghost's steps to the map's suggestion
        self._stop: tuple[float, np.ndarray] | None = None  # (start, twist) of a smooth stop
        self.suggestions: list[dict[str, Any]] = []  # every suggest press: arm, joint, outcome
        self._rehearsal_t0 = 0.0
        self._rehearsal_outcome = RehearsalOutcome.RUNNING
        self._virtual_flange0: np.ndarray | None = None
        self._execution_id = -1
        self.report: SlaveState | None = None
        self.rtt: list[float] = []
        self._safe_reason = ""
        self._resume_sent = False
        self._clear_since: float | None = None
        self._gap0: np.ndarray | None = None
        self._diverged = False
        self.ended = False
        self.log: dict[str, list[Any]] = {k: [] for k in (
            "t", "phase", "q_virtual", "q_slave", "q_ghost", "qdot_slave", "w_virtual", "w_slave",
            "w_ghost", "h_r", "h_r_true", "h_r_des", "s3_rate_cmd", "flange_virtual",
            "flange_slave", "object_slave", "status_slave", "safe_hold", "lever", "tick_time",
            "divergence", "rtt", "twist_cmd", "command_slave", "h_a", "redundant_joints")}

    # ------------------------------------------------------------------------------------------

    def _transition(self, new: Phase, reason: str) -> None:
        old = self.phase
        self.transitions.append(Transition(self.t, old, new, reason))
        log.info("t = %.2f s: %s -> %s: %s", self.t, old.name, new.name, reason)
        self.phase = new
        joints = (-1, -1)
        if self.auto_joint and old is Phase.HOLD and new in (Phase.PREVIEW, Phase.REDUNDANCY):
            joints = self._choose_joints()  # the arms are at rest: pick from the maps
        if new is not Phase.EXECUTION:
            self.link.send_reliable(self.t, PhaseChange(phase=new.name, redundant_joints=joints))
        if new is Phase.HOLD and old is Phase.COOPERATIVE:
            self.q_stop = self.q_virtual.copy()
            # a smooth stop: the last commanded twist ramps to zero over STOP_TIME
            last = self.log["twist_cmd"][-1] if self.log["twist_cmd"] else np.zeros(6)
            self._stop = (self.t, np.array(last, dtype=float)) if np.any(last) else None
        elif new is not Phase.HOLD:
            self._stop = None
        if new is Phase.PREVIEW and old is not Phase.REHEARSAL:
            self.q_ghost = self.q_virtual.copy()
            self.ctrl_ghost.reset()
            self._ghost_path = _Path()
            self._ghost_path.add(self.t, self.q_ghost)
        if new is Phase.REHEARSAL:
            self._start_rehearsal()
        if new is Phase.EXECUTION:
            path = self._virtual_path
            self._execution_id = self.link.send_reliable(self.t, ExecutePath(
                times=tuple(path.t), joints=tuple(map(tuple, path.array()[:, self._jidx].tolist())),
                redundant_joints=(int(self.j[0]), int(self.j[1]))))
            self.link.send_reliable(self.t, PhaseChange(phase=new.name))
        if old is Phase.SAFE_HOLD:
            if self.report is not None:  # the robot is the truth: the twin restarts where it is
                self.q_virtual = np.array(self.report.q)
            self._gap0 = None
            self._resume_sent = False
        if new is Phase.SAFE_HOLD:
            self.q_ghost = None
            self._rehearsal = None
        if new in (Phase.COOPERATIVE, Phase.HOLD, Phase.SAFE_HOLD) and \
                old not in (Phase.COOPERATIVE, Phase.HOLD):
            self.q_ghost = None
            self.ctrl_virtual.reset()  # new references at the configuration reached

    def _start_rehearsal(self) -> None:
        path = self._ghost_path.array()
        pose = self._object_pose(self.q_virtual)
        self._rehearsal = None
        self._rehearsal_outcome = RehearsalOutcome.RUNNING

        lim = self.cfg.safety
        if lim.min_manipulability == SafetyLimits().min_manipulability:
            # the final w is judged against the task's threshold (the robot's), unless set
            lim = replace(lim, min_manipulability=self.cfg.threshold)

        def check(robot: DualArm) -> SafetyReport:
            return check_path(robot, path, pose, lim, stride=max(1, len(path) // 200))

        if self.background:
            # a real-time master must keep talking to the slave while the path is checked
            from concurrent.futures import ThreadPoolExecutor

            if self._pool is None:
                self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="qpctrl-check")
                # the worker's own copy of the model's data: this thread keeps using self.robot
                self._check_robot = self.robot.copy()
            self._pending_check = self._pool.submit(check, self._check_robot)
        else:
            self._apply_check(check(self.robot))

    def _apply_check(self, report: SafetyReport) -> None:
        path = self._ghost_path.array()
        self.rehearsal_report = report
        self.events.append((self.t, report.summary()))
        log.info("rehearsal check: %s", report.summary())
        if not report.ok:
            self._rehearsal_outcome = RehearsalOutcome.REFUSED
            return
        self._rehearsal_outcome = RehearsalOutcome.RUNNING
        # Rehearsal follows the chosen configuration along the self-motion at the rehearsal
        # speed: the path is the ghost's distinct configurations (the time spent still in
        # PREVIEW is dropped), timed at the ghost's recorded rate.
        times, qs = _moving_part(np.array(self._ghost_path.t), path, self._jidx, self.cfg.dt)
        self._rehearsal = PathFollower(times, qs[:, self._jidx], self.cfg.rehearsal_speed,
                                       self.cfg.track_gain)
        self._rehearsal_t0 = self.t
        self._virtual_path = _Path()
        self._virtual_path.add(0.0, self.q_virtual)
        self._virtual_flange0 = self.robot.flange_poses(self.q_virtual)
        self.ctrl_virtual.reset()

    def close(self) -> None:
        """Stop the background checker, if one was started."""
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None

    def _object_pose(self, q: np.ndarray) -> np.ndarray:
        return cooperative_kinematics(self.robot.kinematics(q), self.grasp).world_T_object

    def _tick(self, ctrl: Controller, q: np.ndarray, command: Command) -> np.ndarray:
        """The twin's controller tick; a fault is logged and holds the twin still."""
        tick, why = safe_tick(partial(ctrl.step, reuse_state=True), q, command)
        if tick is None:
            self.events.append((self.t, f"master twin fault: {why}"))
            log.warning("master t = %.2f s: twin tick fault: %s", self.t, why)
            return np.zeros(self.robot.nq)
        return tick.qdot

    # ------------------------------------------------------------------------------------------

    def step(self, t: float) -> None:
        """One master tick at master time ``t`` [s] (grasp included)."""
        cfg, dt = self.cfg, self.cfg.dt
        self.t = t
        tau = max(0.0, t - cfg.grasp_duration)
        inp = self.master.read(tau)
        self.last_input = inp
        self.inputs.append((tau, inp))
        in_grasp = t < cfg.grasp_duration
        for msg in self.link.receive(t):
            if isinstance(msg, SlaveState):
                self.report = msg
                if msg.echo_seq >= 0 and math.isfinite(msg.echo_t):
                    self.rtt.append(self.link.last_received_t - msg.echo_t - msg.echo_age)
            elif isinstance(msg, Ack):  # pragma: no cover - consumed by the link
                pass
        self.link.service(t)
        # the twin's kinematics at this tick's configuration: its controller's one pass, which
        # the twin's tick reuses; the log records this configuration and these values
        kin_v = self.ctrl_virtual.state_at(self.q_virtual)
        self._q_logged = kin_v.q.copy()
        self._w_logged, self._flanges_logged = kin_v.manipulability(), kin_v.world_T(kin_v.flanges)
        w_v = tuple(self._w_logged.tolist())
        self.held = update_held(self.held, w_v, cfg.threshold, cfg.hysteresis)  # type: ignore[arg-type]

        # the slave's safety, mirrored
        silent = self.link.last_valid is None or t - self.link.last_valid > cfg.timeout + 1e-9
        slave_hold = self.report is not None and self.report.safe_hold is not HoldReason.NONE
        started = self.link.last_valid is not None or t > cfg.grasp_duration
        safe = started and (slave_hold or (silent and self.report is not None))
        if self.phase is Phase.SAFE_HOLD and not safe:
            # leave only on reports that have been clear for a round trip and the timeout
            if self._clear_since is None:
                self._clear_since = t
            wait = cfg.timeout + (self.rtt[-1] if self.rtt else 2 * cfg.delay)
            safe = t - self._clear_since < wait - 1e-9
        else:
            self._clear_since = None
        if safe and self.phase is not Phase.SAFE_HOLD:
            why = (f"slave in SAFE_HOLD ({_HOLD_NAMES[self.report.safe_hold]})" if slave_hold and self.report
                   else f"no slave report for {cfg.timeout:g} s")
            self._safe_reason = why
        if inp.resume and self.phase is Phase.SAFE_HOLD and not self._resume_sent:
            self.link.send_reliable(t, Resume())
            self._resume_sent = True
            self.events.append((t, "operator: resume"))

        if in_grasp and not safe:
            if t + dt >= cfg.grasp_duration - 1e-9:
                self._transition(Phase.COOPERATIVE, "grasp settled at the internal-force setpoint")
        else:
            done = self.report is not None and self._execution_id >= 0 and \
                self.report.done_id == self._execution_id
            signals = Signals(manipulability=w_v, lever_up=inp.lever_up, select=inp.select,  # type: ignore[arg-type]
                              ghost=cfg.ghost, rehearsal=self._rehearsal_outcome,
                              execution_done=done and self.phase is Phase.EXECUTION, held=self.held,
                              safe_hold=safe, stopping=self._stop is not None)
            new, reason = next_phase(self.phase, signals, cfg.threshold, cfg.hysteresis)
            if new is Phase.SAFE_HOLD:
                reason = f"{reason}: {self._safe_reason}"
            if new is not self.phase:
                self._transition(new, reason)
                if self.phase is Phase.PREVIEW and self._rehearsal_outcome is RehearsalOutcome.REFUSED:
                    self._rehearsal_outcome = RehearsalOutcome.RUNNING

        if self._pending_check is not None and self._pending_check.done():
            report = self._pending_check.result()
            self._pending_check = None
            if self.phase is Phase.REHEARSAL:
                self._apply_check(report)
        spec = PHASES[self.phase]
        s3_cmd = np.zeros(2)
        kind = CommandKind.HOLD
        twist: tuple[float, ...] = (0.0,) * 6
        rates: tuple[float, float] = (0.0, 0.0)
        scale, release = 1.0, False
        if in_grasp and self.phase is not Phase.SAFE_HOLD:
            kind = CommandKind.GRASP
            scale = raised_cosine(t / cfg.squeeze_time)
            release = t >= cfg.squeeze_time + cfg.settle_time
        elif self.phase is Phase.COOPERATIVE:
            qdot = self._tick(self.ctrl_virtual, self.q_virtual, Command(Mode.COOPERATIVE, inp.object_twist))
            self.q_virtual = self.q_virtual + dt * qdot
            kind, twist = CommandKind.COOPERATIVE, tuple(float(x) for x in inp.object_twist)
        elif self.phase is Phase.HOLD and self._stop is not None:
            # the stop's ramp: the last command's twist times stop_scale, down to zero (an abrupt
            # stop of a carry jolts the internal force; a stop that ends decelerating leaves the
            # arms swinging on their servos into the hold)
            t0, v0 = self._stop
            s = stop_scale((t + dt - t0) / STOP_TIME)
            if s <= 0.0:
                self._stop = None
            else:
                v = s * v0
                qdot = self._tick(self.ctrl_virtual, self.q_virtual, Command(Mode.COOPERATIVE, v))
                self.q_virtual = self.q_virtual + dt * qdot
                kind, twist = CommandKind.COOPERATIVE, tuple(float(x) for x in v)
        elif self.phase is Phase.REDUNDANCY:
            s3_cmd = redundant_rates_from_forces(inp.forces, cfg.K_a, spec.S1_matrix())
            qdot = self._tick(self.ctrl_virtual, self.q_virtual,
                              Command(Mode.REDUNDANCY, redundant_rates=s3_cmd))
            self.q_virtual = self.q_virtual + dt * qdot
            kind, rates = CommandKind.RATES, (float(s3_cmd[0]), float(s3_cmd[1]))
        elif self.phase is Phase.PREVIEW and self.q_ghost is not None:
            if inp.suggest:
                self._suggest()
            if self._suggested:  # the ghost walks the suggested self-motion, one step a tick
                self.q_ghost = self._suggested.pop(0)
            else:
                s3_cmd = redundant_rates_from_forces(inp.forces, cfg.K_a, spec.S1_matrix())
                qdot = self._tick(self.ctrl_ghost, self.q_ghost,
                                  Command(Mode.REDUNDANCY, redundant_rates=s3_cmd))
                self.q_ghost = self.q_ghost + dt * qdot
            self._ghost_path.add(t + dt, self.q_ghost)
        elif self.phase is Phase.REHEARSAL and self._rehearsal is not None and \
                self._rehearsal_outcome is RehearsalOutcome.RUNNING:
            tau_r = t - self._rehearsal_t0
            r = self._rehearsal.rates(tau_r, self.q_virtual[self._jidx], dt)
            qdot = self._tick(self.ctrl_virtual, self.q_virtual, Command(Mode.REDUNDANCY, redundant_rates=r))
            self.q_virtual = self.q_virtual + dt * qdot
            self._virtual_path.add(tau_r + dt, self.q_virtual)
            self._check_rehearsal(tau_r + dt)
        elif self.phase is Phase.EXECUTION:
            kind = CommandKind.FOLLOW
        force = (math.nan,) * 6 if inp.internal_force is None else \
            tuple(float(x) for x in inp.internal_force)
        mask = 255 if inp.relative_mode is None else \
            sum(1 << i for i, mode in enumerate(inp.relative_mode) if mode == "position")
        self.link.send(t, StreamCommand(kind=kind, tick=self.k, twist=twist, rates=rates,
                                        scale=scale, release=release, internal_force=force,
                                        position_mask=mask))
        self.log["twist_cmd"].append(np.array(twist))
        self._log(t, s3_cmd)
        self.k += 1
        self.t = t + dt

    def _choose_joints(self) -> tuple[int, int]:
        """``redundant_joint = "auto"``: the stopped arm's redundant joint, from its self-motion
        map (:func:`qpctrl.selfmotion.auto_redundant_joint`: the joint that can drive the
        self-motion to the best w, or to the threshold plus :data:`SUGGEST_MARGIN` soonest);
        the other arm keeps the robot's default. The virtual arm's and the ghost's controllers
        switch now; the slave gets the joints with this phase change (and with the path).

        Returns the joints (index 0..6 per arm) sent to the slave.
        """
        from ..selfmotion import auto_redundant_joint

        q = self.q_virtual
        w = self.robot.manipulability(q)
        arm = int(np.argmin(w))
        short = self.robot.short_joint_names(arm)
        goal = self.cfg.threshold + SUGGEST_MARGIN
        joints = list(self._default_joints)
        entry: dict[str, Any] = {"t": self.t, "arm": arm + 1, "w": float(w[arm]), "w_goal": goal}
        try:
            choice = auto_redundant_joint(self.robot, q, arm, goal, candidates=AUTO_CANDIDATES,
                                          world_T_object=self._object_pose(q))
        except Exception as err:  # noqa: BLE001 - no map: keep the joints, say why
            entry.update(joint=short[self.j[arm]], reason=f"no self-motion map ({err}); kept")
            joints[arm] = self.j[arm]
        else:
            joints[arm] = short.index(choice.joint)
            entry.update(joint=choice.joint, reason=choice.reason, best_w=choice.best_w,
                         reaches_goal=choice.reaches_goal, travel=choice.travel)
        try:
            for ctrl in (self.ctrl_virtual, self.ctrl_ghost):
                names = ctrl.set_redundant_joint(tuple(joints))
        except InvalidInput as err:  # a joint this robot's controller refuses: keep the old ones
            entry.update(joint=short[self.j[arm]], reason=f"{entry['reason']} (not usable: {err}); "
                         f"kept {short[self.j[arm]]}")
            for ctrl in (self.ctrl_virtual, self.ctrl_ghost):
                names = ctrl.set_redundant_joint(tuple(self.j))
        self.j = self.ctrl_virtual.joint_index
        self._jidx = np.array([self.j[0], self.robot.arm_dof + self.j[1]])
        entry["joints"] = list(names)
        self.joint_choices.append(entry)
        self.events.append((self.t, f"auto redundant joint: {entry['reason']}"))
        log.info("master t = %.2f s: auto redundant joint: %s", self.t, entry["reason"])
        return int(self.j[0]), int(self.j[1])

    def _suggest(self) -> None:
        """The operator's "suggest": the ghost goes, along the self-motion, to the nearest
        reachable configuration of the stopped arm with w at the threshold plus a margin.

        The arm is the one with the lowest w at the ghost; its map (:func:`qpctrl.self_motion_map`)
        gives the target and the joint path to it, which the ghost then walks with its redundant
        joint at :data:`SUGGEST_RATE`. When no reachable configuration gets there, the event log
        (and the summary) says so, with the nearest singular family and what to try instead.
        """
        from ..robot import JOINTS
        from ..selfmotion import self_motion_map, suggest_target

        assert self.q_ghost is not None
        goal = self.cfg.threshold + SUGGEST_MARGIN
        w = self.robot.manipulability(self.q_ghost)
        arm = int(np.argmin(w))
        joint = JOINTS[self.j[arm]]
        entry: dict[str, Any] = {"t": self.t, "arm": arm, "joint": joint, "w": float(w[arm]),
                                 "w_goal": goal}
        try:
            smap = self_motion_map(self.robot, self.q_ghost, arm, joint=joint,
                                   world_T_object=self._object_pose(self.q_ghost))
        except Exception as err:  # noqa: BLE001 - a map that cannot be traced is a logged no
            entry.update(found=False, message=f"no self-motion map: {err}")
        else:
            i = smap.best(goal)
            _, message = suggest_target(smap, goal)
            entry.update(found=i is not None, message=message)
            if i is not None:
                path = smap.path_to(i)
                entry.update(w_target=float(smap.w[i]), angle=float(smap.angle[i]))
                self._suggested = _resample(path, self.robot.arm_dof * arm + self.j[arm],
                                            SUGGEST_RATE * self.cfg.dt)
        self.suggestions.append(entry)
        self.events.append((self.t, "suggest: " + entry["message"]))
        log.info("master t = %.2f s: suggest: %s", self.t, entry["message"])

    def finish(self, t: float) -> None:
        """Tell the slave the session is over (must arrive)."""
        self.link.send_reliable(t, EndSession())
        self.ended = True

    def _check_rehearsal(self, tau: float) -> None:
        follower = self._rehearsal
        if follower is None or self._virtual_flange0 is None:
            return
        kin = self.ctrl_virtual.state_at(self.q_virtual)  # (the next tick, at this q, reuses it)
        T = kin.flanges
        drift = max(float(np.linalg.norm(T[a, :3, 3] - self._virtual_flange0[a, :3, 3])) for a in range(2))
        if drift > self.cfg.safety.max_drift_position:
            self._rehearsal_outcome = RehearsalOutcome.REFUSED
            self.q_virtual = self._virtual_path.q[0].copy()
            self.events.append((self.t, f"rehearsal refused: virtual flange drifted {drift * 1e3:.2f} mm"))
            return
        err = np.abs(follower.target(follower.duration) - self.q_virtual[self._jidx]).max()
        if tau >= follower.duration and err < self.cfg.arrive_tolerance:
            self._rehearsal_outcome = RehearsalOutcome.ACCEPTED

    def _log(self, t: float, s3_cmd: np.ndarray) -> None:
        L, robot, r = self.log, self.robot, self.report
        L["t"].append(t)
        L["phase"].append(self.phase.name)
        L["q_virtual"].append(self._q_logged)  # at the start of this tick (see step)
        L["q_ghost"].append(np.full(self.robot.nq, np.nan) if self.q_ghost is None
                            else self.q_ghost.copy())
        q_s = self.q0 if r is None else np.array(r.q)
        kin = robot.kinematics(q_s)
        L["q_slave"].append(q_s.copy())
        L["qdot_slave"].append(np.zeros(self.robot.nq) if r is None else np.array(r.qdot))
        L["w_slave"].append(kin.manipulability.copy())
        L["flange_slave"].append(kin.world_T_flange.copy())
        L["h_r"].append(np.full(6, np.nan) if r is None else np.array(r.h_r))
        L["h_r_true"].append(np.full(6, np.nan) if r is None else np.array(r.h_r_true))
        L["h_r_des"].append(np.zeros(6) if r is None else np.array(r.h_r_des))
        L["object_slave"].append(np.full((4, 4), np.nan) if r is None
                                 else pose_from7(np.array(r.object_pose)))
        L["status_slave"].append("NONE" if r is None else STATUS_NAMES[r.status])
        L["safe_hold"].append("NONE" if r is None else r.safe_hold.name)
        L["command_slave"].append("GRASP" if r is None else r.command.name)
        L["h_a"].append(np.full(6, np.nan) if r is None else np.array(r.h_a))
        L["tick_time"].append(math.nan if r is None else r.tick_time)
        L["w_virtual"].append(self._w_logged)
        L["flange_virtual"].append(self._flanges_logged)
        L["w_ghost"].append(np.full(2, np.nan) if self.q_ghost is None
                            else self.ctrl_ghost.state_at(self.q_ghost).manipulability())
        L["s3_rate_cmd"].append(s3_cmd.copy())
        L["redundant_joints"].append(self._jidx.copy())  # each arm's joint, index into the 2n
        L["lever"].append(self.phase in (Phase.REDUNDANCY, Phase.PREVIEW, Phase.REHEARSAL, Phase.EXECUTION))
        L["rtt"].append(self.rtt[-1] if self.rtt else math.nan)
        # Divergence monitor: the slave's hands (as reported) against the virtual's one round
        # trip earlier, relative to their offset when monitoring (re)starts.
        rtt = self.rtt[-1] if self.rtt else 2 * self.cfg.delay
        lag = int(round(rtt / self.cfg.dt))
        gap = 0.0
        n = len(L["flange_virtual"])
        monitored = self.phase not in (Phase.SAFE_HOLD,) and r is not None and \
            t >= self.cfg.grasp_duration + rtt
        if monitored and n > lag:
            gap_vec = L["flange_virtual"][-1 - lag][:, :3, 3] - L["flange_slave"][-1][:, :3, 3]
            if self._gap0 is None:
                self._gap0 = gap_vec
            gap = float(np.max(np.linalg.norm(gap_vec - self._gap0, axis=1)))
            if (gap > self.cfg.divergence_tolerance) != self._diverged:
                self._diverged = not self._diverged
                self.events.append((t, f"virtual/slave {'diverge' if self._diverged else 'agree again'}: "
                                       f"flange gap {gap * 1e3:.1f} mm"))
        L["divergence"].append(gap)

    def arrays(self) -> dict[str, np.ndarray]:
        out = {k: np.asarray(v) for k, v in self.log.items()}
        out["joint_names"] = np.array(self.robot.joint_names)
        return out


# the time the object twist takes to ramp to zero when cooperation stops at HOLD [s]; with
# stop_scale the arms travel a quarter of the carry's speed times this (5 mm at 5 cm/s)
STOP_TIME = 0.4


def stop_scale(x: float) -> float:
    """The fraction of the carry's twist left at ``x`` = time since the stop / STOP_TIME:
    ``(1 - x)^3``, 0 from ``x = 1`` on.

    The arms decelerate hardest at once (3 v_0 / STOP_TIME, 0.375 m/s^2 after a 5 cm/s carry)
    and the deceleration and its rate fall to zero at the end, so the arms arrive at rest on
    their servos: the slave's first HOLD command finds them still. A raised-cosine ramp of the
    same travel (0.2 s) ends at a finite rate of deceleration (a jerk step), and the arms, each a
    servo-sprung mass carrying the object, swung back by 0.05 mm after it (docs/theory.md
    section 9).
    """
    if x >= 1.0 - 1e-9:  # (the tick that ends the ramp, whatever the rounding of its time)
        return 0.0
    return (1.0 - max(x, 0.0)) ** 3
# the ghost's redundant-joint rate while it walks a suggested self-motion [rad/s], and the margin
# above the threshold a suggestion aims at [m, rad]
SUGGEST_RATE = 0.3
SUGGEST_MARGIN = 0.02
# the joints redundant_joint = "auto" chooses among; None: every joint with a part in the arm's
# self-motion (qpctrl.selfmotion.candidate_joints: the PA10's all but E1)
AUTO_CANDIDATES: tuple[str, ...] | None = None


def _resample(path: np.ndarray, joint: int, step: float) -> list[np.ndarray]:
    """Configurations along ``path`` (k, 2n) at equal steps ``step`` [rad] of joint ``joint``'s
    travelled angle (turning points included), the path's last sample last."""
    travel = np.r_[0.0, np.cumsum(np.abs(np.diff(path[:, joint])))]
    if travel[-1] <= step:
        return [path[-1].copy()]
    marks = np.arange(step, travel[-1], step)
    out = [np.array([np.interp(s, travel, path[:, c]) for c in range(path.shape[1])]) for s in marks]
    out.append(path[-1].copy())
    return out


def _moving_part(times: np.ndarray, path: np.ndarray, jidx: np.ndarray,
                 dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The samples of a recorded path at which the redundant joints moved, retimed without pauses.

    A pause (consecutive samples with the same redundant joints, to 1e-12 rad) takes no time on
    the retimed path; every moving sample keeps its recorded spacing.
    """
    keep = [0]
    for k in range(1, len(path)):
        if np.abs(path[k, jidx] - path[keep[-1], jidx]).max() > 1e-12:
            keep.append(k)
    if len(keep) == 1:
        keep.append(len(path) - 1)
    idx = np.array(keep)
    steps = np.diff(times)[np.maximum(idx[1:] - 1, 0)] if len(idx) > 1 else np.array([])
    new_t = np.r_[0.0, np.cumsum(np.where(steps > 0, steps, dt))]
    return new_t, path[idx]
