"""``solve(problem, backend)``: the strict-priority problem of a tick, solved exactly and safely.

The order of attempts (each one exact where it answers):

1. the direct solve (:func:`qpctrl.qp.kernel.solve_direct`): the hierarchy's optimum whenever
   level 1 can be met within the bounds and no arm is singular;
2. level 1 out of reach: two stages (:func:`qpctrl.qp.kernel.solve_degraded`), level 1's own
   optimum within the bounds (:func:`~qpctrl.qp.kernel.level1_optimum`: level 1a's, the grasp's
   relative rows, then level 1b's, the object's absolute rows, inside 1a's optimal set), then the
   hierarchy inside it with level 1's targets replaced by ``A_1 x*``, by the direct solve or else
   the back-end (which sees 1a and 1b as two levels of its own hierarchy);
3. the back-end (a singular arm, or ``direct=False``), within its time budget; an exception, a
   time-out or a non-finite answer is a failed solve, and DAQP's hierarchy and then the compiled
   path answer instead. No external solver is given an entry beyond ``MAX_ENTRY``.

The answer is finite and within the bounds, or ``finite`` is False (nothing answered).
"""


import logging
import math
from typing import Any, NamedTuple

import numpy as np

from . import kernel, rows_kernel
from .problem import HierarchyProblem, SolveResult
from .solvers import make_backend

__all__ = ["TickSolver", "Solution", "solve", "MAX_ENTRY", "RANK_TOL", "DIRECT"]

log = logging.getLogger("qpctrl")

# the direct solve: a row closer than this (relative to its norm) to the span of the rows above it
# counts as dependent, and the tick goes to the back-end, which handles rank deficiency
RANK_TOL = 1e-9
# no external solver is given a problem with an entry beyond this (the compiled paths take any
# finite value; OSQP raises above 1e30, and scaling that far loses every digit of the answer)
MAX_ENTRY = 1e12
# the outcome of a tick the direct solve answered (one shared instance: the common tick)
DIRECT = SolveResult(None, "ok", 0, "direct")
_DEGRADED_DIRECT = SolveResult(None, "ok", 0, "direct+bounded-lsq")
ROWS_DIRECT = SolveResult(None, "ok", 0, "inequality-rows")  # rows_kernel answered


class Solution(NamedTuple):
    """A solved problem: ``qdot`` (n,) clipped into the bounds, each level's residual, the
    back-end's outcome (:class:`SolveResult`, ``path`` says which attempt answered) and whether
    the answer is finite (False: nothing answered, ``qdot`` is undefined)."""

    qdot: np.ndarray
    residuals: np.ndarray
    result: SolveResult
    finite: bool


def _level_residual(A: np.ndarray, b: np.ndarray, m: int, x: np.ndarray) -> float:
    """``||A[:m] x - b[:m]||``."""
    r = A[:m] @ x - b[:m]
    return math.sqrt(float(r @ r))


def _level1_end(ends: np.ndarray) -> tuple[int, int]:
    """(how many levels the cooperative rows take: 2 for 1a, 1b or 1; their end row)."""
    k1 = 2 if len(ends) >= 2 and ends[0] == 6 and ends[1] == 12 else 1
    return k1, int(ends[k1 - 1])


def _no_worse(A: np.ndarray, b: np.ndarray, ends: np.ndarray, k1: int, x: np.ndarray,
              ref: np.ndarray) -> bool:
    """Whether ``x`` meets each of level 1's levels (1a, 1b) as well as ``ref`` does, to rounding."""
    start = 0
    for k in range(k1):
        end = int(ends[k])
        rx = A[start:end] @ x - b[start:end]
        rr = A[start:end] @ ref - b[start:end]
        if math.sqrt(float(rx @ rx)) > (1.0 + 1e-10) * math.sqrt(float(rr @ rr)) + 1e-14:
            return False
        start = end
    return True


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


