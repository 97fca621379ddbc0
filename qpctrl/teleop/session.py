"""Both stations in one process over the in-process link: :class:`TeleopSession`.

One :class:`TeleopSession` tick (``config.dt``) at time t runs the
:class:`~qpctrl.teleop.master_station.MasterStation` (device, phase machine, virtual twin, ghost,
rehearsal) and then the :class:`~qpctrl.teleop.slave_station.SlaveStation` (the simulated robot, its
controller and safety monitor), joined by a deterministic in-process
:class:`~qpctrl.teleop.link.Link` with the configured delay, jitter and loss. The same stations
run in two processes over Zenoh (:mod:`qpctrl.teleop.runtime`).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..robot import DualArm
from ..sim.slave import MujocoSlave
from .faults import Fault
from .link import Link, in_process_pair
from .master import MasterDevice
from .master_station import MasterStation
from .safety import SafetyLimits
from .slave_station import SensorLimits, SlaveStation
from .station_common import STATUS_NAMES, Transition

SLAVE_COLUMNS = ("q_slave", "qdot_slave", "w_slave", "flange_slave", "h_r", "h_r_true", "h_r_des",
                 "object_slave", "safe_hold", "tick_time", "h_a", "position_axes", "wrench_sensor")

__all__ = ["TeleopConfig", "TeleopSession", "Transition"]

log = logging.getLogger("qpctrl")


@dataclass(frozen=True)
class TeleopConfig:
    """Settings of a teleoperation session (the task file's [control], [link], [teleop] tables).

    Attributes:
        dt: control tick [s]; physics_dt: simulator step [s].
        solver: QP back-end; redundant_joint: each arm's redundant axis, or ``"auto"``: the
            stopped arm's chosen at each stop from its self-motion map
            (:meth:`~qpctrl.teleop.master_station.MasterStation._choose_joints`).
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
        timeout: the link watchdog: no valid message for this long is a lost link [s].
        loss: in-process link: probability that a message is dropped, each direction.
        resend_after: a must-arrive message unacknowledged this long is sent again [s].
        sensors: the slave's wrist-reading validation (:class:`~qpctrl.teleop.slave_station.SensorLimits`).
        relative_mode: the per-axis relative control, six "force" | "position".
        collision: arm–arm and arm–object collision-avoidance rows in every controller tick
            (master twin, ghost and slave; :class:`~qpctrl.qp.CollisionAvoidance` defaults: 2 cm
            minimum, rows within 10 cm, no effect farther apart).
        object_mass: the simulated object's mass [kg] (None: the scene's).
        model: the robot model (a folder under models/).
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
    moment_gain: float = 0.015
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
    timeout: float = 0.2
    loss: float = 0.0
    resend_after: float = 0.25
    sensors: SensorLimits = field(default_factory=SensorLimits)
    relative_mode: tuple[str, ...] = ("force",) * 6
    collision: bool = True
    object_mass: float | None = None
    model: str = "dual_pa10"

    @property
    def grasp_duration(self) -> float:
        return self.squeeze_time + self.settle_time + self.after_release




class TeleopSession:
    """Both stations in one process over the in-process link.

    Args:
        robot: the dual-arm model.
        master: the operator's device.
        config: :class:`TeleopConfig`.
        q0: (14,) the grasp configuration both the slave and the virtual twin start in [rad].
        slave: the slave robot; default a :class:`~qpctrl.sim.MujocoSlave` at ``q0``.
        on_tick: called after every tick with the session (live display hook).
        faults: injected faults (``[[faults]]``); ``link_loss`` blocks the master's end of the
            link, the others act in the slave station.
    """

    def __init__(self, robot: DualArm, master: MasterDevice, config: TeleopConfig,
                 q0: np.ndarray, slave: MujocoSlave | None = None,
                 on_tick: Callable[[TeleopSession], None] | None = None,
                 faults: tuple[Fault, ...] = ()) -> None:
        self.robot, self.cfg = robot, config
        self.slave = slave or MujocoSlave(q0, model=config.model, timestep=config.physics_dt,
                                          object_mass=config.object_mass)
        end_m, end_s = in_process_pair(config.delay, config.jitter, config.loss, seed=1)
        grasp_end = config.grasp_duration
        losses = tuple(f for f in faults if f.kind == "link_loss")

        def blocked(t: float) -> bool:
            return any(f.active(t - grasp_end) for f in losses)

        self.master_link = Link(end_m, config.resend_after, blocked=blocked if losses else None)
        self.slave_link = Link(end_s, config.resend_after)
        self.master_station = MasterStation(robot, master, config, q0, self.master_link, faults)
        self.slave_station = SlaveStation(robot, self.slave, config, self.slave_link, faults,
                                          config.sensors)
        self.on_tick = on_tick
        self.t = 0.0

    # the master station's state, for displays and tests
    @property
    def phase(self):  # noqa: ANN201
        return self.master_station.phase

    @property
    def q_virtual(self) -> np.ndarray:
        return self.master_station.q_virtual

    @property
    def q_ghost(self) -> np.ndarray | None:
        return self.master_station.q_ghost

    @property
    def last_input(self):  # noqa: ANN201
        return self.master_station.last_input

    @property
    def transitions(self) -> list[Transition]:
        return self.master_station.transitions

    @property
    def events(self) -> list[tuple[float, str]]:
        return sorted(self.master_station.events + [(t, "slave: " + e) for t, e in self.slave_station.events],
                      key=lambda x: x[0])

    @property
    def suggestions(self) -> list[dict]:
        """The operator's "suggest" presses in PREVIEW: arm, joint, the map's answer."""
        return self.master_station.suggestions

    @property
    def rehearsal_report(self):  # noqa: ANN201
        return self.master_station.rehearsal_report

    @property
    def log(self) -> dict:
        return self.master_station.log

    @property
    def _virtual_path(self):  # noqa: ANN202
        return self.master_station._virtual_path

    @property
    def _jidx(self) -> np.ndarray:
        return self.master_station._jidx

    def step(self) -> None:
        """One tick: the master station, then the slave station, at the same time t."""
        t = self.t
        self.master_station.step(t)
        self.slave_station.step(t)
        self.t = t + self.cfg.dt
        if self.on_tick is not None:
            self.on_tick(self)

    def run(self, duration: float, progress: Callable[[float], None] | None = None) -> dict[str, np.ndarray]:
        """Run ``duration`` seconds of master time after the grasp; return the master's log as arrays."""
        n = int(round((self.cfg.grasp_duration + duration) / self.cfg.dt))
        for _ in range(n):
            self.step()
            if progress is not None:
                progress(self.cfg.dt)
        return self.arrays()

    def arrays(self) -> dict[str, np.ndarray]:
        """The log: the master's state, and the slave's own state at the same ticks.

        In one process both stations tick on one clock, so the slave's columns come from its own
        log (no report latency); over a network the master logs them as reported back
        (:class:`~qpctrl.teleop.master_station.MasterStation`).
        """
        out = self.master_station.arrays()
        own = self.slave_station.arrays()
        if len(own["t"]) == len(out["t"]):
            for k in SLAVE_COLUMNS:
                out[k] = own[k]
            out["command_slave"] = own["command"]
            out["status_slave"] = np.array(STATUS_NAMES)[own["status_slave"]] if len(own["t"]) else \
                np.array([], dtype=str)
        return out
