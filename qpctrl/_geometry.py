"""The compiled geometry (Numba), one implementation of each routine, for every caller.

* :func:`segment_closest`: the closest points of two 3-D segments (the collision rows', the
  rehearsal's :func:`qpctrl.safety.segment_distance` through
  :func:`qpctrl.qp.collision_limit.closest_points`, the self-motion map's capsule gaps);
* :func:`box_sdf`: a point's signed distance to a box (the rows' segment-box distance, the
  rehearsal's :func:`qpctrl.safety.point_box_distance`, the map's arm-object gaps);
* :func:`segment_box`: a segment's signed distance to a box, exact outside;
* :func:`collision_rows`: the velocity-damper rows of :class:`qpctrl.qp.CollisionAvoidance`;
* batched forms for numpy callers: :func:`segment_distances`, :func:`point_box_distances` and
  the map's whole clearance, :func:`skeleton_clearances`.

Lengths in metres. All functions are ``@njit(cache=True)`` and call only each other: Numba's
cache of a function is invalidated only by changes to its own source file, so everything a
compiled function here calls lives in this file (as for :mod:`qpctrl.qp.kernel`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["segment_closest", "box_sdf", "segment_box", "capsule_ends", "collision_rows",
           "segment_distances", "point_box_distances", "skeleton_clearances"]

_jit = njit(cache=True, error_model="numpy", nogil=True)


# -- segments and boxes ----------------------------------------------------------------------------

@_jit
def segment_closest(p0, p1, q0, q1, c1, c2):
    """The closest points c1 on [p0, p1] and c2 on [q0, q1] (3-D), in scalars (no allocation)."""
    d10, d11, d12 = p1[0] - p0[0], p1[1] - p0[1], p1[2] - p0[2]
    d20, d21, d22 = q1[0] - q0[0], q1[1] - q0[1], q1[2] - q0[2]
    r0, r1, r2 = p0[0] - q0[0], p0[1] - q0[1], p0[2] - q0[2]
    a = d10 * d10 + d11 * d11 + d12 * d12
    e = d20 * d20 + d21 * d21 + d22 * d22
    f = d20 * r0 + d21 * r1 + d22 * r2
    s = t = 0.0
    if a > 1e-12 or e > 1e-12:
        if a <= 1e-12:
            t = min(max(f / e, 0.0), 1.0)
        else:
            c = d10 * r0 + d11 * r1 + d12 * r2
            if e <= 1e-12:
                s = min(max(-c / a, 0.0), 1.0)
            else:
                b = d10 * d20 + d11 * d21 + d12 * d22
                denom = a * e - b * b
                s = min(max((b * f - c * e) / denom, 0.0), 1.0) if denom > 1e-12 else 0.0
                t = (b * s + f) / e
                if t < 0.0:
                    s, t = min(max(-c / a, 0.0), 1.0), 0.0
                elif t > 1.0:
                    s, t = min(max((b - c) / a, 0.0), 1.0), 1.0
    c1[0], c1[1], c1[2] = p0[0] + s * d10, p0[1] + s * d11, p0[2] + s * d12
    c2[0], c2[1], c2[2] = q0[0] + t * d20, q0[1] + t * d21, q0[2] + t * d22


@_jit
def _point_velocity_dot(J, arm, col, pt, n0, n1, n2):
    """n . (velocity of the world point ``pt`` moved by column ``col`` of arm ``arm``'s spatial
    Jacobian): n . (v + w x p)."""
    w0, w1, w2 = J[arm, 3, col], J[arm, 4, col], J[arm, 5, col]
    v0 = J[arm, 0, col] + w1 * pt[2] - w2 * pt[1]
    v1 = J[arm, 1, col] + w2 * pt[0] - w0 * pt[2]
    v2 = J[arm, 2, col] + w0 * pt[1] - w1 * pt[0]
    return n0 * v0 + n1 * v1 + n2 * v2


@_jit
def box_sdf(x0, x1, x2, half, out):
    """Signed distance of the point (x0, x1, x2), in the box's frame, to the box of half sizes
    ``half`` (negative inside); ``out`` gets the nearest point of the box's surface."""
    d0, d1, d2 = abs(x0) - half[0], abs(x1) - half[1], abs(x2) - half[2]
    if d0 > 0.0 or d1 > 0.0 or d2 > 0.0:
        out[0] = min(max(x0, -half[0]), half[0])
        out[1] = min(max(x1, -half[1]), half[1])
        out[2] = min(max(x2, -half[2]), half[2])
        e0, e1, e2 = x0 - out[0], x1 - out[1], x2 - out[2]
        return math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    out[0], out[1], out[2] = x0, x1, x2
    if d0 >= d1 and d0 >= d2:  # inside: the nearest face
        out[0] = half[0] if x0 >= 0.0 else -half[0]
        return d0
    if d1 >= d2:
        out[1] = half[1] if x1 >= 0.0 else -half[1]
        return d1
    out[2] = half[2] if x2 >= 0.0 else -half[2]
    return d2


