"""Model-based teleoperation end to end: the master station, the ghost, the link, the slave.

One :class:`TeleopSession` tick (``config.dt``) at master time t:

1. the master device gives one :class:`MasterInput`;
2. the state machine (:mod:`qpctrl.teleop.phases`) takes the virtual arms' manipulability, the
   lever, the select button and the rehearsal/execution outcomes, and picks the phase;
3. the phase's data says what moves: the **virtual** twin (kinematic, driven at once by its own
   :class:`~qpctrl.Controller`), the **ghost** (a third kinematic instance started from the stop
   configuration, driven by the redundancy law from Master Arm i's z-force, eq. 6), or neither;
4. the master sends the slave its command through the link (``config.delay`` one way): a twist
   (COOPERATIVE), hold (HOLD, PREVIEW, REHEARSAL: object still, internal force on), or the
   rehearsed path to follow (EXECUTION);
5. the slave station runs its own controller on the measured joints and wrist wrenches (the
   internal-force loop) and steps the slave; its state comes back through a link of the same delay,
   which the master uses to know when execution is done and to monitor divergence.

REHEARSAL first checks the whole ghost path (:func:`qpctrl.teleop.safety.check_path`); a refused
path returns to PREVIEW with the reasons. Accepted, the virtual arm runs the path (tracking the
ghost's redundant-joint trajectory through the null space), then EXECUTION sends the virtual arm's
recorded path to the slave, which tracks it the same way.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..controller import Command, Controller, Mode, Status
from ..cooperative import (
    cooperative_kinematics,
    internal_wrench_in_object,
    nominal_grasp,
    tip_wrenches_from_sensors,
)
from ..robot import DualArm
from ..sim.experiment import raised_cosine
from ..sim.slave import MujocoSlave
from .link import DelayLine
from .master import MasterDevice, MasterInput, redundant_rates_from_forces
from .phases import PHASES, Phase, RehearsalOutcome, Signals, next_phase, update_held
from .safety import SafetyLimits, SafetyReport, check_path

__all__ = ["TeleopConfig", "TeleopSession", "Transition"]

log = logging.getLogger("qpctrl")


@dataclass(frozen=True)
class TeleopConfig:
    """Settings of a teleoperation session (the task file's [control], [link], [teleop] tables).

    Attributes:
        dt: control tick [s]; physics_dt: simulator step [s].
        solver: QP back-end; redundant_joint: each arm's redundant axis.
        delay, jitter: one-way link delay and its jitter [s].
        threshold, hysteresis: manipulability switch to HOLD and its release band [m, rad].
        K_a: eq. 6 gain, master z-force to redundant-axis rate [(rad/s)/N].
        internal_force: h_r,d in Sigma_a [N, N m]; force_gain [(m/s)/N]; moment_gain
            [(rad/s)/(N m)]; pose_gain [1/s].
        squeeze_time, settle_time, after_release: the grasp phase before the operator starts [s].
        ghost: preview on a ghost (False: lever up goes straight to REDUNDANCY).
        rehearsal_speed: the virtual arm runs the ghost path this many times faster than scrubbed.
        track_gain: feedback on the redundant-joint path error while following a path [1/s].
        arrive_tolerance: redundant-joint error that counts as arrived [rad].
        divergence_tolerance: virtual/slave flange distance that the monitor reports [m].
        safety: the rehearsal's thresholds.
    """

    dt: float = 0.01
    physics_dt: float = 0.001
    solver: str = "daqp"
    redundant_joint: str = "S3"
    delay: float = 0.5
    jitter: float = 0.0
    threshold: float = 0.1
    hysteresis: float = 0.005
    K_a: float = 0.01
    internal_force: tuple[float, ...] = (50.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    force_gain: float = 0.001
    moment_gain: float = 0.01
    pose_gain: float = 5.0
    squeeze_time: float = 1.5
    settle_time: float = 1.0
    after_release: float = 1.0
    ghost: bool = True
    rehearsal_speed: float = 1.0
    track_gain: float = 2.0
    arrive_tolerance: float = 2e-3
    divergence_tolerance: float = 0.01
    safety: SafetyLimits = field(default_factory=SafetyLimits)

    @property
    def grasp_duration(self) -> float:
        return self.squeeze_time + self.settle_time + self.after_release


@dataclass(frozen=True)
class Transition:
    """One logged phase change."""

    t: float
    old: Phase
    new: Phase
    reason: str


@dataclass
class _Path:
    """A recorded joint path: times [s] from its start and configurations (N, 14) [rad]."""

    t: list[float] = field(default_factory=list)
    q: list[np.ndarray] = field(default_factory=list)

    def add(self, t: float, q: np.ndarray) -> None:
        self.t.append(t)
        self.q.append(q.copy())

    def array(self) -> np.ndarray:
        return np.array(self.q)

    @property
    def duration(self) -> float:
        return self.t[-1] - self.t[0] if self.t else 0.0


class _PathFollower:
    """Tracks a recorded path's redundant-joint trajectory through the null space.

    rate_i(tau) = (j_i(tau + dt) - j_i(tau)) / dt + k (j_i(tau) - measured_i): feed-forward of
    the recorded motion plus feedback, so the follower arrives where the path ends.
    """

    def __init__(self, times: np.ndarray, joint_values: np.ndarray, speed: float, gain: float):
        self.times = (times - times[0]) / speed
        self.values = joint_values  # (N, 2)
        self.gain = gain

    def target(self, tau: float) -> np.ndarray:
        return np.array([np.interp(tau, self.times, self.values[:, a]) for a in range(2)])

    def rates(self, tau: float, measured: np.ndarray, dt: float) -> np.ndarray:
        ff = (self.target(tau + dt) - self.target(tau)) / dt
        return ff + self.gain * (self.target(tau) - measured)

    @property
    def duration(self) -> float:
        return float(self.times[-1])


class TeleopSession:
    """The whole system of the paper's Sec. VI: master station, ghost, link and slave.

    Args:
        robot: the dual-arm model.
        master: the operator's device.
        config: :class:`TeleopConfig`.
        q0: (14,) the grasp configuration both the slave and the virtual twin start in [rad].
        slave: the slave robot; default a :class:`~qpctrl.sim.MujocoSlave` at ``q0``.
        on_tick: called after every tick with the session (live display hook).
    """

    def __init__(self, robot: DualArm, master: MasterDevice, config: TeleopConfig,
                 q0: np.ndarray, slave: MujocoSlave | None = None,
                 on_tick: Callable[[TeleopSession], None] | None = None) -> None:
        self.robot, self.master, self.cfg = robot, master, config
        self.slave = slave or MujocoSlave(q0, timestep=config.physics_dt)
        self.grasp = nominal_grasp(robot)

        def controller() -> Controller:
            kf = (config.force_gain,) * 3 + (config.moment_gain,) * 3
            return Controller(robot, solver=config.solver, dt=config.dt,
                              redundant_joint=config.redundant_joint, grasp=self.grasp,
                              kp=config.pose_gain, kf=kf, internal_force=config.internal_force)

        self.ctrl_virtual, self.ctrl_ghost, self.ctrl_slave = controller(), controller(), controller()
        self.j = self.ctrl_virtual.joint_index
        self._jidx = np.array([self.j[0], 7 + self.j[1]])
        self.to_slave = DelayLine(config.delay, config.jitter, seed=1)
        self.to_master = DelayLine(config.delay, config.jitter, seed=2)
        self.on_tick = on_tick

        self.t = 0.0
        self.last_input: MasterInput | None = None
        self.phase = Phase.HOLD  # during the grasp; COOPERATIVE once the grasp has settled
        self.q_virtual = np.array(q0, dtype=float)
        self.q_ghost: np.ndarray | None = None
        self.q_stop: np.ndarray | None = None
        self.held = False
        self.transitions: list[Transition] = []
        self.events: list[tuple[float, str]] = []
        self.rehearsal_report: SafetyReport | None = None
        self._ghost_path = _Path()
        self._virtual_path = _Path()
        self._rehearsal: _PathFollower | None = None
        self._rehearsal_t0 = 0.0
        self._rehearsal_outcome = RehearsalOutcome.RUNNING
        self._virtual_flange0: np.ndarray | None = None
        # slave station state
        self._slave_cmd: dict[str, Any] = {"kind": "grasp", "scale": 0.0, "release": False}
        self._slave_follow: _PathFollower | None = None
        self._slave_follow_t0 = 0.0
        self._slave_done_seq = -1
        self._slave_exec_seq = 0
        self._slave_cmd_kind_prev = "grasp"
        self._gap0: np.ndarray | None = None  # virtual/slave flange offset when monitoring starts
        self._execution_seq = 0
        self._slave_report: dict[str, Any] = {"done_seq": -1, "q": self.q_virtual.copy()}
        self._diverged = False
        self.log: dict[str, list[Any]] = {k: [] for k in (
            "t", "phase", "q_virtual", "q_slave", "q_ghost", "qdot_slave", "w_virtual", "w_slave",
            "w_ghost", "h_r", "h_r_des", "s3_rate_cmd", "flange_virtual", "flange_slave",
            "object_slave", "status_slave", "lever", "tick_time", "divergence")}

    # ------------------------------------------------------------------------------------------

    def _transition(self, new: Phase, reason: str) -> None:
        old = self.phase
        self.transitions.append(Transition(self.t, old, new, reason))
        log.info("t = %.2f s: %s -> %s: %s", self.t, old.name, new.name, reason)
        self.phase = new
        if new is Phase.HOLD and old is Phase.COOPERATIVE:
            self.q_stop = self.q_virtual.copy()
        if new is Phase.PREVIEW and old is not Phase.REHEARSAL:
            self.q_ghost = self.q_virtual.copy()
            self.ctrl_ghost.reset()
            self._ghost_path = _Path()
            self._ghost_path.add(self.t, self.q_ghost)
        if new is Phase.REHEARSAL:
            self._start_rehearsal()
        if new is Phase.EXECUTION:
            path = self._virtual_path
            self._execution_seq += 1
            self.to_slave.send(self.t, {"kind": "execute", "seq": self._execution_seq,
                                        "t": np.array(path.t), "j": path.array()[:, self._jidx]})
        if new in (Phase.COOPERATIVE, Phase.HOLD) and old not in (Phase.COOPERATIVE, Phase.HOLD):
            self.q_ghost = None
            self.ctrl_virtual.reset()  # new references at the configuration reached

    def _start_rehearsal(self) -> None:
        path = self._ghost_path.array()
        report = check_path(self.robot, path, self._object_pose(self.q_virtual), self.cfg.safety,
                            stride=max(1, len(path) // 200))
        self.rehearsal_report = report
        self.events.append((self.t, report.summary()))
        log.info("rehearsal check: %s", report.summary())
        if not report.ok:
            self._rehearsal_outcome = RehearsalOutcome.REFUSED
            return
        self._rehearsal_outcome = RehearsalOutcome.RUNNING
        g = self._ghost_path
        self._rehearsal = _PathFollower(np.array(g.t), path[:, self._jidx], self.cfg.rehearsal_speed,
                                        self.cfg.track_gain)
        self._rehearsal_t0 = self.t
        self._virtual_path = _Path()
        self._virtual_path.add(0.0, self.q_virtual)
        self._virtual_flange0 = self.robot.flange_poses(self.q_virtual)
        self.ctrl_virtual.reset()

    def _object_pose(self, q: np.ndarray) -> np.ndarray:
        return cooperative_kinematics(self.robot.kinematics(q), self.grasp).world_T_object

    # ------------------------------------------------------------------------------------------

    def step(self) -> None:
        """One tick of the whole system."""
        cfg, dt, t = self.cfg, self.cfg.dt, self.t
        inp = self.master.read(max(0.0, t - cfg.grasp_duration))
        self.last_input = inp
        in_grasp = t < cfg.grasp_duration
        w_v = tuple(float(x) for x in self.robot.manipulability(self.q_virtual))
        self.held = update_held(self.held, w_v, cfg.threshold, cfg.hysteresis)  # type: ignore[arg-type]

        # slave feedback (delayed): execution progress and the slave's configuration
        for msg in self.to_master.receive(t):
            self._slave_report = msg.payload
        if in_grasp:
            if t + dt >= cfg.grasp_duration:
                self._transition(Phase.COOPERATIVE, "grasp settled at the internal-force setpoint")
        else:
            done = self._slave_report["done_seq"] == self._execution_seq and self._execution_seq > 0
            signals = Signals(manipulability=w_v, lever_up=inp.lever_up, select=inp.select,  # type: ignore[arg-type]
                              ghost=cfg.ghost, rehearsal=self._rehearsal_outcome,
                              execution_done=done and self.phase is Phase.EXECUTION, held=self.held)
            new, reason = next_phase(self.phase, signals, cfg.threshold, cfg.hysteresis)
            if new is not self.phase:
                self._transition(new, reason)
                if self.phase is Phase.PREVIEW and self._rehearsal_outcome is RehearsalOutcome.REFUSED:
                    self._rehearsal_outcome = RehearsalOutcome.RUNNING

        spec = PHASES[self.phase]
        s3_cmd = np.zeros(2)
        # -- master side: virtual twin and ghost
        if self.phase is Phase.COOPERATIVE and not in_grasp:
            tick = self.ctrl_virtual.step(self.q_virtual, Command(Mode.COOPERATIVE, inp.object_twist))
            self.q_virtual = self.q_virtual + dt * tick.qdot
            self.to_slave.send(t, {"kind": "coop", "twist": inp.object_twist.copy()})
        elif self.phase is Phase.REDUNDANCY:
            s3_cmd = redundant_rates_from_forces(inp.forces, cfg.K_a, spec.S1_matrix())
            tick = self.ctrl_virtual.step(self.q_virtual, Command(Mode.REDUNDANCY, redundant_rates=s3_cmd))
            self.q_virtual = self.q_virtual + dt * tick.qdot
            self.to_slave.send(t, {"kind": "rates", "rates": s3_cmd.copy()})
        elif self.phase is Phase.PREVIEW and self.q_ghost is not None:
            s3_cmd = redundant_rates_from_forces(inp.forces, cfg.K_a, spec.S1_matrix())
            tick = self.ctrl_ghost.step(self.q_ghost, Command(Mode.REDUNDANCY, redundant_rates=s3_cmd))
            self.q_ghost = self.q_ghost + dt * tick.qdot
            self._ghost_path.add(t + dt, self.q_ghost)
            self.to_slave.send(t, {"kind": "hold"})
        elif self.phase is Phase.REHEARSAL and self._rehearsal is not None and \
                self._rehearsal_outcome is RehearsalOutcome.RUNNING:
            tau = t - self._rehearsal_t0
            rates = self._rehearsal.rates(tau, self.q_virtual[self._jidx], dt)
            tick = self.ctrl_virtual.step(self.q_virtual, Command(Mode.REDUNDANCY, redundant_rates=rates))
            self.q_virtual = self.q_virtual + dt * tick.qdot
            self._virtual_path.add(tau + dt, self.q_virtual)
            self._check_rehearsal(tau + dt)
            self.to_slave.send(t, {"kind": "hold"})
        else:  # HOLD, grasp, EXECUTION: the virtual arm is still
            kind = "grasp" if in_grasp else "hold"
            if self.phase is not Phase.EXECUTION:
                self.to_slave.send(t, {"kind": kind, "scale": _ramp(t, cfg),
                                       "release": t >= cfg.squeeze_time + cfg.settle_time})

        # -- slave station
        self._slave_tick(t, s3_cmd)
        self.t = t + dt
        if self.on_tick is not None:
            self.on_tick(self)

    def _check_rehearsal(self, tau: float) -> None:
        follower = self._rehearsal
        if follower is None or self._virtual_flange0 is None:  # no rehearsal running
            return
        T = self.robot.flange_poses(self.q_virtual)
        drift = max(float(np.linalg.norm(T[a, :3, 3] - self._virtual_flange0[a, :3, 3]))
                    for a in range(2))
        if drift > self.cfg.safety.max_drift_position:
            self._rehearsal_outcome = RehearsalOutcome.REFUSED
            self.q_virtual = self._virtual_path.q[0].copy()
            self.events.append((self.t, f"rehearsal refused: virtual flange drifted {drift * 1e3:.2f} mm"))
            return
        err = np.abs(follower.target(follower.duration) - self.q_virtual[self._jidx]).max()
        if tau >= follower.duration and err < self.cfg.arrive_tolerance:
            self._rehearsal_outcome = RehearsalOutcome.ACCEPTED

    def _slave_tick(self, t: float, s3_cmd: np.ndarray) -> None:
        cfg, dt = self.cfg, self.cfg.dt
        for msg in self.to_slave.receive(t):
            p = msg.payload
            if p["kind"] == "execute":
                self._slave_follow = _PathFollower(p["t"], p["j"], 1.0, cfg.track_gain)
                self._slave_follow_t0 = t
                self._slave_exec_seq = p["seq"]
            self._slave_cmd = p
        cmd = self._slave_cmd
        if cmd.get("release") and self.slave.fixture_active:
            self.slave.release()
        q, wrenches = self.slave.read()
        ctrl = self.ctrl_slave
        scale = cmd.get("scale", 1.0) if cmd["kind"] == "grasp" else 1.0
        ctrl.set_internal_force(scale * np.array(cfg.internal_force))
        done_seq = self._slave_done_seq
        if cmd["kind"] == "coop":
            command = Command(Mode.COOPERATIVE, cmd["twist"])
        elif cmd["kind"] == "rates":
            command = Command(Mode.REDUNDANCY, redundant_rates=cmd["rates"])
        elif cmd["kind"] == "execute" and self._slave_follow is not None:
            tau = t - self._slave_follow_t0
            f = self._slave_follow
            command = Command(Mode.REDUNDANCY, redundant_rates=f.rates(tau, q[self._jidx], dt))
            err = np.abs(f.target(f.duration) - q[self._jidx]).max()
            if tau >= f.duration and err < cfg.arrive_tolerance:
                done_seq = self._slave_exec_seq
        else:
            command = Command(Mode.COOPERATIVE)
        if cmd["kind"] == "coop" and self._slave_cmd_kind_prev in ("execute", "rates"):
            ctrl.reset()  # cooperation resumes from the configuration the slave reached
        self._slave_cmd_kind_prev = cmd["kind"]
        tick = ctrl.step(q, command, wrenches)
        self.slave.command(tick.qdot)
        if done_seq != self._slave_done_seq:
            self._slave_done_seq = done_seq
        self.to_master.send(t, {"done_seq": self._slave_done_seq, "q": q.copy()})
        self._log(t, q, wrenches, tick, s3_cmd)
        self.slave.step(dt)


    def _log(self, t: float, q: np.ndarray, wrenches: np.ndarray, tick: Any, s3_cmd: np.ndarray) -> None:
        L, robot = self.log, self.robot
        kin = robot.kinematics(q)
        ck = cooperative_kinematics(kin, self.grasp)
        tips = tip_wrenches_from_sensors(wrenches, kin.world_T_ft, ck.world_T_tip[:, :3, 3])
        L["t"].append(t)
        L["phase"].append(self.phase.name)
        L["q_virtual"].append(self.q_virtual.copy())
        L["q_slave"].append(q.copy())
        L["q_ghost"].append(np.full(14, np.nan) if self.q_ghost is None else self.q_ghost.copy())
        L["qdot_slave"].append(self.slave.qdot())
        L["w_slave"].append(kin.manipulability.copy())
        L["flange_slave"].append(kin.world_T_flange.copy())
        L["h_r"].append(internal_wrench_in_object(tips, ck.world_T_object[:3, :3]))
        L["object_slave"].append(self.slave.object_pose())
        kv = robot.kinematics(self.q_virtual)  # reuses the robot's state: kin is stale from here
        L["w_virtual"].append(kv.manipulability.copy())
        L["flange_virtual"].append(kv.world_T_flange.copy())
        L["w_ghost"].append(np.full(2, np.nan) if self.q_ghost is None
                            else robot.manipulability(self.q_ghost))
        L["h_r_des"].append(self.ctrl_slave.internal_force)
        L["s3_rate_cmd"].append(s3_cmd.copy())
        L["status_slave"].append(tick.status.name)
        L["lever"].append(self.phase in (Phase.REDUNDANCY, Phase.PREVIEW, Phase.REHEARSAL, Phase.EXECUTION))
        L["tick_time"].append(tick.timings.total if tick.timings else math.nan)
        if tick.status is Status.FAILED:
            self.events.append((t, f"slave tick failed: {tick.message}"))
        # Divergence monitor: the slave's hand positions against the virtual arm's one link delay
        # earlier, relative to their offset when cooperation (re)started (the slave's grasp is
        # squeezed, the virtual's is not, so a constant offset of a few mm is expected).
        lag = int(round(self.cfg.delay / self.cfg.dt))
        gap = 0.0
        if t >= self.cfg.grasp_duration + self.cfg.delay and len(L["flange_virtual"]) > lag:
            gap_vec = L["flange_virtual"][-1 - lag][:, :3, 3] - L["flange_slave"][-1][:, :3, 3]
            if self._gap0 is None:
                self._gap0 = gap_vec
            gap = float(np.max(np.linalg.norm(gap_vec - self._gap0, axis=1)))
            if (gap > self.cfg.divergence_tolerance) != self._diverged:
                self._diverged = not self._diverged
                self.events.append((t, f"virtual/slave {'diverge' if self._diverged else 'agree again'}: "
                                       f"flange gap {gap * 1e3:.1f} mm"))
        L["divergence"].append(gap)

    def run(self, duration: float, progress: Callable[[float], None] | None = None) -> dict[str, np.ndarray]:
        """Run ``duration`` seconds of master time after the grasp; return the log as arrays."""
        n = int(round((self.cfg.grasp_duration + duration) / self.cfg.dt))
        for _ in range(n):
            self.step()
            if progress is not None:
                progress(self.cfg.dt)
        return self.arrays()

    def arrays(self) -> dict[str, np.ndarray]:
        out = {k: np.asarray(v) for k, v in self.log.items()}
        out["joint_names"] = np.array(self.robot.joint_names)
        return out


def _ramp(t: float, cfg: TeleopConfig) -> float:
    """Raised-cosine squeeze from contact (0) to the setpoint (1) over ``squeeze_time``."""
    return raised_cosine(t / cfg.squeeze_time)
