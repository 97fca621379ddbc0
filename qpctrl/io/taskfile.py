"""Task files: a teleoperation scenario in TOML (format documented in tasks/README.md).

:func:`read_task` is the one reader of every kind of task file (a Sec. V ``[[timeline]]`` file
and a teleoperation ``[teleop]`` file): it validates the file against :data:`SCHEMA`, the one
description of every table's keys (type, unit, default, the kinds of file that accept it), and
returns a :class:`TaskFile`. The kinds of task are views of it: :meth:`TaskFile.experiment` (a
:class:`Task`, also :func:`load_task`) and :func:`qpctrl.teleop.scenario.stations_task`. Every
mistake raises :class:`qpctrl.TaskFileError` naming the file, the key (dotted, e.g.
``timeline[2].duration``) and the line, what it got and what is accepted.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .._paths import tasks_dir
from ..description import DUAL_SCENE, JOINTS
from ..errors import TaskFileError

__all__ = ["Task", "TaskFile", "Segment", "ControlSettings", "GraspSettings", "Thresholds", "read_task",
           "load_task", "RobotDefaults", "robot_defaults", "read_redundant_joint", "find_task", "Key",
           "SCHEMA", "SEGMENT_SCHEMA", "DEFAULTS", "TIMELINE", "TELEOP", "PHASES", "PROFILES",
           "RELATIVE_MODES"]

PHASES = ("hold", "redundancy", "cooperative")
PROFILES = ("constant", "sine", "trapezoid")
RELATIVE_MODES = ("force", "position")
KNOWN_SOLVERS = ("daqp", "proxqp", "osqp", "quadprog", "clarabel", "piqp")

#: ``[thresholds] force_band`` when a file gives none: this fraction of the internal-force
#: setpoint along x_a (the PA10's 5 N of 50 N) [1].
FORCE_BAND_FRACTION = 0.1


def default_force_band(internal_force: tuple[float, ...]) -> float:
    """The default force band [N]: :data:`FORCE_BAND_FRACTION` of the setpoint's x_a component,
    or ``DEFAULTS["thresholds.force_band"]`` (5 N) for a zero setpoint."""
    sp = abs(float(internal_force[0]))
    return FORCE_BAND_FRACTION * sp if sp > 0.0 else float(DEFAULTS["thresholds.force_band"])


@dataclass(frozen=True)
class ControlSettings:
    """The ``[control]`` table: controller and simulator rates, gains and per-axis modes."""

    solver: str = "daqp"
    dt: float = 0.01                    # control tick [s]
    physics_dt: float = 0.001           # simulator step [s]
    redundant_joint: str | int = "S3"  # one joint of both arms: a common name or an index
    relative_mode: tuple[str, ...] = ("force",) * 6   # per Sigma_a axis: "force" | "position"
    force_gain: float = 0.001           # K_f [(m/s)/N]
    moment_gain: float = 0.015          # [(rad/s)/(N m)]
    pose_gain: float = 5.0              # K_p [1/s]
    internal_force: tuple[float, ...] = (50.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # h_r,d in Sigma_a


@dataclass(frozen=True)
class GraspSettings:
    """The ``[grasp]`` table: squeeze from contact to the setpoint, then release the fixture."""

    squeeze_time: float = 1.5           # smooth ramp 0 -> setpoint [s]
    settle_time: float = 1.0            # hold at the setpoint before the fixture lets go [s]
    after_release: float = 1.0          # hold after the release, before the timeline starts [s]


@dataclass(frozen=True)
class Thresholds:
    """The ``[thresholds]`` table: the switch to HOLD and the pass bands of the summary."""

    manipulability: float = 0.1         # [m, rad]
    force_band: float = 5.0             # |h_r,x - h_r,d,x| allowed during the timeline [N]
    drift_position: float = 1e-3        # flange drift allowed [m]
    drift_orientation: float = 1e-3     # [rad]
    other_force: float = 1.0            # |h_r - h_r,d| along y_a, z_a allowed [N]
    moment: float = 0.5                 # |h_r - h_r,d| about x_a, y_a, z_a allowed [N m]


@dataclass(frozen=True)
class Segment:
    """One ``[[timeline]]`` entry: the operator's input for ``duration`` seconds.

    Attributes:
        phase: "hold" | "redundancy" | "cooperative".
        duration: [s].
        redundant_rate: (2,) peak redundant-axis rate of arm 1, arm 2 [rad/s] (redundancy).
        object_twist: (6,) peak object twist, world axes [m/s, rad/s] (cooperative).
        profile: "constant", "sine" (half sine: smooth start and stop) or "trapezoid".
        internal_force: (6,) new h_r,d from this segment on, or None to keep it.
        force_ramp: time to move to the new setpoint, smoothly [s].
        relative_mode: (6,) new per-axis modes from this segment on, or None.
        line: where the entry starts in the file.
    """

    phase: str
    duration: float
    redundant_rate: tuple[float, float] = (0.0, 0.0)
    object_twist: tuple[float, ...] = (0.0,) * 6
    profile: str = "constant"
    internal_force: tuple[float, ...] | None = None
    force_ramp: float = 0.0
    relative_mode: tuple[str, ...] | None = None
    line: int = 0

    def shape(self, tau: float) -> float:
        """The profile's value at time ``tau`` [s] into the segment, in [0, 1]."""
        if tau < 0.0 or tau > self.duration:
            return 0.0
        if self.profile == "sine":
            return math.sin(math.pi * tau / self.duration)
        if self.profile == "trapezoid":
            ramp = min(0.2 * self.duration, 0.5)
            return min(1.0, tau / ramp, (self.duration - tau) / ramp)
        return 1.0

    def travel(self) -> np.ndarray:
        """Redundant-axis travel of each arm over the segment [rad] (profile integral)."""
        n = 2001
        tau = np.linspace(0.0, self.duration, n)
        area = np.trapezoid([self.shape(t) for t in tau], tau)
        return np.array(self.redundant_rate) * area