@_jit
def _sdf_at(l0, l1, t, half, out):
    """The box's signed distance at the point l0 + t (l1 - l0) (box frame); ``out``: its
    nearest surface point."""
    return box_sdf(l0[0] + t * (l1[0] - l0[0]), l0[1] + t * (l1[1] - l0[1]),
                    l0[2] + t * (l1[2] - l0[2]), half, out)


@_jit
def _segment_box_outside(l0, l1, half, ts, c_seg):
    """The exact distance of segment [l0, l1] to the box (box frame) when the segment stays
    outside it, with the segment's nearest point c_seg; -1.0 if the segment enters the box.

    Between the (at most six) parameters where a coordinate crosses a face plane the set of
    coordinates outside their slab is fixed, so the squared distance is one quadratic in t there:
    its minimum, clipped to the interval, for each interval. ``ts``: (8,) work array.
    """
    n = 1
    ts[0] = 0.0
    for x in range(3):
        dx = l1[x] - l0[x]
        if abs(dx) > 1e-15:
            t = (-half[x] - l0[x]) / dx
            if 0.0 < t < 1.0:
                ts[n] = t
                n += 1
            t = (half[x] - l0[x]) / dx
            if 0.0 < t < 1.0:
                ts[n] = t
                n += 1
    ts[n] = 1.0
    n += 1
    for i in range(1, n):  # insertion sort, n <= 8
        v = ts[i]
        j = i - 1
        while j >= 0 and ts[j] > v:
            ts[j + 1] = ts[j]
            j -= 1
        ts[j + 1] = v
    best, t_best = np.inf, 0.0
    for k in range(n - 1):
        ta, tb = ts[k], ts[k + 1]
        if tb - ta <= 1e-15 and n > 2:
            continue
        tm = 0.5 * (ta + tb)
        qa = qb = qc = 0.0
        outside = False
        for x in range(3):
            dx = l1[x] - l0[x]
            v = l0[x] + tm * dx
            if v > half[x]:
                c = half[x]
            elif v < -half[x]:
                c = -half[x]
            else:
                continue
            outside = True
            e = l0[x] - c
            qa += dx * dx
            qb += 2.0 * dx * e
            qc += e * e
        if not outside:
            return -1.0  # this part of the segment is inside the box
        t = -qb / (2.0 * qa) if qa > 0.0 else ta
        t = min(max(t, ta), tb)
        f2 = (qa * t + qb) * t + qc
        if f2 < best:
            best, t_best = f2, t
    for x in range(3):
        c_seg[x] = l0[x] + t_best * (l1[x] - l0[x])
    return math.sqrt(max(best, 0.0))


