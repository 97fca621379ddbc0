"""A tick whose collision rows bind, solved exactly without a QP (Numba): the direct solve's
self-motion lines cut by the rows.

Per arm, level 1 is met exactly on the self-motion line ``x_i = J_ti^+ c_i + t_i n_i`` (see
:func:`qpctrl.qp.kernel.solve_direct`, whose per-arm minimum-norm solution and null vector,
:func:`qpctrl.qp.kernel.min_norm`, give ``x0`` and ``n``). On the two lines the bounds are an
interval of each ``t_i`` and every inequality row ``G x <= h`` (level 0, hard) a half-plane of
``(t_1, t_2)``: the feasible set is a convex polygon. The levels below are, per arm, one
redundant-axis row ``g . x_i = r_i`` (a 1-D least squares in ``t_i``) and the norm ``|x|^2 =
|x0|^2 + t_1^2 + t_2^2`` (``x0`` is orthogonal to ``n``). So the hierarchy's optimum is the
minimum of a separable, strictly convex quadratic on the polygon:

* both arms' rows with authority: ``sum (g . n_i)^2 (t_i - t*_i)^2`` (level 2 decides; its
  minimiser is unique, level 3 has nothing left);
* no redundant-axis row: ``t_1^2 + t_2^2`` (the minimum norm).

In coordinates where that quadratic is ``|s|^2`` the answer is the point of the polygon nearest
the origin: the origin itself, the foot on one edge's line, or a vertex; every candidate is
tried and the nearest feasible one kept (exact, a few hundred flops per row pair). Everything
else (one arm's row without authority, an empty polygon: level 1 out of reach beside the rows,
arms of more than 7 joints, a singular arm) returns False, and DAQP's hierarchy answers.

``@njit(cache=True)``, calling only this file's functions (see :mod:`qpctrl.qp.kernel` on
Numba's cache).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from . import kernel

__all__ = ["solve_lines", "solve_rows", "solve_with_rows"]

_jit = njit(cache=True, error_model="numpy", nogil=True)


@_jit
def _feasible(cons, k, s0, s1):
    for i in range(k):
        g0, g1, c = cons[i, 0], cons[i, 1], cons[i, 2]
        if g0 * s0 + g1 * s1 > c + 1e-12 * (1.0 + abs(c) + abs(g0 * s0) + abs(g1 * s1)):
            return False
    return True


@_jit
def solve_lines(A, packed, level_ends, x0, nv, G, h, rank_tol, x, res):
    """The hierarchy's optimum on the two self-motion lines within the bounds and ``G x <= h``.

    Args:
        A, packed, level_ends: the tick's problem (as :func:`qpctrl.qp.kernel.solve_direct`
            reads it), 14 columns; x0, nv: (2, 7) each arm's minimum-norm solution of its
            level-1 rows and its unit null vector; G (k, 14), h (k,): the inequality rows.
        x (14,), res (L,): the answer and the level residuals, written when True is returned.

    Returns False (x undefined) when the case is not one of the module's (see above).
    """
    m, n = A.shape
    b = packed[1, n:]
    lb, ub = packed[0, :n], packed[1, :n]
    t_lo, t_hi = np.empty(2), np.empty(2)
    centre, weight = np.zeros(2), np.ones(2)
    rows = 0
    for a in range(2):
        # the bounds along the line and this arm's redundant-axis row, if any (the direct
        # solve's helpers)
        ok, tl, th = kernel.line_interval(lb, ub, 7 * a, x0[a], nv[a])
        if not (ok and tl <= th):
            return False
        t_lo[a], t_hi[a] = tl, th
        found, r, gn, gx, gg = kernel.arm_level2(A, 7 * a, x0[a], nv[a])
        if found < 0:
            return False
        if found:
            if not abs(gn) > rank_tol * math.sqrt(gg):
                return False  # level 3 would decide this arm beside level 2's: DAQP
            centre[a], weight[a] = (b[r] - gx) / gn, gn * gn
        rows += found
    if rows == 1:
        return False
    # the polygon in s = sqrt(weight) (t - centre): rows (g0, g1, c) of g . s <= c
    k_max = G.shape[0] + 4
    cons = np.empty((k_max, 3))
    sq0, sq1 = math.sqrt(weight[0]), math.sqrt(weight[1])
    k = 0
    for a in range(2):
        sq = sq0 if a == 0 else sq1
        for side in range(2):
            bound = t_hi[a] if side == 0 else t_lo[a]
            if math.isinf(bound):
                continue
            sign = 1.0 if side == 0 else -1.0  # t <= hi, -t <= -lo
            cons[k, 0] = sign / sq if a == 0 else 0.0
            cons[k, 1] = sign / sq if a == 1 else 0.0
            cons[k, 2] = sign * (bound - centre[a])
            k += 1
    for r in range(G.shape[0]):
        g0 = g1 = gx = norm = 0.0
        for c in range(7):
            g0 += G[r, c] * nv[0, c]
            g1 += G[r, 7 + c] * nv[1, c]
            gx += G[r, c] * x0[0, c] + G[r, 7 + c] * x0[1, c]
            norm += G[r, c] * G[r, c] + G[r, 7 + c] * G[r, 7 + c]
        rhs = h[r] - gx - g0 * centre[0] - g1 * centre[1]
        if abs(g0) + abs(g1) <= 1e-12 * math.sqrt(norm):  # the row does not see the lines
            if rhs < -1e-12 * (1.0 + abs(h[r])):
                return False
            continue
        cons[k, 0], cons[k, 1], cons[k, 2] = g0 / sq0, g1 / sq1, rhs
        k += 1
    best, s0, s1 = np.inf, 0.0, 0.0
    if _feasible(cons, k, 0.0, 0.0):
        best = 0.0
    else:
        for i in range(k):  # the foot of the origin on each edge's line
            g0, g1, c = cons[i, 0], cons[i, 1], cons[i, 2]
            gg = g0 * g0 + g1 * g1
            f0, f1 = g0 * c / gg, g1 * c / gg
            d = f0 * f0 + f1 * f1
            if d < best and _feasible(cons, k, f0, f1):
                best, s0, s1 = d, f0, f1
        for i in range(k):  # the vertices
            for j in range(i + 1, k):
                a0, a1, ca = cons[i, 0], cons[i, 1], cons[i, 2]
                b0, b1, cb = cons[j, 0], cons[j, 1], cons[j, 2]
                det = a0 * b1 - a1 * b0
                if abs(det) <= 1e-14 * math.sqrt((a0 * a0 + a1 * a1) * (b0 * b0 + b1 * b1)):
                    continue
                v0, v1 = (ca * b1 - a1 * cb) / det, (a0 * cb - ca * b0) / det
                d = v0 * v0 + v1 * v1
                if d < best and _feasible(cons, k, v0, v1):
                    best, s0, s1 = d, v0, v1
    if not best < np.inf:
        return False  # no point of the lines within the rows: level 1 out of reach
    for a in range(2):
        t = centre[a] + (s0 / sq0 if a == 0 else s1 / sq1)
        t = min(max(t, t_lo[a]), t_hi[a])
        for c in range(7):  # the clip only removes rounding at an active bound
            x[7 * a + c] = min(max(x0[a, c] + t * nv[a, c], lb[7 * a + c]), ub[7 * a + c])
    start = 0
    for lvl in range(level_ends.shape[0]):
        s = 0.0
        for r in range(start, level_ends[lvl]):
            d = -b[r]
            for i in range(n):
                d += A[r, i] * x[i]
            s += d * d
        res[lvl] = math.sqrt(s)
        start = level_ends[lvl]
    return kernel._level1_met(b, level_ends, res)  # level 1 met, 1a and 1b (False for NaN)


@_jit
def arm_rows(A, packed, level_ends, rows, rhs):
    """Each arm's level-1 rows (the direct solve's split), rows (2, 6, 7) and rhs (2, 6):
    ``J_t1 x_1 = b_abs + b_rel / 2`` and ``J_t2 x_2 = b_abs - b_rel / 2``, with ``J_t1`` and
    ``-J_t2`` the relative rows (first when level 1 is split into 1a and 1b, else rows 6..11:
    :func:`qpctrl.qp.kernel.level1_rows`)."""
    n = A.shape[1]
    rel, ab = kernel.level1_rows(level_ends)
    for i in range(6):
        half = 0.5 * packed[1, n + rel + i]
        rhs[0, i] = packed[1, n + ab + i] + half
        rhs[1, i] = packed[1, n + ab + i] - half
        for c in range(7):
            rows[0, i, c] = A[rel + i, c]
            rows[1, i, c] = -A[rel + i, 7 + c]


@_jit
def solve_rows(A, packed, level_ends, G, h, rank_tol, x, res):
    """:func:`solve_with_rows` in one compiled call (each arm's line, then :func:`solve_lines`)."""
    rows, rhs = np.empty((2, 6, 7)), np.empty((2, 6))
    x0, nv = np.empty((2, 7)), np.empty((2, 7))
    Wt, Vt = np.empty((6, 7)), np.empty((6, 7))
    arm_rows(A, packed, level_ends, rows, rhs)
    for a in range(2):  # (the direct solve's per-arm line)
        if not kernel.min_norm_into(rows[a], rhs[a], rank_tol, x0[a], nv[a], Wt, Vt):
            return False  # a singular arm
    return solve_lines(A, packed, level_ends, x0, nv, G, h, rank_tol, x, res)


def solve_with_rows(A: np.ndarray, packed: np.ndarray, level_ends: np.ndarray, G: np.ndarray,
                    h: np.ndarray, rank_tol: float, x: np.ndarray, res: np.ndarray) -> bool:
    """The tick's problem with binding inequality rows ``G x <= h``, solved exactly on the
    self-motion lines (:func:`solve_lines`); False where DAQP's hierarchy must answer. Arms of
    7 joints (14 columns) only."""
    if A.shape[1] != 14 or G.shape[0] == 0:
        return False
    return bool(solve_rows(A, packed, level_ends, np.ascontiguousarray(G),
                            np.ascontiguousarray(h), rank_tol, x, res))


def warm_up() -> None:
    """Compile (or load from Numba's cache) the functions a binding tick calls, with the tick's
    argument types, so that no tick ever waits for the compiler (called when a
    :class:`~qpctrl.qp.CollisionAvoidance` is built)."""
    A = np.zeros((14, 14))
    A[6:12, :6] = np.eye(6)
    A[6:12, 7:13] = -np.eye(6)
    A[12, 6], A[13, 13] = 1.0, 1.0
    packed = np.zeros((2, 28))
    packed[0, :14], packed[1, :14] = -1.0, 1.0
    x, res = np.empty(14), np.empty(2)
    solve_with_rows(A, packed, np.array([12, 14], dtype=np.int64), np.ones((1, 14)),
                    np.zeros(1), 1e-9, x, res)
