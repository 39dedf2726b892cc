"""The shared RK4 step is fourth order, and numpy and CasADi give it the same numbers."""

import casadi as ca
import numpy as np

from harpy.dynamics.integration import rk4_step


def _oscillator_error(dt: float) -> float:
    q, v = np.array([1.0]), np.array([0.0])
    for _ in range(round(1.0 / dt)):
        q, v = rk4_step(q, v, dt, lambda q, v: -q)
    return abs(q[0] - np.cos(1.0))


def test_fourth_order_on_the_harmonic_oscillator():
    ratio = _oscillator_error(0.02) / _oscillator_error(0.01)
    assert 15.0 < ratio < 17.0  # 2^4 for a fourth-order method


def test_casadi_symbols_give_the_numeric_step():
    q, v = ca.SX.sym("q", 2), ca.SX.sym("v", 2)

    def acceleration(q, v):  # nonlinear, and plain arithmetic for both kinds of input
        return -q * v[0] + 0.5 * q * q

    step = ca.Function("step", [q, v], list(rk4_step(q, v, 0.01, acceleration)))
    q0, v0 = np.array([0.3, -0.2]), np.array([1.0, 0.5])
    numeric = rk4_step(q0, v0, 0.01, acceleration)
    symbolic = [np.array(x).ravel() for x in step(q0, v0)]
    np.testing.assert_allclose(symbolic[0], numeric[0], rtol=1e-14)
    np.testing.assert_allclose(symbolic[1], numeric[1], rtol=1e-14)
