"""The slave's SAFE_HOLD latch, by tables: when SAFE_HOLD begins, which reason wins, when it ends."""

from __future__ import annotations

import pytest

from qpctrl.teleop.hold_latch import HoldChange, HoldLatch
from qpctrl.teleop.messages import HoldReason

N, S, L, C = HoldReason.NONE, HoldReason.SENSOR, HoldReason.LINK, HoldReason.CONTROLLER


@pytest.mark.parametrize(("before", "fault", "after", "entered"), [
    (N, S, S, True), (N, L, L, True), (N, C, C, True),
    (S, S, S, False), (S, C, C, True), (S, L, L, True),
    (C, S, S, True), (C, C, C, False), (C, L, L, True),
    (L, S, L, False), (L, C, L, False), (L, L, L, False),  # a LINK hold is never replaced
])
def test_which_fault_takes_the_latch(before, fault, after, entered):
    latch = HoldLatch(recover_time=0.1, reason=before, why="earlier")
    assert (latch.fault(fault, "now") is HoldChange.ENTERED) is entered
    assert latch.reason is after
    assert latch.why == ("now" if entered else "earlier")


def run(latch: HoldLatch, ticks: list[tuple[str, bool, str]], dt: float = 0.01) -> list[str]:
    """Each tick (reading's failure, tick ok, tick's failure): the latch's reason after it."""
    out = []
    for k, (bad, ok, why) in enumerate(ticks):
        t = k * dt
        latch.reading(t, bad)
        latch.tick(t, ok, why)
        if latch.recovered(t):
            latch.clear()
        out.append(latch.reason.name)
    return out


def test_a_sensor_hold_ends_after_recover_time_of_good_readings():
    good, bad = ("", True, ""), ("spike", True, "")
    got = run(HoldLatch(recover_time=0.03), [bad, good, good, good, good, good])
    assert got == ["SENSOR", "SENSOR", "SENSOR", "SENSOR", "NONE", "NONE"]


def test_a_bad_reading_during_recovery_restarts_the_clock():
    good, bad = ("", True, ""), ("spike", True, "")
    got = run(HoldLatch(recover_time=0.02), [bad, good, bad, good, good, good])
    assert got == ["SENSOR", "SENSOR", "SENSOR", "SENSOR", "SENSOR", "NONE"]


def test_a_controller_hold_ends_after_good_ticks():
    good, fail = ("", True, ""), ("", False, "controller raised")
    got = run(HoldLatch(recover_time=0.02), [fail, good, good, good, good])
    assert got == ["CONTROLLER", "CONTROLLER", "CONTROLLER", "NONE", "NONE"]


def test_a_skipped_tick_without_a_reason_changes_nothing():
    latch = HoldLatch(recover_time=0.02)
    assert latch.tick(0.0, ok=False, why="") is HoldChange.NONE and latch.reason is N


def test_a_link_hold_ends_only_on_resume():
    latch = HoldLatch(recover_time=0.01)
    latch.fault(L, "no valid master message")
    assert run(latch, [("", True, "")] * 5) == ["LINK"] * 5
    assert latch.resume()
    latch.clear()
    assert latch.reason is N and not latch.holding


def test_resume_does_not_end_a_sensor_hold():
    latch = HoldLatch(recover_time=0.01)
    latch.fault(S, "spike")
    assert not latch.resume()


def test_a_force_excursion_that_turns_out_a_bad_sensor_is_worse():
    latch = HoldLatch(recover_time=0.01)
    assert latch.reading(0.0, "internal force 80 N", "force excursion") is HoldChange.ENTERED
    assert latch.cause == "force excursion"
    assert latch.reading(0.01, "internal force 81 N", "force excursion") is HoldChange.NONE
    assert latch.reading(0.02, "reading frozen", "bad sensor") is HoldChange.WORSE
    assert (latch.reason, latch.cause, latch.why) == (S, "bad sensor", "reading frozen")
    # and never back: a bad sensor stays one until the hold ends
    assert latch.reading(0.03, "internal force 80 N", "force excursion") is HoldChange.NONE
    assert latch.cause == "bad sensor"


def test_the_cause_of_other_holds_is_their_reason():
    latch = HoldLatch(recover_time=0.01)
    latch.fault(C, "tick FAILED")
    assert latch.cause == "controller"
    latch.clear()
    assert latch.cause == ""
