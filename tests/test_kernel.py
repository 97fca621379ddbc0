"""The compiled tick kernels (qpctrl.qp.kernel) against Pinocchio and numpy references."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import qpctrl
from qpctrl.description import DUAL_SCENE
from qpctrl.qp import JointLimits, kernel


def _unit(rng):
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


ANGLES = [0.0, 1e-12, 1e-7, 1e-4, 0.3, 1.5, np.pi / 2, 2.5, np.pi - 1e-4, np.pi - 1e-8, np.pi]


@pytest.mark.parametrize("theta", ANGLES)
def test_exp3_and_log3_match_pinocchio(theta):
    rng = np.random.default_rng(int(theta * 1e6) % 1000)
    for _ in range(200):
        w = theta * _unit(rng)
        R = np.empty((3, 3))
        kernel.exp3(*w, R)
        np.testing.assert_allclose(R, pin.exp3(w), atol=2e-15)
        out = np.empty(3)
        kernel.log3(pin.exp3(w), out)
        if theta > np.pi - 1e-6:  # w and -w are the same rotation at pi: compare rotations
            np.testing.assert_allclose(pin.exp3(out), pin.exp3(w), atol=1e-12)
            assert abs(np.linalg.norm(out) - theta) < 1e-12
        else:
            np.testing.assert_allclose(out, w, atol=3e-15)


def test_write_bounds_is_the_clipped_formula(robot):
    rng = np.random.default_rng(3)
    vb = JointLimits(robot.lower, robot.upper, robot.velocity_limit, 0.001, 0.5)
    out = np.empty((2, 14))
    for _ in range(200):
        q = rng.uniform(robot.lower - 0.1, robot.upper + 0.1)  # some outside the limits
        vb.compute(q, out)
        lb = np.clip((robot.lower - q) * 500.0, -robot.velocity_limit, robot.velocity_limit)
        ub = np.clip((robot.upper - q) * 500.0, -robot.velocity_limit, robot.velocity_limit)
        np.testing.assert_allclose(out, [lb, ub], rtol=0, atol=1e-12)
        assert np.all(out[0] <= out[1])


def _packed(A, b, lb, ub):
    n = A.shape[1]
    packed = np.empty((2, n + len(b)))
    packed[0, :n], packed[1, :n], packed[:, n:] = lb, ub, b
    return packed


def _cooperative_rows(rng, redundancy):
    """A random problem with the structure assemble writes: J_c from two tip Jacobians, then
    (redundancy mode) one selector row per arm."""
    Jt1, Jt2 = rng.normal(size=(6, 7)), rng.normal(size=(6, 7))
    rows = [np.hstack([0.5 * Jt1, 0.5 * Jt2]), np.hstack([Jt1, -Jt2])]
    if redundancy:
        sel = np.zeros((2, 14))
        sel[0, 2], sel[1, 7 + 2] = 1.0, 1.0
        rows.append(sel)
    A = np.vstack(rows)
    ends = np.array([12, 14] if redundancy else [12], dtype=np.int64)
    return A, rng.normal(size=A.shape[0]), ends


def test_min_norm_matches_lstsq_and_its_null_vector_is_orthogonal():
    rng = np.random.default_rng(5)
    for m in range(1, 7):
        rows, rhs = rng.normal(size=(m, 7)), rng.normal(size=m)
        y, null = np.empty(7), np.empty(7)
        assert kernel.min_norm(rows, rhs, 1e-9, y, null)
        np.testing.assert_allclose(y, np.linalg.lstsq(rows, rhs, rcond=None)[0], atol=1e-12)
        assert abs(np.linalg.norm(null) - 1.0) < 1e-14 and np.all(np.abs(rows @ null) < 1e-13)
    rows[-1] = 2.0 * rows[0] - rows[1]  # dependent on the rows above it
    assert not kernel.min_norm(rows, rhs, 1e-9, y, null)


@pytest.mark.parametrize("redundancy", [False, True], ids=["cooperative", "redundancy"])
def test_solve_direct_is_the_minimum_norm_solution(redundancy):
    rng = np.random.default_rng(int(redundancy))
    for _ in range(300):
        A, b, ends = _cooperative_rows(rng, redundancy)
        ref = np.linalg.lstsq(A, b, rcond=None)[0]  # minimum norm for full row rank
        x, res = np.empty(14), np.empty(len(ends))
        big = np.full(14, 1e9)
        assert kernel.solve_direct(A, _packed(A, b, -big, big), ends, 1e-9, x, res)
        np.testing.assert_allclose(x, ref, atol=1e-10 * max(1.0, np.abs(ref).max()))
        assert np.all(res < 1e-10)


def _lexicographic_reference(A, b, lb, ub):
    """The per-arm hierarchy by brute force: level 1 exactly, then level 2, then the norm, over
    a fine grid of the self-motion parameter and a polish (independent of the kernel's algebra)."""
    x = np.empty(14)
    for a in range(2):
        sl = slice(7 * a, 7 * a + 7)
        J = (1.0 if a == 0 else -1.0) * A[6:12, sl]
        c = b[:6] + (0.5 if a == 0 else -0.5) * b[6:12]
        x0 = np.linalg.pinv(J) @ c
        nv = np.linalg.svd(J)[2][-1]
        ts = np.linspace(-20.0, 20.0, 400001)
        X = x0[None] + ts[:, None] * nv[None]
        ok = np.all((X >= lb[sl] - 1e-12) & (X <= ub[sl] + 1e-12), axis=1)
        assert ok.any()
        ts, X = ts[ok], X[ok]
        cost = (X @ A[12 + a, sl] - b[12 + a]) ** 2 + 1e-12 * np.sum(X * X, axis=1)
        x[sl] = X[int(np.argmin(cost))]
    return x


def test_solve_direct_saturates_along_the_self_motion_like_the_hierarchy():
    rng = np.random.default_rng(7)
    saturated = 0
    for _ in range(60):
        A, b, ends = _cooperative_rows(rng, True)
        b[12:] *= 20.0  # rates far beyond what the bounds allow
        free = np.linalg.lstsq(A[:12], b[:12], rcond=None)[0]
        lb, ub = free - rng.uniform(0.5, 3.0, 14), free + rng.uniform(0.5, 3.0, 14)
        x, res = np.empty(14), np.empty(2)
        assert kernel.solve_direct(A, _packed(A, b, lb, ub), ends, 1e-9, x, res)
        assert np.all(x >= lb) and np.all(x <= ub) and res[0] < 1e-10
        ref = _lexicographic_reference(A, b, lb, ub)
        np.testing.assert_allclose(x, ref, atol=1e-3)  # the grid's resolution
        assert res[1] <= np.linalg.norm(A[12:] @ ref - b[12:]) + 1e-9  # level 2 no worse
        saturated += bool(res[1] > 1e-6)
    assert saturated >= 30  # most problems really saturate level 2 (else the test shows little)


def test_solve_direct_without_authority_takes_the_minimum_norm():
    rng = np.random.default_rng(0)
    A, b, ends = _cooperative_rows(rng, True)
    A[13, 7:] = A[6, 7:]  # arm 2's level-2 row in the span of its tip Jacobian
    x, res = np.empty(14), np.empty(2)
    big = np.full(14, 1e9)
    assert kernel.solve_direct(A, _packed(A, b, -big, big), ends, 1e-9, x, res)
    J_t2, c2 = -A[6:12, 7:], b[:6] - 0.5 * b[6:12]
    np.testing.assert_allclose(x[7:], np.linalg.pinv(J_t2) @ c2, atol=1e-10)  # level 3: min norm
    assert res[1] > 1e-3  # level 2 is not met (the tick is DEGRADED, naming level 2)


def test_solve_direct_declines_unreachable_level1_singular_arms_and_nan():
    rng = np.random.default_rng(0)
    A, b, ends = _cooperative_rows(rng, True)
    x, res = np.empty(14), np.empty(2)
    big = np.full(14, 1e9)
    free = np.linalg.lstsq(A[:12], b[:12], rcond=None)[0]
    lb, ub = -big.copy(), big.copy()
    lb[:7] = ub[:7] = 0.0  # arm 1 frozen: its level 1 cannot be met
    assert np.any(np.abs(free[:7]) > 1e-6)  # (the random problem does need arm 1 to move)
    assert not kernel.solve_direct(A, _packed(A, b, lb, ub), ends, 1e-9, x, res)
    A_dep = A.copy()  # arm 1's tip Jacobian loses rank: a singular arm
    A_dep[[4, 10], :7] = 0.3 * A[[2, 8], :7] - 2.0 * A[[3, 9], :7]
    assert not kernel.solve_direct(A_dep, _packed(A_dep, b, -big, big), ends, 1e-9, x, res)
    A_both = A.copy()  # a lower row on both arms: not the per-arm structure
    A_both[12, 9] = 1.0
    assert not kernel.solve_direct(A_both, _packed(A_both, b, -big, big), ends, 1e-9, x, res)
    b_nan = b.copy()
    b_nan[0] = np.nan
    assert not kernel.solve_direct(A, _packed(A, b_nan, -big, big), ends, 1e-9, x, res)


def test_direct_and_daqp_ticks_agree_along_a_trajectory(robot):
    """Same commands, same states: the direct tick and DAQP's hierarchy give the same qdot, in
    free ticks, with S3 asked beyond its rate limit (the direct solve saturates it along the
    self-motion) and with an oversized object twist (level 1 unreachable: both take level 1's
    bounded least-squares optimum first, then the direct solve or DAQP inside it)."""
    fast, ref = (qpctrl.Controller(robot, direct_solve=d) for d in (True, False))
    q = np.array(DUAL_SCENE.nominal_q)
    paths = {}
    for i in range(900):
        if i < 300:
            cmd, tol = qpctrl.Command(qpctrl.Mode.REDUNDANCY, None, (0.3, -0.3)), 1e-9
        elif i < 600:  # S3 asked for 5 rad/s, limit 2: DAQP's degraded model meets it to ~1e-7
            cmd, tol = qpctrl.Command(qpctrl.Mode.REDUNDANCY, None, (5.0, -5.0)), 1e-6
        else:  # oversized: the velocity bounds bind and level 1 cannot be met
            cmd = qpctrl.Command(qpctrl.Mode.COOPERATIVE, np.array([0.0, 0.0, 2.0, 0.0, 0.0, 0.0]))
            # level 1 exact on both; DAQP's soft model (kept while ticks degrade) meets the
            # minimum norm inside level 1's optimum only to ~1e-5 (the direct one is exact)
            tol = 1e-4
        a, b = fast.step(q, cmd), ref.step(q, cmd)
        paths.setdefault(i // 300, set()).add(a.solver.path)
        assert a.status is b.status and a.degraded_level == b.degraded_level
        np.testing.assert_allclose(a.qdot, b.qdot, atol=tol)
        if i >= 600:
            assert a.level_residuals[0] == pytest.approx(b.level_residuals[0], rel=1e-12)
        np.testing.assert_allclose(fast.object_reference, ref.object_reference, atol=1e-12)
        q = q + fast.dt * a.qdot
    assert paths[0] == paths[1] == {"direct"} and paths[2] <= {"direct+bounded-lsq",
                                                                 "native-hierarchy+bounded-lsq"}


def test_odd_input_layouts_never_compile_inside_a_tick(robot):
    """Strided, read-only and Fortran-ordered inputs are copied, not compiled for."""
    ctrl = qpctrl.Controller(robot)
    q = np.array(DUAL_SCENE.nominal_q)
    ctrl.step(q, qpctrl.Command(qpctrl.Mode.REDUNDANCY, None, (0.1, -0.1)), np.zeros((2, 6)))
    kernels = (kernel.cooperative_rows, kernel.write_bounds, kernel.solve_direct, kernel.finish)
    before = {f: len(f.signatures) for f in kernels}
    strided = np.repeat(q, 2)[::2]
    frozen = q.copy()
    frozen.flags.writeable = False
    wrench_f = np.asfortranarray(np.arange(12.0).reshape(2, 6) * 0.01)
    twist = np.zeros(12)[::2]
    for qi in (strided, frozen):
        for cmd in (qpctrl.Command(qpctrl.Mode.REDUNDANCY, None, np.array([0.1, -0.1])[::1]),
                    qpctrl.Command(qpctrl.Mode.COOPERATIVE, twist)):
            t = ctrl.step(qi, cmd, wrench_f)
            assert np.all(np.isfinite(t.qdot))
    ctrl2 = qpctrl.Controller(robot, direct_solve=False)
    ctrl2.step(frozen, qpctrl.Command(qpctrl.Mode.COOPERATIVE, twist), wrench_f)
    after = {f: len(f.signatures) for f in before}
    assert after == before


def test_assembled_rows_and_errors_match_the_cooperative_module(robot):
    """assemble against qpctrl.cooperative (an independent numpy implementation) and Pinocchio's
    log3: J_c, the object frame, and the pose errors after the arms moved off the reference."""
    from qpctrl.cooperative import cooperative_kinematics

    ctrl = qpctrl.Controller(robot, relative_mode="position")
    q0 = np.array(DUAL_SCENE.nominal_q)
    ctrl.step(q0, qpctrl.Command(qpctrl.Mode.COOPERATIVE))  # captures the references at q0
    ref = cooperative_kinematics(robot.kinematics(q0), ctrl.grasp)
    rng = np.random.default_rng(11)
    for _ in range(50):
        q = q0 + rng.uniform(-0.004, 0.004, 14)
        ctrl.step(q, qpctrl.Command(qpctrl.Mode.REDUNDANCY, None, (0.0, 0.0)))
        ck = cooperative_kinematics(robot.kinematics(q), ctrl.grasp)
        # the tick's rows are J_c with its blocks in priority order: relative (1a), absolute (1b)
        np.testing.assert_allclose(ctrl.problem(qpctrl.Mode.REDUNDANCY).A[:12],
                                   np.vstack([ck.J_c[6:], ck.J_c[:6]]), atol=1e-13)
        coop = ctrl.cooperative_task
        T, T0 = ck.world_T_object, ref.world_T_object
        np.testing.assert_allclose(coop.p_a, T[:3, 3], atol=1e-14)
        np.testing.assert_allclose(coop.R_a, T[:3, :3], atol=1e-13)
        e_abs = np.concatenate([T0[:3, 3] - T[:3, 3], pin.log3(T0[:3, :3] @ T[:3, :3].T)])
        np.testing.assert_allclose(coop.e_abs, e_abs, atol=1e-13)
        # relative: d_ref - R_a^T (p_1 - p_2) and R_a^T R_2 log3(R21_ref R_1^T R_2)
        R1, R2 = ck.world_T_tip[0, :3, :3], ck.world_T_tip[1, :3, :3]
        p12 = ck.world_T_tip[0, :3, 3] - ck.world_T_tip[1, :3, 3]
        p12_0 = ref.world_T_tip[0, :3, 3] - ref.world_T_tip[1, :3, 3]
        R21_0 = ref.world_T_tip[1, :3, :3].T @ ref.world_T_tip[0, :3, :3]
        e_rel = np.concatenate([T0[:3, :3].T @ p12_0 - T[:3, :3].T @ p12,
                                T[:3, :3].T @ R2 @ pin.log3(R21_0 @ R1.T @ R2)])
        np.testing.assert_allclose(coop.e_rel, e_rel, atol=1e-13)
        b_rel = np.concatenate([T[:3, :3] @ (10.0 * e_rel[:3]), T[:3, :3] @ (10.0 * e_rel[3:])])
        np.testing.assert_allclose(ctrl.problem(qpctrl.Mode.REDUNDANCY).b[0:6], b_rel,
                                   atol=1e-12)  # K_p = 10 (level 1a: rows 0..5)


def test_the_cache_is_found_once_a_controller_compiled_the_kernels(robot, tmp_path, monkeypatch):
    qpctrl.Controller(robot)
    assert kernel.is_cached()
    # and it can say no: the index file it looks for, moved away, is not found
    index = Path(kernel.cooperative_rows._cache._cache_file._index_path)
    monkeypatch.setattr(kernel.cooperative_rows._cache._cache_file, "_index_path", str(tmp_path / index.name))
    assert not kernel.is_cached()