@dataclass(frozen=True)
class Task:
    """A validated task file."""

    path: Path
    name: str
    description: str
    model: str
    initial_q: np.ndarray
    object_mass: float
    control: ControlSettings
    grasp: GraspSettings
    thresholds: Thresholds
    delay: float
    timeline: tuple[Segment, ...]
    raw: dict[str, Any] = field(repr=False, default_factory=dict)
    faults: tuple[Any, ...] = ()

    @property
    def grasp_duration(self) -> float:
        g = self.grasp
        return g.squeeze_time + g.settle_time + g.after_release

    @property
    def duration(self) -> float:
        """Total run time: grasp, timeline, and the link delay [s]."""
        return self.grasp_duration + sum(s.duration for s in self.timeline) + self.delay


# ------------------------------------------------------------------------------------------------
# the schema: every key of every table, once, with its type, unit, default and the kinds of file
# that accept it; the reader validates against it and its error says what was accepted

#: The two kinds of task file: a Sec. V experiment (``[[timeline]]``) and a teleoperation
#: session (``[teleop]`` and ``[[master]]``).
TIMELINE, TELEOP = "timeline", "teleop"
BOTH = frozenset((TIMELINE, TELEOP))


@dataclass(frozen=True)
class Key:
    """One key of a task-file table.

    Attributes:
        name: the key within its table.
        type: "number" | "string" | "bool" | "vector" (``n`` numbers) | "force" (6 numbers, or
            one: the x_a component) | "modes" (one of RELATIVE_MODES or 6 of them) | "joint"
            (the redundant joint, :func:`read_redundant_joint`) | "q" (``"nominal"`` or one angle
            per joint of both arms).
        unit: its unit, as the docs and the errors write it ("" for none).
        default: the value when the file leaves it out; ``REQUIRED`` if it must be given. For
            ``robot_default`` keys this is the PA10 pair's and another robot's spec gives its own.
        check: "positive" (> 0), "nonneg" (>= 0), "probability" (in [0, 1)) or "".
        choices: the accepted strings of a "string" key.
        n: the length of a "vector" key.
        kinds: which kinds of file accept it.
        noun: how an unknown value is named ("solver": "unknown solver 'gurobi'").
        robot_default: the default comes from ``[robot] model`` (:class:`RobotDefaults`).
    """

    name: str
    type: str
    unit: str = ""
    default: Any = None
    check: str = ""
    choices: tuple[str, ...] = ()
    n: int = 0
    kinds: frozenset[str] = BOTH
    noun: str = "value"
    robot_default: bool = False

    def accepted(self) -> str:
        """What the key accepts, in words (the errors' "accepted: ...")."""
        unit = f" [{self.unit}]" if self.unit else ""
        bound = {"positive": " > 0", "nonneg": " >= 0", "probability": " in [0, 1)"}.get(self.check, "")
        what = {"number": f"a number{bound}{unit}",
                "string": ", ".join(self.choices) if self.choices else "a string",
                "bool": "true or false",
                "vector": f"a list of {self.n} finite numbers{unit}",
                "force": f"a list of 6 finite numbers{unit} (or one number: the x_a component)",
                "modes": f"{' or '.join(RELATIVE_MODES)}, or a list of 6 of them",
                "joint": "a joint name, an index or a list of two",
                "q": f"\"nominal\" or one angle per joint of both arms{unit}"}[self.type]
        if self.default is REQUIRED:
            return f"{what} (required)"
        if self.default is None:
            return what
        default = self.default if not isinstance(self.default, tuple) else list(self.default)
        robot = ", or the robot spec's" if self.robot_default else ""
        return f"{what} (default {default!r}{robot})"


