"""One control tick of either mode: ``Controller.step(q, Command, wrenches) -> Tick``.

Each tick solves, strictly by priority (docs/theory.md section 7), over qdot (14,) [rad/s]:

    0  lb <= qdot <= ub                          velocity limits, position limits as velocity bounds
    1  J_c qdot = [S1 v + K_p e_a ; v_r]          12 cooperative rows (absolute, relative)
    2  [qdot_i]_j = omega_i,  i = 1, 2            redundancy mode only (S2 = I)
    3  min ||qdot||^2                            (cooperative mode then equals J_c^+ v)

``v_r`` comes per axis of Sigma_a from internal-force control ``K_f (h_r,d - h_r)`` or from
relative-position feedback ``K_p e_r`` (see :mod:`qpctrl.qp.tasks`). One compiled call
(:func:`qpctrl.qp.kernel.assemble`) writes every level from one kinematics pass; the direct
solve (:func:`qpctrl.qp.kernel.solve_direct`) answers, exactly, every tick where level 1 can be
met within the bounds (a saturated redundant-axis rate included), and the QP back-end every
other tick (``Tick.solver.path`` says which). A level that cannot be met
within the bounds is met in the least-squares sense and the tick is DEGRADED; a solver failure
returns zero velocity with status FAILED. The returned velocity is always finite and within the
bounds.
"""

from __future__ import annotations

import enum
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple, cast

import numpy as np
import pinocchio as pin

from ._validate import as_finite_array, check_choice, nonnegative_float, positive_float
from .cooperative import GRAVITY, Grasp, nominal_grasp
from .description import TOOL
from .errors import InvalidInput
from .qp import kernel
from .qp.kinematics import TickKinematics
from .qp.limits import VelocityBounds
from .qp.problem import HierarchyProblem, SolveResult, save_problem
from .qp.solvers import available_solvers, make_backend
from .qp.tasks import CooperativeTask, RedundantRateTask
from .robot import JOINTS, DualArm

__all__ = ["Controller", "Command", "Mode", "ModeSelection", "MODE_SELECTIONS", "Tick", "Status",
           "TickTimings", "SolverStats", "RedundantAuthority", "RELATIVE_MODES",
           "redundant_authority"]

log = logging.getLogger("qpctrl")

RELATIVE_MODES = ("force", "position")
# Joints that may be the redundant axis. E1 never takes part in the PA10's self-motion.
_REDUNDANT_CHOICES = tuple(j for j in JOINTS if j != "E1")


class Mode(enum.Enum):
    """What the operator's input drives this tick."""

    COOPERATIVE = "cooperative"  # the object (S1 = I), no null-space term (S2 = 0)
    REDUNDANCY = "redundancy"  # the redundant axes through the null space (S1 = 0, S2 = I)


class Status(enum.Enum):
    """Outcome of a tick."""

    OK = "ok"  # every level met
    DEGRADED = "degraded"  # a level met only in the least-squares sense (bounds still exact)
    FAILED = "failed"  # the solver failed: zero velocity


@dataclass(frozen=True)
class ModeSelection:
    """The paper's selection matrices of one mode, as data.

    Attributes:
        S1: (6, 6) routes the master twist to the object.
        S2: (14, 14) switches the per-arm null-space (redundant-axis) level on (I) or off (0).
    """

    S1: np.ndarray
    S2: np.ndarray
    redundancy_level: bool = field(init=False)  # level 2 present (S2 != 0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "redundancy_level", bool(np.any(self.S2)))


MODE_SELECTIONS = {
    Mode.COOPERATIVE: ModeSelection(np.eye(6), np.zeros((14, 14))),
    Mode.REDUNDANCY: ModeSelection(np.zeros((6, 6)), np.eye(14)),
}


@dataclass(frozen=True, slots=True)
class Command:
    """The operator's command for one tick.

    Attributes:
        mode: :class:`Mode`.
        object_twist: (6,) twist of Sigma_a, world axes [m/s, rad/s] (used when S1 = I).
        redundant_rates: (2,) rates of the redundant joint of arm 1 and arm 2 [rad/s] (S2 = I).
    """

    mode: Mode = Mode.COOPERATIVE
    object_twist: object = None
    redundant_rates: object = (0.0, 0.0)


class TickTimings(NamedTuple):
    """Wall-clock time of the parts of a tick [s] (a tuple: cheaper to build every tick)."""

    kinematics: float  # validation and the kinematics pass
    assembly: float  # every level's rows, the bounds, the targets
    solve: float  # the direct solve or the back-end, and the residuals
    total: float


@dataclass(frozen=True, slots=True)
class SolverStats:
    """Which back-end solved the tick and how.

    Attributes:
        name: the configured back-end (``daqp``, ...).
        path: ``direct`` when the direct solve answered (the back-end was not called), else the
            back-end's path: ``native-hierarchy``, ``warm``, ``generic`` (+``lexicographic``).
        status: the solver's own status (``ok`` for the direct solve).
        iterations: the back-end's iterations (0 for the direct solve).
    """

    name: str
    path: str
    status: str
    iterations: int


@dataclass(frozen=True, slots=True)
class RedundantAuthority:
    """An arm whose redundant joint has (almost) no part in its self-motion.

    Attributes:
        arm: 0 (arm 1) or 1 (arm 2).
        joint: the configured redundant joint, e.g. ``r_S3``.
        share: ``|n_j| / |n|`` of the self-motion direction n (0: no authority at all).
        joints_with_authority: joints whose share is at least the threshold (E1 never is).
    """

    arm: int
    joint: str
    share: float
    joints_with_authority: tuple[str, ...]


