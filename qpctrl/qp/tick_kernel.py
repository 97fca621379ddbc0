"""The common tick in one compiled call: kinematics pass, level 1 and 2, bounds, direct solve.

:meth:`qpctrl.Controller.step` builds its problem from parts (:func:`qpctrl.qp.build.build_problem`:
the tasks write their rows, the limits their bounds) and then solves it; each part is a compiled
kernel, but each call from Python into Numba costs about 0.3 us plus 0.1 us per argument, and a
tick made 4 of them with 31 arguments (5 with the collision rows), besides the Python between
them: about a fifth of the tick. For the tick every run makes (the compiled kinematics pass, the
cooperative task with or without the redundant-rate task, the joint limits alone or with
:class:`~qpctrl.qp.CollisionAvoidance`, the direct solve first) :func:`direct_tick` and
:func:`direct_tick_rows` make the same calls, in the same order and on the same arrays, inside
one compiled function; with collision rows, also the test whether they bind and their exact
solve on the self-motion lines (:func:`qpctrl.qp.rows_kernel.solve_rows`), as
:meth:`qpctrl.qp.solving.TickSolver.solve_after_direct` goes on. The results are the same to the
bit (``tests/test_tick_kernel.py`` checks that against the parts). Every other tick (another task
or limit, Pinocchio's pass) takes the parts as before, and whatever the compiled call leaves (the
back-end, DAQP's hierarchy with the rows) is the solver's.
"""

from __future__ import annotations

from numba import njit

from .._geometry import collision_rows
from .._kinematics import forward_pass
from .kernel import cooperative_rows, solve_direct, write_bounds
from .rows_kernel import solve_rows

__all__ = ["direct_tick", "direct_tick_rows"]

_jit = njit(cache=True, error_model="numpy", nogil=True)

# direct_tick_rows' outcomes
DIRECT, ROWS, ROWS_DECLINED, DECLINED, UNDECIDED = 0, 1, 2, 3, 4


@_jit
def _write(q, twist, wrench, has_wrench, r0, r1, run_pass, state_q, ints, floats, nj, placements,
           J, cols, S1, params, axes, coop_state, A, packed, rate_row, limits, scale, dt,
           may_cross):
    """The problem's rows, targets and bounds (see :func:`direct_tick`); returns the stick tips'
    (2, 3, 4) view."""
    for i in range(q.shape[0]):
        state_q[i] = q[i]
    if run_pass:
        forward_pass(state_q, ints, floats, nj, placements, J)
    # the live views of TickState.tips / .ft: column-major [R | p] read as (2, 3, 4)
    tips = placements[nj:nj + 2].transpose((0, 2, 1))
    ft = placements[nj + 2:nj + 4].transpose((0, 2, 1))
    cooperative_rows(J, cols, tips, ft, S1, twist, wrench, has_wrench, params, axes, coop_state,
                     A, packed)
    n = A.shape[1]
    if rate_row >= 0:
        col = n + rate_row
        packed[0, col] = packed[1, col] = r0
        packed[0, col + 1] = packed[1, col + 1] = r1
    write_bounds(state_q, limits, scale, dt, may_cross, packed[:, :n])
    return tips