class _Required:
    def __repr__(self) -> str:
        return "REQUIRED"


#: ``Key.default`` of a key the file must give.
REQUIRED: Any = _Required()

T, V = frozenset((TIMELINE,)), frozenset((TELEOP,))

#: Every table's keys (units: s, N, N m, m, rad, kg). The one description of the format: the
#: reader validates by it, its errors quote it, tasks/README.md describes it.
SCHEMA: dict[str, tuple[Key, ...]] = {
    "task": (Key("name", "string", default=REQUIRED),
             Key("description", "string", default="")),
    "robot": (Key("model", "string", default="dual_pa10"),
              Key("initial_q", "q", "rad", default="nominal", robot_default=True)),
    "object": (Key("mass", "number", "kg", 1.23, "positive", robot_default=True),),
    "control": (Key("solver", "string", default="daqp", choices=KNOWN_SOLVERS, noun="solver"),
                Key("dt", "number", "s", 0.01, "positive"),
                Key("physics_dt", "number", "s", 0.001, "positive"),
                Key("redundant_joint", "joint", default="S3", robot_default=True),
                Key("relative_mode", "modes", default=("force",) * 6),
                Key("force_gain", "number", "(m/s)/N", 0.001, "positive"),
                Key("moment_gain", "number", "(rad/s)/(N m)", 0.015, "positive"),
                # a Sec. V file may switch the pose feedback off; the stations keep some
                Key("pose_gain", "number", "1/s", 5.0, "nonneg", kinds=T),
                Key("pose_gain", "number", "1/s", 5.0, "positive", kinds=V),
                Key("internal_force", "force", "N, N m", (50.0, 0.0, 0.0, 0.0, 0.0, 0.0)),
                Key("collision", "bool", default=True, kinds=V)),
    "grasp": (Key("squeeze_time", "number", "s", 1.5, "positive"),
              Key("settle_time", "number", "s", 1.0, "nonneg"),
              Key("after_release", "number", "s", 1.0, "nonneg")),
    "link": (Key("delay", "number", "s", 0.5, "nonneg"),
             Key("jitter", "number", "s", 0.0, "nonneg", kinds=V),
             Key("timeout", "number", "s", 0.2, "positive", kinds=V),
             Key("loss", "number", "", 0.0, "probability", kinds=V)),
    "thresholds": (Key("manipulability", "number", "m, rad", 0.1, "positive", robot_default=True),
                   Key("hysteresis", "number", "m, rad", 0.005, "nonneg", kinds=V),
                   # default: FORCE_BAND_FRACTION of the setpoint (default_force_band)
                   Key("force_band", "number", "N", 5.0, "positive"),
                   Key("drift_position", "number", "m", 1e-3, "positive", kinds=T),
                   Key("drift_orientation", "number", "rad", 1e-3, "positive", kinds=T),
                   Key("other_force", "number", "N", 1.0, "positive", kinds=T),
                   Key("moment", "number", "N m", 0.5, "positive", kinds=T)),
    "teleop": (Key("duration", "number", "s", REQUIRED, "positive", kinds=V),
               Key("ghost", "bool", default=True, kinds=V),
               Key("K_a", "number", "(rad/s)/N", 0.01, "positive", kinds=V),
               Key("rehearsal_speed", "number", "", 1.0, "positive", kinds=V),
               Key("track_gain", "number", "1/s", 2.0, "positive", kinds=V),
               Key("divergence_tolerance", "number", "m", 0.01, "positive", kinds=V)),
}

#: One ``[[timeline]]`` entry's keys (a Sec. V file's operator; :class:`Segment`).
SEGMENT_SCHEMA: tuple[Key, ...] = (
    Key("phase", "string", default=REQUIRED, choices=PHASES),
    Key("duration", "number", "s", REQUIRED, "positive"),
    Key("redundant_rate", "vector", "rad/s", None, n=2),  # a "redundancy" entry only, required there
    Key("object_twist", "vector", "m/s, rad/s", (0.0,) * 6, n=6),  # a "cooperative" entry only
    Key("profile", "string", default="constant", choices=PROFILES),
    Key("internal_force", "force", "N, N m", None),  # None: keep the setpoint
    Key("force_ramp", "number", "s", 0.0, "nonneg"),
    Key("relative_mode", "modes", default=None),  # None: keep the modes
)

#: The tables (and arrays of tables) each kind of file accepts, and those it must have.
#: ``[[master]]`` entries are read by :class:`qpctrl.teleop.devices.ScriptedMaster` (its
#: ``SEGMENT_KEYS``), ``[[faults]]`` by :func:`qpctrl.teleop.faults.parse_fault`.
TABLES: dict[str, tuple[str, ...]] = {
    TIMELINE: ("task", "robot", "object", "control", "grasp", "link", "thresholds", "timeline", "faults"),
    TELEOP: ("task", "robot", "object", "control", "grasp", "link", "thresholds", "teleop", "master",
             "faults"),
}
REQUIRED_TABLES: dict[str, tuple[str, ...]] = {TIMELINE: ("task", "control"),
                                               TELEOP: ("task", "control", "teleop")}


