"""Task files: a teleoperation scenario in TOML (format documented in tasks/README.md).

:func:`load_task` reads and validates a file and returns a :class:`Task`. Every mistake raises
:class:`qpctrl.TaskFileError` naming the file, the key (dotted, e.g. ``timeline[2].duration``) and
the line, and saying what is accepted.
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

__all__ = ["Task", "Segment", "ControlSettings", "GraspSettings", "Thresholds", "load_task", "RobotDefaults",
           "robot_defaults", "read_redundant_joint",
           "find_task", "PHASES", "PROFILES", "RELATIVE_MODES"]

PHASES = ("hold", "redundancy", "cooperative")
PROFILES = ("constant", "sine", "trapezoid")
RELATIVE_MODES = ("force", "position")
KNOWN_SOLVERS = ("daqp", "proxqp", "osqp", "quadprog", "clarabel", "piqp")

#: The one set of defaults of every task file (Sec. V ``[[timeline]]`` files and teleoperation
#: ``[teleop]`` files alike), by dotted key. Units: s, N, N m, m, rad, kg.
DEFAULTS: dict[str, Any] = {
    "robot.model": "dual_pa10",
    "object.mass": 1.23,
    "control.solver": "daqp",
    "control.dt": 0.01,
    "control.physics_dt": 0.001,
    "control.redundant_joint": "S3",
    "control.internal_force": (50.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    "control.force_gain": 0.001,
    "control.moment_gain": 0.015,
    "control.pose_gain": 5.0,
    "grasp.squeeze_time": 1.5,
    "grasp.settle_time": 1.0,
    "grasp.after_release": 1.0,
    "link.delay": 0.5,
    "link.jitter": 0.0,
    "link.loss": 0.0,
    "link.timeout": 0.2,
    "thresholds.manipulability": 0.1,
    "thresholds.hysteresis": 0.005,
    "thresholds.force_band": 5.0,
    "thresholds.drift_position": 1e-3,
    "thresholds.drift_orientation": 1e-3,
    "thresholds.other_force": 1.0,
    "thresholds.moment": 0.5,
}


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


class _Reader:
    """Typed access to the parsed document, raising TaskFileError with file, key and line."""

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

    def number(self, table: dict[str, Any], prefix: str, key: str, default: float | None = None,
               positive: bool = False, nonneg: bool = False) -> float:
        full = f"{prefix}.{key}"
        if key not in table:
            if default is None:
                raise self.fail(full, "missing required key (a number)")
            return default
        v = table[key]
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise self.fail(full, f"must be a number, got {type(v).__name__} {v!r}")
        v = float(v)
        if not math.isfinite(v):
            raise self.fail(full, f"must be finite, got {v!r}")
        if positive and v <= 0.0:
            raise self.fail(full, f"must be > 0, got {v!r}")
        if nonneg and v < 0.0:
            raise self.fail(full, f"must be >= 0, got {v!r}")
        return v

    def string(self, table: dict[str, Any], prefix: str, key: str, default: str | None = None,
               choices: tuple[str, ...] | None = None) -> str:
        full = f"{prefix}.{key}" if prefix else key
        if key not in table:
            if default is None:
                raise self.fail(full, "missing required key (a string)")
            return default
        v = table[key]
        if not isinstance(v, str):
            raise self.fail(full, f"must be a string, got {type(v).__name__} {v!r}")
        if choices is not None and v not in choices:
            raise self.fail(full, f"unknown value {v!r}; accepted: {', '.join(choices)}")
        return v

    def vector(self, table: dict[str, Any], prefix: str, key: str, n: int,
               default: tuple[float, ...] | None = None) -> tuple[float, ...]:
        full = f"{prefix}.{key}"
        if key not in table:
            if default is None:
                raise self.fail(full, f"missing required key (a list of {n} numbers)")
            return default
        v = table[key]
        if isinstance(v, int | float) and not isinstance(v, bool) and n == 6 and key == "internal_force":
            return (float(v), 0.0, 0.0, 0.0, 0.0, 0.0)  # the x_a component alone
        if (not isinstance(v, list) or len(v) != n
                or any(isinstance(x, bool) or not isinstance(x, int | float) for x in v)):
            raise self.fail(full, f"must be a list of {n} numbers, got {v!r}")
        out = tuple(float(x) for x in v)
        if not all(math.isfinite(x) for x in out):
            raise self.fail(full, f"must be finite, got {v!r}")
        return out

    def modes(self, table: dict[str, Any], prefix: str, key: str,
              default: tuple[str, ...] | None) -> tuple[str, ...] | None:
        full = f"{prefix}.{key}"
        if key not in table:
            return default
        v = table[key]
        if isinstance(v, str):
            v = [v] * 6
        if not isinstance(v, list) or len(v) != 6 or any(x not in RELATIVE_MODES for x in v):
            raise self.fail(full, "must be \"force\", \"position\" or a list of 6 of them "
                                  f"(one per Sigma_a axis x, y, z, rx, ry, rz), got {v!r}")
        return tuple(v)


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


def read_redundant_joint(r: _Reader, table: dict[str, Any], rd: RobotDefaults,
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


def robot_defaults(r: _Reader, model: str) -> RobotDefaults:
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


def _sec5_joint(r: _Reader, c: dict[str, Any], rd: RobotDefaults) -> Any:
    """A Sec. V file's redundant joint: as :func:`read_redundant_joint`, but the same joint index
    in both arms (the telemetry's redundant_index reads one value for both)."""
    v = read_redundant_joint(r, c, rd)
    if isinstance(v, tuple):
        raise r.fail("control.redundant_joint", f"a Sec. V file turns the same joint of both arms; "
                                                f"got joints {v[0]} and {v[1]} (0-based); a "
                                                "teleoperation file may name a different joint per arm")
    return v


def find_task(name_or_path: str | Path) -> Path:
    """A task file path: an existing path, or a name (with or without .toml) under tasks/."""
    p = Path(name_or_path)
    if p.is_file():
        return p
    for cand in (tasks_dir() / p.name, tasks_dir() / f"{p.name}.toml"):
        if cand.is_file():
            return cand
    known = sorted(x.stem for x in tasks_dir().glob("*.toml"))
    raise TaskFileError(f"{p}: no such task file; shipped tasks: {', '.join(known)}")


def load_task(path: str | Path) -> Task:
    """Read and validate a task file.

    Raises:
        TaskFileError: unreadable file, TOML syntax error, missing key, wrong type or value,
            unknown solver / phase / profile, or an inconsistent timeline; the message names the
            file, the key and the line.
    """
    D = DEFAULTS
    path = find_task(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise TaskFileError(f"{path}: cannot read task file: {err}") from err
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise TaskFileError(f"{path}: not valid TOML: {err}") from err
    r = _Reader(path, text, doc)
    if "teleop" in doc:
        raise r.fail("teleop", "this is a teleoperation task file (it has a [teleop] table); load it "
                               "with qpctrl.teleop.scenario.load_teleop_task")
    r.check_keys(doc, "", ("task", "robot", "object", "control", "grasp", "link", "thresholds",
                           "timeline", "faults"))

    t = r.table("task", required=True)
    r.check_keys(t, "task", ("name", "description"))
    name = r.string(t, "task", "name")
    description = r.string(t, "task", "description", default="")

    rb = r.table("robot")
    r.check_keys(rb, "robot", ("model", "initial_q"))
    model = r.string(rb, "robot", "model", default=D["robot.model"])
    rd = robot_defaults(r, model)
    if "initial_q" in rb and rb["initial_q"] != "nominal":
        initial_q = np.array(r.vector(rb, "robot", "initial_q", len(rd.nominal_q)))
    else:
        initial_q = rd.nominal_q

    ob = r.table("object")
    r.check_keys(ob, "object", ("mass",))
    object_mass = r.number(ob, "object", "mass", default=rd.object_mass, positive=True)

    c = r.table("control", required=True)
    fields = ControlSettings.__dataclass_fields__
    r.check_keys(c, "control", tuple(fields))
    solver = r.string(c, "control", "solver", default=D["control.solver"])
    if solver not in KNOWN_SOLVERS:
        raise r.fail("control.solver", f"unknown solver {solver!r}; accepted: {', '.join(KNOWN_SOLVERS)}")
    control = ControlSettings(
        solver=solver,
        dt=r.number(c, "control", "dt", default=D["control.dt"], positive=True),
        physics_dt=r.number(c, "control", "physics_dt", default=D["control.physics_dt"],
                              positive=True),
        redundant_joint=_sec5_joint(r, c, rd),
        relative_mode=r.modes(c, "control", "relative_mode", ("force",) * 6) or ("force",) * 6,
        force_gain=r.number(c, "control", "force_gain", default=D["control.force_gain"], positive=True),
        moment_gain=r.number(c, "control", "moment_gain", default=D["control.moment_gain"],
                                positive=True),
        pose_gain=r.number(c, "control", "pose_gain", default=D["control.pose_gain"], nonneg=True),
        internal_force=r.vector(c, "control", "internal_force", 6, default=D["control.internal_force"]),
    )
    ratio = control.dt / control.physics_dt
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise r.fail("control.dt", f"must be a whole multiple of control.physics_dt "
                                   f"({control.physics_dt} s), got {control.dt} s")

    g = r.table("grasp")
    r.check_keys(g, "grasp", tuple(GraspSettings.__dataclass_fields__))
    grasp = GraspSettings(
        squeeze_time=r.number(g, "grasp", "squeeze_time", default=D["grasp.squeeze_time"], positive=True),
        settle_time=r.number(g, "grasp", "settle_time", default=D["grasp.settle_time"], nonneg=True),
        after_release=r.number(g, "grasp", "after_release", default=D["grasp.after_release"],
                                  nonneg=True),
    )

    lk = r.table("link")
    r.check_keys(lk, "link", ("delay",))
    delay = r.number(lk, "link", "delay", default=D["link.delay"], nonneg=True)

    th = r.table("thresholds")
    r.check_keys(th, "thresholds", tuple(Thresholds.__dataclass_fields__))
    thresholds = Thresholds(
        manipulability=r.number(th, "thresholds", "manipulability", default=rd.threshold, positive=True),
        force_band=r.number(th, "thresholds", "force_band",
                            default=default_force_band(control.internal_force), positive=True),
        drift_position=r.number(th, "thresholds", "drift_position", default=D["thresholds.drift_position"],
                                positive=True),
        drift_orientation=r.number(th, "thresholds", "drift_orientation",
                                   default=D["thresholds.drift_orientation"], positive=True),
        other_force=r.number(th, "thresholds", "other_force", default=D["thresholds.other_force"],
                             positive=True),
        moment=r.number(th, "thresholds", "moment", default=D["thresholds.moment"], positive=True),
    )

    timeline = _timeline(r, doc)
    return Task(path=path, name=name, description=description, model=rd.model_path or model,
                initial_q=initial_q,
                object_mass=object_mass, control=control, grasp=grasp, thresholds=thresholds,
                delay=delay, timeline=timeline, raw=doc, faults=read_faults(r, doc))


def read_faults(r: _Reader, doc: dict[str, Any]) -> tuple[Any, ...]:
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


_SEGMENT_KEYS = ("phase", "duration", "redundant_rate", "object_twist", "profile", "internal_force",
                 "force_ramp", "relative_mode")


def _timeline(r: _Reader, doc: dict[str, Any]) -> tuple[Segment, ...]:
    items = doc.get("timeline")
    if items is None:
        raise r.fail("timeline", "missing: the operator's input, as [[timeline]] entries")
    if not isinstance(items, list) or not items or not all(isinstance(x, dict) for x in items):
        raise r.fail("timeline", "must be one or more [[timeline]] tables")
    out = []
    for i, s in enumerate(items, start=1):
        pre = f"timeline[{i}]"
        r.check_keys(s, pre, _SEGMENT_KEYS)
        phase = r.string(s, pre, "phase", choices=PHASES)
        duration = r.number(s, pre, "duration", positive=True)
        if phase != "redundancy" and "redundant_rate" in s:
            raise r.fail(f"{pre}.redundant_rate", f"only a \"redundancy\" entry takes a redundant-axis "
                                                  f"rate; this entry's phase is {phase!r}")
        if phase != "cooperative" and "object_twist" in s:
            raise r.fail(f"{pre}.object_twist", f"only a \"cooperative\" entry takes an object twist; "
                                                f"this entry's phase is {phase!r}")
        rate = (r.vector(s, pre, "redundant_rate", 2) if phase == "redundancy" else (0.0, 0.0))
        twist = r.vector(s, pre, "object_twist", 6, default=(0.0,) * 6)
        profile = r.string(s, pre, "profile", default="constant", choices=PROFILES)
        force = r.vector(s, pre, "internal_force", 6, default=None) if "internal_force" in s else None
        ramp = r.number(s, pre, "force_ramp", default=0.0, nonneg=True)
        if ramp > duration:
            raise r.fail(f"{pre}.force_ramp", f"must not exceed the entry's duration ({duration} s), "
                                              f"got {ramp} s")
        modes = r.modes(s, pre, "relative_mode", None)
        out.append(Segment(phase=phase, duration=duration, redundant_rate=rate,  # type: ignore[arg-type]
                           object_twist=twist, profile=profile, internal_force=force, force_ramp=ramp,
                           relative_mode=modes, line=r.lines.line(pre) or 0))
    return tuple(out)
