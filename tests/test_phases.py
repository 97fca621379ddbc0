"""The teleoperation state machine: every (phase, signal) pair against a table written by hand."""

from __future__ import annotations

from dataclasses import replace

import pytest

from qpctrl.teleop.phases import (
    PHASES,
    Phase,
    RehearsalOutcome,
    Signals,
    next_phase,
    update_held,
)

C, H, R, P, RH, E, S = (Phase.COOPERATIVE, Phase.HOLD, Phase.REDUNDANCY, Phase.PREVIEW,
                        Phase.REHEARSAL, Phase.EXECUTION, Phase.SAFE_HOLD)
LEVER_UP_PHASES = {R, P, RH, E}


def _signals(phase: Phase, event: str) -> Signals:
    """The steady signals of a phase (lever where that phase has it, w healthy), plus one event."""
    s = Signals(manipulability=(0.15, 0.14), lever_up=phase in LEVER_UP_PHASES)
    return {
        "none": s,
        "w_low": replace(s, manipulability=(0.15, 0.09), held=True),
        "w_band": replace(s, manipulability=(0.15, 0.102), held=True),  # in the hysteresis band
        "lever_up": replace(s, lever_up=True),
        "lever_up_no_ghost": replace(s, lever_up=True, ghost=False),
        "lever_down": replace(s, lever_up=False),
        "lever_down_w_low": replace(s, lever_up=False, manipulability=(0.15, 0.09), held=True),
        "select": replace(s, select=True),
        "accepted": replace(s, rehearsal=RehearsalOutcome.ACCEPTED),
        "refused": replace(s, rehearsal=RehearsalOutcome.REFUSED),
        "done_lever_down": replace(s, execution_done=True, lever_up=False),
        "done": replace(s, execution_done=True),  # lever stays where the phase has it
        "safe": replace(s, safe_hold=True),
        "safe_lever_down": replace(s, safe_hold=True, lever_up=False),
        # HOLD's first STOP_TIME: the arms still decelerating on the stop's ramp
        "stopping_lever_up": replace(s, lever_up=True, stopping=True),
        "stopping_safe": replace(s, safe_hold=True, stopping=True),
    }[event]


EVENTS = ("none", "w_low", "w_band", "lever_up", "lever_up_no_ghost", "lever_down",
          "lever_down_w_low", "select", "accepted", "refused", "done_lever_down", "done",
          "safe", "safe_lever_down", "stopping_lever_up", "stopping_safe")

# (phase, event) -> expected next phase. Written from docs/theory.md section 8, not from the code.
TABLE = {
    C: dict(none=C, w_low=H, w_band=C, lever_up=P, lever_up_no_ghost=R, lever_down=C,
            lever_down_w_low=H, select=C, accepted=C, refused=C, done_lever_down=C,
            done=C, safe=S, safe_lever_down=S, stopping_lever_up=P, stopping_safe=S),
    H: dict(none=C, w_low=H, w_band=H, lever_up=P, lever_up_no_ghost=R, lever_down=C,
            lever_down_w_low=H, select=C, accepted=C, refused=C, done_lever_down=C,
            done=C, safe=S, safe_lever_down=S, stopping_lever_up=H, stopping_safe=S),
    R: dict(none=R, w_low=R, w_band=R, lever_up=R, lever_up_no_ghost=R, lever_down=C,
            lever_down_w_low=H, select=R, accepted=R, refused=R, done_lever_down=C,
            done=R, safe=S, safe_lever_down=S, stopping_lever_up=R, stopping_safe=S),
    P: dict(none=P, w_low=P, w_band=P, lever_up=P, lever_up_no_ghost=P, lever_down=C,
            lever_down_w_low=H, select=RH, accepted=P, refused=P, done_lever_down=C,
            done=P, safe=S, safe_lever_down=S, stopping_lever_up=P, stopping_safe=S),
    RH: dict(none=RH, w_low=RH, w_band=RH, lever_up=RH, lever_up_no_ghost=RH, lever_down=RH,
             lever_down_w_low=RH, select=RH, accepted=E, refused=P, done_lever_down=RH,
             done=RH, safe=S, safe_lever_down=S, stopping_lever_up=RH, stopping_safe=S),
    E: dict(none=E, w_low=E, w_band=E, lever_up=E, lever_up_no_ghost=E, lever_down=E,
            lever_down_w_low=E, select=E, accepted=E, refused=E, done_lever_down=C,
            done=E, safe=S, safe_lever_down=S, stopping_lever_up=E, stopping_safe=S),
    # SAFE_HOLD stays while the slave holds; once it has resumed, HOLD, whatever else happens.
    # HOLD is left only after the stop's ramp (stopping), SAFE_HOLD entered at once.
    S: dict(none=H, w_low=H, w_band=H, lever_up=H, lever_up_no_ghost=H, lever_down=H,
            lever_down_w_low=H, select=H, accepted=H, refused=H, done_lever_down=H, done=H,
            safe=S, safe_lever_down=S, stopping_lever_up=H, stopping_safe=S),
}


@pytest.mark.parametrize("phase", list(Phase))
@pytest.mark.parametrize("event", EVENTS)
def test_transition_table(phase: Phase, event: str) -> None:
    nxt, reason = next_phase(phase, _signals(phase, event))
    assert nxt is TABLE[phase][event], f"{phase.name} + {event}: got {nxt.name} ({reason})"
    # Every change of phase is explained; staying needs no reason.
    assert bool(reason) == (nxt is not phase)


def test_hold_reason_names_the_arm_and_threshold() -> None:
    _, reason = next_phase(C, Signals(manipulability=(0.15, 0.0987)))
    assert "arm 2" in reason and "0.0987" in reason and "0.1" in reason


def test_hysteresis_latch() -> None:
    held = False
    trace = []
    for w in (0.12, 0.101, 0.0999, 0.1001, 0.103, 0.1049, 0.1051, 0.102):
        held = update_held(held, (0.2, w), threshold=0.1, hysteresis=0.005)
        trace.append(held)
    assert trace == [False, False, True, True, True, True, False, False]


def test_phase_data() -> None:
    """S1/S2 per docs/theory.md section 8: the master drives the object (S1 = I, S2 = 0) in
    COOPERATIVE, HOLD and SAFE_HOLD, the redundant axes (S1 = 0, S2 = I) in the other four."""
    for ph in (C, H, Phase.SAFE_HOLD):
        assert PHASES[ph].S1 == (1.0,) * 6 and not PHASES[ph].S2 and not PHASES[ph].redundancy
    for ph in (R, P, RH, E):
        assert PHASES[ph].S1 == (0.0,) * 6 and PHASES[ph].S2 and PHASES[ph].redundancy
    assert set(PHASES) == set(Phase)