def keys_of(table: str, kind: str) -> tuple[Key, ...]:
    """The keys ``table`` accepts in a file of ``kind``."""
    return tuple(k for k in SCHEMA.get(table, ()) if kind in k.kinds)


#: The one set of defaults of every task file (Sec. V ``[[timeline]]`` files and teleoperation
#: ``[teleop]`` files alike), by dotted key, read off :data:`SCHEMA` (the PA10 pair's where a
#: robot spec gives its own). Units: s, N, N m, m, rad, kg.
DEFAULTS: dict[str, Any] = {f"{t}.{k.name}": k.default for t, keys in SCHEMA.items() for k in keys
                            if k.default is not REQUIRED and k.type not in ("q", "modes")}


# ------------------------------------------------------------------------------------------------
# line lookup: tomllib gives no positions, so scan the text for table headers and keys

_HEADER = re.compile(r"^\s*(\[\[?)\s*([A-Za-z0-9_.\-\"' ]+?)\s*\]\]?\s*(#.*)?$")
_KEY = re.compile(r"^\s*([A-Za-z0-9_\-]+)\s*=")


class _Lines:
    def __init__(self, text: str) -> None:
        self.pos: dict[str, int] = {}
        table = ""
        counts: dict[str, int] = {}
        for no, line in enumerate(text.splitlines(), start=1):
            h = _HEADER.match(line)
            if h:
                name = h.group(2).replace('"', "").replace("'", "").strip()
                if h.group(1) == "[[":
                    counts[name] = counts.get(name, 0) + 1
                    table = f"{name}[{counts[name]}]"
                else:
                    table = name
                self.pos.setdefault(table, no)
                continue
            k = _KEY.match(line)
            if k:
                self.pos.setdefault(f"{table}.{k.group(1)}" if table else k.group(1), no)

    def line(self, key: str) -> int | None:
        while key:
            if key in self.pos:
                return self.pos[key]
            key = key.rpartition(".")[0]
        return None


class Reader:
    """Typed access to a parsed document by :data:`SCHEMA`, raising TaskFileError with file, key
    and line."""

    def __init__(self, path: Path, text: str, doc: dict[str, Any]) -> None:
        self.path, self.doc, self.lines = path, doc, _Lines(text)

    def fail(self, key: str, message: str) -> TaskFileError:
        line = self.lines.line(key)
        where = f"{self.path}:{line}" if line else str(self.path)
        return TaskFileError(f"{where}: key {key!r}: {message}")

    def table(self, name: str, required: bool = False) -> dict[str, Any]:
        value = self.doc.get(name)
        if value is None:
            if required:
                raise self.fail(name, f"missing table [{name}]")
            return {}
        if not isinstance(value, dict):
            raise self.fail(name, f"must be a table [{name}], got {type(value).__name__}")
        return value

    def check_keys(self, table: dict[str, Any], prefix: str, allowed: tuple[str, ...]) -> None:
        for k in table:
            if k not in allowed:
                raise self.fail(f"{prefix}.{k}" if prefix else k,
                                f"unknown key; accepted keys here: {', '.join(allowed)}")

    def value(self, key: Key, table: dict[str, Any], prefix: str) -> Any:
        """``table[key.name]`` validated by ``key`` (its default if absent; None for a key
        without a constant default: the caller supplies it)."""
        full = f"{prefix}.{key.name}" if prefix else key.name
        if key.name not in table:
            if key.default is REQUIRED:
                noun = {"number": "a number", "string": "a string"}.get(key.type, key.accepted())
                raise self.fail(full, f"missing required key ({noun}); accepted: {key.accepted()}")
            return key.default
        v = table[key.name]

        def bad(what: str) -> TaskFileError:
            return self.fail(full, f"{what}; accepted: {key.accepted()}")

        if key.type == "number":
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise bad(f"must be a number, got {type(v).__name__} {v!r}")
            x = float(v)
            if not math.isfinite(x):
                raise bad(f"must be finite, got {x!r}")
            if key.check == "positive" and x <= 0.0:
                raise bad(f"must be > 0, got {x!r}")
            if key.check in ("nonneg", "probability") and x < 0.0:
                raise bad(f"must be >= 0, got {x!r}")
            if key.check == "probability" and x >= 1.0:
                raise bad(f"must be a probability in [0, 1), got {x}")
            return x
        if key.type == "string":
            if not isinstance(v, str):
                raise bad(f"must be a string, got {type(v).__name__} {v!r}")
            if key.choices and v not in key.choices:
                raise self.fail(full, f"unknown {key.noun} {v!r}; accepted: {', '.join(key.choices)}")
            return v
        if key.type == "bool":
            if not isinstance(v, bool):
                raise bad(f"must be true or false, got {v!r}")
            return v
        if key.type in ("vector", "force"):
            n = key.n or 6
            if key.type == "force" and isinstance(v, int | float) and not isinstance(v, bool):
                v = [v, 0.0, 0.0, 0.0, 0.0, 0.0]  # the x_a component alone
            if (not isinstance(v, list) or len(v) != n
                    or any(isinstance(x, bool) or not isinstance(x, int | float) for x in v)):
                raise bad(f"must be a list of {n} numbers, got {v!r}")
            out = tuple(float(x) for x in v)
            if not all(math.isfinite(x) for x in out):
                raise bad(f"must be finite, got {v!r}")
            return out
        if key.type == "modes":
            if isinstance(v, str):
                v = [v] * 6
            if not isinstance(v, list) or len(v) != 6 or any(x not in RELATIVE_MODES for x in v):
                raise self.fail(full, f"got {v!r}; accepted: \"force\", \"position\" or a list of 6 of "
                                      "them (one per Sigma_a axis x, y, z, rx, ry, rz)")
            return tuple(v)
        raise AssertionError(f"{full}: the type {key.type!r} is read by its own function")

    def vector(self, table: dict[str, Any], prefix: str, key: str, n: int,
               default: tuple[float, ...] | None = None) -> tuple[float, ...]:
        """A list of ``n`` finite numbers (``default`` if absent; required without one)."""
        return self.value(Key(key, "vector", n=n, default=REQUIRED if default is None else default),
                          table, prefix)


