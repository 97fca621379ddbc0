"""The master station's pure decisions (qpctrl.teleop.master_parts), each by a table."""

from __future__ import annotations

import math

import pytest

from qpctrl.teleop.master_parts import (
    ALL_AXES_BY_FORCE,
    grasp_ramp,
    grasp_settled,
    mirror_safe_hold,
    operator_setpoints,
    safe_hold_reason,
)

# timeout 0.2 s, grasp ends at 3.5 s, clear_wait 1.2 s (timeout + a 1 s round trip)
BASE = dict(timeout=0.2, grasp_end=3.5, clear_wait=1.2)


@pytest.mark.parametrize("case, t, in_hold, last_valid, reported, slave_hold, clear_since, safe, since", [
    ("before any message, during the grasp: not started", 1.0, False, None, False, False, None, False, None),
    ("never heard from, after the grasp: not silent-after-report", 4.0, False, None, False, False, None,
     False, None),
    ("heard from, fresh report, clear", 5.0, False, 4.95, True, False, None, False, None),
    ("the slave reports a hold", 5.0, False, 4.99, True, True, None, True, None),
    ("a slave hold during the grasp counts once heard from", 1.0, False, 0.99, True, True, None, True, None),
    ("silent for just the timeout: not yet", 5.0, False, 4.8, True, False, None, False, None),
    ("silent for longer than the timeout", 5.0, False, 4.7, True, False, None, True, None),
    ("in SAFE_HOLD, first clear report: the wait starts", 6.0, True, 5.99, True, False, None, True, 6.0),
    ("in SAFE_HOLD, clear for less than the wait", 7.0, True, 6.99, True, False, 6.0, True, 6.0),
    ("in SAFE_HOLD, clear for the whole wait: leave", 7.2, True, 7.19, True, False, 6.0, False, 6.0),
    ("in SAFE_HOLD, the hold again: the wait resets", 6.5, True, 6.49, True, True, 6.0, True, None),
])
def test_mirror_safe_hold(case, t, in_hold, last_valid, reported, slave_hold, clear_since, safe, since):
    m = mirror_safe_hold(t, in_safe_hold=in_hold, last_valid=last_valid, reported=reported,
                         slave_hold=slave_hold, clear_since=clear_since, **BASE)
    assert (m.safe, m.clear_since) == (safe, since), case


@pytest.mark.parametrize("slave_hold, timeout, text", [
    ("link lost", 0.2, "slave in SAFE_HOLD (link lost)"),
    (None, 0.2, "no slave report for 0.2 s"),
    (None, 0.25, "no slave report for 0.25 s"),
])
def test_safe_hold_reason(slave_hold, timeout, text):
    assert safe_hold_reason(slave_hold, timeout) == text


@pytest.mark.parametrize("t, scale, release", [
    (0.0, 0.0, False),        # contact: no squeeze yet
    (0.75, 0.5, False),       # half way up the raised cosine of 1.5 s
    (1.5, 1.0, False),        # at the setpoint, settling
    (2.49, 1.0, False),
    (2.5, 1.0, True),         # squeeze 1.5 s + settle 1.0 s: the fixture lets go
    (3.0, 1.0, True),
])
def test_grasp_ramp(t, scale, release):
    s, r = grasp_ramp(t, squeeze_time=1.5, settle_time=1.0)
    assert s == pytest.approx(scale, abs=1e-12) and r is release


@pytest.mark.parametrize("t, settled", [
    (3.48, False), (3.49, True), (3.49 - 1e-12, True), (3.5, True), (3.0, False),
])
def test_grasp_settled_on_the_last_grasp_tick(t, settled):
    assert grasp_settled(t, 0.01, 3.5) is settled


@pytest.mark.parametrize("force, modes, out_force, mask", [
    (None, None, (math.nan,) * 6, ALL_AXES_BY_FORCE),
    ((40, 0, 0, 0, 0, 0), None, (40.0, 0.0, 0.0, 0.0, 0.0, 0.0), 255),
    (None, ("force",) * 6, (math.nan,) * 6, 0),
    (None, ("position", "force", "force", "force", "force", "position"), (math.nan,) * 6, 0b100001),
    (None, ("force", "force", "force", "position", "position", "position"), (math.nan,) * 6, 0b111000),
])
def test_operator_setpoints(force, modes, out_force, mask):
    f, m = operator_setpoints(force, modes)
    assert m == mask
    assert all((math.isnan(a) and math.isnan(b)) or a == b for a, b in zip(f, out_force, strict=True))
    assert all(isinstance(x, float) for x in f)
