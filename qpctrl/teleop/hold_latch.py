"""The slave's SAFE_HOLD latch: when the slave enters SAFE_HOLD, and when it may leave it.

A pure part of the slave station (no clock, no I/O), in the manner of
:func:`~qpctrl.teleop.phases.next_phase`: the station reports what it observed this tick (a lost
link, a reading that failed validation, a controller tick that failed or succeeded) and the latch
answers whether SAFE_HOLD begins; the station then does what SAFE_HOLD means (hold the pose, drop
the queued commands) and logs the reason.

The rules:

- a fault enters SAFE_HOLD with its reason; a second fault of the same reason changes nothing,
  but for a SENSOR hold that was a real force excursion (the sensors and the model agree) and
  is now a bad sensor: that is worse (no reading may reach the force loop any more);
- a LINK hold (the master was lost) is left only by the operator (:meth:`HoldLatch.resume`),
  and no other fault replaces it: the operator must see that the link was lost;
- a SENSOR or CONTROLLER hold ends by itself once the readings and the ticks have been good for
  ``recover_time`` without a break (:meth:`HoldLatch.recovered`).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from .messages import HoldReason

__all__ = ["HoldLatch", "HoldChange", "HOLD_NAMES"]

#: each SAFE_HOLD reason's name in the log and the summary
HOLD_NAMES = {HoldReason.SENSOR: "sensor", HoldReason.LINK: "link", HoldReason.CONTROLLER: "controller"}


class HoldChange(enum.Enum):
    """What a fault did to the latch."""

    NONE = "none"        # nothing: the same hold goes on, or a LINK hold keeps its reason
    ENTERED = "entered"  # SAFE_HOLD begins, or takes this fault's reason
    WORSE = "worse"      # a SENSOR hold for a force excursion is now one for a bad sensor


@dataclass
class HoldLatch:
    """The SAFE_HOLD state of the slave.

    Attributes:
        recover_time: good readings and ticks for this long end a SENSOR or CONTROLLER hold [s].
        reason: why the slave is in SAFE_HOLD (``HoldReason.NONE``: it is not).
        why: the hold's explanation, for the log and the summary.
        cause: what the hold is: "force excursion" or "bad sensor" for a SENSOR hold, else the
            reason's name ("link", "controller"); "" when not holding.
        good_since: since when [s] the readings and ticks have been good (None: not yet).
        sensor_bad: the last reading failed validation.
    """

    recover_time: float
    reason: HoldReason = HoldReason.NONE
    why: str = ""
    cause: str = ""
    good_since: float | None = None
    sensor_bad: bool = False

    @property
    def holding(self) -> bool:
        return self.reason is not HoldReason.NONE

    def fault(self, reason: HoldReason, why: str, cause: str = "") -> HoldChange:
        """A fault of kind ``reason`` (``cause``: what a SENSOR fault is, "force excursion" or
        "bad sensor"); what it does to the latch."""
        if self.reason is HoldReason.LINK and reason is not HoldReason.LINK:
            return HoldChange.NONE  # a link SAFE_HOLD is left only by the operator
        if self.reason is reason:
            if cause == "bad sensor" and self.cause != cause:  # worse: stop using readings
                self.cause, self.why = cause, why
                return HoldChange.WORSE
            return HoldChange.NONE
        self.reason, self.why, self.good_since = reason, why, None
        self.cause = cause or HOLD_NAMES[reason]
        return HoldChange.ENTERED

    def reading(self, t: float, bad: str, cause: str = "") -> HoldChange:
        """This tick's validation of the readings at time ``t`` [s] (``bad``: why they failed,
        ``""``: they passed; ``cause``: what a failure is, see :meth:`fault`)."""
        if bad:
            self.sensor_bad = True
            change = self.fault(HoldReason.SENSOR, bad, cause)
            self.good_since = None
            return change
        if self.sensor_bad:
            self.sensor_bad = False
            self.good_since = t
        return HoldChange.NONE

    def tick(self, t: float, ok: bool, why: str = "") -> HoldChange:
        """This tick's controller outcome at time ``t`` [s]: ``ok``, or failed with ``why`` (a
        tick skipped with no reason, on a bad joint reading, changes nothing)."""
        if not ok:
            if not why:
                return HoldChange.NONE
            change = self.fault(HoldReason.CONTROLLER, why)
            self.good_since = None
            return change
        if self.reason is HoldReason.CONTROLLER and self.good_since is None:
            self.good_since = t
        return HoldChange.NONE

    def recovered(self, t: float) -> str:
        """Why a SENSOR or CONTROLLER hold ends at time ``t`` [s], or ``""`` if it goes on. The
        caller then calls :meth:`clear`."""
        if self.reason in (HoldReason.NONE, HoldReason.LINK) or self.good_since is None or \
                self.sensor_bad or t - self.good_since < self.recover_time - 1e-9:
            return ""
        return f"readings and ticks good for {self.recover_time:g} s"

    def resume(self) -> bool:
        """The operator's resume: True if it ends a LINK hold (the caller then calls
        :meth:`clear`); any other hold ends only by recovering."""
        return self.reason is HoldReason.LINK

    def clear(self) -> None:
        """SAFE_HOLD ends."""
        self.reason, self.why, self.cause, self.good_since = HoldReason.NONE, "", "", None
