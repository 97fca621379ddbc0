"""What the master decided at a stop, as records: a redundant-joint choice and a suggestion.

``redundant_joint = "auto"`` makes one :class:`JointChoice` at each stop (which joint of the
stopped arm, and why); each "suggest" press in PREVIEW makes one :class:`Suggestion` (where the
ghost goes along the self-motion, or why it cannot). The summary writes them with
:meth:`as_dict`, which leaves out the fields a record does not have.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

__all__ = ["JointChoice", "Suggestion"]


def _as_dict(record: Any) -> dict[str, Any]:
    return {f.name: getattr(record, f.name) for f in dataclasses.fields(record)
            if getattr(record, f.name) is not None}


@dataclass(frozen=True)
class JointChoice:
    """One stop's choice of the stopped arm's redundant joint.

    Attributes:
        t: master time [s]; arm: the stopped arm (1 or 2); w: its manipulability [m, rad];
        w_goal: the w the self-motion should reach [m, rad].
        joint: the chosen joint (the robot's short name); reason: why, in words.
        joints: both arms' redundant joints from now on (full names).
        best_w, reaches_goal, travel: per candidate joint, the best w its self-motion reaches,
            whether it reaches ``w_goal``, and the travel to it [rad] (None: no map).
        no_escape: what ends the chosen joint's self-motion each way, where none reaches the goal.
    """

    t: float
    arm: int
    w: float
    w_goal: float
    joint: str
    reason: str
    joints: list[str]
    best_w: dict[str, float] | None = None
    reaches_goal: dict[str, bool] | None = None
    travel: dict[str, float] | None = None
    no_escape: list[str] | None = None

    def as_dict(self) -> dict[str, Any]:
        return _as_dict(self)


@dataclass(frozen=True)
class Suggestion:
    """One "suggest" press: the ghost's target along the stopped arm's self-motion, or why none.

    Attributes:
        t: master time [s]; arm: the arm (0 or 1, the lowest w at the ghost); joint: its
            redundant joint; w: its manipulability [m, rad]; w_goal: the target w [m, rad].
        found: a reachable configuration reaches ``w_goal``; message: the answer, in words.
        w_target, angle: the target's w [m, rad] and redundant-joint angle [rad] (when found).
        best_w, ends: the best w the self-motion reaches and what ends it each way (when not).
    """

    t: float
    arm: int
    joint: str
    w: float
    w_goal: float
    found: bool
    message: str
    w_target: float | None = None
    angle: float | None = None
    best_w: float | None = None
    ends: list[str] | None = None

    def as_dict(self) -> dict[str, Any]:
        return _as_dict(self)
