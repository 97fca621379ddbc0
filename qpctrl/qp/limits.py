"""Level 0: joint velocity limits and position limits as velocity bounds (hard, never violated).

    lb = max(-qdot_max, (q_min - q) gamma / dt)      ub = min(qdot_max, (q_max - q) gamma / dt)

With ``0 < gamma <= 1`` one Euler step ``q + dt qdot`` stays inside the position limits. Outside the
limits (a configuration that arrived from elsewhere) the bounds still satisfy ``lb <= ub``: the
joint may move back in at up to its velocity limit, never further out.
"""

from __future__ import annotations

import numpy as np

from . import kernel

__all__ = ["VelocityBounds"]


class VelocityBounds:
    """Joint velocity bounds from position and velocity limits, computed in place.

    Args:
        lower, upper: (n,) position limits [rad].
        velocity_limit: (n,) [rad/s].
        dt: control period [s].
        gamma: fraction of the distance to a position limit allowed in one tick, in (0, 1].

    Attributes:
        scale: gamma / dt [1/s].
        limits: (4, n) ``[q_min scale; q_max scale; -qdot_max; qdot_max]``, the form
            :func:`qpctrl.qp.kernel.write_bounds` reads.
        may_cross: whether the limits are inconsistent enough for lb > ub (see below).
    """

    def __init__(self, lower: np.ndarray, upper: np.ndarray, velocity_limit: np.ndarray,
                 dt: float, gamma: float) -> None:
        vmax = np.asarray(velocity_limit, dtype=float)
        scale = gamma / dt
        self.scale = scale
        self.limits = np.stack([np.asarray(lower, dtype=float) * scale,
                                np.asarray(upper, dtype=float) * scale, -vmax, vmax])
        # With lower <= upper (and vmax >= 0) the clipped bounds cannot cross: (q_min - q) s and
        # (q_max - q) s keep their order under rounding and clipping, so the final
        # "keep lb <= ub" step is needed only for inconsistent limits.
        self.may_cross = not (np.all(self.limits[0] <= self.limits[1]) and np.all(vmax >= 0))

    def compute(self, q: np.ndarray, out: np.ndarray) -> None:
        """Write the bounds for configuration ``q`` (n,) into ``out`` (2, n): [lb; ub] [rad/s].

        Outside a limit the two could cross; ``lb <= ub`` is kept (move back in, never out).
        """
        kernel.write_bounds(np.ascontiguousarray(q, dtype=float), self.limits, self.scale,
                            self.may_cross, out)
