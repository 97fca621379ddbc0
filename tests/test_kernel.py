"""The compiled tick kernels (qpctrl.qp.kernel) against Pinocchio and numpy references."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

import qpctrl
from qpctrl.description import DUAL_SCENE
from qpctrl.qp import VelocityBounds, kernel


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
    vb = VelocityBounds(robot.lower, robot.upper, robot.velocity_limit, 0.001, 0.5)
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


@pytest.mark.parametrize("m", [12, 14])
def test_solve_direct_is_the_minimum_norm_solution(m):
    rng = np.random.default_rng(m)
    ends = np.array([12, 14][: 1 + (m == 14)], dtype=np.int64)
    for _ in range(200):
        A, b = rng.normal(size=(m, 14)), rng.normal(size=m)
        ref = np.linalg.lstsq(A, b, rcond=None)[0]  # minimum norm for full row rank
        x, res = np.empty(14), np.empty(len(ends))
        big = np.full(14, 1e9)
        assert kernel.solve_direct(A, _packed(A, b, -big, big), ends, 1e-9, x, res)
        np.testing.assert_allclose(x, ref, atol=1e-10 * max(1.0, np.abs(ref).max()))
        assert np.all(res < 1e-10)


def test_solve_direct_declines_binding_bounds_dependent_rows_and_nan():
    rng = np.random.default_rng(0)
    A, b = rng.normal(size=(12, 14)), rng.normal(size=12)
    ends, x, res = np.array([12], dtype=np.int64), np.empty(14), np.empty(1)
    ref = np.linalg.lstsq(A, b, rcond=None)[0]
    k = int(np.argmax(np.abs(ref)))
    ub = np.full(14, 1e9)
    ub[k] = abs(ref[k]) * 0.5 if ref[k] > 0 else 1e9
    lb = np.full(14, -1e9)
    if ref[k] < 0:
        lb[k] = ref[k] * 0.5
    assert not kernel.solve_direct(A, _packed(A, b, lb, ub), ends, 1e-9, x, res)  # binds
    big = np.full(14, 1e9)
    A_dep = A.copy()
    A_dep[7] = 0.3 * A[2] - 2.0 * A[5]  # a row in the span of the rows above it
    assert not kernel.solve_direct(A_dep, _packed(A_dep, b, -big, big), ends, 1e-9, x, res)
    b_nan = b.copy()
    b_nan[0] = np.nan
    assert not kernel.solve_direct(A, _packed(A, b_nan, -big, big), ends, 1e-9, x, res)


def test_direct_and_daqp_ticks_agree_along_a_trajectory(robot):
    """Same commands, same states: the direct tick and DAQP's hierarchy give the same qdot,
    including ticks where a bound binds (the direct controller then calls DAQP itself)."""
    fast, ref = (qpctrl.Controller(robot, direct_solve=d) for d in (True, False))
    q = np.array(DUAL_SCENE.nominal_q)
    paths = set()
    for i in range(600):
        if i < 300:
            cmd = qpctrl.Command(qpctrl.Mode.REDUNDANCY, None, (0.3, -0.3))
        else:  # oversized: the velocity bounds bind
            cmd = qpctrl.Command(qpctrl.Mode.COOPERATIVE, np.array([0.0, 0.0, 2.0, 0.0, 0.0, 0.0]))
        a, b = fast.step(q, cmd), ref.step(q, cmd)
        paths.add(a.solver.path)
        assert a.status is b.status
        np.testing.assert_allclose(a.qdot, b.qdot, atol=1e-9)
        np.testing.assert_allclose(fast.object_reference, ref.object_reference, atol=1e-12)
        q = q + fast.dt * a.qdot
    assert paths == {"direct", "native-hierarchy"}


def test_odd_input_layouts_never_compile_inside_a_tick(robot):
    """Strided, read-only and Fortran-ordered inputs are copied, not compiled for."""
    ctrl = qpctrl.Controller(robot)
    q = np.array(DUAL_SCENE.nominal_q)
    ctrl.step(q, qpctrl.Command(qpctrl.Mode.REDUNDANCY, None, (0.1, -0.1)), np.zeros((2, 6)))
    before = {f: len(f.signatures) for f in (kernel.assemble, kernel.solve_direct, kernel.finish)}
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
