"""Level 0: joint velocity limits and position limits as velocity bounds (hard, never violated).

    lb = max(-qdot_max, (q_min - q) gamma / dt)      ub = min(qdot_max, (q_max - q) gamma / dt)

With ``0 < gamma <= 1`` one Euler step ``q + dt qdot`` stays inside the position limits. Outside the
limits (a configuration that arrived from elsewhere) the bounds still satisfy ``lb <= ub``: the
joint may move back in at up to its velocity limit, never further out.
"""

from __future__ import annotations

import numpy as np

__all__ = ["VelocityBounds"]


class VelocityBounds:
    """Joint velocity bounds from position and velocity limits, computed in place.

    Args:
        lower, upper: (n,) position limits [rad].
        velocity_limit: (n,) [rad/s].
        dt: control period [s].
        gamma: fraction of the distance to a position limit allowed in one tick, in (0, 1].
    """

    def __init__(self, lower: np.ndarray, upper: np.ndarray, velocity_limit: np.ndarray,
                 dt: float, gamma: float) -> None:
        self.vmax = np.asarray(velocity_limit, dtype=float).copy()
        self.lower = np.asarray(lower, dtype=float).copy()
        self.upper = np.asarray(upper, dtype=float).copy()
        self.scale = gamma / dt
        self._tmp = np.empty_like(self.vmax)
        self._neg_vmax = -self.vmax

    def compute(self, q: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> None:
        """Write the bounds for configuration ``q`` into ``lb`` and ``ub`` (n,) [rad/s]."""
        t = self._tmp
        np.subtract(self.lower, q, out=t)
        t *= self.scale
        np.maximum(t, self._neg_vmax, out=lb)
        np.subtract(self.upper, q, out=t)
        t *= self.scale
        np.minimum(t, self.vmax, out=ub)
        # Outside a limit the two can cross; keep lb <= ub (move back in, never further out).
        np.minimum(lb, self.vmax, out=lb)
        np.maximum(ub, lb, out=ub)
