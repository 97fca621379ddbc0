"""The binding collision rows' exact solve (qpctrl.qp.rows_kernel) against DAQP's hierarchy."""

from __future__ import annotations

import numpy as np
import pytest

import qpctrl
from qpctrl.qp import CollisionAvoidance, kernel, rows_kernel, solving
from qpctrl.qp.solvers import make_backend

RED = qpctrl.Mode.REDUNDANCY


@pytest.fixture(scope="module")
def robot():
    return qpctrl.load_robot("dual_pa10")


def _daqp(prob, ends, monkeypatch):
    """DAQP's answer to the problem with its rows (the path before the compiled one)."""
    solver = solving.TickSolver(make_backend("daqp"))
    qdot, res = np.empty(prob.n), np.empty(len(ends))
    with monkeypatch.context() as m:
        m.setattr(rows_kernel, "solve_with_rows", lambda *args: False)
        result, finite = solver._solve_with_rows(prob, ends, qdot, res)
    assert finite and result.status.startswith("exitflag")
    return qdot, res


def test_the_forearm_row_binds_and_the_exact_solve_answers(robot, monkeypatch):
    """Arm 1's forearm swung into the object until its row binds: the tick is answered by the
    compiled solve (no DAQP), meets the row and level 1, and agrees with DAQP's hierarchy."""
    ctrl = qpctrl.Controller(robot, collision=True)
    q, cmd = np.array(robot.nominal_q), qpctrl.Command(RED, None, (-1.0, 0.0))
    for _ in range(3000):
        tick = ctrl.step(q, cmd)
        q = q + ctrl.dt * tick.qdot
    assert tick.solver.path == "inequality-rows" and tick.solver.status == "ok"
    assert tick.status is not qpctrl.Status.FAILED  # (degraded: the row stops the S3 rate)
    prob = ctrl.problem(RED)
    ends = np.array(prob.level_ends, dtype=np.int64)
    assert prob.G.shape[0] >= 1 and np.all(prob.G @ tick.qdot <= prob.h + 1e-9)
    want, want_res = _daqp(prob, ends, monkeypatch)
    np.testing.assert_allclose(tick.qdot, want, atol=1e-6)
    assert tick.level_residuals[0] < 1e-9


@pytest.mark.parametrize("seed", range(6))
def test_random_rows_against_daqp(robot, monkeypatch, seed):
    """Random inequality rows through a point of the self-motion lines (so level 1 stays
    reachable), one cutting off the free answer: the compiled answer meets level 1, the rows and
    the bounds, and no feasible point of the lines does better on the level below (a dense
    grid); with an S3 rate and without (cooperative mode: the minimum norm)."""
    rng = np.random.default_rng(seed)
    mode = RED if seed % 2 == 0 else qpctrl.Mode.COOPERATIVE
    ctrl = qpctrl.Controller(robot, collision=CollisionAvoidance(0.001, robot, arm_object=False))
    q = np.array(robot.nominal_q)
    cmd = qpctrl.Command(mode, np.array([0.0, 0.0, 0.02, 0.0, 0.0, 0.0]) if mode is not RED
                         else None, (0.4, -0.3) if mode is RED else (0.0, 0.0))
    free = ctrl.step(q, cmd).qdot
    prob = ctrl.problem(mode)
    ends = np.array(prob.level_ends, dtype=np.int64)
    # another point of the self-motion lines within the bounds: free moved along each arm's null
    # vector (the lines' direction, from the direct solve's own per-arm split)
    rows, rhs = np.empty((2, 6, 7)), np.empty((2, 6))
    rows_kernel.arm_rows(prob.A, prob.packed, ends, rows, rhs)
    x0, nv = np.empty((2, 7)), np.empty((2, 7))
    point = free.copy()
    for a, step in ((0, 0.05), (1, -0.03)):
        assert kernel.min_norm(rows[a], rhs[a], solving.RANK_TOL, x0[a], nv[a])
        point[7 * a: 7 * a + 7] += step * nv[a]
    assert np.all(point > prob.lb) and np.all(point < prob.ub)
    k = 3
    G = rng.normal(size=(k, prob.n))
    if G[0] @ (free - point) < 0.0:
        G[0] = -G[0]
    h = G @ point + rng.uniform(0.0, 0.05, k)
    h[0] = G[0] @ (0.5 * (point + free))  # cuts the free answer off
    prob.G, prob.h = G, h
    x, res = np.empty(prob.n), np.empty(len(ends))
    ok = rows_kernel.solve_with_rows(prob.A, prob.packed, ends, G, h, solving.RANK_TOL, x, res)
    assert ok
    assert np.all(G @ x <= h + 1e-9) and np.all(x >= prob.lb - 1e-12) and np.all(x <= prob.ub + 1e-12)
    assert res[0] < 1e-9 and G[0] @ free > h[0]

    def objective(xs):  # the level below 1: the S3 rows' residual, or the norm
        if mode is RED:
            return np.linalg.norm(xs @ prob.A[12:].T - prob.b[12:], axis=-1)
        return np.linalg.norm(xs, axis=-1)

    # no point of the lines within the bounds and the rows does better (a dense grid round it)
    t = np.array([nv[a] @ (x[7 * a: 7 * a + 7] - x0[a]) for a in range(2)])
    g1, g2 = np.meshgrid(t[0] + np.linspace(-0.1, 0.1, 301), t[1] + np.linspace(-0.1, 0.1, 301))
    grid = np.concatenate([x0[0] + g1.reshape(-1, 1) * nv[0], x0[1] + g2.reshape(-1, 1) * nv[1]],
                          axis=1)
    feasible = np.all(grid @ G.T <= h, axis=1) & np.all((grid >= prob.lb) & (grid <= prob.ub), axis=1)
    assert feasible.sum() > 100
    assert objective(x) <= objective(grid[feasible]).min() + 1e-12
    # DAQP's hierarchy (its levels soft, to its tolerance: level 1 met to ~1e-5, the rows
    # crossed by as much, and at times a zero answer) meets level 1 no better
    want, want_res = _daqp(prob, ends, monkeypatch)
    assert res[0] <= want_res[0] + 1e-12


def test_level_one_out_of_reach_beside_the_rows_goes_to_daqp(robot):
    """A row no point of the self-motion lines meets: not the compiled solve's case."""
    ctrl = qpctrl.Controller(robot, collision=True)
    q = np.array(robot.nominal_q)
    ctrl.step(q, qpctrl.Command(RED, None, (0.1, -0.1)))
    prob = ctrl.problem(RED)
    ends = np.array(prob.level_ends, dtype=np.int64)
    G = np.zeros((1, prob.n))
    G[0, :7] = 1.0
    h = np.array([-100.0])  # the joints of arm 1 would have to sum below -100 rad/s
    x, res = np.empty(prob.n), np.empty(len(ends))
    assert not rows_kernel.solve_with_rows(prob.A, prob.packed, ends, G, h, solving.RANK_TOL, x, res)
