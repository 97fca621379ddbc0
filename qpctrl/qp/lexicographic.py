"""Generic strict priorities as a sequence of QPs, for solvers without a native hierarchy.

First the *hard* attempt: ``min ||x||^2`` with every level as equality rows and the bounds. When it
is feasible its solution *is* the lexicographic optimum (every level is met exactly, and among those
points it has minimum norm), so the common tick costs one QP. When it is not, the sequence runs:

    for k = 1..L:  x_k = argmin ||A_k x - b_k||^2 + delta ||x||^2
                        s.t.  lb <= x <= ub,  |A_i x - t_i| <= tau  for every i < k
                   t_k = A_k x_k                       (the optimal value of A_k x is unique)
    finally:       argmin ||x||^2  s.t. the same bands for every level

``tau`` is a band that keeps each later QP feasible despite the solver's own tolerance, and
``delta`` a small regularisation that keeps the Hessian positive definite (quadprog needs it);
both are per back-end.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .problem import HierarchyProblem

__all__ = ["QpFunction", "lexicographic_solve", "hard_attempt_ok"]

# qp(P, q, G, h, A, b, lb, ub) -> (x or None, iterations): minimise 1/2 x'Px + q'x.
QpFunction = Callable[..., tuple[np.ndarray | None, int]]


def hard_attempt_ok(problem: HierarchyProblem, x: np.ndarray | None, feas_tol: float) -> bool:
    """True if ``x`` meets every equality row and the bounds within ``feas_tol``."""
    if x is None or not np.all(np.isfinite(x)):
        return False
    if np.any(x < problem.lb - feas_tol) or np.any(x > problem.ub + feas_tol):
        return False
    r = problem.A @ x - problem.b
    return bool(np.max(np.abs(r), initial=0.0) <= feas_tol)


def lexicographic_solve(problem: HierarchyProblem, qp: QpFunction, tau: float,
                        delta: float) -> tuple[np.ndarray | None, int]:
    """The sequence of QPs above; returns ``(x or None, total iterations)``."""
    n = problem.n
    eye = np.eye(n)
    G_rows: list[np.ndarray] = []
    h_rows: list[np.ndarray] = []
    iters = 0
    for k in range(len(problem.level_ends)):
        Ak, bk = problem.level(k)
        P = Ak.T @ Ak + delta * eye
        q = -(Ak.T @ bk)
        G = np.vstack(G_rows) if G_rows else None
        h = np.concatenate(h_rows) if h_rows else None
        x, it = qp(P, q, G, h, None, None, problem.lb, problem.ub)
        iters += it
        if x is None:
            return None, iters
        t = Ak @ x
        G_rows += [Ak, -Ak]
        h_rows += [t + tau, -(t - tau)]
    x_last = x
    x, it = qp(eye, np.zeros(n), np.vstack(G_rows) if G_rows else None,
               np.concatenate(h_rows) if h_rows else None, None, None, problem.lb, problem.ub)
    # If the min-norm step fails (bands too tight for the solver), the last level's optimum still
    # meets every level: return it rather than nothing.
    return (x if x is not None else x_last), iters + it
