"""Bezier polynomials for the desired outputs h_d(s) of the virtual constraints.

``h_d(s) = sum_k alpha_k C(M, k) s^k (1 - s)^(M - k)`` on s in [0, 1], one row of
coefficients per output. The same functions evaluate numpy arrays (many phases at once)
and CasADi symbols, so the gait optimisation and the controller share one definition.
Always in the Bernstein form, within 2 (M + 1) eps max |alpha_k| of exact: the power form
of the VLIP's degree-12 fit r(s) has coefficients up to 2.7e3 and loses 5e-13 m to
cancellation, which the ERG's gains make 2e-10 N m in the torques.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import comb

import numpy as np

from harpy.errors import InputError


def bernstein(degree: int, s):
    """The Bernstein basis of ``degree`` at phase(s) ``s``: a list of degree + 1 terms."""
    return [comb(degree, k) * s**k * (1 - s) ** (degree - k) for k in range(degree + 1)]


def bezier_value(coefficients, s):
    """h_d(s) for coefficients (n_outputs, M + 1); ``s`` scalar, array or CasADi symbol."""
    degree = coefficients.shape[1] - 1
    basis = bernstein(degree, s)
    return sum(coefficients[:, k] * basis[k] for k in range(degree + 1))


def derivative_coefficients(coefficients):
    """Coefficients of dh_d/ds, a Bezier polynomial of one degree less (numpy or CasADi)."""
    degree = coefficients.shape[1] - 1
    return degree * (coefficients[:, 1:] - coefficients[:, :-1])


@dataclass(frozen=True)
class Bezier:
    """A vector Bezier polynomial, coefficients (n_outputs, degree + 1)."""

    coefficients: np.ndarray

    def __post_init__(self) -> None:
        coefficients = np.asarray(self.coefficients, dtype=float)
        if coefficients.ndim != 2 or coefficients.shape[1] < 2:
            raise InputError("Bezier coefficients must be (n_outputs, degree + 1) with degree"
                             f" >= 1, got shape {coefficients.shape}")
        object.__setattr__(self, "coefficients", coefficients)
        first = derivative_coefficients(coefficients)
        object.__setattr__(self, "_first", first)
        second = (derivative_coefficients(first) if first.shape[1] > 1
                  else np.zeros((coefficients.shape[0], 1)))
        object.__setattr__(self, "_second", second)

    @property
    def degree(self) -> int:
        return self.coefficients.shape[1] - 1

    def value(self, s):
        """h_d(s): (n_outputs,) for a scalar s, (n_outputs, len(s)) for an array."""
        return _evaluate(self.coefficients, s)

    def first(self, s):
        """dh_d/ds."""
        return _evaluate(self._first, s)

    def second(self, s):
        """d^2 h_d/ds^2."""
        return _evaluate(self._second, s)

    def symbolic(self, s):
        """(h_d, dh_d/ds, d^2 h_d/ds^2) at a CasADi symbol s, in the Bernstein forms."""
        return tuple(bezier_value(coefficients, s)
                     for coefficients in (self.coefficients, self._first, self._second))

    @classmethod
    def fit(cls, s: np.ndarray, values: np.ndarray, degree: int) -> Bezier:
        """Least-squares Bezier of ``degree`` through samples ``values`` (n_outputs, len(s))."""
        basis = np.column_stack(bernstein(degree, np.asarray(s, dtype=float)))
        coefficients = np.linalg.lstsq(basis, np.asarray(values, dtype=float).T, rcond=None)[0]
        return cls(coefficients.T)


def _evaluate(coefficients: np.ndarray, s):
    if np.ndim(s) == 0:
        return bezier_value(coefficients, float(s))
    s = np.asarray(s, dtype=float)
    return np.column_stack(bernstein(coefficients.shape[1] - 1, s)).dot(coefficients.T).T
