"""The compiled parts of the PA10's closed-form self-motion map (Numba), see :mod:`qpctrl.selfmotion`.

* :func:`srs_manipulability`: w of a batch of configurations of an offset-free S-R-S arm, from
  its Jacobian's block structure (``selfmotion._srs_manipulability`` documents the formula);
* :func:`swivel_joints`: the joint values and elbow positions along the swivel angle
  (``selfmotion._SwivelSolver.wrapped`` documents the closed form);
* :func:`swivel_turn`: one turn of it, sampled evenly in joint-space arc length.

Per sample, scalars only, no allocation in the loops; the same formulas as the numpy forms
they replace, so the map's figures agree to rounding. Lengths in metres, angles in radians.
All functions are ``@njit(cache=True)`` and call only each other (see :mod:`qpctrl.qp.kernel`
on Numba's cache).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["srs_manipulability", "swivel_joints", "swivel_turn", "SWIVEL_PARAMS"]

_jit = njit(cache=True, error_model="numpy", nogil=True)


@_jit
def _det3(a0, a1, a2, b0, b1, b2, c0, c1, c2):
    """det([a b c]) = a . (b x c)."""
    return a0 * (b1 * c2 - b2 * c1) + a1 * (b2 * c0 - b0 * c2) + a2 * (b0 * c1 - b1 * c0)


@_jit
def srs_manipulability(qa, d_shoulder, upper, fore, out):
    """``out[k]`` = w [m, rad] of the S-R-S arm at ``qa[k]`` (N, 7): rotation chain
    ``Rz Ry Rz Ry Rz Ry Rz``, shoulder centre (0, 0, d_shoulder), elbow ``upper`` along the upper
    arm, wrist centre ``fore`` along the forearm (base frame)."""
    R = np.empty((3, 3))
    S = np.empty((3, 3))
    ax = np.empty((7, 3))
    A = np.empty((4, 3))
    for k in range(qa.shape[0]):
        # frames 1..6 of the chain; axis of joint k+1 is column 1 (Ry) or 2 (Rz) of frame k
        c, s = math.cos(qa[k, 0]), math.sin(qa[k, 0])
        R[0, 0], R[0, 1], R[0, 2] = c, -s, 0.0
        R[1, 0], R[1, 1], R[1, 2] = s, c, 0.0
        R[2, 0], R[2, 1], R[2, 2] = 0.0, 0.0, 1.0
        ax[0, 0], ax[0, 1], ax[0, 2] = 0.0, 0.0, 1.0
        ax[1, 0], ax[1, 1], ax[1, 2] = R[0, 1], R[1, 1], R[2, 1]
        elbow0 = elbow1 = elbow2 = 0.0
        wrist0 = wrist1 = wrist2 = 0.0
        for j in range(1, 6):
            c, s = math.cos(qa[k, j]), math.sin(qa[k, j])
            if j % 2 == 1:  # R @ Ry: columns (c x - s z, y, s x + c z)
                for r in range(3):
                    x, z = R[r, 0], R[r, 2]
                    S[r, 0], S[r, 1], S[r, 2] = x * c - z * s, R[r, 1], x * s + z * c
            else:  # R @ Rz: columns (c x + s y, -s x + c y, z)
                for r in range(3):
                    x, y = R[r, 0], R[r, 1]
                    S[r, 0], S[r, 1], S[r, 2] = x * c + y * s, -x * s + y * c, R[r, 2]
            R[:, :] = S
            # R is now frame j + 1 (1-based), which holds joint j + 2's axis: its column 2
            # after an Ry (the next joint turns about z), else its column 1
            col = 2 if j % 2 == 1 else 1
            ax[j + 1, 0], ax[j + 1, 1], ax[j + 1, 2] = R[0, col], R[1, col], R[2, col]
            if j == 1:  # the elbow: upper along frame 2's z
                elbow0, elbow1, elbow2 = upper * R[0, 2], upper * R[1, 2], d_shoulder + upper * R[2, 2]
            if j == 3:  # the wrist centre: fore along frame 4's z
                wrist0, wrist1, wrist2 = (elbow0 + fore * R[0, 2], elbow1 + fore * R[1, 2],
                                          elbow2 + fore * R[2, 2])
        r_sh0, r_sh1, r_sh2 = wrist0, wrist1, wrist2 - d_shoulder
        r_el0, r_el1, r_el2 = wrist0 - elbow0, wrist1 - elbow1, wrist2 - elbow2
        for i in range(4):
            a0, a1, a2 = ax[i, 0], ax[i, 1], ax[i, 2]
            r0, r1, r2 = (r_sh0, r_sh1, r_sh2) if i < 3 else (r_el0, r_el1, r_el2)
            A[i, 0], A[i, 1], A[i, 2] = a1 * r2 - a2 * r1, a2 * r0 - a0 * r2, a0 * r1 - a1 * r0
        cf0 = _det3(A[1, 0], A[1, 1], A[1, 2], A[2, 0], A[2, 1], A[2, 2], A[3, 0], A[3, 1], A[3, 2])
        cf1 = -_det3(A[0, 0], A[0, 1], A[0, 2], A[2, 0], A[2, 1], A[2, 2], A[3, 0], A[3, 1], A[3, 2])
        cf2 = _det3(A[0, 0], A[0, 1], A[0, 2], A[1, 0], A[1, 1], A[1, 2], A[3, 0], A[3, 1], A[3, 2])
        cf3 = -_det3(A[0, 0], A[0, 1], A[0, 2], A[1, 0], A[1, 1], A[1, 2], A[2, 0], A[2, 1], A[2, 2])
        u0 = ax[0, 0] * cf0 + ax[1, 0] * cf1 + ax[2, 0] * cf2 + ax[3, 0] * cf3
        u1 = ax[0, 1] * cf0 + ax[1, 1] * cf1 + ax[2, 1] * cf2 + ax[3, 1] * cf3
        u2 = ax[0, 2] * cf0 + ax[1, 2] * cf1 + ax[2, 2] * cf2 + ax[3, 2] * cf3
        c00, c01, c02 = ax[4, 0], ax[4, 1], ax[4, 2]
        c10, c11, c12 = ax[5, 0], ax[5, 1], ax[5, 2]
        c20, c21, c22 = ax[6, 0], ax[6, 1], ax[6, 2]
        det_c = _det3(c00, c01, c02, c10, c11, c12, c20, c21, c22)
        j0 = _det3(u0, u1, u2, c10, c11, c12, c20, c21, c22)
        j1 = _det3(c00, c01, c02, u0, u1, u2, c20, c21, c22)
        j2 = _det3(c00, c01, c02, c10, c11, c12, u0, u1, u2)
        w2 = ((cf0 * cf0 + cf1 * cf1 + cf2 * cf2 + cf3 * cf3) * det_c * det_c
              + j0 * j0 + j1 * j1 + j2 * j2)
        out[k] = math.sqrt(max(w2, 0.0))


# swivel_joints' parameter vector: centre (3), radius, v1 (3), v2 (3), shoulder (3), wrist
# centre (3), upper, fore, the signs of S2, E1, W1, E1's value, the wrist rotation (9, row-major)
SWIVEL_PARAMS = 31


@_jit
def swivel_joints(psi, p, q, e):
    """Joint values ``q`` (N, 7) in (-pi, pi] and elbow positions ``e`` (N, 3) [m] at the swivel
    angles ``psi`` (N,) [rad]; ``p`` (SWIVEL_PARAMS,) the solver's constants (see above)."""
    upper, fore = p[16], p[17]
    g2, g, h, e1 = p[18], p[19], p[20], p[21]
    ce, se = math.cos(e1), math.sin(e1)
    # the wrist rotation's columns x_w, y_w, z_w
    xw0, xw1, xw2 = p[22], p[25], p[28]
    yw0, yw1, yw2 = p[23], p[26], p[29]
    zw0, zw1, zw2 = p[24], p[27], p[30]
    for k in range(psi.shape[0]):
        cp, sp = math.cos(psi[k]), math.sin(psi[k])
        ex = p[0] + p[3] * (cp * p[4] + sp * p[7])
        ey = p[1] + p[3] * (cp * p[5] + sp * p[8])
        ez = p[2] + p[3] * (cp * p[6] + sp * p[9])
        dx, dy, dz = (ex - p[10]) * (1.0 / upper), (ey - p[11]) * (1.0 / upper), \
            (ez - p[12]) * (1.0 / upper)
        fx, fy, fz = (p[13] - ex) * (1.0 / fore), (p[14] - ey) * (1.0 / fore), \
            (p[15] - ez) * (1.0 / fore)
        rho = math.hypot(dx, dy)
        s2 = math.atan2(g2 * rho, dz)
        s1 = math.atan2(g2 * dy, g2 * dx)
        # cos and sin of an atan2(y, x) are x / r and y / r (r = hypot(x, y)): no trigonometry
        # but where r = 0 (atan2's own convention there)
        r = math.hypot(rho, dz)
        if rho > 0.0 and r > 0.0:
            c1, n1, c2, n2 = g2 * dx / rho, g2 * dy / rho, dz / r, g2 * rho / r
        else:
            c1, n1, c2, n2 = math.cos(s1), math.sin(s1), math.cos(s2), math.sin(s2)
        flx = c1 * c2 * fx + n1 * c2 * fy - n2 * fz
        fly = -n1 * fx + c1 * fy
        s3 = math.atan2(g * fly, g * flx)
        r = math.hypot(flx, fly)
        if r > 0.0:
            c3, n3 = g * flx / r, g * fly / r
        else:
            c3, n3 = math.cos(s3), math.sin(s3)
        a_z = c1 * c2 * zw0 + n1 * c2 * zw1 - n2 * zw2
        b_z = -n1 * zw0 + c1 * zw1
        d_z = dx * zw0 + dy * zw1 + dz * zw2
        r02 = ce * (c3 * a_z + n3 * b_z) - se * d_z
        r12 = -n3 * a_z + c3 * b_z
        r20 = fx * xw0 + fy * xw1 + fz * xw2
        r21 = fx * yw0 + fy * yw1 + fz * yw2
        r22 = fx * zw0 + fy * zw1 + fz * zw2
        q[k, 0], q[k, 1], q[k, 2], q[k, 3] = s1, s2, s3, e1
        q[k, 4] = math.atan2(h * r12, h * r02)
        q[k, 5] = math.atan2(h * math.hypot(r02, r12), r22)
        q[k, 6] = math.atan2(h * r21, -h * r20)
        e[k, 0], e[k, 1], e[k, 2] = ex, ey, ez


