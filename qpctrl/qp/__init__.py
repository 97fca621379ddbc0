"""The tick as parts (one file each): state, tasks, limits, the problem, its solve, back-ends.

:class:`TickState` (kinematics, once per tick) -> tasks (:class:`CooperativeTask`,
:class:`RedundantRateTask`) and limits (:class:`JointLimits`) -> :func:`build_problem` ->
:func:`solve` (or a kept :class:`TickSolver`). See :mod:`qpctrl.qp.problem` for the problem every
back-end solves and :mod:`qpctrl.qp.kernel` for the compiled functions behind the parts.
"""

from __future__ import annotations

from .build import build_problem, problem_for
from .collision_limit import Capsule, CollisionAvoidance
from .lexicographic import lexicographic_solve
from .limits import JointLimits
from .problem import HierarchyProblem, SolveResult, level_residuals, load_problem, save_problem
from .solvers import QP_PATHS, available_solvers, make_backend
from .solving import Solution, TickSolver, solve
from .state import TickState
from .tasks import CooperativeTask, RedundantRateTask

__all__ = ["Capsule", "CollisionAvoidance", "CooperativeTask", "HierarchyProblem", "JointLimits",
           "QP_PATHS", "RedundantRateTask", "Solution", "SolveResult", "TickSolver", "TickState",
           "available_solvers", "build_problem", "level_residuals", "lexicographic_solve",
           "load_problem", "make_backend", "problem_for", "save_problem", "solve"]
