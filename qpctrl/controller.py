"""One control tick of either mode: ``Controller.step(q, Command, wrenches) -> Tick``.

Each tick solves, strictly by priority (docs/theory.md section 7), over qdot (2n,) [rad/s] (n
joints per arm: 14 for the PA10 pair):

    0  lb <= qdot <= ub                          velocity limits, position limits as velocity bounds
    1  J_c qdot = [S1 v + K_p e_a ; v_r]          12 cooperative rows (absolute, relative)
    2  [qdot_i]_j = omega_i,  i = 1, 2            redundancy mode only (S2 = I)
    3  min ||qdot||^2                            (cooperative mode then equals J_c^+ v)

``v_r`` comes per axis of Sigma_a from internal-force control ``K_f (h_r,d - h_r)`` or from
relative-position feedback ``K_p e_r`` (see :mod:`qpctrl.qp.tasks`). A tick updates one
:class:`~qpctrl.qp.state.TickState`, lets the mode's tasks and limits write the problem
(:func:`qpctrl.qp.build.build_problem`) and solves it (:mod:`qpctrl.qp.solving`: the direct solve,
the two-stage degraded solve, the back-end, the fall-backs; ``Tick.solver.path`` says which
answered). Arms of 7 joints (the paper's case) and arms of more (a null space of n - 6 dimensions
per arm) take the compiled direct solve almost every tick (the least-norm answer, exact, where no
bound binds); the QP back-end answers the rest. A level that cannot be met within the bounds is
met in the least-squares sense, the levels above it stay exact, and the tick is DEGRADED; only
when nothing answers is it FAILED, with zero velocity. The returned velocity is always finite
and within the bounds.
"""

from __future__ import annotations

import enum
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import pinocchio as pin

from ._validate import as_finite_array
from .cooperative import Grasp, nominal_grasp
from .errors import InvalidInput
from .params import RELATIVE_MODES, ControllerParams
from .qp import kernel, tick_kernel
from .qp.build import build_problem, problem_for
from .qp.collision_limit import CollisionAvoidance
from .qp.limits import JointLimits
from .qp.problem import HierarchyProblem, save_problem
from .qp.solvers import available_solvers, make_backend
from .qp.solving import DIRECT, RANK_TOL, ROWS_DIRECT, TickSolver
from .qp.state import TickState
from .qp.tasks import CooperativeTask, RedundantRateTask
from .qp.tick_kernel import direct_tick, direct_tick_rows
from .robot import DualArm, joint_shares

__all__ = ["Controller", "ControllerParams", "Command", "Mode", "ModeSelection", "MODE_SELECTIONS",
           "BindingJoint",
           "Tick", "Status", "TickTimings", "SolverStats", "RedundantAuthority", "RELATIVE_MODES",
           "redundant_authority"]

