"""Helpers shared by the master devices: install hints and small numeric utilities."""

from __future__ import annotations

import math

from ..._validate import nonnegative_float

EXTRA_HINT = "pip install 'qpctrl[devices]'"
HIDAPI_HINT = "apt-get install libhidapi-hidraw0"


def gain(value: object, name: str, unit: str) -> float:
    """``value`` as a non-negative finite float, or :class:`InvalidInput` naming ``name`` and ``unit``."""
    return nonnegative_float(value, name, unit)


def deadzone(value: float, width: float) -> float:
    """Zero inside ``|value| <= width``, rescaled outside so that the output still spans [-1, 1]."""
    v = max(-1.0, min(1.0, float(value)))
    if abs(v) <= width:
        return 0.0
    return math.copysign((abs(v) - width) / (1.0 - width), v)