@dataclass(frozen=True)
class RobotDefaults:
    """What a task file's ``[robot] model`` gives the rest of the file.

    Attributes:
        nominal_q: (2n,) the grasp configuration ``initial_q = "nominal"`` means [rad].
        object_mass: ``[object] mass`` when the file gives none [kg].
        threshold: ``[thresholds] manipulability`` when the file gives none [m, rad].
        redundant_joint: ``[control] redundant_joint`` when the file gives none.
        joints: the accepted one-string ``redundant_joint`` values (the joint names without
            the arm's prefix, common to both arms, plus ``"auto"``).
        arm_joints: each arm's joint names, as the model names them (``arm_right_3_joint``).
        arm_short: each arm's joint names without the arm's prefix (``3_joint``).
    """

    nominal_q: np.ndarray
    object_mass: float
    threshold: float
    redundant_joint: str
    joints: tuple[str, ...]
    arm_joints: tuple[tuple[str, ...], ...] = ()
    arm_short: tuple[tuple[str, ...], ...] = ()
    model_path: str = ""


def read_redundant_joint(r: Reader, table: dict[str, Any], rd: RobotDefaults,
                         prefix: str = "control") -> str | int | tuple[str | int, str | int]:
    """``[control] redundant_joint``: one joint for both arms, or one per arm.

    Accepted: a joint name common to both arms without the arm's prefix (``"S3"``,
    ``"3_joint"``), ``"auto"``, a joint index 0..n-1 (the same in both arms), or a list of two,
    arm 1's first, each a name of that arm (with or without its prefix:
    ``["arm_right_3_joint", "arm_left_3_joint"]``) or an index. Returns the one value or the pair
    (two that name the same joint index collapse to the common name, or the index).
    """
    key = f"{prefix}.redundant_joint"
    if "redundant_joint" not in table:
        return rd.redundant_joint
    v = table["redundant_joint"]
    n = len(rd.arm_short[0]) if rd.arm_short else 7
    pa10_e1 = rd.arm_short and rd.arm_short[0] == JOINTS  # the PA10's E1 never moves in a self-motion

    def one(x: Any, arm: int | None) -> int:
        arms = (0, 1) if arm is None else (arm,)
        if isinstance(x, bool) or not isinstance(x, int | str):
            raise r.fail(key, f"must be a joint name or index, got {type(x).__name__} {x!r}; {accepted}")
        if isinstance(x, int):
            if not 0 <= x < n:
                raise r.fail(key, f"joint index {x} is out of range 0..{n - 1}; {accepted}")
            j = x
        else:
            found = {a: (rd.arm_short[a].index(x) if x in rd.arm_short[a] else
                         rd.arm_joints[a].index(x) if x in rd.arm_joints[a] else None) for a in arms}
            if any(f is None for f in found.values()) or len(set(found.values())) != 1:
                who = "both arms" if arm is None else f"arm {arm + 1}"
                raise r.fail(key, f"unknown joint {x!r} for {who}; {accepted}")
            j = int(next(iter(found.values())))  # type: ignore[arg-type]
        if pa10_e1 and j == JOINTS.index("E1"):
            raise r.fail(key, f"E1 cannot be the redundant joint (the elbow never moves in the PA10's "
                              f"self-motion); {accepted}")
        return j

    names = ", ".join(f"arm {a + 1}: {', '.join(rd.arm_joints[a])}" for a in range(len(rd.arm_joints)))
    accepted = (f"accepted: {', '.join(rd.joints)} (one joint for both arms), a joint index 0..{n - 1}, or a "
                f"list of two, arm 1's first, each a joint of that arm by name ({names}; with or "
                f"without the arm's prefix) or index")
    if v == "auto":
        return "auto"
    if isinstance(v, list):
        if len(v) != 2:
            raise r.fail(key, f"a list must name one joint per arm (two), got {v!r}; {accepted}")
        js = (one(v[0], 0), one(v[1], 1))
        if js[0] != js[1]:
            return js
        common = rd.arm_short[0][js[0]]
        return common if common in rd.arm_short[1] and rd.arm_short[1].index(common) == js[0] else js[0]
    j = one(v, None)
    if isinstance(v, int):
        return j
    common = rd.arm_short[0][j]
    return common if common in rd.arm_short[1] else j


