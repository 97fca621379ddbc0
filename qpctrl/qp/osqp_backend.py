"""Fast path for OSQP: one ``osqp.OSQP`` object per structure, updated in place every tick.

The hard attempt ``min 1/2 ||x||^2  s.t.  [A; I] x in [[b; lb], [b; ub]]`` with a fixed sparsity
pattern (the dense level block plus the identity), so a tick only passes new ``Ax``, ``l`` and
``u`` values to ``update`` and re-solves warm. Polishing is on, which makes OSQP exact when it
identifies the active set. Infeasible ticks fall back to the lexicographic sequence through
qpsolvers' osqp.
"""

from __future__ import annotations

import numpy as np

from .lexicographic import hard_attempt_ok
from .problem import HierarchyProblem, SolveResult
from .qpsolvers_backend import QpsolversBackend, budget_settings

__all__ = ["OsqpWarm"]


class OsqpWarm:
    """OSQP object kept alive across ticks (eps 1e-9, polish)."""

    name = "osqp"
    path = "warm"

    def __init__(self, eps_abs: float = 1e-9, eps_rel: float = 1e-9, time_limit: float = 0.01) -> None:
        import osqp  # noqa: F401

        self._settings = {"eps_abs": eps_abs, "eps_rel": eps_rel, "polishing": True,
                          "verbose": False, "warm_starting": True,
                          **budget_settings("osqp", time_limit)}
        self.feas_tol = 1e-6
        self._solvers: dict[object, tuple] = {}
        self._fallback = QpsolversBackend("osqp", time_limit)

    def reset(self) -> None:
        self._solvers.clear()

    def _make(self, problem: HierarchyProblem) -> tuple:
        import osqp
        from scipy import sparse

        n, m = problem.n, problem.m
        Ax = np.empty((n, m + 1))  # CSC data, column by column: the dense block, then the 1
        Ax[:, :m] = problem.A.T
        Ax[:, m] = 1.0
        indices = np.tile(np.arange(m + 1), (n, 1))
        indices[:, m] = m + np.arange(n)
        indptr = np.arange(0, n * (m + 1) + 1, m + 1)
        Amat = sparse.csc_matrix((Ax.ravel(), indices.ravel(), indptr), shape=(m + n, n))
        l = np.concatenate([problem.b, problem.lb])
        u = np.concatenate([problem.b, problem.ub])
        solver = osqp.OSQP()
        solver.setup(sparse.identity(n, format="csc"), np.zeros(n), Amat, l, u, **self._settings)
        entry = (solver, Ax, l, u)
        self._solvers[problem.key] = entry
        return entry

    def solve(self, problem: HierarchyProblem) -> SolveResult:
        entry = self._solvers.get(problem.key)
        if entry is None:
            solver, Ax, l, u = self._make(problem)
        else:
            solver, Ax, l, u = entry
            m = problem.m
            Ax[:, :m] = problem.A.T
            l[:m] = problem.b
            u[:m] = problem.b
            l[m:] = problem.lb
            u[m:] = problem.ub
            solver.update(Ax=Ax.ravel(), l=l, u=u)
        res = solver.solve(raise_error=False)
        iters = int(res.info.iter)
        x = None if res.x is None else np.array(res.x, dtype=float)
        if str(res.info.status).startswith("solved") and hard_attempt_ok(problem, x, self.feas_tol):
            return SolveResult(x, str(res.info.status), iters, self.path)
        self._solvers.pop(problem.key, None)
        fb = self._fallback.solve(problem)
        return SolveResult(fb.x, fb.status, iters + fb.iterations, self.path + "+lexicographic")
