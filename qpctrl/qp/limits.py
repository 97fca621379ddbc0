"""Level 0: joint velocity limits and position limits as velocity bounds (hard, never violated).

    lb = max(-qdot_max, (q_min - q) gamma / dt, -brake(q - q_min))
    ub = min( qdot_max, (q_max - q) gamma / dt,  brake(q_max - q))

With ``0 < gamma <= 1`` one Euler step ``q + dt qdot`` stays inside the position limits, in floating
point too (a bound whose step would round past a limit by an ulp is pulled back). Outside the
limits (a configuration that arrived from elsewhere) the bounds still satisfy ``lb <= ub``: the
joint may move back in at up to its velocity limit, never further out.

**Braking** (given a deceleration ``a`` per joint [rad/s^2]): ``brake(d)`` is the fastest approach
from which the joint can still stop on the limit, slowing by at most ``a dt`` a tick: the exact
discrete form of ``sqrt(2 a' d)`` (:func:`qpctrl.qp.kernel.braking_speed`), with
``a' = a / (2 - gamma)``. Why ``a'``: within a few ticks of the limit the ``gamma`` bound takes
over, under which the rate falls by the fraction gamma a tick; the braking bound hands over to it
at a rate of about ``(2 - gamma) / gamma`` times ``a' dt``, so with ``a'`` the last ticks too slow
by at most ``a dt``. A joint whose motion a limit blocks (a self-motion running into it) thus
decelerates smoothly to rest on the limit instead of stopping within one tick, which no servo
(simulated or real) follows without overshoot. Far from the limits (beyond
``qdot_max^2 / (2 a')``) nothing changes.

A limit writes box bounds with ``write(state, problem)``; several limits intersect
(:func:`qpctrl.qp.build.build_problem`). Inequality rows (collision avoidance) are not part of
the problem yet.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from . import kernel
from .problem import HierarchyProblem

if TYPE_CHECKING:  # (the state imports qpctrl.robot)
    from .state import TickState

__all__ = ["JointLimits"]


class JointLimits:
    """Joint velocity bounds from position and velocity limits, computed in place.

    Args:
        lower, upper: (n,) position limits [rad].
        velocity_limit: (n,) [rad/s].
        dt: control period [s].
        gamma: fraction of the distance to a position limit allowed in one tick, in (0, 1].
        deceleration: (n,) the deceleration each joint can brake with [rad/s^2]
            (:attr:`qpctrl.DualArm.deceleration_limit`), or None: no braking bound (the bounds
            of the first two terms only).

    Attributes:
        scale: gamma / dt [1/s]; dt: the control period [s].
        limits: (4, n) ``[q_min; q_max; -qdot_max; qdot_max]``, or (5, n) with the braking
            deceleration ``a / (2 - gamma)`` as a fifth row, the form
            :func:`qpctrl.qp.kernel.write_bounds` reads.
    """

    def __init__(self, lower: np.ndarray, upper: np.ndarray, velocity_limit: np.ndarray,
                 dt: float, gamma: float, deceleration: np.ndarray | None = None) -> None:
        vmax = np.asarray(velocity_limit, dtype=float)
        self.scale = gamma / dt
        self.dt = dt
        rows = [np.asarray(lower, dtype=float), np.asarray(upper, dtype=float), -vmax, vmax]
        if deceleration is not None:
            a = np.broadcast_to(np.asarray(deceleration, dtype=float), vmax.shape)
            if not np.all(a > 0.0):
                from ..errors import InvalidInput

                raise InvalidInput(f"deceleration must be positive [rad/s^2] (inf: no braking "
                                   f"bound), got {a.tolist()}")
            rows.append(a / (2.0 - gamma))
        self.limits = np.ascontiguousarray(np.stack(rows))
        # With lower <= upper (and vmax >= 0) the bounds cross only where the Euler-step
        # correction meets a gap narrower than an ulp; keeping lb <= ub is then the last step.
        self.may_cross = True

    def write(self, state: TickState, problem: HierarchyProblem) -> None:
        """The bounds at the state's configuration into ``problem.bounds`` (2, n) [rad/s]."""
        kernel.write_bounds(state.q, self.limits, self.scale, self.dt, self.may_cross,
                            problem.bounds)

    def compute(self, q: np.ndarray, out: np.ndarray) -> None:
        """The bounds for configuration ``q`` (n,) into ``out`` (2, n): [lb; ub] [rad/s]."""
        kernel.write_bounds(np.ascontiguousarray(q, dtype=float), self.limits, self.scale, self.dt,
                            self.may_cross, out)