class TickSolver:
    """The attempts above, with what they keep between ticks (warm back-ends, the last degraded
    tick's active set).

    Args:
        backend: a back-end object (``solve(problem) -> SolveResult``, ``reset()``), see
            :func:`qpctrl.qp.solvers.make_backend`.
        direct: try the direct solve first (False: the back-end answers every tick).
        degraded_tol: a level-1 residual above this counts as not met [m/s, rad/s].
        time_limit: the budget of the DAQP fall-back's solve [s].
        degraded_damping: the damping of an unreachable level 1b, relative to its rms column
            norm (dimensionless; 0: its exact bounded least squares; see
            :func:`qpctrl.qp.kernel.level1_optimum`).
    """

    def __init__(self, backend: Any, direct: bool = True, degraded_tol: float = 1e-5,
                 time_limit: float = 0.01, degraded_damping: float = 0.0) -> None:
        self.backend = backend
        self.degraded_damping = float(degraded_damping)
        self.direct_solve = direct
        self.degraded_tol = degraded_tol
        self.time_limit = time_limit
        self.name = str(getattr(backend, "name", type(backend).__name__))
        self._fallback: Any = None  # DAQP, built when the back-end first fails
        # the bounds binding at the last degraded tick's level-1 optimum (warm start)
        self._active_set = np.zeros((2, 14), dtype=np.int8)  # levels 1a, 1b
        self._warm_active_set = False

    def reset(self) -> None:
        """Forget the warm starts (the back-ends' and the active set)."""
        self.backend.reset()
        if self._fallback is not None:
            self._fallback.reset()
        self._warm_active_set = False

    def solve(self, prob: HierarchyProblem, ends: np.ndarray | None = None
              ) -> tuple[np.ndarray, np.ndarray, SolveResult, bool]:
        """Solve ``prob`` (its ``packed`` rows in sync, as :func:`build_problem` leaves them).

        Returns the fields of a :class:`Solution` as a plain tuple (cheaper, every tick).
        """
        if ends is None:
            ends = np.array(prob.level_ends, dtype=np.int64)
        qdot, res = np.empty(prob.n), np.empty(len(ends))
        direct = bool(self.direct_solve) and kernel.solve_direct(prob.A, prob.packed, ends,
                                                                 RANK_TOL, qdot, res)
        return self.solve_after_direct(prob, ends, qdot, res, direct)

    def solve_after_direct(self, prob: HierarchyProblem, ends: np.ndarray, qdot: np.ndarray,
                           res: np.ndarray, direct: bool
                           ) -> tuple[np.ndarray, np.ndarray, SolveResult, bool]:
        """The rest of :meth:`solve` after its first attempt, the direct solve, made by the
        caller into ``qdot``, ``res`` (``direct``: whether it answered; False also when
        :attr:`direct_solve` is off); the common tick's one compiled call
        (:mod:`qpctrl.qp.tick_kernel`) makes it itself."""
        if direct:
            result, finite = DIRECT, True
        else:
            if self._active_set.shape[1] != prob.n:
                self._active_set = np.zeros((2, prob.n), dtype=np.int8)
            result, finite = self._solve_declined(prob, ends, qdot, res)
        if prob.G.shape[0] and (not finite or (prob.G @ qdot > prob.h + 1e-12).any()):
            # an inequality row binds: the answer without it is not the optimum with it
            result, finite = self._solve_with_rows(prob, ends, qdot, res)
        return qdot, res, result, finite

    def _solve_with_rows(self, prob: HierarchyProblem, ends: np.ndarray, qdot: np.ndarray,
                         res: np.ndarray) -> tuple[SolveResult, bool]:
        """The inequality rows hard beside the bounds (level 0): exactly on the self-motion
        lines (:func:`qpctrl.qp.rows_kernel.solve_with_rows`), else DAQP's hierarchy."""
        if rows_kernel.solve_with_rows(prob.A, prob.packed, ends, prob.G, prob.h, RANK_TOL, qdot,
                                       res):
            return ROWS_DIRECT, True
        import daqp

        n, k = prob.n, prob.G.shape[0]
        A = np.vstack([prob.G, prob.A])
        upper = np.concatenate([prob.ub, prob.h, prob.b])
        lower = np.concatenate([prob.lb, np.full(k, -1e30), prob.b])
        sense = np.zeros(n + k + prob.m, dtype=np.int32)
        sense[n + k:] = 8  # the levels below are soft, in order
        breaks = np.array([n + k, *(n + k + e for e in prob.level_ends)], dtype=np.int32)
        model = daqp.Model()
        model.setup(np.eye(n), None, A, upper, lower, sense, breaks)
        model.settings = {"rho_soft": 1e-14}
        x, _, flag, info = model.solve()
        if flag <= 0:
            log.warning("qpctrl: the collision rows' solve failed (DAQP exit flag %d)", flag)
            return SolveResult(None, f"exitflag {flag}", int(info["iterations"]),
                               "inequality-rows"), False
        x = np.asarray(x, dtype=float)
        # the inequality rows are hard: keep the answer inside them to rounding
        finite = kernel.finish(prob.A, prob.packed, ends, x, qdot, res)
        return SolveResult(x, f"exitflag {flag}", int(info["iterations"]), "inequality-rows"), finite

    def _solve_declined(self, prob: HierarchyProblem, ends: np.ndarray, qdot: np.ndarray,
                        res: np.ndarray) -> tuple[SolveResult, bool]:
        """A tick the direct solve declined (or that it was not asked to solve).

        Level 1 out of reach within the bounds is solved in two stages, so that the priorities
        stay strict: first its own optimum within the bounds, lexicographically: level 1a's
        ``min ||A_1a x - b_1a||``, then level 1b's inside it
        (:func:`qpctrl.qp.kernel.level1_optimum`, exact), then the whole hierarchy with level 1's
        targets replaced by ``A_1 x*``, which is reachable, so that the lower levels are optimised
        only inside level 1's optimal set. Every other tick (a singular arm, or
        ``direct_solve=False``) goes to the back-end, which gets the same second stage if its
        answer leaves level 1 unmet. The residuals reported are those of the original targets.
        """
        A, packed, n = prob.A, prob.packed, prob.n
        k1, m1 = _level1_end(ends)
        direct = self.direct_solve
        staged = None
        if direct:  # both stages in one compiled call when the direct solve takes the second
            x1 = np.empty(n)
            done = kernel.solve_degraded(A, packed, ends, RANK_TOL, x1, self._active_set,
                                         self._warm_active_set, qdot, res, self.degraded_damping)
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
                if kernel.solve_direct(A, packed, ends, RANK_TOL, qdot, res):
                    return SolveResult(None, result.status, 0, "fallback-direct"), True
                staged, direct = self._level1_optimum(prob, m1), True
                if staged is None:
                    return result, False
            elif max(res[:k1]) <= self.degraded_tol:
                return self._polished(prob, ends, result, qdot, res), True
            else:
                staged = self._level1_optimum(prob, m1)
                if staged is None:
                    return result, True
        x1, steps = staged
        targets = packed[:, n:n + m1].copy()
        packed[:, n:n + m1] = A[:m1] @ x1  # both rows: DAQP's lower and upper bounds
        x: np.ndarray | None
        try:
            if direct and kernel.solve_direct(A, packed, ends, RANK_TOL, qdot, res):
                result, x = SolveResult(None, "ok", steps, "direct+bounded-lsq"), qdot.copy()
            else:
                result = self._solve_backend(prob)
                x = None if result.x is None else np.clip(result.x, prob.lb, prob.ub)
                if x is not None:
                    x = _onto_level1(A[:m1], A[:m1] @ x1, prob.lb, prob.ub, x)
                if x is not None and not _no_worse(A, targets[1], ends, k1, x, x1):
                    x = None  # the back-end's tolerance lost level 1's optimum: keep x1
                if x is None:  # level 1's optimum alone: still strictly prioritised, bounds exact
                    result, x = SolveResult(None, result.status, steps, "bounded-lsq"), x1
                else:
                    result = SolveResult(x, result.status, result.iterations,
                                         result.path + "+bounded-lsq")
        finally:
            packed[:, n:n + m1] = targets
        return result, kernel.finish(A, packed, ends, np.asarray(x, dtype=float), qdot, res)

    def _polished(self, prob: HierarchyProblem, ends: np.ndarray, result: SolveResult,
                  qdot: np.ndarray, res: np.ndarray) -> SolveResult:
        """The back-end's answer ``qdot`` (level 1 met to its tolerance, ~1e-7 for DAQP's soft
        levels) moved onto level 1 exactly by the least change of its free variables
        (:func:`_onto_level1`), kept when that stays within the bounds and lowers level 1's
        residual; ``qdot`` and ``res`` are updated in place."""
        A, packed, n = prob.A, prob.packed, prob.n
        k1, m1 = _level1_end(ends)
        r1 = math.sqrt(float(res[:k1] @ res[:k1]))
        if r1 <= 1e-12 * (1.0 + float(np.max(np.abs(packed[1, n:n + m1])))):
            return result
        x = _onto_level1(A[:m1], packed[1, n:n + m1], prob.lb, prob.ub, qdot)
        if x is None:
            return result
        trial, trial_res = np.empty(n), np.empty_like(res)
        if kernel.finish(A, packed, ends, x, trial, trial_res) and \
                math.sqrt(float(trial_res[:k1] @ trial_res[:k1])) < r1:
            qdot[:], res[:] = trial, trial_res
            return SolveResult(result.x, result.status, result.iterations, result.path + "+polish")
        return result

    def _level1_optimum(self, prob: HierarchyProblem, m1: int) -> tuple[np.ndarray, int] | None:
        """Level 1's optimum within the bounds (1a, then 1b inside it), or None if level 1 is
        reachable (or no answer)."""
        A1, b1 = prob.A[:m1], prob.b[:m1]
        x1, side = np.empty(prob.n), self._active_set
        ends = np.array(prob.level_ends, dtype=np.int64)
        steps = kernel.level1_optimum(prob.A, np.ascontiguousarray(prob.b), ends, prob.lb, prob.ub,
                                      x1, side, self._warm_active_set, self.degraded_damping)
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

        A problem whose entries exceed what the external solvers handle (``MAX_ENTRY``) is not
        passed to them; the caller's fall-back answers it.
        """
        backend = self.backend if backend is None else backend
        path = getattr(backend, "path", "back-end")
        biggest = max(float(np.max(np.abs(prob.A))), float(np.max(np.abs(prob.packed))))
        if not biggest <= MAX_ENTRY:
            return SolveResult(None, f"not passed to {backend.name}: an entry of {biggest:.3g} "
                               f"exceeds {MAX_ENTRY:.0e}", 0, path)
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
        if result.x is not None or getattr(self.backend, "name", "") == "daqp":
            return result
        fb = self._call_backend(prob, self._fallback_backend())
        return SolveResult(fb.x, f"{self.name}: {result.status}", result.iterations +
                           fb.iterations, "fallback-" + fb.path)

    def _fallback_backend(self) -> Any:
        if self._fallback is None:
            self._fallback = make_backend("daqp", "fast", self.time_limit)
        return self._fallback



def solve(problem: HierarchyProblem, backend: Any = "daqp", direct: bool = True,
          degraded_tol: float = 1e-5, degraded_damping: float = 0.0) -> Solution:
    """Solve one problem (a replay, a test) the way a :class:`~qpctrl.Controller` tick does.

    Args:
        problem: e.g. :func:`qpctrl.qp.build.build_problem`'s or :func:`load_problem`'s.
        backend: a solver name (:func:`qpctrl.available_solvers`) or a back-end object.
        direct: try the direct solve first.
        degraded_tol, degraded_damping: see :class:`TickSolver` (a Controller's default damping
            is :class:`~qpctrl.params.ControllerParams`'s ``degraded_damping``).
    """
    if isinstance(backend, str):
        backend = make_backend(backend)
    if not problem.synced:
        problem.sync_packed()
    return Solution(*TickSolver(backend, direct, degraded_tol,
                                degraded_damping=degraded_damping).solve(problem))
