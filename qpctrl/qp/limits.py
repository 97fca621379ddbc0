"""Level 0: joint velocity limits and position limits as velocity bounds (hard, never violated).

    lb = max(-qdot_max, (q_min - q) gamma / dt)      ub = min(qdot_max, (q_max - q) gamma / dt)

With ``0 < gamma <= 1`` one Euler step ``q + dt qdot`` stays inside the position limits, in floating
point too (a bound whose step would round past a limit by an ulp is pulled back). Outside the
limits (a configuration that arrived from elsewhere) the bounds still satisfy ``lb <= ub``: the
joint may move back in at up to its velocity limit, never further out.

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

    Attributes:
        scale: gamma / dt [1/s]; dt: the control period [s].
        limits: (4, n) ``[q_min; q_max; -qdot_max; qdot_max]``, the form
            :func:`qpctrl.qp.kernel.write_bounds` reads.
    """

    def __init__(self, lower: np.ndarray, upper: np.ndarray, velocity_limit: np.ndarray,
                 dt: float, gamma: float) -> None:
        vmax = np.asarray(velocity_limit, dtype=float)
        self.scale = gamma / dt
        self.dt = dt
        self.limits = np.stack([np.asarray(lower, dtype=float), np.asarray(upper, dtype=float),
                                -vmax, vmax])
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
