"""Model-based teleoperation: phases, master devices, the master-slave link, the rehearsal check.

The master station drives a kinematic twin (the virtual environment) at once and a ghost during
PREVIEW; the slave receives the same commands through a delayed link (docs/theory.md section 8).
"""

from __future__ import annotations

from ..safety import SafetyLimits, SafetyReport, check_path
from .master import MasterDevice, MasterInput, redundant_rates_from_forces
from .phases import PHASES, Phase, PhaseSpec, RehearsalOutcome, Signals, next_phase, update_held

__all__ = [
    "PHASES",
    "MasterDevice",
    "MasterInput",
    "Phase",
    "PhaseSpec",
    "RehearsalOutcome",
    "SafetyLimits",
    "SafetyReport",
    "Signals",
    "check_path",
    "next_phase",
    "redundant_rates_from_forces",
    "update_held",
]
