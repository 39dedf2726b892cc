"""Input checks shared by the dynamics API: right size, finite, a clear message otherwise.

They sit on every public call, so they are written to cost well under a microsecond for
the common case (a float64 array of the right size).
"""

from __future__ import annotations

import math

import numpy as np
from eigenpy import is_approx

from harpy.errors import InputError

FLOAT64 = np.dtype(np.float64)
# |v| (m/s, rad/s) that every dynamics call refuses: a thousand times any speed of a 0.5 m
# robot with 30 rad/s joints, far below the 1e154 at which v^2 overflows.
SPEED_BOUND = 1e6

# The fast path of a hot call (``Robot.mass_matrix``, ``bias``, ``foot_jacobian``) is
# ``q.dtype is FLOAT64 and not pin.distance(model, q, q)``, then the Pinocchio call:
# - native float64 only, because eigenpy (3.13) reads a byte-swapped array's bytes as
#   native and Pinocchio then computes silently wrong numbers; other dtypes go the long
#   way, which converts them;
# - the distance of q to itself sums (q_i - q_i)^2: zero unless q holds a NaN or an inf,
#   which make it NaN. It takes what Pinocchio takes, a vector or an (n, 1) column, and is
#   the cheapest finite test measured: one Boost call, 0.05 of a hot call cheaper than
#   eigenpy.is_approx(q, q), which ``vector`` below uses since it has no model.
# The errors it hands to the full check, which names the problem: no ``dtype`` (a list, a
# scalar), a non-numeric array (Boost's ArgumentError is a TypeError), a size Pinocchio
# refuses (ValueError), an unknown foot (KeyError).
FAST_PATH_MISSES = (AttributeError, TypeError, ValueError, KeyError)


def vector(value: object, size: int, name: str) -> np.ndarray:
    """``value`` as a float64 vector of length ``size``, or an InputError naming ``name``."""
    # Fast path: a native float64 vector of the right length that passes the finite test
    # of the hot calls above; a list or a scalar has no ``dtype``.
    try:
        if (value.dtype is FLOAT64 and value.ndim == 1  # type: ignore[attr-defined]
                and len(value) == size and is_approx(value, value)):  # type: ignore[arg-type]
            return value  # type: ignore[return-value]
    except (AttributeError, TypeError):  # TypeError: an array-like eigenpy refuses
        pass
    return _converted(value, size, name)


def _is_not_a_number(value: object) -> bool:
    """True for a bool or a string, which numpy would silently turn into numbers."""
    return isinstance(value, bool | np.bool_ | str | bytes)


def _converted(value: object, size: int, name: str) -> np.ndarray:
    if np.iscomplexobj(value):
        raise InputError(f"{name} must be real, got complex numbers: {value!r}")
    if isinstance(value, np.ndarray):
        refused = value.dtype.kind in "bUS"
    else:
        refused = _is_not_a_number(value) or (isinstance(value, list | tuple) and any(
            _is_not_a_number(item) for item in value))
    if refused:
        raise InputError(f"{name} must be an array of {size} numbers, got booleans or strings:"
                         f" {value!r}")
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be an array of {size} numbers, got {value!r}") from None
    if array.shape not in ((size,), (size, 1)):  # a column, as Pinocchio takes it
        raise InputError(f"{name} has shape {array.shape}, expected ({size},) or ({size}, 1)")
    array = array.reshape(size)
    if not np.isfinite(array).all():
        raise InputError(f"{name} contains NaN or inf: {array}")
    return array


def velocity(value: object, size: int, name: str = "v") -> np.ndarray:
    """``vector`` of a generalized velocity, refused beyond SPEED_BOUND."""
    v = vector(value, size, name)
    speed = math.hypot(*v)  # no overflow where the sum of squares would
    if not speed < SPEED_BOUND:
        raise InputError(f"|{name}| = {speed:.3g} is beyond {SPEED_BOUND:g} (m/s, rad/s): no"
                         " motion of the robot is that fast, and the Coriolis terms would"
                         f" overflow to NaN; check the units of {name}")
    return v


def scalar(value: object, name: str) -> float:
    if _is_not_a_number(value):
        raise InputError(f"{name} must be a number, got {value!r}")
    try:
        number = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(number):
        raise InputError(f"{name} is {number}: it must be finite")
    return number