@_jit
def segment_box(l0, l1, half, slack, ts, c_seg, c_box):
    """The point c_seg of segment [l0, l1] nearest the box (both in the box's frame), the box's
    nearest point c_box and their signed distance [m] (negative: penetration); or, when the
    segment is surely farther than ``slack`` [m], a lower bound of the distance.

    The bound: the signed distance is 1-Lipschitz, so no point of the segment is closer than the
    nearest of its ends and mid-point less a quarter of its length. Outside the box the distance is exact
    (:func:`_segment_box_outside`); a segment that enters the box is solved by golden-section
    search on the signed distance (convex: one minimum) to 1e-9 of its length.
    """
    length = math.sqrt((l1[0] - l0[0]) ** 2 + (l1[1] - l0[1]) ** 2 + (l1[2] - l0[2]) ** 2)
    lower = min(_sdf_at(l0, l1, 0.0, half, c_box), _sdf_at(l0, l1, 0.5, half, c_box),
                _sdf_at(l0, l1, 1.0, half, c_box)) - 0.25 * length
    if lower >= slack:
        return lower
    d = _segment_box_outside(l0, l1, half, ts, c_seg)
    if d >= 0.0:
        return box_sdf(c_seg[0], c_seg[1], c_seg[2], half, c_box)
    g = 0.6180339887498949
    lo, hi = 0.0, 1.0
    a = hi - g * (hi - lo)
    b = lo + g * (hi - lo)
    fa, fb = _sdf_at(l0, l1, a, half, c_box), _sdf_at(l0, l1, b, half, c_box)
    for _ in range(44):
        if fa <= fb:
            hi, b, fb = b, a, fa
            a = hi - g * (hi - lo)
            fa = _sdf_at(l0, l1, a, half, c_box)
        else:
            lo, a, fa = a, b, fb
            b = lo + g * (hi - lo)
            fb = _sdf_at(l0, l1, b, half, c_box)
    t = 0.5 * (lo + hi)
    for x in range(3):
        c_seg[x] = l0[x] + t * (l1[x] - l0[x])
    return box_sdf(c_seg[0], c_seg[1], c_seg[2], half, c_box)


@_jit
def capsule_ends(points, cap_i, cap_f, ends):
    """World end points ``ends[:, :2]`` (C, 2, 3) of the capsules: ``R a + p`` of their joint frames.

    Args:
        points: (P, 2, 3, 4) [R | p] of the joint frames, per arm (a live view).
        cap_i: (C, 3) int rows (arm, point index, joints that move it); cap_f: (C, 7) float rows
            (a (3,), b (3,) in the joint's frame [m], radius [m]).
    """
    for c in range(cap_i.shape[0]):
        arm, p = cap_i[c, 0], cap_i[c, 1]
        for e in range(2):
            for x in range(3):
                ends[c, e, x] = (points[p, arm, x, 0] * cap_f[c, 3 * e]
                                 + points[p, arm, x, 1] * cap_f[c, 3 * e + 1]
                                 + points[p, arm, x, 2] * cap_f[c, 3 * e + 2] + points[p, arm, x, 3])


@_jit
def collision_rows(points, J, tips, ints, floats, ends, G, h, closest):
    """Velocity-damper rows ``G qdot <= h`` for the capsule pairs within detection.

    The geometry packed in two arrays (few arguments: a compiled call's cost grows with them):
    ``ints`` (1 + C + K + M, 3): row 0 (C, K, M), then the C capsules (arm, point index, joints
    that move it), the K arm–arm pairs (i, j, 0), the M arm–object capsules (i, 0, 0);
    ``floats`` (1 + C, 7): row 0 (minimum [m], detection [m], gain, dt [s], the object box's
    half sizes [m]), then the capsules (a (3,), b (3,) [m] in the joint's frame, radius [m]).
    See :func:`_collision_rows` for the rest; returns the number of rows written.
    """
    C, K, M = ints[0, 0], ints[0, 1], ints[0, 2]
    return _collision_rows(points, J, tips, ints[1:1 + C], floats[1:1 + C],
                           ints[1 + C:1 + C + K, :2], ints[1 + C + K:1 + C + K + M, 0],
                           floats[0, 4:7], floats[0, :4], ends, G, h, closest)


