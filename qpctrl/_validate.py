"""Input validation at the API boundary (raise, never assert)."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from .errors import InvalidInput

# numpy dtype kinds that are real numbers: float, signed and unsigned integer (not bool, complex,
# strings or objects, which float64 conversion would accept or mangle silently)
_REAL_KINDS = frozenset("fiu")


def as_finite_array(value: object, shape: tuple[int, ...], name: str) -> np.ndarray:
    """Return ``value`` as a float64 array of ``shape``, or raise :class:`InvalidInput`.

    Args:
        value: real numbers (floats or integers) in anything ``np.asarray`` accepts; bools,
            complex numbers and strings are refused.
        shape: the required shape.
        name: the field name used in the error message.
    """
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError) as err:
        raise InvalidInput(f"{name} must be a numeric array of shape {shape}: {err}") from err
    if raw.dtype.kind not in _REAL_KINDS:
        raise InvalidInput(f"{name} must be real numbers (float or int) of shape {shape}, got "
                           f"dtype {raw.dtype} ({type(value).__name__})")
    arr = raw.astype(np.float64, copy=False)
    if arr.shape != shape:
        raise InvalidInput(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.isfinite(arr).all():  # (the method: np.all's Python wrapper costs more, every tick)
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


def real_number(value: object, name: str, what: str) -> float:
    """``value`` as a float if it is a real number (int, float or a numpy real scalar; not a
    bool or a string), else raise :class:`InvalidInput` saying it must be ``what``."""
    if isinstance(value, bool | np.bool_ | str | bytes) or not isinstance(value, int | float | np.number) \
            or isinstance(value, complex | np.complexfloating):
        raise InvalidInput(f"{name} must be {what}, got {value!r} ({type(value).__name__})")
    return float(value)


def positive_float(value: object, name: str) -> float:
    """Return ``value`` as a positive finite float, or raise :class:`InvalidInput`."""
    x = real_number(value, name, "a positive number")
    if not np.isfinite(x) or x <= 0.0:
        raise InvalidInput(f"{name} must be a positive finite number, got {value!r}")
    return x


def nonnegative_float(value: object, name: str, unit: str) -> float:
    """Return ``value`` as a non-negative finite float, or raise :class:`InvalidInput` naming the unit."""
    x = real_number(value, name, f"a non-negative number [{unit}]")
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
