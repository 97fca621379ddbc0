"""The generic path: any installed qpsolvers back-end, one ``qpsolvers.solve_qp`` per QP.

The hard attempt (every level as equalities, one QP) runs first; the lexicographic sequence of
:mod:`qpctrl.qp.lexicographic` runs only when it is infeasible. qpsolvers passes a primal initial
guess only, so this path does not warm-start.
"""

from __future__ import annotations

import time
import warnings
from typing import Any

import numpy as np

from .lexicographic import hard_attempt_ok, lexicographic_solve
from .problem import HierarchyProblem, SolveResult

__all__ = ["QpsolversBackend", "SOLVER_SETTINGS", "budget_settings"]

# Tightened settings so that the generic path is accurate (see tests/test_qp_backends.py).
SOLVER_SETTINGS: dict[str, dict[str, object]] = {
    "osqp": {"eps_abs": 1e-10, "eps_rel": 1e-10, "polishing": True, "max_iter": 100000,
             "verbose": False},
    "proxqp": {"eps_abs": 1e-10, "eps_rel": 0.0},
    "clarabel": {"tol_gap_abs": 1e-12, "tol_gap_rel": 1e-12, "tol_feas": 1e-12},
    "piqp": {"eps_abs": 1e-11, "eps_rel": 1e-11},
}

LEX_SETTINGS: dict[str, dict[str, object]] = {"proxqp": {}}

# (feasibility tolerance of the hard attempt, band tau, regularisation delta) per solver.
TOLERANCES: dict[str, tuple[float, float, float]] = {
    "osqp": (1e-6, 1e-6, 1e-9),
    "proxqp": (1e-7, 1e-7, 1e-9),
}
DEFAULT_TOLERANCES = (1e-8, 1e-9, 1e-10)


def budget_settings(name: str, time_limit: float) -> dict[str, Any]:
    """Iteration and time limits that keep one QP of solver ``name`` within ``time_limit`` [s].

    Without them one tick was measured to take 41-80 s in proxqp (a configuration at a limit
    corner, level 1 out of reach) and clarabel to iterate until its default 200 iterations on
    problems it then called infeasible. The limits are generous for a 14-variable QP: an answer
    cut short is a failed solve, which the controller's fall-back answers.
    """
    if name == "osqp":
        return {"time_limit": time_limit, "max_iter": 20000}
    if name == "clarabel":
        return {"time_limit": time_limit, "max_iter": 100}
    if name == "proxqp":
        return {"max_iter": 1000, "max_iter_in": 100}
    if name == "piqp":
        return {"max_iter": 100}
    return {}


class QpsolversBackend:
    """Strict priorities through ``qpsolvers.solve_qp(..., solver=name)``."""

    path = "generic"

    def __init__(self, name: str, time_limit: float = 0.01, **settings: object) -> None:
        import qpsolvers

        self.name = name
        self.time_limit = time_limit  # [s] for the whole tick (every QP of the sequence)
        self._solve_qp = qpsolvers.solve_qp
        budget = budget_settings(name, time_limit)
        self._settings: dict[str, Any] = {**SOLVER_SETTINGS.get(name, {}), **budget, **settings}
        # The sequence's bands are tight; proxqp fails them at the tightened settings above.
        self._lex_settings: dict[str, Any] = {**LEX_SETTINGS.get(name, self._settings), **budget,
                                              **settings}
        self._deadline = float("inf")
        self._sparse = name in qpsolvers.sparse_solvers and name not in qpsolvers.dense_solvers
        from scipy import sparse

        self._csc = sparse.csc_matrix
        self.feas_tol, self.tau, self.delta = TOLERANCES.get(name, DEFAULT_TOLERANCES)
        self._eye = np.eye(14)
        self._zero = np.zeros(14)

    def reset(self) -> None:
        """Nothing is kept across ticks on this path."""

    def _qp(self, P, q, G, h, A, b, lb, ub, lex: bool = False) -> tuple[np.ndarray | None, int]:
        settings = self._lex_settings if lex else self._settings
        if time.perf_counter() > self._deadline:  # the tick's budget is spent: a failed solve
            return None, 0
        if self._sparse:  # what these solvers take, built here rather than converted with a warning
            P, G, A = (None if M is None else self._csc(M) for M in (P, G, A))
        try:
            with warnings.catch_warnings():  # a solver's exit status is reported by the tick
                warnings.simplefilter("ignore", UserWarning)
                x = self._solve_qp(P, q, G, h, A, b, lb, ub, solver=self.name, **settings)
        except Exception:  # noqa: BLE001 - a back-end error is a failed solve, reported upstream
            return None, 0
        if x is None or not np.all(np.isfinite(x)):
            return None, 0
        return np.asarray(x, dtype=float), 0

    def _qp_lex(self, P, q, G, h, A, b, lb, ub) -> tuple[np.ndarray | None, int]:
        return self._qp(P, q, G, h, A, b, lb, ub, lex=True)

    def solve(self, problem: HierarchyProblem) -> SolveResult:
        self._deadline = time.perf_counter() + self.time_limit
        n = problem.n
        eye = self._eye if n == 14 else np.eye(n)
        zero = self._zero if n == 14 else np.zeros(n)
        x, _ = self._qp(eye, zero, None, None, problem.A, problem.b, problem.lb, problem.ub)
        if hard_attempt_ok(problem, x, self.feas_tol):
            return SolveResult(x, "solved", 0, self.path)
        x, it = lexicographic_solve(problem, self._qp_lex, self.tau, self.delta)
        status = "solved" if x is not None else "failed"
        return SolveResult(x, status, it, self.path + "+lexicographic")