def robot_defaults(r: Reader, model: str) -> RobotDefaults:
    """The defaults of ``[robot] model``: the PA10 pair's, or a robot spec's (its ``[scene]``).

    A spec robot is read from its spec file only (no model is built): ``models/<model>/<model>.toml``
    or a ``.toml`` path (relative to the task file).
    """
    D = DEFAULTS
    if model == D["robot.model"]:
        return RobotDefaults(np.array(DUAL_SCENE.nominal_q), D["object.mass"], D["thresholds.manipulability"],
                             D["control.redundant_joint"], tuple(j for j in JOINTS if j != "E1") + ("auto",),
                             (tuple(f"r_{j}" for j in JOINTS), tuple(f"l_{j}" for j in JOINTS)),
                             (JOINTS, JOINTS), model)
    from .._paths import models_dir
    from ..errors import ModelError
    from ..robot import _name_prefix, known_models
    from ..spec import load_spec

    path = Path(model)
    if path.suffix != ".toml":
        path = models_dir() / model / f"{model}.toml"
    elif not path.is_absolute():
        path = r.path.parent / path
    if not path.is_file():
        raise r.fail("robot.model", f"unknown robot model {model!r}; known models: "
                                    f"{', '.join(known_models())} (or a path to a spec .toml)")
    try:
        spec = load_spec(path)
    except ModelError as err:
        raise r.fail("robot.model", str(err)) from err
    if spec.scene.nominal_q is None:
        raise r.fail("robot.model", f"robot spec {str(path)!r} has no [scene] nominal_q; give "
                                    "[robot] initial_q (one angle per joint of both arms [rad])")
    shorts = []
    for arm in spec.arms:
        cut = 0 if spec.two_copies else len(_name_prefix(arm.joints))
        shorts.append([j[cut:] for j in arm.joints])
    common = tuple(j for j in shorts[0] if j in shorts[1])
    red = spec.arms[0].redundant_joint
    if isinstance(red, int):
        red = shorts[0][red]
    elif red != "auto":
        red = shorts[0][list(spec.arms[0].joints).index(red)]
    return RobotDefaults(spec.scene.nominal_q.copy(),
                         spec.scene.object_mass if spec.scene.object_mass is not None else D["object.mass"],
                         spec.manipulability_threshold, str(red), common + ("auto",),
                         tuple(tuple((a.prefix if spec.two_copies else "") + j for j in a.joints)
                               for a in spec.arms), tuple(tuple(x) for x in shorts),
                         str(path) if Path(model).suffix == ".toml" else model)


def find_task(name_or_path: str | Path) -> Path:
    """A task file path: an existing path, or a shipped task's name under tasks/, with or without
    .toml and with its subfolder (``singularity_avoidance``, ``faults/link_loss``,
    ``dual_panda/redundancy_experiment``)."""
    p = Path(name_or_path)
    if p.is_file():
        return p
    root = tasks_dir()
    for cand in (root / p, root / f"{p}.toml", root / p.name, root / f"{p.name}.toml"):
        if cand.is_file():
            return cand
    known = sorted(x.relative_to(root).with_suffix("").as_posix() for x in root.rglob("*.toml"))
    raise TaskFileError(f"{p}: no such task file; shipped tasks: {', '.join(known)}")