@dataclass(slots=True)
class Tick:
    """The result of one :meth:`Controller.step`.

    Attributes:
        qdot: (14,) joint velocities [rad/s], always finite and within the tick's bounds.
        status: :class:`Status`.
        mode: the mode of the command.
        degraded_level: the highest-priority level not met (1 cooperative, 2 redundant rates),
            or None.
        residual: ``||A_k qdot - b_k||`` of that level [m/s, rad/s], 0.0 when OK.
        level_residuals: the residual of every level below the bounds, highest first.
        timings: :class:`TickTimings`.
        solver: :class:`SolverStats`.
        h_r: (6,) measured internal wrench in Sigma_a [N, N m], or None without wrenches.
        message: a short explanation when not OK.
        failure_path: where the failing problem was saved (FAILED with ``failure_dir`` set).
        weak_authority: (property) one :class:`RedundantAuthority` per arm whose redundant
            joint has almost no part in its self-motion, in redundancy mode; empty otherwise.
            Computed on first access from this tick's Jacobians (it costs 14 6x6 determinants,
            so ticks that nobody asks about do not pay for it).
    """

    qdot: np.ndarray
    status: Status
    mode: Mode
    degraded_level: int | None = None
    residual: float = 0.0
    level_residuals: tuple[float, ...] = ()
    timings: TickTimings | None = None
    solver: SolverStats | None = None
    h_r: np.ndarray | None = None
    message: str = ""
    failure_path: Path | None = None
    _authority_source: tuple | None = field(default=None, repr=False, compare=False)
    _weak: tuple[RedundantAuthority, ...] | None = field(default=None, repr=False, compare=False)

    @property
    def weak_authority(self) -> tuple[RedundantAuthority, ...]:
        if self._weak is None:
            src = self._authority_source
            self._weak = () if src is None else redundant_authority(*src)
        return self._weak

    def describe(self) -> str:
        """One line: status, level, residual, message and any weak redundant joint."""
        parts = [self.status.name]
        if self.message:
            parts.append(self.message)
        parts += [f"{w.joint} has almost no part in arm {w.arm + 1}'s self-motion (share "
                  f"{w.share:.3g}); joints with authority: {', '.join(w.joints_with_authority)}"
                  for w in self.weak_authority]
        return "; ".join(parts)


# solve_direct: a row closer than this (relative to its norm) to the span of the rows above it
# counts as dependent, and the tick goes to the back-end, which handles rank deficiency.
_RANK_TOL = 1e-9
# the outcome of a tick solved by solve_direct (no back-end call)
_DIRECT = SolveResult(None, "ok", 0, "direct")
_DEGRADED_DIRECT = SolveResult(None, "ok", 0, "direct+bounded-lsq")
# no external solver is given a problem with an entry beyond this (the compiled paths take any
# finite value; OSQP raises above 1e30, and scaling that far loses every digit of the answer)
_MAX_ENTRY = 1e12

_DEL_COLS = np.array([[c for c in range(7) if c != k] for k in range(7)])
_COF_SIGN = np.array([(-1.0) ** k for k in range(7)])


def redundant_authority(J_tip: np.ndarray, joint_index: tuple[int, int],
                        joint_names: tuple[str, ...], threshold: float
                        ) -> tuple[RedundantAuthority, ...]:
    """Arms whose redundant joint's share ``|n_j| / |n|`` of the self-motion is below threshold.

    ``J_tip`` may also be the relative rows ``[J_t1, -J_t2]`` (6, 14) of J_c (signs do not matter).

    ``n`` is the cofactor null vector ``c_k = (-1)^k det(J without column k)`` of each arm's
    6 x 7 Jacobian (``|c| = w``), so the share is independent of the reference point.

    Args:
        J_tip: (2, 6, 7) Jacobians of both arms.
        joint_index: redundant joint index in each arm; joint_names: the 14 names.
    """
    if J_tip.shape == (6, 14):
        J_tip = np.stack([J_tip[:, :7], J_tip[:, 7:]])
    minors = J_tip[:, :, _DEL_COLS].transpose(0, 2, 1, 3)  # (2, 7, 6, 6)
    c = np.linalg.det(minors) * _COF_SIGN
    norm = np.sqrt(np.einsum("ak,ak->a", c, c))
    out = []
    for a in range(2):
        share = np.abs(c[a]) / norm[a] if norm[a] > 0.0 else np.zeros(7)
        j = joint_index[a]
        if share[j] < threshold:
            names = tuple(joint_names[7 * a + k] for k in range(7) if share[k] >= threshold)
            out.append(RedundantAuthority(a, joint_names[7 * a + j], float(share[j]), names))
    return tuple(out)


def _level_residual(A: np.ndarray, b: np.ndarray, m: int, x: np.ndarray) -> float:
    """``||A[:m] x - b[:m]||``."""
    r = A[:m] @ x - b[:m]
    return math.sqrt(float(r @ r))


def _onto_level1(A1: np.ndarray, t1: np.ndarray, lb: np.ndarray, ub: np.ndarray,
                 x: np.ndarray) -> np.ndarray | None:
    """``x`` moved by the least change of its free variables (those not at a bound) onto
    ``A1 x = t1``, or None if that change leaves the bounds. A back-end meets the reachable
    second stage to its own tolerance only; this makes level 1 exact again and leaves the lower
    levels' optimum almost untouched (the change is of the order of that tolerance)."""
    free = (x > lb) & (x < ub)
    if not free.any():
        return None
    step = np.linalg.lstsq(A1[:, free], t1 - A1 @ x, rcond=1e-12)[0]
    out = x.copy()
    out[free] += step
    slack = 1e-12 * (1.0 + np.abs(x))
    if np.any(out < lb - slack) or np.any(out > ub + slack):
        return None
    return np.clip(out, lb, ub)


