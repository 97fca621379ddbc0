"""DAQP's native hierarchy (the default fast path): one ``daqp.Model`` per problem structure.

DAQP solves the whole priority stack in one call: bounds are hard (sense 0), each level's rows
are soft (sense 8) with break points at the end of every level; a soft level is met in the
least-squares sense, a lower one never disturbs a higher one, and the remaining freedom goes to
``min ||x||^2`` (the LDP form, ``H = I``). ``rho_soft`` is the reciprocal weight of a soft
violation; at its default (1e-6) the equality levels are met only to ~1e-7, so we use 1e-14,
which meets them to ~1e-15. The model is kept alive and warm-started with the previous active set.
"""

from __future__ import annotations

import numpy as np

from .problem import HierarchyProblem, SolveResult

__all__ = ["DaqpHierarchy"]

RHO_SOFT = 1e-14


class DaqpHierarchy:
    """Strict-priority solve with DAQP's native hierarchy, warm across ticks."""

    name = "daqp"
    path = "native-hierarchy"

    def __init__(self, **settings: float) -> None:
        import daqp  # noqa: F401  (import check: a core dependency, but fail clearly)

        self._settings = {"rho_soft": RHO_SOFT, **settings}
        self._models: dict[object, object] = {}

    def _setup(self, problem: HierarchyProblem) -> tuple:
        import daqp

        n, m = problem.n, problem.m
        sense = np.zeros(n + m, dtype=np.int32)
        sense[n:] = 8
        bp = np.array([n, *(n + e for e in problem.level_ends)], dtype=np.int32)
        problem.sync_packed()
        model = daqp.Model()
        model.setup(np.eye(n), None, problem.A, problem.packed[1].copy(), problem.packed[0].copy(),
                    sense, bp)
        model.settings = self._settings
        self._models[problem.key] = model
        return model

    def reset(self) -> None:
        """Forget every solver object (the next solve starts cold)."""
        self._models.clear()

    def solve(self, problem: HierarchyProblem) -> SolveResult:
        model = self._models.get(problem.key)
        fresh = model is None
        if fresh:
            model = self._setup(problem)
        else:
            problem.sync_packed()
            model.update(A=problem.A, bupper=problem.packed[1], blower=problem.packed[0])
        x, _, flag, info = model.solve()
        if flag <= 0 and not fresh:
            # A stale active set can fail; retry once from scratch.
            model = self._setup(problem)
            x, _, flag, info = model.solve()
        return SolveResult(x if flag > 0 else None, f"exitflag {flag}", int(info["iterations"]),
                           self.path)
