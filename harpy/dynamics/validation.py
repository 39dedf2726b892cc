"""Input checks shared by the dynamics API: right size, finite, a clear message otherwise.

They sit on every public call, so they are written to cost well under a microsecond for
the common case (a float64 array of the right size).
"""

from __future__ import annotations

import math

import numpy as np

from harpy.errors import InputError


def vector(value: object, size: int, name: str) -> np.ndarray:
    """``value`` as a float64 vector of length ``size``, or an InputError naming ``name``."""
    if type(value) is not np.ndarray or value.dtype != np.float64 or value.ndim != 1:
        try:
            value = np.asarray(value, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            raise InputError(f"{name} must be an array of {size} numbers, got {value!r}") from None
    if value.shape[0] != size:
        raise InputError(f"{name} has {value.shape[0]} entries, expected {size}")
    # One reduction catches NaN and inf at once (inf - inf is NaN).
    if not math.isfinite(value @ value):
        raise InputError(f"{name} contains NaN or inf: {value}")
    return value


def scalar(value: object, name: str) -> float:
    try:
        number = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(number):
        raise InputError(f"{name} is {number}: it must be finite")
    return number
