"""The master station's decisions that need no clock, no link and no model: pure functions, each
tested by a table (tests/test_master_parts.py), in the manner of :func:`~qpctrl.teleop.phases.next_phase`.

- :func:`mirror_safe_hold`: whether the master mirrors a slave SAFE_HOLD this tick (the slave
  reports one, or fell silent), and when the mirror may end;
- :func:`safe_hold_reason`: the sentence the transition into SAFE_HOLD carries;
- :func:`grasp_ramp`: the grasp command's squeeze fraction and the fixture's release;
- :func:`grasp_settled`: the tick whose end is the grasp's end (COOPERATIVE begins);
- :func:`operator_setpoints`: the operator's internal-force setpoint and per-axis modes as the
  stream command carries them.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from .station_common import raised_cosine

__all__ = ["Mirror", "mirror_safe_hold", "safe_hold_reason", "grasp_ramp", "grasp_settled",
           "operator_setpoints", "ALL_AXES_BY_FORCE"]

_TOL = 1e-9  # [s] tick arithmetic

#: the stream command's ``position_mask`` when the operator sets no modes: the slave keeps its own
ALL_AXES_BY_FORCE = 255


@dataclass(frozen=True)
class Mirror:
    """The master's mirror of the slave's safety after one tick.

    Attributes:
        safe: the master is (or stays) in SAFE_HOLD this tick.
        clear_since: since when [s] the slave's reports have been clear while the master still
            holds (None: not waiting to leave).
    """

    safe: bool
    clear_since: float | None


def mirror_safe_hold(t: float, *, in_safe_hold: bool, last_valid: float | None, reported: bool,
                     slave_hold: bool, timeout: float, grasp_end: float, clear_since: float | None,
                     clear_wait: float) -> Mirror:
    """Whether the master holds in SAFE_HOLD this tick, mirroring the slave.

    Args:
        t: master time [s].
        in_safe_hold: the master is in SAFE_HOLD now.
        last_valid: when the last valid slave message arrived [s] (None: never).
        reported: the slave has reported at least once.
        slave_hold: the slave's last report is a SAFE_HOLD.
        timeout: the link watchdog: no valid message for this long is a silent slave [s].
        grasp_end: the grasp's end [s]; before it, a slave not yet heard from is not silent.
        clear_since: as returned by the previous tick.
        clear_wait: how long the reports must have been clear before the master leaves [s]
            (the timeout plus a round trip).

    The master holds once the session has started (a message arrived, or the grasp is over) and
    the slave reports a hold, or has reported before and is now silent. It leaves only after the
    reports have been clear for ``clear_wait``.
    """
    silent = last_valid is None or t - last_valid > timeout + _TOL
    started = last_valid is not None or t > grasp_end
    safe = started and (slave_hold or (silent and reported))
    if in_safe_hold and not safe:
        clear_since = t if clear_since is None else clear_since
        return Mirror(t - clear_since < clear_wait - _TOL, clear_since)
    return Mirror(safe, None)


def safe_hold_reason(slave_hold: str | None, timeout: float) -> str:
    """Why the master enters SAFE_HOLD: the slave's hold by name (``slave_hold``, e.g.
    ``"link lost"``), or None: its silence for ``timeout`` [s]."""
    if slave_hold is not None:
        return f"slave in SAFE_HOLD ({slave_hold})"
    return f"no slave report for {timeout:g} s"


def grasp_ramp(t: float, squeeze_time: float, settle_time: float) -> tuple[float, bool]:
    """The grasp command at master time ``t`` [s]: the squeeze's fraction of the setpoint (a
    raised cosine over ``squeeze_time``), and whether the fixture lets go (after the squeeze and
    ``settle_time`` [s])."""
    return raised_cosine(t / squeeze_time), t >= squeeze_time + settle_time


def grasp_settled(t: float, dt: float, grasp_end: float) -> bool:
    """True on the grasp's last tick: the one at ``t`` [s] whose end ``t + dt`` reaches
    ``grasp_end`` [s] (the master turns COOPERATIVE on it)."""
    return t + dt >= grasp_end - _TOL


def operator_setpoints(internal_force: Iterable[float] | None,
                       relative_mode: Sequence[str] | None) -> tuple[tuple[float, ...], int]:
    """The operator's setpoint and modes as a stream command carries them.

    Returns:
        the internal-force setpoint (6,) [N, N m] (all NaN: none, the slave keeps its own), and
        the position mask: bit i set when axis i of Sigma_a is held by position
        (:data:`ALL_AXES_BY_FORCE`, 255: no modes given, the slave keeps its own).
    """
    force = (math.nan,) * 6 if internal_force is None else tuple(float(x) for x in internal_force)
    if relative_mode is None:
        return force, ALL_AXES_BY_FORCE
    return force, sum(1 << i for i, mode in enumerate(relative_mode) if mode == "position")
