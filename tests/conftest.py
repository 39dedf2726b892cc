"""Shared fixtures: the robot is loaded once per session; random states are seeded."""

import numpy as np
import pytest
from hypothesis import settings

import harpy

# Same examples on every run: a property test that fails, fails again.
settings.register_profile("harpy", derandomize=True)
settings.load_profile("harpy")


@pytest.fixture(scope="session")
def robot():
    return harpy.load()


@pytest.fixture
def rng():
    return np.random.default_rng(20261213)


def ss_measurement(q, v):
    """A canonical SS measurement of (q, v): the stance (right) foot's switch closed."""
    from harpy.control.interface import Measurement

    return Measurement(np.asarray(q, dtype=float), np.asarray(v, dtype=float), (False, True))


def random_state(robot, rng, spread=1.0):
    """A random configuration (joint angles within their limits) and velocity."""
    limits = robot.params.limits
    q = np.array([
        rng.uniform(-0.5, 0.5), rng.uniform(0.2, 0.6), rng.uniform(-0.6, 0.6),
        rng.uniform(limits.hip_min, limits.hip_max), rng.uniform(limits.knee_min, limits.knee_max),
        rng.uniform(limits.hip_min, limits.hip_max), rng.uniform(limits.knee_min, limits.knee_max),
    ])
    return q, spread * rng.normal(size=robot.nq)
