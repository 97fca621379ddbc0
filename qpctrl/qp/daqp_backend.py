"""DAQP's native hierarchy (the default fast path): one ``daqp.Model`` per problem structure.

DAQP solves the whole priority stack in one call: bounds are hard (sense 0), each level's rows
are soft (sense 8) with break points at the end of every level; a soft level is met in the
least-squares sense, a lower one never disturbs a higher one, and the remaining freedom goes to
``min ||x||^2`` (the LDP form, ``H = I``). ``rho_soft`` is the reciprocal weight of a soft
violation; at its default (1e-6) the equality levels are met only to ~1e-7, so we use 1e-14,
which meets them to ~1e-15. The model is kept alive and warm-started with the previous active set.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .problem import HierarchyProblem, SolveResult

__all__ = ["DaqpHierarchy"]

RHO_SOFT = 1e-14
# When a level cannot be met, the stiff 1e-14 weight can stall DAQP (exit flag 3, zero step on
# the soft level); such ticks are re-solved with DAQP's default weight, which meets the higher
# levels to ~1e-9 instead of ~1e-15 (a DEGRADED tick either way).
RHO_SOFT_DEGRADED = 1e-6


class DaqpHierarchy:
    """Strict-priority solve with DAQP's native hierarchy, warm across ticks."""

    name = "daqp"
    path = "native-hierarchy"

    def __init__(self, **settings: float) -> None:
        import daqp  # noqa: F401  (import check: a core dependency, but fail clearly)

        self._settings = {"rho_soft": RHO_SOFT, **settings}
        self._models: dict[object, Any] = {}  # daqp.Model per problem shape

    def _setup(self, problem: HierarchyProblem) -> Any:
        import daqp

        n = problem.n
        sense = self._sense(problem)
        bp = self._break_points(problem)
        problem.sync_packed()
        model = daqp.Model()
        model.setup(np.eye(n), None, problem.A, problem.packed[1].copy(), problem.packed[0].copy(),
                    sense, bp)
        model.settings = self._settings
        self._models[problem.key] = model
        return model

    @staticmethod
    def _sense(problem: HierarchyProblem) -> np.ndarray:
        sense = np.zeros(problem.n + problem.m, dtype=np.int32)
        sense[problem.n:] = 8  # soft: each level below the bounds is a least-squares level
        return sense

    @staticmethod
    def _break_points(problem: HierarchyProblem) -> np.ndarray:
        n = problem.n
        return np.array([n, *(n + e for e in problem.level_ends)], dtype=np.int32)

    def reset(self) -> None:
        """Forget every solver object (the next solve starts cold)."""
        self._models.clear()

    def solve(self, problem: HierarchyProblem) -> SolveResult:
        model: Any = self._models.get(problem.key)
        fresh = model is None
        if fresh:
            model = self._setup(problem)
        else:
            if not problem.synced:
                problem.sync_packed()
            packed = problem.packed
            model.update(A=problem.A, bupper=packed[1], blower=packed[0])
        problem.synced = False  # whoever writes b next must say so again (set_b) or be synced
        x, _, flag, info = model.solve()
        if flag <= 0 and not fresh:
            # A stale active set can fail; retry once from scratch.
            model = self._setup(problem)
            x, _, flag, info = model.solve()
        if flag != 1:
            import daqp

            iters = int(info["iterations"])
            # one-shot hierarchy (H = None, f = None) at the default weight; the kept model may
            # hold a stalled active set, so it is rebuilt at the next tick
            self._models.pop(problem.key, None)
            x, _, flag, info = daqp.solve(None, None, problem.A, problem.packed[1].copy(),
                                          problem.packed[0].copy(), self._sense(problem),
                                          self._break_points(problem), rho_soft=RHO_SOFT_DEGRADED)
            info["iterations"] += iters
        return SolveResult(x if flag > 0 else None, f"exitflag {flag}", int(info["iterations"]),
                           self.path)