@_jit
def _collision_rows(points, J, tips, cap_i, cap_f, pairs, objects, half, params, ends, G, h,
                    closest):
    """Velocity-damper rows ``G qdot <= h`` for the capsule pairs within detection.

    Arm–arm pairs (capsule i of arm 1, capsule j of arm 2) and arm–object pairs (a capsule of
    arm a against the object box, carried by arm a's hand: the object frame is that arm's stick
    tip), each with the rate of its distance, ``d' = n^T (v_1 - v_2)`` at the witness points.

    Args:
        points: (P, 2, 3, 4) [R | p] of the capsules' joint frames, per arm (a live view).
        J: (2, 6, n) spatial Jacobians; tips: (2, 3, 4) [R | p] of the stick tips (the object
            frame as each hand carries it).
        cap_i, cap_f: the capsules (see :func:`capsule_ends`); pairs: (K, 2) int capsule
            indices of the arm–arm pairs; objects: (M,) int capsule indices tested against the
            object; half: (3,) the object box's half sizes [m].
        params: (minimum [m], detection [m], gain, dt [s]).
        ends: (C, 3, 3) work array (the ends, then the bounding sphere's radius);
        G: (K + M, 2n) and h: (K + M,) written from row 0;
        closest: (2,) the smallest surface gap [m] (a pair found farther than ``detection`` by
            its bounds counts with that lower bound of its gap) and its pair's index
            (arm–arm k, or K + m for arm–object m).

    Returns the number of rows written.
    """
    minimum, detection, gain, dt = params[0], params[1], params[2], params[3]
    nv = G.shape[1]
    na = nv // 2
    capsule_ends(points, cap_i, cap_f, ends)
    work = np.empty((13, 3))  # c1, c2, local ends, box and segment points, segment ends, ts
    c1, c2, l0, l1, cb, cs = work[0], work[1], work[2], work[3], work[4], work[5]
    p0, p1, q0, q1 = work[6], work[7], work[8], work[9]
    ts = work[10:].reshape(9)[:8]
    k = 0
    closest[0], closest[1] = np.inf, -1.0
    K = pairs.shape[0]
    # bounding spheres of the capsules: centre (mid-point) and radius (half length + radius)
    C = cap_i.shape[0]
    for c in range(C):
        r2 = 0.0
        for x in range(3):
            r2 += (ends[c, 1, x] - ends[c, 0, x]) ** 2
        ends[c, 2, 0] = 0.5 * math.sqrt(r2) + cap_f[c, 6]
    for m in range(K):
        i, j = pairs[m, 0], pairs[m, 1]
        # broad phase: the spheres' gap is a lower bound of the capsules'
        s0 = 0.5 * (ends[i, 0, 0] + ends[i, 1, 0] - ends[j, 0, 0] - ends[j, 1, 0])
        s1 = 0.5 * (ends[i, 0, 1] + ends[i, 1, 1] - ends[j, 0, 1] - ends[j, 1, 1])
        s2 = 0.5 * (ends[i, 0, 2] + ends[i, 1, 2] - ends[j, 0, 2] - ends[j, 1, 2])
        lower = math.sqrt(s0 * s0 + s1 * s1 + s2 * s2) - ends[i, 2, 0] - ends[j, 2, 0]
        if lower >= detection:
            if lower < closest[0]:
                closest[0], closest[1] = lower, m
            continue
        for x in range(3):
            p0[x], p1[x] = ends[i, 0, x], ends[i, 1, x]
            q0[x], q1[x] = ends[j, 0, x], ends[j, 1, x]
        segment_closest(p0, p1, q0, q1, c1, c2)
        n0, n1, n2 = c1[0] - c2[0], c1[1] - c2[1], c1[2] - c2[2]
        gap = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
        d = gap - cap_f[i, 6] - cap_f[j, 6]
        if d < closest[0]:
            closest[0], closest[1] = d, m
        if d >= detection or gap < 1e-9:
            continue
        n0, n1, n2 = n0 / gap, n1 / gap, n2 / gap
        for c in range(nv):
            G[k, c] = 0.0
        for col in range(cap_i[i, 2]):  # G = -n^T [J_c1, -J_c2]
            G[k, col] = -_point_velocity_dot(J, 0, col, c1, n0, n1, n2)
        for col in range(cap_i[j, 2]):
            G[k, na + col] = _point_velocity_dot(J, 1, col, c2, n0, n1, n2)
        h[k] = gain * (d - minimum) / dt
        k += 1
    reach = math.sqrt(half[0] * half[0] + half[1] * half[1] + half[2] * half[2])
    for m in range(objects.shape[0]):
        i = objects[m]
        arm = cap_i[i, 0]
        # broad phase: the capsule's bounding sphere against the box's (no rotation needed)
        s0 = 0.5 * (ends[i, 0, 0] + ends[i, 1, 0]) - tips[arm, 0, 3]
        s1 = 0.5 * (ends[i, 0, 1] + ends[i, 1, 1]) - tips[arm, 1, 3]
        s2 = 0.5 * (ends[i, 0, 2] + ends[i, 1, 2]) - tips[arm, 2, 3]
        lower = math.sqrt(s0 * s0 + s1 * s1 + s2 * s2) - ends[i, 2, 0] - reach
        if lower >= detection:
            if lower < closest[0]:
                closest[0], closest[1] = lower, K + m
            continue
        for e in range(2):  # the segment in the box's frame: R^T (x - o)
            for x in range(3):
                v = 0.0
                for y in range(3):
                    v += tips[arm, y, x] * (ends[i, e, y] - tips[arm, y, 3])
                if e == 0:
                    l0[x] = v
                else:
                    l1[x] = v
        sd = segment_box(l0, l1, half, detection + cap_f[i, 6], ts, cs, cb)
        d = sd - cap_f[i, 6]
        if d < closest[0]:
            closest[0], closest[1] = d, K + m
        if d >= detection:  # (or a lower bound of the gap beyond detection)
            continue
        # the normal from the box to the segment, world axes (inside: the nearest face's)
        e0, e1, e2 = cs[0] - cb[0], cs[1] - cb[1], cs[2] - cb[2]
        norm = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
        if norm < 1e-12:
            continue
        if sd < 0.0:
            e0, e1, e2 = -e0, -e1, -e2
        e0, e1, e2 = e0 / norm, e1 / norm, e2 / norm
        n0 = tips[arm, 0, 0] * e0 + tips[arm, 0, 1] * e1 + tips[arm, 0, 2] * e2
        n1 = tips[arm, 1, 0] * e0 + tips[arm, 1, 1] * e1 + tips[arm, 1, 2] * e2
        n2 = tips[arm, 2, 0] * e0 + tips[arm, 2, 1] * e1 + tips[arm, 2, 2] * e2
        for x in range(3):  # the witness points in the world
            c1[x] = (tips[arm, x, 0] * cs[0] + tips[arm, x, 1] * cs[1] + tips[arm, x, 2] * cs[2]
                     + tips[arm, x, 3])
            c2[x] = (tips[arm, x, 0] * cb[0] + tips[arm, x, 1] * cb[1] + tips[arm, x, 2] * cb[2]
                     + tips[arm, x, 3])
        for c in range(nv):
            G[k, c] = 0.0
        # d' = n^T (v_c1 - v_c2): the capsule's point moves with the first joints, the box's
        # point with all of the arm's joints (the object is carried by this arm's hand)
        for col in range(na):
            g = _point_velocity_dot(J, arm, col, c2, n0, n1, n2)
            if col < cap_i[i, 2]:
                g -= _point_velocity_dot(J, arm, col, c1, n0, n1, n2)
            G[k, na * arm + col] = g
        h[k] = gain * (d - minimum) / dt
        k += 1
    return k


