"""Input validation at the API boundary (raise, never assert)."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from .errors import InvalidInput


def as_finite_array(value: object, shape: tuple[int, ...], name: str) -> np.ndarray:
    """Return ``value`` as a float64 array of ``shape``, or raise :class:`InvalidInput`.

    Args:
        value: anything ``np.asarray`` accepts.
        shape: the required shape.
        name: the field name used in the error message.
    """
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise InvalidInput(f"{name} must be a numeric array of shape {shape}: {err}") from err
    if arr.shape != shape:
        raise InvalidInput(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        index = tuple(int(i) for i in bad)
        raise InvalidInput(f"{name} must be finite; entry {index} is {arr[index]}")
    return arr


def check_choice(value: object, choices: Iterable[str], name: str) -> str:
    """Return ``value`` if it is one of ``choices``, else raise :class:`InvalidInput`."""
    options = tuple(choices)
    if not isinstance(value, str) or value not in options:
        raise InvalidInput(f"unknown {name} {value!r}; accepted values: {', '.join(options)}")
    return value


def positive_float(value: object, name: str) -> float:
    """Return ``value`` as a positive finite float, or raise :class:`InvalidInput`."""
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError) as err:
        raise InvalidInput(f"{name} must be a positive number, got {value!r}") from err
    if not np.isfinite(x) or x <= 0.0:
        raise InvalidInput(f"{name} must be a positive finite number, got {value!r}")
    return x


def nonnegative_float(value: object, name: str, unit: str) -> float:
    """Return ``value`` as a non-negative finite float, or raise :class:`InvalidInput` naming the unit."""
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError) as err:
        raise InvalidInput(f"{name} must be a non-negative number [{unit}], got {value!r}") from err
    if not np.isfinite(x) or x < 0.0:
        raise InvalidInput(f"{name} must be a non-negative finite number [{unit}], got {value!r}")
    return x


def finite_time(value: object, name: str) -> float:
    """Return ``value`` as a finite float time [s], or raise :class:`InvalidInput` naming ``name``."""
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError) as err:
        raise InvalidInput(f"{name} must be a finite time [s], got {value!r}") from err
    if not np.isfinite(x):
        raise InvalidInput(f"{name} must be a finite time [s], got {value!r}")
    return x
