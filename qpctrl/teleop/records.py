"""One typed record per station tick, and the one column list that writes ``log.npz``.

Each station appends one frozen record a tick (:class:`SlaveTick`, :class:`MasterTick`) to a
:class:`TickRecords`; the record's fields are the log's columns, in order, so the column list is
written once (here) and every writer (``log.npz``, ``session.mcap``, the summaries) reads the same
names. Shapes are per tick; ``n`` is the robot's joint count (2 arms), units in brackets.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np

__all__ = ["SlaveTick", "MasterTick", "TickRecords", "columns", "slave_columns_in_master_log"]


@dataclass(frozen=True, slots=True)
class SlaveTick:
    """What the slave station did in one tick.

    Attributes:
        t: slave time [s].
        q_slave: (2n,) joint reading [rad] (the last good one while the reading is bad).
        qdot_slave: (2n,) measured joint rates [rad/s].
        w_slave: (2,) manipulability of each arm at ``q_slave`` [m, rad].
        h_r: (6,) measured internal wrench in Sigma_a [N, N m] (NaN on a bad reading).
        h_r_true: (6,) the simulator's contact truth of the same [N, N m] (NaN: no truth).
        h_r_des: (6,) the internal-wrench setpoint this tick [N, N m].
        object_slave: (4, 4) world_T_object from the simulator (NaN: not known).
        flange_slave: (2, 4, 4) world_T_flange of each arm.
        status_slave: the tick's status (OK, DEGRADED, FAILED, or FAULT: no tick).
        safe_hold: the SAFE_HOLD reason's name ("NONE" when following).
        tick_time: the controller tick's compute time [s] (NaN: no tick).
        command_slave: the stream command's kind played this tick (GRASP, HOLD, COOPERATIVE, ...).
        master_age: time since the last valid master message [s] (NaN: none yet).
        qdot_cmd: (2n,) the joint rates commanded to the robot [rad/s].
        h_a: (6,) measured external wrench on the object [N, N m].
        position_axes: bit i set: Sigma_a axis i held by relative position, not force.
        degraded_level: the level a DEGRADED tick did not meet ("1a", "1b", "2"; "": not
            degraded); degraded_residual: its residual [m/s, rad/s]; degraded_joints: the
            joints at a bound that stop it, comma-separated.
        safe_hold_cause: what a SAFE_HOLD is ("force excursion", "bad sensor", "link",
            "controller"; "" when following).
        wrench_sensor: (2, 6) each wrist sensor's raw reading, as read [N, N m].
    """

    t: float
    q_slave: np.ndarray
    qdot_slave: np.ndarray
    w_slave: np.ndarray
    h_r: np.ndarray
    h_r_true: np.ndarray
    h_r_des: np.ndarray
    object_slave: np.ndarray
    flange_slave: np.ndarray
    status_slave: str
    safe_hold: str
    tick_time: float
    command_slave: str
    master_age: float
    qdot_cmd: np.ndarray
    h_a: np.ndarray
    position_axes: int
    degraded_level: str
    degraded_residual: float
    degraded_joints: str
    safe_hold_cause: str
    wrench_sensor: np.ndarray


@dataclass(frozen=True, slots=True)
class MasterTick:
    """What the master station did in one tick, with the slave's state as last reported.

    Attributes:
        t: master time [s].
        phase: the phase's name.
        q_virtual, q_ghost: (2n,) the virtual twin's and the ghost's configuration [rad]
            (the ghost NaN when it is not shown).
        q_slave, qdot_slave: (2n,) the slave's reported joints [rad] and rates [rad/s].
        w_virtual, w_slave, w_ghost: (2,) manipulability [m, rad].
        h_r, h_r_true, h_r_des, h_a: (6,) as in :class:`SlaveTick`, as reported.
        s3_rate_cmd: (2,) the operator's redundant-joint rate command [rad/s].
        flange_virtual, flange_slave: (2, 4, 4) world_T_flange.
        object_slave: (4, 4) the slave's reported object pose.
        status_slave: the slave's status name ("NONE" before its first report).
        safe_hold: the slave's SAFE_HOLD reason's name.
        lever: the lever is up (REDUNDANCY, PREVIEW, REHEARSAL, EXECUTION).
        tick_time: the slave's reported tick time [s].
        divergence: the virtual/slave flange gap one round trip apart [m].
        rtt: the last measured round trip [s] (NaN: none yet).
        twist_cmd: (6,) the object twist sent this tick [m/s, rad/s].
        command_slave: the slave's reported command kind.
        redundant_joints: (2,) each arm's redundant joint, as an index into the 2n joints.
    """

    t: float
    phase: str
    q_virtual: np.ndarray
    q_slave: np.ndarray
    q_ghost: np.ndarray
    qdot_slave: np.ndarray
    w_virtual: np.ndarray
    w_slave: np.ndarray
    w_ghost: np.ndarray
    h_r: np.ndarray
    h_r_true: np.ndarray
    h_r_des: np.ndarray
    s3_rate_cmd: np.ndarray
    flange_virtual: np.ndarray
    flange_slave: np.ndarray
    object_slave: np.ndarray
    status_slave: str
    safe_hold: str
    lever: bool
    tick_time: float
    divergence: float
    rtt: float
    twist_cmd: np.ndarray
    command_slave: str
    h_a: np.ndarray
    redundant_joints: np.ndarray


R = TypeVar("R", SlaveTick, MasterTick)


def columns(kind: type[SlaveTick] | type[MasterTick]) -> tuple[str, ...]:
    """The log's column names for a record type, in order."""
    return tuple(f.name for f in dataclasses.fields(kind))


def slave_columns_in_master_log() -> tuple[str, ...]:
    """The slave's columns that a one-process log takes from the slave's own records (both
    stations tick on one clock, so the slave's state needs no report latency): every column
    but the time."""
    return tuple(c for c in columns(SlaveTick) if c != "t")


class TickRecords(Generic[R]):
    """A station's records, one a tick, and their columns as arrays.

    Args:
        kind: the record type (:class:`SlaveTick` or :class:`MasterTick`).
    """

    def __init__(self, kind: type[R]) -> None:
        self.kind: type[R] = kind
        self.rows: list[R] = []

    def append(self, row: R) -> None:
        if type(row) is not self.kind:
            raise TypeError(f"a {self.kind.__name__} log takes {self.kind.__name__} rows, "
                            f"got {type(row).__name__}")
        self.rows.append(row)

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, k: int) -> R:
        if isinstance(k, str):
            raise TypeError(f"a {self.kind.__name__} log is indexed by tick (log[-1].{k}); a whole "
                            f"column is log.column({k!r})")
        return self.rows[k]

    def __iter__(self) -> Iterator[R]:
        return iter(self.rows)

    def column(self, name: str) -> np.ndarray:
        """One column over every tick, stacked: (N,) or (N, ...) for an array field."""
        if name not in columns(self.kind):
            raise KeyError(f"{self.kind.__name__} has no column {name!r}; columns: "
                           f"{', '.join(columns(self.kind))}")
        return np.asarray([getattr(r, name) for r in self.rows])

    def arrays(self) -> dict[str, np.ndarray]:
        """Every column (the ``log.npz`` arrays of this station)."""
        return {name: self.column(name) for name in columns(self.kind)}
