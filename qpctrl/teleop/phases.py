"""The teleoperation state machine (docs/theory.md section 8) as data and one pure transition function.

Each :class:`Phase` maps to a :class:`PhaseSpec` (the paper's S1 and S2, which say where the
master input goes and which controller mode runs; what each phase moves is the master station's
step, docs/theory.md section 8); :func:`next_phase` takes the phase and this tick's
:class:`Signals` and returns the next phase with the reason, so every transition can be logged.

    COOPERATIVE --w < threshold--> HOLD --lever up--> PREVIEW --select--> REHEARSAL
         ^                          |                  ^   |                 | accepted
         |                          +--(no ghost)--> REDUNDANCY              v refused -> PREVIEW
         +------------------ lever down (w >= threshold + hysteresis) --- EXECUTION (done)

    any phase --slave in SAFE_HOLD or silent--> SAFE_HOLD --slave resumed--> HOLD

Hysteresis: an arm whose w fell below ``threshold`` must climb to ``threshold + hysteresis``
before cooperation may resume, so noise around the threshold cannot chatter the phase. HOLD is
left only once the stop's ramp has brought the arms to rest (``Signals.stopping``); SAFE_HOLD
is entered at once from any phase.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

__all__ = ["Phase", "PhaseSpec", "PHASES", "Signals", "RehearsalOutcome", "next_phase", "update_held",
           "DEFAULT_THRESHOLD", "DEFAULT_HYSTERESIS"]

DEFAULT_THRESHOLD = 0.1  # manipulability [m, rad]: the paper's value
DEFAULT_HYSTERESIS = 0.005


class Phase(enum.Enum):
    COOPERATIVE = "cooperative"
    HOLD = "hold"
    REDUNDANCY = "redundancy"
    PREVIEW = "preview"
    REHEARSAL = "rehearsal"
    EXECUTION = "execution"
    SAFE_HOLD = "safe_hold"


class RehearsalOutcome(enum.Enum):
    RUNNING = "running"
    ACCEPTED = "accepted"
    REFUSED = "refused"


@dataclass(frozen=True)
class PhaseSpec:
    """What a phase means, as data.

    Attributes:
        S1: diagonal of the paper's 6 x 6 master selection (1 = the master drives the object).
        S2: the paper's null-space switch (True = I_14, the redundant-axis rates are on).
        redundancy: the controller runs in redundancy mode (S1 = 0, S2 = I).
    """

    S1: tuple[float, ...]
    S2: bool

    @property
    def redundancy(self) -> bool:
        return self.S2

    def S1_matrix(self) -> np.ndarray:
        return np.diag(self.S1)


_I6 = (1.0,) * 6
_O6 = (0.0,) * 6

PHASES: dict[Phase, PhaseSpec] = {
    Phase.COOPERATIVE: PhaseSpec(_I6, False),
    Phase.HOLD: PhaseSpec(_I6, False),
    Phase.REDUNDANCY: PhaseSpec(_O6, True),
    Phase.PREVIEW: PhaseSpec(_O6, True),
    Phase.REHEARSAL: PhaseSpec(_O6, True),
    Phase.EXECUTION: PhaseSpec(_O6, True),
    Phase.SAFE_HOLD: PhaseSpec(_I6, False),
}


@dataclass(frozen=True)
class Signals:
    """Everything the state machine looks at in one tick.

    Attributes:
        manipulability: (w1, w2) of the arms that matter in this phase (the virtual arms).
        lever_up: the jog-dial lever position.
        select: the operator pressed select this tick (accept the ghost's configuration).
        ghost: preview on a ghost is enabled (otherwise lever up goes straight to REDUNDANCY).
        rehearsal: outcome of the rehearsal (RUNNING until the virtual arm has run the path).
        execution_done: the slave has reached the rehearsed configuration.
        held: an arm is below the threshold and has not yet climbed above the hysteresis band
            (kept by the caller from the previous ticks; see :func:`update_held`).
        safe_hold: the slave reports SAFE_HOLD, or has not reported for the link timeout.
        stopping: the arms are still coming to rest on the stop's ramp (HOLD's first
            ``STOP_TIME``): a lever lifted then takes effect when the ramp has ended, so the stop
            stays smooth.
    """

    manipulability: tuple[float, float] = (1.0, 1.0)
    lever_up: bool = False
    select: bool = False
    ghost: bool = True
    rehearsal: RehearsalOutcome = RehearsalOutcome.RUNNING
    execution_done: bool = False
    held: bool = False
    safe_hold: bool = False
    stopping: bool = False


def update_held(held: bool, manipulability: tuple[float, float],
                threshold: float = DEFAULT_THRESHOLD,
                hysteresis: float = DEFAULT_HYSTERESIS) -> bool:
    """The hysteresis latch: set below ``threshold``, cleared at ``threshold + hysteresis``."""
    w = min(manipulability)
    if w < threshold:
        return True
    if w >= threshold + hysteresis:
        return False
    return held


def _fmt_w(signals: Signals) -> str:
    w1, w2 = signals.manipulability
    return f"w1 = {w1:.4f}, w2 = {w2:.4f}"


def _leave_redundancy(signals: Signals, threshold: float, hysteresis: float) -> tuple[Phase, str]:
    if signals.held or min(signals.manipulability) < threshold + hysteresis:
        return Phase.HOLD, (f"lever down but an arm is still near a singularity ({_fmt_w(signals)} "
                            f"< {threshold + hysteresis:g})")
    return Phase.COOPERATIVE, f"lever down: cooperation resumes ({_fmt_w(signals)})"


def next_phase(phase: Phase, signals: Signals, threshold: float = DEFAULT_THRESHOLD,
               hysteresis: float = DEFAULT_HYSTERESIS) -> tuple[Phase, str]:
    """The next phase and the reason for it ("" when the phase does not change). Pure."""
    if phase is Phase.SAFE_HOLD:
        if signals.safe_hold:
            return phase, ""
        return Phase.HOLD, "the slave resumed: the twin restarts at the slave's configuration"
    if signals.safe_hold:
        return Phase.SAFE_HOLD, "the slave is in SAFE_HOLD"
    w_min = min(signals.manipulability)
    lever_target = Phase.PREVIEW if signals.ghost else Phase.REDUNDANCY
    if phase is Phase.COOPERATIVE:
        if w_min < threshold:
            arm = 1 + int(np.argmin(signals.manipulability))
            return Phase.HOLD, (f"arm {arm} near a singularity: {_fmt_w(signals)} < {threshold:g}; "
                                "both arms stop")
        if signals.lever_up:
            return lever_target, "lever up: redundancy control"
        return phase, ""
    if phase is Phase.HOLD:
        if signals.stopping:
            return phase, ""  # the arms are still decelerating: nothing changes until they rest
        if signals.lever_up:
            return lever_target, ("lever up: preview the self-motion on the ghost" if signals.ghost
                                  else "lever up: redundancy control (no ghost)")
        if not signals.held and w_min >= threshold + hysteresis:
            return Phase.COOPERATIVE, f"manipulability recovered ({_fmt_w(signals)})"
        return phase, ""
    if phase is Phase.REDUNDANCY:
        if not signals.lever_up:
            return _leave_redundancy(signals, threshold, hysteresis)
        return phase, ""
    if phase is Phase.PREVIEW:
        if not signals.lever_up:
            nxt, why = _leave_redundancy(signals, threshold, hysteresis)
            return nxt, why + "; ghost discarded"
        if signals.select:
            return Phase.REHEARSAL, "ghost configuration selected: rehearse on the virtual arm"
        return phase, ""
    if phase is Phase.REHEARSAL:
        if signals.rehearsal is RehearsalOutcome.ACCEPTED:
            return Phase.EXECUTION, "rehearsal accepted: the slave follows the rehearsed path"
        if signals.rehearsal is RehearsalOutcome.REFUSED:
            return Phase.PREVIEW, "rehearsal refused: back to the ghost"
        return phase, ""
    if phase is Phase.EXECUTION:
        if signals.execution_done and not signals.lever_up:
            return _leave_redundancy(signals, threshold, hysteresis)
        return phase, ""
    raise AssertionError(f"unhandled phase {phase}")  # pragma: no cover - enum is closed
