"""Task rows, limits, the strict-priority solve and its back-ends (one file each).

See :mod:`qpctrl.qp.problem` for the problem every back-end solves.
"""

from __future__ import annotations

from .lexicographic import lexicographic_solve
from .limits import VelocityBounds
from .problem import HierarchyProblem, SolveResult, level_residuals, load_problem, save_problem
from .solvers import QP_PATHS, available_solvers, make_backend

__all__ = ["HierarchyProblem", "QP_PATHS", "SolveResult", "VelocityBounds", "available_solvers",
           "level_residuals", "lexicographic_solve", "load_problem", "make_backend", "save_problem"]