def _kernel_array(arr: np.ndarray) -> np.ndarray:
    """``arr`` itself if C-contiguous and writeable, else a copy that is.

    The compiled kernels are specialised on array layout and writeability: a strided view or a
    read-only array would compile a new specialisation (seconds) inside a tick.
    """
    flags = arr.flags
    return arr if flags.c_contiguous and flags.writeable else arr.copy()


def _vector(value: object, n: int, name: str) -> np.ndarray:
    """Validated (n,) float vector for the kernels; a fast path for float64 arrays and tuples."""
    if type(value) is np.ndarray and value.dtype == np.float64 and value.shape == (n,):
        if math.isfinite(value.dot(value)):
            return _kernel_array(value)
    elif type(value) is tuple and len(value) == n:
        try:
            arr = np.array(value, dtype=np.float64)
        except (TypeError, ValueError):
            arr = None
        if arr is not None and arr.shape == (n,) and math.isfinite(arr.dot(arr)):
            return arr
    return _kernel_array(as_finite_array(value, (n,), name))


def _pair(value: object, name: str) -> list[float]:
    """Validated 2-vector as two floats; a fast path for a tuple or list of two floats."""
    if (type(value) is tuple or type(value) is list) and len(value) == 2:  # noqa: E721
        a, b = value  # type: ignore[misc]
        if type(a) is float and type(b) is float and math.isfinite(a) and math.isfinite(b):
            return [a, b]
    return _vector(value, 2, name).tolist()


class _ModeState:
    """Per-mode constants of a tick, looked up once per tick."""

    __slots__ = ("mode", "sel", "prob", "rate_level", "S1", "ends")

    def __init__(self, mode: Mode, sel: ModeSelection, prob: HierarchyProblem) -> None:
        self.mode, self.sel, self.prob = mode, sel, prob
        self.rate_level = sel.redundancy_level
        self.S1 = np.ascontiguousarray(sel.S1, dtype=float)
        self.ends = np.array(prob.level_ends, dtype=np.int64)


def _joint_index(name: object, arm: int) -> int:
    """The index (0..6) within arm ``arm`` of a redundant joint given by name or index."""
    prefix = ("r_", "l_")[arm]
    accepted = (f"accepted values: {', '.join(_REDUNDANT_CHOICES)} (optionally with the arm prefix "
                f"{prefix!r}), or a joint index 0..6 other than 3")
    if isinstance(name, int | np.integer) and not isinstance(name, bool | np.bool_):
        if not 0 <= int(name) < len(JOINTS):
            raise InvalidInput(f"redundant_joint of arm {arm + 1}: index {name} is out of range; "
                               f"{accepted}")
        name = JOINTS[int(name)]
    elif not isinstance(name, str):
        raise InvalidInput(f"redundant_joint of arm {arm + 1} must be a joint name or index, got "
                           f"{name!r}; {accepted}")
    if name.startswith(prefix):
        name = name[len(prefix):]
    if name == "E1":
        raise InvalidInput(
            f"redundant_joint {prefix}E1 is not allowed: the elbow E1 never takes part in the "
            "PA10's self-motion (its null-vector component is 0), so it cannot move through the "
            f"null space; {accepted}")
    short = check_choice(name, _REDUNDANT_CHOICES, f"redundant_joint of arm {arm + 1}")
    return JOINTS.index(short)


def _relative_mask(mode: object) -> np.ndarray:
    """Per-axis force (True) / position (False) from one mode name or a sequence of six."""
    if isinstance(mode, str):
        modes: tuple[object, ...] = (mode,) * 6
    elif isinstance(mode, list | tuple):
        modes = tuple(mode)
    else:
        modes = ()
    if len(modes) != 6 or not all(isinstance(m, str) for m in modes):
        raise InvalidInput(f"relative_mode must be one of {RELATIVE_MODES} or a sequence of 6 of "
                           f"them (axes x, y, z, rx, ry, rz of Sigma_a), got {mode!r}")
    for m in modes:
        check_choice(m, RELATIVE_MODES, "relative_mode")
    return np.array([m == "force" for m in modes])


def _pose_error_caps(value: object) -> tuple[float, float]:
    if not isinstance(value, list | tuple | np.ndarray) or len(value) != 2:
        raise InvalidInput(f"max_pose_error must be a pair (position [m], rotation [rad]), got "
                           f"{value!r}")
    mp, mr = (positive_float(v, "max_pose_error") for v in value)
    return mp, mr


def _command_limits(robot: DualArm, tips: np.ndarray) -> tuple[float, float, np.ndarray]:
    """The largest object twist (linear [m/s], angular [rad/s]) and redundant rates [rad/s] a
    Command may ask for: 100 times what the arms could reach with every joint at its velocity
    limit (joint speeds times an upper bound of the distance from each joint to the tip)."""
    model = robot._model
    data = model.createData()
    pin.forwardKinematics(model, data, pin.neutral(model))
    linear, angular = 0.0, 0.0
    for a in range(2):
        vmax = robot.velocity_limit[7 * a:7 * a + 7]
        ids = [model.getJointId(n) for n in robot.joint_names[7 * a:7 * a + 7]]
        points = [data.oMi[i].translation for i in ids] + [tips[a]]
        lengths = [float(np.linalg.norm(points[k + 1] - points[k])) for k in range(7)]
        reach = np.cumsum(lengths[::-1])[::-1]  # joint k to the tip along the chain, at most
        linear = max(linear, float(vmax @ reach))
        angular = max(angular, float(vmax.sum()))
    return 100.0 * linear, 100.0 * angular, 100.0 * np.asarray(robot.velocity_limit)