@dataclass(frozen=True)
class TaskFile:
    """A task file as read and validated against :data:`SCHEMA`: what every command starts from.

    The kinds of task are views of it: :meth:`experiment` (a Sec. V file as a :class:`Task`) and
    :func:`qpctrl.teleop.scenario.stations_task` (either kind as the stations' task).

    Attributes:
        path: the file.
        kind: :data:`TIMELINE` (a ``[[timeline]]`` file) or :data:`TELEOP` (``[teleop]``).
        values: every key this kind accepts, by dotted name (``"control.dt"``), the file's value
            or the default (the robot's, for ``robot_default`` keys); units as :data:`SCHEMA`.
        robot: what ``[robot] model`` gives the rest of the file.
        model: the model to load (a folder under models/, or a spec path).
        initial_q: (2n,) the grasp configuration [rad].
        timeline: the ``[[timeline]]`` entries (a Sec. V file; else empty).
        master: the ``[[master]]`` entries as written (a teleoperation file; validated by its view).
        faults: the ``[[faults]]`` (:class:`qpctrl.teleop.faults.Fault`).
        raw: the parsed TOML.
    """

    path: Path
    kind: str
    values: dict[str, Any]
    robot: RobotDefaults
    model: str
    initial_q: np.ndarray
    timeline: tuple[Segment, ...]
    master: tuple[dict[str, Any], ...]
    faults: tuple[Any, ...]
    raw: dict[str, Any] = field(repr=False, default_factory=dict)
    reader: Reader | None = field(repr=False, default=None, compare=False)

    def __getitem__(self, key: str) -> Any:
        return self.values[key]

    def fail(self, key: str, message: str) -> TaskFileError:
        """A TaskFileError naming this file, ``key`` and its line."""
        assert self.reader is not None
        return self.reader.fail(key, message)

    @property
    def name(self) -> str:
        return str(self.values["task.name"])

    @property
    def grasp_duration(self) -> float:
        """The grasp before the operator starts: squeeze, settle, after the release [s]."""
        v = self.values
        return float(v["grasp.squeeze_time"] + v["grasp.settle_time"] + v["grasp.after_release"])

    def experiment(self) -> Task:
        """This file as a Sec. V experiment (:class:`Task`); a teleoperation file is refused."""
        if self.kind != TIMELINE:
            raise self.fail("teleop", "this is a teleoperation task file (it has a [teleop] table); "
                                      "read it with qpctrl.teleop.scenario.stations_task")
        v = self.values
        control = ControlSettings(
            solver=v["control.solver"], dt=v["control.dt"], physics_dt=v["control.physics_dt"],
            redundant_joint=v["control.redundant_joint"], relative_mode=v["control.relative_mode"],
            force_gain=v["control.force_gain"], moment_gain=v["control.moment_gain"],
            pose_gain=v["control.pose_gain"], internal_force=v["control.internal_force"])
        grasp = GraspSettings(**{k: v[f"grasp.{k}"] for k in GraspSettings.__dataclass_fields__})
        thresholds = Thresholds(**{k: v[f"thresholds.{k}"] for k in Thresholds.__dataclass_fields__})
        return Task(path=self.path, name=self.name, description=v["task.description"], model=self.model,
                    initial_q=self.initial_q, object_mass=v["object.mass"], control=control, grasp=grasp,
                    thresholds=thresholds, delay=v["link.delay"], timeline=self.timeline, raw=self.raw,
                    faults=self.faults)


