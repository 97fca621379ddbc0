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
# the soft level); such ticks are solved with DAQP's default weight, which meets the higher
# levels to ~1e-9 instead of ~1e-15 (a DEGRADED tick either way).
RHO_SOFT_DEGRADED = 1e-6
_OPTIMAL, _SOFT_OPTIMAL = 1, 2  # DAQP exit flags: every soft row met / some soft row violated


class DaqpHierarchy:
    """Strict-priority solve with DAQP's native hierarchy, warm across ticks.

    Two models per problem structure stay alive: the stiff one (``rho_soft`` 1e-14) and one at
    the default weight for degraded ticks. While ticks keep degrading (an operator holding a
    rate the limits do not allow), the degraded model is tried first; as soon as it meets every
    level, the tick is solved again with the stiff model, so OK ticks are always exact.
    """

    name = "daqp"
    path = "native-hierarchy"

    def __init__(self, **settings: float) -> None:
        import daqp  # noqa: F401  (import check: a core dependency, but fail clearly)

        self._settings = {"rho_soft": RHO_SOFT, **settings}
        self._models: dict[object, Any] = {}  # daqp.Model per (problem shape, weight)
        self._degrading: set[object] = set()  # problem shapes whose last tick degraded

    def _setup(self, problem: HierarchyProblem, stiff: bool) -> Any:
        import daqp

        n = problem.n
        problem.sync_packed()
        model = daqp.Model()
        model.setup(np.eye(n), None, problem.A, problem.packed[1].copy(), problem.packed[0].copy(),
                    self._sense(problem), self._break_points(problem))
        model.settings = self._settings if stiff else {**self._settings,
                                                        "rho_soft": RHO_SOFT_DEGRADED}
        self._models[(problem.key, stiff)] = model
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
        self._degrading.clear()

    def _run(self, problem: HierarchyProblem, stiff: bool) -> tuple[Any, int, int]:
        """Solve with the kept model of this weight (warm), once more cold if that fails."""
        model: Any = self._models.get((problem.key, stiff))
        fresh = model is None
        if fresh:
            model = self._setup(problem, stiff)
        else:
            packed = problem.packed
            model.update(A=problem.A, bupper=packed[1], blower=packed[0])
        x, _, flag, info = model.solve()
        iters = int(info["iterations"])
        if flag <= 0 and not fresh:  # a stale active set can fail; retry once from scratch
            x, _, flag, info = self._setup(problem, stiff).solve()
            iters += int(info["iterations"])
        if flag <= 0 or flag > _SOFT_OPTIMAL:  # a stalled model: rebuilt at its next use
            self._models.pop((problem.key, stiff), None)
        return x, flag, iters

    def solve(self, problem: HierarchyProblem) -> SolveResult:
        if not problem.synced:
            problem.sync_packed()
        problem.synced = False  # whoever writes b next must say so again, or it is synced
        key, iters = problem.key, 0
        if key in self._degrading:
            x, flag, iters = self._run(problem, stiff=False)
            if flag == _SOFT_OPTIMAL:
                return SolveResult(x, f"exitflag {flag}", iters, self.path)
            self._degrading.discard(key)  # every level met again (or a failure): the stiff model
        x, flag, n = self._run(problem, stiff=True)
        iters += n
        if flag != _OPTIMAL:
            self._degrading.add(key)
            x, flag, n = self._run(problem, stiff=False)
            iters += n
        return SolveResult(x if flag > 0 else None, f"exitflag {flag}", iters, self.path)
