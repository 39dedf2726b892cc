"""Input checks shared by the dynamics API: right size, finite, a clear message otherwise.

They sit on every public call, so they are written to cost well under a microsecond for
the common case (a float64 array of the right size).
"""

from __future__ import annotations

import math

import numpy as np

from harpy.errors import InputError

_FLOAT64 = np.dtype(np.float64)


def vector(value: object, size: int, name: str) -> np.ndarray:
    """``value`` as a float64 vector of length ``size``, or an InputError naming ``name``."""
    # Fast path: a float64 vector of the right size whose sum is finite (a NaN or an inf
    # anywhere makes the sum non-finite); summing a list beats any numpy reduction here.
    if (value.__class__ is np.ndarray and value.shape == (size,)  # type: ignore[attr-defined]
            and value.dtype is _FLOAT64
            and math.isfinite(sum(value.tolist()))):  # type: ignore[attr-defined]
        return value  # type: ignore[return-value]
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be an array of {size} numbers, got {value!r}") from None
    if array.shape != (size,):
        raise InputError(f"{name} has shape {array.shape}, expected ({size},)")
    if not np.isfinite(array).all():
        raise InputError(f"{name} contains NaN or inf: {array}")
    return array


def scalar(value: object, name: str) -> float:
    try:
        number = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(number):
        raise InputError(f"{name} is {number}: it must be finite")
    return number