log = logging.getLogger("qpctrl")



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
        S2: (14, 14) switches the per-arm null-space (redundant-axis) level on (I) or off (0)
            (the paper's, for 7-joint arms; the tick reads only whether it is on).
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
    """Wall-clock time of the parts of a tick [s] (a tuple: cheaper to build every tick).

    In the common tick, made by one compiled call (:mod:`qpctrl.qp.tick_kernel`), that call (the
    kinematics pass, the rows, the bounds and the direct solve) counts as ``assembly``:
    ``kinematics`` is then the validation only and ``solve`` what follows the call (0 when the
    direct solve answered).
    """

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


LEVEL_WHAT = {"1a": "relative rows: the grasp's internal force and relative pose",
              "1b": "absolute rows: the object's motion", "1": "cooperative rows",
              "2": "redundant-joint rates"}


@dataclass(frozen=True, slots=True)
class BindingJoint:
    """A joint at one of its tick bounds in a degraded tick.

    Attributes:
        index: its index in q (0..2n-1); name: its name (``r_S3``, ``panda_joint3``...).
        side: ``"upper"`` or ``"lower"``: which bound it is at.
        limit: what set that bound: ``"position"`` (the distance to the position limit, or the
            braking bound before it) or ``"velocity"`` (the velocity limit).
        qdot: its rate [rad/s] (= the bound).
    """

    index: int
    name: str
    side: str
    limit: str
    qdot: float


@dataclass(slots=True)
class Tick:
    """The result of one :meth:`Controller.step`.

    The levels (docs/theory.md section 7) are named ``"1a"`` (the relative rows: the grasp's
    internal force and relative pose), ``"1b"`` (the absolute rows: the object's motion) and
    ``"2"`` (the redundant-joint rates, redundancy mode); 1a is strictly above 1b.

    Attributes:
        qdot: (2n,) joint velocities [rad/s], always finite and within the tick's bounds.
        status: :class:`Status`.
        mode: the mode of the command.
        degraded_level: the level number of the highest-priority level not met (1 for 1a or 1b,
            2 for the redundant rates), or None.
        degraded_level_name: that level's name, ``"1a"``, ``"1b"`` or ``"2"``, or None (OK,
            FAILED).
        residual: ``||A_k qdot - b_k||`` of that level [m/s, rad/s], 0.0 when OK.
        level_residuals: the residual of every level below the bounds, highest first, one per
            name of :attr:`level_names` (e.g. 1a, 1b, 2) [m/s, rad/s].
        level_names: the names of those levels, e.g. ``("1a", "1b", "2")``.
        binding_joints: (property) in a DEGRADED tick, every joint at one of its bounds
            (:class:`BindingJoint`: index, name, which bound, position or velocity limit);
            empty otherwise. :attr:`binding_joint_names` gives their names. Computed on first
            access (the bounds are kept with the tick), so degraded ticks nobody asks about do
            not pay for it.
        binding_rows: (property) in a DEGRADED tick, the level-0 inequality rows that bind
            (collision avoidance, e.g. ``"collision row 0 (closest pair: arm 1 r_link3_0 /
            arm 2 l_link3_0)"``); empty otherwise.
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
    degraded_level_name: str | None = None
    level_names: tuple[str, ...] = ()
    timings: TickTimings | None = None
    solver: SolverStats | None = None
    h_r: np.ndarray | None = None
    message: str = ""
    failure_path: Path | None = None
    _authority_source: tuple | None = field(default=None, repr=False, compare=False)
    _weak: tuple[RedundantAuthority, ...] | None = field(default=None, repr=False, compare=False)
    _binding_source: tuple | None = field(default=None, repr=False, compare=False)
    _binding: tuple | None = field(default=None, repr=False, compare=False)

    @property
    def binding_joints(self) -> tuple[BindingJoint, ...]:
        if self._binding is None:
            src = self._binding_source
            self._binding = ((), ()) if src is None else _binding(*src)
        return self._binding[0]

    @property
    def binding_rows(self) -> tuple[str, ...]:
        self.binding_joints  # noqa: B018 (computes both)
        assert self._binding is not None
        return self._binding[1]

    @property
    def weak_authority(self) -> tuple[RedundantAuthority, ...]:
        if self._weak is None:
            src = self._authority_source
            self._weak = () if src is None else redundant_authority(*src)
        return self._weak

    @property
    def binding_joint_names(self) -> tuple[str, ...]:
        """The names of :attr:`binding_joints`."""
        return tuple(b.name for b in self.binding_joints)

    def level_residual(self, name: str) -> float:
        """The residual of the level named ``name`` (``"1a"``, ``"1b"``, ``"2"``) [m/s, rad/s];
        0.0 for a level this tick did not have (``"2"`` in cooperative mode)."""
        for n, r in zip(self.level_names, self.level_residuals, strict=False):
            if n == name:
                return r
        if name not in LEVEL_WHAT:
            raise InvalidInput(f"unknown level {name!r}; accepted values: 1a, 1b, 2")
        return 0.0

    def explain(self) -> str:
        """One line: why this tick is not OK (empty for an OK tick).

        E.g. ``DEGRADED level 1b (absolute rows: the object's motion) residual 0.0123 m/s;
        1a met (3.1e-16); binding: r_W1 (upper position bound, 0 rad/s)``.
        """
        if self.status is Status.OK:
            return ""
        if self.status is Status.FAILED:
            return f"FAILED: {self.message}"
        name = self.degraded_level_name or str(self.degraded_level)
        parts = [f"DEGRADED level {name} ({LEVEL_WHAT.get(name, 'level ' + name)}) residual "
                 f"{self.residual:.3g}"]
        k = self.level_names.index(name) if name in self.level_names else 0
        above = [f"{n} met ({r:.1e})" for n, r in zip(self.level_names[:k], self.level_residuals,
                                                        strict=False)]
        if above:
            parts.append(", ".join(above))
        binds = [f"{b.name} ({b.side} {b.limit} bound, {b.qdot:.3g} rad/s)"
                 for b in self.binding_joints] + list(self.binding_rows)
        parts.append("binding: " + (", ".join(binds) if binds else "none at a bound"))
        return "; ".join(parts)

    def describe(self) -> str:
        """One line: status, level, residual, message and any weak redundant joint."""
        parts = [self.status.name]
        if self.message:
            parts.append(self.message)
        parts += [f"{w.joint} has almost no part in arm {w.arm + 1}'s self-motion (share "
                  f"{w.share:.3g}); joints with authority: {', '.join(w.joints_with_authority)}"
                  for w in self.weak_authority]
        return "; ".join(parts)





def _binding(bounds: np.ndarray, qdot: np.ndarray, vmax: np.ndarray, names: tuple[str, ...],
             G: np.ndarray, h: np.ndarray, closest: str | Callable[[], str]
             ) -> tuple[tuple[BindingJoint, ...], tuple[str, ...]]:
    """The joints at a bound and the inequality rows that bind (a degraded tick's why);
    ``closest``: the closest pair's name, or what makes it."""
    if callable(closest):
        closest = closest()
    out = []
    for i in range(qdot.shape[0]):
        v = float(qdot[i])
        for side, bound in (("upper", float(bounds[1, i])), ("lower", float(bounds[0, i]))):
            if abs(v - bound) <= 1e-12 * (1.0 + abs(bound)):
                kind = "velocity" if abs(abs(bound) - vmax[i]) <= 1e-12 * vmax[i] else "position"
                out.append(BindingJoint(i, names[i], side, kind, v))
                break
    rows: list[str] = []
    if G.shape[0]:
        slack = h - G @ qdot
        active = np.flatnonzero(slack <= 1e-9 * (1.0 + np.abs(h)))
        rows = [f"collision row {int(r)}" for r in active]
        if rows and closest:
            rows[0] += f" (closest pair: {closest})"
    return tuple(out), tuple(rows)


def redundant_authority(J_tip: np.ndarray, joint_index: tuple[int, int],
                        joint_names: tuple[str, ...], threshold: float
                        ) -> tuple[RedundantAuthority, ...]:
    """Arms whose redundant joint's share ``|n_j| / |n|`` of the self-motion is below threshold.

    ``J_tip`` may also be the relative rows ``[J_t1, -J_t2]`` (6, 14) of J_c (signs do not matter).

    ``n`` is the cofactor null vector ``c_k = (-1)^k det(J without column k)`` of each arm's
    6 x 7 Jacobian (``|c| = w``), so the share is independent of the reference point; for arms
    of more joints the share is ``sqrt(N_jj)`` of the null-space projector (the same for 7).

    Args:
        J_tip: (2, 6, n) Jacobians of both arms.
        joint_index: redundant joint index in each arm; joint_names: the 2n names.
    """
    if J_tip.ndim == 2:
        na = J_tip.shape[1] // 2
        J_tip = np.stack([J_tip[:, :na], J_tip[:, na:]])
    na = J_tip.shape[2]
    out = []
    for a in range(2):
        share = joint_shares(J_tip[a])
        j = joint_index[a]
        if share[j] < threshold:
            names = tuple(joint_names[na * a + k] for k in range(na) if share[k] >= threshold)
            out.append(RedundantAuthority(a, joint_names[na * a + j], float(share[j]), names))
    return tuple(out)


def _kernel_array(arr: np.ndarray) -> np.ndarray:
    """``arr`` itself if C-contiguous and writeable, else a copy that is.

    The compiled kernels are specialised on array layout and writeability: a strided view or a
    read-only array would compile a new specialisation (seconds) inside a tick.
    """
    flags = arr.flags
    return arr if flags.c_contiguous and flags.writeable else arr.copy()


_FLOAT64 = np.dtype(np.float64)  # (an identity test; any other dtype takes the checked path)


def _vector(value: object, n: int, name: str) -> np.ndarray:
    """Validated (n,) float vector for the kernels; a fast path for float64 arrays and tuples."""
    if type(value) is np.ndarray and value.dtype is _FLOAT64 and value.shape == (n,):
        if math.isfinite(sum(value.tolist())):  # a filter: anything else takes the checked path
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


def _joint_indices(redundant_joint: object, robot: DualArm) -> tuple[int, int]:
    """Each arm's redundant joint index (0..6) from one joint (both arms) or a pair."""
    if isinstance(redundant_joint, str | int | np.integer):
        joints: tuple[Any, ...] = (redundant_joint, redundant_joint)
    else:
        joints = tuple(redundant_joint) if isinstance(redundant_joint, list | tuple) else ()
        if len(joints) != 2:
            raise InvalidInput("redundant_joint must be one joint name or one per arm "
                               f"(a pair), got {redundant_joint!r}")
    return robot.redundant_joint_index(joints[0], 0), robot.redundant_joint_index(joints[1], 1)


def _command_limits(robot: DualArm, tips: np.ndarray) -> tuple[float, float, np.ndarray]:
    """The largest object twist (linear [m/s], angular [rad/s]) and redundant rates [rad/s] a
    Command may ask for: 100 times what the arms could reach with every joint at its velocity
    limit (joint speeds times an upper bound of the distance from each joint to the tip)."""
    model = robot._model
    data = model.createData()
    pin.forwardKinematics(model, data, pin.neutral(model))
    linear, angular = 0.0, 0.0
    for a in range(2):
        vmax = robot.velocity_limit[robot.arm_slice(a)]
        ids = [model.getJointId(n) for n in robot.arm_joints[a]]
        points = [data.oMi[i].translation for i in ids] + [tips[a]]
        lengths = [float(np.linalg.norm(points[k + 1] - points[k])) for k in range(len(ids))]
        reach = np.cumsum(lengths[::-1])[::-1]  # joint k to the tip along the chain, at most
        linear = max(linear, float(vmax @ reach))
        angular = max(angular, float(vmax.sum()))
    return 100.0 * linear, 100.0 * angular, 100.0 * np.asarray(robot.velocity_limit)


class Controller:
    """The per-tick QP controller of both modes.

    A tick (:meth:`step`) is built the way mink and Pink build theirs: one
    :class:`~qpctrl.qp.state.TickState` updated from q, the mode's tasks
    (:class:`~qpctrl.qp.tasks.CooperativeTask`, :class:`~qpctrl.qp.tasks.RedundantRateTask`) and
    limits (:class:`~qpctrl.qp.limits.JointLimits`) writing the problem
    (:func:`~qpctrl.qp.build.build_problem`), and one solve (:class:`~qpctrl.qp.solving.TickSolver`).

    Args:
        robot: the dual arm.
        solver: a name from :func:`qpctrl.available_solvers` (``daqp``: native hierarchy), or
            a back-end object with ``solve(problem) -> SolveResult`` and ``reset()`` (a custom
            solver, or a fault injector wrapping one).
        dt: control period [s]; default ``params.dt`` (0.001 without params).
        redundant_joint: the redundant joint of both arms (``"S3"``, or its index ``2``), or one
            per arm (``("S3", "S2")``, ``("r_S3", "l_S2")``, ``(2, 1)``); the robot's own names
            (``"panda_joint3"``, ``("right_e0", "left_e0")``); ``"auto"`` (the joint with the
            largest median share of the self-motion); ``"default"``: the robot spec's default
            (the PA10's S3). Any joint that takes part in the self-motion (not the PA10's E1).
        grasp: the grasp; default :func:`qpctrl.cooperative.nominal_grasp`.
        params: every gain and setting as one :class:`~qpctrl.params.ControllerParams`; the
            keyword arguments below override its fields (``kp``, ``kf``, ``internal_force``,
            ``relative_mode``, ``position_gamma``, ``max_pose_error``, ``sensor_sign``,
            ``tool_mass``, ``tool_com``, ``authority_threshold``, ``degraded_tol``,
            ``degraded_damping``, ``limit_margin``,
            ``solver_budget``: see there for units and ranges).
        qp_path: ``fast`` (native hierarchy / warm solver object) or ``generic`` (qpsolvers).
        failure_dir: if set, a FAILED tick saves its problem there as ``.npz`` for replay.
        direct_solve: first try the hierarchy's optimum without the QP back-end
            (:func:`qpctrl.qp.kernel.solve_direct`: exact whenever level 1 can be met within the
            bounds and the arms are not singular; the back-end solves every other tick). False:
            always the back-end.
        collision: arm–arm collision avoidance rows at level 0 (velocity dampers between the
            arms' capsules): True for :class:`~qpctrl.qp.collision_limit.CollisionAvoidance`'s
            defaults (2 cm minimum gap, rows within 10 cm), or one configured; False: none.
    """

    def __init__(self, robot: DualArm, solver: Any = "daqp", dt: float | None = None,
                 redundant_joint: object = "default", grasp: Grasp | None = None, *,
                 params: ControllerParams | None = None, qp_path: str = "fast",
                 failure_dir: str | Path | None = None, direct_solve: bool = True,
                 collision: bool | CollisionAvoidance = False, **settings: Any) -> None:
        if not isinstance(robot, DualArm):
            raise InvalidInput(f"robot must be a qpctrl.DualArm (from qpctrl.load_robot), got "
                               f"{type(robot).__name__}")
        if params is not None and not isinstance(params, ControllerParams):
            raise InvalidInput(f"params must be a qpctrl.ControllerParams or None, got "
                               f"{type(params).__name__}")
        self.robot = robot
        if params is None:
            params = ControllerParams() if dt is None else ControllerParams(dt=dt)
        elif dt is not None:
            params = params.replace(dt=dt)
        self._params = params.replace(**settings) if settings else params
        self.joint_index = _joint_indices(redundant_joint, robot)
        self._nq = robot.nq
        self.redundant_joints = tuple(robot.arm_joints[a][j] for a, j in enumerate(self.joint_index))
        self.qp_path = qp_path
        budget = self.solver_budget
        if isinstance(solver, str):
            backend = make_backend(solver, qp_path, budget)
        elif callable(getattr(solver, "solve", None)) and callable(getattr(solver, "reset", None)):
            backend = solver  # a back-end object: solve(problem) -> SolveResult, reset()
        else:
            raise InvalidInput(f"solver must be a name ({', '.join(available_solvers())}) or a "
                               f"back-end object with solve(problem) and reset(), got {solver!r}")
        self.grasp = nominal_grasp(robot) if grasp is None else grasp
        if not isinstance(self.grasp, Grasp):
            raise InvalidInput(f"grasp must be a qpctrl.cooperative.Grasp or None, got "
                               f"{type(grasp).__name__}")
        if not isinstance(direct_solve, bool):
            raise InvalidInput(f"direct_solve must be True or False, got {direct_solve!r}")
        if failure_dir is not None and not isinstance(failure_dir, str | Path):
            raise InvalidInput(f"failure_dir must be a folder path (str or pathlib.Path) or None, "
                               f"got {failure_dir!r}")
        self.failure_dir = None if failure_dir is None else Path(failure_dir)
        self._solver = TickSolver(backend, direct_solve, self._params.degraded_tol, budget,
                                  self._params.degraded_damping)
        self.solver_name = self._solver.name

        # the tick's parts: one state, the tasks and limits of each mode, one problem per mode
        self._coop = CooperativeTask(self.grasp)
        self._rates_task = RedundantRateTask(self.joint_index)
        if collision is True:
            collision = CollisionAvoidance(self._params.dt, robot)
        elif collision is not False and not isinstance(collision, CollisionAvoidance):
            raise InvalidInput(f"collision must be True, False or a qpctrl.qp.CollisionAvoidance, "
                               f"got {collision!r}")
        self.collision = collision or None
        points = () if self.collision is None else self.collision.point_names
        self._state = TickState(robot, self._coop.hand_T_tip, points)
        # (a joint whose range is narrower than twice the margin keeps its own limits)
        margin = np.where(robot.upper - robot.lower > 4.0 * self._params.limit_margin,
                          self._params.limit_margin, 0.0)
        joint_limits = JointLimits(robot.lower + margin, robot.upper - margin, robot.velocity_limit,
                                   self._params.dt, self._params.position_gamma,
                                   robot.deceleration_limit)
        self._limits: tuple = (joint_limits,) if self.collision is None else \
            (joint_limits, self.collision)
        self._apply_params()
        self._modes: dict[Mode, tuple] = {}
        for mode, sel in MODE_SELECTIONS.items():
            tasks = (self._coop, self._rates_task) if sel.redundancy_level else (self._coop,)
            prob = problem_for(tasks, robot.nq)
            S1 = np.ascontiguousarray(sel.S1, dtype=float)
            self._modes[mode] = (sel, tasks, prob, np.array(prob.level_ends, dtype=np.int64), S1)
        self._zero6 = np.zeros(6)
        self._stats: dict[tuple, SolverStats] = {}
        self._direct_stats = SolverStats(self.solver_name, DIRECT.path, DIRECT.status, 0)
        self._ticks = 0
        self._plans: dict[Mode, tuple | None | bool] = {}  # Controller._direct_plan, per mode
        self._warm_up()
        self._warm_up_tick()
        self._max_linear, self._max_angular, vmax100 = _command_limits(
            robot, self._state.tips[:, :, 3].copy())
        self._vmax100 = vmax100
        self._max_rates = (float(vmax100[self.joint_index[0]]),
                           float(vmax100[robot.arm_dof + self.joint_index[1]]))

    def set_redundant_joint(self, redundant_joint: object) -> tuple[str, str]:
        """Change each arm's redundant joint at run time (e.g. chosen at a stop from the
        self-motion maps, :func:`qpctrl.selfmotion.auto_redundant_joint`).

        Accepts what the constructor's ``redundant_joint`` does (one joint, or one per arm);
        the redundancy mode's rows, the rate limits and :attr:`joint_index` follow. Returns the
        joints' full names.
        """
        self.joint_index = _joint_indices(redundant_joint, self.robot)
        self.redundant_joints = tuple(self.robot.arm_joints[a][j]
                                      for a, j in enumerate(self.joint_index))
        self._rates_task.joint_index = self.joint_index
        for sel, tasks, prob, _, _ in self._modes.values():
            if sel.redundancy_level:  # the selector rows are constant: written once per problem
                self._rates_task.init_rows(prob, sum(t.size for t in tasks[:-1]))
        self._max_rates = (float(self._vmax100[self.joint_index[0]]),
                           float(self._vmax100[self.robot.arm_dof + self.joint_index[1]]))
        self._authority_args = (self.joint_index, self.robot.joint_names, self._authority)
        self._solver.reset()  # the warm starts were for the other rows
        return self.redundant_joints  # type: ignore[return-value]

    def _apply_params(self) -> None:
        P = self._params
        self._coop.set_gains(kp=P.kp, dt=P.dt, max_pose_error=P.max_pose_error,
                             kf=np.array(P.kf), internal_force=np.array(P.internal_force),
                             force_axes=P.force_axes.astype(float), tool_mass=P.tool_mass,
                             tool_com=P.tool_com, sensor_sign=P.sensor_sign)
        self._solver.degraded_tol = self._tol = P.degraded_tol
        self._solver.degraded_damping = P.degraded_damping
        self._authority = P.authority_threshold
        self._authority_args = (self.joint_index, self.robot.joint_names, self._authority)

    def _warm_up(self) -> None:
        """Compile (or load from Numba's cache) the tick's kernels now, not in the first tick.

        Runs one tick of each kind on scratch copies with this controller's argument types.
        """
        t0 = time.perf_counter()
        if not kernel.is_cached():
            log.info("qpctrl: compiling the tick kernels (first use after an install, ~15 s)")
        state = self._state
        nq = self._nq
        state.update(np.clip(np.zeros(nq), self.robot.lower, self.robot.upper))
        saved = self._coop.state.copy()
        sel, tasks, prob, ends, S1 = self._modes[Mode.REDUNDANCY]
        scratch = prob.copy()
        for wrench in (None, np.zeros((2, 6))):
            self._coop.set_command(S1, self._zero6, wrench)
            self._rates_task.set_rates((0.0, 0.0))
            build_problem(state, tasks, self._limits, scratch)
        x, res = np.zeros(nq), np.zeros(len(ends))
        kernel.solve_direct(scratch.A, scratch.packed, ends, RANK_TOL, x, res)
        kernel.solve_degraded(scratch.A, scratch.packed, ends, RANK_TOL, np.empty(nq),
                              np.zeros((2, nq), dtype=np.int8), False, x, res,
                              self._params.degraded_damping)
        kernel.level1_optimum(scratch.A, scratch.b, ends, scratch.lb, scratch.ub, np.empty(nq),
                              np.zeros((2, nq), dtype=np.int8), False, self._params.degraded_damping)
        kernel.finish(scratch.A, scratch.packed, ends, x, np.empty(nq), res)
        self._coop.state[:] = saved
        elapsed = time.perf_counter() - t0
        if elapsed > 1.0:  # compiled, not loaded from the cache: say why the wait
            log.info("qpctrl: compiled the tick kernels in %.1f s (cached for later runs)", elapsed)

    # -- settings ------------------------------------------------------------------------------

    @property
    def params(self) -> ControllerParams:
        """Every gain and setting (frozen): change them with :meth:`update_params`."""
        return self._params

    def update_params(self, **changes: Any) -> ControllerParams:
        """Change settings at run time (validated; on an error nothing changes).

        ``dt``, ``position_gamma`` and ``solver_budget`` shape the problem and the back-end: they
        need a new Controller.
        """
        fixed = sorted({"dt", "position_gamma", "solver_budget"} & set(changes))
        if fixed:
            raise InvalidInput(f"{', '.join(fixed)} cannot change at run time: build a new "
                               "Controller")
        self._params = self._params.replace(**changes)
        self._apply_params()
        return self._params

    def set_relative_mode(self, mode: object) -> None:
        """Switch the relative axes at run time: ``"force"``, ``"position"`` or six of them."""
        self.update_params(relative_mode=mode)

    def set_internal_force(self, h: object) -> None:
        """Change the internal-force setpoint (6,) in Sigma_a [N, N m] at run time."""
        # a station sets it every tick, mostly to the value it has: the validated copy of the
        # same six numbers (bit for bit) would change nothing, so skip it; anything else is
        # validated
        if type(h) is np.ndarray and h.shape == (6,) and h.dtype == np.float64 \
                and h.tobytes() == np.array(self._params.internal_force).tobytes():
            return
        self.update_params(internal_force=h)

    @property
    def dt(self) -> float:
        """Control period [s]."""
        return self._params.dt

    @property
    def kp(self) -> float:
        """Pose-feedback gain [1/s]."""
        return self._params.kp

    @property
    def relative_mode(self) -> tuple[str, ...]:
        """Per-axis relative control of Sigma_a (x, y, z, rx, ry, rz): ``force`` or ``position``."""
        return self._params.relative_mode

    @property
    def internal_force(self) -> np.ndarray:
        """The internal-force setpoint h_r,d (6,) in Sigma_a [N, N m] (a copy)."""
        return np.array(self._params.internal_force)

    @property
    def kf(self) -> np.ndarray:
        """Internal-force gain (6,) [(m/s)/N, (rad/s)/(N m)] (a copy)."""
        return np.array(self._params.kf)

    @property
    def direct_solve(self) -> bool:
        """Whether the direct solve is tried first."""
        return self._solver.direct_solve

    @property
    def degraded_tol(self) -> float:
        return self._params.degraded_tol

    @property
    def authority_threshold(self) -> float:
        return self._params.authority_threshold

    @property
    def solver_budget(self) -> float:
        return float(self._params.solver_budget)  # type: ignore[arg-type]

    @property
    def state(self) -> TickState:
        """The last tick's kinematics (views that the next tick overwrites: copy to keep)."""
        return self._state

    def state_at(self, q: object) -> TickState:
        """The controller's kinematics at ``q`` (2n,) [rad]: one Pinocchio pass, none if the
        state is already there.

        For a loop that reads the kinematics before its tick (a sensor monitor, a log) and then
        calls ``step(q, ..., reuse_state=True)`` at the same ``q``: one pass per tick in all.

        Raises:
            InvalidInput: ``q`` of the wrong shape or type, or not finite.
        """
        qv = _vector(q, self._nq, "q")
        state = self._state
        if not state.is_at(qv):
            state.update(qv)
        return state

    @property
    def cooperative_task(self) -> CooperativeTask:
        """Level 1's task: references, the last tick's object frame, pose errors and h_r."""
        return self._coop

    @property
    def backend(self) -> Any:
        """The QP back-end object (``solve(problem) -> SolveResult``, ``reset()``)."""
        return self._solver.backend

    @property
    def solver(self) -> TickSolver:
        """The tick's solve (direct, two-stage degraded, back-end and fall-backs)."""
        return self._solver

    def problem(self, mode: Mode) -> HierarchyProblem:
        """The strict-priority problem of ``mode`` as the last tick of that mode wrote it.

        Its buffers are rewritten by the next tick of that mode: ``copy()`` it to keep it.
        """
        if not isinstance(mode, Mode):
            raise InvalidInput(f"mode must be a qpctrl.Mode ({', '.join(m.name for m in Mode)}), "
                               f"got {mode!r}")
        return self._modes[mode][2]

    @property
    def object_reference(self) -> np.ndarray | None:
        """The commanded object pose world_T_object (4, 4), or None before the first tick."""
        c = self._coop
        if not c.has_reference:
            return None
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = c.R_ref, c.p_ref
        return T

    def reset(self, keep_warm_start: bool = False) -> None:
        """Forget the references (the next tick captures them) and the solvers' warm starts.

        Args:
            keep_warm_start: keep the solver objects and their active sets (only the pose
                references are re-captured).
        """
        self._coop.has_reference = False
        if not keep_warm_start:
            self._solver.reset()

    # -- the tick ------------------------------------------------------------------------------

    def step(self, q: object, command: Command, wrenches: object = None, *,
             reuse_state: bool = False) -> Tick:
        """One tick: validate, update the state, build the mode's problem, solve, check.

        Args:
            q: (2n,) measured configuration [rad], arm 1 first (14 for 7-joint arms).
            command: :class:`Command`.
            wrenches: (2, 6) raw wrist F/T readings, each in its sensor's own frame [N, N m],
                or None (no force feedback: the relative twist only holds the grasp's pose).
            reuse_state: skip the kinematics pass if :attr:`state` is already at exactly ``q``
                (after :meth:`state_at`); checked, so a state elsewhere is still updated.

        Raises:
            InvalidInput: wrong shape, type or non-finite q, twist, rates or wrenches; a twist
                or rate beyond physical sense; not a Command.
        """
        t0 = time.perf_counter()
        qv = _vector(q, self._nq, "q")
        if not isinstance(command, Command):
            raise InvalidInput(f"command must be a qpctrl.Command, got {type(command).__name__}")
        mode = command.mode
        entry = self._modes.get(mode) if isinstance(mode, Mode) else None
        if entry is None:
            raise InvalidInput(f"command.mode must be a qpctrl.Mode "
                               f"({', '.join(m.name for m in Mode)}), got {mode!r}")
        sel, tasks, prob, ends, S1 = entry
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

        solver = self._solver
        got = self._plans.get(mode, False)
        if got is False:  # (built on a mode's first tick)
            got = self._plans[mode] = self._direct_plan(mode)
        plan: tuple | None = got if isinstance(got, tuple) else None
        if plan is not None and solver.direct_solve:
            # the common tick in one compiled call (qpctrl.qp.tick_kernel): the same kernels on
            # the same arrays as the parts below; timings: the call counts as assembly
            run_pass = not (reuse_state and self._state.is_at(qv))
            t1 = time.perf_counter()
            state_before = self._coop.state.copy()  # a failed tick must not move the references
            self._coop.set_command(S1, twist, sensed)  # (the task's inputs, as the parts set them)
            if sel.redundancy_level:
                self._rates_task.set_rates(rates)
            qdot, res = np.empty(self._nq), np.empty(len(ends))
            wrench = self._coop._wrench
            self._state._passed = True
            self._state.passes += run_pass
            if len(plan) == 20:
                outcome = tick_kernel.DIRECT if direct_tick(
                    qv, twist, wrench, sensed is not None, rates[0], rates[1], run_pass, qdot,
                    res, *plan) else tick_kernel.DECLINED
            else:  # with the collision rows (CollisionAvoidance.inequalities' arrays)
                k, outcome = direct_tick_rows(qv, twist, wrench, sensed is not None, rates[0],
                                              rates[1], run_pass, qdot, res, *plan)
                col = self._limits[1]
                prob.G, prob.h = (col._G[:k], col._h[:k]) if k else col._empty
            prob.synced = True
            t2 = time.perf_counter()
            # what TickSolver.solve would have gone on with after its direct solve
            if outcome == tick_kernel.DIRECT:
                result, finite = DIRECT, True
            elif outcome == tick_kernel.ROWS:  # the rows bind; their exact solve answered
                result, finite = ROWS_DIRECT, True
            elif outcome == tick_kernel.ROWS_DECLINED:  # they bind; DAQP's hierarchy answers
                result, finite = solver._solve_with_rows(prob, ends, qdot, res)
            else:  # declined (the back-end), or a row within rounding of its test
                qdot, res, result, finite = solver.solve_after_direct(
                    prob, ends, qdot, res, outcome == tick_kernel.UNDECIDED)
        else:
            if not (reuse_state and self._state.is_at(qv)):
                self._state.update(qv)
            t1 = time.perf_counter()
            state_before = self._coop.state.copy()  # a failed tick must not move the references
            self._coop.set_command(S1, twist, sensed)
            if sel.redundancy_level:
                self._rates_task.set_rates(rates)
            build_problem(self._state, tasks, self._limits, prob)
            t2 = time.perf_counter()
            qdot, res = np.empty(self._nq), np.empty(len(ends))
            # (with inequality rows TickSolver.solve makes the direct solve itself, then checks
            # the rows)
            if solver.direct_solve and not prob.G.shape[0] and kernel.solve_direct(
                    prob.A, prob.packed, ends, RANK_TOL, qdot, res):
                result, finite = DIRECT, True  # the common tick (TickSolver.solve's first attempt)
            else:
                qdot, res, result, finite = solver.solve(prob, ends)
        t3 = time.perf_counter()
        h_r = self._coop.h_r.copy() if sensed is not None else None
        tick = self._finish(prob, result, finite, qdot, res.tolist(), mode, sel, h_r,
                            t0, t1, t2, t3, qv)
        if not finite:
            self._coop.state[:] = state_before
        self._ticks += 1
        return tick

    def _warm_up_tick(self) -> None:
        """Compile (or load) :func:`~qpctrl.qp.tick_kernel.direct_tick` now, not in a tick: one
        call on scratch copies of everything it writes, with the argument types of a tick."""
        plan = self._direct_plan(Mode.REDUNDANCY)
        if plan is None:
            return
        scratch = list(plan)
        for k in (0, 4, 9, 10, 11, 12):  # state q, placements, cooperative state, A, packed
            scratch[k] = plan[k].copy()
        scratch[5] = np.asfortranarray(plan[5].copy())  # J (Fortran-ordered, as the pass's)
        q = np.clip(np.zeros(self._nq), self.robot.lower, self.robot.upper)
        args = (q, self._zero6, self._coop._wrench, False, 0.0, 0.0, True, np.empty(self._nq),
                np.empty(len(self._modes[Mode.REDUNDANCY][3])))
        if len(plan) == 20:
            direct_tick(*args, *scratch)
        else:  # (the rows' outputs too; the views of the pass keep their types)
            for k in (24, 25, 26, 27):  # capsule ends, G, h, the closest pair
                scratch[k] = plan[k].copy()
            direct_tick_rows(*args, *scratch)

    def _direct_plan(self, mode: Mode) -> tuple | None:
        """The controller's own arrays that :func:`qpctrl.qp.tick_kernel.direct_tick` reads for
        ``mode``, or None where its tick is not the common one (collision rows or another limit,
        Pinocchio's pass): that tick takes the parts."""
        kin, limits, st = self._state._kin, self._limits, self._state
        if kin is None or type(limits[0]) is not JointLimits or not (
                len(limits) == 1 or (len(limits) == 2 and type(limits[1]) is CollisionAvoidance
                                     and st.point_names == limits[1].point_names)):
            return None
        sel, tasks, prob, ends, S1 = self._modes[mode]
        if type(tasks[0]) is not CooperativeTask or not (
                len(tasks) == 1 or (len(tasks) == 2 and type(tasks[1]) is RedundantRateTask)):
            return None
        lim, coop = limits[0], tasks[0]
        plan: tuple = (st.q, kin._ints, kin._floats, kin.nj, kin.placements, kin.J, st.cols, S1,
                coop.params, coop.axes, coop.state, prob.A, prob.packed,
                coop.size if len(tasks) == 2 else -1, lim.limits, float(lim.scale),
                float(lim.dt), bool(lim.may_cross), ends, RANK_TOL)
        if len(limits) == 2:  # the arguments of CollisionAvoidance.inequalities' call
            col = limits[1]
            plan += (st.points_view, st.J, col._ints, col._floats, col._ends, col._G, col._h,
                     col._closest)
        return plan

    def _check_twist(self, twist: np.ndarray) -> None:
        v0, v1, v2, w0, w1, w2 = twist.tolist()
        lin, ang = math.hypot(v0, v1, v2), math.hypot(w0, w1, w2)
        if lin > self._max_linear or ang > self._max_angular:
            raise InvalidInput(
                f"object_twist of {lin:.3g} m/s and {ang:.3g} rad/s is beyond physical sense: at "
                f"most {self._max_linear:.3g} m/s and {self._max_angular:.3g} rad/s (100 times "
                "what the arms reach with every joint at its velocity limit)")

    def _finish(self, prob, result, finite, qdot, res, mode, sel, h_r, t0, t1, t2, t3, q) -> Tick:
        if result is DIRECT:  # the common tick: one shared instance
            stats = self._direct_stats
        else:
            key = (result.path, result.status, result.iterations)
            cached = self._stats.get(key)
            if cached is None:  # frozen, so one instance per outcome is shared between ticks
                if len(self._stats) > 256:
                    self._stats.clear()
                cached = self._stats[key] = SolverStats(self.solver_name, *key)
            stats = cached
        if not finite:
            path = self._save_failure(prob, mode, q, result.status)
            log.warning("qpctrl tick failed (%s, %s): holding with zero velocity", self.solver_name,
                        result.status)
            t4 = time.perf_counter()
            return Tick(qdot=np.zeros(self._nq), status=Status.FAILED, mode=mode, residual=float("inf"),
                        timings=TickTimings(t1 - t0, t2 - t1, t3 - t2, t4 - t0), solver=stats,
                        h_r=h_r, failure_path=path,
                        message=f"solver {self.solver_name} failed ({result.status}); zero velocity")
        source = None
        if sel.redundancy_level:  # the relative rows [J_t1, -J_t2] (level 1a)
            source = (prob.A[0:6].copy(), *self._authority_args)
        tol = self._tol
        for k, rk in enumerate(res):
            if rk > tol:
                level, name = prob.level_ids[k], prob.level_names[k]
                what = LEVEL_WHAT.get(name, f"level {name}")
                binding = (prob.bounds.copy(), qdot, self.robot.velocity_limit,
                           self.robot.joint_names, prob.G.copy(), prob.h.copy(),
                           # the closest pair's name, made only if the tick is asked why
                           partial(self.collision.pair_name, int(self.collision._closest[1]))
                           if prob.G.shape[0] and self.collision else "")
                t4 = time.perf_counter()
                return Tick(qdot=qdot, status=Status.DEGRADED, mode=mode, degraded_level=level,
                            residual=rk, level_residuals=tuple(res), solver=stats, h_r=h_r,
                            degraded_level_name=name, level_names=prob.level_names,
                            _binding_source=binding,
                            timings=TickTimings(t1 - t0, t2 - t1, t3 - t2, t4 - t0),
                            message=f"level {name} ({what}) met in the least-squares sense only, "
                                    f"residual {rk:.3g}", _authority_source=source)
        t4 = time.perf_counter()
        return Tick(qdot=qdot, status=Status.OK, mode=mode, level_residuals=tuple(res),
                    level_names=prob.level_names,
                    timings=TickTimings(t1 - t0, t2 - t1, t3 - t2, t4 - t0), solver=stats,
                    h_r=h_r, _authority_source=source)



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