# -- batched forms (numpy callers) -----------------------------------------------------------------

@_jit
def segment_distances(p0, p1, q0, q1, out):
    """``out[k]`` = the shortest distance [m] between segments [p0[k], p1[k]] and [q0[k], q1[k]],
    all (N, 3); by :func:`segment_closest`."""
    c1, c2 = np.empty(3), np.empty(3)
    for k in range(p0.shape[0]):
        segment_closest(p0[k], p1[k], q0[k], q1[k], c1, c2)
        e0, e1, e2 = c1[0] - c2[0], c1[1] - c2[1], c1[2] - c2[2]
        out[k] = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)


@_jit
def _box_local_sdf(x0, x1, x2, T, half, work):
    """:func:`box_sdf` of the world point (x0, x1, x2) to the box at pose T (4, 4) [m]."""
    d0, d1, d2 = x0 - T[0, 3], x1 - T[1, 3], x2 - T[2, 3]
    return box_sdf(d0 * T[0, 0] + d1 * T[1, 0] + d2 * T[2, 0],
                   d0 * T[0, 1] + d1 * T[1, 1] + d2 * T[2, 1],
                   d0 * T[0, 2] + d1 * T[1, 2] + d2 * T[2, 2], half, work)


@_jit
def point_box_distances(points, T, half, out):
    """``out[k]`` = the signed distance [m] of ``points[k]`` (N, 3, world) to the box of half
    sizes ``half`` (3,) at pose ``T`` (4, 4), negative inside; by :func:`box_sdf`."""
    work = np.empty(3)
    for k in range(points.shape[0]):
        out[k] = _box_local_sdf(points[k, 0], points[k, 1], points[k, 2], T, half, work)


