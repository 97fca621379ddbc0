"""A master device that replays a timeline (the task file's operator script)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from ..._validate import finite_time
from ...errors import InvalidInput
from ..master import MasterInput

__all__ = ["Segment", "TimelineError", "ScriptedMaster", "SEGMENT_KEYS"]

_TIME_TOL = 1e-9  # [s] an event at t fires on a read at t - tol or later (tick arithmetic)

SEGMENT_KEYS = ("t", "until", "duration", "object_twist", "force_z", "lever", "select", "resume",
                "suggest", "quit",
                "label")


class TimelineError(InvalidInput):
    """A timeline segment is malformed.

    Attributes:
        index: the segment's position in the timeline (0-based).
        key: the offending key (``None`` when the segment as a whole is wrong).
    """

    def __init__(self, index: int, key: str | None, message: str):
        where = f"timeline segment {index}" + (f", key {key!r}" if key is not None else "")
        super().__init__(f"{where}: {message}")
        self.index = index
        self.key = key
        self.detail = message


@dataclass(frozen=True)
class Segment:
    """One validated timeline segment (see :class:`ScriptedMaster` for the meaning of each field).

    ``end`` is the resolved end time [s] (``until``, or ``t + duration``, or ``inf``).
    """

    t: float
    end: float = math.inf
    object_twist: tuple[float, ...] | None = None
    force_z: tuple[float, float] | None = None
    lever: str | None = None
    select: bool = False
    resume: bool = False
    suggest: bool = False
    quit: bool = False
    label: str | None = None


def _number(index: int, key: str, value: object) -> float:
    if isinstance(value, bool):
        raise TimelineError(index, key, f"must be a number, got {value!r}")
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError) as err:
        raise TimelineError(index, key, f"must be a number, got {value!r}") from err
    if not math.isfinite(x):
        raise TimelineError(index, key, f"must be finite, got {value!r}")
    return x


def _vector(index: int, key: str, value: object, n: int, unit: str) -> tuple[float, ...]:
    if isinstance(value, str | bytes) or not isinstance(value, Sequence | np.ndarray):
        raise TimelineError(index, key, f"must be a list of {n} numbers [{unit}], got {value!r}")
    items = list(value)
    if len(items) != n:
        raise TimelineError(index, key, f"must have {n} entries [{unit}], got {len(items)}")
    return tuple(_number(index, f"{key}[{k}]", v) for k, v in enumerate(items))


def _flag(index: int, key: str, value: object) -> bool:
    if not isinstance(value, bool | np.bool_):
        raise TimelineError(index, key, f"must be true or false, got {value!r}")
    return bool(value)


def _as_mapping(index: int, seg: object) -> dict[str, Any]:
    if isinstance(seg, Segment):
        raw: dict[str, Any] = {"t": seg.t}
        if math.isfinite(seg.end):
            raw["until"] = seg.end
        for key in ("object_twist", "force_z", "lever", "label"):
            if getattr(seg, key) is not None:
                raw[key] = getattr(seg, key)
        for key in ("select", "quit"):
            if getattr(seg, key):
                raw[key] = True
        return raw
    if isinstance(seg, Mapping):
        return dict(seg)
    if hasattr(seg, "__dataclass_fields__"):
        return {f.name: getattr(seg, f.name) for f in fields(seg)  # type: ignore[arg-type]
                if getattr(seg, f.name) is not None}
    raise TimelineError(index, None, f"must be a table (dict) or a dataclass, got {type(seg).__name__}")


def parse_segment(index: int, seg: object) -> Segment:
    """Validate one raw segment (dict or dataclass) into a :class:`Segment`; raise :class:`TimelineError`."""
    raw = _as_mapping(index, seg)
    for key in raw:
        if key not in SEGMENT_KEYS:
            raise TimelineError(index, key, f"unknown key; accepted keys: {', '.join(SEGMENT_KEYS)}")
    if "t" not in raw:
        raise TimelineError(index, "t", "missing: every segment needs a start time t [s]")
    t = _number(index, "t", raw["t"])
    if t < 0.0:
        raise TimelineError(index, "t", f"must be >= 0 [s], got {t}")
    if "until" in raw and "duration" in raw:
        raise TimelineError(index, "duration", "give either 'until' or 'duration', not both")
    end = math.inf
    if "until" in raw:
        end = _number(index, "until", raw["until"])
        if end <= t:
            raise TimelineError(index, "until", f"must be after t={t} [s], got {end}")
    elif "duration" in raw:
        d = _number(index, "duration", raw["duration"])
        if d <= 0.0:
            raise TimelineError(index, "duration", f"must be > 0 [s], got {d}")
        end = t + d
    twist = _vector(index, "object_twist", raw["object_twist"], 6, "m/s, rad/s") \
        if "object_twist" in raw else None
    force = _vector(index, "force_z", raw["force_z"], 2, "N") if "force_z" in raw else None
    lever = None
    if "lever" in raw:
        lever = raw["lever"]
        if lever not in ("up", "down"):
            raise TimelineError(index, "lever", f"must be 'up' or 'down', got {lever!r}")
    select = _flag(index, "select", raw["select"]) if "select" in raw else False
    resume = _flag(index, "resume", raw["resume"]) if "resume" in raw else False
    suggest = _flag(index, "suggest", raw["suggest"]) if "suggest" in raw else False
    quit_ = _flag(index, "quit", raw["quit"]) if "quit" in raw else False
    label = raw.get("label")
    if label is not None and not isinstance(label, str):
        raise TimelineError(index, "label", f"must be a string, got {label!r}")
    has_window = "until" in raw or "duration" in raw
    if has_window and twist is None and force is None:
        raise TimelineError(index, "until" if "until" in raw else "duration",
                            "an end time applies only to object_twist or force_z; this segment has neither")
    return Segment(t=t, end=end, object_twist=twist, force_z=force,  # type: ignore[arg-type]
                   lever=lever, select=select, resume=resume, suggest=suggest, quit=quit_,
                   label=label)


class ScriptedMaster:
    """Replays an operator timeline: a list of segments, each a dict (or dataclass) with these keys.

    - ``t`` [s] (required): start time, >= 0; segments are in non-decreasing order of ``t``.
    - ``until`` [s] or ``duration`` [s] (optional, not both): end of the segment's motion
      (``object_twist``/``force_z``). Without either, the motion lasts until a later segment sets
      the same key.
    - ``object_twist``: 6 numbers, the object twist ``[vx, vy, vz, wx, wy, wz]`` [m/s, rad/s], world axes.
    - ``force_z``: ``[f1, f2]``, the z-force on Master Arm 1 and 2 [N] (eq. 6 turns it into S3 rates).
    - ``lever``: ``"up"`` or ``"down"``, latched from ``t`` until a later segment changes it (starts down).
    - ``select``: ``true``: a one-tick press, reported by the first ``read`` at or after ``t``.
    - ``resume``: ``true``: a one-tick press of the resume button (ends a link SAFE_HOLD).
    - ``suggest``: ``true``: a one-tick press of the suggest button (PREVIEW: the ghost goes to
      the self-motion map's suggestion).
    - ``quit``: ``true``: the operator ends the session; ``quit`` stays set from ``t`` on.
    - ``label``: a free-text note for logs.

    ``object_twist`` and ``force_z`` are resolved per key: at time ``t`` the value comes from the
    latest-starting segment that sets that key and whose window ``[t, end)`` contains ``t``; zero if
    none. So a short ``force_z`` segment can run on top of a long ``object_twist`` one. Example
    (TOML)::

        [[timeline]]
        t = 0.0
        until = 4.0
        object_twist = [0.02, 0.0, 0.0, 0.0, 0.0, 0.0]
        [[timeline]]
        t = 5.0
        lever = "up"
        [[timeline]]
        t = 5.5
        duration = 2.0
        force_z = [0.0, 8.0]
        [[timeline]]
        t = 8.0
        select = true

    Args:
        timeline: the segments; validated here, a malformed one raises :class:`TimelineError`
            (an :class:`~qpctrl.errors.InvalidInput`) carrying ``index`` and ``key``.

    ``read(t)`` must be called with non-decreasing ``t``.
    """

    def __init__(self, timeline: Sequence[object]):
        if isinstance(timeline, str | bytes | Mapping) or not isinstance(timeline, Sequence):
            raise InvalidInput(f"timeline must be a list of segments, got {type(timeline).__name__}")
        segments: list[Segment] = []
        for i, raw in enumerate(timeline):
            seg = parse_segment(i, raw)
            if segments and seg.t < segments[-1].t:
                raise TimelineError(i, "t", f"segments must be in time order: t={seg.t} is before the "
                                            f"previous segment's t={segments[-1].t}")
            segments.append(seg)
        self.segments: tuple[Segment, ...] = tuple(segments)
        self._selects = [s.t for s in self.segments if s.select]
        self._next_select = 0
        self._resumes = [s.t for s in self.segments if s.resume]
        self._next_resume = 0
        self._suggests = [s.t for s in self.segments if s.suggest]
        self._next_suggest = 0
        self._last_t = -math.inf

    @property
    def end_time(self) -> float:
        """The last time anything in the timeline starts or ends [s] (finite ends only; 0 if empty)."""
        times = [s.t for s in self.segments] + [s.end for s in self.segments if math.isfinite(s.end)]
        return max(times, default=0.0)

    def _active(self, t: float, key: str) -> tuple[float, ...] | None:
        value = None
        for seg in self.segments:
            if seg.t > t + _TIME_TOL:
                break
            v = getattr(seg, key)
            if v is not None and t < seg.end - _TIME_TOL:
                value = v
        return value

    def read(self, t: float) -> MasterInput:
        """The scripted input at time ``t`` [s]."""
        t = finite_time(t, "read time t")
        if t < self._last_t:
            raise InvalidInput(f"read time went backwards: t={t} after t={self._last_t}")
        self._last_t = t
        twist = self._active(t, "object_twist")
        force = self._active(t, "force_z")
        forces = np.zeros((2, 6))
        if force is not None:
            forces[:, 2] = force
        lever_up = False
        quit_ = False
        for seg in self.segments:
            if seg.t > t + _TIME_TOL:
                break
            if seg.lever is not None:
                lever_up = seg.lever == "up"
            quit_ = quit_ or seg.quit
        select = False
        while self._next_select < len(self._selects) and self._selects[self._next_select] <= t + _TIME_TOL:
            select = True
            self._next_select += 1
        resume = False
        while self._next_resume < len(self._resumes) and self._resumes[self._next_resume] <= t + _TIME_TOL:
            resume = True
            self._next_resume += 1
        suggest = False
        while self._next_suggest < len(self._suggests) and \
                self._suggests[self._next_suggest] <= t + _TIME_TOL:
            suggest = True
            self._next_suggest += 1
        return MasterInput(object_twist=np.zeros(6) if twist is None else np.array(twist), forces=forces,
                           lever_up=lever_up, select=select, quit=quit_, resume=resume,
                           suggest=suggest)

    def close(self) -> None:
        """Nothing to release."""

    def __enter__(self) -> ScriptedMaster:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
