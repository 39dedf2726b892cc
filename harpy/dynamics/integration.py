"""One classical RK4 step of a second-order system, shared by the numeric plants and the
CasADi transcriptions (the arithmetic works on numpy arrays and on CasADi symbols alike),
and the root finding that places an event inside a step."""

from __future__ import annotations

from collections.abc import Callable


def _add(q, dq):
    return q + dq


def rk4_step(q, v, dt: float, acceleration, integrate=_add, a0=None):
    """(q, v) after ``dt`` (s) of q'' = acceleration(q, v), classical RK4.

    ``integrate(q, dq)`` moves a configuration by a tangent vector: plain addition for
    minimal coordinates, ``partial(pin.integrate, model)`` on a Pinocchio configuration space.
    ``a0``: acceleration(q, v) when the caller has it already (the first stage).
    """
    k1v, k1a = v, acceleration(q, v) if a0 is None else a0
    k2v = v + 0.5 * dt * k1a
    k2a = acceleration(integrate(q, 0.5 * dt * k1v), k2v)
    k3v = v + 0.5 * dt * k2a
    k3a = acceleration(integrate(q, 0.5 * dt * k2v), k3v)
    k4v = v + dt * k3a
    k4a = acceleration(integrate(q, dt * k3v), k4v)
    return (integrate(q, dt / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)),
            v + dt / 6 * (k1a + 2 * k2a + 2 * k3a + k4a))


def root(function: Callable[[float], float], low: float, high: float, xtol: float) -> float:
    """Where ``function`` crosses zero in [low, high] (its signs there differ): Brent's method,
    ``scipy.optimize.brentq``. scipy.optimize is a slow import, made at the first root rather
    than with harpy, so that ``harpy walk`` draws beside it (``harpy.sim.drawing``)."""
    from scipy.optimize import brentq

    return brentq(function, low, high, xtol=xtol)