_TWO_PI = 2.0 * math.pi


@_jit
def _wrap(d):
    """``remainder(d + pi, 2 pi) - pi``, bit for bit, without the division where d + pi is
    already in [0, 2 pi) (remainder returns it unchanged there)."""
    x = d + math.pi
    if not 0.0 <= x < _TWO_PI:
        x = np.remainder(x, _TWO_PI)
    return x - math.pi


@_jit
def _wrap_diff(qw, out):
    """``out[i] = remainder(qw[i + 1] - qw[i] + pi, 2 pi) - pi`` (the joints' steps wrapped to
    [-pi, pi)), and returns their norms (n - 1,)."""
    n = qw.shape[0] - 1
    seg = np.empty(n)
    for i in range(n):
        s = 0.0
        for j in range(7):
            d = _wrap(qw[i + 1, j] - qw[i, j])
            out[i, j] = d
            s += d * d
        seg[i] = math.sqrt(s)
    return seg


@_jit
def swivel_turn(p, q0, step):
    """One full turn of the swivel angle from ``q0`` (7,) [rad], unwrapped (continuous from q0),
    spaced evenly by at most ``step`` of joint-space arc length [rad]; ``p`` as
    :func:`swivel_joints`. Returns (q (N + 1, 7), elbow (N + 1, 3)) (see
    ``selfmotion._SwivelSolver.turn``): 257 angles, intervals coarser than step / 2 in joint
    space subdivided (at most 8 rounds, 64 parts each), the arc length integrated over them and
    the samples placed evenly along it."""
    t = np.linspace(0.0, _TWO_PI, 257)
    qw = np.empty((257, 7))
    swivel_joints(t, p, qw, np.empty((257, 3)))
    fine = 0.5 * step
    for _ in range(8):  # subdivide the intervals that are coarse in joint space
        dq = np.empty((qw.shape[0] - 1, 7))
        seg = _wrap_diff(qw, dq)
        total = 0
        for i in range(seg.shape[0]):
            if seg[i] > fine:
                total += min(int(math.ceil(seg[i] / fine)), 64) - 1
        if total == 0:
            break
        new_t = np.empty(total)
        r = 0
        for i in range(seg.shape[0]):
            if seg[i] > fine:
                k = min(int(math.ceil(seg[i] / fine)), 64)
                for m in range(1, k):
                    new_t[r] = t[i] + (m / k) * (t[i + 1] - t[i])
                    r += 1
        new_q = np.empty((total, 7))
        swivel_joints(new_t, p, new_q, np.empty((total, 3)))
        all_t = np.concatenate((t, new_t))
        order = np.argsort(all_t, kind="mergesort")  # stable
        all_q = np.concatenate((qw, new_q))
        t = all_t[order]
        qw = np.empty((order.shape[0], 7))
        for i in range(order.shape[0]):
            qw[i] = all_q[order[i]]
    dq = np.empty((qw.shape[0] - 1, 7))
    seg = _wrap_diff(qw, dq)
    q_fine = np.empty_like(qw)
    acc = np.zeros(7)
    q_fine[0] = q0
    for i in range(dq.shape[0]):
        for j in range(7):
            acc[j] += dq[i, j]
            q_fine[i + 1, j] = q0[j] + acc[j]
    s = np.empty(seg.shape[0] + 1)
    s[0] = 0.0
    for i in range(seg.shape[0]):
        s[i + 1] = s[i] + seg[i]
    n = max(int(math.ceil(s[-1] / step)), 4)
    t_s = np.interp(np.linspace(0.0, s[-1], n + 1), s, t)
    t_s[0], t_s[-1] = 0.0, _TWO_PI
    q_s, elbow = np.empty((n + 1, 7)), np.empty((n + 1, 3))
    swivel_joints(t_s, p, q_s, elbow)
    left = np.searchsorted(t, t_s, side="right") - 1
    for i in range(n + 1):
        k = min(max(left[i], 0), t.shape[0] - 1)
        for j in range(7):
            jump = _wrap(q_s[i, j] - qw[k, j])
            q_s[i, j] = q_fine[k, j] + jump
    q_s[0] = q0
    return q_s, elbow
