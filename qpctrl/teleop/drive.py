"""The one tick loop every command runs: in process or over Zenoh, real time or as fast as possible.

:func:`drive` calls a station's (or a session's) ``step`` once per control tick until the step
says why it is done, a tick budget runs out, or SIGINT / SIGTERM arrives; it paces the ticks on
the wall clock when asked (loop-rate-limiters) and reports progress. What the loop drives, and
what is written when it ends, belongs to its caller; the loop only decides *when*.
"""

from __future__ import annotations

import logging
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

__all__ = ["StopFlag", "Interrupted", "DriveResult", "drive"]

log = logging.getLogger("qpctrl")


class StopFlag:
    """Set by SIGTERM or SIGINT while installed (``with StopFlag() as stop: ... if stop: ...``)."""

    def __init__(self) -> None:
        self.signal: int | None = None
        self._old: dict[int, Any] = {}

    def __bool__(self) -> bool:
        return self.signal is not None

    @property
    def name(self) -> str:
        """The signal's name (``SIGTERM``), or "" when none arrived."""
        return signal.Signals(self.signal).name if self.signal is not None else ""

    def _set(self, signum: int, frame: Any) -> None:
        self.signal = signum

    def __enter__(self) -> StopFlag:
        for s in (signal.SIGTERM, signal.SIGINT):
            self._old[s] = signal.signal(s, self._set)
        return self

    def __exit__(self, *exc: object) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)
        self._old.clear()


class Interrupted(Exception):
    """A run stopped by a signal once its outputs are written (``signum``: which); the command
    exits 128 + signum."""

    def __init__(self, signum: int, summary: dict[str, Any] | None = None) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum, self.summary = signum, summary


@dataclass
class DriveResult:
    """How a :func:`drive` loop ended.

    Attributes:
        ticks: how many ticks ran.
        reason: why the loop stopped (the step's own reason, ``limit_reason``, or
            ``"signal SIGTERM"`` / ``"signal SIGINT"``).
        signal: the signal that stopped it, or None.
        wall: the wall-clock start of each tick [s] from the loop's start.
        behind: the largest lag behind real time [s] (0 when not paced).
    """

    ticks: int
    reason: str
    signal: int | None = None
    wall: list[float] = field(default_factory=list)
    behind: float = 0.0


def drive(step: Callable[[int], str | None], dt: float, *, realtime: bool = False,
          max_ticks: int | None = None, limit_reason: str = "time limit",
          progress: Callable[[float], None] | None = None, stop: StopFlag | None = None,
          clock: Callable[[], float] = time.monotonic) -> DriveResult:
    """Run ``step(k)`` for ticks k = 0, 1, ... and return why the loop stopped.

    Args:
        step: one tick; returns ``None`` to go on, or the reason the run is done (the script
            finished, the operator quit, the master ended the session).
        dt: the control tick [s].
        realtime: pace tick k to start at k * dt on the wall clock (a tick that overruns is
            not made up by skipping: the loop runs late and says so once in the log).
        max_ticks: stop after this many ticks with ``limit_reason`` (None: no limit).
        progress: called with ``dt`` after each tick (a progress bar).
        stop: a :class:`StopFlag` installed by the caller: a SIGINT or SIGTERM then ends the
            loop after the tick it arrives in, with its reason. Without one, a signal acts as
            Python's default (Ctrl-C raises KeyboardInterrupt out of the loop).
        clock: the wall clock [s] (tests pass a fake one).
    """
    if not dt > 0.0:
        raise ValueError(f"dt must be positive, got {dt!r}")
    rate = None
    if realtime:
        from loop_rate_limiters import RateLimiter

        rate = RateLimiter(frequency=1.0 / dt, warn=False)
    result = DriveResult(ticks=0, reason=limit_reason)
    warned = False
    t0 = clock()
    k = 0
    while max_ticks is None or k < max_ticks:
        now = clock() - t0
        result.wall.append(now)
        if rate is not None:
            lag = now - k * dt
            result.behind = max(result.behind, lag)
            if lag > 5 * dt and not warned:
                warned = True
                log.info("the loop runs %.3f s behind real time at tick %d", lag, k)
        why = step(k)
        k += 1
        result.ticks = k
        if progress is not None:
            progress(dt)
        if why:
            result.reason = why
            break
        if stop:
            result.reason, result.signal = f"signal {stop.name}", stop.signal
            break
        if rate is not None:
            rate.sleep()
    return result
