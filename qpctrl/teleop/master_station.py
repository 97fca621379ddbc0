"""The master station of model-based teleoperation (the operator's side): the master device, the
phase machine, the virtual twin, the ghost and the rehearsal.

Each master tick it sends one :class:`~qpctrl.teleop.messages.StreamCommand` and, when they
happen, must-arrive messages (the rehearsed path, phase changes, the operator's resume, the end of
the session); it logs its own state with the slave's state as last reported back. The master
mirrors the slave: while the slave reports SAFE_HOLD (or stops reporting), the master is in
``Phase.SAFE_HOLD`` with its twin still; when the slave resumes, the twin is set to the slave's
reported configuration and the master continues in HOLD.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace
from functools import partial
from typing import Any

import numpy as np

from ..controller import Command, Controller, Mode
from ..cooperative import (
    cooperative_kinematics,
    nominal_grasp,
)
from ..errors import InvalidInput
from ..robot import DualArm
from ..safety import SafetyLimits, SafetyReport, check_path
from .choices import JointChoice, Suggestion
from .config import TeleopConfig
from .faults import (
    Fault,
)
from .link import Link
from .master import MasterDevice, MasterInput, redundant_rates_from_forces
from .master_parts import grasp_ramp, grasp_settled, mirror_safe_hold, operator_setpoints, safe_hold_reason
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
from .records import MasterTick, TickRecords
from .station_common import (
    HOLD_NAMES,
    STATUS_NAMES,
    STOP_TIME,
    PathFollower,
    Transition,
    make_controller,
    pose_from7,
    safe_tick,
    stop_scale,
)

__all__ = ["MasterStation"]

log = logging.getLogger("qpctrl")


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

    def __init__(self, robot: DualArm, master: MasterDevice, config: TeleopConfig, q0: np.ndarray,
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
        self.auto_joint = config.redundant_joint == "auto"
        self._default_joints = tuple(self.j)
        self.joint_choices: list[JointChoice] = []  # every auto choice: arm, joint, why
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
        self.suggestions: list[Suggestion] = []  # every suggest press: arm, joint, outcome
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
        self.log: TickRecords[MasterTick] = TickRecords(MasterTick)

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
            last = self.log[-1].twist_cmd if len(self.log) else np.zeros(6)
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
        """One master tick at master time ``t`` [s] (grasp included): read, decide, command, record.

        Read the operator's device, the slave's reports and the twin's kinematics; decide whether
        the master mirrors a slave SAFE_HOLD (:func:`~qpctrl.teleop.master_parts.mirror_safe_hold`)
        and the phase (:func:`~qpctrl.teleop.phases.next_phase`); command: move the twin (or the
        ghost) as the phase says and send this tick's stream command; record the tick
        (:class:`~qpctrl.teleop.records.MasterTick`).
        """
        self.t = t
        inp = self._read_device(t)
        self._take_messages(t)
        w_v = self._read_twin()
        safe = self._watch_slave(t)
        self._operator_resume(t, inp)
        self._decide_phase(t, inp, w_v, safe)
        self._collect_check()
        twist, s3_cmd = self._command(t, inp)
        self._record(t, s3_cmd, twist)

    # -- read -----------------------------------------------------------------------------------

    def _read_device(self, t: float) -> MasterInput:
        """The operator's input for this tick (master time from the end of the grasp)."""
        tau = max(0.0, t - self.cfg.grasp_duration)
        inp = self.master.read(tau)
        self.last_input = inp
        self.inputs.append((tau, inp))
        return inp

    def _take_messages(self, t: float) -> None:
        """The slave's reports (the latest kept, its echo timing the round trip); the link's
        re-sends of what must arrive."""
        for msg in self.link.receive(t):
            if isinstance(msg, SlaveState):
                self.report = msg
                if msg.echo_seq >= 0 and math.isfinite(msg.echo_t):
                    self.rtt.append(self.link.last_received_t - msg.echo_t - msg.echo_age)
            elif isinstance(msg, Ack):  # pragma: no cover - consumed by the link
                pass
        self.link.service(t)

    def _read_twin(self) -> tuple[float, float]:
        """The twin's kinematics at this tick's configuration: its controller's one pass, which
        the twin's tick reuses; the log records this configuration and these values. Returns w."""
        kin_v = self.ctrl_virtual.state_at(self.q_virtual)
        self._q_logged = kin_v.q.copy()
        self._w_logged, self._flanges_logged = kin_v.manipulability(), kin_v.world_T(kin_v.flanges)
        w_v = (float(self._w_logged[0]), float(self._w_logged[1]))
        self.held = update_held(self.held, w_v, self.cfg.threshold, self.cfg.hysteresis)
        return w_v

    # -- decide ---------------------------------------------------------------------------------

    def _watch_slave(self, t: float) -> bool:
        """The slave's safety, mirrored: True while the master holds in (or enters) SAFE_HOLD."""
        cfg, r = self.cfg, self.report
        slave_hold = r is not None and r.safe_hold is not HoldReason.NONE
        mirror = mirror_safe_hold(
            t, in_safe_hold=self.phase is Phase.SAFE_HOLD, last_valid=self.link.last_valid,
            reported=r is not None, slave_hold=slave_hold, timeout=cfg.timeout,
            grasp_end=cfg.grasp_duration, clear_since=self._clear_since,
            clear_wait=cfg.timeout + (self.rtt[-1] if self.rtt else 2 * cfg.delay))
        self._clear_since = mirror.clear_since
        if mirror.safe and self.phase is not Phase.SAFE_HOLD:
            self._safe_reason = safe_hold_reason(HOLD_NAMES[r.safe_hold] if slave_hold and r else None,
                                                 cfg.timeout)
        return mirror.safe

    def _operator_resume(self, t: float, inp: MasterInput) -> None:
        """The operator's resume after a SAFE_HOLD: sent once (must arrive)."""
        if inp.resume and self.phase is Phase.SAFE_HOLD and not self._resume_sent:
            self.link.send_reliable(t, Resume())
            self._resume_sent = True
            self.events.append((t, "operator: resume"))

    def _decide_phase(self, t: float, inp: MasterInput, w_v: tuple[float, float], safe: bool) -> None:
        """The phase machine's step: the grasp's end, or :func:`next_phase` on this tick's signals."""
        cfg = self.cfg
        if t < cfg.grasp_duration and not safe:
            if grasp_settled(t, cfg.dt, cfg.grasp_duration):
                self._transition(Phase.COOPERATIVE, "grasp settled at the internal-force setpoint")
            return
        done = self.report is not None and self._execution_id >= 0 and \
            self.report.done_id == self._execution_id
        signals = Signals(manipulability=w_v, lever_up=inp.lever_up, select=inp.select,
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

    def _collect_check(self) -> None:
        """A rehearsal check finished in the worker thread: applied if still rehearsing."""
        if self._pending_check is not None and self._pending_check.done():
            report = self._pending_check.result()
            self._pending_check = None
            if self.phase is Phase.REHEARSAL:
                self._apply_check(report)

    # -- command --------------------------------------------------------------------------------

    def _command(self, t: float, inp: MasterInput) -> tuple[np.ndarray, np.ndarray]:
        """Move the twin (or the ghost) as the phase says and send this tick's stream command.

        Returns the commanded object twist (6,) [m/s, rad/s] and redundant-axis rates (2,)
        [rad/s], for the record.
        """
        cfg = self.cfg
        s3_cmd = np.zeros(2)
        kind = CommandKind.HOLD
        twist: tuple[float, ...] = (0.0,) * 6
        rates: tuple[float, float] = (0.0, 0.0)
        scale, release = 1.0, False
        if t < cfg.grasp_duration and self.phase is not Phase.SAFE_HOLD:
            kind = CommandKind.GRASP
            scale, release = grasp_ramp(t, cfg.squeeze_time, cfg.settle_time)
        elif self.phase is Phase.COOPERATIVE:
            self._move_twin(Command(Mode.COOPERATIVE, inp.object_twist))
            kind, twist = CommandKind.COOPERATIVE, tuple(float(x) for x in inp.object_twist)
        elif self.phase is Phase.HOLD and self._stop is not None:
            v = self._stopping(t)
            if v is not None:
                kind, twist = CommandKind.COOPERATIVE, tuple(float(x) for x in v)
        elif self.phase is Phase.REDUNDANCY:
            s3_cmd = redundant_rates_from_forces(inp.forces, cfg.K_a, PHASES[self.phase].S1_matrix())
            self._move_twin(Command(Mode.REDUNDANCY, redundant_rates=s3_cmd))
            kind, rates = CommandKind.RATES, (float(s3_cmd[0]), float(s3_cmd[1]))
        elif self.phase is Phase.PREVIEW and self.q_ghost is not None:
            s3_cmd = self._move_ghost(t, inp)
        elif self.phase is Phase.REHEARSAL and self._rehearsal is not None and \
                self._rehearsal_outcome is RehearsalOutcome.RUNNING:
            self._rehearse(t)
        elif self.phase is Phase.EXECUTION:
            kind = CommandKind.FOLLOW
        force, mask = operator_setpoints(inp.internal_force, inp.relative_mode)
        self.link.send(t, StreamCommand(kind=kind, tick=self.k, twist=twist, rates=rates,
                                        scale=scale, release=release, internal_force=force,
                                        position_mask=mask))
        return np.array(twist), s3_cmd

    def _move_twin(self, command: Command) -> None:
        """One tick of the virtual twin under ``command`` (integrated over dt)."""
        qdot = self._tick(self.ctrl_virtual, self.q_virtual, command)
        self.q_virtual = self.q_virtual + self.cfg.dt * qdot

    def _stopping(self, t: float) -> np.ndarray | None:
        """The stop's ramp: the last command's twist times stop_scale, down to zero (an abrupt
        stop of a carry jolts the internal force; a stop that ends decelerating leaves the arms
        swinging on their servos into the hold). Returns this tick's twist, None once at rest."""
        assert self._stop is not None
        t0, v0 = self._stop
        s = stop_scale((t + self.cfg.dt - t0) / STOP_TIME)
        if s <= 0.0:
            self._stop = None
            return None
        v = s * v0
        self._move_twin(Command(Mode.COOPERATIVE, v))
        return v

    def _move_ghost(self, t: float, inp: MasterInput) -> np.ndarray:
        """PREVIEW: the ghost walks a suggested self-motion (one step a tick) or follows the
        operator's z-forces; its path is recorded. Returns the redundant-axis rates [rad/s]."""
        assert self.q_ghost is not None
        cfg = self.cfg
        s3_cmd = np.zeros(2)
        if inp.suggest:
            self._suggest()
        if self._suggested:
            self.q_ghost = self._suggested.pop(0)
        else:
            s3_cmd = redundant_rates_from_forces(inp.forces, cfg.K_a, PHASES[self.phase].S1_matrix())
            qdot = self._tick(self.ctrl_ghost, self.q_ghost, Command(Mode.REDUNDANCY, redundant_rates=s3_cmd))
            self.q_ghost = self.q_ghost + cfg.dt * qdot
        self._ghost_path.add(t + cfg.dt, self.q_ghost)
        return s3_cmd

    def _rehearse(self, t: float) -> None:
        """REHEARSAL: the twin follows the checked path; its own path is recorded and judged."""
        assert self._rehearsal is not None
        dt = self.cfg.dt
        tau_r = t - self._rehearsal_t0
        r = self._rehearsal.rates(tau_r, self.q_virtual[self._jidx], dt)
        self._move_twin(Command(Mode.REDUNDANCY, redundant_rates=r))
        self._virtual_path.add(tau_r + dt, self.q_virtual)
        self._check_rehearsal(tau_r + dt)

    # -- record ---------------------------------------------------------------------------------

    def _record(self, t: float, s3_cmd: np.ndarray, twist: np.ndarray) -> None:
        """This tick's record; the clock moves on."""
        self._log(t, s3_cmd, twist)
        self.k += 1
        self.t = t + self.cfg.dt

    def _choose_joints(self) -> tuple[int, int]:
        """``redundant_joint = "auto"``: the stopped arm's redundant joint, from its self-motion
        map (:func:`qpctrl.selfmotion.auto_redundant_joint`: the joint that can drive the
        self-motion to the best w, or to :func:`suggest_goal` soonest);
        the other arm keeps the robot's default. The virtual arm's and the ghost's controllers
        switch now; the slave gets the joints with this phase change (and with the path).

        Returns the joints (index 0..6 per arm) sent to the slave.
        """
        from ..selfmotion import auto_redundant_joint

        q = self.q_virtual
        w = self.robot.manipulability(q)
        arm = int(np.argmin(w))
        short = self.robot.short_joint_names(arm)
        goal = suggest_goal(self.cfg.threshold)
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
            if not choice.reaches_goal[choice.joint]:  # no escape: say what ends the self-motion
                from ..selfmotion import self_motion_ends, self_motion_map

                try:
                    ends = self_motion_ends(self.robot, self_motion_map(
                        self.robot, q, arm, choice.joint, world_T_object=self._object_pose(q)))
                except Exception as err:  # noqa: BLE001 - the reason stands without the ends
                    ends = [f"(no map: {err})"]
                entry.update(no_escape=ends, reason=f"{choice.reason}; no escape: {'; '.join(ends)}")
                log.warning("master t = %.2f s: no escape: %s", self.t, entry["reason"])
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
        self.joint_choices.append(JointChoice(**entry))
        self.events.append((self.t, f"auto redundant joint: {entry['reason']}"))
        log.info("master t = %.2f s: auto redundant joint: %s", self.t, entry["reason"])
        return int(self.j[0]), int(self.j[1])

    def _suggest(self) -> None:
        """The operator's "suggest": the ghost goes, along the self-motion, to the nearest
        reachable configuration of the stopped arm with w at the threshold plus a margin.

        The arm is the one with the lowest w at the ghost; its map (:func:`qpctrl.self_motion_map`)
        gives the target and the joint path to it, which the ghost then walks with its redundant
        joint at :func:`suggest_rate`. When no reachable configuration gets there, the event log,
        the terminal (a warning) and the summary say so and why: the best w the self-motion
        reaches, what ends it each way (a joint's limit, or two bodies), the nearest singular
        family and what to try instead.
        """
        from ..selfmotion import self_motion_map, suggest_target

        assert self.q_ghost is not None
        goal = suggest_goal(self.cfg.threshold)
        w = self.robot.manipulability(self.q_ghost)
        arm = int(np.argmin(w))
        joint = self.robot.short_joint_names(arm)[self.j[arm]]  # the joint in use, this robot's name
        entry: dict[str, Any] = {"t": self.t, "arm": arm, "joint": joint, "w": float(w[arm]),
                                 "w_goal": goal}
        try:
            smap = self_motion_map(self.robot, self.q_ghost, arm, joint=joint,
                                   world_T_object=self._object_pose(self.q_ghost))
        except Exception as err:  # noqa: BLE001 - a map that cannot be traced is a logged no
            entry.update(found=False, message=f"no self-motion map: {err}")
        else:
            i = smap.best(goal)
            _, message = suggest_target(smap, goal, self.robot)
            entry.update(found=i is not None, message=message)
            if i is not None:
                path = smap.path_to(i)
                entry.update(w_target=float(smap.w[i]), angle=float(smap.angle[i]))
                k = self.robot.arm_dof * arm + self.j[arm]
                self._suggested = _resample(path, k, suggest_rate(self.robot, k) * self.cfg.dt)
            else:
                from ..selfmotion import self_motion_ends

                reach = np.flatnonzero(smap.reachable)
                entry.update(best_w=float(smap.w[reach].max()), ends=self_motion_ends(self.robot, smap))
        self.suggestions.append(Suggestion(**entry))
        self.events.append((self.t, "suggest: " + entry["message"]))
        if entry["found"]:
            log.info("master t = %.2f s: suggest: %s", self.t, entry["message"])
        else:  # the operator must know there is no way out along this self-motion, and why
            log.warning("master t = %.2f s: no escape: %s", self.t, entry["message"])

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

    def _log(self, t: float, s3_cmd: np.ndarray, twist: np.ndarray) -> None:
        robot, r = self.robot, self.report
        q_s = self.q0 if r is None else np.array(r.q)
        kin = robot.kinematics(q_s)
        flange_slave = kin.world_T_flange.copy()
        # Divergence monitor: the slave's hands (as reported) against the virtual's one round
        # trip earlier, relative to their offset when monitoring (re)starts.
        rtt = self.rtt[-1] if self.rtt else 2 * self.cfg.delay
        lag = int(round(rtt / self.cfg.dt))
        gap = 0.0
        n = len(self.log) + 1  # this tick's record included
        monitored = self.phase not in (Phase.SAFE_HOLD,) and r is not None and \
            t >= self.cfg.grasp_duration + rtt
        if monitored and n > lag:
            then = self._flanges_logged if lag == 0 else self.log[-lag].flange_virtual
            gap_vec = then[:, :3, 3] - flange_slave[:, :3, 3]
            if self._gap0 is None:
                self._gap0 = gap_vec
            gap = float(np.max(np.linalg.norm(gap_vec - self._gap0, axis=1)))
            if (gap > self.cfg.divergence_tolerance) != self._diverged:
                self._diverged = not self._diverged
                self.events.append((t, f"virtual/slave {'diverge' if self._diverged else 'agree again'}: "
                                       f"flange gap {gap * 1e3:.1f} mm"))
        nan6 = np.full(6, np.nan)
        self.log.append(MasterTick(
            t=t, phase=self.phase.name,
            q_virtual=self._q_logged,  # at the start of this tick (see step)
            q_slave=q_s.copy(),
            q_ghost=np.full(robot.nq, np.nan) if self.q_ghost is None else self.q_ghost.copy(),
            qdot_slave=np.zeros(robot.nq) if r is None else np.array(r.qdot),
            w_virtual=self._w_logged, w_slave=kin.manipulability.copy(),
            w_ghost=(np.full(2, np.nan) if self.q_ghost is None
                     else self.ctrl_ghost.state_at(self.q_ghost).manipulability()),
            h_r=nan6 if r is None else np.array(r.h_r),
            h_r_true=nan6 if r is None else np.array(r.h_r_true),
            h_r_des=np.zeros(6) if r is None else np.array(r.h_r_des),
            s3_rate_cmd=s3_cmd.copy(), flange_virtual=self._flanges_logged,
            flange_slave=flange_slave,
            object_slave=(np.full((4, 4), np.nan) if r is None
                          else pose_from7(np.array(r.object_pose))),
            status_slave="NONE" if r is None else STATUS_NAMES[r.status],
            safe_hold="NONE" if r is None else r.safe_hold.name,
            lever=self.phase in (Phase.REDUNDANCY, Phase.PREVIEW, Phase.REHEARSAL, Phase.EXECUTION),
            tick_time=math.nan if r is None else r.tick_time, divergence=gap,
            rtt=self.rtt[-1] if self.rtt else math.nan, twist_cmd=twist,
            command_slave="GRASP" if r is None else r.command.name,
            h_a=nan6 if r is None else np.array(r.h_a),
            redundant_joints=self._jidx.copy()))  # each arm's joint, index into the 2n

    def arrays(self) -> dict[str, np.ndarray]:
        out = self.log.arrays()
        out["joint_names"] = np.array(self.robot.joint_names)
        return out


#: the ghost's redundant-joint rate while it walks a suggested self-motion, as a fraction of that
#: joint's velocity limit (the PA10's S3: 0.3 of 2 rad/s)
SUGGEST_RATE_FRACTION = 0.15
#: the margin above the threshold a suggestion (and "auto") aims at, as a fraction of the
#: threshold (the PA10's: 0.02 above 0.1)
SUGGEST_MARGIN_FRACTION = 0.2


def suggest_goal(threshold: float) -> float:
    """The w a suggestion and ``redundant_joint = "auto"`` aim at: the threshold [m, rad] plus
    :data:`SUGGEST_MARGIN_FRACTION` of it (0.12 for the PA10's 0.1, 0.066 for the Panda's 0.055)."""
    return float(threshold) * (1.0 + SUGGEST_MARGIN_FRACTION)


def suggest_rate(robot: DualArm, k: int) -> float:
    """The ghost's rate [rad/s] on joint ``k`` (0..2n-1) while it walks a suggestion."""
    return SUGGEST_RATE_FRACTION * float(robot.velocity_limit[k])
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