class Controller:
    """The per-tick QP controller of both modes.

    Args:
        robot: the dual arm.
        solver: a name from :func:`qpctrl.available_solvers` (``daqp``: native hierarchy), or
            a back-end object with ``solve(problem) -> SolveResult`` and ``reset()`` (a custom
            solver, or a fault injector wrapping one).
        dt: control period [s].
        redundant_joint: the redundant joint of both arms (``"S3"``, or its index ``2``), or one
            per arm (``("S3", "S2")``, ``("r_S3", "l_S2")``, ``(2, 1)``). Any joint but E1.
        grasp: the grasp; default :func:`qpctrl.cooperative.nominal_grasp`.
        qp_path: ``fast`` (native hierarchy / warm solver object) or ``generic`` (qpsolvers).
        kp: pose-feedback gain [1/s] on the object pose and the grasp's relative pose;
            ``kp * dt`` must be below 1.
        kf: internal-force gain (6,) or scalar [(m/s)/N on forces, (rad/s)/(N m) on torques];
            0.001 worked at a 10 ms tick, 0.002 limit-cycled (docs/theory.md section 7).
        internal_force: the setpoint h_r,d (6,) in Sigma_a [N, N m]; squeezing is +x.
        relative_mode: ``force`` or ``position`` for all six relative axes, or a sequence of six.
        position_gamma: fraction of the distance to a position limit allowed per tick, (0, 1].
        max_pose_error: (position [m], rotation [rad]) cap of the fed-back pose errors; the
            object reference is dragged along so that it never runs further than this from
            the object.
        sensor_sign, tool_mass, tool_com: wrist F/T conversion, see
            :func:`qpctrl.cooperative.tip_wrenches_from_sensors` (+1: the arm's wrench on the tool).
        authority_threshold: report an arm when ``|n_j| / |n|`` of its redundant joint is below.
        degraded_tol: a level residual above this makes the tick DEGRADED [m/s, rad/s].
        failure_dir: if set, a FAILED tick saves its problem there as ``.npz`` for replay.
        direct_solve: first try the hierarchy's optimum without the QP back-end
            (:func:`qpctrl.qp.kernel.solve_direct`: exact whenever level 1 can be met within the
            bounds and the arms are not singular; the back-end solves every other tick). False:
            always the back-end.
        solver_budget: time budget of a back-end's solve in one tick [s] (default 10 dt):
            iteration and time limits of the external solvers. A back-end that runs out of it,
            raises or answers non-finite is a failed solve, and DAQP's hierarchy answers instead.
    """

    def __init__(self, robot: DualArm, solver: Any = "daqp", dt: float = 0.001,
                 redundant_joint: object = "S3", grasp: Grasp | None = None, *,
                 qp_path: str = "fast", kp: float = 10.0, kf: object = 0.001,
                 internal_force: object = (50.0, 0.0, 0.0, 0.0, 0.0, 0.0),
                 relative_mode: object = "force", position_gamma: float = 0.5,
                 max_pose_error: tuple[float, float] = (0.02, 0.1), sensor_sign: float = 1.0,
                 tool_mass: float = TOOL.mass, tool_com: float = TOOL.com,
                 authority_threshold: float = 0.02, degraded_tol: float = 1e-5,
                 failure_dir: str | Path | None = None, direct_solve: bool = True,
                 solver_budget: float | None = None) -> None:
        if not isinstance(robot, DualArm):
            raise InvalidInput(f"robot must be a qpctrl.DualArm (from qpctrl.load_robot), got "
                               f"{type(robot).__name__}")
        self.robot = robot
        self.dt = positive_float(dt, "dt")
        self.kp = positive_float(kp, "kp")
        if self.kp * self.dt >= 1.0:
            raise InvalidInput(f"kp * dt must be below 1 for a stable pose loop, got kp={kp} "
                               f"1/s with dt={dt} s")
        gamma = positive_float(position_gamma, "position_gamma")
        if gamma > 1.0:
            raise InvalidInput(f"position_gamma must be in (0, 1], got {position_gamma}")
        if isinstance(redundant_joint, str | int | np.integer):
            joints: tuple[Any, ...] = (redundant_joint, redundant_joint)
        else:
            joints = tuple(redundant_joint) if isinstance(redundant_joint, list | tuple) else ()
            if len(joints) != 2:
                raise InvalidInput("redundant_joint must be one joint name or one per arm "
                                   f"(a pair), got {redundant_joint!r}")
        self.joint_index = (_joint_index(joints[0], 0), _joint_index(joints[1], 1))
        self.redundant_joints = tuple(robot.joint_names[7 * a + j]
                                      for a, j in enumerate(self.joint_index))
        self.qp_path = qp_path
        self.solver_budget = 10.0 * self.dt if solver_budget is None else \
            positive_float(solver_budget, "solver_budget")
        if isinstance(solver, str):
            self._backend = make_backend(solver, qp_path, self.solver_budget)
        elif callable(getattr(solver, "solve", None)) and callable(getattr(solver, "reset", None)):
            self._backend = solver  # a back-end object: solve(problem) -> SolveResult, reset()
        else:
            raise InvalidInput(f"solver must be a name ({', '.join(available_solvers())}) or a "
                               f"back-end object with solve(problem) and reset(), got {solver!r}")
        self.solver_name = str(getattr(self._backend, "name", type(self._backend).__name__))
        self._fallback: Any = None  # DAQP, built when another back-end first fails
        # the bounds binding at the last degraded tick's level-1 optimum (warm start)
        self._active_set = np.zeros(14, dtype=np.int8)
        self._warm_active_set = False
        self.grasp = nominal_grasp(robot) if grasp is None else grasp
        if not isinstance(self.grasp, Grasp):
            raise InvalidInput(f"grasp must be a qpctrl.cooperative.Grasp or None, got "
                               f"{type(grasp).__name__}")
        mp, mr = _pose_error_caps(max_pose_error)
        bounds = VelocityBounds(robot.lower, robot.upper, robot.velocity_limit, self.dt, gamma)
        # what the compiled tick reads (qpctrl.qp.kernel.PARAMS), and kf / h_r,d / force axes
        self._params = np.array([self.kp, self.dt, mp, mr, 0.0, 0.0, 1.0, *GRAVITY, bounds.scale])
        self._axes = np.zeros((3, 6))
        self.kf = kf
        self.internal_force = internal_force
        self.relative_mode = relative_mode
        self.sensor_sign = sensor_sign
        self.tool_mass, self.tool_com = tool_mass, tool_com
        if not isinstance(direct_solve, bool):
            raise InvalidInput(f"direct_solve must be True or False, got {direct_solve!r}")
        self.direct_solve = direct_solve
        self.authority_threshold = positive_float(authority_threshold, "authority_threshold")
        self.degraded_tol = positive_float(degraded_tol, "degraded_tol")
        if failure_dir is not None and not isinstance(failure_dir, str | Path):
            raise InvalidInput(f"failure_dir must be a folder path (str or pathlib.Path) or None, "
                               f"got {failure_dir!r}")
        self.failure_dir = None if failure_dir is None else Path(failure_dir)

        self._coop = CooperativeTask(self.grasp)
        self._tk = TickKinematics(robot, self._coop.hand_T_tip)
        self._rates_task = RedundantRateTask(self.joint_index)
        self._bounds = bounds
        self._modes: dict[Mode, _ModeState] = {}
        for mode, sel in MODE_SELECTIONS.items():
            if sel.redundancy_level:
                prob = HierarchyProblem((12, 2), (1, 2))
                self._rates_task.fill_jacobian(prob.A[12:14])
            else:
                prob = HierarchyProblem((12,), (1,))
            self._modes[mode] = _ModeState(mode, sel, prob)
        self._m_red, self._m_coop = self._modes[Mode.REDUNDANCY], self._modes[Mode.COOPERATIVE]
        self._zero6 = np.zeros(6)
        self._no_wrench = np.zeros((2, 6))
        self._stats: dict[tuple, SolverStats] = {}
        self._ticks = 0
        self._warm_up()
        self._max_linear, self._max_angular, vmax100 = _command_limits(
            robot, self._tk.tips[:, :, 3].copy())
        self._max_rates = (float(vmax100[self.joint_index[0]]),
                           float(vmax100[7 + self.joint_index[1]]))

    def _warm_up(self) -> None:
        """Compile (or load from Numba's cache) the tick's kernels now, not in the first tick.

        Runs them once with this controller's own argument types on scratch copies.
        """
        t0 = time.perf_counter()
        if not kernel.is_cached():
            log.info("qpctrl: compiling the tick kernels (first use after an install, ~15 s)")
        tk, prob, m = self._tk, self._m_red.prob, self._m_red
        tk.update(np.clip(np.zeros(14), self.robot.lower, self.robot.upper))
        A, packed, state = prob.A.copy(), prob.packed.copy(), self._coop.state.copy()
        kernel.assemble(tk.J_full, tk.cols, tk.tips, tk.ft, np.zeros(14), m.S1, self._zero6, 0.0,
                        0.0, True, self._no_wrench, True, self._params, self._axes,
                        self._bounds.limits, self._bounds.may_cross, state, A, packed)
        x, res = np.zeros(14), np.zeros(2)
        kernel.solve_direct(A, packed, m.ends, _RANK_TOL, x, res)
        kernel.finish(A, packed, m.ends, x, np.empty(14), res)
        elapsed = time.perf_counter() - t0
        if elapsed > 1.0:  # compiled, not loaded from the cache: say why the wait
            log.info("qpctrl: compiled the tick kernels in %.1f s (cached for later runs)", elapsed)

    # -- settings ------------------------------------------------------------------------------

    @property
    def relative_mode(self) -> tuple[str, ...]:
        """Per-axis relative control of Sigma_a (x, y, z, rx, ry, rz): ``force`` or ``position``."""
        return tuple("force" if f else "position" for f in self._force_axes)

    @relative_mode.setter
    def relative_mode(self, mode: object) -> None:
        self._force_axes = _relative_mask(mode)
        self._axes[2] = self._force_axes

    def set_relative_mode(self, mode: object) -> None:
        """Switch the relative axes at run time: ``"force"``, ``"position"`` or six of them."""
        self.relative_mode = mode

    @property
    def internal_force(self) -> np.ndarray:
        """The internal-force setpoint h_r,d (6,) in Sigma_a [N, N m] (a copy)."""
        return self._h_d.copy()

    @internal_force.setter
    def internal_force(self, h: object) -> None:
        self._h_d = as_finite_array(h, (6,), "internal_force").copy()
        self._axes[1] = self._h_d

    def set_internal_force(self, h: object) -> None:
        """Change the internal-force setpoint (6,) in Sigma_a [N, N m] at run time."""
        self.internal_force = h

    @property
    def kf(self) -> np.ndarray:
        """Internal-force gain (6,) [(m/s)/N, (rad/s)/(N m)] (a copy)."""
        return self._kf.copy()

    @kf.setter
    def kf(self, gain: object) -> None:
        g = cast(Any, gain)
        arr = np.broadcast_to(as_finite_array(g, np.shape(g), "kf"), (6,)) \
            if np.ndim(g) == 0 else as_finite_array(g, (6,), "kf")
        if np.any(arr < 0):
            raise InvalidInput(f"kf must be non-negative, got {gain!r}")
        self._kf = np.array(arr, dtype=float)
        self._axes[0] = self._kf

    @property
    def sensor_sign(self) -> float:
        """+1: the F/T sensors read the arm's wrench on the tool; -1: the tool's on the arm."""
        return float(self._params[kernel.SENSOR_SIGN])

    @sensor_sign.setter
    def sensor_sign(self, sign: object) -> None:
        value = sign if sign in (1, -1) else None  # also 1.0, -1.0 and numpy scalars
        if value is None or isinstance(value, bool):
            raise InvalidInput(f"sensor_sign must be +1 or -1, got {sign!r}")
        self._params[kernel.SENSOR_SIGN] = float(value)

    @property
    def tool_mass(self) -> float:
        """Mass between each wrist sensor and the object [kg] (compensated in the readings)."""
        return float(self._params[kernel.TOOL_MASS])

    @tool_mass.setter
    def tool_mass(self, mass: object) -> None:
        self._params[kernel.TOOL_MASS] = nonnegative_float(mass, "tool_mass", "kg")

    @property
    def tool_com(self) -> float:
        """The tool's centre of mass along each sensor's z axis [m]."""
        return float(self._params[kernel.TOOL_COM])

    @tool_com.setter
    def tool_com(self, offset: object) -> None:
        self._params[kernel.TOOL_COM] = as_finite_array(offset, (), "tool_com").item()

    @property
    def object_reference(self) -> np.ndarray | None:
        """The commanded object pose world_T_object (4, 4), or None before the first tick."""
        c = self._coop
        if not c.has_reference:
            return None
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = c.R_ref, c.p_ref
        return T

    @property
    def cooperative_task(self) -> CooperativeTask:
        """Level 1's task: references, the last tick's object frame, pose errors and h_r."""
        return self._coop

    @property
    def backend(self) -> Any:
        """The QP back-end object (``solve(problem) -> SolveResult``, ``reset()``)."""
        return self._backend

    def problem(self, mode: Mode) -> HierarchyProblem:
        """The strict-priority problem of ``mode`` as the last tick of that mode wrote it.

        Its buffers are rewritten by the next tick of that mode: ``copy()`` it to keep it.
        """
        if not isinstance(mode, Mode):
            raise InvalidInput(f"mode must be a qpctrl.Mode ({', '.join(m.name for m in Mode)}), "
                               f"got {mode!r}")
        return self._modes[mode].prob

    def reset(self, keep_warm_start: bool = False) -> None:
        """Forget the references (the next tick captures them) and the solvers' warm starts.

        Args:
            keep_warm_start: keep the solver objects and their active sets (only the pose
                references are re-captured).
        """
        self._coop.has_reference = False
        if not keep_warm_start:
            self._backend.reset()

    # -- the tick ------------------------------------------------------------------------------

    def step(self, q: object, command: Command, wrenches: object = None) -> Tick:
        """One tick: validate, one kinematics pass, assemble the levels, solve, check.

        Args:
            q: (14,) measured configuration [rad], arm 1 first.
            command: :class:`Command`.
            wrenches: (2, 6) raw wrist F/T readings, each in its sensor's own frame [N, N m],
                or None (no force feedback: the relative twist only holds the grasp's pose).

        Raises:
            InvalidInput: wrong shape or non-finite q, twist, rates or wrenches; not a Command.
        """
        t0 = time.perf_counter()
        qv = _vector(q, 14, "q")
        if not isinstance(command, Command):
            raise InvalidInput(f"command must be a qpctrl.Command, got {type(command).__name__}")
        mode = command.mode
        if mode is Mode.REDUNDANCY:
            ms = self._m_red
        elif mode is Mode.COOPERATIVE:
            ms = self._m_coop
        elif not isinstance(mode, Mode):
            raise InvalidInput(f"command.mode must be a qpctrl.Mode "
                               f"({', '.join(m.name for m in Mode)}), got {mode!r}")
        else:  # pragma: no cover (only two modes today)
            ms = self._modes[mode]
        twist = self._zero6 if command.object_twist is None else \
            _vector(command.object_twist, 6, "object_twist")
        rates = _pair(command.redundant_rates, "redundant_rates")
        if twist is not self._zero6:
            self._check_twist(twist)
        if abs(rates[0]) > self._max_rates[0] or abs(rates[1]) > self._max_rates[1]:
            raise InvalidInput(f"redundant_rates {rates} [rad/s] are beyond physical sense: at most "
                               f"{self._max_rates[0]:.3g} and {self._max_rates[1]:.3g} (100 times "
                               "each redundant joint's velocity limit)")
        sensed = None if wrenches is None else \
            _kernel_array(as_finite_array(wrenches, (2, 6), "wrenches"))

        tk = self._tk
        tk.update(qv)
        t1 = time.perf_counter()
        state_before = self._coop.state.copy()  # a failed tick must not move the references
        prob, has_wrench = ms.prob, sensed is not None
        kernel.assemble(tk.J_full, tk.cols, tk.tips, tk.ft, qv, ms.S1, twist, rates[0], rates[1],
                        ms.rate_level, self._no_wrench if sensed is None else sensed, has_wrench,
                        self._params, self._axes, self._bounds.limits, self._bounds.may_cross,
                        self._coop.state, prob.A, prob.packed)
        prob.synced = True  # assemble writes b into both rows of packed
        t2 = time.perf_counter()
        qdot, res = np.empty(14), np.empty(len(ms.ends))
        if self.direct_solve and kernel.solve_direct(prob.A, prob.packed, ms.ends, _RANK_TOL,
                                                     qdot, res):
            result, finite = _DIRECT, True
        else:
            result, finite = self._solve_declined(prob, ms.ends, qdot, res)
        t3 = time.perf_counter()
        h_r = self._coop.h_r.copy() if has_wrench else None
        tick = self._finish(prob, result, finite, qdot, res.tolist(), mode, ms.sel, h_r,
                            t0, t1, t2, t3, qv)
        if not finite:
            self._coop.state[:] = state_before
        self._ticks += 1
        return tick

    def _check_twist(self, twist: np.ndarray) -> None:
        v0, v1, v2, w0, w1, w2 = twist.tolist()
        lin, ang = math.hypot(v0, v1, v2), math.hypot(w0, w1, w2)
        if lin > self._max_linear or ang > self._max_angular:
            raise InvalidInput(
                f"object_twist of {lin:.3g} m/s and {ang:.3g} rad/s is beyond physical sense: at "
                f"most {self._max_linear:.3g} m/s and {self._max_angular:.3g} rad/s (100 times "
                "what the arms reach with every joint at its velocity limit)")

    def _solve_declined(self, prob: HierarchyProblem, ends: np.ndarray, qdot: np.ndarray,
                        res: np.ndarray) -> tuple[SolveResult, bool]:
        """A tick the direct solve declined (or that it was not asked to solve).

        Level 1 out of reach within the bounds is solved in two stages, so that the priorities
        stay strict: first its own optimum, ``min ||A_1 x - b_1||`` within the bounds
        (:func:`qpctrl.qp.kernel.bounded_lsq`, exact), then the whole hierarchy with level 1's
        targets replaced by ``A_1 x*``, which is reachable, so that the lower levels are optimised
        only inside level 1's optimal set. Every other tick (a singular arm, or
        ``direct_solve=False``) goes to the back-end, which gets the same second stage if its
        answer leaves level 1 unmet. The residuals reported are those of the original targets.
        """
        A, packed, n = prob.A, prob.packed, prob.n
        m1 = ends[0]
        direct = self.direct_solve
        staged = None
        if direct:  # both stages in one compiled call when the direct solve takes the second
            x1 = np.empty(n)
            done = kernel.solve_degraded(A, packed, ends, _RANK_TOL, x1, self._active_set,
                                         self._warm_active_set, qdot, res)
            self._warm_active_set = done != 0
            if done == 1:
                return _DEGRADED_DIRECT, True
            if done == -1:  # level 1's optimum found; the back-end takes the second stage
                packed[:, n:n + m1] = qdot[:m1]  # the original targets back, then staged again
                staged, direct = (x1, 0), False
        if staged is None:  # level 1 reachable (a singular arm), or the back-end goes first
            result = self._solve_backend(prob)
            if result.x is None or not kernel.finish(A, packed, ends, result.x, qdot, res):
                # no back-end answered: the compiled path does
                if kernel.solve_direct(A, packed, ends, _RANK_TOL, qdot, res):
                    return SolveResult(None, result.status, 0, "fallback-direct"), True
                staged, direct = self._level1_optimum(prob, m1), True
                if staged is None:
                    return result, False
            elif res[0] <= self.degraded_tol:
                return result, True
            else:
                staged = self._level1_optimum(prob, m1)
                if staged is None:
                    return result, True
        x1, steps = staged
        targets = packed[:, n:n + m1].copy()
        packed[:, n:n + m1] = A[:m1] @ x1  # both rows: DAQP's lower and upper bounds
        x: np.ndarray | None
        try:
            if direct and kernel.solve_direct(A, packed, ends, _RANK_TOL, qdot, res):
                result, x = SolveResult(None, "ok", steps, "direct+bounded-lsq"), qdot.copy()
            else:
                result = self._solve_backend(prob)
                x = None if result.x is None else np.clip(result.x, prob.lb, prob.ub)
                if x is not None:
                    x = _onto_level1(A[:m1], A[:m1] @ x1, prob.lb, prob.ub, x)
                if x is not None and _level_residual(A, targets[1], m1, x) > \
                        (1.0 + 1e-10) * _level_residual(A, targets[1], m1, x1) + 1e-14:
                    x = None  # the back-end's tolerance lost level 1's optimum: keep x1
                if x is None:  # level 1's optimum alone: still strictly prioritised, bounds exact
                    result, x = SolveResult(None, result.status, steps, "bounded-lsq"), x1
                else:
                    result = SolveResult(x, result.status, result.iterations,
                                         result.path + "+bounded-lsq")
        finally:
            packed[:, n:n + m1] = targets
        return result, kernel.finish(A, packed, ends, np.asarray(x, dtype=float), qdot, res)

    def _level1_optimum(self, prob: HierarchyProblem, m1: int) -> tuple[np.ndarray, int] | None:
        """Level 1's optimum within the bounds, or None if level 1 is reachable (or no answer)."""
        A1, b1 = prob.A[:m1], prob.b[:m1]
        x1, side = np.empty(prob.n), self._active_set
        steps = kernel.bounded_lsq(A1, np.ascontiguousarray(b1), prob.lb, prob.ub, x1, side,
                                   self._warm_active_set)
        self._warm_active_set = steps >= 0
        if steps < 0:
            log.warning("qpctrl: the bounded least-squares stage did not converge")
            return None
        r = A1 @ x1 - b1
        if math.sqrt(r @ r) <= 1e-12 * (1.0 + float(np.max(np.abs(b1)))):
            return None
        return x1, steps

    def _call_backend(self, prob: HierarchyProblem, backend: Any = None) -> SolveResult:
        """The back-end's answer; never raises (an exception is a failed solve, logged).

        A problem whose entries exceed what the external solvers handle (``_MAX_ENTRY``) is not
        passed to them; the caller's fall-back answers it.
        """
        backend = self._backend if backend is None else backend
        path = getattr(backend, "path", "back-end")
        biggest = max(float(np.max(np.abs(prob.A))), float(np.max(np.abs(prob.packed))))
        if not biggest <= _MAX_ENTRY:
            return SolveResult(None, f"not passed to {backend.name}: an entry of {biggest:.3g} "
                               f"exceeds {_MAX_ENTRY:.0e}", 0, path)
        try:
            result = backend.solve(prob)
        except Exception as err:  # noqa: BLE001 - a third-party solver's failure, reported
            log.warning("qpctrl: back-end %s raised %s: %s", backend.name, type(err).__name__, err)
            backend.reset()
            return SolveResult(None, f"raised {type(err).__name__}", 0, path)
        if result.x is not None and not np.all(np.isfinite(result.x)):
            backend.reset()
            return SolveResult(None, f"{result.status}, non-finite answer", result.iterations,
                               result.path)
        return result

    def _solve_backend(self, prob: HierarchyProblem) -> SolveResult:
        """The configured back-end, or DAQP's hierarchy when it gives no finite answer."""
        result = self._call_backend(prob)
        if result.x is not None or self._backend.name == "daqp":
            return result
        fb = self._call_backend(prob, self._fallback_backend())
        return SolveResult(fb.x, f"{self.solver_name}: {result.status}", result.iterations +
                           fb.iterations, "fallback-" + fb.path)

    def _fallback_backend(self) -> Any:
        if self._fallback is None:
            self._fallback = make_backend("daqp", "fast", self.solver_budget)
        return self._fallback

    def _finish(self, prob, result, finite, qdot, res, mode, sel, h_r, t0, t1, t2, t3, q) -> Tick:
        key = (result.path, result.status, result.iterations)
        stats = self._stats.get(key)
        if stats is None:  # frozen, so one instance per outcome is shared between ticks
            if len(self._stats) > 256:
                self._stats.clear()
            stats = self._stats[key] = SolverStats(self.solver_name, *key)
        if not finite:
            path = self._save_failure(prob, mode, q, result.status)
            log.warning("qpctrl tick failed (%s, %s): holding with zero velocity", self.solver_name,
                        result.status)
            t4 = time.perf_counter()
            return Tick(qdot=np.zeros(14), status=Status.FAILED, mode=mode, residual=float("inf"),
                        timings=TickTimings(t1 - t0, t2 - t1, t3 - t2, t4 - t0), solver=stats,
                        h_r=h_r, failure_path=path,
                        message=f"solver {self.solver_name} failed ({result.status}); zero velocity")
        status, level, residual, message = Status.OK, None, 0.0, ""
        tol = self.degraded_tol
        for k, rk in enumerate(res):
            if rk > tol:
                status, level, residual = Status.DEGRADED, prob.level_ids[k], rk
                what = "cooperative rows" if level == 1 else "redundant-axis rates"
                message = (f"level {level} ({what}) met in the least-squares sense only, "
                           f"residual {rk:.3g}")
                break
        source = None
        if sel.redundancy_level:
            source = (prob.A[6:12].copy(), self.joint_index, self.robot.joint_names,
                      self.authority_threshold)
        t4 = time.perf_counter()
        return Tick(qdot=qdot, status=status, mode=mode, degraded_level=level, residual=residual,
                    level_residuals=tuple(res), timings=TickTimings(t1 - t0, t2 - t1, t3 - t2, t4 - t0),
                    solver=stats, h_r=h_r, message=message, _authority_source=source)

    def _save_failure(self, prob, mode, q, status) -> Path | None:
        if self.failure_dir is None:
            return None
        path = self.failure_dir / f"failed_tick_{self._ticks:07d}.npz"
        try:
            return save_problem(path, prob, q=q, mode=mode.value, solver=self.solver_name,
                                qp_path=self.qp_path, status=status)
        except OSError as err:
            log.warning("could not save the failing problem to %s: %s", path, err)
            return None

    def __repr__(self) -> str:
        return (f"Controller(solver={self.solver_name!r}, dt={self.dt}, redundant_joint="
                f"{self.redundant_joints}, qp_path={self.qp_path!r})")
