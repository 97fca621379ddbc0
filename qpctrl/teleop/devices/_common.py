"""Helpers shared by the master devices: install hints and small numeric utilities."""

from __future__ import annotations

import math

from ..._validate import nonnegative_float
from ...errors import InvalidInput

EXTRA_HINT = "pip install 'qpctrl[devices]'"
HIDAPI_HINT = "apt-get install libhidapi-hidraw0"


def gain(value: object, name: str, unit: str) -> float:
    """``value`` as a non-negative finite float, or :class:`InvalidInput` naming ``name`` and ``unit``."""
    return nonnegative_float(value, name, unit)


def motion_gains(linear_speed: object, angular_speed: object, force: object,
                 deadzone: object) -> tuple[float, float, float, float]:
    """Validated gains of an analogue device: [m/s], [rad/s], [N] at full deflection, and the
    deadzone as a fraction of full deflection in [0, 1)."""
    linear = gain(linear_speed, "linear_speed", "m/s")
    angular = gain(angular_speed, "angular_speed", "rad/s")
    f = gain(force, "force", "N")
    width = gain(deadzone, "deadzone", "fraction of full deflection")
    if width >= 1.0:
        raise InvalidInput(f"deadzone must be in [0, 1), got {deadzone!r}")
    return linear, angular, f, width


def deadzone(value: float, width: float) -> float:
    """Zero inside ``|value| <= width``, rescaled outside so that the output still spans [-1, 1]."""
    v = max(-1.0, min(1.0, float(value)))
    if abs(v) <= width:
        return 0.0
    return math.copysign((abs(v) - width) / (1.0 - width), v)