def read_task(path: str | Path) -> TaskFile:
    """Read and validate any task file: the one reader every command uses.

    ``path``: a file, or the name of one shipped in tasks/ (:func:`find_task`).

    Raises:
        TaskFileError: unreadable file, TOML syntax error, unknown table or key, missing key,
            wrong type or value, unknown solver / phase / profile / joint / robot, or an
            inconsistent timeline; the message names the file, the key and the line, and what is
            accepted there.
    """
    path = find_task(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise TaskFileError(f"{path}: cannot read task file: {err}") from err
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise TaskFileError(f"{path}: not valid TOML: {err}") from err
    r = Reader(path, text, doc)
    kind = TELEOP if "teleop" in doc else TIMELINE
    r.check_keys(doc, "", TABLES[kind])
    tables = {name: r.table(name, required=name in REQUIRED_TABLES[kind])
              for name in SCHEMA if name in TABLES[kind]}
    for name, table in tables.items():
        r.check_keys(table, name, tuple(dict.fromkeys(k.name for k in keys_of(name, kind))))
    v: dict[str, Any] = {}
    # [robot] first: its model gives the defaults of the rest
    v["robot.model"] = r.value(keys_of("robot", kind)[0], tables["robot"], "robot")
    rd = robot_defaults(r, v["robot.model"])
    for name, table in tables.items():
        for key in keys_of(name, kind):
            full = f"{name}.{key.name}"
            if full in v:
                continue
            if key.type == "joint":
                v[full] = read_redundant_joint(r, table, rd)
            elif key.type == "q":
                given = table.get("initial_q", "nominal")
                v[full] = (rd.nominal_q if given == "nominal"
                           else np.array(r.vector(table, "robot", "initial_q", len(rd.nominal_q))))
            else:
                v[full] = r.value(key, table, name)
    for full, own in (("object.mass", rd.object_mass), ("thresholds.manipulability", rd.threshold)):
        if full.rpartition(".")[2] not in tables[full.partition(".")[0]]:
            v[full] = own
    if "force_band" not in tables["thresholds"]:
        v["thresholds.force_band"] = default_force_band(v["control.internal_force"])
    _check_rules(r, kind, v)
    return TaskFile(path=path, kind=kind, values=v, robot=rd, model=rd.model_path or v["robot.model"],
                    initial_q=v["robot.initial_q"],
                    timeline=_timeline(r, doc) if kind == TIMELINE else (),
                    master=_master(r, doc) if kind == TELEOP else (),
                    faults=read_faults(r, doc), raw=doc, reader=r)


def _check_rules(r: Reader, kind: str, v: dict[str, Any]) -> None:
    """The rules between keys (the schema checks each key alone)."""
    ratio = v["control.dt"] / v["control.physics_dt"]
    if kind == TIMELINE and (abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1):
        raise r.fail("control.dt", f"must be a whole multiple of control.physics_dt "
                                   f"({v['control.physics_dt']} s), got {v['control.dt']} s")
    joint = v["control.redundant_joint"]
    if kind == TIMELINE and isinstance(joint, tuple):
        # the telemetry's redundant_index reads one value for both arms
        raise r.fail("control.redundant_joint", f"a Sec. V file turns the same joint of both arms; "
                                                f"got joints {joint[0]} and {joint[1]} (0-based); a "
                                                "teleoperation file may name a different joint per arm")


def load_task(path: str | Path) -> Task:
    """A Sec. V task file as a :class:`Task`: ``read_task(path).experiment()``.

    Raises:
        TaskFileError: as :func:`read_task`, and for a teleoperation file.
    """
    return read_task(path).experiment()


def read_faults(r: Reader, doc: dict[str, Any]) -> tuple[Any, ...]:
    """The ``[[faults]]`` tables of a task file (see :mod:`qpctrl.teleop.faults`)."""
    from ..errors import InvalidInput
    from ..teleop.faults import parse_fault

    raw_faults = doc.get("faults", [])
    if not isinstance(raw_faults, list):
        raise r.fail("faults", "must be [[faults]] tables")
    faults = []
    for i, raw in enumerate(raw_faults):
        try:
            faults.append(parse_fault(i, raw))
        except InvalidInput as err:
            key, _, detail = str(err).partition(": ")
            raise r.fail(key, detail) from err
    return tuple(faults)


def _master(r: Reader, doc: dict[str, Any]) -> tuple[dict[str, Any], ...]:
    """The ``[[master]]`` entries as written (their keys are read by the script's view)."""
    master = doc.get("master")
    if not isinstance(master, list) or not master:
        raise r.fail("master", "missing: the operator's script, as [[master]] entries")
    return tuple(master)


def _timeline(r: Reader, doc: dict[str, Any]) -> tuple[Segment, ...]:
    items = doc.get("timeline")
    if items is None:
        raise r.fail("timeline", "missing: the operator's input, as [[timeline]] entries")
    if not isinstance(items, list) or not items or not all(isinstance(x, dict) for x in items):
        raise r.fail("timeline", "must be one or more [[timeline]] tables")
    keys = {k.name: k for k in SEGMENT_SCHEMA}
    out = []
    for i, s in enumerate(items, start=1):
        pre = f"timeline[{i}]"
        r.check_keys(s, pre, tuple(keys))
        phase = r.value(keys["phase"], s, pre)
        duration = r.value(keys["duration"], s, pre)
        if phase != "redundancy" and "redundant_rate" in s:
            raise r.fail(f"{pre}.redundant_rate", f"only a \"redundancy\" entry takes a redundant-axis "
                                                  f"rate; this entry's phase is {phase!r}")
        if phase != "cooperative" and "object_twist" in s:
            raise r.fail(f"{pre}.object_twist", f"only a \"cooperative\" entry takes an object twist; "
                                                f"this entry's phase is {phase!r}")
        rate = (r.vector(s, pre, "redundant_rate", 2) if phase == "redundancy" else (0.0, 0.0))
        ramp = r.value(keys["force_ramp"], s, pre)
        if ramp > duration:
            raise r.fail(f"{pre}.force_ramp", f"must not exceed the entry's duration ({duration} s), "
                                              f"got {ramp} s")
        out.append(Segment(phase=phase, duration=duration, redundant_rate=rate,  # type: ignore[arg-type]
                           object_twist=r.value(keys["object_twist"], s, pre),
                           profile=r.value(keys["profile"], s, pre),
                           internal_force=r.value(keys["internal_force"], s, pre),
                           force_ramp=ramp, relative_mode=r.value(keys["relative_mode"], s, pre),
                           line=r.lines.line(pre) or 0))
    return tuple(out)
