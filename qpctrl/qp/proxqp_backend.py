"""Fast path for proxsuite: a dense ``proxqp.dense.QP`` object per structure, warm-started.

The object holds the hard attempt ``min 1/2 ||x||^2  s.t.  A x = b,  lb <= x <= ub`` (box
constraints); each tick updates ``A, b, l_box, u_box`` and solves from the previous primal-dual
result. When that QP is infeasible (a level cannot be met within the bounds) the tick falls back
to the lexicographic sequence through qpsolvers' proxqp.

Trap (proxsuite 0.8.0): choosing ``WARM_START_WITH_PREVIOUS_RESULT`` after ``init`` but before the
first ``solve`` segfaults; we set it before ``init``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .lexicographic import hard_attempt_ok
from .problem import HierarchyProblem, SolveResult
from .qpsolvers_backend import QpsolversBackend, budget_settings

__all__ = ["ProxqpWarm"]


class ProxqpWarm:
    """proxsuite dense QP kept alive across ticks (eps_abs 1e-9 by default)."""

    name = "proxqp"
    path = "warm"

    def __init__(self, eps_abs: float = 1e-9, eps_rel: float = 0.0, time_limit: float = 0.01) -> None:
        import proxsuite

        self._px = proxsuite.proxqp
        self.eps_abs, self.eps_rel = eps_abs, eps_rel
        self.feas_tol = max(100 * eps_abs, 1e-7)
        self._limits = budget_settings("proxqp", time_limit)
        self._qps: dict[object, Any] = {}  # proxsuite dense QP per problem shape
        self._fallback = QpsolversBackend("proxqp", time_limit)

    def reset(self) -> None:
        self._qps.clear()

    def _make(self, problem: HierarchyProblem):
        px = self._px
        n, m = problem.n, problem.m
        qp = px.dense.QP(n, m, 0, True)
        qp.settings.eps_abs = self.eps_abs
        qp.settings.eps_rel = self.eps_rel
        qp.settings.verbose = False
        qp.settings.max_iter = self._limits["max_iter"]
        qp.settings.max_iter_in = self._limits["max_iter_in"]
        qp.settings.initial_guess = px.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        qp.init(np.eye(n), np.zeros(n), problem.A, problem.b, None, None, None,
                problem.lb, problem.ub)
        self._qps[problem.key] = qp
        return qp

    def solve(self, problem: HierarchyProblem) -> SolveResult:
        qp = self._qps.get(problem.key)
        if qp is None:
            qp = self._make(problem)
        else:
            qp.update(A=problem.A, b=problem.b, l_box=problem.lb, u_box=problem.ub)
        qp.solve()
        res = qp.results
        iters = int(res.info.iter)
        solved = res.info.status == self._px.PROXQP_SOLVED
        x = res.x.copy()
        if solved and hard_attempt_ok(problem, x, self.feas_tol):
            return SolveResult(x, "solved", iters, self.path)
        # Infeasible (or lost): drop the object so the next tick re-initialises cleanly.
        del self._qps[problem.key]
        fb = self._fallback.solve(problem)
        return SolveResult(fb.x, fb.status, iters + fb.iterations, self.path + "+lexicographic")
