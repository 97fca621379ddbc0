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
        vmax = np.asarray(velocity_limit, dtype=float)
        scale = gamma / dt
        self.scale = scale
        self._limits = np.stack([np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)]) * scale
        self._vmax = np.stack([-vmax, vmax])
        self._t = np.empty(vmax.shape)
        # With lower <= upper (and vmax >= 0) the clipped bounds cannot cross: (q_min - q) s and
        # (q_max - q) s keep their order under rounding and clipping, so the final
        # "keep lb <= ub" step is needed only for inconsistent limits.
        self._may_cross = not (np.all(self._limits[0] <= self._limits[1]) and np.all(vmax >= 0))

    def compute(self, q: np.ndarray, out: np.ndarray) -> None:
        """Write the bounds for configuration ``q`` into ``out`` (2, n): [lb; ub] [rad/s]."""
        t = self._t
        np.multiply(q, self.scale, out=t)
        np.subtract(self._limits, t, out=out)
        out.clip(self._vmax[0], self._vmax[1], out)  # max(., -vmax), then min(., vmax)
        # Outside a limit the two can cross; keep lb <= ub (move back in, never further out).
        if self._may_cross:
            np.maximum(out[1], out[0], out=out[1])