# The self-motion map's skeleton capsules (qpctrl.selfmotion): capsule k of an arm joins skeleton
# points SKELETON[k]; the hand capsule (3) has no arm-object gap and no pair with the other hand's.
SKELETON = ((0, 1), (1, 2), (2, 3), (3, 5))
_SAMPLES = 12  # points along a capsule's segment for its arm-object gap


@_jit
def _moves(moving_arm, arm, capsule):
    return moving_arm < 0 or (arm == moving_arm and (capsule == 1 or capsule == 2))


@_jit
def skeleton_clearances(points, T, has_object, radii, half, moving_arm, out):
    """The smallest skeleton-capsule gap [m] of each of N skeletons, ``out`` (N,).

    Args:
        points: (N, 2, 6, 3) skeleton points of both arms [m] (``DualArm.skeleton_points``).
        T: (4, 4) the object's pose, read when ``has_object``; half: (3,) its half sizes [m].
        radii: (2, 4) the capsules' radii [m].
        moving_arm: -1, or the arm whose elbow (point 2) alone differs between the samples: the
            gaps that do not involve it are computed once, from sample 0.

    Arm-arm: the exact capsule gaps (every capsule pair but hand-hand). Arm-object: the box's
    signed distance at 12 evenly spaced points of each capsule's segment (not the hand's), less
    the radius.
    """
    n = points.shape[0]
    c1, c2, work = np.empty(3), np.empty(3), np.empty(3)
    static = np.inf
    for k in range(n):
        out[k] = np.inf
    for i in range(4):
        a0, a1 = SKELETON[i]
        for j in range(4):
            if i == 3 and j == 3:
                continue
            b0, b1 = SKELETON[j]
            moving = _moves(moving_arm, 0, i) or _moves(moving_arm, 1, j)
            rad = radii[0, i] + radii[1, j]
            for k in range(n if moving else 1):
                segment_closest(points[k, 0, a0], points[k, 0, a1], points[k, 1, b0],
                                points[k, 1, b1], c1, c2)
                e0, e1, e2 = c1[0] - c2[0], c1[1] - c2[1], c1[2] - c2[2]
                gap = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2) - rad
                if not moving:
                    static = min(static, gap)
                elif gap < out[k]:
                    out[k] = gap
    if has_object:
        for arm in range(2):
            for i in range(3):
                a0, a1 = SKELETON[i]
                moving = _moves(moving_arm, arm, i)
                for k in range(n if moving else 1):
                    best = np.inf
                    for m in range(_SAMPLES):
                        s = m / (_SAMPLES - 1.0)
                        p, q = points[k, arm, a0], points[k, arm, a1]
                        d = _box_local_sdf(p[0] + s * (q[0] - p[0]), p[1] + s * (q[1] - p[1]),
                                           p[2] + s * (q[2] - p[2]), T, half, work)
                        best = min(best, d)
                    gap = best - radii[arm, i]
                    if not moving:
                        static = min(static, gap)
                    elif gap < out[k]:
                        out[k] = gap
    for k in range(n):
        out[k] = min(out[k], static)
