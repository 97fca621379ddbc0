"""The slave's stream-command queue: one master command per tick, in order, with extrapolation.

A pure part of the slave station (no clock, no I/O): the station pushes the stream commands it
admits and asks, once per tick, which command this tick plays and whether it is *fresh* (a motion
command to execute now) or stale (hold: the arms stop).

- **In order, one per tick.** Commands play in the order the master sent them, one per slave
  tick, so a slave that fell behind plays its backlog out while it catches up.
- **A far backlog is merged, smoothly.** Beyond ``max_backlog`` waiting commands, the oldest
  motion command is spread over the next ``max_backlog`` waiting commands of its kind (its twist
  or rates added to theirs in shares proportional to their own, as if they were played a little
  faster: a ramp to a stop still ends at rest), which keeps the total motion. A slave loop that
  loses a tick now and then under CPU load (its clock is the wall clock; its queue grows by one
  command for each tick it loses) so plays its backlog a few per cent faster for a while, instead
  of one tick at twice the speed: merging each into the next command had stepped the PA10's
  joint 3 by its full 0.15 rad/s a tick and turned the flanges 0.18 mrad in a Sec. V run over
  Zenoh (0.089 in one process). After a stall (many at once) the speed-up is larger, as it must
  be to keep the motion.
- **A late or lost command is extrapolated.** A tick with no new command repeats the last twist
  or rates (COOPERATIVE / RATES only) for at most ``max_extrapolation`` ticks, instead of stopping
  the arms for a tick (a jolt the grasp feels). The master's tick numbers tell a late command from
  a lost one: a command whose tick was already played ahead is dropped when it arrives, so the
  motion stays whole either way.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np

from .messages import CommandKind, StreamCommand

__all__ = ["CommandQueue"]

_MOTION = (CommandKind.COOPERATIVE, CommandKind.RATES)


@dataclass
class CommandQueue:
    """Which stream command each slave tick plays.

    Attributes:
        max_backlog: waiting commands beyond this many are merged (>= 1), each spread over
            this many of the next.
        max_extrapolation: a motion command is repeated for at most this many ticks (>= 0).
        command: the command the last tick played (a GRASP at zero squeeze before any arrives).
        played: the master tick number of the last command played (or extrapolated).
        ahead: how many of the ticks up to ``played`` were extrapolated, not received.
        extrapolated: every extrapolated tick of the run.
    """

    max_backlog: int
    max_extrapolation: int
    command: StreamCommand = field(default_factory=lambda: StreamCommand(kind=CommandKind.GRASP,
                                                                         scale=0.0))
    played: int = -1
    ahead: int = 0
    extrapolated: int = 0
    pending: deque[StreamCommand] = field(default_factory=deque)

    @classmethod
    def for_tick(cls, dt: float) -> CommandQueue:
        """The slave's queue at control tick ``dt`` [s]: a backlog of 0.5 s (at least 3 commands)
        before merging, 50 ms (at least one tick) of extrapolation."""
        return cls(max_backlog=max(3, int(round(0.5 / dt))),
                   max_extrapolation=max(1, int(round(0.05 / dt))))

    def push(self, cmd: StreamCommand) -> None:
        """Queue one admitted stream command."""
        self.pending.append(cmd)

    def clear(self, command: StreamCommand | None = None) -> None:
        """Drop every waiting command and the extrapolation (entering or leaving a SAFE_HOLD);
        ``command``: what the next ticks play until a new command arrives."""
        self.pending.clear()
        self.ahead = 0
        if command is not None:
            self.command = command

    def __len__(self) -> int:
        return len(self.pending)

    def next(self, following: bool) -> tuple[StreamCommand, bool]:
        """The command of this tick and whether it is fresh.

        Args:
            following: the slave follows its master this tick (no SAFE_HOLD, no resync): only
                then are commands taken from the queue or extrapolated.

        Returns:
            ``(command, fresh)``: ``fresh`` is False when the tick must not move the arms (no
            command, extrapolation exhausted, or not following); ``command`` still carries the
            grasp settings (squeeze, setpoint, relative modes) of the last command played.
        """
        if not following:
            return self.command, False
        q = self.pending
        while len(q) > self.max_backlog:  # far behind: spread, keeping the total motion
            a = q.popleft()
            if a.kind not in _MOTION:
                continue  # (dropped: a HOLD or a GRASP has no motion to keep)
            k = 0  # the run of waiting commands of its kind that takes its motion
            while k < min(len(q), self.max_backlog) and q[k].kind is a.kind:
                k += 1
            if k:
                # shares in proportion to each command's own motion (playing them a little
                # faster): a ramp down to a stop keeps ending at rest; equal shares had left the
                # last commands of a carry moving and the HOLD after it jolted (0.07 mm)
                size = np.array([np.abs(q[i].twist).sum() + np.abs(q[i].rates).sum()
                                 for i in range(k)])
                if size.sum() > 0.0:
                    share = size / size.sum()
                else:  # nothing moving to scale (a stall before a stop): into the next, at once
                    share = np.zeros(k)
                    share[0] = 1.0
                for i in range(k):
                    b = q[i]
                    q[i] = replace(b, twist=tuple(np.add(b.twist, share[i] * np.asarray(a.twist))),
                                   rates=tuple(np.add(b.rates, share[i] * np.asarray(a.rates))))
        while q and self.ahead and q[0].kind is self.command.kind and \
                self.played - self.ahead < q[0].tick <= self.played:
            q.popleft()  # late: its tick was already played ahead
        if q:
            self.command = q.popleft()
            self.played, self.ahead = self.command.tick, 0
            return self.command, True
        if self.command.kind in _MOTION and self.ahead < self.max_extrapolation:
            self.played += 1
            self.ahead += 1
            self.extrapolated += 1
            return self.command, True
        return self.command, False
