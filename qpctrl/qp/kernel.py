"""The compiled hot path of a tick (Numba): each task's rows, the bounds, and the solves.

Each task and limit of :mod:`qpctrl.qp` writes its part of the strict-priority problem of
:mod:`qpctrl.qp.problem` through its own function here: :func:`cooperative_rows` (level 1, see
:mod:`qpctrl.qp.tasks`) and :func:`write_bounds` (level 0, see :mod:`qpctrl.qp.limits`);
:func:`qpctrl.cooperative.tip_wrenches_from_sensors` calls :func:`tip_wrenches` too.
:func:`solve_direct` then tries the exact solution of the hierarchy without a QP. Everything
decouples per arm (the cooperative rows into each arm's tip-Jacobian rows, the bounds, the
redundant-axis row, the norm), and per arm level 1 is met exactly on the self-motion line

    x_i = J_ti^+ c_i + t n_i          (n_i: the unit null vector; the paper's eq. 8 form)

computed from a Householder QR of ``J_ti^T``. The bounds cut the line to an interval of t; the
redundant-axis rate picks t (a 1-D least squares problem, its optimum clipped to the interval)
and, without one, the minimum norm does (t closest to 0). That is the hierarchy's optimum with
the bounds, exactly, whenever level 1 can be met within them: a saturated S3 rate included.
When level 1 is out of reach, :func:`solve_degraded` first finds its own optimum within the
bounds (:func:`bounded_lsq`) and then runs the direct solve inside it. A singular arm goes to
the QP back-end (see :mod:`qpctrl.qp.solving`).

All functions are ``@njit(cache=True)``: the first call compiles them (~15 s, once per
installation; :class:`qpctrl.Controller` makes that call when it is built, never in a tick),
later processes load Numba's cache (~0.5 s). Buffers are float64 and C-contiguous unless the
argument says otherwise; rotations inside the state buffer are row-major 3 x 3. The functions
never raise: a non-finite result is left for the caller's checks. They live in one module on
purpose: Numba's cache of a function is invalidated only by changes to its own source file, so
a kernel calling into another module could run stale code after an edit there.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["STATE_SIZE", "PARAMS", "cooperative_rows", "write_bounds", "solve_direct", "solve_degraded",
           "min_norm", "bounded_lsq", "bounded_lsq_eq", "braking_speed", "level1_optimum", "level1_rows",
           "level1_count", "finish", "log3", "exp3", "tip_wrenches", "is_cached"]

_jit = njit(cache=True, error_model="numpy", nogil=True)

# The cooperative task's state buffer (float64), see qpctrl.qp.tasks.CooperativeTask.
P_REF, R_REF, D_REF, R21_REF, HAS_REF = 0, 3, 12, 15, 24  # references (HAS_REF: 1.0 when set)
P_A, R_A, E_ERR, H_R, P_TIP = 25, 28, 37, 49, 55  # outputs of the last tick: p_a, R_a, e, h_r, tips
STATE_SIZE = 61

# The parameter vector (float64), in this order.
#   kp [1/s], dt [s], pose-error caps [m, rad], tool mass [kg] and centre of mass [m], the F/T
#   sign, gravity (3,) [m/s^2], and the bound scale gamma / dt [1/s] (see write_bounds).
PARAMS = ("kp", "dt", "max_p", "max_r", "tool_mass", "tool_com", "sensor_sign", "gx", "gy", "gz",
          "bound_scale")
KP, DT, MAX_P, MAX_R, TOOL_MASS, TOOL_COM, SENSOR_SIGN, GX, GY, GZ, BOUND_SCALE = range(len(PARAMS))


def is_cached() -> bool:
    """Best effort: whether Numba's cache already holds the tick's kernels (no compile ahead).

    True when unknown (Numba's cache internals moved): it only decides whether to say that the
    first :class:`qpctrl.Controller` will take ~15 s to compile them.
    """
    try:
        import os

        return os.path.exists(cooperative_rows._cache._cache_file._index_path)  # type: ignore[attr-defined]
    except AttributeError:  # pragma: no cover (another Numba)
        return True


# -- SO(3) -----------------------------------------------------------------------------------------

@_jit
def log3(R, w):
    """Rotation vector w (3,) of a rotation matrix R (3, 3) [rad], accurate near 0 and near pi."""
    v0, v1, v2 = R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]  # 2 sin(t) axis
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    s = 0.5 * math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
    theta = math.atan2(s, c)
    if c >= 0.0:  # theta <= pi / 2
        # theta / (2 sin theta), with its series where sin(theta) ~ theta ~ 0
        f = 0.5 * theta / s if s > 1e-6 else 0.5 + theta * theta / 12.0
        w[0], w[1], w[2] = f * v0, f * v1, f * v2
        return
    # theta > pi / 2, where v loses precision as sin(theta) -> 0: the axis from the symmetric
    # part, R + R^T = 2 c I + 2 (1 - c) a a^T, and its sign from v
    k = 0
    if R[1, 1] > R[k, k]:
        k = 1
    if R[2, 2] > R[k, k]:
        k = 2
    one_c = 1.0 - c
    ak = math.sqrt(max((R[k, k] - c) / one_c, 0.0))
    a = np.empty(3)
    for i in range(3):
        a[i] = ak if i == k else 0.5 * (R[i, k] + R[k, i]) / (one_c * ak)
    if a[0] * v0 + a[1] * v1 + a[2] * v2 < 0.0:  # the sign of sin(theta) a
        ak = -1.0
    else:
        ak = 1.0
    n = math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
    for i in range(3):
        w[i] = ak * theta * a[i] / n


@_jit
def exp3(w0, w1, w2, R):
    """Rotation matrix R (3, 3) of the rotation vector (w0, w1, w2) [rad] (Rodrigues)."""
    t2 = w0 * w0 + w1 * w1 + w2 * w2
    if t2 < 1e-8:
        a, b = 1.0 - t2 / 6.0, 0.5 - t2 / 24.0
    else:
        t = math.sqrt(t2)
        a, b = math.sin(t) / t, (1.0 - math.cos(t)) / t2
    R[0, 0] = 1.0 - b * (w1 * w1 + w2 * w2)
    R[1, 1] = 1.0 - b * (w0 * w0 + w2 * w2)
    R[2, 2] = 1.0 - b * (w0 * w0 + w1 * w1)
    R[0, 1], R[1, 0] = b * w0 * w1 - a * w2, b * w0 * w1 + a * w2
    R[0, 2], R[2, 0] = b * w0 * w2 + a * w1, b * w0 * w2 - a * w1
    R[1, 2], R[2, 1] = b * w1 * w2 - a * w0, b * w1 * w2 + a * w0


@_jit
def _matmul3(A, B, out):
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]


@_jit
def _matmul3_at(A, B, out):
    """out = A^T B."""
    for i in range(3):
        for j in range(3):
            out[i, j] = A[0, i] * B[0, j] + A[1, i] * B[1, j] + A[2, i] * B[2, j]


@_jit
def _matmul3_bt(A, B, out):
    """out = A B^T."""
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, 0] * B[j, 0] + A[i, 1] * B[j, 1] + A[i, 2] * B[j, 2]


@_jit
def _cap(e, start, limit):
    """Scale e[start:start+3] to norm ``limit`` if longer; returns True if it was capped."""
    n = math.sqrt(e[start] ** 2 + e[start + 1] ** 2 + e[start + 2] ** 2)
    if n > limit:
        s = limit / n
        for i in range(start, start + 3):
            e[i] *= s
        return True
    return False


# -- wrenches --------------------------------------------------------------------------------------

@_jit
def tip_wrenches(h, ft, tips_p, tool_mass, tool_com, sensor_sign, g, out):
    """Wrenches (2, 6) the arms apply to the object at the stick tips, world axes [N, N m].

    h: (2, 6) raw readings in each sensor's frame; ft: (2, 3, 4) [R | p] of the sensors;
    tips_p: (2, 3) tip points; g: (3,) gravity [m/s^2]. The tool (mass, centre of mass at
    ``tool_com`` [m] along the sensor z axis) is compensated; ``sensor_sign`` +1 reads the
    arm's wrench on the tool. See :func:`qpctrl.cooperative.tip_wrenches_from_sensors`.
    """
    wx, wy, wz = tool_mass * g[0], tool_mass * g[1], tool_mass * g[2]
    for a in range(2):
        f = np.empty(3)
        n = np.empty(3)
        for i in range(3):
            f[i] = sensor_sign * (ft[a, i, 0] * h[a, 0] + ft[a, i, 1] * h[a, 1] + ft[a, i, 2] * h[a, 2])
            n[i] = sensor_sign * (ft[a, i, 0] * h[a, 3] + ft[a, i, 1] * h[a, 4] + ft[a, i, 2] * h[a, 5])
        d0, d1, d2 = tips_p[a, 0] - ft[a, 0, 3], tips_p[a, 1] - ft[a, 1, 3], tips_p[a, 2] - ft[a, 2, 3]
        c0 = ft[a, 0, 3] + ft[a, 0, 2] * tool_com - tips_p[a, 0]  # tool centre of mass - tip
        c1 = ft[a, 1, 3] + ft[a, 1, 2] * tool_com - tips_p[a, 1]
        c2 = ft[a, 2, 3] + ft[a, 2, 2] * tool_com - tips_p[a, 2]
        out[a, 0], out[a, 1], out[a, 2] = f[0] + wx, f[1] + wy, f[2] + wz
        out[a, 3] = n[0] - (d1 * f[2] - d2 * f[1]) + (c1 * wz - c2 * wy)
        out[a, 4] = n[1] - (d2 * f[0] - d0 * f[2]) + (c2 * wx - c0 * wz)
        out[a, 5] = n[2] - (d0 * f[1] - d1 * f[0]) + (c0 * wy - c1 * wx)


# -- bounds ----------------------------------------------------------------------------------------

@_jit
def braking_speed(d, a, dt):
    """The fastest approach [rad/s] to a limit ``d`` [rad] away from which Euler steps of ``dt``
    [s] can still stop on the limit, slowing by at most ``a dt`` a tick (a [rad/s^2]).

    The exact discrete form of ``sqrt(2 a d)``: the speeds v, v - a dt, v - 2 a dt, ... cover
    ``dt (v + (v - a dt) + ...)``; with ``D = d / (a dt^2)`` and N the largest integer with
    ``N (N + 1) / 2 <= D`` the largest v is ``a dt (N / 2 + D / (N + 1))`` (at most
    ``sqrt(2 a d)``). Following it, the speed falls by exactly ``a dt`` a tick and the last step
    lands on the limit. 0 for ``d <= 0``; inf for ``a`` = inf (no braking bound).
    """
    if not d > 0.0:
        return 0.0
    if not a < np.inf:
        return np.inf
    step = a * dt
    D = d / (step * dt)
    N = math.floor(0.5 * (math.sqrt(1.0 + 8.0 * D) - 1.0))
    while N > 0 and 0.5 * N * (N + 1) > D:  # (rounding of the square root)
        N -= 1
    while 0.5 * (N + 1) * (N + 2) <= D:
        N += 1
    return step * (0.5 * N + D / (N + 1))


@_jit
def write_bounds(q, limits, scale, dt, may_cross, out):
    """Level 0 into ``out`` (2, n) = [lb; ub] [rad/s]; see :mod:`qpctrl.qp.limits`.

    limits: (4, n) = [q_min; q_max; -qdot_max; qdot_max] [rad, rad/s], or (5, n) with a fifth row
    of braking decelerations [rad/s^2] (inf: none); scale = gamma / dt. The approach to a position
    limit is the least of the velocity limit, ``(q_lim - q) gamma / dt`` and, with a fifth row,
    :func:`braking_speed`. Within the limits, one Euler step ``q + dt qdot`` of any qdot in the
    bounds stays within them in floating point too: a bound whose step would round past a limit
    is pulled back.
    """
    brake = limits.shape[0] > 4
    for i in range(q.shape[0]):
        qmin, qmax = limits[0, i], limits[1, i]
        lo = min(max((qmin - q[i]) * scale, limits[2, i]), limits[3, i])
        hi = min(max((qmax - q[i]) * scale, limits[2, i]), limits[3, i])
        if brake:
            if q[i] < qmax:
                hi = min(hi, braking_speed(qmax - q[i], limits[4, i], dt))
            if q[i] > qmin:
                lo = max(lo, -braking_speed(q[i] - qmin, limits[4, i], dt))
        if q[i] <= qmax:
            for _ in range(8):
                over = (q[i] + dt * hi) - qmax
                if not over > 0.0:
                    break
                hi -= 2.0 * over / dt
        if q[i] >= qmin:
            for _ in range(8):
                under = qmin - (q[i] + dt * lo)
                if not under > 0.0:
                    break
                lo += 2.0 * under / dt
        out[0, i] = lo
        out[1, i] = max(hi, lo) if may_cross else hi


# -- the cooperative rows --------------------------------------------------------------------------

@_jit
def object_frame(tips, state, M, E, h):
    """Sigma_a from the tips (2, 3, 4): p_a = midpoint, R_a = R_1 exp3(log3(R_1^T R_2) / 2).

    Writes p_a, R_a and the tips' positions into ``state``; M = R_1^T R_2 and E = R_a^T R_2.
    """
    R1, R2 = tips[0, :, :3], tips[1, :, :3]
    _matmul3_at(R1, R2, M)
    log3(M, h)
    exp3(0.5 * h[0], 0.5 * h[1], 0.5 * h[2], E)
    Ra = state[R_A:R_A + 9].reshape(3, 3)
    _matmul3(R1, E, Ra)
    for i in range(3):
        state[P_A + i] = 0.5 * (tips[0, i, 3] + tips[1, i, 3])
        state[P_TIP + i] = tips[0, i, 3]
        state[P_TIP + 3 + i] = tips[1, i, 3]


@_jit
def capture_reference(tips, state):
    """The current object pose and grasp relative pose become the references."""
    Ra = state[R_A:R_A + 9].reshape(3, 3)
    for i in range(3):
        state[P_REF + i] = state[P_A + i]
        state[D_REF + i] = 0.0
        for k in range(3):
            state[D_REF + i] += Ra[k, i] * (tips[0, k, 3] - tips[1, k, 3])
    state[R_REF:R_REF + 9] = state[R_A:R_A + 9]
    _matmul3_at(tips[1, :, :3], tips[0, :, :3], state[R21_REF:R21_REF + 9].reshape(3, 3))
    state[HAS_REF] = 1.0


@_jit
def pose_errors(tips, state, M, E, max_p, max_r, tmp, w):
    """e = [e_abs (world axes); e_rel (Sigma_a axes)] (12,) into ``state``, capped.

        e_abs = [p_ref - p_a; log3(R_ref R_a^T)]
        e_rel = [d_ref - R_a^T (p_1 - p_2); (R_a^T R_2) log3(R21_ref R_1^T R_2)]

    A capped absolute error drags the reference along, so it never runs further than the cap.
    """
    e = state[E_ERR:E_ERR + 12]
    Ra = state[R_A:R_A + 9].reshape(3, 3)
    Rref = state[R_REF:R_REF + 9].reshape(3, 3)
    for i in range(3):
        e[i] = state[P_REF + i] - state[P_A + i]
    _matmul3_bt(Rref, Ra, tmp)
    log3(tmp, w)
    e[3:6] = w
    for i in range(3):
        e[6 + i] = state[D_REF + i]
        for k in range(3):
            e[6 + i] -= Ra[k, i] * (tips[0, k, 3] - tips[1, k, 3])
    _matmul3(state[R21_REF:R21_REF + 9].reshape(3, 3), M, tmp)
    log3(tmp, w)
    for i in range(3):
        e[9 + i] = E[i, 0] * w[0] + E[i, 1] * w[1] + E[i, 2] * w[2]
    if _cap(e, 0, max_p):
        for i in range(3):
            state[P_REF + i] = state[P_A + i] + e[i]
    if _cap(e, 3, max_r):
        exp3(e[3], e[4], e[5], tmp)
        _matmul3(tmp, Ra, Rref)
    _cap(e, 6, max_p)
    _cap(e, 9, max_r)


@_jit
def cooperative_jacobian(J, cols, tips, A):
    """``J_c``'s rows (12, 2n) into A[:12] from the spatial Jacobian J (6, 2n) and the tip positions.

    Arm a's n = A.shape[1] / 2 columns are ``J[:, cols[a]:cols[a] + n]`` (joint twists at the world
    origin); the tip Jacobian is ``W(p_a) J_a`` with ``W(p) = [[I, -[p]x], [0, I]]``. Rows in
    priority order: level 1a, relative ``[J_t1  -J_t2]`` (rows 0..5), then level 1b, absolute
    ``[J_t1/2  J_t2/2]`` (rows 6..11): J_c with its two row blocks swapped.
    """
    na = A.shape[1] // 2
    for a in range(2):
        p0, p1, p2 = tips[a, 0, 3], tips[a, 1, 3], tips[a, 2, 3]
        sign = 1.0 if a == 0 else -1.0
        for c in range(na):
            j = cols[a] + c
            w0, w1, w2 = J[3, j], J[4, j], J[5, j]
            t0 = J[0, j] + w1 * p2 - w2 * p1  # v + w x p (scalars: no allocation per column)
            t1 = J[1, j] + w2 * p0 - w0 * p2
            t2 = J[2, j] + w0 * p1 - w1 * p0
            k = na * a + c
            A[0, k], A[1, k], A[2, k] = sign * t0, sign * t1, sign * t2
            A[3, k], A[4, k], A[5, k] = sign * w0, sign * w1, sign * w2
            A[6, k], A[7, k], A[8, k] = 0.5 * t0, 0.5 * t1, 0.5 * t2
            A[9, k], A[10, k], A[11, k] = 0.5 * w0, 0.5 * w1, 0.5 * w2


@_jit
def internal_wrench(wrench, ft, state, params, out_tips):
    """h_r = R_a^T (h_1 - h_2) / 2 per 3-block (6,) into ``state`` from raw sensor readings."""
    g = params[GX:GZ + 1]
    tips_p = state[P_TIP:P_TIP + 6].reshape(2, 3)
    tip_wrenches(wrench, ft, tips_p, params[TOOL_MASS], params[TOOL_COM], params[SENSOR_SIGN], g,
                 out_tips)
    Ra = state[R_A:R_A + 9].reshape(3, 3)
    for blk in range(2):
        for i in range(3):
            s = 0.0
            for k in range(3):
                s += Ra[k, i] * 0.5 * (out_tips[0, 3 * blk + k] - out_tips[1, 3 * blk + k])
            state[H_R + 3 * blk + i] = s


@_jit
def cooperative_rows(J, cols, tips, ft, S1, twist, wrench, has_wrench, params, axes, state, A,
                     packed):
    """Level 1's 12 rows and targets, in place; advances the absolute reference by ``S1 twist``.

    Rows 0..5 are level 1a (relative: the grasp), rows 6..11 level 1b (absolute: the object).

    Args:
        J: (6, nv) spatial Jacobian of the pass; cols: (2,) int, each arm's first column in J.
        tips, ft: (2, 3, 4) [R | p] of the stick tips and the F/T sensor frames, world.
        S1: (6, 6); twist: (6,) master twist [m/s, rad/s].
        wrench: (2, 6) raw F/T readings, used when ``has_wrench``.
        params: see :data:`PARAMS`; axes: (3, 6) rows kf, h_r,d, force-axis mask (1.0 / 0.0).
        state: the cooperative task's state buffer (references, the last tick's geometry).
        A: (m, n) rows 0..11 written; packed: (2, n + m) = [lb, b; ub, b], b[0:12] written in
            both rows (b[0:6] = R_a u, b[6:12] = S1 v + K_p e_a).
    """
    mats = np.empty((4, 3, 3))  # one allocation for every scratch buffer of the tick
    vecs = np.empty((4, 6))
    M, E, tmp, dR = mats[0], mats[1], mats[2], mats[3]
    u, v, h = vecs[0], vecs[1], vecs[2, :3]
    object_frame(tips, state, M, E, h)
    if state[HAS_REF] == 0.0:
        capture_reference(tips, state)
    pose_errors(tips, state, M, E, params[MAX_P], params[MAX_R], tmp, vecs[3, :3])
    cooperative_jacobian(J, cols, tips, A)
    n = A.shape[1]
    kp = params[KP]
    e = state[E_ERR:E_ERR + 12]
    for k in range(6):
        u[k] = kp * e[6 + k]
    if has_wrench:
        internal_wrench(wrench, ft, state, params, np.empty((2, 6)))
        for k in range(6):
            if axes[2, k] != 0.0:
                u[k] = axes[0, k] * (axes[1, k] - state[H_R + k])
    Ra = state[R_A:R_A + 9].reshape(3, 3)
    b = packed[1, n:]
    drives = False
    for i in range(6):
        v[i] = 0.0
        for k in range(6):
            v[i] += S1[i, k] * twist[k]
        drives = drives or v[i] != 0.0
        b[6 + i] = v[i] + kp * e[i]
    for blk in range(2):
        for i in range(3):
            b[3 * blk + i] = Ra[i, 0] * u[3 * blk] + Ra[i, 1] * u[3 * blk + 1] + Ra[i, 2] * u[3 * blk + 2]
    for i in range(12):
        packed[0, n + i] = b[i]
    if drives:  # integrate the commanded twist into the absolute reference
        dt = params[DT]
        for i in range(3):
            state[P_REF + i] += dt * v[i]
        exp3(dt * v[3], dt * v[4], dt * v[5], dR)
        Rref = state[R_REF:R_REF + 9].reshape(3, 3)
        _matmul3(dR, Rref.copy(), Rref)


# -- the direct solve ------------------------------------------------------------------------------

@_jit
def min_norm(rows, rhs, rank_tol, y, null):
    """See :func:`min_norm_into` (this one allocates its scratch)."""
    m, n = rows.shape
    return min_norm_into(rows, rhs, rank_tol, y, null, np.empty((m, n)), np.empty((m, n)))


@_jit
def min_norm_into(rows, rhs, rank_tol, y, null, Wt, Vt):
    """The minimum-norm y (n,) with ``rows y = rhs``, rows (m, n) independent, m < n.

    Householder QR of ``rows^T`` then ``y = Q R^-T rhs``; ``null`` (n,) is set to the unit
    vector ``Q e_m``, orthogonal to every row (the null space itself when m = n - 1). Returns
    False (y, null undefined) if a row lies within ``rank_tol`` (relative to its norm) of the
    span of the rows above it.
    """
    m, n = rows.shape
    if not _lq_factor(rows, rank_tol, Wt, Vt):
        return False
    # R^T z = rhs (forward substitution), then y = Q [z; 0] = H_0 ... H_{m-1} [z; 0]
    for i in range(n):
        y[i] = 0.0
    for k in range(m):
        s = rhs[k]
        for i in range(k):
            s -= Wt[k, i] * y[i]
        y[k] = s / Wt[k, k]
    for i in range(n):
        null[i] = 1.0 if i == m else 0.0
    for k in range(m - 1, -1, -1):
        d = e = 0.0
        for i in range(k, n):
            d += Vt[k, i] * y[i]
            e += Vt[k, i] * null[i]
        d *= 2.0
        e *= 2.0
        for i in range(k, n):
            y[i] -= d * Vt[k, i]
            null[i] -= e * Vt[k, i]
    return True


@_jit
def line_interval(lb, ub, lo, x0, nv):
    """The bounds along one arm's self-motion line ``x0 + t nv`` (7 joints from column ``lo``):
    ``(ok, t_lo, t_hi)``; ok False when a joint that does not move along the line is outside
    its bounds (the line misses them). Shared by :func:`solve_direct` and
    :func:`qpctrl.qp.rows_kernel.solve_lines`."""
    t_lo, t_hi = -np.inf, np.inf
    for c in range(7):
        lo_c, hi_c = lb[lo + c] - x0[c], ub[lo + c] - x0[c]
        # a joint with no part in the self-motion (the PA10's E1: |n_c| ~ 1e-17) does not
        # move along the line; dividing its rounding-level bound gap by n_c would cut the
        # interval anywhere
        if nv[c] > 1e-12:
            t_lo, t_hi = max(t_lo, lo_c / nv[c]), min(t_hi, hi_c / nv[c])
        elif nv[c] < -1e-12:
            t_lo, t_hi = max(t_lo, hi_c / nv[c]), min(t_hi, lo_c / nv[c])
        elif not (lo_c <= 1e-12 and hi_c >= -1e-12):
            return False, t_lo, t_hi
    return True, t_lo, t_hi


@_jit
def arm_level2(A, lo, x0, nv):
    """One arm's level-2 row (rows 12.. of A), the 7 columns from ``lo``, seen from its
    self-motion line ``x0 + t nv``: ``(found, r, g . n, g . x0, g . g)``; found is 1 for one
    row on this arm's columns only, 0 for none, -1 when the rows are not per arm (a row on both
    arms, or two on this one). Shared by :func:`solve_direct` and
    :func:`qpctrl.qp.rows_kernel.solve_lines`."""
    m, n = A.shape
    found, row = 0, -1
    gn_r = gx_r = gg_r = 0.0
    for r in range(12, m):
        gn = gx = gg = 0.0
        mine = other = False
        for i in range(n):
            if A[r, i] != 0.0:
                if lo <= i < lo + 7:
                    mine = True
                    gn += A[r, i] * nv[i - lo]
                    gx += A[r, i] * x0[i - lo]
                    gg += A[r, i] * A[r, i]
                else:
                    other = True
        if mine and (other or found):
            return -1, row, gn_r, gx_r, gg_r
        if mine:
            found, row, gn_r, gx_r, gg_r = 1, r, gn, gx, gg
    return found, row, gn_r, gx_r, gg_r


@_jit
def solve_direct(A, packed, level_ends, rank_tol, x, res):
    """The hierarchy's exact optimum whenever level 1 can be met within the bounds (see the module).

    ``A``, ``packed`` as :func:`cooperative_rows` writes them (the relative rows first when level 1
    is split into 1a and 1b, see :func:`level1_rows`; absolute first in one level of 12 rows).
    Where both can be met their order does not matter. Everything decouples per arm: with the tip
    Jacobians ``J_t1 = A_rel[:, :7]`` and ``J_t2 = -A_rel[:, 7:]`` the 12 cooperative rows say
    ``J_t1 x_1 = b_abs + b_rel / 2`` and ``J_t2 x_2 = b_abs - b_rel / 2``; bounds, the rows below
    level 1 (one per arm at most) and ``||x||^2`` are per arm too. Per arm, level 1 is met
    exactly on the self-motion line ``x_i = J_ti^+ c_i + t n_i`` (the paper's eq. 8 form), and
    the bounds cut it to ``t in [t_lo, t_hi]``. Level 2, ``g . x_i = r_i``, is a 1-D least squares
    problem in t, so its optimum is ``t* = (r_i - g . J_ti^+ c_i) / (g . n_i)`` clipped to the
    interval. Without a level 2, or where ``g . n_i`` ~ 0 (no authority), level 3 takes the t
    closest to 0 (J^+ c is orthogonal to n). The residuals on the full A confirm level 1.

    Returns True with x (n,) and the level residuals res (L,) written, or False (x undefined):
    a singular arm, level 1 not within the bounds, or NaN; then the tick needs the QP back-end.
    Arms of more than 7 joints: :func:`solve_direct_wide`.
    """
    m, n = A.shape
    if n != 14:
        return solve_direct_wide(A, packed, level_ends, rank_tol, x, res)
    b = packed[1, n:]
    lb, ub = packed[0, :n], packed[1, :n]
    work = np.empty((4, 6, 7))  # one allocation for the scratch of both arms
    rows, Wt, Vt = work[0], work[1], work[2]
    x0, nv, rhs = work[3, 0], work[3, 1], work[3, 2, :6]
    rel, ab = level1_rows(level_ends)
    for a in range(2):
        lo = 7 * a
        sign = 1.0 if a == 0 else -1.0
        for i in range(6):
            for c in range(7):
                rows[i, c] = sign * A[rel + i, lo + c]
            rhs[i] = b[ab + i] + sign * 0.5 * b[rel + i]
        if not min_norm_into(rows, rhs, rank_tol, x0, nv, Wt, Vt):
            return False
        ok, t_lo, t_hi = line_interval(lb, ub, lo, x0, nv)
        if not ok:
            return False
        if not t_lo <= t_hi:  # also False for NaN
            # a level 1 that is only just reachable (a degraded tick's targets, see
            # bounded_lsq) can leave an interval of one point, crossed by rounding
            if not t_lo - t_hi <= 1e-12 * (1.0 + abs(t_lo)):
                return False
            t_lo = t_hi = 0.5 * (t_lo + t_hi)
        # level 2 on this arm, if any: at most one row, on this arm's columns only
        t = 0.0
        found, r, gn, gx, gg = arm_level2(A, lo, x0, nv)
        if found < 0:
            return False  # not the per-arm structure
        # |g . n| is the row's distance from level 1's rows: below the rank tolerance it
        # has no authority (g . x is constant on the line) and level 3 decides
        if found and abs(gn) > rank_tol * math.sqrt(gg):
            t = (b[r] - gx) / gn
        t = min(max(t, t_lo), t_hi)
        for c in range(7):  # the clip only removes rounding at an active bound
            x[lo + c] = min(max(x0[c] + t * nv[c], lb[lo + c]), ub[lo + c])
    _residuals(A, b, level_ends, x, res)
    return _level1_met(b, level_ends, res)  # (False for NaN)


@_jit
def solve_direct_wide(A, packed, level_ends, rank_tol, x, res):
    """:func:`solve_direct` for arms of na = n / 2 > 7 joints, whose null space is wider.

    Per arm, the least-norm x_i with ``J_ti x_i = c_i`` and its level-2 row ``g . x_i = r_i``
    (dropped where it has no authority: within the rank tolerance of J_ti's rows, as in the
    7-joint case) is the hierarchy's optimum without bounds; it is the answer when it lies within
    the bounds. Returns False otherwise (a bound binds, a singular arm, not the per-arm
    structure, NaN): then the tick needs the QP back-end.
    """
    m, n = A.shape
    na = n // 2
    b = packed[1, n:]
    lb, ub = packed[0, :n], packed[1, :n]
    rows, Wt, Vt = np.empty((7, na)), np.empty((7, na)), np.empty((7, na))
    rhs, xa, nv = np.empty(7), np.empty(na), np.empty(na)
    rel, ab = level1_rows(level_ends)
    for a in range(2):
        lo = na * a
        sign = 1.0 if a == 0 else -1.0
        for i in range(6):
            for c in range(na):
                rows[i, c] = sign * A[rel + i, lo + c]
            rhs[i] = b[ab + i] + sign * 0.5 * b[rel + i]
        k = 6
        for r in range(12, m):  # level 2 on this arm, if any: at most one row, its columns only
            mine = other = False
            for i in range(n):
                if A[r, i] != 0.0:
                    if lo <= i < lo + na:
                        mine = True
                    else:
                        other = True
            if mine and (other or k == 7):
                return False
            if mine:
                for c in range(na):
                    rows[6, c] = A[r, lo + c]
                rhs[6] = b[r]
                k = 7
        if not (k == 7 and min_norm_into(rows, rhs, rank_tol, xa, nv, Wt, Vt)):
            # no level 2 here, or it has no authority (level 3 decides): J_ti's rows alone
            if not min_norm_into(rows[:6], rhs[:6], rank_tol, xa, nv, Wt[:6], Vt[:6]):
                return False
        for c in range(na):
            if not (lb[lo + c] <= xa[c] <= ub[lo + c]):  # also False for NaN
                return False
            x[lo + c] = xa[c]
    _residuals(A, b, level_ends, x, res)
    return _level1_met(b, level_ends, res)


@_jit
def level1_rows(level_ends):
    """(first relative row, first absolute row) of the 12 cooperative rows.

    A split level 1 (``level_ends`` starting 6, 12: level 1a = the relative rows, then 1b = the
    absolute rows, as :class:`qpctrl.qp.tasks.CooperativeTask` writes them) has the relative
    rows first; one level of 12 rows is the paper's J_c, absolute rows first.
    """
    if level_ends.shape[0] >= 2 and level_ends[0] == 6 and level_ends[1] == 12:
        return 0, 6
    return 6, 0


@_jit
def level1_count(level_ends):
    """How many levels the 12 cooperative rows take: 2 (1a, 1b) or 1."""
    rel, _ = level1_rows(level_ends)
    return 2 if rel == 0 else 1


@_jit
def _level1_met(b, level_ends, res):
    """Whether the cooperative rows (both of 1a, 1b) are met to 1e-10 of their largest target."""
    k = level1_count(level_ends)
    scale = 1.0
    for r in range(level_ends[k - 1]):
        scale = max(scale, abs(b[r]))
    s = 0.0
    for lvl in range(k):
        s += res[lvl] * res[lvl]
    return math.sqrt(s) <= 1e-10 * scale


@_jit
def _residuals(A, b, level_ends, x, res):
    start = 0
    for lvl in range(level_ends.shape[0]):
        s = 0.0
        for r in range(start, level_ends[lvl]):
            d = -b[r]
            for i in range(x.shape[0]):
                d += A[r, i] * x[i]
            s += d * d
        res[lvl] = math.sqrt(s)
        start = level_ends[lvl]


@_jit
def finish(A, packed, level_ends, x, qdot, res):
    """qdot = x clipped into the bounds and the residual of every level; False if non-finite."""
    m, n = A.shape
    for i in range(n):
        qdot[i] = min(max(x[i], packed[0, i]), packed[1, i])  # NaN survives: max(nan, .) = nan
        if not math.isfinite(x[i]):
            qdot[i] = x[i]
    _residuals(A, packed[1, n:], level_ends, qdot, res)
    total = 0.0
    for lvl in range(level_ends.shape[0]):
        total += res[lvl]
    return math.isfinite(total)



# -- degraded ticks: the bounded least-squares optimum of level 1 ----------------------------------

@_jit
def _cholesky_solve(H, rhs, idx, k, L, z):
    """z[:k] = (H[idx, idx])^-1 rhs[:k] by Cholesky; False if not positive definite."""
    for i in range(k):
        for j in range(i + 1):
            s = H[idx[i], idx[j]]
            for p in range(j):
                s -= L[i, p] * L[j, p]
            if i == j:
                if not s > 0.0:
                    return False
                L[i, i] = math.sqrt(s)
            else:
                L[i, j] = s / L[j, j]
    for i in range(k):  # L y = rhs
        s = rhs[i]
        for p in range(i):
            s -= L[i, p] * z[p]
        z[i] = s / L[i, i]
    for i in range(k - 1, -1, -1):  # L^T z = y
        s = z[i]
        for p in range(i + 1, k):
            s -= L[p, i] * z[p]
        z[i] = s / L[i, i]
    return True


@_jit
def bounded_lsq(A, b, lb, ub, x, side, warm=False):
    """The minimiser of ``||A x - b||`` subject to ``lb <= x <= ub``, exactly: level 1 of a tick
    that cannot meet it within the bounds. Returns the number of active-set steps, -1 on failure.

    A primal active-set method (Lawson and Hanson's, with two-sided bounds) on the slightly
    regularised objective ``||A x - b||^2 + reg ||x||^2`` (strictly convex, so the method cannot
    cycle; ``reg`` is 1e-10 of the mean squared column norm), then a *polish* on its active set
    without the regulariser: the least-squares step on the free variables (minimum norm, SVD),
    kept when it stays within the bounds. That is the exact optimum whenever the regulariser did
    not change which bounds bind, which the multipliers then confirm (``side`` (n,) int8 ends as
    -1 at the lower bound, +1 at the upper, 0 free). ``A x`` at the optimum is unique even where
    x is not (A has more columns than rows). ``warm``: start from the bounds held in ``side``
    (the last degraded tick's active set; degraded ticks come in runs), which usually needs one
    step instead of several.
    """
    m, n = A.shape
    H = A.T @ A
    c = A.T @ b
    trace = 0.0
    for i in range(n):
        trace += H[i, i]
    reg = 1e-10 * trace / n if trace > 0.0 else 1e-10
    for i in range(n):
        H[i, i] += reg
        if lb[i] == ub[i] or lb[i] > 0.0:
            x[i], side[i] = lb[i], -1
        elif ub[i] < 0.0:
            x[i], side[i] = ub[i], 1
        elif warm and side[i] == -1:
            x[i] = lb[i]
        elif warm and side[i] == 1:
            x[i] = ub[i]
        else:
            x[i], side[i] = 0.0, 0
    idx = np.empty(n, dtype=np.int64)
    L = np.empty((n, n))
    z = np.empty(n)
    rhs = np.empty(n)
    g = np.empty(n)
    steps = 0
    for _ in range(20 * n + 20):
        k = 0
        for i in range(n):
            if side[i] == 0:
                idx[k] = i
                k += 1
        for p in range(k):  # the free variables' optimum with the others at their bounds
            i = idx[p]
            s = c[i]
            for j in range(n):
                if side[j] != 0:
                    s -= H[i, j] * x[j]
            rhs[p] = s
        if k > 0 and not _cholesky_solve(H, rhs, idx, k, L, z):
            return -1
        alpha, block = 1.0, -1
        for p in range(k):
            i = idx[p]
            d = z[p] - x[i]
            if z[p] < lb[i] and d < 0.0:
                a = (lb[i] - x[i]) / d
                if a < alpha:
                    alpha, block = a, p
            elif z[p] > ub[i] and d > 0.0:
                a = (ub[i] - x[i]) / d
                if a < alpha:
                    alpha, block = a, p
        steps += 1
        if block >= 0:  # move to the first bound on the way and hold that variable there
            alpha = max(alpha, 0.0)
            for p in range(k):
                i = idx[p]
                x[i] += alpha * (z[p] - x[i])
            i = idx[block]
            if z[block] < lb[i]:
                x[i], side[i] = lb[i], -1
            else:
                x[i], side[i] = ub[i], 1
            continue
        for p in range(k):
            x[idx[p]] = z[p]
        # optimal on this face: release the bound whose multiplier has the wrong sign
        worst, release = 0.0, -1
        for i in range(n):
            s = -c[i]
            for j in range(n):
                s += H[i, j] * x[j]
            g[i] = s
            if side[i] == -1 and lb[i] < ub[i] and -s > worst:
                worst, release = -s, i
            elif side[i] == 1 and lb[i] < ub[i] and s > worst:
                worst, release = s, i
        if release < 0 or worst <= 1e-13 * (1.0 + trace):
            return steps + _polish(A, b, lb, ub, x, side)
        side[release] = 0
    return -1


@_jit
def _polish(A, b, lb, ub, x, side):
    """The unregularised least-squares step on the free variables, kept if within the bounds.

    Returns 1 if kept, 0 if not (x is then the regularised optimum, within the bounds).
    """
    m, n = A.shape
    k = 0
    for i in range(n):
        if side[i] == 0:
            k += 1
    if k == 0:
        return 0
    AF = np.empty((m, k))
    r = b.copy()
    for row in range(m):
        p = 0
        for i in range(n):
            r[row] -= A[row, i] * x[i]
            if side[i] == 0:
                AF[row, p] = A[row, i]
                p += 1
    # A_F has full column rank at a degraded optimum unless an arm is singular: then the
    # normal equations (Cholesky) are exact and cheap; else the minimum-norm step (SVD)
    G = AF.T @ AF
    g = AF.T @ r
    idx = np.arange(k)
    L = np.empty((k, k))
    step = np.empty(k)
    scale = 0.0
    for i in range(k):
        scale = max(scale, G[i, i])
    ok = _cholesky_solve(G, g, idx, k, L, step)
    if ok:  # well conditioned enough for the squared system (else the SVD decides)
        for i in range(k):
            ok = ok and L[i, i] * L[i, i] > 1e-10 * scale
    if not ok:  # fewer independent rows than free variables: the minimum-norm step by QR
        null = np.empty(k)
        if not (m < k and min_norm_into(AF, r, 1e-10, step, null, np.empty((m, k)),
                                        np.empty((m, k)))):
            step = np.linalg.lstsq(AF, r, rcond=1e-12)[0]
    p = 0
    for i in range(n):
        if side[i] == 0:
            v = x[i] + step[p]
            span = 1e-12 * (1.0 + abs(x[i]))
            if v < lb[i] - span or v > ub[i] + span:
                return 0
            p += 1
    p = 0
    for i in range(n):
        if side[i] == 0:
            x[i] = min(max(x[i] + step[p], lb[i]), ub[i])
            p += 1
    return 1


@_jit
def _warm_face(E, e, lb, ub, x, side):
    """Move the feasible ``x`` onto the face of the active set ``side`` (the last degraded tick's):
    its bound variables at their bounds, ``E x = e`` restored by the least change of the free
    ones; kept only if that stays within the bounds. Returns True if ``x`` moved there."""
    p, n = E.shape
    xt = x.copy()
    k = 0
    for i in range(n):
        if lb[i] == ub[i] or side[i] == -1:
            xt[i] = lb[i]
        elif side[i] == 1:
            xt[i] = ub[i]
        else:
            k += 1
    if k <= p:
        return False
    EF = np.empty((p, k))
    viol = e - E @ xt
    for a in range(p):
        q = 0
        for i in range(n):
            if not (lb[i] == ub[i] or side[i] != 0):
                EF[a, q] = E[a, i]
                q += 1
    dz, null = np.empty(k), np.empty(k)
    if not min_norm_into(EF, viol, 1e-10, dz, null, np.empty((p, k)), np.empty((p, k))):
        return False
    q = 0
    for i in range(n):
        if not (lb[i] == ub[i] or side[i] != 0):
            v = xt[i] + dz[q]
            if not (lb[i] < v < ub[i]):
                return False
            xt[i] = v
            q += 1
    x[:] = xt
    return True


@_jit
def bounded_lsq_eq(A, b, E, e, lb, ub, x, side, warm=False):
    """The minimiser of ``||A x - b||`` subject to ``E x = e`` and ``lb <= x <= ub``, from a
    feasible ``x`` (E x = e within the bounds): level 1b inside level 1a's optimal set.

    A primal active-set method on ``||A x - b||^2 + reg ||x||^2`` (``reg`` as in
    :func:`bounded_lsq`): on each face (the variables at a bound held there) the step is the
    face's optimum in the null space of the free columns of E (an SVD), so ``E x = e`` holds
    along every step; a step that meets a bound stops there and holds that variable; at a face's
    optimum the bound whose multiplier (the gradient plus ``E^T lambda``) has the wrong sign is
    released. Then a polish without the regulariser on the final face (kept within the bounds).
    ``side`` (n,) int8 ends as -1 / +1 at the lower / upper bound, 0 free. ``warm``: first move
    onto the face of the bounds held in ``side`` (the last degraded tick's active set;
    :func:`_warm_face`), where the optimum usually is. Returns the number of steps, -1 if it did
    not converge (``x`` then stays feasible).
    """
    m, n = A.shape
    p = E.shape[0]
    if warm:
        _warm_face(E, e, lb, ub, x, side)
    H = A.T @ A
    c = A.T @ b
    trace = 0.0
    for i in range(n):
        trace += H[i, i]
    reg = 1e-10 * trace / n if trace > 0.0 else 1e-10
    for i in range(n):
        H[i, i] += reg
        if lb[i] == ub[i] or x[i] <= lb[i]:
            x[i], side[i] = lb[i], -1
        elif x[i] >= ub[i]:
            x[i], side[i] = ub[i], 1
        else:
            side[i] = 0
    idx = np.empty(n, dtype=np.int64)
    g = np.empty(n)
    Wq, Vq = np.empty((p, n)), np.empty((p, n))  # the Householder factors of E_F^T
    tol = 1e-13 * (1.0 + trace)
    steps = 0
    at_optimum = False  # the last step reached its face's optimum (no bound in the way)
    for _ in range(20 * n + 20):
        steps += 1
        for i in range(n):
            s = -c[i]
            for j in range(n):
                s += H[i, j] * x[j]
            g[i] = s
        k = 0
        for i in range(n):
            if side[i] == 0:
                idx[k] = i
                k += 1
        d = np.zeros(k)
        r = 0
        EF = np.empty((p, k))
        qr = False  # E_F^T = Q R by Householder (cheap, the common face), else an SVD
        if k > 0:
            for a in range(p):
                for q in range(k):
                    EF[a, q] = E[a, idx[q]]
            if k >= p and _lq_factor(EF, 1e-10, Wq[:p, :k], Vq[:p, :k]):
                qr, r = True, p
            else:
                _, sv, Vs = np.linalg.svd(EF)
                top = sv[0] if sv.shape[0] > 0 else 0.0
                for q in range(sv.shape[0]):
                    if sv[q] > 1e-10 * top:
                        r += 1
            nz = k - r
            if nz > 0 and not at_optimum:  # the face's optimum along its null space Z
                if qr:
                    Z = _lq_null(Vq[:p, :k], p, k)
                else:
                    Z = np.ascontiguousarray(Vs[r:].T)
                HF = np.empty((k, k))
                gF = np.empty(k)
                for a in range(k):
                    gF[a] = g[idx[a]]
                    for q in range(k):
                        HF[a, q] = H[idx[a], idx[q]]
                M = Z.T @ HF @ Z
                rhs = -(Z.T @ gF)
                y = np.empty(nz)
                if not _cholesky_solve(M, rhs, np.arange(nz), nz, np.empty((nz, nz)), y):
                    y = np.linalg.solve(M, rhs)
                d = Z @ y
        dn = 0.0
        xn = 1.0
        for q in range(k):
            dn = max(dn, abs(d[q]))
            xn = max(xn, abs(x[idx[q]]))
        if dn > 1e-15 * xn:
            alpha, block = 1.0, -1
            for q in range(k):
                i = idx[q]
                if d[q] < 0.0 and x[i] + d[q] < lb[i]:
                    a = (lb[i] - x[i]) / d[q]
                    if a < alpha:
                        alpha, block = a, q
                elif d[q] > 0.0 and x[i] + d[q] > ub[i]:
                    a = (ub[i] - x[i]) / d[q]
                    if a < alpha:
                        alpha, block = a, q
            alpha = max(alpha, 0.0)
            for q in range(k):
                x[idx[q]] += alpha * d[q]
            if block >= 0:
                i = idx[block]
                if d[block] < 0.0:
                    x[i], side[i] = lb[i], -1
                else:
                    x[i], side[i] = ub[i], 1
                continue
            # the face's optimum (to rounding: M may be as ill-conditioned as the regulariser
            # allows, so a recomputed step would never be exactly 0): its multipliers next
            at_optimum = True
            continue
        at_optimum = False
        # the multipliers of E: g_F + E_F^T lam = 0 in the least-squares sense (all of E's
        # columns when the free ones do not span its rows)
        if qr:
            lam = _lq_multipliers(Wq[:p, :k], Vq[:p, :k], _gather(g, idx, k), p, k)
        elif r == p:
            lam = np.linalg.lstsq(np.ascontiguousarray(EF.T), -_gather(g, idx, k), rcond=1e-12)[0]
        else:
            lam = np.linalg.lstsq(np.ascontiguousarray(E.T), -g, rcond=1e-12)[0]
        worst, release = 0.0, -1
        for i in range(n):
            if side[i] == 0 or lb[i] == ub[i]:
                continue
            mu = g[i]
            for a in range(p):
                mu += E[a, i] * lam[a]
            if side[i] == -1 and -mu > worst:
                worst, release = -mu, i
            elif side[i] == 1 and mu > worst:
                worst, release = mu, i
        if release < 0 or worst <= tol:
            _polish_eq(A, b, E, lb, ub, x, side)
            return steps
        side[release] = 0
    return -1


@_jit
def _lq_factor(rows, rank_tol, Wt, Vt):
    """Householder QR of ``rows^T`` (rows (p, k), p <= k) into Wt, Vt (p, k) (the factor of
    :func:`min_norm_into` and of the degraded level's null spaces); False if a row is within
    ``rank_tol`` of the span of those above it."""
    m, n = rows.shape
    # stored transposed so that every loop runs along a row: row k of Wt is column k of rows^T;
    # after step k, Wt[j, k] (j > k) is R[k, j] and Wt[k, k] is R[k, k]. Wt and Vt (m, n) are
    # scratch; reflector k is I - 2 v v^T with v = Vt[k, k:] (unit)
    Wt[:, :] = rows
    for k in range(m):
        row_norm = 0.0
        for i in range(n):
            row_norm += rows[k, i] * rows[k, i]
        s = 0.0
        for i in range(k, n):
            s += Wt[k, i] * Wt[k, i]
        alpha = -math.copysign(math.sqrt(s), Wt[k, k])
        # |R_kk| = distance of row k from the span of the rows above it
        if not abs(alpha) > rank_tol * math.sqrt(row_norm):
            return False
        vn = math.sqrt(2.0 * (s - alpha * Wt[k, k]))  # |Wt[k, k:] - alpha e_k|
        for i in range(k, n):
            Vt[k, i] = Wt[k, i] / vn
        Vt[k, k] = (Wt[k, k] - alpha) / vn
        Wt[k, k] = alpha
        for j in range(k + 1, m):
            d = 0.0
            for i in range(k, n):
                d += Vt[k, i] * Wt[j, i]
            d *= 2.0
            for i in range(k, n):
                Wt[j, i] -= d * Vt[k, i]
    return True


@_jit
def _lq_null(Vt, p, k):
    """(k, k - p) orthonormal basis of the null space of the factored rows: ``Q e_i``, i >= p."""
    Z = np.zeros((k, k - p))
    for c in range(k - p):
        z = Z[:, c]
        z[p + c] = 1.0
        for r in range(p - 1, -1, -1):
            d = 0.0
            for i in range(r, k):
                d += Vt[r, i] * z[i]
            d *= 2.0
            for i in range(r, k):
                z[i] -= d * Vt[r, i]
    return Z


@_jit
def _lq_multipliers(Wt, Vt, gF, p, k):
    """lambda (p,) with ``rows^T lambda = -gF`` in the least-squares sense, from the factors:
    ``R lambda = -(Q^T gF)[:p]``."""
    y = gF.copy()
    for r in range(p):  # Q^T g = H_{p-1} ... H_0 g
        d = 0.0
        for i in range(r, k):
            d += Vt[r, i] * y[i]
        d *= 2.0
        for i in range(r, k):
            y[i] -= d * Vt[r, i]
    lam = np.empty(p)
    for r in range(p - 1, -1, -1):  # R[r, j] = Wt[j, r] (j > r), R[r, r] = Wt[r, r]
        s = -y[r]
        for j in range(r + 1, p):
            s -= Wt[j, r] * lam[j]
        lam[r] = s / Wt[r, r]
    return lam


@_jit
def _gather(v, idx, k):
    out = np.empty(k)
    for q in range(k):
        out[q] = v[idx[q]]
    return out


@_jit
def _polish_eq(A, b, E, lb, ub, x, side):
    """The unregularised least-squares step on the free variables within ``E dx = 0``, kept if
    within the bounds (see :func:`bounded_lsq_eq`)."""
    m, n = A.shape
    p = E.shape[0]
    k = 0
    for i in range(n):
        if side[i] == 0:
            k += 1
    if k == 0:
        return
    AF, EF = np.empty((m, k)), np.empty((p, k))
    r = b.copy()
    q = 0
    for i in range(n):
        for row in range(m):
            r[row] -= A[row, i] * x[i]
        if side[i] == 0:
            for row in range(m):
                AF[row, q] = A[row, i]
            for row in range(p):
                EF[row, q] = E[row, i]
            q += 1
    Wq, Vq = np.empty((p, k)), np.empty((p, k))
    if k > p and _lq_factor(EF, 1e-10, Wq, Vq):
        Z = _lq_null(Vq, p, k)
    else:
        _, sv, Vs = np.linalg.svd(EF)
        rank = 0
        top = sv[0] if sv.shape[0] > 0 else 0.0
        for j in range(sv.shape[0]):
            if sv[j] > 1e-10 * top:
                rank += 1
        if rank == k:
            return
        Z = np.ascontiguousarray(Vs[rank:].T)
    AZ = AF @ Z
    nz = Z.shape[1]
    G = AZ.T @ AZ  # the normal equations when well conditioned (the common face), else an SVD
    y = np.empty(nz)
    L = np.empty((nz, nz))
    ok = _cholesky_solve(G, AZ.T @ r, np.arange(nz), nz, L, y)
    if ok:
        big = 0.0
        for i in range(nz):
            big = max(big, G[i, i])
        for i in range(nz):
            ok = ok and L[i, i] * L[i, i] > 1e-10 * big
    if not ok:
        y = np.linalg.lstsq(AZ, r, rcond=1e-12)[0]
    step = Z @ y
    q = 0
    for i in range(n):
        if side[i] == 0:
            v = x[i] + step[q]
            if v < lb[i] - 1e-12 * (1.0 + abs(x[i])) or v > ub[i] + 1e-12 * (1.0 + abs(x[i])):
                return
            q += 1
    q = 0
    for i in range(n):
        if side[i] == 0:
            x[i] = min(max(x[i] + step[q], lb[i]), ub[i])
            q += 1


@_jit
def level1_optimum(A, b, level_ends, lb, ub, x1, side, warm, damping=0.0):
    """The cooperative rows' strictly prioritised optimum within the bounds into ``x1``: level
    1a's (the relative rows) bounded least squares, then level 1b's (the absolute rows) inside
    1a's optimal set (:func:`bounded_lsq_eq` with ``A_1a x = A_1a x1a``); with one level of 12
    rows its bounded least squares. ``side`` (2, n) int8: the active sets of 1a and 1b
    (``warm``: start from them). Returns the active-set steps, -1 on failure.

    ``damping`` (dimensionless, >= 0): where 1b is out of reach, its least squares is damped,
    ``||A_1b x - b_1b||^2 + lam^2 ||x||^2`` with ``lam = damping * sqrt(trace(A_1b^T A_1b) / n)``
    (the rms column norm, so the damping is relative to the arm's own gains: directions that
    buy less than ``damping`` of a typical joint's object motion are suppressed). The exact
    optimum of an unreachable object twist is a vertex of the bounds; near a wrist limit it
    drives the self-motion at the velocity limits and flips between two vertices tick by tick
    (TIAGo++ at arm_left_6_joint's limit: arm_left_5_joint at -1.95, +1.95, ... rad/s) for a
    few per cent of residual, which a real or simulated arm cannot follow with the grasp held.
    The exact stage runs first: a 1b that is reachable after all stays exact (1b met, x1 as
    without damping); the damped stage starts from its answer.
    """
    if level1_count(level_ends) == 1:
        m1 = level_ends[0]
        return bounded_lsq(A[:m1], b[:m1].copy(), lb, ub, x1, side[0], warm)
    E = np.ascontiguousarray(A[:6])
    A1b = np.ascontiguousarray(A[6:12])
    steps = -1
    if warm:  # the last degraded tick's face, where 1a usually is met exactly: no 1a stage
        for i in range(x1.shape[0]):
            x1[i] = min(max(0.0, lb[i]), ub[i])
        if _warm_face(E, b[:6].copy(), lb, ub, x1, side[1]):
            steps = bounded_lsq_eq(A1b, b[6:12].copy(), E, b[:6].copy(), lb, ub, x1, side[1],
                                   False)
    if steps < 0:
        steps = bounded_lsq(A[:6], b[:6].copy(), lb, ub, x1, side[0], warm)
        if steps < 0:
            return -1
        more = bounded_lsq_eq(A1b, b[6:12].copy(), E, E @ x1, lb, ub, x1, side[1], warm)
        if more < 0:
            return -1
        steps += more
    if not damping > 0.0:
        return steps
    n = x1.shape[0]
    r2 = 0.0
    big = 1.0
    trace = 0.0
    for i in range(6):
        s = -b[6 + i]
        for j in range(n):
            s += A1b[i, j] * x1[j]
            trace += A1b[i, j] * A1b[i, j]
        r2 += s * s
        big = max(big, abs(b[6 + i]))
    if math.sqrt(r2) <= 1e-12 * big:
        return steps  # 1b reachable: no damping, the exact answer stands
    lam = damping * math.sqrt(trace / n)
    Ad = np.zeros((6 + n, n))  # [A_1b; lam I] x ~ [b_1b; 0]
    bd = np.zeros(6 + n)
    for i in range(6):
        bd[i] = b[6 + i]
        for j in range(n):
            Ad[i, j] = A1b[i, j]
    for j in range(n):
        Ad[6 + j, j] = lam
    e = E @ x1
    more = bounded_lsq_eq(Ad, bd, E, e, lb, ub, x1, np.zeros(n, dtype=np.int8), False)
    return -1 if more < 0 else steps + more


@_jit
def solve_degraded(A, packed, level_ends, rank_tol, x1, side, warm, qdot, res, damping=0.0):
    """A tick whose level 1 is out of reach, in two stages, in one call.

    Level 1's optimum ``x1`` within the bounds (:func:`level1_optimum`: 1a, then 1b inside it,
    damped by ``damping`` where 1b is out of reach), then the whole hierarchy by
    :func:`solve_direct` with level 1's targets replaced by ``A_1 x1`` (reachable), so that the
    lower levels are optimised only inside level 1's optimal set; the targets are put back and
    ``res`` is against them. Returns 1 when ``qdot`` holds that answer; 0 when level 1 is reachable
    after all (the direct solve declined a singular arm) or the bounded solve failed; -1 when ``x1``
    holds level 1's optimum but the second stage needs the back-end: ``packed`` then holds the
    staged targets and ``qdot[:m1]`` the original ones (m1 = 12, the cooperative rows).
    """
    m, n = A.shape
    m1 = level_ends[level1_count(level_ends) - 1]
    b = packed[1, n:]
    steps = level1_optimum(A, b, level_ends, packed[0, :n], packed[1, :n], x1, side, warm,
                           damping)
    if steps < 0:
        return 0
    r2 = 0.0
    big = 1.0
    t = np.empty(m1)
    for i in range(m1):
        s = 0.0
        for j in range(n):
            s += A[i, j] * x1[j]
        t[i] = s
        r2 += (s - b[i]) * (s - b[i])
        big = max(big, abs(b[i]))
    if math.sqrt(r2) <= 1e-12 * big:
        return 0
    saved = b[:m1].copy()
    for i in range(m1):
        packed[0, n + i] = t[i]
        packed[1, n + i] = t[i]
    if solve_direct(A, packed, level_ends, rank_tol, qdot, res):
        for i in range(m1):
            packed[0, n + i] = saved[i]
            packed[1, n + i] = saved[i]
        _residuals(A, packed[1, n:], level_ends, qdot, res)
        return 1
    for i in range(m1):
        qdot[i] = saved[i]
    return -1


# -- collision avoidance rows (level 0 inequalities): the compiled geometry's, re-exported ---------

# (re-exported for the callers and tests of before; the module's own functions do not call them)
from .._geometry import box_sdf as _box_sdf  # noqa: E402, F401
from .._geometry import capsule_ends, collision_rows  # noqa: E402, F401
from .._geometry import segment_box as _segment_box  # noqa: E402, F401
from .._geometry import segment_closest as _segment_closest  # noqa: E402, F401