@_jit
def direct_tick(q, twist, wrench, has_wrench, r0, r1, run_pass, x, res,
                state_q, ints, floats, nj, placements, J, cols, S1, params, axes, coop_state,
                A, packed, rate_row, limits, scale, dt, may_cross, level_ends, rank_tol):
    """One tick's problem written and, where level 1 is met within the bounds, solved.

    The first arguments change every tick, the rest are the controller's own arrays (see
    :meth:`qpctrl.Controller.step`).

    Args:
        q: (nq,) the validated configuration [rad]; copied into ``state_q`` and, with
            ``run_pass``, the kinematics pass is run there (:func:`qpctrl._kinematics.forward_pass`;
            False: the state is already at q).
        twist, wrench, has_wrench: the cooperative task's command
            (:func:`qpctrl.qp.kernel.cooperative_rows`); r0, r1: the redundant rates [rad/s],
            written as the targets of rows ``rate_row``, ``rate_row + 1`` (-1: no such level).
        x, res: the solve's output (:func:`qpctrl.qp.kernel.solve_direct`).
        ints .. J: the pass's model and buffers (:class:`qpctrl._kinematics.KinematicsPass`);
            the stick tips are its frames 0, 1 and the F/T sensors 2, 3 (as
            :class:`qpctrl.qp.state.TickState` adds them).
        cols .. packed: :func:`qpctrl.qp.kernel.cooperative_rows`' arguments.
        limits .. may_cross: :func:`qpctrl.qp.kernel.write_bounds`' (into ``packed[:, :n]``).

    Returns:
        True with x and res written when the direct solve answered, else False (the problem is
        written either way: the caller's back-end takes it).
    """
    _write(q, twist, wrench, has_wrench, r0, r1, run_pass, state_q, ints, floats, nj, placements,
           J, cols, S1, params, axes, coop_state, A, packed, rate_row, limits, scale, dt,
           may_cross)
    return solve_direct(A, packed, level_ends, rank_tol, x, res)


@_jit
def direct_tick_rows(q, twist, wrench, has_wrench, r0, r1, run_pass, x, res,
                     state_q, ints, floats, nj, placements, J, cols, S1, params, axes, coop_state,
                     A, packed, rate_row, limits, scale, dt, may_cross, level_ends, rank_tol,
                     points, J_arms, c_ints, c_floats, c_ends, G, h, closest):
    """:func:`direct_tick` with the collision rows (:func:`qpctrl._geometry.collision_rows`,
    the arguments of :meth:`qpctrl.qp.CollisionAvoidance.inequalities`) written after the
    bounds, as :func:`~qpctrl.qp.build.build_problem` orders the limits.

    Then, as :meth:`qpctrl.qp.solving.TickSolver.solve_after_direct` goes on: the direct
    solve's answer checked against the rows and, where they bind, the exact solve on the
    self-motion lines (:func:`qpctrl.qp.rows_kernel.solve_rows`).

    Returns:
        ``(k, outcome)``: the rows written (``G[:k]``, ``h[:k]``) and :data:`DIRECT` (the
        direct solve answered, no row binds), :data:`ROWS` (the rows bind, the lines' solve
        answered: x, res written), :data:`ROWS_DECLINED` (they bind, DAQP must answer),
        :data:`DECLINED` (the direct solve declined) or :data:`UNDECIDED` (a row within
        rounding of the test: the caller makes it).
    """
    tips = _write(q, twist, wrench, has_wrench, r0, r1, run_pass, state_q, ints, floats, nj,
                  placements, J, cols, S1, params, axes, coop_state, A, packed, rate_row, limits,
                  scale, dt, may_cross)
    k = collision_rows(points, J_arms, tips, c_ints, c_floats, c_ends, G, h, closest)
    if not solve_direct(A, packed, level_ends, rank_tol, x, res):
        return k, DECLINED
    if k == 0:
        return k, DIRECT
    # TickSolver.solve_after_direct's test, ``any(G @ x > h + 1e-12)``, where its answer is
    # certain: numpy's product (BLAS) may round differently from this sum, by far less than
    # the margin kept here; a row closer than that is left to numpy
    binds = False
    for r in range(k):
        s = 0.0
        mag = 0.0
        for i in range(x.shape[0]):
            s += G[r, i] * x[i]
            mag += abs(G[r, i] * x[i])
        lim = h[r] + 1e-12
        margin = 64.0 * 2.220446049250313e-16 * (mag + abs(lim))
        if s > lim + margin:
            binds = True
        elif not s < lim - margin:
            return k, UNDECIDED  # (NaN too)
    if not binds:
        return k, DIRECT
    if A.shape[1] != 14:
        return k, ROWS_DECLINED
    # the rows bind: TickSolver._solve_with_rows' compiled solve on the self-motion lines
    return k, ROWS if solve_rows(A, packed, level_ends, G[:k], h[:k], rank_tol, x,
                                 res) else ROWS_DECLINED
