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

import numpy as np

from ..robot import DualArm
from ..sim.slave import MujocoSlave
from .choices import Suggestion
from .config import TeleopConfig
from .drive import drive
from .faults import Fault
from .link import Link, in_process_pair
from .master import MasterDevice
from .master_station import MasterStation
from .records import MasterTick, TickRecords, slave_columns_in_master_log
from .slave_station import SlaveStation
from .station_common import Transition

__all__ = ["TeleopConfig", "TeleopSession", "Transition"]

log = logging.getLogger("qpctrl")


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
    def suggestions(self) -> list[Suggestion]:
        """The operator's "suggest" presses in PREVIEW: arm, joint, the map's answer."""
        return self.master_station.suggestions

    @property
    def rehearsal_report(self):  # noqa: ANN201
        return self.master_station.rehearsal_report

    @property
    def log(self) -> TickRecords[MasterTick]:
        """The master's records, one a tick (:class:`~qpctrl.teleop.records.MasterTick`)."""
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

    def run(self, duration: float, progress: Callable[[float], None] | None = None,
            realtime: bool = False) -> dict[str, np.ndarray]:
        """Run ``duration`` seconds of master time after the grasp (paced on the wall clock when
        ``realtime``); return the master's log as arrays."""
        n = int(round((self.cfg.grasp_duration + duration) / self.cfg.dt))

        def tick(k: int) -> None:
            self.step()

        drive(tick, self.cfg.dt, realtime=realtime, max_ticks=n, progress=progress)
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
            for k in slave_columns_in_master_log():
                out[k] = own[k]
        return out
