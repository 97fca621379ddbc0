"""The slave's SAFE_HOLD latch: when the slave enters SAFE_HOLD, and when it may leave it.

A pure part of the slave station (no clock, no I/O), in the manner of
:func:`~qpctrl.teleop.phases.next_phase`: the station reports what it observed this tick (a lost
link, a reading that failed validation, a controller tick that failed or succeeded) and the latch
answers whether SAFE_HOLD begins; the station then does what SAFE_HOLD means (hold the pose, drop
the queued commands) and logs the reason.

The rules:

- a fault enters SAFE_HOLD with its reason; a second fault of the same reason changes nothing;
- a LINK hold (the master was lost) is left only by the operator (:meth:`HoldLatch.resume`),
  and no other fault replaces it: the operator must see that the link was lost;
- a SENSOR or CONTROLLER hold ends by itself once the readings and the ticks have been good for
  ``recover_time`` without a break (:meth:`HoldLatch.recovered`).
"""

from __future__ import annotations

from dataclasses import dataclass

from .messages import HoldReason

__all__ = ["HoldLatch"]


@dataclass
class HoldLatch:
    """The SAFE_HOLD state of the slave.

    Attributes:
        recover_time: good readings and ticks for this long end a SENSOR or CONTROLLER hold [s].
        reason: why the slave is in SAFE_HOLD (``HoldReason.NONE``: it is not).
        why: the hold's explanation, for the log and the summary.
        good_since: since when [s] the readings and ticks have been good (None: not yet).
        sensor_bad: the last reading failed validation.
    """

    recover_time: float
    reason: HoldReason = HoldReason.NONE
    why: str = ""
    good_since: float | None = None
    sensor_bad: bool = False

    @property
    def holding(self) -> bool:
        return self.reason is not HoldReason.NONE

    def fault(self, reason: HoldReason, why: str) -> bool:
        """A fault of kind ``reason``; True if SAFE_HOLD begins (or takes this reason) now."""
        if self.reason is HoldReason.LINK and reason is not HoldReason.LINK:
            return False  # a link SAFE_HOLD is left only by the operator
        if self.reason is reason:
            return False
        self.reason, self.why, self.good_since = reason, why, None
        return True

    def reading(self, t: float, bad: str) -> bool:
        """This tick's validation of the readings at time ``t`` [s] (``bad``: why they failed,
        ``""``: they passed); True if a SENSOR hold begins now."""
        if bad:
            self.sensor_bad = True
            entered = self.fault(HoldReason.SENSOR, bad)
            self.good_since = None
            return entered
        if self.sensor_bad:
            self.sensor_bad = False
            self.good_since = t
        return False

    def tick(self, t: float, ok: bool, why: str = "") -> bool:
        """This tick's controller outcome at time ``t`` [s]: ``ok``, or failed with ``why`` (a
        tick skipped with no reason, on a bad joint reading, changes nothing); True if a
        CONTROLLER hold begins now."""
        if not ok:
            if not why:
                return False
            entered = self.fault(HoldReason.CONTROLLER, why)
            self.good_since = None
            return entered
        if self.reason is HoldReason.CONTROLLER and self.good_since is None:
            self.good_since = t
        return False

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
        self.reason, self.why, self.good_since = HoldReason.NONE, "", None
